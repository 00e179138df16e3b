"""GripperPlant never hands out a non-finite state: it raises PlantError naming the step."""
import dataclasses

import numpy as np
import pytest

from logspiral_ros.model.design import load_design
from logspiral_ros.model.motor import GM6020
from logspiral_ros.sim.plant import GripperPlant, PlantError


@pytest.mark.unit
@pytest.mark.parametrize('rotor_inertia', [1e-7, 2e-7, 3e-7])
def test_off_design_rotor_inertia_raises_instead_of_returning_nan(rotor_inertia):
    """The reported case: a rotor ~1000x lighter than the GM6020's and a very high supply
    voltage diverged to NaN after ~15 steps at 1 ms without a word."""
    motor = dataclasses.replace(GM6020, rotor_inertia=rotor_inertia)
    plant = GripperPlant(load_design(), motor=motor, supply_voltage=2400.0)
    states = []
    with pytest.raises(PlantError, match=r'plant step at t = 0\.0\d+ s \(dt 0\.001 s') as info:
        for _ in range(200):
            states.append(plant.step(1e-3, 1.2))
    assert 3 < len(states) < 100           # it failed where it used to, not at once
    assert f'rotor inertia {rotor_inertia:g}' in str(info.value)
    for state in states:
        assert np.isfinite(state.q).all() and np.isfinite(state.qd).all()
        assert np.isfinite([state.motor_angle, state.motor_velocity, state.tension]).all()


@pytest.mark.unit
def test_design_plant_is_unaffected():
    plant = GripperPlant(load_design())
    for _ in range(50):
        state = plant.step(1e-3, 1.2)
    assert np.isfinite(state.q).all() and state.q.max() > 0.0
