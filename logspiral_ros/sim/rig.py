"""The simulated rig: emulated GM6020 motors on a python-can virtual bus, the gripper plant
on the first one (or bare rotors), the object, and the test-only faults.

The driver sees only a bus end: in the same process :attr:`SimRig.driver_bus` (a
SocketCAN-like endpoint with the kernel transmit-queue faults, ``FaultyBus``); with
``serve`` the rig runs in a process of its own and drivers connect to it with
:class:`~logspiral_ros.sim.socket_bus.SocketBus` (``driver_bus`` is None). Either way the
driver's code path is the one it runs on hardware, the rig swaps in behind the bus as
ros2_control's mock components swap in behind the hardware interface.
"""
from __future__ import annotations

import dataclasses

from logspiral_ros.hardware.bus import command_filters
from logspiral_ros.hardware.emulator import (
    FaultInjector, GM6020Emulator, RotorLoad, WorldClock, sim_bus_pair)
from logspiral_ros.hardware.realtime import scheduling
from logspiral_ros.model.design import Design
from logspiral_ros.sim.grasp import GraspReport, evaluate_grasp, place_object, place_on_top
from logspiral_ros.sim.plant import Cylinder, GripperPlant, PlantState


class RigError(ValueError):
    """A rig that cannot be built; ``part`` says which: 'object', 'plant' or 'channel'."""

    def __init__(self, part: str, err: Exception) -> None:
        super().__init__(str(err))
        self.part = part

    def __reduce__(self) -> tuple:    # raised again in the process that asked for the rig
        return type(self), (self.part, ValueError(str(self)))


@dataclasses.dataclass(frozen=True)
class RigConfig:
    channel: str                              # virtual CAN channel name
    motor_ids: tuple[int, ...]
    load: str = 'gripper'                     # gripper (plant on the first motor) | inertia
    design: Design | None = None              # the plant's design (load gripper)
    object_diameter: float = 0.0              # m, 0 = no object
    object_mass: float = 0.0                  # kg, 0 = fixed in place
    object_center: tuple[float, ...] = ()     # m (x, y); empty: placed automatically
    pitch: float = 0.0                        # rad, mount tilted tip-up
    plant_options: tuple[tuple[str, float], ...] = ()
    supply_voltage: float = 24.0              # V
    voltage_full_scale_raw: int = 25000
    plant_process: bool = True                # step the plant in a process of its own
    serve: bool = False                       # the bus is a socket drivers connect to
    thread_priority: int = 0                  # SCHED_FIFO of the motors' thread and plant
    priority_name: str = 'thread_priority'    # what asked for it (named in the refusal line)


def place(design: Design, diameter: float, mass: float,
          center: tuple[float, ...]) -> Cylinder | None:
    """The object: at ``center``, else a fixed one where the wrap closes on it, a movable
    one laid on the curl-side face where the curl scoops it. ValueError if invalid."""
    if diameter == 0.0:
        return None
    if center:
        return Cylinder(tuple(center), diameter, mass or None)
    return place_on_top(design, diameter, mass=mass) if mass else place_object(design, diameter)


class RigFacts:
    """What a rig's user reads of it, here or in a process of its own (``config`` and
    ``priority_error`` are the subclass's)."""

    config: RigConfig
    priority_error: str | None

    @property
    def design(self) -> Design | None:
        """The plant's design (None: bare rotors)."""
        return self.config.design if self.config.load == 'gripper' else None

    def motors_scheduling(self) -> str:
        """How the motors' thread is scheduled (``realtime.scheduling``)."""
        return scheduling(self.config.thread_priority, self.priority_error)


class SimRig(RigFacts):
    def __init__(self, config: RigConfig) -> None:
        """RigError (a bad object or plant option) before anything starts."""
        self.config = config
        self.plant = None
        loads = {m: RotorLoad() for m in config.motor_ids}
        if config.load == 'gripper':
            self.plant = self._plant(config)
            loads[config.motor_ids[0]] = self.plant
        if config.serve:
            from logspiral_ros.sim.socket_bus import RigSocket
            try:
                emulator_end = RigSocket(config.channel, can_filters=command_filters())
            except OSError as err:
                if hasattr(self.plant, 'close'):
                    self.plant.close()
                raise RigError('channel', ValueError(
                    f'cannot serve {config.channel!r}: {err.strerror} (another rig has '
                    'it?)')) from None
            self.driver_bus, self.faults = None, FaultInjector()
        else:
            self.driver_bus, emulator_end, self.faults = sim_bus_pair(config.channel,
                                                                      config.motor_ids)
        self.emulator = GM6020Emulator(emulator_end, loads, faults=self.faults,
                                       voltage_full_scale_raw=config.voltage_full_scale_raw,
                                       priority=config.thread_priority,
                                       priority_name=config.priority_name)

    @staticmethod
    def _plant(config: RigConfig):
        from logspiral_ros.sim.plant_process import PlantProcess
        try:
            obstacle = place(config.design, config.object_diameter, config.object_mass,
                             config.object_center)
        except (TypeError, ValueError) as err:
            raise RigError('object', err) from None
        kwargs = dict(config.plant_options, supply_voltage=config.supply_voltage)
        if config.plant_process:
            kind, kwargs['priority'] = PlantProcess, config.thread_priority
        else:
            kind = GripperPlant
        try:
            return kind(config.design, obstacle=obstacle, pitch=config.pitch, **kwargs)
        except ValueError as err:
            raise RigError('plant', err) from None

    @property
    def priority_error(self) -> str | None:
        """Why the motors' thread runs at normal priority though asked otherwise."""
        return self.emulator.priority_error

    def world_clock(self) -> WorldClock:
        return self.emulator.world_clock()

    def start(self) -> None:
        self.emulator.start()

    def stop(self) -> None:
        """The emulator consumes the frames sent so far (the driver's zeros last), stops."""
        self.emulator.stop()
        self.emulator.advance(1)
        self.emulator.bus.shutdown()
        if hasattr(self.plant, 'close'):
            self.plant.close()

    def truth(self) -> tuple[PlantState, float] | None:
        """The plant's latest complete step and its time on the emulator's clock (s), the
        stamp of the feedback frame that reports it (None without a plant)."""
        if self.plant is None:
            return None
        # The emulator thread replaces (never mutates) the plant's state, and snapshot()
        # copies under its lock: a consistent, complete step.
        motor = self.emulator.snapshot(self.config.motor_ids[0])
        if motor.last_load_state is None:
            return self.plant.state, self.emulator.clock()
        return motor.last_load_state, motor.state_stamp

    def grasp_report(self) -> GraspReport | None:
        """The simulator's ground truth on the grasp (None without an object)."""
        if self.plant is None or self.plant.obstacle is None:
            return None
        return evaluate_grasp(self.plant.design, self.plant.obstacle, self.truth()[0])

    def set_fault(self, key: str, value) -> None:
        """One TEST-ONLY fault: drop_feedback, corrupt_feedback, bus_off, enobufs,
        temperature_c (< 0: the thermal model)."""
        if key == 'bus_off':
            self.faults.set_bus_off(bool(value))
        elif key == 'temperature_c':
            self.faults.temperature = None if value < 0 else float(value)
        else:
            setattr(self.faults, key, bool(value))


__all__ = ['FaultInjector', 'RigConfig', 'RigError', 'RigFacts', 'SimRig', 'place']
