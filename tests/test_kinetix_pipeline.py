"""The Kinetix benchmark pipeline (acnet_jax.kinetix) on CPU: the `tiny` preset on two real levels.

The `piped` fixture (tests/kinetix_run.py) runs every stage once, stage by stage as on the GPU (experts;
data + policies; sweep); here the whole CLI runs again and must resume everything. Kinetix compiles slowly
on 2 cores (~20-35 s per program with the physics in it; the pipeline has six), so the run takes ~6 minutes
(beside the other xdist worker); the other tests reuse its artifacts. The suite runs on 2 CPU devices
(tests/conftest.py), so the level axis is sharded as on a multi-GPU machine, and the level-group test's one
level, padded to two, reuses the run's compiled programs (but its one-cell-per-call sweep: ~1.5 min). The
sweep reruns on a copy of the run (resume, time budget) are in tests/test_kinetix_sweep_reruns.py and the
pieces that need no run in tests/test_kinetix_stages.py, so that the other worker takes them.

gears is the cheap honest PPO check: a uniform-ish random policy solves it sometimes (~0.13 measured), and
24 tiny PPO updates reach ~0.5; grasp_easy (an RTC level) is not learnt at this budget and gets flagged.
"""
import csv
import json
import shutil

import jax
import numpy as np
import pytest

from acnet_jax import checkpoint, kinetix, kinetix_tables, pipeline, sweep
from acnet_jax import kinetix_policies as kpol
from acnet_jax import kinetix_stages as ks
from acnet_jax import kinetix_sweep as kw
from tests.kinetix_run import LEVELS, mtimes, read_csv


def test_stages_write_artifacts(piped):
    run_dir, out, logs = piped["run"], piped["out"], piped["logs"]
    assert logs["experts_did"] == {"experts": "trained"}
    assert logs["data_did"] == {"experts": "resumed", "data": "collected", "policies": "trained"}
    assert logs["sweep_did"]["sweep"] == "evaluated"
    # the later policy stages' epochs were compiled while base24 trained, and fitted what base24 gave them
    # ... from base24's first epoch on: its own compile had the host's cores to itself
    i = logs["data"].index("[policies] compiling the training_rtc and acnet epochs while base24 trains")
    assert logs["data"][i - 1].startswith("[base] epoch 1/") and logs["data"][i + 1].startswith("[base] epoch 2/")
    assert [ln for ln in logs["data"] if "not fit" in ln] == []
    for name in ("experts/gears.npz", "experts/grasp_easy.npz", "data.json", "base24.ckpt", "base24_opt.ckpt",
                 "base.ckpt", "training_rtc.ckpt", "acnet.ckpt",
                 "sweep.csv", "sweep_cells.jsonl", "sweep_meta.json"):
        assert (run_dir / name).exists(), name
    for name in ("experts.csv", "sweep.csv", "table.md", "success_vs_delay.png", "stages.json"):
        assert (out / name).stat().st_size > 0, name
    assert sorted(p.name for p in (run_dir / "experts").iterdir()) == ["gears.npz", "grasp_easy.npz"]
    assert (run_dir / "experts" / "gears.npz").stat().st_size < 2**20
    # PPO on real Kinetix (test_expert_beats_random... checks it learns): keep_experts actors of 679 -> hidden
    kp = piped["kp"]
    actor = checkpoint.load(run_dir / "experts" / "gears.npz")[0]["actor"]
    assert actor["mlp"]["l0"]["w"].shape == (kp.keep_experts, 679, kp.ppo_hidden)
    assert all(np.isfinite(np.asarray(x, np.float32)).all() for x in jax.tree.leaves(actor))
    # policies are stacked per level: one leading axis of len(levels)
    params, _, norm, _ = checkpoint.load(run_dir / "base.ckpt")
    assert all(x.shape[0] == len(LEVELS) for x in jax.tree.leaves(params))
    assert norm["obs_min"].shape == (len(LEVELS), 679)
    # base24.ckpt holds parameters only (its Adam state is base24_opt.ckpt: 2x the parameters), so it is the
    # size of base.ckpt
    assert set(checkpoint.load(run_dir / "base24.ckpt")[0]) == {"params"}
    sizes = {n: (run_dir / f"{n}.ckpt").stat().st_size for n in ("base24", "base", "base24_opt")}
    assert abs(sizes["base24"] / sizes["base"] - 1) < 0.02 and 1.9 < sizes["base24_opt"] / sizes["base"] < 2.1
    d = json.loads((run_dir / "data.json").read_text())["report"]
    assert d["transitions_per_level"] == 2048 and len(d["episodes"]) == 2 and min(d["episodes"]) > 0


def test_stages_json_rates(piped):
    st = json.loads((piped["out"] / "stages.json").read_text())
    assert set(st) == {"startup", "experts", "data", "policies", "sweep", "total"}
    # startup and total are the latest command's (the fixture's third, the sweep): the levels loaded, then
    # every stage it ran within its total
    assert st["startup"]["levels"] == len(LEVELS) and st["total"]["did"] == piped["logs"]["sweep_did"]
    assert st["total"]["wall_s"] >= st["startup"]["wall_s"] + st["sweep"]["wall_s"]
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
    # that program's wait, split: lowered, then compiled, both after the sweep's start
    (pt,) = sw["program_times"]
    assert (pt["e"], pt["episodes"], pt["k"]) == (1, 16, 2)
    assert pt["lower_s"] > 0 and pt["compile_s"] > 0 and pt["ready_s"] >= pt["lower_s"] + pt["compile_s"]
    # the wait ends after the program is ready (the compile thread hands it over under the GIL), and may begin
    # within microseconds of the sweep's start, so it can exceed ready_s by that hand-off (a race, not a bound)
    assert 0 <= pt["waited_s"] <= pt["ready_s"] + 0.5 and sw["compile_s"] >= pt["lower_s"] + pt["compile_s"]
    # the tiny grid is its headline: done with the last cell, logged after it, timed from the sweep's start
    # and from the command's (past the start-up, within the total)
    log = piped["logs"]["sweep"]
    i = next(i for i, ln in enumerate(log) if ln.startswith("[sweep] headline done: its 7 cells by"))
    assert "(7/7," in log[i - 1] and not any("(7/7," in ln for ln in log[i:])
    assert pt["ready_s"] < sw["headline_s"] <= sw["wall_s"]
    assert st["startup"]["wall_s"] + sw["headline_s"] < sw["headline_at_s"] <= st["total"]["wall_s"]


def test_expert_beats_random_and_flags(piped):
    rows = {r["level"]: r for r in read_csv(piped["out"] / "experts.csv")}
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
    rows = read_csv(piped["out"] / "sweep.csv")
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


def test_resumed_policies_hold_the_epoch24_base(piped):
    """The sweep's Run carries base24 for the naive_base24 scheme: the stacked base24.ckpt, not base.ckpt."""
    from envs.kinetix import KinetixEnv

    kp = piped["kp"]
    env = KinetixEnv(kp.levels[0], action_noise=kp.action_noise, max_steps=kp.max_steps)
    freed = []
    run, _ = kpol.train_policies(kp, env, lambda: pytest.fail("resumed policies asked for data"), piped["run"],
                               jax.random.key(0), log=lambda s: None, on_host_free=lambda: freed.append(1))
    assert freed == [1]  # once, base24 being resumed
    want = checkpoint.load(piped["run"] / "base24.ckpt")[0]["params"]
    got = run.scheme_params("naive_base24")["policy"]
    # the level axis is sharded over every device (2 CPU devices here: tests/conftest.py)
    assert all(len(x.sharding.device_set) == jax.device_count() == 2 for x in jax.tree.leaves(got))
    assert jax.tree.structure(got) == jax.tree.structure(want)
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_array_equal(np.asarray(g)[: len(LEVELS)], w)
    base = jax.tree.leaves(run.scheme_params("naive")["policy"])
    assert any(not np.array_equal(np.asarray(b), np.asarray(g)) for b, g in zip(base, jax.tree.leaves(got)))


def test_table_layout(piped):
    table = (piped["out"] / "table.md").read_text()
    head = [ln for ln in table.splitlines() if ln.startswith("| Method")][0]
    assert head.split("|")[2:7] == [" d=0 ", " d=1 ", " Avg (d>0) ", " Jerk ", " Handoff "]
    naive = [ln for ln in table.splitlines() if ln.startswith("| Naive Async")][0]
    assert "(0.89)" in naive and "(0.74)" in naive and "(0.61)" in naive  # the paper's numbers beside ours
    # smoothness columns: the level mean over d > 0 (here d = 1, e = 1) of the csv's jerk and handoff
    rows = [r for r in read_csv(piped["out"] / "sweep.csv") if r["scheme"] == "naive" and r["d"] == "1"]
    cols = naive.split("|")
    assert float(cols[5]) == pytest.approx(np.mean([float(r["jerk"]) for r in rows]), abs=1e-3)
    assert float(cols[6]) == pytest.approx(np.mean([float(r["handoff_jump"]) for r in rows]), abs=1e-3)
    acnet = [ln for ln in table.splitlines() if ln.startswith("| ACNet")][0]
    assert "(~20)" in acnet


def test_resume_skips_every_stage(piped, capsys, tmp_path):
    run_dir, out = piped["run"], tmp_path / "out"
    shutil.copytree(piped["out"], out)  # the shared out dir stays as the run left it (others read it meanwhile)
    kinetix.main(["--preset", "tiny", "--run-dir", str(run_dir), "--out", str(out), "--stage", "all"])
    printed = capsys.readouterr().out
    assert json.loads(printed.strip().splitlines()[-1]) == {k: "resumed" for k in ks.STAGES}
    assert "[experts] update" not in printed and "compiling" not in printed and "epoch" not in printed
    assert mtimes(run_dir) == piped["mtimes"]


def _write_csv(path, rows):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _group_out(piped, tmp_path, level):
    """A level group's --out dir cut from the full run's outputs (the rows it would hold for `level`)."""
    g = tmp_path / f"out_{level}"
    g.mkdir()
    _write_csv(g / "sweep.csv", [r for r in read_csv(piped["out"] / "sweep.csv") if r["task"] == level])
    meta = json.loads((piped["out"] / "sweep_meta.json").read_text())
    meta["config"]["levels"] = [level]
    (g / "sweep_meta.json").write_text(json.dumps(meta))
    shutil.copy(piped["out"] / "experts.csv", g)  # every level's row: merge takes only the group's own
    return g


def test_level_group_reproduces_its_levels_and_merges(piped, tmp_path):
    """--set subset=gears: the expert is the full run's (its file), data/policies/sweep in group_0/. The group
    reproduces the full run's gears bit for bit, and its outputs merge with grasp_easy's into the full table.

    Random streams are keyed by level (ks.level_keys) and each device runs one level of one program: on the
    suite's 2 CPU devices (tests/conftest.py) the group's level, padded to 2, runs the full run's data and policy
    programs (the same executables, from the suite's compile cache: measured, the data program in 4.4 s against
    the run's 48.6 s to compile, the policy epochs' 3-6 s against 20-32 s). Its sweep runs one cell per call
    (max_delay_batch=1) against the full run's calls vmapped over d = 0, 1: a cell draws the same keys either
    way, so it must give the same episodes.
    """
    assert ks.padded(1) == ks.padded(len(LEVELS)), "tests/conftest.py runs the suite on 2 CPU devices"
    assert any("7 cells of 2 levels (16 episodes, BID 16) in 3 calls of <= 5 delays; compiling 1 programs" in ln
               for ln in piped["logs"]["sweep"])
    assert any("naive e=1 d=0,1  success" in ln for ln in piped["logs"]["sweep"])
    run_dir = tmp_path / "run"
    (run_dir / "experts").mkdir(parents=True)
    shutil.copy(piped["run"] / "experts" / "gears.npz", run_dir / "experts")  # grasp_easy's is not needed
    # env_bench_steps=0: no env-only throughput program (~30 s of compile on 2 cores); it changes no result and
    # the fixture's run covers it (test_stages_json_rates)
    kp = kinetix.get_preset("tiny", ["subset=gears", "env_bench_steps=0", "max_delay_batch=1"])
    assert ks.group_dir(kp) == "group_0" and ks.group_preset(kp).levels == ("gears",)
    logs = []
    did = kinetix.run(kp, run_dir, tmp_path / "out_g", ["data", "policies", "sweep"], log=logs.append)
    assert did == {"experts": "resumed", "data": "collected", "policies": "trained", "sweep": "evaluated"}
    # policies and sweep in one command: the sweep's program was compiled from the policies' shapes while they
    # trained (kinetix_sweep.compile_ahead) and fits them; the bit-for-bit match below holds through it
    assert any("7 cells of 1 levels (16 episodes, BID 16) in 6 calls of <= 1 delays; compiling 1 programs with 2 "
               "threads (1 started ahead)" in ln for ln in logs)
    assert not any("not fit" in ln for ln in logs)  # neither the sweep's programs nor the epochs
    # both started once base24's first epoch had compiled and run, not beside its compile
    i = logs.index("[sweep] compiling its first 1 programs while the policies train")
    assert logs[i - 2].startswith("[base] epoch 1/") and "epochs while base24 trains" in logs[i - 1]
    assert json.loads((tmp_path / "out_g" / "stages.json").read_text())["sweep"]["programs_ahead"] == 1
    g = run_dir / "group_0"
    for name in ("data.json", "base.ckpt", "acnet.ckpt", "sweep.csv", "sweep_cells.jsonl"):
        assert (g / name).exists() and not (run_dir / name).exists(), name
    report = json.loads((g / "data.json").read_text())["report"]
    full_report = json.loads((piped["run"] / "data.json").read_text())["report"]
    assert report["transitions_per_level"] == full_report["transitions_per_level"]
    for k in ("episodes", "demo_success", "obs_mean"):
        assert report[k] == full_report[k][:1], k
    for stage in pipeline.STAGES:
        pg, pf = (jax.tree.leaves(checkpoint.load(d / f"{stage}.ckpt")[0]) for d in (g, piped["run"]))
        assert [x.shape[0] for x in pg] == [1] * len(pg)
        for x, y in zip(pg, pf, strict=True):
            np.testing.assert_array_equal(np.asarray(x[0]), np.asarray(y[0]), err_msg=stage)
    # the cells' unrounded rows (sweep.csv has 6 decimals): the episodes' outcomes exactly; the smoothness
    # metrics to the rounding of the d-vmapped program (measured: up to 5e-6 relative)
    one, batched = ({(c["scheme"], c["e"], c["d"]): [r for r in c["rows"] if r["task"] == "gears"]
                     for c in map(json.loads, p.read_text().splitlines())}
                    for p in (g / "sweep_cells.jsonl", piped["run"] / "sweep_cells.jsonl"))
    assert list(one) == list(batched) and len(one) == 7
    for c in one:
        for a, b in zip(one[c], batched[c], strict=True):
            exact = ("task", "scheme", "d", "e", "episodes", "success", "success_se")
            assert [a[k] for k in exact] == [b[k] for k in exact], (c, a, b)
            for k in ("jerk", "handoff_jump", "mean_length"):
                assert a[k] == pytest.approx(b[k], rel=5e-5), (c, k, a, b)
    assert any(r["success"] > 0 for rs in one.values() for r in rs)  # gears' expert is learnt: not all zeros
    timing = json.loads((g / "sweep_meta.json").read_text())["timing"]
    assert (timing["calls"], timing["programs"]) == (6, 1)
    rows = read_csv(tmp_path / "out_g" / "sweep.csv")
    assert {r["task"] for r in rows} == {"gears"} and len(rows) == len(read_csv(piped["out"] / "sweep.csv")) // 2
    assert "mean of 1 level (gears)" in (tmp_path / "out_g" / "table.md").read_text()

    merged = tmp_path / "merged"
    full = kinetix.get_preset("tiny")
    assert [r["level"] for r in read_csv(tmp_path / "out_g" / "experts.csv")] == ["gears"]
    assert kinetix_tables.merge(full, [tmp_path / "out_g", _group_out(piped, tmp_path, "grasp_easy")], merged) == []
    assert read_csv(merged / "experts.csv") == read_csv(piped["out"] / "experts.csv")  # each group's own level's row
    m = read_csv(merged / "sweep.csv")
    assert [r for r in m if r["task"] == "grasp_easy"] == [r for r in read_csv(piped["out"] / "sweep.csv")
                                                          if r["task"] == "grasp_easy"]
    assert [r for r in m if r["task"] == "gears"] == rows
    table = (merged / "table.md").read_text()
    assert "mean of 2 levels" in table and "Incomplete" not in table and (merged / "success_vs_delay.png").exists()


def test_merge_checks_its_groups(piped, tmp_path):
    full = kinetix.get_preset("tiny")
    gears = _group_out(piped, tmp_path, "gears")
    # one group alone: every cell lacks grasp_easy, so the table has no level means and says so
    missing = kinetix_tables.merge(full, [gears], tmp_path / "m1")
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
    solve = float(read_csv(piped["out"] / "experts.csv")[1]["best_solve"])
    assert "mean of 1 level (grasp_easy)" in table and "Incomplete" not in table
    assert f"| grasp_easy | {solve:.2f} |" in table
    # ... also from groups holding more of the preset's levels: gears' rows are left out of that table
    kinetix.main(["--preset", "tiny", "--run-dir", str(piped["run"]), "--out", str(tmp_path / "m6"),
                  "--merge", str(gears), str(grasp), "--set", "subset=grasp_easy"])
    assert (tmp_path / "m6" / "table.md").read_text() == table
    assert {r["task"] for r in read_csv(tmp_path / "m6" / "sweep.csv")} == {"grasp_easy"}
    # groups swept with other schemes merge: a scheme the merge adds is missing (cells, not a table row),
    # one it drops is left out of the csv
    more = kinetix.get_preset("tiny", ["schemes=sync,naive,rtc,acnet,naive_base24"])
    missing = kinetix_tables.merge(more, [gears, grasp], tmp_path / "m7")
    assert sorted(missing) == [("naive_base24", 1, 0), ("naive_base24", 1, 1)]
    table = (tmp_path / "m7" / "table.md").read_text()
    assert "**Incomplete sweep**: 2 cells" in table and "naive_base24 d=1" in table and "| ACNet |" in table
    assert "| Naive (base24)" not in table
    fewer = kinetix.get_preset("tiny", ["schemes=sync,naive"])
    assert kinetix_tables.merge(fewer, [gears, grasp], tmp_path / "m8") == []
    assert {r["scheme"] for r in read_csv(tmp_path / "m8" / "sweep.csv")} == {"sync", "naive"}
    with pytest.raises(ValueError, match="two groups"):
        kinetix_tables.merge(full, [gears, gears], tmp_path / "m2")
    # DIR:levels takes only those levels from a group: a part of a group rerun joins the rest of the old group
    both = tmp_path / "both"
    shutil.copytree(piped["out"], both)  # one group holding both levels
    assert kinetix_tables.merge(full, [f"{both}:gears", grasp], tmp_path / "m9") == []
    assert kinetix_tables.merge(full, [gears, grasp], tmp_path / "m12") == []
    for name in ("sweep.csv", "table.md", "experts.csv"):
        assert (tmp_path / "m9" / name).read_text() == (tmp_path / "m12" / name).read_text()
    with pytest.raises(ValueError, match="two groups"):
        kinetix_tables.merge(full, [f"{both}:gears,grasp_easy", grasp], tmp_path / "m10")
    with pytest.raises(ValueError, match=r"level\(s\) \['chain_lander'\]"):
        kinetix_tables.merge(full, [f"{gears}:gears,chain_lander", grasp], tmp_path / "m11")
    with pytest.raises(ValueError, match="eval_envs"):
        kinetix_tables.merge(kinetix.get_preset("tiny", ["eval_envs=32"]), [gears], tmp_path / "m3")
    # a level whose expert search tried other PPO knobs (more seeds and steps, another rollout shape and
    # entropy bonus) merges; its experts.csv row keeps its own search. gears' experts.csv is made one from
    # before its search columns but `seeds`: its group's knobs fill them
    meta = json.loads((grasp / "sweep_meta.json").read_text())
    search = {"ppo_seeds": meta["config"]["ppo_seeds"] + 2, "ppo_steps": meta["config"]["ppo_steps"] * 4,
              "ppo_rollout": meta["config"]["ppo_rollout"] * 2, "ppo_ent_coef": 0.05}
    assert "ppo_ent_coef" not in meta["config"]  # an added knob at its default is not stored
    meta["config"].update(search)
    (grasp / "sweep_meta.json").write_text(json.dumps(meta))
    experts = read_csv(grasp / "experts.csv")
    assert list(experts[0]) == list(ks.EXPERTS_CSV)  # the run wrote every column, its knobs in them
    assert [(r["ppo_steps"], r["ppo_ent_coef"]) for r in experts] == [(str(full.ppo_steps), "0.01")] * 2
    for r in experts:
        r.update({ks.EXPERT_SEARCH[k]: str(v) for k, v in search.items()})
    _write_csv(grasp / "experts.csv", experts)
    later = ("ppo_steps", "ppo_envs", "ppo_rollout", "ppo_ent_coef")
    _write_csv(gears / "experts.csv", [{k: v for k, v in r.items() if k not in later}
                                       for r in read_csv(gears / "experts.csv")])
    assert kinetix_tables.merge(full, [gears, grasp], tmp_path / "m13") == []
    merged = {r["level"]: r for r in read_csv(tmp_path / "m13" / "experts.csv")}
    assert [list(r) for r in merged.values()] == [list(ks.EXPERTS_CSV)] * 2  # every column, in order
    want = {"grasp_easy": [str(v) for v in search.values()],
            "gears": [str(full.ppo_seeds), str(full.ppo_steps), str(full.ppo_rollout), "0.01"]}
    assert {lv: [r[ks.EXPERT_SEARCH[k]] for k in search] for lv, r in merged.items()} == want
    assert merged["gears"]["ppo_envs"] == merged["grasp_easy"]["ppo_envs"] == str(full.ppo_envs)
    assert (tmp_path / "m13" / "table.md").read_text() == (tmp_path / "m12" / "table.md").read_text()
    # a group swept without a scheme has no trainable % for it: the other group's stands; a differing % fails
    del meta["pct"]["acnet"]
    (grasp / "sweep_meta.json").write_text(json.dumps(meta))
    assert kinetix_tables.merge(full, [grasp, gears], tmp_path / "m14") == []
    assert (tmp_path / "m14" / "table.md").read_text() == (tmp_path / "m12" / "table.md").read_text()
    meta["pct"]["rtc"] = 50.0
    (grasp / "sweep_meta.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="trainable %"):
        kinetix_tables.merge(full, [gears, grasp], tmp_path / "m15")
    with pytest.raises(ValueError, match="'gears', not one of"):
        kinetix_tables.merge(kinetix.get_preset("tiny", ["levels=grasp_easy"]), [gears], tmp_path / "m4")
    with pytest.raises(FileNotFoundError, match="sweep_meta"):
        kinetix_tables.merge(full, [tmp_path], tmp_path / "m5")
    with pytest.raises(ValueError, match="subset"):
        kinetix.get_preset("tiny", ["subset=chain_lander"])


def test_merge_of_one_output_renders_its_table_digit_for_digit(piped, tmp_path):
    """A table re-rendered by --merge from a run's out dir equals the run's own, also for a success the csv's
    6 decimals round across a 3-decimal boundary (0.9804996: csv 0.980500, 0.981 in both tables), and with a
    rate of 512 episodes as exact (266/512 = 0.51953 is 0.520; 4 decimals gave 0.5195, 0.519)."""
    kp = kinetix.get_preset("tiny")
    rows = sweep.read_csv(piped["out"] / "sweep.csv")
    for r in rows:
        if r["scheme"] == "naive" and (r["d"], r["e"]) == (1, 1):
            r["success"] = 0.9804996
        if r["scheme"] == "naive" and (r["d"], r["e"]) == (0, 1):
            r["success"] = 266 / 512
    meta = json.loads((piped["out"] / "sweep_meta.json").read_text())
    solve = {r["level"]: float(r["best_solve"]) for r in read_csv(piped["out"] / "experts.csv")}
    run_out = tmp_path / "run_out"
    run_out.mkdir()
    kinetix_tables.write_sweep_outputs(kp, rows, meta["pct"], solve, run_out, plot=False)
    shutil.copy(piped["out"] / "sweep_meta.json", run_out)
    shutil.copy(piped["out"] / "experts.csv", run_out)
    assert kinetix_tables.merge(kp, [run_out], tmp_path / "merged") == []
    table = (run_out / "table.md").read_text()
    assert (tmp_path / "merged" / "table.md").read_text() == table
    naive = [ln for ln in table.splitlines() if ln.startswith("| Naive Async")][0]
    assert naive.split("|")[3].strip().startswith("0.981")  # d = 1, as its csv row reads
    assert naive.split("|")[2].strip().startswith("0.520")  # d = 0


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
    best = {r["level"]: float(r["best_solve"]) for r in read_csv(piped["out"] / "experts.csv")}
    assert best["gears"] > best["grasp_easy"]  # the tiny expert learns gears only (test_expert_beats_random...)
    assert res["chosen"] == {"catapult": "gears"} and res["best_solve"] == best
    assert res["levels"] == ["car_launch", "gears"]
    # the candidates' experts.csv, then the group's: its level alone, no car_launch expert needed
    assert [r["level"] for r in read_csv(tmp_path / "out" / "screen" / "experts.csv")] == ["grasp_easy", "gears"]
    assert [r["level"] for r in read_csv(tmp_path / "out" / "experts.csv")] == ["gears"]
    assert sorted(p.name for p in (run_dir / "experts").iterdir()) == ["gears.npz", "grasp_easy.npz"]


def test_stale_artifact_is_an_error(piped, tmp_path):
    kp = kinetix.get_preset("tiny", ["ppo_steps=2048"])
    with pytest.raises(checkpoint.CheckpointError, match="ppo_steps"):
        kinetix.run(kp, piped["run"], tmp_path, ["experts"], log=lambda *_: None)
