"""GPU: seconds per vmapped policy-training step at the Kinetix shapes (12 levels, batch 512, width 128,
depth 8) under each matmul precision, base (stage 1) and ACNet (K = 4). Random data: timing only.
    python3 experiments/gpu/policy_step_bench.py
"""
import time

import jax
import jax.numpy as jnp

from acnet_jax import acnet as acnet_lib
from acnet_jax import data, model, optim, train
from acnet_jax.config import ACNetConfig, DelayDist, FlowConfig, ModelConfig, TrainConfig

L, B, STEPS = 12, 512, 20
cfg = ModelConfig(obs_dim=679, action_dim=6, horizon=8, width=128, depth=8, heads=4, latent_tokens=4,
                  backbone_hidden=256)
fcfg, acfg = FlowConfig(num_steps=5), ACNetConfig()
tc = TrainConfig(batch_size=B, num_delays=4, acnet_delays=DelayDist("uniform", 4))
k = jax.random.key(0)
ds = data.ChunkDataset(obs=jax.random.normal(k, (L, B * STEPS, 679)), task=jnp.zeros((L, B * STEPS), jnp.int32),
                       chunks=jax.random.uniform(k, (L, B * STEPS, 8, 6), minval=-1, maxval=1),
                       mask=jnp.ones((L, B * STEPS, 8), bool))
params = jax.vmap(lambda kk: model.init(kk, cfg))(jax.random.split(k, L))
frozen, head = acnet_lib.split(params)
tr = {"pool": head["pool"], "acnet": jax.vmap(lambda kk, p: acnet_lib.init(kk, cfg, acfg, p))(
    jax.random.split(k, L), head["pool"])}
ocfg = train.optim_config(tc)
loss_base = train.base_loss_fn(cfg, fcfg)
loss_acn = train.acnet_loss_fn(cfg, acfg, fcfg, tc)
for prec in ("default", "bfloat16"):
    for name, lf, t, fr in (("base", loss_base, params, {}), ("acnet_K4", loss_acn, tr, frozen)):
        with jax.default_matmul_precision(prec):
            ep = jax.jit(jax.vmap(train.make_epoch(lf, ocfg, B)))
            opt = jax.vmap(optim.init)(t)
            t0 = time.perf_counter()
            out = jax.block_until_ready(ep(t, opt, fr, ds, jax.random.split(k, L)))
            comp = time.perf_counter() - t0
            t0 = time.perf_counter()
            out = jax.block_until_ready(ep(t, opt, fr, ds, jax.random.split(k, L)))
            el = (time.perf_counter() - t0) / STEPS
        print(f"{prec:>14} {name:>9}: {1 / el:6.1f} vmapped steps/s ({el * 1e3:.1f} ms; first call {comp:.0f}s) "
              f"loss {float(out[2]['loss'].mean()):.4f}", flush=True)
