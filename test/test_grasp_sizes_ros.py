"""Grasps through the ROS processes for every size the gripper is made for: the demo's
sequence (sim_rig, driver + controller on the fast path, kinematics; closure 1.0, a hold,
open) per diameter, judged by the simulator's ``sim/grasp`` at the end of the hold.
40 mm is the demo test's."""
import pytest

from logspiral_ros.tools import demo

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.mark.parametrize('diameter', [0.02, 0.03, 0.05, 0.06])
def test_the_suite_scoops_and_holds_the_object(diameter):
    for _ in range(3):
        # Over processes the outcome follows this machine's timing (README, bench_sizes:
        # 73 of 80 held without load, 19 of 20 beside a CPU-bound process): up to two more
        # runs (a broken grasp fails all three).
        _, grasp, contact, _ = demo.grasp_sequence(diameter, 0.5, 'local', None,
                                                   lambda *a, **k: None)
        if contact and grasp is not None and grasp['held']:
            break
    assert contact, 'the controller did not feel the object from the motor current'
    assert grasp is not None and grasp['held'] and grasp['contacts'] >= 3, grasp
    assert grasp['diameter_m'] == pytest.approx(diameter)
