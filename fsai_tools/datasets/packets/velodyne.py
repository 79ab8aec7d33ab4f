"""Velodyne packets (``velodyne_msgs/VelodyneScan``) through velodyne-decoder, and the VLP-16
packet writer of ``fsai simulate --lidar-packets``.

A Velodyne data packet is 1206 bytes: 12 blocks of 100 bytes (flag ``FF EE`` (``DD``,
``CC``, ``BB`` for the other banks of 64- and 128-laser sensors), azimuth uint16 in
0.01 deg, 32 units of distance uint16 and reflectivity uint8), then a 4-byte timestamp
(microseconds past the hour), the return mode (0x37 strongest, 0x38 last, 0x39 dual) and
the product id. A VLP-16 block holds two firing sequences of the 16 lasers (laser ids in
firing order, elevations -15, 1, -13, 3 ... 15 deg), one sequence every 55.296 us and one
laser every 2.304 us; distances are in 2 mm.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from fsai_tools.datasets.decode import SWEEP_DTYPE
from fsai_tools.datasets.packets import (
    FULL_TURN_DEG,
    PacketError,
    PacketStats,
    Sweep,
    azimuth_span_deg,
    stamp_ns,
    stamp_s,
)

PACKET_BYTES = 1206
BLOCKS, BLOCK_BYTES = 12, 100
PRODUCT_IDS = {0x21: 'HDL32E', 0x22: 'VLP16', 0x24: 'PuckHiRes', 0x28: 'VLP32C',
               0xA1: 'VLS128'}
LASERS = {'VLP16': 16, 'PuckHiRes': 16, 'VLP32A': 32, 'VLP32B': 32, 'VLP32C': 32, 'HDL32E': 32,
          'HDL64E_S1': 64, 'HDL64E_S2': 64, 'HDL64E_S3': 64, 'VLS128': 128}
RETURN_MODES = {0x37: 'strongest', 0x38: 'last', 0x39: 'dual'}
# velodyne-decoder's bundled calibration files. Without a calibration its built-in VLP-16
# geometry puts each laser at 239/240 of its elevation (-14.94 deg for the -15 deg laser,
# 1.1 cm low at 10 m), so the model's file is always passed.
BUNDLED = {'VLP16': 'VLP-16.yml', 'PuckHiRes': 'Puck Hi-Res.yml', 'VLP32A': 'VLP-32A.yml',
           'VLP32B': 'VLP-32B.yml', 'VLP32C': 'VLP-32C.yml', 'HDL32E': 'HDL-32E.yml',
           'VLS128': 'Alpha Prime.yml'}
BLOCK_FLAGS = (0xEE, 0xDD, 0xCC, 0xBB)
# VLP-16 timing and geometry (VLP-16 manual)
SEQUENCE_US, LASER_US = 55.296, 2.304
VLP16_ELEVATION_DEG = np.array([-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15],
                               float)
DISTANCE_UNIT_M = 0.002
PRODUCT_VLP16 = 0x22


def model_names() -> str:
    """The names --lidar-model takes for Velodyne sensors."""
    return ', '.join(LASERS)


def _calibration_lasers(path: Path) -> int:
    """Number of lasers in a velodyne_pointcloud calibration YAML (with a clear error)."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        msg = f'{path}: cannot be read as a Velodyne calibration YAML ({type(err).__name__})'
        raise PacketError(msg) from None
    if not isinstance(data, dict) or not isinstance(data.get('lasers'), list):
        msg = (f'{path}: not a Velodyne calibration (a YAML with a "lasers" list, as '
               'velodyne_pointcloud writes); is it the calibration of another sensor?')
        raise PacketError(msg)
    return len(data['lasers'])


class VelodyneDecoder:
    """Sweeps from the ``VelodyneScan`` messages of one topic (velodyne-decoder underneath)."""

    def __init__(self, topic: str, calibration: Path | None = None, model: str | None = None,
                 skip_bad: bool = False) -> None:
        import velodyne_decoder as vd

        self.vd = vd
        self.topic = topic
        self.skip_bad = skip_bad
        self.stats = PacketStats()
        self.model = None
        if model is not None:
            key = model.lower().replace('-', '').replace(' ', '')
            name = {k.lower(): k for k in LASERS}.get(key)
            if name is None:
                msg = f'--lidar-model {model}: unknown Velodyne model; use one of {model_names()}'
                raise PacketError(msg)
            self.model = name
        self.cal_path = Path(calibration) if calibration is not None else None
        self.cal_lasers = _calibration_lasers(self.cal_path) if self.cal_path else None
        self.cfg: object | None = None
        self.stream: bool | None = None
        self._scan: object | None = None
        self._streamer: object | None = None
        self._frame = ''

    # ------------------------------------------------------------------ checks
    def _bad(self, where: str, why: str) -> None:
        self.stats.bad(f'{self.topic} {where} {why}', self.skip_bad)

    def _check(self, data: np.ndarray) -> str | None:
        if len(data) < PACKET_BYTES:
            return f'is truncated ({len(data)} of {PACKET_BYTES} bytes)'
        if len(data) != PACKET_BYTES:
            return f'has {len(data)} bytes, not {PACKET_BYTES} (not a Velodyne data packet)'
        body = data[:BLOCKS * BLOCK_BYTES].reshape(BLOCKS, BLOCK_BYTES)
        bad = np.nonzero((body[:, 0] != 0xFF) | ~np.isin(body[:, 1], BLOCK_FLAGS))[0]
        if len(bad):
            return f'block {int(bad[0])} lacks the 0xFFEE start flag (truncated or corrupt)'
        if data[1204] not in RETURN_MODES and self.model is None:
            return f'unknown return mode 0x{int(data[1204]):02x}'
        return None

    def _configure(self, data: np.ndarray) -> None:
        vd = self.vd
        model = self.model
        pid = int(data[1205])
        if model is not None and pid and PRODUCT_IDS.get(pid) != model:
            msg = (f'{self.topic}: the packets\' product id 0x{pid:02x} '
                   f'({PRODUCT_IDS.get(pid, "unknown")}) is not a {model} (--lidar-model)')
            raise PacketError(msg)
        if model is None:
            model = PRODUCT_IDS.get(pid)
            if model is None:
                msg = (f'{self.topic}: unknown Velodyne model (product id 0x{pid:02x} in the '
                       f'packets\' factory bytes); name it with --lidar-model ({model_names()})')
                raise PacketError(msg)
        if self.cal_lasers is not None and self.cal_lasers != LASERS[model]:
            msg = (f'{self.cal_path}: a calibration of {self.cal_lasers} lasers, but {self.topic} '
                   f'carries {model} packets ({LASERS[model]} lasers): the calibration of '
                   'another sensor')
            raise PacketError(msg)
        if self.cal_path is not None:
            try:
                cal = vd.Calibration.read(str(self.cal_path))
            except RuntimeError as err:
                msg = f'{self.cal_path}: velodyne-decoder cannot read it ({err})'
                raise PacketError(msg) from None
        elif model in BUNDLED:
            cal = vd.get_bundled_calibration(BUNDLED[model])
        else:
            msg = (f'{self.topic}: {model} sensors are calibrated one by one; pass the '
                   'sensor\'s calibration YAML with --lidar-calibration FILE')
            raise PacketError(msg)
        self.model = model
        self.cfg = vd.Config(model=getattr(vd.Model, model), calibration=cal, min_range=0.3,
                             max_range=200.0)
        self._scan = vd.ScanDecoder(self.cfg)
        self._streamer = vd.StreamDecoder(self.cfg)

    # ------------------------------------------------------------------ decoding
    def _packets(self, msg: object, t_ns: int) -> list[tuple[float, bytes]]:
        n = len(msg.packets)
        where = f'at t={t_ns / 1e9:.3f} s: packet'
        rows, stamps, index = [], [], []
        for i, pk in enumerate(msg.packets):
            if len(pk.data) != PACKET_BYTES:
                self._bad(f'{where} {i} of {n}', self._check(np.asarray(pk.data, np.uint8)))
                continue
            rows.append(pk.data)
            stamps.append(pk.stamp)
            index.append(i)
        if not rows:
            return []
        arr = np.stack(rows).astype(np.uint8, copy=False)
        body = arr[:, :BLOCKS * BLOCK_BYTES].reshape(len(arr), BLOCKS, BLOCK_BYTES)
        flag = body[:, :, 1]
        bad = (body[:, :, 0] != 0xFF) | ((flag != 0xEE) & (flag != 0xDD) & (flag != 0xCC)
                                         & (flag != 0xBB))
        bad_row = bad.any(axis=1)
        if self.model is None or self.cfg is None:
            bad_row |= ~np.isin(arr[:, 1204], list(RETURN_MODES)) if self.model is None else False
        for k in np.nonzero(bad_row)[0]:
            self._bad(f'{where} {index[k]} of {n}', self._check(arr[k]))
        good = np.nonzero(~bad_row)[0]
        if len(good) and self.cfg is None:
            self._configure(arr[good[0]])
        self.stats.packets += len(good)
        return [(stamp_s(stamps[k]), arr[k].tobytes()) for k in good]

    def _points(self, arr: np.ndarray) -> np.ndarray:
        out = np.empty(len(arr), SWEEP_DTYPE)
        out['x'], out['y'], out['z'] = arr[:, 0], arr[:, 1], arr[:, 2]
        out['intensity'] = arr[:, 3]
        out['ring'] = arr[:, 6].astype(np.uint16)
        out['return_type'] = arr[:, 7].astype(np.uint8)
        return out

    def feed(self, msg: object, t_ns: int) -> list[Sweep]:
        """Decode one scan message; returns the sweeps it completes."""
        self._frame = msg.header.frame_id
        packets = self._packets(msg, t_ns)
        if not packets:
            return []
        vd = self.vd
        if self.stream is None:
            az = np.concatenate([np.frombuffer(d, np.uint8, BLOCKS * BLOCK_BYTES).reshape(
                BLOCKS, BLOCK_BYTES)[:, 2:4].copy().view('<u2').ravel() for _, d in packets])
            self.stream = azimuth_span_deg(az) < FULL_TURN_DEG
        if not self.stream:
            try:
                stamp, arr = self._scan.decode(vd.PacketVector(
                    [vd.VelodynePacket(s, d) for s, d in packets]))
            except RuntimeError as err:
                msg = f'{self.topic} at t={t_ns / 1e9:.3f} s: velodyne-decoder: {err}'
                raise PacketError(msg) from None
            head = stamp_ns(msg.header.stamp)
            pts = self._points(arr)
            pts['time'] = arr[:, 4] + (stamp.host - head / 1e9)
            return [Sweep(head, pts, self._frame)]
        out = []
        for s, d in packets:
            try:
                res = self._streamer.decode(s, d)
            except RuntimeError as err:
                msg = f'{self.topic} at t={t_ns / 1e9:.3f} s: velodyne-decoder: {err}'
                raise PacketError(msg) from None
            if res is not None:
                out.append(self._stream_sweep(*res))
        return out

    def _stream_sweep(self, stamp: object, arr: np.ndarray) -> Sweep:
        pts = self._points(arr)
        t = stamp.host + arr[:, 4].astype(np.float64)
        start = float(t.min()) if len(t) else stamp.host
        pts['time'] = t - start
        return Sweep(round(start * 1e9), pts, self._frame)

    def finish(self) -> list[Sweep]:
        """The last, partial sweep of a stream (nothing for whole-turn scan messages)."""
        if not self.stream or self._streamer is None:
            return []
        res = self._streamer.finish()
        return [] if res is None else [self._stream_sweep(*res)]


# ---------------------------------------------------------------------- the VLP-16 writer

def laser_of_ring(ring: np.ndarray) -> np.ndarray:
    """VLP-16 laser id (firing order) of each ring (0 = lowest, -15 deg)."""
    ring = np.asarray(ring, dtype=np.int64)
    return np.where(ring < 8, 2 * ring, 2 * ring - 15)


def vlp16_azimuth_deg(sequence: np.ndarray, laser: np.ndarray, start_cdeg: int,
                      step_cdeg: int) -> np.ndarray:
    """Azimuth (deg, clockwise) each laser fires at when sequence ``j`` starts at
    ``start + j * step`` (0.01 deg): the block azimuth plus the gap to the next block
    times the laser's share of the block's firing time, rounded to 0.01 deg, as the
    decoders (the ROS driver, velodyne-decoder) interpolate it."""
    seq, laser = np.asarray(sequence), np.asarray(laser, dtype=np.int64)
    frac = (seq % 2 * SEQUENCE_US + laser * LASER_US) / (2 * SEQUENCE_US)
    cdeg = start_cdeg + (seq // 2) * 2 * step_cdeg + np.round(2 * step_cdeg * frac)
    return (cdeg % 36000) / 100.0


def encode_vlp16_packets(ranges_m: np.ndarray, intensity: np.ndarray, start_cdeg: int,
                         step_cdeg: int, t0_ns: int) -> list[tuple[int, bytes]]:
    """VLP-16 single-return (strongest) packets for ``ranges_m`` (sequences, 16 rings).

    Sequence ``j`` fires at ``t0 + j * 55.296 us`` from azimuth ``start + j * step``; a
    range of 0 (or beyond 131 m) is no return. Returns (stamp_ns, 1206 bytes) per packet,
    each stamped at its first firing.
    """
    n_seq = len(ranges_m)
    if n_seq % (2 * BLOCKS):
        msg = f'{n_seq} firing sequences: a whole number of packets needs a multiple of 24'
        raise ValueError(msg)
    laser = laser_of_ring(np.arange(16))
    raw = np.zeros((n_seq, 16), np.int64)
    raw[:, laser] = np.round(np.nan_to_num(ranges_m, posinf=0.0) / DISTANCE_UNIT_M)
    raw[(raw < 0) | (raw > 0xFFFF)] = 0
    refl = np.zeros((n_seq, 16), np.uint8)
    refl[:, laser] = np.clip(np.nan_to_num(intensity), 0, 255).astype(np.uint8)
    out = []
    per_packet = 2 * BLOCKS
    for p in range(n_seq // per_packet):
        buf = bytearray(PACKET_BYTES)
        for b in range(BLOCKS):
            j = p * per_packet + 2 * b
            o = b * BLOCK_BYTES
            az = (start_cdeg + j * step_cdeg) % 36000
            buf[o:o + 4] = bytes([0xFF, 0xEE]) + int(az).to_bytes(2, 'little')
            unit = np.zeros((32, 3), np.uint8)
            r = raw[j:j + 2].reshape(32)
            unit[:, 0], unit[:, 1], unit[:, 2] = r & 0xFF, r >> 8, refl[j:j + 2].reshape(32)
            buf[o + 4:o + BLOCK_BYTES] = unit.tobytes()
        t_ns = t0_ns + round(p * per_packet * SEQUENCE_US * 1000)
        usec = (t_ns // 1000) % 3_600_000_000
        buf[1200:1204] = int(usec).to_bytes(4, 'little')
        buf[1204] = 0x37
        buf[1205] = PRODUCT_VLP16
        out.append((t_ns, bytes(buf)))
    return out
