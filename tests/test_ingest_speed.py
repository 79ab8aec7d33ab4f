"""Ingest's fast paths give what the general ones gave: the indexed MCAP read (rosbags' order),
the label reader (rosbags' messages), tables and maps written without pandas (pandas' bytes),
and a command that imports none of pandas, OpenCV, SciPy, torch or Open3D."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer

from fsai_tools.cones import EUFS_TAGS
from fsai_tools.datasets import cdr
from fsai_tools.datasets import msgtypes as mt
from fsai_tools.datasets.bags import BagSource
from fsai_tools.datasets.dataset import _save_npy
from fsai_tools.datasets.mapcsv import write_map
from fsai_tools.datasets.msgtypes import typestore
from fsai_tools.datasets.tables import OBJECT, STR, write_parquet

ROOT = Path(__file__).resolve().parents[1]


def _labels_msg(ts, t_ns: int, frame: str, n: int, rng: np.random.Generator) -> object:
    T = ts.types
    stamp = T['builtin_interfaces/msg/Time'](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
    labels = [T['fsai_msgs/msg/ConeLabel'](
        cone_id=int(rng.integers(-1, 300)), cone_class=int(rng.integers(0, 6)),
        box_left=rng.random(4, dtype=np.float32), box_right=rng.random(4, dtype=np.float32),
        keypoints_left=rng.random(14, dtype=np.float32),
        keypoints_right=rng.random(14, dtype=np.float32),
        position=T['geometry_msgs/msg/Point'](x=rng.normal(), y=rng.normal(), z=rng.normal()),
        visible_fraction=float(rng.random()), knocked_over=bool(rng.random() < 0.5),
        truncated=bool(rng.random() < 0.5), displaced=bool(rng.random() < 0.5))
        for _ in range(n)]
    return T[mt.LABEL_ARRAY](header=T['std_msgs/msg/Header'](stamp=stamp, frame_id=frame),
                             labels=labels)


@pytest.fixture(scope='module')
def shuffled_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An MCAP bag of several chunks whose messages are out of time order (and share
    stamps across chunks), with label arrays of every length and alignment."""
    ts = typestore()
    rng = np.random.default_rng(5)
    path = tmp_path_factory.mktemp('speed') / 'bag'
    t0 = 1_700_000_000 * 10**9
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        img = w.add_connection('/cam/compressed', mt.COMPRESSED, typestore=ts)
        lab = w.add_connection('/fsai/labels', mt.LABEL_ARRAY, typestore=ts)
        T = ts.types
        for k in range(14):
            t = t0 + int(rng.choice([0, 3, 1, 3, 7, 2])) * 10**8 + (k % 4) * 10**7
            hdr = T['std_msgs/msg/Header'](
                stamp=T['builtin_interfaces/msg/Time'](sec=t // 10**9, nanosec=t % 10**9),
                frame_id='cam')
            data = rng.integers(0, 255, 400_000, dtype=np.uint8)   # 3 messages a chunk
            w.write(img, t, ts.serialize_cdr(T[mt.COMPRESSED](header=hdr, format='jpeg',
                                                               data=data), mt.COMPRESSED))
            frame = 'base_link' + 'x' * (k % 5)          # both alignments of the labels
            w.write(lab, t, ts.serialize_cdr(_labels_msg(ts, t, frame, k % 4, rng),
                                             mt.LABEL_ARRAY))
    return path


def test_indexed_read_is_rosbags_read(shuffled_bag: Path) -> None:
    src = BagSource([shuffled_bag])
    g = src.groups[0]
    assert g._index is not None                  # the one-pass index was taken
    in_file = [t for _, t, _, _ in g._index]
    assert in_file != sorted(in_file) and len({at for *_, at in g._index}) >= 4
    ours = [(t, topic, bytes(raw)) for t, topic, _, raw, _, _ in g.raw(set(src.topics))]
    assert g._index is None
    with AnyReader([shuffled_bag], default_typestore=typestore()) as r:
        ref = [(t, c.topic, bytes(raw)) for c, t, raw in r.messages()]
    assert len(ref) == 28 and ours == ref


def test_label_reader_is_rosbags_deserializer(shuffled_bag: Path) -> None:
    src = BagSource([shuffled_bag])
    stores = src.typestores()
    assert stores and cdr.label_fields(stores[0].fielddefs) == cdr.LABEL_FIELDS
    seen = set()
    for m in src.messages(['/fsai/labels']):
        raw = stores[0].serialize_cdr(m.msg, mt.LABEL_ARRAY)
        got = cdr.cone_labels(memoryview(raw))
        assert got is not None and got.stamp_ns == m.t_ns
        assert got.rows.tobytes() == cdr.label_rows(list(m.msg.labels)).tobytes()
        first = ((((12 + len(m.msg.header.frame_id) + 1) + 3) & ~3) + 4) % 8
        seen.add((len(got.rows), first))
    assert {n for n, _ in seen} == {0, 1, 2, 3} and {a for n, a in seen if n} == {0, 4}
    assert cdr.cone_labels(memoryview(raw[:-5])) is None          # cut: left to rosbags


def test_tables_are_written_as_pandas_wrote_them(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    for n in (1, 7, 300):
        f = rng.normal(size=n)
        f[rng.random(n) < 0.3] = np.nan
        strs = [None if rng.random() < 0.2 else ''.join(rng.choice(list('ab_é€'), 3))
                for _ in range(n)]
        df = pd.DataFrame({'i': rng.integers(-10**15, 10**15, n), 'f': f,
                           'b': rng.random(n) < 0.5, 's': strs,
                           'o': pd.Series(strs, dtype=object)})
        df.to_parquet(tmp_path / 'pandas.parquet', index=False)
        write_parquet(tmp_path / 'ours.parquet', {'i': df['i'].to_numpy(), 'f': f,
                                                  'b': df['b'].to_numpy(), 's': strs, 'o': strs},
                      {'s': STR, 'o': OBJECT})
        assert (tmp_path / 'ours.parquet').read_bytes() == \
            (tmp_path / 'pandas.parquet').read_bytes()


def test_maps_and_arrays_are_written_as_before(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    n = 40
    x = rng.normal(0, 10.0 ** rng.uniform(-6, 6, n))
    x[:2] = (-0.00001, np.nan)
    cones = pd.DataFrame({'cls': rng.choice(list(EUFS_TAGS), n), 'x': x,
                          'y': rng.normal(0, 50, n), 'x_variance': rng.random(n)})
    pd.DataFrame({'tag': [EUFS_TAGS[c] for c in cones['cls']],
                  'x': np.round(cones['x'], 4), 'y': np.round(cones['y'], 4), 'direction': 0,
                  'x_variance': cones['x_variance'], 'y_variance': 0.01,
                  'xy_covariance': 0.0}).to_csv(tmp_path / 'pandas.csv', index=False)
    write_map(tmp_path / 'ours.csv', {k: cones[k].to_numpy() for k in cones.columns})
    assert (tmp_path / 'ours.csv').read_bytes() == (tmp_path / 'pandas.csv').read_bytes()
    for i, arr in enumerate([np.zeros(5, [('x', '<f4'), ('ring', '<u2')]), np.zeros(0),
                             rng.random((3, 4))[:, ::2], np.arange(12).reshape(3, 4)]):
        np.save(tmp_path / f'{i}a.npy', arr)
        _save_npy(tmp_path / f'{i}b.npy', arr)
        assert (tmp_path / f'{i}a.npy').read_bytes() == (tmp_path / f'{i}b.npy').read_bytes()


def test_ingest_command_imports_none_of_the_heavy_libraries(sim_dataset: Path,
                                                            tmp_path: Path) -> None:
    """On a simulator's bag (labels topic, odometry, clouds, stack output), as the demo's."""
    out = tmp_path / 'ds'
    code = ('import sys\nfrom fsai_tools.cli import main\n'
            f'sys.argv = ["fsai", "ingest", {str(sim_dataset.parent / "bag")!r}, "--out", '
            f'{str(out)!r}, "--quiet"]\n'
            'try:\n    main()\nexcept SystemExit as e:\n    assert not e.code, e.code\n'
            'import json\nprint(json.dumps(sorted(m for m in ("pandas", "cv2", "scipy", '
            '"torch", "open3d") if m in sys.modules)))\n')
    env = {**os.environ, 'PYTHONPATH': str(ROOT)}
    res = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         env=env, check=True)
    assert json.loads(res.stdout.strip().splitlines()[-1]) == []
    for name in ('frames.parquet', 'labels.parquet', 'odometry.parquet', 'map.csv',
                 'recorded_cones.parquet'):
        assert (out / name).read_bytes() == (sim_dataset / name).read_bytes()


@pytest.mark.parametrize('which', ['drive_mcap', 'sim'])
def test_direct_readers_read_what_rosbags_reads(which: str, bag_dir: Path,
                                                sim_dataset: Path) -> None:
    """Clouds (as decoded), camera infos (as the rig reads them), cone arrays and labels."""
    from fsai_tools.datasets import decode
    from fsai_tools.rig import baseline_from_info, camera_from_info

    bag = bag_dir / 'drive_mcap' if which == 'drive_mcap' else sim_dataset.parent / 'bag'
    src = BagSource([bag])
    readers = cdr.checked_readers(src.typestores()[0].fielddefs)
    want = {mt.CLOUD, mt.CAMERA_INFO, mt.CONE_ARRAY} | (
        {mt.LABEL_ARRAY} if which == 'sim' else set())
    assert want <= set(readers)
    seen: set[str] = set()
    for _, _, typ, raw, ts, _ in src.groups[0].raw(set(src.topics)):
        if typ not in readers:
            continue
        got, ref = readers[typ](memoryview(raw)), ts.deserialize_cdr(memoryview(raw), typ)
        assert got is not None
        seen.add(typ)
        if typ == mt.CLOUD:
            (a, na), (b, nb) = decode.cloud_array(got), decode.cloud_array(ref)
            assert na == nb and a.dtype == b.dtype and a.tobytes() == b.tobytes()
            assert got.header.frame_id == ref.header.frame_id
        elif typ == mt.CAMERA_INFO:
            ca, cb = camera_from_info(got, np.eye(4), 'f'), camera_from_info(ref, np.eye(4), 'f')
            assert (ca.width, ca.height, ca.distortion_model) == (
                cb.width, cb.height, cb.distortion_model)
            assert np.array_equal(ca.K, cb.K) and np.array_equal(ca.D, cb.D)
            assert baseline_from_info(got) == baseline_from_info(ref)
        elif typ == mt.CONE_ARRAY:
            assert decode.cone_array_rows(got) == decode.cone_array_rows(ref)
            assert decode.stamp_ns(got.header) == decode.stamp_ns(ref.header)
        else:
            assert got.rows.tobytes() == cdr.label_rows(list(ref.labels)).tobytes()
        assert readers[typ](memoryview(raw[:len(raw) // 2])) is None    # cut: rosbags reads
    assert seen == want
