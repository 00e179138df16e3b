"""Grasps through the ROS processes for every size the gripper is made for: the demo's
sequence (sim_rig, driver + controller on the fast path, kinematics; closure 1.0, a hold,
open) per diameter, judged by the simulator's ``sim/grasp`` at the end of the hold.
40 mm is the demo test's."""
import pytest

from logspiral_ros.tools import demo
from ros_helpers import grasp_attempts

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.mark.parametrize('diameter', [0.02, 0.03, 0.05, 0.06])
def test_the_suite_scoops_and_holds_the_object(diameter):
    _, grasp, contact, _ = grasp_attempts(
        lambda: demo.grasp_sequence(diameter, 0.5, 'local', None, lambda *a, **k: None),
        lambda r: bool(r[2] and r[1] is not None and r[1]['held']))
    assert contact, 'the controller did not feel the object from the motor current'
    assert grasp is not None and grasp['held'] and grasp['contacts'] >= 3, grasp
    assert grasp['diameter_m'] == pytest.approx(diameter)
