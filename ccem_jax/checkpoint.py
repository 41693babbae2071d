"""orbax checkpoints of a whole run: every seed's RunState (params, optimiser, planner, replay, RNG) plus the
host counters and the config that made it.

Writes are atomic (orbax writes into a temporary folder and renames it when complete), so a kill during a write
leaves the previous checkpoint usable; `latest_step` never returns an unfinished one. A checkpoint that cannot
be read, or was written by another config, raises `CheckpointError` naming the folder.
"""
from __future__ import annotations

import dataclasses
import os
from typing import Any, Optional

import jax
import orbax.checkpoint as ocp

from ccem_jax.config import Config

# Fields that may differ between a run and its resumption (they change neither the state nor its shapes
# nor the numbers; env_steps does change shapes: it bounds the replay capacity).
RESUMABLE_FIELDS = ('eval_episodes', 'seed_update')


class CheckpointError(RuntimeError):
  """A checkpoint that is unreadable or incompatible with the current config."""


class Checkpointer:
  """Saves and restores `(run_states, meta)` under `<workdir>/checkpoints/<chunk>`."""

  def __init__(self, workdir: str, *, max_to_keep: int = 1):
    self.directory = os.path.abspath(os.path.join(workdir, 'checkpoints'))
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True,
                                           enable_async_checkpointing=False)
    self._manager = ocp.CheckpointManager(self.directory, options=options,
                                          item_names=('state', 'meta'))

  def latest_step(self) -> Optional[int]:
    return self._manager.latest_step()

  def path(self, step: int) -> str:
    return os.path.join(self.directory, str(step))

  def save(self, step: int, state: Any, meta: dict) -> None:
    self._manager.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(state),
                                                     meta=ocp.args.JsonSave(meta)))
    self._manager.wait_until_finished()

  def restore_meta(self, step: int) -> dict:
    """The JSON saved beside the state (counters and the run's config)."""
    try:
      return self._manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))['meta']
    except Exception as e:  # orbax raises many types; all mean the same to the user.
      raise CheckpointError(f'unreadable checkpoint {self.path(step)}: {type(e).__name__}: {e}') from e

  def restore(self, step: int, target: Any, config: Config) -> tuple[Any, dict]:
    """Restores into the structure, shapes, dtypes and shardings of `target`."""
    path = self.path(step)
    meta = self.restore_meta(step)
    check_compatible(meta.get('config', {}), config, path)
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, target)
    try:
      restored = self._manager.restore(
          step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract)))['state']
    except Exception as e:
      raise CheckpointError(f'unreadable or incompatible checkpoint {path}: {type(e).__name__}: '
                            f'{str(e).splitlines()[0] if str(e) else ""}') from e
    return restored, meta

  def close(self) -> None:
    self._manager.close()


def config_dict(config: Config) -> dict:
  return dataclasses.asdict(config)


def check_compatible(saved: dict, config: Config, path: str) -> None:
  """Raises CheckpointError if `saved` (a config dict) differs from `config` outside RESUMABLE_FIELDS."""
  current = config_dict(config)
  for name, value in current.items():
    if name in RESUMABLE_FIELDS:
      continue
    if name not in saved or saved[name] != value:
      raise CheckpointError(f'incompatible checkpoint {path}: it was written with {name}='
                            f'{saved.get(name, "<missing>")!r}, this run has {name}={value!r}')
