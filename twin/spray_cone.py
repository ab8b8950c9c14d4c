"""Where the spray gun's cone lands: on the shoe, on the booth's inside, or somewhere it should not.

The gun sprays a cone of full apex angle `cone_deg` ([tools.spray-gun]) from its nozzle
(`centre`) along its `axis`. `SprayCone.rays` samples the cone evenly by solid angle
(a Fibonacci spiral in the cone's cap: each ray stands for the same solid angle), and
`trace` follows every ray to the first body it meets. A ray's paint is well spent on the
shoe; on the booth's walls, roof and tray it is overspray the booth is built for; on
anything else (the gripper, the robot's wrist) or leaving the booth through its opening
(hitting nothing) it is not.

Meshes are trimesh meshes in one frame (the robot's base, as `booth_meshes` and
`check_spray` build them). numpy and trimesh only; no PyBullet.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import trimesh

from twin.cell import Body, Cell
from twin.geometry import frame_from_z, transform

__all__ = [
    "SprayCone",
    "ConeHits",
    "body_mesh",
    "booth_meshes",
    "robot_meshes",
    "trace",
    "check_spray",
]

_GOLDEN = np.pi * (3.0 - np.sqrt(5.0))  # the golden angle [rad]


@dataclass(frozen=True)
class SprayCone:
    """The spray cone: `apex` (the nozzle) and unit `axis` in one frame, `cone_deg` its full apex angle."""

    apex: np.ndarray
    axis: np.ndarray
    cone_deg: float

    def __post_init__(self) -> None:
        a = np.asarray(self.axis, dtype=float)
        object.__setattr__(self, "apex", np.asarray(self.apex, dtype=float))
        object.__setattr__(self, "axis", a / np.linalg.norm(a))
        if not 0.0 < float(self.cone_deg) < 180.0:
            raise ValueError(f"cone_deg must lie between 0 and 180, not {self.cone_deg}")

    @property
    def half_angle(self) -> float:
        """[rad] half the apex angle."""
        return float(np.radians(self.cone_deg) / 2.0)

    def solid_angle(self) -> float:
        """[sr] 2 pi (1 - cos(half angle))."""
        return float(2.0 * np.pi * (1.0 - np.cos(self.half_angle)))

    def rays(self, n: int = 2000) -> tuple[np.ndarray, np.ndarray]:
        """(origins (n, 3), unit directions (n, 3)): n rays each standing for an equal share of the solid angle."""
        if n < 1:
            raise ValueError("at least one ray")
        i = np.arange(n) + 0.5
        cos_t = 1.0 - i / n * (1.0 - np.cos(self.half_angle))  # uniform in cos(theta): equal solid angle
        sin_t = np.sqrt(np.maximum(1.0 - cos_t**2, 0.0))
        az = i * _GOLDEN
        local = np.column_stack([sin_t * np.cos(az), sin_t * np.sin(az), cos_t])
        d = local @ frame_from_z(self.axis).T
        return np.repeat(self.apex[None], n, axis=0), d

    @classmethod
    def from_cell(cls, cell: Cell, tool: str = "spray-gun") -> SprayCone:
        """The gun's cone in the robot base frame (nozzle `centre`, `axis`, `cone_deg` of the tool)."""
        t = cell.tool(tool)
        if t.kind != "spray":
            raise ValueError(f"{tool} is a {t.kind}, not a spray gun")
        T = cell.machine(t.machine).T_base_machine()
        apex = T[:3, :3] @ np.asarray(t.centre) + T[:3, 3]
        return cls(apex, T[:3, :3] @ np.asarray(t.axis), float(t.params.get("cone_deg", 30.0)))


@dataclass(frozen=True)
class ConeHits:
    """Where the rays of one cone went first: counts of rays."""

    rays: int
    shoe: int  # the shoe
    inside: int  # the booth's inside (walls, roof, tray) without touching the shoe first
    others: Mapping[str, int] = field(default_factory=dict)  # other bodies by name (gripper, robot links)
    escaped: int = 0  # nothing: out of the booth through its opening

    @property
    def hit_fraction(self) -> float:
        """The share of the cone (by solid angle) that lands on the shoe first."""
        return self.shoe / self.rays

    @property
    def clean(self) -> bool:
        """Every ray ends on the shoe or inside the booth: none on another body, none out of the opening."""
        return not any(self.others.values()) and self.escaped == 0

    def describe(self) -> str:
        parts = [f"{self.hit_fraction:.0%} on the shoe", f"{self.inside / self.rays:.0%} inside the booth"]
        parts += [f"{v / self.rays:.1%} on {k}" for k, v in sorted(self.others.items()) if v]
        if self.escaped:
            parts.append(f"{self.escaped / self.rays:.1%} out of the opening")
        return ", ".join(parts)


def _first_hits(mesh: trimesh.Trimesh, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """(n,) distance along each ray to its first hit on `mesh` (inf: none)."""
    out = np.full(len(origins), np.inf)
    loc, idx, _ = mesh.ray.intersects_location(origins, dirs, multiple_hits=False)
    if len(idx):
        d = np.einsum("ij,ij->i", loc - origins[idx], dirs[idx])
        np.minimum.at(out, idx, d)
    return out


def trace(
    cone: SprayCone,
    shoe: trimesh.Trimesh | None,
    booth: Mapping[str, trimesh.Trimesh],
    others: Mapping[str, trimesh.Trimesh] | None = None,
    n: int = 2000,
) -> ConeHits:
    """Follow n rays of `cone` to the first of the shoe, the booth's inside (`booth`: its walls, roof and
    tray) and `others` (all in one frame). A ray from a nozzle inside the booth meets a wall only on its
    inside unless it left through the opening first, and then it meets nothing of the booth again."""
    o, d = cone.rays(n)
    names: list[str] = []
    dist: list[np.ndarray] = []
    groups: list[str] = []
    if shoe is not None:
        names.append("shoe")
        groups.append("shoe")
        dist.append(_first_hits(shoe, o, d))
    for k, m in booth.items():
        names.append(k)
        groups.append("inside")
        dist.append(_first_hits(m, o, d))
    for k, m in (others or {}).items():
        names.append(k)
        groups.append("other")
        dist.append(_first_hits(m, o, d))
    if not dist:
        return ConeHits(n, 0, 0, {}, n)
    D = np.vstack(dist)
    first = np.argmin(D, axis=0)
    hit = np.isfinite(D[first, np.arange(n)])
    count = np.bincount(first[hit], minlength=len(names))
    shoe_n = int(sum(c for c, g in zip(count, groups, strict=True) if g == "shoe"))
    inside_n = int(sum(c for c, g in zip(count, groups, strict=True) if g == "inside"))
    other = {nm: int(c) for nm, c, g in zip(names, count, groups, strict=True) if g == "other"}
    return ConeHits(n, shoe_n, inside_n, other, int((~hit).sum()))


def body_mesh(body: Body, T_base_machine: np.ndarray) -> trimesh.Trimesh:
    """A machine body (box or cylinder, machine frame) as a closed mesh in the base frame."""
    if body.kind == "box":
        T = T_base_machine @ transform(np.eye(3), body.position)
        return trimesh.creation.box(extents=body.size, transform=T)
    radius, length = body.size
    T = T_base_machine @ transform(frame_from_z(body.axis), body.position)
    return trimesh.creation.cylinder(radius=radius, height=length, transform=T, sections=48)


def booth_meshes(cell: Cell, machine: str = "spray-cabin", inside: bool = True) -> dict[str, trimesh.Trimesh]:
    """The booth's walls, roof and tray (`inside`; else the machine's other bodies, e.g. its stand) as meshes
    in the base frame, by `<machine>/<body>`."""
    m = cell.machine(machine)
    T = m.T_base_machine()
    return {f"{machine}/{b.name}": body_mesh(b, T) for b in m.bodies if bool(b.part_of) == inside}


def robot_meshes(cell: Cell, robot: object, q: Sequence[float]) -> dict[str, trimesh.Trimesh]:
    """The robot's link primitives and the gripper at joints q, as meshes in the base frame.

    `robot` is a `twin.robot.Robot` (anything with `link_shapes(q)` and `fk(q)`).
    """
    out: dict[str, trimesh.Trimesh] = {}
    for s in robot.link_shapes(q):  # type: ignore[attr-defined]
        if s.kind == "box":
            out[f"robot:{s.link}/{s.shape.name}"] = trimesh.creation.box(extents=s.size, transform=s.T_base_shape)
        else:
            r, h = s.size
            out[f"robot:{s.link}/{s.shape.name}"] = trimesh.creation.cylinder(
                radius=r, height=h, transform=s.T_base_shape, sections=32)
    T_bf = np.asarray(robot.fk(q))  # type: ignore[attr-defined]
    T_fs = cell.T_flange_shoe()
    length = float(np.linalg.norm(T_fs[:3, 3]))
    if length > 1e-6:
        T_g = T_bf @ transform(frame_from_z(T_fs[:3, 3]), T_fs[:3, 3] / 2.0)
        out["gripper"] = trimesh.creation.cylinder(radius=cell.gripper.radius, height=length, transform=T_g,
                                                   sections=32)
    return out


def check_spray(
    cell: Cell,
    shoe: trimesh.Trimesh,
    T_base_shoe: np.ndarray,
    others: Mapping[str, trimesh.Trimesh] | None = None,
    n: int = 2000,
    tool: str = "spray-gun",
) -> ConeHits:
    """The gun's cone against a shoe mesh (shoe frame) at `T_base_shoe`, the booth and `others` (base frame).

    The booth's machine's other bodies (its stand) count among `others`.
    """
    placed = shoe.copy()
    placed.apply_transform(np.asarray(T_base_shoe, dtype=float))
    machine = cell.tool(tool).machine
    rest = {**booth_meshes(cell, machine, inside=False), **(others or {})}
    return trace(SprayCone.from_cell(cell, tool), placed, booth_meshes(cell, machine), rest, n)
