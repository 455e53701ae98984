"""Where does an XLA flag change a Kinetix rollout: in the physics or in the policy network? Session 61 found
that under XLA_FLAGS=--xla_gpu_deterministic_ops=true a GPU scores an h17_unicycle expert at .004 that scores
.998 with the default flags and on a CPU (experiments/results/kinetix_determinism_gpu/deterministic_ops_s61/).
`trace` runs the two apart, in one process per flag set (the flag in XLA_FLAGS):
- the physics alone: n envs stepped with a fixed sequence of uniform actions in [-1, 1] and fixed noise keys,
  no policy; the observations after steps 1, 2, 4, ..., saved;
- the policy alone: the expert's best seed's action mean on fixed inputs (the reset observation, then
  standard-normal observations), no physics.
`compare` reports, per saved step, how far each trace's observations are from the first trace's, and the
same for the policy's means. A CPU trace makes a good reference, since no GPU flag applies there. The
physics is chaotic, so rounding differences grow over the steps: the early steps tell a wrong op from them.
Session 62 found the physics at fault (experiments/results/kinetix_determinism_gpu/det_physics_s62/).
`scatter` then tests the prime suspect without the env: jax2d sums impulses and motor torques into its
bodies' velocities with vmapped `.at[i].add`, whose index rows repeat bodies and point past the array
(joints to circles). It runs such scatters on fixed data and compares them with a numpy loop; with the
mode on, XLA rewrites scatters into deterministic forms, and it has shipped wrong batched rewrites before.
Session 63 found the scalar case wrong under the mode, and why: indices past the end
(experiments/scatter_repro.py, experiments/results/kinetix_determinism_gpu/det_stages_s63/).

    XLA_FLAGS=... python -m experiments.det_check trace h17_unicycle --run-dir runs/s62_det \
        --set ppo_seeds=4 --out runs/det_default.npz
    python -m experiments.det_check compare runs/det_cpu.npz runs/det_default.npz runs/det_det.npz --out X.md
    XLA_FLAGS=... python -m experiments.det_check scatter --out X.md
"""
from __future__ import annotations

import argparse
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

from acnet_jax import atomic_file, pipeline, ppo
from envs.kinetix import KinetixEnv
from experiments import scatter_repro
from experiments.expert_probe import best_expert


def saved_steps(steps: int) -> list[int]:
    """1, 2, 4, ... up to steps, and steps itself."""
    out = [1 << i for i in range(steps.bit_length()) if 1 << i <= steps]
    return out + ([steps] if out[-1] != steps else [])


def trace(env: KinetixEnv, actor: dict, n: int, steps: int) -> dict:
    """The physics alone and the policy alone on fixed inputs (fixed keys): numpy arrays."""
    k_act, k_env, k_obs = jax.random.split(jax.random.PRNGKey(0), 3)
    ts = jax.vmap(env.reset)(jax.random.split(k_act, n))  # the key is unused: a level resets to itself
    actions = jax.random.uniform(k_act, (steps, n, env.action_dim), minval=-1.0, maxval=1.0)

    def step(ts, inp):
        a, k = inp
        nt = jax.vmap(env.step)(ts.state, a, jax.random.split(k, n))
        return nt, nt.obs

    _, obs = jax.jit(lambda ts: jax.lax.scan(step, ts, (actions, jax.random.split(k_env, steps))))(ts)
    at = np.array(saved_steps(steps))
    x = jnp.concatenate([ts.obs, jax.random.normal(k_obs, (n, env.obs_dim))])
    mean = jax.jit(lambda x: ppo.policy_action({"actor": actor}, x, None, deterministic=True))(x)
    return {"steps": at, "obs": np.asarray(obs)[at - 1], "policy_mean": np.asarray(mean, np.float32)}


def compare(paths: list[str]) -> str:
    """A markdown table: each trace's largest |difference| from the first, per step and for the policy."""
    traces = []
    for p in paths:
        try:
            with np.load(p) as z:
                traces.append({k: z[k] for k in ("steps", "obs", "policy_mean", "label")})
        except (OSError, ValueError, KeyError) as e:
            raise SystemExit(f"{p}: not a det_check trace ({e})")
    ref = traces[0]
    for p, t in zip(paths[1:], traces[1:]):
        if t["obs"].shape != ref["obs"].shape or not np.array_equal(t["steps"], ref["steps"]):
            raise SystemExit(f"{p}: obs {t['obs'].shape} at steps {t['steps'].tolist()} do not match "
                             f"{paths[0]}'s {ref['obs'].shape} at {ref['steps'].tolist()}")
    labels = [str(t["label"]) for t in traces]
    head = ["| after step | " + " | ".join(labels[1:]) + " |", "|---" * len(labels) + "|"]
    # per trace, each env's largest |difference| from the reference at each saved step: (steps, envs)
    dist = [np.abs(t["obs"] - ref["obs"]).max(axis=-1) for t in traces[1:]]
    rows = [f"| {s} | " + " | ".join(f"{d[i].max():.2g} ({(d[i] > 1e-3).mean():.0%} of envs > 1e-3)"
                                     for d in dist) + " |" for i, s in enumerate(ref["steps"])]
    pol = [f"{np.abs(t['policy_mean'] - ref['policy_mean']).max():.2g}" for t in traces[1:]]
    rows.append("| policy mean (no physics) | " + " | ".join(pol) + " |")
    # which envs still agree after the first saved step: a wrong batched op may spare, e.g., env 0
    n = ref["obs"].shape[1]
    agree = []
    for lab, d in zip(labels[1:], dist):
        ok = np.flatnonzero(d[0] <= 1e-3).tolist()
        agree.append(f"- {lab}: {len(ok)} of {n}" + (f" {ok}" if 0 < len(ok) <= 16 else ""))
    return (f"Largest absolute difference from `{labels[0]}` ({paths[0]}), over envs and observation "
            "entries:\n\n" + "\n".join(head + rows) + f"\n\nEnvs within 1e-3 of `{labels[0]}` after step "
            f"{ref['steps'][0]}:\n" + "\n".join(agree) + "\n")


def scatter_cases(envs: int = 64, bodies: int = 12, seed: int = 0) -> dict:
    """Fixed inputs shaped as jax2d's: per env, updates to `bodies` bodies whose index row repeats bodies,
    varies by env and points out of range (negative ones wrap once, as in numpy; the rest are dropped)."""
    rng = np.random.default_rng(seed)
    row = np.array([4, 4, 0, 0, 0, 0, bodies, bodies + 1, -1, -bodies - 3, 0, 0], np.int32)
    idx = np.tile(row, (envs, 1))
    idx[:, 1] = rng.integers(0, bodies, envs)  # one index that differs between envs
    return {"x": rng.normal(size=(envs, bodies, 2)).astype(np.float32), "idx": idx,
            "u": rng.normal(size=(envs, row.size, 2)).astype(np.float32)}


scatter_reference = scatter_repro.reference  # x.at[idx].add(u) per env, by a loop


def scatter_check(add=lambda x, i, u: x.at[i].add(u)) -> list[tuple[str, float, list[int]]]:
    """(case, largest |error| against the loop, envs past 1e-4) for the scatter-add `add`, jitted: vmapped
    over envs on vectors and on scalars (velocities, angular velocities), and env 0 alone unbatched."""
    c = scatter_cases()
    x, idx, u = c["x"], c["idx"], c["u"]
    ref = scatter_reference(x, idx, u)
    batched = jax.jit(jax.vmap(add))
    runs = [("vmapped, (envs, bodies, 2)", np.asarray(batched(x, idx, u)), ref),
            ("vmapped, (envs, bodies)", np.asarray(batched(x[..., 0], idx, u[..., 0])), ref[..., 0]),
            ("env 0 alone, unbatched", np.asarray(jax.jit(add)(x[0], idx[0], u[0]))[None], ref[:1])]
    out = []
    for name, got, want in runs:
        err = np.abs(got - want).reshape(got.shape[0], -1).max(axis=1)
        out.append((name, float(err.max()), np.flatnonzero(err > 1e-4).tolist()))
    return out


def default_label() -> str:
    """A report's name when none is given: the XLA flags, else the device."""
    dev = jax.devices()[0]
    return os.environ.get("XLA_FLAGS") or f"{dev.platform}:{dev.device_kind} default flags"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("trace")
    t.add_argument("level")
    t.add_argument("--run-dir", required=True, help="holds experts/<level>.npz")
    t.add_argument("--preset", default="full")
    t.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE", help="the expert's preset knobs")
    t.add_argument("--envs", type=int, default=64)
    t.add_argument("--steps", type=int, default=256)
    t.add_argument("--label", help="the trace's name in compare's table (default: XLA_FLAGS, or the device)")
    t.add_argument("--out", required=True, help=".npz")
    c = sub.add_parser("compare")
    c.add_argument("traces", nargs="+", help="the first is the reference")
    c.add_argument("--out", required=True, help="markdown report")
    sc = sub.add_parser("scatter")
    sc.add_argument("--label", help="the report's name (default: XLA_FLAGS, or the device)")
    sc.add_argument("--out", required=True, help="markdown report")
    args = ap.parse_args(argv)
    command = f"`python -m experiments.det_check {' '.join(sys.argv[1:] if argv is None else argv)}`; "
    if args.cmd == "compare":
        if len(args.traces) < 2:
            raise SystemExit("compare needs at least two traces")
        text = command + f"{pipeline.provenance_text()}.\n\n" + compare(args.traces)
        atomic_file.write_text(args.out, text)
        print(text)
        return
    if args.cmd == "scatter":
        label = args.label or default_label()
        rows = [f"| {n} | {e:.2g} | {len(bad)}{f' {bad[:16]}' if bad else ''} |"
                for n, e, bad in scatter_check()]
        text = (command + f"{pipeline.provenance_text()}.\n\n"
                f"`{label}`: `x.at[i].add(u)` against a numpy loop "
                "(64 envs, 12 bodies, 12 updates per env with repeated and out-of-range indices):\n\n"
                "| case | largest abs error | envs past 1e-4 |\n|---|---|---|\n" + "\n".join(rows) + "\n")
        atomic_file.write_text(args.out, text)
        print(text)
        return
    for name in ("envs", "steps"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name} must be >= 1, got {getattr(args, name)}")
    env, actor, _ = best_expert(args.level, args.run_dir, args.preset, args.set)
    out = trace(env, actor, args.envs, args.steps)
    label = args.label or default_label()
    with atomic_file.atomic_open(args.out, "wb") as f:
        np.savez(f, label=np.array(label), **out)
    print(f"wrote {args.out}: {label}, obs {out['obs'].shape} at steps {out['steps'].tolist()}")


if __name__ == "__main__":
    main()
