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

import bisect
import itertools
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


def _squares(d: np.ndarray) -> np.ndarray:
    """(...) the squared lengths of vectors d (..., 3), overwriting d (by components: a sum over a last axis of
    three is slow)."""
    d *= d
    return d[..., 0] + d[..., 1] + d[..., 2]


class DistanceMemory:
    """Lower bounds of the distances on one path, kept from one evaluation to the next to skip work.

    For a rigid body every point moves at most |dc| + r theta (its cover spheres' largest
    centre displacement and the rotation angle times their largest radius), so a lower bound
    of a pair's distance known at the previous poses (a sphere bound, or fcl's exact distance),
    less how far both bodies moved since, is still a lower bound. Only where that falls under
    the distance asked for are the cover spheres measured again, and fcl only where those do.
    """

    def __init__(self) -> None:
        self.state: _Snapshot | None = None


@dataclass
class _Snapshot:
    """The bounds of one evaluation: `known` (P, N) below each pair's distance at each point, at the moving
    bodies' cover spheres' centres (B, N, S, 3) and rotations (B, N, 3, 3) of then."""

    pairs: np.ndarray  # (P,)
    known: np.ndarray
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
        return _directions(self.p_a[None], self.p_b[None], np.array([self.distance]))[0]


def _directions(p_a: np.ndarray, p_b: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """(C, 3) `Contact.direction` of C contacts at once: unit p_a - p_b, turned where they penetrate, 0 where the
    nearest points coincide."""
    d = p_a - p_b
    norm = np.sqrt(np.einsum("ci,ci->c", d, d))
    sign = np.where(distance >= 0, 1.0, -1.0)
    return np.where((norm >= 1e-9)[:, None], d * (sign / np.maximum(norm, 1e-9))[:, None], 0.0)


_POSES = itertools.count()


class BodyPoses:
    """(N, 4, 4) poses of every moving body along a path (None for static bodies), and their cover spheres."""

    def __init__(self, T: list[np.ndarray | None], bodies: list[Body]) -> None:
        self.T = T
        self.token = next(_POSES)  # which poses a moved fcl object was last put at (`CollisionModel.distance`)
        self._bodies = bodies
        self._centres: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._rt: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._stacked: tuple[np.ndarray, np.ndarray] | None = None  # `CollisionModel.stacked_covers`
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
        self._placed: list[tuple[int, int] | None] = [None] * len(self.bodies)  # (poses token, point) of each object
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
        self._pairs_for: dict[str, np.ndarray] = {}  # `pairs_for`, by working tool
        self._pair_bodies = [(int(a), int(b)) for a, b in self.pairs]  # python ints: the exact search's inner loop
        self._moves = [b.chain > 0 and k < self.n_moving for k, b in enumerate(self.bodies)]
        self._chain = np.array([b.chain for b in self.bodies])  # (B,) the joints that move each body
        # every moving body's cover spheres padded to the most any has (its last one repeated: a least bound over
        # them is the same), so the bounds of many pairs go through one pass
        most = max(len(b.spheres) for b in moving)
        pad = np.stack([b.spheres[np.minimum(np.arange(most), len(b.spheres) - 1)] for b in moving])
        self._cover_local_t = np.ascontiguousarray(np.swapaxes(pad[:, :, :3], 1, 2))  # (B, 3, S) the centres
        self._cover_r = pad[:, :, 3]
        self._cover_rmax = pad[:, :, 3].max(axis=1)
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
        pairs = self._pairs_for.get(working_tool)
        if pairs is None:  # once a tool: every path on it asks (a loop over the pairs in Python)
            name = f"tool:{working_tool}"
            keep = []
            for k, (a, b) in enumerate(self.pairs):
                if self.bodies[a].name == "shoe" and self.bodies[b].name == name:
                    continue  # the intended contact
                keep.append(k)
            pairs = self._pairs_for[working_tool] = np.asarray(keep, dtype=int)
            pairs.flags.writeable = False
        return pairs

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
            P = poses.T[k]
            assert P is not None
            spheres = self.bodies[k].spheres
            c = P[:, :3, :3] @ spheres[:, :3].T + P[:, :3, 3:]  # (N, 3, S): the centres, a coordinate a row
            r = spheres[:, 3]
            for x in range(3):  # a coordinate at a time: numpy reduces a strided middle axis slowly
                lo[k, x] = (c[:, x] - r).min()
                hi[k, x] = (c[:, x] + r).max()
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
        oa, ob = self._objects[a], self._objects[b]
        at = (poses.token, i)
        for body, obj in ((a, oa), (b, ob)):
            if self._moves[body] and self._placed[body] != at:  # a body's pairs at a point come one after another
                R, t = poses.rotations_translations(body)
                obj.setRotation(R[i])
                obj.setTranslation(t[i])
                self._placed[body] = at
        res = fcl.DistanceResult()
        d = fcl.distance(oa, ob, self._req, res)
        pa, pb = res.nearest_points
        return Contact(pair, i, d, pa, pb)

    def stacked_covers(self, poses: BodyPoses) -> tuple[np.ndarray, np.ndarray]:
        """(B, N, S, 3) the moving bodies' padded cover spheres' centres and (B, N, 3, 3) their rotations."""
        if poses._stacked is None:
            T = np.stack(poses.T[: self.n_moving])  # (B, N, 4, 4)
            R = T[:, :, :3, :3]
            c = R @ self._cover_local_t[:, None] + T[:, :, :3, 3:]  # (B, N, 3, S): batched 3 x 3 products
            c = np.swapaxes(c, 2, 3)  # (B, N, S, 3), a view
            poses._stacked = (c, R)
        return poses._stacked

    def entry_bounds(self, poses: BodyPoses, pairs: np.ndarray, points: np.ndarray) -> np.ndarray:
        """(E,) lower bounds of pair `pairs[e]`'s distance at point `points[e]` (the sphere covers, as
        `lower_bounds`), for scattered entries in one pass."""
        out = np.empty(len(pairs))
        if len(pairs) == 0:
            return out
        c, _ = self.stacked_covers(poses)
        a, b = self.pairs[pairs, 0], self.pairs[pairs, 1]
        static = b >= self.n_moving
        if static.any():
            k = b[static] - self.n_moving
            ca = c[a[static], points[static]]  # (E, S, 3)
            local = np.matmul(ca - self._static_p[k][:, None], self._static_R[k])  # R^T (x - p), row vectors
            half = self._static_half[k][:, None]
            box = np.sqrt(np.sum(np.maximum(np.abs(local) - half, 0.0) ** 2, axis=2))
            radial = np.maximum(np.hypot(local[..., 0], local[..., 1]) - half[..., 0], 0.0)
            cyl = np.hypot(radial, np.maximum(np.abs(local[..., 2]) - half[..., 1], 0.0))
            dist = np.where(self._static_box[k][:, None], box, cyl) - self._cover_r[a[static]]
            out[static] = dist.min(axis=1)
        if not static.all():
            m = ~static
            ca, cb = c[a[m], points[m]], c[b[m], points[m]]  # (E, S, 3)
            d = np.linalg.norm(ca[:, :, None] - cb[:, None], axis=3)
            d -= self._cover_r[a[m]][:, :, None] + self._cover_r[b[m]][:, None, :]
            out[m] = d.reshape(len(d), -1).min(axis=1)
        return out

    def _moved(self, poses: BodyPoses, snap: _Snapshot) -> np.ndarray:
        """(B, N) how far any point of each moving body can have moved since `snap` (|dc| + r theta)."""
        c, R = self.stacked_covers(poses)
        dc = np.sqrt(_squares(c - snap.centres).max(axis=2))
        cos = (np.einsum("bnij,bnij->bn", R, snap.rotation) - 1.0) / 2.0
        return dc + self._cover_rmax[:, None] * np.arccos(np.clip(cos, -1.0, 1.0))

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
        sphere covers, and the bounds in `memory` less how far the bodies moved since)
        until a bound exceeds the nearest distance found or `within`. The bounds only
        decide what fcl measures: the contacts are the exact nearest ones, memory or not.
        """
        pairs = np.asarray(pairs, dtype=int)
        if len(pairs) == 0:
            return []
        n = poses.n
        a_all, b_all = self.pairs[pairs, 0], self.pairs[pairs, 1]
        snap = memory.state if memory is not None else None
        if snap is not None and (snap.known.shape[1] != n or not np.array_equal(snap.pairs, pairs)):
            snap = None
        if snap is None:
            lb = self.lower_bounds(poses, pairs).T  # (P, N)
        else:
            moved = self._moved(poses, snap)
            lb = snap.known - moved[a_all]
            moving_b = b_all < self.n_moving
            if moving_b.any():
                lb[moving_b] -= moved[b_all[moving_b]]
            col, pt = np.nonzero(lb < within)  # the cover spheres again where the bound fell under `within`
            if len(col):
                lb[col, pt] = np.maximum(lb[col, pt], self.entry_bounds(poses, pairs[col], pt))
        col, pt = np.nonzero(lb < within)
        out: list[Contact] = []
        m_col: list[int] = []
        m_pt: list[int] = []
        m_d: list[float] = []
        if len(col):
            bound = lb[col, pt]
            mover = a_all[col]
            order = np.lexsort((bound, pt, mover))  # by body, point, then bound
            col, pt, bound, mover = col[order], pt[order], bound[order], mover[order]
            group = np.flatnonzero(np.diff(mover * (n + 1) + pt)) + 1
            starts = np.concatenate([[0], group]).tolist()
            ends = np.concatenate([group, [len(col)]]).tolist()
            cl, pl, bl, kl = col.tolist(), pt.tolist(), bound.tolist(), pairs[col].tolist()
            for lo, hi in zip(starts, ends, strict=True):
                best: Contact | None = None
                limit = within
                i = pl[lo]
                for e in range(lo, hi):
                    if bl[e] >= limit:
                        break
                    cn = self.distance(poses, kl[e], i)
                    m_col.append(cl[e])
                    m_pt.append(i)
                    m_d.append(cn.distance)
                    if cn.distance < limit:
                        best, limit = cn, cn.distance
                if best is not None:
                    out.append(best)
        if memory is not None:
            if m_col:
                lb[m_col, m_pt] = m_d
            c, R = self.stacked_covers(poses)
            memory.state = _Snapshot(pairs.copy(), lb, c, R)
        return out

    def gradients(self, frames: ChainFrames, contacts: list[Contact]) -> np.ndarray:
        """(C, 6) d(distance)/dq of every contact: n^T (J_a(p_a) - J_b(p_b)), from the joint axes.

        The same Jacobian as `distance_gradient` (pinocchio), batched: column j of a point's
        linear Jacobian is axis_j x (p - origin_j) for the joints that move its body.
        """
        if not contacts:
            return np.zeros((0, 6))
        i = np.array([c.point for c in contacts])
        pa = np.array([c.p_a for c in contacts])
        pb = np.array([c.p_b for c in contacts])
        n = _directions(pa, pb, np.array([c.distance for c in contacts]))
        out = np.zeros((len(contacts), 6))
        cols = np.arange(6)[None, :]
        a, o = frames.axes[i], frames.origins[i]
        pair = np.array([c.pair for c in contacts])
        for side, sign, p in ((0, 1.0, pa), (1, -1.0, pb)):
            chain = self._chain[self.pairs[pair, side]]
            t = np.cross(p[:, None, :] - o, n[:, None, :])
            g = np.einsum("cjk,cjk->cj", a, t) * (cols < chain[:, None])
            out += sign * g
        return out

    def steps_moved(self, poses: BodyPoses) -> np.ndarray:
        """(B, N) how far any point of each moving body can lie from where it was at the previous point of the path
        (|dc| + r theta, as `DistanceMemory`; 0 at the first point)."""
        c, R = self.stacked_covers(poses)
        out = np.zeros(c.shape[:2])
        if c.shape[1] > 1:
            dc = np.sqrt(_squares(c[:, 1:] - c[:, :-1]).max(axis=2))
            cos = (np.einsum("bnij,bnij->bn", R[:, 1:], R[:, :-1]) - 1.0) / 2.0
            out[:, 1:] = dc + self._cover_rmax[:, None] * np.arccos(np.clip(cos, -1.0, 1.0))
        return out

    def clearance(
        self, poses: BodyPoses, pairs: np.ndarray, floor: float = 0.0
    ) -> tuple[Contact | None, list[Contact]]:
        """The nearest contact over the whole path (exact, fcl), and every contact closer than `floor`.

        Branch and bound: pairs in order of their swept-box bounds, points of a pair in
        order of their sphere bounds, until a bound exceeds both the best distance found
        and `floor`. A distance measured at one point bounds it at the others too, less
        how far the bodies can have moved in between (the sum of their steps along the
        path, `steps_moved`): the points that bound keeps above the limit are not measured
        again. None when nothing can be measured (no pairs).
        """
        pairs = np.asarray(pairs, dtype=int)
        bounds = self.pair_bounds(poses, pairs)
        best: Contact | None = None
        close: list[Contact] = []
        order = np.argsort(bounds).tolist()
        if not order:
            return best, close
        steps = self.steps_moved(poses)
        along: dict[int, list[float]] = {}  # a body's steps summed along the path
        lbs: dict[int, np.ndarray] = {}  # the sphere bounds (N,) of the pairs, by position in `order`
        for col, j in enumerate(order):
            k = int(pairs[j])
            limit = max(best.distance if best is not None else np.inf, floor)
            if bounds[j] >= limit:
                break
            if col not in lbs:  # this pair and the others the limit leaves, at once (the limit only falls)
                more = [p for p in range(col, len(order)) if bounds[order[p]] < limit] if col else [col]
                for p, v in zip(more, self.lower_bounds(poses, pairs[[order[p] for p in more]]).T, strict=True):
                    lbs[p] = v
            a, b = self._pair_bodies[k]
            for body in (a, b):
                if body < self.n_moving and body not in along:
                    along[body] = np.cumsum(steps[body]).tolist()
            moved = (np.asarray(along[a]) + (np.asarray(along[b]) if b < self.n_moving else 0.0)).tolist()
            lb = lbs[col]
            skip = bytearray(len(lb))
            for i in np.argsort(lb).tolist():
                limit = max(best.distance if best is not None else np.inf, floor)
                if lb[i] >= limit:
                    break
                if skip[i]:
                    continue  # a neighbour's distance, less the way in between, bounds it above the limit
                c = self.distance(poses, k, i)
                if best is None or c.distance < best.distance:
                    best = c
                if c.distance < floor:
                    close.append(c)
                reach = c.distance - max(best.distance, floor)
                if reach > 0.0:  # the points within `reach` of moving from here stay beyond the limit
                    lo = bisect.bisect_left(moved, moved[i] - reach)
                    hi = bisect.bisect_right(moved, moved[i] + reach)
                    skip[lo:hi] = b"\x01" * (hi - lo)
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
