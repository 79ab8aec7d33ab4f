"""Reading recordings that were cut off mid-write or damaged in the middle.

An MCAP file without its summary section is read record by record from the start; a ROS1
bag without its index is scanned chunk by chunk. Every complete message up to the cut is
returned, with a note of what was lost.

A damaged record or chunk in the middle (a bad sector, a torn copy) is skipped and counted:
an MCAP chunk whose CRC does not match, that does not decompress, or whose header does not
add up, and a record whose header is not a valid record, are passed over, and reading
resumes at the next record that parses (and whose successor parses too). MCAP schemas and
channels are also taken from the summary section and ROS1 connections from the index, so a
lost chunk does not orphan the topics defined in it. :func:`check` runs the same scan
without keeping messages, to tell whether a file needs it.
"""

from __future__ import annotations

import bz2
import mmap
import struct
import zlib
from collections.abc import Generator, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROS1_MAGIC = b'#ROSBAG V2.0\n'
MCAP_MAGIC = b'\x89MCAP0\r\n'

_MCAP_TOP = frozenset(range(0x01, 0x10))
_MCAP_INNER = frozenset((0x03, 0x04, 0x05))
_ROS1_OPS = frozenset((0x02, 0x03, 0x04, 0x05, 0x06, 0x07))
_MAX_DAMAGE_NOTES = 3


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
    bad_chunks: int = 0
    bad_records: int = 0
    damage: list[str] = field(default_factory=list)
    expected: int | None = None  # messages the file's summary or index says it holds

    @property
    def damaged(self) -> bool:
        """Whether a chunk or record in the middle had to be skipped."""
        return bool(self.bad_chunks or self.bad_records)

    def hurt(self, what: str, chunk: bool) -> None:
        """Count a skipped chunk or record and keep the first few descriptions."""
        if chunk:
            self.bad_chunks += 1
        else:
            self.bad_records += 1
        if len(self.damage) < _MAX_DAMAGE_NOTES:
            self.damage.append(what)

    def damage_note(self) -> str:
        """'2 damaged chunks and 1 damaged record skipped (chunk at byte ...: CRC mismatch)'."""
        parts = []
        if self.bad_chunks:
            parts.append(f'{self.bad_chunks} damaged chunk{"s" * (self.bad_chunks != 1)}')
        if self.bad_records:
            parts.append(f'{self.bad_records} damaged record{"s" * (self.bad_records != 1)}')
        return f'{" and ".join(parts)} skipped ({"; ".join(self.damage)})' if parts else ''


def _ros2_type(name: str) -> str:
    parts = name.split('/')
    return f'{parts[0]}/msg/{parts[-1]}' if len(parts) == 2 else name


def _map(path: Path) -> Any:
    """The file's bytes, memory-mapped (read lazily, nothing copied)."""
    with Path(path).open('rb') as fh:
        if fh.seek(0, 2) == 0:
            return b''
        return mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)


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


def _decompress_full(kind: str, data: bytes | memoryview, size: int) -> bytes | None:
    """A complete chunk's records; None when they do not decompress to ``size`` bytes."""
    try:
        if kind in ('', 'none'):
            out = bytes(data)
        elif kind == 'zstd':
            import zstandard

            out = zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=size)
        elif kind == 'lz4':
            import lz4.frame

            out = lz4.frame.decompress(bytes(data))
        elif kind == 'bz2':
            out = bz2.decompress(bytes(data))
        else:
            return None
    except Exception:  # noqa: BLE001 - every decompressor failure means a damaged chunk
        return None
    return out if size < 0 or len(out) == size else None


# ---------------------------------------------------------------------- MCAP

def _mcap_str(buf: Any, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from('<I', buf, pos)
    return bytes(buf[pos + 4:pos + 4 + n]).decode('utf-8', 'replace'), pos + 4 + n


def _mcap_fits(buf: Any, op: int, s: int, e: int, rec: Recovered) -> bool:
    """Whether the body buf[s:e] is a well-formed record of this opcode."""
    n = e - s
    try:
        if op == 0x05:
            return n >= 22 and struct.unpack_from('<H', buf, s)[0] in rec.connections
        if op == 0x06:
            if n < 40:
                return False
            (clen,) = struct.unpack_from('<I', buf, s + 28)
            if clen > 8 or 40 + clen > n:
                return False
            comp = bytes(buf[s + 32:s + 32 + clen])
            (rlen,) = struct.unpack_from('<Q', buf, s + 32 + clen)
            return comp in (b'', b'zstd', b'lz4') and 40 + clen + rlen == n
        if op == 0x04:
            (tlen,) = struct.unpack_from('<I', buf, s + 4)
            return n >= 12 and 8 + tlen <= n
        if op == 0x03:
            (nlen,) = struct.unpack_from('<I', buf, s + 2)
            return n >= 14 and 6 + nlen <= n
        if op == 0x07:
            (rlen,) = struct.unpack_from('<I', buf, s + 2)
            return n == 6 + rlen and rlen % 16 == 0
        if op == 0x0F:
            return n == 4
        if op == 0x02:
            return n == 20
        return op in _MCAP_TOP
    except struct.error:
        return False


def _mcap_resync(buf: Any, pos: int, stop: int, ops: frozenset[int], rec: Recovered,
                 strict: tuple[int, ...]) -> int | None:
    """The next position after pos where a strictly checked record (and the one after it)
    parses; None when there is none before stop."""
    nxt = {op: buf.find(bytes((op,)), pos, stop) for op in strict}
    while True:
        live = [p for p in nxt.values() if p >= 0]
        if not live:
            return None
        p = min(live)
        op = buf[p]
        if p + 9 <= stop:
            (length,) = struct.unpack_from('<Q', buf, p + 1)
            end = p + 9 + length
            if end <= stop and _mcap_fits(buf, op, p + 9, end, rec):
                if end == stop:
                    return p
                if end + 9 <= stop and buf[end] in ops:
                    (l2,) = struct.unpack_from('<Q', buf, end + 1)
                    if end + 9 + l2 <= stop and _mcap_fits(buf, buf[end], end + 9, end + 9 + l2,
                                                           rec):
                        return p
        nxt[op] = buf.find(bytes((op,)), p + 1, stop)


def _mcap_meta(buf: Any, op: int, s: int, rec: Recovered,
               schemas: dict[int, tuple[str, str]]) -> None:
    """Take a Schema or Channel record into the scan's tables."""
    if op == 0x03:
        (sid,) = struct.unpack_from('<H', buf, s)
        name, q = _mcap_str(buf, s + 2)
        _, q = _mcap_str(buf, q)
        (n,) = struct.unpack_from('<I', buf, q)
        schemas[sid] = (name, bytes(buf[q + 4:q + 4 + n]).decode('utf-8', 'replace'))
    elif op == 0x04:
        cid, sid = struct.unpack_from('<HH', buf, s)
        topic, _ = _mcap_str(buf, s + 4)
        if cid not in rec.connections or sid in schemas:
            name, text = schemas.get(sid, ('', ''))
            rec.connections[cid] = RawConnection(topic, _ros2_type(name), text, ros1=False)


def _mcap_summary(buf: Any, rec: Recovered, schemas: dict[int, tuple[str, str]]) -> int | None:
    """Schemas and channels of the summary section; returns where the data section ends
    (None when the file has no intact footer, i.e. it was cut off)."""
    n = len(buf)
    fpos = n - 8 - 29
    if fpos < 8 or bytes(buf[n - 8:n]) != MCAP_MAGIC or buf[fpos] != 0x02:
        return None
    (summary_start,) = struct.unpack_from('<Q', buf, fpos + 9)
    if not 8 <= summary_start < fpos:
        return fpos
    pos = summary_start
    try:
        while pos + 9 <= fpos:
            op = buf[pos]
            (length,) = struct.unpack_from('<Q', buf, pos + 1)
            end = pos + 9 + length
            if end > fpos or op not in _MCAP_TOP:
                break
            if op in (0x03, 0x04):
                _mcap_meta(buf, op, pos + 9, rec, schemas)
            elif op == 0x0B and length >= 8:  # Statistics: message_count first
                rec.expected = struct.unpack_from('<Q', buf, pos + 9)[0]
            pos = end
    except (struct.error, IndexError):
        pass
    return summary_start


def _mcap_records(buf: Any, start: int, stop: int, ops: frozenset[int], rec: Recovered,
                  closed: bool, where: str, base: int = 0) -> Iterator[tuple[int, int, int, bool]]:
    """(opcode, body start, body end, partial) of the records of buf[start:stop].

    Damage is reported at its byte offset from ``base`` (a chunk's records read in place).

    A record that does not parse is counted and skipped up to the next one that does. In an
    open-ended run (a cut-off file's data section) a record running past the end is the cut:
    the scan stops there, yielding a cut-short chunk as partial.
    """
    # where to look for the next record: chunks and their indexes at the top level (and
    # messages, for files written without chunks), messages and their definitions in a chunk
    strict = (0x06, 0x07, 0x0F, 0x05, 0x04, 0x03) if 0x06 in ops else (0x05, 0x04, 0x03)
    pos = start
    while pos + 9 <= stop:
        op = buf[pos]
        (length,) = struct.unpack_from('<Q', buf, pos + 1)
        end = pos + 9 + length
        if op in ops and end <= stop and _mcap_fits(buf, op, pos + 9, end, rec):
            yield op, pos + 9, end, False
            pos = end
            continue
        if not closed and op in ops and end > stop:
            if op == 0x06 and stop - pos - 9 > 40:
                yield op, pos + 9, stop, True
            return
        nxt = _mcap_resync(buf, pos + 1, stop, ops, rec, strict)
        lost = (nxt if nxt is not None else stop) - pos
        rec.hurt(f'{where} record at byte {pos - base}: not a valid record, {lost} bytes '
                 'skipped', chunk=False)
        if nxt is None:
            return
        pos = nxt


def _mcap_chunk(buf: Any, s: int, e: int, partial: bool, rec: Recovered
                ) -> tuple[Any, int, int] | None:
    """(buffer, start, end) of a chunk's records, CRC-checked where the file has CRCs; None
    when damaged. An uncompressed chunk's records are read where they lie in ``buf``."""
    _, _, usize, crc = struct.unpack_from('<QQQI', buf, s)
    comp, q = _mcap_str(buf, s + 28)
    q += 8
    data = buf[q:e] if partial else memoryview(buf)[q:e]
    if partial:
        out = _decompress_partial(comp or 'none', bytes(data))
        return out, 0, len(out)
    if comp in ('', 'none'):
        if len(data) != usize and usize >= 0:
            rec.hurt(f'chunk at byte {s - 9}: does not decompress ({comp or "none"})', chunk=True)
            return None
        if crc and zlib.crc32(data) != crc:
            rec.hurt(f'chunk at byte {s - 9}: CRC mismatch', chunk=True)
            return None
        return buf, q, e
    out = _decompress_full(comp, data, usize)
    if out is None:
        rec.hurt(f'chunk at byte {s - 9}: does not decompress ({comp or "none"})', chunk=True)
        return None
    if crc and zlib.crc32(out) != crc:
        rec.hurt(f'chunk at byte {s - 9}: CRC mismatch', chunk=True)
        return None
    return out, 0, len(out)


def scan_mcap(path: Path, rec: Recovered, keep: bool = True) -> Iterator[tuple[int, int, bytes]]:
    """Yield (channel id, log time ns, raw CDR) of every complete message in an MCAP file.

    Reads records from the start without relying on the summary section (whose schemas and
    channels are used when it is intact); in a chunk cut short, the messages that were written
    completely before the cut are still returned; damaged chunks and records are skipped and
    counted in ``rec``. With ``keep`` False the message bytes are not copied (``b''``).
    """
    for cid, log_time, data, _ in _scan_mcap(path, rec, 'bytes' if keep else 'none'):
        yield cid, log_time, data


def index_mcap(path: Path) -> tuple[Recovered, list[tuple[int, int, memoryview, int]] | None]:
    """One pass over an MCAP file: what :func:`check` finds, and where every message lies.

    The list holds (channel id, log time ns, the message's bytes as a view of the mapped
    file, its chunk's byte offset) in file order; it is None when the file has a compressed
    chunk (its messages would have to be held decompressed) or messages outside chunks.
    Nothing is copied: the views keep the mapping open until they are dropped.
    """
    rec = Recovered(Path(path))
    items: list[tuple[int, int, Any, int]] | None = []
    for item in _scan_mcap(Path(path), rec, 'view'):
        if items is not None:
            if item[2] is None:
                items = None
            else:
                items.append(item)
    return rec, items


_RECORD = struct.Struct('<BQ')


def _plain_messages(buf: Any, pos: int, stop: int, rec: Recovered, view: memoryview, at: int
                    ) -> Generator[tuple[int, int, Any, int], None, int]:
    """The run of well-formed message records of known channels from ``pos`` in a chunk
    read in place, as views; returns where the first other record starts (the general
    scan goes on from there, as it would have reached it)."""
    conns = rec.connections
    head, message = _RECORD.unpack_from, struct.Struct('<HIQ').unpack_from
    while pos + 9 <= stop:
        op, length = head(buf, pos)
        end = pos + 9 + length
        if op != 0x05 or end > stop or length < 22:
            return pos
        cid, _, log_time = message(buf, pos + 9)
        if cid not in conns:
            return pos
        yield cid, log_time, view[pos + 31:end], at
        pos = end
    return pos


def _scan_mcap(path: Path, rec: Recovered, keep: str) -> Iterator[tuple[int, int, Any, int]]:
    """(channel id, log time, data, chunk offset or -1) of every complete message.

    ``keep``: 'bytes' copies each message, 'none' gives b'', 'view' a memoryview of the mapped
    file for messages of uncompressed chunks and None for the others.
    """
    buf = _map(path)
    if bytes(buf[:8]) != MCAP_MAGIC:
        rec.note = 'not an MCAP file (bad magic)'
        return
    view = memoryview(buf) if keep == 'view' else None
    schemas: dict[int, tuple[str, str]] = {}
    data_end = _mcap_summary(buf, rec, schemas)
    closed = data_end is not None
    stop = data_end if closed else len(buf)
    unpack = struct.Struct('<HIQ').unpack_from
    for op, s, e, partial in _mcap_records(buf, 8, stop, _MCAP_TOP, rec, closed, 'data'):
        if op in (0x03, 0x04):
            _mcap_meta(buf, op, s, rec, schemas)
        elif op == 0x05:
            cid, _, log_time = unpack(buf, s)
            data = (bytes(buf[s + 22:e]) if keep == 'bytes' else b'' if keep == 'none'
                    else None)
            yield cid, log_time, data, -1
        elif op == 0x06:
            got = _mcap_chunk(buf, s, e, partial, rec)
            if got is None:
                continue
            inner, i0, i1 = got
            where = f'chunk at byte {s - 9}:'
            in_file = inner is buf
            a0 = i0
            if in_file and view is not None and not partial:
                a0 = yield from _plain_messages(buf, i0, i1, rec, view, s - 9)
            for iop, a, b, _ in _mcap_records(inner, a0, i1, _MCAP_INNER, rec, not partial,
                                              where, base=i0):
                if iop in (0x03, 0x04):
                    _mcap_meta(inner, iop, a, rec, schemas)
                else:
                    cid, _, log_time = unpack(inner, a)
                    if keep == 'bytes':
                        data = bytes(inner[a + 22:b])
                    elif keep == 'none':
                        data = b''
                    else:
                        data = view[a + 22:b] if in_file and view is not None else None
                    yield cid, log_time, data, s - 9
        elif op == 0x0F:
            break
    rec.complete = closed
    if closed:
        rec.note = ('damaged in the middle' if rec.damaged
                    else 'file complete but its index was unreadable')
    else:
        rec.note = f'cut short at {len(buf)} bytes, no summary section'


# ---------------------------------------------------------------------- ROS1

def _fields(header: bytes) -> dict[str, bytes]:
    out = {}
    pos = 0
    while pos + 4 <= len(header):
        (n,) = struct.unpack_from('<I', header, pos)
        pos += 4
        item = header[pos:pos + n]
        pos += n
        key, _, value = item.partition(b'=')
        out[key.decode('utf-8', 'replace')] = value
    return out


def _ros1_at(buf: Any, pos: int, stop: int, rec: Recovered
             ) -> tuple[dict[str, bytes], int, int] | str | None:
    """(header, data start, data end) of a well-formed ROS1 record at pos; 'cut' when it
    runs past stop; None when the bytes there are not a record."""
    if pos + 4 > stop:
        return 'cut'
    (hlen,) = struct.unpack_from('<I', buf, pos)
    if not 6 <= hlen <= 1 << 16:
        return None
    if pos + 8 + hlen > stop:
        return 'cut'
    raw = bytes(buf[pos + 4:pos + 4 + hlen])
    q, fields = 0, {}
    while q < hlen:
        if q + 4 > hlen:
            return None
        (n,) = struct.unpack_from('<I', raw, q)
        item = raw[q + 4:q + 4 + n]
        if n == 0 or q + 4 + n > hlen or b'=' not in item:
            return None
        key, _, value = item.partition(b'=')
        fields[key.decode('latin-1')] = value
        q += 4 + n
    op = fields.get('op', b'')
    if len(op) != 1 or op[0] not in _ROS1_OPS:
        return None
    if op[0] in (0x02, 0x07) and len(fields.get('conn', b'')) != 4:
        return None
    if op[0] == 0x02 and len(fields.get('time', b'')) != 8:
        return None
    (dlen,) = struct.unpack_from('<I', buf, pos + 4 + hlen)
    start = pos + 8 + hlen
    if start + dlen > stop:
        return 'cut'
    return fields, start, start + dlen


def _ros1_resync(buf: Any, pos: int, stop: int, rec: Recovered) -> int | None:
    """The next record start after pos: found by its ``op=`` field, the header start tried at
    every offset a first field could take, confirmed by the record after it."""
    hit = buf.find(b'op=', pos + 8, stop)
    while hit >= 0:
        for p in range(max(pos, hit - 8 - 64), hit - 7):
            got = _ros1_at(buf, p, stop, rec)
            if isinstance(got, tuple):
                end = got[2]
                after = _ros1_at(buf, end, stop, rec) if end < stop else 'end'
                if after is not None:
                    return p
        hit = buf.find(b'op=', hit + 1, stop)
    return None


def _ros1_records(buf: Any, start: int, stop: int, rec: Recovered, closed: bool, where: str
                  ) -> Iterator[tuple[dict[str, bytes], int, int, bool]]:
    """(header, data start, data end, partial) of the ROS1 records in buf[start:stop].

    Damaged records are counted and skipped; in an open-ended run the first record running
    past the end is the cut (a cut-short chunk is yielded as partial).
    """
    pos = start
    while pos + 4 <= stop:
        got = _ros1_at(buf, pos, stop, rec)
        if isinstance(got, tuple):
            yield got[0], got[1], got[2], False
            pos = got[2]
            continue
        if got == 'cut' and not closed:
            (hlen,) = struct.unpack_from('<I', buf, pos)
            if pos + 8 + hlen <= stop:
                header = _fields(bytes(buf[pos + 4:pos + 4 + hlen]))
                if header.get('op', b'\x00')[:1] == b'\x05':
                    yield header, pos + 8 + hlen, stop, True
            return
        nxt = _ros1_resync(buf, pos + 1, stop, rec)
        lost = (nxt if nxt is not None else stop) - pos
        rec.hurt(f'{where}record at byte {pos}: not a valid record, {lost} bytes skipped',
                 chunk=False)
        if nxt is None:
            return
        pos = nxt


def _ros1_connection(header: dict[str, bytes], body: bytes, rec: Recovered) -> None:
    conn = struct.unpack('<I', header['conn'])[0]
    f = _fields(body)
    rec.connections.setdefault(conn, RawConnection(
        header.get('topic', b'').decode('utf-8', 'replace'),
        _ros2_type(f.get('type', b'').decode('utf-8', 'replace')),
        f.get('message_definition', b'').decode('utf-8', 'replace'), ros1=True))


def scan_ros1(path: Path, rec: Recovered, keep: bool = True) -> Iterator[tuple[int, int, bytes]]:
    """Yield (connection id, time ns, raw ROS1 bytes) of every complete message of a ROS1 bag.

    Connections come from the index when it is intact; damaged chunks (that do not
    decompress) and records are skipped and counted in ``rec``.
    """
    buf = _map(path)
    if bytes(buf[:len(ROS1_MAGIC)]) != ROS1_MAGIC:
        rec.note = 'not a ROS1 bag (bad magic)'
        return
    total = len(buf)
    pos = len(ROS1_MAGIC)
    stop, closed = total, False
    first = _ros1_at(buf, pos, total, rec)
    if isinstance(first, tuple) and first[0].get('op') == b'\x03':
        index_pos = struct.unpack('<Q', first[0].get('index_pos', b'\0' * 8)[:8].ljust(8, b'\0'))[0]
        if first[2] <= index_pos < total:
            stop, closed = index_pos, True
            probe = Recovered(path)
            counted = 0
            for header, s, e, _ in _ros1_records(buf, index_pos, total, probe, True, 'index '):
                if header['op'] == b'\x07':
                    _ros1_connection(header, bytes(buf[s:e]), rec)
                elif header['op'] == b'\x06':  # chunk info: (connection, count) pairs
                    pairs = bytes(buf[s:e])
                    counted += sum(struct.unpack_from('<I', pairs, q + 4)[0]
                                   for q in range(0, len(pairs) - 7, 8))
            rec.expected = counted if not probe.damaged else None
        pos = first[2]
    seen_any = False

    def handle(header: dict[str, bytes], body: Any, s: int, e: int
               ) -> Iterator[tuple[int, int, bytes]]:
        op = header['op'][0]
        if op == 0x07:
            _ros1_connection(header, bytes(body[s:e]), rec)
        elif op == 0x02:
            conn = struct.unpack('<I', header['conn'])[0]
            if conn not in rec.connections:
                rec.hurt(f'message at byte {s} names unknown connection {conn}', chunk=False)
                return
            sec, nsec = struct.unpack('<II', header['time'])
            yield conn, sec * 1_000_000_000 + nsec, bytes(body[s:e]) if keep else b''

    for header, s, e, partial in _ros1_records(buf, pos, stop, rec, closed, ''):
        op = header['op'][0]
        if op == 0x05:
            kind = header.get('compression', b'none').decode('utf-8', 'replace')
            if partial:
                inner = _decompress_partial(kind, bytes(buf[s:e]))
            else:
                size = struct.unpack('<I', header['size'])[0] if len(header.get(
                    'size', b'')) == 4 else -1
                inner = _decompress_full(kind, memoryview(buf)[s:e], size)
                if inner is None:
                    rec.hurt(f'chunk at byte {s}: does not decompress ({kind})', chunk=True)
                    continue
            for h, a, b, _ in _ros1_records(inner, 0, len(inner), rec, not partial,
                                            f'chunk at byte {s}: '):
                for item in handle(h, inner, a, b):
                    seen_any = True
                    yield item
        else:
            for item in handle(header, buf, s, e):
                seen_any = True
                yield item
    rec.complete = closed
    if closed:
        rec.note = ('damaged in the middle' if rec.damaged else
                    'file complete but its index was unreadable' if seen_any else
                    'file complete but no message could be read')
    else:
        rec.note = f'cut short at {total} bytes, no index'


def check(path: Path) -> Recovered:
    """Scan a .mcap or ROS1 .bag file for damage without keeping any message."""
    rec = Recovered(Path(path))
    scan = scan_ros1 if Path(path).suffix == '.bag' else scan_mcap
    for _ in scan(Path(path), rec, keep=False):
        pass
    return rec
