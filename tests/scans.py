"""Scan-like test meshes made on the spot: a shoe type's last, reshaped a little, noisy, in a scanner's frame."""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

__all__ = ["rigid", "scan_of"]


def rigid(seed: int, reach_m: float = 0.5) -> np.ndarray:
    """A random rigid transform (4, 4): any rotation, a translation up to `reach_m` on each axis."""
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = rng.uniform(-reach_m, reach_m, 3)
    return T


def scan_of(last: trimesh.Trimesh, seed: int, bumps_mm: float = 1.5, noise_mm: float = 0.2,
            open_top: bool = False, frame: np.ndarray | None = None) -> trimesh.Trimesh:
    """`last` as a scanner would give a shoe made on it: the surface moved along its normals by
    smooth bumps (`bumps_mm` at most: the upper's leather, creases) and noise, the flat opening
    cut away with `open_top`, then put in the scanner's frame (`frame`, default `rigid(seed)`)."""
    rng = np.random.default_rng(seed)
    v = np.array(last.vertices, dtype=float)
    k = rng.uniform(20.0, 60.0, (3, 3))  # wave numbers [1/m]
    phase = rng.uniform(0.0, 2 * np.pi, 3)
    waves = sum(np.sin(v @ k[i] + phase[i]) for i in range(3)) / 3.0
    offset = (0.5 + 0.5 * waves) * bumps_mm / 1000.0 + rng.normal(0.0, noise_mm / 1000.0, len(v))
    v += np.asarray(last.vertex_normals) * offset[:, None]
    faces = np.array(last.faces)
    if open_top:
        tri = np.asarray(last.vertices)[faces]
        cap = np.abs(tri[:, :, 2]).max(axis=1) < 1e-6
        faces = faces[~cap]
    mesh = trimesh.Trimesh(v, faces, process=False)
    mesh.remove_unreferenced_vertices()
    mesh.apply_transform(rigid(seed) if frame is None else frame)
    return mesh
