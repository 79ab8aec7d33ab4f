"""calib-check against the simulator's faults: how close the correction comes back.

Three recordings (simulated once, ingested and checked with the code on PYTHONPATH):
``remount`` (small_track seed 1, 12 s: LiDAR turned 1/-1/2 deg and moved 2 cm, camera 4 cm
higher, camera stamps 30 ms late; ingested with ``--tolerance-ms 60`` as tests/test_calib.py),
``combined`` (``random:23``, 10 s: LiDAR turned 1.5 deg about z and 1 deg about x, moved 4 cm,
camera 45 ms late; ingested with default options) and ``clean`` (small_track seed 0, 8 s,
as calibrated). Writes reports/calib_faults.{json,md} unless ``--no-report``.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/calib_faults.py --work /tmp/calib_faults
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from fsai_tools.datasets.ingest import IngestOptions, ingest
from fsai_tools.datasets.sim.simulate import SimOptions, simulate
from fsai_tools.evals.calib import CalibOptions, run_calib_check
from fsai_tools.geometry import invert_T, matrix_to_rpy
from fsai_tools.rig import default_rig, mount_pose, with_mounts

ROOT = Path(__file__).resolve().parents[1]

# name: (track, seed, seconds, lidar mount (x, y, z, roll, pitch, yaw), camera dz m, offset ms,
#        ingest tolerance ms)
CASES = {
    'remount': ('small_track', 1, 12.0, (1.63, -0.02, 0.43, 1.0, -1.0, 2.0), 0.04, 30.0, 60.0),
    'combined': ('random:23', 3, 10.0, (1.66, 0.02, 0.42, 1.0, 0.0, 1.5), 0.0, 45.0, 20.0),
    'clean': ('small_track', 0, 8.0, None, 0.0, 0.0, 20.0),
}


def _simulate(work: Path, name: str) -> Path:
    track, seed, secs, lidar, dz, off, _ = CASES[name]
    bag = work / name / 'bag'
    bag.parent.mkdir(parents=True, exist_ok=True)
    if (bag / 'metadata.yaml').exists():
        return bag
    rig = default_rig()
    adv = None
    if lidar is not None:
        cam = rig.left.T_base_cam.copy()
        cam[2, 3] += dz
        x, y, z, r, p, yw = lidar
        adv = with_mounts(rig, left=cam, lidar=mount_pose(x, y, z, r, p, yw))
    simulate(SimOptions(track=track, out=bag, seed=seed, duration=secs, advertise_rig=adv,
                        time_offset_ms=off, progress=False, force=True))
    return bag


def _truth(name: str) -> dict[str, float] | None:
    _, _, _, lidar, dz, off, _ = CASES[name]
    if lidar is None:
        return None
    rig = default_rig()
    t = rig.lidar.T_base_lidar @ invert_T(mount_pose(*lidar))
    return {'rpy_deg': np.degrees(matrix_to_rpy(t[:3, :3])).tolist(),
            'translation_cm': (100 * t[:3, 3]).tolist(), 'camera_height_cm': -100 * dz,
            'camera_late_ms': off}


def run_case(work: Path, name: str, tag: str) -> dict:
    """Ingest (with the code on the path) and check one recording."""
    bag = _simulate(work, name)
    ds = work / name / f'ds-{tag}'
    ingest([bag], IngestOptions(out=ds, progress=False, force=True,
                                tolerance_ms=CASES[name][6]))
    t0 = time.perf_counter()
    res = run_calib_check(CalibOptions(ds)).to_json()
    wall = time.perf_counter() - t0
    checks = {c['name']: c for c in res['checks']}
    out = {'overall': res['overall'], 'wall_s': round(wall, 2),
           'status': {k: c['status'] for k, c in checks.items()}}
    truth = _truth(name)
    lc = checks.get('lidar-camera', {}).get('detail', {})
    if truth is not None and 'rotation_rpy_deg' in lc:
        out['rotation_error_deg'] = float(np.abs(np.array(lc['rotation_rpy_deg'])
                                                 - truth['rpy_deg']).max())
        out['translation_error_cm'] = float(np.abs(np.array(lc['translation_cm'])
                                                   - truth['translation_cm']).max())
        out['camera_height_error_cm'] = abs(lc['camera_height_cm'] - truth['camera_height_cm'])
        to = checks.get('time-offset', {}).get('detail', {})
        if 'camera_late_ms' in to:
            out['time_offset_error_ms'] = abs(to['camera_late_ms'] - truth['camera_late_ms'])
    out['n_cones'] = lc.get('n_cones')
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument('--work', type=Path, default=Path('/tmp/calib_faults'))
    ap.add_argument('--tag', default='now')
    ap.add_argument('--no-report', action='store_true')
    a = ap.parse_args()
    res = {name: run_case(a.work, name, a.tag) for name in CASES}
    print(json.dumps(res, indent=2))
    if a.no_report:
        return
    (ROOT / 'reports').mkdir(exist_ok=True)
    (ROOT / 'reports' / 'calib_faults.json').write_text(json.dumps(res, indent=2))
    lines = ['# calib-check on the simulator\'s faults', '',
             '| recording | overall | rotation err (deg) | translation err (cm) | camera height '
             'err (cm) | time offset err (ms) | cones |', '|---|---|---|---|---|---|---|']
    for k, v in res.items():
        def f(key: str) -> str:
            return f'{v[key]:.3f}' if key in v else '–'
        lines.append(f'| {k} | {v["overall"]} | {f("rotation_error_deg")} | '
                     f'{f("translation_error_cm")} | {f("camera_height_error_cm")} | '
                     f'{f("time_offset_error_ms")} | {v["n_cones"]} |')
    (ROOT / 'reports' / 'calib_faults.md').write_text('\n'.join(lines) + '\n')


if __name__ == '__main__':
    main()
