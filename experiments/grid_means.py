"""The full grid off the headline, in one number per scheme: mean success over the cells with d > 0 and
e > max(1, d) (the headline is e = max(1, d)). Over several levels, only the (d, e) cells that every level of
the sweep holds count, each as the mean of its levels, so that a level's missing cells do not tilt a scheme.

    python experiments/grid_means.py DIR/sweep.csv [--out DIR/grid_means.md]
"""
from __future__ import annotations

import argparse
import collections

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


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("csv", help="a sweep.csv (acnet_jax.sweep.COLUMNS)")
    ap.add_argument("--out", help="also write the table here")
    args = ap.parse_args(argv)
    try:
        rows = sweep.read_csv(args.csv)
    except ValueError as err:
        raise SystemExit(str(err)) from None
    md = table_md(grid_means(rows), len({r["task"] for r in rows}))
    print(md, end="")
    if args.out:
        atomic_file.write_text(args.out, md)


if __name__ == "__main__":
    main()
