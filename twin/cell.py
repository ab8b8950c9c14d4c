"""The cell description, loaded from `config/` (immutable).

A `Cell` is the layout as configured: machines with their poses, the tools on them,
the 18 storages, the line's transfer position, the gripper, the robot's spec and the
shoe models. Calibration does not mutate it: `Cell.with_machine_pose` and
`Cell.with_tool_radius` return a new description with the calibrated values.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from twin.config_values import float_list
from twin.contact_arc import Obstacle, usable_arc
from twin.defaults import shipped_dir
from twin.errors import ConfigError, UnknownName
from twin.geometry import Pose, frame_from_z, quat_to_matrix, transform

__all__ = [
    "Body",
    "Machine",
    "Tool",
    "Storage",
    "Gripper",
    "ZenohSettings",
    "Motion",
    "PlannerSettings",
    "Cell",
    "default_config_dir",
    "load_cell",
]


DEFAULT_ARC_SHOE_RADIUS_MM = 50.0  # a shoe's local radius for the contact arc's margin (a toe cap in plan view)
DEFAULT_ARC_CLEARANCE_MM = 5.0  # how far the shoe stays from a hood, duct or wax unit at the arc's ends

_BOOTH_PARTS = ("back-wall", "left-wall", "right-wall", "roof", "tray")


def default_config_dir() -> Path:
    """`$FINISHING_CELL_CONFIG`, else the checkout's top-level `config/`, else the copy inside the wheel."""
    env = os.environ.get("FINISHING_CELL_CONFIG")
    if env:
        return Path(env)
    return shipped_dir("config")


def _positive(d: Mapping[str, Any], key: str, default: float, where: str) -> float:
    """`d[key]` (or `default`) as a positive number, else a ConfigError naming the table and the key."""
    try:
        v = float(d.get(key, default))
    except (TypeError, ValueError):
        raise ConfigError(where, f"{key!r} must be a number") from None
    if not v > 0.0:
        raise ConfigError(where, f"{key!r} must be positive, got {v}")
    return v


def _unit(v: tuple[float, ...], where: str, key: str) -> tuple[float, ...]:
    a = np.asarray(v, dtype=float)
    n = float(np.linalg.norm(a))
    if n < 1e-9:
        raise ConfigError(where, f"{key!r} must not be the zero vector")
    return tuple(float(x) for x in a / n)


def _pose(d: Mapping[str, Any], where: str) -> Pose:
    pos = float_list(d, "position", where)
    quat = float_list(d, "quaternion", where, 4) if "quaternion" in d else (1.0, 0.0, 0.0, 0.0)
    return Pose(pos, _unit(quat, where, "quaternion"))  # type: ignore[arg-type]


@dataclass(frozen=True)
class Body:
    """A collision primitive of a machine, in the machine frame (a box along the machine's axes)."""

    name: str
    kind: str  # "box" | "cylinder"
    size: tuple[float, ...]  # box: [sx, sy, sz]; cylinder: [radius, length]
    position: tuple[float, float, float]
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)  # cylinder axis
    part_of: str = ""  # the composite body (a `booth`) it was expanded from, if any


@dataclass(frozen=True)
class Machine:
    name: str
    description: str
    pose: Pose  # machine frame in the robot base frame
    marks: tuple[tuple[float, float, float], ...]  # reference marks in the machine frame
    bodies: tuple[Body, ...]

    def T_base_machine(self) -> np.ndarray:
        return self.pose.matrix()

    def marks_in_base(self) -> np.ndarray:
        T = self.T_base_machine()
        m = np.asarray(self.marks, dtype=float)
        return (T[:3, :3] @ m.T).T + T[:3, 3]


@dataclass(frozen=True)
class Tool:
    """A stationary tool on a machine. `params` keeps every key of its config table."""

    name: str
    kind: str  # "roller" | "sponge" | "spray"
    machine: str
    centre: tuple[float, float, float]
    axis: tuple[float, float, float]
    params: Mapping[str, Any] = field(default_factory=dict)
    obstacles: tuple[Body, ...] = field(default=(), repr=False)  # its machine's bodies (machine frame)

    @property
    def radius_mm(self) -> float:
        return float(self.params.get("radius_mm", 0.0))

    @property
    def compliance_n_per_mm(self) -> float:
        return float(self.params.get("compliance_n_per_mm", 2.1))

    def contact_direction(self) -> np.ndarray:
        """Unit vector from the tool towards the shoe at the nominal contact, machine frame."""
        if self.kind == "roller":
            d = np.asarray(self.params.get("contact_direction", (-1.0, 0.0, 0.0)), dtype=float)
        else:
            d = np.asarray(self.axis, dtype=float)
        return d / np.linalg.norm(d)

    def contact_arc_rad(
        self, shoe_radius_m: float | None = None, clearance_m: float | None = None
    ) -> tuple[float, float]:
        """(lower, upper) [rad] of the contact angle phi where a shoe can be pressed on this roller.

        phi as `ToolContact.frames` turns the nominal contact frame about the roller's axis
        (y): 0 the nominal contact (`contact_direction`), positive towards the frame's x
        (x = axis x contact_direction; with the axis along +y and the contact towards -x,
        +90 deg is the top of the roller, -90 deg its underside). The arc is where the felt
        is exposed, less a margin for the shoe: a cylinder of the shoe's local radius
        (`arc_shoe_radius_mm`, default 50 mm) touching the felt at phi stays at least
        `arc_clearance_mm` (default 5 mm) away from every body of the machine (hood, duct,
        wax unit, housing; `twin.contact_arc`). It changes with the felt's calibrated radius.
        The tool's `usable_arc_deg = [lower, upper]` overrides it. lower <= 0 <= upper.
        """
        if self.kind != "roller":
            raise ConfigError(f"[tools.{self.name}]", "only a roller has a contact arc")
        where = f"[tools.{self.name}]"
        if "usable_arc_deg" in self.params:
            lo, hi = (np.radians(v) for v in float_list(self.params, "usable_arc_deg", where, 2))
            if not -np.pi <= lo <= 0.0 <= hi <= np.pi:
                raise ConfigError(where, "usable_arc_deg must be [lower, upper], -180 <= lower <= 0 <= upper <= 180")
            return float(lo), float(hi)
        rho = shoe_radius_m if shoe_radius_m is not None else float(
            self.params.get("arc_shoe_radius_mm", DEFAULT_ARC_SHOE_RADIUS_MM)) / 1000.0
        gap = clearance_m if clearance_m is not None else float(
            self.params.get("arc_clearance_mm", DEFAULT_ARC_CLEARANCE_MM)) / 1000.0
        obstacles = tuple(Obstacle(b.kind, tuple(b.size), b.position, b.axis) for b in self.obstacles)
        try:
            return usable_arc(self.centre, self.axis, self.contact_direction(), self.radius_mm / 1000.0,
                              float(self.params.get("width_mm", 80.0)) / 1000.0, obstacles, rho, gap)
        except ValueError as e:
            raise ConfigError(where, f"no usable contact arc: {e} by the machine's bodies") from None

    def T_machine_contact(self) -> np.ndarray:
        """The tool's contact frame (TCP) in its machine frame: z out of the tool towards the shoe.

        For a roller the contact lies on the felt's circumference at the nominal contact
        direction and y runs along the roller's axis (paper section 8).
        """
        z = self.contact_direction()
        c = np.asarray(self.centre, dtype=float)
        if self.kind == "roller":
            y = np.asarray(self.axis, dtype=float)
            y = y - np.dot(y, z) * z
            y /= np.linalg.norm(y)
            x = np.cross(y, z)
            R = np.column_stack([x, y, z])
            p = c + self.radius_mm / 1000.0 * z
        elif self.kind == "spray":
            R = frame_from_z(z)
            p = c + float(self.params.get("standoff", 0.15)) * z
        else:
            R = frame_from_z(z)
            p = c
        return transform(R, p)


@dataclass(frozen=True)
class Storage:
    index: int  # 1 .. 18
    machine: str
    shoe_pose: Pose  # the hanging shoe's frame in the machine frame


@dataclass(frozen=True)
class Gripper:
    name: str
    shoe_in_flange: Pose
    radius: float
    pointer_tip: tuple[float, float, float]
    photocell: Mapping[str, Any]
    mass_kg: float = 2.5  # the gripper with its mount, what a stationary tool's tload carries (ABB's rule)
    cog: tuple[float, float, float] = (0.0, 0.0, 0.07)  # [m] its centre of gravity in the flange frame
    load_density_kg_m3: float = 950.0  # the shoe on its last: the mesh's volume at this density (an HDPE last)


@dataclass(frozen=True)
class ZenohSettings:
    mode: str = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    extra: Mapping[str, Any] = field(default_factory=dict)  # any other zenoh config key: json5 value
    config_dir: Path | None = None  # relative paths in `extra` (certificates, users file) start here
    key_prefix: str | None = None  # the cell's key prefix P, for access-control rules


@dataclass(frozen=True)
class Motion:
    approach_height: float = 0.12
    path_speed: float = 0.10
    transfer_speed_fraction: float = 0.6
    settle_s: float = 0.3
    standoff: float = 0.03  # [m] a contact path starts and ends this far back from its tool along the tool's axis
    approach_speed: float = 0.05  # [m/s] the approach onto the pressed first point, and the retract
    transits: str = "planned"  # "planned": collision-free transits between commands; "direct": none (the robot's own)


@dataclass(frozen=True)
class PlannerSettings:
    """`[planner]`: the optimiser's worker processes (`workers = 0`: one a spare core, max(1, cores - 1))."""

    workers: int = 0


@dataclass(frozen=True)
class Cell:
    """The whole cell as configured. Build it with `load_cell`."""

    config_dir: Path
    cell_id: str
    prefix: str
    zenoh: ZenohSettings
    gripper: Gripper
    machines: Mapping[str, Machine]
    tools: Mapping[str, Tool]
    storages: tuple[Storage, ...]
    transfer: Pose
    motion: Motion
    drying_max_wait_factor: float
    sim: Mapping[str, Any]
    robot_config: Mapping[str, Any]  # raw `robot.toml`; `twin.robot.RobotSpec.from_dict` reads it
    shoe_models: Mapping[str, Mapping[str, Any]]  # raw shoe model tables by model name
    plans_dir: Path
    fmus_config: Mapping[str, Any]
    raw: Mapping[str, Any] = field(default_factory=dict, repr=False)
    planner: PlannerSettings = field(default_factory=PlannerSettings)

    @property
    def key_prefix(self) -> str:
        return f"{self.prefix}/{self.cell_id}"

    # ------------------------------------------------------------- look-ups
    def machine(self, name: str) -> Machine:
        try:
            return self.machines[name]
        except KeyError:
            raise UnknownName("machine", name, list(self.machines)) from None

    def tool(self, name: str) -> Tool:
        try:
            return self.tools[name]
        except KeyError:
            raise UnknownName("tool", name, list(self.tools)) from None

    def storage(self, index: int) -> Storage:
        if not 1 <= index <= len(self.storages):
            raise UnknownName("storage", str(index), [str(s.index) for s in self.storages])
        return self.storages[index - 1]

    def shoe_model(self, name: str) -> Mapping[str, Any]:
        try:
            return self.shoe_models[name]
        except KeyError:
            raise UnknownName("shoe model", name, list(self.shoe_models)) from None

    # ------------------------------------------------------------- frames
    def T_base_contact(self, tool: str) -> np.ndarray:
        """The tool's contact frame (TCP) in the robot base frame."""
        t = self.tool(tool)
        return self.machine(t.machine).T_base_machine() @ t.T_machine_contact()

    def T_base_storage_shoe(self, index: int) -> np.ndarray:
        """The frame of a shoe hanging in storage `index`, in the robot base frame."""
        s = self.storage(index)
        return self.machine(s.machine).T_base_machine() @ s.shoe_pose.matrix()

    def T_base_transfer_shoe(self) -> np.ndarray:
        return self.transfer.matrix()

    def T_flange_shoe(self) -> np.ndarray:
        return self.gripper.shoe_in_flange.matrix()

    # ------------------------------------------------------------- calibrated copies
    def with_machine_pose(self, name: str, pose: Pose) -> Cell:
        m = self.machine(name)
        machines = dict(self.machines)
        machines[name] = dataclasses.replace(m, pose=pose)
        return dataclasses.replace(self, machines=machines)

    def with_tool_radius(self, name: str, radius_mm: float) -> Cell:
        t = self.tool(name)
        params = dict(t.params)
        params["radius_mm"] = float(radius_mm)
        tools = dict(self.tools)
        tools[name] = dataclasses.replace(t, params=params)
        return dataclasses.replace(self, tools=tools)


# ----------------------------------------------------------------- loading
def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(str(path), "file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(str(path), f"not valid TOML: {e}") from None


def _booth(b: Mapping[str, Any], w: str) -> list[Body]:
    """An open booth as plain boxes: back wall, left and right walls, roof and floor tray round an inside.

    `booth = [sx, sy, sz]` is the inside's size, `position` its centre, `opening` the
    machine axis (+-x or +-y) the open front faces, `wall` the walls' thickness. Left and
    right are as seen looking into the booth through its opening.
    """
    inside = np.asarray(float_list(b, "booth", w), dtype=float)
    centre = np.asarray(float_list(b, "position", w), dtype=float)
    t = float(b.get("wall", 0.03))
    if np.any(inside <= 0.0) or t <= 0.0:
        raise ConfigError(w, "a booth's inside `booth = [sx, sy, sz]` and its `wall` must be positive")
    op = np.asarray(float_list(b, "opening", w), dtype=float)
    k = int(np.argmax(np.abs(op)))
    if k == 2 or abs(op[k]) < 0.99 * float(np.linalg.norm(op)):
        raise ConfigError(w, "a booth's `opening` must be [+-1, 0, 0] or [0, +-1, 0] (its boxes lie along the axes)")
    front = np.zeros(3)
    front[k] = np.sign(op[k])
    side = np.cross(front, (0.0, 0.0, 1.0))  # the viewer's left, looking in against `front`
    j = int(np.argmax(np.abs(side)))
    h = inside / 2.0
    outer = inside + 2.0 * t
    parts: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    size = outer.copy()
    size[k] = t
    parts["back-wall"] = (size, centre - front * (h[k] + t / 2.0))
    depth = inside[k] + t  # the side walls, roof and tray run from the back wall to the opening
    mid = centre - front * t / 2.0
    for name, sgn in (("left-wall", 1.0), ("right-wall", -1.0)):
        size = outer.copy()
        size[j], size[k] = t, depth
        parts[name] = (size, mid + sgn * np.sign(side[j]) * np.eye(3)[j] * (h[j] + t / 2.0))
    for name, sgn in (("roof", 1.0), ("tray", -1.0)):
        size = outer.copy()
        size[2], size[k] = t, depth
        size[j] = inside[j]
        parts[name] = (size, mid + sgn * np.array([0.0, 0.0, h[2] + t / 2.0]))
    name = str(b.get("name", "booth"))
    return [Body(p, "box", tuple(round(float(v), 9) for v in parts[p][0]),
                 tuple(round(float(v), 9) for v in parts[p][1]), part_of=name)  # type: ignore[arg-type]
            for p in _BOOTH_PARTS]


def _bodies(items: list[dict[str, Any]], where: str) -> tuple[Body, ...]:
    out: list[Body] = []
    for i, b in enumerate(items):
        w = f"{where}.bodies[{i}]"
        if "booth" in b:
            out.extend(_booth(b, w))
            continue
        if "box" in b:
            kind, size = "box", float_list(b, "box", w)
        elif "cylinder" in b:
            kind, size = "cylinder", float_list(b, "cylinder", w, 2)
        else:
            raise ConfigError(w, "a body needs `box = [sx, sy, sz]`, `cylinder = [radius, length]` or `booth = [...]`")
        if any(v <= 0.0 for v in size):
            raise ConfigError(w, "a body's sizes must be positive")
        axis = _unit(float_list(b, "axis", w), w, "axis") if "axis" in b else (0.0, 0.0, 1.0)
        out.append(Body(str(b.get("name", f"body{i}")), kind, size, float_list(b, "position", w), axis))  # type: ignore[arg-type]
    names = [b.name for b in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(where, f"every body needs a name of its own; {', '.join(dup)} is used twice")
    return tuple(out)


def load_cell(config_dir: str | Path | None = None) -> Cell:
    """Load the cell from `config_dir/cell.toml` and the files it names."""
    cdir = Path(config_dir) if config_dir is not None else default_config_dir()
    path = cdir / "cell.toml"
    raw = _read_toml(path)
    where = str(path)
    c = raw.get("cell", {})

    z = raw.get("zenoh", {})
    known_z = {"mode", "listen", "connect", "multicast_scouting"}
    zenoh = ZenohSettings(
        mode=str(z.get("mode", "peer")),
        listen=tuple(z.get("listen", ["tcp/127.0.0.1:7447"])),
        connect=tuple(z.get("connect", [])),
        multicast_scouting=bool(z.get("multicast_scouting", False)),
        extra={k: v for k, v in z.items() if k not in known_z},
        config_dir=cdir,
        key_prefix=f"{str(c.get('prefix', 'ipp/finishing')).strip('/')}/{c.get('id', 'cell-1')}",
    )

    g = raw.get("gripper", {})
    gripper = Gripper(
        name=str(g.get("name", "shoe-gripper")),
        shoe_in_flange=_pose(g.get("shoe_in_flange", {"position": [0, 0, 0.14]}), f"{where} [gripper]"),
        radius=float(g.get("radius", 0.035)),
        pointer_tip=float_list(g, "pointer_tip", f"{where} [gripper]") if "pointer_tip" in g else (0.0, 0.0, 0.2),  # type: ignore[arg-type]
        photocell=dict(g.get("photocell", {})),
        mass_kg=_positive(g, "mass_kg", 2.5, f"{where} [gripper]"),
        cog=float_list(g, "cog", f"{where} [gripper]") if "cog" in g else (0.0, 0.0, 0.07),  # type: ignore[arg-type]
        load_density_kg_m3=_positive(g, "load_density_kg_m3", 950.0, f"{where} [gripper]"),
    )

    machines: dict[str, Machine] = {}
    for name, m in raw.get("machines", {}).items():
        w = f"{where} [machines.{name}]"
        marks = tuple(tuple(float(x) for x in mk) for mk in m.get("marks", []))
        if any(len(mk) != 3 for mk in marks):
            raise ConfigError(w, "every mark is [x, y, z]")
        machines[name] = Machine(
            name=name,
            description=str(m.get("description", "")),
            pose=_pose(m, w),
            marks=marks,  # type: ignore[arg-type]
            bodies=_bodies(m.get("bodies", []), w),
        )

    tools: dict[str, Tool] = {}
    for name, t in raw.get("tools", {}).items():
        w = f"{where} [tools.{name}]"
        kind = str(t.get("kind", ""))
        if kind not in ("roller", "sponge", "spray"):
            raise ConfigError(w, f"kind must be roller, sponge or spray, not {kind!r}")
        mach = str(t.get("machine", ""))
        if mach not in machines:
            raise ConfigError(w, f"machine {mach!r} is not one of {sorted(machines)}")
        tools[name] = Tool(
            name=name,
            kind=kind,
            machine=mach,
            centre=float_list(t, "centre", w),  # type: ignore[arg-type]
            axis=_unit(float_list(t, "axis", w), w, "axis"),  # type: ignore[arg-type]
            params=dict(t),
            obstacles=machines[mach].bodies,
        )

    st = raw.get("storages", {})
    count = int(st.get("count", 18))
    storages: dict[int, Storage] = {}
    for gi, grp in enumerate(st.get("groups", [])):
        w = f"{where} [storages.groups[{gi}]]"
        mach = str(grp.get("machine", ""))
        if mach not in machines:
            raise ConfigError(w, f"machine {mach!r} is not one of {sorted(machines)}")
        origin = np.asarray(float_list(grp, "origin", w))
        pc = np.asarray(float_list(grp, "pitch_column", w))
        pr = np.asarray(float_list(grp, "pitch_row", w))
        quat = _unit(float_list(grp, "quaternion", w, 4), w, "quaternion") if "quaternion" in grp else (1, 0, 0, 0)
        cols, rows, first = int(grp.get("columns", 1)), int(grp.get("rows", 1)), int(grp.get("first", 1))
        for r in range(rows):
            for col in range(cols):
                idx = first + r * cols + col
                if idx in storages:
                    raise ConfigError(w, f"storage {idx} is defined twice")
                p = origin + col * pc + r * pr
                storages[idx] = Storage(idx, mach, Pose(tuple(float(v) for v in p), quat))  # type: ignore[arg-type]
    if sorted(storages) != list(range(1, count + 1)):
        raise ConfigError(f"{where} [storages]", f"storages must be numbered 1 to {count}, got {sorted(storages)}")

    mo = raw.get("motion", {})
    motion = Motion(
        approach_height=float(mo.get("approach_height", 0.12)),
        path_speed=float(mo.get("path_speed", 0.10)),
        transfer_speed_fraction=float(mo.get("transfer_speed_fraction", 0.6)),
        settle_s=float(mo.get("settle_s", 0.3)),
        standoff=float(mo.get("standoff", 0.03)),
        approach_speed=float(mo.get("approach_speed", 0.05)),
        transits=str(mo.get("transits", "planned")),
    )
    if motion.transits not in ("planned", "direct"):
        raise ConfigError(f"{where} [motion]", f"transits must be 'planned' or 'direct', got {motion.transits!r}")
    if not (0.0 < motion.standoff <= 0.2 and 0.0 < motion.approach_speed <= 0.5):
        raise ConfigError(f"{where} [motion]", "standoff must be in (0, 0.2] m and approach_speed in (0, 0.5] m/s, "
                                               f"got {motion.standoff} and {motion.approach_speed}")

    robot_file = cdir / str(c.get("robot", "robot.toml"))
    robot_config = _read_toml(robot_file) if robot_file.exists() else {}

    shoes_dir = cdir / str(c.get("shoes", "shoes"))
    shoe_models: dict[str, dict[str, Any]] = {}
    if shoes_dir.is_dir():
        for f in sorted(shoes_dir.glob("*.toml")):
            d = _read_toml(f)
            name = str(d.get("model", {}).get("name", f.stem))
            d["_file"] = str(f)
            shoe_models[name] = d

    fmus_file = cdir / str(c.get("fmus", "fmus.toml"))
    fmus_config = _read_toml(fmus_file) if fmus_file.exists() else {}

    return Cell(
        config_dir=cdir,
        cell_id=str(c.get("id", "cell-1")),
        prefix=str(c.get("prefix", "ipp/finishing")).strip("/"),
        zenoh=zenoh,
        gripper=gripper,
        machines=machines,
        tools=tools,
        storages=tuple(storages[i] for i in sorted(storages)),
        transfer=_pose(raw.get("transfer", {"position": [0, 0, 0]}), f"{where} [transfer]"),
        motion=motion,
        drying_max_wait_factor=float(raw.get("drying", {}).get("max_wait_factor", 3.0)),
        sim=dict(raw.get("sim", {})),
        robot_config=robot_config,
        shoe_models=shoe_models,
        plans_dir=cdir / str(c.get("plans", "plans")),
        fmus_config=fmus_config,
        raw=raw,
        planner=_planner(raw.get("planner", {}), f"{where} [planner]"),
    )


def _planner(d: Mapping[str, Any], where: str) -> PlannerSettings:
    try:
        workers = int(d.get("workers", 0))
    except (TypeError, ValueError):
        raise ConfigError(where, "workers must be a whole number (0: one a spare core)") from None
    if workers < 0:
        raise ConfigError(where, f"workers must be 0 (one a spare core) or more, not {workers}")
    return PlannerSettings(workers=workers)


def T_from_quat_pos(quaternion: tuple[float, ...], position: tuple[float, ...]) -> np.ndarray:
    """4x4 transform from a [w, x, y, z] quaternion and a position."""
    return transform(quat_to_matrix(quaternion), position)
