"""The fast path: a controller built in the driver's process runs its update in the CAN
receive thread on every feedback frame and writes the command there (no DDS hop)."""
import os
import subprocess
import sys
import threading

import pytest
import rclpy
from rclpy.parameter import Parameter

from logspiral_ros.nodes.controller import SmcController
from logspiral_ros.nodes.driver import DriverNode
from ros_helpers import ROOT, spinning, until

pytestmark = pytest.mark.ros


@pytest.fixture
def suite():
    context = rclpy.context.Context()
    rclpy.init(context=context)
    driver = DriverNode(context=context, parameter_overrides=[
        Parameter('interface', value='sim'), Parameter('channel', value='fast-path-test'),
        Parameter('sim.plant_process', value=False)])
    yield context, driver
    driver.stop_output()
    driver.destroy_node()
    rclpy.try_shutdown(context=context)


def test_the_update_runs_on_every_feedback_frame_and_commands_the_driver(suite):
    context, driver = suite
    ctl = SmcController(context=context)
    fed, seen, threads = [0], [], set()
    read_before_arrival = []
    original_update, original_feedback = driver._fast[1], driver._on_feedback

    def counted_feedback(name, arrival):   # the driver's CAN thread, every frame passed on
        fed[0] += 1
        original_feedback(name, arrival)

    def counted_update(sample, received, arrival):
        seen.append(fed[0])                       # the frame this update runs on
        threads.add(threading.get_ident())
        if arrival > received:                    # the frame must arrive before its read
            read_before_arrival.append((received, arrival))
        original_update(sample, received, arrival)
    driver.driver.on_feedback = counted_feedback
    driver.detach_loop(original_update)            # one controller per driver
    driver.attach_loop('gm6020', counted_update)
    try:
        with spinning(context, driver, ctl):
            assert ctl._driver is driver
            assert until(lambda: len(seen) > 200, 20.0), ctl.sup.reason
            before = driver.driver.status()[0]
            updated = list(seen)
            # every frame the driver passed on since the first update ran the update, once,
            # in the CAN receive thread and nowhere else
            assert [b - a for a, b in zip(updated, updated[1:])] == [1] * (len(updated) - 1)
            assert threads == {driver.driver.canbus._thread.ident}
            assert read_before_arrival == []
            assert before.command is not None and before.command_age < 0.05
            assert driver.count_publishers('motor/command') == 0      # no message on the way
            subscribed = [t for t, _ in ctl.get_subscriber_names_and_types_by_node(
                'smc_controller', '/')]
            assert '/grasp/closure' in subscribed and '/motor/joint_states' not in subscribed
    finally:
        ctl.destroy_node()


def test_detach_waits_for_the_update_in_flight(suite):
    """A controller destroys itself after detaching (its destroy_node): no update of it
    may run then."""
    _, driver = suite
    entered, release, finished, detached = (threading.Event() for _ in range(4))
    calls = []

    def update(sample, received, arrival):
        calls.append(received)
        entered.set()
        release.wait(10.0)
        finished.set()
    driver.attach_loop('gm6020', update)
    assert entered.wait(20.0), 'no update ran'
    detacher = threading.Thread(target=lambda: (driver.detach_loop(update), detached.set()))
    detacher.start()
    try:
        assert not detached.wait(0.3)          # an update is in flight: detach waits
    finally:
        release.set()
    assert detached.wait(10.0)
    assert finished.is_set()                   # it returned only after the update ended
    detacher.join()
    count = len(calls)
    frames = driver.driver.canbus.stats.rx_frames
    assert until(lambda: driver.driver.canbus.stats.rx_frames > frames + 20, 20.0)
    assert len(calls) == count                 # and none after it returned


def test_topics_wiring_beside_a_driver_keeps_the_topics(suite):
    context, driver = suite
    ctl = SmcController(context=context, parameter_overrides=[
        Parameter('wiring', value='topics')])
    try:
        assert ctl._driver is None
        assert driver._fast is None
        assert ctl.count_publishers('motor/command') == 1
    finally:
        ctl.destroy_node()


@pytest.mark.parametrize('wiring', ['local', 'topics'])
def test_both_wirings_report_the_loop_on_diagnostics(suite, wiring):
    """/diagnostics carries what the bench and users read: the rate, the period and the
    latency percentiles, and the steps over the latency budget (late_updates, counted
    since the start: at most the steps)."""
    from diagnostic_msgs.msg import DiagnosticArray
    context, driver = suite
    ctl = SmcController(context=context, parameter_overrides=[
        Parameter('wiring', value=wiring)])
    listener = rclpy.create_node('diag_listener', context=context)
    reports = []
    listener.create_subscription(
        DiagnosticArray, '/diagnostics', lambda msg: reports.extend(
            {kv.key: kv.value for kv in s.values} for s in msg.status
            if s.name == 'smc_controller: loop'), 10)
    try:
        with spinning(context, driver, ctl, listener):
            assert until(lambda: any('rate_hz' in r for r in reports), 20.0), reports[-1:]
        report = next(r for r in reports if 'rate_hz' in r)
        for key in ('rate_hz', 'period_p50_ms', 'period_p99_ms', 'period_max_ms',
                    'latency_p50_ms', 'latency_p99_ms', 'feedback_age_p99_ms'):
            assert float(report[key]) > 0.0, (key, report)
        assert float(report['period_p50_ms']) <= float(report['period_p99_ms']) \
            <= float(report['period_max_ms'])
        assert 0 <= int(report['late_updates']) <= int(report['steps'])
    finally:
        ctl.destroy_node()
        listener.destroy_node()


def test_local_wiring_without_a_driver_is_one_line():
    proc = subprocess.run([sys.executable, '-m', 'logspiral_ros', 'controller', '--ros-args',
                           '-p', 'wiring:=local'], cwd=ROOT, capture_output=True, text=True,
                          timeout=60, env={**os.environ, 'PYTHONPATH': str(ROOT)})
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 1 and len(lines) == 1 and 'wiring: local' in lines[0], proc.stderr
