"""Compiled disc-triangle overlaps (optional: numba, in the ``fast`` extra).

``overlaps.disc_triangle_overlap`` is the reference: the same closed-form pieces (the
triangle as the signed sum of the triangles (centre, P, Q) over its edges, each cut by the
circle into a triangle and two sectors), vectorised over pairs. A kernel of fixed width
(``coupling.Closure``) cuts some twenty thousand disc-triangle pairs per step, and there
the numpy passes over (pairs, edges) arrays cost more than the arithmetic; the loop below
costs the arithmetic. ``tests/test_closure.py`` compares the two.
"""

from __future__ import annotations

import math

import numpy as np

from .contact_kernels import HAVE_NUMBA, numba


def _edge_piece(px, py, qx, qy, R):
    """Signed area and first moment of disc(0, R) cut by the triangle (0, p, q)."""
    dx, dy = qx - px, qy - py
    a = dx * dx + dy * dy
    b = px * dx + py * dy
    R2 = R * R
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
    theta = math.atan2(px * uy - py * ux, px * ux + py * uy)
    theta += math.atan2(vx * qy - vy * qx, vx * qx + vy * qy)
    area = tri + 0.5 * R2 * theta
    n_p, n_q = math.hypot(px, py), math.hypot(qx, qy)
    n_u, n_v = math.hypot(ux, uy), math.hypot(vx, vy)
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


def candidate_pieces(y, R, tri, cen, own, grain, cell):
    """Area, centroid and P1 weights at the centroid of every candidate pair (zero area where
    the disc misses the cell): the work of ``overlaps.mesh_overlaps`` after its k-d tree,
    in one compiled loop."""
    k = len(grain)
    area, gx, gy = np.empty(k), np.empty(k), np.empty(k)
    lam = np.empty((k, 3))
    tx = np.ascontiguousarray(tri[:, :, 0])
    ty = np.ascontiguousarray(tri[:, :, 1])
    _candidates(np.ascontiguousarray(y, dtype=float), np.ascontiguousarray(R, dtype=float),
                tx, ty, np.ascontiguousarray(cen), np.ascontiguousarray(own),
                np.ascontiguousarray(grain), np.ascontiguousarray(cell), area, gx, gy,
                lam)  # fmt: skip
    return area, np.column_stack([gx, gy]), lam
