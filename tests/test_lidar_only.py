"""LiDAR-only datasets: a frame per sweep, image commands refused, version-1 datasets still read."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from fsai_tools.cli import main
from fsai_tools.datasets.dataset import Dataset
from fsai_tools.datasets.decode import CLOUD_DTYPE
from fsai_tools.datasets.ingest import IngestOptions, ingest


@pytest.fixture(scope='module')
def lidar_ds(bag_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp('lidar_only') / 'ds'
    ingest([bag_dir / 'drive_mcap'], IngestOptions(out=out, progress=False, frames_from='lidar'))
    return out


def test_frames_from_lidar_on_a_camera_bag(lidar_ds: Path, bag_dir: Path, tmp_path: Path) -> None:
    ds = Dataset(lidar_ds)
    cam = Dataset(_camera_ds(bag_dir, tmp_path))
    assert ds.lidar_only and not cam.lidar_only
    assert len(ds.frames) == 10 and (ds.frames['left'] == '').all()
    assert (ds.frames['cloud'] != '').all() and (ds.frames['dt_cloud_ms'] == 0).all()
    # the frame stamps are the clouds' own, and the clouds are the camera frames' clouds
    assert np.allclose(ds.frames['t_ns'].to_numpy(),
                       cam.frames['t_ns'].to_numpy() + cam.frames['dt_cloud_ms'].to_numpy() * 1e6)
    a, b = ds.load_cloud(3), cam.load_cloud(3)
    assert a.dtype.names[-1] == 'return_type' and (a['return_type'] == 0).all()
    assert np.array_equal(a['x'], b['x']) and np.array_equal(a['ring'], b['ring'])
    assert ds.rig.left is None and ds.rig.lidar is not None
    notes = ' '.join(ds.meta['notes'])
    assert '--frames-from lidar' in notes and 'camera topics are not used' in notes


def _camera_ds(bag_dir: Path, tmp_path: Path) -> Path:
    ingest([bag_dir / 'drive_mcap'], IngestOptions(out=tmp_path / 'cam', progress=False))
    return tmp_path / 'cam'


@pytest.mark.parametrize('args', [
    ['fit-curve', '{ds}'],
    ['export', 'yolo', '{ds}', '--out', '{tmp}/y'],
    ['train', 'rektnet', '{ds}', '--out', '{tmp}/r', '--epochs', '1'],
    ['detect', '{ds}', '--weights', 'yolov5n-sim', '--out', '{tmp}/d'],
    ['eval-depth', '{ds}', '--out', '{tmp}/e', '--tiers', 'mono-bbox'],
])
def test_image_commands_refuse_naming_the_camera(lidar_ds: Path, tmp_path: Path, args: list[str],
                                                 capsys: pytest.CaptureFixture) -> None:
    rc = main([a.format(ds=lidar_ds, tmp=tmp_path) for a in args])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1, err
    assert 'left camera' in err[0] and 'LiDAR-only' in err[0] and str(lidar_ds) in err[0]
    assert not any(p.name in ('y', 'r', 'd', 'e') for p in tmp_path.iterdir())


def test_no_camera_and_no_lidar_flag_errors(bag_dir: Path, tmp_path: Path,
                                            capsys: pytest.CaptureFixture) -> None:
    rc = main(['ingest', str(bag_dir / 'drive_mcap'), '--out', str(tmp_path / 'x'),
               '--frames-from', 'lidar', '--require', 'right', '--quiet'])
    assert rc == 1 and 'frames from LiDAR sweeps have no camera images' in capsys.readouterr().err


def test_version_1_dataset_still_reads(lidar_ds: Path, tmp_path: Path) -> None:
    """A schema-1 dataset (clouds without return_type) opens; its clouds read with type 0."""
    old = tmp_path / 'v1'
    shutil.copytree(lidar_ds, old)
    meta = json.loads((old / 'dataset.json').read_text())
    meta['schema_version'] = 1
    del meta['frames_from']
    (old / 'dataset.json').write_text(json.dumps(meta))
    new = Dataset(lidar_ds).load_cloud(2)
    v1 = np.zeros(len(new), CLOUD_DTYPE)
    for n in CLOUD_DTYPE.names:
        v1[n] = new[n]
    np.save(old / 'clouds' / '000002.npy', v1)
    ds = Dataset(old)
    c = ds.load_cloud(2)
    assert c.dtype == new.dtype and (c['return_type'] == 0).all()
    assert np.array_equal(c['x'], new['x']) and np.array_equal(c['time'], new['time'])
    meta['schema_version'] = 3
    (old / 'dataset.json').write_text(json.dumps(meta))
    with pytest.raises(Exception, match='schema_version 3, this fsai reads 1, 2'):
        Dataset(old)


def test_static_truth_for_a_lidar_only_rig(tmp_path: Path) -> None:
    """--static cones (vehicle frame) become every frame's truth, all around the LiDAR, in range."""
    import pandas as pd

    from fsai_tools.datasets.truth import TruthBuilder
    from fsai_tools.rig import Lidar, Rig, mount_pose

    rig = Rig(name='lidar-only', lidar=Lidar(mount_pose(1.0, 0.0, 0.4), 'VLP16', 'velodyne'))
    csv = tmp_path / 'static.csv'
    csv.write_text('class,range_m,bearing_deg\nblue,5,0\nyellow,8,180\norange,12,-90\n'
                   'blue,60,45\n')
    builder = TruthBuilder(rig, 40.0)
    static = builder.read_static(csv)
    frames = pd.DataFrame({'frame': [0, 1], 't_ns': [0, 100_000_000]})
    rows = builder.from_positions(frames, None, static, [], None)
    assert len(rows) == 6                                  # 3 cones in range, twice; 60 m is not
    behind = [r for r in rows if r['cls'] == 'yellow']
    assert np.allclose([behind[0]['pos_x'], behind[0]['pos_y']], [-8, 0], atol=1e-9)
    assert {r['source'] for r in rows} == {'static'}
