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

Damaged files (truncated or overwritten later, whatever metadata.yaml says): every reader
here first walks the storage file (tools/bag_salvage.py). A whole file that agrees with
metadata.yaml is read by rosbags; otherwise the messages that could be recovered are read,
and ``BagSummary.damage`` is one line saying how many of the metadata count survived.
A metadata.yaml that cannot be used raises BagError (one line); it is never rewritten.
"""
from __future__ import annotations

import fnmatch
import os
import sqlite3
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import NamedTuple

import yaml
from rosbags.highlevel import AnyReader
from rosbags.interfaces import (
    Connection, ConnectionExtRosbag2, MessageDefinition, MessageDefinitionFormat, Qos,
    QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.errors import ReaderError
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore
from ruamel.yaml import YAML
from ruamel.yaml.error import YAMLError

from logspiral_ros.model.files import write_atomic
from logspiral_ros.tools.bag_salvage import MCAP_MAGIC, Salvage, salvage_mcap, salvage_sqlite

_DUMPER = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)   # libyaml where PyYAML has it

STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
STATE_KEY = 'logspiral_ros.state'
# DataEnd (crc 0) + Footer (no summary) + magic: the tail that makes a flushed file valid.
MCAP_TRAILER = (b'\x0f' + (4).to_bytes(8, 'little') + bytes(4)
                + b'\x02' + (20).to_bytes(8, 'little') + bytes(20) + MCAP_MAGIC)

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
    """Atomic replace, so a kill never leaves half a metadata.yaml. Emitted by libyaml
    (PyYAML's C dumper): a recorder writes it at every flush, and with ruamel's pure-Python
    emitter a recorder on a loaded machine fell behind a 1 kHz topic (README, Recording
    and replaying)."""
    text = yaml.dump(metadata, Dumper=_DUMPER, default_flow_style=False, sort_keys=False,
                     width=4096)   # width: the long type hashes stay on one line
    write_atomic(bag / 'metadata.yaml', lambda tmp: tmp.write_text(text, 'utf8'))


def read_metadata(bag: Path) -> dict | None:
    try:
        return YAML(typ='safe').load((bag / 'metadata.yaml').read_text())
    except (OSError, ValueError, YAMLError):
        return None


class BagError(ReaderError):
    """A bag that cannot be read at all; the message is one line naming what is wrong."""


METADATA_VERSIONS = (1, 9)   # what rosbags reads; Jazzy writes 9
_REQUIRED = {'storage_identifier': str, 'relative_file_paths': list, 'message_count': int,
             'topics_with_message_count': list, 'duration': dict, 'starting_time': dict}


def load_metadata(bag: Path) -> dict:
    """The checked ``rosbag2_bagfile_information`` mapping of a bag's metadata.yaml."""
    path = bag / 'metadata.yaml'
    try:
        document = YAML(typ='safe').load(path.read_text())
    except OSError as err:
        raise BagError(f'{path}: cannot read ({err.strerror})') from None
    except (YAMLError, ValueError) as err:
        mark = getattr(err, 'problem_mark', None)
        at = f' at line {mark.line + 1}' if mark is not None else ''
        raise BagError(f'{path}: not valid YAML{at}') from None
    info = document.get('rosbag2_bagfile_information') if isinstance(document, dict) else None
    if not isinstance(info, dict):
        raise BagError(f'{path}: must be a mapping with a rosbag2_bagfile_information '
                       f'mapping, got {type(document).__name__}')
    low, high = METADATA_VERSIONS
    version = info.get('version')
    if not isinstance(version, int) or isinstance(version, bool):
        raise BagError(f'{path}: no integer version (truncated?)')
    if not low <= version <= high:
        raise BagError(f'{path}: version {version} is not supported '
                       f'(rosbag2 metadata versions {low} to {high} are read)')
    for key, kind in _REQUIRED.items():
        if not isinstance(info.get(key), kind):
            state = 'missing' if key not in info else f'not a {kind.__name__}'
            raise BagError(f'{path}: {key} {state} (truncated?)')
    if info['storage_identifier'] not in STORAGES:
        raise BagError(f'{path}: storage_identifier must be one of {sorted(STORAGES)}, '
                       f'got {info["storage_identifier"]!r}')
    if len(_metadata_topics(document)) != len(info['topics_with_message_count']):
        raise BagError(f'{path}: every topics_with_message_count entry needs '
                       'topic_metadata with a name (truncated?)')
    return info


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
    if not bag.is_dir():
        raise BagError(f'{bag}: not a bag folder (no such directory)')
    files = sorted(bag.glob('*.mcap')) + sorted(bag.glob('*.db3'))
    if not files:
        raise BagError(f'{bag}: no .mcap or .db3 file')
    return files[0]


def needs_recovery(bag: Path) -> bool:
    """True for a bag that was not closed cleanly (marked recording, or no metadata.yaml).
    A metadata.yaml that is present but invalid is the user's to fix: never rewritten."""
    if not (bag / 'metadata.yaml').exists():
        return True
    meta = read_metadata(bag)
    info = meta.get('rosbag2_bagfile_information') if isinstance(meta, dict) else None
    custom = (info.get('custom_data') if isinstance(info, dict) else None) or {}
    return isinstance(custom, dict) and custom.get(STATE_KEY) == 'recording'


def _decodes(data: bytes, msgtype: str) -> bool:
    store = jazzy_typestore()
    if msgtype not in store.fielddefs:
        return True    # no definition to check against
    try:
        decode_cdr(data, msgtype, store)
    except Exception:  # noqa: BLE001 - any failure to deserialize means damaged bytes
        return False
    return True


_salvage_cache: dict[tuple, Salvage] = {}


def salvage(path: Path, decode: bool = True) -> Salvage:
    """What is readable of one storage file (cached while the file is unchanged).
    ``decode``: also drop messages whose bytes do not deserialize (the costly part of the
    walk, done only once the records show damage: a whole file goes to rosbags)."""
    stat = path.stat()
    key = (str(path.resolve()), stat.st_size, stat.st_mtime_ns, decode)
    if key not in _salvage_cache:
        reader = salvage_mcap if path.suffix == '.mcap' else salvage_sqlite
        _salvage_cache.clear()   # one bag at a time: the messages are held in memory
        _salvage_cache[key] = reader(path, _decodes if decode else lambda data, msgtype: True)
    return _salvage_cache[key]


def _connections(found: Salvage, old_digests: dict[str, str]) -> list[Connection]:
    store = jazzy_typestore()
    counts = Counter(tid for tid, _, _ in found.messages)
    formats = {'ros2msg': MessageDefinitionFormat.MSG, 'ros2idl': MessageDefinitionFormat.IDL}
    conns = []
    for tid, t in sorted(found.topics.items()):
        try:
            qos = parse_qos(t.qos_yaml)
        except ReaderError:
            qos = []
        digest = t.digest or old_digests.get(t.name) or (
            store.hash_rihs01(t.msgtype) if t.msgtype in store.fielddefs else '')
        conns.append(Connection(
            tid, t.name, t.msgtype,
            MessageDefinition(formats.get(t.encoding, MessageDefinitionFormat.NONE), t.msgdef),
            digest, counts[tid], ConnectionExtRosbag2('cdr', qos), None))
    return conns


def _repair_mcap(path: Path) -> None:
    """Cut a torn tail (only when nothing readable follows the damage) and seal the file."""
    found = salvage(path)
    if found.damage_at is None or found.resumed:
        return
    with path.open('r+b') as f:
        f.truncate(found.damage_at)
        f.seek(found.damage_at)
        f.write(MCAP_TRAILER)


def _rollback_sqlite(path: Path) -> None:
    # A normal (not immutable) open replays the hot journal, i.e. drops the unfinished
    # transaction; rosbags opens immutable and would not.
    conn = sqlite3.connect(path)
    try:
        conn.execute('SELECT count(*) FROM messages').fetchone()
    except sqlite3.DatabaseError:
        pass   # damaged beyond the journal: salvage() reads what it can
    finally:
        conn.close()


def recover_bag(bag: str | Path) -> dict[str, int]:
    """Make an unclosed bag whole; returns the message count per topic found."""
    bag = Path(bag)
    path = storage_file(bag)
    old = {t['topic_metadata']['name']: t['topic_metadata'].get('type_description_hash', '')
           for t in _metadata_topics(read_metadata(bag))}
    if path.suffix == '.mcap':
        _repair_mcap(path)
    else:
        _rollback_sqlite(path)
    found = salvage(path)
    topics = [TopicStat(c, c.msgcount) for c in _connections(found, old)]
    times = [t for _, t, _ in found.messages]
    storage = 'mcap' if path.suffix == '.mcap' else 'sqlite3'
    write_metadata(bag, metadata_dict(storage, path.name, topics, min(times, default=0),
                                      max(times, default=0), 'recovered'))
    return {t.connection.topic: t.count for t in topics}


def _metadata_topics(meta) -> list[dict]:
    info = meta.get('rosbag2_bagfile_information') if isinstance(meta, dict) else None
    topics = info.get('topics_with_message_count') if isinstance(info, dict) else None
    return [t for t in topics or [] if isinstance(t, dict)
            and isinstance(t.get('topic_metadata'), dict) and 'name' in t['topic_metadata']]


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
    damage: str | None = None    # one line saying what was lost, when the file is damaged


class _Opened(NamedTuple):
    """A bag opened either by rosbags (file whole) or from what salvage() recovered."""
    connections: list[Connection]
    messages: Callable[[list[Connection]], Iterator[tuple[Connection, int, bytes]]]
    typestore: Typestore
    start_ns: int
    end_ns: int
    damage: str | None


def damage_line(path: Path, found: Salvage, total: int, force: bool = False) -> str | None:
    """None when the file is whole and agrees with metadata.yaml, else the one line."""
    kept = len(found.messages)
    if (found.damage_at is None and not found.dropped and kept == total
            and found.stored_count in (None, kept) and not force):
        return None
    where = 'damaged'
    if found.damage_at is not None and found.damage_at >= 0:
        where = f'damaged at byte {found.damage_at}'
    lost = f', {found.dropped} undecodable dropped' if found.dropped else ''
    return f'{path.name}: {where}: recovered {kept} of {total} messages (metadata count{lost})'


@contextmanager
def _open(bag: Path, recover: bool) -> Iterator[_Opened]:
    path = storage_file(bag)
    if recover and needs_recovery(bag):
        recover_bag(bag)
    info = load_metadata(bag)
    found = salvage(path, decode=False)
    damage = damage_line(path, found, info['message_count'])
    if damage is not None:
        found = salvage(path)
        damage = damage_line(path, found, info['message_count'], force=True)
    if damage is None:
        reader = AnyReader([bag], default_typestore=jazzy_typestore())
        try:
            reader.open()
        except Exception:   # noqa: BLE001 - whatever rosbags trips on, read the salvage
            damage = damage_line(path, found, info['message_count'], force=True)
        else:
            try:
                yield _Opened(reader.connections,
                              lambda conns: reader.messages(connections=conns),
                              reader.typestore, reader.start_time, reader.end_time, None)
            finally:
                reader.close()
            return
    conns = _connections(found, {t['topic_metadata']['name']: t['topic_metadata'].get(
        'type_description_hash', '') for t in _metadata_topics({
            'rosbag2_bagfile_information': info})})
    by_id = {c.id: c for c in conns}

    def messages(wanted: list[Connection]) -> Iterator[tuple[Connection, int, bytes]]:
        ids = {c.id for c in wanted}
        return ((by_id[tid], t_ns, data) for tid, t_ns, data in found.messages if tid in ids)

    times = [t for _, t, _ in found.messages]
    yield _Opened(conns, messages, jazzy_typestore(), min(times, default=2 ** 63 - 1),
                  max(times, default=-1) + 1, damage)


def select(names: Iterable[str], patterns: Sequence[str] | None) -> list[str]:
    """Names matching any fnmatch pattern (all names when patterns is None)."""
    names = list(names)
    if patterns is None:
        return names
    return [n for n in names if any(fnmatch.fnmatchcase(n, p) for p in patterns)]


def bag_summary(bag: str | Path, recover: bool = True) -> BagSummary:
    """Topics, counts and times; ``damage`` is the one line to show for a damaged file.
    Raises BagError (one line) for a bag that cannot be read at all."""
    bag = Path(bag)
    with _open(bag, recover) as reader:
        topics = {c.topic: TopicSummary(c.msgtype, c.msgcount, c.ext.offered_qos_profiles)
                  for c in reader.connections}
        storage = 'mcap' if storage_file(bag).suffix == '.mcap' else 'sqlite3'
        return BagSummary(storage, reader.start_ns, reader.end_ns, topics, reader.damage)


def _chosen(reader: _Opened, topics: Sequence[str] | None) -> list[Connection]:
    wanted = set(select({c.topic for c in reader.connections}, topics))
    return [c for c in reader.connections if c.topic in wanted]


def read_raw(bag: str | Path, topics: Sequence[str] | None = None,
             recover: bool = True) -> Iterator[RawMessage]:
    """Serialized messages in time order; topics are fnmatch patterns."""
    with _open(Path(bag), recover) as reader:
        conns = _chosen(reader, topics)
        if not conns:
            return
        for conn, t_ns, data in reader.messages(conns):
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
        conns = _chosen(reader, topics)
        if not conns:
            return
        for conn, t_ns, data in reader.messages(conns):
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
    'BagError', 'BagMessage', 'BagSummary', 'BagWriter', 'QosChoice', 'RawMessage',
    'TopicSummary', 'bag_summary', 'decode_cdr', 'jazzy_typestore', 'load_metadata',
    'needs_recovery',
    'play_schedule', 'qos_from_values', 'read_messages', 'read_raw', 'reconcile_qos',
    'recover_bag', 'select',
]
