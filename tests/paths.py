"""Test helpers for projected paths."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from twin.paths import ProjectedPath


def resampled(path: ProjectedPath, n: int) -> ProjectedPath:
    """The path with n points evenly along its length (as `bench/optimise.py --dense` has it), normals
    interpolated and renormalised."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path.points, axis=0), axis=1))])
    t = np.linspace(0.0, s[-1], n)
    p = np.column_stack([np.interp(t, s, path.points[:, k]) for k in range(3)])
    nn = np.column_stack([np.interp(t, s, path.normals[:, k]) for k in range(3)])
    nn /= np.linalg.norm(nn, axis=1)[:, None]
    return replace(path, points=p, normals=nn, spacing=float(s[-1]) / (n - 1))
