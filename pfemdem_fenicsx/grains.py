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

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from . import contact_kernels
from .contacts import (
    BACKENDS,
    CRITERIA,
    METHODS,
    Contacts,
    NeighbourList,
    SolveInfo,
    detect,
    solve_contacts,
    warm_start,
)
from .packing import ballistic_deposit
from .statics import StaticsError, StaticsInfo, equilibrium_forces
from .walls import Wall, WallSet, closest_on_segments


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


def _inside_polygon(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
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
    p = p[_inside_polygon(p, poly)]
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


# -- time stepping -----------------------------------------------------------------------------
@dataclass(frozen=True)
class ContactLaw:
    """Coulomb friction between grains (mu) and with walls (mu_wall); the contact problem's
    tolerance ``tol`` on a displacement (m): the solver has converged when its residual
    (``criterion``, see ``contacts.solve_contacts``) times dt is below it. ``method`` and
    ``backend`` choose the solver and its kernel, ``skin`` the neighbour list's skin (in
    units of the smallest radius)."""

    mu: float = 0.5
    mu_wall: float = 0.5
    tol: float = 1e-9
    max_iter: int = 1000
    method: str = "gauss-seidel"
    relax: float = 1.0
    backend: str = "auto"  # "numpy" (the reference), "compiled" (numba), "auto": compiled if any
    skin: float = 0.5  # Verlet skin of the neighbour list, in units of the smallest radius
    criterion: str = "change"  # the largest change of a sweep; "normal"; "overlap"
    queue: bool = True  # compiled Gauss-Seidel with "change": solve from a queue of contacts

    def __post_init__(self):
        if self.mu < 0 or self.mu_wall < 0:
            raise ValueError("friction coefficients must be non-negative")
        if self.criterion not in CRITERIA:
            raise ValueError(f"criterion must be one of {CRITERIA}, not {self.criterion!r}")
        if not self.skin > 0:
            raise ValueError(f"the Verlet skin must be positive, got {self.skin}")
        if not self.tol > 0 or self.max_iter < 1:
            raise ValueError("tol must be positive and max_iter at least 1")
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, not {self.method!r}")
        if self.backend not in (*BACKENDS, "auto"):
            raise ValueError(f"backend must be auto or one of {BACKENDS}, not {self.backend!r}")
        if self.backend == "compiled" and not contact_kernels.HAVE_NUMBA:
            raise ValueError("backend 'compiled' needs numba (the fast extra); 'auto' falls back")
        if self.backend == "compiled" and self.method != "gauss-seidel":
            raise ValueError(f"the compiled backend has Gauss-Seidel only, not {self.method!r}")

    @property
    def kernel(self) -> str:
        """The backend the solver runs: ``auto`` is the compiled Gauss-Seidel where numba is
        installed, numpy otherwise (and for the other methods)."""
        if self.backend != "auto":
            return self.backend
        ok = contact_kernels.HAVE_NUMBA and self.method == "gauss-seidel"
        return "compiled" if ok else "numpy"


def step(
    g: Grains,
    dt: float,
    gravity,
    walls: WallSet | None = None,
    law: ContactLaw | None = None,
    force: np.ndarray | None = None,
    timer=None,
) -> SolveInfo:
    """One Moreau-Jean step: free velocities with gravity (and ``force`` per grain, N per
    unit depth), contact impulses, then positions (eq 23). The walls are used where they
    are (at the step's start; the caller moves them). ``timer`` (a ``StageTimer``) receives
    "dem-detect" and "dem-solve"."""
    law = law or ContactLaw()
    t0 = time.perf_counter()
    g.v += dt * np.asarray(gravity, dtype=float)
    if force is not None:
        g.v += dt * force / g.m[:, None]
    margin = 2.0 * g.max_speed() * dt + 1e-3 * float(g.r.min())
    if walls is not None:
        margin += 2.0 * walls.max_speed() * dt
    if g.neighbours is None or g.neighbours.skin != law.skin * float(g.r.min()):
        g.neighbours = NeighbourList(law.skin * float(g.r.min()))
    # a step that moves the grains by more than the skin takes a fresh search
    nl = g.neighbours if margin < g.neighbours.skin else None
    c = detect(g, walls, margin, law.mu, law.mu_wall, nl, compiled=law.kernel == "compiled")
    c.dt = dt
    warm_start(c, g.last_contacts)
    t1 = time.perf_counter()
    info = solve_contacts(
        g, c, dt, law.tol / dt, max_iter=law.max_iter, relax=law.relax, method=law.method,
        backend=law.kernel, criterion=law.criterion, queue=law.queue,
    )  # fmt: skip
    g.last_contacts = c
    g.y += dt * g.v
    if timer is not None:
        timer.add("dem-detect", t1 - t0)
        timer.add("dem-solve", time.perf_counter() - t1)
    return info


def substeps(dt: float, g: Grains, fraction: float = 0.1, force=None, gravity=None) -> int:
    """Number of solid sub-steps in a step dt: enough that no grain moves more than
    ``fraction`` of the smallest diameter per sub-step (section 4.7), judged on the present
    speeds plus what gravity and ``force`` add over dt."""
    if not g.count:
        return 1
    v = np.sqrt(np.einsum("nd,nd->n", g.v, g.v))
    acc = np.zeros(g.count)
    if gravity is not None:
        acc += float(np.linalg.norm(gravity))
    if force is not None:
        acc += np.linalg.norm(force, axis=1) / g.m
    vmax = float((v + acc * dt).max())
    return max(1, math.ceil(vmax * dt / (fraction * 2 * float(g.r.min()))))


@dataclass
class AdvanceInfo:
    substeps: int
    iterations: int  # the largest of the sub-steps
    residual: float
    contacts: Contacts | None
    converged: bool


def advance(
    g: Grains,
    t: float,
    dt: float,
    gravity,
    walls: WallSet | None = None,
    law: ContactLaw | None = None,
    force: np.ndarray | None = None,
    fraction: float = 0.1,
    timer=None,
) -> AdvanceInfo:
    """Advance the grains from t to t + dt in as many sub-steps as ``substeps`` asks for,
    with a constant external ``force`` over the step; the walls are placed at the start of
    each sub-step (and left there: the caller's clock places them next)."""
    n = substeps(dt, g, fraction, force, gravity)
    its, res, ok, info = 0, 0.0, True, None
    h, tk = dt / n, t
    for _ in range(n):
        if walls is not None:
            walls.move_to(tk)
        info = step(g, h, gravity, walls, law, force, timer)
        its, res, ok = max(its, info.iterations), max(res, info.residual), ok and info.converged
        tk = tk + h
    return AdvanceInfo(n, its, res, info.contacts, ok)


@dataclass
class SettleInfo:
    """How a settling goes: simulated time and steps, the speed of the last full window (the
    mass-weighted rms displacement over it, divided by its length), the lowest window speed
    so far, and the instantaneous rms speed."""

    time: float
    steps: int
    window_speed: float
    lowest_window_speed: float
    rms_speed: float


class SettlingError(RuntimeError):
    """The grains did not come to rest in the time allowed."""


def settle(
    g: Grains,
    walls: WallSet,
    gravity,
    law: ContactLaw,
    dt: float,
    rest_speed: float,
    max_time: float,
    hold: float = 0.05,
    damping: float = 0.0,
    progress: Callable[[SettleInfo], None] | None = None,
    statics: bool = False,
    statics_progress: Callable[[int, int], None] | None = None,
    statics_failed: Callable[[StaticsError], None] | None = None,
) -> tuple[float, int]:
    """Let the grains fall and pack under gravity, with the walls held where they are, until
    their speed over a window of ``hold`` seconds (the mass-weighted rms displacement over
    it, divided by ``hold``) is below ``rest_speed`` and no higher than over the window
    before; then set them at rest. The speed is measured on the displacement over a window,
    not on the velocities: with a loose contact tolerance the grains jitter at a few times
    tol / dt (the solver pushes apart overlaps of up to the tolerance), back and forth from
    step to step, while their positions move less (the 2000-grain column of
    ``benchmarks/packing.py`` when it settled: instantaneous rms 0.026 m/s, window speed
    0.017 m/s). The second condition keeps a column from counting as settled while it starts
    to slump: that deposit moved at 0.021 m/s over its first 0.05 s and at 0.089 m/s over
    its third. ``damping``
    (per step, in [0, 1)) takes that fraction of every velocity away before each step.
    ``progress`` is called after every step with a ``SettleInfo``. Returns the time and steps
    it took; raises ``SettlingError`` if they are not at rest after ``max_time``.

    ``statics``: first look for contact forces that hold the grains at rest where they are
    (``static_contacts``; ``statics_progress(slab, slabs)`` reports its slabs). Where they
    exist (a small ballistic deposit: 2,000 grains, not 8,000, docs/grains.md) the grains
    are at rest from the start, with those forces as the next step's warm start, and no
    settling is done (it returns 0 s, 0 steps). Where there are none (a lattice, whose
    grains do not yet touch; a deposit a grain of which would roll) ``statics_failed``
    receives the ``StaticsError`` and it settles.
    """
    if not 0.0 <= damping < 1.0:
        raise ValueError(f"damping must be in [0, 1), got {damping}")
    if not (rest_speed > 0 and hold > 0 and max_time > 0 and dt > 0):
        raise ValueError("rest_speed, hold, max_time and dt must be positive")
    t0 = walls.t
    still = WallSet(
        [Wall(w.name, w.points_at(t0), friction=w.friction) for w in walls.walls if w.present(t0)]
    )
    g.last_contacts = None
    if statics and g.count:
        try:
            c, _ = static_contacts(g, still, gravity, law, progress=statics_progress)
        except StaticsError as e:
            if statics_failed is not None:
                statics_failed(e)
        else:
            g.v[:] = 0.0
            g.w[:] = 0.0
            g.last_contacts = c
            return 0.0, 0
    steps_per_window = max(1, round(hold / dt))
    t, n, speed, lowest, before = 0.0, 0, np.inf, np.inf, np.inf
    y0 = g.y.copy()
    while t < max_time - 0.5 * dt:
        g.v *= 1.0 - damping
        g.w *= 1.0 - damping
        step(g, dt, gravity, still, law)
        t, n = t + dt, n + 1
        at_rest = False
        if n % steps_per_window == 0:
            d = g.y - y0
            before, speed = (
                speed,
                float(np.sqrt((g.m * np.einsum("nd,nd->n", d, d)).sum() / g.m.sum()))
                / (steps_per_window * dt),
            )
            lowest = min(lowest, speed)
            y0 = g.y.copy()
            at_rest = speed < rest_speed and speed <= before < np.inf
        if progress is not None:
            progress(SettleInfo(t, n, speed, lowest, g.rms_speed()))
        if at_rest:
            g.v[:] = 0.0
            g.w[:] = 0.0
            return t, n  # the last impulses, which hold the grains at rest, stay
    raise SettlingError(
        f"the grains did not come to rest in {max_time:g} s: their rms speed over windows of "
        f"{hold:g} s (displacement / window) was never below the rest speed {rest_speed:g} m/s "
        f"while no higher than over the window before; the lowest was {lowest:.3g} m/s, the "
        f"last {speed:.3g} m/s"
    )


def static_contacts(
    g: Grains,
    walls: WallSet | None,
    gravity,
    law: ContactLaw,
    force: np.ndarray | None = None,
    slab: int = 500,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[Contacts, StaticsInfo]:
    """The contacts of grains that touch (a ballistic deposit) with the forces that hold them
    at rest under ``gravity`` (and ``force``), found by ``statics.equilibrium_forces``: a
    warm start (impulses per second: ``dt`` 1, scaled to the step) with which the contact
    solver's first step finds every grain in equilibrium. Contacts are those with gaps
    below 1e-9 r_min (a contact with a gap cannot carry a force at rest). Raises
    ``StaticsError`` if no forces hold them (a grain that touches nothing, one that the
    loads from above would roll off its supports)."""
    c = detect(g, walls, 1e-9 * float(g.r.min()), law.mu, law.mu_wall,
               compiled=law.kernel == "compiled")  # fmt: skip
    f = g.m[:, None] * np.asarray(gravity, dtype=float)[None, :]
    if force is not None:
        f = f + force
    N, T, info = equilibrium_forces(c.i, c.j, c.n, c.mu, f, g.y[:, -1], slab=slab,
                                    progress=progress)  # fmt: skip
    c.p_n[:], c.p_t[:] = N, T
    c.dt = 1.0
    return c, info


# -- diagnostics -------------------------------------------------------------------------------
def max_overlap(g: Grains, walls: WallSet | None = None) -> float:
    """The largest interpenetration (m) between two discs or a disc and a wall (0 if none)."""
    c = detect(g, walls, 0.0, 0.0, 0.0)
    return float(max(0.0, -c.gap.min())) if c.count else 0.0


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
