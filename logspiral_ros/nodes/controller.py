"""``controller``: node ``smc_controller``, integral sliding-mode grasp control.

Commands: ``grasp/closure`` (Float64, 0..1), ``grasp/diameter`` (Float64, m), service
``grasp/open`` (Trigger). Feedback: ``motor/joint_states`` (the motor named
``motor_name``) and ``motor/state`` (the driver's JSON status). Output: ``motor/command``
(JointState: name + effort in N*m).

The supervision is :class:`~logspiral_ros.control.supervisor.Supervisor` (pure, injected
time); this node feeds it and publishes what it decides. Two wirings (``wiring``): next to the
driver in one process (``local``, the fast path) the update runs in the driver's CAN receive
thread (in the driver's loop process with socketcan and rig) on each feedback frame (after
a stall, not on the frames that queued more than the driver's ``LOOP_WINDOW`` behind the
newest) and the command is written there; in another process
(``topics``) it runs on every new ``motor/joint_states`` sample and publishes
``motor/command`` at once. Repeated or out-of-line stamps are skipped, h = the stamp
difference; ``control_rate_hz`` below the 1 kHz feedback rate decimates. It holds (no
commands, integral frozen) while the driver cannot be commanded or no sample came for
``feedback_timeout_s``; a held object keeps its tension across these (``hold.on_fault``).
Service ``grasp/home`` (Trigger) homes the real gripper and calls the driver's
``motor/set_zero``. Events are logged at most once per second per kind. Telemetry every
``telemetry_rate_hz``, from a timer: ``grasp/reference_tip``,
``grasp/tip`` (PointStamped), ``grasp/error`` (m), ``grasp/tip_velocity`` (m/s),
``grasp/sliding`` (m/s), ``grasp/tension`` (N, commanded), ``grasp/estimate_valid`` (Bool:
false while the loop holds against a detected object, when tip, error and tip_velocity are
the free-space pose of the measured cable, not the gripper's shape), ``grasp/status``
(String JSON, latched; ``estimate``: ``free_space`` or ``contact``, the same fact);
``/diagnostics`` (1 Hz): achieved rate, period p50/p99/max, feedback age, latency to the
command written from the frame's arrival (on the fast path its kernel receive stamp; over
topics the message's receipt).
"""
from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Mapping
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64, String
from std_srvs.srv import Trigger

from logspiral_ros.control.contact import ContactThresholds
from logspiral_ros.control.curl_path import CurlPath
from logspiral_ros.control.grasp_loop import (
    DEFAULT_GRIP_TENSION, DEFAULT_OBSERVER_BANDWIDTH, DEFAULT_OPENING_VELOCITY,
    DEFAULT_TRAJECTORY, FREE_SPACE, GraspLoop)
from logspiral_ros.control.homing import HomingConfig
from logspiral_ros.control.loop_runner import LoopRunner
from logspiral_ros.control.smc import Gains, TensionLimits
from logspiral_ros.control.supervisor import (
    ON_FAULT, Event, EventThrottle, Supervisor, SupervisorConfig, parse_driver_state)
from logspiral_ros.control.trajectory import Limits
from logspiral_ros.ros.local import local_driver
from logspiral_ros.ros.msgs import point, stamp_from_seconds, stamp_seconds
from logspiral_ros.ros.params import Param, ParamError, declare, design_from, gripper_table
from logspiral_ros.ros.runtime import node_args, run_nodes

_LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Only the newest motor sample matters: a controller that fell behind skips the backlog.
_FEEDBACK_QOS = QoSProfile(depth=1)

# ROS name -> Gains field; settable at run time.
GAIN_PARAMS = {'smc.lambda_per_s': 'lam', 'smc.ki_per_s2': 'ki', 'smc.ks_n': 'ks',
               'smc.phi_m_s': 'phi'}

WIRINGS = ('auto', 'local', 'topics')

# open = at most this share of the tip path curled (the cable taut at tension_min_n)
OPEN_POSE_FRACTION = 0.05

PARAMS = (
    Param('motor_name', 'gm6020', "the driver's motor.names entry to command"),
    Param('wiring', 'auto', 'local: the update runs in the driver\'s CAN thread on every '
          'feedback frame (the driver must be in this process: bringup, the launch file); '
          'topics: motor/joint_states in, motor/command out (a controller elsewhere); auto: '
          'local when the driver is in this process', choices=WIRINGS),
    Param('control_rate_hz', 1000.0, 'steps on new motor samples, decimated below the 1 kHz '
          "feedback rate (over topics also bounded by the driver's publish_rate_hz)",
          range=(10.0, 1000.0)),
    Param('telemetry_rate_hz', 200.0, 'rate of the grasp/* telemetry', range=(1.0, 1000.0)),
    Param('feedback_timeout_s', 0.1, 'no motor feedback for longer: stop commanding, '
          'freeze the integral', range=(0.002, 1.0), dynamic=True),
    Param('smc.lambda_per_s', Gains.lam, 'weight of e in s (ours)', range=(0.0, 200.0),
          dynamic=True),
    Param('smc.ki_per_s2', Gains.ki, 'integral weight Ki (paper: 2)', range=(0.0, 100.0),
          dynamic=True),
    Param('smc.ks_n', Gains.ks, 'switching gain Ks (paper: 20 N)', range=(0.0, 200.0),
          dynamic=True),
    Param('smc.phi_m_s', Gains.phi, 'boundary layer phi (paper: 0.1 m/s)',
          range=(1e-4, 10.0), dynamic=True),
    Param('smc.implicit_discretization', True,
          'implicit (backward-Euler) sampling of the switching term'),
    Param('smc.delay_steps', 1.0, 'loop delay (periods) the implicit layer allows for',
          range=(0.0, 10.0)),
    Param('contact.enabled', True, 'detect contact from the motor current and switch to '
          'holding a tension'),
    Param('contact.tension_margin_n', ContactThresholds.tension_margin_n,
          'tension above the free model that means contact', range=(0.01, 20.0)),
    Param('contact.lag_m', ContactThresholds.lag_m,
          'tip short of the stopped reference that means contact', range=(1e-4, 0.05)),
    Param('contact.dwell_s', ContactThresholds.dwell_s, 'both for this long: contact',
          range=(0.001, 2.0)),
    Param('contact.grip_tension_n', DEFAULT_GRIP_TENSION,
          'held tension = tension at contact + this', range=(0.0, 20.0)),
    Param('tension_min_n', TensionLimits.t_min,
          'lowest commanded cable tension (> 0 keeps it taut)', range=(0.0, 10.0)),
    Param('tension_max_n', TensionLimits.t_max,
          'highest tension (48 N = 1.2 N*m continuous on the 25 mm drum)', range=(0.1, 48.0)),
    Param('trajectory.max_velocity_m_s', DEFAULT_TRAJECTORY.max_velocity,
          'tip speed limit along the path', range=(0.005, 3.0)),
    Param('trajectory.opening_max_velocity_m_s', DEFAULT_OPENING_VELOCITY,
          'tip speed limit towards straight (opening; at most the one above)',
          range=(0.005, 3.0)),
    Param('trajectory.max_acceleration_m_s2', DEFAULT_TRAJECTORY.max_acceleration,
          'tip acceleration limit', range=(0.01, 50.0)),
    Param('trajectory.min_duration_s', DEFAULT_TRAJECTORY.min_duration, 'shortest reference',
          range=(0.0, 10.0)),
    Param('diameter_min_m', 0.02, 'smallest object for grasp/diameter', range=(0.001, 0.2)),
    Param('diameter_max_m', 0.06, 'largest object for grasp/diameter', range=(0.001, 0.2)),
    Param('observer_bandwidth_rad_s', DEFAULT_OBSERVER_BANDWIDTH, 'velocity observer',
          range=(1.0, 5000.0)),
    Param('hold.on_fault', SupervisorConfig.on_fault, 'a held object on a fault: keep (the '
          'same tension, re-applied after it) or release (open when commandable)',
          choices=ON_FAULT),
    Param('hold.reacquire_margin_n', SupervisorConfig.reacquire_margin, 'tension above the '
          'free model found at start that means an object is held', range=(0.1, 20.0)),
    Param('feedback.stamp_jump_s', SupervisorConfig.stamp_jump, 'a stamp ahead of the '
          'receive clock by more is out of line (skipped; resync if it persists)',
          range=(0.002, 1.0)),
    Param('position_margin_rad', SupervisorConfig.position_margin, 'motor angle beyond '
          '[0, full curl] by more: position not valid', range=(0.05, 10.0)),
    Param('drum_friction_nm', SupervisorConfig.drum_friction, 'dry friction of motor and '
          'drum, an upper estimate: a turn count the driver guessed is confirmed only under '
          'a pull of twice this', range=(0.0, 0.5)),
    Param('homing.tension_n', HomingConfig.tension, 'torque cap / r while homing reels the '
          'cable in', range=(0.02, 2.0)),
    Param('homing.speed_rad_s', HomingConfig.speed, 'homing reel-in speed',
          range=(0.05, 10.0)),
    Param('homing.timeout_s', HomingConfig.timeout, 'homing gives up after',
          range=(1.0, 120.0)),
)


def gains_from(p: Mapping[str, Any]) -> Gains:
    """The SMC gains of the declared parameters ``p``."""
    return Gains(**{field: p[name] for name, field in GAIN_PARAMS.items()})


def supervisor_from(p: Mapping[str, Any]) -> Supervisor:
    """The supervised grasp loop the node runs, of its declared parameters ``p`` (the
    table's defaults give the node's defaults), for a loop elsewhere too: ROS need not run
    (this module imports rclpy, nothing starts it). The node's own cross-checks of the
    values (``_declare``, ``_check_open_pose``) are not repeated here."""
    loop = GraspLoop(
        CurlPath(design_from(p)), gains_from(p),
        TensionLimits(p['tension_min_n'], p['tension_max_n']),
        Limits(p['trajectory.max_velocity_m_s'], p['trajectory.max_acceleration_m_s2'],
               p['trajectory.min_duration_s']),
        observer_bandwidth=p['observer_bandwidth_rad_s'],
        implicit=p['smc.implicit_discretization'], delay_steps=p['smc.delay_steps'],
        contact=ContactThresholds(p['contact.tension_margin_n'], p['contact.lag_m'],
                                  p['contact.dwell_s']) if p['contact.enabled'] else None,
        grip_tension=p['contact.grip_tension_n'],
        opening_velocity=p['trajectory.opening_max_velocity_m_s'])
    return Supervisor(loop, SupervisorConfig(
        control_rate=p['control_rate_hz'], feedback_timeout=p['feedback_timeout_s'],
        on_fault=p['hold.on_fault'], stamp_jump=p['feedback.stamp_jump_s'],
        reacquire_margin=p['hold.reacquire_margin_n'], position_margin=p['position_margin_rad'],
        drum_friction=p['drum_friction_nm'], diameter_min=p['diameter_min_m'],
        diameter_max=p['diameter_max_m']),
        HomingConfig(tension=p['homing.tension_n'], speed=p['homing.speed_rad_s'],
                     timeout=p['homing.timeout_s']))


class SmcController(Node):
    @staticmethod
    def parameter_table() -> tuple[Param, ...]:
        return PARAMS + tuple(gripper_table())

    def _check_open_pose(self) -> None:
        """'Open' is where the cable is taut at tension_min_n: a minimum the design's
        straight body cannot hold straight would turn grasp/open into a curl."""
        p_taut, p_max = self.loop.p_taut, self.path.p_max
        if p_taut > OPEN_POSE_FRACTION * p_max:
            allowed = self.path.tension_of_p(OPEN_POSE_FRACTION * p_max)
            raise ParamError(f"tension_min_n: {self.p['tension_min_n']!r} N curls this design "
                             f'{p_taut * 1e3:.0f} mm along its {p_max * 1e3:.0f} mm path '
                             f'when open; allowed up to {allowed:.3g} N')

    def __init__(self, **kwargs) -> None:
        super().__init__('smc_controller',
                         automatically_declare_parameters_from_overrides=True, **kwargs)
        self.p = self._declare()
        self.sup = supervisor_from(self.p)
        self.path, self.loop = self.sup.path, self.sup.loop
        self._check_open_pose()
        self._throttle = EventThrottle(1.0)     # one line per event kind per second
        self._homing_done = None                # Future while grasp/home waits
        self._pubs()
        self._driver = self._local_driver()
        if self._driver is None:
            # the supervisor is shared by the subscription and the timers: the runner's lock
            self.runner = LoopRunner(self.sup, self._publish)
            self.cmd_pub = self.create_publisher(JointState, 'motor/command', 10)
            self.create_subscription(JointState, 'motor/joint_states', self._on_joint_state,
                                     _FEEDBACK_QOS)
            self.create_subscription(String, 'motor/state', self._on_motor_state, _LATCHED)
        else:
            self.runner = self._driver.host_loop(self.p['motor_name'], self.sup,
                                                 self.p['telemetry_rate_hz'])
            if not isinstance(self.runner, LoopRunner):
                # a copy runs in the driver's loop process: this one would only go stale
                self.sup = self.loop = None
        self.create_subscription(Float64, 'grasp/closure', self._on_closure, 10)
        self.create_subscription(Float64, 'grasp/diameter', self._on_diameter, 10)
        self.create_service(Trigger, 'grasp/open', self._on_open)
        # grasp/home awaits the homing and then the driver's answer: its own group, or the
        # pending call would hold the default group (the watchdog that ends the homing,
        # the client's response) for as long as it waits
        homing = ReentrantCallbackGroup()
        self.create_service(Trigger, 'grasp/home', self._on_home, callback_group=homing)
        self.set_zero = self.create_client(Trigger, 'motor/set_zero', callback_group=homing)
        self.add_post_set_parameters_callback(self._on_params_set)
        self.create_timer(0.01, self._watchdog)
        self.create_timer(1.0 / self.p['telemetry_rate_hz'], self._publish_telemetry)
        self.create_timer(1.0, self._publish_diagnostics)
        self._publish_status()
        self.get_logger().info(
            f"control {self.p['control_rate_hz']:g} Hz (on each new motor sample, "
            f"{'in the driver' if self._driver else 'over topics'}) on motor "
            f"{self.p['motor_name']!r}; gains {gains_from(self.p)}; "
            f"path {self.path.p_max * 1e3:.1f} mm")

    # --- parameters -----------------------------------------------------------------------
    def _declare(self) -> dict:
        p = declare(self, self.parameter_table())
        if p['diameter_min_m'] > p['diameter_max_m']:
            raise ParamError('diameter_min_m: must be <= diameter_max_m')
        if p['tension_min_n'] >= p['tension_max_n']:
            raise ParamError('tension_min_n: must be < tension_max_n')
        return p

    def _on_params_set(self, params) -> None:
        # Ranges were enforced by the descriptors before this runs (bad values are refused).
        # set_params takes the runner's lock: the loop steps in the CAN thread meanwhile.
        changed = False
        for param in params:
            if param.name in GAIN_PARAMS or param.name == 'feedback_timeout_s':
                self.p[param.name] = float(param.value)
                changed = changed or param.name in GAIN_PARAMS
        self.runner.set_params(gains_from(self.p), self.p['feedback_timeout_s'])
        if changed:
            self.get_logger().info(f'gains now {gains_from(self.p)}')

    # --- publishers -----------------------------------------------------------------------
    def _pubs(self) -> None:
        self.status_pub = self.create_publisher(String, 'grasp/status', _LATCHED)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.ref_pub = self.create_publisher(PointStamped, 'grasp/reference_tip', 10)
        self.tip_pub = self.create_publisher(PointStamped, 'grasp/tip', 10)
        self.scalar_pubs = {name: self.create_publisher(Float64, f'grasp/{name}', 10)
                            for name in ('error', 'tip_velocity', 'sliding', 'tension')}
        self.estimate_pub = self.create_publisher(Bool, 'grasp/estimate_valid', 10)

    def _publish_status(self, changed_only: bool = False) -> None:
        status = self.runner.status(changed_only)
        if status is None:
            return
        self.status_pub.publish(String(data=json.dumps(status, sort_keys=True)))

    def destroy_node(self) -> None:
        if self._driver is not None:        # no update may run for a controller gone
            self._driver.detach_loop(self.runner)
        super().destroy_node()

    def _local_driver(self):
        """The driver node of this process when the wiring is local (or auto and it is)."""
        wiring = self.p['wiring']
        driver = None if wiring == 'topics' else local_driver(self.context,
                                                              self.get_namespace())
        if driver is None and wiring == 'local':
            raise ParamError('wiring: local needs the driver in this process (bringup, the '
                             "launch file's gripper process); allowed here: auto, topics")
        return driver

    def _publish_telemetry(self) -> None:
        newest = self.runner.take_telemetry()
        if newest is None:
            return
        # the time of the motor sample the step used (as motor/joint_states), not of this timer
        stamp, s = stamp_from_seconds(newest[0]), newest[1]
        for pub, xy in ((self.ref_pub, s.tip_ref), (self.tip_pub, s.tip)):
            msg = PointStamped(point=point(xy))
            msg.header.stamp, msg.header.frame_id = stamp, 'base_link'
            pub.publish(msg)
        for name, value in (('error', s.tip_error), ('tip_velocity', s.v),
                            ('sliding', s.smc.sliding), ('tension', s.smc.tension)):
            self.scalar_pubs[name].publish(Float64(data=float(value)))
        self.estimate_pub.publish(Bool(data=s.estimate == FREE_SPACE))

    def _publish_diagnostics(self) -> None:
        values, reason = self.runner.report()
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK if values['running'] else DiagnosticStatus.WARN,
            name='smc_controller: loop', message=reason or 'commanding',
            hardware_id=self.p['motor_name'],
            values=[KeyValue(key=k, value=f'{v:.6g}' if isinstance(v, float) else str(v))
                    for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(array)

    # --- commands -------------------------------------------------------------------------
    @property
    def steps(self) -> int:
        return self.runner.counts()['steps']

    @property
    def repeated_samples(self) -> int:
        return self.runner.counts()['repeated']

    def _on_closure(self, msg: Float64) -> None:
        self.runner.command('command_closure', msg.data)

    def _on_diameter(self, msg: Float64) -> None:
        self.runner.command('command_diameter', msg.data)

    def _on_open(self, request: Trigger.Request, response: Trigger.Response):
        refused = [e.message for e in self.runner.command('open') if e.warning]
        response.success = not refused
        response.message = refused[0] if refused else 'opening (closure 0)'
        return response

    async def _on_home(self, request: Trigger.Request, response: Trigger.Response):
        """Runs the homing procedure, then asks the driver to set its zero there."""
        if self._homing_done is not None:
            response.success, response.message = False, 'homing is already running'
            return response
        self._homing_done = Future()
        self.runner.command('start_homing')
        try:
            await self._homing_done
            result = self.runner.homing_result()
            if not result.success:
                response.success, response.message = False, result.message
                return response
            zero_ok, zero_text = await self._request_zero()
            self.runner.command('zero_set', zero_ok)
            response.success = zero_ok
            response.message = f'{result.message}; motor/set_zero: {zero_text}'
            return response
        finally:
            self._homing_done = None

    async def _request_zero(self) -> tuple[bool, str]:
        if not self.set_zero.service_is_ready():
            return False, ('not available (is the driver running?); set motor.zero_offsets_rad '
                           'by the angle found instead')
        reply = await self.set_zero.call_async(Trigger.Request())
        return bool(reply.success), reply.message or ('done' if reply.success else 'refused')

    # --- feedback and the loop --------------------------------------------------------------
    def _on_motor_state(self, msg: String) -> None:
        try:
            status = parse_driver_state(json.loads(msg.data), self.p['motor_name'])
        except (ValueError, AttributeError, TypeError):
            self._log((Event('driver', 'motor/state: not the driver\'s JSON, ignored', True),))
            return
        self.runner.command('driver_state', status)

    def _on_joint_state(self, msg: JointState) -> None:
        received = time.monotonic()
        try:
            i = list(msg.name).index(self.p['motor_name'])
            angle, velocity = float(msg.position[i]), float(msg.velocity[i])
            effort = float(msg.effort[i]) if len(msg.effort) > i else math.nan
        except (ValueError, IndexError):
            return
        self.runner.sample(stamp_seconds(msg.header.stamp), received, angle, velocity, effort)

    def _watchdog(self) -> None:
        # on the fast path the runner polls the driver's state itself
        self._log(self.runner.watchdog())
        self._publish_status(changed_only=True)
        if self._homing_done is not None and not self._homing_done.done() \
                and self.runner.mode() != 'homing':
            self._homing_done.set_result(True)

    def _publish(self, torque: float) -> None:
        """Over topics: motor/command at once."""
        cmd = JointState(name=[self.p['motor_name']], effort=[torque])
        cmd.header.stamp = self.get_clock().now().to_msg()
        self.cmd_pub.publish(cmd)

    def _log(self, events: tuple[Event, ...]) -> None:
        logger, now = self.get_logger(), time.monotonic()
        for event in events:
            line = self._throttle.admit(event, now)
            if line is None:
                continue
            if event.warning:        # rclpy: one severity per call site
                logger.warning(line)
            else:
                logger.info(line)


def main(args: list[str] | None = None) -> int:
    args = node_args('controller', __doc__.split('\n\n')[0],
                     (SmcController.parameter_table(),), args)
    return run_nodes(lambda: [SmcController()], 'smc_controller', args)


if __name__ == '__main__':
    sys.exit(main())
