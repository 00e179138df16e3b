"""Design derivation against the reference sheet and independent computations."""
import dataclasses
import math

import numpy as np
import pytest

from logspiral_ros.model.design import (
    DesignError, derive, load_params, params_from_dict, params_to_yaml_dict,
    taper_angle, with_taper)
from logspiral_ros.model.segment import outline


def test_spiral_parameters_match_reference(design):
    assert design.b == pytest.approx(-math.log(0.9125) / math.radians(30), rel=1e-12)
    assert design.b == pytest.approx(0.1749, abs=1e-4)
    assert math.degrees(design.taper) == pytest.approx(9.85, abs=0.005)
    e = math.exp(2 * math.pi * design.b)
    assert design.a_central == pytest.approx(design.a * (e + 1) / 2)


def test_b_022_gives_about_15_degrees():
    assert math.degrees(taper_angle(0.22)) == pytest.approx(15.0, abs=0.5)


def test_segment_sizes_follow_the_scale(design):
    s = design.params.scale
    np.testing.assert_allclose(design.width[1:] / design.width[:-1], s, rtol=1e-12)
    np.testing.assert_allclose(design.length[1:] / design.length[:-1], s, rtol=1e-12)
    assert design.length[0] / design.length[-1] == pytest.approx(s ** -17, rel=1e-9)
    assert design.total_length == pytest.approx(design.length[0] * (1 - s ** 18) / (1 - s))
    assert design.total_length / design.length[0] == pytest.approx(9.23, abs=0.01)


def test_uncurled_body_is_an_exact_cone(design):
    """Each segment's distal face width equals the next one's proximal width and the side
    walls of all segments lie on two straight lines with the taper angle between them."""
    x0 = np.concatenate([[0.0], np.cumsum(design.length)[:-1]])
    edge_points = []
    for i in range(design.n):
        poly = outline(design, i)
        # curl-side edge: vertices 3 and 4 lie on the cone's upper line
        edge_points += [(x0[i] + poly[k, 0], poly[k, 1]) for k in (3, 4)]
    pts = np.array(edge_points)
    slope, icpt = np.polyfit(pts[:, 0], pts[:, 1], 1)
    np.testing.assert_allclose(pts[:, 1], slope * pts[:, 0] + icpt, atol=1e-12)
    assert 2 * math.atan(-slope) == pytest.approx(design.taper, rel=1e-9)
    assert icpt == pytest.approx(design.width[0] / 2, rel=1e-12)


def test_masses_match_the_paper(design):
    assert design.mass[0] == pytest.approx(0.018, rel=0.01)           # 18 g at the base
    assert design.mass[-1] == pytest.approx(0.018 * 0.9125 ** 51, rel=0.01)
    np.testing.assert_allclose(design.mass[1:] / design.mass[:-1], 0.9125 ** 3, rtol=1e-9)
    assert design.total_mass == pytest.approx(0.074, rel=0.01)        # segments only


def _monte_carlo_mass_properties(design, i, n=400_000, seed=1):
    """Independent estimate: random points in the bounding box of the drafted solid, kept
    when inside the outline shrunk by |z| tan(draft) (signed distance to every edge)."""
    p = design.params
    poly = outline(design, i)
    half = design.depth[i] / 2
    rng = np.random.default_rng(seed)
    low, high = poly.min(axis=0), poly.max(axis=0)
    pts = rng.uniform([low[0], low[1], -half], [high[0], high[1], half], size=(n, 3))
    edges = np.roll(poly, -1, axis=0) - poly
    normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    dist = np.einsum('mkj,kj->mk', pts[:, None, :2] - poly[None], normals)
    inside = np.all(dist >= np.abs(pts[:, 2:3]) * math.tan(p.draft), axis=1)
    box = np.prod(high - low) * 2 * half
    mass = p.density * box * inside.mean()
    sel = pts[inside]
    com = sel.mean(axis=0)
    r = sel - com
    inertia = mass * (np.eye(3) * (r ** 2).sum(axis=1).mean() - (r.T @ r) / len(r))
    return mass, com, inertia


@pytest.mark.parametrize('i', [0, 9, 17])
def test_mass_properties_against_monte_carlo(design, i):
    mass, com, inertia = _monte_carlo_mass_properties(design, i)
    assert design.mass[i] == pytest.approx(mass, rel=0.01)
    np.testing.assert_allclose(design.com[i], com, atol=0.01 * design.length[i])
    np.testing.assert_allclose(design.inertia[i], inertia, atol=0.03 * inertia[2, 2])


def test_inertia_is_physical(design):
    for inertia in design.inertia:
        eig = np.linalg.eigvalsh(inertia)
        assert np.all(eig > 0)
        assert eig[0] + eig[1] >= eig[2] * (1 - 1e-12)   # triangle inequality


def test_stiffness_from_flexure_formula(design):
    p = design.params
    w, t, l_h = design.width[0], p.middle_layer_ratio * design.width[0], \
        p.hinge_length_ratio * design.width[0]
    assert design.stiffness[0] == pytest.approx(p.youngs_modulus * (2 * p.half_depth) * t ** 3
                                                / 12 / l_h)
    # uniform scaling: k grows as size^3, the cable moment arm as size
    np.testing.assert_allclose(design.stiffness[1:] / design.stiffness[:-1], p.scale ** 3)
    np.testing.assert_allclose(design.cable_offset[1:] / design.cable_offset[:-1], p.scale)
    assert w == pytest.approx(p.base_width)


def test_joint_limits_are_face_contacts(design):
    """The curl-side faces of neighbours are parallel exactly at q = +dtheta."""
    assert np.all(design.upper == design.params.dtheta)
    assert np.all(design.lower == -design.params.back_gap)
    for i in range(design.n - 1):
        distal = outline(design, i)[2:4]          # joint -> curl corner, segment i
        proximal = outline(design, i + 1)[[5, 4]]  # joint -> curl corner, segment i+1
        ang_d = math.atan2(*(distal[1] - distal[0])[::-1])
        ang_p = math.atan2(*(proximal[1] - proximal[0])[::-1])
        assert ang_d - ang_p == pytest.approx(design.params.dtheta, abs=1e-12)


def test_yaml_round_trip():
    params = load_params()
    again = params_from_dict(params_to_yaml_dict(params))
    for field in dataclasses.fields(params):
        assert getattr(again, field.name) == pytest.approx(getattr(params, field.name))


def test_with_taper_holds_dtheta_and_base_fixed():
    params = load_params()
    for deg in (5.0, 15.0, 20.0):
        design = derive(with_taper(params, math.radians(deg)))
        assert math.degrees(design.taper) == pytest.approx(deg, abs=1e-6)
        assert design.params.dtheta == params.dtheta
        assert design.width[0] == params.base_width


@pytest.mark.parametrize('key, value, needle', [
    ('scale', 1.0, 'scale'), ('scale', 0.0, 'scale'), ('scale', -0.5, 'scale'),
    ('base_width_m', -0.01, 'base_width'), ('half_depth_m', 0.0, 'half_depth'),
    ('n_segments', 1, 'n_segments'), ('n_segments', 2.5, 'n_segments'),
    ('dtheta_deg', 0.0, 'dtheta'), ('dtheta_deg', 90.0, 'dtheta'),
    ('dtheta_deg', float('nan'), 'dtheta'), ('youngs_modulus_pa', float('inf'), 'youngs'),
    ('density_kg_m3', 'heavy', 'density'),
])
def test_invalid_designs_name_the_field(key, value, needle):
    values = params_to_yaml_dict(load_params())
    values[key] = value
    with pytest.raises(DesignError) as err:
        params_from_dict(values)
    message = str(err.value)
    assert needle in message and '\n' not in message
    assert key in message


def test_unknown_and_missing_fields_rejected():
    values = params_to_yaml_dict(load_params())
    with pytest.raises(DesignError, match='gripper.colour: unknown'):
        params_from_dict({**values, 'colour': 1})
    del values['scale']
    with pytest.raises(DesignError, match='gripper.scale: missing'):
        params_from_dict(values)


def test_bad_param_files(tmp_path):
    with pytest.raises(DesignError, match='cannot read'):
        load_params(tmp_path / 'missing.yaml')
    broken = tmp_path / 'broken.yaml'
    broken.write_text('a: [1, 2\n')
    with pytest.raises(DesignError, match='not valid YAML'):
        load_params(broken)
    empty = tmp_path / 'empty.yaml'
    empty.write_text('node:\n  ros__parameters:\n    other: 1\n')
    with pytest.raises(DesignError, match='gripper: section'):
        load_params(empty)
