"""Why does ACNet trail naive stitching (testbed README table, Kinetix Table I)? Two confounds, separated.

The tables' naive policy is the epoch-24 base trained 8 epochs more ("base32"); ACNet adapts the frozen
epoch-24 base for those 8 epochs. So an ACNet-below-naive gap mixes (a) the base's 8 extra epochs with (b) what
the adapter does and (c) how long the adapter trains. Five policies, each swept over the same d's with the
same random numbers per d (paired with each other and with `make eval-sweep`):

    naive@base24    the base ACNet is built on, stitched naively (= ACNet with its zero-init adapter)
    naive@base32    the tables' naive (base24 + 8 epochs)
    acnet8@base24   the tables' ACNet
    acnet24@base24  the adapter trained 24 epochs (its first 8 epochs are acnet8's: same keys, constant lr)
    acnet8@base32   8 adapter epochs on the longer-trained base

    python experiments/acnet_gap.py --preset testbed --run-dir runs/testbed --out experiments/results/testbed_acnet_gap

Trains the standard stages first when the run dir lacks them (`make train`); the two new ACNet variants get their
own resumable checkpoints there (gap_*.ckpt).
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import pathlib
import sys
import time

import jax
import numpy as np

from acnet_jax import acnet as acnet_lib
from acnet_jax import atomic_file, checkpoint, deploy, pipeline, plots, presets, sweep, train

VARIANTS = ("naive@base24", "naive@base32", "acnet8@base24", "acnet24@base24", "acnet8@base32")
STYLE = {"naive@base24": ("tab:red", "--"), "naive@base32": ("tab:red", "-"), "acnet8@base24": ("tab:green", "-"),
         "acnet24@base24": ("tab:olive", "-."), "acnet8@base32": ("tab:cyan", "-")}


def _fingerprint(tree) -> str:
    h = hashlib.sha256()
    for x in jax.tree.leaves(tree):
        h.update(np.ascontiguousarray(np.asarray(x)).tobytes())
    return h.hexdigest()


def train_variants(p, env, run_dir, demos_fn, seed=0, log=print) -> dict:
    """{variant: (scheme, params for deploy)} plus every ACNet variant's loss history."""
    pipeline.train_run(p, env, run_dir, demos_fn, seed=seed, log=log)
    run = pipeline.load_run(p, env, run_dir)
    b24 = run.base24
    kdemo, _, _, _, kacnet = pipeline.stage_keys(seed)
    ds = None
    hist = {"acnet8@base24": checkpoint.load(pathlib.Path(run_dir) / "acnet.ckpt")[3]["history"]}

    def acnet_variant(name, base, epochs):
        nonlocal ds
        pv = dataclasses.replace(p, train=dataclasses.replace(p.train, extra_epochs=epochs))
        # the base's fingerprint too: a retrained base (make train --force) makes these stale
        rc = json.loads(json.dumps({**pipeline.run_config(pv, run.cfg), "base_sha256": _fingerprint(base)}))
        path = pathlib.Path(run_dir) / f"gap_{name.replace('@', '_')}.ckpt"
        if path.exists():
            params, config, _, extra = checkpoint.load(path)
            if config == rc:
                log(f"[{name}] resumed from {path}")
                hist[name] = extra["history"]
                return params["trainable"]
            log(f"[{name}] {path} was trained on another base or config: retraining")
        if ds is None:
            ds = pipeline.dataset(p, env, demos_fn, kdemo)[0]
        _, trainable, h = train.stage_acnet(ds, base, run.cfg, p.acnet, p.flow, pv.train, kacnet, log)
        checkpoint.save(path, {"trainable": trainable}, rc, run.stats.to_dict(), extra={"history": h})
        hist[name] = h
        return trainable

    def acnet_params(base, trainable):
        frozen = acnet_lib.split(base)[0]
        return {"policy": acnet_lib.merge(frozen, {"pool": trainable["pool"]}), "acnet": trainable["acnet"]}

    ep = p.train.extra_epochs
    a24 = acnet_variant("acnet24@base24", b24, 3 * ep)
    a8_32 = acnet_variant("acnet8@base32", run.base, ep)
    pol = {"naive@base24": ("naive", run.scheme_params("naive_base24")),
           "naive@base32": ("naive", run.scheme_params("naive")),
           "acnet8@base24": ("acnet", run.scheme_params("acnet")),
           "acnet24@base24": ("acnet", acnet_params(b24, a24)),
           "acnet8@base32": ("acnet", acnet_params(run.base, a8_32))}
    return {"run": run, "policies": pol, "history": hist}


def sweep_variants(p, env, run, policies: dict, seed=0, log=print) -> list[dict]:
    """One compile per scheme (naive, acnet) at the preset's e; every variant x d, paired per d."""
    # summary_only=False: the very programs of sweep.run_sweep, so its naive and acnet cells are reproduced
    fns = {s: deploy.make_rollout(run, env, s, p.e, summary_only=False) for s in {s for s, _ in policies.values()}}
    rows, t0 = [], time.perf_counter()
    for name, (scheme, params) in policies.items():
        for d in p.delays:
            tr = jax.device_get(fns[scheme](params, sweep.cell_keys(seed, d, p.eval_envs), d))
            rows.append(sweep.cell_row(p, env.name, name, d, p.e, tr))
            log(f"[gap] {name:>15} d={d}  success {rows[-1]['success']:.3f}  ({len(rows)}/"
                f"{len(policies) * len(p.delays)}, {time.perf_counter() - t0:.0f}s)")
    return rows


def table_md(rows, delays, hist) -> str:
    out = ["| Policy | " + " | ".join(f"d={d}" for d in delays) + " | Avg (d>0) | final fm_exec |",
           "|" + "---|" * (len(delays) + 3)]
    for name in dict.fromkeys(r["scheme"] for r in rows):
        by_d = {r["d"]: r["success"] for r in rows if r["scheme"] == name}
        avg = np.mean([by_d[d] for d in delays if d > 0])
        fm = f"{hist[name][-1]['fm_exec']:.4f}" if name in hist else "–"
        out.append(f"| {name} | " + " | ".join(f"{by_d[d]:.3f}" for d in delays) + f" | {avg:.3f} | {fm} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> None:
    from envs.registry import scripted_demos

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="testbed", choices=sorted(presets.PRESETS))
    ap.add_argument("--run-dir", default=None, help="default runs/<preset>")
    ap.add_argument("--out", default=None, help="default experiments/results/<preset>_acnet_gap")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    p = presets.get(args.preset)
    env = presets.make_env(p)
    run_dir = args.run_dir or f"runs/{args.preset}"
    out = pathlib.Path(args.out or f"experiments/results/{args.preset}_acnet_gap")  # tiny: not over testbed's
    t0 = time.perf_counter()
    tv = train_variants(p, env, run_dir, scripted_demos, args.seed)
    hist = tv["history"]
    rows = sweep_variants(p, env, tv["run"], tv["policies"], args.seed)
    out.mkdir(parents=True, exist_ok=True)
    sweep.write_csv(rows, out / "sweep.csv")
    atomic_file.write_text(out / "table.md", table_md(rows, p.delays, hist))
    title = f"{p.benchmark}: ACNet vs naive, which base (H={p.horizon}, e={p.e}, {p.eval_envs} ep/cell)"
    plots.success_vs_delay(rows, out / "success_vs_delay.png", title, STYLE)
    meta = {"command": "python experiments/acnet_gap.py " + " ".join(sys.argv[1:] if argv is None else argv),
            "provenance": pipeline.provenance(), "wall_s": time.perf_counter() - t0, "preset": args.preset,
            "eval_envs": p.eval_envs, "history": hist}
    atomic_file.write_text(out / "meta.json", json.dumps(meta, indent=2))
    print((out / "table.md").read_text())


if __name__ == "__main__":
    main()
