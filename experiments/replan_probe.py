"""Does a scheme gain from replanning more often? Its success over a (d, e) grid (d <= e, d + e <= H) on a
trained run, to tell a delay effect from a relaunch-interval one: on Kinetix ACNet's headline dip at d = 1 is
its e = 1 cell (`experiments/results/kinetix/acnet_by_e/`). The sweep's presets fix e; this varies it, with the
sweep's own paired keys per d (`sweep.cell_keys`), and writes `sweep.csv` rows that
`experiments/grid_means.py --gap A --vs naive` reads, and `success_vs_e.png` (success vs e, a panel per d).

    python experiments/replan_probe.py --preset testbed --run-dir runs/testbed \
        --schemes naive,rtc,training_rtc,acnet --es 1,2,3,4 --ds 0,1,2 --out DIR
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import jax

from acnet_jax import atomic_file, deploy, pipeline, plots, presets, schedule, schemes, sweep


def cells(horizon: int, es: list[int], ds: list[int]) -> list[tuple[int, int]]:
    """(e, d) pairs the schedule allows, e-major (one compile per (scheme, e) serves its d's)."""
    return [(e, d) for e in es for d in ds if d <= e and d + e <= horizon]


def probe(p, env, run, names: list[str], todo: list[tuple[int, int]], seed: int = 0, log=print) -> list[dict]:
    """One sweep.csv row per (scheme, e, d) of `todo` ((e, d) pairs), p.eval_envs episodes each."""
    rows, t0, n = [], time.perf_counter(), len(names) * len(todo)
    for s in names:
        params = run.scheme_params(s)
        for e in dict.fromkeys(e for e, _ in todo):
            fn = deploy.make_rollout(run, env, s, e)
            for _, d in (c for c in todo if c[0] == e):
                schedule.validate(p.horizon, e, d)
                tr = jax.device_get(fn(params, sweep.cell_keys(seed, d, p.eval_envs), d))
                rows.append(sweep.cell_row(p, env.name, s, d, e, tr))
                el = time.perf_counter() - t0
                log(f"[probe] {s:>12} e={e} d={d}  success {rows[-1]['success']:.3f}  "
                    f"({len(rows)}/{n}, {el:.0f}s, ETA {el / len(rows) * (n - len(rows)):.0f}s)")
    return rows


def _ints(s: str) -> list[int]:
    try:
        return [int(x) for x in s.split(",")]
    except ValueError:
        raise SystemExit(f"expected comma-separated integers, got {s!r}") from None


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="testbed", choices=sorted(presets.PRESETS))
    ap.add_argument("--run-dir", default=None, help="a trained run (make train); default runs/<preset>")
    ap.add_argument("--schemes", default="naive,rtc,training_rtc,acnet")
    ap.add_argument("--es", default="1,2,3,4", help="relaunch intervals e")
    ap.add_argument("--ds", default="0,1,2", help="delays d (pairs with d > e or d + e > H are skipped)")
    ap.add_argument("--envs", type=int, default=None, help="episodes per cell (default: the preset's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    p = presets.get(args.preset, **({"eval_envs": args.envs} if args.envs else {}))
    names = args.schemes.split(",")
    for s in names:
        if s not in schemes.SCHEMES:
            raise SystemExit(f"unknown scheme {s!r}; choose from {', '.join(schemes.SCHEMES)}")
    todo = cells(p.horizon, _ints(args.es), _ints(args.ds))
    if not todo:
        raise SystemExit(f"no (d, e) pair of --es {args.es} and --ds {args.ds} has d <= e and d + e <= H "
                         f"= {p.horizon}")
    env = presets.make_env(p)
    run = pipeline.load_run(p, env, args.run_dir or f"runs/{args.preset}")
    t0 = time.perf_counter()
    rows = probe(p, env, run, names, todo, seed=args.seed, log=lambda m: print(m, flush=True))
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sweep.write_csv(rows, out / "sweep.csv")
    plots.success_vs_horizon(rows, out / "success_vs_e.png",  # one panel per d with more than one e
                             f"{p.benchmark}: success vs e (H={p.horizon}, {p.eval_envs} episodes/cell)")
    meta = {"command": "python experiments/replan_probe.py " + " ".join(sys.argv[1:] if argv is None else argv),
            "provenance": pipeline.provenance(), "wall_s": time.perf_counter() - t0, "eval_envs": p.eval_envs}
    atomic_file.write_text(out / "probe_meta.json", json.dumps(meta, indent=2))


if __name__ == "__main__":
    main()
