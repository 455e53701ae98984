"""Resumable train pipeline shared by every benchmark: demos -> chunk dataset -> base -> variants.

Each stage writes one checkpoint in the run directory and is skipped when that checkpoint exists with
the same config (delete it, or pass --force, to retrain). Checkpoints are not committed; the summary
JSON (losses, timings, parameter counts) is.
"""
from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import platform
import subprocess
import time

import jax
import numpy as np

from acnet_jax import acnet as acnet_lib
from acnet_jax import atomic_file, checkpoint, data, optim, train
from acnet_jax.config import ModelConfig, to_dict
from acnet_jax.presets import Preset


def model_config(p: Preset, env) -> ModelConfig:
    return ModelConfig(obs_dim=env.obs_dim, action_dim=env.action_dim, horizon=p.horizon, width=p.width,
                       depth=p.depth, heads=p.heads, latent_tokens=p.latent_tokens,
                       backbone_hidden=p.backbone_hidden)


# Preset fields that change what is trained (the rest - e, delays, eval_envs, schemes - only change evaluation).
TRAINING_FIELDS = ("env", "env_kwargs", "demos", "acnet", "flow", "train")


def run_config(p: Preset, cfg: ModelConfig) -> dict:
    """What a checkpoint must match to be reused."""
    pd = to_dict(p)
    return {"preset": {k: pd[k] for k in TRAINING_FIELDS}, "model": to_dict(cfg)}


RESULTS_DIR = "experiments/results"  # committed outputs; rewriting them does not make the code dirty


def provenance() -> dict:
    """Commit, device and versions, written beside every result."""
    if os.environ.get("ACNET_COMMIT"):  # a copy whose .git is not this tree's (the GPU machine): the launcher knows
        commit, dirty = os.environ["ACNET_COMMIT"], False
    else:
        try:
            commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                    check=False).stdout.strip() or "unknown"
            # "+dirty" means the code differs from the commit: a run rewriting the committed results it is
            # about to replace (make demo in a clean clone) is not a change to the code
            dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ":/",
                                         f":(exclude,top){RESULTS_DIR}"],
                                        capture_output=True, text=True, check=False).stdout.strip())
        except OSError:
            commit, dirty = "unknown", False
    dev = jax.devices()[0]
    return {"commit": commit + ("+dirty" if dirty else ""), "device": f"{dev.platform}:{dev.device_kind}",
            "num_devices": jax.device_count(), "cpu_count": os.cpu_count(), "jax": jax.__version__,
            "python": platform.python_version(), "date": time.strftime("%Y-%m-%d %H:%M:%S %Z")}


def provenance_text() -> str:
    """provenance() as one line of prose, for a markdown report's header."""
    return ", ".join(f"{k} {v}" for k, v in provenance().items())


def fingerprint(tree) -> str:
    """checkpoint.digest of a pytree's leaves, named by their paths, cut to 16 hex digits: any one changed
    bit, dtype, shape or key changes it."""
    leaves = jax.tree_util.tree_flatten_with_path(jax.device_get(tree))[0]
    return checkpoint.digest({jax.tree_util.keystr(k): np.asarray(x) for k, x in leaves})[:16]


def policy_of(scheme: str) -> str:
    """Which of the Run's policies `scheme` deploys, by field name: naive, sync, rtc, rtc_hard and BID share `base`
    (32 epochs), naive_base24 is `base24`, training_rtc its own; "acnet" (acnet, acnet_rtc) stands for
    acnet_frozen with the trained pool and adapter."""
    if scheme.startswith("acnet"):
        return "acnet"
    return {"training_rtc": "training_rtc", "naive_base24": "base24"}.get(scheme, "base")


@dataclasses.dataclass
class Run:
    """What the sweep needs: configs, normalisation and the policies of every scheme."""
    preset: Preset
    cfg: ModelConfig
    stats: data.NormStats
    base: dict
    training_rtc: dict
    acnet_frozen: dict
    acnet_trainable: dict
    base24: dict | None = None   # the epoch-24 base (scheme naive_base24); None where a caller has no use for it

    def scheme_params(self, scheme: str) -> dict:
        src = policy_of(scheme)
        if src == "acnet":
            policy = acnet_lib.merge(self.acnet_frozen, {"pool": self.acnet_trainable["pool"]})
            return {"policy": policy, "acnet": self.acnet_trainable["acnet"]}
        if src == "base24" and self.base24 is None:
            raise ValueError("scheme 'naive_base24' needs the epoch-24 base: this Run was built without base24")
        return {"policy": getattr(self, src)}

    def param_report(self) -> dict:
        return acnet_lib.param_report(self.base, self.acnet_trainable["acnet"])

    def fingerprint(self, levels: int | None = None) -> str:
        """fingerprint() of everything the sweep deploys: equal on a fresh machine only if training there
        reproduced these policies bit for bit (then cells swept with them still hold). levels: only the first
        `levels` entries of each leaf's leading axis count (Kinetix stacks its levels there, padded to the
        device count; the checkpoints hold no padding)."""
        tree = (self.stats, self.base, self.training_rtc, self.acnet_frozen, self.acnet_trainable, self.base24)
        return fingerprint(tree if levels is None else jax.tree.map(lambda x: x[:levels], tree))


STAGES = ("base24", "base", "training_rtc", "acnet")


def _ckpt(run_dir, name) -> pathlib.Path:
    return pathlib.Path(run_dir) / f"{name}.ckpt"


def opt_ckpt(run_dir) -> pathlib.Path:
    """base24's Adam state, beside base24.ckpt (parameters only): only the `base` stage, which continues
    base24's training, reads it, so a run dir whose base.ckpt exists needs it no more. Apart, it can be left
    out where size counts (2x the parameters: a device call's carry,
    experiments/results/kinetix/finishing.md)."""
    return pathlib.Path(run_dir) / "base24_opt.ckpt"


def remove_checkpoints(run_dir) -> None:
    """What --force removes before retraining (train_run here, the Kinetix policies stage per level group):
    every stage's checkpoint and base24's Adam state, so a retraining cut short leaves none of the old run."""
    for s in STAGES:
        _ckpt(run_dir, s).unlink(missing_ok=True)
    opt_ckpt(run_dir).unlink(missing_ok=True)


def save_opt(run_dir, opt: optim.AdamState, config: dict) -> pathlib.Path:
    return checkpoint.save(opt_ckpt(run_dir), {"step": opt.step, "mu": opt.mu, "nu": opt.nu}, config)


def load_opt(run_dir, config: dict) -> optim.AdamState:
    path = opt_ckpt(run_dir)
    if not path.exists():
        raise FileNotFoundError(f"missing {path}: base.ckpt continues base24's training from its Adam state; "
                                f"retrain from base24 (--force) or bring the file back")
    d = checkpoint.load(path, expected_config=config)[0]
    return optim.AdamState(step=d["step"], mu=d["mu"], nu=d["nu"])


def stage_keys(seed: int):
    """(demos, base24, base, training_rtc, acnet) keys of a run's seed (experiments re-derive them)."""
    return jax.random.split(jax.random.key(seed), 5)


def dataset(p: Preset, env, demos_fn, key):
    """Demos -> (chunk dataset, normalisation stats, expert success rate); deterministic in key."""
    demos = jax.device_get(demos_fn(env, key, p.demos))
    ds, stats = data.from_episodes(demos["obs"], demos["actions"], demos["valid"], p.horizon)
    return ds, stats, float(np.mean(demos["success"]))


def train_run(p: Preset, env, run_dir, demos_fn, seed: int = 0, force: bool = False, log=print) -> dict:
    """Run (or resume) every stage; returns the summary dict (also written to run_dir/train_summary.json)."""
    run_dir = pathlib.Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    cfg = model_config(p, env)
    rc = run_config(p, cfg)
    if force:
        remove_checkpoints(run_dir)
    kdemo, k1, k2, k3, k4 = stage_keys(seed)
    timings, hist = {}, {}

    t0 = time.perf_counter()
    ds, stats, demo_success = dataset(p, env, demos_fn, kdemo)
    timings["demos_s"] = time.perf_counter() - t0
    log(f"[data] {p.demos} demos ({demo_success:.2%} expert success), {ds.size} chunks, "
        f"{timings['demos_s']:.1f}s")
    norm = stats.to_dict()
    tc = p.train

    def stage(name, fn):
        path = _ckpt(run_dir, name)
        if path.exists():
            params, _, _, extra = checkpoint.load(path, expected_config=rc)
            log(f"[{name}] resumed from {path}")
            hist[name] = extra.get("history", []) if extra else []
            timings[f"{name}_s"] = (extra or {}).get("seconds", float("nan"))
            return params
        t = time.perf_counter()
        params, h = fn()
        timings[f"{name}_s"] = time.perf_counter() - t
        hist[name] = h
        checkpoint.save(path, params, rc, norm, extra={"history": h, "seconds": timings[f"{name}_s"]})
        return params

    def do_base24():
        params, opt, h = train.stage_base(ds, cfg, p.flow, tc, k1, tc.base_epochs, log=log)
        save_opt(run_dir, opt, rc)  # before base24.ckpt: a base24.ckpt on disk always has its state beside it
        return {"params": params}, h

    b24 = stage("base24", do_base24)

    def do_base():
        params, _, h = train.stage_base(ds, cfg, p.flow, tc, k2, tc.extra_epochs, b24["params"],
                                        load_opt(run_dir, rc), log, name="base+")
        return {"params": params}, h

    base = stage("base", do_base)["params"]
    trtc = stage("training_rtc", lambda: (lambda r: ({"params": r[0]}, r[1]))(
        train.stage_training_rtc(ds, b24["params"], cfg, p.flow, tc, k3, log)))["params"]

    def do_acnet():
        frozen, trainable, h = train.stage_acnet(ds, b24["params"], cfg, p.acnet, p.flow, tc, k4, log)
        return {"trainable": trainable}, h

    acn = stage("acnet", do_acnet)["trainable"]
    run = Run(p, cfg, stats, base, trtc, acnet_lib.split(b24["params"])[0], acn, b24["params"])
    summary = {"config": rc, "provenance": provenance(), "demos": {"episodes": p.demos, "chunks": ds.size,
               "expert_success": demo_success}, "timings_s": timings, "params": run.param_report(),
               "final_loss": {k: (v[-1]["loss"] if v else None) for k, v in hist.items()}}
    atomic_file.write_text(run_dir / "train_summary.json", json.dumps(summary, indent=2))
    return summary


def load_run(p: Preset, env, run_dir) -> Run:
    """Load every stage's checkpoint; a missing one raises naming the file and the command to make it."""
    run_dir = pathlib.Path(run_dir)
    cfg = model_config(p, env)
    rc = run_config(p, cfg)
    loaded = {}
    for s in ("base24", "base", "training_rtc", "acnet"):
        path = _ckpt(run_dir, s)
        if not path.exists():
            raise FileNotFoundError(f"missing checkpoint {path}: run `make train` (python -m acnet_jax.train) first")
        loaded[s] = checkpoint.load(path, expected_config=rc)
    params24, _, norm, _ = loaded["base24"]
    return Run(p, cfg, data.NormStats.from_dict(norm), loaded["base"][0]["params"],
               loaded["training_rtc"][0]["params"], acnet_lib.split(params24["params"])[0],
               loaded["acnet"][0]["trainable"], params24["params"])
