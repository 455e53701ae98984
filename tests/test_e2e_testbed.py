"""Small end-to-end run on the real MJX testbed: every stage, resume, the sweep's files, MCAP, and ACNet
smoothing the handoff relative to naive stitching."""
import csv
import dataclasses
import shutil

import jax
import numpy as np
import pytest
from mcap.reader import make_reader

from acnet_jax import checkpoint, pipeline, presets, schemes, sweep
from acnet_jax.config import TrainConfig
from envs.registry import scripted_demos

# CI-sized: a boundary term (paper eq. 7) so that a few hundred ACNet steps visibly shape the handoff.
PRESET = presets.get("tiny", demos=64, eval_envs=32, delays=(0, 2), schemes=("naive", "rtc", "acnet"),
                     train=TrainConfig(batch_size=64, base_epochs=4, extra_epochs=6, num_delays=2,
                                       warmup_steps=5, boundary_weight=1.0))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("run")
    env = presets.make_env(PRESET)
    summary = pipeline.train_run(PRESET, env, run_dir, scripted_demos, seed=0)
    return env, run_dir, summary


@pytest.fixture(scope="module")
def swept(trained, tmp_path_factory):
    env, run_dir, _ = trained
    out = tmp_path_factory.mktemp("sweep")
    run = pipeline.load_run(PRESET, env, run_dir)
    rows = sweep.run_sweep(PRESET, env, run, out, mcap=True, mcap_episodes=2)
    return out, rows


def test_every_stage_writes_a_checkpoint_and_resumes(trained):
    env, run_dir, summary = trained
    for s in pipeline.STAGES:
        assert (run_dir / f"{s}.ckpt").exists()
    # base24's Adam state apart (pipeline.opt_ckpt): the moments of every parameter, and the step count
    b24 = checkpoint.load(run_dir / "base24.ckpt")[0]
    assert set(b24) == {"params"}
    opt = checkpoint.load(pipeline.opt_ckpt(run_dir))[0]
    assert int(opt["step"]) == PRESET.train.base_epochs * (summary["demos"]["chunks"] // PRESET.train.batch_size)
    for k in ("mu", "nu"):
        assert jax.tree.structure(opt[k]) == jax.tree.structure(b24["params"])
    assert summary["demos"]["expert_success"] > 0.9
    assert 0 < summary["params"]["trainable_pct"] < 100
    logs = []
    pipeline.train_run(PRESET, env, run_dir, scripted_demos, seed=0, log=logs.append)
    assert sum("resumed" in line for line in logs) == len(pipeline.STAGES)
    assert not any("epoch" in line for line in logs)


def test_force_removes_every_checkpoint_and_nothing_else(trained, tmp_path):
    """--force (pipeline.remove_checkpoints): the stages' checkpoints and base24's Adam state go, the rest stays."""
    _, run_dir, _ = trained
    run = tmp_path / "run"
    shutil.copytree(run_dir, run)
    ckpts = {run / f"{s}.ckpt" for s in pipeline.STAGES} | {pipeline.opt_ckpt(run)}
    others = {p for p in run.rglob("*") if p.is_file()} - ckpts
    assert all(p.exists() for p in ckpts) and others  # train_summary.json at least
    pipeline.remove_checkpoints(run)
    assert {p for p in run.rglob("*") if p.is_file()} == others


def test_only_the_base_stage_needs_base24_opt(trained, tmp_path):
    """A run dir with base.ckpt resumes every stage without base24_opt.ckpt (a carry may leave it out); one
    that still has to train the base says which file it lacks."""
    env, run_dir, _ = trained
    run = tmp_path / "run"
    shutil.copytree(run_dir, run)
    pipeline.opt_ckpt(run).unlink()
    logs = []
    pipeline.train_run(PRESET, env, run, scripted_demos, seed=0, log=logs.append)
    assert sum("resumed" in line for line in logs) == len(pipeline.STAGES) and not pipeline.opt_ckpt(run).exists()
    (run / "base.ckpt").unlink()
    with pytest.raises(FileNotFoundError, match="base24_opt.ckpt"):
        pipeline.train_run(PRESET, env, run, scripted_demos, seed=0, log=logs.append)
    assert not (run / "base.ckpt").exists()


def test_loaded_run_holds_the_epoch24_base(trained):
    """Scheme naive_base24 deploys base24.ckpt (the base ACNet adapts); a Run built without it says so."""
    env, run_dir, _ = trained
    run = pipeline.load_run(PRESET, env, run_dir)
    want = checkpoint.load(run_dir / "base24.ckpt")[0]["params"]
    got = run.scheme_params("naive_base24")["policy"]
    assert jax.tree.structure(got) == jax.tree.structure(want)
    assert all(np.array_equal(g, w) for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)))
    assert not all(np.array_equal(g, b) for g, b in zip(jax.tree.leaves(got), jax.tree.leaves(run.base)))
    with pytest.raises(ValueError, match="naive_base24.*without base24"):
        dataclasses.replace(run, base24=None).scheme_params("naive_base24")


def test_each_scheme_deploys_the_policy_policy_of_names(trained):
    """scheme_params and the sweep's trace reuse (kinetix_sweep._trace_id) read one map: sync and BID deploy the
    32-epoch base as naive does, ACNet+RTC the adapter as ACNet does."""
    env, run_dir, _ = trained
    run = pipeline.load_run(PRESET, env, run_dir)
    want = {"sync": "base", "naive": "base", "rtc": "base", "rtc_hard": "base", "bid": "base",
            "training_rtc": "training_rtc", "acnet": "acnet", "acnet_rtc": "acnet", "naive_base24": "base24"}
    assert {s: pipeline.policy_of(s) for s in schemes.SCHEMES} == want
    for s, src in want.items():
        got = run.scheme_params(s)["policy"]
        ref = run.scheme_params("acnet")["policy"] if src == "acnet" else getattr(run, src)
        assert all(np.array_equal(g, r) for g, r in zip(jax.tree.leaves(got), jax.tree.leaves(ref))), s


def test_run_fingerprint_names_its_exact_policies(trained):
    """Two loads of one run share a fingerprint; one flipped bit in any policy, or a dropped base24, changes it."""
    env, run_dir, _ = trained
    run = pipeline.load_run(PRESET, env, run_dir)
    fp = run.fingerprint()
    assert pipeline.load_run(PRESET, env, run_dir).fingerprint() == fp and len(fp) == 16
    for field in ("base", "training_rtc", "acnet_trainable", "base24"):
        leaves, tdef = jax.tree.flatten(getattr(run, field))
        x = np.array(leaves[-1])
        x.reshape(-1).view(np.uint8)[0] ^= 1  # one bit of one entry (the lowest mantissa bit, little-endian)
        flipped = dataclasses.replace(run, **{field: jax.tree.unflatten(tdef, leaves[:-1] + [x])})
        assert flipped.fingerprint() != fp, field
    assert dataclasses.replace(run, base24=None).fingerprint() != fp
    # levels=L counts only the first L entries of the leading (Kinetix: level) axis, not the device padding
    def stacked(pad):  # the run as one "level", plus a padding entry
        fields = ("stats", "base", "training_rtc", "acnet_frozen", "acnet_trainable", "base24")
        return dataclasses.replace(run, **{f: jax.tree.map(lambda x: np.stack([x, pad(x)]), getattr(run, f))
                                           for f in fields})
    two, other = stacked(lambda x: x), stacked(np.zeros_like)
    assert two.fingerprint(levels=1) == other.fingerprint(levels=1) and two.fingerprint() != other.fingerprint()
    # the same bytes in another shape are another pytree
    assert pipeline.fingerprint(np.zeros((2, 3), np.float32)) != pipeline.fingerprint(np.zeros((3, 2), np.float32))


def test_sweep_files(swept):
    out, rows = swept
    with open(out / "sweep.csv") as f:
        got = list(csv.DictReader(f))
    assert list(got[0].keys()) == sweep.COLUMNS
    assert {(r["scheme"], int(r["d"])) for r in got} == {(s, d) for s in PRESET.schemes for d in PRESET.delays}
    assert all(int(r["episodes"]) == PRESET.eval_envs for r in got)
    table = (out / "table.md").read_text()
    for label in ("Naive Async", "RTC", "ACNet"):
        assert f"| {label} |" in table
    for png in ("success_vs_delay.png", "jerk_trace.png"):
        assert (out / png).stat().st_size > 5000


def test_mcap_from_the_sweep_reads_back(swept):
    out, _ = swept
    path = out / "mcap" / "acnet_d2.mcap"
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["acnet"]["scheme"] == "acnet" and meta["acnet"]["d"] == "2"
    for ep in ("/ep0", "/ep1"):
        for kind in ("action", "chunk", "delay_action", "switch", "jerk"):
            assert f"{ep}/{kind}" in topics
    counts = summary.statistics.channel_message_counts
    n_actions = counts[topics["/ep0/action"].id]
    assert n_actions >= 1 and counts[topics["/ep0/jerk"].id] == max(n_actions - 2, 0)
    for c in topics.values():
        assert summary.schemas[c.schema_id].encoding == "jsonschema" and c.message_encoding == "json"


def test_acnet_handoff_below_naive(swept):
    _, rows = swept
    by = {(r["scheme"], r["d"]): r for r in rows}
    assert by[("acnet", 2)]["handoff_jump"] < by[("naive", 2)]["handoff_jump"]


def test_corrupt_checkpoint_is_named(trained, tmp_path):
    env, run_dir, _ = trained
    bad = tmp_path / "run"
    bad.mkdir()
    for s in pipeline.STAGES:
        (bad / f"{s}.ckpt").write_bytes((run_dir / f"{s}.ckpt").read_bytes())
    raw = (bad / "acnet.ckpt").read_bytes()
    (bad / "acnet.ckpt").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(checkpoint.CheckpointError, match="acnet.ckpt"):
        pipeline.load_run(PRESET, env, bad)


def test_mismatched_config_is_refused(trained):
    env, run_dir, _ = trained
    other = dataclasses.replace(PRESET, width=PRESET.width * 2)
    with pytest.raises(checkpoint.CheckpointError, match="width"):
        pipeline.load_run(other, env, run_dir)


def test_acnet_gap_variants_resume_and_pair_with_the_sweep(trained, swept):
    """experiments/acnet_gap.py: the 24-epoch adapter starts as the tables' 8-epoch one, its checkpoints resume,
    and its naive@base32 / acnet8@base24 cells are the sweep's naive / acnet cells (same programs, same keys)."""
    from experiments import acnet_gap
    env, run_dir, _ = trained
    tv = acnet_gap.train_variants(PRESET, env, run_dir, scripted_demos, seed=0, log=lambda s: None)
    a8 = checkpoint.load(run_dir / "acnet.ckpt")[3]["history"]
    a24 = tv["history"]["acnet24@base24"]
    assert len(a24) == 3 * len(a8) == 3 * PRESET.train.extra_epochs
    np.testing.assert_allclose([h["loss"] for h in a24[:len(a8)]], [h["loss"] for h in a8], rtol=1e-5)
    assert a24[-1]["loss"] < a24[0]["loss"]
    logs = []
    acnet_gap.train_variants(PRESET, env, run_dir, scripted_demos, seed=0, log=logs.append)
    assert sum("resumed" in line for line in logs) == len(pipeline.STAGES) + 2
    # a variant trained on another base is retrained, not resumed
    stale = run_dir / "gap_acnet8_base32.ckpt"
    params, config, norm, extra = checkpoint.load(stale)
    checkpoint.save(stale, params, {**config, "base_sha256": "0" * 64}, norm, extra)
    logs = []
    again = acnet_gap.train_variants(PRESET, env, run_dir, scripted_demos, seed=0, log=logs.append)
    assert any("trained on another base" in line for line in logs)
    assert sum("resumed" in line for line in logs) == len(pipeline.STAGES) + 1
    assert checkpoint.load(stale)[1] == config
    np.testing.assert_allclose([h["loss"] for h in again["history"]["acnet8@base32"]],
                               [h["loss"] for h in tv["history"]["acnet8@base32"]], rtol=1e-5)
    rows = acnet_gap.sweep_variants(PRESET, env, tv["run"], tv["policies"], log=lambda s: None)
    assert [(r["scheme"], r["d"]) for r in rows] == [(v, d) for v in acnet_gap.VARIANTS for d in PRESET.delays]
    ref = {(r["scheme"], r["d"]): r for r in swept[1]}
    for name, scheme in (("naive@base32", "naive"), ("acnet8@base24", "acnet")):
        for r in (r for r in rows if r["scheme"] == name):
            assert r["success"] == ref[scheme, r["d"]]["success"]
            np.testing.assert_allclose(r["jerk"], ref[scheme, r["d"]]["jerk"], rtol=1e-6)
    table = acnet_gap.table_md(rows, PRESET.delays, tv["history"])
    assert all(v in table for v in acnet_gap.VARIANTS)


def test_replan_probe_reproduces_the_sweeps_cell_at_its_e_and_skips_what_the_schedule_forbids(trained, swept):
    """experiments/replan_probe.py varies e with the sweep's own keys, so at the preset's e it gives the sweep's
    cell; pairs with d > e or d + e > H are never run."""
    from experiments import replan_probe
    env, run_dir, _ = trained
    _, rows = swept
    assert replan_probe.cells(8, [1, 4, 6], [0, 2, 3]) == [(1, 0), (4, 0), (4, 2), (4, 3), (6, 0), (6, 2)]
    run = pipeline.load_run(PRESET, env, run_dir)
    (got,) = replan_probe.probe(PRESET, env, run, ["naive"], [(PRESET.e, 2)], log=lambda m: None)
    (want,) = [r for r in rows if r["scheme"] == "naive" and r["d"] == 2]
    assert got == want
