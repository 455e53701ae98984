"""Kinetix benchmark stages (RTC protocol, paper Table I), each one program over all levels. Here: the preset
(KinetixPreset), the device helpers and the experts stage.

Every level shares Kinetix's static and env params, so a level is data (`envs.kinetix.stack_levels`) and
each stage vmaps over a leading level axis and compiles once:

  experts   PPO (acnet_jax.ppo), vmapped over levels x seeds; solve rate of each expert and of the
            untrained (random) policy; the best seeds are kept (bfloat16 actors, a few MB).
  data      (acnet_jax.kinetix_policies) imitation data from the kept experts.
  policies  (acnet_jax.kinetix_policies) the equal-exposure stages of acnet_jax.train, stacked per level.
  sweep     (acnet_jax.kinetix_sweep) rollouts vmapped over levels and envs.

With several devices the level axis is padded to a multiple of the device count (repeating level 0; the
padding is dropped from every result) and sharded over a 1-D mesh of all devices.
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import os
import pathlib
import time
import zlib
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from jax.tree_util import keystr, tree_flatten_with_path

from acnet_jax import checkpoint, ppo, schedule, schemes
from acnet_jax.config import DelayDist, FlowConfig, TrainConfig
from acnet_jax.presets import Preset
from envs.kinetix import (NUM_MOTORS, NUM_THRUSTERS, SHIPPED_LEVELS, SUBSTITUTE_CANDIDATES,
                          SUBSTITUTE_LEVELS)

LEVELS = SHIPPED_LEVELS + SUBSTITUTE_LEVELS
# naive_base24 last: a diagnostic beside the paper's rows (schemes.SCHEMES says what it is)
SCHEMES = ("sync", "naive", "rtc", "bid", "training_rtc", "acnet", "acnet_rtc", "naive_base24")
STAGES = ("experts", "data", "policies", "sweep")
ACT_LO = np.array([-1.0] * NUM_MOTORS + [0.0] * NUM_THRUSTERS, np.float32)
ACT_HI = np.ones(NUM_MOTORS + NUM_THRUSTERS, np.float32)


def _knob(default, stage: str | None, added: bool = False):
    """A preset field; `stage` is the first stage whose results depend on it (resume checks), None: none do.

    added: a knob added after artifacts were stored without it. At its default it is left out of
    stage_config, so those artifacts (made at that default) still match; any other value is in it and does not.
    """
    return field(default=default, metadata={"stage": stage, "added": added})


@dataclass(frozen=True)
class KinetixPreset:
    """Every budget of the benchmark as one flat knob (override on the CLI with --set name=value)."""
    levels: tuple[str, ...] = _knob(LEVELS, "experts")  # names under kinetix/levels/l or level JSON paths
    # A level group: experts, data, policies and sweep on these of `levels` only (experts in run-dir/experts/,
    # one file per level; the rest in their own sub-run-dir); groups that partition `levels` merge into one
    # table (`kinetix --merge`).
    # Each group fits a shorter device call than the whole benchmark.
    subset: tuple[str, ...] = _knob((), "data")
    max_steps: int = _knob(256, "experts")
    action_noise: float = _knob(0.1, "experts")
    seed: int = _knob(0, "experts")
    # Defaults: sized for ~25 min on one H100 from the measured throughputs (acnet_jax.kinetix docstring);
    # PRESETS["reference"] has the reference protocol's sizes (REFERENCE §5), hours of GPU time.
    # experts: PPO with the RTC settings except the rollout shape; ppo_steps = env steps per seed per level
    ppo_steps: int = _knob(70 * 32_768, "experts")  # 2.3M: 70 updates of 512 envs x 64 steps (~3.5 min, H100)
    ppo_seeds: int = _knob(2, "experts")
    ppo_envs: int = _knob(512, "experts")
    ppo_rollout: int = _knob(64, "experts")     # reference: 256 envs x 256 steps (4x fewer updates per step)
    ppo_hidden: int = _knob(256, "experts")
    ppo_minibatches: int = _knob(8, "experts")
    ppo_epochs: int = _knob(4, "experts")
    ppo_ent_coef: float = _knob(0.01, "experts", added=True)  # PPO's entropy bonus (ppo.PPOConfig.ent_coef)
    expert_eval_envs: int = _knob(512, "experts")
    keep_experts: int = _knob(2, "experts")      # mixture size: best seeds with solve rate >= good_solve
    good_solve: float = _knob(0.65, "experts")
    flag_solve: float = _knob(0.5, "experts")    # a level whose best expert is below this is flagged
    # data: transitions per level (rounded up to whole collection calls of demo_envs x max_steps)
    demo_transitions: int = _knob(131_072, "data")  # reference ~1M; policy training time scales with it
    demo_envs: int = _knob(512, "data")          # envs per level per collection call
    # policies (H = 8, 5 Euler steps; ~2.2M parameters at width 128, depth 8)
    horizon: int = _knob(8, "policies")
    flow_steps: int = _knob(5, "policies")
    width: int = _knob(128, "policies")
    depth: int = _knob(8, "policies")
    heads: int = _knob(4, "policies")
    latent_tokens: int = _knob(4, "policies")
    backbone_hidden: int = _knob(256, "policies")
    batch_size: int = _knob(512, "policies")
    base_epochs: int = _knob(24, "policies")
    extra_epochs: int = _knob(8, "policies")
    num_delays: int = _knob(4, "policies")        # ACNet: delays per cached latent
    lr: float = _knob(3e-4, "policies")
    warmup_steps: int = _knob(100, "policies")
    # sweep
    eval_envs: int = _knob(512, "sweep")           # episodes per level per cell (reference 2048)
    bid_eval_envs: int = _knob(128, "sweep")       # BID's (16 candidate chunks per chunk: 16x the policy cost)
    delays: tuple[int, ...] = _knob((0, 1, 2, 3, 4), "sweep")
    grid: str = _knob("full", "sweep")            # full: e in [max(1,d), H-d]; headline: e = max(1,d) only
    schemes: tuple[str, ...] = _knob(SCHEMES, "sweep")
    sweep_budget_s: float = _knob(480.0, None)    # no new sweep job starts after this (0 = none); resumable
    # Schemes whose grid cells run right after the headline, in this order (then the rest by cost): which cells
    # a budget-cut sweep reaches, not what any cell holds
    grid_first: tuple[str, ...] = _knob((), None)
    env_bench_steps: int = _knob(256, None)       # env-only stepping for the throughput figure (0 = skip)
    compile_workers: int = _knob(8, None)         # sweep programs compiled ahead, in parallel
    # Compile on the host while the device trains: the sweep's first compile_workers programs from the policies'
    # shapes (abstract_run) while they train, Training-time RTC's and ACNet's epochs while base24 trains; each is
    # used once tree_misfit finds it fits what it is given. False: each compiles where it is first used.
    compile_ahead: bool = _knob(True, None)
    # Sweep cells of one (scheme, e) run as one call vmapped over up to this many delays: Kinetix steps faster
    # per env at bigger batches. Results do not depend on it but for float rounding (1: one cell per call).
    max_delay_batch: int = _knob(5, None)

    def __post_init__(self):
        if not self.levels or not all(isinstance(lv, str) and lv for lv in self.levels):
            raise ValueError(f"KinetixPreset.levels must be a non-empty tuple of level names, got {self.levels!r}")
        if len(set(self.levels)) != len(self.levels):
            raise ValueError(f"KinetixPreset.levels repeats a level: {self.levels!r}")
        unknown = [lv for lv in self.subset if lv not in self.levels]
        if unknown or len(set(self.subset)) != len(self.subset):
            raise ValueError(f"KinetixPreset.subset {self.subset!r}: " + (f"{unknown} not in levels {self.levels}"
                             if unknown else "repeats a level"))
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.type == "int" and (isinstance(v, bool) or not isinstance(v, int) or v < (0 if f.name in (
                    "seed", "env_bench_steps", "warmup_steps") else 1)):
                raise ValueError(f"KinetixPreset.{f.name} must be a positive int, got {v!r}")
            if f.type == "bool" and not isinstance(v, bool):
                raise ValueError(f"KinetixPreset.{f.name} must be a bool, got {v!r}")
        if not self.sweep_budget_s >= 0:
            raise ValueError(f"KinetixPreset.sweep_budget_s must be >= 0, got {self.sweep_budget_s!r}")
        if self.keep_experts > self.ppo_seeds:
            raise ValueError(f"KinetixPreset.keep_experts={self.keep_experts} exceeds ppo_seeds={self.ppo_seeds}")
        if self.grid not in ("full", "headline"):
            raise ValueError(f"KinetixPreset.grid must be full|headline, got {self.grid!r}")
        bad = [s for s in self.schemes if s not in schemes.SCHEMES]
        if bad or not self.schemes:
            raise ValueError(f"KinetixPreset.schemes: unknown {bad or self.schemes!r}; choose from {schemes.SCHEMES}")
        bad = [s for s in self.grid_first if s not in self.schemes]
        if bad or len(set(self.grid_first)) != len(self.grid_first):
            raise ValueError(f"KinetixPreset.grid_first {self.grid_first!r}: " + (
                f"{bad} not in schemes {self.schemes}" if bad else "repeats a scheme"))
        for d in self.delays:
            schedule.validate(self.horizon, max(1, d), d)
        ppo_config(self)  # PPO's own checks (minibatches divide the batch, at least one update)

    def stage_config(self, stage: str) -> dict:
        """The knobs `stage` and the stages before it depend on: an artifact made with others is stale."""
        upto = STAGES[: STAGES.index(stage) + 1]
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.metadata["stage"] in upto
                and not (f.metadata["added"] and getattr(self, f.name) == f.default)}


def group_preset(kp: KinetixPreset) -> KinetixPreset:
    """What the data, policy and sweep stages run on: kp with levels = its subset (kp itself without one)."""
    return dataclasses.replace(kp, levels=kp.subset, subset=()) if kp.subset else kp


def group_index(kp: KinetixPreset) -> list[int]:
    """Positions of the group's levels in kp.levels."""
    return [kp.levels.index(lv) for lv in group_preset(kp).levels]


def group_dir(kp: KinetixPreset) -> str:
    """The sub-run-dir of a level group ("" for all levels), named by level positions: group_0-1-2-3."""
    return "group_" + "-".join(map(str, group_index(kp))) if kp.subset else ""


def _level_ids(kp: KinetixPreset):
    return jnp.asarray([zlib.crc32(lv.encode()) & 0x7FFFFFFF for lv in kp.levels], jnp.int32)


def level_keys(key, kp: KinetixPreset):
    """One key per level of kp (padded and sharded): fold_in(key, CRC32 of the level as named in `levels`).

    Keyed by the level, not by its place in the run, so a level draws the same random numbers (data, policy
    init and batches, sweep episodes) in a level group as in the run of all levels.
    """
    return shard_leading(jax.vmap(jax.random.fold_in, (None, 0))(key, _level_ids(kp)), padded(len(kp.levels)))


def level_names(kp: KinetixPreset) -> list[str]:
    """The task column: a level's file name without .json (names and JSON paths alike)."""
    return [os.path.splitext(os.path.basename(lv))[0] for lv in kp.levels]


def ppo_config(kp: KinetixPreset) -> ppo.PPOConfig:
    updates = max(1, kp.ppo_steps // (kp.ppo_envs * kp.ppo_rollout))
    return ppo.PPOConfig(total_steps=kp.ppo_steps, num_envs=kp.ppo_envs, num_steps=kp.ppo_rollout,
                         hidden=kp.ppo_hidden, num_minibatches=kp.ppo_minibatches, update_epochs=kp.ppo_epochs,
                         ent_coef=kp.ppo_ent_coef, log_every=max(1, updates // 20))


def policy_preset(kp: KinetixPreset) -> Preset:
    """The flow-policy side as an acnet_jax Preset (what deploy / pipeline.Run expect)."""
    dmax = max(kp.delays)
    tc = TrainConfig(batch_size=kp.batch_size, base_epochs=kp.base_epochs, extra_epochs=kp.extra_epochs,
                     num_delays=kp.num_delays, lr=kp.lr, warmup_steps=kp.warmup_steps,
                     acnet_delays=DelayDist("uniform", dmax), rtc_delays=DelayDist("exp", dmax))
    return Preset(env="kinetix", benchmark="kinetix", horizon=kp.horizon, e=max(1, dmax), delays=kp.delays,
                  width=kp.width, depth=kp.depth, heads=kp.heads, latent_tokens=kp.latent_tokens,
                  backbone_hidden=kp.backbone_hidden, demos=kp.demo_transitions, eval_envs=kp.eval_envs,
                  schemes=kp.schemes, flow=FlowConfig(num_steps=kp.flow_steps), train=tc)


# ------------------------------------------------------------------------------------------------ devices

def padded(n: int) -> int:
    """n rounded up to a multiple of the device count (the sharded level/run axis)."""
    k = jax.device_count()
    return -(-n // k) * k


def level_sharding() -> NamedSharding:
    """The leading (level or run) axis split over a 1-D mesh of all devices."""
    return NamedSharding(Mesh(np.array(jax.devices()), ("levels",)), PartitionSpec("levels"))


def shard_leading(tree, n_pad: int):
    """Pad every leaf's leading axis to n_pad (repeating entry 0) and shard it over all devices."""
    sh = level_sharding()

    def put(x):
        n = x.shape[0]
        if n < n_pad:
            x = x[np.concatenate([np.arange(n), np.zeros(n_pad - n, int)])]
        return jax.device_put(x, sh)

    return jax.tree.map(put, tree)


def timed_compile(fn, *args):
    t = time.perf_counter()
    c = jax.jit(fn).lower(*args).compile()
    return c, time.perf_counter() - t


def head(tree, n: int):
    return jax.tree.map(lambda x: x[:n], tree)


def tree_misfit(want, got) -> str:
    """Why arrays `got` cannot be passed to a program lowered from `want` ('' if they can): another pytree, or a
    leaf with another shape, dtype or sharding (as jax checks a compiled program's call)."""
    if (tw := jax.tree.structure(want)) != (tg := jax.tree.structure(got)):
        pw, pg = ({keystr(k) for k, _ in tree_flatten_with_path(t)[0]} for t in (want, got))
        only = sorted(pw ^ pg)[:3]
        return f"another pytree: {'leaves ' + ', '.join(only) if only else f'{tw} given as {tg}'}"
    for (path, a), b in zip(tree_flatten_with_path(want)[0], jax.tree.leaves(got)):
        if (a.shape, a.dtype) != (b.shape, b.dtype) or not b.sharding.is_equivalent_to(a.sharding, a.ndim):
            return (f"{keystr(path)}: lowered from {a.dtype}{list(a.shape)} {a.sharding}, "
                    f"given {b.dtype}{list(b.shape)} {b.sharding}")
    return ""


# ------------------------------------------------------------------------------------------------ experts

class _PPOProgress:
    """One log line per logged PPO update over all vmapped runs (ppo calls back once per run)."""

    def __init__(self, cfg: ppo.PPOConfig, n_runs: int, log):
        self.cfg, self.n, self.log, self.pending, self.start = cfg, n_runs, log, {}, None

    def __call__(self, i, ret, succ):
        i = int(i)
        vals = self.pending.setdefault(i, [])
        vals.append((float(ret), float(succ)))
        if len(vals) < self.n:
            return
        del self.pending[i]
        now, speed = time.perf_counter(), ""
        if self.start is None:
            self.start = (now, i)
        elif i > self.start[1]:
            rate = (i - self.start[1]) * self.cfg.steps_per_update * self.n / (now - self.start[0])
            eta = (self.cfg.num_updates - 1 - i) * self.cfg.steps_per_update * self.n / rate
            speed = f"  {rate:,.0f} env-steps/s  ETA {eta:,.0f}s"
        r, s = np.array(vals).T
        self.log(f"[experts] update {i + 1}/{self.cfg.num_updates}{speed}  return {finite_mean(r):.3f}  "
                 f"success {finite_mean(s):.3f} (mean of {self.n} runs)")


def finite_mean(x, axis=None):
    """The mean over the finite entries (PPO logs NaN for an update in which no episode ended); NaN where there
    are none, without np.nanmean's "Mean of empty slice" warning (short runs, e.g. 2 updates of 64 steps)."""
    x = np.asarray(x, np.float64)
    ok = np.isfinite(x)
    n = ok.sum(axis)
    return np.where(n > 0, np.where(ok, x, 0.0).sum(axis) / np.maximum(n, 1), np.nan)


def _round_bf16(tree):
    return jax.tree.map(lambda x: x.astype(jnp.bfloat16), tree)


def expert_keys(key, kp: KinetixPreset):
    """(levels x ppo_seeds,) keys, run r = level r // S, seed r % S, keyed by the level (its CRC32 as in
    level_keys): a level's experts do not depend on the levels trained beside it."""
    per_level = jax.vmap(jax.random.fold_in, (None, 0))(key, _level_ids(kp))
    return jax.vmap(lambda k: jax.random.split(k, kp.ppo_seeds))(per_level).reshape(-1)


def train_experts(kp: KinetixPreset, env, levels, key, log=print) -> tuple[dict, dict]:
    """PPO on every (level, seed), one program. Returns (experts, report).

    experts = {"actor": (L, K, ...) bfloat16 kept actors, "n_kept": (L,) int32}; the report has solve
    rates (stochastic policy, first episode from reset) of every seed's stored actor and of the untrained one.
    """
    cfg = ppo_config(kp)
    L, S = len(kp.levels), kp.ppo_seeds
    R = padded(L * S)
    run_levels = jax.tree.map(lambda x: jnp.repeat(x[:L], S, axis=0), levels)  # run r: level r // S, seed r % S
    k_train, k_eval = jax.random.split(key)
    run_levels, keys = shard_leading((run_levels, expert_keys(k_train, kp)), R)
    progress = _PPOProgress(cfg, R, log)
    fn = jax.vmap(lambda lv, k: ppo.make_train(env.with_level(lv), cfg, progress)(k))
    n_eval = kp.expert_eval_envs
    ev = jax.vmap(lambda lv, actor, k: ppo.evaluate(env.with_level(lv), {"actor": actor}, k, n_eval))
    eval_keys = shard_leading(expert_keys(k_eval, kp), R)
    # The random-policy baseline is each run's untrained init (the same draw as PPO's own init).
    init_actors = shard_leading(jax.vmap(lambda k: ppo.init_params(jax.random.split(k, 3)[0], env.obs_dim,
                                                                   env.action_dim, cfg)["actor"])(keys), R)
    log(f"[experts] PPO: {L} levels x {S} seeds, {cfg.num_updates} updates of {cfg.steps_per_update:,} steps "
        f"({cfg.num_updates * cfg.steps_per_update:,} env steps per run); compiling...")
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        ev_future = pool.submit(timed_compile, ev, run_levels, init_actors, eval_keys)  # overlaps training
        compiled, t_compile = timed_compile(fn, run_levels, keys)
        log(f"[experts] compiled in {t_compile:.1f}s")
        t = time.perf_counter()
        params, metrics = jax.block_until_ready(compiled(run_levels, keys))
        jax.effects_barrier()
        t_train = time.perf_counter() - t
        ev_c, t_ev_compile = ev_future.result()

    # Evaluate exactly what is stored: the bfloat16-rounded weights.
    actors = shard_leading(jax.tree.map(lambda x: x.astype(jnp.float32), _round_bf16(params["actor"])), R)
    t = time.perf_counter()
    solve = np.asarray(ev_c(run_levels, actors, eval_keys))[: L * S].reshape(L, S)
    random_solve = np.asarray(ev_c(run_levels, init_actors, eval_keys))[: L * S].reshape(L, S)
    t_eval = time.perf_counter() - t

    kept, n_kept = [], []
    for lv in range(L):
        order = [int(s) for s in np.argsort(-solve[lv], kind="stable")]
        good = [s for s in order if solve[lv, s] >= kp.good_solve][: kp.keep_experts] or order[:1]
        n_kept.append(len(good))
        kept.append(good + [good[0]] * (kp.keep_experts - len(good)))  # fixed K slots: unused ones repeat the best
    flat = np.array([lv * S + s for lv, ks in enumerate(kept) for s in ks])
    chosen = jax.tree.map(lambda x: np.asarray(x)[flat].reshape((L, kp.keep_experts) + x.shape[1:]),
                          _round_bf16(head(params["actor"], L * S)))
    curve = np.asarray(metrics["success_rate"])[: L * S].reshape(L, S, -1)
    env_steps = L * S * cfg.num_updates * cfg.steps_per_update
    report = {
        "levels": list(kp.levels), "solve": solve.tolist(), "random_solve": random_solve.mean(1).tolist(),
        "kept": [k[:n] for k, n in zip(kept, n_kept)],
        "mixture_solve": [float(solve[lv, kept[lv][:n_kept[lv]]].mean()) for lv in range(L)],
        "final_train_success": finite_mean(curve[..., -max(1, curve.shape[-1] // 10):], -1).tolist(),
        "compile_s": t_compile + t_ev_compile, "train_s": t_train, "eval_s": t_eval, "env_steps": env_steps,
        "env_steps_per_s": env_steps / t_train, "eval_env_steps": 2 * L * S * n_eval * env.max_steps,
    }
    return {"actor": chosen, "n_kept": np.array(n_kept, np.int32)}, report


# The expert search's knobs (knob -> experts.csv column): a level's expert may come from its own search (an
# unsolved level retried with more seeds or steps, or other PPO settings), so experts.csv records them per
# level and a merge of groups lets them differ (every other knob of the sweep must agree).
EXPERT_SEARCH = {"ppo_seeds": "seeds", "ppo_steps": "ppo_steps", "ppo_envs": "ppo_envs",
                 "ppo_rollout": "ppo_rollout", "ppo_ent_coef": "ppo_ent_coef"}
EXPERTS_CSV = ("level", "stands_in_for", *EXPERT_SEARCH.values(), "solve_per_seed", "best_solve", "kept_seeds",
               "mixture_solve", "random_solve", "flag")


def expert_search(config: dict) -> dict:
    """The search's experts.csv columns from a stored stage config (an added knob at its default is absent)."""
    default = {f.name: f.default for f in dataclasses.fields(KinetixPreset)}
    return {col: config.get(k, default[k]) for k, col in EXPERT_SEARCH.items()}


def experts_rows(kp: KinetixPreset, report: dict) -> list[dict]:
    """experts.csv rows (columns EXPERTS_CSV): per-level solve rates and the search that found them;
    `flag` marks a level whose best expert is below flag_solve."""
    subs = {lv: rtc for rtc, cands in SUBSTITUTE_CANDIDATES.items() for lv in cands}
    subs.update(zip(SUBSTITUTE_LEVELS, SUBSTITUTE_CANDIDATES))
    rows = []
    for i, lv in enumerate(level_names(kp)):
        solve = report["solve"][i]
        best = max(solve)
        rows.append({"level": lv, "stands_in_for": subs.get(lv, ""), **expert_search(dataclasses.asdict(kp)),
                     "solve_per_seed": " ".join(f"{s:.3f}" for s in solve),
                     "best_solve": round(best, 4),
                     "kept_seeds": " ".join(map(str, report["kept"][i])),
                     "mixture_solve": round(report["mixture_solve"][i], 4),
                     "random_solve": round(report["random_solve"][i], 4),
                     "flag": f"below {kp.flag_solve}" if best < kp.flag_solve else ""})
    return rows


_PER_LEVEL = ("solve", "random_solve", "kept", "mixture_solve", "final_train_success")
_PER_RUN = ("compile_s", "train_s", "eval_s", "env_steps", "env_steps_per_s", "eval_env_steps")


def expert_config(kp: KinetixPreset) -> dict:
    """What one level's expert depends on: the experts stage's knobs but which levels trained beside it."""
    return {k: v for k, v in kp.stage_config("experts").items() if k != "levels"}


def expert_path(run_dir, level: str) -> pathlib.Path:
    """run_dir/experts/<name>.npz, one file per level (a level JSON path: its name + a hash of the path)."""
    name = os.path.splitext(os.path.basename(level))[0]
    if name != level:
        name += f"-{zlib.crc32(level.encode()):08x}"
    return pathlib.Path(run_dir) / "experts" / f"{name}.npz"


def save_experts(run_dir, kp: KinetixPreset, experts: dict, report: dict) -> list[pathlib.Path]:
    """One checkpoint per level of kp (as train_experts returned them): a run of any levels reuses them."""
    paths = []
    for i, lv in enumerate(kp.levels):
        actor = jax.tree.map(lambda x: np.asarray(x)[i], experts["actor"])
        extra = {"level": lv, "n_kept": int(experts["n_kept"][i]), "report": {k: report[k][i] for k in _PER_LEVEL},
                 "trained_with": {"levels": list(kp.levels), **{k: report[k] for k in _PER_RUN}}}
        paths.append(checkpoint.save(expert_path(run_dir, lv), {"actor": actor}, expert_config(kp), extra=extra))
    return paths


def load_experts(run_dir, kp: KinetixPreset) -> tuple[dict, dict]:
    """The experts of kp's levels, stacked in kp.levels order, and their report (train_experts' layout)."""
    paths = [expert_path(run_dir, lv) for lv in kp.levels]
    missing = [lv for lv, p in zip(kp.levels, paths) if not p.exists()]
    if missing:
        raise FileNotFoundError(f"no expert for {', '.join(missing)} in {pathlib.Path(run_dir) / 'experts'}: "
                                f"run --stage experts first")
    actors, n_kept, report = [], [], {"levels": list(kp.levels), **{k: [] for k in _PER_LEVEL}}
    for lv, path in zip(kp.levels, paths):
        params, _, _, extra = checkpoint.load(path, expected_config=expert_config(kp))
        if extra["level"] != lv:
            raise checkpoint.CheckpointError(f"{path} holds the expert of {extra['level']!r}, not {lv!r}")
        actors.append(params["actor"])
        n_kept.append(extra["n_kept"])
        for k in _PER_LEVEL:
            report[k].append(extra["report"][k])
    actor = jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *actors)
    return {"actor": actor, "n_kept": np.array(n_kept, np.int32)}, report


def choose_substitutes(best_solve: dict) -> dict:
    """For each RTC level kinetix-env lacks, the first of its candidates (SUBSTITUTE_CANDIDATES, most alike
    first) with the highest best-seed solve rate; best_solve: {level name: solve rate}."""
    missing = [lv for c in SUBSTITUTE_CANDIDATES.values() for lv in c if lv not in best_solve]
    if missing:
        raise ValueError(f"no solve rate for substitute candidate(s) {missing}: screen them first")
    return {rtc: max(cands, key=lambda lv: (best_solve[lv], -cands.index(lv)))
            for rtc, cands in SUBSTITUTE_CANDIDATES.items()}
