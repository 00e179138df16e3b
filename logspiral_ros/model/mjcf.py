"""MuJoCo model (MJCF) of the gripper, from the same design as the URDF and model/dynamics.

What is written, and why (the XML repeats this in a comment block):

- bodies: one per segment, nested, with the design's mass, COM and inertia (the numbers
  the URDF carries, so MuJoCo's D(q) and G(q) are Pinocchio's); hinge joints about +z at
  the joint positions; the printed segment meshes (``model/mesh.py``, mm, scaled) as visual
  geoms without collision or mass (``inertiafromgeom="false"``).
- hinges: ``stiffness`` = k_i (springref 0), limits [lower, upper] as near-rigid stops:
  ``solreflimit`` = (2 * timestep, 1) and ``solimplimit`` = (0.9999, 0.9999, ...):
  MuJoCo's default softness lets gravity push joints several degrees through the back stops.
- damping: model/dynamics.py's modal damping B = D0 Phi diag(2 zeta w) Phi^T D0 (dense;
  joint ``damping`` is diagonal only) as N fixed tendons with damping 1 whose joint
  coefficients are the columns of B's Cholesky factor L: sum_k L_k L_k^T = B exactly.
  (One tendon per mode, coef D0 phi_k and damping 2 zeta w_k, is the same B with twice
  the couplings and about 4x slower steps.)
- gravity along -y.
- the cable: a spatial tendon through sites at the hole points of model/cable.py (the base
  hole, two per segment, the tip anchor), so its length is Cable.length(q).
- actuation: a tension source (``motor`` on the cable tendon, gear -1: ctrl = tension in N,
  the tendon shortens), or as an option the drum of the plant: a slide joint carrying
  J_m / r^2 (drum displacement r * theta), a ``motor`` with gear 1/r (ctrl = motor torque,
  N m), and the cable as a unilateral spring (springlength = (0, rest), stiffness k_c;
  its damping c_c acts also while slack, unlike the plant's).
- integrator ``discrete`` (implicit in the hinge and tendon springs): Euler, implicitfast
  and implicit diverge at 1 ms. What it still integrates explicitly is the cable's geometric
  stiffness -T dG_c/dq, which nearly cancels the hinge stiffness of the light tip segments
  at a few newtons: hence the defaults TIMESTEP_DRUM (the cable spring's k_c G_c G_c^T
  stabilises it) and the smaller TIMESTEP_TENSION for the ideal tension source (README).
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from logspiral_ros.model.cable import Cable
from logspiral_ros.model.design import Design
from logspiral_ros.model.dynamics import Dynamics
from logspiral_ros.model.mesh import hole_points
from logspiral_ros.model.motor import GM6020

STOP_IMPEDANCE = 0.9999        # MuJoCo's maximum impedance (mjMAXIMP)
TIMESTEP_DRUM = 2.5e-4         # s: 0.5 ms diverges in a 0 -> 10 N step from straight
TIMESTEP_TENSION = 1.0e-4      # s: 0.25 ms diverges at 10 N


@dataclasses.dataclass(frozen=True)
class Drum:
    """The plant's drum and cable spring (sim/plant.py supplies the numbers)."""

    rotor_inertia: float        # kg m^2
    pulley_radius: float        # m
    cable_stiffness: float      # N/m
    cable_damping: float        # N s/m
    max_torque: float           # N m, the actuator's ctrl range
    free_length: float = 0.05   # m of cable between the drum and the base hole (visual)


def _f(x: float) -> str:
    return repr(float(x))


def _v(values) -> str:
    return ' '.join(_f(x) for x in values)


def site_names(design: Design) -> list[str]:
    """Sites of the cable path, base to tip."""
    names = ['base_hole']
    for i in range(design.n):
        names += [f'hole_{i + 1}_proximal',
                  f'hole_{i + 1}_distal' if i + 1 < design.n else 'tip_anchor']
    return names


def _body(design: Design, i: int, timestep: float, inner: str, meshes: bool) -> str:
    m, c, inertia = design.mass[i], design.com[i], design.inertia[i]
    x = 0.0 if i == 0 else design.length[i - 1]
    start, end = hole_points(design, i)
    names = site_names(design)[1 + 2 * i:3 + 2 * i]
    full = [inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2],
            inertia[1, 2]]
    geom = f'\n    <geom type="mesh" mesh="segment_{i + 1:02d}" class="visual"/>' if meshes else ''
    return f"""<body name="segment_{i + 1}" pos="{_f(x)} 0 0">
    <inertial pos="{_v(c)}" mass="{_f(m)}" fullinertia="{_v(full)}"/>
    <joint name="joint_{i + 1}" type="hinge" axis="0 0 1" range="{_f(design.lower[i])} {_f(design.upper[i])}"
           stiffness="{_f(design.stiffness[i])}" springref="0"
           solreflimit="{_f(2 * timestep)} 1" solimplimit="{STOP_IMPEDANCE} {STOP_IMPEDANCE} 0.001 0.5 2"/>{geom}
    <site name="{names[0]}" pos="{_f(start[0])} {_f(start[1])} 0"/>
    <site name="{names[1]}" pos="{_f(end[0])} {_f(end[1])} 0"/>
    {inner}
    </body>"""


def _damping_tendons(design: Design) -> str:
    """B = L L^T (Cholesky, lower): tendon k couples joints k..N with coefficients L[k:, k]
    and damping 1, so sum_k L_k L_k^T qd = B qd exactly. The same B as one tendon per mode
    (coef D0 phi_k, damping 2 zeta w_k), with half the couplings: about 4x faster steps."""
    factor = np.linalg.cholesky(Dynamics(design).damping_matrix)
    out = []
    for k in range(design.n):
        joints = ''.join(f'\n      <joint joint="joint_{j + 1}" coef="{_f(factor[j, k])}"/>'
                         for j in range(k, design.n))
        out.append(f'    <fixed name="damping_{k + 1}" damping="1">{joints}\n    </fixed>')
    return '\n'.join(out)


def _comment(design: Design, timestep: float, drum: Drum | None) -> str:
    actuation = 'drum (slide joint, J_m/r^2) + unilateral cable spring, ctrl = motor torque N m' \
        if drum is not None else 'ideal tension source on the cable tendon, ctrl = tension N'
    return f"""<!--
  Generated by `model mjcf` from the design (config/gripper.yaml). Do not edit: regenerate.
  Assumed:
  - masses, COMs and inertias of the mass model (model/segment.py), as in the URDF;
    the meshes are visual only (no collision, no mass): the printed parts' holes and
    reliefs are not in the inertia, nor is any self-contact between segments beyond
    the joint stops.
  - hinge stiffness k_i = E I / l_hinge (linear about straight); joint limits
    [{math.degrees(design.lower[0]):g}, {math.degrees(design.upper[0]):g}] deg as near-rigid stops:
    solref ({2 * timestep:g} s, 1), solimp {STOP_IMPEDANCE}.
  - modal damping of model/dynamics.py (zeta = {design.params.damping_ratio:g} on every mode about
    straight), B = D0 Phi diag(2 zeta w) Phi^T D0, exactly: {design.n} fixed tendons damping_k,
    damping 1, coef = column k of the Cholesky factor L of B (sum_k L_k L_k^T = B).
  - gravity {design.params.gravity:g} m/s^2 along -y; planar chain (every joint about +z).
  - cable: spatial tendon through the hole points of model/cable.py; frictionless holes.
  - actuation: {actuation}.
  - integrator discrete, timestep {timestep:g} s: implicit in the hinge and tendon springs;
    the cable's geometric stiffness -T dG_c/dq stays explicit and limits the step
    (Euler/implicitfast/implicit diverge at 1 ms).
-->"""


def default_timestep(drum: Drum | None) -> float:
    return TIMESTEP_TENSION if drum is None else TIMESTEP_DRUM


def generate_mjcf(design: Design, timestep: float | None = None, drum: Drum | None = None,
                  meshes: bool = True, name: str = 'logspiral_gripper') -> str:
    """MJCF text; with meshes, it refers to mount.stl and segment_XX.stl beside it.
    timestep None: the stable default for the actuation (drum or tension source)."""
    timestep = default_timestep(drum) if timestep is None else timestep
    if not (math.isfinite(timestep) and 0.0 < timestep <= 0.01):
        raise ValueError(f'timestep: must be in (0, 0.01] s, got {timestep!r}')
    inner = ''
    for i in reversed(range(design.n)):
        inner = _body(design, i, timestep, inner, meshes)
    cable = Cable(design)
    base_hole = (-design.cable_half_gap[0], design.cable_offset[0])
    assets = ''
    if meshes:
        files = ['mount'] + [f'segment_{i + 1:02d}' for i in range(design.n)]
        assets = '\n'.join(f'    <mesh name="{f}" file="{f}.stl" scale="0.001 0.001 0.001"/>'
                           for f in files)
        assets = f'  <asset>\n{assets}\n  </asset>\n'
    base_geom = '\n    <geom type="mesh" mesh="mount" class="visual"/>' if meshes else ''
    path = ''.join(f'\n      <site site="{s}"/>' for s in site_names(design))
    if drum is None:
        drum_body = ''
        spring = ''
        actuator = (f'    <motor name="tension" tendon="cable" gear="-1" ctrllimited="true" '
                    f'ctrlrange="0 {_f(GM6020.continuous_torque / design.params.pulley_radius)}"/>')
    else:
        drum_pos = (base_hole[0] - drum.free_length, base_hole[1])
        drum_body = f"""
    <body name="drum" pos="{_f(drum_pos[0])} {_f(drum_pos[1])} 0">
      <joint name="drum" type="slide" axis="-1 0 0"/>
      <inertial pos="0 0 0" mass="{_f(drum.rotor_inertia / drum.pulley_radius ** 2)}" diaginertia="1e-9 1e-9 1e-9"/>
      <site name="drum"/>
    </body>"""
        path = '\n      <site site="drum"/>' + path
        rest = drum.free_length + cable.rest_length
        spring = (f' stiffness="{_f(drum.cable_stiffness)}" damping="{_f(drum.cable_damping)}"'
                  f' springlength="0 {_f(rest)}"')
        actuator = (f'    <motor name="motor" joint="drum" gear="{_f(1.0 / drum.pulley_radius)}" '
                    f'ctrllimited="true" ctrlrange="{_f(-drum.max_torque)} {_f(drum.max_torque)}"/>')
    return f"""<?xml version="1.0"?>
{_comment(design, timestep, drum)}
<mujoco model="{name}">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="{_f(timestep)}" integrator="discrete" gravity="0 {_f(-design.params.gravity)} 0"/>
  <default>
    <default class="visual"><geom contype="0" conaffinity="0" group="1" rgba="0.15 0.55 0.85 1"/></default>
    <site size="0.0005" rgba="0.9 0.2 0.1 1"/>
  </default>
{assets}  <worldbody>
    <body name="base_link">{base_geom}
    <site name="base_hole" pos="{_f(base_hole[0])} {_f(base_hole[1])} 0"/>
    {inner}
    </body>{drum_body}
  </worldbody>
  <tendon>
    <spatial name="cable" width="0.0003"{spring}>{path}
    </spatial>
{_damping_tendons(design)}
  </tendon>
  <actuator>
{actuator}
  </actuator>
</mujoco>
"""


def write_mjcf(design: Design, path: str | Path, timestep: float | None = None,
               drum: Drum | None = None) -> list[Path]:
    """Write the MJCF and its meshes beside it (all built before any file is written)."""
    from logspiral_ros.model.files import write_atomic
    from logspiral_ros.model.mesh import part_meshes, write_stl
    path = Path(path)
    text = generate_mjcf(design, timestep, drum)
    meshes = part_meshes(design)
    path.parent.mkdir(parents=True, exist_ok=True)
    written = []
    for stem, mesh in meshes.items():
        if stem == 'body':
            continue
        written.append(write_stl(path.parent / f'{stem}.stl', mesh))
    write_atomic(path, lambda tmp: tmp.write_bytes(text.encode()))
    return [path] + written
