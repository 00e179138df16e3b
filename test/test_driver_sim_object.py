"""The driver's simulated object: parameters, and the grasp ground truth on sim/grasp."""
import json
import subprocess
import sys

from std_msgs.msg import String

from ros_helpers import ROOT, Recorder, sim_driver_file, start_node, stop_nodes


def test_sim_grasp_reports_the_object(tmp_path):
    params = sim_driver_file(tmp_path)
    obj = tmp_path / 'object.yaml'
    obj.write_text('/**/gm6020_driver:\n  ros__parameters:\n    sim:\n'
                   '      object_diameter_m: 0.04\n      object_center_m: [0.15, 0.06]\n')
    proc = start_node('driver', ROOT / 'config/driver_sim.yaml', params, obj)
    probe = Recorder('grasp_probe')
    try:
        probe.record(String, 'sim/grasp', lambda m: json.loads(m.data))
        assert probe.wait(lambda: len(probe.rows['sim/grasp']) >= 3, 30), \
            proc.stderr.read() if proc.poll() is not None else 'no sim/grasp'
        report = probe.rows['sim/grasp'][-1][1]
        assert set(report) == {'contacts', 'enclosed', 'tension', 'held'}
        # straight gripper, object clear of it: nothing touches, nothing is held
        assert report['contacts'] == 0 and report['held'] is False
    finally:
        probe.close()
        stop_nodes([proc])


def test_bad_object_center_exits_1(tmp_path):
    obj = tmp_path / 'object.yaml'
    obj.write_text('/**/gm6020_driver:\n  ros__parameters:\n    sim:\n'
                   '      object_diameter_m: 0.04\n      object_center_m: [0.15]\n')
    proc = subprocess.run(
        [sys.executable, '-m', 'logspiral_ros', 'driver', '--ros-args', '--params-file',
         str(ROOT / 'config/driver_sim.yaml'), '--params-file', str(sim_driver_file(tmp_path)),
         '--params-file', str(obj)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert 'sim.object_center_m' in proc.stderr and 'Traceback' not in proc.stderr
