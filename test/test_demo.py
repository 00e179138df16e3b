"""The README's main command, end to end: suite + recorder + grasp sequence -> outputs."""
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from logspiral_ros.tools import demo
from logspiral_ros.tools.bag import bag_summary
from ros_helpers import ROOT, grasp_attempts, kill_after

pytestmark = pytest.mark.ros


def _demo(out):
    proc = subprocess.run([sys.executable, '-m', 'logspiral_ros', 'demo', '--out', str(out),
                           '--hold', '0.5'], cwd=ROOT, capture_output=True, text=True,
                          timeout=150)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc, json.loads((out / 'summary.json').read_text())


def test_demo_writes_bag_plots_and_summary(tmp_path):
    out = tmp_path / 'demo'
    proc, summary = grasp_attempts(lambda: _demo(out), lambda r: r[1]['grasp_held'])
    assert summary['diameter_m'] == 0.04
    assert summary['contact_detected'] is True, proc.stdout  # felt from the motor current
    assert summary['hold_tension_n'] > 1.0               # and the controller holds on
    assert summary['grasp_held'] is True, proc.stdout      # the scooped object is held
    assert summary['grasp']['contacts'] >= 3 and 'grasp held: yes' in proc.stdout
    assert 0.0 < summary['time_to_grasp_s'] < summary['closed_after_s'] + 0.5
    assert summary['release_settling_time_s'] is not None   # free-space step back
    assert summary['grasp']['center_m'][0] < 0.1          # carried towards the base
    for name in summary['plots']:
        assert (out / name).read_bytes()[:4] == b'\x89PNG'
    assert {'tip_position.png', 'position_error.png', 'tip_velocity.png',
            'configurations.png'} <= set(summary['plots'])
    topics = bag_summary(out / 'bag').topics
    for topic in ('/demo/grasp/tip', '/demo/grasp/error', '/demo/motor/joint_states',
                  '/demo/joint_states', '/demo/robot_description', '/demo/sim/grasp'):
        assert topics[topic].count > 0, topic
    assert topics['/demo/motor/joint_states'].count > 1000   # ~1 kHz for seconds


def test_demo_rejects_bad_diameter():
    proc = subprocess.run([sys.executable, '-m', 'logspiral_ros', 'demo', '--diameter', '0.5'],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and '--diameter' in proc.stderr
    assert proc.stderr.count('\n') == 1


def test_the_demo_niced_kinematics_is_the_node_itself_and_ends_on_sigint():
    """``nice`` execs the node (same pid, lower priority): Ctrl-C still reaches it and it
    ends cleanly, and the driver's process is not the one niced."""
    proc = subprocess.Popen(demo.command('kinematics', *demo.ros_args('kinematics')), cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        with kill_after(60.0, [proc]):
            for line in proc.stderr:             # blocks until the node runs
                if 'publishing at' in line:
                    break
        argv = Path(f'/proc/{proc.pid}/cmdline').read_bytes().split(b'\0')
        assert argv[0] == sys.executable.encode() and b'kinematics' in argv   # nice exec'd it
        assert os.getpriority(os.PRIO_PROCESS, proc.pid) == min(os.nice(0) + 10, 19)
        assert demo.command('bringup')[0] == sys.executable
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


class _Proc:
    """A process stand-in for demo.stop_all: its first wait may be cut by a Ctrl-C."""

    def __init__(self, name: str, log: list, interrupt: bool = False) -> None:
        self.name, self.log, self.interrupt, self.ended = name, log, interrupt, False

    def poll(self):
        return 0 if self.ended else None

    def send_signal(self, sig) -> None:
        self.log.append((self.name, sig))

    def wait(self, timeout=None):
        if self.interrupt:
            self.interrupt = False
            raise KeyboardInterrupt
        self.ended = True
        return 0

    def kill(self) -> None:
        self.log.append((self.name, 'kill'))


@pytest.mark.unit
def test_a_ctrl_c_while_the_suite_stops_stops_it_all_then_ends_the_demo():
    log = []
    procs = [_Proc('recorder', log), _Proc('kinematics', log, interrupt=True),
             _Proc('rig', log)]
    with pytest.raises(KeyboardInterrupt):
        demo.stop_all(procs)
    assert all(p.ended for p in procs)                    # every one waited for, in order
    # the interrupted one asked again (another SIGINT: a node ends on any of them)
    assert [name for name, _ in log] == ['recorder', 'kinematics', 'kinematics', 'rig']
