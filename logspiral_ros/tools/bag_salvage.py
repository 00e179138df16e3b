"""What is readable of a bag's storage file, with where it is damaged (never modifies it).

tools/bag.py reads every bag through ``salvage()`` first: a bag whose file is whole goes
on to rosbags' reader; a damaged one is read from what this module recovered.

MCAP (format: https://mcap.dev/spec): records are walked from the magic. A chunk that runs
past the end of the file (truncation) still gives the messages it holds completely (when it
is uncompressed, as rosbags writes it). After a record that cannot be right (unknown opcode,
a length past the end, a chunk header whose lengths disagree) the walk resynchronises on the
next chunk: from the summary's chunk index when the footer survived, else on the next bytes
that parse as a consistent chunk header. A bad record inside a chunk resynchronises on the
next message record of a known channel within the chunk's time range. Chunks with a CRC
that does not match are dropped whole (rosbags writes CRC 0: no check there).

SQLite3 (format: https://www.sqlite.org/fileformat.html): a copy cut to whole pages, with
the header's page count set to match, is read in rowid order; where sqlite raises ("database disk image is
malformed"), the walk probes ahead for the next rowid it can seek to and continues.

A message is kept only if its bytes deserialize (``valid``); a corrupted length field is
caught that way, a changed float value cannot be.
"""
from __future__ import annotations

import sqlite3
import tempfile
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from rosbags.rosbag2.storage_mcap import DECOMPRESSORS

MCAP_MAGIC = b'\x89MCAP0\r\n'
OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x02, 0x03, 0x04, 0x05, 0x06
OP_CHUNK_INDEX, OP_STATISTICS = 0x08, 0x0B
_OPCODES = set(range(0x01, 0x11))
_FOOTER_SIZE = 9 + 20   # opcode, length, summary start, summary offset start, crc


class Topic(NamedTuple):
    name: str
    msgtype: str
    msgdef: str          # the schema text ('' when unknown)
    encoding: str        # schema encoding: ros2msg / ros2idl / ''
    qos_yaml: str        # offered QoS as rosbag2 stores it ('' when unknown)
    digest: str


class Salvage(NamedTuple):
    """Messages kept (time order, as (topic id, t_ns, bytes)) and what was wrong."""
    topics: dict[int, Topic]
    messages: list[tuple[int, int, bytes]]
    damage_at: int | None         # byte of the first damage; None: every record whole
    resumed: bool                 # readable data was found after the damage
    dropped: int                  # framed messages that did not deserialize or had no topic
    stored_count: int | None      # the file's own total (MCAP statistics), if readable


Validator = Callable[[bytes, str], bool]


# --- MCAP ----------------------------------------------------------------------------

def _u16(d, p): return int.from_bytes(d[p:p + 2], 'little')
def _u32(d, p): return int.from_bytes(d[p:p + 4], 'little')
def _u64(d, p): return int.from_bytes(d[p:p + 8], 'little')


def _string(d, p: int, end: int) -> tuple[str, int]:
    n = _u32(d, p)
    if p + 4 + n > end:
        raise ValueError('string past record end')
    return bytes(d[p + 4:p + 4 + n]).decode(), p + 4 + n


class _ChunkHeader(NamedTuple):
    start_ns: int
    end_ns: int
    size: int          # uncompressed
    crc: int
    compression: str
    records: int       # offset of the records in the file
    records_len: int


def _chunk_header(d, body: int, size: int) -> _ChunkHeader | None:
    """The chunk header at body (record length size), if its fields are consistent."""
    try:
        if size < 40 or body + 36 > len(d):
            return None
        compression, p = _string(d, body + 28, min(body + size, len(d)))
        if compression not in DECOMPRESSORS or p + 8 > len(d):
            return None
        header = _ChunkHeader(_u64(d, body), _u64(d, body + 8), _u64(d, body + 16),
                              _u32(d, body + 24), compression, p + 8, _u64(d, p))
    except (ValueError, UnicodeDecodeError):
        return None
    # (start > end is legal: rosbags writes an empty chunk as [2**63 - 1, 0])
    if (header.records + header.records_len != body + size
            or (compression == '' and header.size != header.records_len)):
        return None
    return header


class _McapWalk:
    def __init__(self, data: bytes) -> None:
        self.d = memoryview(data)
        self.schemas: dict[int, tuple[str, str, str]] = {}
        self.channels: dict[int, tuple[str, int, bytes]] = {}
        self.found: list[tuple[int, int, memoryview]] = []   # (t_ns, channel, data)
        self.damage_at: int | None = None
        self.resumed = False
        self.stored_count: int | None = None
        self.chunk_offsets: list[int] = []
        self.indexed: set[tuple[int, int]] = set()   # (offset, length) per chunk index
        self.walked: set[tuple[int, int]] = set()    # (offset, length) per chunk found

    def _damage(self, pos: int) -> None:
        if self.damage_at is None:
            self.damage_at = pos

    def read_summary(self) -> None:
        """Schemas, channels, chunk offsets and the message count from the summary."""
        d, n = self.d, len(self.d)
        footer = n - len(MCAP_MAGIC) - _FOOTER_SIZE
        if footer < len(MCAP_MAGIC) or bytes(d[n - 8:]) != MCAP_MAGIC or d[footer] != OP_FOOTER:
            return
        start = _u64(d, footer + 9)
        if not len(MCAP_MAGIC) <= start < footer:
            return
        self.walk(start, footer, summary=True)

    def walk(self, pos: int, stop: int, summary: bool = False) -> None:
        d = self.d
        while pos < stop:
            if pos + 9 > stop:
                return self._damage(pos)
            op, size = d[pos], _u64(d, pos + 1)
            end = pos + 9 + size
            if op not in _OPCODES or (end > stop and op != OP_CHUNK):
                if summary:
                    return   # a bad summary only costs the shortcut, not data
                self._damage(pos)
                pos = self._resync(pos + 1)
                continue
            if op == OP_FOOTER:
                if end + len(MCAP_MAGIC) != len(d) or bytes(d[end:]) != MCAP_MAGIC:
                    self._damage(end)
                return
            try:
                ok = self._record(op, pos + 9, size, summary)
            except (ValueError, UnicodeDecodeError, IndexError):
                ok = False
            if not ok:
                if summary:
                    return
                self._damage(pos)
                pos = self._resync(pos + 1)
                continue
            if end > stop:       # a truncated chunk: its whole messages were kept
                return self._damage(pos)
            pos = end

    def _record(self, op: int, body: int, size: int, summary: bool) -> bool:
        d = self.d
        end = body + size
        if op == OP_SCHEMA:
            sid = _u16(d, body)
            name, p = _string(d, body + 2, end)
            encoding, p = _string(d, p, end)
            text, _ = _string(d, p, end)
            self.schemas[sid] = (name, encoding, text)
        elif op == OP_CHANNEL:
            cid, sid = _u16(d, body), _u16(d, body + 2)
            topic, p = _string(d, body + 4, end)
            _, p = _string(d, p, end)
            self.channels[cid] = (topic, sid, bytes(d[p + 4:end]))
        elif op == OP_MESSAGE and not summary:
            if size < 22:
                return False
            self.found.append((_u64(d, body + 6), _u16(d, body), d[body + 22:end]))
        elif op == OP_CHUNK and not summary:
            return self._chunk(body - 9, size)
        elif op == OP_CHUNK_INDEX:
            self.indexed.add((_u64(d, body + 16), _u64(d, body + 24)))
            self.chunk_offsets.append(_u64(d, body + 16))
        elif op == OP_STATISTICS:
            self.stored_count = _u64(d, body)
        return True

    def _chunk(self, pos: int, size: int) -> bool:
        header = _chunk_header(self.d, pos + 9, size)
        if header is None:
            return False
        if self.damage_at is not None:
            self.resumed = True
        self.walked.add((pos, 9 + size))
        available = self.d[header.records:min(header.records + header.records_len,
                                              len(self.d))]
        if header.compression:
            if len(available) < header.records_len:
                return True           # a truncated compressed chunk: nothing to read
            try:
                records = memoryview(DECOMPRESSORS[header.compression](
                    bytes(available), header.size))
            except Exception:          # noqa: BLE001 - any codec failure is damage
                self._damage(pos)
                return True
        else:
            records = available
        if header.crc and len(records) == header.size and zlib.crc32(records) != header.crc:
            self._damage(pos)
            return True
        self._chunk_records(records, header, pos if header.compression else header.records)
        return True

    def _chunk_records(self, d: memoryview, header: _ChunkHeader, base: int) -> None:
        q = 0
        while q + 9 <= len(d):
            op, size = d[q], _u64(d, q + 1)
            if op not in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE) or q + 9 + size > len(d):
                if q + 9 + size > len(d) and len(d) < header.records_len and op in (
                        OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
                    return               # cut by the end of the file
                self._damage(base + q)
                q = self._resync_message(d, q + 1, header)
                continue
            try:
                if op == OP_MESSAGE:
                    if size < 22:
                        raise ValueError('short message')
                    self.found.append((_u64(d, q + 15), _u16(d, q + 9), d[q + 31:q + 9 + size]))
                else:
                    self._record_in(d, op, q, size)
            except (ValueError, UnicodeDecodeError):
                self._damage(base + q)
                q = self._resync_message(d, q + 1, header)
                continue
            q += 9 + size

    def _record_in(self, d: memoryview, op: int, q: int, size: int) -> None:
        saved, self.d = self.d, d
        try:
            self._record(op, q + 9, size, summary=True)
        finally:
            self.d = saved

    def _resync_message(self, d: memoryview, q: int, header: _ChunkHeader) -> int:
        """Next message record of a known channel inside the chunk's time range."""
        raw = bytes(d)
        while (q := raw.find(b'\x05', q)) >= 0 and q + 31 <= len(raw):
            size = _u64(raw, q + 1)
            if (22 <= size and q + 9 + size <= len(raw) and _u16(raw, q + 9) in self.channels
                    and header.start_ns <= _u64(raw, q + 15) <= header.end_ns):
                return q
            q += 1
        return len(d)

    def _resync(self, pos: int) -> int:
        """Next chunk at or after pos: from the summary's index, else by its header."""
        indexed = [o for o in sorted(self.chunk_offsets) if o >= pos]
        if indexed:
            return indexed[0]
        raw = self.d.obj if isinstance(self.d.obj, bytes) else bytes(self.d)
        while (pos := raw.find(b'\x06', pos)) >= 0:
            if pos + 9 <= len(raw) and _chunk_header(self.d, pos + 9, _u64(raw, pos + 1)):
                return pos
            pos += 1
        return len(self.d)


def salvage_mcap(path: Path, valid: Validator) -> Salvage:
    data = path.read_bytes()
    walk = _McapWalk(data)
    walk.read_summary()
    if data.startswith(MCAP_MAGIC):
        walk.walk(len(MCAP_MAGIC), len(data))
    else:
        walk._damage(0)
        walk.walk(walk._resync(0), len(data))
    if walk.indexed and walk.indexed != walk.walked and walk.damage_at is None:
        walk._damage(min(o for o, _ in walk.indexed ^ walk.walked))  # index disagrees
    topics = {}
    for cid, (topic, sid, metadata) in walk.channels.items():
        name, encoding, text = walk.schemas.get(sid, ('', '', ''))
        topics[cid] = Topic(topic, name, text, encoding, _qos_from_channel(metadata), '')
    return _keep(topics, walk.found, walk.damage_at, walk.resumed, walk.stored_count, valid)


def _qos_from_channel(metadata: bytes) -> str:
    d, p = memoryview(metadata), 0
    try:
        while p + 4 <= len(d):
            key, p = _string(d, p, len(d))
            value, p = _string(d, p, len(d))
            if key == 'offered_qos_profiles':
                return value
    except (ValueError, UnicodeDecodeError):
        pass
    return ''


def _keep(topics: dict[int, Topic], found, damage_at: int | None, resumed: bool,
          stored_count: int | None, valid: Validator) -> Salvage:
    kept, dropped = [], 0
    for order, (t_ns, tid, data) in enumerate(found):
        topic = topics.get(tid)
        if topic is None or not valid(bytes(data), topic.msgtype):
            dropped += 1
            continue
        kept.append((t_ns, order, tid, data))
    kept.sort(key=lambda m: (m[0], m[1]))
    messages = [(tid, t_ns, bytes(data)) for t_ns, _, tid, data in kept]
    return Salvage(topics, messages, damage_at, resumed, dropped, stored_count)


# --- SQLite3 -------------------------------------------------------------------------

_SQLITE_HEADER = b'SQLite format 3\x00'
# ValueError: Python decodes names in a damaged schema strictly (UnicodeDecodeError)
_SQLITE_ERRORS = (sqlite3.Error, ValueError)


def salvage_sqlite(path: Path, valid: Validator) -> Salvage:
    data = bytearray(path.read_bytes())
    if not data.startswith(_SQLITE_HEADER) or len(data) < 100:
        return Salvage({}, [], 0, False, 0, None)
    page = int.from_bytes(data[16:18], 'big')
    page = 65536 if page == 1 else page
    pages = len(data) // page
    damage = None if len(data) % page == 0 and int.from_bytes(data[28:32], 'big') <= pages \
        else len(data)
    # A cut page is dropped whole: sqlite would read its missing part as zeros, and zeroed
    # cells can parse as plausible rows. The header must not claim pages past the end.
    del data[pages * page:]
    data[28:32] = pages.to_bytes(4, 'big')
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / path.name
        copy.write_bytes(bytes(data))
        conn = sqlite3.connect(f'file:{copy}?mode=ro', uri=True)
        conn.text_factory = lambda raw: raw.decode('utf-8', 'replace')  # damaged text
        try:
            topics = _sqlite_topics(conn)
            rows, errors = _sqlite_rows(conn)
            errors += not _quick_check(conn)   # e.g. a broken index rosbags would use
        finally:
            conn.close()
    if errors and damage is None:
        damage = -1      # somewhere inside: sqlite does not say which byte
    return _keep(topics, rows, damage, bool(errors and rows), None, valid)


def _quick_check(conn: sqlite3.Connection) -> bool:
    try:
        return conn.execute('PRAGMA quick_check').fetchall() == [('ok',)]
    except _SQLITE_ERRORS:
        return False


def _sqlite_topics(conn: sqlite3.Connection) -> dict[int, Topic]:
    try:
        cols = {r[1] for r in conn.execute('PRAGMA table_info(topics)')}
        digest = 'type_description_hash' if 'type_description_hash' in cols else "''"
        rows = conn.execute(f'SELECT id, name, type, offered_qos_profiles, {digest} '
                            'FROM topics').fetchall()
        defs = {}
        if conn.execute("SELECT count(*) FROM sqlite_master "
                        "WHERE name = 'message_definitions'").fetchone()[0]:
            defs = {t: (enc, text) for t, enc, text in conn.execute(
                'SELECT topic_type, encoding, encoded_message_definition '
                'FROM message_definitions')}
    except _SQLITE_ERRORS:
        return {}
    return {tid: Topic(name, msgtype, defs.get(msgtype, ('', ''))[1],
                       defs.get(msgtype, ('', ''))[0], qos or '', h or '')
            for tid, name, msgtype, qos, h in rows}


def _seekable(conn: sqlite3.Connection, rowid: int) -> bool:
    try:
        conn.execute('SELECT id FROM messages WHERE id >= ? ORDER BY id LIMIT 1',
                     (rowid,)).fetchone()
        return True
    except _SQLITE_ERRORS:
        return False


def _next_seekable(conn: sqlite3.Connection, start: int) -> int | None:
    """The smallest rowid > start sqlite can seek to (probing ahead, then bisecting)."""
    step = 1
    while not _seekable(conn, start + step):
        step *= 2
        if step > 2 ** 62:
            return None
    low, high = start + step // 2, start + step
    while high - low > 1:
        mid = (low + high) // 2
        low, high = (low, mid) if _seekable(conn, mid) else (mid, high)
    return high


_ROWS = 'SELECT id, topic_id, timestamp, data FROM messages WHERE id >= ? ORDER BY id'


def _sqlite_rows(conn: sqlite3.Connection) -> tuple[list, int]:
    rows, errors, next_id = [], 0, -2 ** 63

    def keep(row) -> None:
        nonlocal next_id
        rowid, tid, t_ns, blob = row
        if rowid < next_id:   # a damaged b-tree can lead back: treat as an error
            raise sqlite3.DatabaseError('rowid order broken')
        next_id = rowid + 1
        if isinstance(blob, bytes) and isinstance(t_ns, int):
            rows.append((t_ns, tid, memoryview(blob)))

    while True:
        try:
            for row in conn.execute(_ROWS, (next_id,)):
                keep(row)
            return rows, errors
        except _SQLITE_ERRORS:
            errors += 1
        # Python's cursor drops the row before a failing step: read that one alone
        # (LIMIT 1 stops before sqlite moves to the next, damaged page).
        try:
            row = conn.execute(_ROWS + ' LIMIT 1', (next_id,)).fetchone()
            if row is not None:
                keep(row)
                continue
        except _SQLITE_ERRORS:
            pass
        found = _next_seekable(conn, max(next_id, 0))
        if found is None:
            return rows, errors
        next_id = found
