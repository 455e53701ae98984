"""Hand-rolled AdamW with global-norm clipping and a warm-up + cosine/constant schedule.

Written without optax on purpose (project rule). Everything is a pure function over
arbitrary pytrees (our params are nested dicts), so `update` can sit inside a jitted
train step.

Learning-rate schedule (s = number of updates already applied, i.e. `state.step`):
  warm-up   s < W:  lr * (s + 1) / W        -> the first update uses lr / W, not 0
                                              (a zero-lr first step would be wasted),
                                              and step W-1 reaches the full lr.
  cosine    s >= W: min_lr + (lr - min_lr) * 0.5 * (1 + cos(pi * (s - W) / (T - W))),
                    clamped to min_lr = min_lr_ratio * lr for s >= T (T = total_steps).
  constant  s >= W: lr.
With W = 0 there is no warm-up.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp

_SCHEDULES = ("cosine", "constant")


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    lr: float = 3e-4
    b1: float = 0.9
    b2: float = 0.999
    eps: float = 1e-8
    weight_decay: float = 1e-2
    clip_norm: float | None = 1.0  # global-norm clipping; None = off
    warmup_steps: int = 100
    schedule: str = "cosine"  # "cosine" | "constant" (after linear warm-up)
    total_steps: int = 10_000  # end of the cosine decay
    min_lr_ratio: float = 0.0  # cosine floor as a fraction of lr

    def __post_init__(self):
        def finite(name):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"OptimConfig.{name} must be a finite number, got {v!r}")
            return v

        if finite("lr") < 0:
            raise ValueError(f"OptimConfig.lr must be >= 0, got {self.lr!r}")
        for name in ("b1", "b2"):
            if not 0.0 <= finite(name) < 1.0:
                raise ValueError(f"OptimConfig.{name} must be in [0, 1), got {getattr(self, name)!r}")
        if finite("eps") <= 0:
            raise ValueError(f"OptimConfig.eps must be > 0, got {self.eps!r}")
        if finite("weight_decay") < 0:
            raise ValueError(f"OptimConfig.weight_decay must be >= 0, got {self.weight_decay!r}")
        if self.clip_norm is not None and (finite("clip_norm") <= 0):
            raise ValueError(f"OptimConfig.clip_norm must be > 0 or None, got {self.clip_norm!r}")
        for name in ("warmup_steps", "total_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"OptimConfig.{name} must be an int >= 0, got {v!r}")
        if self.schedule not in _SCHEDULES:
            raise ValueError(f"OptimConfig.schedule must be one of {_SCHEDULES}, got {self.schedule!r}")
        if self.schedule == "cosine" and self.total_steps <= self.warmup_steps:
            raise ValueError(
                f"OptimConfig.total_steps={self.total_steps!r} must exceed "
                f"warmup_steps={self.warmup_steps!r} for the cosine schedule"
            )
        if not 0.0 <= finite("min_lr_ratio") <= 1.0:
            raise ValueError(f"OptimConfig.min_lr_ratio must be in [0, 1], got {self.min_lr_ratio!r}")


class AdamState(flax.struct.PyTreeNode):
    step: jax.Array  # int32 scalar: number of updates applied so far
    mu: Any  # first moment, same structure/dtypes as params
    nu: Any  # second moment


def init(params) -> AdamState:
    zeros = lambda p: jnp.zeros_like(p)
    return AdamState(
        step=jnp.zeros((), jnp.int32),
        mu=jax.tree.map(zeros, params),
        nu=jax.tree.map(zeros, params),
    )


def learning_rate(cfg: OptimConfig, step) -> jax.Array:
    """Schedule value for `step` updates already applied (see module docstring). Traceable."""
    s = jnp.asarray(step, jnp.float32)
    warm = jnp.minimum(1.0, (s + 1.0) / cfg.warmup_steps) if cfg.warmup_steps > 0 else 1.0
    if cfg.schedule == "constant":
        decay = 1.0
    else:
        progress = jnp.clip((s - cfg.warmup_steps) / (cfg.total_steps - cfg.warmup_steps), 0.0, 1.0)
        cos = 0.5 * (1.0 + jnp.cos(jnp.pi * progress))
        decay = cfg.min_lr_ratio + (1.0 - cfg.min_lr_ratio) * cos
    return jnp.asarray(cfg.lr * warm * decay, jnp.float32)


def _acc_dtype(x):
    # Sum squares in at least float32 so bf16/f16 grads don't overflow or lose the norm.
    return jnp.promote_types(jnp.result_type(x), jnp.float32)


def global_norm(tree) -> jax.Array:
    leaves = jax.tree.leaves(tree)
    if not leaves:
        return jnp.zeros((), jnp.float32)
    sq = [jnp.sum(jnp.square(jnp.asarray(x).astype(_acc_dtype(x)))) for x in leaves]
    return jnp.sqrt(sum(sq))


def clip_by_global_norm(tree, max_norm):
    """Scale `tree` so its global norm is at most `max_norm`. Returns (clipped, pre-clip norm)."""
    norm = global_norm(tree)
    # max_norm / max(norm, max_norm) is exactly 1 below the threshold and never divides by 0.
    scale = max_norm / jnp.maximum(norm, max_norm)
    clipped = jax.tree.map(lambda g: (g * scale).astype(jnp.result_type(g)), tree)
    return clipped, norm


def _is_kernel(path, leaf) -> bool:
    last = path[-1] if path else None
    return isinstance(last, jax.tree_util.DictKey) and last.key == "w" and jnp.ndim(leaf) >= 2


def decay_mask(params):
    """True only for dense kernels: dict key "w" with ndim >= 2. Everything else is not decayed."""
    return jax.tree_util.tree_map_with_path(_is_kernel, params)


def update(cfg: OptimConfig, grads, state: AdamState, params, mask=None):
    """One AdamW step. Returns (new_params, new_state, {"lr", "grad_norm" (pre-clip)})."""
    if mask is None:
        mask = decay_mask(params)
    if cfg.clip_norm is not None:
        grads, grad_norm = clip_by_global_norm(grads, cfg.clip_norm)
    else:
        grad_norm = global_norm(grads)

    lr = learning_rate(cfg, state.step)
    t = (state.step + 1).astype(jnp.float32)
    bc1 = 1.0 - cfg.b1**t
    bc2 = 1.0 - cfg.b2**t

    mu = jax.tree.map(lambda m, g: cfg.b1 * m + (1.0 - cfg.b1) * g, state.mu, grads)
    nu = jax.tree.map(lambda v, g: cfg.b2 * v + (1.0 - cfg.b2) * jnp.square(g), state.nu, grads)

    def step_leaf(p, m, v, decay):
        delta = (m / bc1) / (jnp.sqrt(v / bc2) + cfg.eps)
        # Decoupled decay on the pre-update params; mask may be python bools or (traced) arrays.
        if isinstance(decay, bool):
            if decay and cfg.weight_decay:
                delta = delta + cfg.weight_decay * p
        elif cfg.weight_decay:
            delta = delta + cfg.weight_decay * jnp.asarray(decay, jnp.float32) * p
        return (p - lr * delta).astype(jnp.result_type(p))

    new_params = jax.tree.map(step_leaf, params, mu, nu, mask)
    new_state = AdamState(step=state.step + 1, mu=mu, nu=nu)
    return new_params, new_state, {"lr": lr, "grad_norm": grad_norm}
