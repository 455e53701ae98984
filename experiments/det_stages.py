"""Which part of jax2d's physics step does an XLA flag change? Session 62 found that under
XLA_FLAGS=--xla_gpu_deterministic_ops=true one physics step of h17_unicycle already moves observations by up
to 0.33 on an H100, where a CPU and the GPU's default agree to 2.4e-07
(experiments/results/kinetix_determinism_gpu/det_physics_s62/). This runs the step's parts one by one.

`make` (on a reference machine, e.g. this CPU): n envs of a level stepped k times with fixed uniform actions
and noise keys, then each part of jax2d's `PhysicsEngine.step` applied to that state alone, jitted and
vmapped over the envs as the rollouts are: the collision manifolds, the three contact warm starts, the joints'
warm start, one joint pass, the three contact solver passes, the whole engine step (gravity, motors and
thrusters are only inside it) and Kinetix's env step (2 engine steps and the observation). Every input and
output is saved. `check` (one process per XLA flag set) reruns each part on the saved inputs and reports how
far its outputs are from the saved ones, so each part is judged on the same input and rounding does not grow.

    python -m experiments.det_stages make h17_unicycle --out runs/det_stages_cpu.npz
    XLA_FLAGS=... python -m experiments.det_stages check runs/det_stages_cpu.npz --out X.md
"""
from __future__ import annotations

import argparse
import functools
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from acnet_jax import atomic_file, pipeline
from envs.kinetix import KinetixEnv
from experiments.det_check import default_label


def parts(env: KinetixEnv) -> dict:
    """name -> f(state, manifolds, action, params) for one env (vmapped by the caller): the step's parts."""
    eng, kenv = env._env.physics_engine, env._env
    return {
        "manifolds": lambda s, m, a, p: eng.calculate_collision_manifolds(s),
        "warm start rr": lambda s, m, a, p: eng.ws_rr_fn(s, m[0]),
        "warm start cr": lambda s, m, a, p: eng.ws_cr_fn(s, m[1]),
        "warm start cc": lambda s, m, a, p: eng.ws_cc_fn(s, m[2]),
        "warm start joints": lambda s, m, a, p: eng.ws_j_fn(s),
        "joints pass": lambda s, m, a, p: eng.j_fn(s, p),
        "contacts rr pass": lambda s, m, a, p: eng.rr_fn(s, m[0], p),
        "contacts cr pass": lambda s, m, a, p: eng.cr_fn(s, m[1], p),
        "contacts cc pass": lambda s, m, a, p: eng.cc_fn(s, m[2], p),
        "engine step": lambda s, m, a, p: eng.step(s, p, a),
        "env step": lambda s, m, a, p: kenv.engine_step(s, a, p)[:2],  # (obs, state)
    }


def run_part(f, state, manifolds, action, params):
    return jax.jit(jax.vmap(f, (0, 0, 0, None)))(state, manifolds, action, params)


def make(env: KinetixEnv, n: int, k: int, names=None) -> dict:
    """The saved inputs (state after k steps, its manifolds, an engine action) and each part's output (all
    parts, or those named)."""
    k_act, k_env, k_step = jax.random.split(jax.random.PRNGKey(0), 3)
    ts = jax.vmap(env.reset)(jax.random.split(k_act, n))
    acts = jax.random.uniform(k_act, (k, n, env.action_dim), minval=-1.0, maxval=1.0)

    def step(ts, inp):
        a, kk = inp
        return jax.vmap(env.step)(ts.state, a, jax.random.split(kk, n)), None

    if k:
        ts, _ = jax.jit(lambda ts: jax.lax.scan(step, ts, (acts, jax.random.split(k_env, k))))(ts)
    state = ts.state.env
    raw = jax.vmap(env.process_action)(jax.random.uniform(k_step, (n, env.action_dim), minval=-1.0),
                                       jax.random.split(k_step, n))
    kenv = env._env
    action = jax.vmap(lambda a, s: kenv.action_type.process_action(a, s, kenv.static_env_params))(raw, state)
    fs = parts(env)
    manifolds = run_part(fs["manifolds"], state, None, action, env.env_params)
    out = {name: manifolds if name == "manifolds" else run_part(f, state, manifolds, action, env.env_params)
           for name, f in fs.items() if not names or name in names}
    return {"inputs": (state, manifolds, action), "outputs": out}


def to_npz(saved: dict, level: str, k: int) -> dict:
    flat = {f"in/{i}": np.asarray(x) for i, x in enumerate(jax.tree.leaves(saved["inputs"]))}
    for name, o in saved["outputs"].items():
        flat.update({f"out/{name}/{i}": np.asarray(x) for i, x in enumerate(jax.tree.leaves(o))})
    return {**flat, "level": np.array(level), "k": np.array(k), "label": np.array(default_label()),
            "parts": np.array(list(saved["outputs"])), "envs": np.array(saved["inputs"][2].shape[0])}


def from_npz(z, env: KinetixEnv) -> dict:
    """The saved pytrees, rebuilt on the structures this code makes (checked leaf by leaf)."""
    n = int(z["envs"])
    names = [str(x) for x in z["parts"]]
    shapes = jax.eval_shape(lambda: make(env, n, 0, names))  # the structures, traced only
    def rebuild(tree, prefix):
        leaves, treedef = jax.tree.flatten(tree)
        got = [z[f"{prefix}/{i}"] if f"{prefix}/{i}" in z else None for i in range(len(leaves))]
        for i, (want, g) in enumerate(zip(leaves, got)):
            if g is None or g.shape != want.shape or g.dtype != want.dtype:
                raise SystemExit(f"{prefix} leaf {i}: saved {None if g is None else (g.shape, g.dtype)}, this "
                                 f"code makes {(want.shape, want.dtype)}: not a det_stages file of this code")
        return jax.tree.unflatten(treedef, [jnp.asarray(g) for g in got])
    return {"inputs": rebuild(shapes["inputs"], "in"),
            "outputs": {name: rebuild(o, f"out/{name}") for name, o in shapes["outputs"].items()}}


def distance(got, want) -> tuple[float, np.ndarray, int]:
    """(largest |difference| over float leaves, per env (n,), mismatched int/bool entries); NaN == NaN."""
    worst, mism = None, 0
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        g, w = np.asarray(g), np.asarray(w)
        if np.issubdtype(w.dtype, np.floating):
            d = np.abs(g.astype(np.float64) - w)
            d = np.where(np.isnan(g) & np.isnan(w), 0.0, np.where(np.isnan(d), np.inf, d))
            per = d.reshape(d.shape[0], -1).max(axis=1) if d[0].size else np.zeros(d.shape[0])
            worst = per if worst is None else np.maximum(worst, per)
        else:
            mism += int((g != w).sum())
    return float(worst.max()), worst, mism


def check(saved: dict, env: KinetixEnv, names=None) -> list[tuple[str, float, float, int, float]]:
    """(part, largest |error|, share of envs past 1e-3, int/bool mismatches, seconds) per part."""
    state, m, action = saved["inputs"]
    rows = []
    for name, f in parts(env).items():
        if name not in saved["outputs"] or (names and name not in names):
            continue
        t = time.perf_counter()
        got = jax.block_until_ready(run_part(f, state, m, action, env.env_params))
        err, per, mism = distance(got, saved["outputs"][name])
        rows.append((name, err, float((per > 1e-3).mean()), mism, time.perf_counter() - t))
    return rows


def report(rows, label: str, ref_label: str, n: int, k: int) -> str:
    body = "\n".join(f"| {p} | {e:.2g} | {s:.0%} | {m} | {t:.1f} |" for p, e, s, m, t in rows)
    return (f"`{label}` against `{ref_label}`: each part of jax2d's step on the same saved input ({n} envs, "
            f"state after {k} steps)\n\n| part | largest abs error | envs past 1e-3 | int/bool mismatches | "
            f"s (compile + run) |\n|---|---|---|---|---|\n{body}\n")


@functools.lru_cache(maxsize=4)
def level_env(level: str) -> KinetixEnv:
    return KinetixEnv(level)  # kept: building one compiles its observation (~6 s on a CPU)


def check_parts(env: KinetixEnv, names) -> None:
    known = list(parts(env))
    bad = [p for p in names or [] if p not in known]
    if bad:
        raise SystemExit(f"unknown part(s) {bad}; parts: {known}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    mk = sub.add_parser("make")
    mk.add_argument("level")
    mk.add_argument("--envs", type=int, default=64)
    mk.add_argument("--steps", type=int, default=8, help="steps before the saved state (0: the level)")
    mk.add_argument("--parts", nargs="*", help="only these parts (default: all)")
    mk.add_argument("--out", required=True, help=".npz")
    ck = sub.add_parser("check")
    ck.add_argument("saved", help="make's .npz")
    ck.add_argument("--parts", nargs="*", help="only these parts (default: all)")
    ck.add_argument("--label", help="the report's name (default: XLA_FLAGS, or the device)")
    ck.add_argument("--out", required=True, help="markdown report")
    args = ap.parse_args(argv)
    command = f"`python -m experiments.det_stages {' '.join(sys.argv[1:] if argv is None else argv)}`; "
    if args.cmd == "make":
        if args.envs < 1 or args.steps < 0:
            raise SystemExit(f"--envs must be >= 1 and --steps >= 0, got {args.envs} and {args.steps}")
        env = level_env(args.level)
        check_parts(env, args.parts)
        flat = to_npz(make(env, args.envs, args.steps, args.parts), args.level, args.steps)
        with atomic_file.atomic_open(args.out, "wb") as f:
            np.savez(f, **flat)
        print(f"wrote {args.out}: {args.level}, {args.envs} envs after {args.steps} steps, {len(flat)} arrays")
        return
    try:
        z = dict(np.load(args.saved))
        level, k, ref_label, n, _ = str(z["level"]), int(z["k"]), str(z["label"]), int(z["envs"]), z["parts"]
    except (OSError, ValueError, KeyError) as e:
        raise SystemExit(f"{args.saved}: not a det_stages file ({e})")
    env = level_env(level)
    check_parts(env, args.parts)
    saved = from_npz(z, env)
    unsaved = [p for p in args.parts or [] if p not in saved["outputs"]]
    if unsaved:
        raise SystemExit(f"part(s) {unsaved} not in {args.saved}, which holds {list(saved['outputs'])}")
    rows = check(saved, env, args.parts)
    text = (command + f"{pipeline.provenance_text()}.\n\n"
            + report(rows, args.label or default_label(), ref_label, n, k))
    atomic_file.write_text(args.out, text)
    print(text)


if __name__ == "__main__":
    main()
