"""SLAM speed: every variant on the same observations, in the same run.

A 300-cone closed track (random:5 at 1.6 m spacing), one lap, 10 Hz cone frames, 100 Hz
odometry. Reports runtime per frame against the number of landmarks (the O(n^2) growth of
EKF SLAM), the real-time factor, the slowest association, and the ratio of the toolkit's
EKF to MRPT's C++ kf-slam (whose JCBB is time-boxed). Writes reports/slam.{json,md,png}.

    .venv/bin/python benchmarks/slam.py
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from fsai_tools.datasets.sim.track import random_track
from fsai_tools.datasets.sim.vehicle import drive
from fsai_tools.geometry import se2_between, se2_compose
from fsai_tools.metrics.trajectory import ape, stats
from fsai_tools.pipelines.slam.ekf import EKFConfig
from fsai_tools.pipelines.slam.mrpt import KF_METHOD, kf_slam_path, run_kf_slam
from fsai_tools.pipelines.slam.runner import Frame, run_ekf

ROOT = Path(__file__).resolve().parents[1]


def scenario(seed: int = 0):
    tr = random_track(5, spacing=1.6)
    traj = drive(tr, None, 1, 0)
    t = traj.t_ns[::2]
    true = traj.pose_at(t)
    rng = np.random.default_rng(seed)
    odo = [true[0]]
    for k in range(1, len(t)):
        d = se2_between(true[k - 1], true[k])
        d = d + rng.normal(0, [0.002, 0.002, 0.0005])
        odo.append(se2_compose(odo[-1], d))
    cones = tr.cones[['x', 'y']].to_numpy()
    frames = []
    for k in range(0, len(t), 10):
        x, y, yaw = true[k]
        dd = cones - [x, y]
        r = np.hypot(dd[:, 0], dd[:, 1])
        b = (np.arctan2(dd[:, 1], dd[:, 0]) - yaw + np.pi) % (2 * np.pi) - np.pi
        vis = (r < 20) & (np.abs(b) < 1.0)
        z = np.stack([r[vis] + rng.normal(0, 0.15, vis.sum()),
                      b[vis] + rng.normal(0, math.radians(1.0), vis.sum())], axis=1)
        frames.append(Frame(int(t[k]), z, tr.cones['cls'].to_numpy()[vis], np.nonzero(vis)[0]))
    return tr, t, true, np.array(odo), frames


def main() -> None:
    tr, t, true, odo, frames = scenario()
    duration = (t[-1] - t[0]) / 1e9
    res = {'cones': len(tr.cones), 'seconds': round(duration, 1), 'frames': len(frames),
           'variants': {}}
    growth = {}
    for a in ('nn', 'nn-maha', 'jcbb'):
        run = run_ekf(t, odo, frames, true[0], EKFConfig(association=a, max_range=20.0,
                                                         std_bearing_deg=1.0))
        lm = np.array([n for _, n in run.landmarks_over_time])
        ms = np.array(run.frame_ms)
        res['variants'][f'ekf-{a}'] = {
            'runtime_s': round(run.runtime_s, 3),
            'realtime_factor': round(duration / run.runtime_s, 1),
            'mean_update_ms': round(float(ms.mean()), 3),
            'max_assoc_ms': round(max(run.assoc_ms), 2),
            'landmarks': int(lm[-1]), 'jcbb_fallbacks': run.fallbacks,
            'position_rmse_m': round(stats(ape(true[:, :2], run.poses[:, :2]))['rmse'], 4)}
        growth[f'ekf-{a}'] = (lm, ms)
    if kf_slam_path() is not None:
        f_t = np.array([f.t_ns for f in frames])
        f_odo = odo[np.searchsorted(t, f_t)]
        f_true = true[np.searchsorted(t, f_t)]
        for kf, suffix in ((KF_METHOD, ''), ('kfEKFNaive', ' (kfEKFNaive)')):
            for method, timeout in (('nn', 300.0), ('jcbb', 120.0)):
                t0 = time.perf_counter()
                r = run_kf_slam(frames, f_odo, method, 0.15, 1.0, 20.0, timeout_s=timeout,
                                kf_method=kf)
                wall = time.perf_counter() - t0
                done = len(r.poses)
                # kf-slam's frame starts at the first frame's odometry pose
                poses = se2_compose(f_odo[0], r.poses)
                rmse = stats(ape(f_true[:done, :2], poses[:, :2]))['rmse']
                res['variants'][f'mrpt-{method}{suffix}'] = {
                    'runtime_s': round(wall, 3), 'frames_done': done, 'timed_out': r.timed_out,
                    'realtime_factor': round(duration * done / len(frames) / wall, 2),
                    'landmarks': int(len(r.landmarks)),
                    'position_rmse_m': round(rmse, 4)}
        e = res['variants']['ekf-nn-maha']['runtime_s']
        m = res['variants']['mrpt-nn']
        res['ekf_nn_maha_over_mrpt_nn_time'] = round(e / m['runtime_s'], 3)
        res['kf_naive_over_davison_time'] = {
            a: round(res['variants'][f'mrpt-{a} (kfEKFNaive)']['runtime_s']
                     / res['variants'][f'mrpt-{a}']['runtime_s'], 2) for a in ('nn', 'jcbb')}
    else:
        res['mrpt'] = 'kf-slam not installed (sudo apt-get install mrpt-apps)'
    res['goals'] = {'ekf-jcbb realtime factor': '>= 20', 'max association ms': '<= 50'}
    print(json.dumps(res, indent=2))
    (ROOT / 'reports').mkdir(exist_ok=True)
    (ROOT / 'reports' / 'slam.json').write_text(json.dumps(res, indent=2))
    lines = ['# SLAM speed', '', f'{res["cones"]}-cone track, {res["seconds"]} s lap, '
             f'{res["frames"]} cone frames at 10 Hz, odometry at 100 Hz; 2-core machine, one run.',
             '', '| variant | runtime (s) | x real time | mean update (ms) | max association (ms) | '
             'landmarks | position RMSE (m) |', '|---|---|---|---|---|---|---|']
    for k, v in res['variants'].items():
        lines.append(f'| {k} | {v["runtime_s"]} | {v["realtime_factor"]} | '
                     f'{v.get("mean_update_ms", "–")} | {v.get("max_assoc_ms", "–")} | '
                     f'{v["landmarks"]}' + (' (timed out)' if v.get('timed_out') else '')
                     + f' | {v.get("position_rmse_m", "–")} |')
    if 'ekf_nn_maha_over_mrpt_nn_time' in res:
        lines.append(f'\nThe toolkit\'s EKF (Mahalanobis NN) takes '
                     f'{res["ekf_nn_maha_over_mrpt_nn_time"]}x the time of MRPT\'s C++ kf-slam '
                     '(assocNN) on the same observations.')
    if 'kf_naive_over_davison_time' in res:
        q = res['kf_naive_over_davison_time']
        lines.append(f'\nkf-slam\'s Kalman update: kfEKFNaive (one batch update a frame) takes '
                     f'{q["nn"]}x (assocNN) and {q["jcbb"]}x (assocJCBB) the time of '
                     f'{KF_METHOD} (one scalar at a time), the toolkit\'s setting; the '
                     'position RMSE column (against the true pose, no alignment) compares '
                     'their results (the cones here are drawn at 1° bearing noise and the '
                     'odometry noise model is the default, not fitted).')
    lines.append('\n![update time against landmarks](slam.png)')
    (ROOT / 'reports' / 'slam.md').write_text('\n'.join(lines) + '\n')
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4))
    for k, (lm, ms) in growth.items():
        ax.plot(lm, ms, '.', ms=3, label=k)
    n = np.linspace(1, max(g[0].max() for g in growth.values()), 50)
    lm, ms = growth['ekf-nn-maha']
    c = np.median(ms[lm > lm.max() / 2] / (lm[lm > lm.max() / 2] ** 2))
    ax.plot(n, c * n ** 2, 'k--', lw=0.8, label='c n²')
    ax.set_xlabel('landmarks in the state')
    ax.set_ylabel('measurement update (ms)')
    ax.legend()
    ax.set_title('EKF SLAM update time against map size')
    fig.tight_layout()
    fig.savefig(ROOT / 'reports' / 'slam.png', dpi=110)


if __name__ == '__main__':
    main()
