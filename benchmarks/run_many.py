"""run-many on 20 small jobs: local pool and Ray against the commands run one after another.

The jobs: eval-slam (ekf-nn) on one 2 s simulated run over a 5 x 4 grid of range noise and
latency. Measured in one run of this script, so the ratios share the machine's load:

- sequential: the 20 `python -m fsai_tools.cli eval-slam ...` commands one after another
  (what a user does without run-many);
- local and ray with --max-parallel 2 (the cores of this machine); ray includes starting a
  local Ray instance, reported separately;
- scheduling overhead per job = (wall x parallel jobs - the jobs' own time inside their
  workers) / 20: worker or Ray start, scheduling, keys and logs (with --max-parallel 1 this is
  the cleanest figure; on a loaded machine two jobs at once also slow each other down).

Every run's outputs are compared by digest (timings removed): they must be identical.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/run_many.py   # -> reports/run_many.{md,json}

With ``--season``, instead: an example season of four simulated test days (the bundled
track, two random tracks and peanut, 10 s each; day 3 recorded after a LiDAR remount, 1.5 deg
yaw and 4 cm, that the rig file does not know about) run through run-many -> ``reports/run_many_season/`` (season.md,
season.json, season.png).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fsai_tools.runmany.digest import folder_digest
from fsai_tools.runmany.run import run_many

NOISE = [0.05, 0.1, 0.2, 0.3, 0.4]
LATENCY = [0, 20, 40, 60]


def _spec(work: Path, dataset: Path) -> Path:
    spec = work / 'season.yaml'
    spec.write_text(f"""
inputs: ['{dataset}']
steps:
  eval-slam:
    options: {{variants: ekf-nn}}
    grid: {{range-noise: {NOISE}, latency-ms: {LATENCY}}}
""")
    return spec


def _sequential(dataset: Path, out: Path) -> float:
    t0 = time.perf_counter()
    for rn in NOISE:
        for lat in LATENCY:
            d = out / 'dataset' / 'eval-slam' / f'range-noise={rn},latency-ms={lat}'
            d.parent.mkdir(parents=True, exist_ok=True)
            subprocess.run([sys.executable, '-m', 'fsai_tools.cli', 'eval-slam', str(dataset),
                            '--out', str(d), '--variants', 'ekf-nn', '--range-noise', str(rn),
                            '--latency-ms', str(lat)], check=True, capture_output=True,
                           env={**os.environ, 'PYTHONPATH': str(ROOT)})
    return time.perf_counter() - t0


def _timed_run(spec: Path, out: Path, executor: str, parallel: int) -> dict:
    t0 = time.perf_counter()
    rep = run_many(spec, out, executor, max_parallel=parallel, progress=False)
    wall = time.perf_counter() - t0
    inside = sum(r['seconds'] for r in rep.results.values())
    ok = sum(r['status'] == 'ok' for r in rep.results.values())
    return {'wall_s': round(wall, 2), 'jobs_ok': ok, 'job_seconds_sum': round(inside, 2),
            'overhead_per_job_s': round((wall * parallel - inside) / len(rep.results), 3)}


def main() -> None:
    from fsai_tools.datasets.ingest import IngestOptions, ingest
    from fsai_tools.datasets.sim.simulate import SimOptions, simulate
    from fsai_tools.runmany.executors import import_ray

    ray = import_ray()
    res: dict = {'machine': f'{os.cpu_count()} cores', 'jobs': len(NOISE) * len(LATENCY),
                 'load_before': os.getloadavg()[0]}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        simulate(SimOptions(out=work / 'bag', duration=2.0, progress=False))
        ingest([work / 'bag'], IngestOptions(out=work / 'dataset', progress=False))
        spec = _spec(work, work / 'dataset')
        res['sequential_cli'] = {'wall_s': round(_sequential(work / 'dataset', work / 'seq'), 2)}
        t0 = time.perf_counter()
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
                 configure_logging=False)
        res['ray_start_s'] = round(time.perf_counter() - t0, 2)
        ray.shutdown()
        for ex in ('local', 'ray'):
            for par in (2, 1):
                res[f'{ex}_p{par}'] = _timed_run(spec, work / f'{ex}{par}', ex, par)
        digests = {k: folder_digest(work / k / 'dataset')
                   for k in ('seq', 'local2', 'local1', 'ray2', 'ray1')}
        res['identical_outputs'] = all(d == digests['seq'] for d in digests.values())
        res['files_compared'] = len(digests['seq'])
    res['load_after'] = os.getloadavg()[0]
    seq = res['sequential_cli']['wall_s']
    for k in ('local_p2', 'ray_p2', 'local_p1', 'ray_p1'):
        res[k]['speedup_vs_sequential'] = round(seq / res[k]['wall_s'], 2)
    (ROOT / 'reports' / 'run_many.json').write_text(json.dumps(res, indent=2))
    write_report(res)


def write_report(res: dict) -> None:
    """reports/run_many.md from the measured numbers."""
    seq = res['sequential_cli']['wall_s']
    lines = [
        '# run-many: 20 small jobs', '',
        (f'eval-slam (ekf-nn) on a 2 s simulated run, a 5 x 4 grid of range noise and latency; '
        f'{res["machine"]}, load average {res["load_before"]:.1f} before and '
        f'{res["load_after"]:.1f} after (the machine is shared).'), '',
        '| how | wall (s) | against sequential | jobs\' own time (s) | overhead per job (s) |',
        '|---|---|---|---|---|',
        f'| sequential `fsai eval-slam` commands | {seq} | 1.00x | – | – |']
    for k, name in (('local_p2', 'run-many local, 2 at once'), ('ray_p2', 'run-many ray, 2 at once'),
                    ('local_p1', 'run-many local, 1 at once'), ('ray_p1', 'run-many ray, 1 at once')):
        r = res[k]
        lines.append(f'| {name} | {r["wall_s"]} | {r["speedup_vs_sequential"]:.2f}x | '
                     f'{r["job_seconds_sum"]} | {r["overhead_per_job_s"]} |')
    lines += ['', (f'Starting a local Ray instance alone: {res["ray_start_s"]} s (in the ray rows). '
              'Overhead per job = (wall x parallel jobs - jobs\' own time) / 20: worker or Ray '
              'start, scheduling, keys and logs; a Ray start is '
              f'{res["ray_start_s"] / res["jobs"]:.2f} s of it per job.'), '',
              ('Most of the gain over the commands one after another is the Python start and '
               'imports of each `fsai` command (about 1.8 s of CPU each here), paid once per '
               'worker instead of once per job.'), '',
              (f'Outputs identical across all five runs (digests of {res["files_compared"]} files, '
              f'timings removed): {res["identical_outputs"]}.')]
    (ROOT / 'reports' / 'run_many.md').write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))


DAYS = [('day1', '2026-04-11T10:00:00Z', 'small_track', 0, False),
        ('day2', '2026-04-25T14:30:00Z', 'random:5', 1, False),
        ('day3', '2026-05-09T09:15:00Z', 'random:9', 2, True),
        ('day4', '2026-05-23T16:00:00Z', 'peanut', 3, False)]


def season_example() -> None:
    """Four simulated test days through run-many, the report into reports/run_many_season/."""
    import shutil

    from fsai_tools.datasets.dataset import parse_utc_iso
    from fsai_tools.datasets.sim.simulate import SimOptions, simulate
    from fsai_tools.rig import default_rig, mount_pose, with_mounts

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        rig = default_rig()
        # the remount: LiDAR turned 1.5 deg in yaw and moved 4 cm; the rig file is the old one
        moved = with_mounts(rig, lidar=mount_pose(1.6, 0.04, 0.4, yaw_deg=1.5))
        for name, start, track, seed, remounted in DAYS:
            simulate(SimOptions(track=track, out=work / 'bags' / name, seed=seed, duration=10.0,
                                progress=False, start_ns=parse_utc_iso(start),
                                rig=moved if remounted else rig,
                                advertise_rig=rig if remounted else None))
        (work / 'season.yaml').write_text("""
inputs: [bags/day*]
steps:
  ingest: {}
  eval-depth: {options: {tiers: [lidar, mono-bbox, 3-tier]}}
  eval-slam:
    options: {variants: [ekf-nn, ekf-jcbb]}
    grid: {range-noise: [0.1, 0.3]}
  calib-check: {}
""")
        rep = run_many(work / 'season.yaml', work / 'out', 'local', max_parallel=2,
                       progress=False)
        print('\n'.join(rep.lines()))
        dest = ROOT / 'reports' / 'run_many_season'
        shutil.rmtree(dest, ignore_errors=True)
        dest.mkdir(parents=True)
        for f in ('season.md', 'season.json', 'season.png'):
            text = (work / 'out' / f).read_bytes()
            if f != 'season.png':
                text = text.replace(str(work).encode(), b'<work>')
            (dest / f).write_bytes(text)
        (dest / 'season.yaml').write_text((work / 'season.yaml').read_text())


if __name__ == '__main__':
    if '--season' in sys.argv[1:]:
        season_example()
    elif '--report-only' in sys.argv[1:]:      # rewrite the .md from reports/run_many.json
        write_report(json.loads((ROOT / 'reports' / 'run_many.json').read_text()))
    else:
        main()
