"""Packing discs into a region by a ballistic deposit: each disc is dropped and rolls down
until it rests on two supports.

The discs are placed one at a time, in the order of their radii as given. Each starts at a
random x just below the region's top. It falls straight down until it touches a disc (or the
region's edge), then rolls over that support, downhill, until it touches a second one. It
rests there if the two contact points lie either side of its centre; otherwise it rolls on
over the new contact, or falls again once it is level with its support's centre. The
region's edges are segments: a disc lands on an edge that faces up (a level one holds it
alone), slides down an inclined one, and rolls over a corner (the vertices are fixed discs
of radius 0). A disc against an edge touches it, to round-off: the run's wall contacts are
the deposit's. Ties (a disc that reaches two contacts at once, or one that sits on top of
its support) go to the contact it meets, and a disc on top rolls away from the contact it
came from. This is the sequential deposit of Visscher and Bolsterli (Nature 239, 504,
1972). Here it packs discs of polydispersity 1.2 to an area fraction of 0.76-0.86 below the
ragged top (``tests/test_contact_kernels.py``), close to what settling under gravity gives.
Each disc rests under its own weight, not always under the discs dropped on it later: a
large deposit is not yet at rest (``statics``).

The kernel is a plain loop over discs written once: numba compiles it where it is installed
(the ``fast`` extra); without numba the same function runs as Python (the same result, about
a hundred times slower).
"""

from __future__ import annotations

import math

import numpy as np

from pfemdem_fenicsx import kernels
from pfemdem_fenicsx.kernels import HAVE_NUMBA, numba


def _free(x, y, r, px, py, pr, heads, nxt, x0, y0, h, nx, ny, reach, sa, sb, snv):
    """Whether a disc of radius r at (x, y) overlaps no placed disc and no edge."""
    cx = int((x - x0) / h)
    cy = int((y - y0) / h)
    for jy in range(max(cy - reach, 0), min(cy + reach + 1, ny)):
        for jx in range(max(cx - reach, 0), min(cx + reach + 1, nx)):
            k = heads[jy * nx + jx]
            while k >= 0:
                dx, dy = x - px[k], y - py[k]
                if dx * dx + dy * dy < (r + pr[k]) ** 2:
                    return False
                k = nxt[k]
    for s in range(len(sa)):
        if (x - sa[s, 0]) * snv[s, 0] + (y - sa[s, 1]) * snv[s, 1] < r:
            # within r of the edge's line: too close if the foot is on the edge
            tx, ty = sb[s, 0] - sa[s, 0], sb[s, 1] - sa[s, 1]
            L2 = tx * tx + ty * ty
            u = ((x - sa[s, 0]) * tx + (y - sa[s, 1]) * ty) / L2
            if 0.0 <= u <= 1.0:
                return False
    return True


def _on_edge(x, y, r, s, sa, sb, snv):
    """Whether the foot of (x, y) on edge s (the contact point of a disc of radius r whose
    centre is on the edge's offset line) lies on the edge."""
    fx, fy = x - r * snv[s, 0], y - r * snv[s, 1]
    tx, ty = sb[s, 0] - sa[s, 0], sb[s, 1] - sa[s, 1]
    u = ((fx - sa[s, 0]) * tx + (fy - sa[s, 1]) * ty) / (tx * tx + ty * ty)
    return -1e-12 <= u <= 1.0 + 1e-12


if HAVE_NUMBA:  # the deposit below calls the compiled helpers
    _free = numba.njit(cache=True)(_free)
    _on_edge = numba.njit(cache=True)(_on_edge)


def _deposit(xs, ys, radii, px, py, pr, nfixed, sa, sb, snv, svert, box, h, max_rolls, level,
             bins, bin_top):  # fmt: skip
    """Place discs of ``radii`` dropped at ``xs`` (the first ``nfixed`` entries of px, py,
    pr are fixed discs: the region's vertices, radius 0; the rest are filled in, in order)
    into the region bounded by the edges from ``sa`` to ``sb`` (inward unit normals ``snv``;
    ``svert``: the fixed disc at each edge's start and end). Returns the number placed and
    a status: 0 all placed, 1 the region is full (a disc's start at the top is taken), 2 a
    disc found no rest in ``max_rolls`` moves, 3 one found nothing below it. ``level``:
    each disc is dropped over the lowest of the surface's bins (edges ``bins``, the
    region's top over each ``bin_top``) instead of at ``xs``, at the offset into the bin
    that ``xs`` gives as a fraction of the region's width."""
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
    for q in range(len(radii)):
        rmax = max(rmax, radii[q])
    reach_cells = int(math.ceil(2.0 * rmax / h)) + 1  # noqa: RUF046 (numba)
    ns = len(sa)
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
        if not _free(x, y, r, px, py, pr, heads, nxt, x0, y0, h, nx, ny, reach_cells, sa, sb,
                     snv):  # fmt: skip
            return n - nfixed, 1
        support, prev, rest = -1, -1, False
        for _ in range(max_rolls):
            if support == -1:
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
                            if abs(dx) < s and k != prev:  # not the one it fell off
                                yc = py[k] + math.sqrt(s * s - dx * dx)
                                if yc <= y + 1e-8 * s and yc > best:
                                    best, who = yc, k
                            k = nxt[k]
                for e in range(ns):
                    if snv[e, 1] > 1e-12:  # an edge facing up: the centre lands on its offset
                        yc = sa[e, 1] + (r - (x - sa[e, 0]) * snv[e, 0]) / snv[e, 1]
                        if yc <= y + 1e-8 * r and yc > best and _on_edge(x, yc, r, e, sa, sb, snv):
                            best, who = yc, -2 - e
                if who == -1:
                    return n - nfixed, 3  # nothing below (round-off at an edge)
                y = best
                support = who
            elif support >= 0:
                # roll over the disc support, downhill, until a second contact
                a = support
                R1 = r + pr[a]
                th0 = math.atan2(y - py[a], x - px[a])
                side = 1.0 if x >= px[a] else -1.0
                if abs(x - px[a]) < 1e-12 * R1:  # on top of it: away from the last contact
                    if prev >= 0:
                        side = 1.0 if px[prev] <= x else -1.0
                    elif prev <= -2:
                        side = 1.0 if snv[-2 - prev, 0] >= 0.0 else -1.0
                    else:
                        side = 1.0 if (q % 2) == 0 else -1.0
                # angle travelled from th0 towards the level of a's centre (0 or pi)
                end = th0 if side > 0 else math.pi - th0
                if end <= 0.0:  # at or below the support's level: it falls
                    support, prev = -1, a
                    y -= 1e-9 * R1
                    continue
                hit, hit_t = -1, end
                # the direction it moves in; a contact it touches now and moves into stops it
                mvx, mvy = side * math.sin(th0), -side * math.cos(th0)
                for e in range(ns):
                    dist = (x - sa[e, 0]) * snv[e, 0] + (y - sa[e, 1]) * snv[e, 1] - r
                    if abs(dist) < 1e-9 * r and mvx * snv[e, 0] + mvy * snv[e, 1] < 0.0:
                        if _on_edge(x, y, r, e, sa, sb, snv):
                            hit, hit_t = -2 - e, 0.0
                cx = min(max(int((px[a] - x0) / h), 0), nx - 1)
                cy = min(max(int((py[a] - y0) / h), 0), ny - 1)
                for jy in range(max(cy - reach_cells, 0), min(cy + reach_cells + 1, ny)):
                    for jx in range(max(cx - reach_cells, 0), min(cx + reach_cells + 1, nx)):
                        k = heads[jy * nx + jx]
                        while k >= 0:
                            if k != a and hit_t > 0.0:
                                R2 = r + pr[k]
                                dx, dy = px[k] - x, py[k] - y
                                if (abs(math.sqrt(dx * dx + dy * dy) - R2) < 1e-9 * R2
                                        and mvx * dx + mvy * dy > 0.0):  # fmt: skip
                                    hit, hit_t = k, 0.0
                                    break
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
                                        if tr > 1e-12 and tr < hit_t + 1e-12:  # wins a tie
                                            hit, hit_t = k, tr
                            k = nxt[k]
                for e in range(ns if hit_t > 0.0 else 0):
                    # the circle (a, R1) meets the edge's offset line (P - A).nv = r
                    d0 = (px[a] - sa[e, 0]) * snv[e, 0] + (py[a] - sa[e, 1]) * snv[e, 1] - r
                    if abs(d0) < R1:
                        w = math.sqrt(R1 * R1 - d0 * d0)
                        for sgn in (-1.0, 1.0):
                            qx = px[a] - d0 * snv[e, 0] + sgn * w * snv[e, 1]
                            qy = py[a] - d0 * snv[e, 1] - sgn * w * snv[e, 0]
                            if _on_edge(qx, qy, r, e, sa, sb, snv):
                                th = math.atan2(qy - py[a], qx - px[a])
                                tr = side * (th0 - th)
                                tr = (tr + math.pi) % (2.0 * math.pi) - math.pi
                                if tr > 1e-12 and tr <= hit_t:  # an edge wins a tie
                                    hit, hit_t = -2 - e, tr
                th = th0 - side * hit_t
                x = px[a] + R1 * math.cos(th)
                y = py[a] + R1 * math.sin(th)
                if hit == -1:  # level with the support's centre: it falls again
                    support, prev = -1, a
                    y -= 1e-9 * R1
                    continue
                # two supports: at rest if their contact points lie either side of the centre
                ch = px[hit] - x if hit >= 0 else -snv[-2 - hit, 0]
                if (px[a] - x) * ch <= 0.0:
                    rest = True
                    break
                support, prev = hit, support  # both on one side: on over the new contact
            else:
                # slide down the edge until it meets a disc, another edge or the edge's end
                e = -2 - support
                tx, ty = snv[e, 1], -snv[e, 0]  # along the edge, start to end
                if abs(ty) < 1e-12:
                    rest = True  # a level edge holds it alone
                    break
                L = math.sqrt((sb[e, 0] - sa[e, 0]) ** 2 + (sb[e, 1] - sa[e, 1]) ** 2)
                u = (x - r * snv[e, 0] - sa[e, 0]) * tx + (y - r * snv[e, 1] - sa[e, 1]) * ty
                if ty > 0:  # downhill is towards the start
                    tx, ty = -tx, -ty
                    tb, hit = u, svert[e, 0]
                else:
                    tb, hit = L - u, svert[e, 1]
                tb = max(tb, 0.0)
                for e2 in range(ns):
                    den = tx * snv[e2, 0] + ty * snv[e2, 1]
                    if e2 != e and den < -1e-12:
                        gap = (x - sa[e2, 0]) * snv[e2, 0] + (y - sa[e2, 1]) * snv[e2, 1] - r
                        tau = -gap / den
                        if tau > -1e-9 * r and tau < tb and _on_edge(x + tau * tx, y + tau * ty, r,
                                                                      e2, sa, sb, snv):  # fmt: skip
                            tb, hit = max(tau, 0.0), -2 - e2
                c0 = 0.0
                while c0 < tb:
                    mx, my = x + (c0 + 0.5 * h) * tx, y + (c0 + 0.5 * h) * ty
                    cx = min(max(int((mx - x0) / h), 0), nx - 1)
                    cy = min(max(int((my - y0) / h), 0), ny - 1)
                    for jy in range(max(cy - reach_cells, 0), min(cy + reach_cells + 1, ny)):
                        for jx in range(max(cx - reach_cells, 0), min(cx + reach_cells + 1, nx)):
                            k = heads[jy * nx + jx]
                            while k >= 0:
                                R2 = r + pr[k]
                                b = (x - px[k]) * tx + (y - py[k]) * ty
                                c = (x - px[k]) ** 2 + (y - py[k]) ** 2 - R2 * R2
                                disc = b * b - c
                                if disc > 0.0 and b < 0.0:  # approaching k
                                    tau = -b - math.sqrt(disc)
                                    if tau > -1e-9 * r and tau < tb:
                                        tb, hit = max(tau, 0.0), k
                                k = nxt[k]
                    c0 += h
                x, y = x + tb * tx, y + tb * ty
                if hit >= 0 and hit < nfixed:
                    support, prev = hit, support  # the edge's end: it rolls over the corner
                    continue
                ch = px[hit] - x if hit >= 0 else -snv[-2 - hit, 0]
                if -snv[e, 0] * ch <= 0.0:
                    rest = True
                    break
                support, prev = hit, support
        if not rest:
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
    level: bool = False,
) -> np.ndarray:
    """Centres of discs of ``radii`` packed into ``polygon`` (counter-clockwise, closed by
    its last edge) by the ballistic deposit above, dropped in the order given at x uniform
    over the polygon's width, from just below its top edge (so the top edges should be
    level: a column, a box). Raises ``ValueError`` if the region is full before all are
    placed. The compiled kernels run the deposit in numba, the numpy twin in plain Python."""
    poly = np.asarray(polygon, dtype=float)
    r = np.asarray(radii, dtype=float)
    if len(r) == 0:
        return np.empty((0, 2))
    if np.any(r <= 0):
        raise ValueError("radii must be positive")
    area = 0.5 * np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    if area <= 0:
        raise ValueError("the region must be a counter-clockwise polygon")
    rmax = float(r.max())
    nv = len(poly)
    sa, sb = poly, np.roll(poly, -1, axis=0)
    t = sb - sa
    L = np.hypot(t[:, 0], t[:, 1])
    if np.any(L <= 0):
        raise ValueError("the region has a repeated vertex")
    snv = np.column_stack([-t[:, 1], t[:, 0]]) / L[:, None]  # inward: left of each edge
    svert = np.column_stack([np.arange(nv), (np.arange(nv) + 1) % nv]).astype(np.int64)
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    rng = np.random.default_rng(seed)
    xs = rng.uniform(lo[0] + 1.05 * r, hi[0] - 1.05 * r)
    ys = _top(poly, xs) - 1.05 * r  # clear of the top edge
    n = nv + len(r)
    px, py, pr = np.zeros(n), np.zeros(n), np.zeros(n)
    px[:nv], py[:nv] = poly[:, 0], poly[:, 1]  # the vertices: fixed discs of radius 0
    box = np.array([lo[0] - rmax, lo[1] - rmax, hi[0] + rmax, hi[1]])
    kernel = _deposit_kernel if kernels.compiled() else _deposit
    nb = max(int((hi[0] - lo[0]) / (2.0 * rmax)), 1)
    bins = np.linspace(lo[0], hi[0], nb + 1)
    bin_top = _top(poly, np.clip(0.5 * (bins[:-1] + bins[1:]), lo[0], hi[0]))
    sa, sb = np.ascontiguousarray(sa), np.ascontiguousarray(sb)
    placed, status = kernel(xs, ys, r, px, py, pr, nv, sa, sb, snv, svert, box, 2.0 * rmax,
                            10_000, level, bins, bin_top)  # fmt: skip
    if status == 1:
        raise ValueError(
            f"the region holds {placed} discs of radius up to {rmax:g} m, {len(r)} asked for"
        )
    if status >= 2:
        why = "found no rest" if status == 2 else "fell through the region's edge"
        raise RuntimeError(f"ballistic deposit: disc {placed} {why}")
    return np.column_stack([px[nv:], py[nv:]])
