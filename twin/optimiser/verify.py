"""Verification in the twin (paper step e): replay the joint paths in PyBullet, look for contacts.

The optimiser's collision model is conservative (convex hull of the shoe, primitives);
this replays every feasible path of a `ShoeProgram` in the cell's PyBullet world
(`twin.world.TwinWorld`, its own DIRECT client) with the real shoe mesh carried by the
gripper, and reports every contact other than the intended one:

- the shoe may touch the tool that works it near the target: within the contact patch
  (a roller: half its width, or the chord the pressing depth cuts into a surface of
  15 cm radius; a sponge: its face's radius; plus 15 mm); anywhere else is a problem, but
  for a soft sponge, which conforms to the shoe up to its `conform_mm` (10 mm by default);
- the robot and the gripper may meet the working tool only within the pressing depth
  (the felt gives way there); any other contact of the robot, the gripper or the shoe
  with the machines, the tools or the storages, or of the robot with the shoe, is a
  problem.
"""

from __future__ import annotations

import numpy as np
import trimesh

from twin.cell import Cell
from twin.geometry import frame_from_z, matrix_to_quat, transform
from twin.quiet import c_output_silenced
from twin.robot import Robot
from twin.world import TwinWorld

with c_output_silenced():  # PyBullet prints its build time on import
    import pybullet

__all__ = ["verify_in_twin", "PATCH_CURVATURE_M", "PATCH_SLACK_M"]

PATCH_CURVATURE_M = 0.15  # a shoe's surface is taken no flatter than this radius for the contact patch
PATCH_SLACK_M = 0.015
_TOUCH = 0.0  # [m] PyBullet distance at or below which two bodies touch
_DEPTH_SLACK = 0.001


def _xyzw(R: np.ndarray) -> list[float]:
    w, x, y, z = matrix_to_quat(R)
    return [float(x), float(y), float(z), float(w)]


def _patch_radius(cell: Cell, tool: str, depth: float) -> float:
    t = cell.tool(tool)
    if t.kind == "sponge":
        return t.radius_mm / 1000.0 + PATCH_SLACK_M
    chord = float(np.sqrt(max(2.0 * PATCH_CURVATURE_M * depth, 0.0)))
    half_width = float(t.params.get("width_mm", 0.0)) / 2000.0 if t.kind == "roller" else 0.0
    return max(half_width, chord) + PATCH_SLACK_M


def _soft_m(cell: Cell, tool: str) -> float:
    """How far a soft tool (the sponge) may be pressed in anywhere on its face [m] (`conform_mm`)."""
    t = cell.tool(tool)
    return float(t.params.get("conform_mm", 10.0 if t.kind == "sponge" else 0.0)) / 1000.0


def verify_in_twin(cell: Cell, robot: Robot, program: object, mesh: trimesh.Trimesh) -> list[str]:
    """Problems found replaying every feasible path of `program` (a `ShoeProgram`); empty if none.

    One line per path and pair of bodies (at the first point where they touch).
    """
    problems: list[str] = []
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
        for m, ids in world.machine_ids.items():
            statics.update({i: f"machine:{m}" for i in ids})
        statics.update({i: f"tool:{t}" for t, i in world.tool_ids.items()})
        statics.update({i: f"storage:{s}" for s, i in world.storage_ids.items()})
        for r in program.paths.values():  # type: ignore[attr-defined]
            if not r.feasible:
                continue
            working = world.tool_ids.get(r.tool)
            radius = _patch_radius(cell, r.tool, r.depth_m)
            seen: set[str] = set()
            where = f"step {r.step_index + 1} {r.step} {r.path} on {r.tool}"
            for i, q in enumerate(r.q):
                world.set_joints(q)
                T_g = world.flange_pose() @ T_fg
                c.resetBasePositionAndOrientation(gripper, T_g[:3, 3].tolist(), _xyzw(T_g[:3, :3]))
                T_bs = world.flange_pose() @ T_fs
                target = T_bs[:3, :3] @ r.targets[i] + T_bs[:3, 3]
                found = _contacts(c, world.robot_id, shoe, gripper, statics, working, target, radius, r.depth_m,
                                  _soft_m(cell, r.tool))
                for pair, what in found:
                    if pair not in seen:
                        seen.add(pair)
                        problems.append(f"{where}, point {i + 1} of {len(r.q)}: {what}")
    return problems


def _contacts(
    c: object,
    robot: int,
    shoe: int,
    gripper: int,
    statics: dict[int, str],
    working: int | None,
    target: np.ndarray,
    radius: float,
    depth: float,
    soft_m: float = 0.0,
) -> list[tuple[str, str]]:
    """(pair, what) of every unintended contact at the current pose."""
    out = []
    for body, name in statics.items():
        for cp in c.getClosestPoints(shoe, body, _TOUCH):  # type: ignore[attr-defined]
            if body == working and np.linalg.norm(np.asarray(cp[5]) - target) <= radius:
                continue  # the intended contact
            if body == working and soft_m > 0.0 and -cp[8] <= soft_m:
                continue  # a soft sponge gives way where the shoe meets its face: it conforms
            out.append((f"shoe/{name}", f"the shoe touches {name} ({-cp[8] * 1000:.1f} mm deep)"))
            break
        for mover, label in ((robot, "the robot"), (gripper, "the gripper")):
            for cp in c.getClosestPoints(mover, body, _TOUCH):  # type: ignore[attr-defined]
                if body == working and -cp[8] <= depth + _DEPTH_SLACK:
                    continue  # the felt gives way by the pressing depth
                link = f" (link {cp[3]})" if mover == robot else ""
                out.append((f"{label}{link}/{name}", f"{label}{link} touches {name} ({-cp[8] * 1000:.1f} mm deep)"))
                break
    for cp in c.getClosestPoints(robot, shoe, _TOUCH):  # type: ignore[attr-defined]
        out.append((f"robot {cp[3]}/shoe", f"the robot (link {cp[3]}) touches the shoe ({-cp[8] * 1000:.1f} mm deep)"))
        break
    return out
