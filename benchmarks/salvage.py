"""What the damage check costs ingest, and what a salvage scan costs against rosbags.

Every .mcap and ROS1 .bag is scanned by ``recovery.check`` before rosbags reads it (record
and chunk headers, MCAP chunk CRCs, decompression), so that damage in the middle is skipped
and counted instead of read silently short. This measures, on the same files in the same run:
the check, a plain rosbags loop that reads every message without deserializing it, and the
recovery scan reading a copy with one damaged record. Writes reports/salvage.md and .json.

    .venv/bin/python benchmarks/salvage.py [--seconds 6] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'tests'))

from bagfactory import messages, write_bag
from rosbags.highlevel import AnyReader

from fsai_tools.datasets import recovery
from fsai_tools.datasets.sim.simulate import SimOptions, simulate


def _best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def _rosbags_loop(path: Path) -> int:
    n = 0
    with AnyReader([path]) as reader:
        for _ in reader.messages():
            n += 1
    return n


def _scan(path: Path) -> int:
    rec = recovery.Recovered(path)
    scan = recovery.scan_ros1 if path.suffix == '.bag' else recovery.scan_mcap
    return sum(1 for _ in scan(path, rec))


def _damage_one_record(src: Path, dst: Path) -> None:
    """Copy src with the header of one message record in the middle of its first chunk broken."""
    data = bytearray(src.read_bytes())
    pos = 8
    while data[pos] != 0x06:
        pos += 9 + struct.unpack_from('<Q', data, pos + 1)[0]
    (clen,) = struct.unpack_from('<I', data, pos + 9 + 28)
    inner = pos + 9 + 40 + clen
    for _ in range(30):
        inner += 9 + struct.unpack_from('<Q', data, inner + 1)[0]
    data[inner:inner + 9] = b'\xee' * 9
    dst.write_bytes(bytes(data))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--seconds', type=float, default=6.0, help='simulated seconds (HD720+VLP16)')
    ap.add_argument('--repeat', type=int, default=3)
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        simulate(SimOptions(track='small_track', out=tmp / 'sim', seed=1, duration=args.seconds,
                            progress=False))
        files = {'simulated MCAP (rosbags writer, uncompressed chunks)': tmp / 'sim' / 'sim.mcap',
                 'MCAP (mcap_ros2 writer, zstd chunks with CRCs)':
                     write_bag(tmp / 'z.mcap', 'mcap_ros2', messages(False, n_frames=60)),
                 'ROS1 bag (uncompressed chunks)':
                     write_bag(tmp / 'b.bag', 'ros1', messages(True, n_frames=60))}
        for name, path in files.items():
            n = _rosbags_loop(path)
            t_read = _best(lambda p=path: _rosbags_loop(p), args.repeat)
            t_check = _best(lambda p=path: recovery.check(p), args.repeat)
            t_scan = _best(lambda p=path: _scan(p), args.repeat)
            row = {'file': name, 'mb': round(path.stat().st_size / 1e6, 1), 'messages': n,
                   'rosbags_read_s': round(t_read, 4), 'check_s': round(t_check, 4),
                   'check_vs_read': round(t_check / t_read, 2),
                   'scan_s': round(t_scan, 4), 'scan_vs_read': round(t_scan / t_read, 2)}
            if path.suffix == '.mcap' and 'rosbags' in name:
                bad = tmp / 'bad.mcap'
                _damage_one_record(path, bad)
                rec = recovery.check(bad)
                row['damaged_copy'] = (f'{rec.bad_records} record skipped, '
                                       f'{_scan(bad)} of {n} messages read')
            rows.append(row)
    out = ROOT / 'reports'
    out.mkdir(exist_ok=True)
    (out / 'salvage.json').write_text(json.dumps(rows, indent=2))
    intro = (f'Best of {args.repeat} runs each, same files, same run (`benchmarks/salvage.py`). '
             '`check` is the scan ingest runs on every .mcap/.bag before rosbags reads it; '
             '`read` is a rosbags loop over every message without deserializing; `scan` is the '
             'recovery scan that reads a damaged file.')
    lines = ['# Damage check and salvage scan', '', intro, '',
             ('| file | MB | messages | read (s) | check (s) | check / read | scan (s) | '
              'scan / read |'), '|---|---|---|---|---|---|---|---|']
    for r in rows:
        lines.append(f'| {r["file"]} | {r["mb"]} | {r["messages"]} | {r["rosbags_read_s"]} | '
                     f'{r["check_s"]} | {r["check_vs_read"]}x | {r["scan_s"]} | '
                     f'{r["scan_vs_read"]}x |')
    lines += [''] + [f'Damaged copy of the simulated MCAP: {r["damaged_copy"]}.' for r in rows
                     if 'damaged_copy' in r]
    (out / 'salvage.md').write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))


if __name__ == '__main__':
    main()
