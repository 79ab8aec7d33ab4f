"""A streaming MCAP writer (https://mcap.dev/spec) for the export: uncompressed chunks with
their message indexes, and a summary (schemas, channels, statistics, chunk indexes) that
indexed readers seek to.

A message is a list of pieces: bytes, or a :class:`FileRange` of an input file, which is
copied into the output by the kernel (``os.copy_file_range``) without passing through
Python, so an image or a sweep stored in the dataset costs one page-cache copy, as with
``cp``. CRCs are written as 0 (the spec's "not computed").
"""

from __future__ import annotations

import os
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from fsai_tools.errors import FsaiError

MAGIC = b'\x89MCAP0\r\n'
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS = 0x06, 0x07, 0x08, 0x0B
OP_SUMMARY_OFFSET, OP_DATA_END = 0x0E, 0x0F
CHUNK_SIZE = 4 << 20
_REC = struct.Struct('<BQ')                        # opcode, record length
_MSG = struct.Struct('<BQHIQQ')                    # message: header and its fixed fields
_CHUNK = struct.Struct('<BQQQQII')                 # chunk up to compression '' (length 0)
_U64 = struct.Struct('<Q')


class InputChanged(FsaiError):
    """A file being copied into the MCAP was removed or cut while it was written."""


@dataclass(frozen=True)
class FileRange:
    """``length`` bytes of ``path`` from ``offset``: a piece copied from an input file."""

    path: Path
    offset: int
    length: int


Piece = bytes | FileRange


def _string(s: str) -> bytes:
    b = s.encode()
    return struct.pack('<I', len(b)) + b


def _record(op: int, body: bytes) -> bytes:
    return _REC.pack(op, len(body)) + body


class McapWriter:
    """Write an MCAP file: :meth:`schema`, :meth:`channel`, :meth:`message`, :meth:`close`."""

    def __init__(self, path: Path, profile: str = '', library: str = 'fsai-tools',
                 chunk_size: int = CHUNK_SIZE) -> None:
        self.path = Path(path)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0
        self._buf = bytearray()
        self._chunk_size = chunk_size
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self._chunk_indexes: list[bytes] = []
        self._counts: dict[int, int] = {}
        self._t_min, self._t_max = 2**64 - 1, 0
        self._chunk: tuple[int, int] | None = None   # (file offset, records start)
        self._index: dict[int, list[int]] = {}        # channel -> log time, offset pairs
        self._c_min, self._c_max = 2**64 - 1, 0
        self._write(MAGIC + _record(OP_HEADER, _string(profile) + _string(library)))

    # -- low level ---------------------------------------------------------------------------

    def _write(self, data: bytes | bytearray | memoryview) -> None:
        self._buf += data
        self._pos += len(data)
        if len(self._buf) >= 1 << 20:
            self._flush()

    def _flush(self) -> None:
        done, n = 0, len(self._buf)
        while done < n:
            with memoryview(self._buf) as view:
                done += os.write(self._fd, view[done:])
        self._buf.clear()

    def _copy(self, piece: FileRange) -> None:
        self._flush()
        try:
            with open(piece.path, 'rb') as fh:
                src, off, left = fh.fileno(), piece.offset, piece.length
                while left:
                    try:
                        n = os.copy_file_range(src, self._fd, left, off)
                    except OSError:     # another file system: through a buffer
                        n = 0
                    if n == 0:
                        data = os.pread(src, min(left, 1 << 24), off)
                        if not data:
                            raise OSError(f'{left} bytes short')
                        self._write(data)
                        self._flush()
                        n = len(data)
                    else:
                        self._pos += n
                    off += n
                    left -= n
        except OSError as err:
            why = err.strerror or str(err)
            raise InputChanged(f'{piece.path}: cannot be copied into the MCAP ({why}); was it '
                               'changed or removed while the export ran? Export again') from None

    # -- records -----------------------------------------------------------------------------

    def schema(self, name: str, encoding: str, data: bytes) -> int:
        """A schema record; its id (from 1)."""
        sid = len(self._schemas) + 1
        rec = _record(OP_SCHEMA, struct.pack('<H', sid) + _string(name) + _string(encoding)
                      + struct.pack('<I', len(data)) + data)
        self._schemas.append(rec)
        self._start_chunk()
        self._write(rec)
        return sid

    def channel(self, topic: str, schema_id: int, encoding: str) -> int:
        """A channel record; its id (from 0)."""
        cid = len(self._channels)
        rec = _record(OP_CHANNEL, struct.pack('<HH', cid, schema_id) + _string(topic)
                      + _string(encoding) + struct.pack('<I', 0))
        self._channels.append(rec)
        self._counts[cid] = 0
        self._start_chunk()
        self._write(rec)
        return cid

    def message(self, channel: int, log_time: int, pieces: Sequence[Piece]) -> None:
        """A message of ``channel`` at ``log_time`` (ns, also its publish time)."""
        if self._chunk is None:
            self._start_chunk()
        assert self._chunk is not None
        seq = self._counts[channel]
        index = self._index.get(channel)
        if index is None:
            index = self._index[channel] = []
        index += (log_time, self._pos - self._chunk[1])
        if len(pieces) == 1 and isinstance(pieces[0], bytes):     # most messages: no copy
            data = pieces[0]
            self._buf += _MSG.pack(OP_MESSAGE, 22 + len(data), channel, seq, log_time,
                                   log_time)
            self._buf += data
            self._pos += 31 + len(data)
            if len(self._buf) >= 1 << 20:
                self._flush()
        else:
            size = sum(len(p) if isinstance(p, bytes) else p.length for p in pieces)
            self._write(_MSG.pack(OP_MESSAGE, 22 + size, channel, seq, log_time, log_time))
            for p in pieces:
                if isinstance(p, bytes):
                    self._write(p)
                else:
                    self._copy(p)
        self._counts[channel] = seq + 1
        if log_time < self._c_min:
            self._c_min = log_time
        if log_time > self._c_max:
            self._c_max = log_time
        if self._pos - self._chunk[1] >= self._chunk_size:
            self._end_chunk()

    def _start_chunk(self) -> None:
        if self._chunk is None:
            self._chunk = (self._pos, self._pos + _CHUNK.size + 8)
            self._write(bytes(_CHUNK.size + 8))        # filled in by _end_chunk

    def _end_chunk(self) -> None:
        if self._chunk is None:
            return
        start, rec_start = self._chunk
        n = self._pos - rec_start
        if not self._index:
            self._c_min = self._c_max = 0
        head = _CHUNK.pack(OP_CHUNK, _CHUNK.size + 8 - 9 + n, self._c_min, self._c_max, n, 0, 0)
        self._flush()
        os.pwrite(self._fd, head + _U64.pack(n), start)
        chunk_len = self._pos - start
        offsets = []
        index_start = self._pos
        for cid, pairs in self._index.items():
            offsets.append(struct.pack('<HQ', cid, self._pos))
            arr = struct.pack(f'<{len(pairs)}Q', *pairs)
            self._write(_record(OP_MESSAGE_INDEX, struct.pack('<HI', cid, len(arr)) + arr))
        off_map = b''.join(offsets)
        self._chunk_indexes.append(_record(OP_CHUNK_INDEX, struct.pack(
            '<QQQQI', self._c_min, self._c_max, start, chunk_len, len(off_map)) + off_map
            + struct.pack('<Q', self._pos - index_start) + _string('')
            + struct.pack('<QQ', n, n)))
        if self._index:
            self._t_min, self._t_max = min(self._t_min, self._c_min), max(self._t_max, self._c_max)
        self._chunk, self._index = None, {}
        self._c_min, self._c_max = 2**64 - 1, 0

    def close(self) -> None:
        """The last chunk, the data end, the summary and the footer; the file is complete."""
        try:
            self._end_chunk()
            self._write(_record(OP_DATA_END, struct.pack('<I', 0)))
            summary_start = self._pos
            groups = []
            counts = b''.join(struct.pack('<HQ', c, n) for c, n in self._counts.items())
            total = sum(self._counts.values())
            stats = _record(OP_STATISTICS, struct.pack(
                '<QHIIII', total, len(self._schemas), len(self._channels), 0, 0,
                len(self._chunk_indexes)) + struct.pack(
                '<QQ', self._t_min if total else 0, self._t_max if total else 0)
                + struct.pack('<I', len(counts)) + counts)
            for op, recs in ((OP_SCHEMA, self._schemas), (OP_CHANNEL, self._channels),
                             (OP_STATISTICS, [stats]), (OP_CHUNK_INDEX, self._chunk_indexes)):
                if recs:
                    body = b''.join(recs)
                    groups.append(struct.pack('<BQQ', op, self._pos, len(body)))
                    self._write(body)
            offset_start = self._pos
            for g in groups:
                self._write(_record(OP_SUMMARY_OFFSET, g))
            self._write(_record(OP_FOOTER, struct.pack('<QQI', summary_start, offset_start, 0))
                        + MAGIC)
            self._flush()
        finally:
            os.close(self._fd)
