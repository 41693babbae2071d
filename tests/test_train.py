"""End-to-end training: smoke runs, resume, seed equivalence, sharded seeds, learning, CLI errors."""
import csv
import json
import os
import shutil
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ccem_jax import train
from ccem_jax.checkpoint import CheckpointError, Checkpointer
from ccem_jax.config import Config

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# A few hundred agent steps with tiny networks: each run compiles once and finishes in seconds on CPU.
CLI = [sys.executable, os.path.join(ROOT, 'experiments', 'train.py')]

TINY = dict(task='cartpole-swingup', episode_length=160, action_repeat=8, env_steps=640,
            eval_every=320, eval_episodes=2, seed_steps=20, horizon=3, horizon_schedule_steps=40,
            std_schedule_steps=40, num_samples=16, num_elites=4, iterations=2, batch_size=8,
            mlp_dim=32, enc_dim=32, latent_dim=8, num_channels=4)


def run_script(script, *args, env=None, timeout=None):
  """Runs `python -c script args...` in a fresh process; returns its stdout. A failure fails the test with
  the script's last stderr lines (its own AssertionError) rather than the whole script."""
  proc = subprocess.run([sys.executable, '-c', script, *args], cwd=ROOT, capture_output=True, text=True,
                        env=dict(os.environ, JAX_PLATFORMS='cpu', **(env or {})), timeout=timeout)
  if proc.returncode:
    pytest.fail(f'script exited {proc.returncode}:\n' + '\n'.join(proc.stderr.splitlines()[-15:]),
                pytrace=False)
  return proc.stdout


def read_eval(workdir):
  with open(os.path.join(workdir, 'eval.csv'), newline='') as f:
    return [(int(r['env_step']), int(r['seed']), float(r['return'])) for r in csv.DictReader(f)]


def read_metrics(workdir):
  with open(os.path.join(workdir, 'metrics.jsonl')) as f:
    return [json.loads(line) for line in f]


@pytest.mark.xdist_group('pixel_smoke')  # shares no program with the state runs below: its own worker
@pytest.mark.parametrize('backend', ['mjx', 'dmc'])
def test_smoke_run_pixels_writes_outputs(tmp_path, backend):
  config = Config(obs='pixels', backend=backend, **TINY)
  rows = train.train_and_evaluate(config, str(tmp_path), video=True)
  evals = read_eval(tmp_path)
  assert [e[0] for e in evals] == [320, 640]
  assert all(np.isfinite(e[2]) for e in evals)
  assert len(rows) == 2
  metrics = read_metrics(tmp_path)
  assert [m['env_step'] for m in metrics] == [320, 640]
  # Updates start after 20 seed steps (the first of 2 episodes of 20 agent steps): losses are logged.
  assert np.isfinite(metrics[-1]['total']) and 'planner_std' in metrics[-1]
  # Period 0's only updates are the 20 of the pre-training (episode 1): logged as pretrain_<name>, and no
  # per-step losses; period 1 has per-step losses and no pre-training.
  not_losses = {'env_step', 'seed', 'env_steps_per_s', 'train_return', 'planner_std', 'env_invalid'}
  losses = set(metrics[1]) - not_losses
  assert {'total', 'td_error', 'contrastive_loss', 'inverse_loss', 'intrinsic_reward_max'} <= losses
  assert set(metrics[0]) == not_losses | {f'pretrain_{k}' for k in losses}
  assert all(np.isfinite(v) for v in metrics[0].values())
  assert Checkpointer(str(tmp_path)).latest_step() == 2
  # TD-MPC's update count: 20 pre-training updates before episode 1 and none during it, 20 in each of
  # episodes 2 and 3 (train.chunk_updates); one more episode of updates was a bug until session 20.
  restored, _ = Checkpointer(str(tmp_path)).restore(2, train.checkpointed(train.init_seeds(
      train.make_train(config))), config)
  expected = sum(train.chunk_updates(config, c) for c in range(2))
  assert expected == 60 and np.asarray(restored['agent'].update_step).tolist() == [expected]
  from PIL import Image
  with Image.open(tmp_path / 'video_640.gif') as gif:  # reset + 20 agent steps (PIL merges repeats)
    assert 1 < gif.n_frames <= 21 and gif.size == (84, 84)


def test_run_with_host_physics_writes_outputs_and_checkpoints(tmp_path):
  # physics='host': MuJoCo's C step called back from inside the compiled chunk (envs/host.py); pixels
  # with it: tests/test_envs.py.
  config = Config(**STATE, physics='host')
  rows = train.train_and_evaluate(config, str(tmp_path))
  assert [r['env_step'] for r in rows] == [320, 640] and all(np.isfinite(r['ret']) for r in rows)
  metrics = read_metrics(tmp_path)
  assert np.isfinite(metrics[-1]['total']) and metrics[-1]['env_invalid'] == 0
  assert Checkpointer(str(tmp_path)).latest_step() == 2
  # The float64 physics state is part of the checkpoint (EnvState.host).
  restored, _ = Checkpointer(str(tmp_path)).restore(2, train.checkpointed(train.init_seeds(
      train.make_train(config))), config)
  assert jax.tree.leaves(restored)  # restores into the host-physics state structure


def _cli_overrides(config_kwargs):
  return [f'--set={k}={v}' for k, v in config_kwargs.items()]


STATE = dict(TINY, obs='state')


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
  """State-based runs shared by the tests below (each compiled once; the on-disk cache of conftest.py
  serves the CLI subprocesses that compile the same programs)."""
  root = tmp_path_factory.mktemp('runs')
  out = {}
  make_train = train.make_train
  for name, kwargs in (('seed0', STATE), ('seed1', dict(STATE, seed=1)),
                       ('four_seeds', dict(STATE, num_seeds=4))):
    out[name] = root / name
    made = []  # the run's Trainer, to count the programs its jitted functions compiled
    train.make_train = lambda c: made.append(make_train(c)) or made[-1]
    try:
      train.train_and_evaluate(Config(**kwargs), str(out[name]))
    finally:
      train.make_train = make_train
    # Counted now: the next run's jax.clear_caches() empties them.
    out[name, 'programs'] = made[-1].chunk_seeds._cache_size(), made[-1].evaluate_seeds._cache_size()
  return out


def test_each_period_runs_the_same_compiled_programs(runs):
  # Two evaluation periods per run: the second chunk and evaluation take the state the first returned
  # (a fresh state that differed from it, e.g. uncommitted to its device, compiled both again).
  for name in ('seed0', 'seed1', 'four_seeds'):
    assert runs[name, 'programs'] == (1, 1), name


def test_kill_after_first_checkpoint_and_resume_gives_same_eval_rows(tmp_path, runs):
  # A real kill: the CLI run is SIGKILLed as soon as its first checkpoint is complete.
  killed = tmp_path / 'killed'
  proc = subprocess.Popen(CLI + [f'--workdir={killed}'] + _cli_overrides(STATE), cwd=ROOT,
                          env=dict(os.environ, JAX_PLATFORMS='cpu'), stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL)
  deadline = time.time() + 300
  while not (killed / 'checkpoints' / '1').is_dir() and proc.poll() is None:
    assert time.time() < deadline, 'no checkpoint within 300 s'
    time.sleep(0.05)
  assert (killed / 'checkpoints' / '1').is_dir(), f'the CLI exited (rc {proc.poll()}) before a checkpoint'
  proc.kill()
  proc.wait()
  assert Checkpointer(str(killed)).latest_step() in (1, 2)
  with open(killed / 'eval.csv', 'a') as f:  # a row written after the last checkpoint is dropped
    f.write('999999,0,123.0,1.0\n')
  train.train_and_evaluate(Config(**STATE), str(killed), resume=True)
  assert read_eval(killed) == read_eval(runs['seed0'])


def test_time_limit_stops_at_a_checkpoint_and_resume_finishes_the_same_run(tmp_path, runs):
  # time_limit_s=0: every call runs one evaluation period (the first is always run) and stops.
  rows = train.train_and_evaluate(Config(**STATE), str(tmp_path), time_limit_s=0)
  assert [r['env_step'] for r in rows] == [320]
  assert Checkpointer(str(tmp_path)).latest_step() == 1
  rows = train.train_and_evaluate(Config(**STATE), str(tmp_path), resume=True, time_limit_s=0)
  assert [r['env_step'] for r in rows] == [640]
  assert read_eval(tmp_path) == read_eval(runs['seed0'])
  with open(tmp_path / 'eval.csv', newline='') as f:  # wall time counts on across the resume
    walls = [float(r['wall_time']) for r in csv.DictReader(f)]
  assert walls[1] > walls[0] > 0
  with open(tmp_path / 'versions.jsonl') as f:  # one line per call: where it started, what it ran on
    calls = [json.loads(line) for line in f]
  assert [c['env_step'] for c in calls] == [0, 320] and calls[0]['versions'] == calls[1]['versions']
  assert calls[0]['versions']['jax'] == jax.__version__ and calls[0]['versions']['device'].startswith('cpu')


def test_chunk_updates_follows_the_seed_phase_schedule():
  # Cartpole: 125 agent steps per episode, 10 episodes (1250 agent steps) per period, seed phase 5000 agent
  # steps = periods 0-3; period 4 runs the 5000 updates at once, none in its first episode (TD-MPC's count:
  # seed_steps updates after that episode instead of T) and one per agent step in its other 9.
  config = Config(task='cartpole-swingup')
  assert [train.chunk_updates(config, c) for c in range(6)] == [0, 0, 0, 0, 5000 + 9 * 125, 1250]
  # TD-MPC's total by 100k env steps: seed_steps once, then T after each of the 100 - 40 - 1 later episodes.
  assert sum(train.chunk_updates(config, c) for c in range(10)) == 5000 + 59 * 125
  # TINY: 20 agent steps per episode, 2 per period, seed phase 20: episode 1 pre-trains, 2 and 3 learn.
  assert [train.chunk_updates(Config(**TINY), c) for c in range(2)] == [20, 40]


def test_time_limit_defers_a_period_with_more_updates_to_the_next_call():
  # The decision of train_and_evaluate (a time-limited call that stops is tested above with a real run).
  # seed_steps=40: period 0 is all seed phase (no updates), period 1 starts learning (60 updates), so its
  # pace is unknown and it waits for the next call however much time is left; period 2 then runs 40.
  config = Config(**{**STATE, 'env_steps': 960, 'seed_steps': 40})
  assert [train.chunk_updates(config, c) for c in range(3)] == [0, 60, 40]
  assert not train.starts_in_time(config, 1, elapsed_s=1.0, last_chunk_s=1.0, time_limit_s=1e6)
  assert train.starts_in_time(config, 2, elapsed_s=1.0, last_chunk_s=1.0, time_limit_s=1e6)
  # The pace rule: a period is started only if it would end inside the limit.
  assert train.starts_in_time(config, 2, elapsed_s=5.0, last_chunk_s=5.0, time_limit_s=10.0)
  assert not train.starts_in_time(config, 2, elapsed_s=5.0, last_chunk_s=5.1, time_limit_s=10.0)
  # Given an estimate of one update (of one seed), period 1 is started if its 60 extra updates fit:
  # 1 + 1 + 60 * 0.1 = 8 s.
  assert train.starts_in_time(config, 1, elapsed_s=1.0, last_chunk_s=1.0, time_limit_s=8.0, update_s=0.1)
  assert not train.starts_in_time(config, 1, elapsed_s=1.0, last_chunk_s=1.0, time_limit_s=7.9,
                                  update_s=0.1)
  # ... counted for every seed: with 2 seeds the same period needs 14 s.
  two = Config(**{**STATE, 'env_steps': 960, 'seed_steps': 40, 'num_seeds': 2})
  assert not train.starts_in_time(two, 1, elapsed_s=1.0, last_chunk_s=1.0, time_limit_s=13.9, update_s=0.1)
  assert train.starts_in_time(two, 1, elapsed_s=1.0, last_chunk_s=1.0, time_limit_s=14.0, update_s=0.1)


def test_unfinished_checkpoint_write_leaves_previous_usable(tmp_path, runs):
  workdir = tmp_path / 'run'
  shutil.copytree(runs['seed0'], workdir)
  # What a kill in the middle of orbax's write of checkpoint 3 leaves behind: a temporary folder.
  os.makedirs(workdir / 'checkpoints' / '3.orbax-checkpoint-tmp-1234' / 'state')
  ckpt = Checkpointer(str(workdir))
  assert ckpt.latest_step() == 2
  config = Config(**STATE)
  states = train.checkpointed(train.init_seeds(train.make_train(config)))
  restored, meta = ckpt.restore(2, states, config)
  assert meta['chunks_done'] == 2
  np.testing.assert_array_equal(restored['replay'].frames.shape, states['replay'].frames.shape)


def test_corrupt_and_incompatible_checkpoints_name_the_file(tmp_path, runs):
  workdir = tmp_path / 'run'
  shutil.copytree(runs['seed0'], workdir)
  config = Config(**STATE)
  states = train.checkpointed(train.init_seeds(train.make_train(config)))
  other = Config(**dict(STATE, latent_dim=12))
  with pytest.raises(CheckpointError, match=r'checkpoints/2.*latent_dim'):
    Checkpointer(str(workdir)).restore(2, states, other)
  for root, _, files in os.walk(workdir / 'checkpoints' / '2' / 'state'):
    for name in files:
      with open(os.path.join(root, name), 'wb') as f:
        f.write(b'garbage')
  with pytest.raises(CheckpointError, match=r'checkpoints/2'):
    Checkpointer(str(workdir)).restore(2, states, config)


def test_restored_state_lowers_like_a_fresh_one(runs):
  # A restored checkpoint is committed to its device. Were the fresh state not, every program of a resumed
  # run would lower to other HLO (argument shardings) and miss the compilation cache of the fresh run:
  # this CPU, STATE's resume after the first period, 80 s of compiling against 13 s (BUILD_NOTES.md).
  config = Config(**STATE)
  fresh = train.checkpointed(train.init_seeds(train.make_train(config)))
  restored, _ = Checkpointer(str(runs['seed0'])).restore(2, fresh, config)
  lowered = lambda states: jax.jit(lambda s: s).lower(states).as_text()
  assert lowered(restored) == lowered(fresh)


def test_seed_i_of_n_seed_run_equals_single_seed_run(runs):
  seed1 = [(s, r) for s, seed, r in read_eval(runs['four_seeds']) if seed == 1]
  single = [(s, r) for s, _, r in read_eval(runs['seed1'])]
  assert [s for s, _ in seed1] == [s for s, _ in single]
  np.testing.assert_allclose([r for _, r in seed1], [r for _, r in single], rtol=1e-4, atol=1e-3)
  m_four = [m for m in read_metrics(runs['four_seeds']) if m['seed'] == 1]
  m_one = read_metrics(runs['seed1'])
  assert len(m_four) == len(m_one) == 2
  # The first period's only learning episode pre-trains (no per-step updates): no losses logged; the
  # second logs them. Every logged value but the speed matches.
  assert 'total' not in m_one[0] and 'total' in m_one[1]
  for a, b in zip(m_four, m_one):
    assert a.keys() == b.keys()
    for name in a.keys() - {'env_steps_per_s'}:
      np.testing.assert_allclose(a[name], b[name], rtol=1e-4, atol=1e-5, err_msg=name)


INIT_SCRIPT = r'''
import jax, numpy as np
from ccem_jax import train
from ccem_jax.config import Config
trainer = train.make_train(Config(obs='state', num_seeds=2))
states = train.init_seeds(trainer)
one = jax.jit(trainer.init)(jax.random.PRNGKey(1))
jax.tree.map(lambda a, b: np.testing.assert_allclose(a[1], b, rtol=1e-6, atol=1e-7), states, one)
'''


def test_init_seeds_of_the_default_size_agent_finishes_and_equals_init():
  # Vmapped, the default-size agent init deadlocked XLA:CPU with 2 seeds (BUILD_NOTES.md, "Known
  # problems"): run in a subprocess so a regression fails on the timeout instead of hanging the suite.
  run_script(INIT_SCRIPT, timeout=300)


FOUR_DEVICES = dict(XLA_FLAGS='--xla_force_host_platform_device_count=4')

SHARDED_SCRIPT = r'''
import json, sys
import jax
from ccem_jax import train
from ccem_jax.config import Config
config = Config(**json.loads(sys.argv[1]))
assert jax.device_count() == 4, jax.device_count()
states = train.init_seeds(train.make_train(config))
assert len(states.key.sharding.device_set) == 4, states.key.sharding
made = []  # the run's Trainer, to count the programs its jitted chunk compiled
make_train = train.make_train
train.make_train = lambda c: made.append(make_train(c)) or made[-1]
train.train_and_evaluate(config, sys.argv[2])
# Each period's chunk took the state of the one before: one program for both (a chunk that returned a leaf
# with another sharding than it was given compiled again, 48 s here).
assert made[-1].chunk_seeds._cache_size() == 1, made[-1].chunk_seeds._cache_size()
'''


def test_sharded_seeds_match_single_device(tmp_path, runs):
  # Sharded over 4 devices with the seeds' updates mapped (one group per device), against the
  # single-device run with vmapped updates ('auto' on CPU): both the sharding and the two update
  # paths must give the same numbers.
  config = dict(STATE, num_seeds=4, seed_update='map')
  run_script(SHARDED_SCRIPT, json.dumps(config), str(tmp_path / 'sharded'), env=FOUR_DEVICES)
  sharded, single = read_eval(tmp_path / 'sharded'), read_eval(runs['four_seeds'])
  assert [r[:2] for r in sharded] == [r[:2] for r in single]
  np.testing.assert_allclose([r[2] for r in sharded], [r[2] for r in single], rtol=1e-4, atol=1e-3)


@pytest.mark.parametrize('args, message', [
    (['--task=cartpole-balance'], "invalid task='cartpole-balance'"),
    (['--num_seeds=0'], 'invalid num_seeds=0'),
    (['--env_steps=-5'], 'invalid env_steps=-5'),
    (['--backend=brax'], "invalid backend='brax'"),
    (['--planner=mppi'], "invalid planner='mppi'"),
    (['--physics=warp'], "invalid physics='warp'"),
    (['--preset=fast'], "invalid preset='fast': allowed smoke, cpu_state"),
])
def test_bad_flags_exit_with_one_line_and_write_nothing(tmp_path, args, message):
  workdir = tmp_path / 'run'
  result = subprocess.run(CLI + args + [f'--workdir={workdir}'], capture_output=True, text=True,
                          cwd=ROOT, env=dict(os.environ, JAX_PLATFORMS='cpu'))
  assert result.returncode != 0
  lines = [l for l in result.stderr.strip().splitlines() if l.startswith('error:')]
  assert len(lines) == 1 and message in lines[0], result.stderr
  assert not workdir.exists()


BUILD_CONFIG_SCRIPT = r'''
import dataclasses, json, sys
sys.path.insert(0, 'experiments')
import train
train.flags.FLAGS(['train.py'] + sys.argv[1:])
print(json.dumps(dataclasses.asdict(train.build_config())))
'''


@pytest.mark.parametrize('args, expected', [
    (['--preset=cpu_state'], dict(obs='state', mlp_dim=128, env_steps=20_000, task='cartpole-swingup')),
    # A flag given wins over the preset, also when it names the flag's default; --set wins over both.
    (['--preset=cpu_state', '--obs=pixels', '--env_steps=100000', '--task=reacher-easy', '--set=mlp_dim=64'],
     dict(obs='pixels', mlp_dim=64, env_steps=100_000, task='reacher-easy', eval_every=5000)),
    (['--preset=smoke', '--num_seeds=3', '--nocontrastive'],
     dict(obs='pixels', env_steps=800, num_seeds=3, contrastive=False, intrinsic=None)),
    ([], dict(obs='pixels', mlp_dim=512, env_steps=100_000, eval_every=10_000, intrinsic=None)),
])
def test_preset_then_given_flags_then_set(args, expected):
  config = json.loads(run_script(BUILD_CONFIG_SCRIPT, *args).strip().splitlines()[-1])
  assert {name: config[name] for name in expected} == expected


def test_compilation_cache_dir_that_is_a_file_is_rejected(tmp_path):
  path = tmp_path / 'file'
  path.write_text('x')
  env = {k: v for k, v in os.environ.items() if k != 'JAX_COMPILATION_CACHE_DIR'}
  result = subprocess.run(CLI + [f'--compilation_cache_dir={path}', f'--workdir={tmp_path / "run"}'],
                          capture_output=True, text=True, cwd=ROOT, env=dict(env, JAX_PLATFORMS='cpu'))
  assert result.returncode != 0
  assert result.stderr.strip().splitlines()[-1].startswith("error: invalid compilation_cache_dir=")
  assert path.read_text() == 'x' and not (tmp_path / 'run').exists()


def test_workdir_that_is_a_file_is_rejected(tmp_path):
  path = tmp_path / 'file'
  path.write_text('x')
  result = subprocess.run(CLI + [f'--workdir={path}'], capture_output=True, text=True, cwd=ROOT,
                          env=dict(os.environ, JAX_PLATFORMS='cpu'))
  assert result.returncode != 0
  assert 'it is a file' in result.stderr.strip().splitlines()[-1]
  assert path.read_text() == 'x'


def test_divergence_stops_with_message_and_keeps_last_good_checkpoint(tmp_path, monkeypatch):
  # The parameters turn NaN between the first and second chunk (320 env steps): the second chunk's losses
  # are NaN. Poisoned on the host, so the run's programs are STATE's, which the fixture has compiled.
  real_make_train = train.make_train

  def poisoned_make_train(config):
    trainer = real_make_train(config)

    def chunk_seeds(states, start_step):
      if int(start_step) > 0:
        params = jax.tree.map(lambda x: x * jnp.nan, states.agent.params)
        states = states.replace(agent=states.agent.replace(params=params))
      return trainer.chunk_seeds(states, start_step)
    return trainer._replace(chunk_seeds=chunk_seeds)

  monkeypatch.setattr(train, 'make_train', poisoned_make_train)
  with pytest.raises(train.DivergenceError,
                     match=r'non-finite loss or parameters for seed\(s\) \[0\].*checkpoints/1'):
    train.train_and_evaluate(Config(**STATE), str(tmp_path))
  assert Checkpointer(str(tmp_path)).latest_step() == 1
  assert [row[0] for row in read_eval(tmp_path)] == [320]


def test_divergence_in_a_period_without_per_step_losses_is_caught(tmp_path, monkeypatch):
  # STATE's first period learns only by pre-training (no per-step updates; only the pre-training's mean
  # losses are logged, and they say nothing of its last update), and a planner with NaN parameters still
  # acts finitely: the parameters themselves are checked. The parameters go NaN in that period; nothing
  # of the period is written.
  real_make_train = train.make_train

  def poisoned_make_train(config):
    trainer = real_make_train(config)

    def chunk_seeds(states, start_step):
      states, metrics = trainer.chunk_seeds(states, start_step)
      params = jax.tree.map(lambda x: x * jnp.nan, states.agent.params)
      return states.replace(agent=states.agent.replace(params=params)), metrics
    return trainer._replace(chunk_seeds=chunk_seeds)

  monkeypatch.setattr(train, 'make_train', poisoned_make_train)
  with pytest.raises(train.DivergenceError, match=r'non-finite loss or parameters for seed\(s\) \[0\] '
                     r'before env step 320; the last good checkpoint is none'):
    train.train_and_evaluate(Config(**STATE), str(tmp_path))
  assert Checkpointer(str(tmp_path)).latest_step() is None
  assert not (tmp_path / 'eval.csv').exists() and not (tmp_path / 'metrics.jsonl').exists()


def test_resume_before_the_first_checkpoint_drops_the_killed_periods_rows(tmp_path, runs):
  # A kill between writing the first period's rows and its checkpoint: the resumed run must not append a
  # second copy of them (rows are written before the checkpoint, which can take seconds to write).
  workdir = tmp_path / 'run'
  shutil.copytree(runs['seed0'], workdir)
  shutil.rmtree(workdir / 'checkpoints')
  assert [e[0] for e in read_eval(workdir)] == [320, 640]
  train.train_and_evaluate(Config(**STATE), str(workdir), resume=True, time_limit_s=0)
  assert read_eval(workdir) == read_eval(runs['seed0'])[:1]
  assert [m['env_step'] for m in read_metrics(workdir)] == [320]


def test_dmc_evaluation_gives_every_episode_its_own_planner_key():
  # Two seeds x 2 episodes: every plan call gets 4 distinct keys, and every episode starts from its own.
  config = Config(**{**STATE, 'backend': 'dmc', 'num_seeds': 2})
  trainer = train.make_train(config)
  runner = train._DmcRunner(trainer)  # pylint: disable=protected-access
  seen = []
  plan = runner._eval_plan  # pylint: disable=protected-access
  def recording_plan(params, pstate, obs, keys, step):
    seen.append(np.asarray(jax.random.key_data(keys) if jnp.issubdtype(keys.dtype, jax.dtypes.prng_key)
                           else keys))
    return plan(params, pstate, obs, keys, step)
  runner._eval_plan = recording_plan  # pylint: disable=protected-access
  states = train.init_seeds(trainer)
  returns = runner.evaluate(states.agent.params, train.eval_keys(config, 0), jnp.int32(0))
  assert returns.shape == (2, config.eval_episodes) and len(seen) == config.agent_steps_per_episode
  for keys in seen[:3]:
    assert len({tuple(k.ravel()) for k in keys}) == keys.shape[0] == 2 * config.eval_episodes


DMC_SHARDED_SCRIPT = r'''
import json, sys
import jax, jax.numpy as jnp
from ccem_jax import train
from ccem_jax.config import Config
assert jax.device_count() == 4, jax.device_count()
config = Config(**json.loads(sys.argv[1]))
trainer = train.make_train(config)
runner = train._DmcRunner(trainer)
states = train.init_seeds(trainer)
returns = runner.evaluate(states.agent.params, train.eval_keys(config, 0), jnp.int32(0))
# Every step's planner state took the step before's: one program (the second step compiled it again when
# the state came back with the sharding XLA chose).
assert runner._eval_plan._cache_size() == 1, runner._eval_plan._cache_size()
print(json.dumps(returns.tolist()))
'''


def test_dmc_evaluation_sharded_over_devices_matches_one_device():
  # The dm_control runner's evaluation with 4 seeds x 2 episodes split over 4 devices: one compiled plan,
  # and the returns of the same evaluation on one device.
  config = dict(STATE, backend='dmc', num_seeds=4)
  stdout = run_script(DMC_SHARDED_SCRIPT, json.dumps(config), env=FOUR_DEVICES)
  sharded = json.loads(stdout.strip().splitlines()[-1])
  trainer = train.make_train(Config(**config))
  runner = train._DmcRunner(trainer)  # pylint: disable=protected-access
  states = train.init_seeds(trainer)
  single = runner.evaluate(states.agent.params, train.eval_keys(trainer.config, 0), jnp.int32(0))
  np.testing.assert_allclose(sharded, single, rtol=1e-4, atol=1e-3)
