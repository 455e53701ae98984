"""PPO for continuous actions, purejaxrl-style: one pure, jittable, vmappable function per training run.

    train = make_train(env, PPOConfig(...))
    params, metrics = jax.jit(train)(key)                       # one seed
    params, metrics = jax.jit(jax.vmap(train))(keys)            # many seeds, one compile

Structure: lax.scan over updates -> (rollout scan over num_steps of vmapped env steps, GAE reverse scan,
epoch scan -> minibatch scan). Our environments never auto-reset, so PPO resets an env itself when its
step returns done (a jnp.where over the TimeStep pytree). Time-outs are treated as terminal, as in
purejaxrl / Kinetix PPO.

Besides the `envs.base` protocol, PPO needs `env.reward(timestep) -> ()` float: the reward of the step
that produced the timestep.

Policy: Gaussian with state-independent log-std on a 2x256 tanh MLP (the critic is a separate 2x256 tanh
MLP). Actions are sampled unbounded; the env adds its own noise and clips (the log-prob is of the
unclipped sample, the standard choice).
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import jax
import jax.numpy as jnp

from acnet_jax import optim
from acnet_jax.nn import dense


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    total_steps: int = 65_536_000  # env steps per seed (reference: 65.5M = 1000 updates of 256 x 256)
    num_envs: int = 256
    num_steps: int = 256  # rollout length per update
    gamma: float = 0.995
    gae_lambda: float = 0.9
    clip_eps: float = 0.2
    update_epochs: int = 4
    num_minibatches: int = 8
    lr: float = 3e-4
    max_grad_norm: float = 1.0
    # Kinetix PPO's default; small next to the normalised advantages, it mainly slows the std collapse.
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    hidden: int = 256
    num_layers: int = 2
    init_log_std: float = 0.0
    log_every: int = 0  # print progress every k updates through jax.debug.callback; 0 = silent

    def __post_init__(self):
        for name in ("total_steps", "num_envs", "num_steps", "update_epochs", "num_minibatches", "hidden",
                     "num_layers"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"PPOConfig.{name} must be an int >= 1, got {v!r}")
        if self.total_steps < self.steps_per_update:
            raise ValueError(f"PPOConfig.total_steps={self.total_steps} is below one update "
                             f"(num_envs * num_steps = {self.steps_per_update})")
        if self.steps_per_update % self.num_minibatches:
            raise ValueError(f"PPOConfig.num_minibatches={self.num_minibatches} must divide "
                             f"num_envs * num_steps = {self.steps_per_update}")
        for name in ("gamma", "gae_lambda"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"PPOConfig.{name} must be in [0, 1], got {getattr(self, name)!r}")
        for name in ("clip_eps", "lr", "max_grad_norm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PPOConfig.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("ent_coef", "vf_coef"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"PPOConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if isinstance(self.log_every, bool) or not isinstance(self.log_every, int) or self.log_every < 0:
            raise ValueError(f"PPOConfig.log_every must be an int >= 0, got {self.log_every!r}")

    @property
    def steps_per_update(self) -> int:
        return self.num_envs * self.num_steps

    @property
    def num_updates(self) -> int:
        return self.total_steps // self.steps_per_update

    @property
    def optim(self) -> optim.OptimConfig:
        return optim.OptimConfig(lr=self.lr, weight_decay=0.0, clip_norm=self.max_grad_norm, warmup_steps=0,
                                 schedule="constant")


# ----------------------------------------------------------------------------------------------- networks

def _orthogonal_dense(key, d_in: int, d_out: int, gain: float) -> dict:
    # Orthogonal init with per-layer gain: the standard PPO recipe (small actor head -> near-zero initial mean).
    w = jax.nn.initializers.orthogonal(scale=gain)(key, (d_in, d_out), jnp.float32)
    return {"w": w, "b": jnp.zeros((d_out,), jnp.float32)}


def _mlp_init(key, d_in: int, d_out: int, cfg: PPOConfig, out_gain: float) -> dict:
    keys = jax.random.split(key, cfg.num_layers + 1)
    sizes = [d_in] + [cfg.hidden] * cfg.num_layers
    p = {f"l{i}": _orthogonal_dense(keys[i], a, b, math.sqrt(2.0)) for i, (a, b) in enumerate(zip(sizes, sizes[1:]))}
    p["out"] = _orthogonal_dense(keys[-1], cfg.hidden, d_out, out_gain)
    return p


def _mlp(p: dict, x: jax.Array) -> jax.Array:
    for i in range(len(p) - 1):
        x = jnp.tanh(dense(p[f"l{i}"], x))
    return dense(p["out"], x)


def init_params(key, obs_dim: int, action_dim: int, cfg: PPOConfig) -> dict:
    ka, kc = jax.random.split(key)
    return {
        "actor": {"mlp": _mlp_init(ka, obs_dim, action_dim, cfg, 0.01),
                  "log_std": jnp.full((action_dim,), cfg.init_log_std, jnp.float32)},
        "critic": _mlp_init(kc, obs_dim, 1, cfg, 1.0),
    }


def _dist(params: dict, obs: jax.Array):
    mean = _mlp(params["actor"]["mlp"], obs)
    return mean, jnp.broadcast_to(params["actor"]["log_std"], mean.shape)


def _log_prob(mean, log_std, a):
    z = (a - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * jnp.log(2 * jnp.pi), axis=-1)


def _value(params: dict, obs: jax.Array) -> jax.Array:
    return _mlp(params["critic"], obs)[..., 0]


def policy_action(params: dict, obs: jax.Array, key: jax.Array, deterministic: bool = False) -> jax.Array:
    """Action for obs of any leading shape: a Gaussian sample (unclipped) or, if deterministic, the mean."""
    mean, log_std = _dist(params, obs)
    if deterministic:
        return mean
    return mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)


# ----------------------------------------------------------------------------------------------- training

def _where_done(done, a, b):
    """Per-env select over a batched pytree: a where done else b."""
    return jax.tree.map(lambda x, y: jnp.where(done.reshape(done.shape + (1,) * (x.ndim - 1)), x, y), a, b)


def _progress_printer(cfg: PPOConfig):
    clock: dict[str, Any] = {}

    def _print(i, ret, succ):
        i = int(i)
        if (i + 1) % cfg.log_every and i + 1 != cfg.num_updates:
            return
        now = time.time()
        if i < clock.get("i", -1) or "t0" not in clock:  # first call of a run (vmapped seeds print each)
            clock.update(t0=now, i0=i)
        clock["i"] = i
        done = i - clock["i0"]  # updates timed so far (the first call only starts the clock)
        speed = ""
        if done:
            rate = done * cfg.steps_per_update / max(now - clock["t0"], 1e-9)
            eta = (cfg.num_updates - 1 - i) * cfg.steps_per_update / rate
            speed = f"  {rate:,.0f} steps/s  ETA {eta:,.0f}s"
        print(f"[ppo] update {i + 1}/{cfg.num_updates}{speed}  return {float(ret):.3f}  "
              f"success {float(succ):.3f}", flush=True)

    return _print


def make_train(env, cfg: PPOConfig, progress=None):
    """Returns train(key) -> (params, metrics); metrics are arrays of shape (num_updates,).

    Every `cfg.log_every` updates (and at the last) `progress(update_index, episode_return, success_rate)`
    runs on the host (default: print a line); under vmap it is called once per vmapped run.
    """
    if not callable(getattr(env, "reward", None)):
        raise ValueError(f"PPO needs env.reward(timestep); {env!r} has none")
    ocfg = cfg.optim
    E, T = cfg.num_envs, cfg.num_steps
    mb_size = cfg.steps_per_update // cfg.num_minibatches
    printer = (progress or _progress_printer(cfg)) if cfg.log_every else None

    def loss_fn(params, mb):
        mean, log_std = _dist(params, mb["obs"])
        logp = _log_prob(mean, log_std, mb["action"])
        ratio = jnp.exp(logp - mb["logp"])
        adv = (mb["adv"] - mb["adv"].mean()) / (mb["adv"].std() + 1e-8)
        pg = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - cfg.clip_eps, 1 + cfg.clip_eps) * adv).mean()
        v = _value(params, mb["obs"])
        v_clip = mb["value"] + jnp.clip(v - mb["value"], -cfg.clip_eps, cfg.clip_eps)
        v_loss = 0.5 * jnp.maximum((v - mb["target"]) ** 2, (v_clip - mb["target"]) ** 2).mean()
        entropy = jnp.sum(log_std + 0.5 * jnp.log(2 * jnp.pi * jnp.e), axis=-1).mean()
        total = pg + cfg.vf_coef * v_loss - cfg.ent_coef * entropy
        info = {"pg_loss": pg, "v_loss": v_loss, "entropy": entropy,
                "approx_kl": ((ratio - 1) - jnp.log(ratio)).mean(),
                "clip_frac": (jnp.abs(ratio - 1) > cfg.clip_eps).mean()}
        return total, info

    def rollout_step(carry, _):
        params, ts, ep_ret, key = carry
        key, k_act, k_step, k_reset = jax.random.split(key, 4)
        mean, log_std = _dist(params, ts.obs)
        action = mean + jnp.exp(log_std) * jax.random.normal(k_act, mean.shape)
        logp = _log_prob(mean, log_std, action)
        value = _value(params, ts.obs)
        nts = jax.vmap(env.step)(ts.state, action, jax.random.split(k_step, E))
        reward = jax.vmap(env.reward)(nts).astype(jnp.float32)
        ret = ep_ret + reward
        fresh = jax.vmap(env.reset)(jax.random.split(k_reset, E))
        next_ts = _where_done(nts.done, fresh, nts)
        tr = {"obs": ts.obs, "action": action, "logp": logp, "value": value, "reward": reward,
              "done": nts.done, "ep_return": ret, "success": nts.success}
        return (params, next_ts, jnp.where(nts.done, 0.0, ret), key), tr

    def gae(traj, last_value):
        def step(carry, tr):
            adv, next_value = carry
            nonterm = 1.0 - tr["done"].astype(jnp.float32)
            delta = tr["reward"] + cfg.gamma * next_value * nonterm - tr["value"]
            adv = delta + cfg.gamma * cfg.gae_lambda * nonterm * adv
            return (adv, tr["value"]), adv

        _, adv = jax.lax.scan(step, (jnp.zeros_like(last_value), last_value), traj, reverse=True)
        return adv, adv + traj["value"]

    def update_step(runner, i):
        params, opt_state, ts, ep_ret, key = runner
        key, k_roll, k_epochs = jax.random.split(key, 3)
        (_, ts, ep_ret, _), traj = jax.lax.scan(rollout_step, (params, ts, ep_ret, k_roll), None, length=T)
        adv, target = gae(traj, _value(params, ts.obs))
        batch = {k: traj[k] for k in ("obs", "action", "logp", "value")}
        batch.update(adv=adv, target=target)
        batch = jax.tree.map(lambda x: x.reshape((T * E,) + x.shape[2:]), batch)

        def epoch(carry, k):
            params, opt_state = carry
            perm = jax.random.permutation(k, T * E)
            mbs = jax.tree.map(lambda x: x[perm].reshape((cfg.num_minibatches, mb_size) + x.shape[1:]), batch)

            def minibatch(carry, mb):
                params, opt_state = carry
                (_, info), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, mb)
                params, opt_state, oinfo = optim.update(ocfg, grads, opt_state, params)
                return (params, opt_state), {**info, "grad_norm": oinfo["grad_norm"]}

            return jax.lax.scan(minibatch, (params, opt_state), mbs)

        (params, opt_state), infos = jax.lax.scan(
            epoch, (params, opt_state), jax.random.split(k_epochs, cfg.update_epochs))
        n_ep = traj["done"].sum()
        safe = jnp.maximum(n_ep, 1)
        nan = jnp.float32(jnp.nan)
        metrics = {k: v.mean() for k, v in infos.items()}
        metrics.update(
            episode_return=jnp.where(n_ep > 0, (traj["ep_return"] * traj["done"]).sum() / safe, nan),
            success_rate=jnp.where(n_ep > 0, (traj["success"] & traj["done"]).sum() / safe, nan),
            num_episodes=n_ep,
            steps=(i + 1) * cfg.steps_per_update,
            std=jnp.exp(params["actor"]["log_std"]).mean(),
        )
        if printer is not None:
            # Gate on the device (i is the same for every vmapped run): one host call per log line, not per update.
            log_now = ((i + 1) % cfg.log_every == 0) | (i + 1 == cfg.num_updates)
            jax.lax.cond(log_now, lambda: jax.debug.callback(printer, i, metrics["episode_return"],
                                                             metrics["success_rate"]), lambda: None)
        return (params, opt_state, ts, ep_ret, key), metrics

    def train(key):
        k_init, k_reset, key = jax.random.split(key, 3)
        params = init_params(k_init, env.obs_dim, env.action_dim, cfg)
        ts = jax.vmap(env.reset)(jax.random.split(k_reset, E))
        runner = (params, optim.init(params), ts, jnp.zeros((E,), jnp.float32), key)
        (params, *_), metrics = jax.lax.scan(update_step, runner, jnp.arange(cfg.num_updates))
        return params, metrics

    return train


def evaluate(env, params: dict, key: jax.Array, num_envs: int, deterministic: bool = False) -> jax.Array:
    """Success rate of the first episode of each of num_envs envs (envs never auto-reset). Jittable."""
    k_reset, k_run = jax.random.split(key)
    ts = jax.vmap(env.reset)(jax.random.split(k_reset, num_envs))

    def step(ts, k):
        ka, ks = jax.random.split(k)
        a = policy_action(params, ts.obs, ka, deterministic)
        return jax.vmap(env.step)(ts.state, a, jax.random.split(ks, num_envs)), None

    ts, _ = jax.lax.scan(step, ts, jax.random.split(k_run, env.max_steps))
    return ts.success.mean()
