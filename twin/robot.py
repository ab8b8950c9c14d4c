"""The ABB IRB 2400/16 as a model: spec from `config/robot.toml`, kinematics with pinocchio.

Conventions (ABB's; checked by the tests on the zero pose):
- joint angles [rad], joint 1 to 6, ABB's zero: upper arm vertical, forearm horizontal
  along base +x; flange (tool0) at x = 0.940 m, z = 1.455 m;
- joint 1 about base +z (positive counter-clockwise from above); joint 2 about +y
  (positive tilts the upper arm forward); joint 3 about +y (positive tilts the forearm
  down); joint 4 about the forearm axis; joint 5 about +y (positive tilts the flange
  down at zero); joint 6 about the flange axis;
- `fk(q)` is T_base_flange, the flange frame (tool0) in the robot base frame: z out of the
  flange face (along base +x at zero), x along base -z at zero (ABB's tool0).

`Robot` is the fixed description plus pinocchio scratch data: use one `Robot` per thread.
The description itself (`RobotSpec`, `Shape`) is `twin.robot_spec`, re-exported here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import product
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from twin import opw
from twin.errors import TwinError
from twin.robot_spec import RobotSpec, Shape
from twin.urdf import urdf_from_spec

if TYPE_CHECKING:
    from twin.cell import Cell

__all__ = ["Shape", "LinkShape", "RobotSpec", "Robot", "InvalidMotion", "load_robot"]

_LIMIT_EPS = 1e-9  # [rad] slack on the joint limits (rounding)
_SINGULAR_Q5 = 1e-6
_TWO_PI = 2.0 * math.pi  # [rad] joint 5 this close to 0: the wrist is singular


class InvalidMotion(TwinError):
    """A motion request the robot cannot take (bad speed fraction, step, joint vector)."""

    def __init__(self, what: str, value: Any, valid: str) -> None:
        super().__init__(f"{what} = {value!r} is invalid; valid: {valid}")
        self.what, self.value, self.valid = what, value, valid


@dataclass(frozen=True)
class LinkShape:
    """A collision primitive placed at a joint vector: `T_base_shape` is its frame in the base."""

    link: str
    shape: Shape
    T_base_shape: np.ndarray

    @property
    def kind(self) -> str:
        return self.shape.kind

    @property
    def size(self) -> tuple[float, ...]:
        return self.shape.size


class Robot:
    """Kinematics of one robot: FK, Jacobian, analytic IK, limits, timing, collision shapes."""

    def __init__(self, spec: RobotSpec) -> None:
        self.spec = spec
        self.lower = np.asarray(spec.lower)
        self.upper = np.asarray(spec.upper)
        self.max_speed = np.asarray(spec.max_speed)
        self._lo_list, self._hi_list = list(spec.lower), list(spec.upper)
        self._urdf = urdf_from_spec(spec)
        self.model = pin.buildModelFromXML(self._urdf)
        self.data = self.model.createData()
        self._flange_id = self.model.getFrameId("tool0")
        self._link_ids = {ln: self.model.getFrameId(ln) for ln in ("base_link", *spec.link_names)}
        self._q_idx = [self.model.joints[self.model.getJointId(n)].idx_q for n in spec.joint_names]

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.spec.joint_names

    def urdf(self) -> str:
        return self._urdf

    # ------------------------------------------------------------- kinematics
    def _q(self, q: Sequence[float] | np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise InvalidMotion("q", q.tolist(), "6 finite joint angles [rad]")
        qp = np.zeros(self.model.nq)
        qp[self._q_idx] = q
        return qp

    def fk(self, q: Sequence[float] | np.ndarray) -> np.ndarray:
        """T_base_flange (4x4) at joint angles q [rad]."""
        pin.framesForwardKinematics(self.model, self.data, self._q(q))
        return self.data.oMf[self._flange_id].homogeneous.copy()

    def jacobian(self, q: Sequence[float] | np.ndarray) -> np.ndarray:
        """(6, 6) flange Jacobian: rows v [m/s] then omega [rad/s], base frame (LOCAL_WORLD_ALIGNED)."""
        J = pin.computeFrameJacobian(
            self.model, self.data, self._q(q), self._flange_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        return np.asarray(J)[:, self._q_idx]

    def manipulability(self, q: Sequence[float] | np.ndarray) -> float:
        """Yoshikawa's measure sqrt(det(J J^T)); 0 at a singularity."""
        J = self.jacobian(q)
        return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))

    def within_limits(self, q: Sequence[float] | np.ndarray) -> bool:
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.lower - _LIMIT_EPS) and np.all(q <= self.upper + _LIMIT_EPS))

    def ik(self, T_base_flange: np.ndarray, q_seed: Sequence[float] | None = None) -> list[np.ndarray]:
        """Every analytic (OPW) solution inside the joint limits, nearest to `q_seed` first.

        Includes the +-2 pi variants of every joint that stay inside its limits (joints 4
        and 6 on this robot). Distance is Euclidean in joint space [rad]; without a seed,
        the distance to the zero pose. At a wrist singularity joint 4 keeps the seed's value.
        """
        seed = np.zeros(6) if q_seed is None else np.asarray(q_seed, dtype=float).reshape(6)
        sols = opw.inverse(self.spec.opw, np.asarray(T_base_flange, dtype=float))
        out: list[np.ndarray] = []
        seen: set[tuple[int, ...]] = set()
        for s in sols[~np.isnan(sols).any(axis=1)]:
            if abs(s[4]) < _SINGULAR_Q5:  # only q4 + q6 matters: keep the seed's q4
                total = s[3] + s[5]
                s = s.copy()
                s[3] = np.clip(seed[3], self.lower[3], self.upper[3])
                s[5] = total - s[3]
            for v in self._variants(s):
                key = tuple(np.round(v * 1e6).astype(int))
                if key not in seen:
                    seen.add(key)
                    out.append(v)
        out.sort(key=lambda v: float(np.linalg.norm(v - seed)))
        return out

    def _variants(self, q: np.ndarray) -> list[np.ndarray]:
        """q with every joint shifted by multiples of 2 pi that stay within its limits."""
        per_joint = []
        for a, lo, hi in zip(q.tolist(), self._lo_list, self._hi_list, strict=True):
            v = a - _TWO_PI * math.ceil((a - lo + _LIMIT_EPS) / _TWO_PI - 1.0)  # smallest a + 2 pi k >= lo
            vals = []
            while v <= hi + _LIMIT_EPS:
                vals.append(min(max(v, lo), hi))
                v += _TWO_PI
            if not vals:
                return []
            per_joint.append(vals)
        return [np.array(c) for c in product(*per_joint)]

    def ik_nearest(self, T_base_flange: np.ndarray, q_seed: Sequence[float]) -> np.ndarray | None:
        """The solution nearest to `q_seed`, or None if the pose is out of reach or limits."""
        sols = self.ik(T_base_flange, q_seed)
        return sols[0] if sols else None

    def ik_track(self, T_base_flange: np.ndarray, q_seed: Sequence[float]) -> tuple[np.ndarray, int]:
        """Joints along a sampled path of flange poses (n, 4, 4): each the solution nearest the one before
        (the first: nearest `q_seed`), as a controller following the path keeps its branch.

        Returns (k, 6) joints and k, the number of poses reached before one is out of reach or limits
        (k = n: all). The same joints as `ik_nearest` pose by pose, one analytic solve for the whole path.
        """
        T = np.asarray(T_base_flange, dtype=float).reshape(-1, 4, 4)
        sols = opw.inverse(self.spec.opw, T)  # (n, 8, 6)
        out = np.empty((len(T), 6))
        prev = np.asarray(q_seed, dtype=float).reshape(6)
        for k in range(len(T)):
            d = sols[k] - prev
            d = np.pi - np.mod(np.pi - d, _TWO_PI)  # each joint's turn the short way round
            cost = np.linalg.norm(d, axis=1)
            cost[np.isnan(cost)] = np.inf
            c = int(np.argmin(cost))
            q = prev + d[c] if np.isfinite(cost[c]) else None
            if q is None or abs(q[4]) < _SINGULAR_Q5 or not self.within_limits(q):
                q = self.ik_nearest(T[k], prev)  # the limits, or a singular wrist: the full search
                if q is None:
                    return out[:k], k
            out[k] = prev = q
        return out, len(T)

    # ------------------------------------------------------------- timing
    def _check_fraction(self, speed_fraction: float) -> float:
        f = float(speed_fraction)
        if not 0.0 < f <= 1.0:
            raise InvalidMotion("speed_fraction", speed_fraction, "0 < speed_fraction <= 1")
        return f

    def _cruise_time(self, q0: np.ndarray, q1: np.ndarray, f: float) -> float:
        """[s] slowest joint at f times its max speed, no ramps."""
        return float(np.max(np.abs(q1 - q0) / (self.max_speed * f)))

    def travel_time(self, q0: Sequence[float], q1: Sequence[float], speed_fraction: float = 1.0) -> float:
        """[s] duration of `joint_trajectory(q0, q1, speed_fraction)`.

        The slowest joint (largest |dq| / max speed) moves at `speed_fraction` of its max
        speed, plus one acceleration ramp (`spec.accel_ramp_s`); a move too short to reach
        that speed takes a triangular profile of the same acceleration.
        """
        f = self._check_fraction(speed_fraction)
        tc = self._cruise_time(np.asarray(q0, float), np.asarray(q1, float), f)
        ramp = self.spec.accel_ramp_s
        if tc >= ramp:
            return tc + ramp
        return 2.0 * float(np.sqrt(tc * ramp))

    def joint_trajectory(
        self,
        q0: Sequence[float],
        q1: Sequence[float],
        speed_fraction: float = 1.0,
        dt: float = 0.01,
    ) -> tuple[np.ndarray, np.ndarray]:
        """A synchronised trapezoidal joint move: times (N,) [s] from 0 to `travel_time`, Q (N, 6).

        Every joint follows the same normalised profile, so the path is the straight line
        in joint space; no joint exceeds `speed_fraction` of its max speed. `dt` [s] is
        the sample step (the last step may be shorter).
        """
        if not dt > 0:
            raise InvalidMotion("dt", dt, "a positive time step [s]")
        a, b = np.asarray(q0, float).reshape(6), np.asarray(q1, float).reshape(6)
        T = self.travel_time(a, b, speed_fraction)
        if T <= 0.0:
            return np.zeros(1), a[None, :].copy()
        n = int(np.ceil(T / dt - 1e-9))
        t = np.minimum(np.arange(n + 1) * dt, T)
        t[-1] = T
        tc = self._cruise_time(a, b, self._check_fraction(speed_fraction))
        ramp = self.spec.accel_ramp_s
        if ramp == 0.0:
            s = t / T
        else:
            if tc < ramp:  # triangular: never reaches the cruise speed
                ramp = T / 2.0
            vmax = 1.0 / (T - ramp)  # peak ds/dt: 1 / tc on a trapezoid
            acc = vmax / ramp
            s = np.where(
                t < ramp,
                0.5 * acc * t**2,
                np.where(
                    t <= T - ramp, 0.5 * acc * ramp**2 + vmax * (t - ramp), 1.0 - 0.5 * acc * (T - t) ** 2
                ),
            )
        return t, a + np.clip(s, 0.0, 1.0)[:, None] * (b - a)

    # ------------------------------------------------------------- collision shapes
    def link_transforms(self, q: Sequence[float] | np.ndarray) -> dict[str, np.ndarray]:
        """T_base_link (4x4) of base_link, link_1 .. link_6 and tool0 at q."""
        pin.framesForwardKinematics(self.model, self.data, self._q(q))
        out = {ln: self.data.oMf[fid].homogeneous.copy() for ln, fid in self._link_ids.items()}
        out["tool0"] = self.data.oMf[self._flange_id].homogeneous.copy()
        return out

    def link_shapes(self, q: Sequence[float] | np.ndarray) -> list[LinkShape]:
        """Every collision primitive with its frame in the base at q (box centred; cylinder along z).

        Ready for python-fcl (`fcl.Box(*size)`, `fcl.Cylinder(radius, length)`, both centred on
        their frame, cylinder along z) and PyBullet (box half extents size / 2).
        """
        Ts = self.link_transforms(q)
        return [
            LinkShape(link, s, Ts[link] @ s.T_link_shape())
            for link, shapes in self.spec.shapes.items()
            for s in shapes
        ]


def load_robot(cell: Cell) -> Robot:
    """The cell's robot, from `cell.robot_config` (raw `robot.toml`)."""
    return Robot(RobotSpec.from_dict(cell.robot_config, str(cell.config_dir / "robot.toml")))
