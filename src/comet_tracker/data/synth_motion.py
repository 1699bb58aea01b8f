"""How generated objects move: smoothed noise and ramps over time, per-class motion limits, and the
simulated ground paths of targets and distractors (metres, frame by frame), for :mod:`.synth_plan`.

Every function draws from the generator it is given, in a fixed order that does not depend on the
simulated values, so a path is a pure function of the generator's state.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

__all__ = ["MOTION", "LANE_M", "smooth", "smooth_noise", "smoothstep", "simulate_path", "headings_from_path"]

# Motion per class: speed range (m/s), acceleration (m/s^2), heading noise (deg/s), turn events
# (degrees, seconds), and whether heading can only change while moving (vehicles, boats).
MOTION = {
    "car": dict(speed=(3.0, 17.0), accel=2.5, wander=2.0, turn=(45.0, 100.0), turn_s=(2.0, 4.0), rolling=True),
    "truck": dict(speed=(3.0, 14.0), accel=1.2, wander=1.5, turn=(40.0, 95.0), turn_s=(3.0, 5.0), rolling=True),
    "bus": dict(speed=(3.0, 12.0), accel=1.2, wander=1.5, turn=(40.0, 95.0), turn_s=(3.0, 5.0), rolling=True),
    "person": dict(speed=(0.6, 2.0), accel=1.0, wander=12.0, turn=(30.0, 150.0), turn_s=(0.5, 2.0), rolling=False),
    "boat": dict(speed=(2.0, 12.0), accel=0.8, wander=2.5, turn=(20.0, 120.0), turn_s=(3.0, 8.0), rolling=True),
    "wakeboarder": dict(speed=(6.0, 12.0), accel=0.8, wander=2.0, turn=(20.0, 90.0), turn_s=(3.0, 8.0), rolling=True),
}
LANE_M = 3.5  # lane width (m): convoys and crossing traffic keep to lanes


def smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along axis 0 with edge replication (sigma in samples)."""
    if sigma <= 0.3 or len(x) < 3:
        return x
    r = int(3 * sigma) + 1
    t = np.arange(-r, r + 1)
    k = np.exp(-0.5 * (t / sigma) ** 2)
    k /= k.sum()
    pad = [(r, r)] + [(0, 0)] * (x.ndim - 1)
    xp = np.pad(x, pad, mode="edge")
    if x.ndim == 1:
        return np.convolve(xp, k, mode="valid")
    return np.stack([np.convolve(xp[:, i], k, mode="valid") for i in range(x.shape[1])], axis=1)


def smooth_noise(rng: np.random.Generator, shape: int | tuple[int, ...], sigma: float) -> np.ndarray:
    """Stationary Gaussian-smoothed noise of unit standard deviation along axis 0 (sigma in samples).

    Drawn longer than needed and cut, so the ends are as random as the middle (edge padding would
    let one end sample dominate a wide kernel and turn the noise into a drift).
    """
    shape = (shape,) if isinstance(shape, int) else tuple(shape)
    if sigma <= 0.3:
        return rng.standard_normal(shape)
    r = int(3 * sigma) + 1
    t = np.arange(-r, r + 1)
    k = np.exp(-0.5 * (t / sigma) ** 2)
    k /= math.sqrt(float((k**2).sum()))
    raw = rng.standard_normal((shape[0] + 2 * r,) + shape[1:])
    if raw.ndim == 1:
        return np.convolve(raw, k, mode="valid")
    return np.stack([np.convolve(raw[:, i], k, mode="valid") for i in range(raw.shape[1])], axis=1)


def smoothstep(t: np.ndarray) -> np.ndarray:
    """0 below 0, 1 above 1, and the cubic ``3t^2 - 2t^3`` between: a ramp with flat ends."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


# --------------------------------------------------------------------------------------------------
# paths
# --------------------------------------------------------------------------------------------------
def simulate_path(
    rng: np.random.Generator,
    cls: str,
    n: int,
    fps: float,
    speed_scale: float,
    radius: float,
    start: np.ndarray,
    heading0: float,
    turn_rate: float,
    stop: bool,
    speed: Optional[float] = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ground path (n,2) metres, heading (n,), speed (n,) m/s: smooth turns, speed changes, one optional stop.

    The object steers back towards the origin beyond ``radius`` metres, so it stays over the background.
    """
    m = MOTION[cls]
    dt = 1.0 / fps
    lo, hi = m["speed"]
    v_target = speed if speed is not None else rng.uniform(lo, hi) * speed_scale
    v = v_target * rng.uniform(0.7, 1.0)
    # All randomness drawn up front (fast, and the draw order cannot depend on the path).
    u_speed = rng.random(n)
    new_speed = rng.uniform(lo, hi, n) * speed_scale
    u_turn = rng.random(n)
    turn_ang = np.radians(rng.uniform(m["turn"][0], m["turn"][1], n)) * np.where(rng.random(n) < 0.5, 1.0, -1.0)
    turn_dur = rng.uniform(m["turn_s"][0], m["turn_s"][1], n)
    gauss = rng.standard_normal(n)
    stop_at = int(rng.integers(int(0.2 * n), max(int(0.2 * n) + 1, int(0.8 * n)))) if stop else -1
    stop_len = int(rng.uniform(1.0, 4.0) * fps)
    h = float(heading0)
    px, py = float(start[0]), float(start[1])
    out = np.empty((n, 4))
    wander = math.radians(m["wander"])
    ou = math.sqrt(2 * dt / 1.5) * wander
    accel = m["accel"] * dt
    rolling = m["rolling"]
    omega_noise = 0.0
    turn_left, turn_omega = 0.0, 0.0
    p_change = 0.08 * dt  # speed-change events per second
    p_turn = turn_rate * dt
    r_in, r_span = 0.75 * radius, 0.25 * radius + 1e-9
    for i in range(n):
        if u_speed[i] < p_change:
            v_target = new_speed[i]
        target = 0.0 if 0 <= stop_at <= i < stop_at + stop_len else v_target
        v = max(0.0, v + min(max(target - v, -accel), accel))
        # Ornstein-Uhlenbeck wander of the turn rate, plus discrete turn events.
        omega_noise += -omega_noise * dt / 1.5 + ou * gauss[i]
        if turn_left <= 0 and u_turn[i] < p_turn:
            turn_left, turn_omega = turn_dur[i], turn_ang[i] / turn_dur[i]
        omega = omega_noise
        if turn_left > 0:
            omega += turn_omega
            turn_left -= dt
        dist = math.hypot(px, py)
        if dist > r_in:
            # Steer back towards the origin, harder the further out.
            err = (math.atan2(-py, -px) - h + math.pi) % (2 * math.pi) - math.pi
            omega += min(1.0, (dist - r_in) / r_span) * err * 0.8
        if rolling:
            # Vehicles and boats turn with bounded curvature: not at all when standing still.
            omega *= min(1.0, v / 2.0)
        h += omega * dt
        px += v * dt * math.cos(h)
        py += v * dt * math.sin(h)
        out[i] = (px, py, h, v)
    return out[:, :2].copy(), out[:, 2].copy(), out[:, 3].copy()


def headings_from_path(p: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    d = np.gradient(p, axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    still = np.linalg.norm(d, axis=1) < 1e-3
    h[still] = fallback[still]
    return np.unwrap(h)
