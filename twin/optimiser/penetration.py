"""How deep the shoe's surface lies in the felt of the roller working it, from the mesh's own geometry.

The primary task places only the template's point on the felt pressed by the pressing depth
(force / compliance); the shoe's surface around it can bulge deeper (a vamp curved more
tightly than the pressed felt, a ridge across the roller). The contract allows the shoe to lie
at most 1 mm deeper than `depth_mm` anywhere (CONTRACT.md section 6).

The felt is the roller's unpressed cylinder: its centre and axis (`ToolContact.centre`,
`.axis`), radius and width. A point p of the shoe, carried into the base by T_base_shoe, lies

    depth(p) = radius - |v - (v . axis) axis|,   v = p - centre,   |v . axis| <= width / 2,

deep in it (outside the band it is not in the felt). The depth of the shoe is the largest
over its surface. `ShoeSurface` samples the mesh's triangles on a barycentric grid at most
`spacing_m` apart (the vertices among them); between samples the surface can lie deeper by
at most `sag_m` (the radial distance's curvature is 1 / distance: a triangle of edge h strays
h^2 / (2 g) from the linear interpolation of its corners, g the distance to the axis).
Only samples that can be deeper than `floor_m` are looked at: those within
sqrt((radius - floor)^2 + (width / 2)^2) of the centre, found with a KD-tree, a chunk of
neighbouring path points at once, and of those the vertices within (radius - floor) + the
longest edge of their faces of the chunk's mean axis segment, less how far the chunk's
segments stray from it.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Protocol

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["DEPTH_SLACK_M", "SAMPLE_SPACING_M", "Felt", "ShoeSurface", "felt_depths"]

DEPTH_SLACK_M = 0.001  # CONTRACT.md section 6: the shoe lies within 1 mm of the pressing depth in the tool
SAMPLE_SPACING_M = 0.0025  # [m] at most this between neighbouring samples of a triangle
_CHUNK = 24  # path points whose samples are selected together


class Felt(Protocol):
    """A felt roller's unpressed cylinder in the base [m] (`twin.optimiser.tasks.ToolContact`,
    `twin.contact_depth.ToolSurface`)."""

    @property
    def centre(self) -> np.ndarray: ...
    @property
    def axis(self) -> np.ndarray: ...
    @property
    def radius_m(self) -> float: ...
    @property
    def width_m(self) -> float: ...


def _grid(level: int) -> np.ndarray:
    """(K, 3) barycentric coordinates i/L, j/L, k/L with i + j + k = L (the corners among them)."""
    return np.array([(i, j, level - i - j) for i in range(level + 1) for j in range(level + 1 - i)],
                    dtype=float) / level


class ShoeSurface:
    """A shoe's surface (its frame, metres): its vertices and faces, each face sampled at most `spacing_m` apart."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, spacing_m: float = SAMPLE_SPACING_M) -> None:
        self.vertices = np.asarray(vertices, dtype=float)
        self.faces = np.asarray(faces, dtype=int)
        tri = self.vertices[self.faces]  # (F, 3, 3)
        self.edge_m = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)  # (F,) longest edge
        self.vertex_edge_m = np.zeros(len(self.vertices))  # (V,) the longest edge of the faces round each vertex
        for j in range(3):
            np.maximum.at(self.vertex_edge_m, self.faces[:, j], self.edge_m)
        levels = np.maximum(np.ceil(self.edge_m / spacing_m).astype(int), 1)
        k_max = (levels.max(initial=1) + 1) * (levels.max(initial=1) + 2) // 2
        self.samples = np.repeat(tri[:, :1], k_max, axis=1)  # (F, K, 3), padded with the first corner
        for level in np.unique(levels):
            grid = _grid(int(level))
            self.samples[levels == level, : len(grid)] = np.einsum("kj,fjc->fkc", grid, tri[levels == level])
        self.counts = (levels + 1) * (levels + 2) // 2  # (F,) a face's samples: the first `counts` of its row
        self.spacing_m = float(np.max(self.edge_m / levels)) if len(levels) else 0.0
        order = np.argsort(self.faces[:, 0], kind="stable")  # the faces by their first corner, for selection
        self._by_first = order
        self._first_start = np.searchsorted(self.faces[order, 0], np.arange(len(self.vertices) + 1))
        self.tree = cKDTree(self.vertices)
        self._col = np.full(len(self.vertices), -1)  # scratch: a vertex's column among the selected ones
        self._near = np.full(len(self.vertices), np.inf)  # scratch: its least distance to the felt's axis

    def faces_of(self, vertices: np.ndarray) -> np.ndarray:
        """The faces whose first corner is among `vertices` (so every face whose corners all are)."""
        lo, hi = self._first_start[vertices], self._first_start[vertices + 1]
        n = hi - lo
        if not n.sum():
            return np.zeros(0, dtype=int)
        run = np.repeat(lo - np.concatenate([[0], np.cumsum(n)[:-1]]), n) + np.arange(n.sum())
        return self._by_first[run]

    def sag_m(self, distance_m: float) -> float:
        """[m] how much deeper than its samples the surface can lie at `distance_m` from the felt's axis."""
        return self.spacing_m**2 / (6.0 * max(distance_m, 1e-6))


def _to_segment(p: np.ndarray, c: np.ndarray, axis: np.ndarray, half: float) -> tuple[np.ndarray, np.ndarray]:
    """(distance to the axis's segment |t| <= half, whether the point is in the band), both (k, M), of points
    p (M, 3) from segments of centres c (k, 3) and unit axes (k, 3) (by matrix products: (k, M, 3) einsums
    are several times slower)."""
    along = axis @ p.T - np.einsum("kc,kc->k", axis, c)[:, None]
    v2 = np.einsum("mc,mc->m", p, p)[None] - 2.0 * (c @ p.T) + np.einsum("kc,kc->k", c, c)[:, None]
    radial2 = np.maximum(v2 - along**2, 0.0)
    out = np.maximum(np.abs(along) - half, 0.0)
    return np.sqrt(radial2 + out**2), out == 0.0


def near_chunks(
    surface: ShoeSurface, centre: np.ndarray, axis: np.ndarray, T_base_shoe: np.ndarray, reach_m: float
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """A tool's centre and axis (base frame) in the shoe's frame at each finite pose (N, 4, 4), by chunks of
    neighbouring poses: (the poses' indices, the centres (k, 3), the axes (k, 3), the vertices within
    `reach_m` + the longest edge of any centre of the chunk)."""
    R, t = T_base_shoe[:, :3, :3], T_base_shoe[:, :3, 3]
    centres = np.einsum("nji,nj->ni", R, centre[None] - t)
    axes = np.einsum("nji,j->ni", R, axis)
    reach = reach_m + float(surface.edge_m.max(initial=0.0))
    ok = np.flatnonzero(np.isfinite(centres).all(axis=1) & np.isfinite(axes).all(axis=1))
    for start in range(0, len(ok), _CHUNK):
        k = ok[start:start + _CHUNK]
        c, a = centres[k], axes[k]
        mid = c.mean(axis=0)
        idx = surface.tree.query_ball_point(mid, reach + float(np.linalg.norm(c - mid, axis=1).max()))
        yield k, c, a, np.asarray(idx, dtype=int)


def felt_depths(surface: ShoeSurface, tool: Felt, T_base_shoe: np.ndarray, floor_m: float = 0.0) -> np.ndarray:
    """(N,) [m] how deep the shoe's samples lie in the roller's unpressed felt at each shoe pose (N, 4, 4).

    Exact (to the samples) where the depth is at least `floor_m`; below it the value is under
    `floor_m` (0 when no vertex is near). NaN where the pose is NaN (a point out of reach).
    Per chunk of path points: the vertices near the felt bound every face's depth from its
    corners (the distance to the axis's segment is convex with curvature 1 / distance, so a
    face of longest edge h lies at most h^2 / (2 g) deeper than its deepest corner, g the
    distance less h); only the faces that may beat the deepest corner are sampled.
    """
    T = np.asarray(T_base_shoe, dtype=float)
    out = np.full(len(T), np.nan)
    r, half = tool.radius_m, tool.width_m / 2.0
    reach = math.hypot(max(r - floor_m, 0.0), half)  # a face farther than this holds nothing deep enough
    keep = surface.vertex_edge_m + (max(r - floor_m, 0.0) + 1e-6)  # (V,)
    for k, c, a, idx in near_chunks(surface, tool.centre, tool.axis, T, reach):
        out[k] = 0.0
        if len(idx) == 0:
            continue
        # only a vertex within (radius - floor) + the longest edge of its faces of some pose's axis segment can be
        # deeper than the floor or the corner of a face that can (below): bounded from the chunk's mean segment,
        # which lies within `spread` of every pose's (the distance to a segment is 1-Lipschitz in its ends)
        mid, axis = c.mean(axis=0), a.mean(axis=0)
        axis /= np.linalg.norm(axis)
        spread = float(np.max(np.linalg.norm(c - mid, axis=1) + half * np.linalg.norm(a - axis, axis=1)))
        idx = idx[_to_segment(surface.vertices[idx], mid[None], axis[None], half)[0][0] - spread <= keep[idx]]
        if len(idx) == 0:
            continue
        dist, band = _to_segment(surface.vertices[idx], c, a, half)  # (k, M)
        best = np.maximum(np.max(np.where(band, r - dist, -np.inf), axis=1, initial=0.0), 0.0)
        near, col = surface._near, surface._col
        near[idx] = dist.min(axis=0)
        col[idx] = np.arange(len(idx))
        try:
            # a face holds a point deeper than the floor only if every corner is within (radius - floor) + its
            # longest edge of the axis's segment (the distance is 1-Lipschitz): for some point of the chunk
            faces = surface.faces_of(idx)
            faces = faces[(near[surface.faces[faces]] <= r - floor_m + surface.edge_m[faces, None]).all(axis=1)]
            corner = dist[:, col[surface.faces[faces]]].min(axis=2)  # (k, F') the corner nearest the axis
        finally:
            near[idx] = np.inf
            col[idx] = -1
        h = surface.edge_m[faces][None]
        bound = r - corner + h**2 / (6.0 * np.maximum(corner - h, 1e-3))
        pi, fi = np.nonzero(bound >= np.maximum(best, floor_m)[:, None])
        if len(pi):
            f = faces[fi]
            pts = surface.samples[f, : int(surface.counts[f].max())] - c[pi][:, None]  # (P, K, 3)
            along = np.einsum("pkc,pc->pk", pts, a[pi])
            radial2 = np.einsum("pkc,pkc->pk", pts, pts) - along**2
            deep = np.where(np.abs(along) <= half, r - np.sqrt(np.maximum(radial2, 0.0)), -np.inf).max(axis=1)
            np.maximum.at(best, pi, deep)
        out[k] = best
    return out
