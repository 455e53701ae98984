"""Can a Kinetix car drive across the gap to its goal? A CPU check of car_launch's physics, after 22 PPO seeds and an
open-loop search (`open_loop_probe.py`) all failed: the speed the car reaches at its platform's edge against the
speed a jump over the gap needs.

The geometry is read from the level: the chassis (the body the wheel motors turn against), the fixed platform
under it, the goal shape and the fixed platform under that. Each plan backs the car up for k steps (wheels
reversed, for a longer run-up), then drives it at full speed towards the goal, every other dim at 0, the
env's noise off (one deterministic run per k). A point leaving the edge at vx clears a gap g over a drop h if
vx >= g / sqrt(2 h / g_grav); the car's own length lowers that somewhat, so the report also gives how far the
chassis got while still above the goal platform's top.

Then the launch: the wheels forward from step 0 and the other bound motor (car_launch's arm, which carries the
green shape) at full speed one way from step s to the end, for every s up to --max-on, noise off. Each plan
that reaches the goal, and each onset within 2 steps of one, is then run --episodes times under the env's
action noise.

    python -m experiments.gap_probe car_launch --out experiments/results/kinetix/reruns/experts_s60/gap_car_launch.md
"""
from __future__ import annotations

import argparse
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from acnet_jax import atomic_file, pipeline, plots
from envs.kinetix import NUM_MOTORS, NUM_THRUSTERS, KinetixEnv
from experiments.open_loop_probe import bound_dims


def _world_boxes(lv) -> tuple[np.ndarray, np.ndarray]:
    """(x_min, x_max, y_min, y_max) of every polygon in world coordinates, and its inverse mass."""
    pos, rot = np.asarray(lv.polygon.position), np.asarray(lv.polygon.rotation)
    verts, n = np.asarray(lv.polygon.vertices), np.asarray(lv.polygon.n_vertices)
    boxes = []
    for p, r, v, k in zip(pos, rot, verts, n):
        c, s = np.cos(r), np.sin(r)
        w = p + v[:max(int(k), 1)] @ np.array([[c, s], [-s, c]])
        boxes.append((w[:, 0].min(), w[:, 0].max(), w[:, 1].min(), w[:, 1].max()))
    return np.array(boxes), np.asarray(lv.polygon.inverse_mass)


def _platform_under(boxes, inv_mass, active, x, y) -> int:
    """The fixed polygon whose x-span holds x and whose top is the highest below y."""
    ok = active & (inv_mass == 0) & (boxes[:, 0] <= x) & (boxes[:, 1] >= x) & (boxes[:, 3] <= y)
    if not ok.any():
        raise ValueError(f"no fixed platform under ({x:.2f}, {y:.2f})")
    return int(np.argmax(np.where(ok, boxes[:, 3], -np.inf)))


def geometry(env: KinetixEnv) -> dict:
    """Chassis, wheel motor dim, the two platforms, and the gap and drop between them (metres)."""
    lv = env.level
    n_poly = lv.polygon.position.shape[0]
    ja, jb = np.asarray(lv.joint.a_index), np.asarray(lv.joint.b_index)
    wheel = np.asarray(lv.joint.active) & np.asarray(lv.joint.motor_on) & (jb >= n_poly)  # b is a circle
    if not wheel.any():
        raise ValueError(f"{env.name}: no motorised joint turns a circle (a wheel)")
    chassis, motor = int(ja[wheel][0]), int(np.asarray(lv.motor_bindings)[wheel][0])
    roles, active = np.asarray(lv.polygon_shape_roles), np.asarray(lv.polygon.active)
    goals = np.where(active & (roles == 2))[0]
    if len(goals) == 0:
        raise ValueError(f"{env.name}: no goal polygon (role 2)")
    boxes, inv_mass = _world_boxes(lv)
    cx, cy = np.asarray(lv.polygon.position[chassis])
    gx, gy = np.asarray(lv.polygon.position[goals[0]])
    start = _platform_under(boxes, inv_mass, active, cx, cy)
    end = _platform_under(boxes, inv_mass, active, gx, gy)
    if end == start:
        raise ValueError(f"{env.name}: the car and the goal stand on one platform (polygon {start}): no gap to cross")
    right = gx > cx
    edge = boxes[start, 1] if right else boxes[start, 0]
    far = boxes[end, 0] if right else boxes[end, 1]
    return {"chassis": chassis, "motor": motor, "start": start, "end": end, "right": bool(right),
            "edge": float(edge), "far_edge": float(far), "gap": float(abs(far - edge)),
            "drop": float(boxes[start, 3] - boxes[end, 3]), "goal_top": float(boxes[end, 3])}


def make_run(env: KinetixEnv, motor: int, chassis: int, steps: int):
    """(back_steps, sign) -> chassis positions and velocities (steps, 2): the wheel motor at -sign, then +sign."""
    def run(back, sign):
        def body(ts, t):
            a = jnp.zeros(NUM_MOTORS + NUM_THRUSTERS).at[motor].set(jnp.where(t < back, -sign, sign))
            ts = env.step(ts.state, a, jax.random.PRNGKey(0))  # noise is off: the key changes nothing
            return ts, (ts.state.env.polygon.position[chassis], ts.state.env.polygon.velocity[chassis])
        return jax.lax.scan(body, env.reset(jax.random.PRNGKey(0)), jnp.arange(steps))[1]
    return jax.jit(run)


def launch_actions(steps: int, motor: int, fwd: float, arm: int, onset, sign) -> jax.Array:
    """A launch plan's actions (steps, action_dim): the wheels at fwd throughout, the arm at sign from onset."""
    t = jnp.arange(steps)[:, None]
    dims = jnp.arange(NUM_MOTORS + NUM_THRUSTERS)[None, :]
    return jnp.where(dims == motor, fwd, 0.0) + jnp.where((dims == arm) & (t >= onset), sign, 0.0)


def make_launch(env: KinetixEnv, motor: int, fwd: float, arm: int):
    """(onset, arm_sign, key) -> (success, end step) of the launch plan, vmapped over its arguments."""
    def run(onset, sign, key):
        def body(ts, x):
            a, k = x
            return env.step(ts.state, a, k), None
        acts = launch_actions(env.max_steps, motor, fwd, arm, onset, sign)
        ts = jax.lax.scan(body, env.reset(key), (acts, jax.random.split(key, env.max_steps)))[0]
        return ts.state.success, ts.state.t
    return jax.jit(jax.vmap(run))


def crossing(geo: dict, pos: np.ndarray, vel: np.ndarray) -> dict:
    """Where a run's chassis left the platform, at what speed, and how far it got above the goal's top."""
    ahead = (pos[:, 0] - geo["edge"]) * (1 if geo["right"] else -1)  # signed distance past the edge
    high = pos[:, 1] > geo["goal_top"]
    reach = float(max(ahead[high].max(), 0.0)) if high.any() else 0.0
    past = np.where(ahead > 0)[0]
    if len(past) == 0:
        return {"t": None, "vx": None, "reach": reach}
    return {"t": int(past[0]), "vx": float(abs(vel[past[0], 0])), "reach": reach}


NEAR = 2  # the launch's noisy rates cover each noise-off hit and the onsets this close to it


def launch(args, env: KinetixEnv, geo: dict, fwd: float) -> tuple[list[str], tuple | None]:
    """The launch section: which arm onsets reach the goal with the noise off, and how often under the noise;
    and the first plan that reached it, (arm dim, sign, onset), or None."""
    arms = [d for d in bound_dims(env)[0] if d != geo["motor"]]
    if not arms:
        return ["No other bound motor: no launch plans."], None
    arm, onsets = arms[0], np.arange(args.max_on + 1)
    quiet = make_launch(env, geo["motor"], fwd, arm)
    noisy = make_launch(KinetixEnv(args.level, max_steps=args.steps), geo["motor"], fwd, arm)
    lines = [f"## Launch: wheels {fwd:+.0f} throughout, the arm (motor dim {arm}) at +-1 from step s = 0.."
             f"{args.max_on}",
             "", "| arm | s reaching the goal, noise off (end step) | success under the env's noise, "
             f"{args.episodes} episodes (those s and the onsets within {NEAR} of them) |", "|---|---|---|"]
    first = None
    for sign in (-1.0, 1.0):
        ok, end = map(np.asarray, quiet(jnp.asarray(onsets), jnp.full(len(onsets), sign),
                                        jax.random.split(jax.random.PRNGKey(0), len(onsets))))
        hits = [int(s) for s in onsets[ok]]
        if first is None and hits:
            first = (arm, sign, hits[0])
        rates = []
        near = sorted({n for h in hits for n in range(h - NEAR, h + NEAR + 1) if 0 <= n <= args.max_on})
        for s in near:  # the hits and their neighbours: how sharp the timing is once the noise is on
            succ, _ = noisy(jnp.full(args.episodes, s), jnp.full(args.episodes, sign),
                            jax.random.split(jax.random.PRNGKey(s), args.episodes))
            rates.append(f"s = {s}: {float(np.mean(succ)):.3f}")
        lines.append(f"| {sign:+.0f} | {', '.join(f'{s} ({int(e)})' for s, e in zip(hits, end[ok])) or 'none'} | "
                     f"{'; '.join(rates)} |")
        print(f"[gap] launch, arm {sign:+.0f}: {len(hits)} of {len(onsets)} onsets reach the goal", flush=True)
    return lines, first


def draw(env: KinetixEnv, motor: int, fwd: float, plan: tuple, path, n: int = 8) -> None:
    """n pictures of the launch plan's noise-off episode, evenly spaced from the start to its end step."""
    arm, sign, onset = plan
    acts = launch_actions(env.max_steps, motor, fwd, arm, onset, sign)
    ts0 = env.reset(jax.random.PRNGKey(0))

    def body(ts, a):
        nt = env.step(ts.state, a, jax.random.PRNGKey(0))
        return nt, nt.state
    last, states = jax.jit(lambda a: jax.lax.scan(body, ts0, a))(acts)
    end = int(last.t)
    steps = sorted({int(x) for x in np.linspace(0, end, n).round()})
    frames = [env.render(ts0.state if k == 0 else jax.tree.map(lambda x: x[k - 1], states)) for k in steps]
    caps = [f"t = {k}" + (" (goal)" if k == end and bool(last.success) else "") for k in steps]
    plots.filmstrip(frames, caps, path, f"{env.name}: wheels {fwd:+.0f}, arm {sign:+.0f} from step {onset}, noise off")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("level")
    ap.add_argument("--steps", type=int, default=256, help="steps per run (the level's max_steps by default)")
    ap.add_argument("--max-back", type=int, default=16, help="run-ups of 0, 2, ..., max-back steps reversed")
    ap.add_argument("--max-on", type=int, default=40, help="launch plans: the arm from step 0, 1, ..., max-on")
    ap.add_argument("--episodes", type=int, default=256, help="noisy episodes per plan that reaches the goal")
    ap.add_argument("--frames", help="also a PNG of the first launch plan that reaches the goal (8 pictures)")
    ap.add_argument("--out", required=True, help="markdown report")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.max_back < 0 or args.max_on < 0 or args.episodes < 1:
        raise SystemExit(f"--steps {args.steps} and --episodes {args.episodes} must be >= 1, --max-back "
                         f"{args.max_back} and --max-on {args.max_on} >= 0")
    env, t0 = KinetixEnv(args.level, action_noise=0.0, max_steps=args.steps), time.perf_counter()
    geo = geometry(env)
    run = make_run(env, geo["motor"], geo["chassis"], args.steps)
    # forward = the wheel sign that moves the chassis towards the goal
    x0 = float(env.level.polygon.position[geo["chassis"], 0])
    moved = {s: float(run(0, s)[0][10, 0]) - x0 for s in (1.0, -1.0)}
    fwd = max(moved, key=lambda s: moved[s] if geo["right"] else -moved[s])
    need = geo["gap"] / np.sqrt(2 * geo["drop"] / 9.81) if geo["drop"] > 0 else float("inf")
    dt = env.static_params.frame_skip / 60  # Kinetix steps its physics at 60 Hz
    lines = [f"# Driving across {args.level}'s gap", "",
             f"`python -m experiments.gap_probe {' '.join(sys.argv[1:] if argv is None else argv)}`; "
             f"{pipeline.provenance_text()}.", "",
             f"From the level: the chassis is polygon {geo['chassis']}, its wheels on motor dim {geo['motor']}; its "
             f"platform (polygon {geo['start']}) ends at x = {geo['edge']:.2f}, the goal's platform (polygon "
             f"{geo['end']}) starts at x = {geo['far_edge']:.2f}: a gap of {geo['gap']:.2f} m over a drop of "
             f"{geo['drop']:.2f} m. A point clears it from vx >= {need:.2f} m/s. Forward is wheel action "
             f"{fwd:+.0f}; one step is {dt:.4f} s; noise off; {args.steps} steps per run.", "",
             "| run-up (steps reversed) | leaves the edge at step | vx there (m/s) | reach past the edge above the "
             "goal's top (m) | lands (reach >= gap) |", "|---|---|---|---|---|"]
    best = 0.0
    for back in range(0, args.max_back + 1, 2):
        pos, vel = map(np.asarray, run(back, fwd))
        c = crossing(geo, pos, vel)
        best = max(best, c["vx"] or 0.0)
        t_edge = "never" if c["t"] is None else c["t"]
        vx = "" if c["vx"] is None else f"{c['vx']:.2f}"
        lines.append(f"| {back} | {t_edge} | {vx} | {c['reach']:.2f} | {c['reach'] >= geo['gap']} |")
    lines += ["", f"Fastest at the edge: {best:.2f} m/s, against {need:.2f} m/s for a point to clear the gap. "
              "\"never\": the car did not leave the platform towards the goal (a long run-up can leave it stuck "
              "on, or fallen off, the platform's back end).", ""]
    print(f"[gap] drive: fastest at the edge {best:.2f} m/s, a point needs {need:.2f}", flush=True)
    launch_lines, first = launch(args, env, geo, fwd)
    lines += launch_lines
    if args.frames and first:  # before the report, so a failed render leaves neither file
        draw(env, geo["motor"], fwd, first, args.frames)
        lines += ["", f"The first of them, pictured: `{args.frames}`."]
    lines += ["", f"{time.perf_counter() - t0:.0f} s in all."]
    atomic_file.write_text(args.out, "\n".join(lines) + "\n")
    print(f"[gap] wrote {args.out}")


if __name__ == "__main__":
    main()
