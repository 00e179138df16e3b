"""A picture of an exported mesh (matplotlib, no OpenGL): `model render`."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh


def render_mesh(mesh: trimesh.Trimesh, path: str | Path, title: str) -> Path:
    """Shaded isometric view of the mesh (mm) plus its top view, written as PNG."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    light = np.array([0.3, 0.5, 1.0]) / np.linalg.norm([0.3, 0.5, 1.0])
    shade = 0.35 + 0.65 * np.clip(mesh.face_normals @ light, 0.0, 1.0)
    colors = np.column_stack([0.15 * shade, 0.55 * shade, 0.85 * shade, np.ones_like(shade)])
    fig = plt.figure(figsize=(12, 7.5))
    ax = fig.add_subplot(2, 1, 1, projection='3d')
    ax.add_collection3d(Poly3DCollection(mesh.triangles, facecolors=colors, linewidths=0))
    low, high = mesh.bounds
    ax.set(xlim=(low[0], high[0]), ylim=(low[1], high[1]), zlim=(low[2], high[2]),
           xlabel='x (mm)', ylabel='y (mm)', zlabel='z (mm)')
    ax.set_box_aspect(high - low, zoom=1.25)
    ax.view_init(elev=35, azim=-60)
    ax.set_zticks([round(low[2]), 0, round(high[2])])
    ax.set_title(title)
    top = fig.add_subplot(2, 1, 2)
    lines = trimesh.intersections.mesh_plane(mesh, plane_normal=[0, 0, 1], plane_origin=[0, 0, 0])
    for line in lines:
        top.plot(line[:, 0], line[:, 1], color='navy', lw=0.6)
    top.set(aspect='equal', xlabel='x (mm)', ylabel='y (mm)',
            title='mid-plane section z = 0: hinges, reliefs, cable bores')
    top.grid(True, alpha=0.3)
    path = Path(path)
    fig.savefig(path, dpi=110, bbox_inches='tight')
    plt.close(fig)
    return path
