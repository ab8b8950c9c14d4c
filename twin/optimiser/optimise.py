"""One path, optimised: seed, resolve the redundancy, check, and say why not when it fails.

A dense path's redundancy is resolved coarse to fine (`twin.optimiser.redundancy`); the check
(`twin.optimiser.feasibility`) measures every point of it.

Methods: `paper` (redundancy resolution with the variable TCP on rollers), `fixed-tcp`
(the same without the variable TCP: a roller always touches at its nominal contact) and
`dls` (the baseline: damped least squares along the path, fixed TCP and roll, no
null-space terms).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from twin.optimiser.collision import CollisionModel
from twin.optimiser.dls import dls_path
from twin.optimiser.errors import UnknownMethod
from twin.optimiser.feasibility import (
    Evaluation,
    describe,
    evaluate_path,
    felt_fails,
    only_the_felt_binds,
    unreachable,
)
from twin.optimiser.kinematics import BatchKinematics
from twin.optimiser.penetration import DEPTH_SLACK_M, ShoeSurface, felt_depths
from twin.optimiser.redundancy import Gains, PathState, Solver
from twin.optimiser.seeding import ClearanceScore, seeds
from twin.optimiser.tasks import METHODS, N_PARAMS, OFFSET_Y, TILT_X, TILT_Y, PathTask
from twin.robot import Robot

__all__ = ["PathSolution", "PathOptimiser", "path_times"]

# the seeds solved, best clearance first, until one is feasible: two found the oxford 35's right toe on the hard
# felt only with its wrist 4.2-4.6 mm from the pedestal on one machine (5 mm needed; feasible on another, the
# solver's path turning on the last bits of the floating point); the third seed clears it by 22.8 mm
SEEDS_TRIED = 3
DEEP_M = 0.0008  # [m] a point this much deeper in the tool than pressed is looked at again (the check allows 1 mm)
_UPRIGHT = np.zeros(N_PARAMS, dtype=bool)
_UPRIGHT[[TILT_X, TILT_Y, OFFSET_Y]] = True  # what a roller's path is retried without (the tool on the axis)


@dataclass(frozen=True, eq=False)
class PathSolution:
    task: PathTask
    method: str
    q: np.ndarray  # (N, 6); NaN rows where nothing reached
    s: np.ndarray  # (N, 7) the free parameters used (`twin.optimiser.tasks.PARAMS`)
    T_flange: np.ndarray  # (N, 4, 4)
    tcp: np.ndarray  # (N, 4, 4) the contact frames used, pressed
    feasible: bool
    reason: str | None
    evaluation: Evaluation | None
    iterations: int
    seconds: float

    @property
    def joint_travel(self) -> float:
        return self.evaluation.joint_travel if self.evaluation else float("nan")

    @property
    def T_base_shoe(self) -> np.ndarray:
        return self.T_flange @ np.linalg.inv(self.task.T_shoe_flange)[None]


def path_times(robot: Robot, q: np.ndarray, points: np.ndarray, speed_m_s: float) -> np.ndarray:
    """(N,) [s] the contact slides at `speed_m_s` over the shoe, slower where a joint must."""
    if len(q) == 0:
        return np.zeros(0)
    ds = np.linalg.norm(np.diff(points, axis=0), axis=1) / speed_m_s
    dq = np.max(np.abs(np.diff(q, axis=0)) / robot.max_speed, axis=1) if len(q) > 1 else np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(np.maximum(np.maximum(ds, dq), 1e-3))])


class PathOptimiser:
    """Optimises paths for one shoe; not thread-safe (one per worker: it owns a `Robot` and fcl objects)."""

    def __init__(
        self,
        robot: Robot,
        collision: CollisionModel | None,
        gains: Gains | None = None,
        surface: ShoeSurface | None = None,
    ) -> None:
        """`surface`, the shoe's mesh: a roller's path is held to the felt's depth (None: not checked)."""
        self.robot = robot
        self.surface = surface
        self.kin = BatchKinematics(robot)
        self.gains = gains or Gains()
        self.collision = collision
        self.solver = Solver(self.kin, self.gains, collision, surface)

    def _pairs(self, task: PathTask) -> np.ndarray:
        if self.collision is None:
            return np.zeros(0, dtype=int)
        return self.collision.pairs_for(task.tool.name)

    def optimise(self, task: PathTask, method: str = "paper", q_seed: np.ndarray | None = None) -> PathSolution:
        if method not in METHODS:
            raise UnknownMethod(method, METHODS)
        t0 = time.perf_counter()
        seed_q = np.zeros(6) if q_seed is None else np.asarray(q_seed, dtype=float)
        pairs = self._pairs(task)
        if method == "dls":
            st = dls_path(self.robot, self.kin, task, seed_q)
            ev = evaluate_path(self.robot, task, st, self.gains, self.collision, pairs, pairs, self.surface)
            return self._solution(task, method, st, ev, 0, t0)
        depths = self._fixed_felt_depths(task)
        best: tuple[tuple, PathState, Evaluation, int] | None = None
        first_gap: int | None = None
        for seed in seeds(self.kin, task, self.gains, seed_q, keep=SEEDS_TRIED, clearance=self._clearance_score(pairs)):
            if not seed.reachable:
                gap = int(np.flatnonzero(np.isnan(seed.q).any(axis=1))[0])
                first_gap = gap if first_gap is None else max(first_gap, gap)
                continue
            considered = self._candidates(seed.q, pairs)
            st, iters = self.solver.solve(task, seed.s, seed.branch, seed.q, considered)
            if st is None:
                continue
            ev = evaluate_path(self.robot, task, st, self.gains, self.collision, pairs, considered,
                                   self.surface, depths)
            hits = tuple(v.point for v in ev.violations if v.constraint == "collision")
            deep = () if ev.contact_depths is None else tuple(
                int(i) for i in np.flatnonzero(np.nan_to_num(ev.contact_depths) > task.tool.depth_m + DEEP_M))
            if ev.missing_pairs or hits or deep:  # near something the solver had not considered, or between its samples
                considered = np.union1d(considered, ev.missing_pairs).astype(int)
                st2, more = self.solver.solve(task, st.s, seed.branch, st.q, considered,
                                              tuple(sorted(set(ev.close_points) | set(deep))))
                if st2 is not None:
                    st, iters = st2, iters + more
                    ev = evaluate_path(self.robot, task, st, self.gains, self.collision, pairs, considered,
                                   self.surface, depths)
            rank = (not ev.feasible, len(ev.violations), ev.joint_travel)
            if best is None or rank < best[0]:
                best = (rank, st, ev, iters)
            if ev.feasible or only_the_felt_binds(task, ev):  # no other seed changes how the shoe meets the felt
                break
        if best is not None and not best[2].feasible and self._felt_binds(task, best[2]):
            # the tilts let the felt's edge dig in: the path with the tool on the template's axis may hold
            upright = replace(task, free=task.free & ~_UPRIGHT, lower=np.where(_UPRIGHT, 0.0, task.lower),
                              upper=np.where(_UPRIGHT, 0.0, task.upper))
            again = self.optimise(upright, method, q_seed)
            if again.feasible:
                return replace(again, task=task, seconds=time.perf_counter() - t0)
        if best is None:
            v = unreachable(task, first_gap or 0)
            return PathSolution(task, method, np.full((len(task), 6), np.nan), np.zeros((len(task), N_PARAMS)),
                                np.full((len(task), 4, 4), np.nan), task.tool.frames(np.zeros(len(task))),
                                False, describe(task, v), None, 0, time.perf_counter() - t0)
        _, st, ev, iters = best
        return self._solution(task, method, st, ev, iters, t0)

    @staticmethod
    def _felt_binds(task: PathTask, ev: Evaluation) -> bool:
        """Whether a roller's path with free tilts fails on the felt's depth (and nothing worse)."""
        return bool(task.tool.is_roller and (task.free[TILT_X] or task.free[TILT_Y] or task.free[OFFSET_Y])
                    and felt_fails(ev))

    def _fixed_felt_depths(self, task: PathTask) -> np.ndarray | None:
        """(N,) [m] the felt's depths of a roller's path whose tilts are not free, else None.

        Then they are the primary task's alone: the contact angle turns shoe and contact together about
        the roller's axis and a roller is symmetric under its two rolls, so they are measured once, at s = 0.
        A contact free to slide along the felt's width changes them: None then.
        """
        if (self.surface is None or not task.tool.is_roller or task.free[TILT_X] or task.free[TILT_Y]
                or task.free[OFFSET_Y]):
            return None
        T_bs, _ = task.shoe_poses(np.zeros((len(task), N_PARAMS)))
        return felt_depths(self.surface, task.tool, T_bs, task.tool.depth_m - DEPTH_SLACK_M)

    def _clearance_score(self, pairs: np.ndarray) -> ClearanceScore | None:
        """Scores a seed's joints on the path's subsample: (points that collide, closeness penalty)."""
        if self.collision is None or len(pairs) == 0:
            return None
        cm, g = self.collision, self.gains

        def score(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            k, n = q.shape[:2]
            poses = cm.body_poses(self.kin.frames(q.reshape(-1, 6)))
            near = cm.candidate_pairs(poses, pairs, g.clearance_active)
            nearest = np.full(k * n, np.inf)
            for c in cm.contacts_within(poses, near, g.clearance_active):
                nearest[c.point] = min(nearest[c.point], c.distance)
            nearest = nearest.reshape(k, n)
            hits = np.sum(nearest < g.clearance_min, axis=1)
            pen = np.sum(np.maximum(g.clearance_active - nearest, 0.0) / g.clearance_active, axis=1)
            return hits, 10.0 * pen

        return score

    def _candidates(self, q: np.ndarray, pairs: np.ndarray) -> np.ndarray:
        if self.collision is None or len(pairs) == 0:
            return np.zeros(0, dtype=int)
        poses = self.collision.body_poses(self.kin.frames(q))
        g = self.gains
        return self.collision.candidate_pairs(poses, pairs, g.clearance_active + g.candidate_margin)

    @staticmethod
    def _solution(task: PathTask, method: str, st: PathState, ev: Evaluation, iters: int, t0: float) -> PathSolution:
        reason = None if ev.feasible else describe(task, ev.violations[0])
        return PathSolution(task, method, st.q, st.s, st.T_flange, st.C, ev.feasible, reason, ev, iters,
                            time.perf_counter() - t0)
