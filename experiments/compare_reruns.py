"""Did a rerun reproduce a sweep? Two sweep.csv files (acnet_jax.sweep.COLUMNS) of the same tasks, compared on
the headline cells (`headline`) both hold: per scheme, the average success over d > 0 in each run, their
difference, and the difference that evaluation noise alone explains (2 x its standard error, from the cells'
success_se). A difference well past that comes from training (experts, data, policies), not from the episodes.
With --vs naive, each scheme's gain over naive (per cell) is compared instead: does the ranking survive a rerun?
Given one sweep only, it lists each scheme's average (or gain) over d > 0 with its noise bar.

    python experiments/compare_reruns.py A/sweep.csv B/sweep.csv --names s5 s15 [--vs naive] --out compare.md
    python experiments/compare_reruns.py A/sweep.csv --vs naive --out gains.md
"""
from __future__ import annotations

import argparse
import math

from acnet_jax import atomic_file, sweep
from acnet_jax.sweep import gains  # each scheme's gain over vs per cell, with its SE


def headline(path) -> dict:
    """{(scheme, task, d): (success, success_se)} of the headline rows: e = max(1, d) where a sweep has several
    e per (scheme, task, d) (Kinetix's grid), else its one e (the testbed's fixed e)."""
    try:
        rows = sweep.read_csv(path)
    except ValueError as err:
        raise SystemExit(str(err)) from None
    by: dict = {}
    for r in rows:
        by.setdefault((r["scheme"], r["task"], r["d"]), []).append(r)
    return {k: (r["success"], r["success_se"]) for k, rs in by.items() for r in rs
            if len(rs) == 1 or r["e"] == max(1, k[2])}


def compare(a: dict, b: dict) -> list[dict]:
    """Per scheme over the d > 0 cells both runs hold (a scheme with none in common is left out): the two
    averages, their difference b - a and its evaluation-noise standard error (independent cells)."""
    out = []
    for s in dict.fromkeys(k[0] for k in a):
        keys = sorted(k for k in a if k[0] == s and k[2] > 0 and k in b)
        if not keys:
            continue
        n = len(keys)
        ma, mb = (sum(x[k][0] for k in keys) / n for x in (a, b))
        se = math.sqrt(sum(a[k][1] ** 2 + b[k][1] ** 2 for k in keys)) / n
        out.append({"scheme": s, "cells": n, "a": ma, "b": mb, "diff": mb - ma, "se": se})
    return out


def averages(h: dict) -> list[dict]:
    """Per scheme over its d > 0 cells: the average and its evaluation-noise standard error (independent
    cells), for one run."""
    out = []
    for s in dict.fromkeys(k[0] for k in h):
        keys = sorted(k for k in h if k[0] == s and k[2] > 0)
        if keys:
            n = len(keys)
            out.append({"scheme": s, "cells": n, "mean": sum(h[k][0] for k in keys) / n,
                        "se": math.sqrt(sum(h[k][1] ** 2 for k in keys)) / n})
    return out


def averages_md(rows: list[dict], vs: str | None = None) -> str:
    what = f"gain over {vs}" if vs else "success"
    fmt = "+.3f" if vs else ".3f"  # a sign for gains only: a success rate is never negative
    lines = [f"| Scheme ({what}, avg d > 0) | cells | mean | 2 x eval SE |", "|---|---|---|---|"]
    lines += [f"| {r['scheme']} | {r['cells']} | {r['mean']:{fmt}} | {2 * r['se']:.3f} |" for r in rows]
    return "\n".join(lines) + "\n"


def table_md(rows: list[dict], names=("A", "B"), vs: str | None = None) -> str:
    what = f"gain over {vs}" if vs else "success"
    a, b = names
    lines = [f"| Scheme ({what}, avg d > 0) | cells | {a} | {b} | {b} - {a} | 2 x eval SE |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['scheme']} | {r['cells']} | {r['a']:.3f} | {r['b']:.3f} | {r['diff']:+.3f} | {2 * r['se']:.3f} |"
              for r in rows]
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a"), ap.add_argument("b", nargs="?", help="without it: A's averages alone")
    ap.add_argument("--names", nargs=2, default=("A", "B"))
    ap.add_argument("--vs", help="compare each scheme's gain over this one (e.g. naive) instead of its success")
    ap.add_argument("--out", help="also write the table here")
    args = ap.parse_args(argv)
    runs = [(p, headline(p)) for p in (args.a, args.b) if p]
    if args.b and not {k[1] for k in runs[0][1]} & {k[1] for k in runs[1][1]}:
        raise SystemExit(f"{args.a} and {args.b} share no task: nothing to compare")
    if args.vs:
        for path, h in runs:
            if args.vs not in {k[0] for k in h}:
                raise SystemExit(f"--vs {args.vs}: {path} has no headline cell of that scheme")
        runs = [(p, gains(h, args.vs)) for p, h in runs]
    if args.b:
        md = table_md(compare(runs[0][1], runs[1][1]), args.names, args.vs)
    else:
        md = averages_md(averages(runs[0][1]), args.vs)
    print(md, end="")
    if args.out:
        atomic_file.write_text(args.out, md)


if __name__ == "__main__":
    main()
