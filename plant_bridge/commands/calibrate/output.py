"""What every `calibrate` subcommand shares on the way out: the console, JSON, numbers, a fitted frame."""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from twin.calibration import FrameFit
from twin.geometry import quat_to_matrix

__all__ = ["console", "print_json", "fmt", "rpy_deg", "fit_json", "no_wrap"]


def console(width: int = 110) -> Console:
    return Console(file=sys.stdout, width=width, highlight=False, markup=False)


def print_json(data: Any) -> None:
    print(json.dumps(data, indent=2))


def fmt(v: Sequence[float], digits: int = 5) -> str:
    return ", ".join(f"{x:.{digits}f}" for x in v)


def rpy_deg(quaternion: Sequence[float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [deg] of a [w, x, y, z] quaternion, R = Rz(yaw) Ry(pitch) Rx(roll)."""
    R = quat_to_matrix(quaternion)
    yaw = np.degrees(np.arctan2(R[1, 0], R[0, 0]))
    pitch = np.degrees(np.arcsin(-np.clip(R[2, 0], -1.0, 1.0)))
    roll = np.degrees(np.arctan2(R[2, 1], R[2, 2]))
    return float(roll), float(pitch), float(yaw)


def fit_json(fit: FrameFit) -> dict[str, Any]:
    """The contract's frame object (CONTRACT.md section 8) with the rms, shift and turn beside."""
    d = fit.to_contract()
    d.update(rms_mm=fit.rms_mm, shift_mm=fit.shift_mm, turn_deg=fit.turn_deg)
    return d


def no_wrap(t: Table) -> Table:
    for c in t.columns:
        c.no_wrap = True
    return t
