"""Car-like camera trajectories that drive like KITTI's: speed 0..60 km/h, turns both ways, bends, few stops.

A simple vehicle model integrated at 100 Hz: a driver plans manoeuvres (cruise along straights and
bends, turn at an intersection, now and then stop), switching between driving styles within a drive,
a jerk-limited speed controller follows the target speed, and the yaw rate is the speed times a
curvature (so a stopped car cannot turn), limited to `MAX_YAW_RATE` and a lateral acceleration. The
vehicle turns about its rear axle; the camera sits `CAMERA_AHEAD` m in front of it, pitched down by a
per-drive angle, as KITTI's is (the figures of `pipeline.evaluation.driving`, which
`benchmarks/world_motion.py` sets beside KITTI's ground truth). Pitch follows the longitudinal
acceleration (nose dips when braking), roll the lateral one, plus road-induced shake and bounce.
World frame: the first camera (KITTI: pose 0 = identity), x right, y down, z forward; the road is the
plane y = CAMERA_HEIGHT.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.geometry import euler_zyx_to_matrix

CAMERA_HEIGHT = 1.65  # metres above the road
CAMERA_AHEAD = 0.6  # metres from the rear axle (the point the car turns about) forward to the camera
CAMERA_PITCH_DEG = (0.6, 1.4)  # the camera's downward pitch to the road, drawn per drive (KITTI: about 1 deg)
MAX_SPEED = 60.0 / 3.6  # m/s
MAX_YAW_RATE = np.deg2rad(40.0)  # rad/s
MAX_LATERAL_ACCEL = 4.0  # m/s^2
MIN_TURN_RADIUS = 6.0  # m
YAW_ACCEL = np.deg2rad(40.0)  # rad/s^2
SIM_RATE = 100  # integration steps per second
STYLE_SWITCH = 0.3  # chance that the next manoeuvre is driven in another style
MAX_WITHOUT_TURN = 3  # manoeuvres (about 25 s) after which the next one is a turn: intersections come

# Driving styles: cruise speeds (km/h) and how often a manoeuvre is a stop or a turn; a drive starts
# in style k % len(STYLES) (k its sequence number) and switches style now and then.
STYLES = (
    {"cruise": (18, 38), "stop": 0.08, "turn": 0.40},  # narrow town streets
    {"cruise": (28, 50), "stop": 0.03, "turn": 0.25},  # arterial road
    {"cruise": (22, 45), "stop": 0.06, "turn": 0.35},  # urban
    {"cruise": (35, 55), "stop": 0.02, "turn": 0.20},  # fast suburban road
)


@dataclass(frozen=True)
class Trajectory:
    """Camera poses at the frame rate plus the dense vehicle path the world is built along.

    poses: (N, 4, 4) camera-to-world in the road's frame (the road is the plane y = CAMERA_HEIGHT): pose 0
    at (0, 0, CAMERA_AHEAD), heading along z, pitched down by the drive's mount angle (the pose file
    `render_sequence` writes is in the first camera's frame instead, KITTI's convention). speed: (N,) m/s.
    yaw_rate: (N,) rad/s. path_xz: (M, 2) dense ground positions (x, z) of the rear axle, which the road
    follows, M = (N - 1) * SIM_RATE / fps + 1.
    """

    poses: np.ndarray
    speed: np.ndarray
    yaw_rate: np.ndarray
    path_xz: np.ndarray


def _plan(rng: np.random.Generator, style: int, duration: float) -> list[dict]:
    """A list of manoeuvres covering at least `duration` seconds, starting in driving style `style`.
    Turns go either way, the next one more often the other way (so that a short drive turns both
    ways); cruises follow straights, gentle curves and bends of 25-80 m radius."""
    plan, total, sign, since_turn = [], 0.0, rng.choice([-1.0, 1.0]), 0
    while total < duration + 5.0:
        if rng.random() < STYLE_SWITCH:
            style = int(rng.integers(len(STYLES)))
        current = STYLES[style % len(STYLES)]
        r, intersection = rng.random(), since_turn >= MAX_WITHOUT_TURN
        since_turn += 1
        if r < current["stop"] and not intersection:
            plan.append({"kind": "stop", "wait": rng.uniform(0.3, 1.5), "decel": rng.uniform(1.5, 3.5)})
            total += 5.0
        elif r < current["stop"] + current["turn"] or intersection:
            sign, since_turn = (-sign if rng.random() < 0.7 else sign), 0
            plan.append({"kind": "turn", "speed": rng.uniform(12.0, 26.0) / 3.6,
                         "angle": np.deg2rad(rng.uniform(45.0, 100.0)) * sign, "decel": rng.uniform(1.5, 3.0)})
            total += 7.0
        else:
            hold = rng.uniform(2.0, 6.0)
            bend = rng.random()
            radius = rng.uniform(25.0, 80.0) if bend < 0.35 else rng.uniform(100.0, 400.0) if bend < 0.7 else math.inf
            plan.append({"kind": "cruise", "speed": rng.uniform(*current["cruise"]) / 3.6, "hold": hold,
                         "curvature": rng.choice([-1.0, 1.0]) / radius, "accel": rng.uniform(1.0, 2.5)})
            total += hold + 3.0
    return plan


def _clip(value: float, low: float, high: float) -> float:
    return min(max(value, low), high)


def _smooth_noise(rng: np.random.Generator, t: np.ndarray, amplitude: float, freqs: tuple) -> np.ndarray:
    """Sum of sines with random frequencies in `freqs` (Hz), zero at t = 0."""
    out = np.zeros_like(t)
    for _ in range(3):
        out += np.sin(2 * np.pi * rng.uniform(*freqs) * t) * rng.uniform(0.3, 1.0)
    return amplitude * out / 3.0


def generate_trajectory(frames: int, rng: np.random.Generator, style: int = 0, fps: float = 10.0,
                        mirrored: bool = False) -> Trajectory:
    """Simulate a drive of `frames` frames at `fps` with driving style `style` (index into STYLES).

    mirrored: every bend and turn the other way (the same draws: the same speeds, stops and shake), so
    the path is the unmirrored one's reflected in x. The world is built along the path, so the car still
    keeps to the right of its road: a drive mirrored, not a camera image (`dataset.turn_balanced`)."""
    handed = -1.0 if mirrored else 1.0
    steps_per_frame = int(round(SIM_RATE / fps))
    n = (frames - 1) * steps_per_frame + 1
    dt = 1.0 / SIM_RATE
    plan = _plan(rng, style, n * dt)
    v = rng.uniform(*STYLES[style % len(STYLES)]["cruise"]) / 3.6
    accel, yaw_rate, heading, x, z = 0.0, 0.0, 0.0, 0.0, 0.0
    speed = np.empty(n)
    omega = np.empty(n)
    acc = np.empty(n)
    xs, zs, psi = np.empty(n), np.empty(n), np.empty(n)
    step_plan, phase_time, turned = 0, 0.0, 0.0
    jerk = 4.0  # m/s^3
    for k in range(n):
        speed[k], omega[k], acc[k], xs[k], zs[k], psi[k] = v, yaw_rate, accel, x, z, heading
        m = plan[step_plan]
        kind = m["kind"]
        target_v, curvature, done = v, 0.0, False
        if kind == "cruise":
            target_v, curvature = m["speed"], m["curvature"]
            a_lim = (m["accel"], 2.5)
            if abs(v - target_v) < 0.3:
                phase_time += dt
            done = phase_time > m["hold"]
        elif kind == "stop":  # aim below zero: the car halts in finite time instead of creeping to a stop
            target_v, a_lim = -1.0, (2.0, m["decel"])
            if v < 1e-3:
                phase_time += dt
            done = phase_time > m["wait"]
        else:  # turn: slow down, then turn at up to MAX_YAW_RATE, then hand over
            target_v, a_lim = m["speed"], (1.5, m["decel"])
            if v < target_v + 0.5:
                remaining = abs(m["angle"]) - turned
                # Ease out: stop turning in time for the yaw rate to ramp down.
                ramp = yaw_rate**2 / (2 * YAW_ACCEL)
                if remaining > ramp:
                    curvature = math.copysign(1.0 / MIN_TURN_RADIUS, m["angle"])
                done = remaining <= 0.0 or (remaining <= ramp and abs(yaw_rate) < 1e-3)
        # Jerk-limited speed controller.
        a_cmd = _clip(1.2 * (target_v - v), -a_lim[1], a_lim[0])
        accel += _clip(a_cmd - accel, -jerk * dt, jerk * dt)
        v = _clip(v + accel * dt, 0.0, MAX_SPEED)
        if v == 0.0 or v == MAX_SPEED:
            accel = min(accel, 0.0) if v == MAX_SPEED else max(accel, 0.0)
        # Yaw rate = speed x curvature, limited in rate, lateral acceleration and magnitude.
        limit = min(MAX_YAW_RATE, MAX_LATERAL_ACCEL / max(v, 1e-6), v / MIN_TURN_RADIUS)
        target_w = _clip(handed * v * curvature, -limit, limit)
        yaw_rate += _clip(target_w - yaw_rate, -YAW_ACCEL * dt, YAW_ACCEL * dt)
        yaw_rate = _clip(yaw_rate, -limit, limit)
        heading += yaw_rate * dt
        if kind == "turn":
            turned += abs(yaw_rate) * dt
        x += v * math.sin(heading) * dt
        z += v * math.cos(heading) * dt
        if done and step_plan + 1 < len(plan):
            step_plan, phase_time, turned = step_plan + 1, 0.0, 0.0
    # The camera rides CAMERA_AHEAD in front of the axle, pitched down by `mount` (its own drive's angle),
    # shaken by the road: pitch follows the braking, roll the cornering, plus road noise and bounce.
    t = np.arange(n) * dt
    mount = -np.deg2rad(rng.uniform(*CAMERA_PITCH_DEG))
    pitch = mount + 0.006 * acc + _smooth_noise(rng, t, np.deg2rad(0.55), (0.8, 3.0))
    roll = -0.004 * speed * omega + _smooth_noise(rng, t, np.deg2rad(0.45), (0.8, 3.0))
    bounce = _smooth_noise(rng, t, 0.01, (0.8, 2.5))
    keep = slice(0, n, steps_per_frame)
    zero = np.zeros(frames)
    # R = Ry(heading) Rx(pitch) Rz(roll): heading about the down axis, pitch about x, roll about z.
    rot = (euler_zyx_to_matrix(np.stack([zero, psi[keep], zero], -1))
           @ euler_zyx_to_matrix(np.stack([zero, zero, pitch[keep]], -1))
           @ euler_zyx_to_matrix(np.stack([roll[keep], zero, zero], -1)))
    poses = np.zeros((frames, 4, 4))
    poses[:, :3, :3] = rot
    poses[:, 0, 3] = xs[keep] + CAMERA_AHEAD * np.sin(psi[keep])
    poses[:, 1, 3] = -bounce[keep]
    poses[:, 2, 3] = zs[keep] + CAMERA_AHEAD * np.cos(psi[keep])
    poses[:, 3, 3] = 1.0
    return Trajectory(poses=poses, speed=speed[keep], yaw_rate=omega[keep], path_xz=np.stack([xs, zs], -1))
