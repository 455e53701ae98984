"""Did a rerun reproduce a sweep? Two sweep.csv files (acnet_jax.sweep.COLUMNS) of the same tasks, compared on
the headline cells (`headline`) both hold: per scheme, the average success over d > 0 in each run, their
difference, and the difference that evaluation noise alone explains (2 x its standard error, from the cells'
success_se). A difference well past that comes from training (experts, data, policies), not from the episodes.
With --vs naive, each scheme's gain over naive (per cell) is compared instead: does the ranking survive a rerun?
Given one sweep only, it lists each scheme's average (or gain) over d > 0 with its noise bar. Given three or
more (say, training runs of one protocol), it gives each scheme's spread across them (`spread`), and with
--by-level each level's, over the runs that hold it.

    python experiments/compare_reruns.py A/sweep.csv B/sweep.csv --names s5 s15 [--vs naive] --out compare.md
    python experiments/compare_reruns.py A/sweep.csv --vs naive --out gains.md
    python experiments/compare_reruns.py A/sweep.csv B/sweep.csv C/sweep.csv --names a b c --vs naive [--by-level]
"""
from __future__ import annotations

import argparse
import collections
import math

from acnet_jax import atomic_file, plots, sweep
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


def mean_se(h: dict, keys) -> tuple[float, float]:
    """The average of h's cells `keys` and its evaluation-noise standard error (independent cells)."""
    n = len(keys)
    return sum(h[k][0] for k in keys) / n, math.sqrt(sum(h[k][1] ** 2 for k in keys)) / n


def compare(a: dict, b: dict) -> list[dict]:
    """Per scheme over the d > 0 cells both runs hold (a scheme with none in common is left out): the two
    averages, their difference b - a and its evaluation-noise standard error (independent cells)."""
    out = []
    for s in dict.fromkeys(k[0] for k in a):
        keys = sorted(k for k in a if k[0] == s and k[2] > 0 and k in b)
        if not keys:
            continue
        (ma, sa), (mb, sb) = mean_se(a, keys), mean_se(b, keys)
        out.append({"scheme": s, "cells": len(keys), "a": ma, "b": mb, "diff": mb - ma, "se": math.hypot(sa, sb)})
    return out


def averages(h: dict) -> list[dict]:
    """Per scheme over its d > 0 cells: the average and its evaluation-noise standard error (independent
    cells), for one run."""
    out = []
    for s in dict.fromkeys(k[0] for k in h):
        keys = sorted(k for k in h if k[0] == s and k[2] > 0)
        if keys:
            m, se = mean_se(h, keys)
            out.append({"scheme": s, "cells": len(keys), "mean": m, "se": se})
    return out


def spread(runs: list[dict], by_level: bool = False) -> list[dict]:
    """Each scheme's average over d > 0 across several runs. Over all tasks: the cells every run holds (a
    scheme some run lacks is left out); by level: per (task, scheme), the runs that hold it (two at least),
    over the cells they all hold. A row: every run's average (None where it lacks the task), their mean, the
    standard deviation across the runs (n - 1), the evaluation-noise SE of one run's average (root mean square
    over the runs), and the spread left after that noise, sqrt(max(0, sd^2 - se^2)): what training (experts,
    data, policies) adds from run to run, as the runs' variance is training's plus the evaluation's."""
    held: dict = {}
    for i, h in enumerate(runs):
        for k in h:
            if k[2] > 0:
                held.setdefault((k[1] if by_level else None, k[0]), {}).setdefault(i, set()).add(k)
    out = []
    for (task, s), by_run in held.items():
        idx = sorted(by_run)
        if len(idx) < (2 if by_level else len(runs)):
            continue
        keys = sorted(set.intersection(*(by_run[i] for i in idx)))
        if not keys:
            continue
        per_run = {i: mean_se(runs[i], keys) for i in idx}
        means = {i: x for i, (x, _) in per_run.items()}
        ses = [se for _, se in per_run.values()]
        m = sum(means.values()) / len(idx)
        sd = math.sqrt(sum((x - m) ** 2 for x in means.values()) / (len(idx) - 1))
        se = math.sqrt(sum(x ** 2 for x in ses) / len(ses))
        out.append({"task": task, "scheme": s, "cells": len(keys), "runs": [means.get(i) for i in range(len(runs))],
                    "mean": m, "sd": sd, "se": se, "train_sd": math.sqrt(max(0.0, sd ** 2 - se ** 2))})
    return sorted(out, key=lambda r: r["task"] or "") if by_level else out


def _what(vs: str | None) -> tuple[str, str]:
    """What a table's numbers are, and their format: a sign for gains only (a success rate is never negative)."""
    return (f"gain over {vs}", "+.3f") if vs else ("success", ".3f")


def spread_md(rows: list[dict], names, vs: str | None = None) -> str:
    what, fmt = _what(vs)
    level = bool(rows) and rows[0]["task"] is not None
    head = ["Level"] * level + [f"Scheme ({what}, avg d > 0)", "cells", *names,
                                "mean", "SD across runs", "eval SE of a run", "training SD"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["task"]] * level + [r["scheme"], str(r["cells"])]
        cells += ["" if x is None else f"{x:{fmt}}" for x in r["runs"]]
        cells += [f"{r['mean']:{fmt}}", f"{r['sd']:.3f}", f"{r['se']:.3f}", f"{r['train_sd']:.3f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def averages_md(rows: list[dict], vs: str | None = None) -> str:
    what, fmt = _what(vs)
    lines = [f"| Scheme ({what}, avg d > 0) | cells | mean | 2 x eval SE |", "|---|---|---|---|"]
    lines += [f"| {r['scheme']} | {r['cells']} | {r['mean']:{fmt}} | {2 * r['se']:.3f} |" for r in rows]
    return "\n".join(lines) + "\n"


def table_md(rows: list[dict], names=("A", "B"), vs: str | None = None) -> str:
    what = _what(vs)[0]
    a, b = names
    lines = [f"| Scheme ({what}, avg d > 0) | cells | {a} | {b} | {b} - {a} | 2 x eval SE |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['scheme']} | {r['cells']} | {r['a']:.3f} | {r['b']:.3f} | {r['diff']:+.3f} | {2 * r['se']:.3f} |"
              for r in rows]
    return "\n".join(lines) + "\n"


def paper_ref(vs: str | None) -> dict[str, float]:
    """The Kinetix paper's Table I average over d > 0 per scheme, or each one's gain over vs."""
    from acnet_jax.kinetix_tables import PAPER  # a heavy import (jax, kinetix), so only when asked

    avg = {s: v[-1] for s, v in PAPER.items()}
    if vs is None:
        return avg
    if vs not in avg:
        raise SystemExit(f"--paper: the paper's Table I has no {vs} row to take gains over")
    return {s: a - avg[vs] for s, a in avg.items() if s != vs}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", metavar="csv",
                    help="one sweep.csv (its averages), two (their difference), three or more (the spread)")
    ap.add_argument("--names", nargs="+", help="one name per csv (default A, B, ...)")
    ap.add_argument("--vs", help="compare each scheme's gain over this one (e.g. naive) instead of its success")
    ap.add_argument("--by-level", action="store_true",
                    help="the spread per level, over the runs that hold it (two csv files or more)")
    ap.add_argument("--tasks", help="comma-separated: only these tasks (levels) count")
    ap.add_argument("--plot", help="with three csv files or more: draw the spread to this PNG (plots.across_runs)")
    ap.add_argument("--paper", action="store_true", help="mark the Kinetix paper's Table I average on --plot")
    ap.add_argument("--out", help="also write the table here")
    args = ap.parse_args(argv)
    names = args.names or [chr(65 + i) for i in range(len(args.runs))]
    if len(names) != len(args.runs):
        raise SystemExit(f"--names: {len(names)} names for {len(args.runs)} csv files")
    if args.by_level and len(args.runs) < 2:
        raise SystemExit("--by-level needs two csv files or more")
    if args.plot and (args.by_level or len(args.runs) < 3):
        raise SystemExit("--plot draws the spread over all tasks: three csv files or more, without --by-level")
    if args.paper and not args.plot:
        raise SystemExit("--paper marks the paper's numbers on --plot: give --plot too")
    runs = [(p, headline(p)) for p in args.runs]
    if args.tasks:
        keep = sweep.pick_tasks(args.tasks, {k[1] for _, h in runs for k in h}, "in none of the csv files")
        runs = [(p, {k: v for k, v in h.items() if k[1] in keep}) for p, h in runs]
    tasks = [{k[1] for k in h} for _, h in runs]
    if len(runs) > 1 and not args.by_level and not set.intersection(*tasks):
        raise SystemExit(f"{' and '.join(args.runs)} share no task: nothing to compare")
    if args.by_level and max(collections.Counter(t for ts in tasks for t in ts).values(), default=0) < 2:
        raise SystemExit(f"{' and '.join(args.runs)}: no task in two of them, nothing to compare")
    if args.vs:
        for path, h in runs:
            if args.vs not in {k[0] for k in h}:
                raise SystemExit(f"--vs {args.vs}: {path} has no headline cell of that scheme")
        runs = [(p, gains(h, args.vs)) for p, h in runs]
    cells = [h for _, h in runs]
    if args.by_level or len(runs) > 2:
        rows = spread(cells, args.by_level)
        md = spread_md(rows, names, args.vs)
        if args.plot:
            what = _what(args.vs)[0]
            shared = set.intersection(*({k[1] for k in h} for h in cells))  # the tasks spread() averages over
            plots.across_runs(rows, names, args.plot, f"{what} across {len(runs)} runs, {len(shared)} tasks",
                              f"{what}, avg over d > 0", paper_ref(args.vs) if args.paper else None,
                              "paper (Table I)", zero=bool(args.vs))
    elif len(runs) == 2:
        md = table_md(compare(*cells), names, args.vs)
    else:
        md = averages_md(averages(cells[0]), args.vs)
    print(md, end="")
    if args.out:
        atomic_file.write_text(args.out, md)


if __name__ == "__main__":
    main()
