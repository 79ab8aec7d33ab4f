"""Ingest throughput against a plain rosbags read+deserialize loop over the same bag.

Writes reports/ingest.json, reports/ingest.md and reports/ingest.png. Run:
    .venv/bin/python benchmarks/ingest.py [--frames 120]

With --packets: LiDAR packets decoded per second (the real VLP16 and Pandar40P recordings of
../shared/data/real-lidar, repeated), fsai's decoders against velodyne-decoder's bare call in
the same run; writes reports/ingest_packets.json and reports/ingest_packets.md.

With --kitti: ingest of a KITTI 3D-object folder (--frames, default 300: stereo PNG images,
VLP16-sized sweeps, labels) against ``cp -r`` of the same folder; writes
reports/ingest_kitti.json and reports/ingest_kitti.md.
With --demo: the demo's bag (``fsai demo``'s 30 s of small_track, seed 0; --bag to time a bag
already recorded) three ways in one run: ``fsai ingest`` as a command against ``cp -r`` of the
same bag on a warm page cache, ingest in process against a bare rosbags read-and-deserialize
loop, and the packet ratios of --packets; the CPU (torch's capability) is in the report.
Writes reports/ingest_demo.json and reports/ingest_demo.md.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'tests'))

from bagfactory import Msgs, scene_points, small_rig  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer  # noqa: E402

from fsai_tools.datasets.ingest import IngestOptions, ingest  # noqa: E402
from fsai_tools.datasets.msgtypes import typestore  # noqa: E402
from fsai_tools.rig import Camera, save_rig  # noqa: E402


def _frame(i: int, rng: np.random.Generator) -> np.ndarray:
    img = cv2.resize((rng.random((90, 160, 3)) * 255).astype(np.uint8), (1280, 720))
    cv2.putText(img, f'{i}', (600, 360), cv2.FONT_HERSHEY_SIMPLEX, 4, (255, 255, 255), 8)
    return img


def write(path: Path, n: int, raw: bool) -> Path:
    """A 10 Hz stereo + VLP16 recording with 100 Hz odometry, HD720 images."""
    m = Msgs(False)
    ts = typestore()
    rng = np.random.default_rng(0)
    pts = np.tile(scene_points(), 28)  # about 28.7k points, as a VLP16 sweep
    t0 = 1_700_000_000 * 10**9
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = {}

        def put(topic: str, typ: str, t: int, msg: object) -> None:
            if topic not in c:
                c[topic] = w.add_connection(topic, typ, typestore=ts)
            w.write(c[topic], t, ts.serialize_cdr(msg, typ))

        for i in range(n):
            t = t0 + i * 100_000_000
            for k in range(10):
                put('/odom', 'nav_msgs/msg/Odometry', t + k * 10**7, m.odom(t + k * 10**7, 0.5 * i, 0, 0))
            img = _frame(i, rng)
            for side in ('left', 'right'):
                if raw:
                    put(f'/zed/{side}/image_rect_color', 'sensor_msgs/msg/Image', t,
                        m.image(t, side, img, 'bgr8'))
                else:
                    data = cv2.imencode('.jpg', img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].ravel()
                    put(f'/zed/{side}/image_rect_color/compressed',
                        'sensor_msgs/msg/CompressedImage', t, m.compressed(t, side, data))
            put('/velodyne_points', 'sensor_msgs/msg/PointCloud2', t + 3_000_000,
                m.cloud(t + 3_000_000, 'velodyne', pts))
    return path


def plain_loop(path: Path) -> float:
    """Read and deserialize every message (memoryview, zero-copy), as a bare script would."""
    start = time.perf_counter()
    with AnyReader([path], default_typestore=typestore()) as r:
        for conn, _, raw in r.messages():
            r.typestore.deserialize_cdr(memoryview(raw), conn.msgtype)
    return time.perf_counter() - start


def fsai_ingest(path: Path, rig: Path, out: Path) -> float:
    start = time.perf_counter()
    ingest([path], IngestOptions(out=out, rig=rig, progress=False, force=True))
    return time.perf_counter() - start


# ---------------------------------------------------------------------- LiDAR packets

REAL_LIDAR = ROOT.parent / 'shared' / 'data' / 'real-lidar'


def _scans(bag: Path) -> list:
    from fsai_tools.datasets.bags import BagSource

    with BagSource([bag]) as src:
        return list(src.messages(list(src.topics)))


def _packet_bag(path: Path, msgs: list, copies: int) -> int:
    """The recording's scan messages repeated ``copies`` times (0.4 s apart); returns packets."""
    ts = typestore()
    n = 0
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection(msgs[0].topic, msgs[0].msgtype, typestore=ts)
        for k in range(copies):
            for m in msgs:
                w.write(conn, m.t_ns + k * 400_000_000, ts.serialize_cdr(m.msg, m.msgtype))
                n += len(m.msg.packets)
    return n


def _median_s(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def packets_benchmark(repeat: int, copies: int) -> dict:
    """Packets/s of velodyne-decoder's bare call, fsai's decoders, and whole ingests."""
    import velodyne_decoder as vd

    from fsai_tools.datasets.packets import PANDAR_SCAN, VELODYNE_SCAN, make_decoder, stamp_s
    from fsai_tools.datasets.packets.velodyne import BUNDLED

    vmsgs, pmsgs = _scans(REAL_LIDAR / 'nebula_vlp16'), _scans(REAL_LIDAR / 'nebula_pandar40p')
    v_packets = sum(len(m.msg.packets) for m in vmsgs)
    p_packets = sum(len(m.msg.packets) for m in pmsgs)
    cfg = vd.Config(model=vd.Model.VLP16, calibration=vd.get_bundled_calibration(BUNDLED['VLP16']),
                    min_range=0.3, max_range=200.0)
    vectors = [vd.PacketVector([vd.VelodynePacket(stamp_s(p.stamp), p.data.tobytes())
                                for p in m.msg.packets]) for m in vmsgs]
    bare_dec = vd.ScanDecoder(cfg)

    def bare() -> None:                     # the decode call alone, on ready packet vectors
        for _ in range(copies):
            for v in vectors:
                bare_dec.decode(v)

    def bare_build() -> None:               # what a script does from deserialized messages
        for _ in range(copies):
            for m in vmsgs:
                bare_dec.decode(vd.PacketVector([vd.VelodynePacket(stamp_s(p.stamp),
                                                                   p.data.tobytes())
                                                 for p in m.msg.packets]))

    def ours_v() -> None:
        dec = make_decoder(VELODYNE_SCAN, '/velodyne_packets')
        for _ in range(copies):
            for m in vmsgs:
                dec.feed(m.msg, m.t_ns)

    def ours_p() -> None:
        dec = make_decoder(PANDAR_SCAN, '/pandar_packets', REAL_LIDAR / 'Pandar40P.csv')
        for _ in range(copies):
            for m in pmsgs:
                dec.feed(m.msg, m.t_ns)

    res = {'copies': copies, 'repeat': repeat}
    t = {'bare': _median_s(bare, repeat), 'bare_build': _median_s(bare_build, repeat),
         'ours_v': _median_s(ours_v, repeat), 'ours_p': _median_s(ours_p, repeat)}
    nv, np_ = v_packets * copies, p_packets * copies
    res['velodyne'] = {
        'packets': nv, 'bare_decode_packets_per_s': round(nv / t['bare']),
        'bare_build_and_decode_packets_per_s': round(nv / t['bare_build']),
        'fsai_decoder_packets_per_s': round(nv / t['ours_v']),
        'ratio_to_bare_decode': round(t['bare'] / t['ours_v'], 3),
        'ratio_to_bare_build_and_decode': round(t['bare_build'] / t['ours_v'], 3)}
    res['pandar40p'] = {'packets': np_, 'fsai_decoder_packets_per_s': round(np_ / t['ours_p'])}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for name, msgs, cal in (('velodyne', vmsgs, None),
                                ('pandar40p', pmsgs, REAL_LIDAR / 'Pandar40P.csv')):
            bag = tmp / name
            n = _packet_bag(bag, msgs, copies)
            read = _median_s(lambda: plain_loop(bag), repeat)

            def run(bag: Path = bag, cal: Path | None = cal) -> None:
                ingest([bag], IngestOptions(out=tmp / 'ds', progress=False, force=True,
                                            lidar_calibration=cal))

            full = _median_s(run, repeat)
            res[name].update({'ingest_packets_per_s': round(n / full),
                              'read_deserialize_packets_per_s': round(n / read),
                              'ingest_sweeps': len(msgs) * copies})
    return res


def packets_report(res: dict) -> None:
    reports = ROOT / 'reports'
    reports.mkdir(exist_ok=True)
    (reports / 'ingest_packets.json').write_text(json.dumps(res, indent=2))
    v, p = res['velodyne'], res['pandar40p']
    lines = ['# LiDAR packets decoded per second', '',
             f'The real recordings of `../shared/data/real-lidar` (VLP16 dual return, 151 packets '
             f'a sweep; Pandar40P dual return, 360 packets a sweep) repeated {res["copies"]} '
             f'times; median of {res["repeat"]} runs, all in the same process.'
             + (f' {res["cpu"]}.' if 'cpu' in res else ''), '',
             '| what | VLP16 packets/s | Pandar40P packets/s |', '|---|---|---|',
             f'| velodyne-decoder, bare `ScanDecoder.decode` on ready packet vectors | '
             f'{v["bare_decode_packets_per_s"]:,} | – |',
             f'| velodyne-decoder, packet vectors built from the messages + decode | '
             f'{v["bare_build_and_decode_packets_per_s"]:,} | – |',
             f'| fsai decoder (checks, decode, sweep layout) | {v["fsai_decoder_packets_per_s"]:,} '
             f'| {p["fsai_decoder_packets_per_s"]:,} |',
             f'| rosbags read + deserialize of a bag of them | '
             f'{v["read_deserialize_packets_per_s"]:,} | {p["read_deserialize_packets_per_s"]:,} |',
             f'| fsai ingest, whole (read, decode, write the dataset) | '
             f'{v["ingest_packets_per_s"]:,} | {p["ingest_packets_per_s"]:,} |', '',
             f'fsai\'s Velodyne decoder runs at {v["ratio_to_bare_decode"]}x the bare decode '
             f'call and {v["ratio_to_bare_build_and_decode"]}x a script that builds the packet '
             'vectors from the messages first. A sensor sends 754 (VLP16) and 3,600 '
             '(Pandar40P, dual return) packets a second.']
    (reports / 'ingest_packets.md').write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))


# ---------------------------------------------------------------------------- KITTI

def write_kitti(root: Path, n: int) -> int:
    """A KITTI folder of n frames: 1280x720 stereo PNGs, 28.7k-point sweeps, 8 labels a frame."""
    from fsai_tools.datasets.kitti import calib_text, kitti_calib
    from fsai_tools.rig import default_rig

    for sub in ('calib', 'image_2', 'image_3', 'velodyne', 'label_2'):
        (root / sub).mkdir(parents=True)
    calib, _ = kitti_calib(default_rig())
    text = calib_text(calib)
    rng = np.random.default_rng(0)
    pts = np.tile(scene_points(), 28)
    cloud = np.stack([pts['x'], pts['y'], pts['z'], pts['intensity']], axis=1).astype('<f4')
    label = ''.join(f'blue_cone 0.00 0 0 {600 + 10 * j} 380 {606 + 10 * j} 392 0.325 0.228 '
                    f'0.228 {j - 4:.3f} 1.05 {10 + j:.3f} 0\n' for j in range(8))
    for i in range(n):
        name = f'{i:06d}'
        (root / 'calib' / f'{name}.txt').write_text(text)
        img = _frame(i, rng)
        for sub in ('image_2', 'image_3'):
            cv2.imwrite(str(root / sub / f'{name}.png'), img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
        cloud.tofile(root / 'velodyne' / f'{name}.bin')
        (root / 'label_2' / f'{name}.txt').write_text(label)
    return sum(f.stat().st_size for f in root.rglob('*') if f.is_file())


def kitti_benchmark(n: int, repeat: int) -> dict:
    """Seconds of ``cp -r`` and of fsai ingest on the same KITTI folder, medians of repeats."""
    import subprocess

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        size = write_kitti(tmp / 'kitti', n)
        subprocess.run(['cp', '-r', str(tmp / 'kitti'), str(tmp / 'warm')], check=True)
        shutil.rmtree(tmp / 'warm')          # both timings read from the page cache

        def copy() -> None:
            subprocess.run(['cp', '-r', str(tmp / 'kitti'), str(tmp / 'copy')], check=True)
            shutil.rmtree(tmp / 'copy')

        def run() -> None:
            ingest([tmp / 'kitti'], IngestOptions(out=tmp / 'ds', progress=False))
            shutil.rmtree(tmp / 'ds')

        cp_s, cp_all, ing_s, ing_all = [], [], [], []
        for _ in range(repeat):                 # interleaved: load on the machine hits both
            t0 = time.perf_counter()
            copy()
            cp_all.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            run()
            ing_all.append(time.perf_counter() - t0)
        cp_s, ing_s = statistics.median(cp_all), statistics.median(ing_all)
    return {'frames': n, 'folder_mb': round(size / 1e6, 1), 'repeat': repeat,
            'cp_r_s': round(cp_s, 3), 'fsai_ingest_s': round(ing_s, 3),
            'cp_r_runs_s': [round(v, 3) for v in cp_all],
            'fsai_ingest_runs_s': [round(v, 3) for v in ing_all],
            'ratio_to_cp': round(ing_s / cp_s, 2), 'goal_max_ratio': 5.0}


def kitti_report(res: dict) -> None:
    reports = ROOT / 'reports'
    reports.mkdir(exist_ok=True)
    (reports / 'ingest_kitti.json').write_text(json.dumps(res, indent=2))
    lines = ['# KITTI ingest against cp -r', '',
             f'{res["frames"]} KITTI frames ({res["folder_mb"]} MB: 1280x720 stereo PNGs, '
             '28.7k-point float32 sweeps, 8 labels and a calib file a frame), median of '
             f'{res["repeat"]} interleaved runs in the same process, the folder in the page '
             'cache. Images are copied as they are (their size read from the header); sweeps '
             'are checked (size, NaN) and stored as .npy.', '',
             '| what | seconds |', '|---|---|',
             f'| `cp -r` of the folder | {res["cp_r_s"]} |',
             f'| `fsai ingest` of the folder | {res["fsai_ingest_s"]} |', '',
             f'Ingest takes {res["ratio_to_cp"]}x the time of `cp -r` (goal: at most '
             f'{res["goal_max_ratio"]:g}x).']
    (reports / 'ingest_kitti.md').write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))


# ---------------------------------------------------------------------- the demo's bag

def _child_cpu() -> float:
    """CPU seconds (user + system) of the finished child processes so far."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _run_timed(cmd: list[str], env: dict[str, str] | None = None) -> tuple[float, float]:
    """(wall s, CPU s) of a command."""
    c0, t0 = _child_cpu(), time.perf_counter()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0, _child_cpu() - c0


def _in_process(fn) -> tuple[float, float]:
    """(wall s, CPU s of this process, every thread) of a call."""
    c0, t0 = time.process_time(), time.perf_counter()
    fn()
    return time.perf_counter() - t0, time.process_time() - c0


def demo_benchmark(bag: Path | None, repeat: int) -> dict:
    """cp -r against the fsai ingest command, and ingest in process against the bare loop.

    The command runs as a user's would after its first run: Python's bytecode cache on
    (written to a temporary PYTHONPYCACHEPREFIX, whatever PYTHONDONTWRITEBYTECODE says here).
    Where its time goes: a bare ``python -c pass`` start, and a process that only imports
    what the command imports (start-up); the rest is the work.
    """
    from fsai_tools.datasets.sim.simulate import SimOptions, simulate
    from fsai_tools.demo import DEMO_SECONDS, DEMO_TRACK

    res: dict = {'cpu': cpu_line(), 'repeat': repeat}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if bag is None:
            bag = tmp / 'bag'
            simulate(SimOptions(track=DEMO_TRACK, out=bag, seed=0, duration=DEMO_SECONDS,
                                stack_output=True, force=True, progress=False))
        res['bag'] = str(bag)
        res['bag_mb'] = round(sum(f.stat().st_size for f in bag.rglob('*') if f.is_file())
                              / 1e6, 1)
        for f in bag.rglob('*'):                                   # warm the page cache
            if f.is_file():
                f.read_bytes()
        env = {k: v for k, v in os.environ.items() if k != 'PYTHONDONTWRITEBYTECODE'}
        env.update(PYTHONPATH=str(ROOT), PYTHONPYCACHEPREFIX=str(tmp / 'pycache'))
        fsai = [sys.executable, '-m', 'fsai_tools.cli', 'ingest', str(bag), '--out',
                str(tmp / 'ds_cmd'), '--quiet', '--force']
        start = [sys.executable, '-c', 'pass']
        imports = [sys.executable, '-c', 'import fsai_tools.cli, fsai_tools.datasets.ingest']
        _run_timed(fsai, env)                                      # imports cached, as a user's
        rows: dict[str, list] = {'cp': [], 'cmd': [], 'bare': [], 'ours': [], 'start': [],
                                 'imports': []}
        for _ in range(repeat):
            shutil.rmtree(tmp / 'cp', ignore_errors=True)
            rows['cp'].append(_run_timed(['cp', '-r', str(bag), str(tmp / 'cp')]))
            shutil.rmtree(tmp / 'ds_cmd', ignore_errors=True)
            rows['cmd'].append(_run_timed(fsai, env))
            rows['start'].append(_run_timed(start, env))
            rows['imports'].append(_run_timed(imports, env))
            rows['bare'].append(_in_process(lambda: plain_loop(bag)))
            shutil.rmtree(tmp / 'ds', ignore_errors=True)
            rows['ours'].append(_in_process(
                lambda: ingest([bag], IngestOptions(out=tmp / 'ds', progress=False))))
        med = {k: (statistics.median(w for w, _ in v), statistics.median(c for _, c in v))
               for k, v in rows.items()}
        clouds = len(list((tmp / 'ds' / 'clouds').iterdir()))
    res.update({f'{k}_wall_s': round(v[0], 3) for k, v in med.items()})
    res.update({f'{k}_cpu_s': round(v[1], 3) for k, v in med.items()})
    res['command_over_cp_wall'] = round(med['cmd'][0] / med['cp'][0], 1)
    res['command_over_cp_cpu'] = round(med['cmd'][1] / med['cp'][1], 1)
    res['ingest_over_bare_loop_wall'] = round(med['bare'][0] / med['ours'][0], 3)
    res['ingest_over_bare_loop_cpu'] = round(med['bare'][1] / med['ours'][1], 3)
    res['command_startup_share_wall'] = round(med['imports'][0] / med['cmd'][0], 2)
    res['cloud_files'] = clouds
    res['load_average'] = Path('/proc/loadavg').read_text().split()[:3]
    return res


def _demo_lines(r: dict) -> list[str]:
    return [f'{r["bag"]} ({r["bag_mb"]} MB, warm page cache); load average '
            f'{" ".join(r["load_average"])}; median of {r["repeat"]} rounds.', '',
            '| what | wall s | CPU s |', '|---|---|---|',
            f'| `cp -r` of the bag | {r["cp_wall_s"]} | {r["cp_cpu_s"]} |',
            f'| `fsai ingest BAG --out DS` (a new process: start, imports, ingest) | '
            f'{r["cmd_wall_s"]} | {r["cmd_cpu_s"]} |',
            f'| of which start-up: a process importing what the command imports | '
            f'{r["imports_wall_s"]} | {r["imports_cpu_s"]} |',
            f'| (`python -c pass`) | {r["start_wall_s"]} | {r["start_cpu_s"]} |',
            f'| bare rosbags read + deserialize loop, in process | {r["bare_wall_s"]} | '
            f'{r["bare_cpu_s"]} |',
            f'| fsai ingest, in process | {r["ours_wall_s"]} | {r["ours_cpu_s"]} |', '',
            '| ratio | wall | CPU | goal |', '|---|---|---|---|',
            f'| fsai ingest command / cp -r | {r["command_over_cp_wall"]}x | '
            f'{r["command_over_cp_cpu"]}x | ≤ 10x |',
            f'| bare loop / fsai ingest in process (throughput) | '
            f'{r["ingest_over_bare_loop_wall"]} | {r["ingest_over_bare_loop_cpu"]} | ≥ 0.7 |',
            '', f'The dataset holds {r["cloud_files"]} cloud files (one per sweep); start-up '
            f'is {round(100 * r["command_startup_share_wall"])} % of the command\'s wall time.']


def demo_report(runs: list[dict], packets: dict | None) -> None:
    reports = ROOT / 'reports'
    reports.mkdir(exist_ok=True)
    (reports / 'ingest_demo.json').write_text(json.dumps(
        {'demo': runs[0], 'more_bags': runs[1:], 'packets': packets}, indent=2))
    lines = ['# Ingest of the demo\'s bag', '',
             f'{runs[0]["cpu"]}. In each round `cp -r`, the command, its start-up alone, the '
             'bare loop and the ingest in process run one after the other. Ratios in wall '
             'time and in CPU time (user + system, every thread; what waiting for a core on a '
             'loaded machine does not inflate). The command runs with Python\'s bytecode '
             'cache, as after a user\'s first run.', '']
    for i, r in enumerate(runs):
        lines += ([] if i == 0 else ['', '## Another bag', '']) + _demo_lines(r)
    if packets is not None:
        v = packets['velodyne']
        lines += ['', '| LiDAR packets | ratio |', '|---|---|',
                  f'| fsai Velodyne decoder / velodyne-decoder\'s bare decode call | '
                  f'{v["ratio_to_bare_decode"]} |',
                  f'| fsai Velodyne decoder / a script building packet vectors + decode | '
                  f'{v["ratio_to_bare_build_and_decode"]} |']
    (reports / 'ingest_demo.md').write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))


def cpu_line() -> str:
    """The CPU, torch's capability on it and the threads, for a report."""
    from fsai_tools.pipelines.precision import cpu_line as line

    return line()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument('--frames', type=int, default=300)
    ap.add_argument('--repeat', type=int, default=3)
    ap.add_argument('--packets', action='store_true', help='benchmark LiDAR packet decoding')
    ap.add_argument('--copies', type=int, default=25, help='--packets: recording repeats')
    ap.add_argument('--kitti', action='store_true', help='benchmark KITTI folder ingest vs cp -r')
    ap.add_argument('--demo', action='store_true', help='the demo\'s bag: the command against '
                    'cp -r, in process against the bare loop, and the packet ratios, in one run')
    ap.add_argument('--bag', type=Path, help='--demo: this bag instead of recording the demo\'s')
    ap.add_argument('--also', type=Path, action='append', default=[],
                    help='--demo: time this bag the same way too (repeatable)')
    args = ap.parse_args()
    if args.kitti:
        kitti_report(kitti_benchmark(args.frames, max(args.repeat, 3)))
        return
    if args.demo:
        runs = [demo_benchmark(b, max(args.repeat, 3)) for b in [args.bag, *args.also]]
        packets = packets_benchmark(max(args.repeat, 3), args.copies)
        packets['cpu'] = runs[0]['cpu']
        packets_report(packets)
        demo_report(runs, packets)
        return
    if args.packets:
        packets_report(packets_benchmark(max(args.repeat, 3), args.copies))
        return
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rig = small_rig()
        k = np.array([[530.0, 0, 640], [0, 530, 360], [0, 0, 1]])
        rig.left = Camera(1280, 720, k, np.zeros(5), 'plumb_bob', rig.left.T_base_cam, 'left')
        rig.right = Camera(1280, 720, k.copy(), np.zeros(5), 'plumb_bob', rig.right.T_base_cam,
                           'right')
        save_rig(rig, tmp / 'rig.yaml')
        for kind, raw in (('compressed', False), ('raw', True)):
            n = args.frames if not raw else max(20, args.frames // 2)
            bag = write(tmp / f'bag_{kind}', n, raw)
            size = sum(f.stat().st_size for f in bag.iterdir())
            base, ours = [], []
            for _ in range(args.repeat):
                base.append(plain_loop(bag))
                ours.append(fsai_ingest(bag, tmp / 'rig.yaml', tmp / 'ds'))
                shutil.rmtree(tmp / 'ds', ignore_errors=True)
            b, o = statistics.median(base), statistics.median(ours)
            results[kind] = {'frames': n, 'bag_mb': round(size / 1e6, 1),
                             'plain_loop_s': round(b, 3), 'fsai_ingest_s': round(o, 3),
                             'plain_mb_per_s': round(size / 1e6 / b, 1),
                             'fsai_mb_per_s': round(size / 1e6 / o, 1),
                             'throughput_ratio': round(b / o, 3),
                             'goal': 0.7 if kind == 'compressed' else 0.5}
            print(kind, results[kind])
            shutil.rmtree(bag)
    reports = ROOT / 'reports'
    reports.mkdir(exist_ok=True)
    (reports / 'ingest.json').write_text(json.dumps(results, indent=2))
    lines = ['# Ingest throughput', '',
             'fsai ingest against a plain rosbags loop (read + deserialize with memoryview) over '
             'the same MCAP bag, same run; median of repeats. Ratio = plain time / ingest time.', '',
             '| images | frames | bag MB | plain MB/s | fsai MB/s | ratio | goal |',
             '|---|---|---|---|---|---|---|']
    for kind, r in results.items():
        lines.append(f'| {kind} | {r["frames"]} | {r["bag_mb"]} | {r["plain_mb_per_s"]} | '
                     f'{r["fsai_mb_per_s"]} | {r["throughput_ratio"]} | ≥ {r["goal"]} |')
    (reports / 'ingest.md').write_text('\n'.join(lines) + '\n')
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5, 3))
    kinds = list(results)
    ax.bar(kinds, [results[k]['throughput_ratio'] for k in kinds], color=['tab:blue', 'tab:orange'])
    for i, k in enumerate(kinds):
        ax.hlines(results[k]['goal'], i - 0.4, i + 0.4, colors='k', linestyles='--')
    ax.set_ylabel('ingest / plain-loop throughput')
    ax.set_title('fsai ingest speed (dashed: goal)')
    fig.tight_layout()
    fig.savefig(reports / 'ingest.png', dpi=120)


if __name__ == '__main__':
    main()
