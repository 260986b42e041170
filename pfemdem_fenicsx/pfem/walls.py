"""Walls that exist only as geometry: segments, their motion, distances and crossings.

Leysens et al. (2025), section 4.3 and Figures 6-7: walls are a 1D mesh of segments, not fluid
nodes. A boundary edge of the fluid whose two nodes lie within a small distance of a wall is
coloured as wall; particles that cross a wall during advection are put back on it (Figure 9).
The segments sit in a k-d tree over their sample points (the "quadtree or equivalent" of the
paper), so that a query costs O(log M) per point however many segments the walls have.

All kernels are vectorised numpy over points and segments, and written for any dimension of
the points (segments in 2D; 3D walls would be triangles).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree


@dataclass
class Wall:
    """A polyline wall in rigid motion. ``velocity`` (m/s) translates it and
    ``angular_velocity`` (rad/s, counter-clockwise) turns it about ``centre`` (its first point
    unless given), which moves with the translation: at time t the points are
    ``c + v tau + R(omega tau) (x - c)``, tau the time spent moving. ``start``/``stop`` bound
    the interval in which it moves; after ``remove`` it is gone (a gate pulled out at once).
    ``moving`` selects the MOVING_WALL colour. ``friction``: the Coulomb coefficient between
    grains and this wall (None: the contact law's wall friction). ``manning``: Manning's n of
    the fluid's friction on it (0: free slip)."""

    name: str
    points: np.ndarray  # (n, 2) polyline vertices at t = 0
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))
    start: float = 0.0
    stop: float = np.inf
    remove: float = np.inf
    angular_velocity: float = 0.0
    centre: np.ndarray | None = None  # pivot at t = 0 (default: the first point)
    friction: float | None = None
    manning: float = 0.0

    def __post_init__(self):
        self.points = np.asarray(self.points, dtype=np.float64)
        self.velocity = np.asarray(self.velocity, dtype=np.float64)
        if self.points.ndim != 2 or len(self.points) < 2:
            raise ValueError(f"wall {self.name!r}: a polyline needs at least 2 points")
        if np.any(np.linalg.norm(np.diff(self.points, axis=0), axis=1) == 0):
            raise ValueError(f"wall {self.name!r}: repeated consecutive points")
        self.angular_velocity = float(self.angular_velocity)
        if self.friction is not None and not self.friction >= 0:
            raise ValueError(f"wall {self.name!r}: friction must be >= 0, not {self.friction}")
        if not self.manning >= 0:
            raise ValueError(f"wall {self.name!r}: manning must be >= 0, not {self.manning}")
        if self.angular_velocity != 0 and self.points.shape[1] != 2:
            raise ValueError(f"wall {self.name!r}: rotation is about z, for 2D walls only")
        self.centre = np.asarray(
            self.points[0] if self.centre is None else self.centre, dtype=np.float64
        )
        if self.centre.shape != self.points.shape[1:]:
            raise ValueError(
                f"wall {self.name!r}: centre must have {self.points.shape[1]} coordinates"
            )

    @property
    def moving(self) -> bool:
        return bool(np.any(self.velocity != 0) or self.angular_velocity != 0)

    def _tau(self, t: float) -> float:
        return max(float(np.clip(t, self.start, self.stop)) - self.start, 0.0)

    def centre_at(self, t: float) -> np.ndarray:
        return self.centre + self.velocity * self._tau(t)

    def points_at(self, t: float) -> np.ndarray:
        """The polyline's vertices at time t."""
        tau = self._tau(t)
        if self.angular_velocity == 0:
            return self.points + self.velocity * tau
        # math, not numpy: numpy's SIMD sin/cos can differ in the last bit with the array's
        # alignment, which made runs with a turning wall differ from one process to the next
        c, s = math.cos(self.angular_velocity * tau), math.sin(self.angular_velocity * tau)
        r = self.points - self.centre
        return self.centre + self.velocity * tau + turn(r, c, s)

    def present(self, t: float) -> bool:
        return t <= self.remove

    def moves_at(self, t: float) -> bool:
        return self.start <= t < self.stop


class WallSet:
    """All walls as one array of segments at the current time, with a search tree."""

    def __init__(self, walls: Sequence[Wall]):
        self.walls = list(walls)
        # per segment of each wall: is its start / end a free end of an open polyline?
        # Beyond one a thin wall (a gate, a plate) has no solid side (``in_solid``).
        self._ends = []
        for w in self.walls:
            e = np.zeros((len(w.points) - 1, 2), dtype=bool)
            e[0, 0] = e[-1, 1] = not np.allclose(w.points[0], w.points[-1])
            self._ends.append(e)
        self.t = None
        self.move_to(0.0)

    def move_to(self, t: float) -> None:
        """Place the segments where they are at time t and rebuild the search tree."""
        if self.t == t:
            return
        self.t = t
        here = [i for i, w in enumerate(self.walls) if w.present(t)]
        self._owner = (
            np.concatenate([np.full(len(self.walls[i].points) - 1, i) for i in here])
            if here
            else np.empty(0, dtype=np.int64)
        ).astype(np.int64)
        # a segment's number among all walls, present or not: stable when a wall is removed
        first = np.cumsum([0] + [len(w.points) - 1 for w in self.walls])
        self.n_all_segments = int(first[-1])
        self.segment_id = (
            np.concatenate([first[i] + np.arange(len(self.walls[i].points) - 1) for i in here])
            if here
            else np.empty(0, dtype=np.int64)
        ).astype(np.int64)
        if not here:
            self.a = self.b = np.empty((0, 2))
            self.seg_velocity = self.seg_centre = np.empty((0, 2))
            self.seg_omega = np.empty(0)
            self.seg_friction = self.seg_manning = np.empty(0)
            self.moving = np.empty(0, dtype=bool)
            self.free_end = np.empty((0, 2), dtype=bool)
            self._tree = None
            return
        pts = [self.walls[i].points_at(t) for i in here]
        self.a = np.concatenate([p[:-1] for p in pts])
        self.b = np.concatenate([p[1:] for p in pts])
        # per segment, its wall's rigid motion at t: translation, angular velocity, pivot
        owners = [self.walls[i] for i in self._owner]
        # per segment, its wall's grain friction (NaN: the contact law's)
        self.seg_friction = np.array(
            [np.nan if w.friction is None else w.friction for w in owners], dtype=float
        )
        self.seg_manning = np.array([w.manning for w in owners], dtype=float)
        on = np.array([w.moves_at(t) for w in owners], dtype=bool)
        self.seg_velocity = np.array([w.velocity for w in owners]) * on[:, None]
        self.seg_omega = np.array([w.angular_velocity for w in owners]) * on
        self.seg_centre = np.array([w.centre_at(t) for w in owners])
        self.moving = np.array([w.moving for w in owners], dtype=bool)
        self.free_end = np.concatenate([self._ends[i] for i in here])  # (segments, 2)
        # Tree over sample points along the segments, spaced at most the shortest segment
        # length: a point within r of a segment is within r + spacing/2 of some sample.
        lengths = np.linalg.norm(self.b - self.a, axis=1)
        self._spacing = max(lengths.min(), 1e-300)
        n = np.maximum(1, np.ceil(lengths / self._spacing).astype(int))
        seg = np.repeat(np.arange(len(lengths)), n + 1)
        frac = np.concatenate([np.linspace(0, 1, k + 1) for k in n])
        self._samples = self.a[seg] + frac[:, None] * (self.b - self.a)[seg]
        self._sample_seg = seg
        self._tree = cKDTree(self._samples)

    @property
    def n_segments(self) -> int:
        return len(self.a)

    def owner(self, seg: np.ndarray) -> np.ndarray:
        """The index in ``walls`` of the wall each present segment of ``seg`` belongs to."""
        return self._owner[np.asarray(seg)]

    def names(self, seg: np.ndarray) -> list[str]:
        """The names of the walls the present segments ``seg`` belong to, sorted, once each."""
        return sorted({self.walls[i].name for i in np.unique(self._owner[np.asarray(seg)])})

    def velocity(self, seg: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Velocity of the wall material of segments ``seg`` at ``points`` (K, 2), at the
        current time: v + omega z x (x - c)."""
        v = self.seg_velocity[seg].copy()
        om = self.seg_omega[seg]
        if np.any(om):
            r = points - self.seg_centre[seg]
            v[:, 0] -= om * r[:, 1]
            v[:, 1] += om * r[:, 0]
        return v

    def carry(self, seg: np.ndarray, points: np.ndarray, dt: float) -> np.ndarray:
        """Where the rigid motion of segments ``seg`` over the last ``dt`` (from t - dt to the
        current t) takes ``points``: c + R(omega dt) (x - c + v dt), c the pivot at t."""
        v, c = self.seg_velocity[seg], self.seg_centre[seg]
        r = points - c + v * dt
        # per segment with math (bitwise reproducible, see ``Wall.points_at``), then gathered
        co = np.array([math.cos(o * dt) for o in self.seg_omega])[seg]
        si = np.array([math.sin(o * dt) for o in self.seg_omega])[seg]
        return c + turn(r, co, si)

    def max_speed(self) -> float:
        """The largest wall speed anywhere (a rigid motion's speed along a segment is
        largest at one of its ends)."""
        if self.n_segments == 0:
            return 0.0
        seg = np.arange(self.n_segments)
        ends = np.concatenate([self.velocity(seg, self.a), self.velocity(seg, self.b)])
        return float(np.linalg.norm(ends, axis=1).max())

    def candidates(self, points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Pairs (point index, segment index) with the point possibly within ``radius``."""
        if self._tree is None or len(points) == 0:
            return np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64)
        if self.n_segments <= 16:  # a few segments: one vectorised distance test is cheapest
            _, d = closest_on_segments(
                np.repeat(points, self.n_segments, axis=0),
                np.tile(self.a, (len(points), 1)),
                np.tile(self.b, (len(points), 1)),
            )
            hit = np.flatnonzero(d <= radius)
            return hit // self.n_segments, hit % self.n_segments
        reach = radius + self._spacing
        pt_tree = cKDTree(points)
        pairs = pt_tree.query_ball_tree(self._tree, r=reach)
        counts = np.fromiter((len(p) for p in pairs), dtype=np.int64, count=len(pairs))
        if counts.sum() == 0:
            return np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64)
        pi = np.repeat(np.arange(len(points)), counts)
        si = self._sample_seg[np.concatenate([np.asarray(p, dtype=np.int64) for p in pairs])]
        key = np.unique(pi * self.n_segments + si)
        return key // self.n_segments, key % self.n_segments

    def nearest(self, points: np.ndarray, radius: float):
        """For each point: distance to, index of and closest point on the nearest segment
        within ``radius`` (distance inf and index -1 where there is none)."""
        n = len(points)
        dist = np.full(n, np.inf)
        idx = np.full(n, -1, dtype=np.int64)
        closest = np.array(points, dtype=np.float64, copy=True)
        pi, si = self.candidates(points, radius)
        if len(pi) == 0:
            return dist, idx, closest
        c, d = closest_on_segments(points[pi], self.a[si], self.b[si])
        order = np.lexsort((d, pi))  # per point, nearest first
        first = order[np.r_[True, pi[order][1:] != pi[order][:-1]]]
        ok = d[first] <= radius
        p = pi[first][ok]
        dist[p], idx[p], closest[p] = d[first][ok], si[first][ok], c[first][ok]
        return dist, idx, closest


def turn(r: np.ndarray, cos, sin) -> np.ndarray:
    """Vectors r (K, 2) turned counter-clockwise by the angles whose cosine and sine are given
    (scalars or (K,) arrays)."""
    return np.column_stack([cos * r[:, 0] - sin * r[:, 1], sin * r[:, 0] + cos * r[:, 1]])


def closest_on_segments(p: np.ndarray, a: np.ndarray, b: np.ndarray):
    """Closest points on segments [a_k, b_k] to points p_k (all (K, d)), and the distances."""
    ab = b - a
    L2 = np.einsum("kd,kd->k", ab, ab)
    t = np.clip(np.einsum("kd,kd->k", p - a, ab) / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
    c = a + t[:, None] * ab
    return c, np.linalg.norm(p - c, axis=1)


def left_normals(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Unit normals on the left of each segment a -> b: the side the fluid is on."""
    d = b - a
    n = np.column_stack([-d[:, 1], d[:, 0]])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def segment_crossings(
    p0: np.ndarray, p1: np.ndarray, a: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Did the path p0_k -> p1_k go through the segment [a_k, b_k] into the solid? (2D)

    The fluid side of a wall is on the left of a -> b. A crossing needs the path to meet the
    segment (a path starting on the wall counts) and to end strictly on the solid side.
    Returns (crosses, t) with t the fraction of the path at the crossing.
    """
    r = p1 - p0
    s_ = b - a
    denom = r[:, 0] * s_[:, 1] - r[:, 1] * s_[:, 0]
    q = a - p0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (q[:, 0] * s_[:, 1] - q[:, 1] * s_[:, 0]) / denom  # along the path
        u = (q[:, 0] * r[:, 1] - q[:, 1] * r[:, 0]) / denom  # along the segment
    solid_side = (s_[:, 0] * (p1 - a)[:, 1] - s_[:, 1] * (p1 - a)[:, 0]) < 0
    eps = 1e-9  # a path through a wall vertex (a wedge tip) must not slip between segments
    crosses = (denom != 0) & (t >= -eps) & (t <= 1 + eps) & (u >= -eps) & (u <= 1 + eps)
    crosses &= solid_side
    return crosses, np.where(crosses, t, np.inf)


def project_crossings(
    walls: WallSet, x0: np.ndarray, x1: np.ndarray, dt: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Put back on the wall every particle whose path x0 -> x1 went into a wall (Figure 9).

    The walls are where they are at the end of the step. A wall that moved during the last
    ``dt`` is crossed in its own frame: the path starts at x0 carried with the wall's motion
    (``WallSet.carry``), so a piston or a turning flap that overtakes a particle puts it back
    on its face, as a fixed wall does a particle that runs into it.
    The end point is projected on the first segment the path crossed (its closest point
    there), which keeps the motion along the wall. Returns the corrected positions, the
    indices of the corrected particles and the segment each one was put on.
    """
    x1 = np.array(x1, dtype=np.float64, copy=True)
    none = np.empty(0, dtype=np.int64)
    if walls.n_segments == 0 or len(x0) == 0:
        return x1, none, none
    step = np.linalg.norm(x1 - x0, axis=1)
    mid = 0.5 * (x0 + x1)
    sweep = walls.max_speed() * dt if dt > 0 and walls.moving.any() else 0.0
    reach = float(step.max()) + 2 * sweep + 1e-12
    pi, si = walls.candidates(mid, float(step.max()) * 0.5 + sweep + 1e-12)
    if len(pi) == 0:
        return x1, none, none
    start = walls.carry(si, x0[pi], dt) if sweep > 0 else x0[pi]
    crosses, t = segment_crossings(start, x1[pi], walls.a[si], walls.b[si])
    pi, si, t = pi[crosses], si[crosses], t[crosses]
    order = np.lexsort((t, pi))  # per particle, the first crossing along its path
    first = order[np.r_[True, pi[order][1:] != pi[order][:-1]]] if len(pi) else order
    hit, seg = pi[first], si[first]
    x1[hit], _ = closest_on_segments(x1[hit], walls.a[seg], walls.b[seg])
    # a particle that starts behind a wall by round-off (projected onto an inclined wall, it
    # lies within 1e-17 of it on either side) and slides along it never meets the wall's
    # line, and drifts into the solid step by step: put back every particle near a wall that
    # ends behind it; and a projection at a concave corner can land behind the other wall
    near = np.unique(np.concatenate([walls.candidates(x1, reach)[0], hit]))
    behind = near[in_solid(walls, x1[near], reach)]
    if len(behind):
        _, s2, c2 = walls.nearest(x1[behind], reach)
        x1[behind] = c2
        hit, k = np.unique(np.concatenate([behind, hit]), return_index=True)
        seg = np.concatenate([s2, seg])[k]  # where both: the wall it was put on last
    return x1, hit, seg


def in_solid(walls: WallSet, points: np.ndarray, radius: float) -> np.ndarray:
    """Points within ``radius`` of a wall that lie on its solid side (right of a -> b).

    The side is taken from the nearest segments; where several are equally near (a point whose
    closest wall point is a shared vertex) the point is solid only if it is on the solid side
    of all of them, so the fluid around a convex corner (a wedge tip) stays fluid.
    """
    out = np.zeros(len(points), dtype=bool)
    pi, si = walls.candidates(points, radius)
    if len(pi) == 0:
        return out
    a, b = walls.a[si], walls.b[si]
    _, d = closest_on_segments(points[pi], a, b)
    n = left_normals(a, b)
    # on the wall (to round-off, as projected particles are) is not in the solid
    scale = np.linalg.norm(b - a, axis=1)
    solid = np.einsum("kd,kd->k", points[pi] - a, n) < -1e-10 * scale
    # nor is a point beyond a free end of an open polyline (below a lifted gate)
    t = np.einsum("kd,kd->k", points[pi] - a, b - a) / np.maximum(scale**2, 1e-300)
    solid &= ~(((t < 0) & walls.free_end[si, 0]) | ((t > 1) & walls.free_end[si, 1]))
    dmin = np.full(len(points), np.inf)
    np.minimum.at(dmin, pi, d)
    nearest = d <= dmin[pi] * (1 + 1e-9) + 1e-15
    fluid_vote = np.zeros(len(points), dtype=bool)
    np.logical_or.at(fluid_vote, pi[nearest], ~solid[nearest])
    hit = np.zeros(len(points), dtype=bool)
    hit[pi[nearest]] = True
    out[hit] = ~fluid_vote[hit]
    return out


def crosses_walls(walls: WallSet, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Segments p0_k -> p1_k that pass through a wall: they properly intersect a wall
    segment (touching it at an end, as edges of particles on a wall do, does not count)."""
    out = np.zeros(len(p0), dtype=bool)
    if walls.n_segments == 0 or len(p0) == 0:
        return out
    half = 0.5 * np.linalg.norm(p1 - p0, axis=1)
    pi, si = walls.candidates(0.5 * (p0 + p1), float(half.max()) + 1e-15)
    if len(pi) == 0:
        return out
    r = p1[pi] - p0[pi]
    s_ = walls.b[si] - walls.a[si]
    denom = r[:, 0] * s_[:, 1] - r[:, 1] * s_[:, 0]
    q = walls.a[si] - p0[pi]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (q[:, 0] * s_[:, 1] - q[:, 1] * s_[:, 0]) / denom
        u = (q[:, 0] * r[:, 1] - q[:, 1] * r[:, 0]) / denom
    eps = 1e-9
    # the edge's ends must lie on the two sides of the wall's line by more than round-off
    # (the 1e-10 of its length that ``in_solid`` allows): an edge between two particles on
    # an inclined wall, each within 1e-11 of it, meets its line at a t and u that are noise
    L = np.linalg.norm(s_, axis=1)
    d0, d1 = p0[pi] - walls.a[si], p1[pi] - walls.a[si]
    side0 = (s_[:, 0] * d0[:, 1] - s_[:, 1] * d0[:, 0]) / L
    side1 = (s_[:, 0] * d1[:, 1] - s_[:, 1] * d1[:, 0]) / L
    tol = 1e-10 * L
    across = ((side0 > tol) & (side1 < -tol)) | ((side0 < -tol) & (side1 > tol))
    proper = across & (t > eps) & (t < 1 - eps) & (u > eps) & (u < 1 - eps)
    out[pi[proper]] = True
    return out


def wall_velocity(x: np.ndarray, walls: WallSet, tol: float) -> np.ndarray:
    """The velocity w whose normal part each wall within ``tol`` of a point imposes there
    (zero off walls and on fixed ones), for the free-slip Nitsche term, which constrains
    only u.n = w.n.

    On one wall, w = (v.n) n: only the normal part is given, since w is a nodal (P1) field
    and a node where a moving wall meets a fixed one (the foot of a lifted gate on the
    floor) carries it into the fixed wall's facets too; with the whole velocity there, a
    gate sliding up its own line imposed u.n = w.n on the floor next to it and threw the
    water up at the gate's speed. At a node on two walls of different normals (the foot of
    a piston on the floor) w satisfies both, w.n_i = v_i.n_i (least squares over the walls
    there): w.n of the one alone would impose the other's on its facets, and a piston's
    foot, given the floor's w = 0, shot a jet along the floor and lost particles under it."""
    w = np.zeros_like(x)
    if not walls.moving.any() or len(x) == 0:
        return w
    pi, si = walls.candidates(x, tol)
    c, d = closest_on_segments(x[pi], walls.a[si], walls.b[si]) if len(pi) else (None, None)
    if len(pi) == 0:
        return w
    near = d <= tol
    pi, si, c = pi[near], si[near], c[near]
    n = left_normals(walls.a[si], walls.b[si])
    b = np.einsum("kd,kd->k", walls.velocity(si, c), n)  # v.n of each wall at the point
    dim = x.shape[1]
    A = np.zeros((len(x), dim, dim))
    r = np.zeros((len(x), dim))
    np.add.at(A, pi, n[:, :, None] * n[:, None, :])
    np.add.at(r, pi, b[:, None] * n)
    count = np.bincount(pi, minlength=len(x))
    # one wall, or walls of one normal: w = (v.n) n, the mean of their normal velocities
    det = np.linalg.det(A)
    scale = np.maximum(np.einsum("kii->k", A), 1e-300) ** dim
    two = (count > 1) & (np.abs(det) > 1e-6 * scale)
    one = (count > 0) & ~two
    if one.any():
        tr = np.einsum("kii->k", A[one])
        w[one] = r[one] / tr[:, None]
    if two.any():
        w[two] = np.linalg.solve(A[two], r[two][..., None])[..., 0]
    return w
