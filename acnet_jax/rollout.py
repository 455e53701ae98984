"""The asynchronous episode as one lax.scan (cycles of e steps, each an inner scan over env steps).

Generic over environments (envs/base.py) and over the policy: `encode(params, obs) -> latent` and a
scheme from acnet_jax.schemes. Compiled once per (scheme, e): the delay d is a traced value (so one
compile serves every d and can be vmapped over). Actions handed to schemes are normalised; the env
receives unnormalised ones, and every metric is computed on what the env received.
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
from flax import struct

from acnet_jax import metrics, schedule
from acnet_jax.config import DelayDist
from acnet_jax.losses import sample_delay


@struct.dataclass
class Trace:
    """One episode (unbatched; vmapped rollouts add leading axes)."""
    success: jax.Array      # () bool, at the first episode end
    length: jax.Array       # () int32, env steps until that end (or max)
    actions: jax.Array      # (T, A) executed (env units, before env noise)
    valid: jax.Array        # (T,) bool, step ran before the episode ended
    chunks: jax.Array       # (K, H, A) every generated chunk (env units)
    delays: jax.Array       # (K,) delay each chunk was executed with (0 for sync); switch = k*e + delay
    handoff: jax.Array      # (K,) ||first action of chunk k - action just before it||
    handoff_valid: jax.Array  # (K,) the switch happened before the episode ended
    jerk: jax.Array         # (T-2,) per-step jerk on translational dims
    mean_jerk: jax.Array    # ()
    mean_handoff: jax.Array  # ()


@dataclasses.dataclass(frozen=True)
class RolloutSpec:
    horizon: int
    e: int
    num_cycles: int
    translational_dims: tuple[int, ...]
    sync: bool = False                 # the robot waits: schedule as d = 0 whatever the inference delay
    delay_dist: DelayDist | None = None  # time-varying mode: d_k ~ p(d) per chunk (then the d argument is ignored)


def make_episode(env, encode: Callable, scheme: Callable, to_env: Callable, spec: RolloutSpec,
                 first: Callable | None = None):
    """episode(params, key, d) -> Trace. `to_env` maps normalised chunks to env actions.

    `first` makes the first chunk at d = 0 with no previous chunk (default: `scheme`); inpainting
    schemes must pass a plain sampler, or they would be pulled toward the all-zero "previous chunk".
    """
    first = scheme if first is None else first
    h, e = spec.horizon, spec.e
    if spec.delay_dist is not None:
        schedule.validate(h, e, spec.delay_dist.d_max)

    def episode(params, key, d):
        kreset, kfirst, kcyc = jax.random.split(key, 3)
        ts = env.reset(kreset)
        # First chunk: a plain sample (no prefix) from the reset observation.
        prev = first(params, encode(params, ts.obs), jnp.zeros((h, env.action_dim)), jnp.int32(0), kfirst)

        def cycle(carry, k):
            ts, prev = carry
            kd, ks, kenv = jax.random.split(k, 3)
            if spec.delay_dist is not None:
                d_k = sample_delay(kd, (), spec.delay_dist)
            else:
                d_k = jnp.asarray(d, jnp.int32)
            new = scheme(params, encode(params, ts.obs), prev, d_k, ks)
            d_exec = jnp.int32(0) if spec.sync else d_k
            seg = to_env(schedule.executed_segment(prev, new, d_exec, e))        # (e, A)

            def env_step(ts, xs):
                a, kk = xs
                return env.step(ts.state, a, kk), ~ts.done

            ts, ran = jax.lax.scan(env_step, ts, (seg, jax.random.split(kenv, e)))
            return (ts, schedule.shift(new, e)), (seg, ran, to_env(new), d_exec)

        (ts, _), (seg, ran, chunks, d_exec) = jax.lax.scan(
            cycle, (ts, prev), jax.random.split(kcyc, spec.num_cycles))
        actions = seg.reshape(-1, seg.shape[-1])
        valid = ran.reshape(-1)
        n = actions.shape[0]
        # Chunk launched in cycle c takes over at step c*e + d_c; the jump is against the step before.
        sw = jnp.arange(spec.num_cycles) * e + d_exec
        swc = jnp.clip(sw, 1, n - 1)
        jumps = jnp.linalg.norm(actions[swc] - actions[swc - 1], axis=-1)
        jok = (sw >= 1) & (sw < n) & valid[swc]
        jerk = metrics.jerk(actions, spec.translational_dims)
        jmask = valid[2:]
        return Trace(success=ts.success, length=jnp.sum(valid).astype(jnp.int32), actions=actions, valid=valid,
                     chunks=chunks, delays=d_exec, handoff=jumps, handoff_valid=jok, jerk=jerk,
                     mean_jerk=metrics.masked_mean(jerk, jmask), mean_handoff=metrics.masked_mean(jumps, jok))

    return episode


def make_batch_rollout(env, encode, scheme, to_env, spec: RolloutSpec, summary_only: bool = True,
                       first: Callable | None = None):
    """jit(rollouts(params, keys (N,), d) -> Trace with leading N). Summary-only drops the big arrays."""
    episode = make_episode(env, encode, scheme, to_env, spec, first)

    def run(params, keys, d):
        tr = jax.vmap(episode, (None, 0, None))(params, keys, d)
        if summary_only:
            tr = tr.replace(actions=None, chunks=None, jerk=None)
        return tr

    return jax.jit(run)
