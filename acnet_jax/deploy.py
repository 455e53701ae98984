"""From a trained Run to jitted batched rollouts: one compile per (scheme, e), d traced."""
from __future__ import annotations

import jax.numpy as jnp

from acnet_jax import data, model, rollout, schedule, schemes
from acnet_jax.config import DelayDist


def policy_fns(run, task: int = 0):
    cfg, stats = run.cfg, run.stats

    def encode(params, obs):
        return model.encode(params["policy"], cfg, data.normalize_obs(stats, obs), jnp.int32(task))

    def to_env(chunk):
        return data.unnormalize_act(stats, chunk)

    return encode, to_env


def make_rollout(run, env, scheme: str, e: int, summary_only: bool = True,
                 delay_dist: DelayDist | None = None, scfg: schemes.SchemeConfig = schemes.SchemeConfig()):
    """rollouts(params, keys (N,), d) -> rollout.Trace; params = run.scheme_params(scheme)."""
    p = run.preset
    schedule.validate(p.horizon, e, 0)
    encode, to_env = policy_fns(run)
    fn = schemes.make_scheme(scheme, run.cfg, p.flow, e, p.acnet, scfg)
    spec = rollout.RolloutSpec(horizon=p.horizon, e=e, num_cycles=-(-env.max_steps // e),
                               translational_dims=tuple(env.translational_dims), sync=(scheme == "sync"),
                               delay_dist=delay_dist)
    first = schemes.make_scheme(schemes.FIRST_CHUNK.get(scheme, scheme), run.cfg, p.flow, e, p.acnet, scfg)
    return rollout.make_batch_rollout(env, encode, fn, to_env, spec, summary_only, first)
