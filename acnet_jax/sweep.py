"""`make eval-sweep`: every scheme x delay on a trained run -> sweep.csv, table.md, figures, optional MCAP.

All cells share random numbers per d (the same env resets and noise for every scheme: paired comparison).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import pathlib
import sys
import time

import jax
import numpy as np

from acnet_jax import atomic_file, deploy, pipeline, plots, presets, schedule

COLUMNS = ["benchmark", "task", "scheme", "d", "e", "H", "episodes", "success", "success_se", "jerk",
           "handoff_jump", "mean_length"]


def cell_row(p, task, scheme, d, e, tr) -> dict:
    succ = np.asarray(tr.success, float)
    n = succ.size
    return {"benchmark": p.benchmark, "task": task, "scheme": scheme, "d": int(d), "e": int(e), "H": p.horizon,
            "episodes": n, "success": float(succ.mean()), "success_se": float(succ.std() / math.sqrt(max(n, 1))),
            "jerk": float(np.mean(tr.mean_jerk)), "handoff_jump": float(np.mean(tr.mean_handoff)),
            "mean_length": float(np.mean(tr.length))}


def read_csv(path) -> list[dict]:
    """A sweep.csv's rows, typed as cell_row writes them; a file lacking the columns that name and score a cell
    is refused by name."""
    ints, strs = {"d", "e", "H", "episodes"}, {"benchmark", "task", "scheme"}
    with open(path) as f:
        reader = csv.DictReader(f)
        lack = [c for c in ("task", "scheme", "d", "e", "success", "success_se") if c not in (reader.fieldnames or ())]
        if lack:
            raise ValueError(f"{path}: not a sweep.csv (no column {', '.join(lack)})")
        return [{k: (v if k in strs else int(v) if k in ints else float(v)) for k, v in r.items()} for r in reader]


def gains(cells: dict, vs: str) -> dict:
    """{(scheme, task, ...): (success - vs's, its standard error)} for every scheme but vs, where vs has the
    cell; cells: {(scheme, task, ...): (success, success_se)}, any key whose first field is the scheme.
    The SE treats the two cells as independent: they share random keys, so it is an upper bound."""
    return {k: (x - cells[(vs, *k[1:])][0], (se ** 2 + cells[(vs, *k[1:])][1] ** 2) ** 0.5)
            for k, (x, se) in cells.items() if k[0] != vs and (vs, *k[1:]) in cells}


def pick_tasks(spec: str, have, where: str) -> set[str]:
    """A script's --tasks value ("a,b") as a set, refused with the absent names if `have` lacks any
    (where: how the error says what `have` is, e.g. "not in sweep.csv")."""
    keep = {t for t in spec.split(",") if t}
    if absent := sorted(keep - set(have)):
        raise SystemExit(f"--tasks: {', '.join(absent)} {where}")
    return keep


def write_csv(rows, path) -> None:
    # 6 decimals, so that a table drawn from the csv (3 decimals) shows the exact rates' digits: 266/512 is
    # 0.519531 here and 0.520 in the table, where 4 decimals gave 0.5195 and 0.519
    with atomic_file.atomic_open(path) as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6f}" if isinstance(v, float) else v) for k, v in r.items()})


def trainable_pct(scheme: str, run) -> float:
    if scheme.startswith("acnet"):
        return run.param_report()["trainable_pct"]
    return 100.0 if scheme == "training_rtc" else 0.0


def table_md(rows, run, delays) -> str:
    """The paper's Table I layout: success per d, average over d > 0, trainable share."""
    head = "| Method | " + " | ".join(f"d={d}" for d in delays) + " | Avg (d>0) | Jerk (avg) | Handoff (avg) | Params (%) |"
    lines = [head, "|" + "---|" * (len(delays) + 5)]
    for scheme in dict.fromkeys(r["scheme"] for r in rows):
        by_d = {r["d"]: r for r in rows if r["scheme"] == scheme}
        pos = [by_d[d]["success"] for d in delays if d > 0 and d in by_d]
        cells = [f"{by_d[d]['success']:.3f}" if d in by_d else "–" for d in delays]
        jerk = np.mean([r["jerk"] for r in by_d.values()])
        hand = np.mean([r["handoff_jump"] for r in by_d.values()])
        lines.append(f"| {plots.LABEL.get(scheme, scheme)} | " + " | ".join(cells) +
                     f" | {np.mean(pos):.3f} | {jerk:.4f} | {hand:.4f} | {trainable_pct(scheme, run):.1f} |")
    return "\n".join(lines) + "\n"


def cell_keys(seed: int, d: int, n: int):
    """The n episodes' keys of every cell at delay d: shared by all schemes (paired comparison)."""
    return jax.random.split(jax.random.fold_in(jax.random.key(seed), d), n)


def run_sweep(p, env, run, out_dir, seed=0, mcap=False, mcap_episodes=3, log=print) -> list[dict]:
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    e, H = p.e, p.horizon
    for d in p.delays:
        schedule.validate(H, e, d)
    rows, t0, kept, keep = [], time.perf_counter(), {}, mcap_episodes
    cells = len(p.schemes) * len(p.delays)
    done = 0
    # One compile per scheme serves every d, the jerk traces and the MCAP files (full traces are small).
    fns = {s: deploy.make_rollout(run, env, s, e, summary_only=False) for s in p.schemes}
    for scheme in p.schemes:
        fn = fns[scheme]
        params = run.scheme_params(scheme)
        for d in p.delays:
            keys = cell_keys(seed, d, p.eval_envs)
            if scheme == "sync" and d != p.delays[0]:
                # The robot waits for every chunk, so env-step outcomes do not depend on d (the cost is wall
                # time, in the bench): reuse the first cell instead of re-simulating identical episodes.
                r = dict(rows[-1], d=int(d))
                kept[(scheme, d)] = kept[(scheme, p.delays[0])]
            else:
                tr = jax.device_get(fn(params, keys, d))
                r = cell_row(p, env.name, scheme, d, e, tr)
                kept[(scheme, d)] = jax.tree.map(lambda x: x[:keep], tr)  # a few episodes for plots / MCAP
            rows.append(r)
            done += 1
            el = time.perf_counter() - t0
            log(f"[sweep] {scheme:>12} d={d}  success {r['success']:.3f}  jerk {r['jerk']:.4f}  "
                f"handoff {r['handoff_jump']:.4f}  ({done}/{cells}, {el:.0f}s, ETA {el / done * (cells - done):.0f}s)")
    write_csv(rows, out / "sweep.csv")
    table = table_md(rows, run, p.delays)
    atomic_file.write_text(out / "table.md", table)
    plots.success_vs_delay(rows, out / "success_vs_delay.png",
                           f"{p.benchmark}: success vs delay (H={H}, e={e}, {p.eval_envs} episodes/cell)")
    # Jerk traces at a delay that leaves part of each cycle undelayed (the paper: d = 10 of e = 25).
    d_plot = max([d for d in p.delays if 0 < d <= e // 2] or [max(p.delays)])
    traces = {s: kept[(s, d_plot)] for s in ("naive", "rtc", "acnet") if s in p.schemes}
    plots.jerk_traces({s: (t.jerk[0], t.valid[0]) for s, t in traces.items()}, e, d_plot,
                      out / "jerk_trace.png", f"{p.benchmark}: jerk, H={H}, e={e}, d={d_plot} (episode 0)")
    if mcap:
        write_mcaps(p, kept, out / "mcap", log)
    return rows


def write_mcaps(p, kept: dict, out_dir, log=print) -> None:
    """One MCAP file per (scheme, d) with the few episodes kept from the sweep."""
    from acnet_jax import mcap_log
    prov = pipeline.provenance()
    for (scheme, d), tr in kept.items():
        eps = []
        for i in range(tr.success.shape[0]):
            t_len = int(tr.length[i])
            k = int(np.sum(np.arange(tr.delays.shape[1]) * p.e < t_len))
            launch = np.arange(k) * p.e
            delays = np.asarray(tr.delays[i][:k]).astype(int)
            eps.append(mcap_log.EpisodeTrace(
                executed_actions=np.asarray(tr.actions[i][:t_len]), chunks=np.asarray(tr.chunks[i][:k]),
                launch_steps=launch, delays=delays, delay_actions=_delay_actions(tr, i, k, p),
                switch_steps=launch + delays, jerk=np.asarray(tr.jerk[i][:max(t_len - 2, 0)]),
                handoff_jump=np.asarray(tr.handoff[i][:k]), success=bool(tr.success[i])))
        path = mcap_log.write_mcap(pathlib.Path(out_dir) / f"{scheme}_d{d}.mcap", eps,
                                   {"scheme": scheme, "d": int(d), "e": p.e, "H": p.horizon,
                                    "benchmark": p.benchmark, "commit": prov["commit"]})
        log(f"[mcap] wrote {path}")


def _delay_actions(tr, i, k, p):
    """Delay action of chunk c = the previous chunk's actions at indices e .. e+d-1 (first chunk: none)."""
    h, a = tr.chunks.shape[-2:]
    out = np.zeros((k, h, a), np.float32)
    for c in range(1, k):
        dc = int(tr.delays[i][c])
        prev = np.concatenate([tr.chunks[i][c - 1][p.e:], np.repeat(tr.chunks[i][c - 1][-1:], p.e, 0)])
        out[c, :dc] = prev[:dc]
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="Evaluate every scheme over the delay grid on a trained run.")
    ap.add_argument("--preset", default="testbed", choices=sorted(presets.PRESETS))
    ap.add_argument("--run-dir", default=None)
    ap.add_argument("--out", default=None, help="default experiments/results/<benchmark>")
    ap.add_argument("--envs", type=int, default=None, help="episodes per cell")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mcap", action="store_true", help="also write one MCAP file per (scheme, d)")
    args = ap.parse_args(argv)
    p = presets.get(args.preset)
    if args.envs:
        p = presets.get(args.preset, eval_envs=args.envs)
    env = presets.make_env(p)
    run = pipeline.load_run(p, env, args.run_dir or f"runs/{args.preset}")
    out = pathlib.Path(args.out or f"experiments/results/{p.benchmark}")
    t0 = time.perf_counter()
    rows = run_sweep(p, env, run, out, seed=args.seed, mcap=args.mcap)
    meta = {"command": "python -m acnet_jax.sweep " + " ".join(sys.argv[1:] if argv is None else argv),
            "provenance": pipeline.provenance(), "wall_s": time.perf_counter() - t0,
            "params": run.param_report(), "preset": args.preset, "eval_envs": p.eval_envs}
    atomic_file.write_text(out / "sweep_meta.json", json.dumps(meta, indent=2))
    print((out / "table.md").read_text())


if __name__ == "__main__":
    main()
