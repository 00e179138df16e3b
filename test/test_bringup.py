"""`bringup`: the suite in one process; two grippers side by side in two namespaces."""
import json
import os
import subprocess
import sys

import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

from ros_helpers import LATCHED, ROOT, Recorder, stop_nodes

pytestmark = pytest.mark.ros


def start_bringup(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, '-m', 'logspiral_ros', 'bringup', *args],
                            cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def motor_position(msg: JointState) -> float:
    return msg.position[0]


def test_two_grippers_side_by_side():
    procs = [start_bringup('--sim', '--namespace', ns) for ns in ('g1', 'g2')]
    probe = Recorder('bringup_probe')
    try:
        for ns in ('g1', 'g2'):
            probe.record(JointState, f'/{ns}/motor/joint_states', motor_position, key=ns)
            probe.record(String, f'/{ns}/grasp/status', lambda m: json.loads(m.data),
                         LATCHED, key=f'{ns}/status')
        closure = probe.node.create_publisher(Float64, '/g1/grasp/closure', 10)
        # both suites up: motors publishing and both controllers commanding
        assert probe.wait(lambda: all(len(probe.rows[ns]) > 100 and probe.rows[f'{ns}/status']
                                      and probe.rows[f'{ns}/status'][-1][1]['running']
                                      for ns in ('g1', 'g2')), 90), \
            [p.stderr.read() if p.poll() is not None else 'running' for p in procs]
        start = {ns: probe.rows[ns][-1][1] for ns in ('g1', 'g2')}
        # the controller has subscribed when the publisher sees it
        assert probe.wait(lambda: closure.get_subscription_count() > 0, 30)
        closure.publish(Float64(data=0.5))
        # half closure is about 1.6 rad of drum: 0.8 rad is unambiguous motion
        assert probe.wait(lambda: probe.rows['g1'][-1][1] - start['g1'] > 0.8, 30)
        assert abs(probe.rows['g2'][-1][1] - start['g2']) < 0.1
        assert all(p.poll() is None for p in procs)
    finally:
        probe.close()
        stop_nodes(procs)
    for p in procs:
        assert p.returncode == 0


@pytest.mark.parametrize('args, code, needle', [
    (['--namespace', 'bad name'], 2, '--namespace'),
    (['--frobnicate'], 2, 'unrecognized'),
    (['--sim', '--hardware'], 2, 'not allowed'),
])
def test_bad_arguments(args, code, needle):
    proc = subprocess.run([sys.executable, '-m', 'logspiral_ros', 'bringup', *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == code
    assert needle in proc.stderr and proc.stderr.count('\n') == 1


def test_bad_parameter_file_exits_1_with_one_line(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**/gm6020_driver:\n  ros__parameters:\n    effort_limit_nm: 50.0\n')
    proc = subprocess.run([sys.executable, '-m', 'logspiral_ros', 'bringup', '--ros-args',
                           '--params-file', str(bad)],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert 'effort_limit_nm' in proc.stderr and 'Traceback' not in proc.stderr


@pytest.mark.parametrize('exe', ['record', 'replay', 'demo', 'bringup', 'model'])
def test_every_executable_bad_flag_is_one_line(exe):
    proc = subprocess.run([sys.executable, '-m', 'logspiral_ros', exe, '--bogus'],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stderr.count('\n') == 1 and 'error:' in proc.stderr
