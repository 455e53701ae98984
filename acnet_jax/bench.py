"""`python -m acnet_jax.bench`: latency, chunk rate, jerk and handoff per scheme; training step costs.

- latency: one chunk for one observation (backbone + scheme), jitted, median and p95 after warm-up;
- chunk rate: 1 / median latency; `delay_steps`: the delay d this latency costs at the env's control period;
- rollout smoothness: jerk and handoff jump per scheme from a batched rollout at the bench delay;
- training: step time of stage 1 and ACNet stage 2 with K = 1, 4, 16 delays per cached latent, against
  stage 2 *without* the cache (the backbone recomputed for every delay), and traced vs static d rollouts.
Writes experiments/results/bench/<platform>.json and a jerk plot.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from acnet_jax import atomic_file, data, deploy, optim, pipeline, plots, presets, schemes, train


def _timeit(fn, *args, warmup: int = 3, reps: int = 30) -> dict:
    for _ in range(warmup):
        jax.block_until_ready(fn(*args))
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t)
    ts = np.array(ts) * 1e3
    return {"median_ms": float(np.median(ts)), "p95_ms": float(np.percentile(ts, 95)), "reps": reps}


def latency(run, env, scheme: str, d: int, reps: int) -> dict:
    p = run.preset
    encode, _ = deploy.policy_fns(run)
    fn = schemes.make_scheme(scheme, run.cfg, p.flow, p.e, p.acnet)

    @jax.jit
    def chunk(params, obs, prev, key):
        return fn(params, encode(params, obs), prev, jnp.int32(d), key)

    obs = env.reset(jax.random.key(0)).obs
    prev = jnp.zeros((p.horizon, env.action_dim))
    return _timeit(chunk, run.scheme_params(scheme), obs, prev, jax.random.key(1), reps=reps)


def train_steps(run, ds, ks=(1, 4, 16), reps: int = 10) -> dict:
    """Per-step wall time (one jitted optimiser step) of stage 1 and stage 2 with and without the cache."""
    p, cfg = run.preset, run.cfg
    ocfg = train.optim_config(p.train)
    batch = jax.tree.map(lambda x: x[: p.train.batch_size], ds)
    out = {}

    def step_fn(loss_fn):
        @jax.jit
        def step(tr, opt, frozen, batch, key):
            (_, m), g = jax.value_and_grad(loss_fn, has_aux=True)(tr, frozen, batch, key)
            return optim.update(ocfg, g, opt, tr)[:2]
        return step

    base = run.base
    out["stage1"] = _timeit(step_fn(train.base_loss_fn(cfg, p.flow)), base, optim.init(base), {}, batch,
                            jax.random.key(0), reps=reps)
    trainable = {"pool": run.acnet_trainable["pool"], "acnet": run.acnet_trainable["acnet"]}
    for k in ks:
        tc = dataclasses.replace(p.train, num_delays=k)
        cached = step_fn(train.acnet_loss_fn(cfg, p.acnet, p.flow, tc))
        out[f"stage2_K{k}_cached"] = _timeit(cached, trainable, optim.init(trainable), run.acnet_frozen, batch,
                                             jax.random.key(0), reps=reps)
        # No cache: each of the K delays sees its own copy of the sample, so the backbone runs B*K times.
        tc1 = dataclasses.replace(p.train, num_delays=1)
        rep = jax.tree.map(lambda x: jnp.repeat(x, k, axis=0), batch)
        nocache = step_fn(train.acnet_loss_fn(cfg, p.acnet, p.flow, tc1))
        out[f"stage2_K{k}_nocache"] = _timeit(nocache, trainable, optim.init(trainable), run.acnet_frozen, rep,
                                              jax.random.key(0), reps=reps)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="testbed", choices=sorted(presets.PRESETS))
    ap.add_argument("--run-dir", default=None)
    ap.add_argument("--d", type=int, default=None, help="delay for the rollout statistics (default: largest)")
    ap.add_argument("--envs", type=int, default=128)
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--out", default="experiments/results/bench")
    ap.add_argument("--skip-train", action="store_true", help="skip the training-step timings")
    args = ap.parse_args(argv)
    p = presets.get(args.preset)
    env = presets.make_env(p)
    run = pipeline.load_run(p, env, args.run_dir or f"runs/{args.preset}")
    d = max(p.delays) if args.d is None else args.d
    prov = pipeline.provenance()
    res = {"command": "python -m acnet_jax.bench " + " ".join(sys.argv[1:] if argv is None else argv),
           "provenance": prov, "preset": args.preset, "d": d, "e": p.e, "H": p.horizon,
           "control_period_s": getattr(env, "dt", None), "schemes": {}}
    print(f"device {prov['device']}  preset {args.preset}  H={p.horizon} e={p.e} d={d}")
    lat = {}
    for s in p.schemes:
        lat[s] = latency(run, env, s, d, args.reps)
        print(f"[latency] {s:>12}: median {lat[s]['median_ms']:.2f} ms  p95 {lat[s]['p95_ms']:.2f} ms")
    keys = jax.random.split(jax.random.key(7), args.envs)
    traces = {}
    for s in p.schemes:
        fn = deploy.make_rollout(run, env, s, p.e, summary_only=False)
        t = time.perf_counter()
        tr = jax.device_get(fn(run.scheme_params(s), keys, d))
        el = time.perf_counter() - t
        jv = np.asarray(tr.jerk)[np.asarray(tr.valid)[:, 2:]]
        hv = np.asarray(tr.handoff)[np.asarray(tr.handoff_valid)]
        med = lat[s]["median_ms"]
        dt = res["control_period_s"]
        res["schemes"][s] = {
            "latency": lat[s], "chunk_rate_hz": 1e3 / med,
            "latency_over_naive": med / lat["naive"]["median_ms"] if "naive" in lat else None,
            "delay_steps_at_control_period": math.ceil(med / 1e3 / dt) if dt else None,
            "success": float(np.mean(tr.success)), "jerk_mean": float(jv.mean()), "jerk_p95": float(np.percentile(jv, 95)),
            "handoff_mean": float(hv.mean()), "handoff_p95": float(np.percentile(hv, 95)),
            "rollout_first_call_s": el}
        traces[s] = (tr.jerk[0], tr.valid[0])
        r = res["schemes"][s]
        print(f"[rollout] {s:>12}: success {r['success']:.3f}  jerk {r['jerk_mean']:.4f} (p95 {r['jerk_p95']:.4f})"
              f"  handoff {r['handoff_mean']:.4f} (p95 {r['handoff_p95']:.4f})")
    # Traced vs static d: the sweep compiles once per (scheme, e) with d traced; is that slower?
    fn = deploy.make_rollout(run, env, "naive", p.e)
    params = run.scheme_params("naive")
    traced = _timeit(fn, params, keys, d, warmup=1, reps=3)
    static = _timeit(jax.jit(lambda pr, k: fn(pr, k, d)), params, keys, warmup=1, reps=3)
    res["rollout_traced_vs_static_d"] = {"traced": traced, "static": static,
                                         "env_steps_per_call": args.envs * env.max_steps}
    print(f"[rollout] naive d traced {traced['median_ms']:.0f} ms vs static {static['median_ms']:.0f} ms "
          f"({args.envs} envs x {env.max_steps} steps)")
    if not args.skip_train:
        from envs.registry import scripted_demos
        demos = jax.device_get(scripted_demos(env, jax.random.key(3), max(8, p.train.batch_size // 20)))
        ds, _ = data.from_episodes(demos["obs"], demos["actions"], demos["valid"], p.horizon, stats=run.stats)
        res["train_step"] = train_steps(run, ds, reps=max(3, args.reps // 3))
        for k, v in res["train_step"].items():
            print(f"[train] {k:>20}: {v['median_ms']:.1f} ms/step")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plat = jax.devices()[0].platform
    atomic_file.write_text(out / f"{args.preset}_{plat}.json", json.dumps(res, indent=2))
    plots.jerk_traces({s: traces[s] for s in ("naive", "rtc", "acnet") if s in traces}, p.e, d,
                      out / f"{args.preset}_{plat}_jerk.png", f"bench {args.preset}: jerk, d={d} (episode 0)")
    print(f"wrote {out / f'{args.preset}_{plat}.json'}")


if __name__ == "__main__":
    main()
