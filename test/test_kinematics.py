"""Forward kinematics: three methods agree, closed forms, and the log-spiral property."""
import math
import re

import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import least_squares

from logspiral_ros.model.kinematics import (
    PinocchioFK, batch_fk, batch_tip, dh_fk, fk, geometric_fk, pinocchio_model, segment_outlines)
from logspiral_ros.model.urdf import URDF_PATH, generate_urdf, same_urdf


def test_three_methods_agree_on_random_configurations(design):
    rng = np.random.default_rng(7)
    pin_fk = PinocchioFK(design)
    worst = 0.0
    for q in rng.uniform(design.lower, design.upper, size=(1000, design.n)):
        geo = geometric_fk(design, q)
        worst = max(worst, np.abs(geo - dh_fk(design, q)).max(), np.abs(geo - pin_fk(q)).max())
    assert worst < 1e-9


@pytest.mark.parametrize('deg', [10.0, 20.0, 30.0])
def test_uniform_configurations_match_closed_form(design, deg):
    """Uniform angle: tip = l1 e^{iq} (1 - (s e^{iq})^N) / (1 - s e^{iq}) (geometric series)."""
    q = math.radians(deg)
    z = design.params.scale * np.exp(1j * q)
    tip = design.length[0] * np.exp(1j * q) * (1 - z ** design.n) / (1 - z)
    for method in ('geometric', 'dh', 'pinocchio'):
        points = fk(design, np.full(design.n, q), method)
        assert np.abs(points[-1] - [tip.real, tip.imag]).max() < 1e-9
        assert np.allclose(points[0], 0.0)


def test_straight_chain_lies_on_x(design):
    points = geometric_fk(design, np.zeros(design.n))
    np.testing.assert_allclose(points[:, 1], 0.0, atol=1e-15)
    assert points[-1, 0] == pytest.approx(design.total_length)


def test_full_curl_joint_points_lie_on_a_log_spiral(design):
    """Fit rho = a exp(b theta) about a free pole; b must come out as the design's b."""
    points = geometric_fk(design, np.full(design.n, design.params.dtheta))

    def logs(pole):
        rel = points - pole
        theta = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
        return theta, np.log(np.hypot(rel[:, 0], rel[:, 1]))

    def residual(pole):
        theta, log_rho = logs(pole)
        coef = np.polyfit(theta, log_rho, 1)
        return log_rho - np.polyval(coef, theta)

    guess = points.mean(axis=0)
    pole = least_squares(residual, guess, xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    theta, log_rho = logs(pole)
    slope, intercept = np.polyfit(theta, log_rho, 1)
    rho_fit = np.exp(intercept + slope * theta)
    assert np.max(np.abs(np.exp(log_rho) / rho_fit - 1)) < 1e-6
    assert abs(slope) == pytest.approx(design.b, rel=1e-6)


def test_batch_fk_matches_single(design):
    rng = np.random.default_rng(3)
    qs = rng.uniform(design.lower, design.upper, size=(50, design.n))
    batch = batch_fk(design, qs)
    for q, points in zip(qs, batch):
        np.testing.assert_allclose(points, dh_fk(design, q), atol=1e-12)
    np.testing.assert_allclose(batch_tip(design, qs), batch[:, -1], atol=1e-12)


def test_outlines_close_at_the_joint_limit(design):
    """At full curl neighbouring curl-side faces lie on one line (contact, no gap)."""
    polys = segment_outlines(design, np.full(design.n, design.params.dtheta))
    for a, b in zip(polys[:-1], polys[1:]):
        np.testing.assert_allclose(a[2], b[5], atol=1e-12)   # both faces start at the joint
        face, other = a[3] - a[2], b[4] - b[5]
        assert abs(face[0] * other[1] - face[1] * other[0]) < 1e-12 * np.dot(face, face)
        assert np.dot(face, other) > 0


def test_checked_in_urdf_matches_the_design(design):
    assert same_urdf(URDF_PATH.read_text(), generate_urdf(design)), \
        'urdf/logspiral_gripper.urdf is stale: run `./dev model urdf`'


def test_model_urdf_leaves_a_file_that_matches_alone(design, tmp_path, capsys):
    """Another CPU's last bits must not dirty the checked-in file; a real change is written."""
    from logspiral_ros.tools import model_cli
    generated, path = generate_urdf(design), tmp_path / 'g.urdf'
    number = next(n for n in re.findall(r'\d\.\d{15,}', generated))
    nearly = generated.replace(number, number[:-1] + str((int(number[-1]) + 1) % 10), 1)
    path.write_text(nearly)
    assert model_cli.main(['urdf', '-o', str(path)]) == 0
    assert path.read_text() == nearly and 'is up to date' in capsys.readouterr().out
    path.write_text(generated.replace(number, number[:6], 1))
    assert model_cli.main(['urdf', '-o', str(path)]) == 0
    assert path.read_text() == generated and 'wrote' in capsys.readouterr().out


def test_same_urdf_allows_last_bits_only():
    text = '<a x="0.013340006417316792 -0.002470991076263438" n="3"/>'
    assert same_urdf(text, text.replace('438', '4375'))          # another CPU's rounding
    assert not same_urdf(text, text.replace('0.0133400064', '0.0133400065'))
    assert not same_urdf(text, text.replace('n="3"', 'm="3"'))


def test_pinocchio_loads_the_urdf_with_the_design_inertias(design):
    model = pin.buildModelFromUrdf(str(URDF_PATH))
    assert model.nq == design.n and model.nv == design.n
    for i, name in enumerate(design.joint_names()):
        inertia = model.inertias[model.getJointId(name)]
        assert inertia.mass == pytest.approx(design.mass[i], rel=1e-12)
        np.testing.assert_allclose(inertia.lever, design.com[i], atol=1e-15)
        np.testing.assert_allclose(inertia.inertia, design.inertia[i], rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(model.lowerPositionLimit, design.lower)
    np.testing.assert_allclose(model.upperPositionLimit, design.upper)
    assert np.allclose(pinocchio_model(design).gravity.linear, [0, -9.81, 0])
