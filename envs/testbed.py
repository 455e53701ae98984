"""Testbed: a planar 2-link MJX arm that must catch and hold a wandering target behind an obstacle.

- The end effector (EE) starts below a round obstacle; the target (a disc of radius `goal_radius`)
  wanders above it at constant speed, bouncing off its box and turning to a random new heading with
  probability `turn_prob` each step. The turns cannot be foreseen, so acting on stale information
  (a chunk planned d steps ago) chases where the target was going, not where it goes.
- Success: EE inside the target disc for `hold_steps` consecutive steps. Failure: the EE touches
  the obstacle, or time-out at `max_steps`.
- Action: desired EE velocity (x, y) in [-1, 1] (times `max_ee_speed`); the env adds N(0, noise^2),
  clips, and maps it through the arm Jacobian (damped least squares) to joint-velocity servo targets.
- Scripted expert: detour around the obstacle on a side drawn at reset (left or right, 50/50; kept in
  the state, not in the observation, so demos are bimodal), then track the target with an
  aggressive proportional + feed-forward law (a narrow goal needs one).

Implements `envs.base.Env`: unbatched `reset(key)` / `step(state, action, key)`; never auto-resets:
after `done` the whole state is frozen (so `success` and `t` stay those of the episode end).
"""
from __future__ import annotations

import functools
import os
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
from flax import struct
from mujoco import mjx

from envs.base import TimeStep

ASSET = os.path.join(os.path.dirname(__file__), "assets", "testbed.xml")

# Observation layout (float32, OBS_DIM = 16). Positions in metres, velocities in m/s or rad/s.
OBS_FIELDS = (
    "ee_x", "ee_y", "ee_vx", "ee_vy",
    "target_x", "target_y", "target_vx", "target_vy",
    "rel_x", "rel_y",                      # target - ee
    "q_shoulder", "q_elbow", "qd_shoulder", "qd_elbow",
    "hold_frac",                           # consecutive steps inside the goal / hold_steps
    "time_frac",                           # t / max_steps
)
OBS_DIM = len(OBS_FIELDS)


@struct.dataclass
class TestbedState:
    data: mjx.Data          # arm physics (qpos, qvel, ...); mocap_pos mirrors the target for pictures
    target_pos: jax.Array   # (2,)
    target_vel: jax.Array   # (2,)
    hold: jax.Array         # () int32: consecutive steps with the EE inside the goal
    side: jax.Array         # () float32, -1 or +1: the expert's detour side (privileged, not observed)
    t: jax.Array            # () int32
    done: jax.Array         # () bool
    success: jax.Array      # () bool


def _check(ok: bool, name: str, value: Any, want: str) -> None:
    if not ok:
        raise ValueError(f"{name} must be {want}, got {value!r}")


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


class TestbedEnv:
    """Planar-arm catch-and-hold task (see module docstring): static fields + pure reset/step.

    Knobs: action_noise (std of N(0, s^2) added to the action before clipping), goal_radius (m),
    hold_steps (consecutive steps inside the goal for success), target_speed (m/s), turn_prob
    (per-step probability of a random new target heading), max_ee_speed (m/s at |action| = 1),
    max_steps (time limit, control steps), frame_skip (physics steps of 0.01 s per control step),
    expert_gain (fraction of the tracking error the expert removes per step, in (0, 1]).
    Instances are immutable (jitted helpers are cached per instance).
    """

    name = "testbed"
    obs_dim = OBS_DIM
    action_dim = 2
    translational_dims = (0, 1)

    def __init__(
        self,
        *,
        action_noise: float = 0.1,
        goal_radius: float = 0.02,
        hold_steps: int = 10,
        target_speed: float = 0.15,
        turn_prob: float = 0.1,
        max_ee_speed: float = 0.6,
        max_steps: int = 100,
        frame_skip: int = 4,
        expert_gain: float = 0.4,
        xml_path: str = ASSET,
    ):
        _check(action_noise >= 0, "action_noise", action_noise, ">= 0")
        _check(goal_radius > 0, "goal_radius", goal_radius, "> 0")
        _check(target_speed >= 0, "target_speed", target_speed, ">= 0")
        _check(0 <= turn_prob <= 1, "turn_prob", turn_prob, "in [0, 1]")
        _check(max_ee_speed > 0, "max_ee_speed", max_ee_speed, "> 0")
        _check(0 < expert_gain <= 1, "expert_gain", expert_gain, "in (0, 1]")
        for nm, v in (("hold_steps", hold_steps), ("max_steps", max_steps), ("frame_skip", frame_skip)):
            _check(_is_int(v) and v >= 1, nm, v, "an int >= 1")
        _check(hold_steps < max_steps, "hold_steps", hold_steps, f"< max_steps={max_steps}")
        _check(os.path.isfile(xml_path), "xml_path", xml_path, "an existing MJCF file")
        self.action_noise = float(action_noise)
        self.goal_radius = float(goal_radius)
        self.hold_steps = hold_steps
        self.target_speed = float(target_speed)
        self.turn_prob = float(turn_prob)
        self.max_ee_speed = float(max_ee_speed)
        self.max_steps = max_steps
        self.frame_skip = frame_skip
        self.expert_gain = float(expert_gain)

        mj = mujoco.MjModel.from_xml_path(xml_path)
        self.mj_model = mj
        self.mjx_model = mjx.put_model(mj)
        self.dt = float(mj.opt.timestep) * frame_skip  # control period (s)
        # Geometry from the MJCF, so the XML is the one source of truth.
        self.l1 = float(mj.body("link2").pos[0])
        self.l2 = float(mj.site("ee").pos[0])
        self.obstacle = jnp.asarray(mj.site("obstacle").pos[:2], jnp.float32)
        self.obstacle_radius = float(mj.site("obstacle").size[0])
        # Task layout (metres), relative to the obstacle: start below it, target box above it.
        ox, oy = (float(v) for v in mj.site("obstacle").pos[:2])
        self.start = (ox, oy - 0.12)
        self.start_jitter = 0.015
        self.box_lo = jnp.array([ox - 0.14, oy + 0.10], jnp.float32)
        self.box_hi = jnp.array([ox + 0.14, oy + 0.22], jnp.float32)
        far = (float(self.box_hi[1]) ** 2 + max(abs(ox - 0.14), abs(ox + 0.14)) ** 2) ** 0.5
        _check(far < 0.97 * (self.l1 + self.l2), "xml_path", xml_path, "an arm that reaches the target box")
        # Expert detour waypoint offset from the obstacle (x times the side); the detour ends once the
        # EE is within detour_tol below the waypoint's height (straight on from there is clear).
        self.waypoint = (self.obstacle_radius + 0.08, 0.04)
        self.detour_tol = 0.02
        self._frozen = True

    def __setattr__(self, name: str, value: Any) -> None:
        if getattr(self, "_frozen", False):
            raise AttributeError(f"TestbedEnv is immutable; make a new one instead of setting {name!r}")
        object.__setattr__(self, name, value)

    # ---- kinematics (analytic, checked against MuJoCo in the tests) ----
    def fk(self, q: jax.Array) -> jax.Array:
        c1, s1 = jnp.cos(q[0]), jnp.sin(q[0])
        c12, s12 = jnp.cos(q[0] + q[1]), jnp.sin(q[0] + q[1])
        return jnp.stack([self.l1 * c1 + self.l2 * c12, self.l1 * s1 + self.l2 * s12])

    def jacobian(self, q: jax.Array) -> jax.Array:
        s1, c1 = jnp.sin(q[0]), jnp.cos(q[0])
        s12, c12 = jnp.sin(q[0] + q[1]), jnp.cos(q[0] + q[1])
        return jnp.array([[-self.l1 * s1 - self.l2 * s12, -self.l2 * s12],
                          [self.l1 * c1 + self.l2 * c12, self.l2 * c12]])

    def ik(self, p: jax.Array) -> jax.Array:
        """Elbow-positive inverse kinematics for a reachable point p (2,)."""
        r2 = jnp.sum(p ** 2)
        c2 = jnp.clip((r2 - self.l1 ** 2 - self.l2 ** 2) / (2 * self.l1 * self.l2), -1.0, 1.0)
        q2 = jnp.arccos(c2)
        q1 = jnp.arctan2(p[1], p[0]) - jnp.arctan2(self.l2 * jnp.sin(q2), self.l1 + self.l2 * c2)
        return jnp.stack([q1, q2])

    # ---- protocol ----
    def reset(self, key: jax.Array) -> TimeStep:
        k_start, k_tpos, k_tdir, k_side = jax.random.split(key, 4)
        start = jnp.array(self.start, jnp.float32) + jax.random.uniform(
            k_start, (2,), minval=-self.start_jitter, maxval=self.start_jitter)
        data = mjx.make_data(self.mjx_model)
        data = data.replace(qpos=self.ik(start), qvel=jnp.zeros(2))
        target_pos = jax.random.uniform(k_tpos, (2,), minval=self.box_lo, maxval=self.box_hi)
        target_vel = self._heading(k_tdir)
        data = data.replace(mocap_pos=data.mocap_pos.at[0, :2].set(target_pos))
        side = jnp.where(jax.random.bernoulli(k_side), 1.0, -1.0).astype(jnp.float32)
        state = TestbedState(data=data, target_pos=target_pos, target_vel=target_vel,
                             hold=jnp.int32(0), side=side, t=jnp.int32(0),
                             done=jnp.bool_(False), success=jnp.bool_(False))
        return self._timestep(state)

    def step(self, state: TestbedState, action: jax.Array, key: jax.Array) -> TimeStep:
        k_noise, k_turn, k_dir = jax.random.split(key, 3)
        a = jnp.clip(action + self.action_noise * jax.random.normal(k_noise, (2,)), -1.0, 1.0)
        data = state.data
        # Cartesian velocity -> joint velocity servo targets (damped least squares near singularity).
        jac = self.jacobian(data.qpos)
        v_des = a * self.max_ee_speed
        qd_des = jac.T @ jnp.linalg.solve(jac @ jac.T + 1e-4 * jnp.eye(2), v_des)
        data = data.replace(ctrl=qd_des)
        data = jax.lax.fori_loop(0, self.frame_skip, lambda _, d: mjx.step(self.mjx_model, d), data)

        # Target: random turn, then straight motion with elastic bounces off the box.
        turn = jax.random.bernoulli(k_turn, self.turn_prob)
        vel = jnp.where(turn, self._heading(k_dir), state.target_vel)
        pos, vel = self.advance_target(state.target_pos, vel)
        data = data.replace(mocap_pos=data.mocap_pos.at[0, :2].set(pos))

        ee = self.fk(data.qpos)
        inside = jnp.linalg.norm(ee - pos) < self.goal_radius
        hold = jnp.where(inside, state.hold + 1, 0).astype(jnp.int32)
        success = hold >= self.hold_steps
        crashed = jnp.linalg.norm(ee - self.obstacle) < self.obstacle_radius
        t = state.t + 1
        done = success | crashed | (t >= self.max_steps)
        new = TestbedState(data=data, target_pos=pos, target_vel=vel, hold=hold, side=state.side,
                           t=t, done=done, success=success)
        # Sticky end: once done, the whole state is frozen.
        new = jax.tree.map(lambda old, nw: jnp.where(state.done, old, nw), state, new)
        return self._timestep(new)

    # ---- helpers ----
    def _heading(self, key: jax.Array) -> jax.Array:
        ang = jax.random.uniform(key, (), minval=-jnp.pi, maxval=jnp.pi)
        return self.target_speed * jnp.stack([jnp.cos(ang), jnp.sin(ang)])

    def advance_target(self, pos: jax.Array, vel: jax.Array) -> tuple[jax.Array, jax.Array]:
        p = pos + vel * self.dt
        below, above = p < self.box_lo, p > self.box_hi
        p = jnp.where(below, 2 * self.box_lo - p, jnp.where(above, 2 * self.box_hi - p, p))
        vel = jnp.where(below | above, -vel, vel)
        return p, vel

    def observe(self, state: TestbedState) -> jax.Array:
        q, qd = state.data.qpos, state.data.qvel
        ee = self.fk(q)
        ee_vel = self.jacobian(q) @ qd
        return jnp.concatenate([
            ee, ee_vel, state.target_pos, state.target_vel, state.target_pos - ee, q, qd,
            jnp.stack([state.hold / self.hold_steps, state.t / self.max_steps]),
        ]).astype(jnp.float32)

    def _timestep(self, state: TestbedState) -> TimeStep:
        return TimeStep(state=state, obs=self.observe(state), done=state.done,
                        success=state.success, t=state.t)

    def expert_action(self, state: TestbedState, key: jax.Array | None = None) -> jax.Array:
        return expert_action(self, state, key)


# ---------------------------------------------------------------------------------------------
# Scripted expert (pure JAX, unbatched). It reads the observation plus the privileged detour side.
# ---------------------------------------------------------------------------------------------
def expert_law(env: TestbedEnv, ee: jax.Array, target: jax.Array, target_vel: jax.Array,
               side: jax.Array) -> jax.Array:
    """Action (2,) in [-1, 1]. Detour: until the EE has climbed to the obstacle's side waypoint
    (left or right by the episode's coin flip `side`), head for that waypoint; then track the target
    with v = gain * error / dt + target velocity. Speed-limited with the direction kept."""
    wp = env.obstacle + jnp.stack([side * env.waypoint[0], jnp.float32(env.waypoint[1])])
    detour = ee[1] < wp[1] - env.detour_tol
    goal = jnp.where(detour, wp, target)
    goal_vel = jnp.where(detour, 0.0, target_vel)
    v = env.expert_gain * (goal - ee) / env.dt + goal_vel
    a = v / env.max_ee_speed
    # Clip too: newer XLA turns the division into a reciprocal multiply, which can land one ulp above 1.
    return jnp.clip(a / jnp.maximum(1.0, jnp.max(jnp.abs(a))), -1.0, 1.0)


def expert_from_obs(env: TestbedEnv, obs: jax.Array, side: jax.Array) -> jax.Array:
    return expert_law(env, obs[0:2], obs[4:6], obs[6:8], side)


def expert_action(env: TestbedEnv, state: TestbedState, key: jax.Array | None = None) -> jax.Array:
    """The scripted expert's commanded action (before env noise). Deterministic; `key` is unused."""
    del key
    return expert_from_obs(env, env.observe(state), state.side)


def expert_chunk(env: TestbedEnv, obs: jax.Array, side: jax.Array, horizon: int,
                 prefix: jax.Array | None = None) -> jax.Array:
    """(horizon, 2) open-loop plan: the expert law rolled out on a nominal model (EE moves exactly as
    commanded, target goes straight with bounces, no turns). The best a chunk predictor could know.
    With `prefix` (d, 2), the chunk starts with those committed actions and plans the rest from the
    nominal state they lead to: the ideal delay-conditioned chunk (what RTC / ACNet aim at)."""
    if prefix is None:
        prefix = jnp.zeros((0, 2), jnp.float32)
    n_pre = prefix.shape[0]
    prefix = jnp.concatenate([prefix, jnp.zeros((horizon - n_pre, 2), jnp.float32)], axis=0)

    def body(carry, i):
        ee, tp, tv = carry
        a = jnp.where(i < n_pre, prefix[i], expert_law(env, ee, tp, tv, side))
        tp, tv = env.advance_target(tp, tv)
        return (ee + a * env.max_ee_speed * env.dt, tp, tv), a
    _, acts = jax.lax.scan(body, (obs[0:2], obs[4:6], obs[6:8]), jnp.arange(horizon))
    return acts


# ---------------------------------------------------------------------------------------------
# Demonstrations and delay proxies: jitted scans over time, vmapped over episodes, cached per
# (env, sizes) so repeated calls do not recompile.
# ---------------------------------------------------------------------------------------------
def collect_demos(env: TestbedEnv, key: jax.Array, num_episodes: int) -> dict[str, jax.Array]:
    """Expert rollouts: obs (N, T, obs_dim) float32, actions (N, T, 2) (commanded, before env noise),
    valid (N, T) bool (steps taken before the episode ended), success (N,) bool; T = env.max_steps."""
    _check(_is_int(num_episodes) and num_episodes >= 1, "num_episodes", num_episodes, "an int >= 1")
    return _demo_fn(env, num_episodes)(key)


@functools.lru_cache(maxsize=16)
def _demo_fn(env: TestbedEnv, n: int):
    def episode(key):
        k0, ks = jax.random.split(key)
        ts = env.reset(k0)

        def body(ts, k):
            a = expert_action(env, ts.state)
            return env.step(ts.state, a, k), (ts.obs, a, ~ts.done)
        ts, (obs, acts, valid) = jax.lax.scan(body, ts, jax.random.split(ks, env.max_steps))
        return dict(obs=obs, actions=acts, valid=valid, success=ts.success)
    return jax.jit(lambda key: jax.vmap(episode)(jax.random.split(key, n)))


def lagged_expert_success(env: TestbedEnv, key: jax.Array, num_episodes: int, lag: int) -> jax.Array:
    """(N,) bool: success of the expert acting every step on the observation from `lag` steps ago
    (the reset observation until then). The obs-lag delay proxy; lag = 0 is the plain expert."""
    _check(_is_int(lag) and lag >= 0, "lag", lag, "an int >= 0")
    _check(_is_int(num_episodes) and num_episodes >= 1, "num_episodes", num_episodes, "an int >= 1")
    return _lagged_fn(env, num_episodes, lag)(key)


@functools.lru_cache(maxsize=16)
def _lagged_fn(env: TestbedEnv, n: int, lag: int):
    def episode(key):
        k0, ks = jax.random.split(key)
        ts = env.reset(k0)
        hist = jnp.repeat(ts.obs[None], lag + 1, axis=0)  # hist[0] is the stalest

        def body(carry, k):
            ts, hist = carry
            ts = env.step(ts.state, expert_from_obs(env, hist[0], ts.state.side), k)
            return (ts, jnp.concatenate([hist[1:], ts.obs[None]], axis=0)), None
        (ts, _), _ = jax.lax.scan(body, (ts, hist), jax.random.split(ks, env.max_steps))
        return ts.success
    return jax.jit(lambda key: jax.vmap(episode)(jax.random.split(key, n)))


def async_expert_success(env: TestbedEnv, key: jax.Array, num_episodes: int, delay: int,
                         execute: int, horizon: int = 8, conditioned: bool = False) -> jax.Array:
    """(N,) bool: success of asynchronous chunking with the expert's open-loop plans (`expert_chunk`)
    as the chunk policy, as in REFERENCE.md §1: every `execute` steps a chunk is planned from the
    current observation; the previous chunk's next `delay` actions run first, then the new chunk
    from its index `delay`. Naive stitching of a perfect single-mode chunk policy, in effect.
    `conditioned=True` plans each chunk after the committed delay actions (see `expert_chunk`)."""
    ok = (_is_int(delay) and _is_int(execute) and _is_int(horizon) and delay >= 0 and execute >= 1
          and delay <= execute and delay + execute <= horizon)
    _check(ok, "(delay, execute, horizon)", (delay, execute, horizon),
           "ints with 0 <= delay <= execute, execute >= 1, delay + execute <= horizon")
    _check(_is_int(num_episodes) and num_episodes >= 1, "num_episodes", num_episodes, "an int >= 1")
    return _async_fn(env, num_episodes, delay, execute, horizon, bool(conditioned))(key)


@functools.lru_cache(maxsize=16)
def _async_fn(env: TestbedEnv, n: int, delay: int, execute: int, horizon: int, conditioned: bool):
    n_cycles = -(-env.max_steps // execute)

    def episode(key):
        k0, ks = jax.random.split(key)
        ts = env.reset(k0)
        prev = expert_chunk(env, ts.obs, ts.state.side, horizon)  # the first chunk: a plain plan

        def cycle(carry, k):
            ts, prev = carry
            new = expert_chunk(env, ts.obs, ts.state.side, horizon,
                               prefix=prev[:delay] if conditioned else None)
            acts = jnp.concatenate([prev[:delay], new[delay:execute]], axis=0)
            ts, _ = jax.lax.scan(lambda ts, x: (env.step(ts.state, x[0], x[1]), None),
                                 ts, (acts, jax.random.split(k, execute)))
            pad = jnp.repeat(new[-1:], execute, axis=0)  # pad with the last action, never zeros
            return (ts, jnp.concatenate([new[execute:], pad], axis=0)), None
        (ts, _), _ = jax.lax.scan(cycle, (ts, prev), jax.random.split(ks, n_cycles))
        return ts.success
    return jax.jit(lambda key: jax.vmap(episode)(jax.random.split(key, n)))
