"""The plant in a child process steps exactly as in this one, and hands its errors back."""
import dataclasses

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
