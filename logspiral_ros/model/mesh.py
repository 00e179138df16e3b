"""Printable geometry of the gripper: the one-piece body as printed (straight pose) and
every segment on its own, as watertight triangle meshes in millimetres (the slicers' unit).

Solids are built with manifold3d (robust booleans, guaranteed manifold output) and handed
to trimesh for export. Everything is derived from the design (``model/design.py``):

- segment i: the drafted extrusion of its outline (``model/segment.py``): the mid-plane
  outline, offset inwards by |z| tan(draft) at height z, i.e. the convex hull of the outline
  at z = 0 and its offsets at z = +-depth/2. This plain solid is exactly the mass model.
- hinge at joint j: the middle layer, |y| <= sigma_j / 2 (sigma_j = middle_layer_ratio *
  w_j) over the free length l_h = hinge_length_ratio * w_j centred on the joint, across
  segment j's depth. Around it a relief (height relief_ratio * l_h each side of the layer)
  frees that length; on the back side a print clearance slit keeps the printer from
  fusing the back faces (they touch at q = 0 when back_gap = 0). The curl side is open
  anyway: the V gap of the tilted faces.
- cable: in segment i a straight bore through the two hole points of ``model/cable.py``,
  (a_i, d_i) and (l_i - a_{i+1}, d_{i+1}) (the last segment: to the tip anchor, through
  the distal face), with a conical exit from each hole point towards its joint whose half
  angle covers the cable's direction up to full curl (dtheta / 2), so the cable bends at
  the hole point as the model assumes, not at the face edge.
- mount: a block behind joint 1 whose distal face is that of a segment 0 (the spiral
  continued one step towards the base), with the base hole, the cable bore out to the drum
  and two screw holes along z.

The printed parts differ from the mass model by the removed material (bore, exits, reliefs,
slit) and the layer that bridges each joint; ``test/test_mesh.py`` checks the plain solids
against the mass model exactly and the printed parts against an independent integration,
and the README lists the differences per segment.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import manifold3d
import numpy as np
import trimesh

from logspiral_ros.model.design import Design
from logspiral_ros.model.files import write_atomic
from logspiral_ros.model.segment import _offset_inward, outline, polygon

MM = 1e3   # the meshes are in millimetres


@dataclasses.dataclass(frozen=True)
class PrintOptions:
    """Print features that the design does not fix (SI, stated choices)."""

    hole_diameter: float = 1.0e-3        # m: cable bore; for braided line up to ~0.6 mm
    clearance: float = 0.3e-3            # m: back-side slit, about one nozzle line
    relief_ratio: float = 0.5            # hinge relief height each side of the layer / l_h
    exit_margin_deg: float = 3.0         # cable exit cone half angle beyond dtheta / 2
    mount_length_ratio: float = 0.3      # plate behind segment 0 / base width
    screw_diameter: float = 3.2e-3       # m: M3 clearance holes in the mount
    circle_segments: int = 48

    def __post_init__(self) -> None:
        for name in ('hole_diameter', 'clearance', 'relief_ratio', 'mount_length_ratio',
                     'screw_diameter'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name}: must be a finite number > 0, got {value!r}')
        if not 8 <= self.circle_segments <= 512:
            raise ValueError(f'circle_segments: must be in [8, 512], got {self.circle_segments}')


# --- primitives (millimetres) -------------------------------------------------------------
def _box(low, high) -> manifold3d.Manifold:
    low, high = np.asarray(low, float), np.asarray(high, float)
    return manifold3d.Manifold.cube(tuple(high - low)).translate(tuple(low))


def _frame_to(direction: np.ndarray) -> np.ndarray:
    """Rotation taking +z to the unit vector direction."""
    z = direction / np.linalg.norm(direction)
    helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _cone(start, end, r_start: float, r_end: float, segments: int) -> manifold3d.Manifold:
    """Truncated cone (or cylinder) from point start to point end."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    axis = end - start
    solid = manifold3d.Manifold.cylinder(float(np.linalg.norm(axis)), r_start, r_end, segments)
    return solid.transform(np.column_stack([_frame_to(axis), start]))


def drafted_solid(poly: np.ndarray, depth: float, draft: float) -> manifold3d.Manifold:
    """Convex outline (x, y) extruded symmetrically to +-depth/2, side walls leaning inwards
    by the draft angle: the hull of the outline at z = 0 and its offsets at the faces."""
    half = 0.5 * depth
    top = _offset_inward(poly, half * math.tan(draft))
    points = np.vstack([np.column_stack([poly, np.zeros(len(poly))]),
                        np.column_stack([top, np.full(len(top), half)]),
                        np.column_stack([top, np.full(len(top), -half)])])
    return manifold3d.Manifold.hull_points(points)


# --- geometry of the features, in SI, segment frame ----------------------------------------
@dataclasses.dataclass(frozen=True)
class Hinge:
    """Joint j's hinge in the frame of the joint (x along the body, 0 at the joint)."""

    thickness: float      # sigma_j: middle layer, |y| <= thickness / 2
    free_length: float    # l_h, centred on the joint
    relief: float         # relief height each side of the layer
    half_depth: float     # the layer spans |z| <= half_depth (segment j's)


def hinge(design: Design, j: int, options: PrintOptions) -> Hinge:
    """Hinge of joint j (0-based: joint j+1 sits at segment j's proximal face)."""
    free = design.params.hinge_length_ratio * float(design.width[j])
    return Hinge(thickness=float(design.sigma[j]), free_length=free,
                 relief=options.relief_ratio * free, half_depth=0.5 * float(design.depth[j]))


def hole_points(design: Design, i: int) -> tuple[np.ndarray, np.ndarray]:
    """The two points of segment i's cable run (segment frame, m): the proximal hole and
    the distal hole, or the tip anchor for the last segment (``Cable._inside_length``)."""
    a, d = design.cable_half_gap, design.cable_offset
    start = np.array([a[i], d[i]])
    if i + 1 < design.n:
        return start, np.array([design.length[i] - a[i + 1], d[i + 1]])
    return start, np.array([design.length[i], d[i]])


def _joint_cut(h: Hinge, x: float, options: PrintOptions, span: float) -> manifold3d.Manifold:
    """Relief around the layer and the back-side slit, at body position x (mm)."""
    s = MM
    half_l, t, r = 0.5 * h.free_length * s, 0.5 * h.thickness * s, h.relief * s
    big = span * s
    relief = _box((x - half_l, t, -big), (x + half_l, t + r, big)) \
        + _box((x - half_l, -t - r, -big), (x + half_l, -t, big))
    half_g = 0.5 * options.clearance * s
    return relief + _box((x - half_g, -big, -big), (x + half_g, -t, big))


def _exit_cone(point: np.ndarray, toward: float, design: Design,
               options: PrintOptions) -> manifold3d.Manifold:
    """Cone from a hole point (mm, 2-D) along x to the joint plane at x = toward (mm)."""
    r = 0.5 * options.hole_diameter * MM
    half_angle = 0.5 * design.params.dtheta + math.radians(options.exit_margin_deg)
    length = abs(toward - point[0])
    start = np.array([point[0], point[1], 0.0])
    end = np.array([toward, point[1], 0.0])
    return _cone(start, end, r, r + length * math.tan(half_angle), options.circle_segments)


def _bore(p: np.ndarray, q: np.ndarray, extend: float, options: PrintOptions
          ) -> manifold3d.Manifold:
    """Cylinder through 2-D points p, q (mm), extended past q by extend (mm). Both ends
    reach one radius into the exit cones, so no lip is left where the bore's tilted end
    meets a cone's end."""
    r = 0.5 * options.hole_diameter * MM
    u = (q - p) / np.linalg.norm(q - p)
    start, end = p - r * u, q + max(extend, r) * u
    return _cone(np.append(start, 0.0), np.append(end, 0.0), r, r, options.circle_segments)


def _span(design: Design) -> float:
    return 2.0 * (design.total_length + design.width[0])


# --- parts ---------------------------------------------------------------------------------
def plain_segment(design: Design, i: int) -> manifold3d.Manifold:
    """Segment i's solid exactly as the mass model integrates it (segment frame, mm)."""
    return drafted_solid(outline(design, i) * MM, float(design.depth[i]) * MM,
                         design.params.draft)


def segment_part(design: Design, i: int, options: PrintOptions = PrintOptions()
                 ) -> manifold3d.Manifold:
    """Segment i as printed, without the layers (segment frame, mm)."""
    length = float(design.length[i]) * MM
    span = _span(design)
    solid = plain_segment(design, i) - _joint_cut(hinge(design, i, options), 0.0, options, span)
    if i + 1 < design.n:
        solid -= _joint_cut(hinge(design, i + 1, options), length, options, span)
    p, q = (point * MM for point in hole_points(design, i))
    last = i + 1 == design.n
    channel = _bore(p, q, float(design.width[i]) * MM if last else 0.0, options)
    channel += _exit_cone(p, 0.0, design, options)
    if not last:
        channel += _exit_cone(q, length, design, options)
    return solid - channel


def layer(design: Design, j: int, options: PrintOptions = PrintOptions()
          ) -> manifold3d.Manifold:
    """Middle layer of joint j (joint frame, mm). It reaches past the relief into both
    segments by the draft's recess of their faces at the layer's edge, plus a margin, so it
    is fused to them over the whole depth."""
    h = hinge(design, j, options)
    p = design.params
    recess = h.half_depth * math.tan(p.draft) / math.cos(0.5 * p.dtheta) \
        + 0.5 * h.thickness * math.tan(0.5 * p.dtheta)
    reach = max(0.5 * h.free_length, recess) + 0.05 * h.free_length
    return _box((-reach * MM, -0.5 * h.thickness * MM, -h.half_depth * MM),
                (reach * MM, 0.5 * h.thickness * MM, h.half_depth * MM))


def mount(design: Design, options: PrintOptions = PrintOptions()) -> manifold3d.Manifold:
    """The base block (body frame, mm: joint 1 at the origin)."""
    p, s = design.params, design.params.scale
    w0, l0, depth0 = design.width[0] / s, design.length[0] / s, design.depth[0] / s
    seg0 = drafted_solid(polygon(p, float(w0), float(l0)) * MM, float(depth0) * MM, p.draft)
    seg0 = seg0.translate((-l0 * MM, 0.0, 0.0))
    plate_length = options.mount_length_ratio * design.width[0]
    back = -(l0 + plate_length) * MM
    plate = _box((back, -0.5 * w0 * MM, -0.5 * depth0 * MM),
                 (-l0 * MM, 0.5 * w0 * MM, 0.5 * depth0 * MM))
    block = manifold3d.Manifold.batch_hull([seg0, plate])
    block -= _joint_cut(hinge(design, 0, options), 0.0, options, _span(design))
    hole = np.array([-design.cable_half_gap[0], design.cable_offset[0]]) * MM
    block -= _bore(hole, hole - np.array([1.0, 0.0]), -back, options) \
        + _exit_cone(hole, 0.0, design, options)
    for y in (-0.15 * w0, 0.15 * w0):
        x = back + 0.5 * plate_length * MM
        block -= _cone((x, y * MM, -depth0 * MM), (x, y * MM, depth0 * MM),
                       0.5 * options.screw_diameter * MM, 0.5 * options.screw_diameter * MM,
                       options.circle_segments)
    return block


def joint_positions(design: Design) -> np.ndarray:
    """x of every joint in the straight pose (m): joint 1 at 0."""
    return np.concatenate([[0.0], np.cumsum(design.length)[:-1]])


def body(design: Design, options: PrintOptions = PrintOptions()) -> manifold3d.Manifold:
    """The one-piece body as printed, straight pose, base frame in mm."""
    xs = joint_positions(design) * MM
    parts = [mount(design, options)]
    parts += [segment_part(design, i, options).translate((float(xs[i]), 0.0, 0.0))
              for i in range(design.n)]
    parts += [layer(design, j, options).translate((float(xs[j]), 0.0, 0.0))
              for j in range(design.n)]
    return manifold3d.Manifold.batch_boolean(parts, manifold3d.OpType.Add)


def to_trimesh(solid: manifold3d.Manifold) -> trimesh.Trimesh:
    """Manifold -> trimesh (double precision vertices)."""
    mesh = solid.to_mesh64()
    return trimesh.Trimesh(vertices=np.asarray(mesh.vert_properties)[:, :3],
                           faces=np.asarray(mesh.tri_verts), process=True)


def part_meshes(design: Design, options: PrintOptions = PrintOptions()
                ) -> dict[str, trimesh.Trimesh]:
    """file stem -> mesh: 'body', 'mount' and 'segment_01'... (segment frames), in mm."""
    meshes = {'body': to_trimesh(body(design, options)),
              'mount': to_trimesh(mount(design, options))}
    for i in range(design.n):
        meshes[f'segment_{i + 1:02d}'] = to_trimesh(segment_part(design, i, options))
    for name, mesh in meshes.items():
        if not (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0):
            raise RuntimeError(f'{name}: the boolean result is not a closed outward mesh')
    return meshes


def write_stl(path: Path, mesh: trimesh.Trimesh) -> Path:
    """One mesh as binary STL at path, written whole."""
    return write_atomic(path, lambda tmp: tmp.write_bytes(mesh.export(file_type='stl')))


def export_stl(design: Design, directory: str | Path, options: PrintOptions = PrintOptions()
               ) -> list[Path]:
    """Write every part as binary STL (mm) into directory; meshes are built first, so a
    failure leaves no file behind."""
    directory = Path(directory)
    meshes = part_meshes(design, options)
    directory.mkdir(parents=True, exist_ok=True)
    return [write_stl(directory / f'{name}.stl', mesh) for name, mesh in meshes.items()]
