"""Hesai Pandar40P packets (``pandar_msgs/PandarScan``), decoded from Hesai's published layout.

A packet (UDP payload, little-endian) is 10 blocks then a 22-byte tail, 1262 bytes (1266
with the optional 4-byte sequence number):

* block (124 B): start flag ``FF EE``, azimuth uint16 in 0.01 deg, then 40 units of
  distance uint16 (4 mm) and reflectivity uint8, in laser order (laser id 1 first);
* tail: 5 reserved, high-temperature flag, 2 reserved, motor speed uint16 (rpm),
  timestamp uint32 (microseconds in the second), return mode (0x37 strongest, 0x38 last,
  0x39 dual), factory information, UTC date and time (6 bytes).

In dual-return mode a firing fills two adjacent blocks of the same azimuth: the even block
(0-based) holds the last return, the odd one the strongest (or the second strongest when
the last return is also the strongest). Points are in the frame Hesai's drivers publish
(HesaiLidar_General_SDK, TIER IV's nebula; :data:`HESAI_FRAME`): ``x = d cos(el) sin(az)``,
``y = d cos(el) cos(az)``, ``z = d sin(el)``, with ``az`` the block azimuth plus the laser's
azimuth correction and ``el`` its elevation, both from the angle-correction CSV. Azimuth 0
(the sensor's front) is +y, and the azimuth turns clockwise seen from above, towards +x.
Each laser fires at its own time before the packet's stamp (the manual's firing-time table).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from fsai_tools.datasets.decode import SWEEP_DTYPE
from fsai_tools.datasets.packets import (
    FULL_TURN_DEG,
    PacketError,
    PacketStats,
    Sweep,
    azimuth_span_deg,
    stamp_ns,
)

LASERS = 40
BLOCKS = 10
BLOCK_BYTES = 4 + 3 * LASERS
BODY_BYTES = BLOCKS * BLOCK_BYTES
TAIL_BYTES = 22
PACKET_BYTES = BODY_BYTES + TAIL_BYTES          # 1262
SEQ_BYTES = 4
DISTANCE_UNIT_M = 0.004
STRONGEST, LAST, DUAL = 0x37, 0x38, 0x39
MIN_RANGE_M, MAX_RANGE_M = 0.3, 200.0
# Firing time of each laser (id 1..40) before the end of its block, microseconds.
FIRING_US = np.array([42.22, 28.47, 16.04, 3.62, 45.49, 31.74, 47.46, 54.67, 20.62, 33.71,
                      40.91, 8.19, 20.62, 27.16, 50.73, 8.19, 14.74, 36.98, 45.49, 52.7,
                      23.89, 31.74, 38.95, 11.47, 18.65, 25.19, 48.76, 6.23, 12.77, 35.01,
                      21.92, 9.5, 43.52, 29.77, 17.35, 4.92, 42.22, 28.47, 16.04, 3.62])
BLOCK_US, LAST_BLOCK_US = 55.56, 28.58          # firing period; last block to the stamp


class PandarCalibration:
    """Elevation and azimuth correction (degrees) of each of the 40 lasers, by laser id."""

    def __init__(self, elevation_deg: np.ndarray, azimuth_deg: np.ndarray, source: str) -> None:
        self.elevation_deg = np.asarray(elevation_deg, float)
        self.azimuth_deg = np.asarray(azimuth_deg, float)
        self.source = source
        # ring 0 is the lowest laser, as in the Velodyne driver
        self.ring = np.argsort(np.argsort(self.elevation_deg, kind='stable')).astype(np.uint16)

    @classmethod
    def read(cls, path: Path) -> PandarCalibration:
        """Read Hesai's angle-correction CSV (``Laser id,Elevation,Azimuth``, 40 rows)."""
        path = Path(path)
        if not path.is_file():
            msg = f'{path}: no such calibration file (--lidar-calibration)'
            raise PacketError(msg)
        try:
            text = path.read_text(errors='strict')
        except (OSError, UnicodeDecodeError) as err:
            msg = f'{path}: cannot be read as a Hesai angle-correction CSV ({err})'
            raise PacketError(msg) from None
        rows = [r for r in csv.reader(text.splitlines()) if any(c.strip() for c in r)]
        head = [c.strip().lower() for c in rows[0]] if rows else []
        need = ('laser id', 'elevation', 'azimuth')
        if not all(n in head for n in need):
            msg = (f'{path}: not a Hesai angle-correction CSV (expected the header "Laser id,'
                   'Elevation,Azimuth"); is it the calibration of another sensor?')
            raise PacketError(msg)
        cols = [head.index(n) for n in need]
        try:
            table = np.array([[float(r[c]) for c in cols] for r in rows[1:]], float)
        except (ValueError, IndexError):
            msg = f'{path}: a row is not three numbers (Laser id, Elevation, Azimuth)'
            raise PacketError(msg) from None
        if len(table) != LASERS:
            msg = (f'{path}: {len(table)} lasers, a Pandar40P has {LASERS}: the calibration of '
                   'another sensor; pass the Pandar40P\'s own angle-correction CSV')
            raise PacketError(msg)
        if not np.array_equal(np.sort(table[:, 0]), np.arange(1, LASERS + 1)) or \
                not np.isfinite(table).all() or np.abs(table[:, 1]).max() > 90:
            msg = f'{path}: laser ids must be 1..{LASERS} once each with finite angles'
            raise PacketError(msg)
        table = table[np.argsort(table[:, 0])]
        return cls(table[:, 1], table[:, 2], str(path))


def _u16(b: np.ndarray, i: int) -> np.ndarray:
    return b[..., i].astype(np.uint32) | (b[..., i + 1].astype(np.uint32) << 8)


def check_packet(data: np.ndarray) -> str | None:
    """Why a payload is not a usable Pandar40P packet, or None."""
    n = len(data)
    if n >= 4 and data[0] == 0xEE and data[1] == 0xFF:
        msg = (f'a Hesai packet of another model ({int(data[2])} lasers, {int(data[3])} blocks '
               'a packet): only the Pandar40P is decoded')
        raise PacketError(msg)
    if n >= 2 and not (data[0] == 0xFF and data[1] == 0xEE):
        return 'does not start with the 0xFFEE block flag (not a Pandar40P packet)'
    if n < PACKET_BYTES:
        return f'is truncated ({n} of {PACKET_BYTES} bytes)'
    if n not in (PACKET_BYTES, PACKET_BYTES + SEQ_BYTES):
        msg = (f'a {n}-byte packet: a Pandar40P sends {PACKET_BYTES} or '
               f'{PACKET_BYTES + SEQ_BYTES} bytes; only the Pandar40P is decoded')
        raise PacketError(msg)
    body = data[:BODY_BYTES].reshape(BLOCKS, BLOCK_BYTES)
    bad = np.nonzero((body[:, 0] != 0xFF) | (body[:, 1] != 0xEE))[0]
    if len(bad):
        return f'block {int(bad[0])} lacks the 0xFFEE start flag (truncated or corrupt)'
    if data[BODY_BYTES + 14] not in (STRONGEST, LAST, DUAL):
        return f'unknown return mode 0x{int(data[BODY_BYTES + 14]):02x}'
    return None


BLOCK_DTYPE = np.dtype([('flag', '<u2'), ('azimuth', '<u2'),
                        ('units', [('distance', '<u2'), ('reflectivity', 'u1')], (LASERS,))])


def decode_packets(packets: np.ndarray, stamps_s: np.ndarray, cal: PandarCalibration
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points of checked packets ((P, >=1262) uint8, host stamps in s).

    Returns the points (:data:`SWEEP_DTYPE`, ``time`` left at 0), their absolute firing
    times (s, float64) and the azimuth (0.01 deg) of the block each came from.
    """
    p = len(packets)
    blocks = np.ascontiguousarray(packets[:, :BODY_BYTES]).view(BLOCK_DTYPE)     # (P, B)
    az = blocks['azimuth'].copy()           # contiguous copies: strided fields are slow
    raw = blocks['units']['distance'].copy()                                     # (P, B, L)
    refl = blocks['units']['reflectivity'].copy()
    mode = packets[:, BODY_BYTES + 14]
    keep = (raw >= round(MIN_RANGE_M / DISTANCE_UNIT_M)) & (raw <= MAX_RANGE_M / DISTANCE_UNIT_M)
    rtype = np.zeros((p, BLOCKS), np.uint8)
    rtype[mode == STRONGEST] = 1
    rtype[mode == LAST] = 2
    rtype = np.broadcast_to(rtype[:, :, None], raw.shape).copy()
    d_idx = np.nonzero(mode == DUAL)[0]
    if len(d_idx):
        ev, od = refl[d_idx, 0::2], refl[d_idx, 1::2]
        both = ev >= od                     # the last return is also the strongest
        rtype[d_idx, 0::2] = np.where(both, 3, 2)
        rtype[d_idx, 1::2] = np.where(both, 4, 1)
        same = (raw[d_idx, 0::2] == raw[d_idx, 1::2]) & (ev == od)
        keep[d_idx, 1::2] &= ~same          # one return reported twice: keep one
    flat = np.flatnonzero(keep)             # 1-D gathers: far faster than 3-D fancy indexing
    li, blk = flat % LASERS, flat // LASERS
    pi, bi = blk // BLOCKS, blk % BLOCKS
    dist = raw.ravel()[flat] * DISTANCE_UNIT_M
    el = np.radians(cal.elevation_deg)
    a = np.radians(az.ravel()[blk] / 100.0 + cal.azimuth_deg[li])
    xy = dist * np.cos(el)[li]
    out = np.zeros(len(pi), SWEEP_DTYPE)
    out['x'] = xy * np.sin(a)           # the Hesai driver frame: azimuth 0 is +y, 90 deg +x
    out['y'] = xy * np.cos(a)
    out['z'] = dist * np.sin(el)[li]
    out['intensity'] = refl.ravel()[flat]
    out['ring'] = cal.ring[li]
    out['return_type'] = rtype.ravel()[flat]
    # firing time before the stamp (dual: the two blocks of a firing share it)
    dual = mode[pi] == DUAL
    before_us = np.where(dual, BLOCK_US * (BLOCKS // 2 - 1 - bi // 2),
                         BLOCK_US * (BLOCKS - 1 - bi)) + LAST_BLOCK_US + FIRING_US[li]
    t_abs = stamps_s[pi] - before_us * 1e-6
    return out, t_abs, az.ravel()[blk]


def check_packets(data: np.ndarray) -> list[str | None]:
    """Why each of a (P, 1262) stack of packets is unusable, or None (flags, return mode)."""
    body = data[:, :BODY_BYTES].reshape(len(data), BLOCKS, BLOCK_BYTES)
    bad_flag = (body[:, :, 0] != 0xFF) | (body[:, :, 1] != 0xEE)
    mode = data[:, BODY_BYTES + 14]
    bad_mode = (mode != STRONGEST) & (mode != LAST) & (mode != DUAL)
    out: list[str | None] = [None] * len(data)
    for i in np.nonzero(bad_flag.any(axis=1) | bad_mode)[0]:
        if bad_flag[i].any():
            out[i] = (f'block {int(np.argmax(bad_flag[i]))} lacks the 0xFFEE start flag '
                      '(truncated or corrupt)')
        else:
            out[i] = f'unknown return mode 0x{int(mode[i]):02x}'
    return out


class PandarDecoder:
    """Sweeps from the ``PandarScan`` messages of one topic."""

    def __init__(self, topic: str, calibration: Path, skip_bad: bool = False) -> None:
        self.topic = topic
        self.cal = PandarCalibration.read(calibration)
        self.skip_bad = skip_bad
        self.stats = PacketStats()
        self.stream: bool | None = None
        self._pending: list[tuple[np.ndarray, np.ndarray]] = []
        self._last_az = -1
        self._frame = ''

    def _bad(self, where: str, why: str) -> None:
        self.stats.bad(f'{self.topic} {where} {why}', self.skip_bad)

    def _packets(self, msg: object, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        n = len(msg.packets)
        where = f'at t={t_ns / 1e9:.3f} s: packet'
        rows, stamps, index = [], [], []
        for i, pk in enumerate(msg.packets):
            data = pk.data
            size = min(int(getattr(pk, 'size', len(data))), len(data))
            if size not in (PACKET_BYTES, PACKET_BYTES + SEQ_BYTES):
                why = check_packet(np.asarray(data[:size], dtype=np.uint8))
                if why is not None:
                    self._bad(f'{where} {i} of {n}', why)
                    continue
            rows.append(data[:PACKET_BYTES])
            stamps.append(pk.stamp)
            index.append(i)
        if not rows:
            return np.zeros((0, PACKET_BYTES), np.uint8), np.zeros(0, np.int64)
        arr = np.stack(rows).astype(np.uint8, copy=False)
        if arr[0, 0] == 0xEE and arr[0, 1] == 0xFF:
            check_packet(arr[0])                       # another Hesai model: one clear line
        whys = check_packets(arr)
        ok = np.array([w is None for w in whys])
        for i, why in zip(index, whys):
            if why is not None:
                self._bad(f'{where} {i} of {n}', why)
        st = np.array([stamp_ns(s) for s, k in zip(stamps, ok) if k], np.int64)
        self.stats.packets += int(ok.sum())
        return arr[ok], st

    def feed(self, msg: object, t_ns: int) -> list[Sweep]:
        """Decode one scan message; returns the sweeps it completes."""
        self._frame = msg.header.frame_id
        pk, st = self._packets(msg, t_ns)
        if not len(pk):
            return []
        base = int(st[0])
        pts, t_abs, block_az = decode_packets(pk, (st - base) / 1e9, self.cal)
        if self.stream is None:
            az0 = _u16(pk[:, :BODY_BYTES].reshape(len(pk), BLOCKS, BLOCK_BYTES), 2).ravel()
            self.stream = azimuth_span_deg(az0) < FULL_TURN_DEG
        if not self.stream:
            stamp = stamp_ns(msg.header.stamp)
            pts['time'] = t_abs + (base - stamp) / 1e9
            return [Sweep(stamp, pts, self._frame)]
        return self._cut(pts, t_abs, block_az, base)

    def _cut(self, pts: np.ndarray, t_rel: np.ndarray, block_az: np.ndarray, base: int
             ) -> list[Sweep]:
        """Streamed packets: a sweep ends where the block azimuth wraps past 0."""
        t_ns = base + np.round(t_rel * 1e9).astype(np.int64)
        prev = np.concatenate([[self._last_az], block_az[:-1]]).astype(np.int64)
        wraps = np.nonzero((block_az.astype(np.int64) < prev) & (prev >= 0))[0]
        self._last_az = int(block_az[-1]) if len(block_az) else self._last_az
        out = []
        start = 0
        for w in wraps:
            self._pending.append((pts[start:w], t_ns[start:w]))
            out += self._flush()
            start = w
        self._pending.append((pts[start:], t_ns[start:]))
        return out

    def _flush(self) -> list[Sweep]:
        if not self._pending:
            return []
        pts = np.concatenate([p for p, _ in self._pending])
        t = np.concatenate([t for _, t in self._pending])
        self._pending = []
        if not len(pts):
            return []
        stamp = int(t.min())
        pts['time'] = (t - stamp) / 1e9
        return [Sweep(stamp, pts, self._frame)]

    def finish(self) -> list[Sweep]:
        """The last, partial sweep of a stream (nothing for whole-turn scan messages)."""
        return self._flush()


def encode_packet(azimuth_cdeg: np.ndarray, distance_m: np.ndarray, reflectivity: np.ndarray,
                  usec: int = 0, return_mode: int = STRONGEST, motor_rpm: int = 600,
                  utc: tuple[int, int, int, int, int, int] = (23, 1, 11, 1, 22, 29),
                  sequence: int | None = None) -> bytes:
    """One Pandar40P packet in Hesai's layout (the writer the decoder is tested against).

    ``azimuth_cdeg`` (10,), ``distance_m`` and ``reflectivity`` (10, 40) by block and laser id
    order; a distance of 0 is no return.
    """
    buf = bytearray(PACKET_BYTES + (SEQ_BYTES if sequence is not None else 0))
    raw = np.round(np.asarray(distance_m, float) / DISTANCE_UNIT_M).astype(np.int64)
    if raw.min() < 0 or raw.max() > 0xFFFF:
        msg = 'distances must lie in 0..262 m'
        raise ValueError(msg)
    for b in range(BLOCKS):
        o = b * BLOCK_BYTES
        buf[o:o + 4] = bytes([0xFF, 0xEE]) + int(azimuth_cdeg[b] % 36000).to_bytes(2, 'little')
        unit = np.zeros((LASERS, 3), np.uint8)
        unit[:, 0] = raw[b] & 0xFF
        unit[:, 1] = raw[b] >> 8
        unit[:, 2] = np.asarray(reflectivity[b], np.uint8)
        buf[o + 4:o + BLOCK_BYTES] = unit.tobytes()
    t = BODY_BYTES
    buf[t + 8:t + 10] = int(motor_rpm).to_bytes(2, 'little')
    buf[t + 10:t + 14] = int(usec % 1_000_000).to_bytes(4, 'little')
    buf[t + 14] = return_mode
    buf[t + 15] = 0x42
    buf[t + 16:t + 22] = bytes(utc)
    if sequence is not None:
        buf[PACKET_BYTES:] = int(sequence).to_bytes(4, 'little')
    return bytes(buf)


# Nominal angles of the Pandar40P's lasers (user manual; a real sensor's CSV differs by a few
# hundredths of a degree): what the simulator casts and writes as its angle-correction CSV
NOMINAL_ELEVATION_DEG = np.array(
    [15.0, 11.0, 8.0, 5.0, 3.0, 2.0] + [round(5 / 3 - k / 3, 3) for k in range(24)]
    + [-7.0, -8.0, -9.0, -10.0, -11.0, -12.0, -13.0, -14.0, -19.0, -25.0])
NOMINAL_AZIMUTH_DEG = np.array([-1.042] * 6 + [(3.125, -5.208, -1.042)[k % 3] for k in range(24)]
                               + [-1.042] * 10)


def nominal_calibration() -> PandarCalibration:
    """The nominal Pandar40P angles (:data:`NOMINAL_ELEVATION_DEG`, azimuth offsets)."""
    return PandarCalibration(NOMINAL_ELEVATION_DEG, NOMINAL_AZIMUTH_DEG, 'nominal Pandar40P')


def write_calibration(cal: PandarCalibration, path: Path) -> None:
    """Write Hesai's angle-correction CSV (``Laser id,Elevation,Azimuth``)."""
    rows = ['Laser id,Elevation,Azimuth'] + [
        f'{i + 1},{e:.3f},{a:.3f}' for i, (e, a) in enumerate(zip(cal.elevation_deg,
                                                                   cal.azimuth_deg))]
    Path(path).write_text('\n'.join(rows) + '\n')


def encode_pandar_packets(ranges_m: np.ndarray, intensity: np.ndarray, start_cdeg: int,
                          step_cdeg: int, t0_ns: int) -> list[tuple[int, bytes]]:
    """Pandar40P strongest-return packets for ``ranges_m`` (firings, 40 lasers by laser id).

    Firing (block) ``j`` is at azimuth ``start + j * step`` (0.01 deg) and fires at
    ``t0 + j * 55.56 us``; each packet is stamped so that the decoder's firing-time table
    puts laser ``l`` of block ``j`` at that time minus the laser's own offset. A range of 0
    (or beyond 262 m) is no return. Returns (stamp_ns, 1262 bytes) per packet.
    """
    n = len(ranges_m)
    if n % BLOCKS:
        msg = f'{n} firings: a whole number of packets needs a multiple of {BLOCKS}'
        raise ValueError(msg)
    raw = np.round(np.nan_to_num(np.asarray(ranges_m, float), posinf=0.0) / DISTANCE_UNIT_M)
    raw[(raw < 0) | (raw > 0xFFFF)] = 0
    p = n // BLOCKS
    blocks = np.zeros((p, BLOCKS), BLOCK_DTYPE)
    blocks['flag'] = 0xEEFF                        # bytes FF EE, little-endian
    blocks['azimuth'] = ((start_cdeg + np.arange(n) * step_cdeg) % 36000).reshape(p, BLOCKS)
    blocks['units']['distance'] = raw.astype(np.uint16).reshape(p, BLOCKS, LASERS)
    blocks['units']['reflectivity'] = np.clip(np.nan_to_num(intensity), 0, 255).astype(
        np.uint8).reshape(p, BLOCKS, LASERS)
    body = blocks.view(np.uint8).reshape(p, BODY_BYTES)
    out = []
    for k in range(p):
        # the last block's firing time plus the tail gap (LAST_BLOCK_US) is the stamp
        stamp = t0_ns + round(((k * BLOCKS + BLOCKS - 1) * BLOCK_US + LAST_BLOCK_US) * 1e3)
        usec = (stamp // 1000) % 1_000_000
        tail = encode_packet(np.zeros(BLOCKS), np.zeros((BLOCKS, LASERS)),
                             np.zeros((BLOCKS, LASERS)), usec=usec)[BODY_BYTES:]
        out.append((stamp, body[k].tobytes() + tail))
    return out
