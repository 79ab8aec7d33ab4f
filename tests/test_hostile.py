"""The hostile-input corpus: every command against careless and hostile input.

Each case asserts the exit code, exactly one stderr line naming the file or option, no
traceback and no bug-handler exit, no temporary leftovers, nothing created and the inputs
unchanged by hash (see ``hostile.py``). The good inputs are one short simulated run, built
once; every bad input is built by its case.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hostile import ROOT, Case, World, invoke, leftovers, run_case, sha, stat_tree

W = World  # annotation shorthand

# ------------------------------------------------------------------ the world (good inputs)


@pytest.fixture(scope='module')
def world(tmp_path_factory: pytest.TempPathFactory) -> World:
    """A 3 s simulated run, its dataset, an eval-depth run, a curve, a rig, a track, an image set."""
    from fsai_tools.datasets.export import export
    from fsai_tools.datasets.ingest import IngestOptions, ingest
    from fsai_tools.datasets.sim.simulate import SimOptions, simulate
    from fsai_tools.evals.depth import DepthOptions, run_eval_depth, run_fit_curve
    from fsai_tools.rig import default_rig, save_rig

    root = tmp_path_factory.mktemp('world')
    simulate(SimOptions(track='small_track', out=root / 'bag', seed=5, duration=3.0,
                        progress=False))
    ingest([root / 'bag'], IngestOptions(out=root / 'dataset', progress=False))
    run_eval_depth(DepthOptions(root / 'dataset', root / 'depth', tiers=('lidar',),
                                progress=False, workers=1))
    run_fit_curve(root / 'dataset').curve.save(root / 'curve.json')
    save_rig(default_rig(), root / 'rig.yaml')
    shutil.copy(ROOT / 'fsai_tools' / 'data' / 'tracks' / 'small_track.csv', root / 'track.csv')
    export('yolo', root / 'dataset', root / 'yolo')
    w = World(root=root, bag=root / 'bag', dataset=root / 'dataset', depth_run=root / 'depth',
              curve=root / 'curve.json', rig=root / 'rig.yaml', track=root / 'track.csv',
              image_set=root / 'yolo')
    w.extra['hash'] = sha(root)  # type: ignore[assignment]
    return w


# ------------------------------------------------------------------ builders of bad inputs


def copy_dataset(w: W, d: Path, name: str = 'ds') -> Path:
    """A private copy of the good dataset: tables and metadata copied, images and clouds
    hard-linked (inside the copy, as containment wants; replace a file, never write into it)."""
    dst = d / name
    dst.mkdir()
    for p in w.dataset.iterdir():
        if p.is_dir():
            shutil.copytree(p, dst / p.name, copy_function=os.link)
        else:
            shutil.copy(p, dst / p.name)
    return dst


def junk(path: Path, n: int = 3000, seed: int = 0) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(np.random.default_rng(seed).bytes(n))
    return path


def cut(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[:int(len(data) * keep)])


def drop_column(path: Path, col: str) -> None:
    pd.read_parquet(path).drop(columns=[col]).to_parquet(path, index=False)


def retype_column(path: Path, col: str) -> None:
    df = pd.read_parquet(path)
    df[col] = [f'x{i}' for i in range(len(df))]
    df.to_parquet(path, index=False)


def bad_dataset(kind: str) -> object:
    """A setup that copies the dataset into the case folder and damages it."""
    def setup(w: W, d: Path) -> None:
        ds = copy_dataset(w, d)
        if kind == 'frames-cut':
            cut(ds / 'frames.parquet')
        elif kind == 'frames-junk':
            junk(ds / 'frames.parquet')
        elif kind == 'frames-nocol':
            drop_column(ds / 'frames.parquet', 't_ns')
        elif kind == 'frames-type':
            retype_column(ds / 'frames.parquet', 'frame')
        elif kind == 'labels-cut':
            cut(ds / 'labels.parquet', 0.3)
        elif kind == 'labels-nocol':
            drop_column(ds / 'labels.parquet', 'x2')
        elif kind == 'labels-empty':
            (ds / 'labels.parquet').write_bytes(b'')
        elif kind == 'odom-cut':
            cut(ds / 'odometry.parquet')
        elif kind == 'odom-missing':
            (ds / 'odometry.parquet').unlink()
        elif kind == 'meta-junk':
            (ds / 'dataset.json').write_text('{"schema_version": 1,')
        elif kind == 'meta-list':
            (ds / 'dataset.json').write_text('[1, 2]')
        elif kind == 'meta-binary':
            junk(ds / 'dataset.json')
        elif kind == 'meta-schema':
            meta = json.loads((ds / 'dataset.json').read_text())
            (ds / 'dataset.json').write_text(json.dumps({**meta, 'schema_version': 99}))
        elif kind == 'rig-D':
            text = (ds / 'rig.yaml').read_text().replace('D:\n    - 0.0', 'D:\n    - abc', 1)
            (ds / 'rig.yaml').write_text(text)
        elif kind in ('image', 'cloud'):
            # one frame's image (or cloud) replaced by junk (a new file: the link is dropped)
            f = pd.read_parquet(ds / 'frames.parquet')
            rel = f['left' if kind == 'image' else 'cloud'].iloc[0]
            (ds / rel).unlink()
            junk(ds / rel, 500)
        else:
            raise AssertionError(kind)
    return setup


def rig_file(kind: str) -> object:
    def setup(w: W, d: Path) -> None:
        text = w.rig.read_text()
        if kind == 'D':
            text = text.replace('D:\n    - 0.0', 'D:\n    - abc', 1)
        elif kind == 'K-nan':
            text = text.replace('- 530.0', '- .nan', 1)
        elif kind == 'binary':
            junk(d / 'rig.yaml')
            return
        elif kind == 'yaml':
            text = 'cameras: [unclosed'
        (d / 'rig.yaml').write_text(text)
    return setup


def curve_file(kind: str) -> object:
    def setup(w: W, d: Path) -> None:
        c = json.loads(w.curve.read_text())
        if kind == 'json':
            (d / 'curve.json').write_text('{"small": ')
            return
        if kind == 'nan':
            c['small']['a'] = float('nan')
        elif kind == 'nocam':
            c.pop('camera')
        elif kind == 'binary':
            junk(d / 'curve.json')
            return
        (d / 'curve.json').write_text(json.dumps(c))
    return setup


def detections(kind: str) -> object:
    def setup(w: W, d: Path) -> None:
        f = pd.read_parquet(w.dataset / 'labels.parquet')
        det = f[['frame', 'cls', 'x1', 'y1', 'x2', 'y2']].copy()
        det['score'] = 0.9
        if kind == 'nocol':
            det = det.drop(columns=['score'])
        elif kind == 'nan':
            det.loc[det.index[0], 'score'] = np.nan
        det.to_parquet(d / 'detections.parquet', index=False)
        if kind == 'cut':
            cut(d / 'detections.parquet')
    return setup


def estimates(kind: str) -> object:
    def setup(w: W, d: Path) -> None:
        shutil.copytree(w.depth_run, d / 'est')
        p = d / 'est' / 'estimates.parquet'
        if kind == 'cut':
            cut(p)
        elif kind == 'nocol':
            drop_column(p, 'tier')
        elif kind == 'table-junk':
            (d / 'est' / 'table1.json').write_text('[{"tier": ')
        elif kind == 'table-rows':
            (d / 'est' / 'table1.json').write_text('[{"name": 1}]')
        elif kind == 'slam':
            (d / 'slam').mkdir()
            (d / 'slam' / 'slam.json').write_text('[{"variant": "ekf-nn"}]')
    return setup


def pred_files(kind: str) -> object:
    def setup(w: W, d: Path) -> None:
        p = d / 'pred'
        p.mkdir()
        frame = int(pd.read_parquet(w.dataset / 'frames.parquet')['frame'].iloc[0])
        line = {'text': '0 0.5 0.5 abc 0.1 0.9', 'count': '0 0.5 0.5 0.1', 'class': '9 0.5 0.5 0.1 0.1 0.9',
                'nan': '0 nan 0.5 0.1 0.1 0.9', 'neg': '0 0.5 0.5 -0.1 0.1 0.9'}.get(kind)
        if kind == 'binary':
            junk(p / f'{frame}.txt')
        elif kind == 'frame':
            (p / '999999.txt').write_text('0 0.5 0.5 0.1 0.1 0.9\n')
        elif kind == 'name':
            (p / 'abc.txt').write_text('0 0.5 0.5 0.1 0.1 0.9\n')
        elif line is not None:
            (p / f'{frame}.txt').write_text(line + '\n')
    return setup


def existing(*names: str, folder: bool = False) -> object:
    """Outputs that exist already (a file with known bytes, or a folder with one)."""
    def setup(w: W, d: Path) -> None:
        for n in names:
            p = d / n
            if folder or not Path(n).suffix:
                p.mkdir(parents=True)
                (p / 'keep.txt').write_text('precious')
            else:
                p.write_text('precious')
    return setup


def chain(*fns: object) -> object:
    def setup(w: W, d: Path) -> None:
        for f in fns:
            f(w, d)  # type: ignore[operator]
    return setup


# ------------------------------------------------------------------ the corpus

BASE: dict[str, object] = {
    'simulate': lambda w, d: ['simulate', '--out', d / 'bag', '--quiet'],
    'ingest': lambda w, d: ['ingest', w.bag, '--out', d / 'ds', '--quiet'],
    'show': lambda w, d: ['show', w.dataset, '--out', d / 'look'],
    'fit-curve': lambda w, d: ['fit-curve', w.dataset],
    'eval-depth': lambda w, d: ['eval-depth', w.dataset, '--out', d / 'run', '--quiet'],
    'eval-slam': lambda w, d: ['eval-slam', w.dataset, '--out', d / 'run'],
    'eval-keypoints': lambda w, d: ['eval-keypoints', w.dataset, '--weights', 'rektnet-sim'],
    'train-yolo': lambda w, d: ['train', 'yolo', w.dataset, '--out', d / 'run'],
    'train-rektnet': lambda w, d: ['train', 'rektnet', w.dataset, '--out', d / 'run'],
    'detect': lambda w, d: ['detect', w.dataset, '--weights', 'yolov5n-sim', '--out', d / 'det'],
    'eval-detect': lambda w, d: ['eval-detect', w.dataset, '--weights', 'yolov5n-sim'],
    'calib-check': lambda w, d: ['calib-check', w.dataset],
    'demo': lambda w, d: ['demo', '--out', d / 'reports', '--work', d / 'work'],
}

# numeric options: each bad value is refused by its type, before anything runs (exit 2)
NUMERIC: dict[str, dict[str, list[str]]] = {
    'simulate': {'--duration': ['nan', 'inf', '0.5', 'abc'], '--time-offset-ms': ['nan', '5000'],
                 '--knocked-share': ['nan', '1.5', '-0.1'], '--displaced-share': ['inf', '2'],
                 '--seed': ['-1'], '--laps': ['0']},
    'ingest': {'--tolerance-ms': ['nan', '-1', 'inf']},
    'eval-depth': {'--min-score': ['nan', '1.5'], '--box-noise-px': ['nan', '-1'],
                   '--keypoint-noise-px': ['inf', '-0.5'], '--seed': ['-3', 'abc'],
                   '--max-frames': ['-1', '0']},
    'eval-slam': {'--range-noise': ['nan', '-1'], '--bearing-noise': ['nan', '100'],
                  '--miss-rate': ['2', 'nan', '1'], '--false-per-frame': ['-1', 'inf'],
                  '--max-range': ['nan', '0'], '--latency-ms': ['-5', 'nan'],
                  '--mrpt-timeout': ['0', 'nan'], '--seed': ['-1']},
    'eval-keypoints': {'--min-height': ['nan', '-1']},
    'train-yolo': {'--epochs': ['0', '-1'], '--imgsz': ['0', '100000'], '--batch': ['0'],
                   '--lr0': ['nan', '-1', '2'], '--crop': ['-1'], '--val-max': ['-1'],
                   '--seed': ['-1']},
    'train-rektnet': {'--epochs': ['0'], '--batch': ['0'], '--lr': ['nan', '-1'],
                      '--jitter': ['nan', '0.9'], '--geo-vert': ['inf', '-1'],
                      '--geo-horz': ['nan'], '--crops-per-epoch': ['-1']},
    'detect': {'--conf': ['nan', '1.5'], '--iou': ['-0.1', 'inf'], '--imgsz': ['0']},
    'eval-detect': {'--imgsz': ['5']},
    'calib-check': {'--tol-rotation-deg': ['nan', '0', '-1'], '--tol-translation-cm': ['inf'],
                    '--tol-time-ms': ['nan'], '--tol-vertical-disparity-px': ['nan'],
                    '--tol-stereo-scale-pct': ['-2'], '--tol-curve-drift-pct': ['nan'],
                    '--min-cones': ['0']},
    'demo': {'--seed': ['-1', 'nan']},
}

# enumerated options: an unknown name is named (exit 2)
ENUMS: list[tuple[str, list[str], str]] = [
    ('eval-depth', ['--tiers', 'lidar,bogus'], "'bogus'"),
    ('eval-depth', ['--tiers', ','], '--tiers'),
    ('eval-slam', ['--variants', 'ekf-nn,nope'], "'nope'"),
    ('eval-slam', ['--variants', ' , '], '--variants'),
    ('eval-slam', ['--schedule', 'sometimes'], '--schedule'),
    ('ingest', ['--require', 'right,radar'], "'radar'"),
    ('train-yolo', ['--model', 'x'], '--model'),
    ('train-yolo', ['--optimizer', 'lion'], '--optimizer'),
    ('train-yolo', ['--schedule', 'step'], '--schedule'),
    ('train-yolo', ['--precision', 'fp8'], '--precision'),
    ('train-yolo', ['--device', 'tpu'], '--device'),
    ('train-rektnet', ['--precision', 'int8'], '--precision'),
    ('show', ['--frames', 'abc'], '--frames'),
    ('show', ['--frames', '5-3'], '--frames'),
    ('show', ['--frames', '1,,x-2'], '--frames'),
    ('show', ['--frames', '99999-100000'], '--frames'),
]


# ------------------------------------------------------------------ plan, eval-control, run-many

PC_BASE: dict[str, object] = {
    'plan': lambda w, d: ['plan', w.track, '--out', d / 'plan'],
    'eval-control': lambda w, d: ['eval-control', w.track, '--out', d / 'ctl'],
}

# every numeric option of plan and eval-control is refused by its type (exit 2), before work
PC_NUMERIC: dict[str, dict[str, list[str]]] = {
    'plan': {'--a-lat': ['nan', 'inf', '0', '-1'], '--a-acc': ['0', 'abc'],
             '--a-brake': ['nan', '-inf'], '--v-max': ['0', '1e9']},
    'eval-control': {'--laps': ['0', '-1', 'abc'], '--remove-cones': ['2', '1', 'nan'],
                     '--wrong-colours': ['-0.1', 'inf'], '--fov': ['0', '400', 'nan'],
                     '--sensor-range': ['0', 'nan'], '--steer-rate': ['0', 'inf'],
                     '--delay-ms': ['-1', 'nan'], '--a-lat': ['nan'], '--v-max': ['inf'],
                     '--stanley-k': ['nan', '-1'], '--stanley-soft': ['inf'],
                     '--pp-k': ['nan'], '--pp-lfc': ['0'], '--cone-penalty': ['-1', 'nan'],
                     '--off-course-penalty': ['inf'], '--seed': ['-1', 'abc']},
}

PC_ENUMS: list[tuple[str, list[str], str]] = [
    ('plan', ['--method', 'spline'], '--method'),
    ('eval-control', ['--method', 'spline'], '--method'),
    ('eval-control', ['--controllers', 'stanley,mpc'], "'mpc'"),
    ('eval-control', ['--controllers', ' , '], '--controllers'),
    ('eval-control', ['--tier', 'bogus'], '--tier'),
    ('eval-control', ['--event', 'drag'], '--event'),
    ('eval-control', ['--model', 'truck'], '--model'),
]


def map_file(kind: str, name: str = 'map.csv') -> object:
    """A damaged cone map CSV in the case folder."""
    def setup(w: W, d: Path) -> None:
        p = d / name
        if kind == 'binary':
            junk(p)
        elif kind == 'empty':
            p.write_bytes(b'')
        elif kind == 'blue':       # one colour only: no right boundary
            p.write_text('tag,x,y\n' + ''.join(f'blue,{i},{i * i / 10}\n' for i in range(6)))
        elif kind == 'latlon':
            p.write_text('tag,latitude,longitude\nblue,45.1,9.2\nyellow,45.2,9.3\n')
        elif kind == 'text':
            p.write_text('these are not the cones you are looking for\n')
        elif kind == 'good':
            shutil.copy(w.track, p)
        else:
            raise AssertionError(kind)
    return setup


def map_dataset(kind: str) -> object:
    """A dataset folder (the world's map.csv and dataset.json) with one damaged file."""
    def setup(w: W, d: Path) -> None:
        ds = d / 'ds'
        ds.mkdir()
        shutil.copy(w.track, ds / 'map.csv')
        (ds / 'dataset.json').write_text('{"sources": ["x.mcap"]}')
        if kind == 'meta-binary':
            junk(ds / 'dataset.json')
        elif kind == 'meta-list':
            (ds / 'dataset.json').write_text('[1, 2]')
        elif kind == 'odom-junk':
            junk(ds / 'odometry.parquet')
        elif kind == 'map-binary':
            junk(ds / 'map.csv')
        else:
            raise AssertionError(kind)
    return setup


def spec_file(kind: str) -> object:
    """A SPEC for run-many in the case folder, broken one way (inputs: the world's dataset)."""
    def setup(w: W, d: Path) -> None:
        p = d / 'season.yaml'
        ds = str(w.dataset)
        text = {
            'step': f'inputs: [{ds}]\nsteps:\n  frobnicate: {{}}\n',
            'option': f'inputs: [{ds}]\nsteps:\n  eval-slam: {{options: {{rang-noise: 0.1}}}}\n',
            'value': f'inputs: [{ds}]\nsteps:\n  eval-control: {{options: {{fov: .nan}}}}\n',
            'controller': (f'inputs: [{ds}]\nsteps:\n  eval-control:\n'
                           '    options: {controllers: mpc}\n'),
            'grid-value': (f'inputs: [{ds}]\nsteps:\n  eval-control:\n'
                           '    grid: {remove-cones: [0.1, 2]}\n'),
            'glob': 'inputs: [nothing-here/*.mcap]\nsteps:\n  ingest: {}\n',
            'yaml': 'inputs: [a\nsteps: {eval-slam: {\n',
            'list': '- inputs\n- steps\n',
            'top': f'inputs: [{ds}]\nsteps: {{eval-slam: {{}}}}\nretries: 3\n',
            'grid-empty': f'inputs: [{ds}]\nsteps:\n  eval-slam: {{grid: {{range-noise: []}}}}\n',
            'set-by': f'inputs: [{ds}]\nsteps:\n  eval-slam: {{options: {{out: /tmp/x}}}}\n',
            'ref': f'inputs: [{ds}]\nsteps:\n  eval-slam: {{options: {{cones: "{{detect}}"}}}}\n',
            'no-steps': f'inputs: [{ds}]\nsteps: {{}}\n',
            'json': (f'inputs: [{ds}]\nsteps:\n  eval-control:\n'
                     f'    options: {{json: {d / "r.json"}}}\n'),
            'plot': f'inputs: [{ds}]\nsteps:\n  fit-curve: {{options: {{plot: {d / "c.png"}}}}}\n',
            'good': f'inputs: [{ds}]\nsteps:\n  eval-control: {{options: {{laps: 1}}}}\n',
        }.get(kind)
        if kind == 'binary':
            junk(p)
        elif kind == 'empty':
            p.write_bytes(b'')
        elif text is not None:
            p.write_text(text)
        else:
            raise AssertionError(kind)
    return setup


def _option_cases(numeric: dict, enums: list, base: dict) -> list[Case]:
    """A usage refusal (exit 2, naming the option) per bad value and per bad choice."""
    cases: list[Case] = []
    for cmd, opts in numeric.items():
        for opt, values in opts.items():
            for v in values:
                cases.append(Case(f'{cmd} {opt} {v}',
                                  lambda w, d, c=cmd, o=opt, v=v: [*base[c](w, d), o, v],
                                  code=2, names=opt))
    for cmd, extra, names in enums:
        cases.append(Case(f'{cmd} {" ".join(extra)}',
                          lambda w, d, c=cmd, e=extra: [*base[c](w, d), *e], code=2,
                          names=names))
    return cases


def _planning_cases() -> list[Case]:
    """plan, eval-control and run-many: every refusal comes before any planning or driving."""
    cases = _option_cases(PC_NUMERIC, PC_ENUMS, PC_BASE)
    for cmd in ('plan', 'eval-control'):
        def out(w: Path, d: Path, c: str = cmd) -> Path:
            return d / ('plan' if c == 'plan' else 'ctl')

        for kind in ('binary', 'empty', 'blue', 'latlon', 'text'):
            cases.append(Case(f'{cmd} map {kind}',
                              lambda w, d, c=cmd, o=out: [c, d / 'map.csv', '--out', o(w, d)],
                              setup=map_file(kind), names=lambda w, d: str(d / 'map.csv')))
        cases += [
            Case(f'{cmd} missing map', lambda w, d, c=cmd, o=out: [c, d / 'nope.csv', '--out',
                                                                   o(w, d)],
                 names=lambda w, d: str(d / 'nope.csv')),
            Case(f'{cmd} unknown track', lambda w, d, c=cmd, o=out: [c, 'no_such_track',
                                                                     '--out', o(w, d)],
                 names='no_such_track'),
            Case(f'{cmd} random:abc', lambda w, d, c=cmd, o=out: [c, 'random:abc', '--out',
                                                                  o(w, d)],
                 names='random:abc'),
            Case(f'{cmd} --out onto the map', lambda w, d, c=cmd: [c, d / 'map.csv', '--out',
                                                                   d / 'map.csv', '--force'],
                 setup=map_file('good'), names='is the input'),
            Case(f'{cmd} --out inside the dataset', lambda w, d, c=cmd: [
                c, w.dataset, '--out', w.dataset / 'run', '--force'], names='lies inside'),
            Case(f'{cmd} --out holding the map', lambda w, d, c=cmd: [
                c, d / 'maps' / 'map.csv', '--out', d / 'maps', '--force'],
                setup=lambda w, d: (d / 'maps').mkdir() or map_file('good', 'maps/map.csv')(w, d),
                names='contains the input'),
            Case(f'{cmd} existing --out', lambda w, d, c=cmd: [*PC_BASE[c](w, d)],
                 setup=existing('plan', 'ctl'), names='exists already'),
            Case(f'{cmd} --out a file', lambda w, d, c=cmd: [c, w.track, '--out', d / 'o.txt',
                                                             '--force'],
                 setup=existing('o.txt'), names='is a file'),
            Case(f'{cmd} existing --json', lambda w, d, c=cmd: [*PC_BASE[c](w, d), '--json',
                                                                d / 'r.json'],
                 setup=existing('r.json'), names='exists already'),
            Case(f'{cmd} --json inside --out', lambda w, d, c=cmd: [
                *PC_BASE[c](w, d), '--json', PC_BASE[c](w, d)[3] / 'r.json'],
                names='lies inside the output'),
            Case(f'{cmd} --json onto the map', lambda w, d, c=cmd: [
                c, d / 'map.csv', '--out', d / 'o', '--json', d / 'map.csv', '--force'],
                setup=map_file('good'), names='is the input'),
        ]
    for kind, bad in (('meta-binary', 'dataset.json'), ('meta-list', 'dataset.json'),
                      ('odom-junk', 'odometry.parquet'), ('map-binary', 'map.csv')):
        for cmd in ('plan', 'eval-control'):
            cases.append(Case(f'{cmd} dataset {kind}', lambda w, d, c=cmd: [c, d / 'ds', '--out',
                                                                            d / 'run'],
                              setup=map_dataset(kind),
                              names=lambda w, d, b=bad: str(d / 'ds' / b)))
    cases += [
        Case('plan --truth binary', lambda w, d: [*PC_BASE['plan'](w, d), '--truth',
                                                  d / 'map.csv'],
             setup=map_file('binary'), names=lambda w, d: str(d / 'map.csv')),
        Case('plan --truth missing', lambda w, d: [*PC_BASE['plan'](w, d), '--truth',
                                                   d / 'nope.csv'],
             names=lambda w, d: str(d / 'nope.csv')),
        Case('eval-control --plan-from missing', lambda w, d: [
            *PC_BASE['eval-control'](w, d), '--plan-from', d / 'nope.csv'],
            names=lambda w, d: str(d / 'nope.csv')),
        Case('eval-control --plan-from binary', lambda w, d: [
            *PC_BASE['eval-control'](w, d), '--plan-from', d / 'map.csv'],
            setup=map_file('binary'), names=lambda w, d: str(d / 'map.csv')),
        Case('eval-control --local --plan-from binary', lambda w, d: [
            *PC_BASE['eval-control'](w, d), '--local', '--plan-from', d / 'map.csv'],
            setup=map_file('binary'), names=lambda w, d: str(d / 'map.csv')),
        Case('eval-control --out onto --plan-from', lambda w, d: [
            'eval-control', w.track, '--plan-from', d / 'map.csv', '--out', d / 'map.csv',
            '--force'], setup=map_file('good'), names='is the input'),
        Case('eval-control --event skidpad on a loop', lambda w, d: [
            *PC_BASE['eval-control'](w, d), '--event', 'skidpad'], names='--event'),
        Case('eval-control --event trackdrive on skidpad', lambda w, d: [
            'eval-control', 'skidpad', '--out', d / 'ctl', '--event', 'trackdrive'],
            names='--event'),
    ]

    def spec(w: W, d: Path) -> Path:
        return d / 'season.yaml'

    def run_many(w: W, d: Path) -> list:
        return ['run-many', d / 'season.yaml', '--out', d / 'season']

    for kind, names in (('binary', 'not valid YAML'), ('empty', 'a SPEC is a mapping'),
                        ('yaml', 'not valid YAML'), ('list', 'a SPEC is a mapping'),
                        ('step', 'steps.frobnicate'), ('option', 'rang-noise'),
                        ('value', "steps.eval-control: Invalid value for '--fov'"), ('controller', "'mpc'"),
                        ('grid-value', 'steps.eval-control (remove-cones=2)'), ('glob', 'inputs[0]'),
                        ('top', 'retries'), ('grid-empty', 'grid.range-noise'),
                        ('set-by', 'set by run-many'), ('ref', '{detect}'),
                        ('no-steps', 'no step given'),
                        ('json', 'eval-control.options.json: --json would write outside'),
                        ('plot', 'fit-curve.options.plot: --plot would write outside')):
        cases.append(Case(f'run-many spec {kind}', run_many, setup=spec_file(kind), code=2,
                          names=names, inputs=lambda w, d: [spec(w, d)]))
    cases += [
        Case('run-many missing spec', run_many, code=2, names=lambda w, d: str(spec(w, d))),
        Case('run-many --out a file', lambda w, d: [*run_many(w, d)[:3], d / 'o.txt'],
             setup=chain(spec_file('good'), existing('o.txt')), code=2, names='--out'),
        Case('run-many --out the dataset', lambda w, d: [*run_many(w, d)[:3], w.dataset],
             setup=spec_file('good'), code=2, names='overlaps input'),
        Case('run-many --out inside the dataset', lambda w, d: [*run_many(w, d)[:3],
                                                                w.dataset / 'season'],
             setup=spec_file('good'), code=2, names='overlaps input'),
        Case('run-many --max-parallel 0', lambda w, d: [*run_many(w, d), '--max-parallel', '0'],
             setup=spec_file('good'), code=2, names='--max-parallel'),
        Case('run-many --executor bogus', lambda w, d: [*run_many(w, d), '--executor', 'mpi'],
             setup=spec_file('good'), code=2, names='--executor'),
    ]
    return cases


def _cases() -> list[Case]:
    cases = _option_cases(NUMERIC, ENUMS, BASE)
    cases.append(Case('export bogus format', lambda w, d: ['export', 'bogus', w.dataset, '--out',
                                                           d / 'x'], code=2, names="'bogus'"))

    # missing inputs: the path is named (exit 1)
    for cmd in ('show', 'fit-curve', 'eval-depth', 'eval-slam', 'eval-keypoints', 'detect',
                'eval-detect', 'calib-check', 'train-yolo', 'train-rektnet'):
        cases.append(Case(f'{cmd} missing dataset',
                          lambda w, d, c=cmd: [a if a != w.dataset else d / 'nope'
                                               for a in BASE[c](w, d)],
                          names=lambda w, d: str(d / 'nope')))
    cases.append(Case('export missing dataset', lambda w, d: ['export', 'yolo', d / 'nope',
                                                              '--out', d / 'x'],
                      names=lambda w, d: str(d / 'nope')))
    cases.append(Case('ingest missing source', lambda w, d: ['ingest', d / 'nope.mcap', '--out',
                                                             d / 'ds'],
                      names=lambda w, d: str(d / 'nope.mcap')))
    cases.append(Case('eval-depth on an empty folder',
                      lambda w, d: ['eval-depth', d / 'empty', '--out', d / 'run'],
                      setup=lambda w, d: (d / 'empty').mkdir(), names='dataset.json'))

    # damaged datasets: each table or file named, with what to do (exit 1)
    damaged = [('frames-cut', 'eval-depth', 'frames.parquet'),
               ('frames-junk', 'export', 'frames.parquet'),
               ('frames-nocol', 'show', "'t_ns'"), ('frames-type', 'fit-curve', "'frame'"),
               ('labels-cut', 'fit-curve', 'labels.parquet'),
               ('labels-nocol', 'eval-depth', "'x2'"),
               ('labels-empty', 'export', 'labels.parquet'),
               ('odom-cut', 'eval-slam', 'odometry.parquet'),
               ('odom-missing', 'calib-check', 'odometry.parquet'),
               ('meta-junk', 'fit-curve', 'dataset.json'), ('meta-list', 'show', 'dataset.json'),
               ('meta-binary', 'eval-slam', 'dataset.json'),
               ('meta-schema', 'export', 'schema_version'), ('rig-D', 'fit-curve', '.D'),
               ('rig-D', 'calib-check', 'rig.yaml'), ('image', 'export', 'images/left'),
               ('image', 'show', 'images/left'), ('cloud', 'show', 'clouds'),
               ('frames-cut', 'train-yolo', 'frames.parquet'),
               ('labels-nocol', 'train-rektnet', "'x2'"),
               ('frames-cut', 'detect', 'frames.parquet'),
               ('labels-cut', 'eval-keypoints', 'labels.parquet'),
               ('labels-cut', 'eval-detect', 'labels.parquet')]
    for kind, cmd, names in damaged:
        def args(w: W, d: Path, c: str = cmd, k: str = kind) -> list[str]:
            if c == 'export':
                return ['export', 'coco' if k == 'image' else 'yolo', d / 'ds', '--out', d / 'x']
            if c == 'show' and k in ('image', 'cloud'):
                return ['show', d / 'ds', '--out', d / 'look', '--frames',
                        str(int(pd.read_parquet(d / 'ds' / 'frames.parquet')['frame'].iloc[0]))]
            return [a if a != w.dataset else d / 'ds' for a in BASE[c](w, d)]
        cases.append(Case(f'{cmd} on damaged dataset {kind}', args, setup=bad_dataset(kind),
                          names=names))

    # bad rig, curve, track, map, label, bag and weights files
    for kind, names in (('D', '.D'), ('K-nan', 'K'), ('binary', 'rig.yaml'),
                        ('yaml', 'rig.yaml')):
        cases.append(Case(f'ingest --rig {kind}', lambda w, d: ['ingest', w.bag, '--out', d / 'ds',
                                                                '--rig', d / 'rig.yaml'],
                          setup=rig_file(kind), names=names))
    cases.append(Case('simulate --rig D', lambda w, d: ['simulate', '--out', d / 'b', '--rig',
                                                        d / 'rig.yaml'],
                      setup=rig_file('D'), names='.D'))
    cases.append(Case('simulate --advertise-rig binary',
                      lambda w, d: ['simulate', '--out', d / 'b', '--advertise-rig',
                                    d / 'rig.yaml'], setup=rig_file('binary'), names='rig.yaml'))
    cases.append(Case('calib-check --rig yaml', lambda w, d: ['calib-check', w.dataset, '--rig',
                                                              d / 'rig.yaml'],
                      setup=rig_file('yaml'), names='rig.yaml'))
    for kind in ('json', 'nan', 'nocam', 'binary'):
        cases.append(Case(f'eval-depth --curve {kind}',
                          lambda w, d: [*BASE['eval-depth'](w, d), '--curve', d / 'curve.json'],
                          setup=curve_file(kind), names='curve.json'))
    cases.append(Case('calib-check --curve nocam', lambda w, d: ['calib-check', w.dataset,
                                                                 '--curve', d / 'curve.json'],
                      setup=curve_file('nocam'), names='curve.json'))
    cases.append(Case('eval-depth --curve missing',
                      lambda w, d: [*BASE['eval-depth'](w, d), '--curve', d / 'c.json'],
                      names='c.json'))
    cases.append(Case('simulate binary track',
                      lambda w, d: ['simulate', '--out', d / 'b', '--track', d / 't.csv'],
                      setup=lambda w, d: junk(d / 't.csv'), names='t.csv'))
    cases.append(Case('simulate missing track',
                      lambda w, d: ['simulate', '--out', d / 'b', '--track', d / 'no.csv'],
                      names='no.csv'))
    cases.append(Case('simulate track of text', lambda w, d: ['simulate', '--out', d / 'b',
                                                              '--track', d / 't.csv'],
                      setup=lambda w, d: (d / 't.csv').write_text('hello\nworld\n'),
                      names='t.csv'))
    cases.append(Case('simulate unknown track', ['simulate', '--out', '/nonexistent/b',
                                                 '--track', 'monza'], names='monza'))
    cases.append(Case('simulate random:abc', lambda w, d: ['simulate', '--out', d / 'b',
                                                           '--track', 'random:abc'],
                      names='random:abc'))
    cases.append(Case('ingest binary map', lambda w, d: ['ingest', w.bag, '--out', d / 'ds',
                                                         '--map', d / 'm.csv', '--quiet'],
                      setup=lambda w, d: junk(d / 'm.csv'), names='m.csv'))
    cases.append(Case('ingest map with text x', lambda w, d: ['ingest', w.bag, '--out', d / 'ds',
                                                              '--map', d / 'm.csv', '--quiet'],
                      setup=lambda w, d: (d / 'm.csv').write_text('tag,x,y\nblue,abc,1\n'),
                      names='m.csv'))
    cases.append(Case('ingest binary static', lambda w, d: ['ingest', w.bag, '--out', d / 'ds',
                                                            '--static', d / 's.csv', '--quiet'],
                      setup=lambda w, d: junk(d / 's.csv'), names='s.csv'))
    cases.append(Case('ingest static with NaN', lambda w, d: ['ingest', w.bag, '--out', d / 'ds',
                                                              '--static', d / 's.csv', '--quiet'],
                      setup=lambda w, d: (d / 's.csv').write_text('class,x,y\nblue,nan,1\n'),
                      names='s.csv'))
    cases.append(Case('ingest bad COCO labels', lambda w, d: ['ingest', w.bag, '--out', d / 'ds',
                                                              '--labels', d / 'l.json',
                                                              '--quiet'],
                      setup=lambda w, d: (d / 'l.json').write_text('{"images": ['),
                      names='l.json'))
    for suffix in ('.bag', '.mcap', '.db3'):
        cases.append(Case(f'ingest junk {suffix}',
                          lambda w, d, s=suffix: ['ingest', d / f'j{s}', '--out', d / 'ds',
                                                  '--quiet'],
                          setup=lambda w, d, s=suffix: junk(d / f'j{s}', 5000),
                          names=lambda w, d, s=suffix: f'j{s}'))
    cases.append(Case('ingest empty .mcap', lambda w, d: ['ingest', d / 'e.mcap', '--out',
                                                          d / 'ds', '--quiet'],
                      setup=lambda w, d: (d / 'e.mcap').write_bytes(b''), names='e.mcap'))
    cases.append(Case('ingest a bag with a missing topic', lambda w, d: [
        *BASE['ingest'](w, d), '--lidar', '/nope'], names='/nope'))
    for cmd, opt in (('detect', '--weights'), ('eval-detect', '--weights'),
                     ('eval-keypoints', '--weights'), ('train-yolo', '--weights'),
                     ('train-rektnet', '--weights')):
        def wargs(w: W, d: Path, c: str = cmd, o: str = opt) -> list[str]:
            a = [x for x in BASE[c](w, d)]
            if o in a:
                a[a.index(o) + 1] = str(d / 'w.pt')
            else:
                a += [o, d / 'w.pt']
            return a
        cases.append(Case(f'{cmd} junk weights', wargs, setup=lambda w, d: junk(d / 'w.pt'),
                          names='w.pt'))
    cases.append(Case('eval-keypoints YOLO weights', lambda w, d: [
        'eval-keypoints', w.dataset, '--weights', 'yolov5n-sim'], names='yolov5n-sim'))
    cases.append(Case('eval-depth --keypoints junk', lambda w, d: [
        *BASE['eval-depth'](w, d), '--keypoints', d / 'w.pt'],
        setup=lambda w, d: junk(d / 'w.pt'), names='w.pt'))
    for kind, names in (('cut', 'detections.parquet'), ('nocol', "'score'"),
                        ('nan', 'detections.parquet')):
        cases.append(Case(f'eval-depth --boxes {kind}', lambda w, d: [
            *BASE['eval-depth'](w, d), '--boxes', d / 'detections.parquet'],
            setup=detections(kind), names=names))
    cases.append(Case('eval-depth --boxes missing', lambda w, d: [
        *BASE['eval-depth'](w, d), '--boxes', d / 'nope.parquet'], names='nope.parquet'))
    for kind, names in (('cut', 'estimates.parquet'), ('nocol', "'tier'")):
        cases.append(Case(f'eval-slam --cones estimates {kind}', lambda w, d: [
            *BASE['eval-slam'](w, d), '--cones', d / 'est' / 'estimates.parquet'],
            setup=estimates(kind), names=names))
    cases.append(Case('eval-slam --cones-tier not in the file', lambda w, d: [
        *BASE['eval-slam'](w, d), '--cones', w.depth_run / 'estimates.parquet',
        '--cones-tier', '3-tier'], names='--cones-tier'))
    cases.append(Case('eval-slam --cones bogus', lambda w, d: [
        *BASE['eval-slam'](w, d), '--cones', 'bogus'], names='--cones'))
    for kind, names in (('cut', 'estimates.parquet'), ('table-junk', 'table1.json'),
                        ('table-rows', 'table1.json')):
        cases.append(Case(f'compare damaged run {kind}', lambda w, d: [
            'compare', w.depth_run, d / 'est'], setup=estimates(kind), names=names))
    cases.append(Case('compare depth against slam', lambda w, d: [
        'compare', w.depth_run, d / 'slam'], setup=estimates('slam'), names='eval-slam'))
    cases.append(Case('compare slam rows without keys', lambda w, d: [
        'compare', d / 'slam', d / 'slam'], setup=estimates('slam'), names='slam.json'))
    cases.append(Case('compare missing run', lambda w, d: ['compare', w.depth_run, d / 'nope'],
                      names='nope'))
    cases.append(Case('compare not a run', lambda w, d: ['compare', w.depth_run, w.dataset],
                      names=lambda w, d: str(w.dataset)))
    for kind, names in (('text', '.txt'), ('count', '.txt'), ('class', 'class id'),
                        ('nan', '.txt'), ('neg', '.txt'), ('binary', '.txt'),
                        ('frame', '999999.txt'), ('name', 'abc.txt'), ('empty', 'pred')):
        cases.append(Case(f'eval-detect --pred {kind}', lambda w, d: [
            'eval-detect', w.dataset, '--pred', d / 'pred'], setup=pred_files(kind), names=names))
    cases.append(Case('train rektnet binary MIT CSV', lambda w, d: [
        'train', 'rektnet', '--mit-csv', d / 'm.csv', '--out', d / 'run'],
        setup=lambda w, d: junk(d / 'm.csv'), names='m.csv'))
    head = ',,top,mid_R_top,mid_R_bot,bot_R,bot_L,mid_L_bot,mid_L_top\n'
    for kind, cell in (('text cell', '[abc]'), ('three numbers', '[1 2 3]'), ('NaN', '[nan, 1]')):
        cases.append(Case(f'train rektnet MIT CSV {kind}', lambda w, d: [
            'train', 'rektnet', '--mit-csv', d / 'm.csv', '--out', d / 'run'],
            setup=lambda w, d, c=cell: (d / 'm.csv').write_text(
                head + f'a.jpg,x,"{c}",' + ','.join(['"[1, 2]"'] * 6) + '\n'), names='m.csv'))
    cases.append(Case('train rektnet missing MIT CSV', lambda w, d: [
        'train', 'rektnet', '--mit-csv', d / 'm.csv', '--out', d / 'run'], names='m.csv'))

    # data loss: an existing output without --force (kept byte for byte)
    exist = [('ingest', 'ds', 'ds'), ('show', 'look', 'look'), ('simulate', 'bag', 'bag'),
             ('eval-depth', 'run', 'run'), ('eval-slam', 'run', 'run'),
             ('detect', 'det', 'det'), ('train-rektnet', 'run', 'run')]
    for cmd, name, names in exist:
        cases.append(Case(f'{cmd} existing --out', BASE[cmd], setup=existing(name),
                          names=names))
    more = [
        ('export existing --out', lambda w, d: ['export', 'tum', w.dataset, '--out', d / 'x'],
         existing('x'), 'x'),
        ('train yolo existing --out', BASE['train-yolo'], existing('run'), 'run'),
        ('eval-keypoints existing --out', lambda w, d: [*BASE['eval-keypoints'](w, d), '--out',
                                                        d / 'kp'], existing('kp'), 'kp'),
        ('fit-curve existing --out', lambda w, d: ['fit-curve', w.dataset, '--out',
                                                   d / 'c.json'], existing('c.json'), 'c.json'),
        ('fit-curve existing --plot', lambda w, d: ['fit-curve', w.dataset, '--plot',
                                                    d / 'c.png'], existing('c.png'), 'c.png'),
        ('fit-curve existing --json', lambda w, d: ['fit-curve', w.dataset, '--json',
                                                    d / 'f.json'], existing('f.json'), 'f.json'),
        ('calib-check existing --write-rig', lambda w, d: ['calib-check', w.dataset,
                                                           '--write-rig', d / 'r.yaml'],
         existing('r.yaml'), 'r.yaml'),
        ('calib-check existing --json', lambda w, d: ['calib-check', w.dataset, '--json',
                                                      d / 'c.json'], existing('c.json'),
         'c.json'),
        ('eval-detect existing --out', lambda w, d: [*BASE['eval-detect'](w, d), '--out',
                                                     d / 'e'], existing('e'), 'e'),
        ('eval-detect existing --json', lambda w, d: [*BASE['eval-detect'](w, d), '--json',
                                                      d / 'e.json'], existing('e.json'),
         'e.json'),
        ('compare existing --json', lambda w, d: ['compare', w.depth_run, w.depth_run, '--json',
                                                  d / 'c.json'], existing('c.json'), 'c.json'),
        ('ingest existing --json', lambda w, d: [*BASE['ingest'](w, d), '--json', d / 'i.json'],
         existing('i.json'), 'i.json'),
        ('simulate existing --json', lambda w, d: [*BASE['simulate'](w, d), '--json',
                                                   d / 's.json'], existing('s.json'), 's.json'),
        ('eval-depth existing --json', lambda w, d: [*BASE['eval-depth'](w, d), '--json',
                                                     d / 'e.json'], existing('e.json'), 'e.json'),
        ('eval-slam existing --json', lambda w, d: [*BASE['eval-slam'](w, d), '--json',
                                                    d / 'e.json'], existing('e.json'), 'e.json'),
        ('detect existing --json', lambda w, d: [*BASE['detect'](w, d), '--json', d / 'e.json'],
         existing('e.json'), 'e.json'),
    ]
    for cid, args, setup, names in more:
        cases.append(Case(cid, args, setup=setup, names=names))

    # data loss: an output that is, contains or lies inside an input, even with --force
    def own_bag(w: W, d: Path) -> None:
        shutil.copytree(w.bag, d / 'bag')

    overlap = [
        ('ingest BAG --out BAG --force', lambda w, d: ['ingest', d / 'bag', '--out', d / 'bag',
                                                       '--force', '--quiet'], own_bag, 'is the input'),
        ('ingest --out the folder holding the bag', lambda w, d: [
            'ingest', d / 'bag', '--out', d, '--force', '--quiet'], own_bag, 'contains the input'),
        ('ingest --out inside the bag', lambda w, d: [
            'ingest', d / 'bag', '--out', d / 'bag' / 'ds', '--force'], own_bag, 'lies inside'),
        ('ingest --out the --map file', lambda w, d: [
            'ingest', w.bag, '--out', d / 'm.csv', '--map', d / 'm.csv', '--force'],
         lambda w, d: shutil.copy(w.track, d / 'm.csv'), 'is the input'),
        ('export DS --out DS --force', lambda w, d: ['export', 'yolo', d / 'ds', '--out', d / 'ds',
                                                     '--force'], copy_dataset, 'is the input'),
        ('export --out inside DS', lambda w, d: ['export', 'tum', d / 'ds', '--out',
                                                 d / 'ds' / 'tum', '--force'], copy_dataset,
         'lies inside'),
        ('fit-curve --out DS/frames.parquet', lambda w, d: [
            'fit-curve', d / 'ds', '--out', d / 'ds' / 'frames.parquet', '--force'], copy_dataset,
         'lies inside'),
        ('fit-curve --json DS/dataset.json', lambda w, d: [
            'fit-curve', d / 'ds', '--json', d / 'ds' / 'dataset.json', '--force'], copy_dataset,
         'lies inside'),
        ('eval-depth --out DS --force', lambda w, d: ['eval-depth', d / 'ds', '--out', d / 'ds',
                                                      '--force'], copy_dataset, 'is the input'),
        ('eval-depth --out the --curve', lambda w, d: [
            'eval-depth', w.dataset, '--out', d / 'c', '--curve', d / 'c', '--force'],
         lambda w, d: (d / 'c').mkdir(), 'is the input'),
        ('show --out inside DS', lambda w, d: ['show', d / 'ds', '--out', d / 'ds' / 'look'],
         copy_dataset, 'lies inside'),
        ('eval-slam --out the --cones run', lambda w, d: [
            'eval-slam', w.dataset, '--out', d / 'est', '--cones', d / 'est', '--force'],
         estimates('none'), 'is the input'),
        ('simulate --out holding the --rig', lambda w, d: [
            'simulate', '--out', d, '--rig', d / 'rig.yaml', '--force'], rig_file('K'),
         'contains the input'),
        ('train yolo --out DS', lambda w, d: ['train', 'yolo', d / 'ds', '--out', d / 'ds',
                                              '--force'], copy_dataset, 'is the input'),
        ('train rektnet --out inside DS', lambda w, d: [
            'train', 'rektnet', d / 'ds', '--out', d / 'ds' / 'run'], copy_dataset, 'lies inside'),
        ('detect --out DS', lambda w, d: ['detect', d / 'ds', '--weights', 'yolov5n-sim',
                                          '--out', d / 'ds', '--force'], copy_dataset,
         'is the input'),
        ('calib-check --write-rig DS/rig.yaml', lambda w, d: [
            'calib-check', d / 'ds', '--write-rig', d / 'ds' / 'rig.yaml', '--force'],
         copy_dataset, 'lies inside'),
        ('compare --json inside a run', lambda w, d: [
            'compare', d / 'est', d / 'est', '--json', d / 'est' / 'c.json', '--force'],
         estimates('none'), 'lies inside'),
        ('eval-keypoints --out the dataset', lambda w, d: [
            'eval-keypoints', d / 'ds', '--weights', 'rektnet-sim', '--out', d / 'ds',
            '--force'], copy_dataset, 'is the input'),
        ('eval-detect --out the --pred folder', lambda w, d: [
            'eval-detect', w.dataset, '--pred', d / 'pred', '--out', d / 'pred', '--force'],
         pred_files('class'), 'is the input'),
        ('demo --out holding --work', lambda w, d: ['demo', '--out', d, '--work', d / 'work'],
         None, 'contains the input'),
    ]
    for cid, args, setup, names in overlap:
        cases.append(Case(cid, args, setup=setup, names=names))

    # outputs of the wrong kind, and two outputs in one place
    cases += [
        Case('fit-curve --out a folder', lambda w, d: ['fit-curve', w.dataset, '--out', d / 'x',
                                                       '--force'], setup=existing('x'),
             names='is a folder'),
        Case('ingest --out a file', lambda w, d: ['ingest', w.bag, '--out', d / 'ds.txt',
                                                  '--force'], setup=existing('ds.txt'),
             names='is a file'),
        Case('fit-curve --out and --json one file', lambda w, d: [
            'fit-curve', w.dataset, '--out', d / 'x.json', '--json', d / 'x.json'],
            names='same file'),
        Case('ingest --json inside --out', lambda w, d: [*BASE['ingest'](w, d), '--json',
                                                         d / 'ds' / 'i.json'],
             names='lies inside the output'),
        Case('simulate --out under a file', lambda w, d: ['simulate', '--out',
                                                          d / 'f.txt' / 'bag'],
             setup=existing('f.txt'), names='is a file'),
    ]

    # bad usage (exit 2)
    cases += [
        Case('ingest without --out', lambda w, d: ['ingest', w.bag], code=2, names='--out'),
        Case('ingest without sources', lambda w, d: ['ingest', '--out', d / 'x'], code=2,
             names='SOURCES'),
        Case('unknown option', lambda w, d: [*BASE['fit-curve'](w, d), '--bogus'], code=2,
             names='--bogus'),
        Case('unknown command', ['frobnicate'], code=2, names='frobnicate'),
        Case('eval-detect with both', lambda w, d: ['eval-detect', w.dataset, '--weights', 'x',
                                                    '--pred', d], code=2, names='--pred'),
        Case('train rektnet without data', lambda w, d: ['train', 'rektnet', '--out', d / 'r'],
             code=2, names='--mit-csv'),
        Case('train yolo --imgsz 100', lambda w, d: [*BASE['train-yolo'](w, d), '--imgsz',
                                                     '100'], code=2, names='--imgsz'),
        Case('train yolo --crop 100', lambda w, d: [*BASE['train-yolo'](w, d), '--crop', '100'],
             code=2, names='--crop'),
        Case('train yolo --resume without a run', lambda w, d: [*BASE['train-yolo'](w, d),
                                                                '--resume'], code=2,
             names='--resume'),
        Case('export without format', lambda w, d: ['export', w.dataset], code=2,
             names='is not one of'),
        Case('show extra argument', lambda w, d: [*BASE['show'](w, d), 'extra'], code=2,
             names='extra'),
    ]
    cases += _planning_cases()
    return cases


CASES = _cases()


def test_the_corpus_is_large_and_ids_unique() -> None:
    ids = [c.id for c in CASES]
    assert len(ids) == len(set(ids)), [i for i in ids if ids.count(i) > 1]
    assert len(CASES) >= 150


def test_eval_control_defaults_in_other_units_match_the_dataclasses() -> None:
    """--steer-rate (deg/s), --delay-ms and the --tier choice are the library's, in CLI units."""
    import math

    import click

    from fsai_tools.cli import _CONTROL_TIERS, cli
    from fsai_tools.pipelines.control.vehicle import VehicleParams
    from fsai_tools.pipelines.planning.local import TIER_NOISE

    cmd = cli.commands['eval-control']
    opts = {p.name: p for p in cmd.params if isinstance(p, click.Option)}
    assert opts['steer_rate'].default == pytest.approx(math.degrees(VehicleParams.steer_rate))
    assert opts['delay_ms'].default == pytest.approx(1000 * VehicleParams.delay)
    assert list(TIER_NOISE) == _CONTROL_TIERS
    assert opts['tier'].default in TIER_NOISE
    from fsai_tools.evals.control import ControlOptions
    assert tuple(opts['controllers'].default.split(',')) == ControlOptions().controllers


@pytest.mark.parametrize('case', CASES, ids=[c.id for c in CASES])
def test_hostile(case: Case, world: World, tmp_path: Path) -> None:
    run_case(case, world, tmp_path / 'case')


# ------------------------------------------------------------------ salvaged runs (exit 0)


def test_image_set_with_an_undecodable_image_is_salvaged(world: World, tmp_path: Path) -> None:
    src = tmp_path / 'set'
    shutil.copytree(world.image_set, src)
    imgs = sorted((src / 'images').rglob('*.jpg'))
    junk(imgs[0], 800)
    before = sha(src)
    code, out, err = invoke(['ingest', str(src), '--out', str(tmp_path / 'ds'), '--quiet'])
    assert 'Traceback' not in err and code in (0, 1), err
    if code == 1:  # refused: one line naming the image, nothing written
        assert len(err.strip().splitlines()) == 1 and str(imgs[0]) in err, err
        assert not (tmp_path / 'ds').exists()
    else:  # salvaged: the other frames, the loss counted in the summary
        from fsai_tools.datasets.dataset import Dataset
        assert 'bad' in out, out
        assert len(Dataset(tmp_path / 'ds').frames) == len(imgs) - 1
    assert sha(src) == before and not leftovers(tmp_path)


# ------------------------------------------------------------------ signals and locks


def _popen(args: list[str]) -> subprocess.Popen:
    env = {**os.environ, 'PYTHONPATH': str(ROOT), 'OMP_NUM_THREADS': '1'}
    env.pop('FSAI_DEBUG', None)
    return subprocess.Popen([sys.executable, '-m', 'fsai_tools.cli', *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_temp(parent: Path, name: str, proc: subprocess.Popen, timeout: float = 60) -> None:
    t0 = time.monotonic()
    while not list(parent.glob(f'.{name}.tmp-*')):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout, 'the run never started writing'
        time.sleep(0.05)


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_a_signal_during_simulate_leaves_nothing(tmp_path: Path, sig: signal.Signals) -> None:
    for attempt in range(2):
        proc = _popen(['simulate', '--out', str(tmp_path / 'bag'), '--duration', '600',
                       '--quiet', '--force'])
        _wait_for_temp(tmp_path, 'bag', proc)
        time.sleep(0.3)
        proc.send_signal(sig)
        _out, err = proc.communicate(timeout=60)
        # Known, not yet explained (seen once in about 20 runs under load, SIGINT only, also
        # before this change): the signal is lost and the recording finishes (exit 0). One
        # retry, so the suite is not hostage to it; the loss is a bug to find, not a pass.
        if not (sig == signal.SIGINT and proc.returncode == 0 and attempt == 0):
            break
        shutil.rmtree(tmp_path / 'bag', ignore_errors=True)
    # SIGINT: after the one-line message Python sometimes re-raises the signal at exit (seen
    # on the code before this change too), which a shell reports as 130 all the same
    ok = (128 + sig, -sig) if sig == signal.SIGINT else (128 + sig,)
    assert proc.returncode in ok, (proc.returncode, err)
    assert len(err.strip().splitlines()) == 1 and 'Traceback' not in err, err
    assert list(tmp_path.iterdir()) == [], list(tmp_path.iterdir())


def test_a_second_writer_fails_fast_naming_the_lock(world: World, tmp_path: Path) -> None:
    first = _popen(['simulate', '--out', str(tmp_path / 'ds'), '--duration', '600', '--quiet'])
    try:
        _wait_for_temp(tmp_path, 'ds', first)
        t0 = time.monotonic()
        code, _, err = invoke(['ingest', str(world.bag), '--out', str(tmp_path / 'ds'),
                               '--quiet'], subprocess_=True)
        assert time.monotonic() - t0 < 30
        assert code == 1 and 'another fsai run' in err and str(tmp_path / 'ds') in err, err
        assert len(err.strip().splitlines()) == 1
    finally:
        first.send_signal(signal.SIGTERM)
        first.communicate(timeout=60)
    assert list(tmp_path.iterdir()) == []


def test_a_killed_run_is_swept_by_the_next(world: World, tmp_path: Path) -> None:
    proc = _popen(['ingest', str(world.bag), '--out', str(tmp_path / 'ds'), '--quiet'])
    try:
        _wait_for_temp(tmp_path, 'ds', proc)
    finally:
        proc.kill()
        proc.communicate()
    code, _out, err = invoke(['ingest', str(world.bag), '--out', str(tmp_path / 'ds'),
                              '--quiet'])
    assert code == 0, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ['ds']


def test_a_refusal_from_the_real_entry_point(world: World, tmp_path: Path) -> None:
    code, _out, err = invoke(['eval-slam', str(world.dataset), '--out', str(tmp_path / 'r'),
                              '--max-range', 'nan'], subprocess_=True)
    assert code == 2 and err.count('\n') == 1 and '--max-range' in err, err
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ progress bars and --json


def _ingest_stderr(world: World, out: Path, on_tty: bool) -> str:
    """stderr of an ingest without --quiet, on a pipe or on a pseudo-terminal."""
    import pty

    env = {**os.environ, 'PYTHONPATH': str(ROOT), 'OMP_NUM_THREADS': '1'}
    args = [sys.executable, '-m', 'fsai_tools.cli', 'ingest', str(world.bag), '--out', str(out)]
    if not on_tty:
        return subprocess.run(args, env=env, capture_output=True, text=True, check=True,
                              timeout=120).stderr
    import fcntl
    import struct
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack('HHHH', 24, 100, 0, 0))  # a real size
    proc = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:  # the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    assert proc.wait(timeout=120) == 0
    return b''.join(chunks).decode(errors='replace')


def test_progress_bars_only_on_a_terminal(world: World, tmp_path: Path) -> None:
    piped = _ingest_stderr(world, tmp_path / 'a', on_tty=False)
    assert '\r' not in piped and 'ingest' not in piped, piped
    shown = _ingest_stderr(world, tmp_path / 'b', on_tty=True)
    assert '\r' in shown and 'ingest' in shown, shown


def test_file_outputs_are_replaced_whole_with_force_and_json_is_written(world: World,
                                                                        tmp_path: Path) -> None:
    files = {'--out': tmp_path / 'curve.json', '--plot': tmp_path / 'curve.png',
             '--json': tmp_path / 'fit.json'}
    for p in files.values():
        p.write_text('old')
    args = ['fit-curve', str(world.dataset)] + [x for k, p in files.items() for x in (k, str(p))]
    code, _out, err = invoke(args)
    assert code == 1 and 'exists already' in err
    assert all(p.read_text() == 'old' for p in files.values())
    code, _out, err = invoke([*args, '--force'])
    assert code == 0, err
    assert json.loads(files['--out'].read_text())['small']['a'] > 0
    assert json.loads(files['--json'].read_text())['curve']['small']['b'] < 0
    assert files['--plot'].read_bytes()[:4] == b'\x89PNG'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['curve.json', 'curve.png', 'fit.json']
    code, _out, err = invoke(['compare', str(world.depth_run), str(world.depth_run), '--json',
                              str(tmp_path / 'c.json')])
    assert code == 0, err
    assert json.loads((tmp_path / 'c.json').read_text())['kind'] == 'depth'


def test_the_world_was_never_written(world: World) -> None:
    assert sha(world.root) == world.extra['hash']
    assert stat_tree(world.root)
