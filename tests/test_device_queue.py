"""experiments/device_queue.sh with stand-in nvidia-smi and python3: a run the time limit stopped is named on the
script's last output line, where the device tool's output tail shows it (BUILD_NOTES.md "GPU, session 61")."""
import os
import subprocess

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _stand_ins(bin_dir, paper_line):
  bin_dir.mkdir()
  smi = bin_dir / 'nvidia-smi'
  smi.write_text('#!/bin/bash\nif [[ "$*" == *driver* ]]; then echo "Test Card, 1.0"; else echo "Test Card"; fi\n')
  python = bin_dir / 'python3'  # stands in for paper.py (and the closing `python3 -c 'import jax'`)
  python.write_text(f'#!/bin/bash\necho "{paper_line}"\necho "args: $*"\n')
  for path in (smi, python):
    path.chmod(0o755)


@pytest.mark.parametrize('stopped', [True, False])
def test_device_queue_names_an_unfinished_run_last(tmp_path, stopped):
  line = ('time limit: stopped after env step 90000 of 100000; continue with --resume' if stopped
          else '[###] 100000/100000 env steps')
  _stand_ins(tmp_path / 'bin', line)
  out = tmp_path / 'out'
  out.mkdir()
  env = dict(os.environ, PATH=f'{tmp_path / "bin"}:{os.environ["PATH"]}', OUT=str(out),
             JAX_COMPILATION_CACHE_DIR=str(tmp_path / 'cache'), HARD='20', LIMIT='10', MIN_START='9999',
             RUN='--task=cheetah-run --variant=non_contrastive --seed=0 --num_seeds=1')
  stdout = tmp_path / 'stdout.txt'
  with open(stdout, 'w') as f:  # a file, not a pipe: the copy loop's orphaned `sleep 10` holds a pipe open
    subprocess.run(['bash', 'experiments/device_queue.sh'], cwd=REPO, env=env, check=True, stdout=f)
  q0 = (out / 'q0.txt').read_text()
  assert 'args: experiments/paper.py run --task=cheetah-run' in q0  # the RUN mode's command reached python3
  lines = stdout.read_text().strip().splitlines()
  if stopped:
    assert lines[-1] == ('UNFINISHED (resume with the same command on this machine): time limit: stopped after '
                         'env step 90000 of 100000; continue with --resume')
    assert q0.rstrip().endswith(lines[-1])
  else:
    assert not any('UNFINISHED' in l for l in lines)
    assert 'UNFINISHED' not in q0
