"""Trajectory templates of a shoe model and their projection onto an actual shoe surface.

A template is drawn once on the canonical last (the model's right last of size 42)
as a list of waypoints in the shoe's frame (`[templates.<name>]` of the model's TOML).
Projecting it onto another surface (another size, graded as a last-maker grades, or a
user's mesh, first registered to the model's last at the order's size):

1. sample the waypoints' polyline finely and put each sample on the canonical
   surface (closest point), which gives it its normal;
2. map samples and normals from the canonical last's bounding box to the target's
   (per-axis ratio of the extents, since length, width and height grade by different
   steps; normals by the inverse ratio);
3. cast a ray along each sample's normal, both directions, up to `max_offset`; the
   nearest hit on a surface facing the same way is the sample's image; hits that
   would make the path jump (another part of the shoe) are dropped; the fraction
   of samples kept is the coverage;
4. resample the hits at even arc-length spacing and put every point back on the
   target surface, with its smooth (vertex-interpolated) outward normal.

The left shoe's paths are the mirror images of the right's.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from twin.errors import ConfigError, UnknownName
from twin.paths import ProjectedPath, resample_polyline
from twin.shoes import (
    CANONICAL_SIZE_EU,
    ShoeError,
    cached_last,
    registered_mesh,
    validate_side,
    validate_size,
)

__all__ = [
    "Template",
    "TemplateError",
    "TemplateMissError",
    "load_templates",
    "surface_points",
    "project",
    "project_all",
]

DEFAULT_SPACING = 0.005
DEFAULT_MAX_OFFSET = 0.04
_SNAP_STEPS = (0.25, 0.25, 1.0)  # resample-and-snap passes, in units of the spacing
_MIN_FACING = 0.2  # a hit's face normal . the ray's normal, at least
_JUMP_FACTOR = 3.0
_JUMP_SLACK = 0.005  # m
_MAX_SKIP = 4  # samples (of half the default spacing)
_MIN_TRACKING = 0.34  # cos of the largest angle between a step of the path and the template's


class TemplateError(ShoeError):
    """A template that cannot be put on a shoe surface."""


class TemplateMissError(TemplateError):
    def __init__(self, name: str, hits: int, samples: int) -> None:
        super().__init__(
            f"template {name!r} does not land on the shoe surface: {hits} of {samples} samples hit it; "
            "is the mesh in the last's frame (origin at the opening, x towards the toe, z up)?"
        )
        self.name = name
        self.hits = hits
        self.samples = samples


@dataclass(frozen=True, eq=False)
class Template:
    """A trajectory template on the canonical last (right, size 42), shoe frame."""

    name: str
    points: np.ndarray  # (K, 3) waypoints, near the canonical surface
    tools: tuple[str, ...]
    spacing: float
    orientation_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    max_offset: float = DEFAULT_MAX_OFFSET
    description: str = ""
    tool_rpy_deg: tuple[tuple[str, tuple[float, float, float]], ...] = ()  # a tool's own angles, where they differ

    @classmethod
    def from_table(cls, name: str, t: Mapping[str, Any], where: str) -> Template:
        try:
            pts = np.asarray(t["points"], dtype=float)
        except KeyError:
            raise ConfigError(where, "missing 'points' (a list of [x, y, z] on the canonical last)") from None
        except (TypeError, ValueError):
            raise ConfigError(where, "'points' must be a list of [x, y, z] numbers") from None
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
            raise ConfigError(where, "'points' must be at least two [x, y, z] points")
        if not np.all(np.isfinite(pts)) or np.max(np.abs(pts)) > 1.0:
            raise ConfigError(where, "'points' must be finite and in metres (within 1 m of the origin)")
        tools = t.get("tools", [])
        if not isinstance(tools, list) or not all(isinstance(x, str) for x in tools):
            raise ConfigError(where, "'tools' must be a list of tool names")
        spacing = float(t.get("spacing", DEFAULT_SPACING))
        if not 0.0005 <= spacing <= 0.05:
            raise ConfigError(where, f"'spacing' must lie between 0.0005 and 0.05 m, not {spacing}")
        max_offset = float(t.get("max_offset", DEFAULT_MAX_OFFSET))
        if not 0.001 <= max_offset <= 0.2:
            raise ConfigError(where, f"'max_offset' must lie between 0.001 and 0.2 m, not {max_offset}")
        rpy = tuple(float(t.get(k, 0.0)) for k in ("roll_deg", "pitch_deg", "yaw_deg"))
        if any(abs(a) > 180.0 for a in rpy):
            raise ConfigError(where, "roll_deg, pitch_deg and yaw_deg must lie between -180 and 180")
        pts.flags.writeable = False
        return cls(name, pts, tuple(tools), spacing, rpy, max_offset, str(t.get("description", "")),  # type: ignore[arg-type]
                   _tool_angles(t.get("tool_angles_deg", {}), tuple(tools), where))


def _tool_angles(raw: Any, tools: tuple[str, ...], where: str) -> tuple[tuple[str, tuple[float, float, float]], ...]:
    """`tool_angles_deg = { spray-gun = [roll, pitch, yaw] }`: a tool's own angles on this template."""
    if not isinstance(raw, Mapping):
        raise ConfigError(where, "'tool_angles_deg' must be a table { tool = [roll, pitch, yaw] }")
    out = []
    for tool, angles in raw.items():
        if tool not in tools:
            raise ConfigError(where, f"'tool_angles_deg' names {tool!r}, not among the template's tools {list(tools)}")
        try:
            rpy = tuple(float(a) for a in angles)
        except (TypeError, ValueError):
            raise ConfigError(where, f"'tool_angles_deg.{tool}' must be [roll, pitch, yaw] in degrees") from None
        if len(rpy) != 3 or any(abs(a) > 180.0 for a in rpy):
            raise ConfigError(where, f"'tool_angles_deg.{tool}' must be three angles between -180 and 180")
        out.append((str(tool), rpy))
    return tuple(out)  # type: ignore[return-value]


def load_templates(model_table: Mapping[str, Any]) -> dict[str, Template]:
    """The templates of a shoe model (its raw config table), by name, in file order."""
    where = str(model_table.get("_file", f"shoe model {model_table.get('model', {}).get('name', '?')!r}"))
    raw = model_table.get("templates", {})
    if not isinstance(raw, Mapping) or not raw:
        raise ConfigError(where, "the model has no [templates.<name>] tables")
    return {name: Template.from_table(name, t, f"{where} [templates.{name}]") for name, t in raw.items()}


# ----------------------------------------------------------------- surface helpers
def surface_points(mesh: trimesh.Trimesh, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The closest surface points, their smooth outward normals and the distances to them."""
    pts = np.asarray(points, dtype=float)
    closest, distance, tri = trimesh.proximity.closest_point(mesh, pts)
    corners = mesh.triangles[tri]
    bary = trimesh.triangles.points_to_barycentric(corners, closest)
    bary = np.clip(np.nan_to_num(bary, nan=1.0 / 3.0), 0.0, None)
    bary /= bary.sum(axis=1, keepdims=True)
    vn = mesh.vertex_normals[mesh.faces[tri]]  # (N, 3, 3)
    normals = np.einsum("ij,ijk->ik", bary, vn)
    norm = np.linalg.norm(normals, axis=1)
    weak = norm < 1e-6
    normals[weak] = mesh.face_normals[tri[weak]]
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    return closest, normals, distance


def _cast(mesh: trimesh.Trimesh, origins: np.ndarray, normals: np.ndarray, reach: float) -> np.ndarray:
    """The nearest surface point along +-normal within `reach` of each origin; NaN rows for misses.

    Only a surface facing the same way as the normal counts (not the inside of a far wall).
    """
    start = origins - normals * reach
    hits, ray, tri = mesh.ray.intersects_location(start, normals, multiple_hits=True)
    out = np.full_like(origins, np.nan)
    if len(hits) == 0:
        return out
    offset = np.abs(np.einsum("ij,ij->i", hits - start[ray], normals[ray]) - reach)
    facing = np.einsum("ij,ij->i", mesh.face_normals[tri], normals[ray]) > _MIN_FACING
    best = np.full(len(origins), np.inf)
    for h, r, d, ok in zip(hits, ray, offset, facing, strict=True):
        if ok and d <= reach and d < best[r]:
            best[r] = d
            out[r] = h
    return out


def _continuous(origins: np.ndarray, hits: np.ndarray) -> np.ndarray:
    """The largest set of hits, in order, each within reach of the last one kept and ahead of it.

    Consecutive kept hits lie at most `_JUMP_FACTOR` times their origins' distance
    (plus `_JUMP_SLACK`) apart, so a ray that reached another part of the shoe (the
    sole under the vamp, say) is dropped instead of making the path jump; and each
    lies ahead of the previous one, within `acos(_MIN_TRACKING)` of the template's
    direction, so rays that cross (round a sharper toe than the canonical's) do not
    make the path double back. A gap of more than `_MAX_SKIP` missed samples ends
    a run: the longest run is kept.
    """
    idx = np.flatnonzero(~np.isnan(hits[:, 0]))
    if len(idx) == 0:
        return np.zeros(len(hits), dtype=bool)
    h, o = hits[idx], origins[idx]
    count = np.ones(len(idx), dtype=int)
    prev = np.full(len(idx), -1)
    for j in range(1, len(idx)):
        gap = np.linalg.norm(h[:j] - h[j], axis=1)
        ok = gap <= _JUMP_FACTOR * np.linalg.norm(o[:j] - o[j], axis=1) + _JUMP_SLACK
        do = o[j] - o[:j]
        ahead = np.einsum("ij,ij->i", h[j] - h[:j], do)  # forward, as the template goes
        ok &= ahead > _MIN_TRACKING * gap * np.linalg.norm(do, axis=1)
        ok &= idx[j] - idx[:j] <= _MAX_SKIP + 1  # bridge short gaps only
        if np.any(ok):
            i = int(np.argmax(np.where(ok, count[:j], 0)))
            count[j], prev[j] = count[i] + 1, i
    keep = np.zeros(len(hits), dtype=bool)
    j = int(np.argmax(count))
    while j >= 0:
        keep[idx[j]] = True
        j = int(prev[j])
    return keep


def _smooth(points: np.ndarray, passes: int = 2) -> np.ndarray:
    """A light [1/4, 1/2, 1/4] smoothing of a polyline's inner points (the ends stay)."""
    p = np.array(points, dtype=float)
    for _ in range(passes if len(p) > 2 else 0):
        p[1:-1] = 0.25 * p[:-2] + 0.5 * p[1:-1] + 0.25 * p[2:]
    return p


def project(template: Template, mesh: trimesh.Trimesh, canonical_mesh: trimesh.Trimesh) -> ProjectedPath:
    """The template on `mesh` (shoe frame), from its definition on `canonical_mesh`."""
    samples, _ = resample_polyline(template.points, min(template.spacing, DEFAULT_SPACING) / 2)
    on_canon, n_canon, _ = surface_points(canonical_mesh, samples)

    lo_c, hi_c = canonical_mesh.bounds
    lo_t, hi_t = mesh.bounds
    scale = (hi_t - lo_t) / (hi_c - lo_c)
    origins = (lo_t + hi_t) / 2 + (on_canon - (lo_c + hi_c) / 2) * scale
    dirs = n_canon / scale
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]

    hits = _cast(mesh, origins, dirs, template.max_offset * float(np.mean(scale)))
    hit = _continuous(origins, hits)
    if hit.sum() < 2:
        raise TemplateMissError(template.name, int(hit.sum()), len(samples))
    pts = _smooth(hits[hit])
    spacing = template.spacing
    for step in _SNAP_STEPS:  # fine passes first: the polyline hugs the surface before the last
        pts, spacing = resample_polyline(pts, template.spacing * step)
        pts, normals, _ = surface_points(mesh, pts)
    return ProjectedPath(
        name=template.name,
        points=pts,
        normals=normals,
        spacing=spacing,
        coverage=float(hit.mean()),
        orientation_rpy_deg=template.orientation_rpy_deg,
        tools=template.tools,
        tool_rpy_deg=template.tool_rpy_deg,
    )


# ----------------------------------------------------------------- the service's entry point
def _model_key(table: Mapping[str, Any]) -> str:
    keep = {k: v for k, v in table.items() if not str(k).startswith("_")}
    return json.dumps(keep, sort_keys=True, default=str)


@functools.lru_cache(maxsize=1024)
def _projected(model_key: str, size_eu: float, mesh_key: tuple[str, int] | None, name: str) -> ProjectedPath:
    table = json.loads(model_key)
    template = load_templates(table)[name]
    canonical = cached_last(table, CANONICAL_SIZE_EU, "right")
    if mesh_key is None:
        target = cached_last(table, size_eu, "right")
    else:
        target = registered_mesh(table, size_eu, mesh_key[0]).mesh
    return project(template, target, canonical)


def project_all(
    cell: Any,
    model: str,
    size_eu: float,
    side: str = "right",
    mesh_path: str | Path | None = None,
    names: Iterable[str] | None = None,
) -> dict[str, ProjectedPath]:
    """Every template of `model` (or those `names`), projected onto the shoe; cached.

    The surface is the model's last at `size_eu`, or the user's mesh (the right shoe, in
    any frame) registered to that last when `mesh_path` is given (`MeshFitError` when it
    does not fit); the left shoe's paths are the mirror images.
    """
    table = cell.shoe_model(model)
    size = validate_size(size_eu)
    side = validate_side(side)
    templates = load_templates(table)
    wanted = list(templates) if names is None else list(names)
    for n in wanted:
        if n not in templates:
            raise UnknownName(f"template of shoe model {model!r}", n, list(templates))
    mesh_key = None
    if mesh_path is not None:
        p = Path(mesh_path)
        registered_mesh(table, size, p)  # validates and registers the file; raises a ShoeError subclass
        p = p.resolve()
        mesh_key = (str(p), p.stat().st_mtime_ns)
    key = _model_key(table)
    out = {}
    for n in wanted:
        path = _projected(key, size, mesh_key, n)
        out[n] = path.mirrored() if side == "left" else path
    return out
