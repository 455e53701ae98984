"""Minimal pure-function layers on dict pytrees.

Naming convention (the optimiser's weight-decay mask relies on it): dense kernels are "w", biases "b",
layer-norm parameters "scale"/"bias". Everything here is unbatched over the leading token axis or
works on any leading shape; batching is `vmap`'s job.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp


def dense_init(key, d_in: int, d_out: int, scale: float = 1.0) -> dict:
    # Lecun-normal fan-in init: keeps activations O(1) through deep residual stacks.
    w = jax.random.normal(key, (d_in, d_out), jnp.float32) * (scale / jnp.sqrt(d_in))
    return {"w": w, "b": jnp.zeros((d_out,), jnp.float32)}


def dense(p: dict, x: jax.Array) -> jax.Array:
    return x @ p["w"] + p["b"]


def zeros_dense_init(d_in: int, d_out: int) -> dict:
    return {"w": jnp.zeros((d_in, d_out), jnp.float32), "b": jnp.zeros((d_out,), jnp.float32)}


def layernorm_init(d: int) -> dict:
    return {"scale": jnp.ones((d,), jnp.float32), "bias": jnp.zeros((d,), jnp.float32)}


def layernorm(p: dict, x: jax.Array, eps: float = 1e-6) -> jax.Array:
    mu = x.mean(-1, keepdims=True)
    var = ((x - mu) ** 2).mean(-1, keepdims=True)
    return (x - mu) * jax.lax.rsqrt(var + eps) * p["scale"] + p["bias"]


def mlp_init(key, sizes: list[int]) -> dict:
    keys = jax.random.split(key, len(sizes) - 1)
    return {f"l{i}": dense_init(k, a, b) for i, (k, a, b) in enumerate(zip(keys, sizes[:-1], sizes[1:]))}


def mlp(p: dict, x: jax.Array, act=jax.nn.gelu) -> jax.Array:
    n = len(p)
    for i in range(n):
        x = dense(p[f"l{i}"], x)
        if i < n - 1:
            x = act(x)
    return x


def attention_init(key, width: int) -> dict:
    kq, kk, kv, ko = jax.random.split(key, 4)
    return {"q": dense_init(kq, width, width), "k": dense_init(kk, width, width),
            "v": dense_init(kv, width, width), "o": dense_init(ko, width, width)}


def attention(p: dict, x: jax.Array, ctx: jax.Array, heads: int) -> jax.Array:
    """Multi-head attention of queries x (N, W) over context ctx (M, W)."""
    n, w = x.shape
    dh = w // heads
    q = dense(p["q"], x).reshape(n, heads, dh)
    k = dense(p["k"], ctx).reshape(ctx.shape[0], heads, dh)
    v = dense(p["v"], ctx).reshape(ctx.shape[0], heads, dh)
    logits = jnp.einsum("nhd,mhd->hnm", q, k) / jnp.sqrt(dh).astype(x.dtype)
    out = jnp.einsum("hnm,mhd->nhd", jax.nn.softmax(logits, axis=-1), v).reshape(n, w)
    return dense(p["o"], out)


def sinusoidal(t: jax.Array, dim: int, max_period: float = 100.0) -> jax.Array:
    """Embedding of a flow time t in [0, 1] (any shape) -> t.shape + (dim,)."""
    half = dim // 2
    freqs = jnp.exp(-jnp.log(max_period) * jnp.arange(half, dtype=jnp.float32) / half)
    ang = (t[..., None] * 100.0) * freqs  # scale so that [0, 1] spans many periods
    return jnp.concatenate([jnp.sin(ang), jnp.cos(ang)], axis=-1)


def stack_trees(trees: list) -> dict:
    """Stack a list of identical pytrees along a new leading axis (for lax.scan over blocks)."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)
