"""Ctrl-C the way it really arrives: a terminal sends SIGINT to the whole foreground process
group, and ``ros2 launch`` forwards another one to each node (a user may press it again).
Every node must end cleanly (exit code 0, no traceback) and the driver must still zero the
motor, wherever in its clean-up a repeated signal lands."""
import os
import signal
import subprocess
import sys
import time

import pytest

from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader
from std_msgs.msg import Float64

from logspiral_ros.tools.bag import BagWriter
from logspiral_ros.tools.bag_ros import bag_qos
from ros_helpers import ROOT, decoded, kill_after, sim_driver_file, snapshot_count, until

pytestmark = pytest.mark.ros

READY = {'driver': 'motors [', 'kinematics': 'publishing at', 'controller': 'control '}


def _foreground_child() -> None:
    # as in a terminal's foreground job: SIGINT at its default, whatever the test runner had
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _popen(group: int, *argv: str, stdout=subprocess.PIPE) -> subprocess.Popen:
    """``python -m logspiral_ros ARGV`` in process group ``group`` (0: a new one, led by it)
    as a terminal's foreground job would run it."""
    return subprocess.Popen(
        [sys.executable, '-m', 'logspiral_ros', *argv], cwd=ROOT,
        env=dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED='1'), stdout=stdout,
        stderr=subprocess.PIPE, text=True, process_group=group,
        preexec_fn=_foreground_child)


def _start(exe: str, group: int, *args: str) -> subprocess.Popen:
    return _popen(group, exe, '--ros-args', *args, stdout=subprocess.DEVNULL)


def _wait_ready(stream, needle: str) -> list[str]:
    """The lines of ``stream`` up to the one that says ``needle`` (the process runs)."""
    lines = []
    for line in stream:                 # blocks until the process says it runs
        lines.append(line)
        if needle in line:
            return lines
    raise AssertionError(f'exited before it was ready: {"".join(lines)}')


def _ctrl_c_until_gone(group: int, procs, signals: int = 3000) -> None:
    """The terminal's Ctrl-C to process group ``group``, then repeated ones until every one
    of ``procs`` is gone, so that one lands in each phase of their clean-up (bounded: about
    a millisecond apart)."""
    for _ in range(signals):
        if all(p.poll() is not None for p in procs):
            return
        try:
            os.killpg(group, signal.SIGINT)
        except ProcessLookupError:
            return
        time.sleep(0.001)     # paces the injected signals; nothing waits on it


def test_ctrl_c_twice_to_the_process_group_ends_every_node_cleanly(tmp_path):
    driver = _start('driver', 0, '--params-file', str(ROOT / 'config/driver_sim.yaml'),
                    '--params-file', str(sim_driver_file(tmp_path)))
    procs = {'driver': driver,
             'kinematics': _start('kinematics', driver.pid),
             'controller': _start('controller', driver.pid)}
    logs = {}
    # a node that hangs before it is ready must not hang the suite: killed after 90 s
    with kill_after(90.0, procs.values()):
        try:
            logs = {exe: _wait_ready(p.stderr, READY[exe]) for exe, p in procs.items()}
        finally:
            _ctrl_c_until_gone(driver.pid, procs.values())
            for exe, p in procs.items():
                _, rest = p.communicate(timeout=30)
                logs[exe] = ''.join(logs.get(exe, [])) + rest
    for exe, p in procs.items():
        assert p.returncode == 0, (exe, logs[exe])
        assert 'Traceback' not in logs[exe] and 'KeyboardInterrupt' not in logs[exe], logs[exe]
    assert 'zero frames sent on 0x1FE' in logs['driver']


def test_ctrl_c_twice_ends_record_and_replay_cleanly_with_a_readable_bag(tmp_path):
    """The bag tools under the same signals: replay between two messages (its schedule's
    wait), record while it writes; both exit 0 without a traceback, and the bag record
    wrote is closed (its metadata counts what it holds)."""
    source, recorded = tmp_path / 'source', tmp_path / 'recorded'
    with BagWriter(source) as writer:   # 300 s of a 10 Hz counter: longer than the test may
        x = writer.add_topic('/x', 'std_msgs/msg/Float64', [bag_qos(QoSProfile(depth=10))])
        for i in range(3000):
            writer.write(x, 10**9 + i * 10**8, serialize_message(Float64(data=float(i))))
    record = _popen(0, 'record', '-o', str(recorded), '--namespace', 'sig', '--flush-period',
                    '0.1')
    replay = _popen(record.pid, 'replay', str(source), '--namespace', 'sig')
    procs = {'record': (record, 'record: ready'), 'replay': (replay, 'replay: playing')}
    logs = {}
    with kill_after(90.0, [record, replay]):
        try:
            for name, (proc, ready) in procs.items():
                logs[name] = ''.join(_wait_ready(proc.stdout, ready))
            assert until(lambda: snapshot_count(recorded) > 10, 30.0), 'nothing recorded'
        finally:
            _ctrl_c_until_gone(record.pid, [record, replay])
            for name, (proc, _) in procs.items():
                out, err = proc.communicate(timeout=30)
                logs[name] = logs.get(name, '') + out + err
    for name, (proc, _) in procs.items():
        assert proc.returncode == 0, (name, logs[name])
        assert 'Traceback' not in logs[name] and 'KeyboardInterrupt' not in logs[name], logs
    # ended by the signals, not by the bag's end (a replay that ignored them would be
    # killed by kill_after, or say done after 3000)
    assert 'replay: interrupted after' in logs['replay'] and 'done' not in logs['replay']
    counted = snapshot_count(recorded)
    assert counted > 10 and counted == sum(1 for _ in decoded(recorded, '/sig/x', Float64))


def test_ctrl_c_ends_the_demo_with_one_line_and_no_process_left(tmp_path):
    """The demo in a terminal: Ctrl-C (and more of them) while the suite runs stops every
    process it started, closes the bag, says so in one line, exit 130; no traceback."""
    demo = _popen(0, 'demo', '--out', str(tmp_path / 'demo'))
    lines = []
    with kill_after(120.0, [demo]):
        try:
            lines = _wait_ready(demo.stdout, '] closed ')   # it closed, it holds
        finally:
            _ctrl_c_until_gone(demo.pid, [demo], signals=1000)
            out, err = demo.communicate(timeout=60)

    def group_gone() -> bool:
        try:
            os.killpg(demo.pid, 0)
        except ProcessLookupError:
            return True
        return False
    assert '] closed ' in ''.join(lines), ''.join(lines) + out + err
    assert demo.returncode == 130, err
    assert err.strip().splitlines()[-1].startswith('demo: interrupted'), err
    assert 'Traceback' not in err and 'KeyboardInterrupt' not in err, err
    assert until(group_gone, 10.0), 'a process of the suite outlived the demo'
    bag = tmp_path / 'demo' / 'bag'
    with Reader(bag) as reader:          # closed: it opens, and its metadata counts it all
        assert 0 < snapshot_count(bag) == sum(1 for _ in reader.messages())
