"""Verification in the twin (paper step e): replay what the robot will do, judge what happened.

The optimiser's collision model is conservative (convex hull of the shoe, primitives) and
its contact is the template's point; this runs every feasible path's RAPID module on the
virtual controller (`twin.virtual_controller`: the module as uploaded, linked with the cell's
system module of tool TCPs, `twin.cell_tools`; the MoveJ onto the path, each MoveL linear in
the shoe's frame, sampled between the points), replays that motion with the real shoe mesh
carried by the gripper, and judges:

- **the module does what was optimised**: the controller accepts it, and at every point its
  TCP lies within `TCP_TOLERANCE_MM` of the optimiser's (a program made for another
  calibration than the cell's now fails here); its approach from the stand-off and its retract
  are replayed with the path;

- **the intended contact**, exactly: at every point of a path on a roller or the sponge,
  how deep the shoe's mesh lies in the tool's real surface (the felt's unpressed cylinder,
  the sponge's face disc; `twin.contact_depth`) must be within `DEPTH_TOLERANCE_MM` of the
  planned pressing depth (`PathResult.depth_m`; CONTRACT.md section 6). A path that does not
  reach the tool, or lies deeper anywhere on the shoe, fails. The spray gun has no depth.
- **nothing else is touched**, in the cell's PyBullet world (`twin.world.TwinWorld`, its own
  DIRECT client): neither the shoe, the robot nor the gripper may touch any machine body
  (housings, shafts, the sponge arm, booth walls), any other tool or any storage, nor the
  robot the shoe. The working roller or sponge is left out of the shoe's check only (its
  contact is the one judged by depth above); the robot and the gripper may not touch it at all.

No allowance beyond that: no soft face that conforms, no patch around the target.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import trimesh

from twin.cell import Cell
from twin.cell_tools import tools_module
from twin.contact_depth import ContactGauge
from twin.geometry import frame_from_z, matrix_to_quat, transform
from twin.quiet import c_output_silenced
from twin.rapid_syntax import RapidError, check_module
from twin.robot import Robot
from twin.virtual_controller import Motion, run_program
from twin.world import TwinWorld

with c_output_silenced():  # PyBullet prints its build time on import
    import pybullet

__all__ = ["DEPTH_TOLERANCE_MM", "TCP_TOLERANCE_MM", "Verification", "verify_in_twin", "verify_transits",
           "twin_depths_into_report", "controller_motion"]

DEPTH_TOLERANCE_MM = 1.0  # CONTRACT.md section 6: the measured depth within 1 mm of `depth_mm`
TCP_TOLERANCE_MM = 0.5  # the controller's TCP at a point against the optimiser's (issue 15)
CHECK_STEP_DEG = 1.0  # between two points, the motion is checked wherever a joint turned this much
_TOUCH = 0.0  # [m] PyBullet distance at or below which two bodies touch
_BOX_SLACK_M = 1e-6  # [m] bounding boxes this near are taken to overlap (rounding)


@dataclass(frozen=True, eq=False)
class Verification:
    """What the twin found: one line a problem (empty: verified) and the measured depths.

    `depths_mm[(step_index, path)]` is (N,) [mm], how deep the shoe lay in the working tool
    at each point (NaN where the point has no joints), or None for the spray gun; only the
    feasible paths are replayed. Iterating, `len` and indexing go over `problems`, as the
    list this used to be (so `if verification:` means "problems were found").
    """

    problems: list[str] = field(default_factory=list)
    depths_mm: dict[tuple[int, str], np.ndarray | None] = field(default_factory=dict)
    # the worst |depth - planned| [mm] over the controller's samples between the path's points (measured, not
    # judged: the controller's interpolation between two points can press deeper than at either)
    between_mm: dict[tuple[int, str], float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems

    def __iter__(self) -> Iterator[str]:
        return iter(self.problems)

    def __len__(self) -> int:
        return len(self.problems)

    def __getitem__(self, i: Any) -> Any:
        return self.problems[i]


def _xyzw(R: np.ndarray) -> list[float]:
    w, x, y, z = matrix_to_quat(R)
    return [float(x), float(y), float(z), float(w)]


def verify_in_twin(cell: Cell, robot: Robot, program: object, mesh: trimesh.Trimesh) -> Verification:
    """Replay every feasible path of `program` (a `ShoeProgram`): its problems and measured depths.

    One line per path for the contact depth (the worst point, how many points are off), and
    one per path and pair of bodies that touch (at the first point where they do).
    """
    problems: list[str] = []
    depths: dict[tuple[int, str], np.ndarray | None] = {}
    gauge = ContactGauge(cell, robot, np.asarray(mesh.vertices), np.asarray(mesh.faces))
    paths = [(k, r) for k, r in program.paths.items() if r.feasible]  # type: ignore[attr-defined]
    modules = getattr(program, "modules", {})
    motions: dict[tuple[int, str], Motion] = {}
    between: dict[tuple[int, str], float] = {}
    system = [check_module(tools_module(cell))]
    for key, r in paths:
        where = f"step {r.step_index + 1} {r.step} {r.path} on {r.tool}"
        try:
            motion = controller_motion(modules[r.module], robot, r.q[0], system)
        except KeyError:
            problems.append(f"{where}: the program has no module {r.module}")
            continue
        except RapidError as e:
            problems.append(f"{where}: the controller refuses module {r.module}: {e}")
            continue
        on_path = motion.path_moves()
        if len(on_path) != len(r.q):
            problems.append(f"{where}: module {r.module} moves to {len(on_path)} points, the path has {len(r.q)}")
            continue
        motions[key] = motion
        at_points = motion.targets_q[on_path]
        off = _tcp_offsets_mm(robot, at_points, r.q)
        if np.nanmax(off) > TCP_TOLERANCE_MM:
            i = int(np.nanargmax(off))
            problems.append(f"{where}, point {i + 1} of {len(r.q)}: the controller's TCP is {off[i]:.2f} mm off the "
                            f"optimiser's (at most {TCP_TOLERANCE_MM:g} mm; {int((off > TCP_TOLERANCE_MM).sum())} "
                            "points off)")
        d = gauge.depths_mm(r.tool, at_points)
        depths[key] = d
        if d is not None:
            problems.extend(_depth_problems(where, d, r.depth_m * 1000.0, r.tool))
            a, b = int(motion.ends[on_path[0]]), int(motion.ends[on_path[-1]])
            along = gauge.depths_mm(r.tool, motion.q[a: b + 1])
            between[key] = float(np.nanmax(np.abs(along - r.depth_m * 1000.0))) if along is not None else 0.0
    with _Replay(cell, robot, mesh) as rp:
        world = rp.world
        for key, r in paths:
            if key not in motions:
                continue
            motion = motions[key]
            # the shoe's contact with the roller or sponge it works on is judged by its depth, above
            judged = world.tool_ids.get(r.tool) if depths[key] is not None else None
            seen: set[str] = set()
            where = f"step {r.step_index + 1} {r.step} {r.path} on {r.tool}"
            n = len(r.q)
            ends = set(motion.ends.tolist())
            point = {int(m): i for i, m in enumerate(motion.path_moves())}  # move -> the path's point
            for k in _checkpoints(motion):
                q = motion.q[k]
                m = int(motion.move[k])
                if m not in point:
                    at = "on the approach" if m < min(point) else "on the retract"
                else:
                    at = (f"point {point[m] + 1} of {n}" if k in ends else f"on the way to point {point[m] + 1} of "
                          f"{n}")
                for pair, what in rp.touches(q, judged):
                    if pair not in seen:
                        seen.add(pair)
                        problems.append(f"{where}, {at}: {what}")
    return Verification(problems, depths, between)


class _Replay:
    """The cell's PyBullet world with the shoe (its mesh) carried by the gripper, for replaying joint motions."""

    def __init__(self, cell: Cell, robot: Robot, mesh: trimesh.Trimesh) -> None:
        self.cell, self.robot, self.mesh = cell, robot, mesh

    def __enter__(self) -> _Replay:
        cell, mesh = self.cell, self.mesh
        self._world = TwinWorld(cell, self.robot.urdf())
        world = self.world = self._world.__enter__()
        c = self.c = world.client
        self.shoe = world.add_shoe("verify", np.asarray(mesh.vertices), np.asarray(mesh.faces))
        world.attach("verify")
        T_fs = cell.T_flange_shoe()
        length = float(np.linalg.norm(T_fs[:3, 3]))
        self.T_fg = transform(frame_from_z(T_fs[:3, 3]), T_fs[:3, 3] / 2)
        col = c.createCollisionShape(pybullet.GEOM_CYLINDER, radius=cell.gripper.radius, height=length)
        self.gripper = c.createMultiBody(0, col, -1, basePosition=[0, 0, -5])
        statics: dict[int, str] = {}
        for m, ids in world.machine_ids.items():  # named by their body where the world names them
            statics.update({i: f"machine:{world.body_names.get(i, m)}" for i in ids})
        statics.update({i: f"tool:{t}" for t, i in world.tool_ids.items()})
        statics.update({i: f"storage:{s}" for s, i in world.storage_ids.items()})
        self.boxes = _Boxes(c, world.robot_id, self.shoe, self.gripper, statics)
        return self

    def __exit__(self, *exc: object) -> None:
        self._world.__exit__(*exc)

    def touches(self, q: np.ndarray, judged: int | None = None, within: float = _TOUCH) -> list[tuple[str, str]]:
        """(pair, what) of every contact with the robot at joints q (but the shoe on the `judged` tool); `within`
        [m] > 0: of every pair nearer than that."""
        self.world.set_joints(q)
        T_g = self.world.flange_pose() @ self.T_fg
        self.c.resetBasePositionAndOrientation(self.gripper, T_g[:3, 3].tolist(), _xyzw(T_g[:3, :3]))
        return _contacts(self.c, self.world.robot_id, self.shoe, self.gripper, self.boxes.near(within), judged, within)


def verify_transits(cell: Cell, robot: Robot, modules: dict[str, str], mesh: trimesh.Trimesh,
                    starts: dict[str, np.ndarray]) -> list[str]:
    """Run every transit module (`twin.transits.transit_module`) on the virtual controller from its start joints
    (`starts[name]`) and replay the motion with the shoe `mesh` held: one line per module and pair of bodies
    that touch (the first sample where they do), or that the controller refuses."""
    problems: list[str] = []
    motions = {}
    for name, text in modules.items():
        try:
            motions[name] = run_program(check_module(text), robot, starts[name])
        except RapidError as e:
            problems.append(f"transit {name}: the controller refuses it: {e}")
    with _Replay(cell, robot, mesh) as rp:
        for name, motion in motions.items():
            seen: set[str] = set()
            for k in _checkpoints(motion):
                for pair, what in rp.touches(motion.q[k]):
                    if pair not in seen:
                        seen.add(pair)
                        problems.append(f"transit {name}, at {motion.times[k]:.2f} s of {motion.duration_s:.2f} s: "
                                        f"{what}")
    return problems


def controller_motion(text: str, robot: Robot, q_start: np.ndarray, system: list[Any]) -> Motion:
    """What the virtual controller does with a path module, the robot standing at `q_start`."""
    return run_program(check_module(text, system), robot, q_start)


def _tcp_offsets_mm(robot: Robot, q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """(N,) [mm] how far apart the flange is at two joint paths, point by point (the shoe is rigid on it)."""
    return np.array([np.linalg.norm(robot.fk(a)[:3, 3] - robot.fk(b)[:3, 3]) * 1000.0 for a, b in zip(q_a, q_b,
                                                                                                      strict=True)])


def _checkpoints(motion: Motion) -> list[int]:
    """The samples the replay checks: every point, and between two points wherever a joint turned `CHECK_STEP_DEG`
    since the last sample checked."""
    step = np.radians(CHECK_STEP_DEG)
    ends = set(motion.ends.tolist())
    keep, last = [], motion.q[0]
    for k in range(1, len(motion.q)):
        if k in ends or float(np.max(np.abs(motion.q[k] - last))) >= step:
            keep.append(k)
            last = motion.q[k]
    return keep


def _depth_problems(where: str, depth_mm: np.ndarray, planned_mm: float, tool: str) -> list[str]:
    """One line if any point's depth is off the plan by more than the tolerance (or unknown)."""
    off = np.abs(depth_mm - planned_mm)
    bad = ~(off <= DEPTH_TOLERANCE_MM)  # NaN (no joints) is bad too; that point is named by the replay
    if not bad.any():
        return []
    n = len(depth_mm)
    i = int(np.nanargmax(np.where(bad, off, -1.0))) if np.isfinite(off[bad]).any() else int(np.argmax(bad))
    deepest, shallowest = int(np.nanargmax(depth_mm)), int(np.nanargmin(depth_mm))
    return [f"{where}, point {i + 1} of {n}: the shoe lies {depth_mm[i]:.2f} mm deep in {tool}, planned "
            f"{planned_mm:.2f} ± {DEPTH_TOLERANCE_MM:g} mm ({int(bad.sum())} of {n} points off; deepest "
            f"{depth_mm[deepest]:.2f} mm at point {deepest + 1}, shallowest {depth_mm[shallowest]:.2f} mm at point "
            f"{shallowest + 1})"]


class _Boxes:
    """PyBullet's own bounding boxes (they hold each body's collision margin) of the moving bodies at the current
    pose against the standing ones': two bodies whose boxes are apart cannot touch, so they are not asked."""

    def __init__(self, c: Any, robot: int, shoe: int, gripper: int, statics: dict[int, str]) -> None:
        self.c, self.robot, self.shoe, self.gripper = c, robot, shoe, gripper
        self.links = [-1, *range(c.getNumJoints(robot))]
        self.statics = list(statics.items())
        box = np.array([c.getAABB(b) for b, _ in self.statics]).reshape(-1, 2, 3)
        self.lo, self.hi = box[:, 0], box[:, 1]

    def _apart(self, box: np.ndarray, within: float = 0.0) -> np.ndarray:
        """(M, S) whether each of the boxes (M, 2, 3) is further than `within` from each standing body's."""
        lo, hi = box[:, None, 0], box[:, None, 1]
        slack = _BOX_SLACK_M + within
        return ((lo > self.hi[None] + slack) | (hi < self.lo[None] - slack)).any(axis=2)

    def near(self, within: float = 0.0) -> list[tuple[int, str, bool, bool, bool]]:
        """(body, name, near the shoe, near the robot, near the gripper) of each standing body, at this pose."""
        c = self.c
        robot = np.array([c.getAABB(self.robot, k) for k in self.links]).reshape(-1, 2, 3)
        movers = np.array([c.getAABB(self.shoe), c.getAABB(self.gripper)]).reshape(-1, 2, 3)
        shoe, gripper = ~self._apart(movers, within)
        arm = ~self._apart(robot, within).all(axis=0)
        return [(b, name, bool(shoe[k]), bool(arm[k]), bool(gripper[k]))
                for k, (b, name) in enumerate(self.statics)]


def _contacts(
    c: Any, robot: int, shoe: int, gripper: int, statics: list[tuple[int, str, bool, bool, bool]],
    judged: int | None, within: float = _TOUCH
) -> list[tuple[str, str]]:
    """(pair, what) of every contact at the current pose but the judged one (the shoe on its working tool);
    `statics` say which standing bodies each moving one may touch (`_Boxes.near`)."""
    out = []
    for body, name, near_shoe, near_robot, near_gripper in statics:
        if body != judged and near_shoe:
            for cp in c.getClosestPoints(shoe, body, within):
                out.append((f"shoe/{name}", f"the shoe touches {name} ({-cp[8] * 1000:.1f} mm deep)"))
                break
        for mover, label, near in ((robot, "the robot", near_robot), (gripper, "the gripper", near_gripper)):
            if not near:
                continue
            for cp in c.getClosestPoints(mover, body, within):
                link = f" (link {cp[3]})" if mover == robot else ""
                out.append((f"{label}{link}/{name}", f"{label}{link} touches {name} ({-cp[8] * 1000:.1f} mm deep)"))
                break
    for cp in c.getClosestPoints(robot, shoe, within):
        out.append((f"robot {cp[3]}/shoe", f"the robot (link {cp[3]}) touches the shoe ({-cp[8] * 1000:.1f} mm deep)"))
        break
    return out


def twin_depths_into_report(report: dict[str, Any], verification: Verification | None) -> dict[str, Any]:
    """Write the measured depths into report.json's points (`contact_depth_mm`, CONTRACT.md section 6).

    Each point of each path gets the depth the twin measured there [mm, 4 decimals], or null
    (the spray gun, a path not replayed, no verification, a point without joints), and each path
    `between_points_depth_off_mm`: the worst |depth - planned| over the controller's motion from
    its first point to its last (null where not measured). Changes `report` in place and returns it.
    """
    depths = verification.depths_mm if verification is not None else {}
    between = verification.between_mm if verification is not None else {}
    for p in report.get("paths", []):
        d = depths.get((p.get("step_index"), p.get("path")))
        off = between.get((p.get("step_index"), p.get("path")))
        p["between_points_depth_off_mm"] = None if off is None else round(off, 3)
        for i, pt in enumerate(p.get("points", [])):
            x = None if d is None or i >= len(d) else float(d[i])
            pt["contact_depth_mm"] = round(x, 4) if x is not None and np.isfinite(x) else None
    return report
