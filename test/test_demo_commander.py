"""The demo's reading of ``grasp/status`` and ``/diagnostics``: what it reports as faults
(printed at the end of the demo, and by bench_sizes for a miss)."""
import time

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.context import Context
from rclpy.node import Node

from logspiral_ros.tools.demo_commander import (
    DemoCommander, fault_line, world_summary, world_window)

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
    confirmed = {**TRACK, 'position_valid': False, 'turn_guess_confirmed': True}
    assert fault_line(TENSION, confirmed) == \
        "position valid again: the taut cable confirmed the driver's turn count"
    assert fault_line(confirmed, {**confirmed, 'contact': True}) is None      # once
    assert fault_line(TENSION, {**STOPPED, 'turn_guess_confirmed': True}) == \
        'stopped commanding (driver: feedback_timeout)'                     # a stop first


def test_commanding_and_homing_are_not_faults():
    for after in (TRACK, {**TRACK, 'mode': 'homing'}, {}):
        assert fault_line(STOPPED, after) is None
    assert fault_line({}, {'mode': 'stopped'}) == 'stopped commanding (no reason given)'


def _world(level, lost, factor, name='sim_rig: simulated world'):
    return DiagnosticStatus(level=level, name=name, message='...', values=[
        KeyValue(key='real_time_factor', value=str(factor)),
        KeyValue(key='lag_lost_ms', value=str(lost))])


def test_only_the_simulated_worlds_warnings_count_and_they_sum_up():
    warn = _world(DiagnosticStatus.WARN, 287.0, 0.41)
    assert world_window(warn) == (0.41, 287.0)
    assert world_window(_world(DiagnosticStatus.OK, 0.0, 1.0)) is None
    assert world_window(_world(DiagnosticStatus.WARN, 5.0, 0.9, 'gm6020_driver: gm6020')) is None
    assert world_summary([]) is None
    assert world_summary([(0.5, 0.9, 40.0), (1.5, 0.41, 287.0)]) == (
        'behind real time in 2 one-second windows after the close: 327 ms of lag lost in '
        'all, the slowest 0.41x real time (in the second ending 1.50 s after the close)')


@pytest.mark.ros
def test_a_world_warning_after_the_close_reaches_the_demo():
    """Across DDS: a rig's WARN on /diagnostics, once the close was commanded, is one of
    the demo's windows; an OK status is not."""
    warn, ok = _world(DiagnosticStatus.WARN, 287.0, 0.41), _world(DiagnosticStatus.OK, 0.0, 1.0)
    context = Context()
    rclpy.init(context=context)
    rig = Node('fake_rig', context=context)
    try:
        pub = rig.create_publisher(DiagnosticArray, '/diagnostics', 10)
        with DemoCommander('wt') as commander:
            commander._closed_at = time.monotonic()      # what run_sequence sets at the close
            deadline = time.monotonic() + 20.0
            with commander.changed:
                while not commander.world and time.monotonic() < deadline:
                    pub.publish(DiagnosticArray(status=[ok, warn]))   # until discovered
                    commander.changed.wait(0.1)
                windows = list(commander.world)
        assert windows and all(w[1:] == (0.41, 287.0) for w in windows), windows
    finally:
        rig.destroy_node()
        rclpy.try_shutdown(context=context)
