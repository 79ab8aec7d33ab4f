"""Reading recordings that were cut off mid-write (power loss on the car).

An MCAP file without its summary section is read record by record from the start; a
ROS1 bag without its index is scanned chunk by chunk. Every complete message up to the
cut is returned, with a note of what was lost.
"""

from __future__ import annotations

import bz2
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

ROS1_MAGIC = b'#ROSBAG V2.0\n'


@dataclass
class RawConnection:
    """One topic of a recovered file."""

    topic: str
    msgtype: str
    msgdef: str
    ros1: bool


@dataclass
class Recovered:
    """What a recovery scan found: connections, and messages read lazily."""

    path: Path
    connections: dict[int, RawConnection] = field(default_factory=dict)
    complete: bool = False
    note: str = ''


def _ros2_type(name: str) -> str:
    parts = name.split('/')
    return f'{parts[0]}/msg/{parts[-1]}' if len(parts) == 2 else name


MCAP_MAGIC = b'\x89MCAP0\r\n'


def _mcap_str(buf: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from('<I', buf, pos)
    return buf[pos + 4:pos + 4 + n].decode('utf-8', 'replace'), pos + 4 + n


def _mcap_inner(buf: bytes, rec: Recovered, schemas: dict[int, tuple[str, str]]
                ) -> Iterator[tuple[int, int, bytes]]:
    """Records of an MCAP byte run (the data section or a chunk).

    Stops at a partial record, except a chunk cut short: the messages written completely
    inside it are still returned.
    """
    pos = 0
    while pos + 9 <= len(buf) and not rec.complete:
        op = buf[pos]
        (length,) = struct.unpack_from('<Q', buf, pos + 1)
        start, end = pos + 9, pos + 9 + length
        if end > len(buf) and (op != 0x06 or len(buf) - start <= 32):
            return
        body = buf[start:end]
        if op == 0x03:  # Schema
            (sid,) = struct.unpack_from('<H', body, 0)
            name, q = _mcap_str(body, 2)
            _, q = _mcap_str(body, q)
            (n,) = struct.unpack_from('<I', body, q)
            schemas[sid] = (name, body[q + 4:q + 4 + n].decode('utf-8', 'replace'))
        elif op == 0x04:  # Channel
            cid, sid = struct.unpack_from('<HH', body, 0)
            topic, _ = _mcap_str(body, 4)
            name, text = schemas.get(sid, ('', ''))
            rec.connections[cid] = RawConnection(topic, _ros2_type(name), text, ros1=False)
        elif op == 0x05:  # Message
            cid, _, log_time = struct.unpack_from('<HIQ', body, 0)
            yield cid, log_time, body[22:]
        elif op == 0x06:  # Chunk
            q = 28
            comp, q = _mcap_str(body, q)
            (n,) = struct.unpack_from('<Q', body, q)
            yield from _mcap_inner(_decompress_partial(comp or 'none', body[q + 8:q + 8 + n]), rec,
                                   schemas)
            if end > len(buf):
                return
        elif op == 0x02:  # Footer
            rec.complete = True
            return
        pos = end


def scan_mcap(path: Path, rec: Recovered) -> Iterator[tuple[int, int, bytes]]:
    """Yield (channel id, log time ns, raw CDR) of every complete message in an MCAP file.

    Reads records from the start without the summary section; in a chunk cut short, the
    messages that were written completely before the cut are still returned.
    """
    data = path.read_bytes()
    if not data.startswith(MCAP_MAGIC):
        rec.note = 'not an MCAP file (bad magic)'
        return
    yield from _mcap_inner(data[len(MCAP_MAGIC):], rec, {})
    total = len(data)
    rec.note = ('file complete but its index was unreadable' if rec.complete
                else f'cut short at {total} bytes, no summary section')


def _fields(header: bytes) -> dict[str, bytes]:
    out = {}
    pos = 0
    while pos + 4 <= len(header):
        (n,) = struct.unpack_from('<I', header, pos)
        pos += 4
        item = header[pos:pos + n]
        pos += n
        key, _, value = item.partition(b'=')
        out[key.decode()] = value
    return out


def _records(buf: bytes) -> Iterator[tuple[dict[str, bytes], bytes]]:
    """Complete (header, data) records of a ROS1 byte buffer; stops at the first partial one."""
    pos = 0
    while pos + 4 <= len(buf):
        (hlen,) = struct.unpack_from('<I', buf, pos)
        if pos + 4 + hlen + 4 > len(buf):
            return
        header = _fields(buf[pos + 4:pos + 4 + hlen])
        (dlen,) = struct.unpack_from('<I', buf, pos + 4 + hlen)
        start = pos + 8 + hlen
        if start + dlen > len(buf):
            return
        yield header, buf[start:start + dlen]
        pos = start + dlen


def _decompress_partial(kind: str, data: bytes) -> bytes:
    if kind == 'none':
        return data
    if kind == 'bz2':
        dec = bz2.BZ2Decompressor()
        try:
            return dec.decompress(data)
        except (OSError, EOFError, ValueError):
            return b''
    if kind == 'zstd':
        import zstandard

        try:
            return zstandard.ZstdDecompressor().decompressobj().decompress(data)
        except zstandard.ZstdError:
            return b''
    if kind == 'lz4':
        import lz4.frame

        dec = lz4.frame.LZ4FrameDecompressor()
        try:
            return dec.decompress(data)
        except RuntimeError:
            return b''
    return b''


def scan_ros1(path: Path, rec: Recovered) -> Iterator[tuple[int, int, bytes]]:
    """Yield (connection id, time ns, raw ROS1 bytes) of every complete message of a ROS1 bag."""
    data = path.read_bytes() if path.stat().st_size < (1 << 31) else None
    if data is None:
        msg = f'{path}: over 2 GiB; split it with rosbag filter before recovery'
        raise OSError(msg)
    if not data.startswith(ROS1_MAGIC):
        rec.note = 'not a ROS1 bag (bad magic)'
        return
    total = len(data)
    seen_any = False

    def handle(header: dict[str, bytes], body: bytes) -> Iterator[tuple[int, int, bytes]]:
        op = header.get('op', b'\x00')[0]
        if op == 0x07:
            conn = struct.unpack('<I', header['conn'])[0]
            f = _fields(body)
            rec.connections[conn] = RawConnection(
                header.get('topic', b'').decode(), _ros2_type(f.get('type', b'').decode()),
                f.get('message_definition', b'').decode('utf-8', 'replace'), ros1=True)
        elif op == 0x02:
            conn = struct.unpack('<I', header['conn'])[0]
            sec, nsec = struct.unpack('<II', header['time'])
            yield conn, sec * 1_000_000_000 + nsec, body

    pos = len(ROS1_MAGIC)
    while pos + 4 <= total:
        (hlen,) = struct.unpack_from('<I', data, pos)
        if pos + 8 + hlen > total:
            break
        header = _fields(data[pos + 4:pos + 4 + hlen])
        (dlen,) = struct.unpack_from('<I', data, pos + 4 + hlen)
        start = pos + 8 + hlen
        body = data[start:start + dlen]
        op = header.get('op', b'\x00')[0]
        if op == 0x05:
            kind = header.get('compression', b'none').decode()
            inner = _decompress_partial(kind, body)
            for h, b in _records(inner):
                for item in handle(h, b):
                    seen_any = True
                    yield item
        else:
            yield from handle(header, body)
        if start + dlen > total:
            break
        pos = start + dlen
    else:
        rec.complete = True
    rec.note = ('file complete but its index was unreadable' if rec.complete and seen_any
                else f'cut short at {total} bytes, no index')
