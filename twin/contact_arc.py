"""Where on a felt roller's circumference a shoe can be pressed: the usable contact arc.

A brushing machine covers its rollers with a hood, a suction duct and a wax unit; the
felt is exposed only over part of its circumference. The optimiser's free contact angle
phi (paper section 8) must stay where the shoe can reach the felt, and that follows from
the machine's bodies.

Angles are phi as `twin.optimiser.tasks.ToolContact.frames` turns the nominal contact
frame: about the roller's axis y, the contact direction at phi being
`cos(phi) z0 + sin(phi) x0`, with z0 the nominal contact direction (from the roller's
centre towards the shoe) and x0 = y x z0. With the axis along +y and z0 = -x (towards
the robot) phi = +90 deg is the top of the roller and -90 deg its underside.

The shoe is modelled locally as a cylinder of radius `shoe_radius` parallel to the
roller's axis, as long as the felt is wide (with rounded ends: a capsule), touching the
felt at phi from outside: phi is usable where it stays at least `clearance` away from
every obstacle. The
shoe's own curvature is the margin: a flat shoe (large radius) must stay further from a
hood's edge than a tightly curved toe. Obstacles are the machine's boxes and cylinders
in the machine frame (boxes along the machine's axes, cylinders along their `axis`).
Only numpy; no PyBullet.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = ["Obstacle", "contact_direction_at", "usable_arc", "blocked"]

_STEP_DEG = 1.0  # coarse scan of the circumference
_TOL_DEG = 0.01  # bisection of each end of the arc
_SEARCH = 30  # golden-section steps along the shoe's segment (to 0.618^30, 5e-7, of the felt's width)


@dataclass(frozen=True)
class Obstacle:
    """A box (`size` = sx, sy, sz, along the frame's axes) or a cylinder (`size` = radius, length, along `axis`)."""

    kind: str
    size: tuple[float, ...]
    position: tuple[float, float, float]
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)


def _frame(axis: Sequence[float], contact_direction: Sequence[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x0, y, z0) of the nominal contact frame, as `twin.cell.Tool.T_machine_contact` builds it."""
    z0 = np.asarray(contact_direction, dtype=float)
    z0 = z0 / np.linalg.norm(z0)
    y = np.asarray(axis, dtype=float)
    y = y - np.dot(y, z0) * z0
    y = y / np.linalg.norm(y)
    return np.cross(y, z0), y, z0


def contact_direction_at(axis: Sequence[float], contact_direction: Sequence[float], phi: np.ndarray) -> np.ndarray:
    """(N, 3) unit contact directions at angles phi (N,) [rad]: cos(phi) z0 + sin(phi) x0."""
    x0, _, z0 = _frame(axis, contact_direction)
    phi = np.atleast_1d(np.asarray(phi, dtype=float))
    return np.cos(phi)[:, None] * z0 + np.sin(phi)[:, None] * x0


def _distance(p: np.ndarray, ob: Obstacle) -> np.ndarray:
    """Signed distance of points p (..., 3) to a solid box or cylinder (negative inside: the depth)."""
    c = np.asarray(ob.position, dtype=float)
    if ob.kind == "box":
        half = np.asarray(ob.size, dtype=float) / 2.0
        q = np.abs(p - c) - half
        return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)
    radius, length = ob.size
    a = np.asarray(ob.axis, dtype=float)
    a = a / np.linalg.norm(a)
    d = p - c
    t = d @ a
    q = np.stack([np.linalg.norm(d - t[..., None] * a, axis=-1) - radius, np.abs(t) - length / 2.0], axis=-1)
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)


def _segment_distance(mid: np.ndarray, y: np.ndarray, half: float, ob: Obstacle) -> np.ndarray:
    """(N,) least signed distance to `ob` of the segments mid + t y, |t| <= half.

    The signed distance to a convex body is convex along a line: a golden-section search on t.
    """
    lo = np.full(len(mid), -half)
    hi = np.full(len(mid), half)
    g = (np.sqrt(5.0) - 1.0) / 2.0
    for _ in range(_SEARCH):
        a = hi - g * (hi - lo)
        b = lo + g * (hi - lo)
        fa = _distance(mid + a[:, None] * y, ob)
        fb = _distance(mid + b[:, None] * y, ob)
        left = fa <= fb
        hi = np.where(left, b, hi)
        lo = np.where(left, lo, a)
    t = 0.5 * (lo + hi)
    ends = np.minimum(_distance(mid - half * y, ob), _distance(mid + half * y, ob))
    return np.minimum(_distance(mid + t[:, None] * y, ob), ends)


def blocked(
    centre: Sequence[float], axis: Sequence[float], contact_direction: Sequence[float], radius: float, width: float,
    obstacles: Sequence[Obstacle], shoe_radius: float, clearance: float, phi: np.ndarray,
) -> np.ndarray:
    """(N,) bool: at which angles phi the shoe touching the felt comes within `clearance` of an obstacle.

    The shoe there is a capsule: radius `shoe_radius` round a segment as long as the felt is
    wide, parallel to the roller's axis at `radius + shoe_radius` from it; its distance to a
    convex body is the segment's distance less the radius (exact).
    """
    phi = np.atleast_1d(np.asarray(phi, dtype=float))
    _, y, _ = _frame(axis, contact_direction)
    d = contact_direction_at(axis, contact_direction, phi)
    mid = np.asarray(centre, dtype=float)[None] + (radius + shoe_radius) * d
    out = np.zeros(len(phi), dtype=bool)
    reach = float(np.hypot(radius + 2.0 * shoe_radius, width / 2.0)) + clearance  # the shoe's farthest point
    for ob in obstacles:
        if float(_distance(np.asarray(centre, dtype=float), ob)) > reach:
            continue  # too far from the roller for any shoe touching it
        out |= _segment_distance(mid, y, width / 2.0, ob) - shoe_radius < clearance
    return out


def _edge(free: float, stop: float, test) -> float:  # type: ignore[no-untyped-def]
    """Bisect between a free angle and a blocked one."""
    tol = np.radians(_TOL_DEG)
    while abs(stop - free) > tol:
        mid = 0.5 * (free + stop)
        if test(mid):
            stop = mid
        else:
            free = mid
    return free


@lru_cache(maxsize=256)
def _usable_arc_cached(
    centre: tuple[float, ...], axis: tuple[float, ...], contact_direction: tuple[float, ...], radius: float,
    width: float, obstacles: tuple[Obstacle, ...], shoe_radius: float, clearance: float,
) -> tuple[float, float]:
    def test(p: float) -> bool:
        return bool(blocked(centre, axis, contact_direction, radius, width, obstacles, shoe_radius, clearance,
                            np.array([p]))[0])

    if test(0.0):
        raise ValueError("the nominal contact itself is covered")
    step = np.radians(_STEP_DEG)
    grid = np.arange(step, 2.0 * np.pi + 1e-9, step)  # the whole way round, each way
    up = blocked(centre, axis, contact_direction, radius, width, obstacles, shoe_radius, clearance, grid)
    if not up.any():
        return -np.pi, np.pi
    down = blocked(centre, axis, contact_direction, radius, width, obstacles, shoe_radius, clearance, -grid)
    k, j = int(up.argmax()), int(down.argmax())
    hi = _edge(float(grid[k] - step), float(grid[k]), test)
    lo = -_edge(float(grid[j] - step), float(grid[j]), lambda p: test(-p))
    return float(lo), float(hi)


def usable_arc(
    centre: Sequence[float], axis: Sequence[float], contact_direction: Sequence[float], radius: float, width: float,
    obstacles: Sequence[Obstacle], shoe_radius: float, clearance: float = 0.0,
) -> tuple[float, float]:
    """(lower, upper) [rad]: the interval of phi round 0 where a shoe of `shoe_radius` can touch the felt.

    lower <= 0 <= upper. Raises ValueError when the nominal contact (phi = 0) is covered.
    """
    return _usable_arc_cached(
        tuple(float(v) for v in centre), tuple(float(v) for v in axis),
        tuple(float(v) for v in contact_direction), float(radius), float(width), tuple(obstacles),
        float(shoe_radius), float(clearance),
    )
