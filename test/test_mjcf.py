"""The exported MuJoCo model (model/mjcf.py) against the suite's own model.

Integrator: MuJoCo's ``discrete`` throughout; the statics at the drum model's default step
(0.25 ms), the step response at 0.1 ms against the plant at 0.25 ms substeps: both
discretisations converged there (at 0.5 ms / 1 ms each is a few mm off its own converged
path, see the README).
"""
import subprocess
import sys

import numpy as np
import pytest

from logspiral_ros.model.cable import Cable
from logspiral_ros.model.dynamics import Dynamics
from logspiral_ros.model.kinematics import batch_tip, geometric_fk
from logspiral_ros.model.mjcf import generate_mjcf
from logspiral_ros.model.statics import QuasiStatic
from logspiral_ros.sim.plant import GripperPlant
from logspiral_ros.tools.model_cli import plant_drum

mujoco = pytest.importorskip('mujoco')


def _model(design, **kwargs):
    model = mujoco.MjModel.from_xml_string(generate_mjcf(design, meshes=False, **kwargs))
    return model, mujoco.MjData(model)


@pytest.mark.unit
def test_mass_matrix_gravity_damping_and_cable_length(design):
    """D(q), G(q) (= MuJoCo's bias force at rest), the modal damping B and the cable
    length at random configurations, against model/dynamics.py and model/cable.py."""
    model, data = _model(design)
    dyn, cable = Dynamics(design), Cable(design)
    rng = np.random.default_rng(13)
    for _ in range(20):
        q = rng.uniform(design.lower, design.upper)
        qd = rng.normal(size=design.n)
        data.qpos[:], data.qvel[:] = q, 0.0
        mujoco.mj_forward(model, data)
        mass = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, mass)
        expected = dyn.mass_matrix(q)
        assert np.abs(mass - expected).max() <= 1e-9 * np.abs(expected).max()
        gravity = dyn.gravity(q)
        assert np.abs(data.qfrc_bias - gravity).max() <= 1e-9 * np.abs(gravity).max()
        assert data.ten_length[0] == pytest.approx(cable.length(q), abs=1e-12)
        data.qvel[:] = qd
        mujoco.mj_forward(model, data)
        passive = -(data.qfrc_passive + dyn.elastic(q))   # hinge springs are passive too
        assert np.abs(passive - dyn.damping(qd)).max() <= 1e-9 * np.abs(dyn.damping(qd)).max()


@pytest.mark.unit
def test_model_with_meshes_loads_from_the_written_files(design, tmp_path):
    proc = subprocess.run([sys.executable, '-m', 'logspiral_ros', 'model', 'mjcf', '--drum',
                           '-o', str(tmp_path / 'gripper.xml')],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    model = mujoco.MjModel.from_xml_path(str(tmp_path / 'gripper.xml'))
    assert model.nmesh == design.n + 1 and model.njnt == design.n + 1   # + the drum slide
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_DISCRETE
    np.testing.assert_allclose(model.opt.gravity, [0, -design.params.gravity, 0])
    np.testing.assert_allclose(model.body_mass[1:design.n + 2][1:], design.mass)


def _drum_state(design, model, data, q, tension, drum):
    """MuJoCo state at q with the cable stretched to carry the tension."""
    cable = Cable(design)
    data.qpos[:design.n] = q
    data.qpos[design.n] = tension / drum.cable_stiffness - cable.length(q) + cable.rest_length
    data.qvel[:] = 0.0


@pytest.mark.slow
@pytest.mark.parametrize('drum', [False, True], ids=['tension source', 'drum'])
def test_default_timestep_holds_a_10_newton_step_from_straight(design, drum):
    """The defaults are stable through a 0 -> 10 N step (each diverges at twice its step)."""
    spec = plant_drum(design) if drum else None
    model, data = _model(design, drum=spec)
    data.ctrl[0] = 10.0 * spec.pulley_radius if drum else 10.0
    for _ in range(round(0.5 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    assert data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number == 0
    assert np.isfinite(data.qpos).all()
    assert data.qpos[:design.n].min() > 0.9 * design.upper.min()    # fully curled


@pytest.mark.slow
def test_statics_matches_quasi_static(design):
    """Drum model, motor torque T r: started at QuasiStatic.solve_tension(T), MuJoCo stays
    there (its slowest mode decays by e^-1.7 in the second simulated, so a different
    equilibrium would show as most of the difference)."""
    drum = plant_drum(design)
    model, data = _model(design, drum=drum)
    statics = QuasiStatic(design)
    for tension in (0.5, 1.0, 2.0, 5.0, 10.0):
        eq = statics.solve_tension(tension)
        mujoco.mj_resetData(model, data)
        _drum_state(design, model, data, eq.q, tension, drum)
        data.ctrl[0] = tension * drum.pulley_radius
        for _ in range(round(1.0 / model.opt.timestep)):
            mujoco.mj_step(model, data)
        q = data.qpos[:design.n]
        tip = np.linalg.norm(geometric_fk(design, q)[-1] - geometric_fk(design, eq.q)[-1])
        assert tip < 0.05e-3, tension
        assert np.degrees(np.abs(q - eq.q)).max() < 0.05, tension


@pytest.mark.slow
def test_tension_step_follows_the_plant(design):
    """0 -> 5 N step (motor torque 5 N * r on the drum) from straight: the tip paths of
    MuJoCo (discrete, 0.1 ms) and GripperPlant (0.25 ms substeps) over 1 s, RMS < 2 mm."""
    drum = plant_drum(design)
    model, data = _model(design, drum=drum, timestep=1e-4)
    plant = GripperPlant(design, max_substep=2.5e-4)
    torque = 5.0 * drum.pulley_radius
    _drum_state(design, model, data, np.zeros(design.n), 0.0, drum)
    data.ctrl[0] = torque
    per_ms = round(1e-3 / model.opt.timestep)
    ours, theirs = [], []
    for _ in range(1000):
        ours.append(plant.step(1e-3, torque).q)
        for _ in range(per_ms):
            mujoco.mj_step(model, data)
        theirs.append(data.qpos[:design.n].copy())
    ours, theirs = batch_tip(design, np.array(ours)), batch_tip(design, np.array(theirs))
    gap = np.linalg.norm(ours - theirs, axis=1)
    assert np.sqrt(np.mean(gap ** 2)) < 2e-3
    # the step really curls the gripper: the tip travels far more than the tolerance
    assert np.linalg.norm(ours[-1] - [design.total_length, 0.0]) > 0.1
