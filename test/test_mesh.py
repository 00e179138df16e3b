"""Printable geometry (model/mesh.py) against the design, the mass model and the cable."""
import math
import os
import subprocess
import sys

import manifold3d
import numpy as np
import pytest
import trimesh

from logspiral_ros.model.cable import Cable
from logspiral_ros.model.design import derive, load_params
from logspiral_ros.model.mesh import (MM, PrintOptions, joint_positions, part_meshes,
                                      plain_segment, to_trimesh)
from logspiral_ros.model.segment import outline
from ros_helpers import ROOT, run_exe

DESIGNS = {
    'default': {},
    'scale 0.95, 10 segments': {'scale': 0.95, 'n_segments': 10},
    'half size, 6 segments': {'base_width': 0.0265, 'half_depth': 0.0035, 'n_segments': 6},
}


@pytest.fixture(scope='module', params=list(DESIGNS), ids=list(DESIGNS))
def exported(request):
    design = derive(load_params().replace(**DESIGNS[request.param]))
    return design, part_meshes(design)


@pytest.mark.unit
def test_every_mesh_is_closed_outward_and_in_mm(exported):
    design, meshes = exported
    assert set(meshes) == {'body', 'mount'} | {f'segment_{i + 1:02d}' for i in range(design.n)}
    for name, mesh in meshes.items():
        assert mesh.is_watertight and mesh.is_winding_consistent, name
        assert mesh.volume > 0, name           # outward normals: positive signed volume
        assert mesh.body_count == 1, name
    length_mm = meshes['body'].bounds[1, 0]
    assert length_mm == pytest.approx(design.total_length * 1e3, rel=1e-9)


@pytest.mark.unit
def test_plain_solid_is_the_mass_model(exported):
    """Before the print features, each segment mesh has the mass, COM and inertia of
    model/segment.py (trimesh integrates the polyhedron exactly)."""
    design, _ = exported
    rho = design.params.density
    for i in range(design.n):
        mesh = to_trimesh(plain_segment(design, i))
        mesh.density = rho * 1e-9                             # kg / mm^3
        assert mesh.mass == pytest.approx(design.mass[i], rel=1e-9)
        np.testing.assert_allclose(mesh.center_mass * 1e-3, design.com[i], atol=1e-12)
        inertia = mesh.moment_inertia * 1e-6                  # kg mm^2 -> kg m^2, about COM
        np.testing.assert_allclose(inertia, design.inertia[i],
                                   atol=1e-9 * np.abs(design.inertia[i]).max())


def _printed_indicator(design, i, options, points):
    """Independent point test of segment i as printed (segment frame, m): the drafted
    outline minus the reliefs, the slit, the bore and the exit cones, from the design."""
    x, y, z = points.T
    p = design.params
    poly = outline(design, i)
    edges = np.roll(poly, -1, axis=0) - poly
    normals = np.stack([-edges[:, 1], edges[:, 0]], 1) / np.linalg.norm(edges, axis=1)[:, None]
    inside = np.all(points[:, :2] @ normals.T - np.einsum('ij,ij->i', normals, poly)
                    >= np.abs(z)[:, None] * math.tan(p.draft), axis=1)
    inside &= np.abs(z) <= 0.5 * design.depth[i]
    joints = [(0.0, i)] + ([(design.length[i], i + 1)] if i + 1 < design.n else [])
    for x0, j in joints:
        free, half_t = p.hinge_length_ratio * design.width[j], 0.5 * design.sigma[j]
        near = np.abs(x - x0) < 0.5 * free
        inside &= ~(near & (np.abs(y) > half_t) & (np.abs(y) < half_t + options.relief_ratio * free))
        inside &= ~((np.abs(x - x0) < 0.5 * options.clearance) & (y < -half_t))
    cable = Cable(design)
    a, d, r = cable.half_gap, cable.offset, 0.5 * options.hole_diameter
    start = np.array([a[i], d[i], 0.0])
    last = i + 1 == design.n
    end = np.array([design.length[i] + (design.width[i] if last else -a[i + 1]),
                    d[i] if last else d[i + 1], 0.0])
    axis = (end - start) / np.linalg.norm(end - start)
    t = np.clip((points - start) @ axis, 0.0, np.linalg.norm(end - start))
    inside &= np.linalg.norm(points - (start + t[:, None] * axis), axis=1) >= r
    slope = math.tan(0.5 * p.dtheta + math.radians(options.exit_margin_deg))
    for hole, x0 in [(start, 0.0)] + ([] if last else [(end, design.length[i])]):
        between = (x - x0) * (x - hole[0]) <= 0.0
        radial = np.hypot(y - hole[1], z)
        inside &= ~(between & (radial < r + np.abs(x - hole[0]) * slope))
    return inside


@pytest.mark.unit
def test_printed_mass_is_the_mass_model_less_the_features(exported):
    """The printed part's volume x density equals the mass model less the holes, exits,
    reliefs and slit, integrated independently on a grid (to 1 % of the segment's mass),
    and the features remove at most 4 % (the README's table)."""
    design, meshes = exported
    options = PrintOptions()
    rng = np.random.default_rng(0)
    for i in sorted({0, design.n // 2, design.n - 1}):
        poly = outline(design, i)
        low = np.append(poly.min(axis=0), -0.5 * design.depth[i])
        high = np.append(poly.max(axis=0), 0.5 * design.depth[i])
        cells = 400_000
        points = low + (high - low) * rng.random((cells, 3))      # Monte Carlo, 0.2 % sd
        grid_mass = _printed_indicator(design, i, options, points).mean() \
            * np.prod(high - low) * design.params.density
        printed = meshes[f'segment_{i + 1:02d}'].volume * 1e-9 * design.params.density
        assert printed == pytest.approx(grid_mass, rel=0.01), i
        assert 0.0 < 1.0 - printed / design.mass[i] < 0.04, i


@pytest.mark.unit
def test_hinge_thickness_is_middle_layer_ratio_times_width(exported):
    """The body cut at each joint plane is the middle layer only: sigma_j thick (in y),
    segment j's depth (in z)."""
    design, meshes = exported
    for j, x in enumerate(joint_positions(design) * MM):
        lines = trimesh.intersections.mesh_plane(meshes['body'], [1, 0, 0], [x, 0, 0])
        points = lines.reshape(-1, 3)
        sigma = design.params.middle_layer_ratio * design.width[j] * MM
        assert points[:, 1].min() == pytest.approx(-sigma / 2, abs=1e-9)
        assert points[:, 1].max() == pytest.approx(sigma / 2, abs=1e-9)
        assert np.abs(points[:, 2]).max() == pytest.approx(design.depth[j] / 2 * MM, abs=1e-9)


def _rod(start, end, radius):
    """Thin cylinder between two 3-D points (mm), built here, not by model/mesh.py."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    axis = end - start
    z = axis / np.linalg.norm(axis)
    x = np.cross([0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    rot = np.column_stack([x, np.cross(z, x), z, start])
    return manifold3d.Manifold.cylinder(float(np.linalg.norm(axis)), radius, radius, 24) \
        .transform(rot)


def _manifold(mesh):
    return manifold3d.Manifold(manifold3d.Mesh(
        vert_properties=np.asarray(mesh.vertices, np.float32),
        tri_verts=np.asarray(mesh.faces, np.uint32)))


@pytest.mark.unit
def test_cable_runs_through_the_holes_where_the_model_routes_it(exported):
    """The cable of model/cable.py (straight, and leaving each hole at the full-curl
    angle) runs through empty space in every segment; a rod twice the hole's size does not."""
    design, meshes = exported
    cable, r = Cable(design), 0.5 * PrintOptions().hole_diameter * MM
    a, d = cable.half_gap * MM, cable.offset * MM
    for i in range(design.n):
        part = _manifold(meshes[f'segment_{i + 1:02d}'])
        length = design.length[i] * MM
        last = i + 1 == design.n
        start = (a[i], d[i], 0.0)
        end = (length, d[i], 0.0) if last else (length - a[i + 1], d[i + 1], 0.0)
        assert (part ^ _rod(start, end, 0.8 * r)).volume() < 1e-4, i
        assert (part ^ _rod(start, end, 2.0 * r)).volume() > 0.1, i
        # full curl: the chord to the neighbour's hole leaves at dtheta/2 towards the joint
        half = 0.5 * design.params.dtheta
        for hole, sign in [(start, -1.0)] + ([] if last else [(end, 1.0)]):
            reach = a[i] if sign < 0 else a[i + 1]
            tip = (hole[0] + sign * reach, hole[1] + reach * math.tan(half), 0.0)
            assert (part ^ _rod(hole, tip, 0.5 * r)).volume() < 1e-4, (i, sign)


@pytest.mark.unit
def test_stl_command_writes_loadable_files(tmp_path):
    out = tmp_path / 'parts'
    proc = run_exe('model', 'stl', '-o', str(out))
    assert proc.returncode == 0, proc.stderr
    design = derive(load_params())
    files = sorted(out.glob('*.stl'))
    assert len(files) == design.n + 2 and not list(out.glob('.*'))
    body = trimesh.load(out / 'body.stl')
    assert body.is_watertight and body.volume > 0
    assert body.bounds[1, 0] == pytest.approx(design.total_length * 1e3, rel=1e-6)


@pytest.mark.unit
@pytest.mark.parametrize('args, says', [
    (['stl', '-o', '/proc/no/such/dir'], 'stl: cannot write /proc/no/such/dir'),
    (['stl', '-o', 'x', '--params', '/nonexistent.yaml'], 'params file /nonexistent.yaml'),
    (['mjcf', '-o', '/proc/no/g.xml'], 'mjcf: cannot write /proc/no/g.xml'),
    (['mjcf', '-o', 'g.xml', '--timestep-s', '0'], '--timestep-s: must be in (0, 0.01] s'),
])
def test_bad_output_or_params_is_one_line(args, says, tmp_path):
    proc = subprocess.run([sys.executable, '-m', 'logspiral_ros', 'model', *args],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert proc.returncode == 2
    assert proc.stderr.count('\n') == 1 and says in proc.stderr, proc.stderr
    assert list(tmp_path.iterdir()) == []
