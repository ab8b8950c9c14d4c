"""Is an optimised path feasible? The hard constraints, and a reason a person can act on.

A path is feasible when at every point the robot reaches the pose (the target on the TCP
within the contract's 0.5 mm, the tool's z within the step's tolerance of the template's
axis, checked with the forward kinematics),
every joint is inside its limits, the manipulability is at least `manip_min`, nothing
but the intended contact comes closer than `clearance_min`, and no joint jumps more than
`max_joint_step_rad` between neighbouring points (a branch flip the controller cannot
follow), and on a felt roller the shoe's surface lies nowhere deeper in the felt than the
pressing depth + 1 mm (`twin.optimiser.penetration`, the mesh's own geometry). Otherwise the
reason names the first point that fails, the constraint that binds, the criteria that fight
there (paper section 7: "the collision avoidance pushes joints toward the joint limits ... a
feasible solution does not exist") and a suggestion.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from twin.optimiser.collision import CollisionModel
from twin.optimiser.kinematics import BatchKinematics
from twin.optimiser.penetration import DEPTH_SLACK_M, ShoeSurface, felt_depths
from twin.optimiser.redundancy import Gains, PathState
from twin.optimiser.tasks import OFFSET_Y, PARAMS, TILT_X, TILT_Y, PathTask
from twin.robot import Robot

__all__ = [
    "Violation",
    "Evaluation",
    "POSITION_TOL_M",
    "ANGLE_TOL_DEG",
    "evaluate_path",
    "describe",
    "unreachable",
    "felt_violation",
    "felt_fails",
    "sponge_violation",
    "only_the_felt_binds",
]

POSITION_TOL_M = 0.0005  # the contract's check
ANGLE_TOL_DEG = 0.05  # [deg] beyond the path's tolerance (the contract's check allows 0.1)
FELT_SAFETY_M = 0.00005  # [m] the optimiser holds the felt this much inside the twin's 1 mm (its samples are not all)

_SUGGEST = {
    "reach": "the pose is outside the robot's workspace on this tool: change the template's orientation angles "
    "(roll, pitch, yaw) or its extent on the shoe, or use another tool",
    "limit": "turn the template's yaw (paper fig. 8) to pick another wrist configuration, or allow an "
    "orientation tolerance in the step",
    "singularity": "turn the template's yaw or pitch so that joint_5 stays away from 0 (the wrist singularity)",
    "collision": "tilt the template (roll or pitch) away from the obstacle, shorten the path there, or allow an "
    "orientation tolerance",
    "jump": "split the path where it turns sharply, or turn the template's yaw so one wrist configuration "
    "covers it",
    "accuracy": "the solver did not converge there; report this path and shoe to the cell's engineer",
}
_SUGGEST_FELT = ("the shoe's surface there curves more tightly than the pressed felt: lower the step's force "
                 "(the pressing depth is force / compliance), allow an orientation tolerance (tilt=) so the felt can "
                 "follow the shoe, or turn the template's yaw so the felt's axis runs along the shoe's curvature")


_SUGGEST_FOAM = ("the flat face meets the shoe beside the target (a concave waist, a curved toe): allow a larger "
                 "orientation tolerance (tilt=) so the face can follow the shoe, or move the template where the "
                 "shoe is convex")


@dataclass(frozen=True)
class Violation:
    point: int
    constraint: str  # reach | limit | singularity | collision | jump | accuracy
    detail: str
    fight: str | None = None
    suggestion: str | None = None  # None: the constraint's usual one


@dataclass(frozen=True)
class Evaluation:
    violations: tuple[Violation, ...]
    joint_travel: float
    min_clearance: float
    nearest: str | None  # the pair of the smallest clearance
    min_manipulability: float
    missing_pairs: tuple[int, ...]  # close pairs the solver did not consider
    close_points: tuple[int, ...] = ()  # points closer than `clearance_active` to something
    contact_depths: np.ndarray | None = None  # (N,) [m] how deep the shoe lies in a roller's felt (None: no roller)

    @property
    def feasible(self) -> bool:
        return not self.violations


def _fk_errors(kin: BatchKinematics, task: PathTask, st: PathState) -> tuple[np.ndarray, np.ndarray]:
    """Position error [m] of the primary task, and how far [deg] the tool's z lies off the template's axis.

    From the analytic forward kinematics, which `tests/test_robot.py` holds equal to pinocchio's.
    """
    T_bs = kin.fk(st.q) @ np.linalg.inv(task.T_shoe_flange)[None]
    R = T_bs[:, :3, :3]
    target = np.einsum("nij,nj->ni", R, task.points) + T_bs[:, :3, 3]
    pos = np.linalg.norm(target - st.C[:, :3, 3], axis=1)
    c = np.clip(np.einsum("nij,nj,ni->n", R, task.axes, st.C[:, :3, 2]), -1.0, 1.0)
    return pos, np.degrees(np.arccos(c))


def _fight(
    robot: Robot, task: PathTask, st: PathState, gains: Gains, i: int, collision: CollisionModel | None
) -> str | None:
    """Which active criteria at point i pull the free parameters in opposite directions."""
    if st.A.shape[2] == 0:
        return "no free degree of freedom is left on this tool (fixed TCP, no tolerance): nothing can give way"
    A = st.A[i]
    q = st.q[i]
    eps = gains.limit_margin_rad
    terms: list[tuple[str, np.ndarray]] = []
    for j, name in enumerate(robot.joint_names):
        if q[j] - robot.lower[j] < eps:
            terms.append((f"the limit of {name}", A[j]))
        if robot.upper[j] - q[j] < eps:
            terms.append((f"the limit of {name}", -A[j]))
    if collision is not None:
        for c, g in zip(st.contacts, st.contact_grads, strict=True):
            if c.point == i:
                a, b = collision.pair_name(c.pair)
                terms.append((f"collision avoidance ({a} against {b})", g @ A))
    if st.manip[i] < gains.manip_active:
        terms.append(("singularity avoidance", st.manip_grad[i] @ A))
    free = ", ".join(PARAMS[k] for k in np.flatnonzero(task.free))
    for x in range(len(terms)):
        for y in range(x + 1, len(terms)):
            u, w = terms[x][1], terms[y][1]
            nu, nw = np.linalg.norm(u), np.linalg.norm(w)
            if nu > 1e-12 and nw > 1e-12 and float(u @ w) / (nu * nw) < -0.3:
                return (f"{terms[x][0]} and {terms[y][0]} pull the free parameters ({free}) in opposite "
                        "directions: the criteria conflict and no feasible solution exists here")
    return None


def evaluate_path(
    robot: Robot,
    task: PathTask,
    st: PathState,
    gains: Gains,
    collision: CollisionModel | None,
    pairs: np.ndarray,
    considered: np.ndarray,
    surface: ShoeSurface | None = None,
    depths: np.ndarray | None = None,
) -> Evaluation:
    """The hard constraints at every point of a solved path, and its figures for the report.

    With the shoe's `surface`, a roller's path is also held to the felt's depth (`felt_violation`);
    `depths` (N,) [m], when given, are the felt's depths already measured for these poses.
    """
    v: list[Violation] = []
    q = st.q
    lo, hi = robot.lower, robot.upper
    names = robot.joint_names
    out = (q < lo - 1e-9) | (q > hi + 1e-9)
    for i in np.flatnonzero(out.any(axis=1))[:1]:
        j = int(np.flatnonzero(out[i])[0])
        lim = lo[j] if q[i, j] < lo[j] else hi[j]
        v.append(Violation(int(i), "limit", f"{names[j]} at {np.degrees(q[i, j]):.1f} deg is past its limit "
                                            f"{np.degrees(lim):.1f} deg"))
    weak = np.flatnonzero(st.manip < gains.manip_min)
    if len(weak):
        i = int(weak[np.argmin(st.manip[weak])])
        v.append(Violation(i, "singularity", f"manipulability {st.manip[i]:.4f} is under {gains.manip_min} "
                                             f"(joint_5 at {np.degrees(q[i, 4]):.1f} deg)"))
    if len(q) > 1:
        steps = np.abs(np.diff(q, axis=0))
        big = np.flatnonzero(steps.max(axis=1) > gains.max_joint_step_rad)
        if len(big):
            i = int(big[0])
            j = int(np.argmax(steps[i]))
            v.append(Violation(i + 1, "jump", f"{names[j]} jumps {np.degrees(steps[i, j]):.0f} deg from the "
                                              "previous point (another wrist or arm configuration)"))
    pos, ang = _fk_errors(BatchKinematics(robot), task, st)
    allowed_deg = float(np.degrees(task.tolerance_rad)) + ANGLE_TOL_DEG
    bad = np.flatnonzero((pos > POSITION_TOL_M) | (ang > allowed_deg))
    if len(bad):
        i = int(bad[0])
        v.append(Violation(i, "accuracy", f"the target is {pos[i] * 1000:.2f} mm off the TCP and the tool "
                                          f"{ang[i]:.2f} deg off the template's axis ({allowed_deg:.2f} allowed)"))
    min_clear, nearest, missing, close_pts = np.inf, None, (), ()
    if collision is not None and len(pairs):
        poses = collision.body_poses(st.frames if st.frames is not None else BatchKinematics(robot).frames(q))
        best, close = collision.clearance(poses, pairs, floor=gains.clearance_active)
        if best is not None:
            min_clear = best.distance
            nearest = " against ".join(collision.pair_name(best.pair))
        hits = [c for c in close if c.distance < gains.clearance_min]
        if hits:
            c = min(hits, key=lambda c: c.point)
            a, b = collision.pair_name(c.pair)
            what = "intrudes into" if c.distance < 0 else f"is {c.distance * 1000:.1f} mm from"
            v.append(Violation(c.point, "collision", f"{a} {what} {b} (at least {gains.clearance_min * 1000:.0f} "
                                                     "mm needed)"))
        cons = set(int(k) for k in considered)
        missing = tuple(sorted({c.pair for c in close if c.pair not in cons}))
        close_pts = tuple(sorted({c.point for c in close}))
    if surface is not None and task.tool.is_roller:
        if depths is None:
            depths = felt_depths(surface, task.tool, st.T_flange @ np.linalg.inv(task.T_shoe_flange)[None],
                                 task.tool.depth_m - DEPTH_SLACK_M)
        felt = felt_violation(task, depths, surface)
        if felt is not None:
            v.append(felt)
    elif surface is not None and task.tool.kind == "sponge" and task.tool.depth_m > 0.0:
        from twin.contact_depth import sponge_depths  # it imports the optimiser's penetration: not at module level

        depths = sponge_depths(surface, _sponge_surface(task), st.T_flange @ np.linalg.inv(task.T_shoe_flange)[None])
        foam = sponge_violation(task, depths)
        if foam is not None:
            v.append(foam)
    v.sort(key=lambda x: x.point)
    v = [replace(x, fight=_fight(robot, task, st, gains, x.point, collision)) for x in v]
    travel = float(np.abs(np.diff(q, axis=0)).sum()) if len(q) > 1 else 0.0
    i_m = int(np.argmin(st.manip))
    return Evaluation(tuple(v), travel, float(min_clear), nearest, float(robot.manipulability(q[i_m])), missing,
                      close_pts, depths if surface is not None and task.tool.kind in ("roller", "sponge") else None)


def only_the_felt_binds(task: PathTask, evaluation: Evaluation) -> bool:
    """Whether the felt's depth is all that fails and nothing the optimiser may change can help.

    Without a free tilt the shoe's pose against the felt is the primary task's alone: the contact
    angle turns shoe and contact together about the roller's axis, and the roller is a cylinder.
    """
    tilts = bool(task.free[TILT_X] or task.free[TILT_Y] or task.free[OFFSET_Y])
    return bool(evaluation.violations) and not tilts and all(
        v.suggestion is _SUGGEST_FELT for v in evaluation.violations)


def _sponge_surface(task: PathTask) -> object:
    """The sponge's face as the twin measures it (`twin.contact_depth.ToolSurface`): the nominal contact, its
    normal, radius, 40 mm of foam."""
    from twin.contact_depth import DEFAULT_SPONGE_THICKNESS_MM, ToolSurface

    T = task.tool.T_base_contact
    return ToolSurface(task.tool.name, "sponge", T[:3, 3].copy(), T[:3, 2].copy(), task.tool.radius_m,
                       DEFAULT_SPONGE_THICKNESS_MM / 1000.0)


def _too_deep(depths: np.ndarray, depth_m: float, hidden_m: float, where: str, span: str | None,
              suggestion: str) -> Violation | None:
    """The first point where the shoe lies (with what the samples may hide, `hidden_m`) deeper in `where` than
    `depth_m` + 1 mm; `span` words the points too deep ("points" counts them, None names the first and last)."""
    allowed = depth_m + DEPTH_SLACK_M
    bad = np.flatnonzero(np.nan_to_num(depths, nan=0.0) + hidden_m > allowed)
    if len(bad) == 0:
        return None
    i = int(bad[0])
    worst = int(bad[np.argmax(depths[bad])])
    if span is None:
        span = f"point {bad[0] + 1}" if len(bad) == 1 else f"points {bad[0] + 1} to {bad[-1] + 1}"
        count = f"{span} of {len(depths)} too deep"
    else:
        count = f"{len(bad)} of {len(depths)} {span} too deep"
    return Violation(i, "collision", f"the shoe lies {depths[i] * 1000:.2f} mm deep in {where}, "
                                     f"{(depths[i] - allowed) * 1000:.2f} mm deeper than the pressing depth "
                                     f"{depth_m * 1000:.2f} mm + {DEPTH_SLACK_M * 1000:.0f} mm allows "
                                     f"({count}, the deepest {depths[worst] * 1000:.2f} mm at point {worst + 1})",
                     suggestion=suggestion)


def sponge_violation(task: PathTask, depths: np.ndarray) -> Violation | None:
    """The first point where the shoe lies more than 1 mm deeper in the sponge's foam than it is pressed."""
    return _too_deep(depths, task.tool.depth_m, 0.0, "the sponge's face", "points", _SUGGEST_FOAM)


def felt_fails(evaluation: Evaluation) -> bool:
    """Whether the shoe lies too deep in a roller's felt somewhere on the path."""
    return any(v.suggestion is _SUGGEST_FELT for v in evaluation.violations)


def felt_violation(task: PathTask, depths: np.ndarray, surface: ShoeSurface) -> Violation | None:
    """The first point where the shoe lies deeper in the roller's felt than the pressing depth + 1 mm, if any.

    The measured depths (to the mesh's samples) plus what the surface can hide between its
    samples (`ShoeSurface.sag_m`) must stay within the allowance.
    """
    tool = task.tool
    hidden = surface.sag_m(tool.radius_m - tool.depth_m - DEPTH_SLACK_M) + FELT_SAFETY_M
    return _too_deep(depths, tool.depth_m, hidden, f"the felt of {tool.name}", None, _SUGGEST_FELT)


def describe(task: PathTask, violation: Violation) -> str:
    """One line: the path, the point, the target, what binds, what fights, what to try."""
    i = violation.point
    p = task.points[min(i, len(task) - 1)] * 1000.0
    text = (f"{task.name} on {task.tool.name}: point {i + 1} of {len(task)} (target [{p[0]:.1f}, {p[1]:.1f}, "
            f"{p[2]:.1f}] mm in the shoe): {violation.constraint}: {violation.detail}")
    if violation.fight:
        text += f"; {violation.fight}"
    return text + f"; suggestion: {violation.suggestion or _SUGGEST[violation.constraint]}"


def unreachable(task: PathTask, point: int) -> Violation:
    return Violation(point, "reach", "no joint solution reaches the pose (out of the robot's reach or its joint "
                                     "limits for every configuration tried)")
