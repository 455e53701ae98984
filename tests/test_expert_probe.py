"""experiments/expert_probe.py: how a PPO expert's episodes end, from its stored file."""
import jax
import numpy as np
import pytest

from acnet_jax import kinetix, ppo
from acnet_jax import kinetix_stages as ks
from envs.kinetix import KinetixEnv
from experiments import expert_probe


def test_summary_splits_the_return_into_its_sparse_end_and_dense_shaping():
    out = {"success": np.array([True, False, False, False]), "sparse": np.array([1.0, -1.0, 0.0, 0.0]),
           "ret": np.array([1.3, -0.8, 0.1, 0.3]), "end_t": np.array([40, 10, 64, 64])}
    s = expert_probe.summary(out, dense_scale=0.1)
    assert (s["success"], s["died"], s["timed_out"], s["death_step"]) == (0.25, 0.25, 0.5, 10.0)
    np.testing.assert_allclose(s["closed"], np.quantile([3.0, 2.0, 1.0, 3.0], [0.1, 0.5, 0.9]))
    assert expert_probe.summary({**out, "sparse": np.zeros(4)}, 0.1)["death_step"] is None


def save_random_gears_expert(run_dir) -> None:
    """A tiny-preset expert file of gears (random init: log_std 0, std 1), stored as the pipeline stores one
    (also used by tests/test_det_check.py)."""
    kp = ks.group_preset(kinetix.get_preset("tiny", ["subset=gears"]))
    env = KinetixEnv("gears")
    params = ppo.init_params(jax.random.PRNGKey(0), env.obs_dim, env.action_dim, ks.ppo_config(kp))
    actor = jax.tree.map(lambda x: np.asarray(x)[None, None], params["actor"])  # (levels, kept slots, ...)
    report = {"solve": [[0.0]], "random_solve": [0.0], "kept": [[0]], "mixture_solve": [0.0],
              "final_train_success": [[0.0]], "compile_s": 1.0, "train_s": 1.0, "eval_s": 1.0, "env_steps": 1,
              "env_steps_per_s": 1.0, "eval_env_steps": 1}
    ks.save_experts(run_dir, kp, {"actor": actor, "n_kept": np.array([1], np.int32)}, report)


def test_probe_reads_a_stored_expert_and_reports_its_std(tmp_path):
    """A tiny-preset expert file (random init: log_std 0, std 1) of gears: the report names the bound dims
    and the std; every episode ends one of three ways; a wrong knob or --episodes is refused."""
    save_random_gears_expert(tmp_path)
    md = tmp_path / "probe.md"
    png = tmp_path / "frames.png"
    expert_probe.main(["gears", "--preset", "tiny", "--run-dir", str(tmp_path), "--episodes", "8", "--out", str(md),
                       "--frames", str(png)])
    text = md.read_text()
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"pictured: `{png}`" in text
    assert "`python -m experiments.expert_probe gears --preset tiny --run-dir" in text  # the call's own args
    assert f", device {jax.devices()[0].platform}:" in text and "{'" not in text  # provenance as prose
    assert "| std | 1.00 | 1.00 | 1.00 | 1.00 | 1.00 | 1.00 |" in text
    row = next(ln for ln in text.splitlines() if ln.startswith("| 0.") or ln.startswith("| 1."))
    success, died, timed_out = map(float, row.strip("|").split("|")[:3])
    assert success + died + timed_out == pytest.approx(1.0)
    with pytest.raises(Exception, match="ppo_steps"):
        expert_probe.main(["gears", "--preset", "tiny", "--set", "ppo_steps=4096", "--run-dir", str(tmp_path),
                           "--out", str(tmp_path / "stale.md")])
    with pytest.raises(SystemExit, match="--episodes must be >= 1, got 0"):
        expert_probe.main(["gears", "--preset", "tiny", "--run-dir", str(tmp_path), "--episodes", "0",
                           "--out", str(tmp_path / "none.md")])
    assert not (tmp_path / "stale.md").exists() and not (tmp_path / "none.md").exists()


def test_episode_states_start_at_reset_stop_at_the_end_and_render():
    """The filmstrip's states: the reset state first, one per step, t frozen at the end; a picture of one is an
    RGB image of the level (background and at least two shape colours)."""
    # the tiny preset's env and actor shapes, as the probe test's --frames: the same program (the suite's cache)
    kp = kinetix.get_preset("tiny")
    env = KinetixEnv("gears", kp.action_noise, kp.max_steps)
    actor = ppo.init_params(jax.random.PRNGKey(0), env.obs_dim, env.action_dim, ks.ppo_config(kp))["actor"]
    states, end = expert_probe.episode(env, actor, jax.random.PRNGKey(1))
    assert 1 <= end <= kp.max_steps
    np.testing.assert_array_equal(states.t, np.minimum(np.arange(kp.max_steps + 1), end))
    first = env.render(jax.tree.map(lambda x: x[0], states))
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3
    np.testing.assert_array_equal(first, env.render(env.reset(jax.random.PRNGKey(2)).state))
    assert len(np.unique(first.reshape(-1, 3), axis=0)) >= 3
