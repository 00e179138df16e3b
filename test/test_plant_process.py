"""The plant in a child process steps exactly as in this one, and hands its errors back."""
import dataclasses
import time

import numpy as np
import pytest

from logspiral_ros.model.motor import GM6020
from logspiral_ros.sim.plant import GripperPlant, PlantError
from logspiral_ros.sim.plant_process import PlantProcess

pytestmark = pytest.mark.slow


def test_the_child_steps_exactly_as_the_plant_here(design):
    here, there = GripperPlant(design), PlantProcess(design)
    try:
        for k in range(300):
            torque = 0.3 * np.sin(0.02 * k)
            a, b = here.step(1e-3, torque), there.step(1e-3, torque)
        assert np.array_equal(a.q, b.q) and a.motor_angle == b.motor_angle
        assert there.state is b and there.design is design
    finally:
        there.close()


def test_errors_of_the_child_are_raised_here(design):
    with pytest.raises(ValueError, match='pitch'):
        PlantProcess(design, pitch=3.0)
    motor = dataclasses.replace(GM6020, rotor_inertia=1e-7)
    plant = PlantProcess(design, motor=motor, supply_voltage=2400.0)
    try:
        with pytest.raises(PlantError):
            for _ in range(200):
                plant.step(1e-3, 1.2)
    finally:
        plant.close()


def test_the_truth_is_stamped_when_its_state_was_computed_before_its_frame(design):
    """sim/joint_states carries the plant state's time: the feedback frame of that state
    is stamped (virtual bus: at send) no earlier, and before the next step's state."""
    from logspiral_ros.sim.rig import RigConfig, SimRig
    rig = SimRig(RigConfig(channel=f'truth-{id(design)}', motor_ids=(1,), design=design,
                           plant_process=False))
    try:
        for _ in range(3):
            before = time.time()
            rig.emulator.advance(1)
            state, stamp = rig.truth()
            frame = rig.driver_bus.recv(timeout=1.0)
            assert before <= stamp <= frame.timestamp
            assert state is rig.emulator.snapshot(1).last_load_state
            rig.emulator.advance(1)
            assert frame.timestamp <= rig.truth()[1]
            rig.driver_bus.recv(timeout=1.0)
    finally:
        rig.stop()
        rig.driver_bus.shutdown()
