"""``driver``: node ``gm6020_driver``, the ROS edge of :mod:`logspiral_ros.hardware`.

Publishes ``motor/joint_states`` (JointState), ``motor/state`` (std_msgs/String, JSON,
latched: enabled, active, level, per-motor reasons) and ``/diagnostics`` (1 Hz);
subscribes ``motor/command`` (JointState: name + effort in N*m); serves ``motor/enable``
(std_srvs/SetBool) and ``motor/set_zero`` (std_srvs/Trigger: joint zero at the present
rotor angle, clears position_uncertain). The bus comes from a factory: SocketCAN; with
``interface: rig`` a local socket to the simulated rig running in its own process (the
``sim_rig`` executable, ``nodes/sim_rig.py``: emulated GM6020, gripper plant, object,
``sim/*`` ground truth); with ``interface: sim`` the same rig built in this process, on a
virtual bus (one process, and the kernel-queue faults for tests). The driver code path is
the one used on hardware. With socketcan and rig the bus and the :class:`Driver` live in
the driver's loop process (:mod:`~logspiral_ros.ros.loop_process`, a child without ROS);
this node relays to it. A controller built in the same process hands its supervisor to
:meth:`host_loop`, which runs it in the CAN thread on each feedback frame (the fast path;
after a stall not on the frames that queued behind newer ones: ``Driver.LOOP_WINDOW``).
"""
from __future__ import annotations

import dataclasses
import json
import math
import sys
import threading
import time
import traceback
from collections.abc import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger

from logspiral_ros.control.loop_runner import LoopRunner
from logspiral_ros.control.supervisor import Supervisor, parse_driver_state
from logspiral_ros.hardware import gm6020
from logspiral_ros.hardware.realtime import DEFAULT_PRIORITY, PRIORITY_RANGE
from logspiral_ros.hardware.driver_core import (
    ConfigError, Driver, DriverConfig, JointSample, MotorConfig)
from logspiral_ros.ros.loop_process import BusSpec, LoopProcess, RemoteLoop
from logspiral_ros.sim.child_process import ChildGone
from logspiral_ros.ros.local import register_driver, unregister_driver
from logspiral_ros.ros.msgs import stamp_from_seconds
from logspiral_ros.ros.params import Param, declare, gripper_table
from logspiral_ros.ros.runtime import node_args, run_nodes
from logspiral_ros.ros.rig import (
    CHANNEL, MOTOR_IDS, SIM_FAULT_PARAMS, SIM_PARAMS, SIM_START_ENABLED, SUPPLY_VOLTAGE,
    VOLTAGE_FULL_SCALE, open_rig, rig_channel, rig_config)

_STATE_QOS = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)

_BACK_EMF = round(24.0 / (320 * math.pi / 30), 6)   # V s/rad: 24 V at 320 rpm no-load

PARAMS = (
    Param('interface', 'socketcan', 'socketcan (hardware), rig (the sim_rig process of '
          'this namespace and channel, over a local socket) or sim (the simulated rig in '
          'this process, on a virtual bus)', choices=('socketcan', 'rig', 'sim')),
    CHANNEL,
    Param('bitrate', 1000000, 'bit/s; must match `ip link` on socketcan',
          range=(10000, 1000000)),
    MOTOR_IDS,
    Param('motor.names', ['gm6020'], 'joint name per motor'),
    Param('motor.directions', [1], '+1 or -1 per motor: joint = direction * (rotor - offset)',
          range=(-1, 1)),
    Param('motor.zero_offsets_rad', [0.0], 'rotor angle (rad) that is joint zero, per motor'),
    Param('reserved_can_ids', [], 'CAN IDs used by other devices on the bus (collisions '
          'rejected)', kind='int_list', range=(0, 0x7FF)),
    Param('control_mode', 'current', 'current (0x1FE/0x2FE) or voltage (0x1FF/0x2FF)',
          choices=('current', 'voltage')),
    Param('torque_constant_nm_per_a', 0.741, 'N*m/A', range=(0.01, 5.0)),
    Param('effort_limit_nm', 1.2, 'largest |effort| accepted (N*m)', range=(0.0, 10.0)),
    Param('clamp_commands', False, 'true: saturate commands beyond effort_limit_nm; '
          'false: reject'),
    Param('voltage_limit_raw', 25000, 'voltage mode: largest |raw| sent', range=(0, 30000)),
    VOLTAGE_FULL_SCALE,
    SUPPLY_VOLTAGE,
    Param('winding_resistance_ohm', 1.8, 'voltage mode feed-forward (estimate)',
          range=(0.01, 100.0)),
    Param('back_emf_constant_v_s_per_rad', _BACK_EMF, 'voltage mode feed-forward',
          range=(0.01, 10.0)),
    Param('command_timeout_s', 0.1, 'zero output when no command for longer',
          range=(0.005, 10.0)),
    Param('feedback_timeout_s', 0.1, 'ERROR and zero output when no feedback for longer',
          range=(0.005, 10.0)),
    Param('max_temperature_c', 70.0, 'zero output above', range=(20.0, 125.0)),
    Param('temperature_hysteresis_c', 10.0, 'resume below max_temperature_c minus this',
          range=(0.5, 50.0)),
    Param('publish_rate_hz', 1000.0, 'motor/joint_states rate, up to the 1 kHz feedback rate',
          range=(1.0, 1000.0)),
    Param('output_rate_hz', 500.0, 'command frame refresh rate (commands are also sent at '
          'once)', range=(10.0, 1000.0)),
    Param('start_enabled', False, 'hardware: start with output enabled'),
)
# The CAN receive thread's scheduling: controller_manager's default where the thread is in
# the loop process (socketcan, rig: it blocks in recv between frames and the simulated
# world keeps its own sim.thread_priority); normal with the rig in the driver's process
# (sim), whose world would wait behind it (README, "Real-time priority").
THREAD_PRIORITY = Param(
    'thread_priority', DEFAULT_PRIORITY, "SCHED_FIFO priority of the CAN receive thread, "
    "where the fast path's read -> update -> write runs (default: controller_manager's on "
    'socketcan and rig, normal scheduling with interface sim); 0 = normal scheduling; '
    'refused by the OS (no rtprio limit): one warning, normal priority',
    range=PRIORITY_RANGE)
SIM_THREAD_PRIORITY = dataclasses.replace(THREAD_PRIORITY, default=0)


class DriverNode(Node):
    """Thin adapter: parameters -> :class:`Driver`, ROS messages <-> driver calls."""

    @staticmethod
    def parameter_table(interface: str = 'sim') -> tuple[Param, ...]:
        """Every parameter; the TEST-ONLY fault injection exists only in sim; with rig
        the simulated world's parameters are the sim_rig node's; thread_priority's
        default is the interface's (SCHED_FIFO in the loop process, normal with sim)."""
        if interface == 'rig':
            return PARAMS + (THREAD_PRIORITY, SIM_START_ENABLED) + tuple(gripper_table())
        if interface == 'sim':
            return PARAMS + (SIM_THREAD_PRIORITY,) + SIM_PARAMS + tuple(gripper_table()) \
                + SIM_FAULT_PARAMS
        return PARAMS + (THREAD_PRIORITY,) + SIM_PARAMS + tuple(gripper_table())

    def __init__(self, **kwargs) -> None:
        super().__init__('gm6020_driver',
                         automatically_declare_parameters_from_overrides=True, **kwargs)
        # the user's interface decides the table; declare() checks it with the rest
        interface = self.get_parameter('interface').value if self.has_parameter('interface') \
            else PARAMS[0].default
        self.p = declare(self, self.parameter_table(interface),   # nothing opened yet
                         owner=_owner(interface))
        self.config = driver_config(self.p)
        self.rig = None                               # sim: the rig behind the bus
        self._make_publishers()
        self.driver = None
        try:
            self.driver = self._open_driver()
            self._start()
        except BaseException:
            if self.rig is not None:                  # no plant process may outlive us
                self.rig.stop()
            if self.driver is not None:               # nor a receive thread, a socket or
                self.driver.close()                   # a loop process
            raise

    def _make_publishers(self) -> None:
        self.joint_pub = self.create_publisher(JointState, 'motor/joint_states', 10)
        self.state_pub = self.create_publisher(String, 'motor/state', _STATE_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._publish_period = 1.0 / self.p['publish_rate_hz']
        self._next_publish = 0.0
        self._updated: set[str] = set()
        self._publish_lock = threading.Lock()
        self._last_state = ''
        self._last_state_time = 0.0
        self.rejected_commands = 0                    # of motor/command, for its warning
        self._fast: tuple[str, Callable[[JointSample, float, float], None]] | None = None
        self._fast_lock = threading.Lock()      # held while an update runs: see detach_loop
        self._fast_failures = 0
        self._loop_runner: object | None = None

    def _start(self) -> None:
        self.create_subscription(JointState, 'motor/command', self._on_command, 10)
        self.create_service(SetBool, 'motor/enable', self._on_enable)
        self.create_service(Trigger, 'motor/set_zero', self._on_set_zero)
        self.create_timer(1.0, self._publish_diagnostics)
        self.create_timer(0.05, self._publish_state)
        self.driver.start()
        if self.driver.priority_error:
            self.get_logger().warning(self.driver.priority_error)
        if self.rig is not None:
            self.rig.start()
            if self.rig.priority_error:
                self.get_logger().warning(self.rig.priority_error)
        register_driver(self.context, self.get_namespace(), self)
        self.get_logger().info(
            f"{self.p['interface']} {self.p['channel']}: motors "
            f"{[(m.name, m.motor_id) for m in self.config.motors]}, {self.config.mode.value} "
            f"mode, {'enabled' if self.config.start_enabled else 'disabled'}"
            + ('' if self.rig is not None else ', the bus and the loop in a process of '
               'their own'))

    # --- setup ---------------------------------------------------------------------
    def _open_driver(self) -> Driver | LoopProcess:
        """sim: the rig and the driver in this process; rig, socketcan: the driver in its
        loop process (:mod:`~logspiral_ros.ros.loop_process`)."""
        ids = tuple(m.motor_id for m in self.config.motors)
        if self.p['interface'] == 'sim':
            self.rig = open_rig(self, self.p, rig_config(
                self.p, self.p['channel'], ids, self.config.voltage_full_scale_raw))
            return Driver(self.config, self.rig.driver_bus, output_rate=self.p['output_rate_hz'],
                          on_feedback=self._on_feedback, priority=self.p['thread_priority'])
        channel = rig_channel(self.get_namespace(), self.p['channel']) \
            if self.p['interface'] == 'rig' else self.p['channel']
        return LoopProcess(self.config, BusSpec(self.p['interface'], channel,
                                                self.p['bitrate'], ids),
                           self.p['output_rate_hz'], self.p['thread_priority'],
                           on_feedback=self._publish_sample, on_log=self._log_error)

    def destroy_node(self) -> None:
        unregister_driver(self.context, self.get_namespace(), self)
        super().destroy_node()

    # --- the fast path ----------------------------------------------------------------
    def host_loop(self, motor: str, sup: Supervisor, telemetry_rate: float
                  ) -> LoopRunner | RemoteLoop:
        """A controller's loop on this driver's fast path: ``sup`` steps on every feedback
        frame of ``motor`` (but those queued behind newer ones: ``Driver.LOOP_WINDOW``) in
        the CAN receive thread, its command written there; in this process (interface sim)
        or in the loop process (a copy of ``sup`` runs there). The runner to command and
        read it through (its telemetry wanted at ``telemetry_rate``, Hz); :meth:`detach_loop`
        with it before the controller goes."""
        self._check_motor(motor)
        with self._fast_lock:
            if self._loop_runner is not None:
                raise ConfigError('wiring: a controller already runs on this driver\'s fast '
                                  'path; allowed here: topics')
            if isinstance(self.driver, LoopProcess):
                self._loop_runner = self.driver.host_loop(motor, sup, telemetry_rate)
                return self._loop_runner
        runner = LoopRunner(sup, lambda torque: self.driver.command([motor], [torque]),
                            driver_state=lambda: parse_driver_state(self.driver.state(), motor))
        self.attach_loop(motor, lambda sample, received, arrival: runner.feed(
            sample, motor, received, arrival))
        self._loop_runner = runner
        return runner

    def detach_loop(self, runner: object) -> None:
        """After it returns the loop of ``runner`` (or the update given to
        :meth:`attach_loop`) runs no more (one in flight is waited for)."""
        with self._fast_lock:
            if runner is self._loop_runner:
                if isinstance(self.driver, LoopProcess):
                    self.driver.detach()
                self._fast, self._loop_runner = None, None
            elif self._fast is not None and self._fast[1] == runner:
                self._fast = None

    def attach_loop(self, motor: str,
                    update: Callable[[JointSample, float, float], None]) -> None:
        """In process (interface sim): ``update(sample, received, arrival)`` runs in the CAN
        receive thread on every feedback frame of ``motor`` (but those queued behind newer
        ones), before anything is published (monotonic s: received, its read; arrival,
        when it entered the receive queue, the read with ``interface: sim``)."""
        self._check_motor(motor)
        if isinstance(self.driver, LoopProcess):
            raise ConfigError('attach_loop: the driver runs in its loop process; use host_loop')
        with self._fast_lock:
            if self._fast is not None and self._fast[1] != update:
                raise ConfigError('wiring: a controller already runs on this driver\'s fast '
                                  'path; allowed here: topics')
            self._fast = (motor, update)

    def _check_motor(self, motor: str) -> None:
        if motor not in [m.name for m in self.config.motors]:
            raise ConfigError(f'motor_name: the driver has no motor {motor[:64]!r}; allowed: '
                              + ', '.join(m.name for m in self.config.motors))

    def state(self) -> dict:
        """What motor/state says (:meth:`Driver.state`)."""
        return self.driver.state()

    # --- ROS callbacks -------------------------------------------------------------
    def _on_feedback(self, name: str, arrival: float) -> None:
        """In process: the CAN receive thread, on each feedback frame."""
        now = time.monotonic()
        with self._fast_lock:
            fast = self._fast
            if fast is not None and fast[0] == name:
                try:
                    # read -> update -> write, in this thread
                    fast[1](self.driver.sample(), now, arrival)
                except Exception:  # noqa: BLE001 - the samples must still go out (logged once)
                    self._fast_failures += 1
                    if self._fast_failures == 1:
                        self._log_error('the fast-path update raised; detached:\n'
                                        + traceback.format_exc())
                    self._fast = None
        self._publish_sample(name, now, None)

    def _log_error(self, line: str) -> None:
        self.get_logger().error(line)

    def _publish_sample(self, name: str, now: float, sample: JointSample | None) -> None:
        """motor/joint_states after a feedback frame of ``name`` (read at ``now``; the
        sample: None in process, the driver's newest)."""
        # Publish on a fixed schedule (no drift) once every motor has reported, or after
        # two periods, so one silent motor does not stop the others'. Half a feedback
        # period (0.5 ms) of tolerance: at 1 kHz every frame is published.
        with self._publish_lock:
            self._updated.add(name)
            complete = len(self._updated) == len(self.config.motors)
            due = now >= self._next_publish - 0.0005
            if not (due and complete) and now < self._next_publish + self._publish_period:
                return
            self._next_publish = max(self._next_publish + self._publish_period,
                                     now - self._publish_period)
            self._updated.clear()
        if sample is None:
            sample = self.driver.sample()
        msg = JointState()
        msg.header.stamp = stamp_from_seconds(sample.stamp)
        msg.name = list(sample.names)
        msg.position, msg.velocity, msg.effort = (
            list(sample.position), list(sample.velocity), list(sample.effort))
        try:
            self.joint_pub.publish(msg)
        except RuntimeError:    # RCLError, InvalidHandle
            # the receive thread outlives the context at shutdown: a signal can end it
            # between any check and this publish (a SIGTERM test printed a traceback once)
            if self.context.ok():
                raise

    def _on_command(self, msg: JointState) -> None:
        reason = self.driver.command(list(msg.name), list(msg.effort))
        if reason is not None:
            # reason is bounded by the core (names cut to 64 characters); one line a second
            self.rejected_commands += 1
            self.get_logger().warning(
                f'motor/command rejected ({self.rejected_commands} so far): {reason}',
                throttle_duration_sec=1.0)

    def _on_enable(self, request: SetBool.Request, response: SetBool.Response):
        if not self.driver.set_enabled(request.data):
            response.success, response.message = False, 'shutting down'
            return response
        response.success = True
        response.message = 'enabled' if request.data else 'disabled'
        self.get_logger().info(f'motor/enable: {response.message}')
        return response

    def _on_set_zero(self, request: Trigger.Request, response: Trigger.Response):
        # homing: every motor's joint position becomes 0 at its present rotor angle
        try:
            offsets = self.driver.set_zero()
        except ValueError as err:
            response.success, response.message = False, str(err)
            return response
        response.success = True
        response.message = 'zero_offsets_rad: ' + ', '.join(
            f'{name} {offset:.6f}' for name, offset in offsets.items())
        self.get_logger().info(f'motor/set_zero: {response.message}')
        return response

    def _publish_state(self) -> None:
        state = json.dumps(self.state(), sort_keys=True)
        now = time.monotonic()
        if state != self._last_state or now - self._last_state_time >= 1.0:
            self._last_state, self._last_state_time = state, now
            self.state_pub.publish(String(data=state))

    def _publish_diagnostics(self) -> None:
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        statuses, bus, enabled = self.driver.diagnostics()
        array.status = [self._motor_diag(s, enabled) for s in statuses] + [self._bus_diag(bus)]
        self.diag_pub.publish(array)

    def _motor_diag(self, s, enabled: bool) -> DiagnosticStatus:
        values = {
            'motor_id': s.motor_id, 'feedback_rate_hz': s.feedback_rate,
            'temperature_c': s.temperature, 'command_age_s': s.command_age,
            'feedback_age_s': s.feedback_age, 'command_nm': s.command,
            'output_raw': s.output_raw, 'position_rad': s.position,
            'velocity_rad_s': s.velocity, 'effort_nm': s.effort,
            'turn_gaps': s.turn_gaps, 'invalid_frames': s.invalid_frames,
            'enabled': enabled}
        return DiagnosticStatus(
            level=bytes([s.level]), name=f'gm6020_driver: {s.name}',
            message=s.message,
            hardware_id=f"{self.p['channel']}:0x{gm6020.feedback_id(s.motor_id):03X}",
            values=[KeyValue(key=k, value=_fmt(v)) for k, v in values.items()])

    def _bus_diag(self, values: dict) -> DiagnosticStatus:
        faults = values['bus_faults']
        level = 2 if faults else (1 if values['tx_full'] or values['tx_errors']
                                  or values['error_frames'] else 0)
        return DiagnosticStatus(
            level=bytes([level]), name='gm6020_driver: bus',
            message=faults.replace(',', ', ') if faults else 'ok',
            hardware_id=self.p['channel'],
            values=[KeyValue(key=k, value=_fmt(v)) for k, v in values.items()])

    # --- shutdown ------------------------------------------------------------------
    def stop_output(self) -> list[int]:
        """Zero frames on every used command ID; the emulator (sim) consumes them last."""
        unregister_driver(self.context, self.get_namespace(), self)
        # not under _fast_lock: the zeros must go out even if an update never returns (one
        # in flight is harmless: after the core's shutdown every output is zero)
        self._fast = None
        try:
            sent = self.driver.shutdown()
        except ChildGone:                 # said where it ended the run; "NOT sent" below
            sent = []
        if self.rig is not None:
            self.rig.stop()
        self.driver.close()
        # The ROS context is usually gone by now (signal): plain stderr, not rosout.
        missing = sorted(set(self.driver.command_ids) - set(sent))
        line = 'zero frames sent on ' + ', '.join(f'0x{i:03X}' for i in sent)
        if missing:
            line += '; NOT sent on ' + ', '.join(f'0x{i:03X}' for i in missing)
        print(f'[gm6020_driver] {line}', file=sys.stderr, flush=True)
        return sent


def _fmt(value) -> str:
    if isinstance(value, float):
        return 'inf' if math.isinf(value) else f'{value:.6g}'
    return str(value)


def _owner(interface: object) -> str:
    """How a refusal names the node: its table depends on the interface."""
    shown = interface if interface in ('sim', 'rig') else 'socketcan'
    return f'gm6020_driver with interface {shown}'


def driver_config(p: dict) -> DriverConfig:
    ids = p['motor.ids']
    for key in ('motor.names', 'motor.directions', 'motor.zero_offsets_rad'):
        if len(p[key]) != len(ids):
            raise ConfigError(f'{key}: need one entry per motor.ids entry ({len(ids)}), '
                              f'got {len(p[key])}')
    motors = tuple(
        MotorConfig(name, motor_id, gm6020.Calibration(direction, offset,
                                                       p['torque_constant_nm_per_a']))
        for name, motor_id, direction, offset in zip(
            p['motor.names'], ids, p['motor.directions'], p['motor.zero_offsets_rad']))
    sim = p['interface'] in ('sim', 'rig')
    return DriverConfig(
        motors=motors, mode=gm6020.Mode(p['control_mode']), effort_limit=p['effort_limit_nm'],
        clamp_commands=p['clamp_commands'], voltage_limit_raw=p['voltage_limit_raw'],
        voltage_full_scale_raw=p['voltage_full_scale_raw'], supply_voltage=p['supply_voltage_v'],
        winding_resistance=p['winding_resistance_ohm'],
        back_emf_constant=p['back_emf_constant_v_s_per_rad'],
        command_timeout=p['command_timeout_s'], feedback_timeout=p['feedback_timeout_s'],
        max_temperature=p['max_temperature_c'],
        temperature_hysteresis=p['temperature_hysteresis_c'],
        start_enabled=p['sim.start_enabled'] if sim else p['start_enabled'],
        reserved_can_ids=tuple(p['reserved_can_ids']))


# --help: the default interface's table (socketcan: its thread_priority default), with
# every simulation parameter, the test-only faults too (said to be interface sim's only)
_HELP_TABLE = DriverNode.parameter_table('socketcan') + tuple(
    dataclasses.replace(p, description=f'interface sim only, {p.description}')
    for p in SIM_FAULT_PARAMS)


def main(args: list[str] | None = None) -> int:
    args = node_args('driver', __doc__.split('\n\n')[0], (_HELP_TABLE,), args)
    return run_nodes(lambda: [DriverNode()], 'gm6020_driver', args,
                     on_exit=DriverNode.stop_output, config_errors=(ConfigError, ChildGone))


if __name__ == '__main__':
    sys.exit(main())
