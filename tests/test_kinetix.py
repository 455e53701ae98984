"""Kinetix env wrapper (envs/kinetix.py) and PPO (acnet_jax/ppo.py). CPU, small sizes. PPO on real Kinetix
levels is the pipeline's experts stage (tests/test_kinetix_pipeline.py: shapes, learning, flagging).

Kinetix compiles slowly (~15 s per distinct jitted step program on 2 cores), so the env tests share a
few module-level jitted functions instead of jitting per test.
"""
import json
import pathlib
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from envs.base import TimeStep
from envs.kinetix import SHIPPED_LEVELS, SUBSTITUTE_CANDIDATES, SUBSTITUTE_LEVELS, KinetixEnv, available_levels
from acnet_jax.ppo import PPOConfig, evaluate, init_params, make_train, policy_action

SAT = 5.0  # far outside the action bounds: after noise + clipping the command is exactly at the bound
# Constant saturated actions found by enumerating all 64 sign patterns (deterministic: noise clipped away).
GRASP_WIN = jnp.array([SAT, SAT, SAT, -SAT, -SAT, -SAT])   # grasp_easy: goal reached at t = 36
GRASP_LOSE = jnp.array([-SAT] * 6)                          # grasp_easy: a failure end before time-out


@pytest.fixture(scope="module")
def env():
    return KinetixEnv("grasp_easy", max_steps=64)


@pytest.fixture(scope="module")
def run_const(env):
    """Jitted: from `state` (default: reset), run max_steps + 8 steps of a constant action; returns the
    stacked TimeSteps. One compile serves all env tests."""
    @jax.jit
    def _run(state, action, key):
        def body(state, k):
            nts = env.step(state, action, k)
            return nts.state, nts
        _, traj = jax.lax.scan(body, state, jax.random.split(key, env.max_steps + 8))
        return traj

    def run(action, key, state=None):
        return _run(env.reset(key).state if state is None else state, action, key)
    return run


def test_levels_shipped():
    names = available_levels()
    assert len(set(SHIPPED_LEVELS)) == 8 and len(set(SUBSTITUTE_LEVELS)) == 4
    for lv in SHIPPED_LEVELS + SUBSTITUTE_LEVELS:
        assert lv in names
    assert not set(SHIPPED_LEVELS) & set(SUBSTITUTE_LEVELS)
    cands = [lv for c in SUBSTITUTE_CANDIDATES.values() for lv in c]
    assert list(SUBSTITUTE_CANDIDATES) == ["catapult", "cartpole_thrust", "catcher_v3", "trampoline"]
    assert len(set(cands)) == len(cands) and set(cands) <= set(names) and not set(cands) & set(SHIPPED_LEVELS)


def test_substitutes_are_the_committed_screens_choice():
    # the constant must name what the GPU screen chose, in SUBSTITUTE_CANDIDATES' order
    path = pathlib.Path(__file__).parents[1] / "experiments/results/kinetix/groups/kinetix_g2/screen/substitutes.json"
    screen = json.loads(path.read_text())
    assert tuple(screen["chosen"][rtc] for rtc in SUBSTITUTE_CANDIDATES) == SUBSTITUTE_LEVELS
    assert all(lv in SUBSTITUTE_CANDIDATES[rtc] for rtc, lv in screen["chosen"].items())
    assert tuple(screen["levels"][8:]) == SUBSTITUTE_LEVELS


def test_shapes_and_fields(env):
    ts = env.reset(jax.random.key(0))
    assert isinstance(ts, TimeStep)
    assert env.name == "grasp_easy" and env.obs_dim == 679 and ts.obs.shape == (679,)
    assert env.action_dim == 6 and env.max_steps == 64 and env.translational_dims == (0, 1)
    assert env.static_params.frame_skip == 2 and env.static_params.num_polygons == 12
    assert not bool(ts.done) and not bool(ts.success) and int(ts.t) == 0
    # fixed level: reset ignores the key
    ts2 = env.reset(jax.random.key(123))
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.array_equal(a, b)), ts, ts2))


def test_level_built_on_host_lands_on_the_default_device(env):
    # KinetixEnv loads a level on the CPU backend, then moves it: it must end on the default device (here the
    # suite's second CPU device, tests/conftest.py), uncommitted (so sharded programs can take it), the same
    dev = jax.devices()[-1]
    with jax.default_device(dev):
        env1 = KinetixEnv("grasp_easy", max_steps=64)
    built = (env1.level, env1._reset_obs)
    assert all(x.devices() == {dev} and not x.committed for x in jax.tree.leaves(built))
    same = jax.tree.map(lambda a, b: a.dtype == b.dtype and bool(np.array_equal(a, b)), built,
                        (env.level, env._reset_obs))
    assert jax.tree.all(same)


def test_noise_before_clipping(env):
    keys = jax.random.split(jax.random.key(1), 256)
    pa = jax.vmap(env.process_action, in_axes=(None, 0))
    # saturated commands: noise is added first, so clipping removes it entirely
    hi = pa(jnp.array([SAT] * 6), keys)
    lo = pa(jnp.array([-SAT] * 6), keys)
    np.testing.assert_array_equal(hi, 1.0)
    np.testing.assert_array_equal(lo, np.array([-1.0] * 4 + [0.0] * 2) * np.ones((256, 1)))
    # at zero the noise shows: std ~0.1 on motors; thrusters are clipped at 0 about half the time
    z = pa(jnp.zeros(6), keys)
    assert 0.07 < float(z[:, :4].std()) < 0.13
    frac0 = float((z[:, 4:] == 0.0).mean())
    assert 0.35 < frac0 < 0.65 and float(z[:, 4:].min()) == 0.0
    assert KinetixEnv.__init__.__defaults__ == (0.1, 256)


def test_step_noise_is_only_randomness(env, run_const):
    a = run_const(GRASP_WIN, jax.random.key(0))
    b = run_const(GRASP_WIN, jax.random.key(7))  # different noise, but clipped away
    np.testing.assert_array_equal(a.obs, b.obs)
    c = run_const(jnp.zeros(6), jax.random.key(0))
    d = run_const(jnp.zeros(6), jax.random.key(7))
    assert not np.array_equal(c.obs[5], d.obs[5])


def test_success_end_and_sticky(env, run_const):
    traj = run_const(GRASP_WIN, jax.random.key(0))
    done, succ, t = np.array(traj.done), np.array(traj.success), np.array(traj.t)
    first = int(np.argmax(done))
    assert 20 < first + 1 < env.max_steps  # ended by reaching the goal, before time-out
    assert succ[first] and t[first] == first + 1
    assert done[first:].all() and succ[first:].all() and (t[first:] == first + 1).all()
    assert not succ[:first].any()
    np.testing.assert_array_equal(traj.obs[first], traj.obs[-1])  # frozen
    r = np.array(traj.state.reward)
    assert r[first] > 0.9 and (r[first + 1:] == 0).all()  # sparse +1 (plus dense shaping); 0 once frozen
    assert np.abs(r[:first]).max() > 0  # dense shaping before the end


def test_failure_end(env, run_const):
    traj = run_const(GRASP_LOSE, jax.random.key(0))
    first = int(np.argmax(np.array(traj.done)))
    assert first + 1 < env.max_steps and not bool(traj.success[-1])
    assert float(traj.state.reward[first]) < -0.5  # Kinetix's -1: a "bad" shape touched


def test_timeout(env, run_const):
    start = env.reset(jax.random.key(0)).state
    start = start.replace(t=jnp.int32(env.max_steps - 3))  # 3 steps before the limit
    traj = run_const(jnp.zeros(6), jax.random.key(0), start)
    np.testing.assert_array_equal(np.array(traj.done[:4]), [False, False, True, True])
    assert (np.array(traj.t[2:]) == env.max_steps).all() and not np.array(traj.success).any()


def test_nan_is_failure(env, run_const):
    st = env.reset(jax.random.key(0)).state
    poly = st.env.polygon
    bad = st.replace(env=st.env.replace(polygon=poly.replace(position=poly.position.at[4].set(jnp.nan))))
    traj = run_const(jnp.zeros(6), jax.random.key(0), bad)
    assert np.array(traj.done).all() and not np.array(traj.success).any() and (np.array(traj.t) == 1).all()
    assert np.isfinite(np.array(traj.obs)).all()


def test_bad_level_names(tmp_path):
    with pytest.raises(ValueError, match="no_such_level"):
        KinetixEnv("no_such_level")
    with pytest.raises(ValueError, match="grasp_easy"):  # lists the available names
        KinetixEnv("no_such_level")
    with pytest.raises(ValueError, match="missing.json"):
        KinetixEnv(str(tmp_path / "missing.json"))
    with pytest.raises(ValueError, match="action_noise"):
        KinetixEnv("grasp_easy", action_noise=-1.0)


def test_user_json_level(tmp_path, env):
    import os
    src = os.path.join(os.path.dirname(env.path), "grasp_easy.json")
    dst = tmp_path / "my_level.json"
    shutil.copy(src, dst)
    e = KinetixEnv(str(dst), max_steps=64)
    assert e.name == "my_level"
    np.testing.assert_array_equal(e.reset(jax.random.key(0)).obs, env.reset(jax.random.key(0)).obs)


# ------------------------------------------------------------------------------------------------ PPO

@struct.dataclass
class _PState:
    pos: jax.Array
    goal: jax.Array
    reward: jax.Array
    done: jax.Array
    success: jax.Array
    t: jax.Array


class PointReach:
    """Trivial pure-JAX env: move a point to a random goal in [-1, 1]^2 (success within 0.1)."""
    name, obs_dim, action_dim, max_steps, translational_dims = "point_reach", 4, 2, 32, (0, 1)

    def _ts(self, s):
        return TimeStep(s, jnp.concatenate([s.pos, s.goal]), s.done, s.success, s.t)

    def reset(self, key):
        kp, kg = jax.random.split(key)
        f = jnp.asarray(False)
        return self._ts(_PState(jax.random.uniform(kp, (2,), minval=-1, maxval=1),
                                jax.random.uniform(kg, (2,), minval=-1, maxval=1), jnp.float32(0), f, f, jnp.int32(0)))

    def step(self, s, action, key):
        pos = jnp.clip(s.pos + 0.15 * jnp.clip(action, -1, 1), -1, 1)
        d0, d1 = jnp.linalg.norm(s.pos - s.goal), jnp.linalg.norm(pos - s.goal)
        succ, t = d1 < 0.1, s.t + 1
        new = _PState(pos, s.goal, (succ + d0 - d1).astype(jnp.float32), succ | (t >= self.max_steps), succ, t)
        frozen = s.replace(reward=jnp.float32(0))
        return self._ts(jax.tree.map(lambda a, b: jnp.where(s.done, a, b), frozen, new))

    def reward(self, ts):
        return ts.state.reward


def test_ppo_config_validation():
    with pytest.raises(ValueError, match="num_minibatches"):
        PPOConfig(num_envs=3, num_steps=3, num_minibatches=2, total_steps=9)
    with pytest.raises(ValueError, match="total_steps"):
        PPOConfig(total_steps=10)
    with pytest.raises(ValueError, match="reward"):
        make_train(object(), PPOConfig())


def test_ppo_learns_point_reach(capsys):
    env = PointReach()
    cfg = PPOConfig(total_steps=32 * 32 * 30, num_envs=32, num_steps=32, hidden=32, num_minibatches=4,
                    log_every=10)
    train = jax.jit(jax.vmap(make_train(env, cfg)))  # vmappable over seeds
    params, m = train(jax.random.split(jax.random.key(0), 2))
    jax.effects_barrier()
    out = capsys.readouterr().out
    assert out.count("[ppo] update 30/30") == 2 and "update 10/30" in out and "update 11/30" not in out
    assert m["success_rate"].shape == (2, 30) and int(m["steps"][0, -1]) == cfg.total_steps
    ev = jax.jit(lambda p, k: evaluate(env, p, k, 512))
    p0 = init_params(jax.random.key(0), env.obs_dim, env.action_dim, cfg)
    base = float(ev(p0, jax.random.key(1)))
    for s in range(2):
        p = jax.tree.map(lambda x: x[s], params)
        # measured: untrained ~0.10, trained ~0.95 after 30 updates
        assert float(ev(p, jax.random.key(1))) > max(0.6, base + 0.4)
        assert float(m["success_rate"][s, -5:].mean()) > 0.6 > float(m["success_rate"][s, 0])
    a = policy_action(p, jnp.zeros((3, 4)), jax.random.key(0), deterministic=True)
    assert a.shape == (3, 2)


def test_jax2d_clip_shim():
    # jax2d calls jnp.clip(a_min=, a_max=), gone in newer JAX (the GPU machine's 0.11.2): it gets a shim.
    import jax2d.collision
    import jax2d.engine
    for mod in (jax2d.engine, jax2d.collision):
        np.testing.assert_array_equal(mod.jnp.clip(jnp.array([-2.0, 0.5, 2.0]), a_min=-1.0, a_max=1.0),
                                      [-1.0, 0.5, 1.0])
        np.testing.assert_array_equal(mod.jnp.clip(jnp.array([-2.0, 2.0]), 0.0, 1.0), [0.0, 1.0])
        assert mod.jnp.float32 is jnp.float32
