"""The issue's five object sizes grasped through the ROS processes (fast path, as the demo
starts the suite; no recorder). 40 mm is also the demo's own test (test_demo.py)."""
import pytest

from logspiral_ros.tools import demo

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.mark.parametrize('diameter', [0.02, 0.03, 0.04, 0.05, 0.06])
def test_the_scooped_object_is_held_over_ros(diameter):
    phases, grasp, contact, _ = demo.grasp_sequence(diameter, 0.5, 'local', None,
                                                   lambda *a, **k: None)
    assert contact                                   # felt from the motor current
    assert grasp is not None and grasp['held'], grasp
    assert grasp['contacts'] >= 3
    assert phases['open'] - phases['hold'] >= 0.5
