"""`PathResult`: one optimised path of a shoe, as the optimiser made it and the report shows it.

`twin.optimiser.program.optimise_paths` makes one a path of every contact step;
`twin.optimiser.report.path_entry` writes it into report.json. Joints [rad], times [s],
lengths [m]; `targets`, `normals` in the shoe's frame, `tcp` in the robot base frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PathResult"]


@dataclass(frozen=True, eq=False)
class PathResult:
    """One optimised path: its joints, times and figures, and why not if it is infeasible."""

    step_index: int
    step: str
    tool: str
    path: str
    module: str | None  # None when infeasible (no module is written)
    q: np.ndarray  # (N, 6) [rad]; NaN rows where nothing reached
    times: np.ndarray  # (N,) [s] from the first point
    feasible: bool
    reason: str | None
    joint_travel: float  # [rad] sum of |dq|
    min_clearance: float  # [m]
    min_manipulability: float
    targets: np.ndarray  # (N, 3) shoe frame
    normals: np.ndarray  # (N, 3) the shoe surface's true outward unit normals at the targets, shoe frame
    tcp: np.ndarray  # (N, 4, 4) the contact frames used, pressed, base frame
    contact_angles: np.ndarray  # (N,) [rad] phi on a roller's circumference (0 elsewhere)
    method: str
    iterations: int
    seconds: float
    speed_mm_s: float
    depth_m: float
    contact_depths_m: np.ndarray | None = None  # (N,) how deep the shoe lies in a roller's felt (None: not a roller)
    axes: np.ndarray | None = None  # (N, 3) the direction the tool presses along (template's angles), shoe frame
    tolerance_deg: float = 0.0  # how far the tool's z may turn off `axes`

    @property
    def duration_s(self) -> float:
        return float(self.times[-1]) if len(self.times) and self.feasible else 0.0
