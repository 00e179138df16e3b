"""The `model` executable, run the way a user runs it (a separate process)."""
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from logspiral_ros.model.design import load_design
from logspiral_ros.model.kinematics import geometric_fk
from logspiral_ros.model.urdf import generate_urdf
from ros_helpers import one_line_error

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def run_model(*args, check=True):
    proc = subprocess.run([sys.executable, '-m', 'logspiral_ros', 'model', *args],
                          capture_output=True, text=True, timeout=60)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


@pytest.mark.parametrize('method', ['geometric', 'dh', 'pinocchio'])
def test_fk_json_matches_library(method):
    out = json.loads(run_model('fk', '--deg', '20', '--method', method, '--json').stdout)
    design = load_design()
    expected = geometric_fk(design, np.full(design.n, math.radians(20)))
    assert out['method'] == method
    np.testing.assert_allclose(out['points'], expected, atol=1e-12)
    assert out['tip'] == out['points'][-1]


def test_fk_one_angle_per_joint():
    design = load_design()
    degs = np.linspace(0, 30, design.n)
    out = json.loads(run_model('fk', '--deg', *map(str, degs), '--json').stdout)
    np.testing.assert_allclose(out['tip'], geometric_fk(design, np.radians(degs))[-1])


def test_design_json():
    out = json.loads(run_model('design', '--json').stdout)
    design = load_design()
    assert len(out['segments']) == design.n
    assert out['taper_deg'] == pytest.approx(9.85, abs=0.005)
    assert out['segments'][0]['mass_kg'] == pytest.approx(design.mass[0])
    assert out['total_mass_kg'] == pytest.approx(sum(s['mass_kg'] for s in out['segments']))


def test_urdf_written_to_path(tmp_path):
    path = tmp_path / 'g.urdf'
    run_model('urdf', '-o', str(path))
    assert path.read_text() == generate_urdf(load_design())


def test_plot_fk_writes_png(tmp_path):
    path = tmp_path / 'fk.png'
    run_model('plot-fk', '--deg', '10', '20', '30', '-o', str(path))
    data = path.read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 20_000


@pytest.mark.parametrize('args, needle', [
    (['fk'], '--deg'),
    (['fk', '--deg', '45'], 'joint limits'),
    (['fk', '--deg', '1', '2'], '1 angle or 18'),
    (['fk', '--deg', 'ten'], 'invalid float'),
    (['fk', '--deg', 'nan'], 'finite'),
    (['fk', '--deg', '10', '--method', 'magic'], 'invalid choice'),
    (['design', '--params', '/no/such/file.yaml'], 'cannot read'),
    (['frobnicate'], 'invalid choice'),
])
def test_bad_input_one_line_exit_2(args, needle):
    proc = run_model(*args, check=False)
    assert proc.returncode == 2
    assert proc.stderr.count('\n') == 1 and needle in proc.stderr
    assert 'Traceback' not in proc.stderr


def test_bad_design_file_names_the_field(tmp_path):
    text = (REPO / 'config/gripper.yaml').read_text().replace('scale: 0.9125', 'scale: 1.5')
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    proc = run_model('design', '--params', str(path), check=False)
    assert proc.returncode == 2 and 'gripper.scale' in proc.stderr and '(0, 1)' in proc.stderr


@pytest.mark.parametrize('text, needle', [
    ('node: [1, 2]\n', "section 'node' must be a mapping with ros__parameters, got a list"),
    ('node:\n  ros__parameters: [1]\n', 'node.ros__parameters must be a mapping, got a list'),
    ('node:\n  ros__parameters: 3\n', 'node.ros__parameters must be a mapping, got int'),
    ('- a\n', 'must be a mapping of node sections'),
    ('node:\n  ros__parameters:\n    gripper: 5\n', 'gripper must be a mapping'),
    ('a: [1, 2\n', 'not valid YAML at line'),
])
def test_bad_params_file_shape_is_one_line(tmp_path, text, needle):
    path = tmp_path / 'p.yaml'
    path.write_text(text)
    proc = run_model('design', '--params', str(path), check=False)
    assert proc.returncode == 2 and needle in one_line_error(proc)


@pytest.mark.parametrize('args, needle', [
    (['urdf', '-o', '/etc/hostname/x.urdf'], '/etc/hostname is not a directory'),
    (['urdf', '-o', '{tmp}/g.txt'], 'extension must be one of .urdf, .xml'),
    (['plot-fk', '-o', '{tmp}/x.notanext'], 'extension must be one of'),
    (['plot-fk', '-o', '{tmp}'], 'extension must be one of'),
    (['workspace', '-o', '{tmp}/w.notanext'], 'extension must be one of'),
    (['plot-bag', '{tmp}/bag', '-o', '/etc/hostname'], 'exists and is not a directory'),
])
def test_bad_output_path_is_one_line_and_writes_nothing(tmp_path, args, needle):
    before = sorted(tmp_path.rglob('*'))
    proc = run_model(*[a.format(tmp=tmp_path) for a in args], check=False)
    assert proc.returncode == 2 and needle in one_line_error(proc)
    assert sorted(tmp_path.rglob('*')) == before


def test_urdf_replaces_atomically(tmp_path):
    path = tmp_path / 'sub' / 'g.urdf'
    run_model('urdf', '-o', str(path))
    run_model('urdf', '-o', str(path))
    assert sorted(p.name for p in tmp_path.rglob('*')) == ['g.urdf', 'sub']  # no temp left
