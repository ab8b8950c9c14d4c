"""Grading a last through the sizes by shoemakers' rules (arithmetic grading), not by uniform scaling.

A shoe model's last is drawn once at the canonical size (EU 42). Every other size keeps
its shape but takes its own steps, as a last-maker grades (European arithmetic grading):

- length: the Paris point, `paris_point_mm` (6.667 mm, 2/3 cm) an EU size (`[last]`);
- ball width: `ball_width_mm` an EU size (default 5/3 mm: a third of the girth step,
  the last-makers' rule of thumb that the width grades at a third of the girth);
- ball girth: `ball_girth_mm` an EU size (default 5 mm: the European joint-girth step,
  the metric counterpart of 1/4 inch a full English size); the heights of the last
  (every cross-section's top-to-sole extent) are scaled so that the ball section's
  perimeter grows by exactly this step, with its width graded as above;
- heel height, heel pitch and toe spring: the same in every size (a 25 mm heel is a
  25 mm heel in size 35 and in 48); only the distances along the length stretch.

So the widths grow by about 1.6 %, the heights by about 2 % and the length by 2.3 % a size
(for the oxford): a size-48 last is not a magnified size 35. The steps are the `[grading]`
table of the model's TOML; the defaults are the values above.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import brentq

from twin.errors import ConfigError

__all__ = ["Grading", "polygon_perimeter"]

DEFAULT_BALL_WIDTH_MM = 5.0 / 3.0
DEFAULT_BALL_GIRTH_MM = 5.0
_STEP_RANGE_MM = (0.0, 10.0)


def polygon_perimeter(y: np.ndarray, z: np.ndarray) -> float:
    """The perimeter of a closed polygon given by its vertices' coordinates in order."""
    return float(np.sum(np.hypot(np.diff(y, append=y[:1]), np.diff(z, append=z[:1]))))


@dataclass(frozen=True)
class Grading:
    """The `[grading]` table of a shoe model: the steps an EU size [mm] besides the Paris point."""

    ball_width_mm: float = DEFAULT_BALL_WIDTH_MM
    ball_girth_mm: float = DEFAULT_BALL_GIRTH_MM

    @classmethod
    def from_table(cls, table: Mapping[str, Any] | None, where: str = "[grading]") -> Grading:
        t = dict(table or {})
        known = {"ball_width_mm", "ball_girth_mm"}
        unknown = sorted(set(t) - known)
        if unknown:
            raise ConfigError(where, f"unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        try:
            g = cls(float(t.get("ball_width_mm", DEFAULT_BALL_WIDTH_MM)),
                    float(t.get("ball_girth_mm", DEFAULT_BALL_GIRTH_MM)))
        except (TypeError, ValueError):
            raise ConfigError(where, "ball_width_mm and ball_girth_mm must be numbers [mm an EU size]") from None
        lo, hi = _STEP_RANGE_MM
        for name, v in (("ball_width_mm", g.ball_width_mm), ("ball_girth_mm", g.ball_girth_mm)):
            if not lo <= v <= hi:
                raise ConfigError(where, f"{name} must lie between {lo:g} and {hi:g} mm an EU size, not {v:g}")
        if g.ball_girth_mm < 2.0 * g.ball_width_mm:
            raise ConfigError(where, "ball_girth_mm must be at least twice ball_width_mm "
                                     "(the girth goes round both sides of the width)")
        return g

    def width_factor(self, size_eu: float, canonical_size_eu: float, ball_width_m: float) -> float:
        """The factor on every width at `size_eu`: the ball width grows by `ball_width_mm` a size."""
        return 1.0 + self.ball_width_mm / 1000.0 * (size_eu - canonical_size_eu) / ball_width_m

    def height_factor(self, size_eu: float, canonical_size_eu: float, ball_y: np.ndarray, ball_z: np.ndarray,
                      width_factor: float) -> float:
        """The factor on every height at `size_eu`: the ball section (`ball_y`, `ball_z`, canonical,
        unclipped) with its width scaled by `width_factor` gets a perimeter `ball_girth_mm` a size larger."""
        y = np.asarray(ball_y, dtype=float) * width_factor
        z = np.asarray(ball_z, dtype=float)
        girth = polygon_perimeter(np.asarray(ball_y, dtype=float), z)
        want = girth + self.ball_girth_mm / 1000.0 * (size_eu - canonical_size_eu)

        def excess(k: float) -> float:
            return polygon_perimeter(y, z * k) - want

        lo, hi = 0.05, 5.0
        if excess(lo) > 0 or excess(hi) < 0:
            raise ConfigError("[grading]", f"no height grading gives a ball girth of {want * 1000:.1f} mm "
                                           f"at size {size_eu:g}; the width step is too large for the girth step")
        return float(brentq(excess, lo, hi, xtol=1e-12))
