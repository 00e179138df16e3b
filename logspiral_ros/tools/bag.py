"""rosbag2 bags with rosbags (no rclpy): a crash-tolerant writer, readers, QoS helpers.

Kill -9 strategy (what survives):
- MCAP: messages are gathered in a chunk in memory and written out by ``BagWriter.flush()``
  (the recorder calls it every ``flush_period_s``). Each flush writes the chunk followed by
  a provisional DataEnd + Footer (summary offset 0, "no summary") in ONE pwrite, then moves
  the write position back before that footer. So the file on disk is a complete MCAP after
  every flush; readers that fall back to a linear scan when the summary is missing (rosbags,
  the mcap library used by rosbag2's MCAP plugin) open it. A clean close replaces the
  provisional footer with the full summary (chunk indexes, statistics).
- SQLite3: every flush commits the open transaction; SQLite's journal rolls back the rest.
- metadata.yaml is written (atomically) at open, whenever a topic is added and at every
  flush, marked ``custom_data: {logspiral_ros.state: recording}``; the clean close rewrites it
  as rosbag2 does, marked ``closed``. After a kill -9 the bag therefore opens as it was at the
  last flush: at most ``flush_period_s`` of messages are lost.
- ``recover_bag()`` (called by the readers here when a bag was not closed) cuts a
  partially written MCAP tail, rolls back an SQLite journal and rewrites metadata.yaml with
  the exact counts (what ``ros2 bag reindex`` would do).
"""
from __future__ import annotations

import fnmatch
import os
import sqlite3
from collections.abc import Iterable, Iterator, Sequence
from io import StringIO
from pathlib import Path
from typing import NamedTuple

from rosbags.highlevel import AnyReader
from rosbags.interfaces import (
    Connection, Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.errors import ReaderError
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore
from ruamel.yaml import YAML

STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
STATE_KEY = 'logspiral_ros.state'
MCAP_MAGIC = b'\x89MCAP0\r\n'
# DataEnd (crc 0) + Footer (no summary) + magic: the tail that makes a flushed file valid.
MCAP_TRAILER = (b'\x0f' + (4).to_bytes(8, 'little') + bytes(4)
                + b'\x02' + (20).to_bytes(8, 'little') + bytes(20) + MCAP_MAGIC)
_MCAP_OPCODES = set(range(0x01, 0x10))

_typestore: Typestore | None = None


def jazzy_typestore() -> Typestore:
    """The ROS 2 Jazzy typestore (built once: it takes ~0.1 s)."""
    global _typestore
    if _typestore is None:
        _typestore = get_typestore(Stores.ROS2_JAZZY)
    return _typestore


# --- QoS -----------------------------------------------------------------------------

def qos_time(ns: int) -> QosTime:
    """A duration in ns as rosbag2 stores it (infinite = 9223372036 s 854775807 ns)."""
    return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)


def qos_from_values(history: int, depth: int, reliability: int, durability: int,
                    deadline_ns: int, lifespan_ns: int, liveliness: int,
                    lease_ns: int, avoid_ros_namespace_conventions: bool) -> Qos:
    """rosbags Qos from rmw enum values (rclpy and rosbags share the numbering)."""
    return Qos(QosHistory(history), depth, QosReliability(reliability),
               QosDurability(durability), qos_time(deadline_ns), qos_time(lifespan_ns),
               QosLiveliness(liveliness), qos_time(lease_ns), avoid_ros_namespace_conventions)


class QosChoice(NamedTuple):
    """The QoS to subscribe (recording) or publish (replay) with, from the offers."""
    reliable: bool
    transient_local: bool
    depth: int


def reconcile_qos(offers: Sequence[Qos], depth: int) -> QosChoice:
    """Match every offer, as rosbag2 does: reliable / transient-local only if all offer it."""
    reliable = bool(offers) and all(
        q.reliability == QosReliability.RELIABLE for q in offers)
    transient = bool(offers) and all(
        q.durability == QosDurability.TRANSIENT_LOCAL for q in offers)
    return QosChoice(reliable if offers else True, transient, depth)


# --- metadata.yaml -------------------------------------------------------------------

class TopicStat(NamedTuple):
    connection: Connection
    count: int


def metadata_dict(storage: str, file_name: str, topics: Sequence[TopicStat],
                  start_ns: int, end_ns: int, state: str) -> dict:
    """metadata.yaml content in rosbag2 version 9 layout (Jazzy)."""
    count = sum(t.count for t in topics)
    start = start_ns if count else 0
    duration = max(0, end_ns - start_ns) if count else 0
    return {'rosbag2_bagfile_information': {
        'version': 9,
        'storage_identifier': storage,
        'relative_file_paths': [file_name],
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {
                'name': t.connection.topic, 'type': t.connection.msgtype,
                'serialization_format': 'cdr',
                'offered_qos_profiles': dump_qos_v9(t.connection.ext.offered_qos_profiles),
                'type_description_hash': t.connection.digest},
             'message_count': t.count}
            for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'files': [{'path': file_name, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': count}],
        'custom_data': {STATE_KEY: state},
        'ros_distro': 'jazzy',
    }}


def write_metadata(bag: Path, metadata: dict) -> None:
    """Atomic replace, so a kill never leaves half a metadata.yaml."""
    yaml = YAML(typ='safe')
    yaml.default_flow_style = False
    yaml.width = 4096  # keep the long type hashes on one line
    text = StringIO()
    yaml.dump(metadata, text)
    tmp = bag / 'metadata.yaml.tmp'
    tmp.write_text(text.getvalue(), 'utf8')
    tmp.replace(bag / 'metadata.yaml')


def read_metadata(bag: Path) -> dict | None:
    try:
        return YAML(typ='safe').load((bag / 'metadata.yaml').read_text())
    except (OSError, ValueError):
        return None


# --- writer --------------------------------------------------------------------------

class _SealedFile:
    """Stands in for McapWriter's file: bytes reach the disk only in ``seal()``, each time
    followed by MCAP_TRAILER, and the next seal overwrites that trailer."""

    def __init__(self, raw) -> None:
        raw.flush()
        self._raw = raw
        self._fd = raw.fileno()
        self._pos = raw.tell()
        self._pending = bytearray()

    def write(self, data) -> int:
        self._pending += data
        return len(data)

    def tell(self) -> int:
        return self._pos + len(self._pending)

    def seal(self) -> None:
        # One syscall: a kill lands before or after it (a partial write needs recover_bag).
        os.pwrite(self._fd, bytes(self._pending) + MCAP_TRAILER, self._pos)
        self._pos += len(self._pending)
        self._pending.clear()

    def close(self) -> None:
        # McapWriter has just written the real summary and footer into _pending.
        os.pwrite(self._fd, bytes(self._pending), self._pos)
        os.ftruncate(self._fd, self._pos + len(self._pending))
        self._raw.close()


class BagWriter:
    """A rosbag2 bag being recorded: rosbags' Writer plus periodic, crash-safe flushes."""

    def __init__(self, path: str | Path, storage: str = 'mcap') -> None:
        if storage not in STORAGES:
            raise ValueError(f'storage must be one of {sorted(STORAGES)}, got {storage!r}')
        self.path = Path(path)
        self.storage = storage
        self._writer = Writer(self.path, version=9, storage_plugin=STORAGES[storage])
        self._writer.open()
        self._file: _SealedFile | None = None
        if storage == 'mcap':
            self._file = _SealedFile(self._writer.storage.bio)
            self._writer.storage.bio = self._file
        else:
            # Uncommitted pages must stay in memory so the db file holds only commits.
            self._writer.storage.conn.execute('PRAGMA cache_spill=OFF')
        self._last_t = 0
        self._closed = False
        self.flush()

    @property
    def connections(self) -> list[Connection]:
        return list(self._writer.connections)

    def counts(self) -> dict[str, int]:
        return {c.topic: self._writer.counts[c.id] for c in self._writer.connections}

    def add_topic(self, topic: str, msgtype: str, offered_qos: Sequence[Qos] = (),
                  type_hash: str | None = None) -> Connection:
        """Register a topic; type definition from the Jazzy typestore when it knows it."""
        store = jazzy_typestore()
        if msgtype in store.fielddefs:
            conn = self._writer.add_connection(topic, msgtype, typestore=store,
                                               offered_qos_profiles=list(offered_qos))
        else:  # unknown type: no definition, keep the graph's hash
            conn = self._writer.add_connection(topic, msgtype, msgdef='',
                                               rihs01=type_hash or 'RIHS01_' + '0' * 64,
                                               offered_qos_profiles=list(offered_qos))
        self.flush()  # topic on disk (and in metadata.yaml) before its first message
        return conn

    def write(self, connection: Connection, t_ns: int, data: bytes | memoryview) -> None:
        # Unindexed (flushed, not closed) MCAP is read by scanning, which requires
        # non-decreasing times: hold the time if the clock steps back.
        if t_ns < self._last_t:
            t_ns = self._last_t
        self._last_t = t_ns
        self._writer.write(connection, t_ns, data)

    def flush(self) -> None:
        """Make everything written so far survive a kill -9."""
        storage = self._writer.storage
        if self._file is not None:
            if storage.chunk.bio.tell():
                storage.close_chunk()
            self._file.seal()
        else:
            storage.conn.commit()
        write_metadata(self.path, self._metadata('recording'))

    def _metadata(self, state: str) -> dict:
        w = self._writer
        topics = [TopicStat(c, w.counts[c.id]) for c in w.connections]
        return metadata_dict(self.storage, w.storage.path.name, topics,
                             w.min_timestamp, w.max_timestamp, state)

    def close(self) -> None:
        """Clean close: full MCAP summary, final metadata.yaml (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._writer.set_custom_data(STATE_KEY, 'closed')
        self._writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --- recovery ------------------------------------------------------------------------

def storage_file(bag: Path) -> Path:
    files = sorted(bag.glob('*.mcap')) + sorted(bag.glob('*.db3'))
    if not files:
        raise ReaderError(f'{bag}: no .mcap or .db3 file')
    return files[0]


def needs_recovery(bag: Path) -> bool:
    """True for a bag that was not closed cleanly (or has no metadata.yaml)."""
    meta = read_metadata(bag)
    if not meta:
        return True
    custom = meta.get('rosbag2_bagfile_information', {}).get('custom_data') or {}
    return custom.get(STATE_KEY) == 'recording'


def _mcap_valid_end(path: Path) -> int:
    """Offset just past the last complete record before any DataEnd/Footer/garbage."""
    data = path.read_bytes()
    if not data.startswith(MCAP_MAGIC):
        raise ReaderError(f'{path}: not an MCAP file')
    pos = len(MCAP_MAGIC)
    while pos + 9 <= len(data):
        op = data[pos]
        size = int.from_bytes(data[pos + 1:pos + 9], 'little')
        if op not in _MCAP_OPCODES or op in (0x02, 0x0F) or pos + 9 + size > len(data):
            break
        pos += 9 + size
    return pos


def _has_summary(path: Path) -> bool:
    """A cleanly closed MCAP: footer magic and a non-zero summary offset."""
    with path.open('rb') as f:
        f.seek(0, os.SEEK_END)
        if f.tell() < len(MCAP_MAGIC) + len(MCAP_TRAILER):
            return False
        f.seek(-37, os.SEEK_END)
        footer = f.read()
    return footer.endswith(MCAP_MAGIC) and footer[0] == 0x02 and footer[9:17] != bytes(8)


def _repair_mcap(path: Path) -> None:
    if _has_summary(path):
        return
    end = _mcap_valid_end(path)
    with path.open('r+b') as f:
        f.truncate(end)
        f.seek(end)
        f.write(MCAP_TRAILER)


def _rollback_sqlite(path: Path) -> None:
    # A normal (not immutable) open replays the hot journal, i.e. drops the unfinished
    # transaction; rosbags opens immutable and would not.
    conn = sqlite3.connect(path)
    try:
        conn.execute('SELECT count(*) FROM messages').fetchone()
    finally:
        conn.close()


def recover_bag(bag: str | Path) -> dict[str, int]:
    """Make an unclosed bag whole; returns the message count per topic found."""
    bag = Path(bag)
    path = storage_file(bag)
    old = {t['topic_metadata']['name']: t['topic_metadata'].get('type_description_hash', '')
           for t in ((read_metadata(bag) or {}).get('rosbag2_bagfile_information', {})
                     .get('topics_with_message_count') or [])}
    if path.suffix == '.mcap':
        _repair_mcap(path)
    else:
        _rollback_sqlite(path)
    store = jazzy_typestore()
    with Reader(path) as reader:
        topics = []
        for c in reader.connections:
            digest = c.digest or old.get(c.topic) or (
                store.hash_rihs01(c.msgtype) if c.msgtype in store.fielddefs else '')
            topics.append(TopicStat(c._replace(digest=digest), c.msgcount))
        start, end = reader.start_time, max(reader.end_time - 1, 0)
    storage = 'mcap' if path.suffix == '.mcap' else 'sqlite3'
    write_metadata(bag, metadata_dict(storage, path.name, topics, start, end, 'recovered'))
    return {t.connection.topic: t.count for t in topics}


# --- readers -------------------------------------------------------------------------

class RawMessage(NamedTuple):
    topic: str
    msgtype: str
    t_ns: int
    data: bytes


class BagMessage(NamedTuple):
    topic: str
    msgtype: str
    t_ns: int
    msg: object


class TopicSummary(NamedTuple):
    msgtype: str
    count: int
    offered_qos: list[Qos]


class BagSummary(NamedTuple):
    storage: str
    start_ns: int
    end_ns: int
    topics: dict[str, TopicSummary]


def _open(bag: Path, recover: bool) -> AnyReader:
    if recover and needs_recovery(bag):
        recover_bag(bag)
    return AnyReader([bag], default_typestore=jazzy_typestore())


def select(names: Iterable[str], patterns: Sequence[str] | None) -> list[str]:
    """Names matching any fnmatch pattern (all names when patterns is None)."""
    names = list(names)
    if patterns is None:
        return names
    return [n for n in names if any(fnmatch.fnmatchcase(n, p) for p in patterns)]


def bag_summary(bag: str | Path, recover: bool = True) -> BagSummary:
    bag = Path(bag)
    with _open(bag, recover) as reader:
        topics = {c.topic: TopicSummary(c.msgtype, c.msgcount, c.ext.offered_qos_profiles)
                  for c in reader.connections}
        storage = 'mcap' if storage_file(bag).suffix == '.mcap' else 'sqlite3'
        return BagSummary(storage, reader.start_time, reader.end_time, topics)


def read_raw(bag: str | Path, topics: Sequence[str] | None = None,
             recover: bool = True) -> Iterator[RawMessage]:
    """Serialized messages in time order; topics are fnmatch patterns."""
    with _open(Path(bag), recover) as reader:
        wanted = set(select({c.topic for c in reader.connections}, topics))
        conns = [c for c in reader.connections if c.topic in wanted]
        if not conns:
            return
        for conn, t_ns, data in reader.messages(connections=conns):
            yield RawMessage(conn.topic, conn.msgtype, t_ns, data)


def decode_cdr(data: bytes | memoryview, msgtype: str,
               typestore: Typestore | None = None) -> object:
    """Deserialize CDR bytes, also rclpy's, which carry trailing bytes rosbags rejects."""
    store = typestore or jazzy_typestore()
    try:
        return store.deserialize_cdr(data, msgtype)
    except SerdeError as err:
        if 'size mismatch' not in str(err):
            raise
    # Fast CDR (rclpy) may append alignment/uninitialised bytes after the message; like
    # Fast CDR itself, read the message and ignore what follows it.
    msgdef = store.get_msgdef(msgtype)
    little = bool(data[1])
    func = msgdef.deserialize_cdr_le if little else msgdef.deserialize_cdr_be
    message, _ = func(data[4:], 0, msgdef.cls, store)
    return message


def read_messages(bag: str | Path, topics: Sequence[str] | None = None,
                  recover: bool = True) -> Iterator[BagMessage]:
    """Decoded messages (rosbags message classes) in time order; topics: fnmatch patterns.

    Types come from the bag's own definitions, else from the Jazzy typestore.
    """
    bag = Path(bag)
    with _open(bag, recover) as reader:
        wanted = set(select({c.topic for c in reader.connections}, topics))
        conns = [c for c in reader.connections if c.topic in wanted]
        if not conns:
            return
        for conn, t_ns, data in reader.messages(connections=conns):
            yield BagMessage(conn.topic, conn.msgtype, t_ns,
                             decode_cdr(data, conn.msgtype, reader.typestore))


# --- replay timing -------------------------------------------------------------------

def play_schedule(messages: Iterable[RawMessage], rate: float,
                  start_offset_s: float = 0.0) -> Iterator[tuple[float, RawMessage]]:
    """(seconds after playback start, message) for each message to play.

    Messages earlier than the first message + start_offset_s are skipped. The schedule is
    absolute (one clock origin), so timing errors do not add up over a long bag.
    """
    if not rate > 0:
        raise ValueError('rate must be > 0')
    begin = None
    for m in messages:
        if begin is None:
            begin = m.t_ns + int(round(start_offset_s * 1e9))
        if m.t_ns >= begin:
            yield (m.t_ns - begin) / 1e9 / rate, m


__all__ = [
    'BagMessage', 'BagSummary', 'BagWriter', 'QosChoice', 'RawMessage', 'TopicSummary',
    'bag_summary', 'decode_cdr', 'jazzy_typestore', 'needs_recovery',
    'play_schedule', 'qos_from_values', 'read_messages', 'read_raw', 'reconcile_qos',
    'recover_bag', 'select',
]
