"""The full grid off the headline, in one number per scheme: mean success over the cells with d > 0 and
e > max(1, d) (the headline is e = max(1, d)). Over several levels, only the (d, e) cells that every level of
the sweep holds count, each as the mean of its levels, so that a level's missing cells do not tilt a scheme.
With --gap A --vs B it prints instead A's success minus B's at every (d, e) both hold on every level (the
headline and the grid), with 2 x its evaluation SE; --level-d D adds each level's gap at that d, by e.
--tasks keeps only the named levels (say, to leave out a flagged one whose every cell is 0).

    python experiments/grid_means.py DIR/sweep.csv [--tasks a,b] [--out DIR/grid_means.md]
    python experiments/grid_means.py DIR/sweep.csv --gap acnet --vs naive [--level-d 1] [--out gap.md]
"""
from __future__ import annotations

import argparse
import collections
import math

from acnet_jax import atomic_file, sweep


def grid_means(rows: list[dict]) -> list[dict]:
    """[{scheme, cells, success}] in the sweep's scheme order, schemes with no cell on every level left out."""
    tasks = {r["task"] for r in rows}
    by = collections.defaultdict(dict)  # (scheme, d, e) -> {task: success}
    for r in rows:
        if r["d"] > 0 and r["e"] > max(1, r["d"]):
            by[(r["scheme"], r["d"], r["e"])][r["task"]] = r["success"]
    out = []
    for s in dict.fromkeys(r["scheme"] for r in rows):
        cells = [sum(v.values()) / len(v) for (sc, _, _), v in by.items() if sc == s and set(v) == tasks]
        if cells:
            out.append({"scheme": s, "cells": len(cells), "success": sum(cells) / len(cells)})
    return out


def table_md(means: list[dict], n_levels: int) -> str:
    cells = f"cells on all {n_levels} levels" if n_levels > 1 else "cells"
    lines = [f"| scheme | {cells} | mean success |", "|---|---|---|"]
    return "\n".join(lines + [f"| {m['scheme']} | {m['cells']} | {m['success']:.3f} |" for m in means]) + "\n"


def gap(rows: list[dict], a: str, b: str) -> dict:
    """{(d, e): {task: (success_a - success_b, its SE)}} over the cells both schemes hold on a level
    (sweep.gains on every (d, e); compare_reruns takes the headline's only)."""
    cells = {(r["scheme"], r["task"], r["d"], r["e"]): (r["success"], r["success_se"]) for r in rows}
    out = collections.defaultdict(dict)
    for (s, t, d, e), g in sweep.gains(cells, b).items():
        if s == a:
            out[(d, e)][t] = g
    return dict(out)


def gap_md(g: dict, tasks: set, a: str, b: str, level_d: int | None = None) -> str:
    """The gap's d x e matrix, each cell the mean over all levels (cells some level lacks left blank), then,
    with level_d, one row per level at that d."""
    full = {k: v for k, v in g.items() if set(v) == tasks}
    if not full:
        raise SystemExit(f"no (d, e) cell holds both {a!r} and {b!r} on all {len(tasks)} levels")
    ds, es = sorted({d for d, _ in full}), sorted({e for _, e in full})

    def fmt(vals):  # [(gap, se)] over levels -> "+0.018 (0.010)": the mean and 2 x its SE
        n = len(vals)
        return f"{sum(v for v, _ in vals) / n:+.3f} ({2 * math.sqrt(sum(se ** 2 for _, se in vals)) / n:.3f})"

    head = "| d \\ e | " + " | ".join(map(str, es)) + " |"
    rule = "|---" * (len(es) + 1) + "|"
    over = f"mean over {len(tasks)} levels" if len(tasks) > 1 else "one level"
    lines = [f"{a} minus {b}, success, {over} (2 x evaluation SE); rows d, columns e",
             "", head, rule]
    lines += [f"| {d} | " + " | ".join(fmt(list(full[(d, e)].values())) if (d, e) in full else ""
                                       for e in es) + " |" for d in ds]
    if level_d is not None:
        les = sorted(e for d, e in full if d == level_d)
        if not les:
            raise SystemExit(f"--level-d {level_d}: no cell at that d on every level (d in {ds})")
        lines += ["", f"Per level at d = {level_d}, columns e", "",
                  "| level | " + " | ".join(map(str, les)) + " |", "|---" * (len(les) + 1) + "|"]
        lines += [f"| {t} | " + " | ".join(fmt([full[(level_d, e)][t]]) for e in les) + " |"
                  for t in sorted(tasks)]
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("csv", help="a sweep.csv (acnet_jax.sweep.COLUMNS)")
    ap.add_argument("--out", help="also write the table here")
    ap.add_argument("--gap", metavar="A", help="print scheme A's success minus --vs's at every (d, e) instead")
    ap.add_argument("--vs", default="naive", help="the scheme --gap subtracts (default naive)")
    ap.add_argument("--level-d", type=int, help="with --gap: each level's gap at this d, by e")
    ap.add_argument("--tasks", help="comma-separated: only these tasks (levels) count")
    args = ap.parse_args(argv)
    if args.level_d is not None and not args.gap:
        raise SystemExit(f"--level-d {args.level_d} needs --gap (it breaks a gap down by level)")
    try:
        rows = sweep.read_csv(args.csv)
    except ValueError as err:
        raise SystemExit(str(err)) from None
    if args.tasks:
        keep = sweep.pick_tasks(args.tasks, {r["task"] for r in rows}, f"not in {args.csv}")
        rows = [r for r in rows if r["task"] in keep]
    tasks = {r["task"] for r in rows}
    if args.gap:
        schemes = sorted({r["scheme"] for r in rows})
        for s in (args.gap, args.vs):
            if s not in schemes:
                raise SystemExit(f"scheme {s!r} is not in {args.csv} (it has {', '.join(schemes)})")
        md = gap_md(gap(rows, args.gap, args.vs), tasks, args.gap, args.vs, args.level_d)
    else:
        md = table_md(grid_means(rows), len(tasks))
    print(md, end="")
    if args.out:
        atomic_file.write_text(args.out, md)


if __name__ == "__main__":
    main()
