"""Pinocchio's D, C, G against a direct Lagrangian of the planar chain, plus structure,
damping convention and energy conservation."""
import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

from logspiral_ros.model.design import load_design
from logspiral_ros.model.dynamics import Dynamics

DESIGN = load_design()
DYN = Dynamics(DESIGN)
N = DESIGN.n
STEP = 1e-30      # complex step: derivatives exact to rounding


def _com_and_jacobians(q: np.ndarray):
    """COM positions (N, 2) and their Jacobians (N, 2, N) from 2-D chaining (complex-safe)."""
    angles = np.cumsum(q)
    cos, sin = np.cos(angles), np.sin(angles)
    steps = DESIGN.length[:, None] * np.stack([cos, sin], axis=1)
    origins = np.vstack([np.zeros((1, 2), dtype=q.dtype), np.cumsum(steps, axis=0)[:-1]])
    cx, cy = DESIGN.com[:, 0], DESIGN.com[:, 1]
    com = origins + np.stack([cos * cx - sin * cy, sin * cx + cos * cy], axis=1)
    jac = np.zeros((N, 2, N), dtype=q.dtype)
    for j in range(N):
        rel = com[j] - origins[:j + 1]                 # e_z x (p_j - o_k), k <= j
        jac[j, 0, :j + 1], jac[j, 1, :j + 1] = -rel[:, 1], rel[:, 0]
    return com, jac


def lagrangian_mass(q: np.ndarray) -> np.ndarray:
    """T = 1/2 sum m |v|^2 + 1/2 I_zz w^2  ->  D = sum m J^T J + I_zz a a^T."""
    _, jac = _com_and_jacobians(q)
    mass = np.einsum('j,jik,jil->kl', DESIGN.mass, jac, jac)
    rot = np.tril(np.ones((N, N)))                     # w_j = sum_{k<=j} qd_k
    return mass + np.einsum('j,jk,jl->kl', DESIGN.inertia[:, 2, 2], rot, rot)


def lagrangian_potential(q: np.ndarray):
    com, _ = _com_and_jacobians(q)
    return DESIGN.params.gravity * np.sum(DESIGN.mass * com[:, 1])


def _complex_derivatives(func, q: np.ndarray) -> np.ndarray:
    """d func / d q_k for every k (leading axis k)."""
    return np.array([np.imag(func(q + 1j * STEP * e)) / STEP for e in np.eye(N)])


def lagrangian_coriolis(q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """C qd from the Christoffel symbols of D."""
    dmass = _complex_derivatives(lagrangian_mass, q)    # dmass[k] = dD/dq_k
    christoffel = 0.5 * (np.einsum('kij->ijk', dmass) + np.einsum('jik->ijk', dmass)
                         - np.einsum('ijk->ijk', dmass))
    return np.einsum('ijk,j,k->i', christoffel, qd, qd)


def _samples(count: int = 5):
    rng = np.random.default_rng(11)
    for _ in range(count):
        yield rng.uniform(-0.6, 0.8, N), rng.normal(0.0, 3.0, N)


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def test_mass_gravity_coriolis_match_direct_lagrangian():
    for q, qd in _samples():
        assert _rel(DYN.mass_matrix(q), lagrangian_mass(q)) < 1e-9
        gravity = _complex_derivatives(lagrangian_potential, q)
        assert _rel(DYN.gravity(q), gravity) < 1e-9
        coriolis = lagrangian_coriolis(q, qd)
        assert _rel(DYN.coriolis(q, qd) @ qd, coriolis) < 1e-9
        assert _rel(DYN.nonlinear(q, qd), coriolis + gravity) < 1e-9


def test_mass_matrix_spd_and_skew_property():
    for q, qd in _samples():
        mass = DYN.mass_matrix(q)
        assert np.array_equal(mass, mass.T)
        assert np.linalg.eigvalsh(mass).min() > 0.0
        h = 1e-6
        mass_dot = (DYN.mass_matrix(q + h * qd) - DYN.mass_matrix(q - h * qd)) / (2 * h)
        skew = mass_dot - 2 * DYN.coriolis(q, qd)
        assert np.max(np.abs(skew + skew.T)) < 1e-7 * np.max(np.abs(mass_dot))


def test_inverse_and_forward_are_consistent():
    for q, qd in _samples(3):
        qdd = np.random.default_rng(1).normal(size=N)
        tau = DYN.inverse(q, qd, qdd)
        expected = DYN.mass_matrix(q) @ qdd + DYN.nonlinear(q, qd) + DYN.elastic(q) \
            + DYN.damping(qd)
        assert _rel(tau, expected) < 1e-10
        assert _rel(DYN.forward(q, qd, tau), qdd) < 1e-7


def test_elastic_and_damping_convention():
    q = np.linspace(0.0, 0.5, N)
    np.testing.assert_allclose(DYN.elastic(q), DESIGN.stiffness * q)
    damping = DYN.damping_matrix
    assert np.allclose(damping, damping.T) and np.linalg.eigvalsh(damping).min() > -1e-15
    # every mode of the linearised damped chain about straight has zeta = 0.15
    mass, stiffness = DYN.mass_matrix(np.zeros(N)), np.diag(DESIGN.stiffness)
    zero, eye = np.zeros((N, N)), np.eye(N)
    a = np.block([[zero, eye],
                  [-np.linalg.solve(mass, stiffness), -np.linalg.solve(mass, damping)]])
    poles = scipy.linalg.eigvals(a)
    zeta = -poles.real / np.abs(poles)
    np.testing.assert_allclose(zeta, DESIGN.params.damping_ratio, rtol=1e-6)
    alpha, beta = DYN.rayleigh_equivalent()
    w = DYN.natural_frequencies[[0, -1]]
    np.testing.assert_allclose(alpha / (2 * w) + beta * w / 2, DESIGN.params.damping_ratio)


@pytest.mark.slow
def test_free_swing_conserves_energy():
    """Undamped, unstiffened, no limits: 2 s of an 18-link whip from near-horizontal."""
    q0 = np.full(N, 0.1)

    def rhs(_, y):
        return np.concatenate([y[N:], DYN.forward(y[:N], y[N:], np.zeros(N),
                                                  elastic=False, damped=False)])
    sol = solve_ivp(rhs, (0.0, 2.0), np.concatenate([q0, np.zeros(N)]), method='DOP853',
                    rtol=1e-9, atol=1e-9)
    assert sol.success
    energy = np.array([DYN.energy(y[:N], y[N:], elastic=False) for y in sol.y.T])
    kinetic = max(DYN.kinetic_energy(y[:N], y[N:]) for y in sol.y.T)
    assert kinetic > 0.01                       # it really swung
    assert np.max(np.abs(energy - energy[0])) < 1e-6 * max(abs(energy[0]), kinetic)
    assert DYN.energy(q0, np.zeros(N)) == pytest.approx(
        lagrangian_potential(q0) + 0.5 * np.sum(DESIGN.stiffness * q0 ** 2), rel=1e-9)
