"""Opening recordings: ROS1 ``.bag``, rosbag2 folders, bare ``.db3`` and ``.mcap`` files.

:class:`BagSource` reads any mix of them as one time-ordered stream of deserialized
messages. Recordings cut off mid-write are recovered (see :mod:`recovery`).
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag1 import ReaderError as Ros1ReaderError
from rosbags.rosbag2 import ReaderError as Ros2ReaderError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from fsai_tools.datasets import recovery
from fsai_tools.datasets.msgtypes import typestore
from fsai_tools.errors import FsaiError


class BagError(FsaiError):
    """A recording cannot be read."""


@dataclass
class TopicInfo:
    """A topic found in the recordings."""

    name: str
    msgtype: str
    count: int


@dataclass(slots=True)
class Message:
    """One deserialized message."""

    topic: str
    msgtype: str
    t_ns: int
    msg: Any


@dataclass
class SourceStats:
    """What reading cost: bad messages skipped, recoveries done."""

    bad_messages: int = 0
    bad_examples: list[str] = field(default_factory=list)
    recovered: list[str] = field(default_factory=list)
    damaged_chunks: int = 0
    damaged_records: int = 0
    lost_messages: int = 0


def normalize_type(msgtype: str) -> str:
    """'pkg/Type' (as some MCAP writers name schemas) to rosbags' 'pkg/msg/Type'."""
    parts = msgtype.split('/')
    return f'{parts[0]}/msg/{parts[1]}' if len(parts) == 2 else msgtype


def _is_ros1(path: Path) -> bool:
    return path.suffix == '.bag'


def _storage_files(path: Path) -> list[Path]:
    if path.is_dir():
        return sorted([*path.glob('*.mcap'), *path.glob('*.db3')])
    return [path]


class _LazyTypestore:
    """The toolkit's typestore, built only if rosbags asks for it (a bag without message
    definitions): building it costs more than reading a small bag."""

    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1

    def __bool__(self) -> bool:
        return True

    @property
    def fielddefs(self) -> Any:
        """The store's field definitions, as rosbags' AnyReader reads them."""
        return typestore(self.ros1).fielddefs


class _Group:
    """One AnyReader over bags of the same ROS version, or recovery scans of them."""

    def __init__(self, paths: list[Path], ros1: bool, stats: SourceStats) -> None:
        self.paths = paths
        self.ros1 = ros1
        self.stats = stats
        self.reader: AnyReader | None = None
        self.scans: list[recovery.Recovered] = []
        self.topics: dict[str, TopicInfo] = {}
        self._typestores: dict[str, Any] = {}
        self._index: list[tuple[int, int, memoryview, int]] | None = None
        damaged = self._damaged()
        if damaged:
            self._recover(None)
            return
        try:
            self.reader = AnyReader(paths, default_typestore=_LazyTypestore(ros1))
            self.reader.open()
        except Exception as err:  # noqa: BLE001 - any failure to open: try the recovery scan
            self.reader = None
            self._recover(err)
            return
        for conn in self.reader.connections:
            info = self.topics.setdefault(conn.topic, TopicInfo(conn.topic,
                                                                normalize_type(conn.msgtype), 0))
            info.count += conn.msgcount

    def _files(self) -> list[Path]:
        return [f for p in self.paths for f in (_storage_files(p) if not self.ros1 else [p])]

    def _damaged(self) -> list[Path]:
        """Files of the group with a damaged chunk or record in the middle (these are read by
        the recovery scan, which skips and counts the damage, instead of rosbags).

        A rosbag2 folder of one MCAP file is checked by :func:`recovery.index_mcap`, whose
        pass also finds where every message lies: :meth:`raw` then reads them from there
        instead of reading the file a second time through rosbags."""
        files = self._files()
        if (not self.ros1 and len(self.paths) == 1 and self.paths[0].is_dir()
                and len(files) == 1 and files[0].suffix == '.mcap' and files[0].is_file()):
            rec, self._index = recovery.index_mcap(files[0])
            if rec.damaged:
                self._index = None
                return files
            return []
        damaged = [f for f in files if f.suffix in ('.mcap', '.bag') and f.is_file()
                   and recovery.check(f).damaged]
        other = [f for f in self._files() if f.suffix not in ('.mcap', '.bag')]
        if damaged and other:
            msg = (f'{damaged[0]}: damaged in the middle; give it without the .db3 files of '
                   f'{other[0].parent} so the readable messages can be salvaged')
            raise BagError(msg)
        return damaged

    def _recover(self, err: Exception | None) -> None:
        files = self._files()
        for f in files:
            if not f.exists():
                msg = f'{f}: no such file or folder'
                raise BagError(msg)
            rec = recovery.Recovered(f)
            if f.suffix == '.bag':
                scan = recovery.scan_ros1
            elif f.suffix == '.mcap':
                scan = recovery.scan_mcap
            else:
                msg = (f'{f}: cannot be read ({err}); only .mcap and ROS1 .bag files can be '
                       'recovered')
                raise BagError(msg) from None
            # Connections are defined before their messages: one pass to list the topics.
            count: dict[int, int] = {}
            last = 0
            for cid, t_ns, _ in scan(f, rec):
                count[cid] = count.get(cid, 0) + 1
                last = max(last, t_ns)
            if not rec.connections:
                why = f' ({err})' if err is not None else ''
                msg = f'{f}: not a readable bag{why} and no message could be recovered'
                raise BagError(msg) from None
            for cid, conn in rec.connections.items():
                info = self.topics.setdefault(conn.topic, TopicInfo(conn.topic, conn.msgtype, 0))
                info.count += count.get(cid, 0)
            n = sum(count.values())
            self.stats.damaged_chunks += rec.bad_chunks
            self.stats.damaged_records += rec.bad_records
            if rec.complete and rec.damaged:
                lost = ''
                if rec.expected is not None and rec.expected >= n:
                    lost = f', {rec.expected - n} of the {rec.expected} it holds lost'
                    self.stats.lost_messages += rec.expected - n
                self.stats.recovered.append(
                    f'{f}: damaged in the middle: {rec.damage_note()}; {n} messages read before '
                    f'and after the damage (up to t={last / 1e9:.3f} s){lost}')
            elif rec.complete and err is None:
                pass  # an intact file read beside a damaged one of the same recording
            elif rec.complete:
                self.stats.recovered.append(
                    f'{f}: {rec.note}; all {n} messages read by scanning the file')
            else:
                damage = f'; {rec.damage_note()}' if rec.damaged else ''
                self.stats.recovered.append(
                    f'{f}: {rec.note}{damage}; {n} complete messages recovered, the last at '
                    f't={last / 1e9:.3f} s; what was being written after it is lost')
            self.scans.append(rec)

    def _deserializer(self, conn: recovery.RawConnection) -> Any:
        ts = self._typestores.get(conn.topic)
        if ts is None:
            ts = typestore(conn.ros1)
            if conn.msgtype not in ts.types and conn.msgdef:
                ts = get_typestore(Stores.EMPTY)
                ts.register(get_types_from_msg(conn.msgdef, conn.msgtype))
            self._typestores[conn.topic] = ts
        return ts

    def _indexed(self, conns: list[Any]) -> list[tuple[int, Any, memoryview]] | None:
        """The messages of ``conns`` from the pass of :meth:`_damaged`, in the order rosbags
        gives them, or None where rosbags must read the file itself.

        rosbags reads a chunk's messages within the chunk index's time range sorted by
        time, and merges the chunks by (time, chunk offset): a stable sort by time of the
        messages in file order. Its channel-to-topic matching is taken as it is.
        """
        index, self._index = self._index, None
        if index is None or self.reader is None:
            return None
        readers = getattr(self.reader, 'readers', [])
        dir_reader = getattr(readers[0], 'storage', None) if len(readers) == 1 else None
        storages = getattr(dir_reader, 'storages', [])
        meta = getattr(dir_reader, 'metadata', None)
        if len(storages) != 1 or meta is None or meta.compression_mode not in (None, ''):
            return None
        storage = storages[0]
        chunks = {c.chunk_start_offset: c for c in getattr(storage, 'chunks', [])}
        if not chunks or any(c.compression for c in chunks.values()):
            return None
        connmap: dict[int, Any] = {}
        for x in storage.connections:                  # rosbags' DirectoryReader.messages
            conn = next((y for y in conns
                         if y.topic == x.topic and y.msgtype == x.msgtype and y.ext == x.ext
                         and (not x.digest or not y.digest or y.digest == x.digest)), None)
            if conn is not None:
                connmap[x.id] = conn
        keep: dict[int, tuple[int, int] | None] = {}
        out: list[tuple[int, Any, memoryview]] = []
        ordered, last = True, -1
        for cid, t_ns, raw, at in index:
            conn = connmap.get(cid)
            if conn is None:
                continue
            span = keep.get(at, ())
            if span == ():
                c = chunks.get(at)
                span = keep[at] = None if c is None or not any(
                    c.channel_count.get(k, 0) for k in connmap) else (
                    c.message_start_time, c.message_end_time + 1)
            if span is None or not span[0] <= t_ns < span[1]:
                continue
            ordered = ordered and t_ns >= last
            last = t_ns
            out.append((t_ns, conn, raw))
        if not ordered:
            out.sort(key=lambda m: m[0])
        return out

    def raw(self, topics: set[str]) -> Iterator[tuple[int, str, str, Any, Any, bool]]:
        """Yield (t_ns, topic, msgtype, raw, typestore, is_ros1) in time order."""
        if self.reader is not None:
            conns = [c for c in self.reader.connections if c.topic in topics]
            ts = self.reader.typestore
            indexed = self._indexed(conns)
            if indexed is not None:
                for t_ns, conn, raw in indexed:
                    yield t_ns, conn.topic, conn.msgtype, raw, ts, False
                return
            try:
                for conn, t_ns, raw in self.reader.messages(connections=conns):
                    yield t_ns, conn.topic, conn.msgtype, raw, ts, self.ros1
            except (AnyReaderError, Ros1ReaderError, Ros2ReaderError) as err:
                names = ', '.join(str(p) for p in self.paths)
                msg = f'{names}: cannot be read past a damaged part ({err})'
                raise BagError(msg) from None
            return
        streams = []
        for rec in self.scans:
            scan = recovery.scan_ros1 if rec.path.suffix == '.bag' else recovery.scan_mcap
            fresh = recovery.Recovered(rec.path)

            def gen(scan: Any = scan, fresh: recovery.Recovered = fresh) -> Iterator[Any]:
                for cid, t_ns, raw in scan(fresh.path, fresh):
                    conn = fresh.connections[cid]
                    if conn.topic in topics:
                        yield (t_ns, conn.topic, conn.msgtype, raw, self._deserializer(conn),
                               conn.ros1)

            streams.append(gen())
        yield from (streams[0] if len(streams) == 1 else
                    heapq.merge(*streams, key=lambda item: item[0]))


class BagSource:
    """Several recordings read as one time-ordered stream."""

    def __init__(self, paths: Iterable[Path | str], skip_bad: bool = False) -> None:
        self.paths = [Path(p) for p in paths]
        self.skip_bad = skip_bad
        self.stats = SourceStats()
        for p in self.paths:
            if not p.exists():
                msg = f'{p}: no such bag file or folder'
                raise BagError(msg)
            if p.is_dir() and not (p / 'metadata.yaml').exists() and not _storage_files(p):
                msg = f'{p}: a folder without metadata.yaml, .mcap or .db3 files is not a bag'
                raise BagError(msg)
        ros1 = [p for p in self.paths if _is_ros1(p)]
        ros2 = [p for p in self.paths if not _is_ros1(p)]
        self.groups = []
        for paths, is1 in ((ros1, True), (ros2, False)):
            if paths:
                self.groups.append(_Group(paths, is1, self.stats))
        self.topics: dict[str, TopicInfo] = {}
        for g in self.groups:
            for name, info in g.topics.items():
                have = self.topics.get(name)
                if have is None:
                    self.topics[name] = TopicInfo(name, info.msgtype, info.count)
                else:
                    have.count += info.count

    def typestores(self) -> list[Any] | None:
        """The typestore each recording's messages are deserialized with (from their own
        definitions); None where one is read by the recovery scan (a store per topic)."""
        if any(g.reader is None for g in self.groups):
            return None
        return [g.reader.typestore for g in self.groups]

    def close(self) -> None:
        """Close the underlying readers."""
        for g in self.groups:
            if g.reader is not None:
                g.reader.close()

    def __enter__(self) -> BagSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def messages(self, topics: Iterable[str],
                 fast: Mapping[str, Callable[[memoryview], Any]] | None = None
                 ) -> Iterator[Message]:
        """Deserialized messages of the given topics, merged in time order.

        ``fast`` maps a message type to a direct reader of its CDR bytes (see
        :mod:`fsai_tools.datasets.cdr`) whose result is the message's ``msg``; where it returns
        None the message is deserialized by rosbags. A message that fails to deserialize
        raises :class:`BagError`, or with ``skip_bad`` is skipped and counted.
        """
        wanted = set(topics)
        fast = fast or {}
        streams = [g.raw(wanted) for g in self.groups]
        merged = streams[0] if len(streams) == 1 else heapq.merge(*streams, key=lambda i: i[0])
        types: dict[str, str] = {}
        for t_ns, topic, msgtype, raw, ts, is1 in merged:
            ntype = types.get(msgtype)
            if ntype is None:
                ntype = types[msgtype] = normalize_type(msgtype)
            reader = None if is1 else fast.get(ntype)
            if reader is not None:
                parsed = reader(memoryview(raw))
                if parsed is not None:
                    yield Message(topic, ntype, t_ns, parsed)
                    continue
            typ = msgtype if msgtype in ts.types else normalize_type(msgtype)
            try:
                if is1:
                    msg = ts.deserialize_ros1(raw, typ)
                else:
                    msg = ts.deserialize_cdr(memoryview(raw), typ)
            except Exception as err:  # noqa: BLE001 - any decode failure is a bad message
                self.stats.bad_messages += 1
                where = f'{topic} at t={t_ns / 1e9:.3f} s'
                if len(self.stats.bad_examples) < 5:
                    self.stats.bad_examples.append(f'{where}: {type(err).__name__}')
                if not self.skip_bad:
                    msg_ = (f'{self.paths[0]}: message on {where} cannot be decoded '
                            f'({type(err).__name__}: {err}); pass --skip-bad to skip such messages')
                    raise BagError(msg_) from None
                continue
            yield Message(topic, ntype, t_ns, msg)
