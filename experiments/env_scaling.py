"""Kinetix's physics alone against batch size, and the shortest the 12-level sweep can be at that speed.

The issue asks for 2048 episodes per level per cell and the whole pipeline in 25 min on one H100. The sweep's
calls step levels x envs x up to max_delay_batch delays at once (kinetix_sweep), and the physics runs faster
per env at bigger batches. This compiles the env-only program (random commands, no policy) at each batch
the sweep's calls use, times it on the default device, and sums each call's env steps over the rate at its
batch: the sweep's run time if the policy cost nothing (a lower bound up to the rates' noise; with the policy
in the loop the 12-level sweep's calls ran at .12-.53 of env-only at e = 1 and .34-.79 at e = 4, session 65).
Compile time is not in it.
`--sweep-s S` then runs the sweep itself (kinetix_sweep.run_sweep) on untrained policies for S seconds: the
rate of each scheme it reaches, with the policy in the loop, at the sweep's own batches.
`--bounds` reads such reports (one at delay 1, e = 1, one at delay 4, e = 4) and prints the sweep's minutes,
lower and upper (`bounds`), with no device work.

    python -m experiments.env_scaling --out FILE.md [--plot FILE.png] [--steps 64] [--sweep-s 240] [--set ...]
    python -m experiments.env_scaling --bounds REPORT.md ... [--set ...]   # minutes from --sweep-s reports
(`--bounds` prices the episode counts the reports swept, where --set does not name eval_envs, bid_eval_envs.)
"""
from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import pathlib
import re
import time

import jax
import jax.numpy as jnp
import numpy as np

from acnet_jax import acnet as acnet_lib
from acnet_jax import data, model, pipeline
from acnet_jax import kinetix_stages as ks
from acnet_jax import kinetix_sweep as kw
from acnet_jax.kinetix import get_preset
from acnet_jax.kinetix_stages import KinetixPreset, padded, shard_leading

# The issue's sweep: 2048 episodes per cell (BID 512, as the runs of sessions 62-63 at 2048), the full grid.
ISSUE_SET = ("eval_envs=2048", "bid_eval_envs=512")


def _calls(kp: KinetixPreset) -> list[tuple[str, int, int, int]]:
    """(scheme, e, envs per level in one physics batch, env steps) of every call of kp's whole sweep that
    computes something: n episodes x k delays, counted as kinetix_sweep.run_sweep counts them (padded levels)."""
    lp = padded(len(kp.levels))
    return [(c.scheme, c.e, c.n * len(c.run), c.env_steps(lp, kp.max_steps))
            for c in kw.plan_calls(kp, kw.work_items(kp)) if c.run]


def call_shapes(kp: KinetixPreset) -> list[tuple[int, int]]:
    """(envs per level in one batch, env steps) of each of kp's sweep calls."""
    return [(b, n) for _, _, b, n in _calls(kp)]


def scheme_steps(kp: KinetixPreset) -> dict[str, int]:
    """Env steps of kp's whole sweep by the scheme whose calls compute them (sync's come with naive's)."""
    out: dict[str, int] = {}
    for s, _, _, n in _calls(kp):
        out[s] = out.get(s, 0) + n
    return out


def scheme_envs(kp: KinetixPreset) -> dict[str, int]:
    """Envs stepped at once (all padded levels) in each scheme's largest call: where its rate sits on a plot."""
    lp, out = padded(len(kp.levels)), {}
    for s, _, b, _ in _calls(kp):
        out[s] = max(out.get(s, 0), b * lp)
    return out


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


# The e = 4 rate a scheme's calls at e >= 2 are bounded by: the one of its cost class (plain, guided, BID).
COST_LIKE = {"naive": "naive", "sync": "naive", "training_rtc": "naive", "acnet": "naive", "naive_base24": "naive",
             "rtc": "rtc", "acnet_rtc": "rtc", "bid": "bid"}


def report_rates(text: str) -> tuple[int, dict[str, int], dict[str, float]]:
    """(the sweep's one delay, its episode counts, scheme -> env-steps/s) from one `--sweep-s` report of main."""
    d = re.search(r"^The sweep itself .* on delays ([0-9,]+) \(headline\)", text, re.M)
    sizes = re.search(r"^The sweep: eval_envs=(\d+), bid_eval_envs=(\d+),", text, re.M)
    if not d or not sizes:
        raise ValueError("not a report of `env_scaling --sweep-s` (no sweep or no sweep-sizes line)")
    if "," in d.group(1):
        raise ValueError(f"report swept delays {d.group(1)}: bounds need one delay per report")
    rates = {s: float(r.replace(",", "")) for s, r in re.findall(r"^\| (\w+) \| ([0-9,]+) \|", text, re.M)
             if s in COST_LIKE}
    return int(d.group(1)), {"eval_envs": int(sizes.group(1)), "bid_eval_envs": int(sizes.group(2))}, rates


def bounds(kp: KinetixPreset, texts: list[str]) -> dict[str, tuple[float, float]]:
    """(lower, upper) seconds of kp's sweep, full grid and headline, no compile, from the schemes' measured
    rates with the policy in the loop (reports of main at delay 1, e = 1, and at delay 4, e = 4). Upper: every
    call at its scheme's e = 1 rate. Lower: the calls with e >= 2 at the e = 4 rate of their cost class: a lower
    bound if the rate only grows with e (fewer chunks to infer per step)."""
    by_e: dict[int, dict[str, float]] = {1: {}, 4: {}}
    for t in texts:
        d, sizes, r = report_rates(t)
        if d not in by_e:
            raise ValueError(f"a report at delay {d}: bounds use delays 1 (e = 1) and 4 (e = 4)")
        if sizes != {"eval_envs": kp.eval_envs, "bid_eval_envs": kp.bid_eval_envs}:
            raise ValueError(f"a report swept {sizes}, not this preset's eval_envs={kp.eval_envs}, "
                             f"bid_eval_envs={kp.bid_eval_envs}")
        by_e[d].update(r)
    out = {}
    for name, p in (("grid", kp), ("headline", headline(kp))):
        calls = _calls(p)
        need = {(1, s) for s, _, _, _ in calls} | {(4, COST_LIKE[s]) for s, e, _, _ in calls if e > 1}
        if missing := sorted(f"{s} at e = {e}" for e, s in need if s not in by_e[e]):
            raise ValueError(f"no rate measured for {', '.join(missing)}")
        lo = hi = 0.0
        for s, e, _, n in calls:
            hi += n / by_e[1][s]
            lo += n / (by_e[1][s] if e == 1 else by_e[4][COST_LIKE[s]])
        out[name] = (lo, hi)
    return out


def _levels(kp: KinetixPreset):
    """(one env, kp's levels stacked, padded and sharded), as the pipeline's sweep gets them."""
    from envs.kinetix import KinetixEnv, stack_levels

    envs = [KinetixEnv(lv, action_noise=kp.action_noise, max_steps=kp.max_steps) for lv in kp.levels]
    return envs[0], shard_leading(stack_levels(envs), padded(len(envs)))


def measure(kp: KinetixPreset, sizes: list[int], steps: int, log=print) -> dict[int, dict]:
    """env_only_rate at each envs-per-level size over all of kp's levels; programs compile side by side."""
    env, levels = _levels(kp)
    key = jax.random.PRNGKey(kp.seed)
    t = time.perf_counter()
    with concurrent.futures.ThreadPoolExecutor(max(1, kp.compile_workers)) as pool:
        progs = {n: pool.submit(kw.compile_env_only, env, levels, n, steps, key) for n in sizes}
        out = {}
        for n in sizes:  # run one at a time, the rest still compiling beside it
            out[n] = kw.env_only_rate(progs[n].result())
            log(f"[env_scaling] {n:>6} envs per level ({out[n]['envs']} in all): "
                f"{out[n]['env_steps_per_s']:,.0f} env-steps/s (compile {out[n]['compile_s']:.1f}s, "
                f"{time.perf_counter() - t:.0f}s so far)")
    return out


def untrained_run(kp: KinetixPreset, env, key) -> pipeline.Run:
    """Every scheme's policies at their init, stacked over kp's levels (padded, sharded) as train_policies
    stacks trained ones, with identity normalisation. A sweep's speed does not depend on the weights: every
    step of every env is computed, after an episode's end too (rollout freezes the state by a select)."""
    p = ks.policy_preset(kp)
    cfg = pipeline.model_config(p, env)
    lp = padded(len(kp.levels))
    keys = shard_leading(jax.random.split(key, len(kp.levels)), lp)
    base = jax.vmap(lambda k: model.init(k, cfg))(keys)
    frozen, head = acnet_lib.split(base)
    acn = {"pool": head["pool"], "acnet": jax.vmap(lambda k, pool: acnet_lib.init(k, cfg, p.acnet, pool))(
        keys, head["pool"])}
    ones = lambda x: jnp.broadcast_to(jnp.asarray(x, jnp.float32), (lp, *np.shape(x)))  # noqa: E731
    stats = data.NormStats(ones(-np.ones(env.obs_dim)), ones(np.ones(env.obs_dim)), ones(ks.ACT_LO),
                           ones(ks.ACT_HI))
    return pipeline.Run(p, cfg, shard_leading(stats, lp), base, base, frozen, acn, base)


def sweep_rate(kp: KinetixPreset, budget_s: float, log=print) -> dict:
    """kinetix_sweep.run_sweep itself on untrained policies (kp's levels, episodes and cells) until budget_s
    has passed: its timing (per-scheme env-steps/s with the policy in the loop, calls, compile). With
    kp.delays = (1,) and grid headline it is one call per scheme at e = 1 (sync's at d = 0)."""
    env, levels = _levels(kp)
    key = jax.random.PRNGKey(kp.seed)
    _, timing = kw.run_sweep(dataclasses.replace(kp, sweep_budget_s=budget_s), env, levels,
                             untrained_run(kp, env, key), key, log=log)
    return timing


def report(kp: KinetixPreset, rates: dict[int, dict], steps: int, device: str, command: str,
           timing: dict | None = None, budget_s: float = 0.0, sweep_delays=()) -> str:
    lines = [f"# Kinetix's sweep speed against batch size ({len(kp.levels)} levels)", "",
             f"Device: {device}. Command: `{command}`. Code: {pipeline.provenance_text()}.", "",
             f"The sweep: eval_envs={kp.eval_envs}, bid_eval_envs={kp.bid_eval_envs}, max_delay_batch="
             f"{kp.max_delay_batch}, grid={kp.grid}, max_steps={kp.max_steps}, schemes {', '.join(kp.schemes)}."]
    if rates:
        proj = projection(kp, {n: r["env_steps_per_s"] for n, r in rates.items()})
        lines += ["", f"Env-only stepping (random commands, no policy), {steps} steps per timed run after a warm-up "
                  "run of the same program:", "", "| envs per level | envs in all | env-steps/s | compile s |",
                  "|---|---|---|---|"]
        lines += [f"| {n} | {r['envs']} | {r['env_steps_per_s']:,.0f} | {r['compile_s']:.1f} |"
                  for n, r in sorted(rates.items())]
        lines += ["", "The sweep with each call at the physics' rate for its batch (no policy, no compile):", "",
                  "| cells | calls | env steps | seconds | minutes |", "|---|---|---|---|---|"]
        lines += [f"| {k} | {v['calls']} | {v['env_steps'] / 1e6:,.1f}M | {v['seconds']:,.0f} | "
                  f"{v['seconds'] / 60:.1f} |" for k, v in proj.items()]
    if timing:
        lines += ["", f"The sweep itself (`kinetix_sweep.run_sweep`, untrained policies: the speed does not depend "
                  f"on the weights) on delays {','.join(map(str, sweep_delays))} (headline), no new call after "
                  f"{budget_s:.0f} s: {timing['calls']} calls in {timing['run_s']:.0f} s of running, "
                  f"{timing['compile_s']:.0f} s of compile (side by side), {timing['env_steps'] / 1e6:,.1f}M env "
                  "steps. Each scheme's share of the sweep above (the full grid and its headline), at the rate its "
                  "calls ran:", "", "| scheme | env-steps/s | grid env steps | grid minutes | headline env steps | "
                  "headline minutes |", "|---|---|---|---|---|---|"]
        grid, head = scheme_steps(kp), scheme_steps(headline(kp))
        mins = {"grid": 0.0, "headline": 0.0}
        for s_, n in grid.items():
            r = timing["per_scheme"].get(s_, {}).get("env_steps_per_s")
            h = head.get(s_, 0)
            if r:
                mins["grid"] += n / r / 60
                mins["headline"] += h / r / 60
            lines.append(f"| {s_} | {f'{r:,.0f}' if r else 'not reached'} | {n / 1e6:,.1f}M | "
                         f"{f'{n / r / 60:.1f}' if r else '-'} | {h / 1e6:,.1f}M | "
                         f"{f'{h / r / 60:.1f}' if r else '-'} |")
        lines.append(f"| sum over the schemes reached | | | {mins['grid']:.1f} | | {mins['headline']:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    import sys

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="full")
    ap.add_argument("--set", nargs="*", default=[], help="KinetixPreset knobs (name=value) after the issue's")
    ap.add_argument("--steps", type=int, default=64, help="env steps per timed run (a static scan length)")
    ap.add_argument("--sizes", default="", help="envs per level, comma-separated (default: the sweep's calls; "
                    "0: no env-only programs)")
    ap.add_argument("--sweep-s", type=float, default=0.0, help="then run the sweep on untrained policies, no new "
                    "call after this many seconds (0: not)")
    ap.add_argument("--sweep-delays", default="1", help="the delays of that run, comma-separated (default 1: at the "
                    "headline, one call per scheme at e = 1)")
    ap.add_argument("--out", default="", help="markdown report (also printed)")
    ap.add_argument("--plot", default="", help="PNG of env-steps/s against envs stepped at once")
    ap.add_argument("--bounds", nargs="+", default=[], metavar="REPORT.md", help="no device work: the sweep's "
                    "minutes, lower and upper, from these `--sweep-s` reports (delays 1 and 4) of this preset")
    a = ap.parse_args(argv)
    if a.bounds:
        if extra := [f for f, v in (("--sweep-s", a.sweep_s), ("--out", a.out), ("--plot", a.plot)) if v]:
            raise ValueError(f"--bounds reads reports only: drop {', '.join(extra)}")
        texts = [pathlib.Path(f).read_text() for f in a.bounds]
        # the rates hold at the batches they were measured at: price the first report's episode counts, where
        # --set (applied after, so it wins) names none; `bounds` refuses a report that swept other counts
        sizes = tuple(f"{k}={v}" for k, v in report_rates(texts[0])[1].items())
        kp = get_preset(a.preset, sizes + tuple(a.set))
        for name, (lo, hi) in bounds(kp, texts).items():
            print(f"{name}: {lo / 60:.1f} - {hi / 60:.1f} min")
        return
    if a.steps < 1:
        raise ValueError(f"--steps must be >= 1, got {a.steps}")
    if a.sweep_s < 0:
        raise ValueError(f"--sweep-s must be >= 0, got {a.sweep_s}")
    if a.plot and a.sizes == "0" and not a.sweep_s:
        raise ValueError(f"--plot {a.plot!r} has nothing to draw: --sizes 0 and no --sweep-s")
    kp = get_preset(a.preset, ISSUE_SET + tuple(a.set))
    need = sorted({b for p in (kp, headline(kp)) for b, _ in call_shapes(p)})
    sizes = [] if a.sizes == "0" else [int(s) for s in a.sizes.split(",") if s] or need
    if sizes and (missing := sorted(set(need) - set(sizes))):
        raise ValueError(f"--sizes {a.sizes!r} lacks the sweep's batches {missing} (envs per level)")
    rates = measure(kp, sizes, a.steps) if sizes else {}
    ds = tuple(int(x) for x in a.sweep_delays.split(",") if x)
    if not ds or any(d not in kp.delays for d in ds):
        raise ValueError(f"--sweep-delays {a.sweep_delays!r}: each must be one of the sweep's delays {kp.delays}")
    kr = dataclasses.replace(kp, delays=ds, grid="headline")
    timing = sweep_rate(kr, a.sweep_s) if a.sweep_s else None  # after: on an idle device
    d = jax.devices()[0]
    text = report(kp, rates, a.steps, f"{d.device_kind} ({d.platform})", "python -m experiments.env_scaling "
                  + " ".join(sys.argv[1:] if argv is None else argv), timing, a.sweep_s, ds)
    print(text)
    if a.plot:
        from acnet_jax import plots
        at = scheme_envs(kr)
        reached = (timing or {}).get("per_scheme", {})
        plots.throughput({r["envs"]: r["env_steps_per_s"] for r in rates.values()},
                         {s_: (at[s_], t["env_steps_per_s"]) for s_, t in reached.items()},
                         a.plot, f"Kinetix, {len(kp.levels)} levels, {d.device_kind}")
    if a.out:
        from acnet_jax import atomic_file
        atomic_file.write_text(a.out, text)


if __name__ == "__main__":
    kw.cli(main)  # a --sweep-s sweep ends cut by its budget: leave without its compiles
