"""Action ControlNet: the delay action as a zero-initialised residual into the frozen action expert.

    a~_delay = [a_0 .. a_{d-1}, p_d .. p_{H-1}]         (paper eq. 8; pad: learnable | zero | noise)
    c        = Pool(E_phi(a~_delay))                     (eq. 9; Pool is a trainable copy of the expert's)
    h_l'     = h_l + Z_l(c)   for l in S                 (eq. 10; Z_l starts at zero)

The policy's params split into a frozen pytree {"backbone", "expert"} and a trainable one
{"pool", "acnet"}: stage 2 differentiates only the trainable one.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from acnet_jax import model, nn
from acnet_jax.config import ACNetConfig, ModelConfig


def _enc_block_init(key, w: int, mlp_ratio: int) -> dict:
    k1, k2 = jax.random.split(key)
    return {"ln_s": nn.layernorm_init(w), "sattn": nn.attention_init(k1, w),
            "ln_ff": nn.layernorm_init(w), "ff": nn.mlp_init(k2, [w, mlp_ratio * w, w])}


def init(key, cfg: ModelConfig, acfg: ACNetConfig, pool: dict) -> dict:
    """ACNet params; its pooling starts as a copy of the expert's terminal pooling `pool`."""
    blocks = acfg.inject_blocks(cfg.depth)
    w = cfg.width
    if w % acfg.heads:
        raise ValueError(f"ACNetConfig.heads={acfg.heads} does not divide ModelConfig.width={w}")
    kin, kpos, kblk, kpad = jax.random.split(key, 4)
    return {
        "pad_tokens": jax.random.normal(kpad, (cfg.horizon, cfg.action_dim)) * 0.02,
        "in": nn.dense_init(kin, cfg.action_dim, w),
        "pos": jax.random.normal(kpos, (cfg.horizon, w)) * 0.02,
        "blocks": nn.stack_trees([_enc_block_init(k, w, cfg.mlp_ratio)
                                  for k in jax.random.split(kblk, acfg.depth)]),
        "pool": {"ln": jax.tree.map(jnp.array, pool["ln"]), "proj": jax.tree.map(jnp.array, pool["proj"])},
        # Zero init: the adapted policy equals the base policy until training moves Z.
        "zero": {"w": jnp.zeros((len(blocks), w, w)), "b": jnp.zeros((len(blocks), w))},
    }


def pad_delay_action(acnet: dict, acfg: ACNetConfig, delay_action: jax.Array, d: jax.Array,
                     key: jax.Array | None = None) -> jax.Array:
    """Keep rows < d of delay_action (H, A), fill the rest by the pad mode. d may be traced."""
    h, a = delay_action.shape
    if acfg.pad == "learnable":
        fill = acnet["pad_tokens"]
    elif acfg.pad == "zero":
        fill = jnp.zeros((h, a), delay_action.dtype)
    else:
        if key is None:
            raise ValueError("ACNetConfig.pad='noise' needs a PRNG key")
        fill = jax.random.uniform(key, (h, a), minval=-1.0, maxval=1.0)
    keep = (jnp.arange(h) < d)[:, None]
    return jnp.where(keep, delay_action, fill)


def condition(acnet: dict, cfg: ModelConfig, acfg: ACNetConfig, delay_action: jax.Array, d: jax.Array,
              key: jax.Array | None = None) -> jax.Array:
    """c_t: encode the padded delay action and pool it to one vector (W,)."""
    if delay_action.shape != (cfg.horizon, cfg.action_dim):
        raise ValueError(f"delay action has shape {delay_action.shape}, expected (H, action_dim) = "
                         f"({cfg.horizon}, {cfg.action_dim})")
    x = pad_delay_action(acnet, acfg, delay_action, d, key)
    h = nn.dense(acnet["in"], x) + acnet["pos"]

    def body(h, p):
        hs = nn.layernorm(p["ln_s"], h)
        h = h + nn.attention(p["sattn"], hs, hs, acfg.heads)
        return h + nn.mlp(p["ff"], nn.layernorm(p["ln_ff"], h)), None

    h, _ = jax.lax.scan(body, h, acnet["blocks"])
    pool = acnet["pool"]
    return nn.dense(pool["proj"], nn.layernorm(pool["ln"], h).reshape(-1))


def residuals(acnet: dict, cfg: ModelConfig, acfg: ACNetConfig, delay_action: jax.Array, d: jax.Array,
              key: jax.Array | None = None) -> jax.Array:
    """(L, W) residuals for model.velocity: Z_l(c) at the injected blocks, zeros elsewhere."""
    c = condition(acnet, cfg, acfg, delay_action, d, key)
    z = jnp.einsum("w,swv->sv", c, acnet["zero"]["w"]) + acnet["zero"]["b"]
    idx = jnp.array(acfg.inject_blocks(cfg.depth))
    return jnp.zeros((cfg.depth, cfg.width), z.dtype).at[idx].set(z)


def first_block(cfg: ModelConfig, acfg: ACNetConfig) -> int:
    """The first injected block: model.velocity's `first_residual` (the blocks before it need no backward)."""
    return acfg.inject_blocks(cfg.depth)[0]


def split(params: dict) -> tuple[dict, dict]:
    """Policy params -> (frozen {"backbone","expert"}, trainable-head {"pool"})."""
    return ({"backbone": params["backbone"], "expert": params["expert"]}, {"pool": params["pool"]})


def merge(frozen: dict, trainable: dict) -> dict:
    return {**frozen, **trainable}


def param_report(policy: dict, acnet: dict | None = None) -> dict:
    """The paper's Params column: counts and the share trained in ACNet stage 2."""
    frozen, head = split(policy)
    n_frozen, n_head = model.count_params(frozen), model.count_params(head)
    n_acnet = model.count_params(acnet) if acnet is not None else 0
    total = n_frozen + n_head + n_acnet
    return {"backbone": model.count_params(policy["backbone"]), "expert_blocks": model.count_params(policy["expert"]),
            "pool": n_head, "acnet": n_acnet, "total": total, "trainable": n_head + n_acnet,
            "trainable_pct": 100.0 * (n_head + n_acnet) / total}
