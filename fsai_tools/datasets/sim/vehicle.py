"""The car: a kinematic bicycle with the ADS-DV's geometry following the track's path.

Pure pursuit steering (wheelbase 1.53 m, steering within +-21 deg), a speed profile
limited by path curvature and acceleration, ground truth at 200 Hz, and wheel-odometry
with seeded noise, scale error and gyro bias, dead-reckoned so it drifts as on the car.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fsai_tools.datasets.sim.track import Track
from fsai_tools.geometry import wrap_angle

WHEELBASE = 1.53
MAX_STEER = math.radians(21.0)
TRUTH_HZ = 200


@dataclass
class DriveConfig:
    """How the car drives and how noisy its odometry is."""

    v_max: float = 6.0           # m/s
    a_lat: float = 4.0           # m/s^2, for the curvature limit
    a_long: float = 2.5          # m/s^2, accelerating and braking
    lookahead: float = 4.0       # m, pure pursuit
    speed_noise: float = 0.02    # m/s per sample
    speed_scale_sigma: float = 0.01
    gyro_noise: float = 0.002    # rad/s per sample
    gyro_bias_sigma: float = 0.003


@dataclass
class Trajectory:
    """Sampled motion: true pose of base_link in the map frame, and odometry."""

    t_ns: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    v: np.ndarray
    wz: np.ndarray
    odom_x: np.ndarray
    odom_y: np.ndarray
    odom_yaw: np.ndarray
    odom_v: np.ndarray
    odom_wz: np.ndarray

    def pose_at(self, t_ns: np.ndarray) -> np.ndarray:
        """True (x, y, yaw) at the given times, linear between samples, (N, 3)."""
        t = np.asarray(t_ns, dtype=np.int64)
        yaw_u = np.unwrap(self.yaw)
        x = np.interp(t, self.t_ns, self.x)
        y = np.interp(t, self.t_ns, self.y)
        yaw = wrap_angle(np.interp(t, self.t_ns, yaw_u))
        return np.stack([x, y, yaw], axis=-1)


def kinematic_step(x: float, y: float, yaw: float, v: float, wz: float,
                   dt: float) -> tuple[float, float, float]:
    """One Euler step of the rear-axle kinematic bicycle at speed v and yaw rate wz."""
    return (x + v * math.cos(yaw) * dt, y + v * math.sin(yaw) * dt,
            float(wrap_angle(yaw + wz * dt)))


def speed_profile(path: np.ndarray, closed: bool, cfg: DriveConfig) -> np.ndarray:
    """Speed at each path point from curvature and acceleration limits."""
    p = np.vstack([path[-3:], path, path[:3]]) if closed else path
    d1 = np.gradient(p, axis=0)
    d2 = np.gradient(d1, axis=0)
    curv = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.maximum(
        np.hypot(*d1.T) ** 3, 1e-9)
    if closed:
        curv = curv[3:-3]
    # smooth curvature over a few metres so the profile anticipates corners
    k = np.convolve(np.pad(curv, 10, mode='wrap' if closed else 'edge'), np.ones(21) / 21,
                    mode='valid')
    v = np.minimum(cfg.v_max, np.sqrt(cfg.a_lat / np.maximum(k, 1e-6)))
    ds = np.hypot(*np.diff(path, axis=0).T)
    ds = np.append(ds, ds[-1])
    for _ in range(2 if closed else 1):
        for i in range(1, len(v)):                       # accelerate
            v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2 * cfg.a_long * ds[i - 1]))
        for i in range(len(v) - 2, -1, -1):               # brake
            v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * cfg.a_long * ds[i]))
    if not closed:
        v[-1] = 0.0
        for i in range(len(v) - 2, -1, -1):
            v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * cfg.a_long * ds[i]))
    return v


def drive(track: Track, duration: float | None, laps: int, seed: int,
          cfg: DriveConfig | None = None, t0_ns: int = 1_700_000_000_000_000_000) -> Trajectory:
    """Drive the track (laps of a loop, or the event's path once) for at most duration s."""
    cfg = cfg or DriveConfig()
    rng = np.random.default_rng(seed)
    path = track.path
    n = len(path)
    v_ref = speed_profile(path, track.closed, cfg)
    v_ref = np.maximum(v_ref, 1.0) if track.closed else v_ref
    dt = 1.0 / TRUTH_HZ
    x, y, yaw = track.start
    v = 0.0
    idx = 0
    lap = 0
    scale = 1.0 + rng.normal(0, cfg.speed_scale_sigma)
    bias = rng.normal(0, cfg.gyro_bias_sigma)
    limit = duration if duration is not None else 3600.0
    rows = []
    ox, oy, oyaw = x, y, yaw
    t = 0.0
    while t <= limit + 1e-9:
        # progress along the path: nearest point ahead of the last one
        win = (idx + np.arange(0, 40)) % n if track.closed else np.arange(idx, min(idx + 40, n))
        j = win[int(np.argmin(np.hypot(path[win, 0] - x, path[win, 1] - y)))]
        if track.closed and j < idx and idx - j > n // 2:
            lap += 1
        idx = int(j)
        if (track.closed and lap >= laps) or (not track.closed and idx >= n - 2 and v < 0.05):
            break
        look = int(cfg.lookahead / 0.25)
        tgt = path[(idx + look) % n] if track.closed else path[min(idx + look, n - 1)]
        alpha = wrap_angle(math.atan2(tgt[1] - y, tgt[0] - x) - yaw)
        ld = max(math.hypot(tgt[0] - x, tgt[1] - y), 0.5)
        steer = float(np.clip(math.atan2(2 * WHEELBASE * math.sin(alpha), ld), -MAX_STEER,
                              MAX_STEER))
        target_v = v_ref[idx]
        v += float(np.clip(target_v - v, -cfg.a_long * dt, cfg.a_long * dt))
        wz = v * math.tan(steer) / WHEELBASE
        # odometry: what the wheel encoders and gyro report, dead-reckoned
        v_meas = v * scale + rng.normal(0, cfg.speed_noise)
        wz_meas = wz + bias + rng.normal(0, cfg.gyro_noise)
        rows.append((t, x, y, yaw, v, wz, ox, oy, oyaw, v_meas, wz_meas))
        x, y, yaw = kinematic_step(x, y, yaw, v, wz, dt)
        ox += v_meas * math.cos(oyaw) * dt
        oy += v_meas * math.sin(oyaw) * dt
        oyaw = float(wrap_angle(oyaw + wz_meas * dt))
        t += dt
    a = np.array(rows)
    t_ns = t0_ns + np.round(a[:, 0] * 1e9).astype(np.int64)
    return Trajectory(t_ns, a[:, 1], a[:, 2], a[:, 3], a[:, 4], a[:, 5], a[:, 6], a[:, 7], a[:, 8],
                      a[:, 9], a[:, 10])
