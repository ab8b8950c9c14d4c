"""A trajectory template projected onto one shoe: what the trajectory generator consumes.

Points and normals are in the shoe's frame (metres; normals outward and unit). The
orientation offsets are the three angles of the paper's figure 8, applied in the path
frame of each point (see `ProjectedPath.frames`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["ProjectedPath", "path_frames", "resample_polyline", "rpy_matrix"]


def rpy_matrix(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """Rz(yaw) @ Ry(pitch) @ Rx(roll), angles in degrees."""
    r, p, y = np.radians([roll_deg, pitch_deg, yaw_deg])
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def resample_polyline(points: np.ndarray, spacing: float) -> tuple[np.ndarray, float]:
    """Points at even arc-length spacing along a polyline, both ends kept.

    Returns the points and the spacing actually used (the polyline's length divided
    by the whole number of steps closest to `length / spacing`).
    """
    p = np.asarray(points, dtype=float)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-12])
    p = p[keep]
    if len(p) < 2:
        return p.copy(), 0.0
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    length = float(s[-1])
    steps = max(1, int(round(length / spacing)))
    t = np.linspace(0.0, length, steps + 1)
    out = np.column_stack([np.interp(t, s, p[:, k]) for k in range(3)])
    return out, length / steps


def path_frames(points: np.ndarray, normals: np.ndarray, rpy_deg: tuple[float, float, float]) -> np.ndarray:
    """(N, 3, 3) rotations, columns x, y, z: z the outward normal, x the path's direction
    in the tangent plane, y = z x x; then turned by the orientation offsets."""
    p = np.asarray(points, dtype=float)
    n = np.asarray(normals, dtype=float)
    t = np.gradient(p, axis=0) if len(p) > 1 else np.tile([1.0, 0.0, 0.0], (len(p), 1))
    t = t - np.einsum("ij,ij->i", t, n)[:, None] * n
    bad = np.linalg.norm(t, axis=1) < 1e-12
    if np.any(bad):  # a tangent along the normal: any perpendicular will do
        alt = np.cross(n[bad], [0.0, 0.0, 1.0])
        alt[np.linalg.norm(alt, axis=1) < 1e-9] = [1.0, 0.0, 0.0]
        t[bad] = alt
    x = t / np.linalg.norm(t, axis=1)[:, None]
    y = np.cross(n, x)
    R = np.stack([x, y, n], axis=2)
    return R @ rpy_matrix(*rpy_deg)


@dataclass(frozen=True, eq=False)
class ProjectedPath:
    """One template on one shoe surface.

    `coverage` is the fraction of the template's samples whose ray hit the surface
    (facing the right way, continuing the path: `twin.templates.project`);
    `spacing` the even distance between consecutive points; `orientation_rpy_deg`
    (roll, pitch, yaw) turns the tool away from 'tool axis along the normal'.
    """

    name: str
    points: np.ndarray  # (N, 3), shoe frame
    normals: np.ndarray  # (N, 3), outward unit, shoe frame
    spacing: float
    coverage: float
    orientation_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tools: tuple[str, ...] = field(default=())  # the tools the template suits
    tool_rpy_deg: tuple[tuple[str, tuple[float, float, float]], ...] = field(default=())  # (tool, angles) overrides

    def __post_init__(self) -> None:
        for name in ("points", "normals"):
            a = np.array(getattr(self, name), dtype=float)
            if a.ndim != 2 or a.shape[1] != 3:
                raise ValueError(f"ProjectedPath.{name} must be an (N, 3) array, got shape {a.shape}")
            a.flags.writeable = False
            object.__setattr__(self, name, a)
        if self.points.shape != self.normals.shape:
            raise ValueError("ProjectedPath.points and normals must have the same shape")

    def __len__(self) -> int:
        return len(self.points)

    def arc_length(self) -> float:
        """The path's length along its points [m]."""
        return float(np.sum(np.linalg.norm(np.diff(self.points, axis=0), axis=1)))

    def rpy_for(self, tool: str | None) -> tuple[float, float, float]:
        """The (roll, pitch, yaw) [deg] the template gives `tool` (its own angles where it has them)."""
        return dict(self.tool_rpy_deg).get(tool, self.orientation_rpy_deg) if tool else self.orientation_rpy_deg

    def frames(self, tool: str | None = None) -> np.ndarray:
        """(N, 3, 3) rotations in the shoe frame: column z the normal turned by the template's angles
        (`tool`'s own where the template has them), x the path direction in the tangent plane
        (see `path_frames`)."""
        return path_frames(self.points, self.normals, self.rpy_for(tool))

    def mirrored(self) -> ProjectedPath:
        """The same path on the mirror shoe (y -> -y); roll and yaw change sign so that the
        tool turns as the mirror image of the original (`frames` mirrors too)."""
        m = np.array([1.0, -1.0, 1.0])

        def mirror(rpy: tuple[float, float, float]) -> tuple[float, float, float]:
            r, p, y = rpy
            return (0.0 - r, p, 0.0 - y)

        return ProjectedPath(
            self.name, self.points * m, self.normals * m, self.spacing, self.coverage,
            mirror(self.orientation_rpy_deg), self.tools, tuple((t, mirror(a)) for t, a in self.tool_rpy_deg),
        )

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "spacing": self.spacing,
            "coverage": self.coverage,
            "arc_length": self.arc_length(),
            "orientation_rpy_deg": list(self.orientation_rpy_deg),
            "tool_rpy_deg": {t: list(a) for t, a in self.tool_rpy_deg},
            "tools": list(self.tools),
            "points": self.points.tolist(),
            "normals": self.normals.tolist(),
        }
