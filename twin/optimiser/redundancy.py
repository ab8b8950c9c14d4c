"""Redundancy resolution along a path (paper section 7, equations 1 to 9, and section 8).

The primary task (target on the TCP, tool axis against the normal, `twin.optimiser.tasks`)
is solved exactly by the analytic inverse for any value of the free parameters s (roll,
contact angle, tilts, contact offsets). Its null space at point i is spanned by the
columns of

    A_i = J(q_i)^-1 Xi_i,

the joint motions that move the flange by the twists Xi_i of the free parameters: these
are the motions `N phi` of eq. 1 with `N = I - J_p^+ J_p`. J is the flange Jacobian,
batched over the path (`BatchKinematics.jacobian`, equal to pinocchio's
`computeFrameJacobian` in LOCAL_WORLD_ALIGNED; the tests hold them together and against
finite differences). The secondary criteria of eq.
9 act on them through their gradients dp/dq (eq. 2), projected by A_i:

- joint limits (eq. 5): inside a neighbourhood `limit_margin_rad` of a limit, the
  distance to it is pulled back to the margin;
- obstacles (eq. 4): closer than `clearance_active`, python-fcl's nearest points give
  the distance and its gradient n^T (J_a(p_a) - J_b(p_b)), the point Jacobians of the
  joint axes (batched; `CollisionModel.distance_gradient` is the same with pinocchio's
  joint Jacobians), on at most `obstacle_points` points of the path;
- manipulability (eq. 7): below `manip_active`, sqrt(det J J^T) is pushed up (in closed
  form for the OPW arm, `BatchKinematics.manipulability_gradient`);
- orientation (eq. 6): a tilt the tolerance allows is pulled back to the normal;
- joint motion (section 8: "the minimization of the joint motions could be added as
  additional criteria"): the joint step between neighbouring points.

Each criterion is a one-sided residual (zero where it is satisfied, as the paper turns
k_A, k_L, k_S off far from obstacles, limits and singularities); the step k of eq. 2 is
chosen by Levenberg-Marquardt on their weighted sum, solved for the whole path at once
(the joint-motion criterion couples neighbours: a banded system). Where the criteria
contradict each other the iteration stops with residuals left; the path is then
infeasible and the report names the point, the binding constraint and the terms that
fight (`twin.optimiser.feasibility`).

An evaluation of the criteria (the obstacles with fcl, the tool's depth) is what a path's
time goes to, so a step is evaluated only where the model expects it to help: one the
parameters' bounds bent uphill in the model is refused unevaluated and the damping raised;
one whose predicted decrease is under `tolerance` of the cost ends the iteration (it has
converged). Where a refused step ran into obstacles the state's model did not hold (further
than `clearance_active` there), their curvature is added to the model for the next, more
damped, try: the cost and its gradient stay eq. 4's, only the step's metric changes
(`Solver._with_contacts_met`).

A path denser than its obstacle samples (`obstacle_spacing_m`; `coarse_factor` points or
more to each) is solved coarse to fine: the iteration first runs on those samples alone,
each criterion weighed as on the whole path (k_motion / k between samples k points apart,
the per-point criteria k times), then the change of the free parameters from their seed is
interpolated to every point and `fine_iterations` refine it on the whole path. The final
check still measures every point.
"""

from __future__ import annotations

import copy
import functools
from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg

from twin.optimiser.collision import CollisionModel, Contact, DistanceMemory
from twin.optimiser.depth_term import DepthState, DepthTerm
from twin.optimiser.kinematics import BatchKinematics, ChainFrames
from twin.optimiser.penetration import ShoeSurface
from twin.optimiser.tasks import OFFSET_X, OFFSET_Y, TILT_X, TILT_Y, PathTask

__all__ = ["Gains", "PathState", "Solver", "within_cone"]


@dataclass(frozen=True)
class Gains:
    """Weights, thresholds and solver limits (units in the names; weights are dimensionless)."""

    limit_margin_rad: float = 0.15  # eq. 5 epsilon
    k_limit: float = 20.0
    manip_active: float = 0.08  # eq. 7 acts below this
    manip_min: float = 0.015  # below: infeasible (near a singularity)
    k_manip: float = 4.0
    clearance_active: float = 0.025  # [m] eq. 4 acts closer than this
    clearance_min: float = 0.005  # [m] closer: infeasible (a collision)
    k_obstacle: float = 20.0
    k_orientation: float = 0.5  # eq. 6
    k_motion: float = 1.0  # section 8: joint motion between neighbours
    k_depth: float = 40.0  # the shoe no deeper in a felt or the sponge than pressed (`twin.optimiser.depth_term`)
    max_iterations: int = 25
    tolerance: float = 0.01  # relative decrease of the cost that ends the iteration
    tolerance_met: float = 0.05  # the same once the hard constraints hold (only the margins improve)
    max_step_rad: float = 0.5  # a parameter changes at most this much an iteration
    max_joint_step_rad: float = 0.6  # more between neighbouring points is a jump (a branch flip)
    candidate_margin: float = 0.12  # [m] pairs whose swept boxes stay further than this are left out
    obstacle_points: int = 100  # eq. 4 is evaluated on at most this many points of a path while iterating
    obstacle_spacing_m: float = 0.004  # [m] and on points about this far apart (every k-th of a denser path)
    depth_points: int = 40  # the tool-depth criterion on at most this many (the final check measures every one)
    # a path with this many points to each obstacle point or more is solved coarse to fine (at fewer, the coarse
    # solve's iterations cost as much as the whole path's: its evaluations are mostly the obstacles' and the
    # depth's, which take the same points)
    coarse_factor: int = 10
    fine_iterations: int = 1  # iterations on the whole path after the coarse solve


@dataclass
class PathState:
    """Everything evaluated at one value of the free parameters."""

    s: np.ndarray  # (N, 7) the free parameters (`twin.optimiser.tasks.PARAMS`)
    q: np.ndarray  # (N, 6)
    T_flange: np.ndarray  # (N, 4, 4)
    C: np.ndarray  # (N, 4, 4) contact frames used
    frames: ChainFrames | None  # every point's joint frames; None in a trial state until `Solver.complete`
    A: np.ndarray  # (N, 6, r) null-space basis of the free parameters
    manip: np.ndarray  # (N,)
    manip_grad: np.ndarray  # (N, 6)
    contacts: list[Contact]
    contact_grads: list[np.ndarray]
    cost: float
    parts: dict[str, float]
    depth: DepthState | None = None  # the tool-depth criterion's state (a pressing tool with free tilts or offsets)


def within_cone(task: PathTask, s: np.ndarray) -> None:
    """Scales the two tilts (in place) back onto the disc of the path's tolerance.

    The tool's z is then at most the tolerance off the template's axis: with tilts a and b
    it lies arccos(cos a cos b) <= sqrt(a^2 + b^2) off.
    """
    tol = task.tolerance_rad
    if tol <= 0.0:
        return
    r = np.hypot(s[:, TILT_X], s[:, TILT_Y])
    over = r > tol
    if np.any(over):
        k = tol / r[over]
        s[over, TILT_X] *= k
        s[over, TILT_Y] *= k


@functools.lru_cache(maxsize=64)
def _band_layout(n: int, r: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Where the blocks of a block-tridiagonal system (n blocks of r) go in LAPACK's upper band storage (2r rows):
    (flat places in the band, flat places in Hd (n, r, r)) of the diagonal blocks' upper triangles, and the same
    of the upper blocks Ho (n - 1, r, r)."""
    u = 2 * r - 1
    m = n * r
    to_d, from_d, to_o, from_o = [], [], [], []
    k = np.arange(n)
    for i in range(r):
        for j in range(i, r):
            to_d.append((u - (j - i)) * m + k * r + j)
            from_d.append(k * r * r + i * r + j)
    k = np.arange(n - 1)
    for i in range(r):
        for j in range(r):
            to_o.append((u - (r + j - i)) * m + (k + 1) * r + j)
            from_o.append(k * r * r + i * r + j)
    cat = lambda v: np.concatenate(v) if v else np.zeros(0, dtype=int)  # noqa: E731
    return cat(to_d), cat(from_d), cat(to_o), cat(from_o)


def _spread(n: int, count: int, extra: np.ndarray) -> np.ndarray:
    """`count` point indices spread evenly over a path of n points, with `extra` ones, sorted and unique."""
    return np.unique(np.concatenate([np.round(np.linspace(0, n - 1, count)).astype(int), extra]))


def _quadratic(Hd: np.ndarray, Ho: np.ndarray, x: np.ndarray) -> float:
    """x^T H x for the block-tridiagonal H (diagonal blocks Hd, upper blocks Ho)."""
    val = float(np.einsum("ni,nij,nj->", x, Hd, x))
    if len(Ho):
        val += 2.0 * float(np.einsum("ni,nij,nj->", x[:-1], Ho, x[1:]))
    return val


class Solver:
    """Resolves the redundancy of one path; one per worker thread (it owns the collision model)."""

    def __init__(
        self, kin: BatchKinematics, gains: Gains, collision: CollisionModel | None, surface: ShoeSurface | None = None
    ) -> None:
        self.kin = kin
        self.gains = gains
        self.collision = collision
        self.surface = surface
        self.depth: DepthTerm | None = None
        self.memory = DistanceMemory()
        self.obstacle_index: np.ndarray | None = None

    # ------------------------------------------------------------------ evaluation
    def basis(self, task: PathTask, st: PathState) -> np.ndarray | None:
        """(N, 6, r) A_i = J_i^-1 Xi_i, the null-space motions of the free parameters; None if J is singular."""
        if not task.free.any():
            return np.zeros((len(st.q), 6, 0))
        if st.frames is None:
            st.frames = self.kin.frames(st.q)
        J = self.kin.jacobian(st.q, st.frames)
        Xi = task.twists(st.s, st.T_flange, st.C)[:, :, task.free]
        try:
            return np.linalg.solve(J, Xi)
        except np.linalg.LinAlgError:
            return None

    def evaluate(
        self,
        task: PathTask,
        s: np.ndarray,
        branch: int,
        q_near: np.ndarray,
        pairs: np.ndarray,
        with_basis: bool = True,
    ) -> PathState | None:
        """The state at s on one IK branch (joints next to q_near), or None if a point is out of reach.

        `with_basis=False` leaves `A` and the obstacles' gradients empty (a trial step that may be rejected;
        `complete` fills them).
        """
        g = self.gains
        T_f, C = task.flange_poses(s)
        q = self.kin.ik_branch(T_f, branch, q_near)
        if np.isnan(q).any():
            return None
        # a trial needs the joint frames only where the obstacles are measured (`complete` adds the others)
        sampled = self.collision is not None and len(pairs) and self.obstacle_index is not None
        frames = None if not with_basis and sampled else self.kin.frames(q)
        A = np.zeros((len(q), 6, 0))
        manip, manip_grad = self.kin.manipulability_gradient(q)
        contacts: list[Contact] = []
        grads: list[np.ndarray] = []
        if self.collision is not None and len(pairs):
            idx = self.obstacle_index if self.obstacle_index is not None else np.arange(len(q))
            sub = self.kin.frames(q[idx]) if frames is None else frames.subset(idx)
            poses = self.collision.body_poses(sub)
            found = self.collision.contacts_within(poses, pairs, g.clearance_active, self.memory)
            contacts = [Contact(c.pair, int(idx[c.point]), c.distance, c.p_a, c.p_b) for c in found]
        depth = self.depth.measure(task, T_f @ np.linalg.inv(task.T_shoe_flange)[None]) if self.depth else None
        parts = self._cost_parts(task, s, q, manip, contacts)
        if depth is not None:
            parts["depth"] = 0.5 * g.k_depth * float(np.sum(depth.rho**2))
        st = PathState(s, q, T_f, C, frames, A, manip, manip_grad, contacts, grads, sum(parts.values()), parts, depth)
        if with_basis and not self.complete(task, st):
            return None
        return st

    def complete(self, task: PathTask, st: PathState) -> bool:
        """Fills the basis and the obstacles' gradients of a state evaluated without them; False if J is singular."""
        basis = self.basis(task, st)
        if basis is None:
            return False
        st.A = basis
        if self.collision is not None and st.contacts:
            assert st.frames is not None  # `basis` filled them
            st.contact_grads = list(self.collision.gradients(st.frames, st.contacts))
        return True

    def _hard_ok(self, st: PathState) -> bool:
        """Whether the hard constraints hold where they were measured (limits, singularity, clearance)."""
        g = self.gains
        return bool(np.all(st.q >= self.kin.lower) and np.all(st.q <= self.kin.upper)
                    and np.all(st.manip >= g.manip_min)
                    and all(c.distance >= g.clearance_min for c in st.contacts))

    def _limit_residuals(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        eps = self.gains.limit_margin_rad
        lo = np.maximum(eps - (q - self.kin.lower), 0.0)
        hi = np.maximum(eps - (self.kin.upper - q), 0.0)
        return lo, hi

    def _cost_parts(
        self, task: PathTask, s: np.ndarray, q: np.ndarray, manip: np.ndarray, contacts: list[Contact]
    ) -> dict[str, float]:
        g = self.gains
        lo, hi = self._limit_residuals(q)
        motion = float(np.sum(np.diff(q, axis=0) ** 2)) if len(q) > 1 else 0.0
        m_def = np.maximum(g.manip_active - manip, 0.0) / g.manip_active
        obst = sum(((g.clearance_active - c.distance) / g.clearance_active) ** 2 for c in contacts)
        tilt = float(np.sum(s[:, TILT_X : TILT_Y + 1] ** 2))
        return {
            "motion": 0.5 * g.k_motion * motion,
            "limits": 0.5 * g.k_limit * float(np.sum(lo**2) + np.sum(hi**2)),
            "manipulability": 0.5 * g.k_manip * float(np.sum(m_def**2)),
            "obstacles": 0.5 * g.k_obstacle * float(obst),
            "orientation": 0.5 * g.k_orientation * tilt,
        }

    # ------------------------------------------------------------------ the Gauss-Newton model
    def _normal_equations(self, task: PathTask, st: PathState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Blocks of the block-tridiagonal system: H_ii (N, r, r), H_i,i+1 (N-1, r, r), gradient (N, r)."""
        g = self.gains
        A = st.A
        n, _, r = A.shape
        q = st.q
        Hd = np.zeros((n, r, r))
        Ho = np.zeros((max(n - 1, 0), r, r))
        grad = np.zeros((n, r))
        At = np.ascontiguousarray(np.swapaxes(A, 1, 2))  # batched products beat einsum's on (N, 6, r)
        if n > 1:
            dq = np.diff(q, axis=0)  # q_{i+1} - q_i
            cnt = np.full(n, 2.0)
            cnt[0] = cnt[-1] = 1.0
            Hd += g.k_motion * cnt[:, None, None] * (At @ A)
            Ho -= g.k_motion * (At[:-1] @ A[1:])
            e = np.zeros((n, 6))
            e[1:] += dq
            e[:-1] -= dq
            grad += g.k_motion * (At @ e[:, :, None])[:, :, 0]
        # joint limits (eq. 5): residual eps - d, d/dq of the distance is +1 (lower) or -1 (upper)
        lo, hi = self._limit_residuals(q)
        for res, sign in ((lo, 1.0), (hi, -1.0)):
            on = np.flatnonzero((res > 0).any(axis=1))  # the points near a limit (elsewhere the terms are 0)
            if len(on):
                w = g.k_limit * (res[on] > 0)
                Hd[on] += np.einsum("nk,nki,nkj->nij", w, A[on], A[on])
                grad[on] += np.einsum("nk,nki->ni", -sign * g.k_limit * res[on], A[on])
        # manipulability (eq. 7)
        act = st.manip < g.manip_active
        if np.any(act):
            rho = np.where(act, (g.manip_active - st.manip) / g.manip_active, 0.0)
            row = np.einsum("nk,nki->ni", -st.manip_grad / g.manip_active, A) * act[:, None]
            Hd += g.k_manip * np.einsum("ni,nj->nij", row, row)
            grad += g.k_manip * rho[:, None] * row
        # obstacles (eq. 4), all contacts at once (a point may hold several: its bodies' nearest)
        if st.contacts:
            at = np.array([c.point for c in st.contacts])
            rho = (g.clearance_active - np.array([c.distance for c in st.contacts])) / g.clearance_active
            row = -np.einsum("ck,cki->ci", np.asarray(st.contact_grads), A[at]) / g.clearance_active
            np.add.at(Hd, at, g.k_obstacle * row[:, :, None] * row[:, None, :])
            np.add.at(grad, at, g.k_obstacle * rho[:, None] * row)
        # the tool's depth: the shoe's deepest point pushed back out of the felt or the foam
        if st.depth is not None and np.any(st.depth.rho > 0.0):
            act = st.depth.rho > 0.0
            Xi = task.twists(st.s[act], st.T_flange[act], st.C[act])[:, :, task.free]
            row = np.zeros((n, r))
            sub = DepthState(st.depth.rho[act], st.depth.point[act], st.depth.radial[act])
            row[act] = DepthTerm.rows(sub, Xi, st.T_flange[act, :3, 3])
            Hd += g.k_depth * np.einsum("ni,nj->nij", row, row)
            grad += g.k_depth * st.depth.rho[:, None] * row
        # orientation (eq. 6): the free tilt columns
        cols = np.flatnonzero(task.free)
        for j, col in enumerate(cols):
            if col in (TILT_X, TILT_Y):
                Hd[:, j, j] += g.k_orientation
                grad[:, j] += g.k_orientation * st.s[:, col]
        return Hd, Ho, grad

    @staticmethod
    def _solve_banded(Hd: np.ndarray, Ho: np.ndarray, rhs: np.ndarray, lam: float) -> np.ndarray:
        n, r, _ = Hd.shape
        m = n * r
        u = 2 * r - 1
        ab = np.zeros((u + 1, m))
        scale = np.maximum(np.einsum("nii->ni", Hd).reshape(-1), 1e-9)
        to_d, from_d, to_o, from_o = _band_layout(n, r)
        ab.flat[to_d] = Hd.reshape(-1)[from_d]  # diagonal blocks, upper triangle
        ab.flat[to_o] = Ho.reshape(-1)[from_o]  # H[k r + i, (k + 1) r + j]
        ab[u] += lam * scale + 1e-9
        x = scipy.linalg.solveh_banded(ab, rhs.reshape(-1), check_finite=False)
        return x.reshape(n, r)

    # ------------------------------------------------------------------ iteration
    def solve(
        self,
        task: PathTask,
        s0: np.ndarray,
        branch: int,
        q0: np.ndarray,
        pairs: np.ndarray,
        extra_points: tuple[int, ...] = (),
    ) -> tuple[PathState | None, int]:
        """Levenberg-Marquardt on the criteria from s0; returns the final state and the iterations.

        Obstacle distances are taken on at most `obstacle_points` points spread along the
        path, about `obstacle_spacing_m` apart, and on `extra_points` (where an earlier
        check found a collision); the final check (`twin.optimiser.feasibility`) measures
        every point. A path denser than that (`coarse_factor` points or more to each of
        those) is solved coarse to fine: first on those points alone, the criteria weighed
        as on the whole path (the joint step between them is the sum of the steps it
        stands for: k_motion / k for k points a step; the criteria of a point stand for k
        points: k times their weight), the free parameters then interpolated to every point
        (their change from s0: s0's own detail between the coarse points stays) and refined by at most
        `fine_iterations` on the whole path.
        """
        g = self.gains
        self.memory = DistanceMemory()  # distances of this path only
        n = len(task)
        extra = np.asarray(extra_points, dtype=int)
        step = max(1, int(g.obstacle_spacing_m // task.spacing)) if task.spacing > 0.0 else 1
        m = min(g.obstacle_points, (n - 1) // step + 1)  # distances vary over the bodies' size, not the points'
        index = None
        if m < n:
            index = _spread(n, m, extra)
        shifts = task.free[TILT_X] or task.free[TILT_Y] or task.free[OFFSET_X] or task.free[OFFSET_Y]
        pressed = task.tool.is_roller or (task.tool.kind == "sponge" and task.tool.depth_m > 0.0)
        with_depth = self.surface is not None and pressed and shifts
        if index is not None and task.free.any() and len(index) * g.coarse_factor <= n:
            done = self._coarse_to_fine(task, s0, branch, q0, pairs, index, extra, with_depth)
            if done is not None:
                return done
            self.memory = DistanceMemory()
        self.obstacle_index = index
        depth_at = _spread(n, min(n, g.depth_points), extra)
        self.depth = DepthTerm(task, self.surface.vertices, self.surface.tree, depth_at) if with_depth else None
        st = self.evaluate(task, s0, branch, q0, pairs)
        if st is None or not task.free.any():
            return st, 0
        st, iters, _ = self._iterate(task, st, branch, pairs, g.max_iterations)
        return st, iters

    def _coarse_to_fine(
        self,
        task: PathTask,
        s0: np.ndarray,
        branch: int,
        q0: np.ndarray,
        pairs: np.ndarray,
        index: np.ndarray,
        extra: np.ndarray,
        with_depth: bool,
    ) -> tuple[PathState | None, int] | None:
        """`solve` on the points `index` first, then on every point; None where the whole path does not take the
        coarse solution (a point between the coarse ones out of reach): then it is solved at full resolution."""
        g = self.gains
        n, mc = len(task), len(index)
        k = (n - 1) / max(mc - 1, 1)  # points of the path a coarse point stands for
        coarse = task.subset(index)
        at = _spread(mc, min(mc, g.depth_points), np.searchsorted(index, extra))
        fine_depth = (DepthTerm(task, self.surface.vertices, self.surface.tree, index[at])
                      if with_depth and self.surface is not None else None)
        if fine_depth is not None:
            self.depth = copy.copy(fine_depth)
            self.depth.points = at  # the same candidates, at the coarse task's points
        else:
            self.depth = None
        self.obstacle_index = None  # every coarse point
        weighed = replace(g, k_motion=g.k_motion / k, k_limit=g.k_limit * k, k_manip=g.k_manip * k,
                          k_orientation=g.k_orientation * k)
        self.gains = weighed
        try:
            st = self.evaluate(coarse, s0[index], branch, q0[index], pairs)
            if st is None:
                return None, 0  # a point of the path out of reach: so is the whole path
            st, iters, lam = self._iterate(coarse, st, branch, pairs, g.max_iterations)
        finally:
            self.gains = g
        cols = np.flatnonzero(task.free)
        s = s0.copy()
        where = np.arange(n)
        for c in cols:  # the seed's own detail between the coarse points (the contact following the path's turn)
            s[:, c] += np.interp(where, index, st.s[:, c] - s0[index, c])
        s[:, cols] = np.clip(s[:, cols], task.lower[cols], task.upper[cols])
        within_cone(task, s)
        q_near = np.column_stack([np.interp(where, index, st.q[:, j]) for j in range(6)])
        self.obstacle_index = index  # as the coarse solve measured them: its distances stay in the memory
        self.depth = fine_depth
        fine = self.evaluate(task, s, branch, q_near, pairs)
        if fine is None:
            return None
        fine, more, _ = self._iterate(task, fine, branch, pairs, g.fine_iterations, lam)
        return fine, iters + more

    def _with_contacts_met(self, task: PathTask, st: PathState, trial: PathState, Hd: np.ndarray) -> np.ndarray:
        """Hd with the curvature of the obstacles a refused step brought within `clearance_active` from further away
        at st: the step after is then held back from them.

        Eq. 4's term of a contact is zero beyond `clearance_active`, so the model of st does not see
        an obstacle a step runs into from there, and damping alone takes several refused steps to
        shorten it enough (the hard felt's 300-point toe: four in a row, twice). Their distances and
        gradients are measured at st and only their curvature is added (n^T J A of each, squared):
        the cost and its gradient stay eq. 4's, so the iteration ends where it would; only the step's
        metric changes.
        """
        if self.collision is None or st.frames is None:
            return Hd
        known = {(c.pair, c.point) for c in st.contacts}
        met = sorted({(c.pair, c.point) for c in trial.contacts} - known)
        if not met:
            return Hd
        at = np.array(sorted({i for _, i in met}))
        sub = st.frames.subset(at)
        poses = self.collision.body_poses(sub)
        local = {int(i): k for k, i in enumerate(at)}
        found = [self.collision.distance(poses, pair, local[i]) for pair, i in met]
        grads = self.collision.gradients(sub, found)
        g = self.gains
        Hd = Hd.copy()
        for (_, i), dg, c in zip(met, grads, found, strict=True):
            if c.distance < g.clearance_active:
                continue  # within reach at st already, but not its body's nearest: not eq. 4's term, left out
            row = -(dg @ st.A[i]) / g.clearance_active
            Hd[i] += g.k_obstacle * np.outer(row, row)
        return Hd

    def _iterate(
        self, task: PathTask, st: PathState, branch: int, pairs: np.ndarray, max_iterations: int,
        lam: float = 1e-3,
    ) -> tuple[PathState, int, float]:
        """At most `max_iterations` Levenberg-Marquardt steps from the state st (its basis evaluated), from the
        damping `lam`; the final state, the iterations and the damping reached."""
        g = self.gains
        cols = np.flatnonzero(task.free)
        nu = 2.0
        it = 0
        for it in range(1, max_iterations + 1):  # noqa: B007 - the count is returned
            Hd, Ho, grad = self._normal_equations(task, st)
            if float(np.abs(grad).max(initial=0.0)) < 1e-12:
                break
            trial = None
            # the least decrease the model must promise for a step to be tried, once the hard constraints hold (before,
            # a refused step's larger damping may still find one: the one-sided residuals' model is pessimistic
            # where a step ends a contact or a limit's term)
            enough = g.tolerance * st.cost if self._hard_ok(st) else 0.0
            for _ in range(8):
                try:
                    dx = self._solve_banded(Hd, Ho, -grad, lam)
                except (np.linalg.LinAlgError, ValueError):
                    lam *= nu
                    nu *= 2.0
                    continue
                big = float(np.abs(dx).max(initial=0.0))
                if big > g.max_step_rad:  # a trust region: keep the direction, shorten the step
                    dx *= g.max_step_rad / big
                s1 = st.s.copy()
                s1[:, cols] = np.clip(st.s[:, cols] + dx, task.lower[cols], task.upper[cols])
                within_cone(task, s1)
                dx = s1[:, cols] - st.s[:, cols]
                predicted = -float(np.sum(grad * dx)) - 0.5 * _quadratic(Hd, Ho, dx)
                if 0.0 < predicted < enough:
                    break  # less than the least decrease that goes on: the iteration has converged
                # a step the bounds bent uphill in the model (the spray gun's stand-off and a felt contact's offset
                # sit on them at many points) is refused whatever it costs: it is not evaluated
                trial = self.evaluate(task, s1, branch, st.q, pairs, with_basis=False) if predicted > 0.0 else None
                if (trial is not None and trial.cost < st.cost and predicted > 0.0
                        and self.complete(task, trial)):
                    rho = (st.cost - trial.cost) / predicted
                    lam *= max(1.0 / 3.0, 1.0 - (2.0 * min(rho, 1.0) - 1.0) ** 3)  # Nielsen's update
                    nu = 2.0
                    break
                if trial is not None:
                    Hd = self._with_contacts_met(task, st, trial, Hd)
                trial = None
                lam *= nu
                nu *= 2.0
            if trial is None:
                break
            rel = (st.cost - trial.cost) / max(st.cost, 1e-12)
            st = trial
            if rel < (g.tolerance_met if self._hard_ok(st) else g.tolerance):
                break
        return st, it, lam
