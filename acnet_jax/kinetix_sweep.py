"""Kinetix delay sweep: every (scheme, d, e) cell on all levels; the cells of one (scheme, e) share a call.

A cell is acnet_jax.rollout's batched episode, vmapped over levels (each with its own params and
normalisation) and envs. Schemes enter through one `lax.switch` on an index that is traced but not
vmapped, so only the chosen scheme runs and one program serves every scheme; d is traced too (as in
deploy.make_rollout), so a program can also be vmapped over d: a job (`jobs`) runs up to max_delay_batch
cells of one (scheme, e) in one call, k times the envs, because Kinetix's physics steps faster per env at
bigger batches (measured on GPU: 122k env-steps/s at 2048 envs, 222k at 6144). Programs are keyed
(e, episode count, k), k = 1 being the plain unbatched one; BID runs fewer episodes (bid_eval_envs), so it
has its own. Kinetix's physics is most of each program (at e = 1 with naive alone, 1.43M of the five-sampler
program's 1.95M characters of HLO: experiments/results/kinetix/sweep_programs_s72/), so compile time is
counted in programs: the full preset's grid is 80 calls of 24 programs (11 of them BID's; `plan_calls`),
against 168 calls of 16 programs one cell per call. Programs are compiled ahead in a thread pool, in order of
first use, while finished ones run. Cells run headline first (`work_items`) under an optional time budget
(checked per job) and are persisted one by one. Sync is naive at d = 0 (the robot waits: the episode does
not depend on d), reused for every d; naive runs first, so sync reuses its d = 0 traces where they exist
(and where sync made one, naive's later job skips that d).
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import math
import os
import sys
import threading
import time
import traceback
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from acnet_jax import deploy, pipeline, rollout, schemes, sweep
from acnet_jax.kinetix_stages import (ACT_HI, ACT_LO, KinetixPreset, level_keys, level_names, level_sharding,
                                     padded, shard_leading, tree_misfit)


# Held while a program is traced and lowered (Python, under the GIL); XLA's compile runs outside it.
LOWER_LOCK = threading.Lock()


def sweep_grid(kp: KinetixPreset) -> dict[int, list[int]]:
    """e -> the delays evaluated at that e (d <= e, d + e <= H)."""
    grid: dict[int, list[int]] = {}
    for d in kp.delays:
        es = [max(1, d)] if kp.grid == "headline" else range(max(1, d), kp.horizon - d + 1)
        for e in es:
            grid.setdefault(e, []).append(d)
    return {e: sorted(ds) for e, ds in sorted(grid.items())}


def branches(kp: KinetixPreset, scheme_names=None) -> list[str]:
    """The samplers compiled into a program for these schemes (default kp.schemes; sync and naive_base24 run as
    naive, schemes.SAMPLER)."""
    names = [schemes.SAMPLER.get(s, s) for s in (kp.schemes if scheme_names is None else scheme_names)]
    return list(dict.fromkeys(names + first_branches(names)))


def first_branches(names: list[str]) -> list[str]:
    """The branches among `names` that make some branch's first chunk (schemes.FIRST_CHUNK): the first-chunk
    switch holds only these. Every branch there is traced and compiled, used or not, so the inpainting ones
    (RTC's guidance, BID's 16 candidates) would double their share of a program for a chunk they never make."""
    return list(dict.fromkeys(schemes.FIRST_CHUNK.get(b, b) for b in names))


def _cell_fn(run: pipeline.Run, env, names: list[str], e: int):
    """(levels, stats, params, keys (Lp, N), d, scheme index, first-chunk index) -> summary Trace (Lp, N).

    The scheme index is into `names`, the first-chunk index into first_branches(names)."""
    p = run.preset
    fns = [schemes.make_scheme(s, run.cfg, p.flow, e, p.acnet) for s in names]
    firsts = [fns[names.index(b)] for b in first_branches(names)]
    spec = rollout.RolloutSpec(horizon=p.horizon, e=e, num_cycles=-(-env.max_steps // e),
                               translational_dims=tuple(env.translational_dims))

    def one(level, stats, params, keys, d, si, fi):
        encode, to_env = deploy.policy_fns(dataclasses.replace(run, stats=stats))

        def scheme(*a):
            return jax.lax.switch(si, fns, *a)

        def first(*a):
            return jax.lax.switch(fi, firsts, *a)

        return rollout.make_batch_rollout(env.with_level(level), encode, scheme, to_env, spec, True, first)(
            params, keys, d)

    return jax.vmap(one, (0, 0, 0, 0, None, None, None))


def _scheme_params(run: pipeline.Run, scheme: str) -> dict:
    # Every branch gets the same pytree: the scheme's policy plus ACNet's params (ignored by the others).
    return {**run.scheme_params(scheme), "acnet": run.acnet_trainable["acnet"]}


def compile_env_only(env, levels, n_envs: int, steps: int, key) -> dict:
    """Env-only stepping (uniform random commands in the bounds), vmapped over levels x envs, compiled.

    Pass the result to `env_only_rate`; compile it while something else runs.
    """
    lp = jax.tree.leaves(levels)[0].shape[0]
    lo, hi = jnp.asarray(ACT_LO), jnp.asarray(ACT_HI)

    def one(level, k):
        e = env.with_level(level)
        ts = jax.vmap(e.reset)(jax.random.split(k, n_envs))

        def body(ts, kk):
            ka, ks = jax.random.split(kk)
            a = jax.random.uniform(ka, (n_envs, e.action_dim), minval=lo, maxval=hi)
            return jax.vmap(e.step)(ts.state, a, jax.random.split(ks, n_envs)), None

        ts, _ = jax.lax.scan(body, ts, jax.random.split(k, steps))
        return ts.t.sum()

    keys = shard_leading(jax.random.split(key, lp), lp)
    t = time.perf_counter()
    with LOWER_LOCK:  # not beside the sweep's lowerings (see run_sweep)
        lowered = jax.jit(jax.vmap(one)).lower(levels, keys)
    fn = lowered.compile()
    # Every step is computed, also after an episode's end (the state is frozen by a select), as in the sweep.
    return {"fn": fn, "args": (levels, keys), "compile_s": time.perf_counter() - t,
            "env_steps": lp * n_envs * steps, "envs": lp * n_envs}


def env_only_rate(prog: dict) -> dict:
    """One warm run of `compile_env_only`'s program: env-steps/s with no policy in the loop."""
    jax.block_until_ready(prog["fn"](*prog["args"]))  # warm-up run
    t = time.perf_counter()
    jax.block_until_ready(prog["fn"](*prog["args"]))
    el = time.perf_counter() - t
    return {"env_steps": prog["env_steps"], "seconds": el, "env_steps_per_s": prog["env_steps"] / el,
            "compile_s": prog["compile_s"], "envs": prog["envs"]}


# Run order inside a phase: cheap schemes first, so a time budget cuts the expensive ones (BID samples 16 chunks).
# Naive before sync: sync is naive at d = 0, so at e = 1 it reuses the d = 0 trace of naive's (d = 0, 1) call.
# The naive_base24 diagnostic after them all: a budget cut takes it before any of the paper's schemes.
COST_RANK = {"naive": 0, "sync": 1, "training_rtc": 2, "acnet": 3, "rtc": 4, "rtc_hard": 5, "acnet_rtc": 6, "bid": 7,
             "naive_base24": 8}


def episodes(kp: KinetixPreset, scheme: str) -> int:
    """Episodes per level for a scheme's cells: BID's 16 candidates per chunk make it the costly one."""
    return kp.bid_eval_envs if scheme == "bid" else kp.eval_envs


def _cells(kp: KinetixPreset) -> list[tuple[str, int, int]]:
    """Every (scheme, e, d) cell, schemes in cost order. Sync is one cell per e at d = 0 (its episode does not
    depend on d); its rows repeat over the grid's d."""
    grid = sweep_grid(kp)
    order = sorted(kp.schemes, key=lambda s: (COST_RANK.get(s, 99), kp.schemes.index(s)))
    return [(s, e, d) for s in order for e, ds in grid.items() for d in ([0] if s == "sync" else ds)]


def _in_headline(kp: KinetixPreset, cell: tuple[str, int, int]) -> bool:
    """A cell of the paper's table: e = max(1, d), and sync at each of those e."""
    s, e, d = cell
    return e in {max(1, d) for d in kp.delays} if s == "sync" else e == max(1, d)


def headline(kp: KinetixPreset) -> list[tuple[str, int, int]]:
    """The cells of the paper's table, in run order."""
    return [c for c in _cells(kp) if _in_headline(kp, c)]


def work_items(kp: KinetixPreset) -> list[tuple[str, int, int]]:
    """(scheme, e, d) cells in run order: the headline of every scheme, then the grid of kp.grid_first's
    schemes in that order, then the rest of the grid."""
    cells = _cells(kp)
    rest = [c for c in cells if not _in_headline(kp, c)]
    first = [c for s in kp.grid_first for c in rest if c[0] == s]
    return ([c for c in cells if _in_headline(kp, c)] + first
            + [c for c in rest if c[0] not in kp.grid_first])


def jobs(kp: KinetixPreset, cells) -> list[tuple[str, int, tuple[int, ...]]]:
    """(scheme, e, ds): runs of consecutive `cells` with one (scheme, e), in pieces of <= kp.max_delay_batch d's.

    Only neighbours merge: the headline and the rest of the grid hold the same (scheme, e) at different places,
    and merging those would change the run order.
    """
    out: list[tuple[str, int, tuple[int, ...]]] = []
    for s, e, d in cells:
        if out and out[-1][:2] == (s, e) and len(out[-1][2]) < kp.max_delay_batch:
            out[-1] = (s, e, out[-1][2] + (d,))
        else:
            out.append((s, e, (d,)))
    return out


class Call(NamedTuple):
    """One job of the sweep: its cells (scheme, e, d for d in ds), of which the d's in `run` are computed."""
    scheme: str
    e: int
    ds: tuple[int, ...]
    run: tuple[int, ...]  # the others' traces exist already (sync is naive at d = 0); () computes nothing
    n: int                # episodes per level

    @property
    def program(self) -> tuple[int, int, int]:
        return self.e, self.n, len(self.run)

    def env_steps(self, levels: int, max_steps: int) -> int:
        """Env steps this call computes over `levels` (padded) levels: every step of ceil(max_steps / e) cycles."""
        return levels * self.n * len(self.run) * (-(-max_steps // self.e)) * self.e


def _program_groups(kp: KinetixPreset) -> tuple[dict, dict]:
    """episodes -> schemes run at that count, and -> the branches compiled into their programs."""
    group: dict[int, list[str]] = {}
    for s in kp.schemes:
        group.setdefault(episodes(kp, s), []).append(s)
    return group, {n: branches(kp, ss) for n, ss in group.items()}


def _branch_ids(kp: KinetixPreset, bnames: dict, s: str) -> tuple[int, int]:
    """(scheme branch, first-chunk branch) indices of scheme s in its program's two switches (schemes.SAMPLER;
    first_branches)."""
    b, names = schemes.SAMPLER.get(s, s), bnames[episodes(kp, s)]
    return names.index(b), first_branches(names).index(schemes.FIRST_CHUNK.get(b, b))


def _trace_id(kp: KinetixPreset, bnames: dict, s: str) -> tuple:
    """What a trace depends on but (e, d, n): the policy deployed (pipeline.policy_of) and the scheme and
    first-chunk branches. Sync and naive share all three, so sync's d = 0 cells reuse naive's traces."""
    return (pipeline.policy_of(s), *_branch_ids(kp, bnames, s))


def plan_calls(kp: KinetixPreset, cells) -> list[Call]:
    """The jobs of `cells` (in order), each with the d's it must compute: a trace (_trace_id, e, d, n) made
    by an earlier job is reused. Programs are the distinct Call.program of calls with a non-empty `run`."""
    _, bnames = _program_groups(kp)
    seen, out = set(), []
    for s, e, ds in jobs(kp, cells):
        n, tid = episodes(kp, s), _trace_id(kp, bnames, s)
        run = tuple(d for d in ds if (*tid, e, d, n) not in seen)
        seen.update((*tid, e, d, n) for d in run)
        out.append(Call(s, e, ds, run, n))
    return out


def _take(tree, i: int):
    return jax.tree.map(lambda x: x[i], tree)


class Programs:
    """The sweep's compiled programs, one per Call.program: lowered by one thread in order of first use (tracing
    holds the GIL, so parallel lowerings only delay each other) and compiled by up to kp.compile_workers threads
    ahead of the jobs that run them.

    Built from a Run of ShapeDtypeStructs (kinetix_policies.abstract_run), it can start before the policies exist:
    `kinetix.run` starts the first programs while the policies train and passes it to run_sweep (`ahead`),
    which takes its programs once `misfit` finds the trained Run has their shapes, dtypes and shardings.
    """

    def __init__(self, kp: KinetixPreset, env, levels, run: pipeline.Run, key):
        self.kp, self.env, self.levels, self.run, self.key = kp, env, levels, run, key
        lp = padded(len(kp.levels))
        n_max = max(episodes(kp, s) for s in kp.schemes)
        self.keys = {d: shard_leading(jax.vmap(lambda k: jax.random.split(k, n_max))(
            level_keys(jax.random.fold_in(key, d), kp)), lp) for d in set(kp.delays) | {0}}
        self.stacked = NamedSharding(level_sharding().mesh, PartitionSpec(None, "levels"))  # (k, levels, episodes)
        # One program per (e, episode count, k); it holds the branches of the schemes run at that count.
        self.group, self.bnames = _program_groups(kp)
        self._lower = concurrent.futures.ThreadPoolExecutor(max_workers=1)
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=max(1, kp.compile_workers))
        self._futs = {}

    def call_args(self, ds, n):
        """Keys and delays of a call over ds: cell (s, e, d) draws keys[d][:, :n] whether batched or not."""
        if len(ds) == 1:  # the unbatched program: max_delay_batch = 1 is the one-cell-per-call sweep
            return self.keys[ds[0]][:, :n], jnp.int32(ds[0])
        return (jax.device_put(jnp.stack([self.keys[d][:, :n] for d in ds]), self.stacked),
                jnp.asarray(ds, jnp.int32))

    def _lower_prog(self, e, n, k):
        with LOWER_LOCK:
            t = time.perf_counter()
            fn = _cell_fn(self.run, self.env, self.bnames[n], e)
            if k > 1:  # k delays side by side: keys (k, Lp, n), d (k,); the Trace gains a leading k axis
                fn = jax.vmap(fn, (None, None, None, 0, 0, None, None))
            lowered = jax.jit(fn).lower(self.levels, self.run.stats, _scheme_params(self.run, self.group[n][0]),
                                        *self.call_args((0,) * k, n), jnp.int32(0), jnp.int32(0))
            return lowered, time.perf_counter() - t

    def _compile_prog(self, lowered_fut):
        lowered, t_lower = lowered_fut.result()
        t = time.perf_counter()
        fn = lowered.compile()
        now = time.perf_counter()
        return fn, t_lower, now - t, now  # (lower, compile, ready): XLA's compile runs beside up to workers - 1

    def prefetch(self, order: list, pk) -> None:
        """Queue program pk and the next compile_workers - 1 of `order` (programs in order of first use)."""
        for pe in order[order.index(pk):][: max(1, self.kp.compile_workers)]:
            if pe not in self._futs:
                self._futs[pe] = self._pool.submit(self._compile_prog, self._lower.submit(self._lower_prog, *pe))

    @property
    def started(self) -> list:
        """The programs queued or compiled so far."""
        return list(self._futs)

    def get(self, pk):
        """(compiled program, lower_s, compile_s, ready perf_counter time, waited_s); prefetch it first."""
        t = time.perf_counter()
        fn, t_l, t_c, ready = self._futs[pk].result()
        return fn, t_l, t_c, ready, time.perf_counter() - t

    def misfit(self, kp: KinetixPreset, run: pipeline.Run, key) -> str:
        """Why a sweep of kp, run and key cannot use these programs ('' if it can): another preset, another key
        (the episodes' keys are made here), or an array of `run` with another shape, dtype or sharding than the
        one lowered from (tree_misfit)."""
        if dataclasses.replace(kp, sweep_budget_s=0.0) != dataclasses.replace(self.kp, sweep_budget_s=0.0):
            return "another preset"
        if not np.array_equal(jax.random.key_data(key), jax.random.key_data(self.key)):
            return "another key"
        for n, ss in self.group.items():
            want, got = (self.run.stats, _scheme_params(self.run, ss[0])), (run.stats, _scheme_params(run, ss[0]))
            if why := tree_misfit(want, got):
                return f"at {n} episodes, {why}"
        return ""

    def close(self) -> None:
        """Drop the queued compiles; running ones cannot be stopped (leave() exits without them)."""
        for p_ in (self._lower, self._pool):
            p_.shutdown(wait=False, cancel_futures=True)


def program_order(calls: list[Call]) -> list[tuple[int, int, int]]:
    """The programs of `calls` (plan_calls) in order of first use."""
    return list(dict.fromkeys(c.program for c in calls if c.run))


def compile_ahead(kp: KinetixPreset, env, levels, run: pipeline.Run, key) -> Programs:
    """Programs for a sweep with no cell done yet, its first compile_workers programs already queued: pass it
    to run_sweep as `ahead`. run may be kinetix_policies.abstract_run (the policies still to be trained)."""
    programs = Programs(kp, env, levels, run, key)
    order = program_order(plan_calls(kp, work_items(kp)))
    if order:
        programs.prefetch(order, order[0])
    return programs


def run_sweep(kp: KinetixPreset, env, levels, run: pipeline.Run, key, done_cells: dict | None = None,
              on_cell=None, log=print, ahead: Programs | None = None) -> tuple[list[dict], dict]:
    """Every (scheme, e, d) cell on all levels (`levels` padded and sharded). Returns (rows, timing).

    done_cells: {(scheme, e, d): rows} already computed (resume); on_cell(scheme, e, d, rows) is called after
    each finished cell so the caller can persist it. With kp.sweep_budget_s > 0 no new job starts once that
    many seconds have passed: timing["missing"] lists the cells left (a later call resumes them). Random
    numbers are shared per d across schemes and e (paired comparison; BID's fewer episodes are the first of
    them), batched or not; each level's stream is its own (kinetix_stages.level_keys: the same in a level group).
    ahead: Programs started earlier with the same key (`kinetix.run`: while the policies trained); its
    programs are used if they fit `run`, else it is closed and the programs compiled again.
    """
    L, names = len(kp.levels), level_names(kp)
    lp = padded(L)
    grid = sweep_grid(kp)
    done_cells = dict(done_cells or {})
    todo = [c for c in work_items(kp) if c not in done_cells]
    calls = plan_calls(kp, todo)
    if ahead is not None and (why := ahead.misfit(kp, run, key)):
        log(f"[sweep] the programs compiled ahead do not fit these policies ({why}): compiling them again")
        ahead.close()
        ahead = None
    programs = ahead if ahead is not None else Programs(kp, env, levels, run, key)
    bnames = programs.bnames
    ids = {s: _branch_ids(kp, bnames, s) for s in kp.schemes}
    tids = {s: _trace_id(kp, bnames, s) for s in kp.schemes}
    params = {s: _scheme_params(run, s) for s in kp.schemes}
    i32 = jnp.int32

    timing = {"compile_s": 0.0, "run_s": 0.0, "env_steps": 0, "per_scheme": {}, "cells_done_before": len(done_cells),
              "program_times": [], "programs_ahead": len(ahead.started) if ahead else 0, "headline_s": None}
    head = headline(kp)
    head_left = set(head) - set(done_cells)  # headline_s: when this call finished the last of them
    rows = [r for rs in done_cells.values() for r in rs]
    order = program_order(calls)
    timing["programs"], timing["calls"] = len(order), 0  # programs planned for the cells to do; calls run
    t0 = time.perf_counter()
    if todo:
        log(f"[sweep] {len(todo)} cells of {L} levels ({kp.eval_envs} episodes, BID {kp.bid_eval_envs}) in "
            f"{sum(bool(c.run) for c in calls)} calls of <= {kp.max_delay_batch} delays; compiling {len(order)} "
            f"programs with {kp.compile_workers} threads"
            + (f" ({len(programs.started)} started ahead)" if ahead else "")
            + (f"; budget {kp.sweep_budget_s:.0f}s" if kp.sweep_budget_s else ""))
    traces = {}  # (*_trace_id, e, d, n) -> Trace: sync reuses naive's d = 0 cell
    missing = []
    n_done = 0  # cells finished by this call
    compiled = {}
    try:
        for j, c in enumerate(calls):
            if kp.sweep_budget_s and time.perf_counter() - t0 > kp.sweep_budget_s:
                missing = [(c_.scheme, c_.e, d) for c_ in calls[j:] for d in c_.ds]
                log(f"[sweep] budget of {kp.sweep_budget_s:.0f}s spent: {len(missing)} cells left for a later "
                    f"call")
                break
            s, e, n = c.scheme, c.e, c.n
            (bi, fi), tid = ids[s], tids[s]
            if c.run:
                pk, k = c.program, len(c.run)
                programs.prefetch(order, pk)  # this job's program and the next compile_workers - 1
                if pk not in compiled:
                    fn, t_l, t_c, ready, t_wait = programs.get(pk)
                    compiled[pk] = fn
                    timing["compile_s"] += t_l + t_c
                    # ready_s: since this sweep began (< 0: compiled ahead, before it)
                    timing["program_times"].append({"e": pk[0], "episodes": pk[1], "k": pk[2], "lower_s": t_l,
                                                    "compile_s": t_c, "ready_s": ready - t0, "waited_s": t_wait})
                    log(f"[sweep] program e={pk[0]} n={pk[1]} k={pk[2]}: lowered {t_l:.1f}s, compiled {t_c:.1f}s, "
                        f"ready at {ready - t0:.0f}s (waited {t_wait:.1f}s)")
                c_keys, c_ds = programs.call_args(c.run, n)
                t = time.perf_counter()
                out = jax.device_get(compiled[pk](levels, run.stats, params[s], c_keys, c_ds, i32(bi), i32(fi)))
                el = time.perf_counter() - t
                for i, d in enumerate(c.run):
                    traces[(*tid, e, d, n)] = _take(out, i) if k > 1 else out
                steps = c.env_steps(lp, kp.max_steps)
                timing["run_s"] += el
                timing["env_steps"] += steps
                timing["calls"] += 1
                ps = timing["per_scheme"].setdefault(s, {"run_s": 0.0, "env_steps": 0})
                ps["run_s"] += el
                ps["env_steps"] += steps
                el_all, done = time.perf_counter() - t0, n_done + len(c.ds)
                succ = " ".join(f"{np.mean(traces[(*tid, e, d, n)].success[:L]):.3f}" for d in c.run)
                log(f"[sweep] {s:>12} e={e} d={','.join(map(str, c.run))}  success {succ} (mean of {L} levels)  "
                    f"{steps / el:,.0f} env-steps/s  ({done}/{len(todo)}, {el_all:.0f}s, ETA "
                    f"{el_all / done * (len(todo) - done):.0f}s)")
            for d in c.ds:
                tr = traces[(*tid, e, d, n)]
                cell = [sweep.cell_row(run.preset, names[i], s, d, e, _take(tr, i)) for i in range(L)]
                if s == "sync":
                    cell = [dict(r, d=int(dd)) for dd in grid[e] for r in cell]
                rows += cell
                n_done += 1
                if on_cell is not None:
                    on_cell(s, e, d, cell)
                if (s, e, d) in head_left:
                    head_left.discard((s, e, d))
                    if not head_left:
                        timing["headline_s"] = time.perf_counter() - t0
                        log(f"[sweep] headline done: its {len(head)} cells by {timing['headline_s']:.0f}s")
    finally:
        programs.close()  # queued compiles no job will use are dropped
    timing["wall_s"] = time.perf_counter() - t0
    timing["env_steps_per_s"] = timing["env_steps"] / timing["run_s"] if timing["run_s"] else None
    timing["missing"] = [list(c) for c in missing]
    for ps in timing["per_scheme"].values():
        ps["env_steps_per_s"] = ps["env_steps"] / ps["run_s"]
    return sort_rows(kp, rows), timing


def sort_rows(kp: KinetixPreset, rows: list[dict]) -> list[dict]:
    """The csv order: scheme (as in kp.schemes), d, e, level."""
    order, names = {s: i for i, s in enumerate(kp.schemes)}, level_names(kp)
    return sorted(rows, key=lambda r: (order[r["scheme"]], r["d"], r["e"], names.index(r["task"])))


def level_mean_rows(rows: list[dict], e_of_d=None) -> list[dict]:
    """Rows averaged over levels per (scheme, d, e); with e_of_d only the cells at e = e_of_d(d)."""
    groups: dict = {}
    for r in rows:
        if e_of_d is None or r["e"] == e_of_d(r["d"]):
            groups.setdefault((r["scheme"], r["d"], r["e"]), []).append(r)
    out = []
    for (s, d, e), rs in groups.items():
        out.append({**rs[0], "task": "mean", "episodes": sum(r["episodes"] for r in rs),
                    "success": float(np.mean([r["success"] for r in rs])),
                    # independent levels: the SE of a mean of L cells
                    "success_se": float(math.sqrt(sum(r["success_se"] ** 2 for r in rs)) / len(rs)),
                    "jerk": float(np.mean([r["jerk"] for r in rs])),
                    "handoff_jump": float(np.mean([r["handoff_jump"] for r in rs])),
                    "mean_length": float(np.mean([r["mean_length"] for r in rs]))})
    return out


def leave(rc: int) -> None:
    """Exit with rc, without waiting for background compiles. A sweep stopped by its budget or deadline leaves
    up to compile_workers XLA compiles running for programs no cell will use (a compile cannot be stopped), and
    the interpreter joins those threads at exit: session 71's H100 run still held its GPU 99 s after its last
    output (when last looked at), and a resume there would have found the pipeline still running. Every output
    is written by then (atomically), so the process leaves without them (an XLA cache entry cut mid-write is
    compressed, so jax's read of it fails, warns and compiles again)."""
    busy = [t for t in threading.enumerate() if t is not threading.main_thread() and t.is_alive() and not t.daemon]
    if not busy:
        sys.exit(rc)
    print(f"[exit] rc {rc}, not waiting for {len(busy)} background threads (compiles no cell will use)", flush=True)
    sys.stderr.flush()
    os._exit(rc)


def cli(main) -> None:
    """The `__main__` of a command that sweeps (acnet_jax.kinetix, experiments.env_scaling): main(), then leave."""
    try:
        main()
    except Exception:  # printed here, since os._exit (in leave) skips the interpreter's own report
        traceback.print_exc()
        leave(1)
    leave(0)
