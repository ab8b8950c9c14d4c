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

__all__ = ["DepthTerm", "DepthState"]

MARGIN_M = 0.0004  # [m] the term acts beyond the pressing depth + this (the check allows 1 mm)
SPONGE_MARGIN_M = 0.0002  # [m] the same on the sponge: its deepest point may lie on the face's rim, between vertices
SCALE_M = 0.001  # [m] a residual of one scale weighs like one unit of the other criteria
_FRONT_SLACK_M = 0.0001  # [m] vertices this little behind the plane that bounds the candidates are kept


@dataclass(frozen=True)
class DepthState:
    rho: np.ndarray  # (N,) scaled residuals, 0 where the shoe lies no deeper than allowed
    point: np.ndarray  # (N, 3) the deepest candidate in the base frame
    radial: np.ndarray  # (N, 3) unit: the direction that makes it shallower (from the felt's axis; the face's normal)


class DepthTerm:
    """The tool-depth criterion of one pressing path (a felt or the sponge); vertices in the shoe's frame."""

    def __init__(self, task: PathTask, vertices: np.ndarray, tree: cKDTree | None = None,
                 points: np.ndarray | None = None) -> None:
        """`points`, the path's points the term is evaluated on (None: all; the final check sees every one)."""
        tool = task.tool
        self.points = np.arange(len(task)) if points is None else np.asarray(points, dtype=int)
        self.sponge = tool.kind == "sponge"
        self.radius, self.half = tool.radius_m, tool.width_m / 2.0
        self.allowed = tool.depth_m + (SPONGE_MARGIN_M if self.sponge else MARGIN_M)
        self.vertices = np.asarray(vertices, dtype=float)
        tree = tree if tree is not None else cKDTree(self.vertices)
        if self.sponge:  # anywhere on the face, wherever the contact lies on it
            reach = 2.0 * self.radius + 0.01
        else:  # a vertex deeper than the allowance lies within the chord the felt cuts there, across its width
            depth = self.allowed + 0.01
            reach = float(np.hypot(self.half + 0.01, np.sqrt(max(2.0 * self.radius * depth, 0.0)) + 0.01))
        pairs = tree.sparse_distance_matrix(cKDTree(task.points[self.points]), reach, output_type="ndarray")
        flat, row = pairs["i"].astype(int), pairs["j"].astype(int)
        keep = self._in_front(task, self.points, row, flat, pairs["v"])
        flat, row = flat[keep], row[keep]
        order = np.lexsort((flat, row))  # by path point, then vertex (as query_ball_point sorts)
        flat, row = flat[order], row[order]
        counts = np.bincount(row, minlength=len(self.points))
        k = max(int(counts.max(initial=0)), 1)
        col = np.arange(len(flat)) - np.repeat(np.cumsum(counts) - counts, counts)  # place within its row
        self.index = np.zeros((len(self.points), k), dtype=int)
        self.valid = np.zeros((len(self.points), k), dtype=bool)
        self.index[row, col] = flat
        self.valid[row, col] = True
        self._p = self.vertices[self.index]  # (P, K, 3) the candidates, shoe frame
        self._p2 = np.einsum("pkc,pkc->pk", self._p, self._p)

    def _in_front(self, task: PathTask, at_points: np.ndarray, row: np.ndarray, idx: np.ndarray,
                  distance: np.ndarray) -> np.ndarray:
        """(M,) whether vertex idx[m] (`distance[m]` from it) can lie deeper in the tool than allowed at path point
        at_points[row[m]].

        Both the felt's axis and the sponge's face lie beyond the target along the tool's z, which
        keeps within the step's tolerance of the template's direction n: a vertex lies deeper than
        the pressing depth only if it stands out of the target's plane across that z, which needs
        h cos(tol) + rho sin(tol) > 0 (h its height along n, rho its distance off n). The others
        can never become the deepest candidate, at any pose the optimiser may take.
        """
        # rel = vertex - point, by matrix products over the few path points (gathers of (M, 3) rows are slow)
        P, N, V = task.points[at_points], task.normals[at_points], self.vertices
        h = (V @ N.T)[idx, row] - np.einsum("pc,pc->p", P, N)[row]
        rho = np.sqrt(np.maximum(distance**2 - h**2, 0.0))
        tol = min(float(task.tolerance_rad), np.pi / 2)
        return h * np.cos(tol) + rho * np.sin(tol) > -_FRONT_SLACK_M

    def measure(self, task: PathTask, T_base_shoe: np.ndarray) -> DepthState:
        """The residuals and the deepest candidates at the shoe's poses (N, 4, 4); 0 off `points`."""
        tool = task.tool
        n = len(T_base_shoe)
        T = T_base_shoe[self.points]
        R, t = T[:, :3, :3], T[:, :3, 3]
        if self.sponge:  # the face's centre and normal in the shoe's frame, a point a pose
            c, a = tool.T_base_contact[:3, 3], tool.T_base_contact[:3, 2]
        else:
            c, a = tool.centre, tool.axis
        c_s = np.einsum("nji,nj->ni", R, c[None] - t)
        a_s = np.einsum("nji,j->ni", R, a)
        # v = p - c_s (shoe frame) by batched matrix products: its length along a_s and its square
        along = (self._p @ a_s[:, :, None])[:, :, 0] - np.einsum("pc,pc->p", c_s, a_s)[:, None]
        v2 = self._p2 - 2.0 * (self._p @ c_s[:, :, None])[:, :, 0] + np.einsum("pc,pc->p", c_s, c_s)[:, None]
        off2 = np.maximum(v2 - along**2, 0.0)
        if self.sponge:
            depth = np.where(self.valid & (off2 <= self.radius**2), -along, -np.inf)
        else:
            depth = np.where(self.valid & (np.abs(along) <= self.half), self.radius - np.sqrt(off2), -np.inf)
        j = np.argmax(depth, axis=1)
        rows = np.arange(len(j))
        d = depth[rows, j]
        rho = np.zeros(n)
        rho[self.points] = np.maximum(np.nan_to_num(d, nan=0.0, neginf=0.0) - self.allowed, 0.0) / SCALE_M
        p_s = self.vertices[self.index[rows, j]]
        point = np.zeros((n, 3))
        point[self.points] = np.einsum("nij,nj->ni", R, p_s) + t
        radial = np.zeros((n, 3))
        if self.sponge:
            radial[self.points] = a  # deeper is against the face's normal
        else:
            w = point[self.points] - c
            w -= (w @ a)[:, None] * a
            radial[self.points] = w / np.maximum(np.linalg.norm(w, axis=1), 1e-9)[:, None]
        return DepthState(rho, point, radial)

    @staticmethod
    def rows(state: DepthState, twists: np.ndarray, p_flange: np.ndarray) -> np.ndarray:
        """(N, r) d rho / d s of the free parameters, from their flange twists (N, 6, r) in the base."""
        lever = state.point - p_flange  # (N, 3)
        vel = twists[:, :3, :] + np.cross(twists[:, 3:, :].transpose(0, 2, 1), lever[:, None, :]).transpose(0, 2, 1)
        return -np.einsum("nc,ncr->nr", state.radial, vel) / SCALE_M
