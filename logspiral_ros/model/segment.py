"""One segment's shape: its outline in the segment frame and its mass properties.

The segment frame has its origin at the segment's proximal joint, x along the body axis
towards the next joint, y towards the curl side, z out of the plane.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from logspiral_ros.model.design import Design, DesignParams


def polygon(p: 'DesignParams', width: float, length: float) -> np.ndarray:
    """Mid-plane outline of a segment (6 vertices, counter-clockwise, convex)."""
    s = p.scale
    t = width * (1 - s) / (2 * length)          # tan(phi/2): the cone's side slope
    tc = math.tan(p.dtheta / 2)                 # curl-side face tilt
    tb = math.tan(p.back_gap / 2)               # back-side face tilt
    yp = 0.5 * width / (1 + tc * t)             # curl face meets the curl edge (proximal)
    yd = 0.5 * s * width / (1 - tc * t)         # ... (distal)
    bp = 0.5 * width / (1 + tb * t)
    bd = 0.5 * s * width / (1 - tb * t)
    return np.array([
        [tb * bp, -bp],
        [length - tb * bd, -bd],
        [length, 0.0],
        [length - tc * yd, yd],
        [tc * yp, yp],
        [0.0, 0.0],
    ])


def outline(design: 'Design', i: int) -> np.ndarray:
    """Outline of segment i (0-based) in its own frame."""
    return polygon(design.params, float(design.width[i]), float(design.length[i]))


def _offset_inward(poly: np.ndarray, delta: float) -> np.ndarray:
    """Convex CCW polygon with every edge moved inward by delta."""
    if delta == 0.0:
        return poly
    edges = np.roll(poly, -1, axis=0) - poly
    normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1)   # inward for CCW
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    offsets = np.einsum('ij,ij->i', normals, poly) + delta    # n . x = c on each edge
    out = []
    for k in range(len(poly)):
        j = k - 1
        mat = np.array([normals[j], normals[k]])
        out.append(np.linalg.solve(mat, [offsets[j], offsets[k]]))
    return np.array(out)


def _area_moments(poly: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """Area, first moments (Sx, Sy) and second moments (Ixx=int x^2, Iyy=int y^2, Ixy)."""
    x, y = poly[:, 0], poly[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = cross.sum() / 2
    sx = ((x + xn) * cross).sum() / 6
    sy = ((y + yn) * cross).sum() / 6
    ixx = ((x * x + x * xn + xn * xn) * cross).sum() / 12
    iyy = ((y * y + y * yn + yn * yn) * cross).sum() / 12
    ixy = ((x * yn + 2 * x * y + 2 * xn * yn + xn * y) * cross).sum() / 24
    return area, sx, sy, ixx, iyy, ixy


def mass_properties(p: 'DesignParams', i: int, width: float, length: float,
                    depth: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, COM and inertia about the COM of the drafted extrusion of segment i.

    The side walls lean inwards by the draft angle on both sides of the mid-plane, so the
    cross-section at height z is the outline offset inwards by |z| tan(draft).
    Integrated over z with Gauss-Legendre (exact: the moments are polynomial in z).
    """
    base = polygon(p, width, length)
    nodes, weights = np.polynomial.legendre.leggauss(6)
    half = depth / 2
    m = sx = sy = ixx = iyy = ixy = szz = 0.0
    for node, weight in zip(nodes, weights):
        z = half * (node + 1) / 2                       # [0, depth/2]
        w = weight * half / 2 * 2 * p.density          # both halves of the extrusion
        a, ax, ay, axx, ayy, axy = _area_moments(_offset_inward(base, z * math.tan(p.draft)))
        m += w * a
        sx, sy = sx + w * ax, sy + w * ay
        ixx, iyy, ixy = ixx + w * axx, iyy + w * ayy, ixy + w * axy
        szz += w * a * z * z
    com = np.array([sx / m, sy / m, 0.0])
    origin = np.array([[iyy + szz, -ixy, 0.0], [-ixy, ixx + szz, 0.0], [0.0, 0.0, ixx + iyy]])
    shift = m * (np.dot(com, com) * np.eye(3) - np.outer(com, com))
    return m, com, origin - shift
