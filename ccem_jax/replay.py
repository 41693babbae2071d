"""Device-resident prioritised replay of whole episodes, as a pytree (see `make_replay`)."""
from __future__ import annotations

import chex
import flax.struct


@flax.struct.dataclass
class Batch:
  """One sampled batch of length-(H+1) slices, time-major.

  obs:     (H+1, B, *obs_shape)  uint8 (84, 84, 9) stacked frames, or float32 (D,) states
  action:  (H, B, A)   float32
  reward:  (H, B)      float32 extrinsic reward
  weights: (B,)        float32 importance weights of prioritised replay (max-normalised)
  indices: (B,)        int32 flat index of each slice start, for `update_priorities`
  """
  obs: chex.Array
  action: chex.Array
  reward: chex.Array
  weights: chex.Array
  indices: chex.Array
