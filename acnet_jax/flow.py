"""Flow matching: the project's one convention for flow time.

    data at tau = 1, noise at tau = 0:   x_tau = (1 - tau) * z + tau * x0,   velocity target  x0 - z.

Sampling integrates dx/dtau = v(x, tau) from tau = 0 (noise) to tau = 1 (data) with K Euler steps.
A per-step hook lets deployment schemes change the state or the velocity (RTC guidance, the
Training-time RTC prefix overwrite) without a second copy of the sampler.
"""
from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from acnet_jax.config import FlowConfig

VelocityFn = Callable[[jax.Array, jax.Array], jax.Array]  # (x (H, A), tau scalar or (H,)) -> v (H, A)
# hook(v_fn, x, tau) -> (x_used, v): called once per Euler step, before the update x <- x_used + dt * v.
Hook = Callable[[VelocityFn, jax.Array, jax.Array], tuple[jax.Array, jax.Array]]


def sample_tau(key: jax.Array, shape: tuple, cfg: FlowConfig) -> jax.Array:
    if cfg.tau_dist == "beta":
        return jax.random.beta(key, 2.0, 2.0, shape)
    return jax.random.uniform(key, shape)


def sample_noise(key: jax.Array, shape: tuple, cfg: FlowConfig) -> jax.Array:
    if cfg.noise == "uniform":
        return jax.random.uniform(key, shape, minval=-1.0, maxval=1.0)
    return jax.random.normal(key, shape)


def _per_token(tau: jax.Array, x: jax.Array) -> jax.Array:
    """Broadcast a scalar or per-token (H,) flow time against x (H, A)."""
    tau = jnp.asarray(tau, x.dtype)
    return tau[..., None] if tau.ndim == x.ndim - 1 else tau


def interpolate(x0: jax.Array, z: jax.Array, tau: jax.Array) -> jax.Array:
    t = _per_token(tau, x0)
    return (1.0 - t) * z + t * x0


def target_velocity(x0: jax.Array, z: jax.Array) -> jax.Array:
    return x0 - z


def denoised_estimate(x: jax.Array, tau: jax.Array, v: jax.Array) -> jax.Array:
    """One-step estimate of the data point: x1_hat = x + (1 - tau) v."""
    return x + (1.0 - _per_token(tau, x)) * v


def default_hook(v_fn: VelocityFn, x: jax.Array, tau: jax.Array) -> tuple[jax.Array, jax.Array]:
    return x, v_fn(x, tau)


def euler_sample(v_fn: VelocityFn, z: jax.Array, num_steps: int, hook: Hook = default_hook) -> jax.Array:
    """Integrate from noise z at tau = 0 to tau = 1 with `num_steps` Euler steps (one lax.scan)."""
    dt = 1.0 / num_steps

    def step(x, k):
        tau = k.astype(x.dtype) * dt
        x, v = hook(v_fn, x, tau)
        return x + dt * v, None

    x, _ = jax.lax.scan(step, z, jnp.arange(num_steps))
    return x
