"""Foxglove's 3D channels of the cell: the robot, the shoes and the cell in Foxglove's 3D panel.

From each twin state (in a recording, and on the live server of `up --foxglove PORT`):

- `/cell/transforms` (`foxglove.FrameTransforms`): every robot link (forward kinematics of
  `twin.robot` at the recorded joints), each shoe in the cell, and each felt roller turned
  by its recorded speed, all children of the robot base frame `base`;
- `/cell/scene` (`foxglove.SceneUpdate`): the machines, tools, storages (coloured by state,
  with their drying time left) and shoes (a light mesh each), each entity locked to its
  frame. Each update replaces the whole scene, so that the last one before any instant is
  enough to draw it (Foxglove shows the latest message of a topic after a seek).

Messages: Foxglove's own protobuf classes (`foxglove-schemas-protobuf`), protobuf-encoded; the
channel's schema is the message's FileDescriptorSet (`ChannelSchema.protobuf`).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import msgspec
import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.CylinderPrimitive_pb2 import CylinderPrimitive
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from foxglove_schemas_protobuf.TriangleListPrimitive_pb2 import TriangleListPrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.duration_pb2 import Duration
from google.protobuf.timestamp_pb2 import Timestamp

from plant_bridge.recording_schemas import ChannelSchema
from plant_bridge.ui.scene import CellScene, coarse_mesh, pose7, shoe_mesh_key
from twin.cell import Cell

__all__ = [
    "TOPIC_TRANSFORMS",
    "TOPIC_SCENE",
    "BASE_FRAME",
    "TRANSFORMS_SCHEMA",
    "SCENE_SCHEMA",
    "Derived",
    "FoxgloveRecording",
    "FoxgloveFrames",
]

log = logging.getLogger(__name__)

TOPIC_TRANSFORMS = "/cell/transforms"
TOPIC_SCENE = "/cell/scene"
BASE_FRAME = "base"
TRANSFORMS_SCHEMA = ChannelSchema.protobuf(FrameTransforms)
SCENE_SCHEMA = ChannelSchema.protobuf(SceneUpdate)

# one message of a channel derived from the cell's own: (topic, its channel's schema, encoded message)
Derived = tuple[str, ChannelSchema, bytes]


# ---------------------------------------------------------------------- messages
def _stamp(t_ns: int) -> Timestamp:
    return Timestamp(seconds=int(t_ns // 1_000_000_000), nanos=int(t_ns % 1_000_000_000))


def _fx_pose(p: list[float]) -> Pose:
    return Pose(position=Vector3(x=p[0], y=p[1], z=p[2]),
                orientation=Quaternion(x=p[4], y=p[5], z=p[6], w=p[3]))


def _rgba(c: tuple[float, ...] | list[float]) -> Color:
    return Color(r=float(c[0]), g=float(c[1]), b=float(c[2]), a=float(c[3]) if len(c) > 3 else 1.0)


def _entity(eid: str, frame: str, stamp: Timestamp, **prims: list[Any]) -> SceneEntity:
    """One entity, locked to its frame, kept until the next update replaces the scene."""
    return SceneEntity(timestamp=stamp, frame_id=frame, id=eid, lifetime=Duration(seconds=0, nanos=0),
                       frame_locked=True, **prims)


MeshLoader = Callable[[Mapping[str, Any]], "tuple[np.ndarray, np.ndarray] | None"]

_STORAGE_COLOURS = {"free": (0.3, 0.48, 0.3, 1.0), "drying": (0.82, 0.54, 0.17, 1.0),
                    "dry": (0.25, 0.7, 0.5, 1.0), "out": (0.63, 0.19, 0.19, 1.0)}


class FoxgloveFrames:
    """Turns twin states into `foxglove.FrameTransforms` and `foxglove.SceneUpdate` messages."""

    def __init__(self, scene: CellScene, mesh_loader: MeshLoader | None = None, mesh_cell_m: float = 0.012) -> None:
        self.scene = scene
        self.mesh_loader = mesh_loader
        self.mesh_cell_m = mesh_cell_m
        self._meshes: dict[str, list[Point3] | None] = {}
        self._angles: dict[str, float] = dict.fromkeys(scene.rollers, 0.0)
        self._last_t_ns: int | None = None

    def transforms(self, snap: Mapping[str, Any], t_ns: int) -> FrameTransforms:
        robot = snap.get("robot") or {}
        frames = self.scene.frames(robot.get("joints") or [0.0] * 6, snap.get("shoes") or {})
        plc = (snap.get("io") or {}).get("plc") or {}
        dt = 0.0 if self._last_t_ns is None else max(0.0, (t_ns - self._last_t_ns) / 1e9)
        self._last_t_ns = t_ns
        stamp = _stamp(t_ns)
        out = []
        for name, p in frames["links"].items():
            out.append(self._tf(BASE_FRAME, name, p, stamp))
        for shoe_id, p in frames["shoes"].items():
            out.append(self._tf(BASE_FRAME, f"shoe/{shoe_id}", p, stamp))
        for tool in self.scene.rollers:
            rpm = plc.get(f"{tool}.speed_rpm")
            rpm = float(rpm) if isinstance(rpm, (int, float)) and not isinstance(rpm, bool) else 0.0
            self._angles[tool] = (self._angles[tool] + rpm / 60.0 * 2 * math.pi * dt) % (2 * math.pi)
            out.append(self._tf(BASE_FRAME, f"roller/{tool}", pose7(self.scene.roller_T(tool, self._angles[tool])),
                                stamp))
        return FrameTransforms(transforms=out)

    @staticmethod
    def _tf(parent: str, child: str, p: list[float], stamp: Timestamp) -> FrameTransform:
        return FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
                              translation=Vector3(x=p[0], y=p[1], z=p[2]),
                              rotation=Quaternion(x=p[4], y=p[5], z=p[6], w=p[3]))

    @staticmethod
    def storage_state(slot: Mapping[str, Any], now: float) -> tuple[str, float | None]:
        if slot.get("in_service") is False:
            return "out", None
        if not slot.get("shoe_id"):
            return "free", None
        ready = slot.get("ready_at")
        if ready is not None and float(ready) > now:
            return "drying", float(ready) - now
        return "dry", None

    def signature(self, snap: Mapping[str, Any]) -> tuple:
        """What the scene shows besides the moving frames; a new scene goes out when it changes."""
        now = float(snap.get("ts") or 0.0)
        slots = []
        for s in snap.get("storages") or []:
            st, left = self.storage_state(s, now)
            slots.append((s.get("index"), s.get("shoe_id"), st, None if left is None else int(left // 30)))
        shoes = tuple(sorted((k, v.get("location")) for k, v in (snap.get("shoes") or {}).items()))
        return tuple(slots), shoes

    def scene_update(self, snap: Mapping[str, Any], t_ns: int) -> SceneUpdate:
        stamp = _stamp(t_ns)
        groups: dict[str, tuple[str, list[CubePrimitive], list[CylinderPrimitive]]] = {}
        for p in self.scene.prims:
            if p.group == "storage":
                continue
            frame = p.parent if p.parent != "base" else BASE_FRAME
            frame = frame.replace("roller:", "roller/")
            _frame, cubes, cylinders = groups.setdefault(f"{p.group}/{p.name.split('/')[0]}", (frame, [], []))
            if p.kind == "box":
                cubes.append(CubePrimitive(pose=_fx_pose(p.pose), size=Vector3(x=p.size[0], y=p.size[1], z=p.size[2]),
                                           color=_rgba(p.colour)))
            else:
                r, length = p.size
                cylinders.append(CylinderPrimitive(pose=_fx_pose(p.pose), size=Vector3(x=2 * r, y=2 * r, z=length),
                                                   bottom_scale=1.0, top_scale=1.0, color=_rgba(p.colour)))
        entities = [_entity(k, frame, stamp, cubes=cubes, cylinders=cylinders)
                    for k, (frame, cubes, cylinders) in groups.items()]
        now = float(snap.get("ts") or 0.0)
        storage_pose = {s["index"]: s["pose"] for s in self.scene.static()["storages"]}
        for s in snap.get("storages") or []:
            idx = s.get("index")
            p = storage_pose.get(idx)
            if p is None:
                continue
            st, left = self.storage_state(s, now)
            label = f"{idx}" + (f" {int(left // 60)}:{int(left % 60):02d}" if left is not None else f" {st}")
            peg = _fx_pose(pose7(_T(p) @ _offset(0, 0, -0.05)))
            text = _fx_pose(pose7(_T(p) @ _offset(0, 0, 0.06)))
            entities.append(_entity(f"storage/{idx}", BASE_FRAME, stamp,
                                    cylinders=[CylinderPrimitive(pose=peg, size=Vector3(x=0.024, y=0.024, z=0.10),
                                                                 bottom_scale=1.0, top_scale=1.0,
                                                                 color=_rgba(_STORAGE_COLOURS[st]))],
                                    texts=[TextPrimitive(pose=text, billboard=True, font_size=14.0,
                                                         scale_invariant=True, color=_rgba((1, 1, 1, 1)),
                                                         text=label)]))
        for shoe_id, shoe in (snap.get("shoes") or {}).items():
            loc = str(shoe.get("location", ""))
            if self.scene.shoe_T(loc, np.eye(4)) is None:
                continue
            tri = self._mesh_points(shoe)
            prims: dict[str, list[Any]] = {}
            ident = _fx_pose([0, 0, 0, 1, 0, 0, 0])
            if tri:
                prims["triangles"] = [TriangleListPrimitive(pose=ident, points=tri,
                                                            color=_rgba((0.35, 0.19, 0.09, 1.0)))]
            else:
                prims["cubes"] = [CubePrimitive(pose=_fx_pose([0.075, 0, -0.05, 1, 0, 0, 0]),
                                                size=Vector3(x=0.27, y=0.1, z=0.1),
                                                color=_rgba((0.35, 0.19, 0.09, 1)))]
            prims["texts"] = [TextPrimitive(pose=_fx_pose([0.0, 0.0, 0.05, 1, 0, 0, 0]), billboard=True,
                                            font_size=12.0, scale_invariant=True,
                                            color=_rgba((1.0, 0.85, 0.6, 1.0)), text=shoe_id)]
            entities.append(_entity(f"shoe/{shoe_id}", f"shoe/{shoe_id}", stamp, **prims))
        return SceneUpdate(deletions=[SceneEntityDeletion(timestamp=stamp, type=SceneEntityDeletion.Type.ALL, id="")],
                           entities=entities)

    def _mesh_points(self, shoe: Mapping[str, Any]) -> list[Point3] | None:
        key = shoe_mesh_key(shoe)
        if key not in self._meshes:
            pts = None
            if self.mesh_loader is not None:
                try:
                    loaded = self.mesh_loader(shoe)
                    if loaded is not None:
                        v, f = coarse_mesh(*loaded, cell_m=self.mesh_cell_m)
                        tri = np.round(v[f.reshape(-1)], 4)
                        pts = [Point3(x=float(a), y=float(b), z=float(c)) for a, b, c in tri]
                except Exception as e:  # noqa: BLE001 - a box stands in for a shoe without a mesh
                    log.warning("foxglove: shoe mesh %s: %s", key, e)
            self._meshes[key] = pts
        return self._meshes[key]


def _T(p: list[float]) -> np.ndarray:
    from twin.geometry import quat_to_matrix, transform

    return transform(quat_to_matrix(p[3:7]), p[:3])


def _offset(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


class FoxgloveRecording:
    """The 3D channels from twin states: `(twin state payload, log time [ns]) -> [Derived]`.

    Transforms go out with every twin state, at most `max_hz`; the scene when what it
    shows changed (at most 1 Hz) and at least every `scene_every_s` seconds.
    The robot model loads on the first twin state (in the caller's thread).
    `wanted(topic)` (optional) says which of the two channels anyone listens to: the live server
    computes nothing for a channel no client subscribed.
    """

    def __init__(self, cell: Cell, max_hz: float = 20.0, scene_every_s: float = 10.0) -> None:
        self.cell = cell
        self.min_dt_ns = int(1e9 / max_hz)
        self.scene_every_ns = int(scene_every_s * 1e9)
        self._frames: FoxgloveFrames | None = None
        self._last_tf_ns = -(1 << 62)
        self._last_scene_ns = -(1 << 62)
        self._signature: tuple | None = None
        self._lock = threading.Lock()
        self.cost_s = 0.0

    def _ensure(self) -> FoxgloveFrames:
        if self._frames is None:
            from twin.robot import load_robot
            from twin.shoes import shoe_mesh

            cell = self.cell

            def mesh(shoe: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
                m = shoe_mesh(cell, str(shoe.get("model", "oxford")), float(shoe.get("size_eu", 42.0)),
                              str(shoe.get("side", "right")))
                return m.vertices, m.faces

            self._frames = FoxgloveFrames(CellScene(cell, load_robot(cell)), mesh)
        return self._frames

    def __call__(self, payload: bytes, t_ns: int, wanted: Callable[[str], bool] | None = None) -> list[Derived]:
        if t_ns - self._last_tf_ns < self.min_dt_ns:
            return []
        want_tf = wanted is None or wanted(TOPIC_TRANSFORMS)
        want_scene = wanted is None or wanted(TOPIC_SCENE)
        if not (want_tf or want_scene):
            return []
        t0 = time.perf_counter()
        try:
            snap = msgspec.json.decode(payload)
        except msgspec.DecodeError:
            return []
        if not isinstance(snap, dict):
            return []
        out: list[Derived] = []
        with self._lock:
            frames = self._ensure()
            self._last_tf_ns = t_ns
            tf = frames.transforms(snap, t_ns)  # also turns the rollers on: computed whoever listens
            if want_tf:
                out.append((TOPIC_TRANSFORMS, TRANSFORMS_SCHEMA, tf.SerializeToString()))
            sig = frames.signature(snap)
            due = t_ns - self._last_scene_ns >= self.scene_every_ns
            if want_scene and (due or (sig != self._signature and t_ns - self._last_scene_ns >= 1_000_000_000)):
                self._signature = sig
                self._last_scene_ns = t_ns
                out.append((TOPIC_SCENE, SCENE_SCHEMA, frames.scene_update(snap, t_ns).SerializeToString()))
        self.cost_s += time.perf_counter() - t0
        return out
