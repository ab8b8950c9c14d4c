"""Obstacle distances for the optimiser (paper eq. 4): python-fcl on primitives and convex hulls.

The bodies (`twin.optimiser.bodies`): the robot's link primitives, the gripper and the
shoe's convex polytope move; the machines, the tools and the storages stand. The intended
contact, the shoe against the tool that works it, is no obstacle (its depth is judged on the
shoe's surface); the robot and the gripper against that tool are (`CollisionModel.pairs_for`).

No mesh-to-mesh query runs in the inner loop: the shoe is its convex hull (fcl's GJK on
a hull is about 15 times cheaper than on the mesh), and cheap numpy lower bounds (sphere
covers of the moving bodies against the exact static primitives) decide which pairs
need fcl at all. PyBullet replays the real meshes afterwards (`twin.optimiser.verify`).
"""

from __future__ import annotations

from dataclasses import dataclass

import fcl
import numpy as np
import pinocchio as pin
import trimesh

from twin.cell import Cell
from twin.geometry import frame_from_z, transform
from twin.optimiser.bodies import Body, CollisionOptions, hull_body, primitive, reduced_hull, static_bodies
from twin.optimiser.kinematics import ChainFrames
from twin.robot import Robot

__all__ = [
    "CollisionOptions",
    "Body",
    "BodyPoses",
    "Contact",
    "DistanceMemory",
    "CollisionModel",
    "reduced_hull",
]


class DistanceMemory:
    """Exact distances measured earlier on one path, to skip fcl where the bodies barely moved.

    For a rigid body every point moves at most |dc| + r theta (its cover sphere's centre
    displacement and the rotation angle times the sphere's radius), so a distance known
    at the previous pose, less that displacement, is still a lower bound.
    """

    def __init__(self) -> None:
        self.groups: dict[int, _MoverMemory] = {}  # by moving body: its pairs with static bodies


@dataclass
class _MoverMemory:
    """One moving body's memory against its static partners, a row a pair: (K, N) distances (NaN: not
    measured), (K, N, S, 3) its cover spheres' centres and (K, N, 3, 3) its rotation when each was measured."""

    pairs: np.ndarray  # (K,)
    distance: np.ndarray
    centres: np.ndarray
    rotation: np.ndarray


@dataclass(frozen=True)
class Contact:
    """The nearest points of one pair at one path point (base frame); distance < 0: penetration."""

    pair: int
    point: int
    distance: float
    p_a: np.ndarray
    p_b: np.ndarray

    def direction(self) -> np.ndarray:
        """Unit vector along which moving body a gets further from b."""
        d = self.p_a - self.p_b
        n = float(np.linalg.norm(d))
        if n < 1e-9:
            return np.zeros(3)
        return d / n * (1.0 if self.distance >= 0 else -1.0)


class BodyPoses:
    """(N, 4, 4) poses of every moving body along a path (None for static bodies), and their cover spheres."""

    def __init__(self, T: list[np.ndarray | None], bodies: list[Body]) -> None:
        self.T = T
        self._bodies = bodies
        self._centres: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._rt: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.n = next(P.shape[0] for P in T if P is not None)

    def rotations_translations(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3, 3) rotations and (N, 3) translations of a moving body, contiguous (fcl takes them a point at a
        time)."""
        rt = self._rt.get(body)
        if rt is None:
            P = self.T[body]
            assert P is not None
            rt = self._rt[body] = (np.ascontiguousarray(P[:, :3, :3]), np.ascontiguousarray(P[:, :3, 3]))
        return rt

    def __getitem__(self, body: int) -> np.ndarray | None:
        return self.T[body] if body < len(self.T) else None  # static bodies, also those added since

    def centres(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """(N, S, 3) world centres and (S,) radii of a moving body's cover spheres."""
        if body not in self._centres:
            sp = self._bodies[body].spheres
            P = self.T[body]
            assert P is not None
            c = np.swapaxes(P[:, :3, :3] @ sp[:, :3].T, 1, 2) + P[:, None, :3, 3]
            self._centres[body] = (c, sp[:, 3])
        return self._centres[body]


class CollisionModel:
    """The cell's collision bodies for one shoe on one working tool; `pairs` are what may not touch.

    Not thread-safe (fcl objects are moved per query); build one per worker.
    """

    def __init__(
        self,
        cell: Cell,
        robot: Robot,
        shoe: trimesh.Trimesh | None,
        options: CollisionOptions | None = None,
    ) -> None:
        self.options = options or CollisionOptions()
        self.robot = robot
        moving: list[Body] = []
        for link, shapes in robot.spec.shapes.items():
            if link == "base_link":
                chain = 0
            elif link == "tool0":
                chain = 6
            else:
                chain = int(link.split("_")[1])
            parent = "flange" if link == "tool0" else link
            for s in shapes:
                moving.append(primitive(f"robot:{link}/{s.name}", s.kind, s.size, s.T_link_shape(), chain, parent))
        T_fs = cell.T_flange_shoe()
        grip_len = float(np.linalg.norm(T_fs[:3, 3]))
        if grip_len > 1e-6:
            moving.append(primitive("gripper", "cylinder", (cell.gripper.radius, grip_len),
                                     transform(frame_from_z(T_fs[:3, 3]), T_fs[:3, 3] / 2), 6, "flange"))
        if shoe is not None:
            moving.append(hull_body(shoe, T_fs))
        static = static_bodies(cell, self.options)
        self.bodies: list[Body] = moving + static
        self.n_moving = len(moving)
        self._objects = [b.make_object() for b in self.bodies]
        self._static_R = np.array([b.T_parent_body[:3, :3] for b in static])
        self._static_p = np.array([b.T_parent_body[:3, 3] for b in static])
        half = []
        for b in static:
            R = b.T_parent_body[:3, :3]
            if b.kind == "box":
                half.append(np.abs(R) @ b.half)
            else:
                z = np.abs(R[:, 2])
                half.append(z * b.half[1] + b.half[0] * np.sqrt(np.maximum(1.0 - z**2, 0.0)))
        self._static_lo = self._static_p - np.asarray(half)
        self._static_hi = self._static_p + np.asarray(half)
        self._static_half = np.array([b.half for b in static])
        self._static_box = np.array([b.kind == "box" for b in static])
        self.pairs = self._pairs()
        self._pair_bodies = [(int(a), int(b)) for a, b in self.pairs]  # python ints: the exact search's inner loop
        self._moves = [b.chain > 0 and k < self.n_moving for k, b in enumerate(self.bodies)]
        self._req = fcl.DistanceRequest(enable_nearest_points=True, enable_signed_distance=True)
        self._joint_ids = [robot.model.getJointId(n) for n in robot.joint_names]
        self._q_idx = [robot.model.joints[j].idx_q for j in self._joint_ids]
        self._v_idx = [robot.model.joints[j].idx_v for j in self._joint_ids]

    # ------------------------------------------------------------------ pairs
    def _pairs(self) -> np.ndarray:
        out = []
        for a in range(self.n_moving):
            ba = self.bodies[a]
            for b in range(self.n_moving, len(self.bodies)):
                if ba.chain == 0:
                    continue  # the base against the floor's bodies is a matter of the layout, not of a path
                out.append((a, b))
            if ba.name in ("shoe", "gripper"):
                for b in range(self.n_moving):
                    bb = self.bodies[b]
                    if bb.name.startswith("robot:") and bb.chain <= 4:
                        out.append((a, b))
        return np.asarray(out, dtype=int).reshape(-1, 2)

    def pairs_for(self, working_tool: str) -> np.ndarray:
        """Indices of the pairs that may not touch while `working_tool` presses the shoe.

        The shoe against the working tool is the intended contact (its depth is judged on the
        shoe's own surface, `twin.optimiser.penetration`); the robot and the gripper must keep
        clear of the whole, unpressed tool, as the twin holds them (no felt gives way for them).
        """
        name = f"tool:{working_tool}"
        keep = []
        for k, (a, b) in enumerate(self.pairs):
            if self.bodies[a].name == "shoe" and self.bodies[b].name == name:
                continue  # the intended contact
            keep.append(k)
        return np.asarray(keep, dtype=int)

    def pair_name(self, k: int) -> tuple[str, str]:
        """The two bodies' names."""
        a, b = self.pairs[k]
        return self.bodies[a].name, self.bodies[b].name

    # ------------------------------------------------------------------ poses
    def body_poses(self, frames: ChainFrames) -> BodyPoses:
        """The poses of every moving body at every point of a path."""
        cache: dict[str, np.ndarray] = {}
        out: list[np.ndarray | None] = []
        for b in self.bodies[: self.n_moving]:
            if b.parent not in cache:
                if b.parent == "flange":
                    cache[b.parent] = frames.T_flange
                elif b.parent == "base_link":
                    cache[b.parent] = frames.T_link(0)
                else:
                    cache[b.parent] = frames.T_link(int(b.parent.split("_")[1]))
            out.append(cache[b.parent] @ b.T_parent_body)
        out.extend([None] * (len(self.bodies) - self.n_moving))
        return BodyPoses(out, self.bodies)

    # ------------------------------------------------------------------ bounds
    def _sphere_centres(self, poses: BodyPoses, body: int) -> tuple[np.ndarray, np.ndarray]:
        return poses.centres(body)

    def _static_distances(self, c: np.ndarray, r: np.ndarray, statics: np.ndarray) -> np.ndarray:
        """(N, S, len(statics)) each cover sphere's (N, S, 3 centres, S radii) distance to each static body."""
        k = statics - self.n_moving
        box = self._static_box[k]
        d = np.empty((c.shape[0], c.shape[1], len(k)))
        flat = c.reshape(-1, 3)
        for mask in (box, ~box):
            if not mask.any():
                continue
            kk = k[mask]
            R, p, half = self._static_R[kk], self._static_p[kk], self._static_half[kk]
            # each centre in each body's frame: one matrix product for all of them, (N S, B, 3)
            local = (flat @ R.transpose(1, 0, 2).reshape(3, -1)).reshape(len(flat), len(kk), 3)
            local -= np.einsum("bi,bij->bj", p, R)[None]
            if mask is box:
                out = np.maximum(np.abs(local) - half[None], 0.0)
                dist = np.sqrt(np.einsum("mbc,mbc->mb", out, out))
            else:
                radial = np.maximum(np.hypot(local[..., 0], local[..., 1]) - half[None, :, 0], 0.0)
                axial = np.maximum(np.abs(local[..., 2]) - half[None, :, 1], 0.0)
                dist = np.hypot(radial, axial)
            d[:, :, mask] = dist.reshape(c.shape[0], c.shape[1], len(kk))
        return d - r[None, :, None]

    def lower_bounds(self, poses: BodyPoses, pairs: np.ndarray | None = None) -> np.ndarray:
        """(N, P) lower bounds of every pair's distance at every point (cheap, numpy).

        Against the static bodies all moving bodies' cover spheres go through one pass (the
        least over a body's spheres, `np.minimum.reduceat`); moving pairs sphere against sphere.
        """
        idx = np.arange(len(self.pairs)) if pairs is None else np.asarray(pairs, dtype=int)
        out = np.empty((poses.n, len(idx)))
        a_all, b_all = self.pairs[idx, 0], self.pairs[idx, 1]
        static = b_all >= self.n_moving
        if static.any():
            movers, statics = np.unique(a_all[static]), np.unique(b_all[static])
            covers = [poses.centres(int(a)) for a in movers]
            c = np.concatenate([cv[0] for cv in covers], axis=1)
            r = np.concatenate([cv[1] for cv in covers])
            starts = np.cumsum([0] + [len(cv[1]) for cv in covers[:-1]])
            least = np.minimum.reduceat(self._static_distances(c, r, statics), starts, axis=1)  # (N, A, B)
            out[:, static] = least[:, np.searchsorted(movers, a_all[static]), np.searchsorted(statics, b_all[static])]
        for col in np.flatnonzero(~static):
            ca, ra = poses.centres(int(a_all[col]))
            cb, rb = poses.centres(int(b_all[col]))
            d = np.linalg.norm(ca[:, :, None, :] - cb[:, None, :, :], axis=-1)
            d -= ra[None, :, None] + rb[None, None, :]
            out[:, col] = d.reshape(poses.n, -1).min(axis=1)
        return out

    def swept_bounds(self, poses: BodyPoses) -> tuple[np.ndarray, np.ndarray]:
        """(B, 3) lower and upper corners of every body's box over the whole path."""
        lo = np.empty((len(self.bodies), 3))
        hi = np.empty((len(self.bodies), 3))
        for k in range(self.n_moving):
            c, r = self._sphere_centres(poses, k)
            lo[k] = (c - r[None, :, None]).min(axis=(0, 1))
            hi[k] = (c + r[None, :, None]).max(axis=(0, 1))
        lo[self.n_moving :] = self._static_lo
        hi[self.n_moving :] = self._static_hi
        return lo, hi

    def pair_bounds(self, poses: BodyPoses, pairs: np.ndarray) -> np.ndarray:
        """(len(pairs),) a lower bound of each pair's distance over the whole path (swept boxes)."""
        lo, hi = self.swept_bounds(poses)
        a, b = self.pairs[pairs, 0], self.pairs[pairs, 1]
        gap = np.maximum(np.maximum(lo[a] - hi[b], lo[b] - hi[a]), 0.0)
        return np.linalg.norm(gap, axis=1)

    def candidate_pairs(self, poses: BodyPoses, pairs: np.ndarray, within: float) -> np.ndarray:
        """Those of `pairs` that may come within `within` [m] somewhere on the path."""
        pairs = np.asarray(pairs, dtype=int)
        return pairs[self.pair_bounds(poses, pairs) < within]

    # ------------------------------------------------------------------ exact
    def distance(self, poses: BodyPoses, pair: int, i: int) -> Contact:
        """The exact distance (fcl) of pair `pair` at point `i`, with its nearest points."""
        a, b = self._pair_bodies[pair]
        oa = self._objects[a]
        if self._moves[a]:
            R, t = poses.rotations_translations(a)
            oa.setRotation(R[i])
            oa.setTranslation(t[i])
        ob = self._objects[b]
        if self._moves[b]:
            R, t = poses.rotations_translations(b)
            ob.setRotation(R[i])
            ob.setTranslation(t[i])
        res = fcl.DistanceResult()
        d = fcl.distance(oa, ob, self._req, res)
        pa, pb = res.nearest_points
        return Contact(pair, i, d, pa, pb)

    def contacts_within(
        self,
        poses: BodyPoses,
        pairs: np.ndarray,
        within: float,
        memory: DistanceMemory | None = None,
    ) -> list[Contact]:
        """The nearest contact of every moving body at every point, where it is closer than `within`.

        Paper eq. 4 takes, for each body, the point closest to an obstacle. Branch and bound:
        a body's pairs are measured exactly (fcl) in the order of their lower bounds (the
        sphere covers, and distances in `memory` less how far the body moved since) until
        a bound exceeds the nearest distance found or `within`.
        """
        pairs = np.asarray(pairs, dtype=int)
        if len(pairs) == 0:
            return []
        lb = self.lower_bounds(poses, pairs)
        static = self.pairs[pairs, 1] >= self.n_moving
        movers = self.pairs[pairs, 0]
        row: dict[int, tuple[_MoverMemory, int]] = {}  # a static column's memory and its row there
        if memory is not None:
            for a in np.unique(movers[static]):
                cols = np.flatnonzero(static & (movers == a))
                keys = pairs[cols]
                c, r = poses.centres(int(a))
                P = poses[int(a)]
                assert P is not None
                mem = memory.groups.get(int(a))
                if mem is None or not np.array_equal(mem.pairs, keys) or mem.distance.shape[1] != len(c):
                    mem = memory.groups[int(a)] = _MoverMemory(
                        keys.copy(), np.full((len(keys), len(c)), np.nan),
                        np.repeat(c[None], len(keys), axis=0), np.repeat(P[None, :, :3, :3], len(keys), axis=0))
                else:
                    dc = np.linalg.norm(c[None] - mem.centres, axis=3).max(axis=2)  # (K, N)
                    cos = (np.einsum("nij,knij->kn", P[:, :3, :3], mem.rotation) - 1.0) / 2.0
                    moved = dc + float(r.max()) * np.arccos(np.clip(cos, -1.0, 1.0))
                    known = mem.distance - moved
                    lb[:, cols] = np.maximum(lb[:, cols], np.where(np.isnan(known), -np.inf, known).T)
                for j, col in enumerate(cols):
                    row[int(col)] = (mem, j)
        out: list[Contact] = []
        for a in np.unique(movers):
            cols = np.flatnonzero(movers == a)
            sub = lb[:, cols]
            rows = np.flatnonzero(sub.min(axis=1) < within)
            if len(rows) == 0:
                continue
            order = np.argsort(sub[rows], axis=1)
            bounds = np.take_along_axis(sub[rows], order, axis=1).tolist()
            keys = pairs[cols[order]].tolist()
            measured: list[tuple[int, int, float]] = []  # (column, point, distance) for the memory
            for i, bi, ki, oi in zip(rows.tolist(), bounds, keys, cols[order].tolist(), strict=True):
                best: Contact | None = None
                limit = within
                for bound, k, col in zip(bi, ki, oi, strict=True):
                    if bound >= limit:
                        break
                    cn = self.distance(poses, k, i)
                    measured.append((col, i, cn.distance))
                    if cn.distance < limit:
                        best, limit = cn, cn.distance
                if best is not None:
                    out.append(best)
            if row and measured:
                c_all = poses.centres(int(a))[0]
                P = poses[int(a)]
                assert P is not None
                for col, i, d in measured:
                    if col in row:
                        mem, j = row[col]
                        mem.distance[j, i] = d
                        mem.centres[j, i] = c_all[i]
                        mem.rotation[j, i] = P[i, :3, :3]
        return out

    def gradients(self, frames: ChainFrames, contacts: list[Contact]) -> np.ndarray:
        """(C, 6) d(distance)/dq of every contact: n^T (J_a(p_a) - J_b(p_b)), from the joint axes.

        The same Jacobian as `distance_gradient` (pinocchio), batched: column j of a point's
        linear Jacobian is axis_j x (p - origin_j) for the joints that move its body.
        """
        if not contacts:
            return np.zeros((0, 6))
        i = np.array([c.point for c in contacts])
        n = np.array([c.direction() for c in contacts])
        out = np.zeros((len(contacts), 6))
        cols = np.arange(6)[None, :]
        for side, sign in ((0, 1.0), (1, -1.0)):
            body = self.pairs[[c.pair for c in contacts], side]
            chain = np.array([self.bodies[b].chain for b in body])
            p = np.array([c.p_a if side == 0 else c.p_b for c in contacts])
            a, o = frames.axes[i], frames.origins[i]
            t = np.cross(p[:, None, :] - o, n[:, None, :])
            g = np.einsum("cjk,cjk->cj", a, t) * (cols < chain[:, None])
            out += sign * g
        return out

    def clearance(
        self, poses: BodyPoses, pairs: np.ndarray, floor: float = 0.0
    ) -> tuple[Contact | None, list[Contact]]:
        """The nearest contact over the whole path (exact, fcl), and every contact closer than `floor`.

        Branch and bound: pairs in order of their swept-box bounds, points of a pair in
        order of their sphere bounds, until a bound exceeds both the best distance found
        and `floor`. None when nothing can be measured (no pairs).
        """
        pairs = np.asarray(pairs, dtype=int)
        bounds = self.pair_bounds(poses, pairs)
        best: Contact | None = None
        close: list[Contact] = []
        for j in np.argsort(bounds):
            k = pairs[j]
            limit = max(best.distance if best is not None else np.inf, floor)
            if bounds[j] >= limit:
                break
            lb = self.lower_bounds(poses, np.array([k]))[:, 0]
            for i in np.argsort(lb):
                limit = max(best.distance if best is not None else np.inf, floor)
                if lb[i] >= limit:
                    break
                c = self.distance(poses, int(k), int(i))
                if best is None or c.distance < best.distance:
                    best = c
                if c.distance < floor:
                    close.append(c)
        return best, close

    # ------------------------------------------------------------------ gradients (eq. 4, 9)
    def distance_gradient(self, q: np.ndarray, contact: Contact) -> np.ndarray:
        """(6,) d(distance)/dq at joints q: n^T (J_a(p_a) - J_b(p_b)), with pinocchio's joint Jacobians."""
        a, b = self.pairs[contact.pair]
        n = contact.direction()
        if not np.any(n):
            return np.zeros(6)
        model, data = self.robot.model, self.robot.data
        qp = np.zeros(model.nq)
        qp[self._q_idx] = q
        pin.computeJointJacobians(model, data, qp)
        g = np.zeros(6)
        for body, point, sign in ((a, contact.p_a, 1.0), (b, contact.p_b, -1.0)):
            chain = self.bodies[body].chain
            if chain == 0:
                continue
            jid = self._joint_ids[chain - 1]
            J = pin.getJointJacobian(model, data, jid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            o = data.oMi[jid].translation
            Jv = J[:3] + np.cross(J[3:].T, point - o).T  # v_p = v_o + omega x (p - o)
            g += sign * (n @ Jv)[self._v_idx]
        return g
