"""The Kinetix benchmark's pieces that need no pipeline run (acnet_jax.kinetix_stages, kinetix_policies,
kinetix_sweep, the acnet_jax.kinetix presets and CLI parsing): the sweep's work items, jobs and call plans,
chunk targets, per-level keys, the experts' files, the substitute choice, levels under vmap. Seconds each on 2
cores (the one jitted Kinetix reset, test_with_level_under_vmap, the longest), so under `pytest -n 2 --dist
loadfile` they run on the worker beside the pipeline file (tests/test_kinetix_pipeline.py) instead of after
its run.
"""
import dataclasses
import pathlib
import subprocess
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from acnet_jax import checkpoint, data, kinetix, kinetix_tables, schemes
from acnet_jax import kinetix_policies as kpol
from acnet_jax import kinetix_stages as ks
from acnet_jax import kinetix_sweep as kw
from envs.kinetix import KinetixEnv, stack_levels
from tests.kinetix_run import LEVELS


def test_work_items_run_the_headline_first_and_bid_last():
    kp = kinetix.get_preset("tiny", ["schemes=bid,naive,sync,acnet", "delays=0,1,2", "grid=full"])
    items = kw.work_items(kp)
    head = [c for c in items if (c[1] in (1, 2) if c[0] == "sync" else c[1] == max(1, c[2]))]
    assert items[: len(head)] == head                        # e = max(1, d) first, for every scheme
    assert kw.headline(kp) == head                           # what run_sweep's "headline done" waits for
    # naive before sync (sync is naive at d = 0: at e = 1 it reuses naive's d = 0 trace), BID last
    assert [c[0] for c in head] == ["naive"] * 3 + ["sync"] * 2 + ["acnet"] * 3 + ["bid"] * 3
    assert len(items) == len(set(items)) == 8 + 3 * 20  # sync: one per e (1..8); others: 8 + 7 + 5 (e, d) cells
    assert ("sync", 5, 0) in items and ("naive", 6, 2) in items and ("naive", 7, 2) not in items


def test_grid_first_moves_those_schemes_grid_cells_right_after_the_headline():
    kp = kinetix.get_preset("tiny", ["schemes=bid,naive,sync,acnet", "delays=0,1,2", "grid=full"])
    base = kw.work_items(kp)
    kf = kinetix.get_preset("tiny", ["schemes=bid,naive,sync,acnet", "delays=0,1,2", "grid=full",
                                     "grid_first=acnet,bid"])
    items, head = kw.work_items(kf), kw.headline(kf)
    assert sorted(items) == sorted(base) and items[: len(head)] == head == kw.headline(kp)
    grid = items[len(head):]
    n_acnet, n_bid = (sum(c[0] == s and c not in head for c in base) for s in ("acnet", "bid"))
    assert {c[0] for c in grid[:n_acnet]} == {"acnet"} and {c[0] for c in grid[n_acnet:n_acnet + n_bid]} == {"bid"}
    # the rest keep their cost order
    assert grid[n_acnet + n_bid:] == [c for c in base[len(head):] if c[0] not in ("acnet", "bid")]
    # not a sweep knob of any stage: runs made with and without it resume and merge as one
    assert kf.stage_config("sweep") == kp.stage_config("sweep")
    for bad, msg in (("grid_first=rtc", r"\['rtc'\] not in schemes"), ("grid_first=acnet,acnet", "repeats")):
        with pytest.raises(ValueError, match=msg):
            kinetix.get_preset("tiny", ["schemes=naive,acnet", bad])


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
    """The full preset's grid (8 schemes): 80 calls of 24 programs (e, episodes, k), against 168 one-cell calls
    of 16."""
    plan = {}
    for k in (1, 5):
        kp = kinetix.get_preset("full", [f"max_delay_batch={k}"])
        calls = [c for c in kw.plan_calls(kp, kw.work_items(kp)) if c.run]
        plan[k] = len(calls), len({c.program for c in calls})
        traces = [("naive" if c.scheme == "sync" else c.scheme, c.e, d) for c in calls for d in c.run]
        assert len(traces) == len(set(traces)) == len({("naive" if s == "sync" else s, e, d)  # each one once
                                                      for s, e, d in kw.work_items(kp)})
    assert plan == {1: (168, 16), 5: (80, 24)}


def test_chunk_targets_match_from_episodes():
    """Auto-reset rows cut at episode ends as data.from_episodes cuts separate episodes."""
    T, H = 7, 3
    act = jnp.arange(T, dtype=jnp.float32)[:, None, None] + jnp.array([0.0, 100.0])[None, :, None]  # (T, E=2, 1)
    done = jnp.zeros((T, 2), bool).at[2, 0].set(True).at[5, 0].set(True)  # env 0: episodes 0-2, 3-5, 6-
    chunks, mask = kpol._chunk_targets(act, done, H)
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


def test_more_ppo_seeds_keep_the_first_ones():
    """ppo_seeds=4 trains each level's two ppo_seeds=2 experts plus two more (a retry for a level whose two
    experts failed; experiments/results/kinetix/ppo_seeds_cpu/). Needs JAX's threefry_partitionable split."""
    key = jax.random.key(3)
    keys = {s: ks.expert_keys(key, kinetix.get_preset("tiny", [f"ppo_seeds={s}", "keep_experts=1"])) for s in (2, 4)}
    per_level = {s: np.asarray(jax.random.key_data(k)).reshape(2, s, -1) for s, k in keys.items()}  # 2 levels
    np.testing.assert_array_equal(per_level[4][:, :2], per_level[2])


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


def test_finite_mean_skips_updates_without_episodes():
    """PPO's success curve is NaN where no episode ended: the per-run tail mean skips those, NaN (no warning)
    for a run with none."""
    curve = np.array([[np.nan, 0.5, 1.0], [np.nan, np.nan, np.nan]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = ks.finite_mean(curve, -1)
        assert ks.finite_mean(curve) == 0.75 and np.isnan(ks.finite_mean([np.nan, np.inf]))
    np.testing.assert_array_equal(got, [0.75, np.nan])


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
    assert kinetix.get_preset("tiny", ["compile_ahead=false"]).compile_ahead is False
    assert kinetix.get_preset("tiny", ["compile_ahead=1"]).compile_ahead is True
    with pytest.raises(ValueError, match="'compile_ahead=yes'.*true, false, 1 or 0"):
        kinetix.get_preset("tiny", ["compile_ahead=yes"])
    with pytest.raises(ValueError, match="compile_ahead must be a bool, got 1"):
        dataclasses.replace(kinetix.get_preset("tiny"), compile_ahead=1)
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


def test_each_scheme_indexes_its_own_branches_in_both_switches():
    """The first-chunk switch holds only the plain samplers some scheme starts from (not RTC's or BID's
    inpainting), and each scheme's two indices still pick its sampler and its first-chunk sampler."""
    kp = kinetix.get_preset("full")
    group, bnames = kw._program_groups(kp)
    assert bnames == {512: ["naive", "rtc", "training_rtc", "acnet", "acnet_rtc"], 128: ["bid", "naive"]}
    assert kw.first_branches(bnames[512]) == ["naive", "training_rtc", "acnet"]
    assert kw.first_branches(bnames[128]) == ["naive"]
    for s in kp.schemes:
        names = bnames[kw.episodes(kp, s)]
        bi, fi = kw._branch_ids(kp, bnames, s)
        b = schemes.SAMPLER.get(s, s)
        assert names[bi] == b and kw.first_branches(names)[fi] == schemes.FIRST_CHUNK.get(b, b)


def test_programs_compiled_ahead_check_the_policies_they_are_given():
    """kinetix_sweep.Programs lowered from kinetix_policies.abstract_run (shapes only, before training) takes a Run
    of real arrays of those shapes, dtypes and shardings, and names what differs otherwise (nothing compiles)."""
    kp = kinetix.get_preset("tiny")
    envs = [KinetixEnv(lv, max_steps=kp.max_steps) for lv in LEVELS]
    levels = ks.shard_leading(stack_levels(envs), ks.padded(len(LEVELS)))
    od, ad = envs[0].obs_dim, envs[0].action_dim
    stats = data.NormStats(*(jnp.zeros((len(LEVELS), n)) for n in (od, od, ad, ad)))
    arun = kpol.abstract_run(kp, envs[0], stats)
    assert ks.padded(len(LEVELS)) == 2 and arun.stats.obs_min.shape == (2, od)
    programs = kw.Programs(kp, envs[0], levels, arun, jax.random.key(0))
    assert programs.started == []

    def real(tree, dtype=None):
        return jax.tree.map(lambda a: jax.device_put(jnp.zeros(a.shape, dtype or a.dtype), a.sharding), tree)

    fields = ("base", "training_rtc", "acnet_frozen", "acnet_trainable", "base24")
    run = dataclasses.replace(arun, **{f: real(getattr(arun, f)) for f in fields})
    key = jax.random.key(0)
    assert programs.misfit(kp, run, key) == ""
    assert programs.misfit(dataclasses.replace(kp, sweep_budget_s=9.0), run, key) == ""  # no program's knob
    assert programs.misfit(dataclasses.replace(kp, eval_envs=32), run, key) == "another preset"
    assert programs.misfit(kp, run, jax.random.key(1)) == "another key"
    adapter = {**run.acnet_trainable, "acnet": real(run.acnet_trainable["acnet"], jnp.float16)}
    why = programs.misfit(kp, dataclasses.replace(run, acnet_trainable=adapter), key)
    assert "['acnet']" in why and "lowered from float32" in why and "given float16" in why
    one = jax.tree.map(lambda x: jax.device_put(x, jax.devices()[0]), run.base)  # not sharded over the 2 devices
    why = programs.misfit(kp, dataclasses.replace(run, base=one, training_rtc=one, base24=one), key)
    assert "['policy']" in why and "SingleDeviceSharding" in why
    x = jnp.zeros(2)
    assert ks.tree_misfit({"a": x}, {"b": x}) == "another pytree: leaves ['a'], ['b']"
    assert ks.tree_misfit([x], (x,)).startswith("another pytree: PyTreeDef([*]) given as PyTreeDef((*,))")


def test_merge_entry_names_a_dir_and_maybe_its_levels(tmp_path):
    """--merge DIR:a,b: the levels after the last ':'; a path that exists (':' in its name) stays whole."""
    colon = tmp_path / "g:0"
    colon.mkdir()
    assert kinetix_tables._group_arg(f"{tmp_path}/g0:gears,grasp_easy") == (tmp_path / "g0", ("gears", "grasp_easy"))
    assert kinetix_tables._group_arg(tmp_path / "g0") == (tmp_path / "g0", None)
    assert kinetix_tables._group_arg(str(colon)) == (colon, None)
    assert kinetix_tables._group_arg(f"{tmp_path}/g:1/out") == (tmp_path / "g:1" / "out", None)  # no levels after ':'


def test_kinetix_modules_import_without_the_testbed_wheels():
    """WHEELS=kinetix (experiments/gpu/wheels.sh) leaves out mujoco, mujoco-mjx, glfw, trimesh and mcap: the
    Kinetix pipeline must import without them (its stages import nothing more lazily: a tiny data + policies +
    sweep run with them blocked ran through, session 19, experiments/results/kinetix/finishing.md,
    "How long a machine stays")."""
    code = """
import importlib.abc, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in {"mujoco", "mcap", "trimesh", "glfw"}:
            raise ImportError("blocked: " + name)
sys.meta_path.insert(0, Block())
import acnet_jax.kinetix, envs.kinetix
print("ok")
"""
    root = str(pathlib.Path(__file__).parents[1])
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=root)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr[-2000:]


def test_added_knob_keeps_older_artifacts_at_its_default(tmp_path):
    """ppo_ent_coef came after expert files were stored without it: at its default (what they were trained
    with) it is left out of every stage's config, so they still load; any other value is in it, so they don't."""
    kp = kinetix.get_preset("tiny")
    hot = kinetix.get_preset("tiny", ["ppo_ent_coef=0.05"])
    assert ks.ppo_config(kp).ent_coef == 0.01 and ks.ppo_config(hot).ent_coef == 0.05
    for stage in ("experts", "data", "policies", "sweep"):
        assert "ppo_ent_coef" not in kp.stage_config(stage) and hot.stage_config(stage)["ppo_ent_coef"] == 0.05
    path = tmp_path / "expert.npz"
    older = {k: getattr(kp, k) for k in ks.expert_config(hot) if k != "ppo_ent_coef"}  # stored before the knob
    checkpoint.save(path, {"w": np.zeros(2)}, older)
    checkpoint.load(path, expected_config=ks.expert_config(kinetix.get_preset("tiny", ["ppo_ent_coef=0.01"])))
    with pytest.raises(checkpoint.CheckpointError, match="ppo_ent_coef"):
        checkpoint.load(path, expected_config=ks.expert_config(hot))
    with pytest.raises(ValueError, match="ent_coef.*-0.1"):
        kinetix.get_preset("tiny", ["ppo_ent_coef=-0.1"])


def test_cli_leaves_without_waiting_for_background_compiles():
    """`python -m acnet_jax.kinetix` (and experiments.env_scaling) exit through kinetix_sweep.cli and leave: a
    sweep cut by its budget leaves compiles running that no cell will use, and a plain exit would join them
    (here a 600-s sleep: the timeout fails the test). An error still exits 1 with its traceback."""
    root = str(pathlib.Path(__file__).parents[1])
    code = """
import concurrent.futures, time
from acnet_jax import kinetix_sweep
pool = concurrent.futures.ThreadPoolExecutor(1)
pool.submit(time.sleep, 600)
pool.shutdown(wait=False, cancel_futures=True)  # as kinetix_sweep.run_sweep leaves its pools
kinetix_sweep.leave(3)
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180, cwd=root)
    assert res.returncode == 3, res.stderr[-2000:]
    assert "[exit] rc 3, not waiting for 1 background threads" in res.stdout
    res = subprocess.run([sys.executable, "-m", "acnet_jax.kinetix", "--preset", "tiny", "--stage", "bogus"],
                         capture_output=True, text=True, timeout=180, cwd=root)
    assert res.returncode == 1 and "bogus" in res.stderr and "Traceback" in res.stderr, res.stderr[-2000:]
    assert "[exit]" not in res.stdout  # no thread left: a plain exit
