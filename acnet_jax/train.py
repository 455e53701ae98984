"""Training stages as jitted pure epochs (a lax.scan over minibatches), driven by a short Python loop over
epochs that prints progress.

Equal training exposure, as the paper: the base policy trains `base_epochs`; from that checkpoint three
variants each get `extra_epochs` more: the base itself (policy for naive / RTC / BID / sync), Training-time
RTC (the full model, delay-conditioned) and ACNet (backbone + expert frozen; adapter + pooling trained).
"""
from __future__ import annotations

import functools
import time
from typing import Callable

import jax
import jax.numpy as jnp

from acnet_jax import acnet as acnet_lib
from acnet_jax import data, losses, model, optim
from acnet_jax.config import ACNetConfig, FlowConfig, ModelConfig, TrainConfig

LossFn = Callable  # (trainable, frozen, batch, key) -> (loss, metrics)


def optim_config(tcfg: TrainConfig) -> optim.OptimConfig:
    # Constant lr after warm-up: "8 more epochs of the same" then continues without a schedule restart.
    return optim.OptimConfig(lr=tcfg.lr, weight_decay=tcfg.weight_decay, clip_norm=1.0,
                             warmup_steps=tcfg.warmup_steps, schedule="constant")


def make_epoch(loss_fn: LossFn, ocfg: optim.OptimConfig, batch_size: int):
    """epoch(trainable, opt_state, frozen, ds, key) -> (trainable, opt_state, mean metrics); one jit."""

    @jax.jit
    def epoch(trainable, opt_state, frozen, ds: data.ChunkDataset, key):
        kperm, kstep = jax.random.split(key)
        # The batches of data.shuffled_batches (same permutation), gathered step by step instead of as one
        # shuffled copy of the whole dataset: a large dataset then needs no second copy in memory.
        n = ds.obs.shape[0]
        if n < batch_size:
            raise ValueError(f"dataset of {n} chunks is smaller than batch_size={batch_size}")
        nb = n // batch_size
        idx = jax.random.permutation(kperm, n)[: nb * batch_size].reshape(nb, batch_size)
        keys = jax.random.split(kstep, idx.shape[0])

        def step(carry, xs):
            trainable, opt_state = carry
            i, k = xs
            batch = jax.tree.map(lambda x: x[i], ds)
            (_, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(trainable, frozen, batch, k)
            trainable, opt_state, info = optim.update(ocfg, grads, opt_state, trainable)
            return (trainable, opt_state), {**metrics, "grad_norm": info["grad_norm"]}

        (trainable, opt_state), ms = jax.lax.scan(step, (trainable, opt_state), (idx, keys))
        return trainable, opt_state, jax.tree.map(jnp.mean, ms)

    return epoch


def base_loss_fn(cfg: ModelConfig, fcfg: FlowConfig) -> LossFn:
    return lambda params, frozen, batch, key: losses.base_loss(params, cfg, fcfg, batch, key)


def training_rtc_loss_fn(cfg: ModelConfig, fcfg: FlowConfig, tcfg: TrainConfig) -> LossFn:
    return lambda params, frozen, batch, key: losses.training_rtc_loss(params, cfg, fcfg, tcfg.rtc_delays,
                                                                       batch, key)


def acnet_loss_fn(cfg: ModelConfig, acfg: ACNetConfig, fcfg: FlowConfig, tcfg: TrainConfig) -> LossFn:
    return functools.partial(_acnet_loss, cfg=cfg, acfg=acfg, fcfg=fcfg, tcfg=tcfg)


def _acnet_loss(trainable, frozen, batch, key, *, cfg, acfg, fcfg, tcfg):
    return losses.acnet_loss(trainable, frozen, cfg, acfg, fcfg, tcfg.acnet_delays, tcfg.num_delays,
                             tcfg.boundary_weight, batch, key)


def run_epochs(name: str, epoch_fn, trainable, opt_state, frozen, ds, key, epochs: int,
               batch_size: int, log: Callable[[str], None] = print, steps_per_epoch: int | None = None,
               after_epoch: Callable[[int], None] | None = None):
    """Python loop over epochs only (each epoch is one compiled scan); prints rate and ETA.

    `steps_per_epoch` (for the rate) defaults to ds.size // batch_size; pass it when ds is stacked.
    after_epoch(i) is called after epoch i (from 0) has finished and been logged.
    """
    steps_per_epoch = steps_per_epoch or ds.size // batch_size
    history, t0 = [], time.perf_counter()
    for ep in range(epochs):
        key, k = jax.random.split(key)
        trainable, opt_state, m = epoch_fn(trainable, opt_state, frozen, ds, k)
        m = {k_: float(v) for k_, v in m.items()}
        history.append(m)
        el = time.perf_counter() - t0
        rate = (ep + 1) * steps_per_epoch / el
        eta = (epochs - ep - 1) * steps_per_epoch / rate
        exe = f" (executable tokens {m['fm_exec']:.4f})" if "fm_exec" in m else ""  # ACNet: losses.acnet_loss
        log(f"[{name}] epoch {ep + 1}/{epochs}  loss {m['loss']:.4f}{exe}  {rate:.1f} steps/s  ETA {eta:.0f}s")
        if after_epoch is not None:
            after_epoch(ep)
    return trainable, opt_state, history


def stage_base(ds, cfg: ModelConfig, fcfg: FlowConfig, tcfg: TrainConfig, key, epochs: int,
               params=None, opt=None, log=print, name="base"):
    """Stage 1 (or its continuation, when params/opt are given): flow matching on the whole chunk."""
    kinit, krun = jax.random.split(key)
    if params is None:
        params = model.init(kinit, cfg)
        opt = optim.init(params)
    ep = make_epoch(base_loss_fn(cfg, fcfg), optim_config(tcfg), tcfg.batch_size)
    return run_epochs(name, ep, params, opt, {}, ds, krun, epochs, tcfg.batch_size, log)


def stage_training_rtc(ds, base: dict, cfg, fcfg, tcfg: TrainConfig, key, log=print):
    """Training-time RTC: the whole model fine-tuned with per-token time and a clean prefix."""
    ep = make_epoch(training_rtc_loss_fn(cfg, fcfg, tcfg), optim_config(tcfg), tcfg.batch_size)
    params, _, hist = run_epochs("training_rtc", ep, base, optim.init(base), {}, ds, key,
                                 tcfg.extra_epochs, tcfg.batch_size, log)
    return params, hist


def stage_acnet(ds, base: dict, cfg, acfg: ACNetConfig, fcfg, tcfg: TrainConfig, key, log=print):
    """ACNet stage 2: returns (frozen, trainable {"pool", "acnet"}, history); frozen is never differentiated."""
    kinit, krun = jax.random.split(key)
    frozen, head = acnet_lib.split(base)
    trainable = {"pool": head["pool"], "acnet": acnet_lib.init(kinit, cfg, acfg, head["pool"])}
    ep = make_epoch(acnet_loss_fn(cfg, acfg, fcfg, tcfg), optim_config(tcfg), tcfg.batch_size)
    trainable, _, hist = run_epochs("acnet", ep, trainable, optim.init(trainable), frozen, ds, krun,
                                    tcfg.extra_epochs, tcfg.batch_size, log)
    return frozen, trainable, hist


def main(argv=None) -> None:
    """`make train`: every stage on a preset (default: the embedded testbed), resumable."""
    import argparse
    import json

    from acnet_jax import pipeline, presets
    from envs.registry import scripted_demos

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("--preset", default="testbed", choices=sorted(presets.PRESETS))
    ap.add_argument("--run-dir", default=None, help="checkpoints go here (default runs/<preset>)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--force", action="store_true", help="retrain every stage")
    args = ap.parse_args(argv)
    p = presets.get(args.preset)
    env = presets.make_env(p)
    summary = pipeline.train_run(p, env, args.run_dir or f"runs/{args.preset}", scripted_demos,
                                 seed=args.seed, force=args.force)
    print(json.dumps({"params": summary["params"], "timings_s": summary["timings_s"]}, indent=2))


if __name__ == "__main__":
    main()
