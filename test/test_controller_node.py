"""smc_controller node in this process, fed by a fake driver (motor/joint_states, motor/state)."""
import json
import math
import threading
import time

import pytest
import rclpy
from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

from logspiral_ros.nodes.controller import SmcController
from ros_helpers import LATCHED

pytestmark = pytest.mark.ros

OK_STATE = {'enabled': True, 'active': False, 'level': 'WARN',
            'motors': {'gm6020': {'active': False, 'level': 'WARN',
                                  'reasons': ['command_timeout']}}}


class FakeDriver:
    """Publishes motor samples at 500 Hz (fresh stamps) while ``feeding`` is set."""

    def __init__(self, node) -> None:
        self.feeding = threading.Event()
        self.feeding.set()
        self.angle = 1.0
        self.pub = node.create_publisher(JointState, 'motor/joint_states', 10)
        self.state_pub = node.create_publisher(String, 'motor/state', LATCHED)
        node.create_timer(0.002, self._tick)

    def _tick(self) -> None:
        if self.feeding.is_set():
            msg = JointState(name=['gm6020'], position=[self.angle], velocity=[0.0],
                             effort=[0.0])
            now = time.time()
            msg.header.stamp.sec, msg.header.stamp.nanosec = int(now), int(now % 1 * 1e9)
            self.pub.publish(msg)

    def state(self, **changes) -> None:
        self.state_pub.publish(String(data=json.dumps(dict(OK_STATE, **changes))))


class Harness:
    def __init__(self) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.ctl = SmcController(context=self.context)      # **kwargs reach Node.__init__
        self.node = rclpy.create_node('controller_test', context=self.context)
        self.cond = threading.Condition()
        self.commands, self.status = [], []
        self.node.create_subscription(JointState, 'motor/command', self._on_cmd, 100)
        self.node.create_subscription(String, 'grasp/status', self._on_status, LATCHED)
        self.driver = FakeDriver(self.node)
        self.node.create_timer(0.005, self._poke)   # re-check waits on controller attributes
        self.params = self.node.create_client(SetParameters, '/smc_controller/set_parameters')
        self.executor = SingleThreadedExecutor(context=self.context)
        for n in (self.ctl, self.node):
            self.executor.add_node(n)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _poke(self) -> None:
        with self.cond:
            self.cond.notify_all()

    def _on_cmd(self, msg) -> None:
        with self.cond:
            self.commands.append((time.monotonic(), list(msg.name), list(msg.effort)))
            self.cond.notify_all()

    def _on_status(self, msg) -> None:
        with self.cond:
            self.status.append(json.loads(msg.data))
            self.cond.notify_all()

    def wait(self, predicate, timeout: float = 10.0) -> bool:
        with self.cond:
            return self.cond.wait_for(predicate, timeout)

    def last_status(self) -> dict:
        return self.status[-1] if self.status else {}

    def running(self) -> bool:
        return self.wait(lambda: self.last_status().get('running') is True)

    def commands_after(self, t: float) -> int:
        with self.cond:
            return sum(1 for c in self.commands if c[0] > t)

    def set_param(self, name: str, value: float) -> bool:
        assert self.params.wait_for_service(timeout_sec=10.0)
        req = SetParameters.Request(parameters=[ParameterMsg(name=name, value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=value))])
        future = self.params.call_async(req)
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        assert done.wait(10.0)
        return future.result().results[0].successful

    def close(self) -> None:
        self.executor.shutdown()
        self.thread.join(timeout=10.0)    # out of the wait set before the nodes go
        self.ctl.destroy_node()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture(scope='module')
def h():
    harness = Harness()
    yield harness
    harness.close()


def test_commands_the_motor_named_within_the_limit(h):
    assert h.running()
    assert h.wait(lambda: len(h.commands) >= 20)
    for _, names, efforts in h.commands[-20:]:
        assert names == ['gm6020'] and len(efforts) == 1
        # tension in [t_min, t_max] on the drum radius
        radius = h.ctl.path.cable.pulley_radius
        assert h.ctl.loop.smc.limits.t_min * radius - 1e-12 <= efforts[0] \
            <= h.ctl.loop.smc.limits.t_max * radius + 1e-12


def test_bad_commands_are_rejected_and_change_nothing(h):
    assert h.running()
    goal_before = h.ctl.loop.reference.goal
    pub_c = h.node.create_publisher(Float64, 'grasp/closure', 10)
    pub_d = h.node.create_publisher(Float64, 'grasp/diameter', 10)
    assert h.wait(lambda: pub_c.get_subscription_count() and pub_d.get_subscription_count())
    for value in (1.5, -0.01, math.nan, math.inf):
        pub_c.publish(Float64(data=value))
    for value in (0.001, 0.5, math.nan, -0.04):
        pub_d.publish(Float64(data=value))
    n_status = len(h.status)
    pub_c.publish(Float64(data=0.3))      # after the bad ones on the same topic (in order)
    assert h.wait(lambda: abs(h.last_status().get('goal_closure', -1) - 0.3) < 1e-12)
    # the good one did change it (the loop takes a new goal at its next step)
    assert h.wait(lambda: h.ctl.loop.reference.goal != goal_before)
    goals = {round(s['goal_closure'], 9) for s in h.status[n_status:]}
    assert goals == {0.3}, goals                            # no bad value ever became a goal


def test_gains_through_the_parameter_service(h):
    assert h.set_param('smc.ks_n', 15.0)
    assert h.ctl.loop.smc.gains.ks == 15.0
    for name, bad in (('smc.ks_n', 500.0), ('smc.phi_m_s', 0.0), ('smc.ki_per_s2', -1.0),
                      ('smc.lambda_per_s', math.nan)):
        before = h.ctl.loop.smc.gains
        assert not h.set_param(name, bad), name
        assert h.ctl.loop.smc.gains == before, name
    assert not h.set_param('control_rate_hz', 500.0)      # read-only
    assert h.set_param('smc.ks_n', 20.0)                   # back to the paper's value
    assert h.ctl.loop.smc.gains.ks == 20.0


def _holds_still(h, reason_part: str) -> None:
    """Status says held for reason; no command for 0.3 s; the integral does not move."""
    assert h.wait(lambda: reason_part in h.last_status().get('reason', ''), 5.0), h.status[-1]
    assert h.last_status()['running'] is False and h.last_status()['integral_frozen'] is True
    mark, integral = time.monotonic(), h.ctl.loop.smc.integral
    # absence check: bounded wait for a command that must not come
    assert not h.wait(lambda: h.commands_after(mark + 0.01) > 0, 0.3)
    assert h.ctl.loop.smc.integral == integral


def test_inactive_driver_stops_commanding_and_freezes(h):
    assert h.running()
    h.driver.state(enabled=False)
    _holds_still(h, 'driver disabled')
    h.driver.state(motors={'gm6020': {'active': False, 'level': 'ERROR',
                                      'reasons': ['feedback_timeout']}}, level='ERROR')
    _holds_still(h, 'feedback_timeout')
    mark = time.monotonic()
    h.driver.state()      # only our own command_timeout: must resume (no deadlock)
    assert h.running()
    assert h.wait(lambda: h.commands_after(mark) > 10)


def test_feedback_stop_stops_commanding_and_freezes(h):
    assert h.running()
    h.driver.feeding.clear()
    try:
        _holds_still(h, 'feedback stopped')
    finally:
        h.driver.feeding.set()
    mark = time.monotonic()
    assert h.running()
    assert h.wait(lambda: h.commands_after(mark) > 10)


def test_repeated_samples_are_not_new_steps(h):
    assert h.running()
    steps, repeated = h.ctl.steps, h.ctl.repeated_samples
    msg = JointState(name=['gm6020'], position=[1.0], velocity=[0.0], effort=[0.0])
    msg.header.stamp.sec = 1                                # older than every sample
    pub = h.node.create_publisher(JointState, 'motor/joint_states', 10)
    assert h.wait(lambda: pub.get_subscription_count() > 0)
    h.driver.feeding.clear()    # the feedback queue keeps only the newest sample
    try:
        for i in range(1, 4):
            pub.publish(msg)
            assert h.wait(lambda: h.ctl.repeated_samples >= repeated + i)
        assert h.ctl.steps <= steps + 2         # no new steps (bar samples in flight)
    finally:
        h.driver.feeding.set()
    assert h.wait(lambda: h.ctl.steps > steps + 10)         # the fresh ones still run


def test_grasp_open_answers_what_it_did():
    """grasp/open: success while the loop runs; refused, saying why, while homing."""
    from std_srvs.srv import Trigger
    harness = Harness()
    try:
        assert harness.running()
        client = harness.node.create_client(Trigger, 'grasp/open')
        assert client.wait_for_service(timeout_sec=10.0)

        def call() -> Trigger.Response:
            done = threading.Event()
            future = client.call_async(Trigger.Request())
            future.add_done_callback(lambda _: done.set())
            assert done.wait(10.0)
            return future.result()
        opened = call()
        assert (opened.success, opened.message) == (True, 'opening (closure 0)')
        assert harness.ctl.sup.goal == 0.0
        # homing ends on a feedback gap, which a loaded machine makes: asked at once, and
        # again if a gap ended it in between (then open was accepted: a goal, homing again)
        for _ in range(5):
            harness.ctl.runner.command('start_homing')
            refused = harness.ctl._on_open(Trigger.Request(), Trigger.Response())
            if not refused.success:
                break
        assert not refused.success and refused.message == 'grasp/open: ignored while homing'
    finally:
        harness.close()
