"""The parametric last of a shoe model, at any size, left or right.

The last is a sweep of superelliptic cross-sections along the length: plan-view width,
sole and top profiles (fractions of the last's length, editable in the model's `[last]`
table, drawn at the canonical size 42) with rounded heel and toe caps, the top clipped
flat at z = 0 where the opening is. Other sizes are graded as a last-maker grades
(`twin.shoes.grading`): the length follows the Paris point, `size_eu * paris_point_mm +
toe_allowance_mm`; the widths and the girths take their own, smaller steps (the
model's `[grading]` table); the heel height and toe spring stay the same. In the shoe's
frame, metres.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh
from scipy.interpolate import PchipInterpolator

from twin.errors import ConfigError
from twin.shoes.grading import Grading
from twin.shoes.sizing import CANONICAL_SIZE_EU, mirror_y, validate_side, validate_size

__all__ = ["LastParams", "make_last", "cached_last"]


def _profile(table: Mapping[str, Any], key: str, default: list[list[float]], where: str) -> np.ndarray:
    raw = table.get(key, default)
    try:
        a = np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(where, f"{key!r} must be a list of [u, value] pairs") from None
    if a.ndim != 2 or a.shape[1] != 2 or len(a) < 2:
        raise ConfigError(where, f"{key!r} must be a list of at least two [u, value] pairs")
    if np.any(np.diff(a[:, 0]) <= 0) or a[0, 0] > 0 or a[-1, 0] < 1:
        raise ConfigError(where, f"{key!r}: u must increase and span 0 to 1 (heel to toe)")
    return a


@dataclass(frozen=True)
class LastParams:
    """The `[last]` table of a shoe model. Profiles are [u, value/L] pairs, u from heel (0) to toe (1)."""

    paris_point_mm: float
    toe_allowance_mm: float
    width: tuple[tuple[float, float], ...]  # full plan-view width
    sole: tuple[tuple[float, float], ...]  # z of the sole
    top: tuple[tuple[float, float], ...]  # z of the top; clipped at 0 (the opening)
    centre_y: tuple[tuple[float, float], ...]  # the toe's medial offset
    heel_round: float  # length of the heel cap, fraction of L
    toe_round: float
    exponent_top: tuple[tuple[float, float], ...]  # superellipse exponents of the cross-section, along u
    exponent_bottom: tuple[tuple[float, float], ...]
    rings: int  # cross-sections along the length
    around: int  # vertices around a cross-section

    @classmethod
    def from_table(cls, table: Mapping[str, Any], where: str = "[last]") -> LastParams:
        kind = str(table.get("kind", "parametric"))
        if kind != "parametric":
            raise ConfigError(where, f"last kind {kind!r} is not known; only 'parametric'")

        def prof(key: str, default: list[list[float]]) -> tuple[tuple[float, float], ...]:
            return tuple((float(u), float(v)) for u, v in _profile(table, key, default, where))

        def number_or_prof(key: str, default: float) -> tuple[tuple[float, float], ...]:
            raw = table.get(key, default)
            if isinstance(raw, (int, float)) and not isinstance(raw, bool):
                return ((0.0, float(raw)), (1.0, float(raw)))
            return prof(key, [[0.0, default], [1.0, default]])

        p = cls(
            paris_point_mm=float(table.get("paris_point_mm", 20.0 / 3.0)),
            toe_allowance_mm=float(table.get("toe_allowance_mm", 10.0)),
            width=prof("width", [[0, 0.22], [0.3, 0.255], [0.68, 0.355], [1, 0.22]]),
            sole=prof("sole", [[0, -0.29], [0.68, -0.36], [1, -0.32]]),
            top=prof("top", [[0, 0.02], [0.4, 0.02], [0.7, -0.15], [1, -0.23]]),
            centre_y=prof("centre_y", [[0, 0.0], [1, 0.0]]),
            heel_round=float(table.get("heel_round", 0.06)),
            toe_round=float(table.get("toe_round", 0.12)),
            exponent_top=number_or_prof("exponent_top", 2.4),
            exponent_bottom=number_or_prof("exponent_bottom", 4.0),
            rings=int(table.get("rings", 160)),
            around=int(table.get("around", 64)),
        )
        if not (0 < p.heel_round < 0.5 and 0 < p.toe_round < 0.5):
            raise ConfigError(where, "heel_round and toe_round must lie between 0 and 0.5")
        if min(v for _, v in p.exponent_top + p.exponent_bottom) < 1.0:
            raise ConfigError(where, "the section exponents must be at least 1")
        if not (8 <= p.rings <= 400 and 8 <= p.around <= 400):
            raise ConfigError(where, "rings and around must lie between 8 and 400")
        if p.paris_point_mm <= 0:
            raise ConfigError(where, "paris_point_mm must be positive")
        return p

    def length_m(self, size_eu: float) -> float:
        return (size_eu * self.paris_point_mm + self.toe_allowance_mm) / 1000.0


def _build_last(p: LastParams, size_eu: float, grading: Grading | None = None) -> trimesh.Trimesh:
    """The right last of `size_eu`, graded from the canonical size, watertight, faces wound outward.

    The profiles give the canonical last (size 42, fractions of its length). At another
    size: x stretches with the length (Paris point); every width (and the toe's medial
    offset) by the width factor, so that the ball width takes the grading's width step;
    every cross-section's height by the height factor, so that the ball girth takes the
    girth step; the sole's rise above its lowest point (heel pitch, toe spring) stays
    the same in millimetres.
    """
    g = grading if grading is not None else Grading()
    L0, L = p.length_m(CANONICAL_SIZE_EU), p.length_m(size_eu)
    k = np.arange(1, p.rings + 1) / (p.rings + 1)
    u = (1.0 - np.cos(np.pi * k)) / 2.0  # dense near the heel and the toe caps

    def curve(prof: tuple[tuple[float, float], ...], scale: float = L0) -> np.ndarray:
        a = np.asarray(prof)
        return PchipInterpolator(a[:, 0], a[:, 1])(u) * scale

    half_w, z_sole, z_top, y_c = curve(p.width) / 2, curve(p.sole), curve(p.top), curve(p.centre_y)
    env = np.ones_like(u)
    h, t = u < p.heel_round, u > 1 - p.toe_round
    env[h] = np.sqrt(1 - ((p.heel_round - u[h]) / p.heel_round) ** 2)
    env[t] = np.sqrt(1 - ((u[t] - 1 + p.toe_round) / p.toe_round) ** 2)
    height = z_top - z_sole  # canonical, unclipped
    half_w = half_w * env

    theta = np.linspace(0.0, 2 * np.pi, p.around, endpoint=False)
    c, s = np.cos(theta), np.sin(theta)
    n = np.where(s[None, :] >= 0, curve(p.exponent_top, 1.0)[:, None], curve(p.exponent_bottom, 1.0)[:, None])
    cy = np.sign(c) * np.abs(c) ** (2 / n)  # (rings, around)
    sz = np.sign(s) * np.abs(s) ** (2 / n)

    # grading: the ball is the widest section
    ball = int(np.argmax(half_w))
    ky = g.width_factor(size_eu, CANONICAL_SIZE_EU, 2.0 * half_w[ball])
    kz = g.height_factor(size_eu, CANONICAL_SIZE_EU, half_w[ball] * cy[ball], height[ball] / 2 * env[ball] * sz[ball],
                         ky) if size_eu != CANONICAL_SIZE_EU else 1.0
    tread = float(z_sole.min())
    rise = z_sole - tread  # heel pitch and toe spring: kept in millimetres
    z_sole = kz * tread + rise
    height = kz * height
    half_w, y_c = ky * half_w, ky * y_c

    z_mid = z_sole + height / 2
    half_h = height / 2 * env
    x = np.repeat(u * L, p.around)
    y = (y_c[:, None] + half_w[:, None] * cy).ravel()
    z = np.minimum(z_mid[:, None] + half_h[:, None] * sz, 0.0).ravel()
    verts = np.column_stack([x, y, z])
    heel = [0.0, y_c[0], z_mid[0]]
    toe = [L, y_c[-1], z_mid[-1]]
    verts = np.vstack([verts, heel, toe])
    i_heel, i_toe = len(verts) - 2, len(verts) - 1

    m = p.around
    j = np.arange(m)
    jn = (j + 1) % m
    faces = []
    for r in range(p.rings - 1):
        a, b = r * m + j, (r + 1) * m + j
        an, bn = r * m + jn, (r + 1) * m + jn
        faces.append(np.column_stack([a, an, bn]))
        faces.append(np.column_stack([a, bn, b]))
    last = (p.rings - 1) * m
    faces.append(np.column_stack([np.full(m, i_heel), jn, j]))
    faces.append(np.column_stack([np.full(m, i_toe), last + j, last + jn]))
    mesh = trimesh.Trimesh(verts, np.vstack(faces), process=False)
    if mesh.volume < 0:
        mesh.invert()

    # put the origin at the centre of the flat opening
    cap = verts[:, 2] >= -1e-9
    if not np.any(cap):
        raise ConfigError("[last]", "the top profile never reaches the opening (z >= 0 near the heel)")
    lo, hi = verts[cap, :2].min(axis=0), verts[cap, :2].max(axis=0)
    mesh.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, 0.0])
    return mesh


def _model_name(model: Mapping[str, Any]) -> str:
    return str(model.get("model", {}).get("name", "?"))


def _last_key(model: Mapping[str, Any]) -> str:
    d = {"name": _model_name(model), "last": model.get("last", {}), "grading": model.get("grading", {})}
    return json.dumps(d, sort_keys=True, default=str)


@functools.lru_cache(maxsize=128)
def _cached_last(key: str, size_eu: float, side: str) -> trimesh.Trimesh:
    d = json.loads(key)
    params = LastParams.from_table(d["last"], f"shoe model {d['name']!r} [last]")
    if side == "left":
        mesh = mirror_y(_cached_last(key, size_eu, "right"))
    else:
        grading = Grading.from_table(d["grading"], f"shoe model {d['name']!r} [grading]")
        mesh = _build_last(params, size_eu, grading)
    mesh.vertices.flags.writeable = False
    mesh.faces.flags.writeable = False
    return mesh


def cached_last(model: Mapping[str, Any], size_eu: float, side: str = "right") -> trimesh.Trimesh:
    """The shared, read-only last (do not modify it); `make_last` gives a private copy."""
    return _cached_last(_last_key(model), validate_size(size_eu), validate_side(side))


def make_last(model: Mapping[str, Any], size_eu: float, side: str = "right") -> trimesh.Trimesh:
    """The parametric last of a shoe model (its raw config table) at an EU size, left or right."""
    m = cached_last(model, size_eu, side)
    return trimesh.Trimesh(np.array(m.vertices), np.array(m.faces), process=False)
