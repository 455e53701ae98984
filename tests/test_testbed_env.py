"""Tests for the MJX testbed (envs/testbed.py). Small batches and short scans: CPU-friendly."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs import testbed as tb
from envs.base import TimeStep

B = 8  # envs per batched call


@pytest.fixture(scope="module")
def env():
    return tb.TestbedEnv()


@pytest.fixture(scope="module")
def fns(env):
    return dict(
        reset=jax.jit(jax.vmap(env.reset)),
        step=jax.jit(jax.vmap(env.step)),
        expert=jax.jit(jax.vmap(lambda s: tb.expert_action(env, s, None))),
    )


def _keys(seed, n=B):
    return jax.random.split(jax.random.PRNGKey(seed), n)


def test_mjcf_loads_in_mujoco_and_mjx():
    m = mujoco.MjModel.from_xml_path(tb.ASSET)
    assert (m.nq, m.nv, m.nu) == (2, 2, 2)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # No collisions: goal and obstacle logic live in JAX (contacts are what is slow in MJX).
    assert not np.any(m.geom_contype) and not np.any(m.geom_conaffinity)
    assert np.all(m.body_mass[1:3] > 0.1)  # realistic link masses
    d = mjx.make_data(mjx.put_model(m))
    assert d.qpos.shape == (2,) and d.mocap_pos.shape == (1, 3)


def test_kinematics_match_mujoco(env):
    m = env.mj_model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    for q in rng.uniform(-np.pi, np.pi, size=(5, 2)):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        jacp = np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jacp, None, m.site("ee").id)
        np.testing.assert_allclose(env.fk(jnp.asarray(q)), d.site("ee").xpos[:2], atol=1e-5)
        np.testing.assert_allclose(env.jacobian(jnp.asarray(q)), jacp[:2], atol=1e-5)
        np.testing.assert_allclose(env.fk(env.ik(env.fk(jnp.asarray(q)))), env.fk(jnp.asarray(q)),
                                   atol=1e-4)


@pytest.mark.parametrize("kwargs, bad", [
    (dict(action_noise=-0.1), "-0.1"),
    (dict(goal_radius=0.0), "0.0"),
    (dict(target_speed=-1.0), "-1.0"),
    (dict(turn_prob=1.5), "1.5"),
    (dict(max_ee_speed=0), "0"),
    (dict(expert_gain=1.2), "1.2"),
    (dict(max_steps=0), "0"),
    (dict(max_steps=50.5), "50.5"),
    (dict(frame_skip=True), "True"),
    (dict(hold_steps=100), "100"),
    (dict(xml_path="/nonexistent/arm.xml"), "/nonexistent/arm.xml"),
])
def test_invalid_constructor_args(kwargs, bad):
    name = next(iter(kwargs))
    with pytest.raises(ValueError, match=name) as err:
        tb.TestbedEnv(**kwargs)
    assert bad in str(err.value)


def test_invalid_proxy_args(env):
    key = jax.random.PRNGKey(0)
    with pytest.raises(ValueError, match="-1"):
        tb.lagged_expert_success(env, key, 4, -1)
    with pytest.raises(ValueError, match="delay"):
        tb.async_expert_success(env, key, 4, delay=3, execute=2)
    with pytest.raises(ValueError, match="delay"):
        tb.async_expert_success(env, key, 4, delay=4, execute=5)  # 4 + 5 > H = 8
    with pytest.raises(ValueError, match="num_episodes"):
        tb.collect_demos(env, key, 0)
    with pytest.raises(AttributeError):
        env.max_steps = 10


def test_static_fields(env):
    assert env.name == "testbed"
    assert env.obs_dim == len(tb.OBS_FIELDS) == 16 < 32
    assert env.action_dim == 2 and env.translational_dims == (0, 1)
    assert 100 <= env.max_steps <= 200


def test_reset_step_shapes_and_dtypes(env, fns):
    ts = fns["reset"](_keys(0))
    assert isinstance(ts, TimeStep)
    assert ts.obs.shape == (B, env.obs_dim) and ts.obs.dtype == jnp.float32
    assert ts.done.shape == (B,) and ts.done.dtype == jnp.bool_ and not ts.done.any()
    assert ts.success.dtype == jnp.bool_ and ts.t.dtype == jnp.int32 and not ts.t.any()
    assert set(np.unique(np.asarray(ts.state.side))) <= {-1.0, 1.0}
    # The target starts inside its box; the EE starts near the start point, below the obstacle.
    assert np.all((ts.state.target_pos >= env.box_lo) & (ts.state.target_pos <= env.box_hi))
    np.testing.assert_allclose(ts.obs[:, 1], env.start[1], atol=env.start_jitter + 1e-4)
    nxt = fns["step"](ts.state, jnp.ones((B, 2)), _keys(1))
    assert nxt.obs.shape == ts.obs.shape and nxt.obs.dtype == jnp.float32
    assert np.all(np.isfinite(nxt.obs)) and np.all(nxt.t == 1)
    # Pushing +x,+y moves the EE that way (action = Cartesian velocity, through the Jacobian).
    assert np.all(nxt.obs[:, 0] > ts.obs[:, 0]) and np.all(nxt.obs[:, 1] > ts.obs[:, 1])
    # Tree structure is preserved by step (needed by lax.scan).
    assert jax.tree.structure(nxt.state) == jax.tree.structure(ts.state)


def test_timeout_gives_done_without_success(env, fns):
    ts = fns["reset"](_keys(2))
    zero = jnp.zeros((B, 2))
    for i in range(env.max_steps + 3):
        ts = fns["step"](ts.state, zero, _keys(100 + i))
        if i < env.max_steps - 1:
            assert not ts.done.any()
    assert ts.done.all() and not ts.success.any()
    assert np.all(ts.t == env.max_steps)  # frozen at the episode end
    np.testing.assert_allclose(ts.obs[:, tb.OBS_FIELDS.index("time_frac")], 1.0)


def test_expert_done_is_sticky_and_success_persists(env, fns):
    ts = fns["reset"](_keys(3))
    dones, succ, ts_, obs = [], [], [], []
    for i in range(env.max_steps):
        ts = fns["step"](ts.state, fns["expert"](ts.state), _keys(200 + i))
        dones.append(ts.done), succ.append(ts.success), ts_.append(ts.t), obs.append(ts.obs)
    dones, succ, t, obs = map(np.asarray, (dones, succ, ts_, obs))
    assert succ[-1].all(), "the expert should solve these 8 episodes"
    assert np.all(dones[1:] >= dones[:-1])             # done never goes back to False
    assert np.all(succ[1:] >= succ[:-1]) and np.all(dones >= succ)
    end = dones.argmax(0)                              # first done step per env
    for b in range(B):
        assert np.all(t[end[b]:, b] == end[b] + 1)     # t counts steps up to the end, then freezes
        assert np.all(obs[end[b]:, b] == obs[end[b], b])
        assert end[b] + 1 >= env.hold_steps
    # Random actions after the end change nothing.
    after = fns["step"](ts.state, jax.random.uniform(jax.random.PRNGKey(9), (B, 2), minval=-1), _keys(7))
    assert after.done.all() and after.success.all()
    np.testing.assert_array_equal(after.obs, ts.obs)


@pytest.fixture(scope="module")
def demos(env):
    return jax.device_get(tb.collect_demos(env, jax.random.PRNGKey(0), 64))


def test_demos_shapes_and_fresh_expert_success(env, demos):
    n, T = 64, env.max_steps
    assert demos["obs"].shape == (n, T, env.obs_dim) and demos["obs"].dtype == np.float32
    assert demos["actions"].shape == (n, T, 2) and demos["valid"].shape == (n, T)
    assert demos["valid"].dtype == np.bool_ and demos["success"].shape == (n,)
    valid = demos["valid"]
    assert valid[:, 0].all() and np.all(valid[:, 1:] <= valid[:, :-1])  # a prefix of each episode
    assert np.all(np.abs(demos["actions"]) <= 1.0)
    # Measured: 64/64 with this key (2047/2048 over 2048 episodes). Required: >= 0.9.
    assert demos["success"].mean() >= 0.9
    lengths = valid.sum(1)
    assert np.all(lengths[demos["success"]] < T)


def test_demos_are_bimodal(env, demos):
    # Eight steps in, the EE has gone left of the obstacle in some episodes and right in others.
    x8 = demos["obs"][:, 8, 0] - float(env.obstacle[0])
    assert (x8 < -0.03).mean() > 0.3 and (x8 > 0.03).mean() > 0.3
    # ...and the first commanded action already differs by mode (opposite signs of a_x).
    a0x = demos["actions"][:, 0, 0]
    assert np.all(np.sign(a0x) == np.sign(x8))


def test_stale_observations_hurt_the_expert(env, demos):
    # Measured over these 64 episodes: lag 0 -> 1.00, lag 4 -> 0.00 (2048 episodes: 1.000, 0.001).
    # Project requirement: a loss of >= 15 points; asserted with margin at 50 points.
    fresh = demos["success"].mean()
    stale = np.asarray(tb.lagged_expert_success(env, jax.random.PRNGKey(0), 64, 4)).mean()
    assert fresh - stale >= 0.5, (fresh, stale)
