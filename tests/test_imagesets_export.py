"""Image sets (FSOCO, YOLO, COCO) round trip through ingest and export; TUM, show."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
import yaml

from fsai_tools.cli import main
from fsai_tools.datasets.dataset import Dataset


def _fsoco_folder(root: Path) -> list[dict]:
    """A small Supervisely folder as FSOCO ships it."""
    rng = np.random.default_rng(1)
    (root / 'team_a' / 'img').mkdir(parents=True)
    (root / 'team_a' / 'ann').mkdir()
    truth = []
    for i in range(4):
        img = (rng.random((240, 400, 3)) * 255).astype(np.uint8)
        name = f'img_{i:02d}.jpg'
        cv2.imwrite(str(root / 'team_a' / 'img' / name), img)
        objs = []
        for j, (cls, tags) in enumerate([('blue_cone', []), ('yellow_cone', ['truncated']),
                                         ('large_orange_cone', ['knocked_over'])]):
            x1, y1 = 20 + 100 * j + i, 50 + 10 * j
            objs.append({'classTitle': cls, 'geometryType': 'rectangle',
                         'tags': [{'name': t, 'value': None} for t in tags],
                         'points': {'exterior': [[x1, y1], [x1 + 30, y1 + 45]], 'interior': []}})
            truth.append({'image': i, 'cls': cls, 'x1': x1, 'tags': tags})
        objs.append({'classTitle': 'seg_blue_cone', 'geometryType': 'bitmap', 'tags': [],
                     'bitmap': {'data': '', 'origin': [0, 0]}})
        ann = {'size': {'height': 240, 'width': 400}, 'tags': [], 'objects': objs}
        (root / 'team_a' / 'ann' / f'{name}.json').write_text(json.dumps(ann))
    return truth


def _boxes(ds: Dataset) -> pd.DataFrame:
    return ds.labels[['frame', 'cls', 'x1', 'y1', 'x2', 'y2', 'knocked_over', 'truncated']
                     ].sort_values(['frame', 'x1']).reset_index(drop=True)


def test_fsoco_round_trip(tmp_path: Path) -> None:
    _fsoco_folder(tmp_path / 'fsoco')
    assert main(['ingest', str(tmp_path / 'fsoco'), '--out', str(tmp_path / 'ds'), '--quiet']) == 0
    ds = Dataset(tmp_path / 'ds')
    assert len(ds.frames) == 4 and len(ds.labels) == 12
    lab = ds.labels
    assert lab.loc[lab['cls'] == 'yellow', 'truncated'].all()
    assert lab.loc[lab['cls'] == 'large_orange', 'knocked_over'].all()
    assert not lab.loc[lab['cls'] == 'blue', ['truncated', 'knocked_over']].any().any()
    # images kept byte for byte
    src = (tmp_path / 'fsoco' / 'team_a' / 'img' / 'img_00.jpg').read_bytes()
    assert (ds.root / ds.frames['left'].iloc[0]).read_bytes() == src
    assert main(['export', 'fsoco', str(tmp_path / 'ds'), '--out', str(tmp_path / 'exp')]) == 0
    assert (tmp_path / 'exp' / 'meta.json').is_file()
    assert main(['ingest', str(tmp_path / 'exp'), '--out', str(tmp_path / 'ds2'), '--quiet']) == 0
    pd.testing.assert_frame_equal(_boxes(ds), _boxes(Dataset(tmp_path / 'ds2')))


def test_yolo_export_layout_and_round_trip(tmp_path: Path) -> None:
    _fsoco_folder(tmp_path / 'fsoco')
    main(['ingest', str(tmp_path / 'fsoco'), '--out', str(tmp_path / 'ds'), '--quiet'])
    assert main(['export', 'yolo', str(tmp_path / 'ds'), '--out', str(tmp_path / 'y')]) == 0
    y = tmp_path / 'y'
    data = yaml.safe_load((y / 'data.yaml').read_text())
    assert data['names'][0] == 'blue' and data['nc'] == 5
    imgs = sorted(p.stem for p in (y / 'images').iterdir())
    labs = sorted(p.stem for p in (y / 'labels').iterdir())
    assert imgs == labs == ['000000', '000001', '000002', '000003']
    first = (y / 'labels' / '000000.txt').read_text().split('\n')[0].split()
    assert first[0] == '0'
    assert float(first[1]) == pytest.approx((20 + 15) / 400, abs=1e-6)
    assert main(['ingest', str(y), '--out', str(tmp_path / 'ds2'), '--quiet']) == 0
    a, b = _boxes(Dataset(tmp_path / 'ds')), _boxes(Dataset(tmp_path / 'ds2'))
    assert np.allclose(a[['x1', 'y1', 'x2', 'y2']], b[['x1', 'y1', 'x2', 'y2']], atol=1e-3)
    assert list(a['cls']) == list(b['cls'])
    assert main(['export', 'yolo', str(tmp_path / 'ds'), '--out', str(y)]) == 1  # exists
    assert main(['export', 'yolo', str(tmp_path / 'ds'), '--out', str(y), '--force']) == 0


def test_coco_export_reads_in_pycocotools_and_round_trips(tmp_path: Path) -> None:
    from pycocotools.coco import COCO

    _fsoco_folder(tmp_path / 'fsoco')
    main(['ingest', str(tmp_path / 'fsoco'), '--out', str(tmp_path / 'ds'), '--quiet'])
    assert main(['export', 'coco', str(tmp_path / 'ds'), '--out', str(tmp_path / 'c')]) == 0
    coco = COCO(str(tmp_path / 'c' / 'annotations.json'))
    assert len(coco.getImgIds()) == 4 and len(coco.getAnnIds()) == 12
    assert [c['name'] for c in coco.loadCats(coco.getCatIds())][:2] == ['blue', 'yellow']
    assert main(['ingest', str(tmp_path / 'c' / 'annotations.json'), '--out',
                 str(tmp_path / 'ds2'), '--quiet']) == 0
    pd.testing.assert_frame_equal(_boxes(Dataset(tmp_path / 'ds')),
                                  _boxes(Dataset(tmp_path / 'ds2')), check_exact=False, atol=1e-3)


def test_tum_export_reads_in_evo(bag_dir: Path, tmp_path: Path) -> None:
    from evo.tools import file_interface

    main(['ingest', str(bag_dir / 'drive_mcap'), '--out', str(tmp_path / 'ds'), '--quiet'])
    assert main(['export', 'tum', str(tmp_path / 'ds'), '--out', str(tmp_path / 't')]) == 0
    truth = file_interface.read_tum_trajectory_file(str(tmp_path / 't' / 'truth.tum'))
    odo = file_interface.read_tum_trajectory_file(str(tmp_path / 't' / 'odometry.tum'))
    assert truth.num_poses == odo.num_poses == 105
    assert truth.positions_xyz[10, 0] == pytest.approx(0.5)


def test_bag_labels_by_frame_number_get_matched_to_map_cones(bag_dir: Path, tmp_path: Path
                                                              ) -> None:
    """Boxes from --labels (files named by frame) take the map cone they cover."""
    from bagfactory import small_rig

    from fsai_tools.datasets.truth import TruthBuilder

    main(['ingest', str(bag_dir / 'drive_mcap'), '--out', str(tmp_path / 'ds'), '--quiet'])
    ds = Dataset(tmp_path / 'ds')
    lab = ds.labels[ds.labels['frame'] == 0]
    tb = TruthBuilder(small_rig(), 40)
    boxes, _ = tb.projected_boxes(list(lab['cls']), lab[['pos_x', 'pos_y']].to_numpy())
    d = tmp_path / 'yolo'
    (d / 'labels').mkdir(parents=True)
    (d / 'images').mkdir()
    w, h = 320, 180
    lines = []
    for (x1, y1, x2, y2), cls in zip(boxes, lab['cls']):
        x1, y1, x2, y2 = max(x1, 0), max(y1, 0), min(x2, w), min(y2, h)
        cid = ['blue', 'yellow', 'orange', 'large_orange', 'unknown'].index(cls)
        lines.append(f'{cid} {(x1 + x2) / 2 / w} {(y1 + y2) / 2 / h} '
                     f'{(x2 - x1) / w} {(y2 - y1) / h}')
    (d / 'labels' / '000000.txt').write_text('\n'.join(lines))
    cv2.imwrite(str(d / 'images' / '000000.jpg'), np.zeros((h, w, 3), np.uint8))
    assert main(['ingest', str(bag_dir / 'drive_mcap'), '--out', str(tmp_path / 'ds2'),
                 '--labels', str(d), '--quiet']) == 0
    got = Dataset(tmp_path / 'ds2').labels
    got0 = got[(got['frame'] == 0) & got['x1'].notna()]
    assert len(got0) == len(lab)
    assert (got0['source'] == 'labels+map').all()
    assert sorted(got0['cone_id']) == sorted(lab['cone_id'])


def test_show_draws_boxes_and_lidar(bag_dir: Path, tmp_path: Path) -> None:
    main(['ingest', str(bag_dir / 'drive_mcap'), '--out', str(tmp_path / 'ds'), '--quiet'])
    assert main(['show', str(tmp_path / 'ds'), '--frames', '0,3-4',
                 '--out', str(tmp_path / 's')]) == 0
    files = sorted(p.name for p in (tmp_path / 's').iterdir())
    assert files == ['frame_000000.jpg', 'frame_000003.jpg', 'frame_000004.jpg']
    drawn = cv2.imread(str(tmp_path / 's' / 'frame_000000.jpg'))
    plain = Dataset(tmp_path / 'ds').load_image(0)
    assert drawn.shape == plain.shape and np.abs(drawn.astype(int) - plain).sum() > 0
