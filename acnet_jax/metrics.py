"""Smoothness metrics on executed action sequences."""
from __future__ import annotations

import jax.numpy as jnp


def jerk(actions, dims=(0, 1, 2)):
    """Paper's J_t = 1/|dims| * sum_q |a_{t+2}^q - 2 a_{t+1}^q + a_t^q| over translational dims; (..., T-2)."""
    a = actions[..., jnp.array(dims)]
    return jnp.mean(jnp.abs(a[..., 2:, :] - 2.0 * a[..., 1:-1, :] + a[..., :-2, :]), -1)


def masked_mean(x, mask):
    return jnp.sum(x * mask, -1) / jnp.maximum(jnp.sum(mask, -1), 1)
