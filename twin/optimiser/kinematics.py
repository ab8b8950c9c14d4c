"""Batched kinematics of the robot for the optimiser's inner loop (numpy, many joint vectors at once).

The same chain as the pinocchio model that `twin.robot.Robot` builds from `RobotSpec`
(joint origins in the previous joint frame, revolute axes, tool0 on link 6): forward
kinematics of every joint frame, the flange Jacobian (base frame, LOCAL_WORLD_ALIGNED,
rows v then omega, the same as `Robot.jacobian`), analytic OPW inverse kinematics on one
branch, and Yoshikawa's manipulability (paper eq. 7) in closed form with its gradient.

For a robot with an ortho-parallel base and a spherical wrist the Jacobian at the wrist
centre is block triangular, so

    |det J| = c2 k |sin(t3 + psi3)| |a1 + c2 sin t2 + k sin(t2 + t3 + psi3)| |sin t5|

(OPW angles t, `k = hypot(a2, c3)`, `psi3 = atan2(a2, c3)`): the elbow, the wrist
centre's distance from axis 1, and the wrist. `tests/test_optimiser_kinematics.py`
checks all of this against pinocchio and finite differences.
"""

from __future__ import annotations

import numpy as np

from twin import opw
from twin.robot import Robot

__all__ = ["BatchKinematics", "ChainFrames"]

_TWO_PI = 2.0 * np.pi


def _rodrigues(axis: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations about a fixed unit axis by angles q (N,)."""
    k = np.flatnonzero(np.abs(axis) > 1e-12)
    if len(k) == 1:  # a coordinate axis (every joint of the IRB 2400): the closed form
        a = int(k[0])
        s, c = np.sin(q) * np.sign(axis[a]), np.cos(q)
        i, j = [(1, 2), (2, 0), (0, 1)][a]
        R = np.zeros((len(q), 3, 3))
        R[:, a, a] = 1.0
        R[:, i, i] = R[:, j, j] = c
        R[:, i, j], R[:, j, i] = -s, s
        return R
    x, y, z = axis
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    K2 = K @ K
    s, c = np.sin(q), np.cos(q)
    return np.eye(3)[None] + s[:, None, None] * K[None] + (1.0 - c)[:, None, None] * K2[None]


def _times(cols: list[np.ndarray], v: np.ndarray) -> np.ndarray:
    """(N, 3) R v for rotations given by their columns (three (N, 3) arrays) and a constant vector v (3,); the
    zero components of v skipped (joint origins and axes mostly lie along one axis)."""
    out = None
    for k in range(3):
        if v[k] != 0.0:
            term = cols[k] * v[k]
            out = term if out is None else out + term
    return np.zeros_like(cols[0]) if out is None else out


class ChainFrames:
    """Joint frames of N joint vectors: `R` (N, 7, 3, 3) and `p` (N, 7, 3), index 0 the base.

    Index j (1..6) is link j's frame (its joint's frame after the joint turned); `axes`
    (N, 6, 3) the joint axes and `origins` (N, 6, 3) the joint origins in the base;
    `T_flange` (N, 4, 4) is tool0.
    """

    __slots__ = ("R", "p", "axes", "origins", "T_flange")

    def __init__(self, R: np.ndarray, p: np.ndarray, axes: np.ndarray, T_flange: np.ndarray) -> None:
        self.R, self.p, self.axes, self.T_flange = R, p, axes, T_flange
        self.origins = p[:, 1:]

    def subset(self, idx: np.ndarray) -> ChainFrames:
        return ChainFrames(self.R[idx], self.p[idx], self.axes[idx], self.T_flange[idx])

    def T_link(self, j: int) -> np.ndarray:
        """(N, 4, 4) frame of link j (0 = base_link)."""
        n = self.R.shape[0]
        T = np.zeros((n, 4, 4))
        T[:, :3, :3] = self.R[:, j]
        T[:, :3, 3] = self.p[:, j]
        T[:, 3, 3] = 1.0
        return T


class BatchKinematics:
    """Kinematics of one robot on arrays of joint vectors; immutable, safe to share."""

    def __init__(self, robot: Robot) -> None:
        spec = robot.spec
        self.robot_name = spec.name
        self.lower = np.asarray(spec.lower, dtype=float)
        self.upper = np.asarray(spec.upper, dtype=float)
        self._origins = np.asarray(spec.origins, dtype=float)
        self._axes = np.asarray(spec.axes, dtype=float)
        self._T_l6f = spec.T_link6_flange()
        self._coord_axis: list[int | None] = []
        self._axis_sign: list[float] = []
        for ax in self._axes:
            nz = np.flatnonzero(np.abs(ax) > 1e-12)
            self._coord_axis.append(int(nz[0]) if len(nz) == 1 else None)
            self._axis_sign.append(float(np.sign(ax[nz[0]])) if len(nz) == 1 else 1.0)
        self.opw = spec.opw
        p = spec.opw
        self._k = float(np.hypot(p.a2, p.c3))
        self._psi3 = float(np.arctan2(p.a2, p.c3))
        self._signs = np.asarray(p.signs, dtype=float)
        self._offsets = np.asarray(p.offsets, dtype=float)

    # ------------------------------------------------------------------ forward
    def frames(self, q: np.ndarray) -> ChainFrames:
        """Every joint frame at joint vectors q (N, 6).

        Worked on the rotations' three columns as separate (N, 3) arrays: a coordinate axis's
        joint only mixes two of them, and a product with a constant vector is three scaled
        columns, so each step is a few whole-array operations (the optimiser calls this for
        every trial step, on a few hundred points: the per-call overhead is what counts).
        """
        q = np.atleast_2d(np.asarray(q, dtype=float))
        n = q.shape[0]
        R = np.empty((n, 7, 3, 3))
        p = np.empty((n, 7, 3))
        axes = np.empty((n, 6, 3))
        R[:, 0] = np.eye(3)
        p[:, 0] = 0.0
        eye = np.eye(3)
        cols = [np.broadcast_to(eye[:, k], (n, 3)) for k in range(3)]  # the columns of the previous link's R
        cos, sin = np.cos(q), np.sin(q)
        for j in range(6):
            p[:, j + 1] = p[:, j] + _times(cols, self._origins[j])
            a = self._coord_axis[j]
            if a is None:
                axes[:, j] = _times(cols, self._axes[j])
                Rj = np.stack(cols, axis=-1) @ _rodrigues(self._axes[j], q[:, j])
                cols = [Rj[:, :, k] for k in range(3)]
            else:
                axes[:, j] = cols[a] * self._axis_sign[j]
                i, k = [(1, 2), (2, 0), (0, 1)][a]  # R_prev @ Rot(axis a, q): mix the two columns across the axis
                c = cos[:, j, None]
                s_ = (sin[:, j] * self._axis_sign[j])[:, None]
                ci, ck = cols[i], cols[k]
                new = list(cols)
                new[i] = c * ci + s_ * ck
                new[k] = c * ck - s_ * ci
                cols = new
            for k in range(3):
                R[:, j + 1, :, k] = cols[k]
        T = np.zeros((n, 4, 4))
        T[:, :3, :3] = R[:, 6] @ self._T_l6f[:3, :3]
        T[:, :3, 3] = p[:, 6] + _times(cols, self._T_l6f[:3, 3])
        T[:, 3, 3] = 1.0
        return ChainFrames(R, p, axes, T)

    def fk(self, q: np.ndarray) -> np.ndarray:
        """T_base_flange (N, 4, 4)."""
        return opw.forward(self.opw, np.atleast_2d(q))

    def jacobian(self, q: np.ndarray, frames: ChainFrames | None = None) -> np.ndarray:
        """(N, 6, 6) flange Jacobians, rows v [m/s] then omega [rad/s], base frame."""
        f = self.frames(q) if frames is None else frames
        pf = f.T_flange[:, :3, 3]
        J = np.empty((f.axes.shape[0], 6, 6))
        J[:, :3, :] = np.cross(f.axes, pf[:, None, :] - f.origins).transpose(0, 2, 1)
        J[:, 3:, :] = f.axes.transpose(0, 2, 1)
        return J

    @staticmethod
    def point_jacobian(frames: ChainFrames, i: int, point: np.ndarray, n_joints: int) -> np.ndarray:
        """(3, 6) linear Jacobian of a base-frame point carried by link `n_joints` (0: the base)."""
        J = np.zeros((3, 6))
        if n_joints > 0:
            a = frames.axes[i, :n_joints]
            o = frames.origins[i, :n_joints]
            J[:, :n_joints] = np.cross(a, point[None, :] - o).T
        return J

    # ------------------------------------------------------------------ inverse
    def ik_all(self, T_base_flange: np.ndarray) -> np.ndarray:
        """(N, 8, 6) OPW branches (NaN where a branch does not reach), angles in (-pi, pi]."""
        return opw.inverse(self.opw, np.asarray(T_base_flange, dtype=float))

    def ik_branch(self, T_base_flange: np.ndarray, branch: int, q_near: np.ndarray) -> np.ndarray:
        """(N, 6) the OPW branch `branch` of every pose, each joint moved by whole turns next to `q_near`.

        The same solution as row `branch` of `twin.opw.inverse` (shoulder, elbow, wrist:
        row = 4 shoulder + 2 elbow + wrist), computed for that branch only. Rows where
        the branch does not reach are NaN.
        """
        q = self._branch(np.asarray(T_base_flange, dtype=float), int(branch))
        return q + _TWO_PI * np.round((q_near - q) / _TWO_PI)

    def _branch(self, T: np.ndarray, branch: int) -> np.ndarray:
        p = self.opw
        shoulder, elbow, flip = branch // 4, (branch // 2) % 2, branch % 2
        R = T[:, :3, :3]
        C = T[:, :3, 3] - p.c4 * R[:, :, 2]
        cx, cy, cz = C[:, 0], C[:, 1], C[:, 2]
        k2 = p.a2**2 + p.c3**2
        nx1 = np.sqrt(np.maximum(cx**2 + cy**2 - p.b**2, 0.0)) - p.a1
        dz = cz - p.c1
        phi = np.arctan2(cy, cx)
        if shoulder == 0:
            n = nx1
            t1 = phi - np.arctan2(p.b, nx1 + p.a1)
        else:
            n = nx1 + 2 * p.a1
            t1 = phi + np.arctan2(p.b, nx1 + p.a1) - np.pi
        s2 = n**2 + dz**2
        with np.errstate(invalid="ignore", divide="ignore"):
            beta = opw._acos((s2 + p.c2**2 - k2) / (2 * np.sqrt(s2) * p.c2))
            el = opw._acos((s2 - p.c2**2 - k2) / (2 * p.c2 * self._k))
        ax = np.arctan2(n, dz)
        if shoulder == 0:
            t2 = -beta + ax if elbow == 0 else beta + ax
        else:
            t2 = -beta - ax if elbow == 0 else beta - ax
        t3 = (el if elbow == 0 else -el) - self._psi3
        # the wrist's rotation M = (Rz(t1) Ry(t2 + t3))^T R, only the entries the wrist angles take, by rows: the
        # rows of Rz(t1)^T R mixed by Ry^T (two batched 3 x 3 products cost more than the whole of the rest)
        c1, s1 = np.cos(t1)[:, None], np.sin(t1)[:, None]
        c23, s23 = np.cos(t2 + t3)[:, None], np.sin(t2 + t3)[:, None]
        a0 = c1 * R[:, 0] + s1 * R[:, 1]
        a1 = c1 * R[:, 1] - s1 * R[:, 0]
        m0 = c23 * a0 - s23 * R[:, 2]
        m2 = s23 * a0 + c23 * R[:, 2]
        s5 = np.hypot(m0[:, 2], a1[:, 2])
        singular = s5 < opw._SINGULAR_S5
        t5 = np.arctan2(s5, m2[:, 2])
        t4 = np.where(singular, 0.0, np.arctan2(a1[:, 2], m0[:, 2]))
        t6 = np.where(singular, np.arctan2(a1[:, 0], m0[:, 0]), np.arctan2(m2[:, 1], -m2[:, 0]))
        if flip:
            t4, t5, t6 = np.where(singular, t4, t4 + np.pi), -t5, np.where(singular, t6, t6 + np.pi)
        theta = np.stack([t1, t2, t3, t4, t5, t6], axis=-1)
        q = (theta - self._offsets) * self._signs
        return np.where(np.isnan(q).any(axis=-1, keepdims=True), np.nan, opw._wrap(q))

    # ------------------------------------------------------------------ manipulability (eq. 7)
    def _theta(self, q: np.ndarray) -> np.ndarray:
        return np.asarray(q, dtype=float) * self._signs + self._offsets

    def manipulability(self, q: np.ndarray) -> np.ndarray:
        """(N,) sqrt(det(J J^T)) = |det J| of the flange Jacobian, in closed form."""
        p = self.opw
        t = self._theta(np.atleast_2d(q))
        e = t[:, 2] + self._psi3
        reach = p.a1 + p.c2 * np.sin(t[:, 1]) + self._k * np.sin(t[:, 1] + e)
        return p.c2 * self._k * np.abs(np.sin(e) * reach * np.sin(t[:, 4]))

    def manipulability_gradient(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(m (N,), dm/dq (N, 6))."""
        p = self.opw
        t = self._theta(np.atleast_2d(q))
        e = t[:, 2] + self._psi3
        s23 = t[:, 1] + e
        reach = p.a1 + p.c2 * np.sin(t[:, 1]) + self._k * np.sin(s23)
        se, s5 = np.sin(e), np.sin(t[:, 4])
        K = p.c2 * self._k
        m = K * np.abs(se * reach * s5)
        sg = np.sign(se * reach * s5)
        g = np.zeros_like(t)
        g[:, 1] = K * se * s5 * (p.c2 * np.cos(t[:, 1]) + self._k * np.cos(s23))
        g[:, 2] = K * s5 * (np.cos(e) * reach + se * self._k * np.cos(s23))
        g[:, 4] = K * se * reach * np.cos(t[:, 4])
        g *= sg[:, None] * self._signs[None, :]
        return m, g
