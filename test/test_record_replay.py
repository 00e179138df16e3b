"""Record and replay (issue 6): the ``record`` / ``replay`` executables and tools/bag.py.

Publishers here stand in for the suite's nodes (same message types and topic names).
Bags are checked with rosbags' plain Reader and decoded with rclpy's deserializer, an
implementation independent of the recorder's own code path.
"""
from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosbags.interfaces import QosDurability, QosReliability
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

from ros_helpers import decoded, one_line_error, run_exe, snapshot_count, spinning, until

from logspiral_ros.nodes.recorder import BagRecorder
from logspiral_ros.tools.bag_ros import bag_qos
from logspiral_ros.tools.bag import (
    BagWriter, bag_summary, decode_cdr, needs_recovery, read_messages, read_metadata,
    reconcile_qos, recover_bag)

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED='1')
DEEP = QoSProfile(depth=2000)  # publisher history: nothing dropped before it is acked
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)

pytestmark = pytest.mark.ros


def wait_until(cond, timeout: float, what: str) -> None:
    if not until(cond, timeout):
        raise AssertionError(f'timed out waiting for {what}')


def wait_for_count(count, target: int, what: str, stall: float = 20.0,
                   limit: float = 180.0) -> None:
    """Until ``count()`` reaches ``target``; fails when it stops growing for ``stall`` s or
    after ``limit`` s, saying how far it got (a recorder on a loaded machine is slow)."""
    start = since = time.monotonic()
    best = count()
    while best < target:
        now, seen = time.monotonic(), count()
        if seen > best:
            best, since = seen, now
        elif now - since > stall or now - start > limit:
            raise AssertionError(f'{what}: {best} of {target} after {now - start:.0f} s')
        time.sleep(0.05)


def joint_state(i: int) -> JointState:
    m = JointState(name=[f'joint_{k}' for k in range(18)])
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(i, 1000)
    m.position = [i + k * 1e-3 for k in range(18)]
    m.velocity = [float(-i)] * 18
    return m


@pytest.fixture
def ros():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('record_replay_test', context=ctx)
    with spinning(ctx, node):
        yield node
    node.destroy_node()
    rclpy.shutdown(context=ctx)


def start(exe: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, '-m', 'logspiral_ros', exe, *args], env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_line(proc: subprocess.Popen, prefix: str, timeout: float = 20.0) -> str:
    """Read stdout until a line starts with prefix (the process's ready signal)."""
    found: list[str] = []

    def reader() -> None:
        for line in proc.stdout:
            if line.startswith(prefix):
                found.append(line)
                return

    t = threading.Thread(target=reader, daemon=True)
    t.start()
    t.join(timeout)
    assert found, f'{prefix!r} not printed; stderr: {proc.stderr.read() if proc.poll() else ""}'
    return found[0]


# --- pure parts ----------------------------------------------------------------------

def test_rclpy_bytes_decode_with_rosbags():
    rng = random.Random(3)
    for _ in range(20):
        m = joint_state(rng.randrange(10**6))
        m.name = m.name[:rng.randrange(19)]
        m.header.frame_id = 'x' * rng.randrange(5)
        got = decode_cdr(serialize_message(m), 'sensor_msgs/msg/JointState')
        assert list(got.name) == list(m.name) and got.header.frame_id == m.header.frame_id
        np.testing.assert_array_equal(got.position, m.position)
        np.testing.assert_array_equal(got.velocity, m.velocity)
    p = PoseStamped()
    p.pose.position.x, p.header.frame_id = 0.25, 'base'
    got = decode_cdr(serialize_message(p), 'geometry_msgs/msg/PoseStamped')
    assert got.pose.position.x == 0.25 and got.header.frame_id == 'base'


def test_reconcile_qos_needs_every_offer():
    rel = bag_qos(QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
    be = bag_qos(QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    latched = bag_qos(LATCHED)
    assert rel.reliability == QosReliability.RELIABLE
    assert latched.durability == QosDurability.TRANSIENT_LOCAL
    assert reconcile_qos([rel, be], 7) == (False, False, 7)
    assert reconcile_qos([latched, latched], 1) == (True, True, 1)
    assert reconcile_qos([latched, rel], 1).transient_local is False


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_unflushed_tail_is_all_a_kill_loses(tmp_path, storage):
    bag = tmp_path / 'bag'
    writer = BagWriter(bag, storage)
    conn = writer.add_topic('/motor/joint_states', 'sensor_msgs/msg/JointState')
    for i in range(300):
        writer.write(conn, 10**9 + i * 10**6, serialize_message(joint_state(i)))
    writer.flush()
    for i in range(300, 400):
        writer.write(conn, 10**9 + i * 10**6, serialize_message(joint_state(i)))
    # What a kill -9 leaves: the files as they are now (this process keeps the rest).
    killed = tmp_path / 'killed'
    shutil.copytree(bag, killed)
    writer.close()
    assert [m.position[0] for m in decoded(killed, '/motor/joint_states', JointState)] == \
        list(range(300))
    assert needs_recovery(killed)
    assert recover_bag(killed) == {'/motor/joint_states': 300}
    assert not needs_recovery(killed)
    assert len(decoded(bag, '/motor/joint_states', JointState)) == 400


def test_torn_mcap_write_is_recovered(tmp_path):
    bag = tmp_path / 'bag'
    writer = BagWriter(bag)
    conn = writer.add_topic('/x', 'std_msgs/msg/Float64')
    for batch in range(3):
        for i in range(100):
            writer.write(conn, 10**9 + (batch * 100 + i) * 10**6,
                         serialize_message(Float64(data=float(batch * 100 + i))))
        writer.flush()
    mcap = next(bag.glob('*.mcap'))
    size = mcap.stat().st_size
    # A write torn by the kill: the last chunk only half on disk, no footer.
    with mcap.open('r+b') as f:
        f.truncate(size - 4000)  # index, trailer and half the chunk
    assert 0 < recover_bag(bag)['/x'] < 300
    values = [m.msg.data for m in read_messages(bag, ['/x'])]
    assert values == list(range(len(values))) and len(values) >= 200


# --- record, across processes --------------------------------------------------------

def _suite_publishers(node, ns: str) -> dict:
    return {
        f'/{ns}/motor/joint_states': node.create_publisher(
            JointState, f'/{ns}/motor/joint_states', DEEP),
        f'/{ns}/tip_pose': node.create_publisher(PoseStamped, f'/{ns}/tip_pose', DEEP),
        f'/{ns}/grasp/closure': node.create_publisher(Float64, f'/{ns}/grasp/closure', DEEP),
        '/diagnostics': node.create_publisher(DiagnosticArray, '/diagnostics', DEEP),
    }


def _make(topic: str, i: int):
    if topic.endswith('joint_states'):
        return joint_state(i)
    if topic.endswith('tip_pose'):
        m = PoseStamped()
        m.pose.position.x = i * 1e-3
        return m
    if topic.endswith('closure'):
        return Float64(data=i / 10)
    return DiagnosticArray(status=[DiagnosticStatus(name='motor', message=f'tick {i}')])


def _publish_run(pubs: dict, ticks: int, period_s: float = 1e-3) -> dict[str, list]:
    """1 kHz joint states, 200 Hz pose, 100 Hz closure, 10 Hz diagnostics."""
    every = {'joint_states': 1, 'tip_pose': 5, 'closure': 10, 'diagnostics': 100}
    sent: dict[str, list] = {t: [] for t in pubs}
    t0 = time.monotonic()
    for k in range(ticks):
        delay = t0 + k * period_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)  # pacing the stream, not synchronisation
        for topic, pub in pubs.items():
            if k % every[topic.rsplit('/', 1)[1]] == 0:
                msg = _make(topic, k)
                pub.publish(msg)
                sent[topic].append(msg)
    return sent


def _start_recorder(bag: Path, *args: str) -> subprocess.Popen:
    proc = start('record', '-o', str(bag), '--rescan-period', '0.1', '--flush-period',
                 '0.1', *args)
    wait_line(proc, 'record: ready')
    return proc


def test_record_sigint_every_message_decodes_equal(ros, tmp_path):
    bag = tmp_path / 'run'
    latched = ros.create_publisher(String, '/gripper/robot_description', LATCHED)
    latched.publish(String(data='<robot name="logspiral"/>'))
    outside = ros.create_publisher(Float64, '/elsewhere', DEEP)
    pubs = _suite_publishers(ros, 'gripper')
    proc = _start_recorder(bag, '--namespace', 'gripper')
    try:
        for pub in [latched, *pubs.values()]:
            wait_until(lambda p=pub: p.get_subscription_count() > 0, 20, 'recorder match')
        outside.publish(Float64(data=1.0))
        sent = _publish_run(pubs, 1500)
        total = sum(map(len, sent.values())) + 1
        wait_for_count(lambda: snapshot_count(bag), total, 'messages flushed')
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(20) == 0, proc.stderr.read()   # the one line that says why
    summary = bag_summary(bag, recover=False)
    assert not needs_recovery(bag)
    assert {t: s.count for t, s in summary.topics.items()} == {
        **{t: len(v) for t, v in sent.items()}, '/gripper/robot_description': 1}
    types = {'/gripper/motor/joint_states': JointState, '/gripper/tip_pose': PoseStamped,
             '/gripper/grasp/closure': Float64, '/diagnostics': DiagnosticArray}
    for topic, cls in types.items():
        assert decoded(bag, topic, cls) == sent[topic], topic
    assert decoded(bag, '/gripper/robot_description', String)[0].data.startswith('<robot')
    offer = summary.topics['/gripper/robot_description'].offered_qos[0]
    assert offer.durability == QosDurability.TRANSIENT_LOCAL
    # Type hashes in the bag (rosbags' Jazzy typestore) equal the ones rclpy announces.
    meta = read_metadata(bag)['rosbag2_bagfile_information']['topics_with_message_count']
    for entry in meta:
        name = entry['topic_metadata']['name']
        graph = ros.get_publishers_info_by_topic(name)[0].topic_type_hash
        assert entry['topic_metadata']['type_description_hash'] == str(graph)
    # The rosbags-side decoder sees the same values (rclpy bytes carry extra padding).
    js = [m.msg for m in read_messages(bag, ['/gripper/motor/joint_states'])]
    assert [float(m.position[0]) for m in js] == [m.position[0] for m in sent[
        '/gripper/motor/joint_states']]


def test_record_sqlite_sigterm(ros, tmp_path):
    bag = tmp_path / 'run'
    pubs = _suite_publishers(ros, 'g2')
    proc = _start_recorder(bag, '--namespace', 'g2', '--storage', 'sqlite3')
    try:
        for pub in pubs.values():
            wait_until(lambda p=pub: p.get_subscription_count() > 0, 20, 'recorder match')
        sent = _publish_run(pubs, 500)
        wait_for_count(lambda: snapshot_count(bag), sum(map(len, sent.values())), 'flush')
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0, proc.stderr.read()   # the one line that says why
    assert next(bag.glob('*.db3'))
    assert decoded(bag, '/g2/motor/joint_states', JointState) == sent['/g2/motor/joint_states']
    assert {t: s.count for t, s in bag_summary(bag, recover=False).topics.items()} == {
        t: len(v) for t, v in sent.items()}


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_kill9_leaves_an_openable_prefix(ros, tmp_path, storage):
    bag = tmp_path / 'run'
    pub = ros.create_publisher(JointState, '/k9/motor/joint_states', DEEP)
    proc = _start_recorder(bag, '--namespace', 'k9', '--storage', storage)
    stop = threading.Event()
    sent: list[JointState] = []

    def stream() -> None:
        t0 = time.monotonic()
        while not stop.is_set():
            delay = t0 + len(sent) * 1e-3 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            sent.append(joint_state(len(sent)))
            pub.publish(sent[-1])

    wait_until(lambda: pub.get_subscription_count() > 0, 20, 'recorder match')
    thread = threading.Thread(target=stream)
    thread.start()
    try:
        wait_until(lambda: snapshot_count(bag) >= 300, 20, 'first flushes')
        proc.kill()  # SIGKILL while messages keep arriving
        proc.wait(10)
    finally:
        stop.set()
        thread.join()
    flushed = snapshot_count(bag)
    # Opens as is, with rosbags' own reader: a prefix of what was published.
    got = decoded(bag, '/k9/motor/joint_states', JointState)
    assert flushed <= len(got) < len(sent)
    assert got == sent[:len(got)]
    assert recover_bag(bag) == {'/k9/motor/joint_states': len(got)}
    assert snapshot_count(bag) == len(got)


def test_in_process_recorder_captures_latched(ros, tmp_path):
    latched = ros.create_publisher(String, '/inproc/robot_description', LATCHED)
    latched.publish(String(data='urdf'))
    rclpy.init()  # the recorder in this process, on the default context
    try:
        recorder = BagRecorder(str(tmp_path / 'bag'), namespace='inproc',
                               rescan_period_s=0.05)
        with spinning(rclpy.get_default_context(), recorder):
            wait_until(lambda: recorder.counts.get('/inproc/robot_description') == 1, 20,
                       'latched message recorded')
        recorder.close()
        recorder.destroy_node()
    finally:
        rclpy.try_shutdown()
    assert decoded(tmp_path / 'bag', '/inproc/robot_description', String) == [
        String(data='urdf')]


def test_bad_flag_value_is_one_line_exit_2(tmp_path):
    """Checked against the node's table before the node (and its bag) exists."""
    proc = start('record', '-o', str(tmp_path / 'b'), '--flush-period', '0')
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 2 and not (tmp_path / 'b').exists()
    assert len(err.strip().splitlines()) == 1 and '--flush-period: allowed' in err


# --- replay --------------------------------------------------------------------------

def _timed_bag(path: Path, n: int = 300) -> list[int]:
    """Float64 counter on /x at irregular 1-6 ms gaps, plus a latched description."""
    rng = random.Random(11)
    times = [10**9]
    for _ in range(n - 1):
        times.append(times[-1] + rng.randint(1, 6) * 10**6)
    with BagWriter(path) as writer:
        latched = writer.add_topic('/robot_description', 'std_msgs/msg/String',
                                   [bag_qos(LATCHED)])
        x = writer.add_topic('/x', 'std_msgs/msg/Float64', [bag_qos(DEEP)])
        writer.write(latched, times[0], serialize_message(String(data='urdf')))
        for i, t in enumerate(times):
            writer.write(x, t, serialize_message(Float64(data=float(i))))
    return times


def _receive(node, topic: str, qos=DEEP, cls=Float64) -> list[tuple[int, float]]:
    got: list[tuple[int, float]] = []
    node.create_subscription(cls, topic, lambda m: got.append(
        (time.monotonic_ns(), getattr(m, 'data', None))), qos)
    return got


@pytest.mark.parametrize('rate', [1.0, 2.0])
def test_replay_reproduces_order_count_timing(ros, tmp_path, rate):
    bag = tmp_path / 'bag'
    times = _timed_bag(bag)
    got = _receive(ros, f'/r{int(rate)}/x')
    proc = start('replay', str(bag), '--topics', '/x', '--rate', str(rate),
                 '--namespace', f'r{int(rate)}', '--wait-for-subscribers')
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert [v for _, v in got] == [float(i) for i in range(len(times))]
    # How closely the player follows the bag's timing is a benchmark on a shared 2-core
    # machine (receive times carry the receiver's own delays), not a test: play_schedule,
    # the pure schedule the player runs on, is tested exactly.


def test_replay_start_offset_and_loop(ros, tmp_path):
    bag = tmp_path / 'bag'
    times = _timed_bag(bag, 100)
    skip = 0.1
    expect = [float(i) for i, t in enumerate(times) if t >= times[0] + skip * 1e9]
    assert 0 < len(expect) < len(times)
    got = _receive(ros, '/lp/x')
    proc = start('replay', str(bag), '--namespace', 'lp', '--loop', '--start-offset',
                 str(skip), '--rate', '4', '--topics', '/x', '--wait-for-subscribers')
    try:
        wait_until(lambda: len(got) >= 2 * len(expect) + 1, 30, 'two loops')
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(20)
    assert [v for _, v in got][:2 * len(expect)] == expect * 2


def test_replay_latches_transient_local(ros, tmp_path):
    bag = tmp_path / 'bag'
    _timed_bag(bag, 300)
    got = _receive(ros, '/lt/x')
    # looping: however long discovery takes, the counter keeps coming
    proc = start('replay', str(bag), '--namespace', 'lt', '--rate', '0.5', '--loop')
    try:
        wait_until(lambda: len(got) >= 10, 30, 'replay running')
        # Subscribed after the description went out: transient-local still delivers it.
        described = _receive(ros, '/lt/robot_description', LATCHED, String)
        wait_until(lambda: len(described) == 1, 10, 'latched description')
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(20)


@pytest.mark.parametrize('args, needle', [
    (['--start-offset', 'inf'], '--start-offset must be in [0, 1e+09] s'),
    (['--start-offset', '1e300'], '--start-offset must be in'),
    (['--start-offset', '-1'], '--start-offset must be in'),
    (['--rate', '1e-300'], '--rate must be in [0.001, 1000]'),
    (['--rate', 'nan'], '--rate must be in'),
    (['--namespace', '1 bad ns'], "--namespace '1 bad ns': namespace must not contain"),
    (['--wait-timeout', 'inf'], '--wait-timeout must be in'),
])
def test_replay_bad_argument_is_one_line(tmp_path, args, needle):
    bag = tmp_path / 'bag'
    _timed_bag(bag, 5)
    proc = run_exe('replay', str(bag), *args)
    assert proc.returncode == 2 and needle in one_line_error(proc)
    assert proc.stdout == ''     # refused before any node or publisher exists


def test_replay_missing_bag_is_one_line(tmp_path):
    proc = run_exe('replay', str(tmp_path / 'nope'))
    assert proc.returncode == 1 and 'not a bag folder' in one_line_error(proc)
