"""Manning's friction of the fluid on a rough wall, as pure functions over the particle arrays.

A rough or vegetated shore has a boundary layer far thinner than any mesh that reaches a
landslide's scale. Hydraulics stands for it by a quadratic bed stress,
tau = rho g n^2 |u| u / d^(1/3), with d the depth of the flow over the bed and n Manning's
coefficient, tabulated for channels and floodplains of every kind (Chow, V. T. 1959,
Open-Channel Hydraulics, McGraw-Hill, Table 5-6: 0.025-0.033 for short grass, 0.035-0.07
for scattered brush and heavy weeds, 0.08-0.12 for a heavy stand of timber below the
branches). The fluid form takes it as a tangential traction -k (u - w)_t on a slip wall,
linear in u, with k = rho g n^2 |u - w|_t / d^(1/3) at the velocity of the last step
(``forms.wall_friction_form``).

The depth of a wall node is measured along the wall's inward normal: the distance to the
first other boundary edge that normal meets, the free surface over a shore or the opposite
wall of a closed channel.
"""

from __future__ import annotations

import numpy as np

from pfemdem_fenicsx.pfem.walls import WallSet, left_normals


def flow_depth(
    x: np.ndarray, nodes: np.ndarray, normals: np.ndarray, edges: np.ndarray, chunk: int = 2048
) -> np.ndarray:
    """For each node of ``nodes`` (indices into ``x``), the distance along its unit normal
    (``normals``, into the fluid) to the first boundary edge (node pairs of ``x``) the ray
    meets, the edges that touch the node left out; inf where it meets none."""
    out = np.full(len(nodes), np.inf)
    if len(nodes) == 0 or len(edges) == 0:
        return out
    a, b = x[edges[:, 0]], x[edges[:, 1]]
    s = b - a
    for lo in range(0, len(nodes), chunk):
        k = nodes[lo : lo + chunk]
        p, r = x[k][:, None, :], normals[lo : lo + chunk][:, None, :]
        q = a[None] - p
        denom = r[..., 0] * s[None, :, 1] - r[..., 1] * s[None, :, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (q[..., 0] * s[None, :, 1] - q[..., 1] * s[None, :, 0]) / denom
            v = (q[..., 0] * r[..., 1] - q[..., 1] * r[..., 0]) / denom
        touches = (edges[None, :, 0] == k[:, None]) | (edges[None, :, 1] == k[:, None])
        hit = (denom != 0) & (t > 0) & (v >= 0) & (v <= 1) & ~touches
        out[lo : lo + chunk] = np.where(hit, t, np.inf).min(axis=1)
    return out


def manning_coefficient(
    slip: np.ndarray, depth: np.ndarray, n: np.ndarray, rho: float, g: float, d_min: float
) -> np.ndarray:
    """k = rho g n^2 |slip| / max(d, d_min)^(1/3): the linearised Manning friction of nodes
    whose tangential velocity relative to the wall is ``slip`` (m/s) over a flow ``depth``
    deep; ``d_min`` bounds the depth below (the thin sheet at a runup's tip) and stands for
    the depth of a node whose normal meets no edge."""
    d = np.maximum(np.where(np.isfinite(depth), depth, d_min), d_min)
    return rho * g * np.asarray(n) ** 2 * np.abs(slip) / np.cbrt(d)


def wall_friction(
    x: np.ndarray, u: np.ndarray, nodes: np.ndarray, edges: np.ndarray, walls: WallSet,
    tol: float, rho: float, g: float, d_min: float,
) -> np.ndarray:  # fmt: skip
    """The friction coefficient k at every point of ``x`` (zero but on a wall with Manning's
    n > 0): of the mesh ``nodes`` (indices) within ``tol`` of such a wall, from their
    velocity ``u`` relative to the wall's, along it, and their depth over it through the
    boundary ``edges``."""
    k = np.zeros(len(x))
    if walls.n_segments == 0 or not (walls.seg_manning > 0).any() or len(nodes) == 0:
        return k
    _, seg, _ = walls.nearest(x[nodes], tol)
    keep = seg >= 0
    keep[keep] = walls.seg_manning[seg[keep]] > 0
    nodes, seg = nodes[keep], seg[keep]
    if len(nodes) == 0:
        return k
    normal = left_normals(walls.a[seg], walls.b[seg])
    tangent = np.column_stack([-normal[:, 1], normal[:, 0]])
    rel = u[nodes] - walls.velocity(seg, x[nodes])
    slip = np.einsum("kd,kd->k", rel, tangent)
    depth = flow_depth(x, nodes, normal, edges)
    k[nodes] = manning_coefficient(slip, depth, walls.seg_manning[seg], rho, g, d_min)
    return k
