"""Running a SLAM filter over a recording: odometry at its rate, cone frames as they come.

The filter itself runs without latency; what planning would receive is derived from it:

- ``serial``: motion and measurement updates take turns. While a measurement update of
  latency L runs, no pose is published (the last one repeats), then the filter catches up.
- ``parallel`` (the paper's): motion updates keep publishing while the measurement update
  runs; when it finishes, its correction at capture time is carried forward by the
  odometry since.

A frame that arrives while the previous update is still running is skipped (counted).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fsai_tools.geometry import se2_between, se2_compose
from fsai_tools.pipelines.slam.ekf import EKFConfig, EKFSlam


@dataclass
class Frame:
    """One frame of cone observations in the vehicle frame."""

    t_ns: int
    z: np.ndarray          # (k, 2) range, bearing
    cls: np.ndarray        # (k,)
    true_id: np.ndarray    # (k,) true cone id, -1 for false positives / unknown


@dataclass
class SlamRun:
    """What a run produced."""

    t_ns: np.ndarray                 # odometry-rate times
    poses: np.ndarray                # (N, 3) zero-latency filter poses at t_ns
    output: np.ndarray               # (N, 3) what planning receives (schedule + latency)
    landmarks: np.ndarray            # (n, 2)
    landmark_cov: np.ndarray         # (n, 2, 2)
    landmark_classes: list[str]
    associations: list[dict[str, Any]]   # per observation: frame, obs, landmark, created, true_id
    frame_ms: list[float]            # measurement update wall time per processed frame
    assoc_ms: list[float]
    landmarks_over_time: list[tuple[int, int]]   # (t_ns, n landmarks)
    map_over_time: list[tuple[int, np.ndarray]] = field(default_factory=list)
    skipped_frames: int = 0
    fallbacks: int = 0
    runtime_s: float = 0.0
    pose_cov: np.ndarray | None = None   # (N, 3, 3) zero-latency covariance
    odometry_bias: tuple[float, float] = (1.0, 0.0)   # final (scale k, gyro bias b rad/s)
    bias_track: np.ndarray | None = None  # (N, 4) k, b, sigma_k, sigma_b at t_ns (bias states)


def run_ekf(odo_t: np.ndarray, odo_pose: np.ndarray, frames: list[Frame], pose0: np.ndarray,
            cfg: EKFConfig, latency_ms: float = 0.0, schedule: str = 'parallel',
            keep_cov: bool = False, map_every: int = 0) -> SlamRun:
    """Run the EKF; odometry given as dead-reckoned poses whose increments drive it.

    BLAS runs single-threaded here: the filter's matrices are small, and threaded BLAS
    spends more time waking threads than computing (2.4x slower on two cores).
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api='blas'):
        return _run_ekf(odo_t, odo_pose, frames, pose0, cfg, latency_ms, schedule, keep_cov,
                        map_every)


def _run_ekf(odo_t: np.ndarray, odo_pose: np.ndarray, frames: list[Frame], pose0: np.ndarray,
             cfg: EKFConfig, latency_ms: float, schedule: str, keep_cov: bool,
             map_every: int) -> SlamRun:
    start = time.perf_counter()
    ekf = EKFSlam(tuple(pose0), cfg)
    lat = int(latency_ms * 1e6)
    n = len(odo_t)
    poses = np.zeros((n, 3))
    covs = np.zeros((n, 3, 3)) if keep_cov else None
    track = np.zeros((n, 4)) if ekf.nr == 5 else None
    fi = 0
    busy_until = -1
    updates: list[tuple[int, np.ndarray, np.ndarray]] = []   # (t_capture, pre pose, post pose)
    assocs: list[dict[str, Any]] = []
    frame_ms, assoc_ms, lm_time, map_time = [], [], [], []
    skipped = 0
    steps = se2_between(odo_pose[:-1], odo_pose[1:]) if n > 1 else np.zeros((0, 3))
    dts = np.diff(np.asarray(odo_t, float)) / 1e9
    for k in range(n):
        if k > 0:
            ekf.predict(steps[k - 1], dt=float(dts[k - 1]))
        while fi < len(frames) and frames[fi].t_ns <= odo_t[k]:
            f = frames[fi]
            fi += 1
            if f.t_ns < busy_until:
                skipped += 1
                continue
            busy_until = f.t_ns + lat
            pre = ekf.mu[:3].copy()
            t0 = time.perf_counter()
            st = ekf.update(f.z, f.cls)
            frame_ms.append(1000 * (time.perf_counter() - t0))
            assoc_ms.append(st.assoc_ms)
            updates.append((f.t_ns, pre, ekf.mu[:3].copy()))
            created = set(st.new_landmarks)
            for o in range(len(f.z)):
                assocs.append({'t_ns': f.t_ns, 'obs': o, 'landmark': int(st.assignment[o]),
                               'created': int(st.assignment[o]) in created,
                               'true_id': int(f.true_id[o]), 'cls': str(f.cls[o])})
            lm_time.append((f.t_ns, ekf.n))
            if map_every and len(updates) % map_every == 0:
                map_time.append((f.t_ns, ekf.landmarks.copy()))
        poses[k] = ekf.mu[:3]
        if covs is not None:
            covs[k] = ekf.P[:3, :3]
        if track is not None:
            track[k] = (ekf.mu[3], ekf.mu[4], ekf.P[3, 3] ** 0.5, ekf.P[4, 4] ** 0.5)
    n_lm = ekf.n
    o = ekf.nr
    cov = np.stack([ekf.P[o + 2 * i:o + 2 + 2 * i, o + 2 * i:o + 2 + 2 * i] for i in range(n_lm)]) \
        if n_lm else np.zeros((0, 2, 2))
    out = delayed_output(odo_t, poses, updates, lat, schedule)
    return SlamRun(odo_t, poses, out, ekf.landmarks.copy(), cov, ekf.landmark_classes(), assocs,
                   frame_ms, assoc_ms, lm_time, map_time, skipped, ekf.fallbacks,
                   time.perf_counter() - start, covs, ekf.odometry_bias, track)


def delayed_output(t: np.ndarray, poses: np.ndarray,
                   updates: list[tuple[int, np.ndarray, np.ndarray]], latency_ns: int,
                   schedule: str) -> np.ndarray:
    """What planning receives at each odometry time, given the update latency."""
    out = poses.copy()
    if latency_ns <= 0:
        return out
    for t_c, pre, post in updates:
        win = np.nonzero((t >= t_c) & (t < t_c + latency_ns))[0]
        if not len(win):
            continue
        if schedule == 'serial':
            # nothing is published while the update runs: the pose at capture time repeats
            out[win] = out[win[0] - 1] if win[0] > 0 else pre
        else:
            # the old estimate carried by the odometry since capture: pose(t) is
            # post (+) odo(t_c -> t), so the published one is pre (+) (post^-1 (+) pose(t))
            out[win] = se2_compose(pre, se2_between(post, poses[win]))
    return out
