"""The Kinetix benchmark pipeline (acnet_jax.kinetix) on CPU: the `tiny` preset on two real levels.

One module fixture runs every stage once, stage by stage as on the GPU (experts; data + policies; sweep),
then the whole CLI again, which must resume everything. Kinetix compiles slowly on 2 cores (~20-35 s per
program with the physics in it; the pipeline has six), so the run takes 5-6 minutes; the other tests
reuse its artifacts (the level-group test and the sweep-batching test compile their own sweep programs).

gears is the cheap honest PPO check: a uniform-ish random policy solves it sometimes (~0.13 measured), and
24 tiny PPO updates reach ~0.5; grasp_easy (an RTC level) is not learnt at this budget and gets flagged.
"""
import csv
import dataclasses
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acnet_jax import checkpoint, data, kinetix, sweep
from acnet_jax import kinetix_stages as ks
from acnet_jax import kinetix_sweep as kw
from envs.kinetix import KinetixEnv, stack_levels

LEVELS = ("gears", "grasp_easy")


@pytest.fixture(scope="module")
def piped(tmp_path_factory):
    run_dir, out = tmp_path_factory.mktemp("run"), tmp_path_factory.mktemp("out")
    kp = kinetix.get_preset("tiny")
    assert kp.levels == LEVELS
    logs = {}
    for name, stages in (("experts", ["experts"]), ("data", ["data", "policies"]), ("sweep", ["sweep"])):
        logs[name] = []
        logs[name + "_did"] = kinetix.run(kp, run_dir, out, stages, log=logs[name].append,
                                          command=f"python -m acnet_jax.kinetix --stage {','.join(stages)}")
    mtimes = _mtimes(run_dir)
    return {"kp": kp, "run": run_dir, "out": out, "logs": logs, "mtimes": mtimes}


def _mtimes(run_dir):
    return {str(p.relative_to(run_dir)): p.stat().st_mtime_ns for p in run_dir.rglob("*") if p.is_file()}


def _csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_stages_write_artifacts(piped):
    run_dir, out, logs = piped["run"], piped["out"], piped["logs"]
    assert logs["experts_did"] == {"experts": "trained"}
    assert logs["data_did"] == {"experts": "resumed", "data": "collected", "policies": "trained"}
    assert logs["sweep_did"]["sweep"] == "evaluated"
    for name in ("experts/gears.npz", "experts/grasp_easy.npz", "data.json", "base24.ckpt", "base.ckpt",
                 "training_rtc.ckpt", "acnet.ckpt",
                 "sweep.csv", "sweep_cells.jsonl", "sweep_meta.json"):
        assert (run_dir / name).exists(), name
    for name in ("experts.csv", "sweep.csv", "table.md", "success_vs_delay.png", "stages.json"):
        assert (out / name).stat().st_size > 0, name
    assert sorted(p.name for p in (run_dir / "experts").iterdir()) == ["gears.npz", "grasp_easy.npz"]
    assert (run_dir / "experts" / "gears.npz").stat().st_size < 2**20
    # policies are stacked per level: one leading axis of len(levels)
    params, _, norm, _ = checkpoint.load(run_dir / "base.ckpt")
    assert all(x.shape[0] == len(LEVELS) for x in jax.tree.leaves(params))
    assert norm["obs_min"].shape == (len(LEVELS), 679)
    d = json.loads((run_dir / "data.json").read_text())["report"]
    assert d["transitions_per_level"] == 2048 and len(d["episodes"]) == 2 and min(d["episodes"]) > 0


def test_stages_json_rates(piped):
    st = json.loads((piped["out"] / "stages.json").read_text())
    assert set(st) == {"experts", "data", "policies", "sweep"}
    for v in st.values():
        assert v["device"].startswith("cpu") and v["wall_s"] > 0 and v["num_devices"] == jax.device_count()
        assert v["command"].startswith("python -m acnet_jax.kinetix")
    assert st["experts"]["env_steps"] == 2 * 24 * 1024 and st["experts"]["env_steps_per_s"] > 0
    assert st["data"]["env_steps_per_s"] > 0
    sw = st["sweep"]
    assert sw["async_eval_env_steps_per_s"] > 0 and sw["env_only_env_steps_per_s"] > 0
    # e = 1 holds d = 0 and 1: one call per scheme, one program (e, 16 episodes, k = 2); sync (naive at d = 0)
    # runs after naive and reuses its d = 0 trace, so it has no call of its own
    assert set(sw["per_scheme"]) == {"naive", "rtc", "acnet"}
    assert (sw["calls"], sw["programs"], sw["max_delay_batch"]) == (3, 1, 5)


def test_expert_beats_random_and_flags(piped):
    rows = {r["level"]: r for r in _csv(piped["out"] / "experts.csv")}
    assert list(rows) == list(LEVELS)
    g = rows["gears"]
    # measured: untrained policy ~0.13, the tiny expert ~0.5 (96 episodes each: SE <= 0.05)
    assert float(g["best_solve"]) > float(g["random_solve"]) + 0.15
    for r in rows.values():
        assert (r["flag"] != "") == (float(r["best_solve"]) < 0.5)
    assert rows["grasp_easy"]["flag"]  # not learnt at this budget: flagged, not dropped
    assert "grasp_easy" in (piped["out"] / "table.md").read_text()


def test_sweep_csv_schema(piped):
    kp = piped["kp"]
    rows = _csv(piped["out"] / "sweep.csv")
    assert list(rows[0]) == sweep.COLUMNS
    # one row per level x scheme x d at the headline e = max(1, d)
    keys = {(r["task"], r["scheme"], int(r["d"]), int(r["e"])) for r in rows}
    assert keys == {(lv, s, d, max(1, d)) for lv in LEVELS for s in kp.schemes for d in kp.delays}
    assert len(rows) == len(keys)
    for r in rows:
        assert r["benchmark"] == "kinetix" and int(r["H"]) == 8 and int(r["episodes"]) == kp.eval_envs
        assert 0.0 <= float(r["success"]) <= 1.0 and 0 < float(r["mean_length"]) <= kp.max_steps
    by = {(r["task"], r["scheme"], int(r["d"])): r for r in rows}
    for lv in LEVELS:  # sync waits for every chunk: it is naive's episode at d = 0, whatever d
        assert by[(lv, "sync", 1)]["success"] == by[(lv, "naive", 0)]["success"]
        assert by[(lv, "sync", 1)]["jerk"] == by[(lv, "naive", 0)]["jerk"]


def test_table_layout(piped):
    table = (piped["out"] / "table.md").read_text()
    head = [ln for ln in table.splitlines() if ln.startswith("| Method")][0]
    assert head.split("|")[2:7] == [" d=0 ", " d=1 ", " Avg (d>0) ", " Jerk ", " Handoff "]
    naive = [ln for ln in table.splitlines() if ln.startswith("| Naive Async")][0]
    assert "(0.89)" in naive and "(0.74)" in naive and "(0.61)" in naive  # the paper's numbers beside ours
    # smoothness columns: the level mean over d > 0 (here d = 1, e = 1) of the csv's jerk and handoff
    rows = [r for r in _csv(piped["out"] / "sweep.csv") if r["scheme"] == "naive" and r["d"] == "1"]
    cols = naive.split("|")
    assert float(cols[5]) == pytest.approx(np.mean([float(r["jerk"]) for r in rows]), abs=1e-3)
    assert float(cols[6]) == pytest.approx(np.mean([float(r["handoff_jump"]) for r in rows]), abs=1e-3)
    acnet = [ln for ln in table.splitlines() if ln.startswith("| ACNet")][0]
    assert "(~20)" in acnet


def test_resume_skips_every_stage(piped, capsys):
    run_dir, out = piped["run"], piped["out"]
    kinetix.main(["--preset", "tiny", "--run-dir", str(run_dir), "--out", str(out), "--stage", "all"])
    printed = capsys.readouterr().out
    assert json.loads(printed.strip().splitlines()[-1]) == {k: "resumed" for k in ks.STAGES}
    assert "[experts] update" not in printed and "compiling" not in printed and "epoch" not in printed
    assert _mtimes(run_dir) == piped["mtimes"]


def test_sweep_resumes_cell_by_cell(piped, tmp_path):
    """Finished (scheme, e, d) cells come back from sweep_cells.jsonl; nothing is recompiled or rerun."""
    run_dir = tmp_path / "run"
    shutil.copytree(piped["run"], run_dir)
    (run_dir / "sweep.csv").unlink()
    (run_dir / "sweep_meta.json").unlink()
    kp = kinetix.get_preset("tiny", ["env_bench_steps=0"])  # a knob that changes no result
    logs = []
    assert kinetix.run(kp, run_dir, tmp_path / "out", ["sweep"], log=logs.append)["sweep"] == "evaluated"
    n_cells = len(kw.work_items(kp))
    assert n_cells == 7  # sync e=1; naive, rtc, acnet at (e, d) = (1, 0), (1, 1)
    assert any(f"resuming: {n_cells} cells" in ln for ln in logs) and not any("compiling" in ln for ln in logs)
    assert _csv(tmp_path / "out" / "sweep.csv") == _csv(piped["out"] / "sweep.csv")


def test_sweep_cut_by_its_budget_writes_a_partial_table_then_resumes(piped, tmp_path):
    """A sweep out of time leaves csv + table of its finished cells, marked incomplete; a later call completes."""
    run_dir = tmp_path / "run"
    shutil.copytree(piped["run"], run_dir)
    (run_dir / "sweep.csv").unlink()
    (run_dir / "sweep_meta.json").unlink()
    cells = (run_dir / "sweep_cells.jsonl").read_text().splitlines()
    (run_dir / "sweep_cells.jsonl").write_text("\n".join(cells[:3]) + "\n")
    kp = kinetix.get_preset("tiny", ["sweep_budget_s=1e-9", "env_bench_steps=0"])  # spent before any new cell
    logs = []
    did = kinetix.run(kp, run_dir, tmp_path / "out", ["sweep"], log=logs.append)
    assert did["sweep"] == "partial (4 cells left)"
    assert not (run_dir / "sweep.csv").exists()
    assert json.loads((run_dir / "sweep_meta.json").read_text())["complete"] is False
    table = (tmp_path / "out" / "table.md").read_text()
    assert "**Incomplete sweep**: 4 cells not evaluated" in table
    first3 = {(json.loads(c)["scheme"], json.loads(c)["e"], json.loads(c)["d"]) for c in cells[:3]}
    assert {(r["scheme"], int(r["e"]), int(r["d"]) if r["scheme"] != "sync" else 0)
            for r in _csv(tmp_path / "out" / "sweep.csv")} == first3
    # the cells arrive (here: restored, as a later call would have written them): the sweep completes
    (run_dir / "sweep_cells.jsonl").write_text("\n".join(cells) + "\n")
    did = kinetix.run(kinetix.get_preset("tiny", ["env_bench_steps=0"]), run_dir, tmp_path / "out", ["sweep"],
                      log=logs.append)
    assert did["sweep"] == "evaluated" and (run_dir / "sweep.csv").exists()
    assert "Incomplete" not in (tmp_path / "out" / "table.md").read_text()
    assert _csv(tmp_path / "out" / "sweep.csv") == _csv(piped["out"] / "sweep.csv")


def test_sweep_batched_over_d_equals_one_cell_per_call(piped, tmp_path):
    """The default sweep runs each e = 1 job's d = 0 and 1 in one call vmapped over d; max_delay_batch=1 (one
    unbatched call per cell) gives the same rows: a cell draws the same keys either way."""
    assert any("7 cells of 2 levels (16 episodes, BID 16) in 3 calls of <= 5 delays; compiling 1 programs" in ln
               for ln in piped["logs"]["sweep"])
    assert any("naive e=1 d=0,1  success" in ln for ln in piped["logs"]["sweep"])
    run_dir = tmp_path / "run"
    shutil.copytree(piped["run"], run_dir)
    for name in ("sweep.csv", "sweep_meta.json", "sweep_cells.jsonl"):
        (run_dir / name).unlink()
    kp = kinetix.get_preset("tiny", ["max_delay_batch=1", "env_bench_steps=0"])
    logs = []
    assert kinetix.run(kp, run_dir, tmp_path / "out", ["sweep"], log=logs.append)["sweep"] == "evaluated"
    assert any("in 6 calls of <= 1 delays; compiling 1 programs" in ln for ln in logs)
    # the cells' unrounded rows (sweep.csv has 4 decimals)
    one, batched = ({(c["scheme"], c["e"], c["d"]): c["rows"] for c in map(json.loads, p.read_text().splitlines())}
                    for p in (run_dir / "sweep_cells.jsonl", piped["run"] / "sweep_cells.jsonl"))
    assert list(one) == list(batched) and len(one) == 7
    for c in one:
        for a, b in zip(one[c], batched[c], strict=True):
            exact = ("task", "scheme", "d", "e", "episodes", "success", "success_se")
            assert [a[k] for k in exact] == [b[k] for k in exact], (c, a, b)
            # the vmapped program rounds differently: measured up to 5e-6 relative
            for k in ("jerk", "handoff_jump", "mean_length"):
                assert a[k] == pytest.approx(b[k], rel=5e-5), (c, k, a, b)
    timing = json.loads((run_dir / "sweep_meta.json").read_text())["timing"]
    assert (timing["calls"], timing["programs"]) == (6, 1)


def _group_out(piped, tmp_path, level):
    """A level group's --out dir cut from the full run's outputs (the rows it would hold for `level`)."""
    g = tmp_path / f"out_{level}"
    g.mkdir()
    rows = [r for r in _csv(piped["out"] / "sweep.csv") if r["task"] == level]
    with open(g / "sweep.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    meta = json.loads((piped["out"] / "sweep_meta.json").read_text())
    meta["config"]["levels"] = [level]
    (g / "sweep_meta.json").write_text(json.dumps(meta))
    shutil.copy(piped["out"] / "experts.csv", g)  # every level's row: merge takes only the group's own
    return g


def test_level_group_runs_on_its_levels_and_merges(piped, tmp_path):
    """--set subset=grasp_easy: the expert is the full run's (its file), data/policies/sweep in group_1/; the
    group's outputs merge with gears' into the full run's table."""
    run_dir = tmp_path / "run"
    (run_dir / "experts").mkdir(parents=True)
    shutil.copy(piped["run"] / "experts" / "grasp_easy.npz", run_dir / "experts")  # gears' is not needed
    kp = kinetix.get_preset("tiny", ["subset=grasp_easy"])
    assert ks.group_dir(kp) == "group_1" and ks.group_preset(kp).levels == ("grasp_easy",)
    logs = []
    did = kinetix.run(kp, run_dir, tmp_path / "out_g", ["data", "policies", "sweep"], log=logs.append)
    assert did == {"experts": "resumed", "data": "collected", "policies": "trained", "sweep": "evaluated"}
    g = run_dir / "group_1"
    for name in ("data.json", "base.ckpt", "acnet.ckpt", "sweep.csv", "sweep_cells.jsonl"):
        assert (g / name).exists() and not (run_dir / name).exists(), name
    params, _, _, _ = checkpoint.load(g / "base.ckpt")
    assert all(x.shape[0] == 1 for x in jax.tree.leaves(params))
    # the group's data come from grasp_easy's expert: its demo success matches that expert's solve rate
    demo = json.loads((g / "data.json").read_text())["report"]["demo_success"]
    full_demo = json.loads((piped["run"] / "data.json").read_text())["report"]["demo_success"]
    assert len(demo) == 1 and abs(demo[0] - full_demo[1]) < 0.2
    rows = _csv(tmp_path / "out_g" / "sweep.csv")
    assert {r["task"] for r in rows} == {"grasp_easy"} and len(rows) == len(_csv(piped["out"] / "sweep.csv")) // 2
    # random streams are keyed by level (ks.level_keys): the group reproduces the full run's grasp_easy policies
    # up to float rounding (1 vmapped level against 2 compiles differently and training amplifies it; measured:
    # relative L2 distance 5e-4..2.5e-3 per stage, against ~1.0 between the two levels' policies) ...
    for stage in ks.POLICY_STAGES:
        pg, pf = (jax.tree.leaves(checkpoint.load(d / f"{stage}.ckpt")[0]) for d in (g, piped["run"]))
        dist = sum(float(np.sum((np.asarray(x[0], np.float64) - np.asarray(y[1], np.float64)) ** 2))
                   for x, y in zip(pg, pf))
        norm = sum(float(np.sum(np.asarray(y[1], np.float64) ** 2)) for y in pf)
        assert (dist / norm) ** 0.5 < 1e-2, stage
    # ... and its rows, where the rounding flips the odd episode (measured: success within one episode, one
    # mean length off by 4.5%)
    full_rows = [r for r in _csv(piped["out"] / "sweep.csv") if r["task"] == "grasp_easy"]
    cell = lambda r: (r["scheme"], r["d"], r["e"], r["episodes"])  # noqa: E731
    assert [cell(r) for r in rows] == [cell(r) for r in full_rows]
    for r, f in zip(rows, full_rows):
        assert abs(float(r["success"]) - float(f["success"])) <= 2 / int(r["episodes"]) + 1e-9, (r, f)
        for k in ("jerk", "handoff_jump", "mean_length"):
            assert float(r[k]) == pytest.approx(float(f[k]), rel=0.1), (k, r, f)
    assert "mean of 1 levels" in (tmp_path / "out_g" / "table.md").read_text()

    merged = tmp_path / "merged"
    full = kinetix.get_preset("tiny")
    assert [r["level"] for r in _csv(tmp_path / "out_g" / "experts.csv")] == ["grasp_easy"]
    assert kinetix.merge(full, [_group_out(piped, tmp_path, "gears"), tmp_path / "out_g"], merged) == []
    assert _csv(merged / "experts.csv") == _csv(piped["out"] / "experts.csv")  # each group's own level's row
    m = _csv(merged / "sweep.csv")
    assert [r for r in m if r["task"] == "gears"] == [r for r in _csv(piped["out"] / "sweep.csv")
                                                     if r["task"] == "gears"]
    assert [r for r in m if r["task"] == "grasp_easy"] == rows
    table = (merged / "table.md").read_text()
    assert "mean of 2 levels" in table and "Incomplete" not in table and (merged / "success_vs_delay.png").exists()


def test_merge_checks_its_groups(piped, tmp_path):
    full = kinetix.get_preset("tiny")
    gears = _group_out(piped, tmp_path, "gears")
    # one group alone: every cell lacks grasp_easy, so the table has no level means and says so
    missing = kinetix.merge(full, [gears], tmp_path / "m1")
    assert len(missing) == len(kw.work_items(full))
    table = (tmp_path / "m1" / "table.md").read_text()
    assert "**Incomplete sweep**: 7 cells" in table and "| Naive Async" not in table
    assert not (tmp_path / "m1" / "success_vs_delay.png").exists()
    # a group over its own levels (--set subset): complete, with its expert's solve rate (the group's
    # experts.csv)
    grasp = _group_out(piped, tmp_path, "grasp_easy")
    kinetix.main(["--preset", "tiny", "--run-dir", str(piped["run"]), "--out", str(tmp_path / "m0"),
                  "--merge", str(grasp), "--set", "subset=grasp_easy"])
    table = (tmp_path / "m0" / "table.md").read_text()
    solve = float(_csv(piped["out"] / "experts.csv")[1]["best_solve"])
    assert "mean of 1 levels" in table and "Incomplete" not in table and f"| grasp_easy | {solve:.2f} |" in table
    # ... also from groups holding more of the preset's levels: gears' rows are left out of that table
    kinetix.main(["--preset", "tiny", "--run-dir", str(piped["run"]), "--out", str(tmp_path / "m6"),
                  "--merge", str(gears), str(grasp), "--set", "subset=grasp_easy"])
    assert (tmp_path / "m6" / "table.md").read_text() == table
    assert {r["task"] for r in _csv(tmp_path / "m6" / "sweep.csv")} == {"grasp_easy"}
    with pytest.raises(ValueError, match="two groups"):
        kinetix.merge(full, [gears, gears], tmp_path / "m2")
    with pytest.raises(ValueError, match="eval_envs"):
        kinetix.merge(kinetix.get_preset("tiny", ["eval_envs=32"]), [gears], tmp_path / "m3")
    with pytest.raises(ValueError, match="'gears', not one of"):
        kinetix.merge(kinetix.get_preset("tiny", ["levels=grasp_easy"]), [gears], tmp_path / "m4")
    with pytest.raises(FileNotFoundError, match="sweep_meta"):
        kinetix.merge(full, [tmp_path], tmp_path / "m5")
    with pytest.raises(ValueError, match="subset"):
        kinetix.get_preset("tiny", ["subset=chain_lander"])


def test_work_items_run_the_headline_first_and_bid_last():
    kp = kinetix.get_preset("tiny", ["schemes=bid,naive,sync,acnet", "delays=0,1,2", "grid=full"])
    items = kw.work_items(kp)
    head = [c for c in items if (c[1] in (1, 2) if c[0] == "sync" else c[1] == max(1, c[2]))]
    assert items[: len(head)] == head                        # e = max(1, d) first, for every scheme
    # naive before sync (sync is naive at d = 0: at e = 1 it reuses naive's d = 0 trace), BID last
    assert [c[0] for c in head] == ["naive"] * 3 + ["sync"] * 2 + ["acnet"] * 3 + ["bid"] * 3
    assert len(items) == len(set(items)) == 8 + 3 * 20  # sync: one per e (1..8); others: 8 + 7 + 5 (e, d) cells
    assert ("sync", 5, 0) in items and ("naive", 6, 2) in items and ("naive", 7, 2) not in items


def test_jobs_batch_consecutive_cells_of_one_scheme_and_e():
    kp = kinetix.get_preset("tiny", ["schemes=acnet,sync,naive", "delays=0,1,2,3", "grid=full", "max_delay_batch=3"])
    items = kw.work_items(kp)
    js = kw.jobs(kp, items)
    assert [(s, e, d) for s, e, ds in js for d in ds] == items       # every cell once, in run order
    assert all(1 <= len(ds) <= 3 for _, _, ds in js)
    assert js[:4] == [("naive", 1, (0, 1)), ("naive", 2, (2,)), ("naive", 3, (3,)), ("sync", 1, (0,))]
    # the grid phase's pieces of (naive, 2) and (naive, 3) are jobs of their own, after every headline cell
    assert js.index(("naive", 2, (0, 1))) > js.index(("acnet", 3, (3,))) and ("naive", 3, (0, 1, 2)) in js
    # e = 4 has d = 0..3: split at max_delay_batch
    assert [ds for s, e, ds in js if (s, e) == ("acnet", 4)] == [(0, 1, 2), (3,)]
    # neighbours of one (scheme, e) only where a piece was full
    assert all(len(a[2]) == 3 for a, b in zip(js, js[1:]) if a[:2] == b[:2])
    assert kw.jobs(dataclasses.replace(kp, max_delay_batch=1), items) == [(s, e, (d,)) for s, e, d in items]
    calls = kw.plan_calls(kp, items)
    by = {(c.scheme, c.e, c.ds): c.run for c in calls}
    assert by[("sync", 1, (0,))] == ()                               # naive's d = 0 at e = 1 is reused
    assert by[("sync", 2, (0,))] == (0,) and by[("naive", 2, (0, 1))] == (1,)  # ... and sync's at e = 2
    assert all(by[("sync", e, (0,))] == () for e in range(5, 9))


def test_full_grid_calls_and_programs():
    """The full preset's grid: 69 calls of 24 programs (e, episodes, k), against 144 one-cell calls of 16."""
    plan = {}
    for k in (1, 5):
        kp = kinetix.get_preset("full", [f"max_delay_batch={k}"])
        calls = [c for c in kw.plan_calls(kp, kw.work_items(kp)) if c.run]
        plan[k] = len(calls), len({c.program for c in calls})
        traces = [("naive" if c.scheme == "sync" else c.scheme, c.e, d) for c in calls for d in c.run]
        assert len(traces) == len(set(traces)) == len({("naive" if s == "sync" else s, e, d)  # each one once
                                                      for s, e, d in kw.work_items(kp)})
    assert plan == {1: (144, 16), 5: (69, 24)}


def test_screen_substitutes_then_the_chosen_group(piped, tmp_path, monkeypatch, capsys):
    """--screen-substitutes: experts for every candidate (here the fixture's two, already trained: reused),
    the best-solved chosen per slot, then --stage on the chosen as a level group of shipped + chosen levels."""
    run_dir = tmp_path / "run"
    shutil.copytree(piped["run"] / "experts", run_dir / "experts")
    cands = {"catapult": ("grasp_easy", "gears")}
    monkeypatch.setattr(kinetix, "SUBSTITUTE_CANDIDATES", cands)
    monkeypatch.setattr(ks, "SUBSTITUTE_CANDIDATES", cands)
    monkeypatch.setattr(kinetix, "SHIPPED_LEVELS", ("car_launch",))
    kinetix.main(["--preset", "tiny", "--run-dir", str(run_dir), "--out", str(tmp_path / "out"),
                  "--screen-substitutes", "--stage", "experts"])
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == {"experts": "resumed"}
    res = json.loads((tmp_path / "out" / "screen" / "substitutes.json").read_text())
    best = {r["level"]: float(r["best_solve"]) for r in _csv(piped["out"] / "experts.csv")}
    assert best["gears"] > best["grasp_easy"]  # the tiny expert learns gears only (test_expert_beats_random...)
    assert res["chosen"] == {"catapult": "gears"} and res["best_solve"] == best
    assert res["levels"] == ["car_launch", "gears"]
    # the candidates' experts.csv, then the group's: its level alone, no car_launch expert needed
    assert [r["level"] for r in _csv(tmp_path / "out" / "screen" / "experts.csv")] == ["grasp_easy", "gears"]
    assert [r["level"] for r in _csv(tmp_path / "out" / "experts.csv")] == ["gears"]
    assert sorted(p.name for p in (run_dir / "experts").iterdir()) == ["gears.npz", "grasp_easy.npz"]


def test_stale_artifact_is_an_error(piped, tmp_path):
    kp = kinetix.get_preset("tiny", ["ppo_steps=2048"])
    with pytest.raises(checkpoint.CheckpointError, match="ppo_steps"):
        kinetix.run(kp, piped["run"], tmp_path, ["experts"], log=lambda *_: None)


# ------------------------------------------------------------------------------------ cheap unit tests

def test_chunk_targets_match_from_episodes():
    """Auto-reset rows cut at episode ends as data.from_episodes cuts separate episodes."""
    T, H = 7, 3
    act = jnp.arange(T, dtype=jnp.float32)[:, None, None] + jnp.array([0.0, 100.0])[None, :, None]  # (T, E=2, 1)
    done = jnp.zeros((T, 2), bool).at[2, 0].set(True).at[5, 0].set(True)  # env 0: episodes 0-2, 3-5, 6-
    chunks, mask = ks._chunk_targets(act, done, H)
    assert chunks.shape == (T, 2, H, 1) and mask.shape == (T, 2, H)
    c, m = np.asarray(chunks[:, 0, :, 0]), np.asarray(mask[:, 0])
    np.testing.assert_array_equal(c[1], [1, 2, 2])      # crosses the end at step 2: padded with the last action
    np.testing.assert_array_equal(m[1], [1, 1, 0])
    np.testing.assert_array_equal(c[2], [2, 2, 2])
    np.testing.assert_array_equal(c[3], [3, 4, 5])      # the next episode starts clean
    np.testing.assert_array_equal(c[6], [6, 6, 6])      # window end: masked, padded
    np.testing.assert_array_equal(m[6], [1, 0, 0])
    # the first episode of env 0 equals data.from_episodes on that episode alone
    st = data.NormStats(jnp.zeros(1), jnp.ones(1), jnp.zeros(1), jnp.ones(1))
    ds, _ = data.from_episodes(np.zeros((1, 3, 1)), np.asarray(act[:3, 0])[None], np.ones((1, 3), bool), H, stats=st)
    np.testing.assert_allclose(np.asarray(data.unnormalize_act(st, ds.chunks))[..., 0], c[:3], atol=1e-6)
    np.testing.assert_array_equal(np.asarray(ds.mask), m[:3])
    np.testing.assert_array_equal(np.asarray(mask[:, 1]).sum(1), [3, 3, 3, 3, 3, 2, 1])  # env 1: no end


def test_expert_keys_are_per_level():
    """A level's PPO seeds draw the same keys whatever levels train beside it (groups train their own)."""
    key = jax.random.key(3)
    two = ks.expert_keys(key, kinetix.get_preset("tiny", ["ppo_seeds=2", "keep_experts=1"]))
    one = ks.expert_keys(key, kinetix.get_preset("tiny", ["ppo_seeds=2", "keep_experts=1", "levels=grasp_easy"]))
    data = lambda k: np.asarray(jax.random.key_data(k))  # noqa: E731
    assert two.shape == (4,) and one.shape == (2,)
    np.testing.assert_array_equal(data(two[2:]), data(one))  # run r: level r // S, seed r % S
    assert not np.array_equal(data(two[:2]), data(one)) and not np.array_equal(data(two[0]), data(two[1]))


def test_experts_one_file_per_level(tmp_path):
    """save_experts writes a file per level; load_experts stacks any of them in the asked order and names
    what is missing or stale."""
    kp = kinetix.get_preset("tiny")  # levels gears, grasp_easy; keep_experts 1
    actor = {"w": jnp.arange(2 * 1 * 3, dtype=jnp.bfloat16).reshape(2, 1, 3)}
    report = {"solve": [[0.5], [0.25]], "random_solve": [0.1, 0.0], "kept": [[0], [0]], "mixture_solve": [0.5, 0.25],
              "final_train_success": [[0.4], [0.2]], "compile_s": 1.0, "train_s": 2.0, "eval_s": 0.5,
              "env_steps": 10, "env_steps_per_s": 5.0, "eval_env_steps": 4}
    paths = ks.save_experts(tmp_path, kp, {"actor": actor, "n_kept": np.array([1, 1], np.int32)}, report)
    assert [p.name for p in paths] == ["gears.npz", "grasp_easy.npz"]
    rev = dataclasses.replace(kp, levels=("grasp_easy", "gears"))
    ex, rep = ks.load_experts(tmp_path, rev)
    np.testing.assert_array_equal(np.asarray(ex["actor"]["w"], np.float32), np.asarray(actor["w"][::-1], np.float32))
    assert ex["actor"]["w"].dtype == jnp.bfloat16 and rep["solve"] == [[0.25], [0.5]]
    assert rep["levels"] == list(rev.levels)
    with pytest.raises(FileNotFoundError, match="no expert for car_launch"):
        ks.load_experts(tmp_path, kinetix.get_preset("tiny", ["levels=gears,car_launch"]))
    with pytest.raises(checkpoint.CheckpointError, match="ppo_steps"):
        ks.load_experts(tmp_path, kinetix.get_preset("tiny", ["ppo_steps=2048"]))
    assert ks.expert_path(tmp_path, "/x/my_level.json").name.startswith("my_level-")


def test_choose_substitutes():
    """The best-solved candidate per missing RTC level; a tie goes to the more alike (earlier) one."""
    from envs.kinetix import SUBSTITUTE_CANDIDATES
    best = {lv: 0.0 for c in SUBSTITUTE_CANDIDATES.values() for lv in c}
    best.update(car_swing_around=0.3, h0_angrybirds=0.3, hard_cartpole_wheels=0.7, h15_swing_up=0.95)
    chosen = ks.choose_substitutes(best)
    assert chosen == {"catapult": "car_swing_around", "cartpole_thrust": "h15_swing_up",
                      "catcher_v3": "hard_pinball", "trampoline": "h14_simple_thruster"}
    best["h0_angrybirds"] = 0.31
    assert ks.choose_substitutes(best)["catapult"] == "h0_angrybirds"
    del best["hard_pinball"]
    with pytest.raises(ValueError, match="hard_pinball"):
        ks.choose_substitutes(best)


def test_with_level_under_vmap():
    envs = [KinetixEnv(lv, max_steps=64) for lv in LEVELS]
    stacked = stack_levels(envs)
    obs = jax.jit(jax.vmap(lambda lv: envs[0].with_level(lv).reset(jax.random.key(0)).obs))(stacked)
    for i, e in enumerate(envs):
        np.testing.assert_allclose(obs[i], e.reset(jax.random.key(0)).obs, rtol=1e-6, atol=1e-6)
    assert not np.allclose(obs[0], obs[1])
    with pytest.raises(ValueError, match="max_steps"):
        stack_levels([envs[0], KinetixEnv("gears", max_steps=32)])


def test_preset_and_cli_parsing():
    kp = kinetix.get_preset("full")
    assert len(kp.levels) == 12 and kp.horizon == 8 and kp.flow_steps == 5 and kp.sweep_budget_s > 0
    ref = kinetix.get_preset("reference")
    assert ref.eval_envs == ref.bid_eval_envs == 2048 and ref.ppo_seeds == 8 and ref.sweep_budget_s == 0
    kp2 = kinetix.get_preset("tiny", ["ppo_steps=4096", "delays=0,2", "schemes=naive,acnet", "lr=0.001"])
    assert kp2.ppo_steps == 4096 and kp2.delays == (0, 2) and kp2.schemes == ("naive", "acnet") and kp2.lr == 1e-3
    assert kinetix.parse_stages("all") == list(ks.STAGES)
    assert kinetix.parse_stages("sweep,data") == ["data", "sweep"]
    with pytest.raises(ValueError, match="nope"):
        kinetix.parse_stages("data,nope")
    with pytest.raises(ValueError, match="bogus"):
        kinetix.get_preset("tiny", ["bogus=1"])
    with pytest.raises(ValueError, match="keep_experts"):
        kinetix.get_preset("tiny", ["keep_experts=3"])
    with pytest.raises(ValueError, match="d > e|d \\+ e"):
        kinetix.get_preset("tiny", ["delays=0,5"])
    with pytest.raises(ValueError, match="schemes"):
        kinetix.get_preset("tiny", ["schemes=naive,magic"])
    # stage configs nest: a later stage depends on every earlier knob; throughput knobs on none
    assert set(kp.stage_config("experts")) < set(kp.stage_config("data")) < set(kp.stage_config("sweep"))
    assert "env_bench_steps" not in kp.stage_config("sweep")


def test_sweep_grid():
    full = kw.sweep_grid(kinetix.get_preset("full"))
    cells = {(d, e) for e, ds in full.items() for d in ds}
    assert cells == {(d, e) for d in range(5) for e in range(max(1, d), 8 - d + 1)} and len(cells) == 24
    head = kw.sweep_grid(kinetix.get_preset("full", ["grid=headline"]))
    assert head == {1: [0, 1], 2: [2], 3: [3], 4: [4]}
    assert kw.branches(kinetix.get_preset("full")) == ["naive", "rtc", "bid", "training_rtc", "acnet", "acnet_rtc"]
