"""Kinetix's outputs: the paper's Table I layout (`table_md`, beside the paper's numbers), a sweep's files
(`write_sweep_outputs`: sweep.csv, table.md, the figures) and `merge`, one table from level groups' out dirs.
"""
from __future__ import annotations

import csv
import json
import pathlib

import numpy as np

from acnet_jax import atomic_file, plots, sweep
from acnet_jax import kinetix_stages as ks
from acnet_jax import kinetix_sweep as kw
from acnet_jax.kinetix_stages import KinetixPreset

# Paper Table I (success at d = 0..4, then the average over d > 0) and ACNet's trained share (REFERENCE §5).
PAPER = {"naive": (.89, .74, .69, .55, .46, .61), "rtc": (.91, .75, .80, .72, .61, .72),
         "training_rtc": (.89, .88, .83, .79, .70, .80), "acnet": (.90, .87, .84, .76, .68, .79)}
PAPER_ACNET_PCT = 20


def write_rows_csv(rows: list[dict], path) -> None:
    with atomic_file.atomic_open(path) as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def read_rows_csv(path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


def levels_phrase(names) -> str:
    """'12 levels', or '1 level (grasp_easy)': a one-level rerun's table and figures name their level."""
    return f"{len(names)} levels" if len(names) != 1 else f"1 level ({names[0]})"


def table_md(kp: KinetixPreset, rows: list[dict], pct: dict, solve: dict | None, missing=()) -> str:
    """Paper Table I layout: level-mean success per d at e = max(1, d), avg over d > 0, trained share.

    solve: {level: its best expert's solve rate} (experts.csv), or None.

    missing: (scheme, e, d) cells not evaluated on every level (a sweep cut by its time budget, or a merge of
    groups swept with different schemes); they show as "–".
    """
    delays = sorted(kp.delays)
    head = kw.level_mean_rows(_complete(rows, missing), lambda d: max(1, d))
    names = ks.level_names(kp)
    out = [f"# Kinetix: success at the first episode end, mean of {levels_phrase(names)}",
           "", f"H = {kp.horizon}, {kp.flow_steps} Euler steps, e = max(1, d), {kp.eval_envs} episodes per level "
           f"per cell (BID {kp.bid_eval_envs}). Each cell: ours (paper Table I). Jerk, Handoff: mean over d > 0 "
           f"of the level-mean jerk and chunk-handoff jump (acnet_jax.metrics; the paper reports success only). "
           f"Params: share trained after the base policy.", ""]
    if missing:
        head_missing = [c for c in missing if c[1] == max(1, c[2]) and c[0] != "sync"]
        out += [f"**Incomplete sweep**: {len(missing)} cells not evaluated on every level (time budget, or a scheme "
                f"some level group was not swept with), {len(head_missing)} of "
                f"them in this table: " + (", ".join(f"{s} d={d}" for s, e, d in head_missing) or "none") + ". "
                f"An average over d > 0 with a missing d is marked *.", ""]
    out += ["| Method | " + " | ".join(f"d={d}" for d in delays) + " | Avg (d>0) | Jerk | Handoff | Params (%) |",
            "|" + "---|" * (len(delays) + 5)]
    schemes = [s for s in kp.schemes if any(r["scheme"] == s for r in head)]
    for s in schemes:
        by_d = {r["d"]: r["success"] for r in head if r["scheme"] == s}
        smooth = [(r["jerk"], r["handoff_jump"]) for r in head if r["scheme"] == s and r["d"] > 0]
        jerk, hand = (f"{v:.3f}" for v in np.mean(smooth, 0)) if smooth else ("–", "–")
        paper = PAPER.get(s)
        cell = lambda v, i: f"{v:.3f}" + (f" ({paper[i]:.2f})" if paper and i is not None else "")  # noqa: E731
        cells = [cell(by_d[d], d if d <= 4 else None) if d in by_d else "–" for d in delays]
        pos = [by_d[d] for d in delays if d > 0 and d in by_d]
        avg = cell(float(np.mean(pos)), 5) if pos else "–"
        if pos and len(pos) < sum(d > 0 for d in delays):
            avg += "*"
        p_pct = f"{pct.get(s, 0):.1f}" + (f" (~{PAPER_ACNET_PCT})" if s == "acnet" else "")
        out.append(f"| {plots.LABEL.get(s, s)} | " + " | ".join(cells) + f" | {avg} | {jerk} | {hand} | {p_pct} |")
    if solve:
        flagged = [n for n in names if n in solve and solve[n] < kp.flag_solve]
        out += ["", f"Levels whose PPO expert solves < {kp.flag_solve} (kept, flagged): "
                + (", ".join(f"{n} ({solve[n]:.2f})" for n in flagged) or "none")]
    out += ["", "## Per level: success averaged over d > 0 at e = max(1, d)", "",
            "| Level | Expert | " + " | ".join(plots.LABEL.get(s, s) for s in schemes) + " |",
            "|" + "---|" * (len(schemes) + 2)]
    for n in names:
        ex = f"{solve[n]:.2f}" if solve and n in solve else "–"
        vals = []
        for s in schemes:
            v = [r["success"] for r in rows if r["task"] == n and r["scheme"] == s and r["d"] > 0
                 and r["e"] == r["d"]]
            vals.append(f"{np.mean(v):.3f}" if v else "–")
        out.append(f"| {n} | {ex} | " + " | ".join(vals) + " |")
    es = sorted({r["e"] for r in rows})
    if len(es) > len({max(1, d) for d in delays}):
        out += ["", "## Full grid: mean success over levels, rows d, columns e", ""]
        grid = {(r["scheme"], r["d"], r["e"]): r["success"] for r in kw.level_mean_rows(_complete(rows, missing))}
        for s in schemes:
            out += [f"**{plots.LABEL.get(s, s)}**", "", "| d \\ e | " + " | ".join(map(str, es)) + " |",
                    "|" + "---|" * (len(es) + 1)]
            out += [f"| {d} | " + " | ".join(f"{grid[(s, d, e)]:.3f}" if (s, d, e) in grid else ""
                                            for e in es) + " |" for d in delays]
            out.append("")
    return "\n".join(out).rstrip() + "\n"


def write_sweep_outputs(kp: KinetixPreset, rows, pct: dict, solve: dict | None, out: pathlib.Path,
                        missing=(), plot: bool = True) -> None:
    sweep.write_csv(kw.sort_rows(kp, rows), out / "sweep.csv")
    # table and figures from the csv's values, so that a --merge of it renders them digit for digit (a csv
    # of 4 decimals, as before session 39, has 0.9805 for 502/512 = 0.98047: 0.981, not 0.980)
    rows = sweep.read_csv(out / "sweep.csv")
    atomic_file.write_text(out / "table.md", table_md(kp, rows, pct, solve, missing))
    if not plot:
        return
    complete = _complete(rows, missing)
    levels = levels_phrase(ks.level_names(kp))
    # the grid's e > max(1, d) cells, once every level has some: a stale figure is not left behind
    if not plots.success_vs_horizon(kw.level_mean_rows(complete), out / "success_vs_horizon.png",
                                    f"Kinetix ({levels}): success vs execution horizon, H={kp.horizon}"):
        (out / "success_vs_horizon.png").unlink(missing_ok=True)
    head = kw.level_mean_rows(complete, lambda d: max(1, d))
    if not head:  # no headline cell complete on every level: no curve to draw (and no stale one left)
        (out / "success_vs_delay.png").unlink(missing_ok=True)
        return
    plots.success_vs_delay(head, out / "success_vs_delay.png",
                           f"Kinetix ({levels}): success vs delay, H={kp.horizon}, e=max(1,d)")


def _cell(r: dict) -> tuple[str, int, int]:
    """The (scheme, e, d) work item a csv row came from (sync's rows repeat its d = 0 cell over d)."""
    return r["scheme"], r["e"], 0 if r["scheme"] == "sync" else r["d"]


def _complete(rows: list[dict], missing) -> list[dict]:
    """The rows of cells not in `missing`: only those enter level means (a merged cell may lack levels)."""
    gone = set(map(tuple, missing))
    return [r for r in rows if _cell(r) not in gone]


def merge(kp: KinetixPreset, group_outs, out_dir, log=print, others=()) -> list:
    """One table from level groups' outputs (`--set subset=...` runs); returns the (scheme, e, d) cells missing.

    Each group's out dir holds sweep.csv and sweep_meta.json; their sweep knobs must equal kp's but for the
    levels, the schemes and the expert search's knobs (ks.EXPERT_SEARCH; so must the trainable % of the
    schemes they share), and together the groups must hold only levels of kp or of `others` (known levels
    outside the table, e.g. the preset's levels outside a --set subset: their rows are left out). A group's
    rows of schemes outside kp.schemes are left out too. A cell counts only when every level of kp has it:
    incomplete ones (a sweep cut by its budget, a scheme some group was not swept with) stay in sweep.csv and
    show as missing in the table. The experts' solve rates come from each group's experts.csv (its own
    levels' rows, with the search that found them), merged into out_dir/experts.csv. An entry
    `DIR:a,b` takes only levels a and b from DIR (each must be in its sweep.csv).
    """
    # schemes may differ: a scheme added later (naive_base24) is missing where not swept; so may the expert
    # search (ks.EXPERT_SEARCH): each level's is in its experts.csv row, which the merged experts.csv keeps
    def knobs(cfg):
        return {k: v for k, v in cfg.items() if k not in ("levels", "subset", "schemes", *ks.EXPERT_SEARCH)}

    want = knobs(json.loads(json.dumps(kp.stage_config("sweep"))))
    names, rows, owner, pct, expert_rows = ks.level_names(kp), [], {}, {}, {}
    for g, take in map(_group_arg, group_outs):
        meta_path = g / "sweep_meta.json"
        if not meta_path.exists() or not (g / "sweep.csv").exists():
            raise FileNotFoundError(f"{g}: no sweep_meta.json / sweep.csv (not a level group's --out dir?)")
        meta = json.loads(meta_path.read_text())
        diff = {k: (v, want.get(k)) for k, v in knobs(meta["config"]).items() if want.get(k) != v}
        if diff:
            raise ValueError(f"{g} was swept with other knobs than --preset/--set give (got, want): {diff}")
        if any(meta["pct"][s] != pct[s] for s in meta["pct"].keys() & pct.keys()):  # a scheme swept by one only
            raise ValueError(f"{g}: trainable % {meta['pct']} differ from another group's {pct}")
        pct = {**meta["pct"], **pct}
        g_rows = sweep.read_csv(g / "sweep.csv")
        if take is not None:
            absent = sorted(set(take) - {r["task"] for r in g_rows})
            if absent:
                raise ValueError(f"{g}:{','.join(take)}: no rows of level(s) {absent} in its sweep.csv")
            g_rows = [r for r in g_rows if r["task"] in take]
        g_rows = [r for r in g_rows if (r["task"] not in others or r["task"] in names) and r["scheme"] in kp.schemes]
        for lv in sorted({r["task"] for r in g_rows}):
            if lv not in names:
                raise ValueError(f"{g} holds level {lv!r}, not one of {names}")
            if lv in owner:
                raise ValueError(f"level {lv!r} is in two groups: {owner[lv]} and {g}")
            owner[lv] = g
        if (g / "experts.csv").exists():
            # an experts.csv older than some search column gets the group's own knob (its experts' files were
            # checked against it when loaded); columns in ks.EXPERTS_CSV's order
            fill = ks.expert_search(meta["config"])
            for r in read_rows_csv(g / "experts.csv"):
                if owner.get(r["level"]) == g:
                    full = {**fill, **r}
                    expert_rows[r["level"]] = {k: full[k] for k in ks.EXPERTS_CSV}
        rows += g_rows
    have: dict = {}
    for r in rows:
        have.setdefault(_cell(r), set()).add(r["task"])
    missing = [c for c in kw.work_items(kp) if have.get(c, set()) != set(names)]
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    expert_rows = [expert_rows[n] for n in names if n in expert_rows]
    if expert_rows:
        write_rows_csv(expert_rows, out / "experts.csv")
    write_sweep_outputs(kp, rows, pct, {r["level"]: float(r["best_solve"]) for r in expert_rows} or None, out,
                        missing)
    log(f"[merge] {len(rows)} rows of {len(owner)}/{len(names)} levels from {len(group_outs)} groups; "
        f"{len(missing)} of {len(kw.work_items(kp))} cells incomplete; wrote {out / 'table.md'}")
    return missing


def _group_arg(arg) -> tuple[pathlib.Path, tuple[str, ...] | None]:
    """A --merge entry: DIR (all its levels) or DIR:a,b (levels a and b only; a path may hold ':' itself)."""
    head, sep, tail = str(arg).rpartition(":")
    if sep and tail and "/" not in tail and not pathlib.Path(arg).exists():
        return pathlib.Path(head), tuple(t for t in tail.split(",") if t)
    return pathlib.Path(arg), None
