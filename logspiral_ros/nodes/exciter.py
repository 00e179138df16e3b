"""``excite`` (node ``exciter``): plays the identification excitation through the driver.

On every ``motor/joint_states`` sample it publishes ``motor/command`` = the profile's torque
(control/excitation.py) at the time since the first sample, and ``excitation/profile`` once at
that start (the time ``model identify`` takes as t = 0). Record the run with
``record --topics motor/joint_states motor/command excitation/profile joint_states``. The
guard stops it with a zero command on a driver fault (``motor/state`` not active or level
ERROR), stale feedback, a runaway angle or speed; the node then exits 1. At the end it
commands zero and exits 0.
"""
from __future__ import annotations

import dataclasses
import json
import time

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from logspiral_ros.control.excitation import (Excitation, ExcitationConfig, ExcitationError,
                                              ExcitationGuard, guard_limits)
from logspiral_ros.model.cable import max_displacement
from logspiral_ros.ros.params import Param, ParamError, declare, design_from, gripper_table
from logspiral_ros.ros.runtime import node_args, run_nodes

_LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
PARAMS = (
    Param('motor_name', 'gm6020', "the driver's motor.names entry"),
    Param('ramp_time_s', ExcitationConfig.ramp_time, 'length of each slow ramp',
          range=(0.5, 120.0)),
    Param('effort_limit_nm', ExcitationConfig.effort_limit, "the driver's effort limit",
          range=(0.0, 10.0)),
    Param('feedback_timeout_s', 0.1, 'older motor feedback stops the run', range=(0.005, 5.0)),
)


class ExciterNode(Node):
    @staticmethod
    def parameter_table() -> tuple[Param, ...]:
        return PARAMS + tuple(gripper_table())

    def __init__(self, **kwargs) -> None:
        super().__init__('exciter', automatically_declare_parameters_from_overrides=True,
                         **kwargs)
        p = declare(self, self.parameter_table())
        name, timeout = p['motor_name'], p['feedback_timeout_s']
        design = design_from(p)
        try:
            config = ExcitationConfig(ramp_time=p['ramp_time_s'],
                                      effort_limit=p['effort_limit_nm'])
            self.excitation = Excitation(config, design.params.pulley_radius)
        except ExcitationError as err:
            raise ParamError(str(err)) from None
        limits = guard_limits(config, design.params.pulley_radius, max_displacement(design))
        self.guard = ExcitationGuard(dataclasses.replace(limits, feedback_timeout=timeout))
        self.motor_name, self.start, self.fault, self.result = name, None, '', None
        self.last_feedback = time.monotonic()
        self.command_pub = self.create_publisher(JointState, 'motor/command', 10)
        self.profile_pub = self.create_publisher(String, 'excitation/profile', _LATCHED)
        self.create_subscription(JointState, 'motor/joint_states', self._on_motor, 10)
        self.create_subscription(String, 'motor/state', self._on_state, _LATCHED)
        self.create_timer(0.02, self._watchdog)

    def _on_state(self, msg: String) -> None:
        state = json.loads(msg.data)
        if not state.get('active', True) or state.get('level') == 'ERROR':
            self.fault = f"motor/state level {state.get('level')}, active {state.get('active')}"

    def _on_motor(self, msg: JointState) -> None:
        if self.result is not None or self.motor_name not in msg.name:
            return
        i = list(msg.name).index(self.motor_name)
        now = time.monotonic()
        self.last_feedback = now
        if self.start is None:
            self.start = now
            self.profile_pub.publish(String(data=self.excitation.to_json()))
        t = now - self.start
        reason = self.guard.check(now, now, msg.position[i], msg.velocity[i], self.fault)
        if reason or t >= self.excitation.duration:
            self._finish(reason)
            return
        self._command(self.excitation.torque(t))

    def _watchdog(self) -> None:
        """Feedback that stops arriving never calls _on_motor: check it on a timer."""
        if self.start is not None and self.result is None:
            now = time.monotonic()
            reason = self.guard.check(now, self.last_feedback, 0.0, 0.0, self.fault)
            if reason:
                self._finish(reason)

    def _command(self, effort: float) -> None:
        self.command_pub.publish(JointState(name=[self.motor_name], effort=[float(effort)]))

    def _finish(self, reason: str | None) -> None:
        self._command(0.0)
        self.result = reason or ''
        if reason:
            self.get_logger().error(f'excitation stopped: {reason}')
        else:
            self.get_logger().info('excitation done')


def main(args: list[str] | None = None) -> int:
    args = node_args('excite', __doc__.split('\n\n')[0], (ExciterNode.parameter_table(),), args)
    holder: list[ExciterNode] = []

    def create():
        node = ExciterNode()
        holder.append(node)
        node.create_timer(0.05, lambda: node.result is not None and rclpy.try_shutdown())
        yield node
    code = run_nodes(create, 'excite', args)
    return 1 if holder and holder[0].result else code
