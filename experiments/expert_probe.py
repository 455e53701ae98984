"""How does a Kinetix level's PPO expert end its episodes? A CPU check for a level whose experts all solve 0.00
(car_launch): the policy's action std per dim (the level's bound dims marked, as in open_loop_probe) and, over
N episodes of its best seed, sampled as in training, how many reach the goal, die (sparse reward -1) or run
out of time, and how far the dense shaping says it got (its return / the level's dense_reward_scale = goal
distance closed). The expert file is read and checked against the preset knobs like any run's.

    python -m experiments.expert_probe car_launch --run-dir runs/s57_car_launch_8x \
        --set ppo_seeds=4 ppo_steps=18350080 \
        --out experiments/results/kinetix/reruns/experts_s58/expert_probe_s57_8x.md
"""
from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from acnet_jax import atomic_file, kinetix, pipeline, plots, ppo
from acnet_jax import kinetix_stages as ks
from envs.kinetix import KinetixEnv
from experiments.open_loop_probe import bound_dims


def outcomes(env: KinetixEnv, actor: dict, key, n: int) -> dict:
    """n first episodes of the sampled policy: success, sparse end reward (+1 / -1 / 0), return, end step."""
    params = {"actor": actor}
    k_reset, k_run = jax.random.split(key)
    ts = jax.vmap(env.reset)(jax.random.split(k_reset, n))

    def step(carry, k):
        ts, ret, end_r, end_t = carry
        ka, ke = jax.random.split(k)
        nt = jax.vmap(env.step)(ts.state, ppo.policy_action(params, ts.obs, ka), jax.random.split(ke, n))
        r = jax.vmap(env.reward)(nt)
        ends = nt.done & ~ts.done
        return (nt, ret + r, jnp.where(ends, r, end_r), jnp.where(ends, nt.t, end_t)), None

    init = (ts, jnp.zeros(n), jnp.zeros(n), jnp.full(n, env.max_steps))
    (ts, ret, end_r, end_t), _ = jax.lax.scan(step, init, jax.random.split(k_run, env.max_steps))
    # the end step's reward holds the sparse +-1 beside a dense term of |r| << 0.5; a time-out has none
    sparse = jnp.where(jnp.abs(end_r) > 0.5, jnp.sign(end_r), 0.0)
    return {k: np.asarray(v) for k, v in
            {"success": ts.success, "sparse": sparse, "ret": ret, "end_t": end_t}.items()}


def episode(env: KinetixEnv, actor: dict, key) -> tuple:
    """One episode of the sampled policy as its states, reset first: (KinetixState stacked (max_steps + 1,),
    end step). States after the end repeat the last (the env freezes them)."""
    params = {"actor": actor}
    ts0 = env.reset(key)

    def step(ts, k):
        ka, ke = jax.random.split(k)
        nt = env.step(ts.state, ppo.policy_action(params, ts.obs, ka), ke)
        return nt, nt.state

    last, states = jax.lax.scan(step, ts0, jax.random.split(key, env.max_steps))
    states = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), ts0.state, states)
    return states, int(last.t)


def filmstrip(env: KinetixEnv, actor: dict, key, path, title: str, n: int = 8) -> None:
    """n pictures of one episode, evenly spaced from its start to its end step."""
    states, end = episode(env, actor, key)
    ts = sorted({int(t) for t in np.linspace(0, end, n).round()})
    succ, sparse = bool(states.success[end]), float(states.reward[end])
    how = "goal" if succ else "died" if sparse < -0.5 else "timed out" if end >= env.max_steps else "ended"
    caps = [f"t = {t}" + (f" ({how})" if t == end else "") for t in ts]
    plots.filmstrip([env.render(jax.tree.map(lambda x: x[t], states)) for t in ts], caps, path, title)


def summary(out: dict, dense_scale: float) -> dict:
    closed = (out["ret"] - out["sparse"]) / dense_scale  # goal distance closed by the dense term
    died = out["sparse"] < 0
    return {"success": float(out["success"].mean()), "died": float(died.mean()),
            "timed_out": float((out["sparse"] == 0).mean()), "return": float(out["ret"].mean()),
            "closed": np.quantile(closed, [0.1, 0.5, 0.9]),
            "death_step": float(np.median(out["end_t"][died])) if died.any() else None}


def best_expert(level: str, run_dir, preset: str, sets: list[str]) -> tuple:
    """(env, the best seed's actor, the expert report) from run_dir/experts/<level>.npz, its knobs checked
    against the preset's with `sets` applied, as any run's are."""
    kp = ks.group_preset(kinetix.get_preset(preset, [f"subset={level}", *sets]))
    experts, report = ks.load_experts(run_dir, kp)
    env = KinetixEnv(level, kp.action_noise, kp.max_steps)
    actor = jax.tree.map(lambda x: jnp.asarray(x[0, 0]), experts["actor"])  # slot 0: the best seed
    return env, actor, report


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("level")
    ap.add_argument("--run-dir", required=True, help="holds experts/<level>.npz")
    ap.add_argument("--preset", default="full")
    ap.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE", help="the expert's preset knobs")
    ap.add_argument("--episodes", type=int, default=512)
    ap.add_argument("--out", required=True, help="markdown report")
    ap.add_argument("--frames", help="also a PNG of one episode of the best seed (8 pictures)")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        raise SystemExit(f"--episodes must be >= 1, got {args.episodes}")
    env, actor, report = best_expert(args.level, args.run_dir, args.preset, args.set)
    motors, thrusters = bound_dims(env)
    t0 = time.time()
    s = summary(outcomes(env, actor, jax.random.PRNGKey(0), args.episodes), float(env.env_params.dense_reward_scale))
    std = np.exp(np.asarray(actor["log_std"], np.float64))
    lines = [f"# The PPO expert of {args.level}: how its episodes end", "",
             f"`python -m experiments.expert_probe {' '.join(sys.argv[1:] if argv is None else argv)}`; "
             f"{pipeline.provenance_text()}.", "",
             f"Expert: {args.run_dir}, seeds' solve rates {report['solve'][0]} (the best, slot 0, probed); "
             f"bound action dims: motors {motors}, thrusters {thrusters}.", "",
             "| action dim | " + " | ".join(f"{d}{' (bound)' if d in motors + thrusters else ''}"
                                          for d in range(len(std))) + " |",
             "|---" * (len(std) + 1) + "|",
             "| std | " + " | ".join(f"{v:.2f}" for v in std) + " |", "",
             f"{args.episodes} episodes, actions sampled, the env's noise on:", "",
             "| success | died (-1) | timed out | mean return | goal distance closed (10/50/90%) | median death step |",
             "|---|---|---|---|---|---|",
             f"| {s['success']:.3f} | {s['died']:.3f} | {s['timed_out']:.3f} | {s['return']:.3f} | "
             + " / ".join(f"{q:.2f}" for q in s["closed"])
             + f" | {s['death_step'] if s['death_step'] is not None else '-'} |", "",
             f"{time.time() - t0:.0f} s of rollout."]
    if args.frames:  # before the report, so a failed render leaves neither file
        filmstrip(env, actor, jax.random.PRNGKey(1), args.frames,
                  f"{args.level}: one episode of the best expert seed (sampled, env noise on)")
        lines.append(f"\nOne episode of it, pictured: `{args.frames}`.")
    atomic_file.write_text(args.out, "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
