"""The one environment protocol every benchmark implements.

An environment is an object with static fields and two pure, unbatched functions:

    reset(key)                 -> TimeStep
    step(state, action, key)   -> TimeStep

`vmap` batches them; the asynchronous rollout (`acnet_jax.rollout`) runs them inside `lax.scan`.
An environment never auto-resets: after `done` it keeps returning `done=True` and the same `success`,
so "success at the first episode end" is simply the final `success`.
"""
from __future__ import annotations

from typing import Any, Protocol

import jax
from flax import struct


@struct.dataclass
class TimeStep:
    state: Any          # environment-specific pytree
    obs: jax.Array      # (obs_dim,) float32
    done: jax.Array     # () bool: the (first) episode has ended, by success, failure or time-out
    success: jax.Array  # () bool: goal reached at that end (False while running or on time-out)
    t: jax.Array        # () int32: env steps taken so far


class Env(Protocol):
    name: str
    obs_dim: int
    action_dim: int
    max_steps: int
    translational_dims: tuple[int, ...]  # action dims used for jerk (x, y[, z])

    def reset(self, key: jax.Array) -> TimeStep: ...

    def step(self, state: Any, action: jax.Array, key: jax.Array) -> TimeStep: ...
