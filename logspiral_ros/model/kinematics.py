"""Forward kinematics of the planar chain, three independent ways, plus a vectorised form.

Every function returns the joint origins and the tip as an (N+1, 2) array in the base
frame (row i = joint i+1, last row = tip), metres.
"""
from __future__ import annotations

import functools
import math

import numpy as np
import pinocchio as pin

from logspiral_ros.model.design import Design
from logspiral_ros.model.urdf import generate_urdf

METHODS = ('geometric', 'dh', 'pinocchio')


def geometric_fk(design: Design, q: np.ndarray) -> np.ndarray:
    """The paper's eq. 2-3: P = sum_i l_i (cos, sin)(theta_1 + ... + theta_i)."""
    return batch_fk(design, np.asarray(q, dtype=float)[None, :])[0]


def batch_fk(design: Design, q: np.ndarray) -> np.ndarray:
    """Vectorised geometric FK: q of shape (M, N) -> points of shape (M, N+1, 2)."""
    angles = np.cumsum(q, axis=1)
    steps = np.stack([np.cos(angles), np.sin(angles)], axis=-1) * design.length[None, :, None]
    points = np.zeros((q.shape[0], design.n + 1, 2))
    np.cumsum(steps, axis=1, out=points[:, 1:])
    return points


def batch_tip(design: Design, q: np.ndarray) -> np.ndarray:
    """Tip positions only, (M, N) -> (M, 2), without materialising every joint."""
    angles = np.cumsum(q, axis=1)
    return np.stack([np.cos(angles) @ design.length, np.sin(angles) @ design.length], axis=-1)


def dh_table(design: Design, q: np.ndarray) -> list[tuple[float, float, float, float]]:
    """The paper's Table I as (alpha_{i-1}, a_{i-1}, d_i, theta_i), plus the tip row."""
    lengths = np.concatenate([[0.0], design.length])
    thetas = np.concatenate([np.asarray(q, dtype=float), [0.0]])
    return [(0.0, float(lengths[i]), 0.0, float(thetas[i])) for i in range(design.n + 1)]


def _dh_transform(alpha: float, a: float, d: float, theta: float) -> np.ndarray:
    """Modified (Craig) DH: Rot_x(alpha) Trans_x(a) Rot_z(theta) Trans_z(d) (eq. 4-6)."""
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array([
        [ct, -st, 0.0, a],
        [st * ca, ct * ca, -sa, -sa * d],
        [st * sa, ct * sa, ca, ca * d],
        [0.0, 0.0, 0.0, 1.0],
    ])


def dh_fk(design: Design, q: np.ndarray) -> np.ndarray:
    """Chained DH transforms; the tip row has theta = 0 and a = l_N."""
    transform = np.eye(4)
    points = []
    for row in dh_table(design, q):
        transform = transform @ _dh_transform(*row)
        points.append(transform[:2, 3].copy())
    return np.array(points)


@functools.lru_cache(maxsize=8)
def _pinocchio_model_cached(urdf_text: str, gravity: float) -> pin.Model:
    model = pin.buildModelFromXML(urdf_text)
    model.gravity.linear = np.array([0.0, -gravity, 0.0])
    return model


def pinocchio_model(design: Design) -> pin.Model:
    """Pinocchio model built from the generated URDF, gravity along -y."""
    return _pinocchio_model_cached(generate_urdf(design), design.params.gravity)


class PinocchioFK:
    """FK through Pinocchio's model/data; keeps the data between calls."""

    def __init__(self, design: Design) -> None:
        self.model = pinocchio_model(design)
        self.data = self.model.createData()
        self.joint_ids = [self.model.getJointId(name) for name in design.joint_names()]
        self.tip_id = self.model.getFrameId('tip')

    def __call__(self, q: np.ndarray) -> np.ndarray:
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        pin.updateFramePlacement(self.model, self.data, self.tip_id)
        joints = [self.data.oMi[j].translation[:2] for j in self.joint_ids]
        return np.array(joints + [self.data.oMf[self.tip_id].translation[:2]])


def fk(design: Design, q: np.ndarray, method: str = 'geometric') -> np.ndarray:
    """Dispatch by method name ('geometric', 'dh', 'pinocchio')."""
    if method == 'geometric':
        return geometric_fk(design, q)
    if method == 'dh':
        return dh_fk(design, q)
    if method == 'pinocchio':
        return PinocchioFK(design)(q)
    raise ValueError(f"method: must be one of {', '.join(METHODS)}, got {method!r}")


def segment_frames(design: Design, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Origin (N, 2) and absolute angle (N,) of every segment frame."""
    q = np.asarray(q, dtype=float)
    return geometric_fk(design, q)[:-1], np.cumsum(q)


def segment_outlines(design: Design, q: np.ndarray) -> list[np.ndarray]:
    """Every segment's outline polygon placed in the base frame."""
    from logspiral_ros.model.segment import outline
    origins, angles = segment_frames(design, q)
    out = []
    for i in range(design.n):
        c, s = np.cos(angles[i]), np.sin(angles[i])
        rot = np.array([[c, -s], [s, c]])
        out.append(outline(design, i) @ rot.T + origins[i])
    return out


def wrap_configuration(design: Design, diameter: float) -> np.ndarray:
    """Joints that wrap the body conformally around a circle of this diameter (m).

    Segment i's axis follows an arc of radius D/2 + w_i/2 concentric with the object (its
    inner face touches it), so joint i turns by l_i / (D/2 + w_i/2), capped at its curl stop.
    """
    if not (math.isfinite(diameter) and diameter > 0.0):
        raise ValueError(f'diameter: must be a finite number > 0 m, got {diameter!r}')
    return np.minimum(design.upper, design.length / (0.5 * diameter + 0.5 * design.width))
