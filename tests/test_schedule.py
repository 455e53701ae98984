"""The asynchronous schedule, checked with a fake policy whose chunk entries encode (launch time, index)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from acnet_jax import rollout, schedule
from acnet_jax.config import DelayDist
from envs.base import TimeStep


@struct.dataclass
class CounterEnv:
    """obs = [t]; never succeeds; ends at max_steps."""
    max_steps: int = struct.field(pytree_node=False, default=30)
    name: str = struct.field(pytree_node=False, default="counter")
    obs_dim: int = struct.field(pytree_node=False, default=1)
    action_dim: int = struct.field(pytree_node=False, default=1)
    translational_dims: tuple = struct.field(pytree_node=False, default=(0,))

    def _ts(self, t):
        return TimeStep(state=t, obs=jnp.array([t], jnp.float32), done=t >= self.max_steps,
                        success=jnp.array(False), t=t)

    def reset(self, key):
        return self._ts(jnp.int32(0))

    def step(self, state, action, key):
        return self._ts(jnp.minimum(state + 1, self.max_steps))


def fake_scheme(params, latent, prev, d, key):
    # The chunk launched at step L has entries 100 * L + i: the executed value names its source.
    h = 8
    return (100.0 * latent[0] + jnp.arange(h, dtype=jnp.float32))[:, None]


def run(e, d, h=8, delay_dist=None, max_steps=30, sync=False):
    env = CounterEnv(max_steps=max_steps)
    spec = rollout.RolloutSpec(horizon=h, e=e, num_cycles=-(-max_steps // e), translational_dims=(0,),
                               sync=sync, delay_dist=delay_dist)
    ep = jax.jit(rollout.make_episode(env, lambda p, o: o, fake_scheme, lambda x: x, spec))
    return ep({}, jax.random.key(0), d)


def expected_sequence(n, e, delays):
    """Reference written from the definition: the chunk launched at L = c*e runs from L + d_c until the
    next chunk takes over; before the first switch the first chunk (launched at 0) runs."""
    out = []
    for s in range(n):
        src = 0  # the first chunk, sampled at the reset observation
        for c, dc in enumerate(delays):
            if c * e + dc <= s:
                src = c * e
        out.append(100 * src + (s - src))
    return np.array(out, float)


@pytest.mark.parametrize("h,e,d", [(8, 4, 0), (8, 4, 2), (8, 4, 4), (8, 1, 1), (8, 5, 3), (8, 3, 2), (6, 2, 1)])
def test_fixed_delay_schedule(h, e, d):
    schedule.validate(h, e, d)
    tr = run(e, d, h=h)
    n = tr.actions.shape[0]
    want = expected_sequence(n, e, [d] * tr.delays.shape[0])
    np.testing.assert_array_equal(np.asarray(tr.actions[:, 0]), want)
    # chunk c is launched at c*e and recorded as generated
    np.testing.assert_array_equal(np.asarray(tr.chunks[:, 0, 0]), 100.0 * e * np.arange(tr.chunks.shape[0]))


def test_time_varying_delay_schedule():
    tr = run(4, 0, delay_dist=DelayDist("uniform", 4))
    ds = np.asarray(tr.delays)
    assert len(set(ds.tolist())) > 1, "time-varying mode drew a single delay"
    want = expected_sequence(tr.actions.shape[0], 4, ds.tolist())
    np.testing.assert_array_equal(np.asarray(tr.actions[:, 0]), want)


def test_sync_runs_as_zero_delay():
    a = run(4, 3, sync=True)
    b = run(4, 0)
    np.testing.assert_array_equal(np.asarray(a.actions), np.asarray(b.actions))


def test_valid_mask_and_length():
    tr = run(4, 2, max_steps=10)
    assert int(tr.length) == 10
    assert np.asarray(tr.valid).sum() == 10 and not np.asarray(tr.valid)[10:].any()


def test_handoff_jump_at_switches():
    tr = run(4, 2)
    # entering chunk c (launched at 4c) at step 4c+2: value 100*4c + 2, step before ran chunk 4(c-1)
    # at index 5, value 100*4(c-1) + 5
    want = 400.0 + 2.0 - 5.0
    j = np.asarray(tr.handoff)[1:][np.asarray(tr.handoff_valid)[1:]]
    np.testing.assert_allclose(j, want)
    # chunk 0 takes over from the first chunk at step 2: jump 100*0+2 - (0+1) = 1
    np.testing.assert_allclose(np.asarray(tr.handoff)[0], 1.0)


@pytest.mark.parametrize("h,e,d,msg", [(8, 5, 4, r"d \+ e > H"), (8, 0, 0, "e must be >= 1"),
                                       (8, 2, -1, "d must be >= 0"), (8, 2, 3, "d > e")])
def test_invalid_schedule(h, e, d, msg):
    with pytest.raises(ValueError, match=msg):
        schedule.validate(h, e, d)


def test_delays_vmapped_give_each_delay_its_own_episode():
    """The sweeps vmap one compiled episode over d (acnet_jax.kinetix_sweep batches up to max_delay_batch
    delays per call): each lane must be exactly the episode of its own (key, d), as one call per d gives.
    The scheme adds key-drawn noise, so the per-cycle key splits are checked too."""
    def noisy(params, latent, prev, d, key):
        return fake_scheme(params, latent, prev, d, key) + jax.random.uniform(key, (8, 1))

    env = CounterEnv(max_steps=30)
    spec = rollout.RolloutSpec(horizon=8, e=4, num_cycles=8, translational_dims=(0,))
    ep = rollout.make_episode(env, lambda p, o: o, noisy, lambda x: x, spec)
    ds = jnp.array([0, 1, 2, 3, 4], jnp.int32)
    keys = jax.random.split(jax.random.key(3), ds.shape[0])
    many = jax.jit(jax.vmap(ep, (None, 0, 0)))({}, keys, ds)
    one = jax.jit(ep)
    for i, d in enumerate(ds.tolist()):
        tr = one({}, keys[i], jnp.int32(d))
        for name in ("actions", "chunks", "delays", "handoff", "jerk"):
            np.testing.assert_array_equal(np.asarray(getattr(many, name))[i], np.asarray(getattr(tr, name)), name)
    # the lanes differ: d moves the switches, and the keys the noise
    assert not np.array_equal(np.asarray(many.actions[0]), np.asarray(many.actions[1]))
