r"""Probe: how often does dm_control's rejection-sampled reset of finger and ball_in_cup draw a pose with
contact, and so how likely is our cap of 1000 draws (`envs/tasks.py` `_MAX_ATTEMPTS`) to be reached?

  python experiments/probes/reset_draws.py [--draws=20000]

Why: at the cap `_resample_until_free` keeps the last draw, where dm_control's finger raises and its
ball_in_cup loops on (BUILD_NOTES.md, the deviations list). This draws poses with dm_control's own samplers
(finger: `randomizers.randomize_limited_and_rotational_joints`; ball_in_cup: the ball's uniform x and z of
`BallInCup.initialize_episode`), counts the contact-free ones (ncon == 0 after `after_reset`, as dm_control
checks), and prints the fraction and (1 - fraction) ** 1000; nothing here is used by the library.
"""
from absl import app
from absl import flags
from dm_control import suite
from dm_control.suite.utils import randomizers
import numpy as np

_DRAWS = flags.DEFINE_integer('draws', 20000, 'poses drawn per task')


def _finger(physics, random):
  randomizers.randomize_limited_and_rotational_joints(physics, random)


def _ball_in_cup(physics, random):
  physics.named.data.qpos['ball_x'] = random.uniform(-.2, .2)
  physics.named.data.qpos['ball_z'] = random.uniform(.2, .5)


def main(_):
  for domain, task, draw in (('finger', 'spin', _finger), ('ball_in_cup', 'catch', _ball_in_cup)):
    physics = suite.load(domain, task, task_kwargs={'random': 0}).physics
    random = np.random.RandomState(0)
    free = 0
    for _ in range(_DRAWS.value):
      with physics.reset_context():  # Calls after_reset on exit, as dm_control's own check does.
        draw(physics, random)
      free += int(physics.data.ncon == 0)
    fraction = free / _DRAWS.value
    print(f'{domain}-{task}: {fraction:.4f} of {_DRAWS.value} draws contact-free; '
          f'P(1000 draws with contact) = {(1 - fraction) ** 1000:.3g}')


if __name__ == '__main__':
  app.run(main)
