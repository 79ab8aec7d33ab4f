"""``fsai export DATASET --format foxglove``: the MCAP read back with the ``mcap`` reader and
every message decoded with the schema the file carries (protobuf from its embedded descriptor
set, JSON against its JSON schema), checked against the dataset and the run folders written
by the real commands (detect, eval-depth, eval-slam, plan, eval-control) on a simulated run,
plus a derived reference dataset written in ``fsai reference``'s format."""

from __future__ import annotations

import json
import os
import shutil
from collections import defaultdict
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fsai_tools.cli import main
from fsai_tools.datasets.dataset import Dataset
from fsai_tools.foxglove.decode import Record, read_records, topics
from fsai_tools.foxglove.layout import named_topics

DS = '/fsai/dataset'


def _close(got: object, want: object, tol: float = 1e-6) -> None:
    np.testing.assert_allclose(np.asarray(got, float), np.asarray(want, float), atol=tol, rtol=0)


@pytest.fixture(scope='module')
def runs(sim_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Run folders of the simulated run made by the real commands (few frames, one variant)."""
    from fsai_tools.evals.depth import DepthOptions, run_eval_depth
    from fsai_tools.pipelines.detection.infer import detect
    from fsai_tools.weights import DEFAULT_DETECTOR, SHIPPED, WEIGHTS_DIR

    d = tmp_path_factory.mktemp('fox-runs')
    ds = Dataset(sim_dataset)
    frames = [int(f) for f in ds.frames['frame']]
    detect(ds, WEIGHTS_DIR / SHIPPED[DEFAULT_DETECTOR], d / 'detect', frames=frames[20:24],
           conf=0.25, progress=False)
    run_eval_depth(DepthOptions(sim_dataset, d / 'depth', tiers=('mono-bbox', 'mono-pnp'),
                                max_frames=12, progress=False, workers=1))
    assert main(['eval-slam', str(sim_dataset), '--out', str(d / 'slam'), '--variants',
                 'ekf-nn']) == 0
    assert main(['plan', str(sim_dataset), '--out', str(d / 'plan')]) == 0
    assert main(['eval-control', str(sim_dataset), '--out', str(d / 'control'), '--laps', '1',
                 '--controllers', 'stanley']) == 0
    return d


def _reference_dataset(parent: Path, out: Path) -> pd.DataFrame:
    """A derived dataset in fsai reference's format: frames shared (hard-linked) with the parent,
    dataset.json with derived_from and reference, map.csv with variances, reference_map.parquet."""
    shutil.copytree(parent, out, copy_function=os.link)
    meta = json.loads((parent / 'dataset.json').read_text())
    (out / 'dataset.json').unlink()
    meta.update(derived_from=str(parent), reference={'cones': 3, 'min_sightings': 3})
    (out / 'dataset.json').write_text(json.dumps(meta))
    ref = pd.DataFrame({'cone_id': [0, 1, 2], 'class': ['blue', 'yellow', 'orange'],
                        'x': [10.0, 12.0, 14.0], 'y': [1.5, -1.5, 0.0],
                        'cov_xx': [0.04, 0.01, 0.09], 'cov_xy': [0.0, 0.005, 0.0],
                        'cov_yy': [0.01, 0.01, 0.0025], 'n_sightings': [7, 12, 4]})
    ref.to_parquet(out / 'reference_map.parquet', index=False)
    (out / 'map.csv').unlink()
    pd.DataFrame({'tag': ref['class'], 'x': ref['x'], 'y': ref['y'], 'direction': 0,
                  'x_variance': ref['cov_xx'], 'y_variance': ref['cov_yy'],
                  'xy_covariance': ref['cov_xy']}).to_csv(out / 'map.csv', index=False)
    return ref


@pytest.fixture(scope='module')
def exported(sim_dataset: Path, runs: Path, tmp_path_factory: pytest.TempPathFactory
             ) -> tuple[Path, dict[str, list[Record]], pd.DataFrame]:
    d = tmp_path_factory.mktemp('fox-out')
    ref = _reference_dataset(sim_dataset, d / 'ref')
    out = d / 'run.mcap'
    assert main(['export', str(sim_dataset), '--format', 'foxglove', '--out', str(out),
                 '--runs', str(runs), '--runs', str(d / 'ref'), '--quiet']) == 0
    by_topic: dict[str, list[Record]] = defaultdict(list)
    for r in read_records(out):          # decodes every message of every channel
        by_topic[r.topic].append(r)
    return out, by_topic, ref


def test_recording_channels_hold_every_frame_on_its_own_clock(
        sim_dataset: Path, exported: tuple[Path, dict[str, list[Record]], pd.DataFrame]) -> None:
    out, recs, _ = exported
    ds = Dataset(sim_dataset)
    t = ds.frames['t_ns'].to_numpy(np.int64)
    per_frame = ['left/image', 'left/calibration', 'right/image', 'right/calibration', 'tf',
                 'labels/boxes', 'labels/cones', 'lidar']
    for what in per_frame:
        got = [r.log_time for r in recs[f'{DS}/{what}']]
        assert got == sorted(t.tolist()), what
    schemas = topics(out)
    assert schemas[f'{DS}/left/image'] == 'foxglove.CompressedImage'
    assert schemas[f'{DS}/lidar'] == 'foxglove.PointCloud'
    assert schemas[f'{DS}/tf'] == 'foxglove.FrameTransforms'
    for r, row in zip(recs[f'{DS}/left/image'], ds.frames.itertuples()):
        assert r.message.data == ds.file(row.left).read_bytes()      # bytes as stored
        assert r.message.format == 'jpeg'
        assert r.message.timestamp.seconds * 10**9 + r.message.timestamp.nanos == row.t_ns
    cal = recs[f'{DS}/left/calibration'][0].message
    assert list(cal.K) == pytest.approx(np.ravel(ds.rig.left.K).tolist())
    assert (cal.width, cal.height) == (ds.rig.left.width, ds.rig.left.height)
    # the cloud's bytes are the sweep's; fields as stored
    cloud = recs[f'{DS}/lidar'][5].message
    sweep = np.load(ds.file(ds.frames['cloud'].iloc[5]))
    assert cloud.data == sweep.tobytes() and cloud.point_stride == sweep.dtype.itemsize
    assert [f.name for f in cloud.fields][:3] == ['x', 'y', 'z']
    # map -> base_link is the true pose; base_link -> camera is the rig's
    tf = {(x.parent_frame_id, x.child_frame_id): x for x in recs[f'{DS}/tf'][7].message.transforms}
    row = ds.frames.iloc[7]
    mb = tf[('map', 'base_link')]
    assert (mb.translation.x, mb.translation.y) == pytest.approx((row.true_x, row.true_y))
    assert 2 * np.arctan2(mb.rotation.z, mb.rotation.w) == pytest.approx(row.true_yaw)
    bc = tf[('base_link', ds.rig.left.frame_id)]
    assert [bc.translation.x, bc.translation.y, bc.translation.z] == pytest.approx(
        ds.rig.left.T_base_cam[:3, 3].tolist())
    # the true map and trajectory
    assert len(recs[f'{DS}/map'][0].message.entities[0].cylinders) == len(ds.map())
    n_true = int((ds.odometry['source'] == 'truth').sum())
    assert len(recs[f'{DS}/truth'][0].message.poses) == n_true


def test_label_boxes_and_cones_equal_labels_parquet(
        sim_dataset: Path, exported: tuple[Path, dict[str, list[Record]], pd.DataFrame]) -> None:
    _, recs, _ = exported
    ds = Dataset(sim_dataset)
    lab = ds.labels
    f = int(lab['frame'].value_counts().idxmax())
    k = int(np.flatnonzero(ds.frames['frame'].to_numpy() == f)[0])
    rows = lab[lab['frame'] == f]
    boxes = [p for p in recs[f'{DS}/labels/boxes'][k].message.points if len(p.points) == 4]
    assert len(boxes) == len(rows)
    r = rows.iloc[0]
    _close([(p.x, p.y) for p in boxes[0].points],
           [(r.x1, r.y1), (r.x2, r.y1), (r.x2, r.y2), (r.x1, r.y2)])
    colour = boxes[0].outline_color
    assert (colour.r, colour.g, colour.b) != (1.0, 1.0, 1.0)
    cones = recs[f'{DS}/labels/cones'][k].message.entities[0]
    assert cones.frame_id == 'base_link'
    known = rows[rows['pos_x'].notna()]
    assert len(cones.cylinders) == len(known)
    c = cones.cylinders[0]
    assert (c.pose.position.x, c.pose.position.y) == pytest.approx(
        (known.iloc[0].pos_x, known.iloc[0].pos_y))
    assert c.size.z == pytest.approx(0.505 if known.iloc[0].cls == 'large_orange' else 0.325)


def test_estimates_errors_and_detections_equal_their_runs(
        sim_dataset: Path, runs: Path,
        exported: tuple[Path, dict[str, list[Record]], pd.DataFrame]) -> None:
    _, recs, _ = exported
    ds = Dataset(sim_dataset)
    t_of = dict(zip(ds.frames['frame'], ds.frames['t_ns']))
    est = pd.read_parquet(runs / 'depth' / 'estimates.parquet')
    pnp = est[(est['tier'] == 'mono-pnp') & est['x'].notna()]
    f = int(pnp['frame'].iloc[0])
    at = {r.log_time: r.message for r in recs['/fsai/depth/mono_pnp/cones']}
    ent = at[int(t_of[f])].entities[0]
    mine = pnp[pnp['frame'] == f]
    _close([(c.pose.position.x, c.pose.position.y) for c in ent.cylinders],
           list(zip(mine['x'], mine['y'])))
    seg = ent.lines[0].points       # estimate -> its label's true position
    truth = ds.labels.set_index('label').loc[mine['label'].iloc[0]]
    assert (seg[0].x, seg[0].y, seg[1].x, seg[1].y) == pytest.approx(
        (mine['x'].iloc[0], mine['y'].iloc[0], truth.pos_x, truth.pos_y))
    texts = {r.log_time: r.message for r in recs['/fsai/depth/mono_pnp/errors']}[int(t_of[f])]
    assert texts.texts[0].text == f'mono-pnp {100 * mine["rel_error"].iloc[0]:.1f} %'
    for tier in ('mono_bbox', 'mono_pnp'):
        assert len(recs[f'/fsai/depth/{tier}/cones']) == len(ds.frames)
    err = recs['/fsai/depth/mono_pnp/error']
    scored = pnp[pnp['rel_error'].notna()]
    assert [r.log_time for r in err] == sorted(int(t_of[x]) for x in scored['frame'].unique())
    assert err[0].message['avg_error_pct'] == pytest.approx(
        100 * scored[scored['frame'] == scored['frame'].min()]['rel_error'].mean(), abs=1e-3)
    det = pd.read_parquet(runs / 'detect' / 'detections.parquet')
    g = det[det['frame'] == det['frame'].iloc[0]]
    ann = {r.log_time: r.message for r in recs['/fsai/detect/boxes']}[int(t_of[g['frame'].iloc[0]])]
    _close([(b.points[0].x, b.points[2].y) for b in ann.points], list(zip(g['x1'], g['y2'])))
    assert ann.texts[0].text == f'{g["score"].iloc[0]:.2f}'


def test_slam_plan_control_and_reference(
        sim_dataset: Path, runs: Path,
        exported: tuple[Path, dict[str, list[Record]], pd.DataFrame]) -> None:
    _, recs, ref = exported
    hist = pd.read_parquet(runs / 'slam' / 'ekf-nn_map_history.parquet')
    maps = recs['/fsai/slam/ekf_nn/map']
    assert [r.log_time for r in maps] == sorted(hist['t_ns'].unique().tolist())
    last = hist[hist['t_ns'] == hist['t_ns'].max()]
    cyl = maps[-1].message.entities[0].cylinders
    _close([(c.pose.position.x, c.pose.position.y) for c in cyl], list(zip(last['x'], last['y'])))
    final = pd.read_csv(runs / 'slam' / 'ekf-nn_map.csv')
    assert len(recs['/fsai/slam/ekf_nn/map_final'][0].message.entities[0].cylinders) == len(final)
    tum = np.loadtxt(runs / 'slam' / 'ekf-nn.tum')
    poses = recs['/fsai/slam/ekf_nn/trajectory'][0].message.poses
    assert (poses[-1].position.x, poses[-1].position.y) == pytest.approx(tuple(tum[-1, 1:3]))
    path = pd.read_csv(runs / 'plan' / 'path.csv')
    line = recs['/fsai/plan/path'][0].message.entities[0].lines[0]
    assert len(line.points) == len(path) and line.points[3].x == pytest.approx(path['x_m'][3])
    assert len(recs['/fsai/control/stanley/driven'][0].message.poses) > 10
    # the reference map: cones and their σ ellipses (1 σ along each axis)
    ents = {e.id: e for e in recs['/fsai/ref/reference_map'][0].message.entities}
    _close([(c.pose.position.x, c.pose.position.y) for c in ents['cones'].cylinders],
           list(zip(ref['x'], ref['y'])))
    one_sigma = ents['sigma'].lines[0]       # cone 0: cov diag(0.04, 0.01): σ 0.2 m, 0.1 m
    xs = np.array([p.x for p in one_sigma.points]) - 10.0
    ys = np.array([p.y for p in one_sigma.points]) - 1.5
    assert (np.abs(xs).max(), np.abs(ys).max()) == pytest.approx((0.2, 0.1), abs=1e-3)


def test_layout_names_only_channels_the_file_has(
        exported: tuple[Path, dict[str, list[Record]], pd.DataFrame]) -> None:
    out, recs, _ = exported
    doc = json.loads(out.with_name('run.layout.json').read_text())
    names = named_topics(doc)
    assert names <= set(topics(out)) and names <= set(recs)
    assert doc['configById']['3D!fsai']['followTf'] == 'base_link'
    assert doc['configById']['Image!fsai']['imageMode']['imageTopic'] == f'{DS}/left/image'
    plotted = {p['value'] for p in doc['configById']['Plot!fsai']['paths']}
    assert plotted == {'/fsai/depth/mono_bbox/error.avg_error_pct',
                       '/fsai/depth/mono_pnp/error.avg_error_pct'}


def test_a_derived_dataset_exports_its_reference_map(
        sim_dataset: Path, exported: tuple[Path, dict[str, list[Record]], pd.DataFrame],
        tmp_path: Path) -> None:
    out, _, ref = exported
    derived = out.parent / 'ref'
    assert main(['export', str(derived), '--format', 'foxglove', '--out',
                 str(tmp_path / 'ref.mcap'), '--quiet']) == 0
    recs = [r for r in read_records(tmp_path / 'ref.mcap') if r.topic == f'{DS}/reference_map']
    assert len(recs[0].message.entities[0].cylinders) == len(ref)


def test_refusals(sim_dataset: Path, runs: Path,
                  exported: tuple[Path, dict[str, list[Record]], pd.DataFrame],
                  tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out, _, _ = exported
    before = out.read_bytes()
    args = ['export', str(sim_dataset), '--format', 'foxglove', '--out', str(out), '--quiet']
    assert main(args) == 1                               # kept without --force
    assert 'exists already; pass --force' in capsys.readouterr().err
    assert out.read_bytes() == before
    # a run of another dataset: one line naming both
    other = tmp_path / 'other'
    shutil.copytree(sim_dataset, other, copy_function=os.link)
    (other / 'dataset.json').unlink()
    meta = json.loads((sim_dataset / 'dataset.json').read_text())
    (other / 'dataset.json').write_text(json.dumps({**meta, 'sources': ['another.bag']}))
    foreign = tmp_path / 'depth-other'
    shutil.copytree(runs / 'depth', foreign)
    summary = json.loads((foreign / 'summary.json').read_text())
    (foreign / 'summary.json').write_text(json.dumps({**summary, 'dataset': str(other)}))
    rc = main(['export', str(sim_dataset), '--format', 'foxglove', '--out',
               str(tmp_path / 'x.mcap'), '--runs', str(foreign), '--quiet'])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and len(err.splitlines()) == 1
    assert str(other) in err and str(sim_dataset) in err
    assert not (tmp_path / 'x.mcap').exists() and not (tmp_path / 'x.layout.json').exists()
    # a folder that holds no run, and a wrong argument count, are usage errors
    (tmp_path / 'empty').mkdir()
    assert main(['export', str(sim_dataset), '--format', 'foxglove', '--out',
                 str(tmp_path / 'y.mcap'), '--runs', str(tmp_path / 'empty')]) == 2
    assert main(['export', 'yolo', str(sim_dataset), '--format', 'foxglove', '--out',
                 str(tmp_path / 'z.mcap')]) == 2
    assert main(['export', 'yolo', str(sim_dataset), '--out', str(tmp_path / 'z'),
                 '--runs', str(runs)]) == 2


def test_the_export_starts_without_pandas_cv2_torch_or_the_sdk(
        sim_dataset: Path, tmp_path: Path) -> None:
    """The export's own process imports none of the heavy modules (its start-up is most of
    what it costs beside copying the files)."""
    import subprocess
    import sys

    code = ('import sys\nfrom fsai_tools.cli import main\n'
            f'rc = main(["export", {str(sim_dataset)!r}, "--format", "foxglove", "--out", '
            f'{str(tmp_path / "x.mcap")!r}, "--quiet"])\n'
            'heavy = {"pandas", "cv2", "torch", "scipy", "foxglove", "mcap"} & set(sys.modules)\n'
            'print(rc, sorted(heavy))')
    env = {**os.environ, 'PYTHONPATH': str(Path(__file__).resolve().parents[1])}
    res = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True,
                         check=True)
    assert res.stdout.split('\n')[-2] == '0 []', res.stdout + res.stderr
    assert len(list(read_records(tmp_path / 'x.mcap'))) > 0


def test_stored_schemas_are_the_sdks() -> None:
    from fsai_tools.foxglove import schemas

    for name in schemas.NAMES:
        assert schemas.schema(name) == schemas.from_sdk(name), name


def test_mcap_writer_chunks_indexes_and_file_ranges(tmp_path: Path) -> None:
    """Messages of bytes and of file ranges over many small chunks, read back in log-time
    order through the chunk indexes and in file order, with the summary's statistics."""
    from mcap.reader import make_reader

    from fsai_tools.foxglove.mcapfile import FileRange, McapWriter

    blob = tmp_path / 'blob.bin'
    payload = np.random.default_rng(7).integers(0, 256, 50_000, np.uint8).tobytes()
    blob.write_bytes(payload)
    w = McapWriter(tmp_path / 'x.mcap', chunk_size=5_000)
    sid = w.schema('fsai.Test', 'jsonschema', b'{}')
    a, b = w.channel('/a', sid, 'json'), w.channel('/b', sid, 'json')
    want: dict[str, list[tuple[int, bytes]]] = {'/a': [], '/b': []}
    for k in range(40):
        t = 1_000 + 10 * (39 - k)             # written out of time order
        w.message(a, t, [f'{{"k": {k}}}'.encode()])
        want['/a'].append((t, f'{{"k": {k}}}'.encode()))
        off = 1000 * k
        w.message(b, t + 1, [b'<', FileRange(blob, off, 1000), b'>'])
        want['/b'].append((t + 1, b'<' + payload[off:off + 1000] + b'>'))
    w.close()
    with open(tmp_path / 'x.mcap', 'rb') as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 80
        assert summary.statistics.chunk_count == len(summary.chunk_indexes) > 3
        assert summary.statistics.message_start_time == 1000
        assert summary.statistics.message_end_time == 1391
        got: dict[str, list[tuple[int, bytes]]] = {'/a': [], '/b': []}
        times = []
        for _, channel, msg in reader.iter_messages(log_time_order=True):
            got[channel.topic].append((msg.log_time, msg.data))
            times.append(msg.log_time)
        assert times == sorted(times)
    for topic in want:
        assert sorted(got[topic]) == sorted(want[topic])


def test_columns_read_as_pandas_reads_them(tmp_path: Path) -> None:
    """tables.read_columns (pyarrow alone) gives the values and kinds read_table gives:
    integers with nulls as floats with NaN, strings and booleans with nulls as objects."""
    from fsai_tools.datasets.dataset import DatasetError, read_table
    from fsai_tools.datasets.tables import read_columns

    df = pd.DataFrame({'i': [1, 2, 3], 'f': [0.5, np.nan, 2.0], 's': ['a', None, 'c'],
                       'b': [True, False, True], 'u8': np.array([1, 2, 250], np.uint8)})
    df['n'] = pd.array([1, None, 3], dtype='Int64')
    df['bn'] = pd.array([True, None, False], dtype='boolean')
    df.to_parquet(tmp_path / 't.parquet', index=False, row_group_size=2)    # two chunks
    cols = read_columns(tmp_path / 't.parquet', {'i': 'i', 'f': 'f', 'b': 'b'})
    ref = read_table(tmp_path / 't.parquet')
    def plain(v: list[object]) -> list[object]:
        return [None if isinstance(x, float) and x != x else x for x in v]

    assert cols['bn'].tolist() == [True, None, False]   # nullable booleans: objects (None)
    for c in df.columns.drop('bn'):
        assert cols[c].dtype.kind == ref[c].to_numpy().dtype.kind, c
        want = ref[c].to_numpy()
        if want.dtype.kind == 'f':
            np.testing.assert_array_equal(cols[c], want.astype(float))
        else:
            assert plain(want.tolist()) == plain(cols[c].tolist()), c
        if c == 's':
            assert cols[c][1] != cols[c][1]                    # a null string: NaN
    with pytest.raises(DatasetError, match="column 's' holds object, not numbers"):
        read_columns(tmp_path / 't.parquet', {'s': 'f'})
    (tmp_path / 'cut.parquet').write_bytes((tmp_path / 't.parquet').read_bytes()[:100])
    with pytest.raises(DatasetError, match='not a readable parquet table'):
        read_columns(tmp_path / 'cut.parquet')
