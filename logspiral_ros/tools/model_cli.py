"""``model``: offline tools on the gripper model (no ROS graph).

    model design [--params FILE] [--json]
    model fk --deg A [A ...] [--method geometric|dh|pinocchio] [--params FILE] [--json]
    model urdf [--params FILE] [-o PATH]
    model plot-fk --deg 10 20 30 [-o out.png]
    model workspace --taper-deg 5 10 15 20 [-o plot.png] [--json]
    model layer --thickness-pct 2 5 10 15 [--json]
    model plot-bag BAG [-o DIR]
    model stl [--params FILE] -o DIR
    model mjcf [--params FILE] [--drum] [--timestep-s DT] -o gripper.xml
    model render [--params FILE] [-o body.png]
    model excite [--plant-params FILE] -o BAG
    model identify BAG [--params FILE] [-o identified.yaml] [--json] [--plots DIR] [--motor-only]
"""
from __future__ import annotations

import argparse
import json
import math
import shutil
import sys

import numpy as np

from logspiral_ros.model.design import Design, DesignError, load_design
from logspiral_ros.model.files import write_atomic
from logspiral_ros.model.kinematics import METHODS, fk, segment_outlines
from logspiral_ros.model.urdf import URDF_PATH, generate_urdf, same_urdf
from logspiral_ros.tools.outputs import (
    OutputError, check_output_dir, check_output_file, plot_formats)

URDF_EXTENSIONS = ('urdf', 'xml')


class UsageError(Exception):
    """Bad command-line input: printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line instead of usage + message
        raise UsageError(f'{self.prog}: {message}')


def design_table(design: Design) -> dict:
    return {
        'a_m': design.a, 'a_central_m': design.a_central, 'b': design.b,
        'taper_deg': math.degrees(design.taper),
        'total_mass_kg': design.total_mass, 'total_length_m': design.total_length,
        'segments': [
            {'index': i + 1, 'length_m': float(design.length[i]),
             'width_m': float(design.width[i]), 'sigma_m': float(design.sigma[i]),
             'mass_kg': float(design.mass[i]),
             'joint_limit_deg': [math.degrees(design.lower[i]), math.degrees(design.upper[i])],
             'stiffness_nm_per_rad': float(design.stiffness[i]),
             'cable_moment_arm_m': float(design.cable_offset[i])}
            for i in range(design.n)],
    }


def _cmd_design(args: argparse.Namespace) -> None:
    table = design_table(load_design(args.params))
    if args.json:
        print(json.dumps(table, indent=2))
        return
    print(f"log spiral: a = {table['a_m']:.6f} m, a1 = {table['a_central_m']:.6f} m, "
          f"b = {table['b']:.5f}, taper = {table['taper_deg']:.3f} deg")
    print(f"total: mass = {table['total_mass_kg'] * 1e3:.2f} g (segments only), "
          f"length = {table['total_length_m'] * 1e3:.2f} mm")
    print(f"{'seg':>3} {'length mm':>10} {'width mm':>9} {'layer mm':>9} {'mass g':>8} "
          f"{'limit deg':>13} {'k N*m/rad':>11} {'arm mm':>7}")
    for s in table['segments']:
        low, high = s['joint_limit_deg']
        print(f"{s['index']:>3} {s['length_m'] * 1e3:>10.3f} {s['width_m'] * 1e3:>9.3f} "
              f"{s['sigma_m'] * 1e3:>9.3f} {s['mass_kg'] * 1e3:>8.3f} "
              f"{low:>6.1f}..{high:<5.1f} {s['stiffness_nm_per_rad']:>11.3e} "
              f"{s['cable_moment_arm_m'] * 1e3:>7.3f}")


def joint_angles(design: Design, degrees: list[float], strict: bool = True) -> np.ndarray:
    """One angle for every joint or one per joint, degrees -> rad, checked against limits."""
    if len(degrees) not in (1, design.n):
        raise UsageError(f'--deg: give 1 angle or {design.n} angles, got {len(degrees)}')
    if not all(math.isfinite(a) for a in degrees):
        raise UsageError('--deg: angles must be finite numbers')
    q = np.radians(np.broadcast_to(np.asarray(degrees, dtype=float), (design.n,)))
    if strict and (np.any(q < design.lower - 1e-12) or np.any(q > design.upper + 1e-12)):
        raise UsageError(
            f'--deg: every angle must be within the joint limits '
            f'[{math.degrees(design.lower.min()):g}, {math.degrees(design.upper.max()):g}] deg')
    return q


def _cmd_fk(args: argparse.Namespace) -> None:
    design = load_design(args.params)
    points = fk(design, joint_angles(design, args.deg), args.method)
    if args.json:
        print(json.dumps({'method': args.method, 'points': points.tolist(),
                          'tip': points[-1].tolist()}))
        return
    for i, (x, y) in enumerate(points):
        label = f'joint_{i + 1}' if i < design.n else 'tip'
        print(f'{label:>9}: x = {x:+.6f} m, y = {y:+.6f} m')


def _cmd_urdf(args: argparse.Namespace) -> None:
    path = check_output_file('-o', args.output, URDF_EXTENSIONS)
    text = generate_urdf(load_design(args.params))
    if path.is_file() and same_urdf(path.read_text(), text):
        # another CPU's last bits would only dirty the checked-in file
        print(f'{path} is up to date (the same numbers to 1e-12)')
        return
    write_atomic(path, lambda tmp: tmp.write_text(text))
    print(f'wrote {path}')


def _cmd_plot_fk(args: argparse.Namespace) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    path = check_output_file('-o', args.output, plot_formats())
    design = load_design(args.params)
    configs = [joint_angles(design, [angle]) for angle in args.deg]
    fig, axes = plt.subplots(1, len(configs), figsize=(4.5 * len(configs), 4.8), squeeze=False)
    for ax, angle, q in zip(axes[0], args.deg, configs):
        for poly in segment_outlines(design, q):
            ax.fill(poly[:, 0] * 1e3, poly[:, 1] * 1e3, facecolor='tab:blue', alpha=0.45,
                    edgecolor='navy')
        points = fk(design, q) * 1e3
        ax.plot(points[:, 0], points[:, 1], '.-', color='k', lw=0.8, label='joints')
        ax.plot(*points[-1], 'o', color='tab:red', label='tip')
        ax.set(aspect='equal', xlabel='x (mm)', ylabel='y (mm)',
               title=f'{angle:g} deg per joint')
        ax.grid(True, alpha=0.3)
    axes[0][0].legend(loc='lower right')
    fig.suptitle('Gripper configurations, segment outlines in the base frame')
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=120, bbox_inches='tight'))
    print(f'wrote {path}')


def _check_values(option: str, values: list[float], low: float, high: float) -> None:
    if not all(math.isfinite(v) and low < v < high for v in values):
        raise UsageError(f'{option}: every value must be in ({low:g}, {high:g}), got {values}')


def _cmd_workspace(args: argparse.Namespace) -> None:
    from logspiral_ros.model.design import load_params
    from logspiral_ros.model.studies import plot_workspaces, workspace_study
    _check_values('--taper-deg', args.taper_deg, 0.0, 45.0)
    if args.output:
        check_output_file('-o', args.output, plot_formats())
    if not 10 <= args.resolution <= 1000:
        raise UsageError(f'--resolution: must be in [10, 1000] cells per chain length, '
                         f'got {args.resolution}')
    results = workspace_study(load_params(args.params), args.taper_deg, args.resolution)
    rows = [{'taper_deg': r.taper_deg, 'scale': r.scale, 'total_length_m': r.total_length,
             'area_m2': r.area, 'area_per_length2': r.area / r.total_length ** 2}
            for r in results]
    if args.output:
        write_atomic(args.output, lambda tmp: plot_workspaces(results, str(tmp)))
    if args.json:
        print(json.dumps({'held_fixed': ['dtheta', 'base_width', 'half_depth', 'n_segments',
                                         'all ratios'], 'workspaces': rows}, indent=2))
        return
    print('taper changes the scale (dtheta, base width, depth, segment count, ratios fixed)')
    print(f"{'taper deg':>9} {'scale':>7} {'length mm':>10} {'area cm^2':>10} {'area/L^2':>9}")
    for r in rows:
        print(f"{r['taper_deg']:>9g} {r['scale']:>7.4f} {r['total_length_m'] * 1e3:>10.1f} "
              f"{r['area_m2'] * 1e4:>10.1f} {r['area_per_length2']:>9.3f}")
    if args.output:
        print(f'wrote {args.output}')


def _cmd_layer(args: argparse.Namespace) -> None:
    from logspiral_ros.model.design import load_params
    from logspiral_ros.model.statics import StaticsError
    from logspiral_ros.model.studies import layer_study
    _check_values('--thickness-pct', args.thickness_pct, 0.0, 50.0)
    try:
        results = layer_study(load_params(args.params), args.thickness_pct)
    except StaticsError as err:   # a solver failure is reported, never a wrong table
        raise UsageError(f'layer: {err}') from None
    if args.json:
        print(json.dumps({'layers': [
            {'thickness_pct': r.thickness_pct, 'full_curl_tension_n': r.full_curl_tension,
             'motor_torque_nm': r.motor_torque, 'within_motor_limit': r.within_motor_limit,
             'self_collision': r.collides, 'folded_joints': r.folded_joints,
             'max_sag_deg': r.max_sag_deg} for r in results]}, indent=2))
        return
    print('collision: curl side down, cable slack: joints folded shut by self-weight')
    print(f"{'layer %':>7} {'T full N':>9} {'torque N*m':>11} {'<= 1.2':>7} "
          f"{'sag deg':>8} {'collides':>8}  folded joints")
    for r in results:
        print(f"{r.thickness_pct:>7g} {r.full_curl_tension:>9.2f} {r.motor_torque:>11.3f} "
              f"{'yes' if r.within_motor_limit else 'NO':>7} {r.max_sag_deg:>8.1f} "
              f"{'YES' if r.collides else 'no':>8}  {r.folded_joints or '-'}")


def _cmd_plot_bag(args: argparse.Namespace) -> None:
    from rosbags.rosbag2.errors import ReaderError

    from logspiral_ros.tools.bag import bag_summary
    from logspiral_ros.tools.plots import plot_bag
    out_dir = check_output_dir('-o', args.output)
    design = load_design(args.params)
    try:
        damage = bag_summary(args.bag).damage   # a bag it cannot read: no folder made
        if damage:
            print(f'model: warning: {damage}', file=sys.stderr, flush=True)
        paths = plot_bag(design, args.bag, out_dir)
    except (OSError, ValueError, ReaderError) as err:
        raise UsageError(f'plot-bag: {" ".join(str(err).split())}') from None
    for path in paths:
        print(f'wrote {path}')


def _cmd_stl(args: argparse.Namespace) -> None:
    from logspiral_ros.model.mesh import export_stl
    design = load_design(args.params)
    try:
        paths = export_stl(design, args.output)
    except OSError as err:
        raise UsageError(f'stl: cannot write {args.output}: {err.strerror or err}') from None
    print(f'wrote {len(paths)} STL files (mm) to {args.output}: '
          + ', '.join(p.name for p in paths[:3]) + ', ...')


def plant_drum(design: Design):
    """The drum and cable spring of sim/plant.py's GripperPlant, for the MJCF option."""
    from logspiral_ros.model.mjcf import Drum
    from logspiral_ros.sim.plant import GripperPlant
    plant = GripperPlant(design)
    return Drum(rotor_inertia=plant.motor.rotor_inertia, pulley_radius=plant.r,
                cable_stiffness=plant.cable_stiffness,
                cable_damping=plant.cable_damping, max_torque=plant.motor.continuous_torque)


def _cmd_mjcf(args: argparse.Namespace) -> None:
    from logspiral_ros.model.mjcf import write_mjcf
    design = load_design(args.params)
    if args.timestep_s is not None and not (math.isfinite(args.timestep_s)
                                            and 0.0 < args.timestep_s <= 0.01):
        raise UsageError(f'--timestep-s: must be in (0, 0.01] s, got {args.timestep_s}')
    try:
        paths = write_mjcf(design, args.output, args.timestep_s,
                           plant_drum(design) if args.drum else None)
    except OSError as err:
        raise UsageError(f'mjcf: cannot write {args.output}: {err.strerror or err}') from None
    print(f'wrote {paths[0]} and {len(paths) - 1} meshes beside it')


def _cmd_render(args: argparse.Namespace) -> None:
    from logspiral_ros.model.mesh import part_meshes
    from logspiral_ros.tools.mesh_render import render_mesh
    design = load_design(args.params)
    mesh = part_meshes(design)['body']
    try:
        render_mesh(mesh, args.output, f'printed body, {design.n} segments, '
                    f'{mesh.volume * 1e-9 * design.params.density * 1e3:.1f} g')
    except OSError as err:
        raise UsageError(f'render: cannot write {args.output}: {err.strerror or err}') from None
    print(f'wrote {args.output}')


def _cmd_excite(args: argparse.Namespace) -> None:
    """Simulate the identification excitation on a plant whose parameters come from
    --plant-params (a perturbed 'printed' gripper) and record it as a bag."""
    from pathlib import Path

    from logspiral_ros.control.excitation import Excitation, ExcitationConfig
    from logspiral_ros.sim.excite import run_excitation
    from logspiral_ros.tools.excite import load_truth, write_bag
    if Path(args.output).exists():
        raise UsageError(f'excite: output {args.output} exists (choose a new folder)')
    try:
        design, options = load_truth(args.plant_params)
    except (OSError, ValueError) as err:
        raise UsageError(f'excite: --plant-params: {err}') from None
    excitation = Excitation(ExcitationConfig(), design.params.pulley_radius)
    print(f'excite: {excitation.duration:.1f} s profile on the plant', file=sys.stderr)
    record = run_excitation(design, excitation, options)
    if record.stop_reason:
        print(f'excite: stopped: {record.stop_reason}', file=sys.stderr)
    try:
        written = write_bag(record, excitation, design, args.output)
    except BaseException:     # a failed or interrupted write leaves no half bag behind
        shutil.rmtree(args.output, ignore_errors=True)
        raise
    print(f'wrote {written}')


def _cmd_identify(args: argparse.Namespace) -> None:
    import time

    from rosbags.rosbag2.errors import ReaderError

    from logspiral_ros.model.statics import StaticsError
    from logspiral_ros.sim.identify import IdentifyError, identify
    from logspiral_ros.sim.plant import PlantOptions
    from logspiral_ros.tools.excite import (load_truth, plot_identification, read_record,
                                            write_identified)
    design, options = load_truth(args.params)
    try:
        record, excitation = read_record(args.bag)
    except (OSError, ValueError, KeyError, ReaderError) as err:
        raise UsageError(f'identify: {err}') from None
    start = time.monotonic()
    try:
        estimate = identify(record, excitation, design.params, PlantOptions(**options),
                            progress=lambda text: print(f'identify: {text}', file=sys.stderr),
                            use_joints=not args.motor_only)
    except (IdentifyError, StaticsError) as err:
        raise UsageError(f'identify: {err}') from None
    print(f'identify: {time.monotonic() - start:.1f} s, {estimate.evaluations} model runs',
          file=sys.stderr)
    if args.output:
        print(f'wrote {write_identified(args.output, design.params, estimate, args.bag)}',
              file=sys.stderr)
    if args.plots:
        for path in plot_identification(estimate, record, args.plots):
            print(f'wrote {path}', file=sys.stderr)
    if args.json:
        print(json.dumps({'parameters': estimate.yaml_values(),
                          'uncertainty': estimate.yaml_uncertainty(),
                          'residual': estimate.residual}, indent=2))
        return
    uncertainty = estimate.yaml_uncertainty()
    for key, value in estimate.yaml_values().items():
        print(f'{key:38s} {value:12.5g} +- {uncertainty[key]:.3g}')
    print('residual (RMS, 1 = the noise model): '
          + ', '.join(f'{k} {v:.2f}' for k, v in estimate.residual.items()))


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog='model', description='Offline tools on the gripper model.')
    sub = parser.add_subparsers(dest='command', required=True, parser_class=_Parser)

    def add(name: str, func, help_text: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.add_argument('--params', help='parameter YAML (default: config/gripper.yaml)')
        p.set_defaults(func=func)
        return p

    p = add('design', _cmd_design, 'derived design table')
    p.add_argument('--json', action='store_true')
    p = add('fk', _cmd_fk, 'forward kinematics: every joint origin and the tip (m)')
    p.add_argument('--deg', type=float, nargs='+', required=True,
                   help='one angle for all joints or one per joint (degrees)')
    p.add_argument('--method', choices=METHODS, default='geometric')
    p.add_argument('--json', action='store_true')
    p = add('urdf', _cmd_urdf, 'write the URDF generated from the design')
    p.add_argument('-o', '--output', default=str(URDF_PATH))
    p = add('plot-fk', _cmd_plot_fk, 'draw configurations as segment outlines')
    p.add_argument('--deg', type=float, nargs='+', default=[10.0, 20.0, 30.0])
    p.add_argument('-o', '--output', default='fk.png')
    p = add('workspace', _cmd_workspace, 'reachable tip area per taper angle')
    p.add_argument('--taper-deg', type=float, nargs='+', default=[5.0, 10.0, 15.0, 20.0])
    p.add_argument('-o', '--output', help='plot file (PNG)')
    p.add_argument('--resolution', type=int, default=150,
                   help='grid cells per chain length (default 150: area within 0.1 %%)')
    p.add_argument('--json', action='store_true')
    p = add('layer', _cmd_layer, 'middle-layer thickness: self-collision and curl tension')
    p.add_argument('--thickness-pct', type=float, nargs='+', default=[2.0, 5.0, 10.0, 15.0])
    p.add_argument('--json', action='store_true')
    p = add('plot-bag', _cmd_plot_bag, 'the Figs. 13-16 plots from a recorded run')
    p.add_argument('bag', help='rosbag2 folder written by `record` or `demo`')
    p.add_argument('-o', '--output', default='plots', help='output folder')
    p = add('stl', _cmd_stl, 'printable STL parts (mm): the one-piece body, mount, segments')
    p.add_argument('-o', '--output', required=True, help='output folder')
    p = add('mjcf', _cmd_mjcf, 'MuJoCo model (MJCF) with the segment meshes beside it')
    p.add_argument('-o', '--output', required=True, help='MJCF file, e.g. gripper.xml')
    p.add_argument('--drum', action='store_true',
                   help="actuate through the plant's drum and cable spring (ctrl = motor "
                        'torque N m) instead of an ideal tension source (ctrl = tension N)')
    p.add_argument('--timestep-s', type=float, help='override the stable default timestep')
    p = add('render', _cmd_render, 'picture of the exported one-piece body (PNG)')
    p.add_argument('-o', '--output', default='body.png')
    p = add('excite', _cmd_excite, 'simulate the identification excitation into a bag')
    p.add_argument('--plant-params', help='parameter file of the simulated gripper (the '
                   'truth: gripper: and optionally plant:); default: the nominal one')
    p.add_argument('-o', '--output', required=True, help='new bag folder')
    p = add('identify', _cmd_identify, 'fit the physical parameters to an excitation bag')
    p.add_argument('bag', help='rosbag2 folder with motor/joint_states and excitation/profile')
    p.add_argument('-o', '--output', help='write the identified parameter file (YAML)')
    p.add_argument('--plots', help='folder for measured-vs-fitted plots')
    p.add_argument('--motor-only', action='store_true',
                   help='ignore measured joints (sim/joint_states, joint_states) in the bag')
    p.add_argument('--json', action='store_true')
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        args.func(args)
    except (UsageError, DesignError, OutputError) as err:
        print(f'model: error: {err}', file=sys.stderr)
        return 2
    except OSError as err:   # writing failed after the checks (disk full, a race)
        print(f'model: error: {" ".join(str(err).split())}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:   # Ctrl-C: files are written whole (write_atomic) or not at all
        print('model: interrupted', file=sys.stderr)
        return 130
    return 0


if __name__ == '__main__':
    sys.exit(main())
