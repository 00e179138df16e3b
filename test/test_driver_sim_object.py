"""The driver's simulated object: parameters, and the grasp ground truth on sim/grasp."""
import json
import subprocess
import sys

import numpy as np
import pytest
from std_msgs.msg import String

from logspiral_ros.model.design import load_design
from logspiral_ros.sim.grasp import level_pitch, place_on_top

from ros_helpers import ROOT, Recorder, sim_driver_file, start_node, stop_nodes

pytestmark = pytest.mark.ros


def _object_file(tmp_path, *lines: str):
    obj = tmp_path / 'object.yaml'
    obj.write_text('/**/gm6020_driver:\n  ros__parameters:\n    sim:\n'
                   + ''.join(f'      {line}\n' for line in lines))
    return obj


def _grasp_reports(tmp_path, obj, seconds: float) -> list:
    """The sim/grasp reports (receive time, JSON) of a sim driver over `seconds`."""
    proc = start_node('driver', ROOT / 'config/driver_sim.yaml', sim_driver_file(tmp_path), obj)
    probe = Recorder('grasp_probe')
    try:
        probe.record(String, 'sim/grasp', lambda m: json.loads(m.data))
        assert probe.wait(lambda: len(probe.rows['sim/grasp']) >= 1, 30), \
            proc.stderr.read() if proc.poll() is not None else 'no sim/grasp'
        first = probe.rows['sim/grasp'][0][0]
        assert probe.wait(lambda: probe.rows['sim/grasp'][-1][0] > first + seconds, 30)
        return probe.snapshot('sim/grasp')
    finally:
        probe.close()
        stop_nodes([proc])


def test_sim_grasp_reports_the_object(tmp_path):
    obj = _object_file(tmp_path, 'object_diameter_m: 0.04', 'object_center_m: [0.15, 0.06]')
    report = _grasp_reports(tmp_path, obj, 0.2)[-1][1]
    assert set(report) == {'contacts', 'enclosed', 'tension', 'held', 'center_m', 'diameter_m'}
    assert report['center_m'] == [0.15, 0.06]             # fixed: where it was put
    # straight gripper, object clear of it: nothing touches, nothing is held
    assert report['contacts'] == 0 and report['held'] is False


def test_movable_object_is_laid_on_the_level_face_and_lies_still(tmp_path):
    """Mass given, center unset: laid on the curl-side face at scoop_fraction; with the
    mount pitched level it stays there (on a horizontal mount it rolls off in < 1 s)."""
    design = load_design()
    expected = place_on_top(design, 0.04, mass=0.04).center
    obj = _object_file(tmp_path, 'object_diameter_m: 0.04', 'object_mass_kg: 0.04',
                       f'mount_pitch_rad: {level_pitch(design)!r}')
    reports = _grasp_reports(tmp_path, obj, 1.5)
    for _, report in (reports[0], reports[-1]):
        assert np.allclose(report['center_m'], expected, atol=1e-3), report


def test_bad_object_center_exits_1(tmp_path):
    obj = _object_file(tmp_path, 'object_diameter_m: 0.04', 'object_center_m: [0.15]')
    proc = subprocess.run(
        [sys.executable, '-m', 'logspiral_ros', 'driver', '--ros-args', '--params-file',
         str(ROOT / 'config/driver_sim.yaml'), '--params-file', str(sim_driver_file(tmp_path)),
         '--params-file', str(obj)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert 'sim.object_center_m' in proc.stderr and 'Traceback' not in proc.stderr
