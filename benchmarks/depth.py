"""Depth tier speed. Writes reports/depth.{json,md}.

- per-frame time of each tier (one process, the same frames);
- the lidar tier against Open3D's bare segment_plane + cluster_dbscan on the same clouds;
- stereo throughput (cones per second);
- eval-depth over a 600-frame simulated dataset, all tiers, wall time.

    .venv/bin/python benchmarks/depth.py [--seconds 60]
    .venv/bin/python benchmarks/depth.py --lidar-only [--dataset DATASET ...]  # reports/depth_lidar.*
    .venv/bin/python benchmarks/depth.py --rektnet      # torch vs onnxruntime, reports/rektnet_backend.*
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import open3d as o3d
import pandas as pd

from fsai_tools.datasets.dataset import Dataset
from fsai_tools.datasets.ingest import IngestOptions, ingest
from fsai_tools.datasets.sim.simulate import SimOptions, simulate
from fsai_tools.evals.common import odometry_interpolator
from fsai_tools.evals.depth import DepthOptions, run_eval_depth, usable_labels
from fsai_tools.pipelines.depth.base import FrameInput
from fsai_tools.pipelines.depth.curve import fit_curve
from fsai_tools.pipelines.depth.lidar import LidarConfig
from fsai_tools.pipelines.depth.registry import DEFAULT_TIERS, build_tiers

ROOT = Path(__file__).resolve().parents[1]


def bare_open3d_s(cloud: np.ndarray, cfg: LidarConfig, clock=time.perf_counter) -> float:
    """Seconds of the bare calls the lidar tier is built on: RANSAC plane, then DBSCAN."""
    start = clock()
    xyz = np.stack([cloud['x'], cloud['y'], cloud['z']], axis=1).astype(float)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    _, inl = pc.segment_plane(cfg.ground_threshold, 3, cfg.ransac_iterations)
    rest = pc.select_by_index(inl, invert=True)
    np.asarray(rest.cluster_dbscan(cfg.dbscan_eps, cfg.dbscan_min_points))
    return clock() - start


def lidar_against_bare(ds: Dataset, frames: list[int], lab: pd.DataFrame, passes: int = 3,
                       clock=time.perf_counter) -> tuple[float, float, float]:
    """(lidar tier ms, bare Open3D ms, the tier's reading of its boxes ms) per frame,
    medians over ``passes``: the two run on each frame one after the other, so that the
    load of a shared machine hits both alike. ``clock``: wall (perf_counter) or this
    thread's CPU time (thread_time, which waiting for a core on a loaded machine does not
    count). The tier's time includes reading the boxes (x1..y2, box_id of the frame's
    DataFrame, as fresh as eval-depth's); the third figure times that read alone on a
    second copy of the frame's boxes, outside the tier's time."""
    pose_at = odometry_interpolator(ds.odometry)
    fr = ds.frames.set_index('frame')
    cfg = LidarConfig()
    tier = build_tiers(['lidar'], None)[0]
    tiers, bares, reads = [], [], []
    for _ in range(passes):
        t_tier = t_bare = t_read = 0.0
        for f in frames:
            boxes = lab[lab['frame'] == f].assign(box_id=lambda x: x['label'])
            inp = FrameInput(int(f), int(fr.loc[f, 't_ns']), ds.rig, boxes, ds,
                             int(fr.loc[f, 'dt_cloud_ms'] * 1e6), pose_at)
            cloud = inp.cloud   # loaded before timing, as the bare calls get a loaded cloud
            t_bare += bare_open3d_s(cloud, cfg, clock)
            t0 = clock()
            tier.estimate(inp)
            t_tier += clock() - t0
            again = FrameInput(int(f), 0, ds.rig, lab[lab['frame'] == f].assign(
                box_id=lambda x: x['label']))
            t0 = clock()
            again.corners  # noqa: B018 - the read alone
            t_read += clock() - t0
        tiers.append(1000 * t_tier / len(frames))
        bares.append(1000 * t_bare / len(frames))
        reads.append(1000 * t_read / len(frames))
    return statistics.median(tiers), statistics.median(bares), statistics.median(reads)


def lidar_report(datasets: list[tuple[Dataset, str]], n_frames: int) -> None:
    """The lidar tier against bare Open3D alone on each dataset, written to
    reports/depth_lidar.{json,md}."""
    runs = []
    for ds, name in datasets:
        lab = usable_labels(ds)
        frames = sorted(lab['frame'].unique())[:n_frames]
        lidar_ms, bare_ms, read_ms = lidar_against_bare(ds, frames, lab)
        lidar_cpu, bare_cpu, read_cpu = lidar_against_bare(ds, frames, lab, clock=time.thread_time)
        runs.append({'dataset': name, 'frames_timed': len(frames),
                     'points_per_sweep': round(float(np.mean([len(ds.load_cloud(f))
                                                              for f in frames]))),
                     'lidar_tier_ms': round(lidar_ms, 2), 'bare_open3d_ms': round(bare_ms, 2),
                     'lidar_over_bare_open3d': round(lidar_ms / bare_ms, 3),
                     'lidar_tier_cpu_ms': round(lidar_cpu, 2),
                     'bare_open3d_cpu_ms': round(bare_cpu, 2),
                     'lidar_over_bare_open3d_cpu': round(lidar_cpu / bare_cpu, 3),
                     'reading_boxes_cpu_ms': round(read_cpu, 2),
                     'lidar_over_bare_open3d_cpu_boxes_read_apart':
                         round((lidar_cpu - read_cpu) / bare_cpu, 3),
                     'load_average': Path('/proc/loadavg').read_text().split()[:3]})
    res = {'runs': runs, 'goal': '<= 1.5', 'cpu': cpu_line()}
    print(json.dumps(res, indent=2))
    (ROOT / 'reports' / 'depth_lidar.json').write_text(json.dumps(res, indent=2))
    lines = ['# LiDAR tier against bare Open3D', '',
             f'{res["cpu"]}; on each frame the bare calls and then the tier (a fresh frame: its '
             'boxes read, its own ground removal, deskew and clustering), median of 3 passes.', '']
    for r in runs:
        lines += [f'## {r["dataset"]}', '',
                  f'{r["frames_timed"]} frames, {r["points_per_sweep"]} points a sweep; load '
                  f'average {" ".join(r["load_average"])}.', '',
                  f'- lidar tier {r["lidar_tier_ms"]} ms a frame against Open3D\'s bare '
                  f'segment_plane + cluster_dbscan {r["bare_open3d_ms"]} ms on the same clouds: '
                  f'{r["lidar_over_bare_open3d"]}x wall (goal <= 1.5x)',
                  f'- in CPU time of the thread: {r["lidar_tier_cpu_ms"]} ms against '
                  f'{r["bare_open3d_cpu_ms"]} ms: {r["lidar_over_bare_open3d_cpu"]}x',
                  f'- of the tier\'s CPU time, reading its boxes (five columns of the frame\'s '
                  f'DataFrame) takes {r["reading_boxes_cpu_ms"]} ms; without it '
                  f'{r["lidar_over_bare_open3d_cpu_boxes_read_apart"]}x', '']
    (ROOT / 'reports' / 'depth_lidar.md').write_text('\n'.join(lines))


def rektnet_backends(n_crops: int = 256, repeat: int = 3) -> None:
    """RekTNet inference on torch and on onnxruntime (the default where installed), the
    shipped weights on the same crops one after the other; writes reports/rektnet_backend.*."""
    from fsai_tools.pipelines.keypoints.infer import BACKEND_TOLERANCE, KeypointModel
    from fsai_tools.weights import SHIPPED, WEIGHTS_DIR

    weights = WEIGHTS_DIR / SHIPPED['rektnet-sim']
    models = {b: KeypointModel(weights, b) for b in ('torch', 'onnx')}
    ims = np.random.default_rng(0).integers(0, 256, (n_crops, 80, 80, 3), dtype=np.uint8)
    out = {b: m.crops(ims[:8]) for b, m in models.items()}            # warm both
    t = {b: [] for b in models}
    for _ in range(repeat):
        for b, m in models.items():
            t0 = time.perf_counter()
            out[b] = m.crops(ims)
            t[b].append(time.perf_counter() - t0)
    ms = {b: 1000 * statistics.median(v) / n_crops for b, v in t.items()}
    diff = float(np.abs(out['torch'] - out['onnx']).max())
    res = {'crops': n_crops, 'torch_ms_per_crop': round(ms['torch'], 2),
           'onnx_ms_per_crop': round(ms['onnx'], 2),
           'torch_over_onnx': round(ms['torch'] / ms['onnx'], 2),
           'max_abs_diff_network_units': diff, 'tolerance': BACKEND_TOLERANCE,
           'cpu': cpu_line(), 'load_average': Path('/proc/loadavg').read_text().split()[:3]}
    print(json.dumps(res, indent=2))
    (ROOT / 'reports' / 'rektnet_backend.json').write_text(json.dumps(res, indent=2))
    (ROOT / 'reports' / 'rektnet_backend.md').write_text('\n'.join([
        '# RekTNet inference: torch against onnxruntime', '',
        f'Shipped rektnet-sim weights, {n_crops} crops of 80x80, median of {repeat}; '
        f'{res["cpu"]}; load average {" ".join(res["load_average"])}.', '',
        f'- torch {res["torch_ms_per_crop"]} ms a crop, onnxruntime {res["onnx_ms_per_crop"]} ms: '
        f'torch at {res["torch_over_onnx"]}x onnxruntime',
        f'- largest difference of a keypoint {diff:.1e} (network units, 0..1 of the crop; '
        f'tolerance {BACKEND_TOLERANCE:g})']) + '\n')


def cpu_line() -> str:
    """The CPU, torch's capability on it and the threads, for a report."""
    from fsai_tools.pipelines.precision import cpu_line as line

    return line()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument('--seconds', type=float, default=60.0)
    ap.add_argument('--frames', type=int, default=80, help='frames for the per-tier timing')
    ap.add_argument('--lidar-only', action='store_true',
                    help='only the lidar tier against bare Open3D (reports/depth_lidar.*)')
    ap.add_argument('--dataset', type=Path, action='append',
                    help='--lidar-only: time on this dataset, repeatable (default: the '
                    'simulated FSDS_Training run)')
    ap.add_argument('--rektnet', action='store_true',
                    help='only RekTNet inference on torch against onnxruntime')
    args = ap.parse_args()
    if args.rektnet:
        rektnet_backends()
        return
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        if args.dataset is None:
            simulate(SimOptions(track='FSDS_Training', out=d / 'bag', seed=0,
                                duration=args.seconds, progress=False))
            ingest([d / 'bag'], IngestOptions(out=d / 'ds', progress=False))
        if args.lidar_only:
            lidar_report([(Dataset(p), str(p)) for p in args.dataset] if args.dataset else
                         [(Dataset(d / 'ds'), 'simulated FSDS_Training, seed 0')], args.frames)
            return
        ds = Dataset(args.dataset[0] if args.dataset else d / 'ds')
        lab = usable_labels(ds)
        pts = lab[~lab['knocked_over'] & ~lab['truncated']]
        curve, _ = fit_curve(pts['y2'] - pts['y1'], pts['true_z'], pts['cls'], ds.rig.left)
        names = list(DEFAULT_TIERS)
        tiers = build_tiers(names, curve)
        frames = sorted(lab['frame'].unique())[:args.frames]
        pose_at = odometry_interpolator(ds.odometry)
        fr = ds.frames.set_index('frame')
        per = {n: 0.0 for n in names}
        n_cones = 0
        for f in frames:
            boxes = lab[lab['frame'] == f].assign(box_id=lambda x: x['label'])
            n_cones += len(boxes)
            dt = fr.loc[f, 'dt_cloud_ms']
            inp = FrameInput(int(f), int(fr.loc[f, 't_ns']), ds.rig, boxes, ds, int(dt * 1e6), pose_at)
            inp.left_gray, inp.right_gray, inp.cloud  # noqa: B018 - decode outside the timing
            for t in tiers:
                t0 = time.perf_counter()
                inp.cache[('tier', t.name)] = t.estimate(inp)
                per[t.name] += time.perf_counter() - t0
        lidar_ms, bare_ms, _ = lidar_against_bare(ds, frames, lab)
        bare = bare_ms / 1000
        stereo_s = (per['stereo-full-top1'] + per['stereo-full-top2'] + per['stereo-slender-top1']
                    + per['stereo-slender-top2'])
        n_frames_all = len(ds.frames)
        t0 = time.perf_counter()
        run_eval_depth(DepthOptions(d / 'ds', d / 'run', progress=False))
        eval_s = time.perf_counter() - t0
    res = {'frames_timed': len(frames), 'cones_timed': n_cones,
           'ms_per_frame': {k: round(1000 * v / len(frames), 2) for k, v in per.items()},
           'lidar_tier_ms': round(lidar_ms, 2), 'bare_open3d_ms': round(1000 * bare, 2),
           'lidar_over_bare_open3d': round(lidar_ms / (1000 * bare), 3),
           'stereo_cones_per_s_all_four_variants': round(n_cones / stereo_s, 1),
           'eval_depth_frames': n_frames_all, 'cpu': cpu_line(),
           'eval_depth_all_tiers_s': round(eval_s, 1),
           'goals': {'lidar_over_bare_open3d': '<= 1.5', 'stereo_cones_per_s': '>= 200',
                     'eval_depth_600_frames_s': '< 60'}}
    print(json.dumps(res, indent=2))
    (ROOT / 'reports').mkdir(exist_ok=True)
    (ROOT / 'reports' / 'depth.json').write_text(json.dumps(res, indent=2))
    lines = ['# Depth tier speed', '', f'{len(frames)} frames ({n_cones} cones) of a simulated '
             'FSDS_Training run, HD720 stereo + VLP16, one process; ' + res['cpu'] + '.', '',
             '| tier | ms per frame |', '|---|---|']
    lines += [f'| {k} | {v} |' for k, v in res['ms_per_frame'].items()]
    lines += ['', f'- lidar tier {res["lidar_tier_ms"]} ms against Open3D\'s bare segment_plane + '
              f'cluster_dbscan {res["bare_open3d_ms"]} ms on the same clouds: '
              f'{res["lidar_over_bare_open3d"]}x (goal <= 1.5x)',
              f'- stereo, the four variants together: {res["stereo_cones_per_s_all_four_variants"]}'
              ' cones/s (they share one SIFT pass per box; goal >= 200)',
              f'- eval-depth, all tiers, {n_frames_all} frames: {res["eval_depth_all_tiers_s"]} s '
              '(goal < 60 s)']
    (ROOT / 'reports' / 'depth.md').write_text('\n'.join(lines) + '\n')


if __name__ == '__main__':
    main()
