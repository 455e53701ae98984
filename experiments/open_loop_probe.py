"""Can a simple open-loop plan reach a Kinetix level's goal? A CPU check for a level whose PPO experts all solve
0.00 (car_launch): if a plan that ignores the observation reaches the goal, the level is solvable in
`max_steps` and PPO's exploration is what fails; if none does, the level needs a timed, closed-loop manoeuvre.

Three searches over the level's bound action dims only (motor actions driving an active motorised joint,
thrusters on an active thruster; the rest held at 0), each plan run once with the env's action noise:
  constant   every bound dim held at one value: motors -1 / 0 / +1, thrusters 0 / 1;
  two-phase  one of those commands, switched to another (or the same) at step 8, 20, ..., < max_steps;
  cem        cross-entropy search over piecewise-constant plans (`--knots` segments), score return + 10 x success.

    python experiments/open_loop_probe.py car_launch \
        --out experiments/results/kinetix/reruns/experts_s57/open_loop_car_launch.md
"""
from __future__ import annotations

import argparse
import itertools
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from acnet_jax import atomic_file, pipeline
from envs.kinetix import NUM_MOTORS, NUM_THRUSTERS, KinetixEnv


def bound_dims(env: KinetixEnv) -> tuple[list[int], list[int]]:
    """(motor action dims, thruster action dims) that move something in this level."""
    lv = env.level
    joints = np.asarray(lv.joint.active) & np.asarray(lv.joint.motor_on)
    motors = sorted({int(b) for b, on in zip(np.asarray(lv.motor_bindings), joints) if on})
    thrusters = sorted({NUM_MOTORS + int(b) for b, on in zip(np.asarray(lv.thruster_bindings),
                                                               np.asarray(lv.thruster.active)) if on})
    return motors, thrusters


def make_rollout(env: KinetixEnv, dims: list[int]):
    """plans (N, T, len(dims)) -> (success (N,), return (N,)): each plan once, keys split per plan."""
    idx = jnp.asarray(dims)

    def one(plan, key):
        def body(carry, x):
            ts, ret = carry
            a, k = x
            ts = env.step(ts.state, jnp.zeros(NUM_MOTORS + NUM_THRUSTERS).at[idx].set(a), k)
            return (ts, ret + env.reward(ts)), None
        k0, k1 = jax.random.split(key)
        (ts, ret), _ = jax.lax.scan(body, (env.reset(k0), 0.0), (plan, jax.random.split(k1, plan.shape[0])))
        return ts.success, ret

    f = jax.jit(jax.vmap(one))

    def run(plans: np.ndarray, seed: int, chunk: int = 512):
        out = []
        for i in range(0, len(plans), chunk):
            p = plans[i:i + chunk]
            out.append(f(jnp.asarray(p), jax.random.split(jax.random.PRNGKey(seed + i), len(p))))
        return (np.concatenate([np.asarray(s) for s, _ in out]), np.concatenate([np.asarray(r) for _, r in out]))
    return run


def commands(dims: list[int]) -> np.ndarray:
    """Every bang-bang command of the bound dims: motors in {-1, 0, 1}, thrusters in {0, 1}."""
    vals = [(-1.0, 0.0, 1.0) if d < NUM_MOTORS else (0.0, 1.0) for d in dims]
    return np.array(list(itertools.product(*vals)), np.float32)


def score(succ: np.ndarray, ret: np.ndarray) -> np.ndarray:
    """What the searches rank plans by: a success (+10) above any plan without one (returns stay near -1..1)."""
    return ret + 10 * succ


def top(lines, plans_desc, succ, ret, k=5):
    for i in np.argsort(-score(succ, ret))[:k]:
        lines.append(f"| {plans_desc(i)} | {ret[i]:.3f} | {bool(succ[i])} |")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("level")
    ap.add_argument("--cem-iters", type=int, default=10)
    ap.add_argument("--cem-pop", type=int, default=512)
    ap.add_argument("--knots", type=int, default=32)
    ap.add_argument("--out", required=True, help="markdown report")
    args = ap.parse_args(argv)
    env = KinetixEnv(args.level)
    T = env.max_steps
    if args.knots < 1 or T % args.knots:
        raise SystemExit(f"--knots {args.knots} must be a positive divisor of the level's max_steps {T}")
    if args.cem_pop < 2 or args.cem_iters < 0:
        raise SystemExit(f"--cem-pop {args.cem_pop} must be >= 2 and --cem-iters {args.cem_iters} >= 0")
    motors, thrusters = bound_dims(env)
    dims = motors + thrusters
    if not dims:
        raise SystemExit(f"{args.level}: no action dim moves anything")
    run, t0 = make_rollout(env, dims), time.perf_counter()
    lines = [f"# Open-loop plans on {args.level}", "",
             f"`python experiments/open_loop_probe.py {' '.join(sys.argv[1:] if argv is None else argv)}`; "
             f"{pipeline.provenance_text()}.", "",
             f"Bound action dims: motors {motors}, thrusters {thrusters} (the others held at 0); {T} steps, the "
             f"env's action noise on, each plan run once.", ""]
    fmt = lambda a: " ".join(f"{x:+.0f}" for x in a)  # noqa: E731

    # constant: every command of the bound dims held for the whole episode
    cmds = commands(dims)
    s, r = run(np.repeat(cmds[:, None], T, 1), 0)
    lines += [f"## Constant: {int(s.sum())} of {len(cmds)} plans reach the goal, best return {r.max():.3f}", "",
              "| command | return | success |", "|---|---|---|"]
    top(lines, lambda i: fmt(cmds[i]), s, r)
    print(f"[probe] constant: {int(s.sum())}/{len(cmds)} solve, best return {r.max():.3f}", flush=True)

    # two-phase: command a until step t, then command b
    switch = list(range(8, T, 12))
    combos = [(a, b, t) for a in range(len(cmds)) for b in range(len(cmds)) for t in switch]
    steps = np.arange(T)[None, :, None]
    plans = np.stack([np.where(steps[0] < t, cmds[a], cmds[b]) for a, b, t in combos]).astype(np.float32)
    s, r = run(plans, 10_000)
    lines += ["", f"## Two-phase: {int(s.sum())} of {len(combos)} plans reach the goal, best return {r.max():.3f}",
              "", "| first command, switch step, second command | return | success |", "|---|---|---|"]
    top(lines, lambda i: f"{fmt(cmds[combos[i][0]])}, {combos[i][2]}, {fmt(cmds[combos[i][1]])}", s, r)
    print(f"[probe] two-phase: {int(s.sum())}/{len(combos)} solve, best return {r.max():.3f}", flush=True)

    # cem: piecewise-constant plans, clipped to each dim's range
    lo = np.array([-1.0 if d < NUM_MOTORS else 0.0 for d in dims], np.float32)
    mu, sd = np.zeros((args.knots, len(dims)), np.float32), np.ones((args.knots, len(dims)), np.float32)
    rng, elite_n, t_cem = np.random.default_rng(0), max(2, args.cem_pop // 16), time.perf_counter()
    lines += ["", f"## Cross-entropy search: {args.cem_iters} iterations of {args.cem_pop} plans, "
              f"{args.knots} segments of {T // args.knots} steps, elite {elite_n}", "",
              "| iteration | plans reaching the goal | best return | elite mean return |", "|---|---|---|---|"]
    for it in range(args.cem_iters):
        x = np.clip(mu + sd * rng.standard_normal((args.cem_pop, *mu.shape)).astype(np.float32), lo, 1.0)
        s, r = run(np.repeat(x, T // args.knots, 1), 20_000 + it * args.cem_pop)
        el = np.argsort(-score(s, r))[:elite_n]
        mu, sd = x[el].mean(0), x[el].std(0) + 0.05  # the floor keeps it searching
        lines.append(f"| {it} | {int(s.sum())} | {r.max():.3f} | {r[el].mean():.3f} |")
        print(f"[probe] cem {it + 1}/{args.cem_iters}: {int(s.sum())}/{args.cem_pop} solve, best return "
              f"{r.max():.3f}, elite mean {r[el].mean():.3f}  ({time.perf_counter() - t_cem:.0f}s of cem, ETA "
              f"{(time.perf_counter() - t_cem) / (it + 1) * (args.cem_iters - it - 1):.0f}s)", flush=True)
    s, r = run(np.repeat(np.repeat(mu[None], args.cem_pop, 0), T // args.knots, 1), 90_000)
    lines += ["", f"The final mean plan, run {args.cem_pop} times under the noise: success {s.mean():.3f}, "
              f"mean return {r.mean():.3f}.", "", f"{time.perf_counter() - t0:.0f} s in all."]
    atomic_file.write_text(args.out, "\n".join(lines) + "\n")
    print(f"[probe] wrote {args.out}")


if __name__ == "__main__":
    main()
