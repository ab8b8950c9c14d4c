"""Where the optimisation of a path starts: the IK branch, the whole turns and the free parameters.

The IRB 2400's analytic inverse (OPW) enumerates its 8 branches (shoulder, elbow,
wrist) in microseconds, so every combination of a branch with a few starting values of
the free parameters (rolls for round tools, the two senses of a roller's axis, the
variable-TCP angles of `twin.optimiser.variable_tcp`) is tried on a subsample of the
path at once, scored by points out of reach, out of limits or near a singularity, then
by joint travel, limit and singularity margins and distance to the robot's current
joints; the best few are solved on the whole path.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from twin.optimiser.kinematics import BatchKinematics
from twin.optimiser.redundancy import Gains
from twin.optimiser.tasks import CONTACT, N_PARAMS, ROLL, PathTask
from twin.optimiser.variable_tcp import contact_angles, minimal_roll

__all__ = ["Seed", "ClearanceScore", "initial_parameters", "seeds"]

_TWO_PI = 2.0 * np.pi
_SUBSAMPLE = 24
CONTACT_SHIFTS_RAD = (0.0, -0.9, 0.9, -1.5, 1.5)  # whole-path shifts of a roller's contact angle tried


@dataclass(frozen=True, eq=False)
class Seed:
    s: np.ndarray  # (N, 7)
    branch: int
    q: np.ndarray  # (N, 6) the branch along the whole path, NaN rows out of reach
    bad: int  # subsample points out of reach, limits or near a singularity
    score: float

    @property
    def reachable(self) -> bool:
        return not bool(np.isnan(self.q).any())


def initial_parameters(task: PathTask) -> list[np.ndarray]:
    """Starting values (N, 7) of the free parameters to try."""
    n = len(task)
    out = []
    least = minimal_roll(task.R_shoe_tool) if task.free[ROLL] else None  # (N,) the same for every choice
    for roll in task.roll_choices:
        s = np.zeros((n, N_PARAMS))
        if least is not None:
            s[:, ROLL] = roll + least
        else:
            s[:, ROLL] = roll
        if task.free[CONTACT]:
            phi = contact_angles(task.tool_rotation(s), task.tool.arc)
            for shift in CONTACT_SHIFTS_RAD:  # the contact on the roller's front, its top or its underside
                s2 = s.copy()
                s2[:, CONTACT] = np.clip(phi + shift, *task.tool.arc)
                out.append(s2)
            continue
        out.append(s)
    return out


def _scores(
    kin: BatchKinematics, gains: Gains, q: np.ndarray, q_seed: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rank candidates (K, n, 6) on the subsample: (bad points (K,), score (K,), joints moved into limits).

    Each candidate is unwrapped along the path and moved by whole turns to the middle of
    the joint ranges; bad points are out of reach, out of limits, near a singularity or a
    jump; the score is the joint travel plus limit and singularity margins and the
    distance to the robot's current joints.
    """
    nan = np.isnan(q).any(axis=2)
    qf = np.where(nan[:, :, None], 0.0, q)
    qu = np.unwrap(qf, axis=1)
    lo = np.where(nan[:, :, None], np.inf, qu).min(axis=1)
    hi = np.where(nan[:, :, None], -np.inf, qu).max(axis=1)
    mid = 0.5 * (lo + hi)
    turns = np.round((0.5 * (kin.lower + kin.upper) - np.where(np.isfinite(mid), mid, 0.0)) / _TWO_PI)
    qu = qu + _TWO_PI * turns[:, None, :]
    out = ((qu < kin.lower - 1e-9) | (qu > kin.upper + 1e-9)).any(axis=2) & ~nan
    m = kin.manipulability(qu.reshape(-1, 6)).reshape(nan.shape)
    weak = (m < gains.manip_min) & ~nan
    steps = np.abs(np.diff(qu, axis=1))
    valid_step = ~(nan[:, 1:] | nan[:, :-1])
    jumps = ((steps.max(axis=2) > np.pi / 2) & valid_step).sum(axis=1)
    travel = (steps.sum(axis=2) * valid_step).sum(axis=1)
    eps = gains.limit_margin_rad
    margin = np.maximum(eps - (qu - kin.lower), 0.0) + np.maximum(eps - (kin.upper - qu), 0.0)
    pen = 10.0 * np.sum(np.sum(margin**2, axis=2) * ~nan, axis=1)
    pen += np.sum(np.maximum(gains.manip_active - m, 0.0) / gains.manip_active * ~nan, axis=1)
    if q_seed is not None:
        pen += 0.1 * np.abs(qu[:, 0] - q_seed).sum(axis=1)
    bad = nan.sum(axis=1) + out.sum(axis=1) + weak.sum(axis=1) + jumps
    score = np.where(nan.all(axis=1), np.inf, travel + pen)
    qu[nan] = np.nan
    return bad, score, qu


ClearanceScore = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def seeds(
    kin: BatchKinematics,
    task: PathTask,
    gains: Gains,
    q_seed: np.ndarray | None,
    keep: int = 3,
    clearance: ClearanceScore | None = None,
    screen: int = 8,
) -> Iterator[Seed]:
    """The best `keep` starting points, best first (none: no point is reachable at all); each one's joints along
    the whole path are solved only when it is asked for (the first is usually the last).

    `clearance`, given the joints of K candidates on the subsample (K, n, 6), returns for
    each the points that collide (K,) and a penalty for coming close (K,); it re-ranks
    the best `screen` candidates.
    """
    n = len(task)
    idx = np.unique(np.linspace(0, n - 1, min(n, _SUBSAMPLE)).round().astype(int))
    params = initial_parameters(task)
    every = task.subset(np.tile(idx, len(params)))  # the subsample once for each starting value: one batch
    T = every.flange_poses(np.concatenate([s[idx] for s in params]))[0]
    sols = kin.ik_all(T).reshape(len(params), len(idx), 8, 6)
    cand = np.swapaxes(sols, 1, 2).reshape(-1, len(idx), 6)  # (params x branches, n, 6)
    alive = ~np.isnan(cand).any(axis=2).all(axis=1)
    bad, score, qu = _scores(kin, gains, cand[alive], q_seed)
    which = np.flatnonzero(alive)
    ranked = [(int(bad[j]), float(score[j]), int(which[j] // 8), int(which[j] % 8), qu[j])
              for j in np.lexsort((score, bad))]
    if clearance is not None:
        head = ranked[:screen]
        whole = [k for k, r in enumerate(head) if not np.isnan(r[4]).any()]
        if whole:
            hits, pen = clearance(np.stack([head[k][4][::2] for k in whole]))  # every other subsample point
            for j, k in enumerate(whole):
                bad, score, c, b, qu = head[k]
                head[k] = (bad + int(hits[j]), score + float(pen[j]), c, b, qu)
        ranked = sorted(head, key=lambda r: (r[0], r[1])) + ranked[screen:]
    for bad, score, c, b, qu in ranked[:keep]:
        s = params[c]
        q = kin.ik_branch(task.flange_poses(s)[0], b, np.zeros(6))  # row b of `ik_all`, that branch alone
        first = qu[0] if not np.isnan(qu[0]).any() else q[0]
        ok = ~np.isnan(q).any(axis=1)
        if ok.any():
            qo = q[ok]
            qo[0] += _TWO_PI * np.round((first - qo[0]) / _TWO_PI)
            q[ok] = np.unwrap(qo, axis=0)
        yield Seed(s, b, q, bad, score)
