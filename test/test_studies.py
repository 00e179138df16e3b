"""Design studies: workspace area vs taper, middle-layer thickness, progress bar, CLI."""
import io
import json
import math

import numpy as np
import pytest

from logspiral_ros.model.design import derive, load_params, with_taper
from logspiral_ros.model.kinematics import batch_tip
from logspiral_ros.model.statics import QuasiStatic
from logspiral_ros.model.studies import (Progress, layer_study, reachable_points,
                                         sample_joint_angles, workspace, workspace_study)
from logspiral_ros.tools.model_cli import main

PARAMS = load_params()


def test_two_link_area_matches_the_analytic_value():
    """2R chain, both joints in [0, t]: the map is one-to-one, so
    area = int int |det J| = l1 l2 t (1 - cos t)."""
    p = PARAMS.replace(n_segments=2, dtheta=math.radians(60), cable_offset_ratio=0.15)
    design = derive(p)
    t = design.upper[0]
    exact = design.length[0] * design.length[1] * t * (1 - math.cos(t))
    errors = []
    for resolution in (500, 1000):
        cell = design.total_length / resolution
        errors.append(len(reachable_points(design, cell)) * cell ** 2 / exact - 1)
    assert abs(errors[1]) < 0.015
    assert abs(errors[1]) < 0.7 * abs(errors[0])         # converges with the cell size


def test_random_fk_samples_fall_inside_the_swept_workspace():
    design = derive(PARAMS)
    result = workspace(design, 9.85, resolution=100, samples=5000, seed=3)
    tips = batch_tip(design, sample_joint_angles(design, 5000, np.random.default_rng(4)))
    rows = ((tips[:, 1] - result.extent[2]) / result.cell).astype(int)
    cols = ((tips[:, 0] - result.extent[0]) / result.cell).astype(int)
    near = np.zeros_like(result.grid)
    for dr in (-1, 0, 1):                    # within one cell of a reachable cell
        for dc in (-1, 0, 1):
            near |= np.roll(np.roll(result.grid, dr, axis=0), dc, axis=1)
    assert near[rows, cols].all()
    assert result.grid[rows, cols].mean() > 0.99


def test_area_decreases_with_taper_and_taper_rederives_the_design():
    results = workspace_study(PARAMS, [5, 10, 15, 20], resolution=80, stream=io.StringIO())
    areas = [r.area for r in results]
    assert all(a > b for a, b in zip(areas, areas[1:]))
    # also per unit length^2: not only because the chain gets shorter
    normalised = [r.area / r.total_length ** 2 for r in results]
    assert all(a > b for a, b in zip(normalised, normalised[1:]))
    for phi, r in zip([5, 10, 15, 20], results):
        design = derive(with_taper(PARAMS, math.radians(phi)))
        assert math.degrees(design.taper) == pytest.approx(phi, abs=1e-6)
        assert design.width[0] == PARAMS.base_width and design.params.dtheta == PARAMS.dtheta
        assert r.total_length == pytest.approx(design.total_length)


def test_layer_study_thin_collides_thick_needs_more_force():
    results = layer_study(PARAMS, [2, 5, 10, 15], stream=io.StringIO())
    tensions = [r.full_curl_tension for r in results]
    assert all(a < b for a, b in zip(tensions, tensions[1:]))
    assert results[0].collides and not any(r.collides for r in results[1:])
    assert results[-1].motor_torque > 1.2 and not results[-1].within_motor_limit
    assert results[1].within_motor_limit
    # "full-curl tension" is the least tension holding every joint on its curl stop
    design = derive(PARAMS.replace(middle_layer_ratio=0.10))
    solver = QuasiStatic(design)
    assert np.allclose(solver.solve_tension(1.001 * tensions[2]).q, design.upper)
    assert not np.allclose(solver.solve_tension(0.98 * tensions[2]).q, design.upper)


def test_progress_bar_only_after_the_delay():
    quiet, loud = io.StringIO(), io.StringIO()
    for stream, delay in ((quiet, 60.0), (loud, 0.0)):
        bar = Progress(4, 'job', stream=stream, delay=delay)
        for k in range(1, 5):
            bar.update(k)
        bar.close()
    assert quiet.getvalue() == ''
    assert '100%' in loud.getvalue() and loud.getvalue().endswith('\n')


def test_cli_workspace_and_layer(capsys, tmp_path):
    plot = tmp_path / 'ws.png'
    assert main(['workspace', '--taper-deg', '10', '20', '--json', '-o', str(plot),
                 '--resolution', '60']) == 0
    rows = json.loads(capsys.readouterr().out)['workspaces']
    assert rows[0]['area_m2'] > rows[1]['area_m2'] > 0 and plot.stat().st_size > 0
    assert main(['layer', '--thickness-pct', '2', '15', '--json']) == 0
    layers = json.loads(capsys.readouterr().out)['layers']
    assert layers[0]['self_collision'] and not layers[1]['within_motor_limit']
    assert main(['layer', '--thickness-pct', '60']) == 2
    assert '--thickness-pct' in capsys.readouterr().err
    assert main(['workspace', '--taper-deg', '-5']) == 2
