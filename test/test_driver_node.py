"""Node ``gm6020_driver`` across processes (interface sim), plus one in-process test that
sniffs the virtual bus for the zero frames sent at shutdown."""
import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest
import rclpy
from rcl_interfaces.srv import SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT = 0.1          # command_timeout_s and feedback_timeout_s in the test file
MARGIN = 0.06          # s, scheduling margin on a loaded 2-core machine


def params_file(tmp_path, **extra) -> Path:
    lines = ['/**/gm6020_driver:', '  ros__parameters:', '    interface: sim',
             f'    channel: node-test-{os.getpid()}', f'    command_timeout_s: {TIMEOUT}',
             f'    feedback_timeout_s: {TIMEOUT}', '    publish_rate_hz: 200.0',
             '    max_temperature_c: 70.0', '    temperature_hysteresis_c: 10.0']
    lines += [f'    {k}: {v}' for k, v in extra.items()]
    path = tmp_path / f'driver_{len(list(tmp_path.iterdir()))}.yaml'
    path.write_text('\n'.join(lines) + '\n')
    return path


def start_driver(path: Path, namespace: str = '/') -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, '-m', 'logspiral_ros', 'driver', '--ros-args', '--params-file', str(path),
         '-r', f'__ns:={namespace}'],
        cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)


class Probe:
    """Test-side node: records joint states and motor/state, publishes commands."""

    def __init__(self, namespace: str = '/'):
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('driver_probe', namespace=namespace, context=self.context)
        self.cond = threading.Condition()
        self.joints: list[tuple[float, JointState]] = []
        self.state: dict = {}
        self.effort: float | None = None
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(JointState, 'motor/joint_states', self._on_joint, 50)
        self.node.create_subscription(String, 'motor/state', self._on_state, latched)
        self.cmd = self.node.create_publisher(JointState, 'motor/command', 10)
        self.enable = self.node.create_client(SetBool, 'motor/enable')
        self.set_zero = self.node.create_client(Trigger, 'motor/set_zero')
        self.set_params = self.node.create_client(SetParameters, 'gm6020_driver/set_parameters')
        self.node.create_timer(0.01, self._send)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on_joint(self, msg):
        with self.cond:
            self.joints.append((time.monotonic(), msg))
            self.cond.notify_all()

    def _on_state(self, msg):
        with self.cond:
            self.state = json.loads(msg.data)
            self.cond.notify_all()

    def _send(self):
        if self.effort is not None:
            self.publish(self.effort)

    def publish(self, effort, name='gm6020'):
        self.cmd.publish(JointState(name=[name], effort=[effort]))

    def wait(self, predicate, timeout=10.0) -> float:
        """Block until predicate() holds; returns the monotonic time it was seen."""
        with self.cond:
            assert self.cond.wait_for(predicate, timeout), 'condition not reached in time'
            return time.monotonic()

    def last(self) -> JointState:
        return self.joints[-1][1]

    def reasons(self):
        return self.state.get('motors', {}).get('gm6020', {}).get('reasons', [])

    def call(self, client, request):
        assert client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(request)
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        assert done.wait(10.0)
        return future.result()

    def fault(self, name, value):
        req = SetParameters.Request(parameters=[Parameter(f'sim_fault.{name}', value=value)
                                                .to_parameter_msg()])
        assert self.call(self.set_params, req).results[0].successful

    def close(self):
        self.executor.shutdown()
        self.thread.join(timeout=10.0)    # out of the wait set before the node goes
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture(scope='module')
def running(tmp_path_factory):
    proc = start_driver(params_file(tmp_path_factory.mktemp('drv')))
    probe = Probe()
    try:
        probe.wait(lambda: len(probe.joints) > 5 and probe.state, timeout=30.0)
        yield proc, probe
    finally:
        probe.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            proc.wait(10)


def active(probe):
    return probe.state.get('active', False)


def test_command_moves_the_plant(running):
    _, probe = running
    start = probe.last().position[0]
    probe.effort = 0.3
    probe.wait(lambda: probe.last().position[0] > start + 0.2 and probe.last().effort[0] > 0.2)
    assert probe.last().name == ['gm6020'] and probe.last().velocity
    probe.effort = None


def test_command_timeout_zeroes_and_warns(running):
    _, probe = running
    probe.effort = 0.3
    probe.wait(lambda: active(probe) and probe.last().effort[0] > 0.2)
    probe.effort = None
    t_last = time.monotonic()
    probe.publish(0.3)            # the last command
    t_zero = probe.wait(lambda: abs(probe.last().effort[0]) < 0.02)
    assert TIMEOUT - 0.02 < t_zero - t_last < TIMEOUT + MARGIN
    probe.wait(lambda: 'command_timeout' in probe.reasons() and probe.state['level'] == 'WARN')


def test_feedback_timeout_is_error_until_feedback_returns(running):
    _, probe = running
    probe.effort = 0.3
    probe.wait(lambda: active(probe))
    probe.fault('drop_feedback', True)
    t_drop = time.monotonic()
    t_err = probe.wait(lambda: 'feedback_timeout' in probe.reasons())
    assert t_err - t_drop < TIMEOUT + MARGIN + 0.05    # + the 20 Hz state publisher
    assert probe.state['level'] == 'ERROR' and not active(probe)
    probe.fault('drop_feedback', False)
    probe.wait(lambda: active(probe))
    probe.wait(lambda: probe.last().effort[0] > 0.2)
    probe.effort = None


def test_over_temperature_with_hysteresis(running):
    _, probe = running
    probe.effort = 0.3
    probe.wait(lambda: active(probe))
    probe.fault('temperature_c', 75.0)
    probe.wait(lambda: 'over_temperature' in probe.reasons())
    probe.wait(lambda: abs(probe.last().effort[0]) < 0.02)
    probe.fault('temperature_c', 65.0)                  # below max, above max - hysteresis
    n = len(probe.joints)
    probe.wait(lambda: len(probe.joints) > n + 40)
    assert 'over_temperature' in probe.reasons() and abs(probe.last().effort[0]) < 0.02
    probe.fault('temperature_c', 55.0)
    probe.wait(lambda: active(probe) and probe.last().effort[0] > 0.2)
    probe.fault('temperature_c', -1.0)
    probe.effort = None


def test_disable_zeroes_enable_resumes(running):
    _, probe = running
    probe.effort = 0.3
    probe.wait(lambda: probe.last().effort[0] > 0.2)
    assert probe.call(probe.enable, SetBool.Request(data=False)).success
    probe.wait(lambda: abs(probe.last().effort[0]) < 0.02 and not probe.state['enabled'])
    assert probe.call(probe.enable, SetBool.Request(data=True)).success
    probe.wait(lambda: probe.last().effort[0] > 0.2 and probe.state['enabled'])
    probe.effort = None


def test_invalid_commands_are_ignored(running):
    _, probe = running
    probe.effort = 0.3
    probe.wait(lambda: probe.last().effort[0] > 0.2)
    probe.effort = None
    for bad in (float('nan'), float('inf'), 5.0):
        probe.publish(bad)
    probe.publish(0.3, name='nobody')
    # none of them refreshed the command: the output still times out on schedule
    t0 = time.monotonic()
    t_zero = probe.wait(lambda: abs(probe.last().effort[0]) < 0.02)
    assert t_zero - t0 < TIMEOUT + MARGIN


def test_set_zero_makes_the_present_position_joint_zero(running):
    _, probe = running
    probe.effort = 0.3                                     # held against the gripper's spring
    probe.wait(lambda: probe.last().position[0] > 0.5 and abs(probe.last().velocity[0]) < 0.05)
    before = probe.last().position[0]
    response = probe.call(probe.set_zero, Trigger.Request())
    assert response.success, response.message
    offset = float(response.message.split('gm6020 ')[1])
    assert offset == pytest.approx(before, abs=0.05)       # the old zero was rotor angle 0
    probe.wait(lambda: abs(probe.last().position[0]) < 0.05)
    probe.wait(lambda: 'position_uncertain' not in probe.reasons())   # 20 Hz motor/state
    probe.effort = None


def test_sigterm_sends_zero_frames_and_exits_cleanly(tmp_path):
    proc = start_driver(params_file(tmp_path, **{'channel': 'sigterm-test'}), '/sigterm')
    probe = Probe('/sigterm')
    try:
        probe.wait(lambda: len(probe.joints) > 3, timeout=30.0)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
    finally:
        probe.close()
    assert proc.returncode == 0, err
    assert 'zero frames sent on 0x1FE' in err and 'NOT sent' not in err
    assert 'Traceback' not in err


def test_a_signal_between_check_and_publish_is_not_an_error(tmp_path):
    """motor/joint_states is published from the CAN receive thread, which outlives the ROS
    context at shutdown: a signal can end the context right before that publish (once a
    SIGTERM printed a traceback). Forced here: the publish itself ends the context first."""
    from logspiral_ros.nodes.driver import DriverNode
    context = rclpy.context.Context()
    rclpy.init(context=context)
    node = DriverNode(context=context, cli_args=['--ros-args', '--params-file',
                                                 str(params_file(tmp_path))])
    node.driver.canbus.stop()          # this test is the only caller of the callback now
    publish = node.joint_pub.publish

    def signal_first(msg):
        rclpy.shutdown(context=context)
        publish(msg)
    node.joint_pub.publish = signal_first
    try:
        node._next_publish = 0.0
        node._on_feedback(node.config.motors[0].name, time.monotonic())   # must not raise
        assert not context.ok()                           # the race really happened
    finally:
        node.stop_output()
        node.destroy_node()


@pytest.mark.parametrize('extra, name', [
    ({'command_timeout_s': 20.0}, 'command_timeout_s'),
    ({'control_mode': 'torque'}, 'control_mode'),
    ({'feedback_timeout_s': 1}, 'feedback_timeout_s'),
    ({'motor.ids': '[1, 1]', 'motor.names': '[a, b]', 'motor.directions': '[1, 1]',
      'motor.zero_offsets_rad': '[0.0, 0.0]'}, 'motor.ids'),
    ({'motor.directions': '[2]'}, 'motor.directions'),
    ({'comand_timeout_s': 0.1}, 'comand_timeout_s'),
])
def test_bad_parameter_exits_1_with_one_line(tmp_path, extra, name):
    proc = start_driver(params_file(tmp_path, **extra))
    try:
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()             # a driver that wrongly started must not outlive the test
    assert proc.returncode == 1
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith(f'gm6020_driver: {name}:'), err
    assert 'allowed' in lines[0]


def test_zero_frames_on_the_bus_at_shutdown_in_process():
    from logspiral_ros.nodes.driver import DriverNode
    channel = 'inproc-zero-test'
    context = rclpy.context.Context()
    rclpy.init(context=context)
    sniffer = can.Bus(interface='virtual', channel=channel, receive_own_messages=False)
    node = DriverNode(context=context, parameter_overrides=[
        Parameter('interface', value='sim'), Parameter('channel', value=channel),
        Parameter('sim.load', value='inertia'), Parameter('command_timeout_s', value=5.0),
        Parameter('motor.ids', value=[2, 5]), Parameter('motor.names', value=['a', 'b']),
        Parameter('motor.directions', value=[1, -1]),
        Parameter('motor.zero_offsets_rad', value=[0.0, 0.0])])
    try:
        deadline = time.monotonic() + 5
        while node.driver.status()[0].feedback_age > 0.05 and time.monotonic() < deadline:
            time.sleep(0.005)
        assert node.driver.command(['a', 'b'], [0.5, 0.5]) is None
        sent = node.stop_output()
        frames = []
        while (msg := sniffer.recv(timeout=0.2)) is not None:
            if msg.arbitration_id in (0x1FE, 0x2FE):
                frames.append((msg.arbitration_id, bytes(msg.data)))
        assert sent == [0x1FE, 0x2FE]
        assert any(data != bytes(8) for _, data in frames)       # the command went out ...
        assert dict(frames) == {0x1FE: bytes(8), 0x2FE: bytes(8)}   # ... and zero came last
        assert node.rig.emulator.snapshot(2).command_raw == 0 and node.rig.emulator.snapshot(5).command_raw == 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        sniffer.shutdown()


@contextlib.contextmanager
def sim_context(channel):
    """(an rclpy context, a virtual bus on ``channel``) for a DriverNode in this process."""
    context = rclpy.context.Context()
    rclpy.init(context=context)
    other = can.Bus(interface='virtual', channel=channel, receive_own_messages=False)
    try:
        yield context, other
    finally:
        other.shutdown()
        rclpy.try_shutdown(context=context)


def sim_params(channel):
    return [Parameter('interface', value='sim'), Parameter('channel', value=channel),
            Parameter('sim.load', value='inertia')]


def test_bus_diagnostic_counts_error_frames_in_process():
    from logspiral_ros.nodes.driver import DriverNode
    with sim_context('inproc-diag-test') as (context, injector):
        node = DriverNode(context=context, parameter_overrides=sim_params('inproc-diag-test'))
        try:
            for classes, ctrl in ((0x80, 0), (0x04, 0x01), (0x04, 0x20)):
                injector.send(can.Message(arbitration_id=classes, is_error_frame=True,
                                          data=bytes([0, ctrl]) + bytes(6)))
            deadline = time.monotonic() + 5
            while node.driver.canbus.stats.error_frames < 3 and time.monotonic() < deadline:
                time.sleep(0.005)
            values = {kv.key: kv.value for kv in node._bus_diag(node.driver.diagnostics()[1]).values}
            assert (values['bus_errors'], values['rx_overflows'], values['error_passive_events'],
                    values['error_state']) == ('1', '1', '1', 'passive')
        finally:
            node.stop_output()
            node.destroy_node()


def test_node_refuses_a_bus_where_another_controller_sends_in_process():
    from logspiral_ros.hardware.driver_core import ConfigError
    from logspiral_ros.nodes.driver import DriverNode
    with sim_context('inproc-foreign-test') as (context, foreign):
        task = foreign.send_periodic(can.Message(arbitration_id=0x1FF, data=bytes(8),
                                                 is_extended_id=False), 0.005)
        try:
            with pytest.raises(ConfigError, match=r'^channel: another controller .*0x1FF'):
                DriverNode(context=context, parameter_overrides=sim_params('inproc-foreign-test'))
        finally:
            task.stop()
