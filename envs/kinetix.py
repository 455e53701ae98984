"""Kinetix (kinetix-env 3.0.2) levels behind the `envs.base` protocol, RTC benchmark settings.

One fixed level per env: `reset` ignores its key and returns that level; the only randomness is the
action noise N(0, sigma^2) added *before* clipping (motors to [-1, 1], thrusters to [0, 1]).
Observation: Kinetix symbolic-flat (679-d for size-L levels). Action: 6-d continuous
(4 motor bindings, 2 thruster bindings). Static params: size L (12 polygons, 4 circles, 6 joints,
2 thrusters), frame skip 2 -- the shipped `l/` levels store exactly these. Smaller (s/m) user levels
are padded up to L, so every level has the same obs/action shapes.

Episode end (never auto-reset): the first nonzero sparse reward (Kinetix's own episode end: goal
touched = +1, a "bad" shape touched = -1), a NaN in the physics state, or `max_steps` steps.
success = Kinetix's `GoalR` at that end (the goal-contact flag of the first terminating physics
sub-step), so the dense shaping term can never fake a success. After the end the state is frozen.

Several levels, one compile: every level shares the static params (size L) and the env params (the
shipped levels store identical ones), so a level is plain data, the Kinetix `EnvState` pytree in
`env.level`. `stack_levels(envs)` stacks them; `env.with_level(level)` is the same env on another
(possibly traced) level, so `jax.vmap(lambda lv, k: f(env.with_level(lv), k))` runs one program over
all levels.

PPO needs a reward, which the base protocol does not carry: `env.reward(timestep)` returns the
Kinetix reward (sparse +-1 plus 0.1 * decrease of goal distance) of the step that produced it, 0 after
the end. Kinetix has no Cartesian action, so `translational_dims` = the first two motor dims (jerk is
then measured on motor commands).
"""
from __future__ import annotations

import copy
import glob
import os

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

import kinetix
from kinetix.environment import ActionType, EnvParams, ObservationType, make_kinetix_env
from kinetix.environment.env_state import EnvState
from kinetix.environment.utils import static_env_params_from_size
from kinetix.render.renderer_pixels import make_render_pixels
from kinetix.util.saving import expand_env_state, load_from_json_file

from envs.base import TimeStep


class _ClipCompatNumpy:
    """jax.numpy with a `clip` that still takes a_min/a_max.

    jax2d 1.0.1 (pinned by kinetix-env 3.0.2) calls jnp.clip(x, a_min=..., a_max=...); those names are
    deprecated in JAX 0.9 and removed in later releases (>= 0.10), e.g. the GPU machine's 0.11.2.
    Giving jax2d's modules this namespace keeps one code path on every JAX version.
    """

    def __getattr__(self, name):
        return getattr(jnp, name)

    @staticmethod
    def clip(x, min=None, max=None, *, a_min=None, a_max=None):
        return jnp.clip(x, a_min if min is None else min, a_max if max is None else max)


def _patch_jax2d():
    import jax2d.collision
    import jax2d.engine

    for mod in (jax2d.engine, jax2d.collision):
        if not isinstance(mod.jnp, _ClipCompatNumpy):
            mod.jnp = _ClipCompatNumpy()


_patch_jax2d()

LEVEL_DIR = os.path.join(os.path.dirname(kinetix.__file__), "levels", "l")

# The eight RTC benchmark levels kinetix-env ships (file names in kinetix/levels/l/).
SHIPPED_LEVELS = (
    "grasp_easy",
    "hard_lunar_lander",
    "mjc_half_cheetah",
    "mjc_swimmer",
    "mjc_walker",
    "h17_unicycle",
    "chain_lander",
    "car_launch",
)

# Stand-ins for the four RTC levels not shipped (catapult, cartpole_thrust, catcher_v3, trampoline): shipped L
# handmade levels with the closest mechanic, chosen by the screen (`kinetix --screen-substitutes`, session 10,
# experiments/results/kinetix/groups/kinetix_g2/screen/substitutes.json; tests/test_kinetix.py checks the two
# agree): the best solve of 2 PPO seeds x 512 episodes among SUBSTITUTE_CANDIDATES. No catapult-like or
# cartpole-like candidate reached 0.5, so two of the four are flagged in the results, not dropped.
SUBSTITUTE_LEVELS = (
    "h0_angrybirds",         # catapult (.29): a motor arm flings a ball to knock the target off its stand
    "hard_cartpole_wheels",  # cartpole_thrust (.00): balance a pole on a wheeled cart
    "hard_pinball",          # catcher_v3 (1.00): intercept a falling ball with actuated paddles
    "h14_simple_thruster",   # trampoline (1.00): thrust a body to a goal
)

# What `kinetix --screen-substitutes` (experiments/gpu/kinetix_group.sh substitutes) trains experts for and
# chooses from (acnet_jax.kinetix_stages.choose_substitutes: the best solved per level, ties to the earlier,
# more alike one). Best solve in the session-10 screen: car_swing_around .00, h0_angrybirds .29,
# hard_cartpole_wheels .00, h15_swing_up .00, hard_pinball 1.00, h14_simple_thruster 1.00. Screened earlier and
# dropped, solve .00-.01: lever_puzzle, h4_cartpole, h16_thruster_goal (session 7); hard_cartpole_thrust and
# h5_flappy_bird (session 2).
SUBSTITUTE_CANDIDATES = {
    "catapult": ("car_swing_around", "h0_angrybirds"),           # motor arms that fling
    "cartpole_thrust": ("hard_cartpole_wheels", "h15_swing_up"),  # balance a pole on a cart
    "catcher_v3": ("hard_pinball",),                              # paddles meet a ball
    "trampoline": ("h14_simple_thruster",),                       # thrust a body upward to a goal
}

NUM_MOTORS = 4
NUM_THRUSTERS = 2


def available_levels() -> list[str]:
    return sorted(os.path.splitext(os.path.basename(p))[0] for p in glob.glob(os.path.join(LEVEL_DIR, "*.json")))


def _level_path(level: str) -> str:
    if level.endswith(".json") or os.sep in level:
        if not os.path.isfile(level):
            raise ValueError(f"Kinetix level file {level!r} does not exist; shipped levels: {available_levels()}")
        return os.path.abspath(level)
    path = os.path.join(LEVEL_DIR, level + ".json")
    if not os.path.isfile(path):
        raise ValueError(f"unknown Kinetix level {level!r}; shipped levels: {available_levels()}")
    return path


@struct.dataclass
class KinetixState:
    env: EnvState       # Kinetix physics state
    obs: jax.Array      # (679,) last observation (kept so a frozen state returns the same obs)
    reward: jax.Array   # () float32: reward of the step that produced this state
    done: jax.Array     # () bool
    success: jax.Array  # () bool
    t: jax.Array        # () int32


def _nan_in(env_state: EnvState, obs: jax.Array) -> jax.Array:
    # A physics blow-up reaches body positions/velocities (and so the obs) within the step; checking these
    # few arrays instead of the whole state keeps the wrapper's overhead small.
    parts = [obs, env_state.polygon.position, env_state.polygon.velocity,
             env_state.circle.position, env_state.circle.velocity]
    return jnp.any(jnp.stack([jnp.isnan(x).any() for x in parts]))


class KinetixEnv:
    def __init__(self, level: str, action_noise: float = 0.1, max_steps: int = 256):
        if not (isinstance(action_noise, (int, float)) and action_noise >= 0):
            raise ValueError(f"action_noise must be a number >= 0, got {action_noise!r}")
        if not (isinstance(max_steps, int) and max_steps >= 1):
            raise ValueError(f"max_steps must be an int >= 1, got {max_steps!r}")
        path = _level_path(level)
        static = static_env_params_from_size("l")  # frame_skip 2, 4 motor + 2 thruster bindings
        sizes = ("num_polygons", "num_circles", "num_joints", "num_thrusters")
        self.name = os.path.splitext(os.path.basename(path))[0]
        self.path = path
        self.action_noise = float(action_noise)
        self.max_steps = max_steps
        self.action_dim = NUM_MOTORS + NUM_THRUSTERS
        self.translational_dims = (0, 1)
        self.static_params = static
        # Built on the host, then moved once: kinetix's JSON import is ~11k tiny eager ops a level, a kernel
        # launch each on a GPU (the 12 levels' start took ~80 s on an H200, estimated, against ~31 s on 2 CPU
        # cores; session 70; built so, 41.1 s measured on an H100, session 71).
        with jax.default_device(jax.devices("cpu")[0]):
            state, level_static, level_params = load_from_json_file(path)
            if any(getattr(level_static, k) > getattr(static, k) for k in sizes):
                raise ValueError(f"Kinetix level {level!r} is larger than size L: {level_static}")
            if any(getattr(level_static, k) != getattr(static, k) for k in sizes):
                state = expand_env_state(state, static)  # pad s/m levels to L shapes
            # Kinetix's own time-out is disabled (set past ours) so `t >= max_steps` is the only one.
            self.env_params = level_params.replace(max_timesteps=max_steps + 1)
            self._env = make_kinetix_env(ActionType.CONTINUOUS, ObservationType.SYMBOLIC_FLAT, None,
                                         self.env_params, static, auto_reset=False)
            level0 = state.replace(timestep=jnp.asarray(0, jnp.int32))
            reset_obs = jax.jit(self._env.get_obs)(level0)
        # to the default device, uncommitted as if made there (device_put(x) would leave x on the CPU)
        self._level, self._reset_obs = jax.tree.map(jnp.asarray, jax.device_get((level0, reset_obs)))
        self.obs_dim = int(self._reset_obs.shape[0])
        self._lo = jnp.array([-1.0] * NUM_MOTORS + [0.0] * NUM_THRUSTERS, jnp.float32)
        self._hi = jnp.ones((self.action_dim,), jnp.float32)
        self._render = None  # the pixel renderer, jitted on render's first call

    def __repr__(self):
        return f"KinetixEnv({self.name!r}, action_noise={self.action_noise}, max_steps={self.max_steps})"

    @property
    def level(self) -> EnvState:
        """This env's level as data (the Kinetix physics state at t = 0)."""
        return self._level

    def with_level(self, level: EnvState) -> "KinetixEnv":
        """This env (static/env params, noise, time limit) on another level; `level` may be a tracer.

        The copy keeps this env's name; reset returns `level` and its observation.
        """
        env = copy.copy(self)
        env._level = level
        env._reset_obs = self._env.get_obs(level)
        return env

    def process_action(self, action: jax.Array, key: jax.Array) -> jax.Array:
        """Noise first, then clip to the Kinetix bounds (what the physics actually receives)."""
        noisy = action.astype(jnp.float32) + self.action_noise * jax.random.normal(key, (self.action_dim,))
        return jnp.clip(noisy, self._lo, self._hi)

    def reset(self, key: jax.Array) -> TimeStep:
        del key  # fixed level: all randomness is in the action noise
        f, z = jnp.asarray(False), jnp.asarray(0, jnp.int32)
        st = KinetixState(self._level, self._reset_obs, jnp.asarray(0.0, jnp.float32), f, f, z)
        return TimeStep(state=st, obs=st.obs, done=f, success=f, t=z)

    def step(self, state: KinetixState, action: jax.Array, key: jax.Array) -> TimeStep:
        a = self.process_action(action, key)
        obs, env_state, reward, k_done, info = self._env.step_env(key, state.env, a, self.env_params)
        # Kinetix's done = a nonzero sparse reward in some sub-step, or NaN (its time-out is disabled above);
        # only GoalR (goal contact at the first terminating sub-step) is a success.
        nan = _nan_in(env_state, obs) | jnp.isnan(reward)
        t = state.t + 1
        done = k_done | nan | (t >= self.max_steps)
        success = info["GoalR"] & ~nan
        # After done freeze everything; on NaN keep the last finite physics state and obs (one select pass).
        keep = state.done | nan
        out = KinetixState(
            env=jax.tree.map(lambda o, n: jnp.where(keep, o, n), state.env, env_state),
            obs=jnp.where(keep, state.obs, obs),
            reward=jnp.where(keep, 0.0, reward).astype(jnp.float32),
            done=state.done | done,
            success=jnp.where(state.done, state.success, success),
            t=jnp.where(state.done, state.t, t),
        )
        return TimeStep(state=out, obs=out.obs, done=out.done, success=out.success, t=out.t)

    def reward(self, ts: TimeStep) -> jax.Array:
        return ts.state.reward

    def render(self, state: KinetixState) -> np.ndarray:
        """One picture (H, W, 3) uint8 of a state, top up, for figures (kinetix-env's pixel renderer, compiled
        once per env on first use; not meant for rollouts)."""
        if self._render is None:
            self._render = jax.jit(make_render_pixels(self.env_params, self.static_params))
        img = np.asarray(self._render(state.env))  # (W, H, 3), y up
        return np.flipud(np.transpose(img, (1, 0, 2))).round().clip(0, 255).astype(np.uint8)


def stack_levels(envs) -> EnvState:
    """Stack the levels of several KinetixEnvs (leading axis = level) for `with_level` under vmap.

    Only levels are data: the envs must agree on everything else (env params, noise, time limit).
    """
    envs = list(envs)
    if not envs:
        raise ValueError("stack_levels needs at least one KinetixEnv, got none")
    ref = envs[0]
    for e in envs[1:]:
        for attr in ("max_steps", "action_noise", "static_params", "env_params"):
            if getattr(e, attr) != getattr(ref, attr):
                raise ValueError(f"level {e.name!r} has {attr}={getattr(e, attr)!r}, unlike "
                                 f"{ref.name!r} ({getattr(ref, attr)!r}): cannot share one program")
    return jax.tree.map(lambda *xs: jnp.stack(xs), *[e.level for e in envs])
