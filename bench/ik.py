"""IK solves per second: analytic OPW vs damped-least-squares with pinocchio (the baseline).

    python bench/ik.py [--poses N] [--seed S] [--quick] [--check]

Aims: OPW finds a solution for every pose and is faster per solve than the DLS baseline.

Poses are the forward kinematics of seeded random joint vectors within limits. OPW
returns every solution inside the limits (`Robot.ik`), and, batched, the raw 8 branches
(`twin.opw.inverse` on all poses at once). The baseline iterates from the zero pose
(pinocchio's classic CLIK example: log6 error in the flange frame, damping 1e-6,
step 1, at most 1000 iterations, tolerance 1e-9) and finds one solution, when it converges.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout

from bench.aims import NAN, Figure, add_flags, finish  # noqa: E402
from twin import opw  # noqa: E402
from twin.cell import load_cell  # noqa: E402
from twin.robot import Robot, load_robot  # noqa: E402


def dls_ik(robot: Robot, T_target: np.ndarray, q0: np.ndarray, iters: int = 1000, eps: float = 1e-9):
    """Damped least squares (pinocchio CLIK); returns (q, converged)."""
    model, data = robot.model, pin.Model.createData(robot.model)
    fid = model.getFrameId("tool0")
    oMdes = pin.SE3(T_target[:3, :3], T_target[:3, 3])
    q = q0.copy()
    damp = 1e-6
    for _ in range(iters):
        pin.framesForwardKinematics(model, data, q)
        iMd = data.oMf[fid].actInv(oMdes)
        err = pin.log6(iMd).vector
        if np.linalg.norm(err) < eps:
            return q, True
        J = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL)
        J = -pin.Jlog6(iMd.inverse()) @ J
        v = -J.T @ np.linalg.solve(J @ J.T + damp * np.eye(6), err)
        q = pin.integrate(model, q, v)
    return q, False


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=300)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--quick", action="store_true", help="100 poses")
    add_flags(ap)
    args = ap.parse_args()
    if args.quick:
        args.poses = 100
    robot = load_robot(load_cell())
    rng = np.random.default_rng(args.seed)
    qs = rng.uniform(robot.lower, robot.upper, size=(args.poses, 6))
    targets = [robot.fk(q) for q in qs]

    t0 = time.perf_counter()
    n_sols = [len(robot.ik(T, q)) for T, q in zip(targets, qs, strict=True)]
    t_opw = time.perf_counter() - t0

    batch = np.stack(targets)
    t0 = time.perf_counter()
    raw = opw.inverse(robot.spec.opw, batch)
    t_batch = time.perf_counter() - t0

    t0 = time.perf_counter()
    results = [dls_ik(robot, T, np.zeros(6)) for T in targets]
    t_dls = time.perf_counter() - t0
    ok = sum(c for _, c in results)
    pos_err = max(
        np.linalg.norm(robot.fk(q)[:3, 3] - T[:3, 3]) for (q, c), T in zip(results, targets, strict=True) if c
    )

    n = args.poses
    rate_opw, rate_batch, rate_dls = n / t_opw, n / t_batch, n / t_dls
    branches = (~np.isnan(raw).any(-1)).sum(-1).mean()
    print(f"poses: {n} (seed {args.seed})")
    print(f"OPW  Robot.ik, limits + 2pi variants: {rate_opw:9.0f} solves/s, {np.mean(n_sols):.1f} sols/pose")
    print(f"OPW  opw.inverse batched, 8 branches: {rate_batch:9.0f} poses/s, {branches:.1f} branches/pose")
    print(f"DLS  pinocchio from zero, 1 solution: {rate_dls:9.0f} solves/s, converged {ok}/{n}")
    print(f"     (max position error of converged DLS: {pos_err:.1e} m)")
    print(f"ratio OPW/DLS: {rate_opw / rate_dls:.1f}x per solve, {rate_batch / rate_dls:.0f}x batched")
    finish([Figure("ik", "OPW solves a second (Robot.ik)", rate_opw, "1/s", ">", rate_dls, rate_dls, "pinocchio DLS"),
            Figure("ik", "OPW poses a second, batched", rate_batch, "1/s", "info", NAN, rate_dls, "pinocchio DLS"),
            Figure("ik", "poses OPW solved", float(sum(k > 0 for k in n_sols)), "poses", "==", n, float(ok),
                   "DLS converged")], args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
