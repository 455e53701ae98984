"""`python -m acnet_jax.kinetix`: the Kinetix benchmark end to end (RTC protocol, paper Table I), by stage.

    python -m acnet_jax.kinetix --preset full --run-dir runs/kinetix --stage all
    python -m acnet_jax.kinetix --preset full --run-dir runs/kinetix --stage experts        # or stage by stage
    python -m acnet_jax.kinetix --preset full --run-dir runs/kinetix --stage data,policies
    python -m acnet_jax.kinetix --preset full --run-dir runs/kinetix --stage sweep

Level groups, for device calls shorter than the whole benchmark: each group runs experts (for its levels
that have none yet), data, policies and sweep on its levels in one call, in run-dir/group_<positions>/, and
the groups' --out dirs merge into the full table (cells count only once every level has them):

    python -m acnet_jax.kinetix --preset full --out runs/g0 --set subset=grasp_easy,hard_lunar_lander --deadline-s 440
    python -m acnet_jax.kinetix --preset full --out experiments/results/kinetix --merge runs/g0 runs/g1 runs/g2
    python -m acnet_jax.kinetix --preset full --out OUT --merge runs/g0:mjc_half_cheetah,mjc_swimmer runs/g0a runs/g1

(`DIR:a,b` takes only levels a and b from a group: a part of a group rerun in a shorter device call
replaces those levels' rows, the other levels come from the old group.)

A stage whose artifact is in the run dir is skipped (made with other knobs: an error naming them);
`--force` redoes the named stages and every later one. Budgets are knobs of KinetixPreset
(acnet_jax.kinetix_stages), e.g. `--set ppo_steps=33554432 demo_transitions=262144`.

Run dir: experts/<level>.npz (one level's kept PPO actors, bfloat16, ~1 MB, + solve rates; keyed by the
level, so any run or group that needs that level reuses it), data.json (the imitation data itself is
regenerated from the experts and the seed whenever a policy stage must train), base24 / base /
training_rtc / acnet .ckpt (stacked per level; base24's Adam state apart in base24_opt.ckpt, which only
the base stage reads: a run dir with base.ckpt needs it no more), sweep_cells.jsonl (finished (scheme, e,
d) cells, each with the fingerprint of the policies it was swept with: the sweep resumes cell by cell, also
on a fresh machine whose retrained policies have the same fingerprint), sweep_meta.json (complete or not),
sweep.csv when the sweep is complete.
Outputs (--out): experts.csv, sweep.csv, table.md, success_vs_delay.png, success_vs_horizon.png (the full
grid's e > max(1, d) cells, once some are complete), stages.json (each stage's, and the latest command's
`startup` and `total` wall time; the sweep's `headline_at_s`: from the command's start to its last headline
cell, when that command finished the headline).

Budgets from throughput (`--preset probe` measures every rate below into stages.json; L = 12 levels):
  experts   T = L * ppo_seeds * ppo_steps / X_ppo                       (experts.env_steps_per_s)
  data      T = L * demo_transitions / X_data                           (data.env_steps_per_s)
  policies  T = demo_transitions / batch_size * (32 t_base + 8 t_rtc + 8 t_acnet), t_* = seconds per
            vmapped step = policies.epoch_s[stage][-1] / steps_per_level_per_epoch[stage]
  sweep     T = sum over calls of k * L * eval_envs * max_steps / X_eval(scheme, e, k)   (sweep.per_scheme;
            a call runs k <= max_delay_batch cells of one (scheme, e), one per d; the policy runs every e
            steps and the physics is faster per env at more envs, so X_eval grows with e and k); cells per
            scheme: 24 (full grid) or 5 (headline), sync 8 or 4; the full preset's grid is 80 calls of 24
            programs (kinetix_sweep.plan_calls), 168 of 16 with max_delay_batch=1 (8 schemes)
plus the compile times (compile_s), overlapped where the code can: the sweep's programs compile in threads
ahead of their cells, the first compile_workers of them while the policies train, and Training-time RTC's and
ACNet's epochs while base24 trains (`compile_ahead`, from session 73 on; the runs below waited for them: 193 s at
the sweep's start and ~77 s in those two stages' first epochs on an H100), both from base24's first epoch on
(session 74: started before it, they made base24 ~90 s slower on an H100). Measured on one H100
(experiments/results/kinetix*/): X_ppo 259k env-steps/s (24 runs x 512 envs; experts stage 288 s, 269.5 s in
experiments/results/kinetix/stage_times_s69/; 178k at 8 runs), X_data 222k (data 26 s), policies 37 vmapped
steps/s at batch 512 for base and Training-time RTC, 25 for ACNet (K = 4): ~7.3 min for 12 levels by those
rates, 529 s (8.8 min) measured whole with the compiles (experiments/results/kinetix/pipeline_s71/); on one
H200 357-416 s at 45 and 33 steps/s (stage_times_s68/, pipeline_s70/); a 4-level group: policies 3.6 min,
X_eval 80-110k env-steps/s (2048 envs: one cell per call, e = 1..4; RTC's VJP: 44-85k) and 113-122k at e = 1
with two d's per call (RTC 55k), env-only 137k, so 5-12 s per cell: the full grid does not fit the ~25 min for
12 levels (sweep_budget_s bounds it; headline cells run first). With every scheme's policy in the loop, the
12-level sweep at the full preset's 512 episodes (BID 128) is 6.8-9.3 min for the headline and 25.3-42.1 min
for the full grid, before compile, on one H200 (experiments/results/kinetix/env_scaling_s67/). The whole
12-level pipeline at the default budget, one command on one H200: ~21.7 min (the stages' 20.3 min measured,
the start's ~80 s estimated), the sweep 36 of the headline's 39 cells
(experiments/results/kinetix/pipeline_s70/); on one H100 with sweep_budget_s=300: 20.5 min measured, the start
41.1 s, 16 cells (pipeline_s71/).
"""
from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import json
import pathlib
import sys
import time

_T_IMPORT = time.perf_counter()  # under `python -m`, the process's start near enough: before jax's import

import jax
import numpy as np

from acnet_jax import atomic_file, pipeline, sweep
from acnet_jax import kinetix_policies as kpol
from acnet_jax import kinetix_stages as ks
from acnet_jax import kinetix_sweep as kw
from acnet_jax import kinetix_tables as ktab
from acnet_jax.kinetix_stages import STAGES, KinetixPreset
from envs.kinetix import SHIPPED_LEVELS, SUBSTITUTE_CANDIDATES

PRESETS = {
    # The one-session default (~25 min on one H100), sized from the probe's throughputs (module docstring).
    "full": KinetixPreset(),
    # The reference protocol's sizes (REFERENCE §5): 8 seeds x 65.5M PPO steps per level, 256 envs x 256 steps,
    # ~1M transitions per level, 2048 episodes per cell for every scheme, no sweep budget. Hours on one H100.
    "reference": KinetixPreset(ppo_steps=1000 * 65_536, ppo_seeds=8, ppo_envs=256, ppo_rollout=256,
                               expert_eval_envs=1024, keep_experts=4, demo_transitions=1_048_576, eval_envs=2048,
                               bid_eval_envs=2048, sweep_budget_s=0.0),
    # Full shapes, minimal budgets: every stage's throughput and compile time on a new device. Two epochs per
    # policy stage, so the second is timed without its compile; one e (= 2) for the sweep.
    "probe": KinetixPreset(ppo_steps=2 * 65_536, demo_transitions=512 * 256, base_epochs=2, extra_epochs=2,
                           delays=(2,), grid="headline"),
    # CPU smoke test (minutes on 2 cores): two levels, 64-step episodes, everything tiny.
    "tiny": KinetixPreset(levels=("gears", "grasp_easy"), max_steps=64, ppo_steps=32 * 32 * 24, ppo_seeds=1,
                          ppo_envs=32, ppo_rollout=32, ppo_hidden=64, ppo_minibatches=4, expert_eval_envs=96,
                          keep_experts=1, demo_transitions=2048, demo_envs=16, width=32, depth=2, heads=2,
                          latent_tokens=2, backbone_hidden=64, batch_size=128, base_epochs=2, extra_epochs=1,
                          num_delays=2, warmup_steps=5, eval_envs=16, bid_eval_envs=16, sweep_budget_s=0.0,
                          delays=(0, 1), grid="headline",
                          schemes=("sync", "naive", "rtc", "acnet"), env_bench_steps=16, compile_workers=2),
}


def _parse_bool(item: str, v: str) -> bool:
    if v.lower() not in ("true", "false", "1", "0"):
        raise ValueError(f"bad override {item!r}: a bool is true, false, 1 or 0")
    return v.lower() in ("true", "1")


def get_preset(name: str, overrides=()) -> KinetixPreset:
    """A named preset with `name=value` overrides (tuples comma-separated)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose from {', '.join(PRESETS)}")
    types = {f.name: f.type for f in dataclasses.fields(KinetixPreset)}
    kw = {}
    for item in overrides:
        k, sep, v = item.partition("=")
        if not sep or k not in types:
            raise ValueError(f"bad override {item!r}: use name=value with name in {', '.join(types)}")
        t = types[k]
        if t.startswith("tuple"):
            kw[k] = tuple(int(x) if "int" in t else x for x in v.split(",") if x)
        else:
            kw[k] = _parse_bool(item, v) if t == "bool" else {"int": int, "float": float, "str": str}[t](v)
    return dataclasses.replace(PRESETS[name], **kw)


def parse_stages(text: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    if names == ["all"]:
        return list(STAGES)
    bad = [s for s in names if s not in STAGES]
    if bad or not names:
        raise ValueError(f"unknown stage(s) {bad or text!r}; use all or a comma list of {', '.join(STAGES)}")
    return [s for s in STAGES if s in names]


def _read_cells(path: pathlib.Path, log=print) -> list[dict]:
    """sweep_cells.jsonl's finished cells, one JSON line each (appended as they finish). A run stopped in the
    middle of an append leaves a torn last line: that cell is dropped, and the file rewritten without it so
    that the next append starts on a line of its own. A bad line before the last one is corruption: refused."""
    lines = path.read_text().splitlines()
    cells = []
    for i, line in enumerate(lines):
        try:
            cells.append(json.loads(line))
        except json.JSONDecodeError as e:
            if i < len(lines) - 1:
                raise ValueError(f"{path}: line {i + 1} is not a sweep cell (corrupt file?): {e}") from None
            log(f"[sweep] {path}: dropped its torn last line (a run stopped mid-write); that cell is swept again")
            atomic_file.write_text(path, "".join(ln + "\n" for ln in lines[:-1]))
    return cells


class _Stages:
    """stages.json: one entry per stage (device, command, wall time, rates), kept across commands; `startup`
    and `total` (see `run`) are the latest command's."""

    def __init__(self, path: pathlib.Path, command: str):
        self.path, self.command = path, command
        self.data = json.loads(path.read_text()) if path.exists() else {}

    def record(self, stage: str, wall_s: float, **info) -> None:
        prov = pipeline.provenance()
        self.data[stage] = {"command": self.command, "device": prov["device"], "num_devices": prov["num_devices"],
                            "commit": prov["commit"], "jax": prov["jax"], "date": prov["date"],
                            "wall_s": round(wall_s, 2), **info}
        atomic_file.write_text(self.path, json.dumps(self.data, indent=2))


def _artifacts(run_dir: pathlib.Path, stage: str, kp: KinetixPreset) -> list[pathlib.Path]:
    g = run_dir / ks.group_dir(kp)  # a level group's data, policies and sweep live in their own sub-dir
    return {"experts": [ks.expert_path(run_dir, lv) for lv in ks.group_preset(kp).levels], "data": [g / "data.json"],
            "policies": [pipeline._ckpt(g, s) for s in pipeline.STAGES],
            "sweep": [g / "sweep_cells.jsonl", g / "sweep.csv", g / "sweep_meta.json"]}[stage]


def _check_json_config(path: pathlib.Path, want: dict) -> dict:
    meta = json.loads(path.read_text())
    if meta.get("config") != json.loads(json.dumps(want)):
        raise ValueError(f"{path} was made with other knobs ({meta.get('config')} != {want}): "
                         f"use another --run-dir or --force")
    return meta


def run(kp: KinetixPreset, run_dir, out_dir, stages, force: bool = False, log=print, command: str = "",
        deadline_s: float = 0.0, t_start: float | None = None) -> dict:
    """Run (or resume) the named stages; returns {stage: what it did}. See the module docstring.

    deadline_s > 0: no new sweep job starts once this many seconds have passed since the call began (a
    device call of fixed length), on top of kp.sweep_budget_s. t_start: the perf_counter the command's own
    time counts from (default: this call's start; `main` passes the module's import), for stages.json's
    `startup` (to the first stage: imports, the levels loaded and stacked) and `total` (to the end).
    """
    from envs.kinetix import KinetixEnv, stack_levels

    t_call = time.perf_counter()
    t_start = t_call if t_start is None else t_start
    run_dir, out = pathlib.Path(run_dir), pathlib.Path(out_dir)
    kg, idx = ks.group_preset(kp), ks.group_index(kp)  # the level group the later stages run on
    gdir = run_dir / ks.group_dir(kp)
    gdir.mkdir(parents=True, exist_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    if force:
        for s in STAGES[STAGES.index(stages[0]):]:
            if s == "policies":
                pipeline.remove_checkpoints(gdir)
            else:
                for a in _artifacts(run_dir, s, kp):
                    a.unlink(missing_ok=True)
    book = _Stages(out / "stages.json", command)
    envs = [KinetixEnv(lv, action_noise=kp.action_noise, max_steps=kp.max_steps) for lv in kp.levels]
    env, L = envs[0], len(envs)

    def stacked(ix):  # the levels at positions ix as one padded, sharded level axis
        return ks.shard_leading(stack_levels([envs[i] for i in ix]), ks.padded(len(ix)))

    g_levels = stacked(idx)
    if kp.subset:
        log(f"[group] experts, data, policies and sweep on {len(idx)} of {L} levels: {', '.join(ks.level_names(kg))} "
            f"(run dir {gdir})")
    k_exp, k_data, k_pol, k_sweep = jax.random.split(jax.random.key(kp.seed), 4)
    did, memo = {}, {}
    jax.block_until_ready(g_levels)
    book.record("startup", t_up := time.perf_counter() - t_start, levels=len(idx))
    log(f"[start] {len(idx)} levels loaded and stacked {t_up:.1f}s after the command began")

    # ---- experts: one file per level (ks.expert_path); a group trains only its own levels that lack one
    if "experts" in stages:
        todo = [i for i in idx if not ks.expert_path(run_dir, kp.levels[i]).exists()]
        if todo:
            t = time.perf_counter()
            kt = dataclasses.replace(kg, levels=tuple(kp.levels[i] for i in todo))
            experts, report = ks.train_experts(kt, env, stacked(todo), k_exp, log)
            paths = ks.save_experts(run_dir, kt, experts, report)
            size = sum(p.stat().st_size for p in paths)
            book.record("experts", time.perf_counter() - t, levels=list(kt.levels), compile_s=report["compile_s"],
                        env_steps=report["env_steps"], env_steps_per_s=report["env_steps_per_s"],
                        train_s=report["train_s"], eval_s=report["eval_s"], artifact_mb=size / 2**20)
            did["experts"] = "trained"
            log(f"[experts] wrote {len(paths)} files to {paths[0].parent} ({size / 2**20:.1f} MB)")

    def group_experts():
        if "experts" not in memo:
            memo["experts"] = ks.load_experts(run_dir, kg)
        return memo["experts"]

    solve = None  # {level: best expert's solve rate}, for the tables
    if all(ks.expert_path(run_dir, lv).exists() for lv in kg.levels):
        ex_rows = ks.experts_rows(kg, group_experts()[1])
        ktab.write_rows_csv(ex_rows, out / "experts.csv")
        did.setdefault("experts", "resumed")
        solve = {r["level"]: float(r["best_solve"]) for r in ex_rows}
        flagged = [r["level"] for r in ex_rows if r["flag"]]
        log(f"[experts] solve rates: " + ", ".join(f"{n} {v:.2f}" for n, v in solve.items())
            + (f"; flagged (< {kp.flag_solve}): {', '.join(flagged)}" if flagged else ""))

    # ---- data (kept in memory only; regenerated when a policy stage needs it)
    data_path = gdir / "data.json"

    def get_data():
        if "data" not in memo:
            t = time.perf_counter()
            ds, stats, report = kpol.collect_data(kg, env, g_levels, group_experts()[0], k_data, log)
            memo["data"] = (ds, stats, report)
            if data_path.exists():
                old = _check_json_config(data_path, kg.stage_config("data"))["report"]
                if not np.allclose(old["obs_mean"], report["obs_mean"], rtol=1e-4, atol=1e-5):
                    log(f"[data] warning: regenerated data differ from {data_path} (another device?)")
            else:
                atomic_file.write_text(data_path, json.dumps({"config": kg.stage_config("data"), "report": report},
                                                             indent=2))
                book.record("data", time.perf_counter() - t, compile_s=report["compile_s"],
                            env_steps=report["env_steps"], env_steps_per_s=report["env_steps_per_s"],
                            dataset_gb=report["bytes"] / 2**30)
            log(f"[data] demo success " + ", ".join(f"{n} {s:.2f}" for n, s in
                                                    zip(ks.level_names(kg), report["demo_success"])))
        return memo["data"]

    if "data" in stages:
        if data_path.exists():
            _check_json_config(data_path, kg.stage_config("data"))
            did["data"] = "resumed"
        else:
            get_data()
            did["data"] = "collected"

    # ---- policies
    ahead = None  # kinetix_sweep.Programs started before the policies exist
    if "policies" in stages or "sweep" in stages:
        missing = [p for p in _artifacts(run_dir, "policies", kp) if not p.exists()]
        if missing and "policies" not in stages:
            raise FileNotFoundError(f"missing {', '.join(map(str, missing))}: run --stage policies first")
        t = time.perf_counter()
        started = []  # the Programs, once train_policies frees the host (after base24's first epoch)

        def start_sweep():  # the sweep's first programs compile on the host while the policies train
            started.append(kw.compile_ahead(kg, env, g_levels, kpol.abstract_run(kg, env, get_data()[1]), k_sweep))
            log(f"[sweep] compiling its first {len(started[0].started)} programs while the policies train")

        early = (missing and "sweep" in stages and kg.compile_ahead
                 and not _artifacts(run_dir, "sweep", kp)[1].exists())
        try:
            run_obj, info = kpol.train_policies(kg, env, get_data, gdir, k_pol, log,
                                              on_host_free=start_sweep if early else None)
        except BaseException:
            for a in started:
                a.close()
            raise
        ahead = started[0] if started else None
        fp = run_obj.fingerprint(levels=len(idx))  # the real levels', as trained or loaded
        if missing:
            steps = {n: v["steps_per_level"] for n, v in info.items() if "steps_per_level" in v}
            book.record("policies", time.perf_counter() - t, stage_s={n: v["seconds"] for n, v in info.items()},
                        epoch_s={n: v["history"]["epoch_s"] for n, v in info.items() if "steps_per_level" in v},
                        steps_per_level_per_epoch=steps, params=kpol.param_report(run_obj),
                        fingerprint=fp)
        did["policies"] = "trained" if missing else "resumed"

    # ---- sweep
    if "sweep" in stages:
        cells_path, csv_path, meta_path = _artifacts(run_dir, "sweep", kp)
        cfg = kg.stage_config("sweep")
        pct = {s: sweep.trainable_pct(s, run_obj) for s in kg.schemes}

        def put_meta(text: str):  # run dir (resume state) and out dir (what --merge reads)
            atomic_file.write_text(meta_path, text)
            atomic_file.write_text(out / "sweep_meta.json", text)

        if csv_path.exists():
            _check_json_config(meta_path, cfg)
            rows, missing = sweep.read_csv(csv_path), []
            atomic_file.write_text(out / "sweep_meta.json", meta_path.read_text())
            did["sweep"] = "resumed"
        else:
            # a finished cell holds only for the policies it was swept with: on a fresh machine (cells carried
            # back, policies retrained) it is reused only if training reproduced them bit for bit
            done, stale = {}, set()
            if cells_path.exists():
                for c in _read_cells(cells_path, log):
                    if c["config"] == json.loads(json.dumps(cfg)) and "d" in c:
                        if c.get("policies") == fp:
                            done[(c["scheme"], c["e"], c["d"])] = c["rows"]
                        else:
                            stale.add(c.get("policies"))
            if stale:
                log(f"[sweep] {cells_path} holds cells swept with other policies (fingerprint "
                    f"{', '.join(map(str, sorted(stale, key=str)))}, this run's {fp}): sweeping them again")
            if done:
                log(f"[sweep] resuming: {len(done)} cells already done")

            def on_cell(s, e, d, cell_rows):
                with open(cells_path, "a") as f:
                    f.write(json.dumps({"config": cfg, "policies": fp, "scheme": s, "e": e, "d": d,
                                        "rows": cell_rows}) + "\n")
                done[(s, e, d)] = cell_rows
                # csv and table follow every cell: a run stopped at any point leaves what it finished (the
                # plot, ~1 s each, only at the end)
                ktab.write_sweep_outputs(kg, [r for rs in done.values() for r in rs], pct, solve, out,
                                    missing=[c for c in kw.work_items(kg) if c not in done], plot=False)

            # there from the start: a call cut mid-sweep still leaves a mergeable out dir
            put_meta(json.dumps({"config": cfg, "complete": False, "pct": pct}, indent=2))
            t = time.perf_counter()
            n_before = len(done)
            with concurrent.futures.ThreadPoolExecutor(1) as pool:
                # env-only program compiles beside the sweep's; timed after it, on an idle device
                prog = pool.submit(kw.compile_env_only, env, g_levels, kp.eval_envs, kp.env_bench_steps,
                                   k_sweep) if kp.env_bench_steps else None
                budget = kp.sweep_budget_s
                if deadline_s:
                    left = max(1e-9, deadline_s - (time.perf_counter() - t_call))
                    budget = min(budget, left) if budget else left
                    log(f"[sweep] --deadline-s {deadline_s:.0f}: {left:.0f}s of it left for new cells")
                t_sw = time.perf_counter()
                rows, timing = kw.run_sweep(dataclasses.replace(kg, sweep_budget_s=budget), env, g_levels, run_obj,
                                            k_sweep, dict(done), on_cell, log, ahead)
                # the time target, read off one number: the command's start to the whole headline
                head_at = None if timing["headline_s"] is None else t_sw - t_start + timing["headline_s"]
                bench = kw.env_only_rate(prog.result()) if prog else None
            if bench:
                log(f"[sweep] env-only stepping: {bench['env_steps_per_s']:,.0f} env-steps/s "
                    f"({bench['envs']} envs, compiled in {bench['compile_s']:.1f}s)")
            missing = [tuple(c) for c in timing["missing"]]
            complete = not missing
            if complete:
                sweep.write_csv(rows, csv_path)
            put_meta(json.dumps({"config": cfg, "complete": complete, "timing": timing, "pct": pct}, indent=2))
            book.record("sweep", time.perf_counter() - t, compile_s=timing["compile_s"], run_s=timing["run_s"],
                        env_steps=timing["env_steps"], async_eval_env_steps_per_s=timing["env_steps_per_s"],
                        env_only_env_steps_per_s=bench and bench["env_steps_per_s"], env_only=bench,
                        per_scheme=timing["per_scheme"], calls=timing["calls"], programs=timing["programs"],
                        program_times=timing["program_times"], programs_ahead=timing["programs_ahead"],
                        max_delay_batch=kg.max_delay_batch, fingerprint=fp, cells_resumed=n_before,
                        cells_missing=len(timing["missing"]), budget_s=budget, headline_s=timing["headline_s"],
                        headline_at_s=head_at)
            did["sweep"] = "evaluated" if complete else f"partial ({len(timing['missing'])} cells left)"
        ktab.write_sweep_outputs(kg, rows, pct, solve, out, missing)
        log(f"[sweep] wrote {out / 'sweep.csv'}, {out / 'table.md'}")
        log((out / "table.md").read_text())
    book.record("total", time.perf_counter() - t_start, did=did)
    return did


def screen_substitutes(kp: KinetixPreset, run_dir, out_dir, log=print, command: str = "") -> dict:
    """Experts for every substitute candidate (the experts stage at kp's budget), then the chosen stand-ins:
    {"chosen": {rtc level: candidate}, "best_solve": {candidate: rate}, "levels": the benchmark's levels with
    the chosen ones in place of SUBSTITUTE_LEVELS}; also written to out_dir/substitutes.json."""
    cands = tuple(lv for c in SUBSTITUTE_CANDIDATES.values() for lv in c)
    kc = dataclasses.replace(kp, levels=cands, subset=())
    run(kc, run_dir, out_dir, ["experts"], log=log, command=command)  # writes the candidates' experts.csv
    best = {r["level"]: float(r["best_solve"]) for r in ktab.read_rows_csv(pathlib.Path(out_dir) / "experts.csv")}
    chosen = ks.choose_substitutes(best)
    result = {"chosen": chosen, "best_solve": best, "levels": list(SHIPPED_LEVELS) + list(chosen.values()),
              "flag_solve": kp.flag_solve}
    atomic_file.write_text(pathlib.Path(out_dir) / "substitutes.json", json.dumps(result, indent=2))
    log("[substitutes] " + ", ".join(f"{rtc} -> {lv} ({best[lv]:.2f})" for rtc, lv in chosen.items()))
    return result


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="Kinetix benchmark: PPO experts, imitation data, policies, delay sweep.")
    ap.add_argument("--preset", default="full", choices=sorted(PRESETS))
    ap.add_argument("--run-dir", default="runs/kinetix")
    ap.add_argument("--out", default="experiments/results/kinetix")
    ap.add_argument("--stage", default="all", help="all, or a comma list of " + ", ".join(STAGES))
    ap.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE", help="override preset knobs")
    ap.add_argument("--force", action="store_true", help="redo the named stages and every later one")
    ap.add_argument("--deadline-s", type=float, default=0.0, metavar="S",
                    help="no new sweep job after S seconds since the command started (a fixed-length device call)")
    ap.add_argument("--merge", nargs="+", default=None, metavar="GROUP_OUT",
                    help="instead of running: one table from level groups' --out dirs (runs with --set subset=...) "
                         "over the preset's levels, or over --set subset=... when given (rows of the preset's other "
                         "levels left out); the expert solve rates come from the groups' experts.csv. "
                         "GROUP_OUT:a,b takes only levels a, b from that group (part of a group rerun)")
    ap.add_argument("--screen-substitutes", action="store_true",
                    help="first train the experts of every substitute candidate (envs.kinetix."
                         "SUBSTITUTE_CANDIDATES) that has none in --run-dir, write their experts.csv and the "
                         "chosen stand-ins (kinetix_stages.choose_substitutes) to --out/screen/substitutes.json; "
                         "then run --stage on the chosen four as a level group, in place of SUBSTITUTE_LEVELS")
    ap.add_argument("--xla-cache", default=None, metavar="DIR",
                    help="persistent XLA compilation cache (a rerun, e.g. after a time-out, skips its compiles)")
    args = ap.parse_args(argv)
    if args.xla_cache:
        jax.config.update("jax_compilation_cache_dir", args.xla_cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    kp = get_preset(args.preset, args.set)
    argv = sys.argv[1:] if argv is None else argv
    if args.merge:
        # --set subset: the table is over those levels; the preset's other levels in the groups are left out
        missing = ktab.merge(ks.group_preset(kp), args.merge, args.out, others=ks.level_names(kp))
        print(json.dumps({"merged": len(args.merge), "missing_cells": len(missing)}))
        return
    command, deadline_s = "python -m acnet_jax.kinetix " + " ".join(argv), args.deadline_s
    if args.screen_substitutes:  # then --stage on the chosen four as a level group (a deadline counts from here)
        t0 = time.perf_counter()
        res = screen_substitutes(kp, args.run_dir, pathlib.Path(args.out) / "screen", command=command)
        kp = dataclasses.replace(kp, levels=tuple(res["levels"]), subset=tuple(res["chosen"].values()))
        deadline_s = max(1e-9, deadline_s - (time.perf_counter() - t0)) if deadline_s else 0.0
    did = run(kp, args.run_dir, args.out, parse_stages(args.stage), args.force, command=command,
              deadline_s=deadline_s, t_start=None if args.screen_substitutes else _T_IMPORT)  # not the screen
    print(json.dumps(did))


if __name__ == "__main__":
    kw.cli(main)
