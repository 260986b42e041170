"""Compiled loops of the grain-fluid exchange (optional: numba, in the ``fast`` extra).

Each loop here has a numpy reference that is the definition of what it computes:

- ``candidate_pieces``: the exact disc-triangle pieces of ``overlaps.disc_triangle_overlap``
  (the triangle as the signed sum of the triangles (centre, P, Q) over its edges, each cut
  by the circle into a triangle and two sectors), pair by pair, with an exact rejection of
  the pairs that miss;
- ``near_pairs``, ``lens_pairs``, ``bump_cells``: the pairs within per-point reaches
  (a k-d tree's ``sparse_distance_matrix``), through uniform bins; the voidage's lenses
  (``overlaps.lens_area``); the bump's cell weights (``overlaps.bump_projection``);
- the projection matrices' assembly and products are in ``matrix_kernels``.

At a few thousand pairs the cost of the numpy forms is the number of passes over arrays,
not the arithmetic; these loops cost the arithmetic (docs/coupling.md, "The exchange's
parts"). ``tests/test_closure.py`` compares each with its reference.
"""

from __future__ import annotations

import math

import numpy as np

from pfemdem_fenicsx.kernels import HAVE_NUMBA, numba


def _edge_piece(px, py, qx, qy, R):
    """Signed area and first moment of disc(0, R) cut by the triangle (0, p, q)."""
    R2 = R * R
    if px * px + py * py <= R2 and qx * qx + qy * qy <= R2:  # the edge inside: no sector
        tri = 0.5 * (px * qy - py * qx)
        return tri, tri * (px + qx) / 3.0, tri * (py + qy) / 3.0
    dx, dy = qx - px, qy - py
    a = dx * dx + dy * dy
    b = px * dx + py * dy
    disc = b * b - a * (px * px + py * py - R2)
    s1 = 0.0
    s2 = 0.0
    if disc > 0.0 and a > 0.0:
        sq = math.sqrt(disc)
        s1 = min(max((-b - sq) / a, 0.0), 1.0)
        s2 = min(max((-b + sq) / a, 0.0), 1.0)
        if not s2 > s1:
            s1 = 0.0
            s2 = 0.0
    ux, uy = px + s1 * dx, py + s1 * dy
    vx, vy = px + s2 * dx, py + s2 * dy
    tri = 0.5 * (ux * vy - uy * vx)
    # the two sectors' angles, p to u and v to q, as one: the argument of conj(p) u conj(v) q
    # (each is below pi and they turn the same way, so their sum is too)
    ar, ai = px * ux + py * uy, px * uy - py * ux
    br, bi = vx * qx + vy * qy, vx * qy - vy * qx
    theta = math.atan2(ar * bi + ai * br, ar * br - ai * bi)
    area = tri + 0.5 * R2 * theta
    n_p, n_q = math.hypot(px, py), math.hypot(qx, qy)
    # a cut point is on the circle; else u is p, and v is q (chord to q) or p (no chord)
    n_u = R if s1 > 0.0 else n_p
    n_v = n_q if s2 >= 1.0 else (R if s2 > 0.0 else n_p)
    ip = 1.0 / n_p if n_p > 0.0 else 1.0
    iq = 1.0 / n_q if n_q > 0.0 else 1.0
    iu = 1.0 / n_u if n_u > 0.0 else 1.0
    iv = 1.0 / n_v if n_v > 0.0 else 1.0
    k = R2 * R / 3.0
    mx = tri * (ux + vx) / 3.0 + k * (uy * iu - py * ip + qy * iq - vy * iv)
    my = tri * (uy + vy) / 3.0 + k * (px * ip - ux * iu + vx * iv - qx * iq)
    return area, mx, my


if HAVE_NUMBA:
    _edge_piece = numba.njit(cache=True)(_edge_piece)


def _misses(cx, cy, R, tx, ty):
    """True if the disc (c, R) and the triangle (tx, ty) do not meet: the centre is outside
    the triangle and every edge's nearest point to it is farther than R (then no point of
    the triangle is nearer: exact)."""
    pos = False
    neg = False
    for e in range(3):
        f = (e + 1) % 3
        ax, ay = tx[e] - cx, ty[e] - cy
        dx, dy = tx[f] - tx[e], ty[f] - ty[e]
        side = ax * dy - ay * dx  # the centre's side of edge e (its sign)
        pos = pos or side > 0.0
        neg = neg or side < 0.0
        L = dx * dx + dy * dy
        t = min(max(-(ax * dx + ay * dy) / L, 0.0), 1.0) if L > 0.0 else 0.0
        px, py = ax + t * dx, ay + t * dy
        if px * px + py * py <= R * R:
            return False
    return pos and neg  # on both sides of some edges: outside the triangle


if HAVE_NUMBA:
    _misses = numba.njit(cache=True)(_misses)


def _candidates(y, R, tx, ty, cen, own, grain, cell, area, gx, gy, lam):
    """Every candidate pair (grain, cell): no piece if the cell's reach misses the disc, the
    whole cell if its three vertices are inside, else the cut of the three ``_edge_piece``;
    and the P1 shape functions at the piece's centroid (``overlaps.p1_weights``)."""
    for k in range(len(grain)):
        p = grain[k]
        c = cell[k]
        cx, cy, Rp = y[p, 0], y[p, 1], R[p]
        dcx, dcy = cen[c, 0] - cx, cen[c, 1] - cy
        reach = Rp + own[c]
        if dcx * dcx + dcy * dcy >= reach * reach:
            area[k] = 0.0
            gx[k] = cx
            gy[k] = cy
            lam[k, 0] = lam[k, 1] = lam[k, 2] = 0.0
            continue
        inside = True
        for e in range(3):
            ex, ey = tx[c, e] - cx, ty[c, e] - cy
            if ex * ex + ey * ey > Rp * Rp:
                inside = False
                break
        if not inside and _misses(cx, cy, Rp, tx[c], ty[c]):
            area[k] = 0.0
            gx[k] = cx
            gy[k] = cy
            lam[k, 0] = lam[k, 1] = lam[k, 2] = 0.0
            continue
        if inside:
            a = 0.5 * abs((tx[c, 1] - tx[c, 0]) * (ty[c, 2] - ty[c, 0])
                          - (ty[c, 1] - ty[c, 0]) * (tx[c, 2] - tx[c, 0]))  # fmt: skip
            area[k] = a
            gx[k] = cen[c, 0]
            gy[k] = cen[c, 1]
            lam[k, 0] = lam[k, 1] = lam[k, 2] = 1.0 / 3.0
            continue
        A = 0.0
        MX = 0.0
        MY = 0.0
        for e in range(3):
            f = (e + 1) % 3
            a, mx, my = _edge_piece(tx[c, e] - cx, ty[c, e] - cy, tx[c, f] - cx, ty[c, f] - cy, Rp)
            A += a
            MX += mx
            MY += my
        cr = (tx[c, 1] - tx[c, 0]) * (ty[c, 2] - ty[c, 0]) - (ty[c, 1] - ty[c, 0]) * (
            tx[c, 2] - tx[c, 0]
        )
        sign = 1.0 if cr > 0 else (-1.0 if cr < 0 else 0.0)
        A *= sign
        if A > 0.0:
            area[k] = A
            gx[k] = cx + sign * MX / A
            gy[k] = cy + sign * MY / A
        else:
            area[k] = 0.0
            gx[k] = cx
            gy[k] = cy
        # barycentric coordinates of the centroid (Cramer's rule, as p1_weights)
        ax, ay = tx[c, 1] - tx[c, 0], ty[c, 1] - ty[c, 0]
        bx, by = tx[c, 2] - tx[c, 0], ty[c, 2] - ty[c, 0]
        wx, wy = gx[k] - tx[c, 0], gy[k] - ty[c, 0]
        inv = 1.0 / (ax * by - ay * bx)
        l1 = (wx * by - wy * bx) * inv
        l2 = (ax * wy - ay * wx) * inv
        lam[k, 0] = 1.0 - l1 - l2
        lam[k, 1] = l1
        lam[k, 2] = l2


if HAVE_NUMBA:
    _candidates = numba.njit(cache=True)(_candidates)


def candidate_pieces(y, R, tx, ty, cen, own, grain, cell):
    """Area, centroid and P1 weights at the centroid of every candidate pair (zero area where
    the disc misses the cell): the work of ``overlaps.mesh_overlaps`` after its candidate
    search, in one compiled loop. (tx, ty, cen, own): ``cell_geometry``."""
    k = len(grain)
    area, gx, gy = np.empty(k), np.empty(k), np.empty(k)
    lam = np.empty((k, 3))
    _candidates(np.ascontiguousarray(y[:, :2], dtype=float), np.ascontiguousarray(R, dtype=float),
                tx, ty, cen, own, np.ascontiguousarray(grain), np.ascontiguousarray(cell),
                area, gx, gy, lam)  # fmt: skip
    return area, np.column_stack([gx, gy]), lam


def _cell_geometry(x, cells, tx, ty, cen, own, area):
    for c in range(len(cells)):
        sx = 0.0
        sy = 0.0
        for e in range(3):
            tx[c, e] = x[cells[c, e], 0]
            ty[c, e] = x[cells[c, e], 1]
            sx += tx[c, e]
            sy += ty[c, e]
        cen[c, 0] = sx / 3.0
        cen[c, 1] = sy / 3.0
        far = 0.0
        for e in range(3):
            dx, dy = tx[c, e] - cen[c, 0], ty[c, e] - cen[c, 1]
            far = max(far, dx * dx + dy * dy)
        own[c] = math.sqrt(far)
        area[c] = 0.5 * abs((tx[c, 1] - tx[c, 0]) * (ty[c, 2] - ty[c, 0])
                            - (ty[c, 1] - ty[c, 0]) * (tx[c, 2] - tx[c, 0]))  # fmt: skip


if HAVE_NUMBA:
    _cell_geometry = numba.njit(cache=True)(_cell_geometry)


def cell_geometry(x, cells):
    """(tx, ty, cen, reach, area) of the triangles x[cells]: vertex coordinates (cells, 3)
    each, centroids (cells, 2), each centroid's distance to its farthest vertex and the
    areas, in one loop."""
    n = len(cells)
    tx, ty, cen, own = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 2)), np.empty(n)
    area = np.empty(n)
    _cell_geometry(np.ascontiguousarray(x), np.ascontiguousarray(cells, dtype=np.int64), tx, ty,
                   cen, own, area)  # fmt: skip
    return tx, ty, cen, own, area


def _bin_ranges(a, lo_x, lo_y, size, nbx, nby, reach, start):
    """Each point's range of bins, the (2 reach + 1)^2 around its own (clipped to the grid),
    as rows (i0, i1, j0, j1), and the number of points those bins hold (a bound on its
    pairs): the bins of a row i are contiguous, order[start[i nby + j0]:start[i nby + j1]]."""
    n = len(a)
    rng = np.empty((n, 4), dtype=np.int64)
    bound = 0
    for p in range(n):
        bx = math.floor((a[p, 0] - lo_x) / size)
        by = math.floor((a[p, 1] - lo_y) / size)
        rng[p, 0], rng[p, 1] = max(bx - reach, 0), min(bx + reach + 1, nbx)
        rng[p, 2], rng[p, 3] = max(by - reach, 0), min(by + reach + 1, nby)
        for i in range(rng[p, 0], rng[p, 1]):
            bound += start[i * nby + rng[p, 3]] - start[i * nby + rng[p, 2]]
    return rng, bound


if HAVE_NUMBA:
    _bin_ranges = numba.njit(cache=True)(_bin_ranges)


def _near_pairs(a, ra, b, rb, order, start, lo_x, lo_y, size, nbx, nby, skip_self):
    """Every pair (i, j) with |a_i - b_j| < ra_i + rb_j, b found through its bins (size no
    smaller than the largest ra + rb: the 3 x 3 around a_i), point by point of a, in one
    pass (into arrays sized by the bins' counts, a bound)."""
    rng, bound = _bin_ranges(a, lo_x, lo_y, size, nbx, nby, 1, start)
    first = np.empty(bound, dtype=np.int64)
    out = np.empty(bound, dtype=np.int64)
    k = 0
    for i in range(len(a)):
        cx, cy = a[i, 0], a[i, 1]
        for p in range(rng[i, 0], rng[i, 1]):
            for s in range(start[p * nby + rng[i, 2]], start[p * nby + rng[i, 3]]):
                j = order[s]
                dx, dy = b[j, 0] - cx, b[j, 1] - cy
                reach = ra[i] + rb[j]
                if dx * dx + dy * dy < reach * reach and not (skip_self and j == i):
                    first[k] = i
                    out[k] = j
                    k += 1
    return first[:k], out[:k]


if HAVE_NUMBA:
    _near_pairs = numba.njit(cache=True)(_near_pairs)


def _sort_into_bins(b, lo_x, lo_y, hi_x, hi_y, size, nbx, nby):
    """Counting sort of the points of b inside [lo, hi] into nbx x nby bins of ``size``:
    (order, start), the points of bin k being order[start[k]:start[k + 1]]."""
    key = np.full(len(b), -1, dtype=np.int64)
    start = np.zeros(nbx * nby + 1, dtype=np.int64)
    for j in range(len(b)):
        if lo_x <= b[j, 0] <= hi_x and lo_y <= b[j, 1] <= hi_y:
            i = min(int((b[j, 0] - lo_x) / size), nbx - 1)
            k = min(int((b[j, 1] - lo_y) / size), nby - 1)
            key[j] = i * nby + k
            start[key[j] + 1] += 1
    for k in range(nbx * nby):
        start[k + 1] += start[k]
    fill = start[:-1].copy()
    order = np.empty(start[nbx * nby], dtype=np.int64)
    for j in range(len(b)):
        if key[j] >= 0:
            order[fill[key[j]]] = j
            fill[key[j]] += 1
    return order, start


if HAVE_NUMBA:
    _sort_into_bins = numba.njit(cache=True)(_sort_into_bins)


def _bins(a, b, size, lo, hi, count):
    """Uniform bins of ``b``'s points inside [lo, hi] (those outside reach no point of a),
    of at least ``size``, widened until they are no more than 4 x ``count``."""
    ex, ey = float(hi[0] - lo[0]), float(hi[1] - lo[1])
    while (ex // size + 1) * (ey // size + 1) > 4 * count:
        size *= 2.0
    nbx, nby = int(ex // size) + 1, int(ey // size) + 1
    order, start = _sort_into_bins(b, float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]),
                                   size, nbx, nby)  # fmt: skip
    return order, start, size, nbx, nby


def near_pairs(a, ra, b, rb, skip_self: bool = False):
    """(i, j) of every pair of points a_i, b_j closer than ra_i + rb_j, sorted by i then in
    bin order (a k-d tree's ``sparse_distance_matrix`` for per-point reaches, in one
    compiled loop over uniform bins of b). ``skip_self``: a and b are the same points, and
    (i, i) is left out."""
    a = np.ascontiguousarray(a[:, :2], dtype=float)
    b = np.ascontiguousarray(b[:, :2], dtype=float)
    ra = np.ascontiguousarray(ra, dtype=float)
    rb = np.ascontiguousarray(rb, dtype=float)
    if len(a) == 0 or len(b) == 0:
        e = np.empty(0, dtype=np.int64)
        return e, e
    size = float(ra.max() + rb.max())
    lo, hi = a.min(axis=0) - size, a.max(axis=0) + size
    order, start, size, nbx, nby = _bins(a, b, size, lo, hi, len(a) + len(b))
    return _near_pairs(a, ra, b, rb, order, start, float(lo[0]), float(lo[1]), size, nbx, nby,
                       skip_self)  # fmt: skip


def _lens(y, p, q, R, r, out):
    """``overlaps.lens_area`` of disc (y_p, R_p) and disc (y_q, r_q), pair by pair."""
    for k in range(len(p)):
        a, b = R[p[k]], r[q[k]]
        dd = math.hypot(y[q[k], 0] - y[p[k], 0], y[q[k], 1] - y[p[k], 1])
        if dd <= abs(a - b):
            out[k] = math.pi * min(a, b) ** 2
        elif dd < a + b:
            c1 = min(max((dd * dd + a * a - b * b) / (2 * dd * a), -1.0), 1.0)
            c2 = min(max((dd * dd + b * b - a * a) / (2 * dd * b), -1.0), 1.0)
            kk = (-dd + a + b) * (dd + a - b) * (dd - a + b) * (dd + a + b)
            out[k] = a * a * math.acos(c1) + b * b * math.acos(c2) - 0.5 * math.sqrt(max(kk, 0.0))
        else:
            out[k] = 0.0


if HAVE_NUMBA:
    _lens = numba.njit(cache=True)(_lens)


def lens_pairs(y, R, r):
    """Ordered pairs (p, q), p != q, whose discs (y_p, R_p) and (y_q, r_q) meet, and the area
    of the lens between them (``coupling.voidage_disc_overlaps``), in compiled loops."""
    y = np.ascontiguousarray(y[:, :2], dtype=float)
    p, q = near_pairs(y, R, y, r, skip_self=True)
    out = np.empty(len(p))
    _lens(y, p, q, np.ascontiguousarray(R, dtype=float), np.ascontiguousarray(r, dtype=float),
          out)  # fmt: skip
    return p, q, out


def _bump_cells(y, H, V, area, cen, order, start, lo_x, lo_y, size, nbx, nby):
    """Each grain's bump at the centroids of the cells within H_p (found through the bins of
    ``bump_cells``), w_c = |c| (1 - rho_c^2 / H_p^2)^2, scaled so that the grain's weights
    add up to V_p: CSR over the grains (indptr, cell, weight) and each grain's total weight
    before the scaling (0: no cell in its bump)."""
    n = len(y)
    rng, bound = _bin_ranges(y, lo_x, lo_y, size, nbx, nby, math.ceil(H.max() / size), start)
    indptr = np.zeros(n + 1, dtype=np.int64)
    cell = np.empty(bound, dtype=np.int64)
    w = np.empty(bound)
    total = np.zeros(n)
    k = 0
    for p in range(n):
        cx, cy = y[p, 0], y[p, 1]
        inv = 1.0 / (H[p] * H[p])
        first = k
        for i in range(rng[p, 0], rng[p, 1]):
            for s in range(start[i * nby + rng[p, 2]], start[i * nby + rng[p, 3]]):
                c = order[s]
                dx, dy = cen[c, 0] - cx, cen[c, 1] - cy
                q2 = (dx * dx + dy * dy) * inv
                if q2 < 1.0:
                    cell[k] = c
                    w[k] = area[c] * (1.0 - q2) * (1.0 - q2)
                    total[p] += w[k]
                    k += 1
        if total[p] > 0.0:
            scale = V[p] / total[p]
            for j in range(first, k):
                w[j] *= scale
        indptr[p + 1] = k
    return indptr, cell[:k], w[:k], total


if HAVE_NUMBA:
    _bump_cells = numba.njit(cache=True)(_bump_cells)


def bump_cells(y, H, V, x, cells):
    """``_bump_cells`` over bins of the cell centroids of max H / 3 (or wider, ``_bins``)
    covering the grains' bounding box grown by max H."""
    n = len(y)
    if n == 0 or len(cells) == 0:
        return (
            np.zeros(n + 1, dtype=np.int64),
            np.empty(0, dtype=np.int64),
            np.empty(0),
            np.zeros(n),
        )
    _, _, cen, _, area = cell_geometry(x, cells)
    size = float(H.max())
    y2 = np.ascontiguousarray(y[:, :2], dtype=float)
    lo, hi = y2.min(axis=0) - size, y2.max(axis=0) + size
    order, start, size, nbx, nby = _bins(y2, cen, size / 3.0, lo, hi, len(cells) + n)
    return _bump_cells(y2, np.ascontiguousarray(H, dtype=float),
                       np.ascontiguousarray(V, dtype=float), area, cen, order, start,
                       float(lo[0]), float(lo[1]), size, nbx, nby)  # fmt: skip
