"""Rigid discs with non-smooth contact dynamics (Moreau-Jean), vectorised with numpy.

Leysens et al. (2025), section 3.2 (eqs 10-13) and eq (23): implicit Euler on the velocities,
contact impulses found so that at the end of the step no contact overlaps and every
tangential impulse lies in the Coulomb cone (``contacts``), then the positions. This module
holds the grains' state, how they are made and packed, the step and its sub-steps, and
diagnostics of a pile.

Walls are positioned by the caller's clock: ``step`` uses them where they are, and
``advance`` puts them at the time of each of its sub-steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from pfemdem_fenicsx.dem.neighbours import Contacts, NeighbourList
from pfemdem_fenicsx.dem.packing import ballistic_deposit
from pfemdem_fenicsx.pfem.walls import closest_on_segments


@dataclass
class Grains:
    """Disc state: positions y (n, 2), velocities v (n, 2), angular velocities w (n,),
    radii r (n,), masses m (n,) per unit depth; moments of inertia of uniform discs,
    I = m r^2 / 2."""

    y: np.ndarray
    v: np.ndarray
    w: np.ndarray
    r: np.ndarray
    m: np.ndarray
    last_contacts: Contacts | None = None  # the previous step's impulses, for a warm start
    neighbours: NeighbourList | None = None  # the Verlet list of disc pairs, kept by step

    @property
    def inertia(self) -> np.ndarray:
        return 0.5 * self.m * self.r**2

    @property
    def count(self) -> int:
        return len(self.m)

    @classmethod
    def discs(cls, y, r, density: float) -> Grains:
        y = np.atleast_2d(np.asarray(y, dtype=float))
        r = np.broadcast_to(np.asarray(r, dtype=float), (len(y),)).copy()
        if (r <= 0).any() or density <= 0:
            raise ValueError("radii and density must be positive")
        m = density * np.pi * r**2  # per unit depth (2D discs)
        return cls(y=y, v=np.zeros_like(y), w=np.zeros(len(y)), r=r, m=m)

    def kinetic_energy(self) -> float:
        """Translational plus rotational kinetic energy (J per unit depth)."""
        return float(
            0.5 * (self.m * np.einsum("nd,nd->n", self.v, self.v)).sum()
            + 0.5 * (self.inertia * self.w**2).sum()
        )

    def rms_speed(self) -> float:
        """Root-mean-square speed, weighted by mass."""
        if not self.count:
            return 0.0
        v2 = np.einsum("nd,nd->n", self.v, self.v)
        return float(np.sqrt((self.m * v2).sum() / self.m.sum()))

    def max_speed(self) -> float:
        return float(np.sqrt(np.einsum("nd,nd->n", self.v, self.v).max())) if self.count else 0.0


# -- creating grains ---------------------------------------------------------------------------
def polydisperse_radii(n: int, radius: float, ratio: float, rng: np.random.Generator):
    """n radii uniform in [radius / ratio, radius * ratio] (the paper's polydispersity)."""
    if radius <= 0 or ratio < 1:
        raise ValueError(f"need radius > 0 and ratio >= 1, got {radius}, {ratio}")
    return rng.uniform(radius / ratio, radius * ratio, n)


def inside_polygon(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon test, vectorised over points and edges."""
    a, b = poly, np.roll(poly, -1, axis=0)
    x, y = p[:, 0:1], p[:, 1:2]
    cond = (a[:, 1] > y) != (b[:, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return (np.count_nonzero(cond & (x < xc), axis=1) % 2) == 1


def fill_polygon(
    polygon,
    radius: float,
    density: float,
    ratio: float = 1.0,
    count: int | None = None,
    mass: float | None = None,
    seed: int = 0,
    packing: str = "ballistic",
    direction=(0.0, -1.0),
) -> Grains:
    """Discs of mean radius ``radius`` and polydispersity ``ratio`` in a polygon, bottom first.

    Give ``count`` discs or a ``mass`` (per unit depth: radii are drawn until their mass
    reaches it). ``packing="ballistic"``: each disc is dropped and rolls until it rests on
    two others (``packing.ballistic_deposit``), a packing close to a settled one;
    ``"level"``: the same, each disc dropped over the lowest part of the deposit, which
    keeps its top level.
    ``"lattice"``: the centres sit on a hexagonal lattice of spacing 2 r_max, at least r_max
    from the polygon's edges, filled from the lowest row up and dropped straight down
    (``deposit``), a loose packing. Raises ``ValueError`` if the polygon holds fewer.
    ``direction``: the way the deposit packs the grains (default down); the polygon is
    turned so that it points down, filled, and the grains turned back (a slab on a slope
    packs towards the slope, its top face level in the turned frame).
    Radii and drop points come from a seeded generator: the same call gives the same
    grains. Settle them (``settle``) to bring the column to rest.
    """
    d = np.asarray(direction, dtype=float)
    if d.shape != (2,) or not np.isfinite(d).all() or not np.hypot(*d) > 0:
        raise ValueError(f"direction must be a non-zero 2D vector, got {direction}")
    d = d / np.hypot(*d)
    if not np.allclose(d, (0.0, -1.0), rtol=0, atol=1e-15):
        turn = np.array([[-d[1], d[0]], [-d[0], -d[1]]])  # rows: new x, new y; turn @ d = (0, -1)
        g = fill_polygon(np.asarray(polygon, dtype=float) @ turn.T, radius, density, ratio,
                         count, mass, seed, packing)  # fmt: skip
        return Grains.discs(g.y @ turn, g.r, density)

    if (count is None) == (mass is None):
        raise ValueError("give exactly one of count and mass")
    rng = np.random.default_rng(seed)
    if count is not None:
        if count < 1:
            raise ValueError(f"count must be positive, got {count}")
        r = polydisperse_radii(count, radius, ratio, rng)
    else:
        if mass <= 0:
            raise ValueError(f"mass must be positive, got {mass}")
        mean_m = density * np.pi * radius**2 * (ratio**2 + 1 + ratio**-2) / 3
        r = polydisperse_radii(int(2 * mass / mean_m) + 10, radius, ratio, rng)
        cum = np.cumsum(density * np.pi * r**2)
        n = int(np.searchsorted(cum, mass))  # the first n + 1 reach the mass
        if n + 1 < len(r) and n > 0 and abs(cum[n - 1] - mass) < abs(cum[n] - mass):
            n -= 1
        r = r[: n + 1]
    poly = np.asarray(polygon, dtype=float)
    if packing in ("ballistic", "level"):
        return Grains.discs(ballistic_deposit(poly, r, seed, level=packing == "level"), r, density)
    if packing != "lattice":
        raise ValueError(f"packing must be 'ballistic', 'level' or 'lattice', not {packing!r}")
    rmax = radius * ratio
    s = 2 * rmax * (1 + 1e-6)
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    rows = np.arange(lo[1] + rmax, hi[1], s * np.sqrt(3) / 2)
    cols = np.arange(lo[0] + rmax, hi[0] + s, s)
    X, Y = np.meshgrid(cols, rows)
    X = X + 0.5 * s * (np.arange(len(rows)) % 2)[:, None]
    p = np.column_stack([X.ravel(), Y.ravel()])
    p = p[inside_polygon(p, poly)]
    a, b = poly, np.roll(poly, -1, axis=0)
    if len(p):
        _, d = closest_on_segments(
            np.repeat(p, len(a), axis=0), np.tile(a, (len(p), 1)), np.tile(b, (len(p), 1))
        )
        p = p[d.reshape(len(p), len(a)).min(axis=1) >= rmax * (1 - 1e-9)]
    if len(p) < len(r):
        raise ValueError(
            f"the region holds {len(p)} discs of radius up to {rmax:g} m, {len(r)} asked for"
        )
    p = p[np.lexsort((p[:, 0], p[:, 1]))][: len(r)]
    return Grains.discs(deposit(p, r, rmax), r, density)


def deposit(p: np.ndarray, r: np.ndarray, rmax: float) -> np.ndarray:
    """Drop lattice discs straight down, row by row from the lowest, until each touches a disc
    already placed below or reaches the lowest lattice site of its column: the geometric part
    of settling (the discs then need only small motions to come to rest). Rows, not discs,
    are looped over; each row is one vectorised query."""
    p = p.copy()
    rows = np.unique(np.round(p[:, 1] / rmax, 6))
    row_of = np.searchsorted(rows, np.round(p[:, 1] / rmax, 6))
    # lowest lattice site under each disc: the floor it would sit on with radius rmax
    xs = cKDTree(p[:, :1])
    floor = np.array([p[nb, 1].min() for nb in xs.query_ball_point(p[:, :1], 0.5 * rmax)])
    floor = floor - rmax + r
    placed = np.zeros(len(p), dtype=bool)
    for k in range(len(rows)):
        now = np.flatnonzero(row_of == k)
        y = floor[now].copy()
        if placed.any():
            below = np.flatnonzero(placed)
            tree = cKDTree(p[below, :1])
            cand = tree.query_ball_point(p[now, :1], r[now] + rmax)
            cnt = np.fromiter((len(c) for c in cand), dtype=np.int64, count=len(cand))
            if cnt.sum():
                who = np.repeat(np.arange(len(now)), cnt)
                other = below[np.concatenate([np.asarray(c, dtype=np.int64) for c in cand])]
                dx = p[now[who], 0] - p[other, 0]
                reach = (r[now[who]] + r[other]) ** 2 - dx**2
                ok = reach > 0
                h = np.full(len(who), -np.inf)
                h[ok] = p[other[ok], 1] + np.sqrt(reach[ok])
                top = np.full(len(now), -np.inf)
                np.maximum.at(top, who, h)
                y = np.maximum(y, top)
        p[now, 1] = np.minimum(p[now, 1], y)
        placed[now] = True
    return p


def contact_network(g: Grains, gap: float) -> np.ndarray:
    """Label of each grain's cluster: grains closer than ``gap`` are connected."""
    if g.count < 2:
        return np.zeros(g.count, dtype=np.int64)
    rmax = float(g.r.max())
    pairs = cKDTree(g.y).query_pairs(2 * rmax + gap, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    d = np.linalg.norm(g.y[j] - g.y[i], axis=1) - g.r[i] - g.r[j]
    keep = d < gap
    A = coo_matrix((np.ones(keep.sum()), (i[keep], j[keep])), shape=(g.count, g.count))
    _, labels = connected_components(A, directed=False)
    return labels


def main_body(g: Grains, gap: float) -> np.ndarray:
    """Mask of the grains in the largest cluster of the contact network (grains closer than
    ``gap``): the pile without the grains that rolled or bounced away from it."""
    labels = contact_network(g, gap)
    if not len(labels):
        return np.zeros(0, dtype=bool)
    return labels == np.bincount(labels).argmax()


def surface_slope(g: Grains, mask: np.ndarray, lo: float = 0.15, hi: float = 0.85) -> float:
    """Angle (degrees) of the free surface of a pile: the top of the grains in ``mask`` is
    taken per column of width 2 r_max along x, and a line is fitted through the columns whose
    top lies between ``lo`` and ``hi`` of the pile's height (the flank, not the plateau or
    the toe)."""
    y, r = g.y[mask], g.r[mask]
    w = 2 * float(r.max())
    col = np.floor((y[:, 0] - y[:, 0].min()) / w).astype(np.int64)
    top = np.full(col.max() + 1, -np.inf)
    np.maximum.at(top, col, y[:, 1] + r)
    x = (np.arange(len(top)) + 0.5) * w
    base = float((y[:, 1] - r).min())
    h = top - base
    keep = np.isfinite(h) & (h >= lo * h.max()) & (h <= hi * h.max())
    if keep.sum() < 3:
        return float("nan")
    slope = np.polyfit(x[keep], h[keep], 1)[0]
    return float(np.degrees(np.arctan(abs(slope))))
