"""Damaged bags (issue 10): truncated or corrupted storage files of cleanly closed bags open
with every readable message and one line saying what was lost; bad metadata.yaml is one
line. Expected counts come from the bytes of the file (where each payload sits) and from
sqlite's own page map (dbstat), not from the salvage code."""
from __future__ import annotations

import random
import sqlite3
from pathlib import Path

import pytest
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64

from bag_helpers import (
    COUNTER_TOPIC, counter_bag, counter_time_ns, counter_value, damaged_copy, storage_path)
from logspiral_ros.tools.bag import (
    BagError, bag_summary, needs_recovery, read_messages, read_metadata, read_raw)
from ros_helpers import one_line_error, run_exe

N = 2000
CUTS = 20


@pytest.fixture(scope='module', params=['mcap', 'sqlite3'])
def closed_bag(request, tmp_path_factory):
    bag = tmp_path_factory.mktemp(request.param) / 'bag'
    payloads = counter_bag(bag, request.param, N)
    assert not needs_recovery(bag)      # marked closed: recovery must not depend on it
    return bag, payloads


def _payload_ends(data: bytes, payloads: list[bytes]) -> list[int]:
    """Byte just past each message's payload (an MCAP message record ends there)."""
    ends, pos = [], 0
    for p in payloads:
        pos = data.index(p, pos) + len(p)
        ends.append(pos)
    return ends


def _sqlite_full_page_rows(db: Path, cut: int) -> int | None:
    """Rows of messages on leaf pages wholly before cut; None when a page sqlite needs to
    find them (interior, topics) is cut too (then no exact count is claimed)."""
    conn = sqlite3.connect(f'file:{db}?immutable=1', uri=True)
    try:
        page = conn.execute('PRAGMA page_size').fetchone()[0]
        pages = conn.execute("SELECT name, pageno, pagetype, ncell FROM dbstat "
                             "WHERE name IN ('messages', 'topics')").fetchall()
    finally:
        conn.close()
    if any(pageno * page > cut for name, pageno, kind, _ in pages
           if name == 'topics' or kind == 'internal'):
        return None
    return sum(n for name, pageno, kind, n in pages
               if name == 'messages' and kind == 'leaf' and pageno * page <= cut)


def _genuine(messages) -> bool:
    return all(deserialize_message(m.data, Float64).data == counter_value(
        (m.t_ns - counter_time_ns(0)) // 10**6) for m in messages)


@pytest.mark.unit
def test_intact_bag_has_no_damage_line(closed_bag):
    bag, _ = closed_bag
    summary = bag_summary(bag)
    assert summary.damage is None and summary.topics[COUNTER_TOPIC].count == N


@pytest.mark.unit
def test_truncated_at_many_points(closed_bag, tmp_path):
    bag, payloads = closed_bag
    data = storage_path(bag).read_bytes()
    ends = _payload_ends(data, payloads) if bag.parent.name.startswith('mcap') else None
    cuts = sorted(random.Random(5).sample(range(1, len(data)), CUTS - 1)) + [len(data) - 1]
    recovered = []
    for cut in cuts:
        damaged = damaged_copy(bag, tmp_path / 'cut', data[:cut])
        summary = bag_summary(damaged)
        got = list(read_raw(damaged))
        count = summary.topics.get(COUNTER_TOPIC)
        assert len(got) == (count.count if count else 0)
        assert _genuine(got) and [m.t_ns for m in got] == sorted(m.t_ns for m in got)
        if ends is not None:
            assert len(got) == sum(e <= cut for e in ends), cut
        else:
            expected = _sqlite_full_page_rows(storage_path(bag), cut)
            assert expected is None or len(got) == expected, cut
        name = storage_path(bag).name
        assert summary.damage.startswith(f'{name}: damaged at byte ')
        assert summary.damage.endswith(f'recovered {len(got)} of {N} messages '
                                       '(metadata count)')
        recovered.append(len(got))
    assert recovered == sorted(recovered)            # monotone in the cut
    assert recovered[0] < N // 4 and recovered[-1] > N * 0.9


@pytest.mark.unit
@pytest.mark.parametrize('seed', range(12))
def test_corrupted_bytes_never_raise(closed_bag, tmp_path, seed):
    bag, payloads = closed_bag
    data = bytearray(storage_path(bag).read_bytes())
    rng = random.Random(seed)
    hit = []
    for _ in range(3):
        at = rng.randrange(len(data) - 32)
        data[at:at + 32] = rng.randbytes(32)
        hit.append(range(at, at + 32))
    damaged = damaged_copy(bag, tmp_path / 'bad', bytes(data))
    summary = bag_summary(damaged)
    got = list(read_raw(damaged))
    decoded = list(read_messages(damaged))
    assert len(got) == len(decoded) <= N
    # A changed float cannot be detected; everything else recovered is genuine.
    wrong = [m for m in got if not _genuine([m])]
    assert len(wrong) <= 3
    if len(got) < N:
        assert summary.damage is not None and f'recovered {len(got)} of {N}' in summary.damage


@pytest.mark.unit
def test_mcap_resynchronises_after_a_broken_chunk(tmp_path):
    bag = tmp_path / 'bag'
    payloads = counter_bag(bag, 'mcap', N)
    data = bytearray(storage_path(bag).read_bytes())
    ends = _payload_ends(bytes(data), payloads)
    # Break the length field of the chunk holding message 1000 (opcode 0x06 before it).
    chunk = data.rindex(b'\x06', 0, ends[1000] - len(payloads[1000]) - 31)
    while int.from_bytes(data[chunk + 1:chunk + 9], 'little') > len(data):
        chunk = data.rindex(b'\x06', 0, chunk)
    data[chunk + 1:chunk + 9] = (2 ** 40).to_bytes(8, 'little')
    damaged = damaged_copy(bag, tmp_path / 'bad', bytes(data))
    # Without the footer's index (truncated summary), the walk finds the next chunk itself.
    for variant in (bytes(data), bytes(data[:-200])):
        damaged = damaged_copy(bag, tmp_path / 'bad', variant)
        got = list(read_raw(damaged))
        lost = [i for i in range(N) if counter_time_ns(i) not in {m.t_ns for m in got}]
        assert 1000 in lost and 0 < len(lost) <= 100 and _genuine(got)
        assert lost == list(range(lost[0], lost[-1] + 1))   # one chunk, nothing else


@pytest.mark.unit
@pytest.mark.parametrize('text, needle', [
    ('- a\n- b\n', 'got list'),
    ('rosbag2_bagfile_information: {version: 9\n', 'not valid YAML'),
    (None, '(truncated?)'),
    (None, 'version 99 is not supported (rosbag2 metadata versions 1 to 9 are read)'),
])
def test_bad_metadata_is_one_line(tmp_path, text, needle):
    bag = tmp_path / 'bag'
    counter_bag(bag, 'mcap', 10)
    original = (bag / 'metadata.yaml').read_text()
    if text is None and 'truncated' in needle:
        text = original[:original.rindex('\n', 0, len(original) // 3) + 1]
    elif text is None:
        text = original.replace('version: 9', 'version: 99')
    (bag / 'metadata.yaml').write_text(text)
    with pytest.raises(BagError, match='metadata.yaml: ') as err:
        bag_summary(bag)
    assert needle in str(err.value) and '\n' not in str(err.value)
    assert (bag / 'metadata.yaml').read_text() == text     # never rewritten
    assert read_metadata(bag) is None or not needs_recovery(bag)


@pytest.mark.unit
def test_replay_info_on_damaged_and_unreadable_bags(tmp_path):
    bag = tmp_path / 'bag'
    counter_bag(bag, 'mcap', N)
    data = storage_path(bag).read_bytes()
    damaged = damaged_copy(bag, tmp_path / 'cut', data[:len(data) // 2])
    proc = run_exe('replay', str(damaged), '--info')
    assert proc.returncode == 0
    line = one_line_error(proc)
    assert line.startswith('replay: warning: bag.mcap: damaged at byte ') and \
        f'of {N} messages (metadata count)' in line
    count = bag_summary(damaged).topics[COUNTER_TOPIC].count
    assert f'{COUNTER_TOPIC} [std_msgs/msg/Float64] {count}' in proc.stdout
    (damaged / 'metadata.yaml').write_text('[1, 2]\n')
    proc = run_exe('replay', str(damaged), '--info')
    assert proc.returncode == 1 and 'got list' in one_line_error(proc)
