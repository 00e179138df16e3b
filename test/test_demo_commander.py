"""The demo's reading of ``grasp/status``: which changes it reports as the controller's
faults (printed at the end of the demo, and by bench_sizes for a miss)."""
from logspiral_ros.tools.demo_commander import fault_line

TRACK = {'running': True, 'mode': 'track', 'reason': ''}
STOPPED = {'running': False, 'mode': 'stopped', 'reason': 'driver: feedback_timeout'}
TENSION = {'running': True, 'mode': 'tension', 'reason': '', 'position_valid': False}


def test_a_stop_and_a_lost_position_are_reported_once_each():
    assert fault_line(TRACK, STOPPED) == 'stopped commanding (driver: feedback_timeout)'
    assert fault_line(STOPPED, STOPPED) is None                  # repeated status: once
    assert fault_line(STOPPED, {**STOPPED, 'reason': 'driver disabled'}) == \
        'stopped commanding (driver disabled)'                   # a new reason is news
    assert fault_line(STOPPED, TENSION) == 'tension only (position not valid)'
    assert fault_line(TENSION, {**TENSION, 'contact': True}) is None
    # the driver trusts its position but the angle is beyond the physical range
    assert fault_line(TRACK, {**TENSION, 'position_valid': True}) == \
        'tension only (angle out of range)'


def test_commanding_and_homing_are_not_faults():
    for after in (TRACK, {**TRACK, 'mode': 'homing'}, {}):
        assert fault_line(STOPPED, after) is None
    assert fault_line({}, {'mode': 'stopped'}) == 'stopped commanding (no reason given)'
