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

    XLA_FLAGS=... python -m experiments.det_check trace h17_unicycle --run-dir runs/s61_def4 \
        --set ppo_seeds=4 --out runs/det_default.npz
    python -m experiments.det_check compare runs/det_cpu.npz runs/det_default.npz runs/det_det.npz --out X.md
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
    rows = []
    for i, s in enumerate(ref["steps"]):
        cells = []
        for t in traces[1:]:
            d = np.abs(t["obs"][i] - ref["obs"][i])
            far = (d.max(axis=-1) > 1e-3).mean()  # envs whose observation moved by more than 1e-3 anywhere
            cells.append(f"{d.max():.2g} ({far:.0%} of envs > 1e-3)")
        rows.append(f"| {s} | " + " | ".join(cells) + " |")
    pol = [f"{np.abs(t['policy_mean'] - ref['policy_mean']).max():.2g}" for t in traces[1:]]
    rows.append("| policy mean (no physics) | " + " | ".join(pol) + " |")
    return (f"Largest absolute difference from `{labels[0]}` ({paths[0]}), over envs and observation "
            "entries:\n\n" + "\n".join(head + rows) + "\n")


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
    args = ap.parse_args(argv)
    if args.cmd == "compare":
        if len(args.traces) < 2:
            raise SystemExit("compare needs at least two traces")
        text = (f"`python -m experiments.det_check {' '.join(sys.argv[1:] if argv is None else argv)}`; "
                f"{pipeline.provenance_text()}.\n\n" + compare(args.traces))
        atomic_file.write_text(args.out, text)
        print(text)
        return
    for name in ("envs", "steps"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name} must be >= 1, got {getattr(args, name)}")
    env, actor, _ = best_expert(args.level, args.run_dir, args.preset, args.set)
    out = trace(env, actor, args.envs, args.steps)
    dev = jax.devices()[0]
    label = args.label or os.environ.get("XLA_FLAGS") or f"{dev.platform}:{dev.device_kind} default flags"
    with atomic_file.atomic_open(args.out, "wb") as f:
        np.savez(f, label=np.array(label), **out)
    print(f"wrote {args.out}: {label}, obs {out['obs'].shape} at steps {out['steps'].tolist()}")


if __name__ == "__main__":
    main()
