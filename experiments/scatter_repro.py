"""A self-contained test (jax and numpy only) of a vmapped `x.at[i].add(u)` under an XLA flag set, for a
report upstream. Session 63 found that with XLA_FLAGS=--xla_gpu_deterministic_ops=true on an H100 (jax 0.11.2)
this scatter-add is wrong in most envs when each env's x is a vector of scalars and some indices (with nonzero
updates) are past the end, and right when each env's x holds 2-d rows (velocities) or runs unbatched. With the
updates past the end 0, as jax2d masks them, it is wrong in 1 of 64 (session 64;
experiments/results/kinetix_determinism_gpu/det_stages_s63/). This tells which indices and shapes break it:
every cell is the largest |error| against a numpy loop, with the envs past 1e-4 out of all.

    XLA_FLAGS=--xla_gpu_deterministic_ops=true python -m experiments.scatter_repro [--out X.md]
"""
from __future__ import annotations

import argparse
import os

import jax
import jax.numpy as jnp
import numpy as np

ENVS, BODIES, UPDATES = 64, 12, 12


def index_rows(kind: str, rng) -> np.ndarray:
    """(ENVS, UPDATES) int32 indices into BODIES, each env its own row."""
    if kind == "one env's row for all":
        return np.tile(rng.integers(0, BODIES, UPDATES), (ENVS, 1)).astype(np.int32)
    unique = kind == "unique, in range"
    rows = [rng.permutation(BODIES)[:UPDATES] if unique else rng.integers(0, BODIES, UPDATES)
            for _ in range(ENVS)]
    idx = np.array(rows, np.int32)
    if kind == "repeated, some past the end":
        idx[:, :3] = [BODIES, BODIES + 1, BODIES + 5]
    elif kind == "repeated, some negative":
        idx[:, :3] = [-1, -2, -1]
    elif kind == ZERO_PAST_END:
        idx[:, :6] = [BODIES, BODIES + 1, 0, 0, 0, 0]
    return idx


# jax2d's motors (h17_unicycle's joints): torques added at b_index = [12, 13, 0, 0, 0, 0] into the polygons,
# masked to 0 where the index is a circle's (past the end). Does an update of 0 past the end still corrupt?
ZERO_PAST_END = "as jax2d's motors: past the end, with updates of 0"
KINDS = ("unique, in range", "repeated, in range", "one env's row for all", "repeated, some past the end",
         "repeated, some negative", ZERO_PAST_END)


def reference(x: np.ndarray, idx: np.ndarray, u: np.ndarray) -> np.ndarray:
    """x.at[idx].add(u) per env (leading axis), by a loop: JAX's semantics (one wrap of a negative index, then
    drop). Also det_check's reference."""
    out, n = x.copy(), x.shape[1]
    for b in range(x.shape[0]):
        for k, i in enumerate(idx[b]):
            i = i + n if i < 0 else i
            if 0 <= i < n:
                out[b, i] += u[b, k]
    return out


# Shapes of each env's x: (BODIES,) scalars, (BODIES, 2) rows, and (BODIES, 1) (the scalars as 1-wide rows).
FORMS = {
    "scalars (envs, bodies)": lambda a: a,
    "rows (envs, bodies, 2)": lambda a: np.stack([a, -a], -1),
    "scalars as (envs, bodies, 1)": lambda a: a[..., None],
}


def cell(kind: str, form: str, seed: int = 0, op=lambda x, i, u: x.at[i].add(u)) -> tuple[float, int]:
    """(largest |error| of the jitted, vmapped `op` against the loop, envs past 1e-4)."""
    rng = np.random.default_rng(seed)
    idx = index_rows(kind, rng)
    shape = FORMS[form]
    x = shape(rng.normal(size=(ENVS, BODIES)).astype(np.float32))
    u = rng.normal(size=(ENVS, UPDATES)).astype(np.float32)
    u = shape(np.where(idx >= BODIES, 0.0, u).astype(np.float32) if kind == ZERO_PAST_END else u)
    got = np.asarray(jax.jit(jax.vmap(op))(x, idx, u))
    err = np.abs(got - reference(x, idx, u)).reshape(ENVS, -1).max(axis=1)
    return float(err.max()), int((err > 1e-4).sum())


def collided_envs(idx: np.ndarray, bodies: int = BODIES) -> list[int]:
    """The envs that a flattened (env * bodies + index) scatter without per-env bounds would corrupt: env b,
    where an index of env b - 1 past the end (bodies + j) lands on a body j that env b itself updates.
    Session 63's model of the deterministic mode's failure, made after the GPU run (see its README). It
    ignores the updates' values: where the updates past the end are 0 it overcounts (jax2d's row: 63 here, 1
    on the GPU in session 64)."""
    out = []
    for b in range(1, idx.shape[0]):
        mine = {i + bodies if i < 0 else i for i in idx[b].tolist()}
        if mine & {i - bodies for i in idx[b - 1].tolist() if bodies <= i < 2 * bodies}:
            out.append(b)
    return out


def predicted() -> str:
    """Per index kind, how many envs `collided_envs` says a scatter corrupts (computed, no scatter run)."""
    hit = {kind: collided_envs(index_rows(kind, np.random.default_rng(0))) for kind in KINDS}
    rows = [f"| {kind} | {len(hit[kind])}/{ENVS} |" for kind in KINDS]
    return "| indices | envs the collision model corrupts |\n|---|---|\n" + "\n".join(rows) + "\n"


def table() -> str:
    head = "| indices | " + " | ".join(FORMS) + " |\n|---" + "|---" * len(FORMS) + "|\n"
    rows = []
    for kind in KINDS:
        cells = [cell(kind, form) for form in FORMS]
        rows.append(f"| {kind} | " + " | ".join(f"{e:.2g} ({n}/{ENVS})" for e, n in cells) + " |")
    dev = jax.devices()[0]
    flags = os.environ.get("XLA_FLAGS", "")
    return (f"jax {jax.__version__}, {dev.platform}:{dev.device_kind}, XLA_FLAGS={flags!r}: "
            f"`jax.jit(jax.vmap(lambda x, i, u: x.at[i].add(u)))`, {ENVS} envs, {BODIES} bodies, {UPDATES} "
            "updates per env; largest |error| against a numpy loop (envs past 1e-4)\n\n"
            + head + "\n".join(rows) + "\n")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", help="also write the table here")
    ap.add_argument("--predict", action="store_true", help="the collision model's counts (runs no scatter)")
    args = ap.parse_args(argv)
    text = predicted() if args.predict else table()
    if args.out:
        with open(args.out, "w") as f:  # not atomic_file: this file imports nothing of ours, to paste upstream
            f.write(text)
    print(text)


if __name__ == "__main__":
    main()
