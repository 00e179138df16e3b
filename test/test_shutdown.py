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

from ros_helpers import ROOT, kill_after, sim_driver_file

pytestmark = pytest.mark.ros

READY = {'driver': 'motors [', 'kinematics': 'publishing at', 'controller': 'control '}


def _foreground_child() -> None:
    # as in a terminal's foreground job: SIGINT at its default, whatever the test runner had
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(exe: str, group: int, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, '-m', 'logspiral_ros', exe, '--ros-args', *args], cwd=ROOT,
        env=dict(os.environ, PYTHONPATH=str(ROOT)), stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE, text=True, process_group=group,
        preexec_fn=_foreground_child)


def _wait_ready(proc: subprocess.Popen, needle: str) -> list[str]:
    lines = []
    for line in proc.stderr:            # blocks until the node logs that it runs
        lines.append(line)
        if needle in line:
            return lines
    raise AssertionError(f'exited before it was ready: {"".join(lines)}')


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
            logs = {exe: _wait_ready(p, READY[exe]) for exe, p in procs.items()}
        finally:
            # The terminal's Ctrl-C, then repeated ones until every node is gone, so that one
            # lands in each phase of the clean-up (bounded: 3000 signals, about 3 s).
            for _ in range(3000):
                if all(p.poll() is not None for p in procs.values()):
                    break
                try:
                    os.killpg(driver.pid, signal.SIGINT)
                except ProcessLookupError:
                    break
                time.sleep(0.001)     # paces the injected signals; nothing waits on it
            for exe, p in procs.items():
                _, rest = p.communicate(timeout=30)
                logs[exe] = ''.join(logs.get(exe, [])) + rest
    for exe, p in procs.items():
        assert p.returncode == 0, (exe, logs[exe])
        assert 'Traceback' not in logs[exe] and 'KeyboardInterrupt' not in logs[exe], logs[exe]
    assert 'zero frames sent on 0x1FE' in logs['driver']
