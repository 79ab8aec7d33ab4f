"""Hesai clouds in the Hesai driver frame: the real Pandar40P and simulated mountings.

Writes reports/lidar_frames.json and reports/lidar_frames.md. Run:
    .venv/bin/python benchmarks/lidar_frames.py [--reference nebula.pcd] [--track random:8]

1. The real Pandar40P recording (../shared/data/real-lidar): each sweep in the driver frame
   against fsai's old frame (x to azimuth 0) turned +90 deg about z. With ``--reference``, a
   cloud that TIER IV's nebula decoded from the same packets (its test ground truth, a PCD
   named by the bag time of its scan message, e.g. 1673400149711850138.pcd: the message of
   the nearest bag time, else the last one): the share of points within 5 cm of the other
   cloud, both ways, for the driver frame and for the old frame.
2. Simulated Pandar40P runs (noise-free, upright cones) on a track and seed no test uses,
   with a mounting yaw in /tf_static: every decoded point carried into base_link by the
   dataset's tf, the share of rays ending on the scene within 1 cm and the largest distance
   of a cone's points from its true surface.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / 'shared' / 'data' / 'real-lidar'
sys.path.insert(0, str(ROOT / 'tests'))

from fsai_tools.datasets.bags import BagSource  # noqa: E402
from fsai_tools.datasets.packets import PANDAR_SCAN, make_decoder, stamp_ns  # noqa: E402
from fsai_tools.datasets.packets import pandar as pd40  # noqa: E402


def _xyz(p: np.ndarray) -> np.ndarray:
    return np.stack([p['x'], p['y'], p['z']], axis=1).astype(float)


def real_pandar(reference: Path | None) -> dict:
    """The real sweeps: driver frame against the old frame turned, and against nebula's cloud."""
    cal_path = REAL / 'Pandar40P.csv'
    cal = pd40.PandarCalibration.read(cal_path)
    with BagSource([REAL / 'nebula_pandar40p']) as src:
        msgs = list(src.messages(list(src.topics)))
    rows = []
    dec = make_decoder(PANDAR_SCAN, '/pandar_packets', cal_path)
    sweeps = []
    for m in msgs:
        raw = np.stack([np.asarray(p.data, np.uint8)[:p.size] for p in m.msg.packets])
        pts, _, block_az = pd40.decode_packets(raw, np.zeros(len(raw)), cal)
        laser = np.argsort(cal.ring)[pts['ring']]
        a = np.radians(block_az / 100.0 + cal.azimuth_deg[laser])
        xy = np.hypot(pts['x'].astype(float), pts['y'])
        turned = np.stack([xy * np.sin(a), xy * np.cos(a)], axis=1)   # old (c, -s) turned +90
        old_x, old_y = xy * np.cos(a), -xy * np.sin(a)
        assert np.allclose(turned, np.stack([-old_y, old_x], axis=1))
        sweeps += dec.feed(m.msg, m.t_ns)
        rows.append({'stamp_ns': stamp_ns(m.msg.header.stamp), 'points': len(pts),
                     'max_diff_to_old_turned_m': float(np.abs(
                         turned - np.stack([pts['x'], pts['y']], axis=1)).max())})
    out: dict = {'sweeps': rows, 'reference': None}
    if reference is not None:
        import open3d as o3d

        ref = np.asarray(o3d.io.read_point_cloud(str(reference)).points, float)
        digits = ''.join(ch for ch in reference.stem if ch.isdigit())
        # nebula names its cloud by the bag time of the scan message (one sweep a message)
        stamps = np.array([m.t_ns for m in msgs])
        k = int(np.argmin(np.abs(stamps - int(digits)))) if len(digits) >= 18 else len(sweeps) - 1
        ours = _xyz(sweeps[k].points)
        out['reference'] = {'file': str(reference), 'sweep': k, 'points': len(ours),
                            'reference_points': len(ref)}
        for name, cloud in (('driver_frame', ours),
                            ('old_frame', np.stack([ours[:, 1], -ours[:, 0], ours[:, 2]], 1))):
            a_to_b = cKDTree(ref).query(cloud)[0]
            b_to_a = cKDTree(cloud).query(ref)[0]
            out['reference'][name] = {
                'ours_within_5cm_of_reference': round(float((a_to_b < 0.05).mean()), 4),
                'reference_within_5cm_of_ours': round(float((b_to_a < 0.05).mean()), 4)}
    return out


def simulated(track: str, seed: int, yaws: list[float], seconds: float) -> list[dict]:
    """simulate --lidar-packets --lidar-model pandar40p at each yaw; ingest; check the scene."""
    import test_hesai_frame as T

    from fsai_tools.cli import main
    from fsai_tools.datasets.dataset import Dataset

    out = []
    for yaw in yaws:
        with tempfile.TemporaryDirectory() as tmp:
            d = Path(tmp)
            rig = T.default_rig()
            rig.lidar = T.Lidar(T.mount_pose(1.2, -0.2, 0.6, yaw_deg=yaw), 'Pandar40P', 'hesai')
            T.simulate(T.SimOptions(track=track, out=d / 'bag', seed=seed, duration=seconds,
                                    rig=T.pandar_rig(rig, default_mount=False),
                                    lidar_packets=True, lidar_model='pandar40p',
                                    lidar=T.LidarConfig(0.0, 0.0),
                                    scene=T.SceneConfig(knocked_share=0.0, displaced_share=0.0),
                                    progress=False))
            assert main(['ingest', str(d / 'bag'), '--out', str(d / 'ds'), '--frames-from',
                         'lidar', '--lidar-calibration', str(d / 'bag' / 'Pandar40P.csv'),
                         '--quiet']) == 0
            ds = Dataset(d / 'ds')
            res = T.scene_check(ds, track, seed, seconds, list(ds.frames['frame']))
            out.append({'track': track, 'seed': seed, 'yaw_deg': yaw, 'seconds': seconds, **res})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--reference', type=Path, help="nebula's decoded cloud of the real "
                    'Pandar40P recording (PCD) to compare with, both ways')
    ap.add_argument('--track', default='random:8', help='simulated track (no test uses it)')
    ap.add_argument('--seed', type=int, default=8)
    ap.add_argument('--seconds', type=float, default=2.0)
    ap.add_argument('--yaws', default='90,30,-90,180', help='mounting yaws (deg), comma-separated')
    args = ap.parse_args()
    res = {'real_pandar40p': real_pandar(args.reference) if REAL.is_dir() else None,
           'simulated': simulated(args.track, args.seed,
                                  [float(y) for y in args.yaws.split(',') if y], args.seconds)}
    (ROOT / 'reports' / 'lidar_frames.json').write_text(json.dumps(res, indent=2))
    lines = ['# Hesai clouds in the Hesai driver frame', '',
             'Regenerate: `.venv/bin/python benchmarks/lidar_frames.py` (add `--reference '
             'FILE.pcd` for a nebula cloud of the same packets).', '']
    real = res['real_pandar40p']
    if real:
        worst = max(r['max_diff_to_old_turned_m'] for r in real['sweeps'])
        lines += [f'Real Pandar40P (TIER IV nebula test recording): {len(real["sweeps"])} sweeps '
                  f'of {min(r["points"] for r in real["sweeps"])}-'
                  f'{max(r["points"] for r in real["sweeps"])} points; each is the old fsai '
                  f'sweep turned +90 deg about z within {worst * 1e6:.1f} um (float32).', '']
        ref = real['reference']
        if ref is None:
            lines += ['No reference cloud given: the comparison with nebula was not run.', '']
        else:
            for name in ('driver_frame', 'old_frame'):
                r = ref[name]
                lines.append(f'- against {ref["file"]} (sweep {ref["sweep"]}), {name}: '
                             f'{100 * r["ours_within_5cm_of_reference"]:.1f} % of ours within '
                             f'5 cm, {100 * r["reference_within_5cm_of_ours"]:.1f} % of its')
            lines.append('')
    lines += ['Simulated Pandar40P (noise-free, upright cones), mounted at (1.2, -0.2, 0.6) m '
              'with the yaw below in /tf_static, ingested with `--frames-from lidar`: rays '
              'off the scene by more than 1 cm (those a 1 mm sideways nudge does not explain '
              'in brackets), cone points, their largest distance from the true surface in '
              'base_link, and the share of cone points within 2 cm if the cloud were in the '
              'old frame.', '',
              '| track | seed | mount yaw (deg) | sweeps | rays | off the scene (unexplained) | '
              'cone points | largest off-surface (cm) | old frame within 2 cm |',
              '|---|---|---|---|---|---|---|---|---|']
    for r in res['simulated']:
        lines.append(f'| {r["track"]} | {r["seed"]} | {r["yaw_deg"]:g} | {r["sweeps"]} | '
                     f'{r["rays"]} | {r["off_scene"]} ({r["unexplained"]}) | '
                     f'{r["cone_points"]} | {100 * r["worst_cone_error_m"]:.2f} | '
                     f'{100 * r["old_frame_cone_share"]:.1f} % |')
    (ROOT / 'reports' / 'lidar_frames.md').write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))


if __name__ == '__main__':
    main()
