"""calib-check speed on a 30 s recording (goal: under 30 s on 2 cores), with and without a
stale rig. Writes reports/calib.{json,md}.

    .venv/bin/python benchmarks/calib.py
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

from fsai_tools.datasets.ingest import IngestOptions, ingest
from fsai_tools.datasets.sim.simulate import SimOptions, simulate
from fsai_tools.evals.calib import CalibOptions, run_calib_check
from fsai_tools.rig import default_rig, mount_pose, with_mounts

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    rig = default_rig()
    stale = with_mounts(rig, lidar=mount_pose(1.63, 0.0, 0.40, yaw_deg=2.0))
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, adv, off in (('as calibrated', None, 0.0), ('stale rig, 30 ms', stale, 30.0)):
            d = Path(tmp) / name.replace(' ', '_').replace(',', '')
            simulate(SimOptions(track='FSDS_Training', out=d / 'bag', duration=30.0,
                                advertise_rig=adv, time_offset_ms=off, progress=False))
            ingest([d / 'bag'], IngestOptions(out=d / 'ds', progress=False, tolerance_ms=60))
            t0 = time.perf_counter()
            r = run_calib_check(CalibOptions(d / 'ds')).to_json()
            wall = time.perf_counter() - t0
            res[name] = {'wall_s': round(wall, 2), 'overall': r['overall'],
                         'checks': {c['name']: c['status'] for c in r['checks']},
                         'cones': r['checks'][0]['detail'].get('n_cones')}
            print(name, res[name])
    (ROOT / 'reports').mkdir(exist_ok=True)
    (ROOT / 'reports' / 'calib.json').write_text(json.dumps(res, indent=2))
    lines = ['# calib-check speed', '', '30 s simulated recordings on FSDS_Training, 2-core machine.',
             '', '| recording | wall (s) | cones used | overall |', '|---|---|---|---|']
    lines += [f'| {k} | {v["wall_s"]} | {v["cones"]} | {v["overall"]} |' for k, v in res.items()]
    lines.append('\nGoal: under 30 s for a 30 s recording.')
    (ROOT / 'reports' / 'calib.md').write_text('\n'.join(lines) + '\n')


if __name__ == '__main__':
    main()
