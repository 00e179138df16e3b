"""``driver``: node ``gm6020_driver``, the ROS edge of :mod:`logspiral_ros.hardware`.

Publishes ``motor/joint_states`` (JointState), ``motor/state`` (std_msgs/String, JSON,
latched: enabled, active, level, per-motor reasons) and ``/diagnostics`` (1 Hz);
subscribes ``motor/command`` (JointState: name + effort in N*m); serves ``motor/enable``
(std_srvs/SetBool) and ``motor/set_zero`` (std_srvs/Trigger: joint zero at the present
rotor angle, clears position_uncertain). ``interface: sim`` runs the emulated GM6020 on a
python-can virtual bus in this process; the driver code path is the one used on hardware. In sim the plant's
ground truth is published too: ``sim/joint_states`` and, with ``sim.object_diameter_m`` > 0,
``sim/grasp`` (String, JSON: contacts, enclosed, tension, held, center_m: where the object is).
"""
from __future__ import annotations

import dataclasses
import json
import math
import sys
import threading
import time
from collections.abc import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger

from logspiral_ros.hardware import gm6020
from logspiral_ros.hardware.driver_core import (
    LEVEL_NAMES, ConfigError, Driver, DriverConfig, JointSample, MotorConfig)
from logspiral_ros.ros.local import register_driver, unregister_driver
from logspiral_ros.ros.msgs import stamp_from_seconds
from logspiral_ros.ros.params import Param, ParamError, declare, design_from, gripper_table
from logspiral_ros.ros.runtime import node_args, run_nodes
from logspiral_ros.sim.plant import PLANT_OPTION_KEYS, PlantOptions, plant_options_from_dict

_STATE_QOS = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)

_BACK_EMF = round(24.0 / (320 * math.pi / 30), 6)   # V s/rad: 24 V at 320 rpm no-load

PARAMS = (
    Param('interface', 'socketcan', 'python-can interface: socketcan (hardware) or sim '
          '(emulator on an in-process virtual bus)', choices=('socketcan', 'sim')),
    Param('channel', 'can0', 'CAN channel (sim: name of the virtual channel)'),
    Param('bitrate', 1000000, 'bit/s; must match `ip link` on socketcan',
          range=(10000, 1000000)),
    Param('motor.ids', [1], 'GM6020 IDs, one per motor', range=(1, 7)),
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
    Param('voltage_full_scale_raw', 25000, 'raw value equal to supply_voltage_v (25000 '
          'current firmware, 30000 old)', range=(25000, 30000)),
    Param('supply_voltage_v', 24.0, 'V', range=(6.0, 30.0)),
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
# The simulator (interface sim). Declared on hardware too, so one parameter file serves both.
SIM_PARAMS = (
    Param('sim.start_enabled', True, 'sim: start with output enabled'),
    Param('sim.load', 'gripper', 'sim: first motor drives the gripper plant, or a bare rotor',
          choices=('gripper', 'inertia')),
    Param('sim.gripper_params_file', '', "sim: a parameter file whose gripper.* overlay the "
          "simulated plant's design only (a printed part differs from its model); empty: "
          'the plant is the design every node uses'),
    Param('sim.object_diameter_m', 0.0, 'sim, load gripper: diameter of a cylinder in the '
          'plant (m); 0 = no object', range=(0.0, 0.2)),
    Param('sim.object_center_m', [], 'sim: the cylinder center (x, y) in the base frame (m); '
          'empty: a fixed one where the wrap closes on it, a movable one laid on the '
          'curl-side face to be scooped', kind='float_list', range=(-1.0, 1.0)),
    Param('sim.object_mass_kg', 0.0, 'sim: 0 = the cylinder is fixed in place; > 0 = a free '
          'body of this mass under gravity', range=(0.0, 100.0)),
    Param('sim.mount_pitch_rad', 0.0, 'sim: mount tilted tip-up by this angle (gravity '
          'rotated); half the taper angle levels the curl-side face', range=(-1.5708, 1.5708)),
    Param('sim.plant_process', True, "sim, load gripper: step the plant in a process of "
          "its own (its CPU time then does not hold this process's GIL, which the CAN "
          "thread and the controller's fast path need); false: in the emulator's thread"),
    Param('sim.joint_states_rate_hz', 100.0, "sim, load gripper: rate of sim/joint_states "
          "(the plant's true joints, URDF names); 0 = off", range=(0.0, 1000.0)),
) + tuple(
    Param(f'plant.{key}', getattr(PlantOptions, field), f'sim: plant option {field}',
          range=(0.0, 1e12)) for key, field in PLANT_OPTION_KEYS.items())
# TEST-ONLY fault injection, declared only with interface sim (settable at run time).
SIM_FAULT_PARAMS = (
    Param('sim_fault.drop_feedback', False, 'TEST ONLY: the emulated motors stop answering',
          dynamic=True),
    Param('sim_fault.corrupt_feedback', False, 'TEST ONLY: malformed feedback frames',
          dynamic=True),
    Param('sim_fault.bus_off', False, 'TEST ONLY: bus-off (error frame, tx queue fills)',
          dynamic=True),
    Param('sim_fault.enobufs', False, 'TEST ONLY: every send fails with ENOBUFS', dynamic=True),
    Param('sim_fault.temperature_c', -1.0, 'TEST ONLY: reported temperature, -1 = model',
          range=(-1.0, 200.0), dynamic=True),
)


def plant_design(p: dict):
    """The simulated plant's design: every node's gripper.*, overlaid by the gripper: values
    of sim.gripper_params_file if one is given."""
    from logspiral_ros.model.design import DesignError, load_values
    values = dict(p)
    if p['sim.gripper_params_file']:
        try:
            overlay = load_values(p['sim.gripper_params_file'])
        except DesignError as err:
            raise ParamError(f'sim.gripper_params_file: {err}') from None
        values.update({f'gripper.{k}': v for k, v in overlay.items()})
    return design_from(values)


def sim_fault_update(faults, name: str, value) -> None:
    """Apply one TEST-ONLY sim_fault.* parameter to the emulator's fault injector."""
    key = name.split('.', 1)[1]
    if key == 'bus_off':
        faults.set_bus_off(bool(value))
    elif key == 'temperature_c':
        faults.temperature = None if value < 0 else float(value)
    else:
        setattr(faults, key, bool(value))


class DriverNode(Node):
    """Thin adapter: parameters -> :class:`Driver`, ROS messages <-> driver calls."""

    @staticmethod
    def parameter_table(interface: str = 'sim') -> tuple[Param, ...]:
        """Every parameter; the TEST-ONLY fault injection exists only in sim."""
        base = PARAMS + SIM_PARAMS + tuple(gripper_table())
        return base + SIM_FAULT_PARAMS if interface == 'sim' else base

    def __init__(self, **kwargs) -> None:
        super().__init__('gm6020_driver',
                         automatically_declare_parameters_from_overrides=True, **kwargs)
        # the user's interface decides the table; declare() checks it with the rest
        interface = self.get_parameter('interface').value if self.has_parameter('interface') \
            else PARAMS[0].default
        self.p = declare(self, self.parameter_table(interface))   # nothing opened yet
        self.config = _driver_config(self.p)
        self.emulator = None
        self.plant = None                             # sim, load gripper: the ground truth
        bus = self._open_bus()
        self.driver = Driver(self.config, bus, output_rate=self.p['output_rate_hz'],
                             on_feedback=self._on_feedback)
        self.joint_pub = self.create_publisher(JointState, 'motor/joint_states', 10)
        self.state_pub = self.create_publisher(String, 'motor/state', _STATE_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_subscription(JointState, 'motor/command', self._on_command, 10)
        self.create_service(SetBool, 'motor/enable', self._on_enable)
        self.create_service(Trigger, 'motor/set_zero', self._on_set_zero)
        self.create_timer(1.0, self._publish_diagnostics)
        self.create_timer(0.05, self._publish_state)
        self._publish_period = 1.0 / self.p['publish_rate_hz']
        self._next_publish = 0.0
        self._updated: set[str] = set()
        self._publish_lock = threading.Lock()
        self._last_state = ''
        self._last_state_time = 0.0
        self.rejected_commands = 0
        self._fast: tuple[str, Callable[[JointSample, float], None]] | None = None
        if self.plant is not None and self.p['sim.joint_states_rate_hz'] > 0.0:
            self.truth_names = self.plant.design.joint_names()
            self.truth_pub = self.create_publisher(JointState, 'sim/joint_states', 10)
            self.create_timer(1.0 / self.p['sim.joint_states_rate_hz'], self._publish_truth)
        if self.plant is not None and self.plant.obstacle is not None:
            # the simulator's ground truth on the grasp, for the demo and tests
            self.grasp_pub = self.create_publisher(String, 'sim/grasp', 10)
            self.create_timer(0.1, self._publish_grasp)
        self.driver.start()
        if self.emulator is not None:
            self.emulator.start()
        register_driver(self.get_namespace(), self)
        self.get_logger().info(
            f"{self.p['interface']} {self.p['channel']}: motors "
            f"{[(m.name, m.motor_id) for m in self.config.motors]}, {self.config.mode.value} "
            f"mode, {'enabled' if self.config.start_enabled else 'disabled'}")

    # --- setup ---------------------------------------------------------------------
    def _open_bus(self):
        ids = [m.motor_id for m in self.config.motors]
        if self.p['interface'] == 'sim':
            return self._open_sim(ids)
        from logspiral_ros.hardware.bus import open_bus
        try:
            return open_bus(self.p['interface'], self.p['channel'], self.p['bitrate'], ids)
        except (OSError, Exception) as err:  # python-can raises several types here
            raise ConfigError(f"channel: cannot open {self.p['interface']} "
                              f"{self.p['channel']!r} ({err})") from None

    def _open_sim(self, ids: list[int]):
        from logspiral_ros.hardware.emulator import GM6020Emulator, RotorLoad, sim_bus_pair
        driver_end, emulator_end, self.faults = sim_bus_pair(self.p['channel'], ids)
        loads = {m: RotorLoad() for m in ids}
        if self.p['sim.load'] == 'gripper':
            from logspiral_ros.sim.plant import GripperPlant
            from logspiral_ros.sim.plant_process import PlantProcess
            design = plant_design(self.p)
            options = plant_options_from_dict(
                {k[len('plant.'):]: v for k, v in self.p.items() if k.startswith('plant.')})
            kind = PlantProcess if self.p['sim.plant_process'] else GripperPlant
            try:
                self.plant = kind(design, obstacle=self._sim_object(design),
                                  pitch=self.p['sim.mount_pitch_rad'],
                                  supply_voltage=self.p['supply_voltage_v'], **options)
            except ValueError as err:        # e.g. plant.max_substep_s 0
                raise ConfigError(f'plant: {err}') from None
            loads[ids[0]] = self.plant
        self.emulator = GM6020Emulator(
            emulator_end, loads, faults=self.faults,
            voltage_full_scale_raw=self.config.voltage_full_scale_raw)
        self.add_on_set_parameters_callback(self._on_set_fault)
        return driver_end

    def _sim_object(self, design):
        diameter, mass = self.p['sim.object_diameter_m'], self.p['sim.object_mass_kg']
        if diameter == 0.0:
            return None
        from logspiral_ros.sim.grasp import place_object, place_on_top
        from logspiral_ros.sim.plant import Cylinder
        center = self.p['sim.object_center_m']
        try:
            if center:
                return Cylinder(tuple(center), diameter, mass or None)
            return place_on_top(design, diameter, mass=mass) if mass \
                else place_object(design, diameter)
        except (TypeError, ValueError) as err:
            name = 'sim.object_center_m' if center else 'sim.object_diameter_m'
            raise ConfigError(f'{name}: {err}') from None

    def _publish_grasp(self) -> None:
        from logspiral_ros.sim.grasp import evaluate_grasp
        report = evaluate_grasp(self.plant.design, self.plant.obstacle, self.plant.state)
        if self.context.ok():
            self.grasp_pub.publish(String(data=json.dumps(dataclasses.asdict(report))))

    def _on_set_fault(self, params) -> SetParametersResult:
        for param in params:
            if param.name.startswith('sim_fault.'):
                sim_fault_update(self.faults, param.name, param.value)
        return SetParametersResult(successful=True)

    # --- the in-process fast path ---------------------------------------------------
    def attach_loop(self, motor: str, update: Callable[[JointSample, float], None]) -> None:
        """``update(sample, received)`` runs in the CAN receive thread on every feedback
        frame of ``motor``, before anything is published (received: monotonic s)."""
        if motor not in [m.name for m in self.config.motors]:
            raise ConfigError(f'motor_name: the driver has no motor {motor[:64]!r}; allowed: '
                              + ', '.join(m.name for m in self.config.motors))
        self._fast = (motor, update)

    def command_local(self, names: list[str], efforts: list[float]) -> str | None:
        """motor/command without the message (the fast path): the rejection, or None."""
        reason = self.driver.command(names, efforts)
        if reason is not None:
            self.rejected_commands += 1
        return reason

    def state(self) -> dict:
        """What motor/state says: enabled, level, per motor the reasons and, typed for
        the controller, whether it is ``commandable`` and its ``position_valid``."""
        statuses = self.driver.status()
        enabled = self.driver.core.enabled
        return {
            'enabled': enabled,
            'active': all(s.active for s in statuses),
            'level': LEVEL_NAMES[max(s.level for s in statuses)],
            'motors': {s.name: {
                'level': LEVEL_NAMES[s.level], 'active': s.active, 'reasons': list(s.reasons),
                'commandable': enabled and LEVEL_NAMES[s.level] != 'ERROR',
                'position_valid': 'position_uncertain' not in s.reasons}
                for s in statuses}}

    # --- ROS callbacks -------------------------------------------------------------
    def _on_feedback(self, name: str) -> None:
        now = time.monotonic()
        fast = self._fast
        if fast is not None and fast[0] == name:
            fast[1](self.driver.sample(), now)      # read -> update -> write, this thread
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

    def _publish_truth(self) -> None:
        # The emulator thread replaces (never mutates) the plant's state arrays, and
        # snapshot() copies under its lock: a consistent, complete step.
        state = self.emulator.snapshot(self.config.motors[0].motor_id).last_load_state
        if state is None:
            state = self.plant.state
        msg = JointState(name=self.truth_names,
                         position=state.q.tolist(), velocity=state.qd.tolist())
        msg.header.stamp = self.get_clock().now().to_msg()
        if self.context.ok():   # a signal may end the context mid-callback
            self.truth_pub.publish(msg)

    def _on_command(self, msg: JointState) -> None:
        reason = self.driver.command(list(msg.name), list(msg.effort))
        if reason is not None:
            # reason is bounded by the core (names cut to 64 characters); one line a second
            self.rejected_commands += 1
            self.get_logger().warning(
                f'motor/command rejected ({self.rejected_commands} so far): {reason}',
                throttle_duration_sec=1.0)

    def _on_enable(self, request: SetBool.Request, response: SetBool.Response):
        if self.driver.core.is_shutdown:
            response.success, response.message = False, 'shutting down'
            return response
        self.driver.set_enabled(request.data)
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
        array.status = [self._motor_diag(s) for s in self.driver.status()] + [self._bus_diag()]
        self.diag_pub.publish(array)

    def _motor_diag(self, s) -> DiagnosticStatus:
        values = {
            'motor_id': s.motor_id, 'feedback_rate_hz': s.feedback_rate,
            'temperature_c': s.temperature, 'command_age_s': s.command_age,
            'feedback_age_s': s.feedback_age, 'command_nm': s.command,
            'output_raw': s.output_raw, 'position_rad': s.position,
            'velocity_rad_s': s.velocity, 'effort_nm': s.effort,
            'unwrap_gap_flags': s.gap_flags, 'invalid_frames': s.invalid_frames,
            'enabled': self.driver.core.enabled}
        return DiagnosticStatus(
            level=bytes([s.level]), name=f'gm6020_driver: {s.name}',
            message=s.message,
            hardware_id=f"{self.p['channel']}:0x{gm6020.feedback_id(s.motor_id):03X}",
            values=[KeyValue(key=k, value=_fmt(v)) for k, v in values.items()])

    def _bus_diag(self) -> DiagnosticStatus:
        st = self.driver.canbus.stats
        faults = sorted(self.driver.core.bus_faults)
        level = 2 if faults else (1 if st.tx_full or st.tx_errors or st.error_frames else 0)
        values = dict(vars(st), rejected_commands=self.rejected_commands,
                      **{f'rejected_{k}': n for k, n in self.driver.core.rejections.items()},
                      invalid_frames=self.driver.core.invalid_frames, bus_faults=','.join(faults))
        return DiagnosticStatus(
            level=bytes([level]), name='gm6020_driver: bus',
            message=', '.join(faults) if faults else 'ok', hardware_id=self.p['channel'],
            values=[KeyValue(key=k, value=_fmt(v)) for k, v in values.items()])

    # --- shutdown ------------------------------------------------------------------
    def stop_output(self) -> list[int]:
        """Zero frames on every used command ID; the emulator (sim) consumes them last."""
        unregister_driver(self.get_namespace(), self)
        self._fast = None
        sent = self.driver.shutdown()
        if self.emulator is not None:
            self.emulator.stop()
            self.emulator.advance(1)
            self.emulator.bus.shutdown()
        if hasattr(self.plant, 'close'):
            self.plant.close()
        self.driver.canbus.bus.shutdown()
        # The ROS context is usually gone by now (signal): plain stderr, not rosout.
        missing = sorted(set(self.driver.core.command_ids) - set(sent))
        line = 'zero frames sent on ' + ', '.join(f'0x{i:03X}' for i in sent)
        if missing:
            line += '; NOT sent on ' + ', '.join(f'0x{i:03X}' for i in missing)
        print(f'[gm6020_driver] {line}', file=sys.stderr, flush=True)
        return sent


def _fmt(value) -> str:
    if isinstance(value, float):
        return 'inf' if math.isinf(value) else f'{value:.6g}'
    return str(value)


def _driver_config(p: dict) -> DriverConfig:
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
    sim = p['interface'] == 'sim'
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


def main(args: list[str] | None = None) -> int:
    args = node_args('driver', __doc__.split('\n\n')[0], (DriverNode.parameter_table(),), args)
    return run_nodes(lambda: [DriverNode()], 'gm6020_driver', args,
                     on_exit=DriverNode.stop_output, config_errors=(ConfigError,))


if __name__ == '__main__':
    sys.exit(main())
