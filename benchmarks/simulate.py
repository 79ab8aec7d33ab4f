"""Simulator speed: simulated seconds per wall second for the cameras and the LiDAR,
and the wall time of a whole 60 s recording. Writes reports/simulate.{json,md}.

    .venv/bin/python benchmarks/simulate.py [--seconds 60]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from fsai_tools.datasets.sim.camera import Renderer
from fsai_tools.datasets.sim.lidar import AZIMUTHS, SWEEP_S, Lidar
from fsai_tools.datasets.sim.scene import build_scene
from fsai_tools.datasets.sim.simulate import SimOptions, simulate
from fsai_tools.datasets.sim.track import load_track
from fsai_tools.datasets.sim.vehicle import drive
from fsai_tools.geometry import make_T, rpy_to_matrix
from fsai_tools.rig import default_rig

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument('--seconds', type=float, default=60.0)
    ap.add_argument('--track', default='FSDS_Training')
    args = ap.parse_args()
    track = load_track(args.track)
    cones = build_scene(track, 0)
    rig = default_rig()
    traj = drive(track, 20.0, 1, 0)
    times = np.linspace(traj.t_ns[0], traj.t_ns[-1] - 2e8, 50).astype(np.int64)
    ren = Renderer(cones, 0)
    t = time.perf_counter()
    for tt in times:
        x, y, yaw = traj.pose_at(np.array([tt]))[0]
        pose = make_T(rpy_to_matrix(0, 0, yaw), [x, y, 0])
        for cam in (rig.left, rig.right):
            img, _ = ren.render(cam, pose)
            cv2.imencode('.jpg', img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    cam_s = (time.perf_counter() - t) / len(times)
    lid = Lidar(cones, rig.lidar.T_base_lidar)
    rng = np.random.default_rng(0)
    t = time.perf_counter()
    n_pts = []
    for tt in times:
        poses = traj.pose_at(tt + (np.arange(AZIMUTHS) * SWEEP_S * 1e9 / AZIMUTHS).astype(np.int64))
        n_pts.append(len(lid.sweep(poses, rng)))
    lidar_s = (time.perf_counter() - t) / len(times)
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        s = simulate(SimOptions(track=args.track, out=Path(tmp) / 'bag', duration=args.seconds,
                                progress=False))
        full = time.perf_counter() - t
    res = {
        'track': args.track, 'cones_in_scene': len(cones),
        'stereo_frame_ms': round(cam_s * 1000, 1), 'lidar_sweep_ms': round(lidar_s * 1000, 1),
        'lidar_points_per_sweep': int(np.mean(n_pts)),
        'camera_sim_s_per_wall_s': round(0.1 / cam_s, 2),
        'lidar_sim_s_per_wall_s': round(SWEEP_S / lidar_s, 2),
        'recording_s': s['seconds'], 'recording_wall_s': round(full, 1),
        'recording_sim_s_per_wall_s': round(s['seconds'] / full, 2),
        'goal': '60 s of recording in under 120 s wall on 2 cores',
    }
    print(json.dumps(res, indent=2))
    (ROOT / 'reports').mkdir(exist_ok=True)
    (ROOT / 'reports' / 'simulate.json').write_text(json.dumps(res, indent=2))
    (ROOT / 'reports' / 'simulate.md').write_text(
        '# Simulator speed\n\n'
        f'Track {args.track} ({len(cones)} cones), HD720 stereo at 10 Hz, VLP16 at 10 Hz.\n\n'
        '| part | per frame | simulated s per wall s |\n|---|---|---|\n'
        f'| stereo render + 2 JPEG | {res["stereo_frame_ms"]} ms | {res["camera_sim_s_per_wall_s"]} |\n'
        f'| VLP16 sweep ({res["lidar_points_per_sweep"]} points) | {res["lidar_sweep_ms"]} ms | '
        f'{res["lidar_sim_s_per_wall_s"]} |\n'
        f'| whole recording ({res["recording_s"]} s, bag written) | | '
        f'{res["recording_sim_s_per_wall_s"]} ({res["recording_wall_s"]} s wall) |\n')


if __name__ == '__main__':
    main()
