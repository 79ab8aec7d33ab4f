"""KITTI 3D-object layout: simulate -> ingest -> export kitti -> ingest -> eval-depth gives the
same Table 1; a folder written from the format's definition ingests; bad folders get one line."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from fsai_tools.cli import main
from fsai_tools.datasets.dataset import Dataset
from fsai_tools.evals.depth import DepthOptions, run_eval_depth
from fsai_tools.rig import rig_to_dict

FIELDS = 'x,y,z,intensity,ring,time'


@pytest.fixture(scope='module')
def trip(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A 1.5 s simulation (seed 5, a fifth of the cones knocked over), ingested, exported as
    KITTI and ingested again; Table 1 of the first dataset."""
    from fsai_tools.datasets.ingest import IngestOptions, ingest
    from fsai_tools.datasets.sim.scene import SceneConfig
    from fsai_tools.datasets.sim.simulate import SimOptions, simulate

    d = tmp_path_factory.mktemp('kitti')
    simulate(SimOptions(track='small_track', out=d / 'bag', seed=5, duration=1.5, progress=False,
                        scene=SceneConfig(knocked_share=0.2)))
    ingest([d / 'bag'], IngestOptions(out=d / 'ds', progress=False))
    assert main(['export', str(d / 'ds'), '--format', 'kitti', '--out', str(d / 'k'),
                 '--point-fields', FIELDS, '--quiet']) == 0
    assert main(['ingest', str(d / 'k'), '--out', str(d / 'ds2'), '--quiet']) == 0
    return {'d': d, 'ds': d / 'ds', 'k': d / 'k', 'ds2': d / 'ds2',
            'table1': _table1(d / 'ds', d / 'ev1')}


def _table1(ds: Path, out: Path) -> dict:
    return run_eval_depth(DepthOptions(dataset=ds, out=out, progress=False, workers=1))


def _rows(res: dict) -> dict[str, dict]:
    return {r['tier']: {k: v for k, v in r.to_json().items() if k != 'ms_per_frame'}
            for r in res['rows']}


def _close(a: object, b: object, path: str = '') -> None:
    """Equal, numbers to 1e-6 (the positions pass through the camera frame and back)."""
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _close(a[k], b[k], f'{path}.{k}')
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f'{path}[{i}]')
    elif isinstance(a, float) and isinstance(b, (float, int)):
        assert (math.isnan(a) and math.isnan(b)) or abs(a - b) <= 1e-6 * max(1.0, abs(a)), \
            (path, a, b)
    else:
        assert a == b, (path, a, b)


def test_round_trip_gives_the_same_table1(trip: dict) -> None:
    a, b = trip['table1'], _table1(trip['ds2'], trip['d'] / 'ev2')
    assert len(a['rows']) == 10 and not b['skipped_tiers']
    _close(_rows(a), _rows(b))
    md = [[ln.rsplit('|', 2)[0] if 'ms/frame' in ln or ln.count('±') else ln
           for ln in (trip['d'] / e / 'table1.md').read_text().splitlines()[4:]]
          for e in ('ev1', 'ev2')]
    assert md[0] == md[1]          # the printed tables, every digit (timings aside)


def test_round_trip_gives_back_labels_frames_times_and_rig(trip: dict) -> None:
    a, b = Dataset(trip['ds']), Dataset(trip['ds2'])
    la, lb = a.labels, b.labels
    assert len(la) == len(lb) > 100
    pos = np.hypot(*(la[['pos_x', 'pos_y']].to_numpy() - lb[['pos_x', 'pos_y']].to_numpy()).T)
    assert pos.max() < 1e-3
    box = ['x1', 'y1', 'x2', 'y2']
    assert np.abs(la[box].to_numpy() - lb[box].to_numpy()).max() < 0.01
    for col in ('cls', 'frame', 'knocked_over', 'truncated', 'cone_id'):
        assert np.array_equal(la[col].to_numpy(), lb[col].to_numpy()), col
    assert la['knocked_over'].any()
    assert np.array_equal(a.frames['t_ns'], b.frames['t_ns'])
    assert np.array_equal(a.frames['frame'], b.frames['frame'])
    assert rig_to_dict(a.rig) == rig_to_dict(b.rig)
    assert (b.frames['left_encoding'] == 'png').all()       # the JPEGs re-encoded once
    img_a, img_b = a.load_image(1), b.load_image(1)
    assert np.array_equal(img_a, img_b)                     # PNG is lossless
    ca, cb = a.load_cloud(2), b.load_cloud(2)
    assert all(np.array_equal(ca[n], cb[n]) for n in ca.dtype.names)


def test_export_layout_is_kitti(trip: dict) -> None:
    k = trip['k']
    n = len(Dataset(trip['ds']).frames)
    for sub, ext in (('calib', 'txt'), ('image_2', 'png'), ('image_3', 'png'),
                     ('velodyne', 'bin'), ('label_2', 'txt')):
        assert sorted(p.name for p in (k / sub).iterdir()) == [f'{i:06d}.{ext}' for i in range(n)]
    calib = (k / 'calib' / '000000.txt').read_text().splitlines()
    assert [ln.split(':')[0] for ln in calib] == ['P0', 'P1', 'P2', 'P3', 'R0_rect',
                                                 'Tr_velo_to_cam', 'Tr_imu_to_velo']
    p3 = np.array(calib[3].split()[1:], float).reshape(3, 4)
    assert p3[0, 3] == pytest.approx(-530.0 * 0.12)         # -fx * baseline
    line = (k / 'label_2' / '000001.txt').read_text().splitlines()[0].split()
    assert len(line) == 15 and line[0].endswith('_cone')
    assert float(line[8]) > float(line[9])  # h > w: an upright cone's box (unless knocked over)
    pts = np.fromfile(k / 'velodyne' / '000000.bin', dtype=np.float32).reshape(-1, 6)
    assert len(pts) > 1000 and len((k / 'poses.txt').read_text().splitlines()) == n
    assert len((k / 'times.txt').read_text().split()) == n


def test_without_image_3_the_stereo_tiers_are_skipped_and_the_rest_equal(
        trip: dict) -> None:
    d = trip['d']
    shutil.copytree(trip['k'], d / 'k_mono')
    shutil.rmtree(d / 'k_mono' / 'image_3')
    assert main(['ingest', str(d / 'k_mono'), '--out', str(d / 'mono'), '--quiet']) == 0
    res = _table1(d / 'mono', d / 'ev_mono')
    assert set(res['skipped_tiers']) == {'stereo-full-top1', 'stereo-full-top2',
                                         'stereo-slender-top1', 'stereo-slender-top2',
                                         'mono-stereo', '3-tier'}
    assert 'image_3' in res['skipped_tiers']['3-tier']
    assert 'Skipped' in (d / 'ev_mono' / 'table1.md').read_text()
    full = _rows(trip['table1'])
    _close({t: full[t] for t in ('lidar', 'lidar-centroid', 'mono-bbox', 'mono-pnp')},
           _rows(res))
    rc = main(['eval-depth', str(d / 'mono'), '--out', str(d / 'ev_x'), '--tiers',
               'stereo-full-top1', '--quiet'])
    assert rc == 1 and not (d / 'ev_x').exists()


def test_lidar_only_folder_gives_a_lidar_only_dataset(trip: dict) -> None:
    d = trip['d']
    shutil.copytree(trip['k'], d / 'k_lidar', ignore=shutil.ignore_patterns('image_*'))
    assert main(['ingest', str(d / 'k_lidar'), '--out', str(d / 'lid'), '--quiet']) == 0
    ds = Dataset(d / 'lid')
    assert ds.lidar_only and ds.rig.left is None and ds.rig.lidar is not None
    res = run_eval_depth(DepthOptions(dataset=d / 'lid', out=d / 'ev_lid', progress=False))
    assert res['range_origin'] == 'lidar' and [r['tier'] for r in res['rows']] == [
        'lidar', 'lidar-centroid']
    assert res['rows'][0]['n_estimated'] > 0
    # and a LiDAR-only dataset exports (no image_2/) and comes back LiDAR-only
    assert main(['export', str(d / 'lid'), '--format', 'kitti', '--out', str(d / 'k_lid2'),
                 '--point-fields', FIELDS, '--quiet']) == 0
    assert not (d / 'k_lid2' / 'image_2').exists()
    assert main(['ingest', str(d / 'k_lid2'), '--out', str(d / 'lid2'), '--quiet']) == 0
    back = Dataset(d / 'lid2')
    assert back.lidar_only and len(back.labels) == len(ds.labels)
    assert np.abs(back.labels['pos_x'].to_numpy() - ds.labels['pos_x'].to_numpy()).max() < 1e-3


# ------------------------------------------------------------------ a third-party folder

# KITTI's own numbers for drive 0009 (P2 of camera 2, 6 cm left of camera 0, R0_rect a small turn)
P2 = np.array([[721.5377, 0.0, 609.5593, 44.85728], [0.0, 721.5377, 172.854, 0.2163791],
               [0.0, 0.0, 1.0, 0.002745884]])
R0 = np.array([[0.9999239, 0.00983776, -0.007445048], [-0.009869795, 0.9999421, -0.004278459],
               [0.007402527, 0.004351614, 0.9999631]])
TR = np.array([[7.533745e-03, -9.999714e-01, -6.166020e-04, -4.069766e-03],
               [1.480249e-02, 7.280733e-04, -9.998902e-01, -7.631618e-02],
               [9.998621e-01, 7.523790e-03, 1.480755e-02, -2.717806e-01]])
LIDAR_HEIGHT = 1.73
CONES = [('Blue', 8.0, 2.0), ('Yellow', 8.5, -2.1), ('OrangeBig', 12.0, 0.4), ('Blue', 15.0, 2.5)]


def _rect_of_velo(p: np.ndarray) -> np.ndarray:
    return R0 @ (TR[:, :3] @ p + TR[:, 3])


def _write_third_party(root: Path, n: int = 3, cones: list = CONES) -> None:
    for sub in ('calib', 'image_2', 'velodyne', 'label_2'):
        (root / sub).mkdir(parents=True)
    fmt = lambda m: ' '.join(f'{v:.12e}' for v in np.ravel(m))  # noqa: E731 - as KITTI writes
    calib = (f'P0: {fmt(P2)}\nP1: {fmt(P2)}\nP2: {fmt(P2)}\nP3: {fmt(P2)}\n'
             f'R0_rect: {fmt(R0)}\nTr_velo_to_cam: {fmt(TR)}\n'
             f'Tr_imu_to_velo: {fmt(np.eye(3, 4))}\n')
    rng = np.random.default_rng(11)
    for i in range(n):
        name = f'{i:06d}'
        (root / 'calib' / f'{name}.txt').write_text(calib)
        cv2.imwrite(str(root / 'image_2' / f'{name}.png'), np.full((375, 1242, 3), 90, np.uint8))
        pts = rng.uniform(-20, 20, (500, 4)).astype(np.float32)
        pts[:, 2] = -LIDAR_HEIGHT
        pts.tofile(root / 'velodyne' / f'{name}.bin')
        lines = []
        for j, (cls, x, y) in enumerate(cones):
            loc = _rect_of_velo(np.array([x, y, -LIDAR_HEIGHT]))
            box = '0.00 0.00 0.00 0.00' if j == 1 else '600.00 160.00 620.00 200.00'
            h = 0.505 if cls == 'OrangeBig' else 0.325
            lines.append(f'{cls} 0.00 {j % 2} -1.57 {box} {h:.2f} 0.23 0.23 '
                         f'{loc[0]:.4f} {loc[1]:.4f} {loc[2]:.4f} 0.00')
        lines.append('DontCare -1 -1 -10 500.00 150.00 520.00 170.00 -1 -1 -1 -1000 -1000 '
                     '-1000 -10')
        (root / 'label_2' / f'{name}.txt').write_text('\n'.join(lines) + '\n')


def test_third_party_folder_ingests_with_the_right_positions(tmp_path: Path) -> None:
    _write_third_party(tmp_path / 'kitti' / 'training')
    assert main(['ingest', str(tmp_path / 'kitti'), '--out', str(tmp_path / 'ds'),
                 '--quiet']) == 0
    ds = Dataset(tmp_path / 'ds')
    lab = ds.labels
    assert len(lab) == 3 * len(CONES) and set(lab['cls']) == {'blue', 'yellow', 'large_orange'}
    lidar_xy = ds.rig.lidar.T_base_lidar[:2, 3]
    for k, (_, x, y) in enumerate(CONES):
        got = lab[lab['label'] % len(CONES) == k]
        # base_link: the LiDAR's axes, on the ground under it
        assert np.abs(got['pos_x'] - lidar_xy[0] - x).max() < 1e-3
        assert np.abs(got['pos_y'] - lidar_xy[1] - y).max() < 1e-3
        assert np.abs(got['pos_z']).max() < 1e-3
    assert ds.rig.lidar.T_base_lidar[2, 3] == pytest.approx(LIDAR_HEIGHT, abs=1e-3)
    assert ds.rig.left.width == 1242 and ds.rig.left.K[0, 0] == pytest.approx(721.5377)
    # camera 2 sits 6 cm left of camera 0 (P2's translation / fx)
    c0 = ds.rig.left.T_base_cam[:3, 3]
    assert ds.rig.right is None and np.isfinite(c0).all()
    projected = lab[lab['label'] % len(CONES) == 1]        # box all zeros: the model projected
    assert (projected['x2'] > projected['x1']).all() and (projected['y1'] > 0).all()
    assert lab['occluded'].tolist()[:2] == [0.0, 0.1]      # levels 0 and 1
    assert (ds.frames['t_ns'].diff().dropna() == 100_000_000).all()
    assert any('0.1 s apart' in n for n in ds.meta['notes'])


def test_classes_map_and_unknown_classes(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    cones = [('cone_b', 8.0, 2.0), ('cone_y', 8.5, -2.1), ('traffic_cone', 9.0, 0.0)]
    _write_third_party(tmp_path / 'k', 1, cones)
    rc = main(['ingest', str(tmp_path / 'k'), '--out', str(tmp_path / 'ds'), '--quiet'])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and 'cone_b, cone_y, traffic_cone' in err[0]
    assert '--classes' in err[0]
    (tmp_path / 'map.yaml').write_text('cone_b: blue\ncone_y: yellow\ntraffic_cone: orange\n')
    assert main(['ingest', str(tmp_path / 'k'), '--out', str(tmp_path / 'ds'), '--classes',
                 str(tmp_path / 'map.yaml'), '--quiet']) == 0
    assert Dataset(tmp_path / 'ds').labels['cls'].tolist() == ['blue', 'yellow', 'orange']


def _nan_point(root: Path) -> str:
    pts = np.zeros((10, 4), np.float32)
    pts[3, 1] = np.nan
    pts.tofile(root / 'velodyne' / '000001.bin')
    return 'velodyne/000001.bin'


def _fourteen(root: Path) -> str:
    p = root / 'label_2' / '000002.txt'
    p.write_text('Blue 0.00 0 -1.57 600 160 620 200 0.33 0.23 0.23 1.0 1.5 8.0\n')
    return 'label_2/000002.txt'


def _no_tr(root: Path) -> str:
    for p in (root / 'calib').iterdir():
        p.write_text(''.join(ln + '\n' for ln in p.read_text().splitlines()
                             if not ln.startswith('Tr_velo_to_cam')))
    return 'Tr_velo_to_cam'


def _mismatch(root: Path) -> str:
    (root / 'velodyne' / '000001.bin').unlink()
    (root / 'velodyne' / '000002.bin').unlink()
    return 'velodyne/ lacks 000001, 000002'


def _cut_points(root: Path) -> str:
    np.zeros(10 * 4 + 1, np.float32).tofile(root / 'velodyne' / '000000.bin')
    return '164 bytes'


def _calib_differs(root: Path) -> str:
    p = root / 'calib' / '000002.txt'
    p.write_text(p.read_text().replace('P2: 7.215377', 'P2: 7.000000'))
    return 'calib/000002.txt: P2 differ'


def _not_text(root: Path) -> str:
    (root / 'label_2' / '000001.txt').write_bytes(b'Blue \xff\xfe 0 0\n')
    return 'label_2/000001.txt: cannot be read as text'


def _no_calib(root: Path) -> str:
    shutil.rmtree(root / 'calib')
    return 'missing calib/'


@pytest.mark.parametrize('damage', [_no_calib, _fourteen, _nan_point, _no_tr, _mismatch,
                                    _cut_points, _calib_differs, _not_text])
def test_bad_folders_get_one_line(tmp_path: Path, capsys: pytest.CaptureFixture,
                                  damage: object) -> None:
    root = tmp_path / 'k'
    _write_third_party(root)
    want = damage(root)
    rc = main(['ingest', str(root), '--out', str(tmp_path / 'ds'), '--quiet'])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1, err
    assert want in err[0], err[0]
    assert not (tmp_path / 'ds').exists()


def test_export_cli_forms(trip: dict, tmp_path: Path,
                          capsys: pytest.CaptureFixture) -> None:
    assert main(['export', 'tum', str(trip['ds']), '--out', str(tmp_path / 't')]) == 0
    assert main(['export', '--format', 'tum', str(trip['ds']), '--out', str(tmp_path / 't2')]) == 0
    assert (tmp_path / 't' / 'truth.tum').read_text() == (tmp_path / 't2' / 'truth.tum').read_text()
    capsys.readouterr()
    for args in (['export', str(trip['ds']), '--out', str(tmp_path / 'x')],
                 ['export', 'kitti', str(trip['ds']), '--format', 'kitti', '--out',
                  str(tmp_path / 'x')],
                 ['export', str(trip['ds']), '--format', 'kitti', '--point-fields', 'x,y',
                  '--out', str(tmp_path / 'x')]):
        assert main(args) == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not (tmp_path / 'x').exists()
    side = json.loads((trip['k'] / 'fsai' / 'fsai.json').read_text())
    assert side['point_fields'] == FIELDS.split(',')


def test_without_fsai_sidecar_positions_stay_relative_to_the_camera(trip: dict) -> None:
    d = trip['d']
    shutil.copytree(trip['k'], d / 'k_third', ignore=shutil.ignore_patterns('fsai'))
    assert main(['ingest', str(d / 'k_third'), '--out', str(d / 'third'), '--point-fields',
                 FIELDS, '--quiet']) == 0
    a, b = Dataset(trip['ds']), Dataset(d / 'third')
    rel = [ds.labels[['pos_x', 'pos_y']].to_numpy() - ds.rig.left.T_base_cam[:2, 3]
           for ds in (a, b)]
    assert np.abs(rel[0] - rel[1]).max() < 1e-3 and np.abs(b.labels['pos_z']).max() < 1e-3
    # base_link under the LiDAR, on the ground: the LiDAR's height is the original's
    assert b.rig.lidar.T_base_lidar[2, 3] == pytest.approx(a.rig.lidar.T_base_lidar[2, 3], abs=1e-3)
    assert b.labels['kp0_u'].isna().all()                  # KITTI has no keypoints
    assert any('no fsai/ sidecar' in n for n in b.meta['notes'])


def test_export_refuses_a_camera_with_lens_distortion(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture) -> None:
    """KITTI's P matrices describe undistorted images: a rig with distortion is refused."""
    root = tmp_path / 'k'
    _write_third_party(root, 2)
    assert main(['ingest', str(root), '--out', str(tmp_path / 'ds'), '--quiet']) == 0
    rig = tmp_path / 'ds' / 'rig.yaml'
    import yaml
    data = yaml.safe_load(rig.read_text())
    data['cameras']['left']['D'] = [0.1, 0.0, 0.0, 0.0, 0.0]
    rig.chmod(0o644)
    rig.write_text(yaml.safe_dump(data))
    capsys.readouterr()
    rc = main(['export', str(tmp_path / 'ds'), '--format', 'kitti', '--out', str(tmp_path / 'o'),
               '--quiet'])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and 'lens distortion' in err[0], err
    assert not (tmp_path / 'o').exists()


def test_jpeg_images_are_kept_as_they_are(tmp_path: Path) -> None:
    root = tmp_path / 'k'
    _write_third_party(root, 2)
    for p in sorted((root / 'image_2').iterdir()):
        cv2.imwrite(str(p.with_suffix('.jpg')), cv2.imread(str(p)))
        p.unlink()
    assert main(['ingest', str(root), '--out', str(tmp_path / 'ds'), '--quiet']) == 0
    ds = Dataset(tmp_path / 'ds')
    assert (ds.frames['left_encoding'] == 'jpg').all()
    assert ds.image_path(1).read_bytes() == (root / 'image_2' / '000001.jpg').read_bytes()


def test_kitti_options_are_refused_where_they_do_not_apply(trip: dict, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture) -> None:
    capsys.readouterr()
    rc = main(['ingest', str(trip['d'] / 'bag'), '--out', str(tmp_path / 'a'), '--point-fields',
               'x,y,z', '--quiet'])
    assert rc == 2 and '--point-fields' in capsys.readouterr().err
    (tmp_path / 'rig.yaml').write_text('{}')
    rc = main(['ingest', str(trip['k']), '--out', str(tmp_path / 'b'), '--rig',
               str(tmp_path / 'rig.yaml'), '--quiet'])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and '--rig' in err[0] and 'KITTI' in err[0]
    assert not (tmp_path / 'a').exists() and not (tmp_path / 'b').exists()
