"""The chunked flow policy as pure functions: backbone B(obs, task) -> latent, action expert v(x, tau | latent).

Params are a dict {"backbone", "expert", "pool"}. "pool" is Evo-1's terminal pooling + head
(LayerNorm, flatten the H tokens, one Linear to the width, an MLP to H x A velocities); ACNet
training moves it, with the adapter, into the trainable pytree (see acnet_jax.acnet.split).

Shapes (unbatched): obs (O,), task () int or (text_dim,), latent (T, W), x (H, A), tau () or (H,),
residuals (L, W) added to the hidden state entering each block (zeros = base policy).
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from acnet_jax import nn
from acnet_jax.config import ModelConfig


def init_block(key, cfg: ModelConfig) -> dict:
    k1, k2, k3 = jax.random.split(key, 3)
    w = cfg.width
    p = {"ln_x": nn.layernorm_init(w), "xattn": nn.attention_init(k1, w),
         "ln_ff": nn.layernorm_init(w), "ff": nn.mlp_init(k2, [w, cfg.mlp_ratio * w, w])}
    if cfg.self_attention:
        p["ln_s"] = nn.layernorm_init(w)
        p["sattn"] = nn.attention_init(k3, w)
    return p


def init_pool(key, cfg: ModelConfig) -> dict:
    k1, k2 = jax.random.split(key)
    w, h = cfg.width, cfg.horizon
    return {"ln": nn.layernorm_init(w), "proj": nn.dense_init(k1, h * w, w),
            "head": nn.mlp_init(k2, [w, w, h * cfg.action_dim])}


def init(key, cfg: ModelConfig) -> dict:
    kb, kt, ke, kin, kblk, kp, kpos = jax.random.split(key, 7)
    w = cfg.width
    task = ({"text": nn.dense_init(kt, cfg.text_dim, w)} if cfg.text_dim
            else {"embed": jax.random.normal(kt, (cfg.num_tasks, w)) * 0.02})
    backbone = {"enc": nn.mlp_init(kb, [cfg.obs_dim, cfg.backbone_hidden, cfg.backbone_hidden,
                                        cfg.latent_tokens * w]),
                "task": task,
                "ln": nn.layernorm_init(w)}
    expert = {"in": nn.dense_init(kin, cfg.action_dim, w),
              "pos": jax.random.normal(kpos, (cfg.horizon, w)) * 0.02,
              "time": nn.mlp_init(ke, [w, w, w]),
              "blocks": nn.stack_trees([init_block(k, cfg) for k in jax.random.split(kblk, cfg.depth)])}
    return {"backbone": backbone, "expert": expert, "pool": init_pool(kp, cfg)}


@functools.partial(jax.jit, static_argnums=(1,))  # its own jaxpr node: tests count backbone calls
def encode(params: dict, cfg: ModelConfig, obs: jax.Array, task: jax.Array) -> jax.Array:
    """Backbone: flat state + task -> latent tokens (latent_tokens + 1, W). This is what gets cached."""
    bb = params["backbone"]
    if obs.shape[-1] != cfg.obs_dim:
        raise ValueError(f"observation has dimension {obs.shape[-1]}, model expects obs_dim={cfg.obs_dim}")
    toks = nn.mlp(bb["enc"], obs).reshape(cfg.latent_tokens, cfg.width)
    if cfg.text_dim:
        task_tok = nn.dense(bb["task"]["text"], task)
    else:
        task_tok = bb["task"]["embed"][task]
    return nn.layernorm(bb["ln"], jnp.concatenate([task_tok[None], toks], axis=0))


def pool_apply(pool: dict, cfg: ModelConfig, h: jax.Array) -> jax.Array:
    """Terminal pooling + head: (H, W) hidden -> (H, A) velocity, the whole chunk from one vector."""
    c = nn.dense(pool["proj"], nn.layernorm(pool["ln"], h).reshape(-1))
    return nn.mlp(pool["head"], jax.nn.gelu(c)).reshape(cfg.horizon, cfg.action_dim)


def _block(p: dict, cfg: ModelConfig, h: jax.Array, latent: jax.Array, temb: jax.Array) -> jax.Array:
    h = h + nn.attention(p["xattn"], nn.layernorm(p["ln_x"], h), latent, cfg.heads)
    if cfg.self_attention:
        hs = nn.layernorm(p["ln_s"], h)
        h = h + nn.attention(p["sattn"], hs, hs, cfg.heads)
    # Flow-time embedding enters before the FFN (Evo-1), per token so Training-time RTC can give
    # the prefix tau = 1 while the rest is still noisy.
    return h + nn.mlp(p["ff"], nn.layernorm(p["ln_ff"], h) + temb)


def hidden_states(params: dict, cfg: ModelConfig, latent: jax.Array, x: jax.Array, tau: jax.Array,
                  residuals: jax.Array | None = None, first_residual: int = 0) -> tuple[jax.Array, jax.Array]:
    """Run the L expert blocks. Returns (final hidden (H, W), per-block update norms (L,)).

    residuals (L, W) are added to each block's input; rows before the static `first_residual` must be zero.
    Those blocks then run as their own scan without a residual, so when only the residual is differentiated
    (ACNet stage 2) autodiff sees that they do not depend on it and the backward pass skips them.
    """
    if x.shape != (cfg.horizon, cfg.action_dim):
        raise ValueError(f"action chunk has shape {x.shape}, expected (H, action_dim) = "
                         f"({cfg.horizon}, {cfg.action_dim})")
    if not 0 <= first_residual < cfg.depth:
        raise ValueError(f"first_residual={first_residual} out of range for depth {cfg.depth}")
    ex = params["expert"]
    tau = jnp.broadcast_to(jnp.asarray(tau, jnp.float32), (cfg.horizon,))
    temb = nn.mlp(ex["time"], nn.sinusoidal(tau, cfg.width))
    h = nn.dense(ex["in"], x) + ex["pos"]

    def body(h, blk):
        p, r = blk
        h_in = h if r is None else h + r  # ACNet: h_l' = h_l + Z_l(c), broadcast over the H tokens
        h_out = _block(p, cfg, h_in, latent, temb)
        return h_out, jnp.sqrt(jnp.mean(jnp.sum((h_out - h_in) ** 2, -1)))

    if residuals is None:
        return jax.lax.scan(body, h, (ex["blocks"], None))
    k = first_residual
    head = jax.tree.map(lambda a: a[:k], ex["blocks"])
    tail = jax.tree.map(lambda a: a[k:], ex["blocks"])
    h, u_head = jax.lax.scan(body, h, (head, None))
    h, u_tail = jax.lax.scan(body, h, (tail, residuals[k:]))
    return h, jnp.concatenate([u_head, u_tail])


def velocity(params: dict, cfg: ModelConfig, latent: jax.Array, x: jax.Array, tau: jax.Array,
             residuals: jax.Array | None = None, first_residual: int = 0) -> jax.Array:
    h, _ = hidden_states(params, cfg, latent, x, tau, residuals, first_residual)
    return pool_apply(params["pool"], cfg, h)


def count_params(tree) -> int:
    return int(sum(x.size for x in jax.tree.leaves(tree)))
