"""fsai run-many: SPEC validation, keyed jobs, local and Ray executors, the season report.

Real parts throughout: two short simulated recordings (the bundled track and a random one,
with their own start times) are ingested by run-many itself; the Ray tests run on a
two-node cluster simulated on this machine (``ray.cluster_utils.Cluster``), one per module.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fsai_tools.cli import main
from fsai_tools.datasets.dataset import parse_utc_iso
from fsai_tools.runmany.digest import folder_digest
from fsai_tools.runmany.run import run_many

REPO = Path(__file__).resolve().parents[1]
STARTS = {'day1': '2026-05-14T09:30:00Z', 'day2': '2026-06-02T14:00:00Z'}

@pytest.fixture(scope='module')
def season(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with bags/day1 (small_track) and bags/day2 (random:11), 2 s each."""
    from fsai_tools.datasets.sim.simulate import SimOptions, simulate

    d = tmp_path_factory.mktemp('season')
    for (name, start), track, seed in zip(STARTS.items(), ('small_track', 'random:11'), (0, 3)):
        simulate(SimOptions(track=track, out=d / 'bags' / name, seed=seed, duration=2.0,
                            progress=False, start_ns=parse_utc_iso(start)))
    (d / 'season.yaml').write_text(_spec_with_bad())
    return d


def _spec_with_bad() -> str:
    return """
inputs: [bags/day*]
steps:
  - ingest: {}
  - eval-depth: {options: {tiers: mono-bbox, max-frames: 6}}
  - eval-slam:
      options: {variants: ekf-nn}
      grid: {range-noise: [0.1, 0.3]}
  - calib-check: {}
  - eval-slam: {name: bad-slam, options: {variants: ekf-nn, cones: bogus}}
"""


@pytest.fixture(scope='module')
def local_run(season: Path) -> tuple[Path, object, float]:
    t0 = time.perf_counter()
    out = season / 'out-local'
    rep = run_many(season / 'season.yaml', out, 'local', max_parallel=2, progress=False)
    # later tests add to out-local: keep what this run wrote, for the Ray comparison
    snap = {'digest': folder_digest(out),
            'season': (out / 'season.json').read_text().replace(str(out), '<DIR>')}
    return out, rep, time.perf_counter() - t0, snap


def _run_cli(args: list[str], capsys: pytest.CaptureFixture) -> tuple[int, str, str]:
    code = main(args)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


# ------------------------------------------------------------------ bad SPECs

BAD = [
    ('steps: {eval-slam: {}}\n', 'inputs: missing'),
    ('inputs: [bags/day*]\nsteps: {ingest: {}, eval-slamm: {}}\n',
     "steps.eval-slamm: unknown step"),
    ('inputs: [bags/day*]\nsteps: {ingest: {}, eval-slam: {options: {rang-noise: 1}}}\n',
     'steps.eval-slam.options.rang-noise: fsai eval-slam has no option --rang-noise'),
    ('inputs: [bags/day*]\nsteps: {ingest: {}, eval-slam: {grid: {latency: [0, 60]}}}\n',
     'steps.eval-slam.grid.latency: fsai eval-slam has no option --latency'),
    ('inputs: [bags/nope*]\nsteps: {ingest: {}}\n', "inputs[0]: 'bags/nope*' matches nothing"),
    ('inputs: [bags/day*]\nsteps: {eval-slam: {}}\n', 'inputs: '),
    ('inputs: [bags/day*]\nsteps: {ingest: {options: {out: x}}}\n',
     'steps.ingest.options.out: --out is set by run-many'),
    ('inputs: [bags/day*]\nsteps: {ingest: {}, eval-slam: {options: {range-noise: abc}}}\n',
     'steps.eval-slam: '),
    ('inputs: [bags/day*]\nsteps: {ingest: {}, eval-slam: {grid: {range-noise: 0.1}}}\n',
     'steps.eval-slam.grid.range-noise: a grid gives a non-empty list'),
    ('inputs: [bags/day*]\nsteps: {ingest: {}, eval-slam: {options: {cones: "{detect}"}}}\n',
     '{detect} names no earlier step'),
    ('inputs: [bags/day*]\nsteps: {ingest: {}}\nextra: 1\n', 'extra: unknown key'),
    ('inputs: [bags/day*]\nsteps: {ingest: {}, eval-slam: {option: {}}}\n',
     'steps.eval-slam.option: unknown key'),
]


@pytest.mark.parametrize(('text', 'expect'), BAD)
def test_bad_spec_fails_before_any_job(season: Path, tmp_path: Path, text: str, expect: str,
                                       capsys: pytest.CaptureFixture) -> None:
    spec = season / f'bad-{abs(hash(text))}.yaml'
    spec.write_text(text)
    out = tmp_path / 'out'
    code, _stdout, err = _run_cli(['run-many', str(spec), '--out', str(out)], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and expect in lines[0] and str(spec) in lines[0], err
    assert 'Traceback' not in err
    assert not out.exists()          # nothing started, nothing created


def test_ray_missing_says_how_to_install(season: Path, tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch,
                                         capsys: pytest.CaptureFixture) -> None:
    monkeypatch.setitem(sys.modules, 'ray', None)        # import ray raises ImportError
    spec = season / 'ok.yaml'
    spec.write_text('inputs: [bags/day1]\nsteps: {ingest: {}}\n')
    code, _, err = _run_cli(['run-many', str(spec), '--out', str(tmp_path / 'o'),
                             '--executor', 'ray'], capsys)
    assert code == 2 and "pip install 'fsai-tools[ray]'" in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / 'o').exists()


# ------------------------------------------------------------------ local executor

def test_local_run_results_and_season(local_run: tuple) -> None:
    out, rep, _, _ = local_run
    res = rep.results
    assert len(res) == 2 * 6
    for day in STARTS:
        for job in ('dataset', 'eval-depth', 'eval-slam/range-noise=0.1',
                    'eval-slam/range-noise=0.3'):
            assert res[f'{day}/{job}']['status'] == 'ok', res[f'{day}/{job}']
    # calib-check: day1's 2 s see too few cones (exit 3, a result, not a failure); day2 passes
    for day, code, overall in (('day1', 3, 'cannot-tell'), ('day2', 0, 'pass')):
        assert res[f'{day}/calib-check']['status'] == ('result' if code else 'ok')
        assert res[f'{day}/calib-check']['exit_code'] == code
        assert json.loads((out / day / 'calib-check.json').read_text())['overall'] == overall
    for day, start in STARTS.items():
        # the failing job is reported with its error line; the others went on
        bad = res[f'{day}/bad-slam']
        assert bad['status'] == 'failed' and '--cones bogus: not gt, a tier' in bad['error']
        assert not (out / day / 'bad-slam').exists()
        meta = json.loads((out / day / 'dataset' / 'dataset.json').read_text())
        assert parse_utc_iso(meta['start_time']) == parse_utc_iso(start)
    assert any('FAILED day1/bad-slam' in line for line in rep.lines())
    s = json.loads((out / 'season.json').read_text())
    assert [d['input'] for d in s['datasets']] == ['day1', 'day2']
    g = s['depth']['eval-depth']['default']
    for i, pooled in enumerate(g['pooled']):
        assert pooled['n'] == sum(g['per_dataset'][d][i]['n'] for d in STARTS)
        lo, hi = pooled['avg_error_pct_ci95']
        assert lo < pooled['avg_error_pct'] < hi
    assert set(s['slam']['eval-slam']) == {'range-noise=0.1', 'range-noise=0.3'}
    assert [(c['day'], c['overall']) for c in s['calib']] == [('2026-05-14', 'cannot-tell'),
                                                               ('2026-06-02', 'pass')]
    md = (out / 'season.md').read_text()
    assert '## Table 1: eval-depth' in md and '## calib-check per day' in md
    assert (out / 'season.png').stat().st_size > 10_000
    assert not list(out.rglob('.*.tmp*')) and not list((out / '.runmany' / 'tmp').iterdir())


def test_pooled_table1_of_one_run_is_that_run(local_run: tuple) -> None:
    from fsai_tools.runmany.season import pooled_table1

    run = local_run[0] / 'day2' / 'eval-depth'
    rows = json.loads((run / 'table1.json').read_text())
    pooled = pooled_table1([run], [r['tier'] for r in rows])
    for r, p in zip(rows, pooled):
        for k in ('n', 'n_estimated', 'avg_error_pct', 'median_error_pct', 'pct_lt10_all',
                  'avg_error_pct_ci95'):
            assert p[k] == pytest.approx(r[k], nan_ok=True), k
        for b, v in r['by_distance'].items():
            for k in ('n', 'avg_error_pct', 'pct_lt10_all', 'avg_error_pct_ci95'):
                assert p['by_distance'][b][k] == pytest.approx(v[k], nan_ok=True), (b, k)


def test_job_writes_what_its_command_writes_alone(local_run: tuple, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture) -> None:
    out = local_run[0]
    alone = tmp_path / 'alone'
    code, _, err = _run_cli(['eval-slam', str(out / 'day1' / 'dataset'), '--out', str(alone),
                             '--variants', 'ekf-nn', '--range-noise', '0.3'], capsys)
    assert code == 0, err
    assert folder_digest(alone) == folder_digest(out / 'day1' / 'eval-slam' / 'range-noise=0.3')


def test_rerun_skips_up_to_date_and_runs_only_new_grid_points(
        local_run: tuple, season: Path, capsys: pytest.CaptureFixture) -> None:
    out = local_run[0]
    before = folder_digest(out / 'day1')
    rep = run_many(season / 'season.yaml', out, 'local', max_parallel=1, progress=False)
    st = {k: r['status'] for k, r in rep.results.items()}
    assert st['day1/bad-slam'] == 'failed'                     # failed jobs are retried
    assert all(v == 'skipped' for k, v in st.items() if not k.endswith('bad-slam'))
    assert rep.results['day1/calib-check']['exit_code'] == 3   # the stored result is kept
    assert folder_digest(out / 'day1') == before
    wider = season / 'wider.yaml'
    wider.write_text(_spec_with_bad().replace('[0.1, 0.3]', '[0.1, 0.3, 0.5]')
                     .replace('  - eval-slam: {name: bad-slam, options: {variants: ekf-nn, '
                              'cones: bogus}}\n', ''))
    rep = run_many(wider, out, 'local', max_parallel=1, progress=False)
    ran = sorted(k for k, r in rep.results.items() if r['status'] == 'ok')
    assert ran == ['day1/eval-slam/range-noise=0.5', 'day2/eval-slam/range-noise=0.5']
    # the same output asked for with other options is refused without --force
    other = season / 'other.yaml'
    other.write_text('inputs: [bags/day1]\nsteps:\n  ingest: {}\n  eval-slam: {options: '
                     '{variants: ekf-nn-maha}, grid: {range-noise: [0.1]}}\n')
    code, stdout, _ = _run_cli(['run-many', str(other), '--out', str(out)], capsys)
    assert code == 1 and 'exists with other options or inputs; pass --force' in stdout
    run = out / 'day1' / 'eval-slam' / 'range-noise=0.1'
    assert (run / 'ekf-nn.tum').is_file()                      # refused: left as it was
    code, stdout, _ = _run_cli(['run-many', str(other), '--out', str(out), '--force',
                                '--max-parallel', '1'], capsys)
    assert code == 0 and '1 ran' in stdout
    assert (run / 'ekf-nn-maha.tum').is_file() and not (run / 'ekf-nn.tum').exists()


def test_second_run_many_into_the_same_folder_fails_fast(local_run: tuple, season: Path,
                                                         capsys: pytest.CaptureFixture) -> None:
    from fsai_tools.runmany.jobs import run_lock

    with run_lock(local_run[0]):
        code, _, err = _run_cli(['run-many', str(season / 'season.yaml'), '--out',
                                 str(local_run[0])], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert 'another run-many is writing here' in err


# ------------------------------------------------------------------ Ray

@pytest.fixture(scope='module')
def cluster() -> object:
    """Two Ray nodes of one CPU each on this machine."""
    pytest.importorskip('ray')
    from ray.cluster_utils import Cluster

    os.environ['PYTHONPATH'] = os.pathsep.join([str(REPO), os.environ.get('PYTHONPATH', '')])
    c = Cluster(initialize_head=True, head_node_args={
        'num_cpus': 1, 'object_store_memory': 80 * 2**20, 'include_dashboard': False})
    c.add_node(num_cpus=1, object_store_memory=80 * 2**20)
    c.wait_for_nodes()
    yield c
    c.shutdown()


def test_ray_two_nodes_same_results_as_local(local_run: tuple, season: Path, cluster: object
                                             ) -> None:
    _local_out, local_rep, _, snap = local_run
    out = season / 'out-ray'
    rep = run_many(season / 'season.yaml', out, 'ray', address=cluster.address,
                   progress=False)
    assert {k: r['status'] for k, r in rep.results.items()} == \
        {k: r['status'] for k, r in local_rep.results.items()}
    nodes = {r.get('node') for r in rep.results.values() if r['status'] in ('ok', 'result')}
    assert len(nodes) == 2                       # both nodes ran jobs
    a, b = snap['digest'], folder_digest(out)     # every file, timings and DIR removed
    assert a == b and len(a) > 40
    assert json.loads(snap['season']) == json.loads(
        (out / 'season.json').read_text().replace(str(out), '<DIR>'))


def test_eval_depth_frames_on_ray_same_as_local(local_run: tuple, tmp_path: Path,
                                                cluster: object) -> None:
    from fsai_tools.evals.depth import DepthOptions, run_eval_depth

    ds = local_run[0] / 'day2' / 'dataset'
    for ex in ('local', 'ray'):
        run_eval_depth(DepthOptions(dataset=ds, out=tmp_path / ex, tiers=('mono-bbox',),
                                    max_frames=12, progress=False, workers=2, executor=ex,
                                    address=cluster.address))
    assert folder_digest(tmp_path / 'local') == folder_digest(tmp_path / 'ray')


def test_killed_ray_worker_leaves_nothing_and_rerun_finishes(local_run: tuple, season: Path,
                                                             cluster: object) -> None:
    spec = season / 'kill.yaml'
    spec.write_text(f"""
inputs: ['{local_run[0]}/day*/dataset']
steps:
  eval-depth: {{options: {{tiers: lidar, max-frames: 7}}}}
  eval-slam: {{options: {{variants: ekf-nn}}}}
""")
    out = season / 'out-kill'
    proc = subprocess.Popen([sys.executable, '-m', 'fsai_tools.cli', 'run-many', str(spec),
                             '--out', str(out), '--executor', 'ray', '--address',
                             cluster.address, '--max-parallel', '2'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, 'PYTHONPATH': str(REPO)})
    marker = out / '.runmany' / 'running' / 'day1-dataset__eval-depth.json'   # written at job start
    t0 = time.time()
    while not marker.is_file() and time.time() - t0 < 90 and proc.poll() is None:
        time.sleep(0.05)
    assert marker.is_file(), proc.communicate()
    time.sleep(1.0)                       # into the job: imports done, frames being run
    os.kill(json.loads(marker.read_text())['pid'], signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 1, stdout + stderr
    assert 'FAILED day1-dataset/eval-depth: error: its Ray worker died' in stdout
    d1, d2 = out / 'day1-dataset', out / 'day2-dataset'
    assert not (d1 / 'eval-depth').exists()                 # no half-written run folder
    assert not list(d1.glob('.eval-depth.tmp*')) + list(d1.glob('.eval-depth.old*'))  # no temp
    assert (d2 / 'eval-depth' / 'table1.json').is_file()
    assert not list((out / '.runmany' / 'tmp').glob('*')) and not marker.exists()
    rep = run_many(spec, out, 'ray', address=cluster.address, progress=False)
    st = {k: r['status'] for k, r in rep.results.items()}
    assert st == {'day1-dataset/eval-depth': 'ok', 'day1-dataset/eval-slam': 'skipped',
                  'day2-dataset/eval-depth': 'skipped', 'day2-dataset/eval-slam': 'skipped'}
    assert (d1 / 'eval-depth' / 'table1.json').is_file()


def test_ray_task_error_comes_back_as_its_own_one_line_error(tmp_path: Path,
                                                             cluster: object) -> None:
    from fsai_tools.datasets.dataset import Dataset, DatasetError
    from fsai_tools.runmany.executors import frame_map

    with pytest.raises(DatasetError, match=r'not a dataset \(no dataset.json\)') as err:
        list(frame_map(Dataset, [str(tmp_path)], len, [], 1, 'ray', cluster.address))
    assert '\n' not in str(err.value) and 'Traceback' not in str(err.value)


def test_digest_ignores_timings_and_nothing_else(tmp_path: Path) -> None:
    table = '| variant | ATE (m) | runtime (s) |\n|---|---|---|\n| ekf-nn | {ate} | {rt} |\n'
    for name, ate, rt in (('a', 0.1, 1.0), ('b', 0.1, 2.5), ('c', 0.2, 1.0)):
        d = tmp_path / name
        d.mkdir()
        (d / 'slam.json').write_text(json.dumps([{'ate_rmse_m': ate, 'runtime_s': rt,
                                                  'dataset': str(d / 'ds')}]))
        (d / 'slam.md').write_text(table.format(ate=ate, rt=rt))
    a, b, c = (folder_digest(tmp_path / n) for n in 'abc')
    assert a == b
    assert a['slam.json'] != c['slam.json'] and a['slam.md'] != c['slam.md']


def test_inputs_are_named_by_their_shortest_distinct_path() -> None:
    from fsai_tools.runmany.spec import _input_names

    paths = [Path('/d/day1/run1'), Path('/d/day2/run1'), Path('/d/day2/run2'), Path('/x/old')]
    assert _input_names(paths) == ['day1-run1', 'day2-run1', 'run2', 'old']
