"""Did a rerun reproduce a sweep? Two sweep.csv files (acnet_jax.sweep.COLUMNS) of the same tasks, compared on
the headline cells (`headline`) both hold: per scheme, the average success over d > 0 in each run, their
difference, and the difference that evaluation noise alone explains (2 x its standard error, from the cells'
success_se). A difference well past that comes from training (experts, data, policies), not from the episodes.
With --vs naive, each scheme's gain over naive (per cell) is compared instead: does the ranking survive a rerun?

    python experiments/compare_reruns.py A/sweep.csv B/sweep.csv --names s5 s15 [--vs naive] --out compare.md
"""
from __future__ import annotations

import argparse
import math

from acnet_jax import atomic_file, sweep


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


def gains(h: dict, vs: str) -> dict:
    """{(scheme, task, d): (success - vs's, its standard error)} for every scheme but vs, where vs has the cell.
    The SE treats the two cells as independent: they share random keys, so it is an upper bound."""
    return {k: (x - h[(vs, *k[1:])][0], (se ** 2 + h[(vs, *k[1:])][1] ** 2) ** 0.5)
            for k, (x, se) in h.items() if k[0] != vs and (vs, *k[1:]) in h}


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


def table_md(rows: list[dict], names=("A", "B"), vs: str | None = None) -> str:
    what = f"gain over {vs}" if vs else "success"
    a, b = names
    lines = [f"| Scheme ({what}, avg d > 0) | cells | {a} | {b} | {b} - {a} | 2 x eval SE |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['scheme']} | {r['cells']} | {r['a']:.3f} | {r['b']:.3f} | {r['diff']:+.3f} | {2 * r['se']:.3f} |"
              for r in rows]
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a"), ap.add_argument("b")
    ap.add_argument("--names", nargs=2, default=("A", "B"))
    ap.add_argument("--vs", help="compare each scheme's gain over this one (e.g. naive) instead of its success")
    ap.add_argument("--out", help="also write the table here")
    args = ap.parse_args(argv)
    a, b = headline(args.a), headline(args.b)
    if not {k[1] for k in a} & {k[1] for k in b}:
        raise SystemExit(f"{args.a} and {args.b} share no task: nothing to compare")
    if args.vs:
        for path, h in ((args.a, a), (args.b, b)):
            if args.vs not in {k[0] for k in h}:
                raise SystemExit(f"--vs {args.vs}: {path} has no headline cell of that scheme")
        a, b = gains(a, args.vs), gains(b, args.vs)
    md = table_md(compare(a, b), args.names, args.vs)
    print(md, end="")
    if args.out:
        atomic_file.write_text(args.out, md)


if __name__ == "__main__":
    main()
