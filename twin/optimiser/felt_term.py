"""The tool's depth as a secondary criterion: the shoe nowhere deeper in a roller or the sponge than pressed.

The primary task puts only the template's point on the pressed felt; around it the shoe's
surface may bulge deeper (a quarter's side below the collar, a ridge across the roller). The
final check (`twin.optimiser.penetration.felt_depths`, every sample of the mesh) refuses a
path where the shoe lies more than 1 mm deeper than the pressing depth. This term lets the
optimiser see it coming, like the obstacle term of eq. 4: with the tilts of the step's
tolerance and the contact's place along the felt free, the deepest point of the shoe's
surface at each path point is pushed back to the pressing depth + `margin_m`.

For point i the candidates are the mesh's vertices near the target (in the shoe's frame, so
they are found once a path); at a pose, the deepest candidate p lies

    d = r - |v - (v . a) a|,   v = p - c,   |v . a| <= w / 2

deep in the felt (centre c, axis a, radius r, width w); moving the shoe by a parameter s_j
moves p by v_j + omega_j x (p - p_flange) (the flange's twist of that parameter,
`PathTask.twists`), so dd/ds_j = -u . (v_j + omega_j x (p - p_flange)), u the unit vector
from the axis to p. The residual is max(d - depth - margin, 0) / scale.

The sponge is a flat disc of foam (face centre c at the tool's nominal contact, outward
normal a, radius r): p lies d = -(p - c) . a deep where its distance from the disc's axis is
at most r, and dd/ds_j = -a . (v_j + omega_j x (p - p_flange)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from twin.optimiser.tasks import PathTask

__all__ = ["FeltTerm", "FeltState"]

MARGIN_M = 0.0004  # [m] the term acts beyond the pressing depth + this (the check allows 1 mm)
SCALE_M = 0.001  # [m] a residual of one scale weighs like one unit of the other criteria


@dataclass(frozen=True)
class FeltState:
    rho: np.ndarray  # (N,) scaled residuals, 0 where the shoe lies no deeper than allowed
    point: np.ndarray  # (N, 3) the deepest candidate in the base frame
    radial: np.ndarray  # (N, 3) unit: the direction that makes it shallower (from the felt's axis; the face's normal)


class FeltTerm:
    """The felt-depth criterion of one roller path on one shoe surface (vertices in the shoe's frame)."""

    def __init__(self, task: PathTask, vertices: np.ndarray, tree: cKDTree | None = None) -> None:
        tool = task.tool
        self.sponge = tool.kind == "sponge"
        self.radius, self.half = tool.radius_m, tool.width_m / 2.0
        self.allowed = tool.depth_m + MARGIN_M
        self.vertices = np.asarray(vertices, dtype=float)
        tree = tree if tree is not None else cKDTree(self.vertices)
        if self.sponge:  # anywhere on the face, wherever the contact lies on it
            reach = 2.0 * self.radius + 0.01
        else:  # a vertex deeper than the allowance lies within the chord the felt cuts there, across its width
            depth = self.allowed + 0.01
            reach = float(np.hypot(self.half + 0.01, np.sqrt(max(2.0 * self.radius * depth, 0.0)) + 0.01))
        near = tree.query_ball_point(task.points, reach)
        k = max((len(x) for x in near), default=0)
        self.index = np.zeros((len(task), max(k, 1)), dtype=int)
        self.valid = np.zeros((len(task), max(k, 1)), dtype=bool)
        for i, x in enumerate(near):
            self.index[i, : len(x)] = x
            self.valid[i, : len(x)] = True

    def measure(self, task: PathTask, T_base_shoe: np.ndarray) -> FeltState:
        """The residuals and the deepest candidates at the shoe's poses (N, 4, 4)."""
        tool = task.tool
        R, t = T_base_shoe[:, :3, :3], T_base_shoe[:, :3, 3]
        pts = np.einsum("nij,nkj->nki", R, self.vertices[self.index]) + t[:, None]  # (N, K, 3) base frame
        if self.sponge:
            face, normal = tool.T_base_contact[:3, 3], tool.T_base_contact[:3, 2]
            v = pts - face
            along = v @ normal
            lateral = np.linalg.norm(v - along[..., None] * normal, axis=2)
            depth = np.where(self.valid & (lateral <= self.radius), -along, -np.inf)
        else:
            v = pts - tool.centre
            along = v @ tool.axis
            radial = v - along[..., None] * tool.axis
            dist = np.linalg.norm(radial, axis=2)
            depth = np.where(self.valid & (np.abs(along) <= self.half), self.radius - dist, -np.inf)
        j = np.argmax(depth, axis=1)
        rows = np.arange(len(j))
        d = depth[rows, j]
        rho = np.maximum(np.nan_to_num(d, nan=0.0, neginf=0.0) - self.allowed, 0.0) / SCALE_M
        if self.sponge:
            u = np.tile(tool.T_base_contact[:3, 2], (len(j), 1))  # deeper is against the face's normal
        else:
            u = radial[rows, j] / np.maximum(dist[rows, j], 1e-9)[:, None]
        return FeltState(rho, pts[rows, j], u)

    @staticmethod
    def rows(state: FeltState, twists: np.ndarray, p_flange: np.ndarray) -> np.ndarray:
        """(N, r) d rho / d s of the free parameters, from their flange twists (N, 6, r) in the base."""
        lever = state.point - p_flange  # (N, 3)
        vel = twists[:, :3, :] + np.cross(twists[:, 3:, :].transpose(0, 2, 1), lever[:, None, :]).transpose(0, 2, 1)
        return -np.einsum("nc,ncr->nr", state.radial, vel) / SCALE_M
