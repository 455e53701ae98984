"""Kinetix's imitation data and its four policy stages, for all levels at once (acnet_jax.kinetix_stages has
the preset, the device helpers and the experts; acnet_jax.kinetix_sweep the sweep).

  data      imitation data from the kept experts (actions sampled from a uniform mixture of them, env
            noise on), one jitted scan of auto-resetting envs per collection call, kept on device, raw
            (normalised per batch in the losses, so no normalised copy exists).
  policies  the equal-exposure stages of acnet_jax.train with params stacked per level (make_epoch vmapped),
            each resumed from its checkpoint; abstract_run gives their shapes before they are trained.
"""
from __future__ import annotations

import concurrent.futures
import time

import jax
import jax.numpy as jnp
import numpy as np

from acnet_jax import acnet as acnet_lib
from acnet_jax import checkpoint, data, model, optim, pipeline, ppo, train
from acnet_jax.config import TrainConfig
from acnet_jax.kinetix_stages import (ACT_HI, ACT_LO, KinetixPreset, head, level_keys, level_sharding, padded,
                                     policy_preset, shard_leading, timed_compile, tree_misfit)


# ------------------------------------------------------------------------------------------------ data

def _chunk_targets(actions, done, horizon: int):
    """Chunks of the next `horizon` actions for every step of (T, E) auto-reset rollouts.

    An action belongs to a step's chunk while no episode end (done at step j: j was the episode's last step)
    lies in between and it is inside the window; past that the chunk repeats the episode's last action and
    is masked, as data.from_episodes pads and masks at an episode end. Returns (T, E, H, A), (T, E, H).
    """
    T, E = done.shape
    j = jnp.arange(T)[:, None] + jnp.arange(horizon)[None]                     # (T, H) step of chunk slot h
    done_pad = jnp.concatenate([done, jnp.ones((horizon, E), bool)], 0)
    ended = done_pad[jnp.maximum(j - 1, 0)] & (jnp.arange(horizon) >= 1)[None, :, None]   # (T, H, E)
    alive = jnp.cumprod(~ended, axis=1).astype(bool) & (j < T)[..., None]
    last = jnp.arange(T)[:, None] + alive.sum(1) - 1                           # (T, E) last step of the chunk
    src = jnp.minimum(j[..., None], last[:, None, :])                          # (T, H, E)
    chunks = actions[src, jnp.arange(E)[None, None, :]]                        # (T, H, E, A)
    return chunks.transpose(0, 2, 1, 3), alive.transpose(0, 2, 1)


def _collect_level(env, kp: KinetixPreset, level, actors, n_kept, key):
    """One level, demo_envs auto-resetting envs x max_steps steps of the expert mixture -> raw ChunkDataset."""
    E, T = kp.demo_envs, kp.max_steps
    env = env.with_level(level)
    k_idx, k_run = jax.random.split(key)
    ts0 = jax.vmap(env.reset)(jax.random.split(key, E))  # a fixed level: every reset is the same state
    lo, hi = jnp.asarray(ACT_LO), jnp.asarray(ACT_HI)

    def step(carry, k):
        ts, idx = carry
        ka, ks, ki = jax.random.split(k, 3)
        means = jax.vmap(lambda a: ppo.policy_action({"actor": a}, ts.obs, ka, deterministic=True))(actors)
        mean = means[idx, jnp.arange(E)]                                       # each env's expert
        act = mean + jnp.exp(actors["log_std"][idx]) * jax.random.normal(ka, mean.shape)
        nts = jax.vmap(env.step)(ts.state, act, jax.random.split(ks, E))       # the env adds noise, clips
        nxt = ppo._where_done(nts.done, ts0, nts)
        idx = jnp.where(nts.done, jax.random.randint(ki, (E,), 0, n_kept), idx)  # new episode, new expert
        # Stored: the sampled command clipped to the bounds (what reaches the env, before its noise).
        return (nxt, idx), (ts.obs, jnp.clip(act, lo, hi), nts.done, nts.success)

    idx0 = jax.random.randint(k_idx, (E,), 0, n_kept)
    _, (obs, act, done, succ) = jax.lax.scan(step, (ts0, idx0), jax.random.split(k_run, T))
    chunks, mask = _chunk_targets(act, done, kp.horizon)
    flat = lambda x: x.reshape((T * E,) + x.shape[2:])  # noqa: E731
    ds = data.ChunkDataset(obs=flat(obs), task=jnp.zeros((T * E,), jnp.int32), chunks=flat(chunks), mask=flat(mask))
    return ds, {"episodes": done.sum(), "successes": (done & succ).sum()}


def collect_data(kp: KinetixPreset, env, levels, experts: dict, key, log=print):
    """Imitation data for every level: (raw stacked ChunkDataset (Lp, N, ...), NormStats (Lp, ...), report).

    Each call collects demo_envs x max_steps transitions per level for all levels at once and writes them into
    a preallocated buffer in place, so the device holds the dataset once plus one call's worth.
    """
    L = len(kp.levels)
    Lp = padded(L)
    per_call = kp.demo_envs * kp.max_steps
    calls = -(-kp.demo_transitions // per_call)
    n = calls * per_call
    actors = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), experts["actor"])
    args = shard_leading((levels, actors, jnp.asarray(experts["n_kept"])), Lp)
    fn = jax.vmap(lambda lv, a, nk, k: _collect_level(env, kp, lv, a, nk, k))
    keys = [level_keys(k, kp) for k in jax.random.split(key, calls)]
    log(f"[data] {L} levels x {n:,} transitions ({calls} calls of {kp.demo_envs} envs x {kp.max_steps} steps); "
        f"compiling...")
    collect, t_compile = timed_compile(fn, *args, keys[0])
    sh = level_sharding()
    shapes = jax.tree.map(lambda s: jax.ShapeDtypeStruct((s.shape[0], n) + s.shape[2:], s.dtype),
                          jax.eval_shape(fn, *args, keys[0])[0])
    buf = jax.jit(lambda: jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes), out_shardings=sh)()
    write = jax.jit(lambda b, p, off: jax.tree.map(
        lambda x, y: jax.lax.dynamic_update_slice_in_dim(x, y, off, axis=1), b, p), donate_argnums=0)
    episodes = successes = 0
    t0 = time.perf_counter()
    for c in range(calls):
        piece, info = collect(*args, keys[c])
        buf = write(buf, piece, c * per_call)
        episodes = episodes + info["episodes"]
        successes = successes + info["successes"]
        if c == 0 or c + 1 == calls or (c + 1) % max(1, calls // 10) == 0:
            jax.block_until_ready(buf)
            el = time.perf_counter() - t0
            rate = (c + 1) * per_call * Lp / el
            eta = (calls - c - 1) * per_call * Lp / rate
            log(f"[data] call {c + 1}/{calls}  {rate:,.0f} env-steps/s  ETA {eta:.0f}s")
    jax.block_until_ready(buf)
    t_run = time.perf_counter() - t0
    act = buf.chunks[:, :, 0]  # slot 0 is every step's own action
    stats = data.NormStats(obs_min=buf.obs.min(1), obs_max=buf.obs.max(1), act_min=act.min(1), act_max=act.max(1))
    episodes, successes = np.asarray(episodes)[:L], np.asarray(successes)[:L]
    report = {"transitions_per_level": n, "episodes": episodes.tolist(),
              "demo_success": (successes / np.maximum(episodes, 1)).tolist(),
              "obs_mean": np.asarray(buf.obs[:L].mean((1, 2))).tolist(),  # a fingerprint to check a regeneration
              "compile_s": t_compile, "collect_s": t_run, "env_steps": L * n, "env_steps_per_s": Lp * n / t_run,
              "bytes": int(sum(x.nbytes for x in jax.tree.leaves(buf)))}
    return buf, stats, report


# ------------------------------------------------------------------------------------------------ policies

def _normalized(loss_fn):
    """The raw dataset is normalised per batch with the level's stats (frozen["stats"])."""
    def f(trainable, frozen, batch, key):
        s = frozen["stats"]
        batch = batch.replace(obs=data.normalize_obs(s, batch.obs), chunks=data.normalize_act(s, batch.chunks))
        return loss_fn(trainable, frozen["model"], batch, key)
    return f


def _vmapped_epoch(loss_fn, tcfg: TrainConfig):
    """train.make_epoch vmapped over the level axis: one compile serves every level."""
    # Outputs keep the inputs' level sharding: otherwise XLA may return them replicated and epoch 2 recompiles.
    return jax.jit(jax.vmap(train.make_epoch(_normalized(loss_fn), train.optim_config(tcfg), tcfg.batch_size)),
                   out_shardings=level_sharding())


def _policy_init(cfg):
    """Per-level policy init, vmapped over a level axis of keys (train_policies and abstract_run)."""
    return jax.vmap(lambda k: model.init(k, cfg))


def _adapter_init(cfg, acfg):
    """Per-level ACNet init from each level's terminal pooling (train_policies and abstract_run)."""
    return jax.vmap(lambda k, pool: acnet_lib.init(k, cfg, acfg, pool))


def _stacked_epochs(name, ep, trainable, opt, frozen, ds, key, epochs, tcfg: TrainConfig, kp: KinetixPreset, log,
                    after_first=None):
    """train.run_epochs over a vmapped epoch `ep`; history = level means plus the last epoch per level.
    after_first(): called once the first epoch (its compile included) has finished."""
    n_levels = len(kp.levels)
    per_level, seconds = [], []

    def epoch(tr, op, fr, d, k):
        t = time.perf_counter()
        tr, op, m = ep(tr, op, fr, d, level_keys(k, kp))
        per_level.append(jax.tree.map(lambda x: np.asarray(x)[:n_levels].tolist(), m))
        seconds.append(time.perf_counter() - t)  # the first includes the compile
        return tr, op, jax.tree.map(lambda x: jnp.mean(x[:n_levels]), m)

    steps = ds.obs.shape[1] // tcfg.batch_size
    after = None if after_first is None else (lambda i: after_first() if i == 0 else None)
    tr, op, hist = train.run_epochs(name, epoch, trainable, opt, frozen, ds, key, epochs, tcfg.batch_size, log,
                                    steps_per_epoch=steps, after_epoch=after)
    return tr, op, {"mean": hist, "last_per_level": per_level[-1] if per_level else {}, "epoch_s": seconds}


def _opt_init(trainable):
    return jax.jit(jax.vmap(optim.init), out_shardings=level_sharding())(trainable)


def policy_run_config(kp: KinetixPreset, env) -> dict:
    p = policy_preset(kp)
    return {**pipeline.run_config(p, pipeline.model_config(p, env)), "kinetix": kp.stage_config("policies")}


def train_policies(kp: KinetixPreset, env, get_data, run_dir, key, log=print,
                   on_host_free=None) -> tuple[pipeline.Run, dict]:
    """The four equal-exposure stages for all levels at once; each resumes from its checkpoint in run_dir.

    get_data() -> (raw ds, stats, report) is only called when some stage still has to train.
    on_host_free(): called once, when work may compile beside training (kinetix.run: the sweep's first
    programs): after base24's first epoch, or before the next stage when base24 is resumed. Until then the
    host is base24's compile's: on session 74's H100 the compiles beside it made base24 ~90 s slower.
    """
    p = policy_preset(kp)
    cfg = pipeline.model_config(p, env)
    rc = policy_run_config(kp, env)
    tc, L = p.train, len(kp.levels)
    k24, kb, kr, ka = jax.random.split(key, 4)
    out, info, cache = {}, {}, {}

    def dataset():
        if "ds" not in cache:
            cache["ds"], cache["stats"], _ = get_data()
            if cache["ds"].obs.shape[1] < tc.batch_size:
                raise ValueError(f"demo_transitions gives {cache['ds'].obs.shape[1]} chunks per level, "
                                 f"fewer than batch_size={tc.batch_size}")
        return cache["ds"], cache["stats"]

    def stage(name, fn):
        path = pipeline._ckpt(run_dir, name)
        if path.exists():
            params, _, norm, extra = checkpoint.load(path, expected_config=rc)
            log(f"[{name}] resumed from {path}")
            out[name], info[name] = params, extra
            cache.setdefault("stats", data.NormStats.from_dict(norm))
            return params
        ds, stats = dataset()
        t = time.perf_counter()
        params, hist = fn(ds, stats)
        extra = {"history": hist, "seconds": time.perf_counter() - t,
                 "steps_per_level": (ds.obs.shape[1] // tc.batch_size)}
        checkpoint.save(path, jax.device_get(head(params, L)), rc,
                                 jax.device_get(head(stats, L)).to_dict(), extra=extra)
        out[name], info[name] = params, extra
        return params

    def fz(stats, m=None):
        return {"stats": stats, "model": {} if m is None else m}

    base_epoch = []  # one compiled base epoch for base24 and its continuation
    ahead = {}  # stage -> (future of its compiled epoch, the arguments it was lowered from)
    host_free = []

    def free_host():  # once: the host's cores may now compile beside training
        if not host_free:
            host_free.append(True)
            if on_host_free is not None:
                on_host_free()

    def base_ep():
        if not base_epoch:
            base_epoch.append(_vmapped_epoch(train.base_loss_fn(cfg, p.flow), tc))
        return base_epoch[0]

    def trtc_ep():
        return _vmapped_epoch(train.training_rtc_loss_fn(cfg, p.flow, tc), tc)

    def acnet_ep():
        return _vmapped_epoch(train.acnet_loss_fn(cfg, p.acnet, p.flow, tc), tc)

    def acnet_start(params):  # ACNet's (trainable, frozen model) from an epoch-24 base
        frozen, head = acnet_lib.split(params)
        return {"pool": head["pool"], "acnet": jax.jit(_adapter_init(cfg, p.acnet), out_shardings=level_sharding())(
            level_keys(jax.random.fold_in(ka, 0), kp), head["pool"])}, frozen

    def epoch_for(name, make, tr, op, fr):
        """The stage's epoch: compiled ahead if its arguments fit the ones it was lowered from, else jitted."""
        if name not in ahead:
            return make()
        fut, lowered_from = ahead.pop(name)
        why = tree_misfit(lowered_from, (tr, op, fr))
        if not why:
            return fut.result()
        log(f"[{name}] the epoch compiled ahead does not fit ({why}): compiling it again")
        return make()

    def do_base24(ds, stats):
        params = jax.jit(_policy_init(cfg), out_shardings=level_sharding())(
            level_keys(jax.random.fold_in(k24, 0), kp))
        opt = _opt_init(params)
        todo = [n for n in ("training_rtc", "acnet") if not pipeline._ckpt(run_dir, n).exists()]
        init, init_opt = params, opt

        def first():  # after base24's first epoch: its compile had the host to itself
            if kp.compile_ahead and todo:
                # Training-time RTC's and ACNet's epochs compile on the host while base24 trains on the device,
                # lowered from arrays shaped as base24's outputs (its initial ones: only their shapes are read;
                # the epochs do not donate them)
                tr_a, fr_a = acnet_start(init)
                args = {"training_rtc": (trtc_ep, (init, init_opt, fz(stats))),
                        "acnet": (acnet_ep, (tr_a, _opt_init(tr_a), fz(stats, fr_a)))}
                keys, pool = level_keys(k24, kp), concurrent.futures.ThreadPoolExecutor(1)
                for n in todo:
                    make, a = args[n]
                    ahead[n] = (pool.submit(lambda m=make, a=a: m().lower(*a, ds, keys).compile()), a)
                pool.shutdown(wait=False)
                log(f"[policies] compiling the {' and '.join(todo)} epochs while base24 trains")
            free_host()
        params, opt, h = _stacked_epochs("base", base_ep(), params, opt, fz(stats), ds, k24, tc.base_epochs, tc,
                                         kp, log, after_first=first)
        pipeline.save_opt(run_dir, jax.device_get(head(opt, L)), rc)  # before base24.ckpt, as pipeline.train_run
        return {"params": params}, h

    def stacked(tree):  # a loaded checkpoint holds the L real levels: pad and shard like the data
        return shard_leading(tree, padded(L))

    b24 = stacked(stage("base24", do_base24))
    free_host()  # base24 resumed (or it had no epoch): nothing of it left to protect

    def do_base(ds, stats):
        params, _, h = _stacked_epochs("base+", base_ep(), b24["params"], stacked(pipeline.load_opt(run_dir, rc)),
                                       fz(stats), ds, kb, tc.extra_epochs, tc, kp, log)
        return {"params": params}, h

    def do_trtc(ds, stats):
        params, opt, fr = b24["params"], _opt_init(b24["params"]), fz(stats)
        params, _, h = _stacked_epochs("training_rtc", epoch_for("training_rtc", trtc_ep, params, opt, fr), params,
                                       opt, fr, ds, kr, tc.extra_epochs, tc, kp, log)
        return {"params": params}, h

    def do_acnet(ds, stats):
        tr, frozen = acnet_start(b24["params"])
        opt, fr = _opt_init(tr), fz(stats, frozen)
        tr, _, h = _stacked_epochs("acnet", epoch_for("acnet", acnet_ep, tr, opt, fr), tr, opt, fr, ds, ka,
                                   tc.extra_epochs, tc, kp, log)
        return {"trainable": tr}, h

    base = stacked(stage("base", do_base))["params"]
    trtc = stacked(stage("training_rtc", do_trtc))["params"]
    acn = stacked(stage("acnet", do_acnet))["trainable"]
    stats = stacked(cache["stats"])
    run = pipeline.Run(p, cfg, stats, base, trtc, acnet_lib.split(b24["params"])[0], acn, b24["params"])
    return run, info


def abstract_run(kp: KinetixPreset, env, stats: data.NormStats) -> pipeline.Run:
    """The Run train_policies returns, its policies as ShapeDtypeStructs (shapes, dtypes, shardings; nothing
    computed): enough to lower the sweep's programs, so they can compile while the policies train
    (kinetix_sweep.Programs). stats: the data's normalisation (get_data), padded and sharded here as there."""
    p = policy_preset(kp)
    cfg = pipeline.model_config(p, env)
    keys = level_keys(jax.random.key(0), kp)
    policy = jax.eval_shape(_policy_init(cfg), keys)
    adapter = jax.eval_shape(_adapter_init(cfg, p.acnet), keys, policy["pool"])
    sh = level_sharding()  # as train_policies' outputs: every leaf's leading (level) axis sharded
    policy, adapter = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sh), (policy, adapter))
    frozen, head = acnet_lib.split(policy)
    return pipeline.Run(p, cfg, shard_leading(stats, padded(len(kp.levels))), policy, policy, frozen,
                        {"pool": head["pool"], "acnet": adapter}, policy)


def param_report(run: pipeline.Run) -> dict:
    """The Params column for one level's policy (every level has the same architecture)."""
    one = lambda t: jax.tree.map(lambda x: x[0], t)  # noqa: E731
    return acnet_lib.param_report(one(run.base), one(run.acnet_trainable["acnet"]))
