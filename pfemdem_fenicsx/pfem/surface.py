"""The free surface's height above given abscissas (wave gauges)."""

from __future__ import annotations

import numpy as np


# -- wave gauges ---------------------------------------------------------------------------------
def surface_elevation(x: np.ndarray, edges: np.ndarray, at: np.ndarray) -> np.ndarray:
    """The height of the free surface above each abscissa of ``at``: the highest point at
    which a free-surface edge (node pairs of ``x``) crosses the vertical line there,
    interpolated along the edge (a splash above the water counts; a gauge with no free
    surface above it, dry or under a wall, reads NaN). A vertical edge on the line counts
    by its higher end."""
    at = np.atleast_1d(np.asarray(at, dtype=float))
    out = np.full(len(at), np.nan)
    if edges is None or len(edges) == 0:
        return out
    xa, ya = x[edges[:, 0], 0], x[edges[:, 0], 1]
    xb, yb = x[edges[:, 1], 0], x[edges[:, 1], 1]
    lo, hi = np.minimum(xa, xb), np.maximum(xa, xb)
    X = at[:, None]
    on = (lo[None, :] <= X) & (X <= hi[None, :])
    span = np.where(hi > lo, xb - xa, 1.0)
    s = np.clip((X - xa[None, :]) / span[None, :], 0.0, 1.0)
    y = np.where(hi > lo, ya + s * (yb - ya), np.maximum(ya, yb))
    y = np.where(on, y, -np.inf)
    top = y.max(axis=1)
    found = np.isfinite(top)
    out[found] = top[found]
    return out
