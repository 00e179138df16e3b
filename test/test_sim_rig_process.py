"""The simulated rig in a process of its own (``sim_rig``) and the driver on its bus
(``interface: rig``): the world outlives a killed driver, a new driver takes over, the
world's child process ends with the rig."""
import os
import signal
import subprocess

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState


from ros_helpers import (
    ROOT, Recorder, children, ended, fifo_allowed, kill_after, start_node, until)

pytestmark = pytest.mark.ros

NS = f'/rig_test_{os.getpid()}'


def _gone(pid: int, timeout: float) -> bool:
    """The process ``pid`` no longer exists (polled until ``timeout``)."""
    return until(lambda: ended(pid), timeout, poll=0.05)


def _driver() -> subprocess.Popen:
    return start_node('driver', ROOT / 'config/gripper.yaml',
                      args=('-r', f'__ns:={NS}', '-p', 'interface:=rig',
                            '-p', 'channel:=rig-test'))


def test_the_world_outlives_a_killed_driver_and_a_new_driver_takes_over():
    probe = Recorder('rig_probe')
    probe.record(JointState, f'{NS}/sim/joint_states', key='truth')
    probe.record(JointState, f'{NS}/motor/joint_states', lambda m: m.position[0], key='motor')
    probe.record(DiagnosticArray, '/diagnostics', lambda m: {
        s.name: (s.hardware_id, {v.key: v.value for v in s.values}) for s in m.status},
        key='diagnostics')
    driver = _driver()                     # first: it waits for the rig (one line)
    first, line = '', ''
    while 'waiting for it' not in line:    # before the rig exists
        line = driver.stderr.readline()
        assert line, 'the driver ended before it waited for the rig'
        first += line
    rig = start_node('sim_rig', ROOT / 'config/gripper.yaml',
                     args=('-r', f'__ns:={NS}', '-p', 'channel:=rig-test'))
    procs = [rig, driver]
    try:
        assert probe.wait(lambda: len(probe.rows['motor']) > 50, 60), 'no feedback via the rig'
        (world_pid,) = children(rig.pid)  # the world's process: motors, plant, socket
        driver.kill()                      # a crash: no zeros, no goodbye
        driver.wait()
        first += driver.stderr.read()
        assert 'no simulated rig on channel' in first and 'waiting for it' in first
        killed = len(probe.snapshot('truth'))
        assert probe.wait(lambda: len(probe.rows['truth']) > killed + 50, 30), \
            'the rig stopped with the driver'
        assert rig.poll() is None
        seen = len(probe.snapshot('motor'))
        driver = _driver()
        procs[1] = driver
        assert probe.wait(lambda: len(probe.rows['motor']) > seen + 50, 60), \
            'the new driver got no feedback'
        world = 'sim_rig: simulated world'
        assert probe.wait(lambda: any(d.get(world, ('',))[0].endswith(f'{NS}/rig-test')
                                      for _, d in probe.rows['diagnostics']), 30), \
            "no simulated world's status on /diagnostics"
        values = next(d[world][1] for _, d in probe.snapshot('diagnostics') if world in d)
        assert set(values) == {'real_time_factor', 'lag_ms', 'lag_lost_ms', 'overruns',
                               'motors_thread'}
        assert float(values['real_time_factor']) > 0.0
        # by default the world's motors under SCHED_FIFO 49 and the driver's CAN thread (in
        # its loop process) under 50 where allowed, only those threads; each says so
        bus = 'gm6020_driver: bus'
        assert probe.wait(lambda: any(bus in d for _, d in probe.rows['diagnostics']), 30)
        can_thread = next(d[bus][1] for _, d in probe.snapshot('diagnostics')
                          if bus in d)['can_thread']
        fifo = fifo_allowed()
        assert (values['motors_thread'], can_thread) == (
            ('SCHED_FIFO 49', 'SCHED_FIFO 50') if fifo else
            ('normal (SCHED_FIFO 49 refused)', 'normal (SCHED_FIFO 50 refused)'))
        (loop_pid,) = children(driver.pid)     # the driver's loop process: its CAN thread
        assert _fifo_threads(rig.pid) == _fifo_threads(driver.pid) == []
        assert _fifo_threads(world_pid) == ([49] if fifo else [])
        assert _fifo_threads(loop_pid) == ([50] if fifo else [])
    finally:
        probe.close()
        for proc in procs[1:] + procs[:1]:   # the driver first: its zeros reach the rig
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                proc.wait(30)
    errs = [p.stderr.read() for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errs
    assert 'zero frames sent on 0x1FE' in errs[1] and 'NOT sent' not in errs[1], errs[1]
    assert 'Traceback' not in errs[0] + errs[1]
    assert _gone(world_pid, 10.0), "the world's process outlived the rig"


def _inertia_rig(channel: str) -> subprocess.Popen:
    """A sim_rig with bare rotors on ``channel``, once it serves (killed after 60 s if it
    never does)."""
    rig = start_node('sim_rig', args=('-r', f'__ns:={NS}', '-p', f'channel:={channel}',
                                      '-p', 'sim.load:=inertia'))
    with kill_after(60.0, [rig]):
        line = ''
        while 'serving' not in line:
            line = rig.stderr.readline()
            assert line, f'the rig on {channel} did not start'
    return rig


def test_a_second_rig_on_the_same_channel_is_one_line():
    first = _inertia_rig('rig-twice')
    try:
        second = subprocess.run(first.args, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                                capture_output=True, text=True, timeout=60)
        assert second.returncode == 1
        assert second.stderr.strip().splitlines() == [
            "sim_rig: channel: cannot serve '" + os.environ.get('ROS_DOMAIN_ID', '0')
            + f":{NS}/rig-twice': Address already in use (another rig has it?)"]
    finally:
        first.send_signal(signal.SIGINT)
        first.wait(30)
    assert first.returncode == 0


def test_a_killed_rig_takes_its_world_along():
    """SIGKILL (no clean-up runs): the world's process ends at the end of its pipe, and
    the channel is free for the next rig."""
    rig = _inertia_rig('rig-killed')
    (world_pid,) = children(rig.pid)
    rig.kill()
    rig.wait()
    assert _gone(world_pid, 10.0), "the world's process outlived its killed node"
    again = _inertia_rig('rig-killed')              # the channel is free
    again.send_signal(signal.SIGINT)
    assert again.wait(30) == 0


def test_a_killed_world_ends_its_rig_with_one_line():
    rig = _inertia_rig('world-killed')
    (world_pid,) = children(rig.pid)
    os.kill(world_pid, signal.SIGKILL)
    assert rig.wait(30) == 1                        # at its next request (the 1 Hz clock)
    assert rig.stderr.read().strip().splitlines()[-1:] == [
        'sim_rig: the simulated world process ended (exit code -9)']


def _fifo_threads(pid: int) -> list[int]:
    """The SCHED_FIFO priorities of the threads of ``pid``."""
    out = []
    for task in os.listdir(f'/proc/{pid}/task'):
        if os.sched_getscheduler(int(task)) == os.SCHED_FIFO:
            out.append(os.sched_getparam(int(task)).sched_priority)
    return sorted(out)


def test_each_process_runs_at_its_own_priority():
    """The rig's motors thread (in the world's process, with the plant) at
    sim.thread_priority, the ROS side of the rig normal, the driver's CAN thread at
    its thread_priority: one no longer sets the other (the simulator need not outrank the
    loop, and a FIFO driver need not bring a FIFO simulator)."""
    if not fifo_allowed():
        pytest.skip('SCHED_FIFO not allowed here (test_realtime covers the warning)')
    procs = [start_node('sim_rig', ROOT / 'config/gripper.yaml',
                        args=('-r', f'__ns:={NS}', '-p', 'channel:=rig-prio',
                              '-p', 'sim.thread_priority:=7'))]
    try:
        with kill_after(60.0, procs):
            procs.append(start_node('driver', ROOT / 'config/gripper.yaml',
                                    args=('-r', f'__ns:={NS}', '-p', 'interface:=rig',
                                          '-p', 'channel:=rig-prio', '-p', 'thread_priority:=9')))
            rig, driver = procs
            for proc, needle in ((rig, 'serving'), (driver, 'motors [')):
                line = ''
                while needle not in line:
                    line = proc.stderr.readline()
                    assert line, f'{proc.args[3]} ended before it ran'
        (world,) = children(rig.pid)
        assert _fifo_threads(rig.pid) == [] and _fifo_threads(world) == [7]
        (loop,) = children(driver.pid)        # the CAN thread is in the loop process
        assert _fifo_threads(driver.pid) == [] and _fifo_threads(loop) == [9]
    finally:
        for proc in reversed(procs):         # the driver first: its zeros reach the rig
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
            proc.wait(30)
    assert [p.returncode for p in procs] == [0, 0]
