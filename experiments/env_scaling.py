"""Kinetix's physics alone against batch size, and the shortest the 12-level sweep can be at that speed.

The issue asks for 2048 episodes per level per cell and the whole pipeline in 25 min on one H100. The sweep's
calls step levels x envs x up to max_delay_batch delays at once (kinetix_sweep), and the physics runs faster
per env at bigger batches. This compiles the env-only program (random commands, no policy) at each batch
the sweep's calls use, times it on the default device, and sums each call's env steps over the rate at its
batch: the sweep's run time if the policy cost nothing (a lower bound up to the rates' noise; the policy in
the loop ran at .85 of env-only on h17_unicycle at 2048 envs, session 63). Compile time is not in it.

    python -m experiments.env_scaling --out FILE.md [--steps 64] [--set eval_envs=2048 ...]
"""
from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import math
import time

import jax

from acnet_jax import kinetix_sweep as kw
from acnet_jax.kinetix import get_preset
from acnet_jax.kinetix_stages import KinetixPreset, padded, shard_leading

# The issue's sweep: 2048 episodes per cell (BID 512, as the runs of sessions 62-63 at 2048), the full grid.
ISSUE_SET = ("eval_envs=2048", "bid_eval_envs=512")


def call_shapes(kp: KinetixPreset) -> list[tuple[int, int]]:
    """(envs per level in one physics batch, env steps) of every call of kp's whole sweep that computes
    something: n episodes x k delays, each ceil(max_steps / e) * e steps (kinetix_sweep.run_sweep's count)."""
    L = len(kp.levels)
    return [(c.n * len(c.run), L * c.n * len(c.run) * math.ceil(kp.max_steps / c.e) * c.e)
            for c in kw.plan_calls(kp, kw.work_items(kp)) if c.run]


def headline(kp: KinetixPreset) -> KinetixPreset:
    return dataclasses.replace(kp, grid="headline")


def projection(kp: KinetixPreset, rate: dict[int, float]) -> dict:
    """Env steps and seconds of kp's sweep at `rate` (env-steps/s by envs per level; every call's batch must be
    in it), for the full grid and for its headline cells alone."""
    out = {}
    for name, p in (("grid", kp), ("headline", headline(kp))):
        shapes = call_shapes(p)
        missing = sorted({b for b, _ in shapes} - set(rate))
        if missing:
            raise ValueError(f"no rate measured at {missing} envs per level (have {sorted(rate)})")
        out[name] = {"calls": len(shapes), "env_steps": sum(s for _, s in shapes),
                     "seconds": sum(s / rate[b] for b, s in shapes)}
    return out


def measure(kp: KinetixPreset, sizes: list[int], steps: int, log=print) -> dict[int, dict]:
    """env_only_rate at each envs-per-level size over all of kp's levels; programs compile side by side."""
    from envs.kinetix import KinetixEnv, stack_levels

    envs = [KinetixEnv(lv, action_noise=kp.action_noise, max_steps=kp.max_steps) for lv in kp.levels]
    levels = shard_leading(stack_levels(envs), padded(len(envs)))
    key = jax.random.PRNGKey(kp.seed)
    t = time.perf_counter()
    with concurrent.futures.ThreadPoolExecutor(max(1, kp.compile_workers)) as pool:
        progs = {n: pool.submit(kw.compile_env_only, envs[0], levels, n, steps, key) for n in sizes}
        out = {}
        for n in sizes:  # run one at a time, the rest still compiling beside it
            out[n] = kw.env_only_rate(progs[n].result())
            log(f"[env_scaling] {n:>6} envs per level ({out[n]['envs']} in all): "
                f"{out[n]['env_steps_per_s']:,.0f} env-steps/s (compile {out[n]['compile_s']:.1f}s, "
                f"{time.perf_counter() - t:.0f}s so far)")
    return out


def report(kp: KinetixPreset, rates: dict[int, dict], steps: int, device: str, command: str) -> str:
    proj = projection(kp, {n: r["env_steps_per_s"] for n, r in rates.items()})
    lines = [f"# Kinetix env-only stepping against batch size ({len(kp.levels)} levels)", "",
             f"Device: {device}. Command: `{command}`. {steps} steps per timed run, after a warm-up run of the "
             "same program.", "", "| envs per level | envs in all | env-steps/s | compile s |", "|---|---|---|---|"]
    lines += [f"| {n} | {r['envs']} | {r['env_steps_per_s']:,.0f} | {r['compile_s']:.1f} |"
              for n, r in sorted(rates.items())]
    lines += ["", f"The sweep at eval_envs={kp.eval_envs}, bid_eval_envs={kp.bid_eval_envs}, max_delay_batch="
              f"{kp.max_delay_batch}, with each call at the physics' rate for its batch (no policy, no compile):",
              "", "| cells | calls | env steps | seconds | minutes |", "|---|---|---|---|---|"]
    lines += [f"| {k} | {v['calls']} | {v['env_steps'] / 1e6:,.1f}M | {v['seconds']:,.0f} | {v['seconds'] / 60:.1f} |"
              for k, v in proj.items()]
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    import sys

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="full")
    ap.add_argument("--set", nargs="*", default=[], help="KinetixPreset knobs (name=value) after the issue's")
    ap.add_argument("--steps", type=int, default=64, help="env steps per timed run (a static scan length)")
    ap.add_argument("--sizes", default="", help="envs per level, comma-separated (default: the sweep's calls)")
    ap.add_argument("--out", default="", help="markdown report (also printed)")
    a = ap.parse_args(argv)
    if a.steps < 1:
        raise ValueError(f"--steps must be >= 1, got {a.steps}")
    kp = get_preset(a.preset, ISSUE_SET + tuple(a.set))
    need = sorted({b for p in (kp, headline(kp)) for b, _ in call_shapes(p)})
    sizes = [int(s) for s in a.sizes.split(",") if s] or need
    if missing := sorted(set(need) - set(sizes)):
        raise ValueError(f"--sizes {a.sizes!r} lacks the sweep's batches {missing} (envs per level)")
    rates = measure(kp, sizes, a.steps)
    d = jax.devices()[0]
    text = report(kp, rates, a.steps, f"{d.device_kind} ({d.platform})", "python -m experiments.env_scaling "
                  + " ".join(sys.argv[1:] if argv is None else argv))
    print(text)
    if a.out:
        from acnet_jax import atomic_file
        atomic_file.write_text(a.out, text)


if __name__ == "__main__":
    main()
