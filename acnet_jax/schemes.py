"""Deployment schemes, one interface:

    scheme(params, latent, prev, d, key) -> new chunk (H, A)        (all in normalised action space)

`prev` is the chunk in hand shifted to the launch time (prev[:d] will run during inference, see
acnet_jax.schedule); `d` may be a traced int. `params` is {"policy": model params} plus "acnet" for
the ACNet schemes. Formulas: paper Sec. IV and the RTC Kinetix reference (REFERENCE.md §4).
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp

from acnet_jax import acnet as acnet_lib
from acnet_jax import flow, model
from acnet_jax.config import ACNetConfig, FlowConfig, ModelConfig

# naive_base24: naive on the epoch-24 base that ACNet and Training-time RTC start from (a diagnostic: it
# separates what the adapter adds from what the shorter base training costs; pipeline.Run.scheme_params).
SCHEMES = ("sync", "naive", "rtc", "rtc_hard", "bid", "training_rtc", "acnet", "acnet_rtc", "naive_base24")
Scheme = Callable[[dict, jax.Array, jax.Array, jax.Array, jax.Array], jax.Array]


@dataclasses.dataclass(frozen=True)
class SchemeConfig:
    beta: float = 5.0        # RTC guidance cap
    bid_samples: int = 16    # BID: N candidate chunks


def soft_mask(horizon: int, e: int, d) -> jax.Array:
    """RTC prefix weights W (H,): 1 on the committed d, exponential decay until H - e, then 0."""
    i = jnp.arange(horizon, dtype=jnp.float32)
    d = jnp.asarray(d, jnp.float32)
    w = jnp.clip((d - 1.0 - i) / (horizon - e - d + 1.0) + 1.0, 0.0, 1.0)
    decay = w * (jnp.exp(w) - 1.0) / (jnp.e - 1.0)
    return jnp.where(i < d, 1.0, jnp.where(i < horizon - e, decay, 0.0))


def hard_mask(horizon: int, d) -> jax.Array:
    return (jnp.arange(horizon) < d).astype(jnp.float32)


def guidance_weight(tau: jax.Array, beta: float) -> jax.Array:
    """min(beta, (1-t)/t * ((1-t)^2 + t^2) / (1-t)^2); equals beta at t = 0 (and near t = 1)."""
    t = jnp.clip(tau, 1e-6, 1.0 - 1e-6)
    w = (1.0 - t) / t * ((1.0 - t) ** 2 + t ** 2) / (1.0 - t) ** 2
    return jnp.minimum(beta, w)


def rtc_hook(y: jax.Array, weights: jax.Array, beta: float) -> flow.Hook:
    """Inpainting guidance toward y on the weighted prefix, VJP through the velocity network."""

    def hook(v_fn, x, tau):
        def x1_hat(x_):
            v_ = v_fn(x_, tau)
            return flow.denoised_estimate(x_, tau, v_), v_

        x1, vjp, v = jax.vjp(x1_hat, x, has_aux=True)
        err = (y - x1) * weights[:, None]
        (g,) = vjp(err)
        return x, v + guidance_weight(tau, beta) * g

    return hook


def prefix_hook(y: jax.Array, d) -> flow.Hook:
    """Training-time RTC: overwrite the prefix with y at flow time 1 before every Euler step."""

    def hook(v_fn, x, tau):
        prefix = jnp.arange(x.shape[0]) < d
        x = jnp.where(prefix[:, None], y, x)
        return x, v_fn(x, jnp.where(prefix, 1.0, tau))

    return hook


# The first chunk of an episode has no previous chunk: guided schemes start from their unguided sampler.
FIRST_CHUNK = {"rtc": "naive", "rtc_hard": "naive", "bid": "naive", "acnet_rtc": "acnet"}
# Schemes that are another's sampler run on other params (sync: naive at d = 0): one compiled branch serves both.
SAMPLER = {"sync": "naive", "naive_base24": "naive"}


def make_scheme(name: str, cfg: ModelConfig, fcfg: FlowConfig, e: int, acfg: ACNetConfig | None = None,
                scfg: SchemeConfig = SchemeConfig()) -> Scheme:
    if name not in SCHEMES:
        raise ValueError(f"unknown scheme {name!r}; choose from {', '.join(SCHEMES)}")
    if name.startswith("acnet") and acfg is None:
        raise ValueError(f"scheme {name!r} needs an ACNetConfig")
    sampler = SAMPLER.get(name, name)
    h, a, k = cfg.horizon, cfg.action_dim, fcfg.num_steps

    def noise(key):
        return flow.sample_noise(key, (h, a), fcfg)

    def v_base(params, latent, residuals=None):
        return lambda x, tau: model.velocity(params["policy"], cfg, latent, x, tau, residuals)

    def plain(params, latent, prev, d, key):
        return flow.euler_sample(v_base(params, latent), noise(key), k)

    def rtc(params, latent, prev, d, key, hard=False, residuals=None):
        w = hard_mask(h, d) if hard else soft_mask(h, e, d)
        return flow.euler_sample(v_base(params, latent, residuals), noise(key), k,
                                 rtc_hook(prev, w, scfg.beta))

    def bid(params, latent, prev, d, key):
        cands = jax.vmap(lambda kk: plain(params, latent, prev, d, kk))(jax.random.split(key, scfg.bid_samples))
        w = soft_mask(h, e, d)
        cost = jnp.sum(w * jnp.linalg.norm(cands - prev, axis=-1), -1)   # backward coherence
        return cands[jnp.argmin(cost)]

    def training_rtc(params, latent, prev, d, key):
        x = flow.euler_sample(v_base(params, latent), noise(key), k, prefix_hook(prev, d))
        return jnp.where((jnp.arange(h) < d)[:, None], prev, x)

    def acnet_res(params, prev, d, key):
        return acnet_lib.residuals(params["acnet"], cfg, acfg, prev, d, key)

    def acnet(params, latent, prev, d, key):
        kp, kn = jax.random.split(key)
        res = acnet_res(params, prev, d, kp)   # c_t once per chunk, reused by every Euler step
        return flow.euler_sample(v_base(params, latent, res), noise(kn), k)

    def acnet_rtc(params, latent, prev, d, key):
        kp, kn = jax.random.split(key)
        return rtc(params, latent, prev, d, kn, residuals=acnet_res(params, prev, d, kp))

    return {"naive": plain, "rtc": rtc, "rtc_hard": lambda *args: rtc(*args, hard=True), "bid": bid,
            "training_rtc": training_rtc, "acnet": acnet, "acnet_rtc": acnet_rtc}[sampler]
