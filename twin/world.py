"""The PyBullet world of the cell: its own DIRECT client, built from the cell description.

The world shows where everything is: the robot at its mirrored joints, the machines'
bodies, the felt rollers, the sponge, the spray gun, the 18 storage pegs, and each shoe
in the cell as a mesh (carried by the gripper, hanging in a storage, or at the transfer).
"""

from __future__ import annotations

import tempfile
import threading
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from twin.cell import Cell
from twin.geometry import matrix_to_quat, quat_to_matrix, transform
from twin.quiet import c_output_silenced

with c_output_silenced():  # PyBullet prints its build time on import
    import pybullet
    from pybullet_utils.bullet_client import BulletClient

__all__ = ["TwinWorld"]


def _xyzw(R: np.ndarray) -> list[float]:
    w, x, y, z = matrix_to_quat(R)
    return [float(x), float(y), float(z), float(w)]


def _axis_to_R(axis: Sequence[float]) -> np.ndarray:
    """A rotation taking z onto `axis` (PyBullet cylinders lie along z)."""
    from twin.geometry import frame_from_z

    return frame_from_z(axis)


class TwinWorld:
    """A PyBullet world of one cell. Thread-safe: every call holds the world's lock."""

    def __init__(self, cell: Cell, robot_urdf: str, shoe_in_flange: np.ndarray | None = None) -> None:
        self.cell = cell
        self._lock = threading.RLock()
        with c_output_silenced():  # connecting prints `argv[0]=` on stdout
            self.client = BulletClient(connection_mode=pybullet.DIRECT)
        self.client.setGravity(0, 0, 0)
        # PyBullet reads the URDF (primitives only) when it loads it: the file is gone again at once, so a
        # process that is killed leaves nothing in the temp folder
        with tempfile.TemporaryDirectory(prefix="twin-") as tmp:
            urdf_path = Path(tmp) / "robot.urdf"
            urdf_path.write_text(robot_urdf)
            self.robot_id = self.client.loadURDF(str(urdf_path), useFixedBase=True)
        self.joint_ids = [
            j for j in range(self.client.getNumJoints(self.robot_id))
            if self.client.getJointInfo(self.robot_id, j)[2] == pybullet.JOINT_REVOLUTE
        ]
        self.flange_link = self.client.getNumJoints(self.robot_id) - 1
        self.T_flange_shoe = cell.T_flange_shoe() if shoe_in_flange is None else shoe_in_flange
        self.machine_ids: dict[str, list[int]] = {}
        self.body_names: dict[int, str] = {}  # a machine body's id: "<machine>/<body>"
        self.tool_ids: dict[str, int] = {}
        self.storage_ids: dict[int, int] = {}
        self.shoe_ids: dict[str, int] = {}
        self._mesh_shapes: dict[tuple, tuple[int, int]] = {}
        self.attached: str | None = None
        self._build_static()

    # ------------------------------------------------------------------ building
    def _body(self, kind: str, size: Sequence[float], T: np.ndarray, rgba: Sequence[float]) -> int:
        c = self.client
        if kind == "box":
            half = [s / 2 for s in size]
            col = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half)
            vis = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=half, rgbaColor=list(rgba))
        else:
            radius, length = size
            col = c.createCollisionShape(pybullet.GEOM_CYLINDER, radius=radius, height=length)
            vis = c.createVisualShape(pybullet.GEOM_CYLINDER, radius=radius, length=length, rgbaColor=list(rgba))
        return c.createMultiBody(0, col, vis, basePosition=T[:3, 3].tolist(), baseOrientation=_xyzw(T[:3, :3]))

    def _build_static(self) -> None:
        for name, m in self.cell.machines.items():
            T_bm = m.T_base_machine()
            ids = []
            for b in m.bodies:
                R = np.eye(3) if b.kind == "box" else _axis_to_R(b.axis)
                ids.append(self._body(b.kind, b.size, T_bm @ transform(R, b.position), (0.55, 0.57, 0.6, 1)))
                self.body_names[ids[-1]] = f"{name}/{b.name}"
            self.machine_ids[name] = ids
        for name, t in self.cell.tools.items():
            T_bm = self.cell.machine(t.machine).T_base_machine()
            if t.kind == "roller":
                size = (t.radius_mm / 1000.0, float(t.params.get("width_mm", 80.0)) / 1000.0)
                T = T_bm @ transform(_axis_to_R(t.axis), t.centre)
                rgba = (0.85, 0.8, 0.65, 1)
            elif t.kind == "sponge":
                size = (t.radius_mm / 1000.0, 0.04)
                T = T_bm @ transform(_axis_to_R(t.axis), np.asarray(t.centre) - 0.02 * np.asarray(t.axis))
                rgba = (0.9, 0.75, 0.2, 1)
            else:
                size = (0.02, 0.08)
                T = T_bm @ transform(_axis_to_R(t.axis), np.asarray(t.centre) - 0.04 * np.asarray(t.axis))
                rgba = (0.2, 0.2, 0.25, 1)
            self.tool_ids[name] = self._body("cylinder", size, T, rgba)
        for s in self.cell.storages:
            T = self.cell.T_base_storage_shoe(s.index)
            peg = T @ transform(np.eye(3), [0.0, 0.0, -0.05])
            self.storage_ids[s.index] = self._body("cylinder", (0.012, 0.10), peg, (0.3, 0.5, 0.3, 1))

    # ------------------------------------------------------------------ robot
    def set_joints(self, q: Sequence[float]) -> None:
        with self._lock:
            for jid, v in zip(self.joint_ids, q, strict=False):
                self.client.resetJointState(self.robot_id, jid, float(v))
            if self.attached is not None:
                self._follow_gripper(self.attached)

    def joints(self) -> list[float]:
        with self._lock:
            return [self.client.getJointState(self.robot_id, j)[0] for j in self.joint_ids]

    def flange_pose(self) -> np.ndarray:
        with self._lock:
            st = self.client.getLinkState(self.robot_id, self.flange_link, computeForwardKinematics=True)
            x, y, z, w = st[5]
            return transform(quat_to_matrix([w, x, y, z]), st[4])

    # ------------------------------------------------------------------ shoes
    def add_shoe(self, shoe_id: str, vertices: np.ndarray, faces: np.ndarray, key: tuple | None = None) -> int:
        """Load a shoe mesh (shoe frame) as a body; `key` shares the shape between equal shoes."""
        with self._lock:
            if shoe_id in self.shoe_ids:
                return self.shoe_ids[shoe_id]
            shape = self._mesh_shapes.get(key) if key is not None else None
            if shape is None:
                v = np.asarray(vertices, dtype=float).tolist()
                idx = np.asarray(faces, dtype=int).reshape(-1).tolist()
                col = self.client.createCollisionShape(pybullet.GEOM_MESH, vertices=v, indices=idx)
                vis = self.client.createVisualShape(pybullet.GEOM_MESH, vertices=v, indices=idx,
                                                    rgbaColor=[0.25, 0.12, 0.05, 1])
                shape = (col, vis)
                if key is not None:
                    self._mesh_shapes[key] = shape
            body = self.client.createMultiBody(0, shape[0], shape[1], basePosition=[0, 0, -5])
            self.shoe_ids[shoe_id] = body
            return body

    def has_shoe(self, shoe_id: str) -> bool:
        return shoe_id in self.shoe_ids

    def remove_shoe(self, shoe_id: str) -> None:
        with self._lock:
            body = self.shoe_ids.pop(shoe_id, None)
            if body is not None:
                self.client.removeBody(body)
            if self.attached == shoe_id:
                self.attached = None

    def _set_shoe_pose(self, shoe_id: str, T: np.ndarray) -> None:
        body = self.shoe_ids.get(shoe_id)
        if body is not None:
            self.client.resetBasePositionAndOrientation(body, T[:3, 3].tolist(), _xyzw(T[:3, :3]))

    def _follow_gripper(self, shoe_id: str) -> None:
        self._set_shoe_pose(shoe_id, self.flange_pose() @ self.T_flange_shoe)

    def attach(self, shoe_id: str) -> None:
        with self._lock:
            self.attached = shoe_id
            self._follow_gripper(shoe_id)

    def place(self, shoe_id: str, location: str) -> None:
        """Put a shoe at `transfer`, `storage:<n>` or `out` (off the cell)."""
        with self._lock:
            if self.attached == shoe_id:
                self.attached = None
            if location == "transfer":
                self._set_shoe_pose(shoe_id, self.cell.T_base_transfer_shoe())
            elif location.startswith("storage:"):
                self._set_shoe_pose(shoe_id, self.cell.T_base_storage_shoe(int(location.split(":", 1)[1])))
            elif location in ("out", "line"):
                self.remove_shoe(shoe_id)

    def shoe_pose(self, shoe_id: str) -> np.ndarray | None:
        with self._lock:
            body = self.shoe_ids.get(shoe_id)
            if body is None:
                return None
            pos, (x, y, z, w) = self.client.getBasePositionAndOrientation(body)
            return transform(quat_to_matrix([w, x, y, z]), pos)

    # ------------------------------------------------------------------ checks
    def contacts(self, margin: float = 0.0) -> list[tuple[str, str, float]]:
        """Pairs of named bodies closer than `margin` (negative distance = penetration)."""
        with self._lock:
            names = self._names()
            bodies = list(names)
            out = []
            for i, a in enumerate(bodies):
                for b in bodies[i + 1:]:
                    if names[a].startswith("robot") and names[b].startswith("robot"):
                        continue
                    for cp in self.client.getClosestPoints(a, b, margin):
                        out.append((names[a], names[b], float(cp[8])))
                        break
            return out

    def _names(self) -> dict[int, str]:
        names = {self.robot_id: "robot"}
        for i, body in self.body_names.items():
            names[i] = f"machine:{body}"
        for t, i in self.tool_ids.items():
            names[i] = f"tool:{t}"
        for s, i in self.storage_ids.items():
            names[i] = f"storage:{s}"
        for sh, i in self.shoe_ids.items():
            names[i] = f"shoe:{sh}"
        return names

    def close(self) -> None:
        with self._lock:
            try:
                self.client.disconnect()
            except pybullet.error:
                pass

    def __enter__(self) -> TwinWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
