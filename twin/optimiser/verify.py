"""Verification in the twin (paper step e): replay the executed joints, judge what happened.

The optimiser's collision model is conservative (convex hull of the shoe, primitives) and
its contact is the template's point; this replays every feasible path of a `ShoeProgram`
from its joints, with the real shoe mesh carried by the gripper, and judges two things:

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
from twin.contact_depth import ContactGauge
from twin.geometry import frame_from_z, matrix_to_quat, transform
from twin.quiet import c_output_silenced
from twin.robot import Robot
from twin.world import TwinWorld

with c_output_silenced():  # PyBullet prints its build time on import
    import pybullet

__all__ = ["DEPTH_TOLERANCE_MM", "Verification", "verify_in_twin", "twin_depths_into_report"]

DEPTH_TOLERANCE_MM = 1.0  # CONTRACT.md section 6: the measured depth within 1 mm of `depth_mm`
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
    for key, r in paths:
        where = f"step {r.step_index + 1} {r.step} {r.path} on {r.tool}"
        d = gauge.depths_mm(r.tool, r.q)
        depths[key] = d
        if d is not None:
            problems.extend(_depth_problems(where, d, r.depth_m * 1000.0, r.tool))
    with TwinWorld(cell, robot.urdf()) as world:
        c = world.client
        shoe = world.add_shoe("verify", np.asarray(mesh.vertices), np.asarray(mesh.faces))
        world.attach("verify")
        T_fs = cell.T_flange_shoe()
        length = float(np.linalg.norm(T_fs[:3, 3]))
        T_fg = transform(frame_from_z(T_fs[:3, 3]), T_fs[:3, 3] / 2)
        col = c.createCollisionShape(pybullet.GEOM_CYLINDER, radius=cell.gripper.radius, height=length)
        gripper = c.createMultiBody(0, col, -1, basePosition=[0, 0, -5])
        statics: dict[int, str] = {}
        for m, ids in world.machine_ids.items():  # named by their body where the world names them
            statics.update({i: f"machine:{world.body_names.get(i, m)}" for i in ids})
        statics.update({i: f"tool:{t}" for t, i in world.tool_ids.items()})
        statics.update({i: f"storage:{s}" for s, i in world.storage_ids.items()})
        boxes = _Boxes(c, world.robot_id, shoe, gripper, statics)
        for key, r in paths:
            # the shoe's contact with the roller or sponge it works on is judged by its depth, above
            judged = world.tool_ids.get(r.tool) if depths[key] is not None else None
            seen: set[str] = set()
            where = f"step {r.step_index + 1} {r.step} {r.path} on {r.tool}"
            for i, q in enumerate(r.q):
                if not np.all(np.isfinite(q)):
                    if "joints" not in seen:
                        seen.add("joints")
                        problems.append(f"{where}, point {i + 1} of {len(r.q)}: no joints")
                    continue
                world.set_joints(q)
                T_g = world.flange_pose() @ T_fg
                c.resetBasePositionAndOrientation(gripper, T_g[:3, 3].tolist(), _xyzw(T_g[:3, :3]))
                for pair, what in _contacts(c, world.robot_id, shoe, gripper, boxes.near(), judged):
                    if pair not in seen:
                        seen.add(pair)
                        problems.append(f"{where}, point {i + 1} of {len(r.q)}: {what}")
    return Verification(problems, depths)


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

    def _apart(self, box: np.ndarray) -> np.ndarray:
        """(M, S) whether each of the boxes (M, 2, 3) is apart from each standing body's."""
        lo, hi = box[:, None, 0], box[:, None, 1]
        return ((lo > self.hi[None] + _BOX_SLACK_M) | (hi < self.lo[None] - _BOX_SLACK_M)).any(axis=2)

    def near(self) -> list[tuple[int, str, bool, bool, bool]]:
        """(body, name, near the shoe, near the robot, near the gripper) of each standing body, at this pose."""
        c = self.c
        robot = np.array([c.getAABB(self.robot, k) for k in self.links]).reshape(-1, 2, 3)
        movers = np.array([c.getAABB(self.shoe), c.getAABB(self.gripper)]).reshape(-1, 2, 3)
        shoe, gripper = ~self._apart(movers)
        arm = ~self._apart(robot).all(axis=0)
        return [(b, name, bool(shoe[k]), bool(arm[k]), bool(gripper[k]))
                for k, (b, name) in enumerate(self.statics)]


def _contacts(
    c: Any, robot: int, shoe: int, gripper: int, statics: list[tuple[int, str, bool, bool, bool]],
    judged: int | None
) -> list[tuple[str, str]]:
    """(pair, what) of every contact at the current pose but the judged one (the shoe on its working tool);
    `statics` say which standing bodies each moving one may touch (`_Boxes.near`)."""
    out = []
    for body, name, near_shoe, near_robot, near_gripper in statics:
        if body != judged and near_shoe:
            for cp in c.getClosestPoints(shoe, body, _TOUCH):
                out.append((f"shoe/{name}", f"the shoe touches {name} ({-cp[8] * 1000:.1f} mm deep)"))
                break
        for mover, label, near in ((robot, "the robot", near_robot), (gripper, "the gripper", near_gripper)):
            if not near:
                continue
            for cp in c.getClosestPoints(mover, body, _TOUCH):
                link = f" (link {cp[3]})" if mover == robot else ""
                out.append((f"{label}{link}/{name}", f"{label}{link} touches {name} ({-cp[8] * 1000:.1f} mm deep)"))
                break
    for cp in c.getClosestPoints(robot, shoe, _TOUCH):
        out.append((f"robot {cp[3]}/shoe", f"the robot (link {cp[3]}) touches the shoe ({-cp[8] * 1000:.1f} mm deep)"))
        break
    return out


def twin_depths_into_report(report: dict[str, Any], verification: Verification | None) -> dict[str, Any]:
    """Write the measured depths into report.json's points (`contact_depth_mm`, CONTRACT.md section 6).

    Each point of each path gets the depth the twin measured there [mm, 4 decimals], or null
    (the spray gun, a path not replayed, no verification, a point without joints). Changes
    `report` in place and returns it.
    """
    depths = verification.depths_mm if verification is not None else {}
    for p in report.get("paths", []):
        d = depths.get((p.get("step_index"), p.get("path")))
        for i, pt in enumerate(p.get("points", [])):
            x = None if d is None or i >= len(d) else float(d[i])
            pt["contact_depth_mm"] = round(x, 4) if x is not None and np.isfinite(x) else None
    return report
