"""Asynchronous chunk schedule (paper Sec. III): H = d + e + r.

A chunk is launched every e steps from the current observation and becomes available d steps later; in
the meantime the previous chunk's indices e .. e+d-1 are executed. Each chunk is executed at its indices
d .. d+e-1. The chunk in hand is kept *shifted to the current launch time*: `prev[i]` is the action planned
for step t + i, so the delay action is prev[:d] and, per cycle of e steps,

    executed = concat(prev[:d], new[d:e]);   prev <- concat(new[e:], last action repeated)

(the last action, not zeros, pads the tail). The first chunk is a plain sample from the reset observation.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp


def validate(horizon: int, e: int, d: int) -> None:
    """Reject impossible (H, e, d) with a message naming the bad value."""
    if e < 1:
        raise ValueError(f"relaunch interval e must be >= 1, got e={e}")
    if d < 0:
        raise ValueError(f"delay d must be >= 0, got d={d}")
    if d + e > horizon:
        raise ValueError(f"d + e > H: d={d} + e={e} = {d + e} exceeds the chunk horizon H={horizon}")
    if d > e:
        # The next launch would come before this chunk arrives: inferences would overlap.
        raise ValueError(f"d > e: delay d={d} is longer than the relaunch interval e={e}")


def executed_segment(prev: jax.Array, new: jax.Array, d: jax.Array, e: int) -> jax.Array:
    """Actions run during one cycle (e, A): prev's first d (already committed), then the new chunk's."""
    i = jnp.arange(e)[:, None]
    return jnp.where(i < d, prev[:e], new[:e])


def shift(new: jax.Array, e: int) -> jax.Array:
    """The new chunk seen from the next launch time: drop e actions, pad with the last action."""
    h = new.shape[0]
    return jnp.concatenate([new[e:], jnp.repeat(new[h - 1:], e, axis=0)], axis=0)
