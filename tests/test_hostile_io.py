"""Hostile and careless input on the input side (issue 16, items 1, 2, 4 and 7).

Table-driven: each case builds its own input in ``tmp_path``, runs the CLI's ``main`` (in
process, stdout and stderr captured apart: an exception escaping ``main`` fails the case) and
checks the exit code, that a refusal is exactly one stderr line naming the file, that no
temporary folder is left behind and the inputs are unchanged (by hash), and for the salvage
cases what was read. The peak-memory and determinism tests run ``python -m fsai_tools.cli`` in
subprocesses (a fresh process to measure; another PID each run).
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
import struct
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from bagfactory import H, W, messages, small_rig, write_bag

from fsai_tools.cli import main
from fsai_tools.datasets.decode import ImageSizeError, decode_bounded, image_size
from fsai_tools.rig import save_rig

REPO = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------- helpers

def run_cli(args: list[str], env: dict[str, str] | None = None, cwd: Path | None = None
            ) -> subprocess.CompletedProcess:
    """``python -m fsai_tools.cli ARGS`` with this checkout on the path."""
    full = {**os.environ, 'PYTHONPATH': str(REPO), 'OMP_NUM_THREADS': '1', **(env or {})}
    return subprocess.run([sys.executable, '-m', 'fsai_tools.cli', *args], capture_output=True,
                          text=True, check=False, env=full, cwd=cwd)


@dataclass
class Result:
    """What a CLI run gave."""

    returncode: int
    stdout: str
    stderr: str


def tree_hash(paths: list[Path]) -> dict[str, str]:
    """sha256 of every file under the given paths (symlinks by their target name)."""
    out = {}
    for root in paths:
        files = [root] if not root.is_dir() or root.is_symlink() else sorted(root.rglob('*'))
        for f in files:
            if f.is_symlink():
                out[str(f)] = 'link:' + os.readlink(f)
            elif f.is_file():
                out[str(f)] = hashlib.sha256(f.read_bytes()).hexdigest()
    return out


def temp_leftovers(parent: Path) -> list[str]:
    return [p.name for p in parent.rglob('.*') if 'tmp' in p.name or '.old-' in p.name]


def jpeg(w: int = 64, h: int = 48, seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    img = np.full((h, w, 3), 90, np.uint8)
    colour = tuple(int(v) for v in rng.integers(0, 255, 3))
    cv2.circle(img, (w // 2, h // 2), min(w, h) // 4, colour, -1)
    return cv2.imencode('.jpg', img)[1].tobytes()


def bomb_jpeg() -> bytes:
    """About 150 KB of JPEG whose frame header says 32000x32000 (1 GP, 3 GB decoded)."""
    data = bytearray(jpeg(W, H))
    pos = 2
    while data[pos + 1] not in (0xC0, 0xC1, 0xC2):
        pos += 2 + struct.unpack_from('>H', data, pos + 2)[0]
    struct.pack_into('>HH', data, pos + 5, 32000, 32000)
    comments = b''.join(b'\xff\xfe' + struct.pack('>H', n + 2) + bytes(n)
                        for n in (65531, 65531, 15000))
    return bytes(data[:2] + comments + data[2:])


def coco_set(root: Path, names: list[str], sizes: list[tuple[int, int]] | None = None,
             files: dict[str, bytes] | None = None) -> Path:
    """A COCO JSON naming ``names`` (written beside it unless they leave the folder)."""
    root.mkdir(parents=True, exist_ok=True)
    sizes = sizes or [(64, 48)] * len(names)
    for name, data in (files or {}).items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_bytes(data)
    data = {'images': [{'id': i, 'file_name': n, 'width': w, 'height': h}
                       for i, (n, (w, h)) in enumerate(zip(names, sizes))],
            'annotations': [{'id': i + 1, 'image_id': i, 'category_id': 1,
                             'bbox': [10, 10, 20, 20]} for i in range(len(names))],
            'categories': [{'id': 1, 'name': 'blue'}]}
    path = root / 'annotations.json'
    path.write_text(json.dumps(data))
    return path


def yolo_set(root: Path, stems: list[str]) -> Path:
    (root / 'images').mkdir(parents=True)
    (root / 'labels').mkdir()
    for s in stems:
        (root / 'images' / f'{s}.jpg').write_bytes(jpeg())
        (root / 'labels' / f'{s}.txt').write_text('0 0.5 0.5 0.2 0.3\n')
    return root


def fsoco_set(root: Path, stems: list[str]) -> Path:
    for sub in ('ann', 'img'):
        (root / 'seq' / sub).mkdir(parents=True)
    for s in stems:
        (root / 'seq' / 'img' / f'{s}.jpg').write_bytes(jpeg())
        ann = {'size': {'width': 64, 'height': 48}, 'objects': [
            {'classTitle': 'blue_cone', 'geometryType': 'rectangle', 'tags': [],
             'points': {'exterior': [[10, 10], [30, 40]]}}]}
        (root / 'seq' / 'ann' / f'{s}.jpg.json').write_text(json.dumps(ann))
    return root


def mit_csv(root: Path, names: list[str], cells: list[str] | None = None,
            images: bool = True) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    img = np.full((40, 30, 3), 90, np.uint8)
    head = ['', '', 'top', 'mid_R_top', 'mid_R_bot', 'bot_R', 'bot_L', 'mid_L_bot', 'mid_L_top']
    good = ['[15, 6]', '[19, 14]', '[21, 26]', '[22, 36]', '[8, 36]', '[9, 26]', '[11, 14]']
    rows = [head]
    for i, name in enumerate(names):
        if images and '/' not in name:
            cv2.imwrite(str(root / name), img)
        rows.append([name, ''] + (cells if cells is not None and i == 0 else good))
    with (root / 'labels.csv').open('w', newline='') as fh:
        csv.writer(fh).writerows(rows)
    return root / 'labels.csv'


def outside_file(tmp: Path, name: str = 'secret.jpg') -> Path:
    d = tmp / 'outside'
    d.mkdir(exist_ok=True)
    (d / name).write_bytes(jpeg(seed=7))
    return d / name


@dataclass
class Case:
    """A built case: the command, the inputs to hash, what the refusal must name."""

    args: list[str]
    inputs: list[Path]
    names: str = ''                      # a refusal's line must contain this
    out: Path | None = None              # must not exist after a refusal
    code: int = 1
    env: dict[str, str] = field(default_factory=dict)
    check: Callable[[Result], None] | None = None
    bar: bool = False                    # a command without --quiet: its tqdm bar set aside


@pytest.fixture(scope='module')
def base_dataset(bag_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The 10-frame drive (ROS1) ingested: images 320x180, clouds, a rig."""
    out = tmp_path_factory.mktemp('hio') / 'ds'
    assert main(['ingest', str(bag_dir / 'drive.bag'), '--out', str(out), '--quiet']) == 0
    return out


def _copy_ds(base: Path, tmp: Path) -> Path:
    ds = tmp / 'ds'
    shutil.copytree(base, ds, symlinks=True)
    return ds


def _set_frames(ds: Path, col: str, value: str, row: int = 0) -> None:
    f = pd.read_parquet(ds / 'frames.parquet')
    f.loc[row, col] = value
    f.to_parquet(ds / 'frames.parquet', index=False)


def assert_refused(res: Result, case: Case) -> None:
    assert res.returncode == case.code, (res.stdout, res.stderr)
    assert 'Traceback' not in res.stderr, res.stderr
    lines = res.stderr.strip().splitlines()
    if case.bar:  # progress bars only on a terminal is issue 16 item 8 (another branch)
        lines = [ln for ln in lines if ln.strip() and '%|' not in ln]
    assert len(lines) == 1, res.stderr
    assert case.names in lines[0], lines[0]


# ---------------------------------------------------------------------- item 1: containment

def c_coco_dotdot(tmp: Path) -> Case:
    outside_file(tmp)
    js = coco_set(tmp / 'set', ['../outside/secret.jpg'])
    return Case(['ingest', str(js), '--out', str(tmp / 'o')], [tmp / 'set', tmp / 'outside'],
                str(js), tmp / 'o')


def c_coco_absolute(tmp: Path) -> Case:
    sec = outside_file(tmp)
    js = coco_set(tmp / 'set', [str(sec)])
    return Case(['ingest', str(js), '--out', str(tmp / 'o')], [tmp / 'set', tmp / 'outside'],
                str(js), tmp / 'o')


def c_coco_etc_passwd(tmp: Path) -> Case:
    js = coco_set(tmp / 'set', ['/etc/passwd'])
    return Case(['ingest', str(js), '--out', str(tmp / 'o')], [tmp / 'set'], str(js), tmp / 'o')


def c_coco_images_dotdot(tmp: Path) -> Case:
    outside_file(tmp)
    js = coco_set(tmp / 'set', ['images/../../outside/secret.jpg'])
    return Case(['ingest', str(js), '--out', str(tmp / 'o')], [tmp / 'set'], str(js), tmp / 'o')


def c_coco_symlink_out(tmp: Path) -> Case:
    sec = outside_file(tmp)
    js = coco_set(tmp / 'set', ['a.jpg'])
    (tmp / 'set' / 'a.jpg').symlink_to(sec)
    return Case(['ingest', str(js), '--out', str(tmp / 'o')], [tmp / 'set'], str(js), tmp / 'o')


def c_coco_name_not_str(tmp: Path) -> Case:
    js = coco_set(tmp / 'set', ['a.jpg'], files={'a.jpg': jpeg()})
    data = json.loads(js.read_text())
    data['images'][0]['file_name'] = 123
    js.write_text(json.dumps(data))
    return Case(['ingest', str(js), '--out', str(tmp / 'o')], [tmp / 'set'], str(js), tmp / 'o')


def c_coco_name_nul(tmp: Path) -> Case:
    js = coco_set(tmp / 'set', ['a\x00.jpg'])
    return Case(['ingest', str(js), '--out', str(tmp / 'o')], [tmp / 'set'], str(js), tmp / 'o')


def c_coco_name_empty(tmp: Path) -> Case:
    js = coco_set(tmp / 'set', [''])
    return Case(['ingest', str(js), '--out', str(tmp / 'o')], [tmp / 'set'], str(js), tmp / 'o')


def c_coco_bad_bbox(tmp: Path) -> Case:
    js = coco_set(tmp / 'set', ['a.jpg'], files={'a.jpg': jpeg()})
    data = json.loads(js.read_text())
    data['annotations'][0]['bbox'] = [1, 2, 'x']
    js.write_text(json.dumps(data))
    return Case(['ingest', str(js), '--out', str(tmp / 'o')], [tmp / 'set'], str(js), tmp / 'o')


def c_coco_followed_still_no_dotdot(tmp: Path) -> Case:
    outside_file(tmp)
    js = coco_set(tmp / 'set', ['../outside/secret.jpg'])
    return Case(['ingest', str(js), '--out', str(tmp / 'o'), '--follow-symlinks'],
                [tmp / 'set'], str(js), tmp / 'o')


def c_yolo_image_symlink_out(tmp: Path) -> Case:
    root = yolo_set(tmp / 'set', ['000000'])
    (root / 'images' / '000001.jpg').symlink_to(outside_file(tmp))
    (root / 'labels' / '000001.txt').write_text('0 0.5 0.5 0.2 0.3\n')
    return Case(['ingest', str(root), '--out', str(tmp / 'o')], [root, tmp / 'outside'],
                '000001.jpg', tmp / 'o')


def c_yolo_label_symlink_passwd(tmp: Path) -> Case:
    root = yolo_set(tmp / 'set', ['000000'])
    (root / 'labels' / '000001.txt').symlink_to('/etc/passwd')
    return Case(['ingest', str(root), '--out', str(tmp / 'o')], [root], '000001.txt', tmp / 'o')


def c_yolo_dir_symlink_out(tmp: Path) -> Case:
    root = yolo_set(tmp / 'set', ['000000'])
    outside_file(tmp)
    (root / 'images' / 'more').symlink_to(tmp / 'outside', target_is_directory=True)
    return Case(['ingest', str(root), '--out', str(tmp / 'o')], [root], 'more', tmp / 'o')


def c_yolo_data_yaml_symlink(tmp: Path) -> Case:
    root = yolo_set(tmp / 'set', ['000000'])
    (tmp / 'outside').mkdir()
    (tmp / 'outside' / 'data.yaml').write_text('names: [blue]\n')
    (root / 'data.yaml').symlink_to(tmp / 'outside' / 'data.yaml')
    return Case(['ingest', str(root), '--out', str(tmp / 'o')], [root], 'data.yaml', tmp / 'o')


def c_yolo_binary_label(tmp: Path) -> Case:
    root = yolo_set(tmp / 'set', ['000000'])
    (root / 'labels' / '000000.txt').write_bytes(b'\xff\xfe\x00\x81' * 20)
    return Case(['ingest', str(root), '--out', str(tmp / 'o')], [root], '000000.txt', tmp / 'o')


def c_fsoco_img_symlink_out(tmp: Path) -> Case:
    root = fsoco_set(tmp / 'set', ['a'])
    img = root / 'seq' / 'img' / 'a.jpg'
    img.unlink()
    img.symlink_to(outside_file(tmp))
    return Case(['ingest', str(root), '--out', str(tmp / 'o')], [root], 'a.jpg', tmp / 'o')


def c_fsoco_ann_symlink_out(tmp: Path) -> Case:
    root = fsoco_set(tmp / 'set', ['a', 'b'])
    (tmp / 'outside').mkdir()
    js = root / 'seq' / 'ann' / 'b.jpg.json'
    shutil.move(js, tmp / 'outside' / 'b.jpg.json')
    js.symlink_to(tmp / 'outside' / 'b.jpg.json')
    return Case(['ingest', str(root), '--out', str(tmp / 'o')], [root], 'b.jpg.json', tmp / 'o')


def c_fsoco_seq_dir_symlink_out(tmp: Path) -> Case:
    fsoco_set(tmp / 'outside', ['a'])
    root = tmp / 'set'
    root.mkdir()
    (root / 'seq').symlink_to(tmp / 'outside' / 'seq', target_is_directory=True)
    return Case(['ingest', str(root), '--out', str(tmp / 'o')], [root], 'seq', tmp / 'o')


def c_mit_csv_dotdot(tmp: Path) -> Case:
    outside_file(tmp, 'x.png')
    csv_path = mit_csv(tmp / 'mit', ['../outside/x.png'])
    return Case(['train', 'rektnet', '--mit-csv', str(csv_path), '--out', str(tmp / 'o'),
                 '--epochs', '1'], [tmp / 'mit'], f'{csv_path}:2', tmp / 'o')


def c_mit_csv_absolute(tmp: Path) -> Case:
    csv_path = mit_csv(tmp / 'mit', ['/etc/hostname'])
    return Case(['train', 'rektnet', '--mit-csv', str(csv_path), '--out', str(tmp / 'o'),
                 '--epochs', '1'], [tmp / 'mit'], f'{csv_path}:2', tmp / 'o')


def c_mit_csv_symlink_out(tmp: Path) -> Case:
    sec = outside_file(tmp, 'x.png')
    cv2.imwrite(str(sec), np.zeros((40, 30, 3), np.uint8))
    csv_path = mit_csv(tmp / 'mit', ['0.png'], images=False)
    (tmp / 'mit' / '0.png').symlink_to(sec)
    return Case(['train', 'rektnet', '--mit-csv', str(csv_path), '--out', str(tmp / 'o'),
                 '--epochs', '1'], [tmp / 'mit'], f'{csv_path}:2', tmp / 'o')


def _ds_case(tmp: Path, base: Path, cmd: list[str], col: str, value: str | None,
             link: bool = False) -> Case:
    ds = _copy_ds(base, tmp)
    sec = outside_file(tmp)
    if link:
        img = ds / 'images' / 'left' / '000000.jpg'
        img.unlink()
        img.symlink_to(sec)
    else:
        _set_frames(ds, col, value if value is not None else str(sec))
    args = [a.replace('DS', str(ds)).replace('OUT', str(tmp / 'o')) for a in cmd]
    # show writes its pictures one by one into --out (issue 16 item 3, another branch)
    return Case(args, [ds, tmp / 'outside'], 'frames.parquet' if not link else '000000.jpg',
                None if cmd[0] == 'show' else tmp / 'o')


SHOW = ['show', 'DS', '--frames', '0', '--out', 'OUT']
EXPORT_YOLO = ['export', 'yolo', 'DS', '--out', 'OUT']
EXPORT_COCO = ['export', 'coco', 'DS', '--out', 'OUT']


def c_ds_left_dotdot_show(tmp: Path, base: Path) -> Case:
    return _ds_case(tmp, base, SHOW, 'left', '../outside/secret.jpg')


def c_ds_left_absolute_show(tmp: Path, base: Path) -> Case:
    return _ds_case(tmp, base, SHOW, 'left', None)


def c_ds_left_symlink_show(tmp: Path, base: Path) -> Case:
    return _ds_case(tmp, base, SHOW, 'left', None, link=True)


def c_ds_cloud_dotdot_show(tmp: Path, base: Path) -> Case:
    return _ds_case(tmp, base, SHOW, 'cloud', '../../etc/passwd')


def c_ds_left_dotdot_export_yolo(tmp: Path, base: Path) -> Case:
    return _ds_case(tmp, base, EXPORT_YOLO, 'left', '../outside/secret.jpg')


def c_ds_left_absolute_export_coco(tmp: Path, base: Path) -> Case:
    return _ds_case(tmp, base, EXPORT_COCO, 'left', None)


def c_ds_left_symlink_export_yolo(tmp: Path, base: Path) -> Case:
    return _ds_case(tmp, base, EXPORT_YOLO, 'left', None, link=True)


def c_ds_left_images_dotdot_export_fsoco(tmp: Path, base: Path) -> Case:
    return _ds_case(tmp, base, ['export', 'fsoco', 'DS', '--out', 'OUT'], 'left',
                    'images/../../outside/secret.jpg')


# ---------------------------------------------------------------------- item 2: bounded decoding

def _bag_with(tmp: Path, kind: str, replace: dict[int, bytes], raw: str | None = None) -> Path:
    """The 10-frame drive with left images replaced (frame index -> JPEG bytes)."""
    msgs = messages(kind == 'ros1', raw=raw)
    k = 0
    out = []
    for topic, typ, t, msg in msgs:
        if topic.startswith('/zed/left/image'):
            if k in replace:
                msg.data = np.frombuffer(replace[k], np.uint8)
            k += 1
        out.append((topic, typ, t, msg))
    name = 'b.bag' if kind == 'ros1' else 'b'
    return write_bag(tmp / name, kind, out)


def _expect_counts(frames: int, **counts: int) -> Callable[[Result], None]:
    def check(res: Result) -> None:
        assert f': {frames} frames' in res.stdout, res.stdout
        for key, n in counts.items():
            assert f'{key.replace("_", " ")}: {n}' in res.stdout, res.stdout
    return check


def c_bag_bomb_first_frame(tmp: Path) -> Case:
    bag = _bag_with(tmp, 'mcap', {0: bomb_jpeg()})
    return Case(['ingest', str(bag), '--out', str(tmp / 'o'), '--quiet'], [bag], code=0,
                check=_expect_counts(9, skipped_left_images_over_pixel_limit=1))


def c_bag_bomb_later_frame(tmp: Path) -> Case:
    bag = _bag_with(tmp, 'ros1', {6: bomb_jpeg()})
    return Case(['ingest', str(bag), '--out', str(tmp / 'o'), '--quiet'], [bag], code=0,
                check=_expect_counts(9, skipped_left_images_over_pixel_limit=1))


def c_bag_later_frame_other_size(tmp: Path) -> Case:
    bag = _bag_with(tmp, 'mcap', {4: jpeg(640, 360)})
    return Case(['ingest', str(bag), '--out', str(tmp / 'o'), '--quiet'], [bag], code=0,
                check=_expect_counts(9, skipped_left_images_wrong_size=1))


def c_bag_raw_over_env_limit(tmp: Path) -> Case:
    bag = write_bag(tmp / 'b', 'mcap', messages(False, raw='bgr8'))
    return Case(['ingest', str(bag), '--out', str(tmp / 'o'), '--quiet'], [bag], code=1,
                env={'FSAI_MAX_PIXELS': '50000'}, names=str(bag), out=tmp / 'o')


def c_bag_bad_env_limit(tmp: Path) -> Case:
    bag = write_bag(tmp / 'b', 'mcap', messages(False, n_frames=2))
    return Case(['ingest', str(bag), '--out', str(tmp / 'o'), '--quiet'], [bag],
                'FSAI_MAX_PIXELS', tmp / 'o', code=2, env={'FSAI_MAX_PIXELS': 'lots'})


def c_bag_header_garbage(tmp: Path) -> Case:
    bag = _bag_with(tmp, 'mcap', {2: b'\xff\xd8\xff' + bytes(50)})
    return Case(['ingest', str(bag), '--out', str(tmp / 'o'), '--quiet'], [bag], code=0,
                check=_expect_counts(9, bad_left_images=1))


def c_set_bomb(tmp: Path) -> Case:
    js = coco_set(tmp / 'set', ['a.jpg', 'b.jpg'], [(64, 48), (32000, 32000)],
                  {'a.jpg': jpeg(), 'b.jpg': bomb_jpeg()})
    return Case(['ingest', str(js), '--out', str(tmp / 'o'), '--quiet'], [tmp / 'set'], code=0,
                check=_expect_counts(1, skipped_images_over_pixel_limit=1))


def c_set_only_bomb(tmp: Path) -> Case:
    js = coco_set(tmp / 'set', ['b.jpg'], [(32000, 32000)], {'b.jpg': bomb_jpeg()})
    return Case(['ingest', str(js), '--out', str(tmp / 'o'), '--quiet'], [tmp / 'set'],
                str(tmp / 'set'), tmp / 'o')


def c_set_size_not_annotation(tmp: Path) -> Case:
    js = coco_set(tmp / 'set', ['a.jpg', 'b.jpg'], [(64, 48), (64, 48)],
                  {'a.jpg': jpeg(), 'b.jpg': jpeg(100, 80)})
    return Case(['ingest', str(js), '--out', str(tmp / 'o'), '--quiet'], [tmp / 'set'], code=0,
                check=_expect_counts(1, skipped_images_wrong_size=1))


def c_set_mixed_sizes_ok(tmp: Path) -> Case:
    js = coco_set(tmp / 'set', ['a.jpg', 'b.jpg'], [(64, 48), (100, 80)],
                  {'a.jpg': jpeg(), 'b.jpg': jpeg(100, 80)})
    return Case(['ingest', str(js), '--out', str(tmp / 'o'), '--quiet'], [tmp / 'set'], code=0,
                check=_expect_counts(2))


def c_set_yolo_bomb(tmp: Path) -> Case:
    root = yolo_set(tmp / 'set', ['000000', '000001'])
    (root / 'images' / '000001.jpg').write_bytes(bomb_jpeg())
    return Case(['ingest', str(root), '--out', str(tmp / 'o'), '--quiet'], [root], code=0,
                check=_expect_counts(1, skipped_images_over_pixel_limit=1))


def c_set_with_rig_other_size(tmp: Path) -> Case:
    js = coco_set(tmp / 'set', ['a.jpg'], [(W, H)], {'a.jpg': jpeg(64, 48)})
    save_rig(small_rig(), tmp / 'rig.yaml')
    return Case(['ingest', str(js), '--out', str(tmp / 'o'), '--rig', str(tmp / 'rig.yaml'),
                 '--quiet'],
                [tmp / 'set'], 'a.jpg', tmp / 'o')


def _ds_image(tmp: Path, base: Path, cmd: list[str], data: bytes | None = None,
              npy: np.ndarray | None = None, name: str = '000000.jpg') -> Case:
    ds = _copy_ds(base, tmp)
    target = ds / 'images' / 'left' / name
    if npy is not None:
        (ds / 'images' / 'left' / '000000.jpg').unlink()
        np.save(target, npy)
        _set_frames(ds, 'left', f'images/left/{name}')
        _set_frames(ds, 'left_encoding', 'bgr8')
    elif data is not None:
        target.write_bytes(data)
    args = [a.replace('DS', str(ds)).replace('OUT', str(tmp / 'o')) for a in cmd]
    return Case(args, [ds], name, None if cmd[0] == 'show' else tmp / 'o')


def c_show_bomb(tmp: Path, base: Path) -> Case:
    return _ds_image(tmp, base, SHOW, bomb_jpeg())


def c_export_yolo_bomb(tmp: Path, base: Path) -> Case:
    return _ds_image(tmp, base, EXPORT_YOLO, bomb_jpeg())


def c_export_coco_bomb(tmp: Path, base: Path) -> Case:
    return _ds_image(tmp, base, EXPORT_COCO, bomb_jpeg())


def c_detect_bomb(tmp: Path, base: Path) -> Case:
    case = _ds_image(tmp, base, ['detect', 'DS', '--weights', 'yolov5n-sim', '--out', 'OUT'],
                     bomb_jpeg())
    case.bar = True
    return case


def c_show_other_size_than_rig(tmp: Path, base: Path) -> Case:
    return _ds_image(tmp, base, SHOW, jpeg(640, 360))


def c_export_undecodable(tmp: Path, base: Path) -> Case:
    good = bytearray(jpeg(W, H))
    return _ds_image(tmp, base, EXPORT_YOLO, bytes(good[:300]) + bytes(200))


def c_export_not_an_image(tmp: Path, base: Path) -> Case:
    return _ds_image(tmp, base, EXPORT_FSOCO, b'GIF89a' + bytes(100))


EXPORT_FSOCO = ['export', 'fsoco', 'DS', '--out', 'OUT']


def c_show_npy_header_lies(tmp: Path, base: Path) -> Case:
    case = _ds_image(tmp, base, SHOW, npy=np.zeros((H, W, 3), np.uint8), name='000000.npy')
    path = Path(case.inputs[0]) / 'images' / 'left' / '000000.npy'
    raw = path.read_bytes()
    path.write_bytes(raw.replace(f'({H}, {W}, 3)'.encode(), f'({H * 100}, {W}, 3)'.encode()))
    return case


def c_show_npy_over_env_limit(tmp: Path, base: Path) -> Case:
    case = _ds_image(tmp, base, SHOW, npy=np.zeros((H, W, 3), np.uint8), name='000000.npy')
    case.env['FSAI_MAX_PIXELS'] = str(W * H - 1)
    return case


def c_show_cloud_truncated(tmp: Path, base: Path) -> Case:
    ds = _copy_ds(base, tmp)
    cloud = ds / 'clouds' / '000000.npy'
    cloud.write_bytes(cloud.read_bytes()[:200])
    return Case(['show', str(ds), '--frames', '0', '--out', str(tmp / 'o')], [ds],
                '000000.npy')


def c_mit_csv_bomb(tmp: Path) -> Case:
    csv_path = mit_csv(tmp / 'mit', ['0.png'])
    (tmp / 'mit' / '0.png').write_bytes(bomb_jpeg())
    return Case(['train', 'rektnet', '--mit-csv', str(csv_path), '--out', str(tmp / 'o'),
                 '--epochs', '1'], [tmp / 'mit'], f'{csv_path}:2', tmp / 'o')


# ---------------------------------------------------------------------- MIT CSV cells

def _mit_cells(tmp: Path, cell: str, where: str = 'top') -> Case:
    good = ['[15, 6]', '[19, 14]', '[21, 26]', '[22, 36]', '[8, 36]', '[9, 26]', '[11, 14]']
    good[0] = cell
    csv_path = mit_csv(tmp / 'mit', ['0.png', '1.png'], cells=good)
    return Case(['train', 'rektnet', '--mit-csv', str(csv_path), '--out', str(tmp / 'o'),
                 '--epochs', '1'], [tmp / 'mit'], f'{csv_path}:2', tmp / 'o')


def c_mit_cell_int(tmp: Path) -> Case:
    return _mit_cells(tmp, '5')


def c_mit_cell_three(tmp: Path) -> Case:
    return _mit_cells(tmp, '[1, 2, 3]')


def c_mit_cell_text(tmp: Path) -> Case:
    return _mit_cells(tmp, 'abc')


def c_mit_cell_str_member(tmp: Path) -> Case:
    return _mit_cells(tmp, '[1, "a"]')


def c_mit_cell_nested(tmp: Path) -> Case:
    return _mit_cells(tmp, '[[1, 2], [3, 4]]')


def c_mit_cell_bool(tmp: Path) -> Case:
    return _mit_cells(tmp, '[True, 2]')


def c_mit_cell_huge(tmp: Path) -> Case:
    return _mit_cells(tmp, '[' * 5000 + ']' * 5000)


def c_mit_short_row(tmp: Path) -> Case:
    csv_path = mit_csv(tmp / 'mit', ['0.png'])
    with csv_path.open('a', newline='') as fh:
        csv.writer(fh).writerow(['0.png', '', '[1, 2]'])
    return Case(['train', 'rektnet', '--mit-csv', str(csv_path), '--out', str(tmp / 'o'),
                 '--epochs', '1'], [tmp / 'mit'], f'{csv_path}:3', tmp / 'o')


def c_mit_binary_csv(tmp: Path) -> Case:
    (tmp / 'mit').mkdir()
    path = tmp / 'mit' / 'labels.csv'
    path.write_bytes(bytes(range(256)) * 8)
    return Case(['train', 'rektnet', '--mit-csv', str(path), '--out', str(tmp / 'o'),
                 '--epochs', '1'], [tmp / 'mit'], str(path), tmp / 'o')


# ---------------------------------------------------------------------- item 4: salvage

def _mcap_records(data: bytes, start: int, stop: int) -> list[tuple[int, int, int]]:
    out, pos = [], start
    while pos + 9 <= stop:
        op = data[pos]
        (n,) = struct.unpack_from('<Q', data, pos + 1)
        out.append((op, pos, n))
        if op == 0x0F:
            break
        pos += 9 + n
    return out


def _chunk_inner(data: bytes, pos: int) -> int:
    """Offset of the first record inside an uncompressed chunk at pos."""
    (clen,) = struct.unpack_from('<I', data, pos + 9 + 28)
    return pos + 9 + 32 + clen + 8


def _corrupt(path: Path, at: int, n: int, seed: int = 0) -> None:
    data = bytearray(path.read_bytes())
    data[at:at + n] = np.random.default_rng(seed).bytes(n)
    path.write_bytes(bytes(data))


def _salvaged(frames: int, key: str, name: Path, lo: int | None = None, lost: int | None = None
              ) -> Callable[[Result], None]:
    """Exactly ``frames`` frames read, or with ``lo`` between lo and frames (what the damage
    hit, an image or a cloud, decides); the damage counted; the file named."""
    def check(res: Result) -> None:
        got = int(res.stdout.split(': ', 1)[1].split(' frames')[0])
        assert (got == frames) if lo is None else (lo <= got <= frames), res.stdout
        assert f'{key.replace("_", " ")}: ' in res.stdout, res.stdout
        assert str(name) in res.stdout and 'damaged' in res.stdout, res.stdout
        if lost is not None:
            assert f'lost damaged messages: {lost}\n' in res.stdout, res.stdout
    return check


def _rosbags_mcap(tmp: Path, n_frames: int = 10) -> Path:
    bag = write_bag(tmp / 'b', 'mcap', messages(False, n_frames=n_frames))
    return bag / 'b.mcap'


def c_mcap_record_header_mid_chunk(tmp: Path) -> Case:
    f = _rosbags_mcap(tmp)
    data = f.read_bytes()
    chunk = next(p for op, p, _ in _mcap_records(data, 8, len(data)) if op == 0x06)
    inner = _mcap_records(data, _chunk_inner(data, chunk), len(data))
    odo = [p for op, p, n in inner[:400] if op == 0x05 and n < 1000]   # an odometry message
    _corrupt(f, odo[len(odo) // 2], 9)
    return Case(['ingest', str(f.parent), '--out', str(tmp / 'o'), '--quiet'], [f], code=0,
                check=_salvaged(10, 'skipped_damaged_records', f, lost=1))


def c_mcap_image_record_header(tmp: Path) -> Case:
    f = _rosbags_mcap(tmp)
    data = f.read_bytes()
    chunk = next(p for op, p, _ in _mcap_records(data, 8, len(data)) if op == 0x06)
    inner = _mcap_records(data, _chunk_inner(data, chunk), len(data))
    big = [p for op, p, n in inner[:400] if op == 0x05 and n > 5000]
    _corrupt(f, big[3], 9)
    return Case(['ingest', str(f.parent), '--out', str(tmp / 'o'), '--quiet'], [f], code=0,
                check=_salvaged(10, 'skipped_damaged_records', f, lo=5))


def c_mcap_crc_chunk(tmp: Path) -> Case:
    f = write_bag(tmp / 'r.mcap', 'mcap_ros2', messages(False, n_frames=30))
    data = f.read_bytes()
    chunks = [p for op, p, _ in _mcap_records(data, 8, len(data)) if op == 0x06]
    _corrupt(f, chunks[1] + 200, 64)
    return Case(['ingest', str(f), '--out', str(tmp / 'o'), '--quiet'], [f], code=0,
                check=_salvaged(30, 'skipped_damaged_chunks', f, lo=10))


def c_mcap_chunk_opcode(tmp: Path) -> Case:
    f = write_bag(tmp / 'r.mcap', 'mcap_ros2', messages(False, n_frames=30))
    data = f.read_bytes()
    chunks = [p for op, p, _ in _mcap_records(data, 8, len(data)) if op == 0x06]
    _corrupt(f, chunks[1], 9)
    return Case(['ingest', str(f), '--out', str(tmp / 'o'), '--quiet'], [f], code=0,
                check=_salvaged(30, 'skipped_damaged_records', f, lo=10))


def c_mcap_uncompressed_crc(tmp: Path) -> Case:
    """An uncompressed chunk with a CRC (the file says so): a flipped payload byte is caught."""
    f = _rosbags_mcap(tmp)
    data = bytearray(f.read_bytes())
    chunk = next(p for op, p, _ in _mcap_records(bytes(data), 8, len(data)) if op == 0x06)
    inner = _chunk_inner(bytes(data), chunk)
    (n,) = struct.unpack_from('<Q', data, chunk + 1)
    import zlib
    struct.pack_into('<I', data, chunk + 9 + 24, zlib.crc32(data[inner:chunk + 9 + n]))
    data[inner + 60_000] ^= 0xFF
    f.write_bytes(bytes(data))
    return Case(['ingest', str(f.parent), '--out', str(tmp / 'o'), '--quiet'], [f], code=1,
                names=f'{f}: damaged in the middle', out=tmp / 'o')


def c_mcap_summary_damaged(tmp: Path) -> Case:
    f = _rosbags_mcap(tmp)
    _corrupt(f, len(f.read_bytes()) - 200, 64)
    def check(res: Result) -> None:
        assert ': 10 frames' in res.stdout and 'recovered files: 1' in res.stdout, res.stdout
        assert str(f) in res.stdout
    return Case(['ingest', str(f.parent), '--out', str(tmp / 'o'), '--quiet'], [f], code=0,
                check=check)


def c_mcap_split_one_damaged(tmp: Path) -> Case:
    msgs = messages(False, n_frames=10)
    t_mid = msgs[len(msgs) // 2][2]
    a = write_bag(tmp / 'a', 'mcap', [m for m in msgs if m[2] < t_mid or m[0] == '/tf_static'])
    b = write_bag(tmp / 'b', 'mcap', [m for m in msgs if m[2] >= t_mid and m[0] != '/tf_static'])
    fb = b / 'b.mcap'
    data = fb.read_bytes()
    chunk = next(p for op, p, _ in _mcap_records(data, 8, len(data)) if op == 0x06)
    inner = _mcap_records(data, _chunk_inner(data, chunk), len(data))
    odo = [p for op, p, n in inner if op == 0x05 and n < 1000]
    _corrupt(fb, odo[5], 9)
    salvaged = _salvaged(10, 'skipped_damaged_records', fb, lost=1)

    def check(res: Result) -> None:
        salvaged(res)
        assert 'recovered files: 1\n' in res.stdout and str(a) not in res.stdout.split('note')[1]
    return Case(['ingest', str(a), str(b), '--out', str(tmp / 'o'), '--quiet'], [a, b], code=0,
                check=check)


def _ros1_records(data: bytes, start: int, stop: int) -> list[tuple[dict, int, int, int]]:
    out, pos = [], start
    while pos + 4 <= stop:
        (hlen,) = struct.unpack_from('<I', data, pos)
        head = data[pos + 4:pos + 4 + hlen]
        fields, q = {}, 0
        while q < len(head):
            (n,) = struct.unpack_from('<I', head, q)
            k, _, v = head[q + 4:q + 4 + n].partition(b'=')
            fields[k] = v
            q += 4 + n
        (dlen,) = struct.unpack_from('<I', data, pos + 4 + hlen)
        out.append((fields, pos, pos + 8 + hlen, pos + 8 + hlen + dlen))
        pos = pos + 8 + hlen + dlen
    return out


def _ros1_bag(tmp: Path, n_frames: int = 10, compression: str | None = None) -> Path:
    path = tmp / 'b.bag'
    if compression is None:
        return write_bag(path, 'ros1', messages(True, n_frames=n_frames))
    from rosbags.rosbag1 import Writer

    from fsai_tools.datasets.msgtypes import typestore
    ts = typestore(True)
    w = Writer(path)
    w.set_compression(getattr(Writer.CompressionFormat, compression.upper()))
    w.chunk_threshold = 200_000
    w.open()
    conns = {}
    for topic, typ, t, msg in messages(True, n_frames=n_frames):
        if topic not in conns:
            conns[topic] = w.add_connection(topic, typ, typestore=ts)
        w.write(conns[topic], t, ts.serialize_ros1(msg, typ))
    w.close()
    return path


def c_ros1_message_header(tmp: Path) -> Case:
    f = _ros1_bag(tmp)
    data = f.read_bytes()
    chunk = next(r for r in _ros1_records(data, 13, len(data)) if r[0].get(b'op') == b'\x05')
    inner = _ros1_records(data, chunk[2], chunk[3])
    odo = [r for r in inner if r[0].get(b'op') == b'\x02' and r[3] - r[2] < 1000]
    _corrupt(f, odo[len(odo) // 2][1], 12)
    return Case(['ingest', str(f), '--out', str(tmp / 'o'), '--quiet'], [f], code=0,
                check=_salvaged(10, 'skipped_damaged_records', f, lost=1))


def c_ros1_random_bytes_in_headers(tmp: Path) -> Case:
    f = _ros1_bag(tmp)
    data = f.read_bytes()
    chunk = next(r for r in _ros1_records(data, 13, len(data)) if r[0].get(b'op') == b'\x05')
    inner = _ros1_records(data, chunk[2], chunk[3])
    imgs = [r for r in inner if r[0].get(b'op') == b'\x02' and r[3] - r[2] > 5000]
    _corrupt(f, imgs[4][1] - 40, 120, seed=3)
    return Case(['ingest', str(f), '--out', str(tmp / 'o'), '--quiet'], [f], code=0,
                check=_salvaged(10, 'skipped_damaged_records', f, lo=7))


def c_ros1_bz2_chunk(tmp: Path) -> Case:
    f = _ros1_bag(tmp, compression='bz2')
    data = f.read_bytes()
    chunks = [r for r in _ros1_records(data, 13, len(data)) if r[0].get(b'op') == b'\x05']
    c = chunks[len(chunks) // 2]
    _corrupt(f, (c[2] + c[3]) // 2, 64)
    return Case(['ingest', str(f), '--out', str(tmp / 'o'), '--quiet'], [f], code=0,
                check=_salvaged(10, 'skipped_damaged_chunks', f, lo=3))


def c_ros1_chunk_header(tmp: Path) -> Case:
    f = _ros1_bag(tmp, compression='lz4')
    data = f.read_bytes()
    chunks = [r for r in _ros1_records(data, 13, len(data)) if r[0].get(b'op') == b'\x05']
    _corrupt(f, chunks[len(chunks) // 2][1], 16)
    return Case(['ingest', str(f), '--out', str(tmp / 'o'), '--quiet'], [f], code=0,
                check=_salvaged(10, 'skipped_damaged_records', f, lo=3))


def c_ros1_index_damaged(tmp: Path) -> Case:
    f = _ros1_bag(tmp)
    _corrupt(f, len(f.read_bytes()) - 100, 64)
    def check(res: Result) -> None:
        assert ': 10 frames' in res.stdout and 'recovered files: 1' in res.stdout, res.stdout
        assert str(f) in res.stdout
    return Case(['ingest', str(f), '--out', str(tmp / 'o'), '--quiet'], [f], code=0,
                check=check)


def c_ros1_all_garbage_after_header(tmp: Path) -> Case:
    f = _ros1_bag(tmp, n_frames=2)
    data = bytearray(f.read_bytes())
    data[4200:] = np.random.default_rng(1).bytes(len(data) - 4200)
    f.write_bytes(bytes(data))
    return Case(['ingest', str(f), '--out', str(tmp / 'o'), '--quiet'], [f], str(f), tmp / 'o')


CASES: list[tuple[str, Callable[..., Case], bool]] = [
    (name[2:], fn, 'base' in fn.__code__.co_varnames[:fn.__code__.co_argcount])
    for name, fn in sorted(globals().items()) if name.startswith('c_') and callable(fn)]


@pytest.mark.parametrize('build,needs_ds', [pytest.param(fn, ds, id=name)
                                            for name, fn, ds in CASES])
def test_hostile_input(build: Callable[..., Case], needs_ds: bool, tmp_path: Path,
                       request: pytest.FixtureRequest, capsys: pytest.CaptureFixture[str],
                       monkeypatch: pytest.MonkeyPatch) -> None:
    work = tmp_path / 'w'
    work.mkdir()
    case = build(work, request.getfixturevalue('base_dataset')) if needs_ds else build(work)
    before = tree_hash(case.inputs)
    for key, value in case.env.items():
        monkeypatch.setenv(key, value)
    capsys.readouterr()
    code = main(case.args)
    got = capsys.readouterr()
    res = Result(code, got.out, got.err)
    if case.code == 0:
        assert res.returncode == 0, res.stderr
        assert 'Traceback' not in res.stderr
    else:
        assert_refused(res, case)
        if case.out is not None:
            assert not case.out.exists()
    if case.check is not None:
        case.check(res)
    assert tree_hash(case.inputs) == before
    assert temp_leftovers(work) == []


@pytest.mark.parametrize('kind', ['ros1', 'mcap', 'mcap_ros2'])
def test_random_damage_anywhere_gives_a_summary_or_one_line(
        kind: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """64 random bytes at 4 random places of each format (seeds no other case uses): every
    run exits 0 with its summary, or 1 with one line naming the file; nothing escapes main."""
    name = {'ros1': 'b.bag', 'mcap': 'b', 'mcap_ros2': 'b.mcap'}[kind]
    src = write_bag(tmp_path / name, kind, messages(kind == 'ros1', n_frames=6))
    f = src / 'b.mcap' if kind == 'mcap' else src
    clean = f.read_bytes()
    rng = np.random.default_rng(2024)
    for k, at in enumerate(rng.integers(13, len(clean) - 64, 4)):
        f.write_bytes(clean[:at] + rng.bytes(64) + clean[at + 64:])
        out = tmp_path / f'o{k}'
        code = main(['ingest', str(src), '--out', str(out), '--quiet'])
        got = capsys.readouterr()
        if code == 0:
            assert ' frames (' in got.out and got.err == ''
        else:
            assert code == 1 and len(got.err.strip().splitlines()) == 1, got.err
            assert str(f) in got.err or str(src) in got.err, got.err
            assert not out.exists()
    assert temp_leftovers(tmp_path) == []


def test_there_are_enough_cases() -> None:
    assert len(CASES) >= 50


def test_symlinks_inside_the_set_and_followed_ones(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    root = yolo_set(tmp_path / 'set', ['000000'])
    (root / 'images' / 'extra').mkdir()
    (root / 'images' / 'extra' / '000001.jpg').write_bytes(jpeg(seed=2))
    (root / 'images' / '000001.jpg').symlink_to(root / 'images' / 'extra' / '000001.jpg')
    (root / 'labels' / '000001.txt').write_text('0 0.5 0.5 0.2 0.3\n')
    assert main(['ingest', str(root), '--out', str(tmp_path / 'a'), '--quiet']) == 0
    assert ': 2 frames' in capsys.readouterr().out
    sec = outside_file(tmp_path)
    (root / 'images' / '000002.jpg').symlink_to(sec)
    (root / 'labels' / '000002.txt').write_text('0 0.5 0.5 0.2 0.3\n')
    assert main(['ingest', str(root), '--out', str(tmp_path / 'b'), '--quiet']) == 1
    assert '000002.jpg' in capsys.readouterr().err and not (tmp_path / 'b').exists()
    assert main(['ingest', str(root), '--out', str(tmp_path / 'b'), '--quiet',
                 '--follow-symlinks']) == 0
    assert ': 3 frames' in capsys.readouterr().out


def test_header_sizes_match_the_decoders() -> None:
    """The header parsers against OpenCV's decoders, on sizes and formats no test set uses."""
    rng = np.random.default_rng(5)
    for _ in range(12):
        w, h = (int(v) for v in rng.integers(1, 900, 2))
        img = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
        for ext, params in (('.jpg', [cv2.IMWRITE_JPEG_PROGRESSIVE, int(rng.integers(0, 2))]),
                            ('.png', []), ('.bmp', [])):
            data = cv2.imencode(ext, img, params)[1].tobytes()
            assert image_size(data)[1:] == (w, h)
            assert decode_bounded(data, 'x').shape[:2] == (h, w)
    bomb = bomb_jpeg()
    assert 140_000 < len(bomb) < 160_000 and image_size(bomb) == ('jpg', 32000, 32000)
    with pytest.raises(ImageSizeError, match='32000x32000'):
        decode_bounded(bomb, 'bomb.jpg')


@pytest.mark.parametrize('source', ['bag', 'image-set'])
def test_peak_memory_of_ingest_with_a_bomb_stays_under_1gb(tmp_path: Path, source: str) -> None:
    """ru_maxrss of the ingest process (measured in a fresh parent, so only it counts)."""
    if source == 'bag':
        bag = _bag_with(tmp_path, 'mcap', {0: bomb_jpeg(), 5: bomb_jpeg()})
        skipped = 'skipped left images over pixel limit: 2'
    else:
        bag = coco_set(tmp_path / 'set', ['a.jpg', 'b.jpg', 'c.jpg'],
                       [(32000, 32000), (64, 48), (32000, 32000)],
                       {'a.jpg': bomb_jpeg(), 'b.jpg': jpeg(), 'c.jpg': bomb_jpeg()})
        skipped = 'skipped images over pixel limit: 2'
    probe = ('import resource, subprocess, sys; '
             'r = subprocess.run(sys.argv[1:], capture_output=True, text=True); '
             'print(r.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss); '
             'sys.stdout.write(r.stdout)')
    env = {**os.environ, 'PYTHONPATH': str(REPO), 'OMP_NUM_THREADS': '1'}
    res = subprocess.run([sys.executable, '-c', probe, sys.executable, '-m', 'fsai_tools.cli',
                          'ingest', str(bag), '--out', str(tmp_path / 'o'), '--quiet'],
                         capture_output=True, text=True, env=env, check=False)
    code, rss_kb = (int(v) for v in res.stdout.split('\n', 1)[0].split())
    assert code == 0, res.stdout
    assert skipped in res.stdout
    assert rss_kb < 1_000_000, f'peak RSS {rss_kb / 1024:.0f} MiB'


# ---------------------------------------------------------------------- item 7: determinism

TIMINGS = ('wall_s', 'ms_per_frame', 'runtime_s', 'realtime_factor', 'mean_update_ms',
           'max_assoc_ms')


def _untimed(obj: object) -> object:
    from fsai_tools.runmany.digest import strip_timings
    return strip_timings(obj, TIMINGS)


def _hashes(root: Path) -> dict[str, str]:
    """sha256 of every file; JSON files hashed without their timing fields, the Markdown
    tables (which print timings beside the results) left to their JSON."""
    out = {}
    for p in sorted(root.rglob('*')):
        if not p.is_file() or p.suffix == '.md':
            continue
        data = p.read_bytes()
        if p.suffix == '.json':
            data = json.dumps(_untimed(json.loads(data)), sort_keys=True).encode()
        out[str(p.relative_to(root))] = hashlib.sha256(data).hexdigest()
    return out


def test_same_command_same_seed_same_bytes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                                           ) -> None:
    """simulate, ingest, eval-depth and eval-slam, each run twice (in two folders, with the
    same relative names), write the same bytes (eval outputs apart from their timing fields),
    on a random track no other test uses. simulate and ingest run in their own processes, so
    a PID in a temporary name would show."""
    for k in ('a', 'b'):
        d = tmp_path / k
        d.mkdir()
        for args in (['simulate', '--track', 'random:7', '--seed', '4', '--duration', '1.2',
                      '--out', 'bag', '--quiet'],
                     ['ingest', 'bag', '--out', 'ds', '--quiet']):
            res = run_cli(args, cwd=d)
            assert res.returncode == 0, (args, res.stderr)
        monkeypatch.chdir(d)
        assert main(['eval-depth', 'ds', '--out', 'depth', '--quiet', '--tiers',
                     'mono-bbox,mono-pnp', '--seed', '3']) == 0
        assert main(['eval-slam', 'ds', '--out', 'slam', '--variants', 'ekf-nn',
                     '--seed', '3']) == 0
    a, b = tmp_path / 'a', tmp_path / 'b'
    assert (a / 'bag' / 'bag.mcap').read_bytes() == (b / 'bag' / 'bag.mcap').read_bytes()
    for sub in ('bag', 'ds', 'depth', 'slam'):
        ha, hb = _hashes(a / sub), _hashes(b / sub)
        assert len(ha) >= 2 and ha == hb, sub
