"""The loop process (``ros/loop_process.py``): the driver's bus, ``Driver`` and the fast
path's controller loop in a process without ROS, relayed to the nodes of its parent; its
outbox never blocks the CAN thread; faults on either side end cleanly (the motor zeroed)."""
import io
import os
import pickle
import signal
import subprocess
import sys
import textwrap
import threading

import pytest

from logspiral_ros.hardware.driver_core import ConfigError
from logspiral_ros.ros.loop_process import BusSpec, LoopProcess, Outbox
from logspiral_ros.sim.child_process import ChildGone
from ros_helpers import ROOT, children, ended, start_node, stop_nodes, until


def _drain(fd: int) -> list:
    """Every pickle the pipe holds now (the writer's end still open)."""
    os.set_blocking(fd, False)
    data = b''
    while True:
        try:
            chunk = os.read(fd, 1 << 16)
        except BlockingIOError:
            break
        if not chunk:
            break
        data += chunk
    messages, stream = [], io.BytesIO(data)
    while stream.tell() < len(data):
        messages.append(pickle.load(stream))
    return messages


def test_a_post_into_a_full_pipe_is_dropped_whole_and_never_waits():
    read_end, write_end = os.pipe()
    try:
        out = Outbox(write_end)
        posted = 0
        while out.dropped == 0:          # the pipe fills; then posts are refused
            out.post(('feedback', 'm', float(posted), 'x' * 200))
            posted += 1
        out.post(('feedback', 'm', -1.0, 'x' * 200))          # the same size: refused too
        assert out.dropped == 2 and not out.pending
        got = _drain(read_end)
        # whatever went in is whole and in order; nothing of the refused ones
        assert [m[2] for m in got] == [float(i) for i in range(posted - 1)]
        out.answer(('ok', 'reply'))      # room again: the answer goes in
        assert _drain(read_end) == [('ok', 'reply')]
    finally:
        os.close(read_end)
        os.close(write_end)


def test_a_post_while_an_answer_is_written_goes_out_with_the_next_write():
    read_end, write_end = os.pipe()
    try:
        out = Outbox(write_end)
        with out.lock:                   # an answer being written: the post may not wait
            out.post(('feedback', 'm', 1.0, None))
            assert list(out.pending)
        out.answer(('ok', 2))
        assert _drain(read_end) == [('feedback', 'm', 1.0, None), ('ok', 2)]   # in order
        assert out.dropped == 0
    finally:
        os.close(read_end)
        os.close(write_end)


def test_a_post_over_pipe_buf_written_partly_is_finished_whole(monkeypatch):
    """A post over PIPE_BUF (a traceback's log line) may be written partly by a
    non-blocking write: the rest follows before anything else, so the stream stays
    whole (the kernel's short write injected)."""
    import types
    from logspiral_ros.ros import loop_process
    short = []

    def write(fd: int, data) -> int:
        if len(data) > 4096 and not short:       # the first big write: half of it
            short.append(len(data))
            return os.write(fd, bytes(data[:len(data) // 2]))
        return os.write(fd, data)
    monkeypatch.setattr(loop_process, 'os', types.SimpleNamespace(
        write=write, set_blocking=os.set_blocking))
    read_end, write_end = os.pipe()
    try:
        out = Outbox(write_end)
        out.post(('log', 'x' * 10000))
        out.post(('feedback', 'm', 1.0, None))
        assert short and out.dropped == 0
        assert _drain(read_end) == [('log', 'x' * 10000), ('feedback', 'm', 1.0, None)]
    finally:
        os.close(read_end)
        os.close(write_end)


def test_the_child_imports_no_rclpy():
    code = ('import sys, logspiral_ros.ros.loop_process; '
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy'))")
    proc = subprocess.run([sys.executable, '-c', code], cwd=ROOT, capture_output=True,
                          text=True, timeout=60, env={**os.environ, 'PYTHONPATH': str(ROOT)})
    assert proc.returncode == 0 and proc.stdout.strip() == '[]', proc.stderr


# --- against a simulated rig in this process (bare rotor), no ROS -------------------------
def _config():
    from logspiral_ros.hardware import gm6020
    from logspiral_ros.hardware.driver_core import DriverConfig, MotorConfig
    return DriverConfig(motors=(MotorConfig('m', 1, gm6020.Calibration(1, 0.0, 0.741)),),
                        start_enabled=True)


def _process(channel: str, on_feedback=lambda *msg: None, on_log=print) -> LoopProcess:
    """A loop process on the rig's socket ``channel`` (not started)."""
    return LoopProcess(_config(), BusSpec('rig', channel, 1000000, (1,)), 500.0, 0,
                       on_feedback=on_feedback, on_log=on_log)


def _supervisor():
    """The controller node's supervisor of its default parameters (ROS not running)."""
    from logspiral_ros.nodes.controller import SmcController, supervisor_from
    from logspiral_ros.ros.params import check_values
    return supervisor_from(check_values(SmcController.parameter_table(), {}, 'test'))


@pytest.fixture
def rig():
    from logspiral_ros.sim.rig import RigConfig, SimRig
    channel = f'loop-process-test-{os.getpid()}'
    rig = SimRig(RigConfig(channel=channel, motor_ids=(1,), load='inertia', serve=True))
    rig.start()
    yield rig, channel
    rig.stop()


@pytest.fixture
def running(rig):
    """(the rig, a started loop process on it, the samples and log lines it relayed)."""
    sim, channel = rig
    samples, logs = [], []
    process = _process(channel, lambda *msg: samples.append(msg), logs.append)
    try:
        process.start()
        yield sim, process, samples, logs
    finally:
        process.close()


@pytest.mark.slow
def test_commands_reach_the_motor_and_samples_come_back(running):
    sim, process, samples, logs = running
    assert until(lambda: len(samples) > 50, 20.0)
    names = {name for name, _, _ in samples}
    assert names == {'m'} and all(s.names == ('m',) for _, _, s in samples)
    stamps = [s.stamp for _, _, s in samples[-20:]]
    assert stamps == sorted(stamps)
    assert process.command(['m'], [0.3]) is None
    assert until(lambda: sim.emulator.snapshot(1).command_raw > 0, 5.0)
    assert 'nosuch' in process.command(['nosuch'], [0.1])       # the core's refusal
    statuses, bus, enabled = process.diagnostics()
    assert enabled and statuses[0].name == 'm'
    assert bus['rejected_commands'] == 1 and bus['relay_dropped'] == 0
    with pytest.raises(ValueError, match='loop'):               # raised here, child on
        process._call('loop', 'steps')
    assert process.state()['enabled'] is True
    assert process.shutdown() == process.command_ids
    assert until(lambda: sim.emulator.snapshot(1).command_raw == 0, 5.0)
    assert logs == []
    process.close()
    assert process._child.proc.returncode == 0


@pytest.mark.slow
def test_the_controller_loop_runs_in_the_child_on_every_frame(running):
    from logspiral_ros.control.supervisor import Supervisor
    sim, process, _, _ = running
    sup = _supervisor()
    assert isinstance(sup, Supervisor)
    loop = process.host_loop('m', sup, 200.0)
    assert until(lambda: loop.counts()['steps'] > 300, 20.0), loop.report()
    values, _ = loop.report()
    # the steps ran on the child's frames, at their rate (1 kHz), and wrote commands
    assert values['rate_hz'] > 500 and values['latency_p50_ms'] > 0
    assert sup.counts['steps'] == 0                 # the parent's copy never ran
    assert sim.emulator.snapshot(1).commands > 300
    assert loop.command('command_closure', 2.0)[0].warning   # refused, as in process
    loop.command('command_closure', 0.25)
    # what the child's watchdog found and its status come here unasked
    events, statuses = [], []
    assert until(lambda: events.extend(loop.watchdog()) or statuses.append(
        loop.status(changed_only=True)) or any(
            s is not None and s['goal_closure'] == 0.25 for s in statuses), 5.0), statuses
    assert any(e.warning and '2.0' in e.message for e in events), events
    got = []
    assert until(lambda: got.append(loop.take_telemetry()) or got[-1] is not None, 5.0)
    stamp, sample = got[-1]
    assert sample.path is sup.path and sample.tip.shape == (2,)   # the parent's path


@pytest.mark.slow
def test_an_update_that_raises_in_the_child_is_one_line_and_no_more_steps(running):
    """As in process: the child's update raising is one log line and no step after it; the
    samples still come and the runner still answers."""
    sim, process, samples, logs = running
    sup = _supervisor()
    sup._decide = None               # injected: every sample's update raises (TypeError)
    loop = process.host_loop('m', sup, 200.0)
    assert until(lambda: logs, 20.0), 'no log line from the child'
    assert 'the fast-path update raised; detached' in logs[0] and 'TypeError' in logs[0]
    seen = len(samples)
    assert until(lambda: len(samples) > seen + 100, 10.0)        # the child runs on
    assert len(logs) == 1 and loop.counts()['steps'] == 0          # once; no step ran
    assert sim.emulator.snapshot(1).command_raw == 0


@pytest.mark.slow
def test_a_bad_bus_is_the_one_line_config_error():
    with pytest.raises(ConfigError, match="channel: cannot open socketcan 'nosuch0'"):
        LoopProcess(_config(), BusSpec('socketcan', 'nosuch0', 1000000, (1,)), 500.0, 0,
                    on_feedback=lambda *msg: None, on_log=print)


@pytest.mark.slow
def test_a_bus_another_controller_drives_is_refused_and_gets_no_frame(rig):
    """The bus check in the child: ConfigError here, and the child ends without sending
    anything, not even zeros (the other controller's frames are the only ones heard)."""
    import can
    from logspiral_ros.sim.socket_bus import SocketBus
    _, channel = rig
    foreign, listener = SocketBus(channel), SocketBus(channel)
    theirs = can.Message(arbitration_id=0x1FE, data=bytes([0x11] * 8), is_extended_id=False)
    heard, done = [], threading.Event()

    def listen() -> None:            # all along: a socket left unread fills and drops
        while not done.is_set():
            msg = listener.recv(0.05)
            if msg is not None and msg.arbitration_id == 0x1FE:
                heard.append(bytes(msg.data))
    thread = threading.Thread(target=listen)
    thread.start()
    task = foreign.send_periodic(theirs, 0.005)
    try:
        process = _process(channel)
        try:
            with pytest.raises(ConfigError, match=r'^channel: another controller .*0x1FE'):
                process.start()
        finally:
            process.close()
        count = len(heard)
        assert until(lambda: len(heard) > count + 20, 5.0)     # what the close sent is in
    finally:
        task.stop()
        done.set()
        thread.join()
        foreign.shutdown()
        listener.shutdown()
    assert set(heard) == {bytes(theirs.data)}


@pytest.mark.slow
def test_a_killed_child_is_childgone_on_the_next_call(running):
    _, process, _, _ = running
    process._child.proc.kill()
    with pytest.raises(ChildGone, match=r"the driver.s loop process ended \(exit code -9\)"):
        until(lambda: process.state() is None, 5.0)
    with pytest.raises(ChildGone):                  # and every call after it
        process.command(['m'], [0.0])


@pytest.mark.slow
def test_a_child_that_stops_answering_is_killed_and_childgone(running, monkeypatch):
    """A request not answered within its timeout (the child stopped: SIGSTOP) gives the
    child up: killed, ChildGone with its exit code, and on every call after it."""
    from logspiral_ros.ros import loop_process
    _, process, _, _ = running
    assert process.state()['enabled'] is True
    monkeypatch.setattr(loop_process, 'ANSWER_TIMEOUT_S', 0.5)
    pid = process._child.proc.pid
    os.kill(pid, signal.SIGSTOP)
    with pytest.raises(ChildGone, match=r"the driver.s loop process ended \(exit code -9\)"):
        process.state()
    assert ended(pid)
    with pytest.raises(ChildGone):
        process.command(['m'], [0.0])


_PARENT = textwrap.dedent('''
    import sys
    from logspiral_ros.hardware import gm6020
    from logspiral_ros.hardware.driver_core import DriverConfig, MotorConfig
    from logspiral_ros.ros.loop_process import BusSpec, LoopProcess
    # the command held 10 s: only the child's own end can zero it within the test's wait
    config = DriverConfig(motors=(MotorConfig('m', 1, gm6020.Calibration(1, 0.0, 0.741)),),
                          start_enabled=True, command_timeout=10.0)
    process = LoopProcess(config, BusSpec('rig', sys.argv[1], 1000000, (1,)), 500.0, 0,
                          on_feedback=lambda *msg: None, on_log=print)
    process.start()
    assert process.command(['m'], [0.5]) is None
    print(process._child.proc.pid, flush=True)
    sys.stdin.read()
''')


@pytest.mark.slow
def test_the_parents_death_zeroes_the_motor_and_ends_the_child(rig):
    """SIGKILL to the nodes' process: its loop process reads the end of its input, sends
    zeros and ends (no process left holding the motor at its last command)."""
    sim, channel = rig
    parent = subprocess.Popen([sys.executable, '-c', _PARENT, channel], cwd=ROOT,
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                              env={**os.environ, 'PYTHONPATH': str(ROOT)})
    try:
        child = int(parent.stdout.readline())
        assert until(lambda: sim.emulator.snapshot(1).command_raw > 0, 10.0)
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        assert until(lambda: sim.emulator.snapshot(1).command_raw == 0, 10.0)
        assert until(lambda: ended(child), 10.0)
    finally:
        parent.kill()
        parent.wait()


@pytest.mark.ros
def test_the_driver_node_ends_with_one_line_when_its_loop_process_dies():
    """``interface: rig``: the driver's bus and loop live in its loop process; that process
    killed, the node says so and ends (exit 1) instead of running on without a motor."""
    channel = f'loop-death-{os.getpid()}'
    procs = [start_node('sim_rig', ROOT / 'config/gripper.yaml',
                        args=('-p', f'channel:={channel}')),
             start_node('driver', ROOT / 'config/gripper.yaml',
                        args=('-p', 'interface:=rig', '-p', f'channel:={channel}'))]
    driver = procs[1]
    try:
        assert until(lambda: children(driver.pid), 60.0), 'no loop process'
        (child,) = children(driver.pid)
        os.kill(child, signal.SIGKILL)
        driver.wait(30)
    finally:
        errs = stop_nodes(procs)
    lines = [line for line in errs[1].splitlines() if 'loop process' in line]
    assert driver.returncode == 1, errs[1]
    assert lines == ["gm6020_driver: the driver's loop process ended (exit code -9)"], errs[1]
