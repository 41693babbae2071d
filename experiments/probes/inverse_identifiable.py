r"""Probe: how much of the action does one agent step's state change reveal, per task (Eq. 2's floor)?

  python experiments/probes/inverse_identifiable.py [--tasks=...] [--transitions=10000] [--updates=4000]

Why: the ICM inverse model (Eq. 2, trained through Eq. 9) predicts a_t from (h(o_t), h(o_{t+1})), and under
the per-loss Adams its gradient moves the shared encoder at its own full rate. Where a_t is only partly
recoverable from the transition, Eq. 2 keeps a large loss and a large gradient however good the encoder is.
This fits an MLP (2 x 256 ELU, tanh out, Adam 3e-4, batch 256) from the *true* states of dm_control,
standardised (the dm_control backend's state observations), to a_t on uniform random actions held for
the task's action repeat, and prints the held-out loss of Eq. 2 (sum over action dims) beside predicting 0. It bounds what any encoder could reach on random
data; nothing here is used by the library. Result: BUILD_NOTES.md ("walker-walk from states").
"""
from absl import app
from absl import flags
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ccem_jax.config import TASKS
from ccem_jax.envs import make_env

_TASKS = flags.DEFINE_list('tasks', list(TASKS), 'Tasks.')
_TRANSITIONS = flags.DEFINE_integer('transitions', 10_000, 'Random agent steps collected (80% to fit).')
_UPDATES = flags.DEFINE_integer('updates', 4000, 'Adam steps.')


def collect(task: str, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
  """n transitions of uniform random actions: inputs [s_t ; s_{t+1}] (n, 2S) and actions (n, A)."""
  env = make_env(task, backend='dmc', obs='state', seed=seed)
  rng = np.random.default_rng(seed)
  state = env.reset()
  inputs, actions = [], []
  for _ in range(n):
    a = rng.uniform(-1.0, 1.0, env.action_dim).astype(np.float32)
    next_state = env.step(state, a)
    inputs.append(np.concatenate([state.obs, next_state.obs]))
    actions.append(a)
    state = env.reset() if next_state.done else next_state
  return np.asarray(inputs, np.float32), np.asarray(actions, np.float32)


def fit(x: np.ndarray, a: np.ndarray, updates: int) -> tuple[float, float]:
  """Held-out Eq. 2 loss of the fitted MLP and of predicting 0."""
  x = (x - x.mean(0)) / (x.std(0) + 1e-6)
  n = int(0.8 * len(x))
  x_fit, a_fit, x_test, a_test = map(jnp.asarray, (x[:n], a[:n], x[n:], a[n:]))
  sizes = [x.shape[1], 256, 256, a.shape[1]]
  keys = jax.random.split(jax.random.PRNGKey(0), len(sizes))
  params = [(jax.random.normal(k, (i, o)) * jnp.sqrt(2.0 / i), jnp.zeros(o))
            for k, i, o in zip(keys, sizes[:-1], sizes[1:])]

  def predict(p, inp):
    for w, b in p[:-1]:
      inp = jax.nn.elu(inp @ w + b)
    return jnp.tanh(inp @ p[-1][0] + p[-1][1])

  loss = lambda p, inp, act: jnp.mean(jnp.sum(jnp.square(predict(p, inp) - act), -1))
  opt = optax.adam(3e-4)

  @jax.jit
  def train(p):
    def step(carry, key):
      p, opt_state = carry
      i = jax.random.randint(key, (256,), 0, n)
      updates_, opt_state = opt.update(jax.grad(loss)(p, x_fit[i], a_fit[i]), opt_state)
      return (optax.apply_updates(p, updates_), opt_state), None
    (p, _), _ = jax.lax.scan(step, (p, opt.init(p)), jax.random.split(keys[-1], updates))
    return p

  return float(loss(train(params), x_test, a_test)), float(jnp.mean(jnp.sum(jnp.square(a_test), -1)))


def main(argv):
  del argv
  print('| task (action repeat) | Eq. 2 held out, MLP on true states | predicting 0 | fraction left |')
  print('|---|---|---|---|')
  for task in _TASKS.value:
    fitted, zero = fit(*collect(task, _TRANSITIONS.value), _UPDATES.value)
    print(f'| {task} ({TASKS[task].action_repeat}) | {fitted:.3f} | {zero:.3f} | {fitted / zero:.2f} |',
          flush=True)


if __name__ == '__main__':
  app.run(main)
