"""Design studies of the paper's results section: workspace vs taper, middle-layer thickness.

Workspace: the reachable tip set is swept joint by joint from the tip (every joint's range
sampled finely enough that no point moves more than half a grid cell, vectorised), and its
area counted in cells of 1/150 of the chain length (converged to 0.1 % against 1/400);
random configurations through the vectorised FK are drawn on the plot and must fall
inside the swept set (the tests check that). Changing the taper angle uses
``design.with_taper``: dtheta, the base width, the depth, the segment count and every ratio
are held fixed and the scale follows from b (so lengths, masses, stiffness are re-derived).

Middle layer: for each thickness (percent of the local width) the tension that holds the
full curl (quasi-static solver) and its motor torque against the GM6020's continuous
torque; and whether neighbouring segments collide before the commanded curl reaches them:
with the curl side facing down (gravity along +y, the worst mounting) and the cable slack,
a too-thin layer cannot carry the outboard segments, which fold until their curl-side
faces touch (joint on its curl stop with a contact torque).
"""
from __future__ import annotations

import dataclasses
import math
import sys
import time
from typing import Callable, Iterable, TextIO

import numpy as np

from logspiral_ros.model.design import Design, DesignParams, derive, with_taper
from logspiral_ros.model.kinematics import batch_tip
from logspiral_ros.model.motor import GM6020, MotorSpec
from logspiral_ros.model.statics import QuasiStatic


class Progress:
    """A text progress bar on stderr that appears only once a task has run for `delay` s."""

    def __init__(self, total: int, label: str, stream: TextIO | None = None,
                 delay: float = 1.0, width: int = 30) -> None:
        self.total, self.label, self.delay, self.width = max(total, 1), label, delay, width
        self.stream = stream if stream is not None else sys.stderr
        self.start = time.monotonic()
        self.shown = False

    def update(self, done: int) -> None:
        if time.monotonic() - self.start < self.delay and not self.shown:
            return
        self.shown = True
        filled = round(self.width * done / self.total)
        self.stream.write(f'\r{self.label} [{"#" * filled}{"." * (self.width - filled)}] '
                          f'{100 * done // self.total:3d}%')
        self.stream.flush()

    def close(self) -> None:
        if self.shown:
            self.stream.write('\n')
            self.stream.flush()


# --- workspace -------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Workspace:
    taper_deg: float
    scale: float
    total_length: float        # m
    area: float                # m^2, reachable tip area
    tips: np.ndarray           # (M, 2) a subsample of the tip points, for plotting
    grid: np.ndarray           # reachable cells (rows = y, columns = x)
    extent: tuple[float, float, float, float]   # x0, x1, y0, y1 of the grid (m)
    cell: float                # m


def sample_joint_angles(design: Design, count: int, rng: np.random.Generator) -> np.ndarray:
    """A quarter uniform inside the limits (interior); the rest with every joint on a stop
    but one, uniform: a planar chain with two joints off their stops can move its tip in
    every direction, so the workspace boundary consists of such configurations (and
    singular, straight ones, which are among them)."""
    lo, hi = design.lower, design.upper
    interior = count // 4
    unit = np.empty((count, design.n))
    unit[:interior] = rng.uniform(size=(interior, design.n))
    unit[interior:] = rng.integers(0, 2, size=(count - interior, design.n))
    free = rng.integers(0, design.n, size=count - interior)
    unit[interior + np.arange(count - interior), free] = rng.uniform(size=count - interior)
    return lo + unit * (hi - lo)


def _one_per_cell(points: np.ndarray, cell: float, span: float) -> np.ndarray:
    """Keep one (exact) point per grid cell: the set stays a subset of the true workspace,
    so quantisation cannot grow it from stage to stage."""
    half = int(math.ceil(span / cell)) + 1
    size = 2 * half
    ij = np.floor(points / cell).astype(np.int64) + half    # cells aligned with cell_mask
    keep = np.full(size * size, -1, dtype=np.int64)
    keep[ij[:, 1] * size + ij[:, 0]] = np.arange(len(points))
    return points[keep[keep >= 0]]


def reachable_points(design: Design, cell: float,
                     tick: Callable[[], None] | None = None) -> np.ndarray:
    """Tip positions reachable inside the joint limits, one per cell of size `cell`.

    Swept from the tip: S_N = {tip in segment N's frame}; S_{k-1} = {l_{k-1} e_x + R(q_k) p}
    over p in S_k and q_k in [lower, upper] (angle step so no point moves more than half a
    cell); the base frame set is R(q_1) S_1. Vectorised over points and angles.
    """
    span = 1.01 * design.total_length
    points = np.array([[design.length[-1], 0.0]])
    for k in range(design.n - 1, -1, -1):
        radius = float(np.max(np.linalg.norm(points, axis=1)))
        steps = max(2, math.ceil((design.upper[k] - design.lower[k]) * radius / (0.5 * cell)) + 1)
        angles = np.linspace(design.lower[k], design.upper[k], steps)[:, None]
        c, s = np.cos(angles), np.sin(angles)
        swept = np.stack([c * points[:, 0] - s * points[:, 1],
                          s * points[:, 0] + c * points[:, 1]], axis=-1).reshape(-1, 2)
        if k > 0:
            swept[:, 0] += design.length[k - 1]
        points = _one_per_cell(swept, cell, span)
        if tick is not None:
            tick()
    return points


def cell_mask(points: np.ndarray, cell: float, extent: tuple[float, float, float, float]
              ) -> np.ndarray:
    x0, x1, y0, y1 = extent
    shape = (int(round((y1 - y0) / cell)), int(round((x1 - x0) / cell)))
    grid = np.zeros(shape, dtype=bool)
    grid[((points[:, 1] - y0) / cell).astype(int), ((points[:, 0] - x0) / cell).astype(int)] = 1
    return grid


def workspace(design: Design, taper_deg: float, resolution: int = 150, samples: int = 20_000,
              seed: int = 0, tick: Callable[[], None] | None = None) -> Workspace:
    """Reachable tip area (cells of total_length/resolution hit by reachable points) and a
    random sample of configurations through the vectorised FK for the plot."""
    cell = design.total_length / resolution
    points = reachable_points(design, cell, tick)
    tips = batch_tip(design, sample_joint_angles(design, samples, np.random.default_rng(seed)))
    low = np.floor(np.minimum(points.min(axis=0), tips.min(axis=0)) / cell) * cell - cell
    high = np.ceil(np.maximum(points.max(axis=0), tips.max(axis=0)) / cell) * cell + cell
    extent = (low[0], high[0], low[1], high[1])
    return Workspace(taper_deg=taper_deg, scale=design.params.scale,
                     total_length=design.total_length, area=len(points) * cell * cell,
                     tips=tips, grid=cell_mask(points, cell, extent), extent=extent, cell=cell)


def workspace_study(params: DesignParams, tapers_deg: Iterable[float], resolution: int = 150,
                    stream: TextIO | None = None) -> list[Workspace]:
    tapers = list(tapers_deg)
    progress = Progress(params.n_segments * len(tapers), 'workspace', stream)
    done = [0]

    def tick() -> None:
        done[0] += 1
        progress.update(done[0])
    try:
        return [workspace(derive(with_taper(params, math.radians(phi))), phi, resolution,
                          tick=tick) for phi in tapers]
    finally:
        progress.close()


def plot_workspaces(results: list[Workspace], path: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 4.2), squeeze=False)
    for ax, res in zip(axes[0], results):
        ax.imshow(res.grid, origin='lower', extent=[v * 1e3 for v in res.extent],
                  cmap='Blues', alpha=0.6)
        ax.plot(res.tips[:, 0] * 1e3, res.tips[:, 1] * 1e3, ',', color='navy', alpha=0.3)
        ax.set(aspect='equal', xlabel='x (mm)', ylabel='y (mm)',
               title=f'taper {res.taper_deg:g} deg: {res.area * 1e4:.1f} cm$^2$')
    fig.suptitle('Reachable tip area vs taper angle (dtheta, base width, depth fixed)')
    fig.savefig(path, dpi=110, bbox_inches='tight')
    plt.close(fig)


# --- middle layer ----------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class LayerResult:
    thickness_pct: float
    full_curl_tension: float      # N, least tension holding every joint on its curl stop
    motor_torque: float           # N m at the drum for that tension
    within_motor_limit: bool      # <= the GM6020's continuous torque
    folded_joints: list[int]      # 1-based joints whose faces touch under self-weight
    max_sag_deg: float            # largest joint angle under self-weight, curl side down
    collides: bool


def layer_case(params: DesignParams, pct: float, motor: MotorSpec = GM6020) -> LayerResult:
    design = derive(params.replace(middle_layer_ratio=pct / 100.0))
    tension = QuasiStatic(design).full_curl_tension
    torque = tension * params.pulley_radius
    hanging = QuasiStatic(design, gravity=(0.0, params.gravity)).solve_tension(0.0)
    # faces touch: on the curl stop and pressed there (contact torque < 0)
    touching = (hanging.q >= design.upper - 1e-9) & (hanging.contact < 0.0)
    folded = [int(i) + 1 for i in np.flatnonzero(touching)]
    return LayerResult(thickness_pct=pct, full_curl_tension=tension, motor_torque=torque,
                       within_motor_limit=torque <= motor.continuous_torque,
                       folded_joints=folded, max_sag_deg=math.degrees(hanging.q.max()),
                       collides=bool(folded))


def layer_study(params: DesignParams, thickness_pct: Iterable[float],
                stream: TextIO | None = None) -> list[LayerResult]:
    values = list(thickness_pct)
    progress = Progress(len(values), 'layer', stream)
    out = []
    try:
        for k, pct in enumerate(values):
            out.append(layer_case(params, pct))
            progress.update(k + 1)
    finally:
        progress.close()
    return out
