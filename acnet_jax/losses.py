"""The three training objectives, batched. Flow convention from acnet_jax.flow (data at tau = 1).

- base:          flow matching on the whole chunk.
- acnet:         frozen backbone latent computed once per sample, reused for K sampled delays (vmap over K);
                 the delay action is the first d actions of the target chunk; optional boundary term (eq. 7).
- training_rtc:  per-token flow time, prefix (i < d) given clean at tau = 1, loss on the rest only.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from acnet_jax import acnet as acnet_lib
from acnet_jax import flow, model
from acnet_jax.config import ACNetConfig, DelayDist, FlowConfig, ModelConfig
from acnet_jax.data import ChunkDataset


def sample_delay(key: jax.Array, shape: tuple, dist: DelayDist) -> jax.Array:
    """d in 0..d_max, uniform or with p(d) proportional to exp(-d)."""
    if dist.kind == "uniform":
        return jax.random.randint(key, shape, 0, dist.d_max + 1)
    logits = -jnp.arange(dist.d_max + 1, dtype=jnp.float32)
    return jax.random.categorical(key, logits, shape=shape)


def _masked_mse(v: jax.Array, target: jax.Array, mask: jax.Array) -> jax.Array:
    """Mean over valid tokens of the squared error summed over action dims."""
    err = jnp.sum((v - target) ** 2, -1)
    return jnp.sum(err * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def _noisy(key, x0, fcfg: FlowConfig, lead: tuple):
    kt, kz = jax.random.split(key)
    tau = flow.sample_tau(kt, lead, fcfg)
    z = flow.sample_noise(kz, lead + x0.shape[-2:], fcfg)
    return tau, z


def base_loss(params: dict, cfg: ModelConfig, fcfg: FlowConfig, batch: ChunkDataset, key) -> tuple:
    b = batch.obs.shape[0]
    latent = jax.vmap(model.encode, (None, None, 0, 0))(params, cfg, batch.obs, batch.task)
    tau, z = _noisy(key, batch.chunks, fcfg, (b,))
    x = jax.vmap(flow.interpolate)(batch.chunks, z, tau)
    v = jax.vmap(model.velocity, (None, None, 0, 0, 0))(params, cfg, latent, x, tau)
    loss = _masked_mse(v, flow.target_velocity(batch.chunks, z), batch.mask)
    return loss, {"loss": loss}


def acnet_loss(trainable: dict, frozen: dict, cfg: ModelConfig, acfg: ACNetConfig, fcfg: FlowConfig,
               dist: DelayDist, num_delays: int, boundary_weight: float, batch: ChunkDataset, key) -> tuple:
    """trainable = {"pool", "acnet"}; gradients flow only into it."""
    b, k = batch.obs.shape[0], num_delays
    kd, kn, kp = jax.random.split(key, 3)
    latent = jax.vmap(model.encode, (None, None, 0, 0))(frozen, cfg, batch.obs, batch.task)  # once per sample
    d = sample_delay(kd, (b, k), dist)
    tau, z = _noisy(kn, batch.chunks, fcfg, (b, k))
    pad_keys = jax.random.split(kp, (b, k))
    params = acnet_lib.merge(frozen, {"pool": trainable["pool"]})

    def one(lat, x0, d, tau, z, pk):  # one (sample, delay) pair; lat is shared across the K delays
        res = acnet_lib.residuals(trainable["acnet"], cfg, acfg, x0, d, pk)
        x = flow.interpolate(x0, z, tau)
        # first_residual: the frozen blocks before the injection get no backward pass (~2x faster at K=4)
        v = model.velocity(params, cfg, lat, x, tau, res, acnet_lib.first_block(cfg, acfg))
        x1_hat = flow.denoised_estimate(x, tau, v)
        # Boundary term (eq. 7): first executable action vs the last action executed during the delay.
        jump = jnp.sum((x1_hat[d] - x0[jnp.maximum(d - 1, 0)]) ** 2) * (d > 0)
        return v, jump

    over_k = jax.vmap(one, (None, None, 0, 0, 0, 0))
    v, jump = jax.vmap(over_k)(latent, batch.chunks, d, tau, z, pad_keys)
    target = flow.target_velocity(batch.chunks[:, None], z)
    mask = jnp.broadcast_to(batch.mask[:, None], v.shape[:3])                    # (B, K, H)
    fm = _masked_mse(v, target, mask)
    bd = jnp.mean(jump)
    loss = fm + boundary_weight * bd
    # A diagnostic, not trained on: the loss on the executable tokens (i >= d) alone. fm also covers the delay
    # prefix, which the adapter sees and learns to copy, so fm overstates how well the rest is learnt.
    executable = mask & (jnp.arange(v.shape[2]) >= d[..., None])
    return loss, {"loss": loss, "fm": fm, "boundary": bd, "fm_exec": _masked_mse(v, target, executable)}


def training_rtc_loss(params: dict, cfg: ModelConfig, fcfg: FlowConfig, dist: DelayDist,
                      batch: ChunkDataset, key) -> tuple:
    b, h = batch.chunks.shape[:2]
    kd, kn = jax.random.split(key)
    latent = jax.vmap(model.encode, (None, None, 0, 0))(params, cfg, batch.obs, batch.task)
    d = sample_delay(kd, (b,), dist)
    tau, z = _noisy(kn, batch.chunks, fcfg, (b,))
    prefix = jnp.arange(h)[None] < d[:, None]                     # (B, H)
    tau_tok = jnp.where(prefix, 1.0, tau[:, None])                # the executed prefix is clean: tau = 1
    x = jax.vmap(flow.interpolate)(batch.chunks, z, tau_tok)      # = x0 on the prefix
    v = jax.vmap(model.velocity, (None, None, 0, 0, 0))(params, cfg, latent, x, tau_tok)
    loss = _masked_mse(v, flow.target_velocity(batch.chunks, z), batch.mask & ~prefix)
    return loss, {"loss": loss}
