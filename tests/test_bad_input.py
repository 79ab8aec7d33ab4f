"""Bad input: one-line errors naming the file or topic, exit 1 or 2, nothing half-written."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from bagfactory import messages, write_bag

from fsai_tools.cli import main
from fsai_tools.datasets.dataset import Dataset
from fsai_tools.rig import default_rig, save_rig


def _nothing_left(parent: Path) -> bool:
    return not [p for p in parent.iterdir() if p.name.startswith('.') and 'tmp' in p.name]


def _run(args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'fsai_tools.cli', *args], capture_output=True,
                          text=True, check=False)


@pytest.mark.parametrize('suffix', ['.bag', '.mcap', '.db3'])
def test_corrupt_bag(tmp_path: Path, suffix: str) -> None:
    bad = tmp_path / f'junk{suffix}'
    bad.write_bytes(np.random.default_rng(0).bytes(5000))
    res = _run(['ingest', str(bad), '--out', str(tmp_path / 'ds'), '--quiet'])
    assert res.returncode == 1
    assert 'Traceback' not in res.stderr and str(bad) in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / 'ds').exists() and _nothing_left(tmp_path)


def test_missing_topic_and_wrong_type(bag_dir: Path, tmp_path: Path) -> None:
    res = _run(['ingest', str(bag_dir / 'drive_mcap'), '--out', str(tmp_path / 'ds'),
                '--left', '/nope'])
    assert res.returncode == 1 and '/nope' in res.stderr and '--left' in res.stderr
    res = _run(['ingest', str(bag_dir / 'drive_mcap'), '--out', str(tmp_path / 'ds'),
                '--lidar', '/odom'])
    assert res.returncode == 1 and 'nav_msgs/msg/Odometry' in res.stderr
    assert not (tmp_path / 'ds').exists()


def test_unknown_message_type_only(tmp_path: Path) -> None:
    msgs = [m for m in messages(False) if m[0] in ('/odom',)]
    bag = write_bag(tmp_path / 'b', 'mcap', msgs)
    res = _run(['ingest', str(bag), '--out', str(tmp_path / 'ds')])
    assert res.returncode == 1 and 'no image topic' in res.stderr and '/odom' in res.stderr


def test_calibration_that_does_not_match_the_images(bag_dir: Path, tmp_path: Path) -> None:
    rig = tmp_path / 'rig.yaml'
    save_rig(default_rig(), rig)
    res = _run(['ingest', str(bag_dir / 'drive.bag'), '--out', str(tmp_path / 'ds'), '--rig',
                str(rig), '--quiet'])
    assert res.returncode == 1
    assert '320x180' in res.stderr and '1280x720' in res.stderr and '--rig' in res.stderr
    assert not (tmp_path / 'ds').exists() and _nothing_left(tmp_path)


def test_existing_output_needs_force(bag_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / 'ds'
    assert main(['ingest', str(bag_dir / 'drive.bag'), '--out', str(out), '--quiet']) == 0
    stamp = (out / 'dataset.json').read_text()
    assert main(['ingest', str(bag_dir / 'drive.bag'), '--out', str(out), '--quiet']) == 1
    assert (out / 'dataset.json').read_text() == stamp
    assert main(['ingest', str(bag_dir / 'drive.bag'), '--out', str(out), '--quiet',
                 '--force']) == 0
    assert len(Dataset(out).frames) == 10


def test_skip_bad_lets_corrupt_messages_through(tmp_path: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    from fsai_tools.datasets.msgtypes import typestore

    ts = typestore()
    msgs = messages(False)
    bag = tmp_path / 'b'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        n_img = 0
        for topic, typ, t, msg in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            raw = ts.serialize_cdr(msg, typ)
            if topic.startswith('/zed/left/image') and n_img in (3, 7):
                raw = raw[:40]  # a truncated message
            n_img += topic.startswith('/zed/left/image')
            w.write(conns[topic], t, raw)
    res = _run(['ingest', str(bag), '--out', str(tmp_path / 'ds'), '--quiet'])
    assert res.returncode == 1 and '--skip-bad' in res.stderr and '/zed/left' in res.stderr
    assert not (tmp_path / 'ds').exists()
    res = _run(['ingest', str(bag), '--out', str(tmp_path / 'ds'), '--quiet', '--skip-bad'])
    assert res.returncode == 0, res.stderr
    assert 'bad messages skipped: 2' in res.stdout
    assert len(Dataset(tmp_path / 'ds').frames) == 8


def test_empty_cloud_and_undecodable_image_are_counted(tmp_path: Path) -> None:
    msgs = messages(False)
    k = 0
    for _, typ, _, m in msgs:
        if typ.endswith('PointCloud2') and k == 0:
            m.data = np.zeros(0, np.uint8)
            m.width = 0
            k += 1
    imgs = [m for m in msgs if m[0].startswith('/zed/left/image')]
    imgs[2][3].data = np.frombuffer(b'not a jpeg at all', np.uint8)
    bag = write_bag(tmp_path / 'b', 'mcap', msgs)
    res = _run(['ingest', str(bag), '--out', str(tmp_path / 'ds'), '--quiet'])
    assert res.returncode == 0, res.stderr
    assert 'empty clouds: 1' in res.stdout and 'bad left images: 1' in res.stdout
    ds = Dataset(tmp_path / 'ds')
    assert len(ds.frames) == 9 and len(ds.load_cloud(0)) == 0


def test_usage_errors_exit_2(tmp_path: Path) -> None:
    res = _run(['ingest', str(tmp_path), '--out', str(tmp_path / 'x'), '--require', 'gps'])
    assert res.returncode == 2 and 'gps' in res.stderr
    res = _run(['ingest'])
    assert res.returncode == 2
    res = _run(['show', str(tmp_path / 'nothing'), '--out', str(tmp_path / 'o')])
    assert res.returncode == 1 and 'not a dataset' in res.stderr
