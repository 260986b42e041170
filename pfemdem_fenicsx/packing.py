"""Packing discs into a region by a ballistic deposit: each disc is dropped and rolls down
until it rests on two supports.

The discs are placed one at a time, in the order of their radii as given. Each starts at a
random x just below the region's top. It falls straight down until it touches a disc (or the
region's edge), then rolls over that support, downhill, until it touches a second one. It
rests there if its centre lies between the two supports; otherwise it rolls on over the
lower one, or falls again once it is level with its support's centre. The region's edges
are lined, outside, with small fixed discs (radius a quarter of the smallest disc, spaced by
their radius), so that the whole deposit is disc-disc geometry; they sit so that no
deposited disc overlaps an edge (the gaps left are at most 1% of the smallest radius).
This is the sequential deposit of Visscher and Bolsterli (Nature 239, 504, 1972). Here it
packs discs of polydispersity 1.2 to an area fraction of 0.78-0.80 below the ragged top
(``tests/test_contact_kernels.py``), close to what settling under gravity gives, so that a
short relaxation with the contact solver then brings the column to rest.

The kernel is a plain loop over discs written once: numba compiles it where it is installed
(the ``fast`` extra); without numba the same function runs as Python (the same result, about
a hundred times slower).
"""

from __future__ import annotations

import math

import numpy as np

from .contact_kernels import HAVE_NUMBA, numba


def _deposit(xs, ys, radii, px, py, pr, nfixed, box, h, max_rolls, level, bins, bin_top):
    """Place discs of ``radii`` dropped at ``xs`` (the first ``nfixed`` entries of px, py,
    pr are the fixed edge discs; the rest are filled in, in order). Returns the number
    placed and a status: 0 all placed, 1 the region is full (a disc's start at the top is
    taken), 2 a disc found no rest in ``max_rolls`` rolls. ``level``: each disc is dropped
    over the lowest of the surface's bins (edges ``bins``, the region's top over each
    ``bin_top``) instead of at ``xs``, at the offset into the bin that ``xs`` gives as a
    fraction of the region's width."""
    x0, y0, x1, y1 = box[0], box[1], box[2], box[3]
    nx = max(int((x1 - x0) / h) + 1, 1)
    ny = max(int((y1 - y0) / h) + 1, 1)
    heads = np.full(nx * ny, -1, dtype=np.int64)
    nxt = np.full(len(px), -1, dtype=np.int64)
    for k in range(nfixed):
        c = min(max(int((py[k] - y0) / h), 0), ny - 1) * nx + min(
            max(int((px[k] - x0) / h), 0), nx - 1
        )
        nxt[k] = heads[c]
        heads[c] = k
    rmax = 0.0
    for k in range(nfixed):
        rmax = max(rmax, pr[k])
    for q in range(len(radii)):
        rmax = max(rmax, radii[q])
    reach_cells = int(math.ceil(2.0 * rmax / h)) + 1  # noqa: RUF046 (numba)
    n = nfixed
    surface = np.full(max(len(bins) - 1, 1), -np.inf)  # the deposit's top over each bin
    for k2 in range(len(surface)):
        surface[k2] = y0
    for q in range(len(radii)):
        r = radii[q]
        x = xs[q]
        y = ys[q]
        if level:
            low = 0
            for k2 in range(len(surface)):
                if surface[k2] < surface[low]:
                    low = k2
            f = (xs[q] - bins[0]) / (bins[-1] - bins[0])  # a fraction in (0, 1)
            x = bins[low] + f * (bins[low + 1] - bins[low])
            x = min(max(x, bins[0] + 1.05 * r), bins[-1] - 1.05 * r)
            y = bin_top[low] - 1.05 * r
        # the start must be free; a full region leaves no free start
        free = True
        cx = int((x - x0) / h)
        cy = int((y - y0) / h)
        for jy in range(max(cy - reach_cells, 0), min(cy + reach_cells + 1, ny)):
            for jx in range(max(cx - reach_cells, 0), min(cx + reach_cells + 1, nx)):
                k = heads[jy * nx + jx]
                while k >= 0:
                    dx, dy = x - px[k], y - py[k]
                    if dx * dx + dy * dy < (r + pr[k]) ** 2:
                        free = False
                    k = nxt[k]
        if not free:
            return n - nfixed, 1
        support = -1
        for _ in range(max_rolls):
            if support < 0:
                # fall straight down from (x, y): the highest contact below
                best, who = -np.inf, -1
                cx = min(max(int((x - x0) / h), 0), nx - 1)
                cy = min(max(int((y - y0) / h), 0), ny - 1)
                for jy in range(0, min(cy + reach_cells + 1, ny)):
                    for jx in range(max(cx - reach_cells, 0), min(cx + reach_cells + 1, nx)):
                        k = heads[jy * nx + jx]
                        while k >= 0:
                            dx = x - px[k]
                            s = r + pr[k]
                            if abs(dx) < s:
                                yc = py[k] + math.sqrt(s * s - dx * dx)
                                if yc <= y + 1e-12 * s and yc > best:
                                    best, who = yc, k
                            k = nxt[k]
                if who < 0:
                    break  # nothing below: left the region (cannot happen inside edges)
                y = best
                support = who
            # roll over the support, downhill, until a second contact
            a = support
            R1 = r + pr[a]
            th0 = math.atan2(y - py[a], x - px[a])
            side = 1.0 if x >= px[a] else -1.0
            if abs(x - px[a]) < 1e-12 * R1:
                side = 1.0 if (q % 2) == 0 else -1.0
            # angle travelled from th0 towards the level of a's centre (0 or pi)
            end = th0 if side > 0 else math.pi - th0
            if end <= 0.0:  # at or below the support's level: it falls
                support = -1
                y -= 1e-9 * R1
                continue
            hit, hit_t = -1, end
            cx = min(max(int((px[a] - x0) / h), 0), nx - 1)
            cy = min(max(int((py[a] - y0) / h), 0), ny - 1)
            for jy in range(max(cy - reach_cells, 0), min(cy + reach_cells + 1, ny)):
                for jx in range(max(cx - reach_cells, 0), min(cx + reach_cells + 1, nx)):
                    k = heads[jy * nx + jx]
                    while k >= 0:
                        if k != a:
                            R2 = r + pr[k]
                            ex, ey = px[k] - px[a], py[k] - py[a]
                            d = math.sqrt(ex * ex + ey * ey)
                            if d < R1 + R2 and d > abs(R1 - R2) and d > 0.0:
                                # intersections of the circles (a, R1) and (k, R2)
                                base = math.atan2(ey, ex)
                                c = (R1 * R1 + d * d - R2 * R2) / (2.0 * R1 * d)
                                c = min(max(c, -1.0), 1.0)
                                dth = math.acos(c)
                                for sgn in (-1.0, 1.0):
                                    th = base + sgn * dth
                                    # travelled angle from th0 in the rolling direction
                                    tr = side * (th0 - th)
                                    tr = (tr + math.pi) % (2.0 * math.pi) - math.pi
                                    if tr > 1e-12 and tr < hit_t:
                                        hit, hit_t = k, tr
                        k = nxt[k]
            th = th0 - side * hit_t
            x = px[a] + R1 * math.cos(th)
            y = py[a] + R1 * math.sin(th)
            if hit < 0:  # level with the support's centre: it falls again
                support = -1
                y -= 1e-9 * R1
                continue
            # two supports: at rest if the centre lies between them
            if (px[a] - x) * (px[hit] - x) <= 0.0:
                support = -2
                break
            # both on one side: it rolls on over the new contact
            support = hit
        if support != -2:
            return n - nfixed, 2
        px[n], py[n], pr[n] = x, y, r
        if level:
            for k2 in range(len(surface)):
                if bins[k2 + 1] > x - r and bins[k2] < x + r:
                    surface[k2] = max(surface[k2], y + r)
        c = min(max(int((y - y0) / h), 0), ny - 1) * nx + min(max(int((x - x0) / h), 0), nx - 1)
        nxt[n] = heads[c]
        heads[c] = n
        n += 1
    return n - nfixed, 0


_deposit_kernel = numba.njit(cache=True)(_deposit) if HAVE_NUMBA else None


def edge_discs(polygon: np.ndarray, rmin: float) -> tuple[np.ndarray, np.ndarray]:
    """Fixed discs outside the polygon's edges (counter-clockwise polygon): radius rmin / 4,
    one per radius along each edge, centred 1% of rmin less than a radius outside it. A disc
    of radius r >= rmin touching one then keeps a gap to the edge of 0.01 rmin above a
    fixed disc and at least 0.004 rmin between two (the dip (rmin / 4)^2 / (8 (r + rmin / 4))
    is below 0.0063 rmin)."""
    rho = 0.25 * rmin
    out = []
    a, b = polygon, np.roll(polygon, -1, axis=0)
    for p, q in zip(a, b):
        e = q - p
        L = float(np.hypot(*e))
        t = e / L
        nout = np.array([t[1], -t[0]])  # right of a counter-clockwise edge: outside
        m = math.ceil(L / rho) + 1
        s = np.linspace(0.0, L, m)
        out.append(p + s[:, None] * t + (rho - 0.01 * rmin) * nout)
    c = np.concatenate(out)
    return c, np.full(len(c), rho)


def _top(poly: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Highest point of the polygon's edges above each x."""
    a, b = poly, np.roll(poly, -1, axis=0)
    lo, hi = np.minimum(a[:, 0], b[:, 0]), np.maximum(a[:, 0], b[:, 0])
    span = (x[:, None] >= lo) & (x[:, None] <= hi) & (hi > lo)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (x[:, None] - a[:, 0]) / (b[:, 0] - a[:, 0])
    y = np.where(span, a[:, 1] + t * (b[:, 1] - a[:, 1]), -np.inf)
    return y.max(axis=1)


def ballistic_deposit(
    polygon,
    radii: np.ndarray,
    seed: int = 0,
    compiled: bool | None = None,
    level: bool = False,
) -> np.ndarray:
    """Centres of discs of ``radii`` packed into ``polygon`` (counter-clockwise, closed by
    its last edge) by the ballistic deposit above, dropped in the order given at x uniform
    over the polygon's width, from just below its top edge (so the top edges should be
    level: a column, a box). Raises ``ValueError`` if the region is full before all are
    placed. ``compiled``: use the numba kernel (default: where numba is installed)."""
    poly = np.asarray(polygon, dtype=float)
    r = np.asarray(radii, dtype=float)
    if len(r) == 0:
        return np.empty((0, 2))
    if np.any(r <= 0):
        raise ValueError("radii must be positive")
    area = 0.5 * np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    if area <= 0:
        raise ValueError("the region must be a counter-clockwise polygon")
    rmin, rmax = float(r.min()), float(r.max())
    ex, er = edge_discs(poly, rmin)
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    rng = np.random.default_rng(seed)
    xs = rng.uniform(lo[0] + 1.05 * r, hi[0] - 1.05 * r)
    ys = _top(poly, xs) - 1.05 * r  # clear of the top edge's fixed discs
    n = len(ex) + len(r)
    px, py, pr = np.zeros(n), np.zeros(n), np.zeros(n)
    px[: len(ex)], py[: len(ex)], pr[: len(ex)] = ex[:, 0], ex[:, 1], er
    box = np.array([lo[0] - rmax, lo[1] - rmax, hi[0] + rmax, hi[1]])
    use = HAVE_NUMBA if compiled is None else compiled
    if use and not HAVE_NUMBA:
        raise ValueError("compiled deposit needs numba (the fast extra)")
    kernel = _deposit_kernel if use else _deposit
    nb = max(int((hi[0] - lo[0]) / (2.0 * rmax)), 1)
    bins = np.linspace(lo[0], hi[0], nb + 1)
    bin_top = _top(poly, np.clip(0.5 * (bins[:-1] + bins[1:]), lo[0], hi[0]))
    placed, status = kernel(xs, ys, r, px, py, pr, len(ex), box, 2.0 * rmax, 10_000, level,
                            bins, bin_top)  # fmt: skip
    if status == 1:
        raise ValueError(
            f"the region holds {placed} discs of radius up to {rmax:g} m, {len(r)} asked for"
        )
    if status == 2:
        raise RuntimeError(f"ballistic deposit: disc {placed} found no rest")
    return np.column_stack([px[len(ex) :], py[len(ex) :]])
