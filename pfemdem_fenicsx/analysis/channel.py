"""Steady flow of a Herschel-Bulkley fluid in a plane channel, and what a computed one is
measured by: the analytic profile and the plug's edges, as pure functions over arrays.

Between no-slip plates at y = 0 and y = H, driven along x by a body force density G (Pa/m),
the shear stress is G (H/2 - y) whatever the fluid. A Herschel-Bulkley fluid of yield stress
tau_y, consistency K and index n flows where |G (y - H/2)| > tau_y and moves as a rigid plug
of half-width y_0 = tau_y / G about the centre line; beyond it, K |du/dy|^n = G s with s the
distance past the plug's edge. The power law (tau_y = 0), the Bingham fluid (n = 1) and the
Newtonian channel (both) are special cases. See for instance Bird, Dai and Yarusso (1983),
"The rheology and flow of viscoplastic materials", Rev. Chem. Eng. 1, 1-70.
"""

from __future__ import annotations

import numpy as np


def herschel_bulkley_channel(
    y: np.ndarray, *, G: float, K: float, n: float, tau_y: float = 0.0, H: float = 1.0
) -> np.ndarray:
    """u(y) = n / (n + 1) (G / K)^(1/n) [a^(1 + 1/n) - s^(1 + 1/n)], a = H/2 - y_0 and
    s = max(|y - H/2| - y_0, 0): the steady velocity at heights ``y`` (0 <= y <= H). A yield
    stress that holds the whole channel (y_0 >= H/2) gives no flow."""
    if not (G > 0 and K > 0 and n > 0 and tau_y >= 0 and H > 0):
        raise ValueError("need G, K, n, H > 0 and tau_y >= 0")
    y = np.asarray(y, dtype=float)
    y0 = tau_y / G
    if y0 >= H / 2:
        return np.zeros_like(y)
    a = H / 2 - y0
    s = np.clip(np.abs(y - H / 2) - y0, 0.0, a)
    return n / (n + 1) * (G / K) ** (1 / n) * (a ** (1 + 1 / n) - s ** (1 + 1 / n))


def plug_edges(
    x: np.ndarray, cells: np.ndarray, ux: np.ndarray, *, n: float, H: float = 1.0,
    fit_above: float = 0.25,
) -> tuple[float, float]:  # fmt: skip
    """The plug's lower and upper edges in a computed P1 channel flow: on each side of the
    centre line y = H/2, a straight line fitted to |du/dy|^n over the cells (triangles
    ``cells`` of nodes ``x``) where |du/dy| exceeds ``fit_above`` of its largest value, and
    where that line reaches zero. By the momentum balance |du/dy|^n is linear in y where the
    fluid yields, so the fit needs no threshold on the (regularised) plug itself.

    ``x``: nodes (n_nodes, 2), ``ux``: the velocity along the channel at the nodes."""
    p = x[cells][:, :, :2]
    m = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], axis=1)
    du = ux[cells]
    rhs = np.stack([du[:, 1] - du[:, 0], du[:, 2] - du[:, 0]], axis=1)
    grad = np.linalg.solve(m, rhs[..., None])[..., 0]  # the P1 gradient, one per cell
    y, rate = p.mean(axis=1)[:, 1], np.abs(grad[:, 1])
    edges = []
    for side in (y < H / 2, y > H / 2):
        use = side & (rate > fit_above * rate.max())
        if use.sum() < 3:
            raise ValueError("too few sheared cells on a side of the channel to fit")
        slope, icpt = np.polyfit(y[use], rate[use] ** n, 1)
        edges.append(-icpt / slope)
    return edges[0], edges[1]


def channel_errors(
    x: np.ndarray, cells: np.ndarray, ux: np.ndarray, *, G: float, K: float, n: float,
    tau_y: float = 0.0, H: float = 1.0, x_line: float, h: float, half_band: float,
) -> tuple[float, float]:  # fmt: skip
    """How far a computed channel flow is from the analytic one: the largest difference of
    u_x on the nodes of the line x = ``x_line`` (within 0.6 ``h``), over the analytic
    largest speed, and, with a yield stress, the largest error of the plug's two edges (m;
    0 without one) from the cells within ``half_band`` of the line."""
    exact = herschel_bulkley_channel(x[:, 1], G=G, K=K, n=n, tau_y=tau_y, H=H)
    line = np.abs(x[:, 0] - x_line) < 0.6 * h
    if not line.any():
        raise ValueError(f"no node within {0.6 * h:g} of x = {x_line:g}")
    profile = float(np.abs(ux[line] - exact[line]).max() / exact.max())
    if tau_y == 0.0:
        return profile, 0.0
    band = np.abs(x[cells][:, :, 0].mean(axis=1) - x_line) < half_band
    lo, hi = plug_edges(x, cells[band], ux, n=n, H=H)
    y0 = tau_y / G
    return profile, float(max(abs(lo - (H / 2 - y0)), abs(hi - (H / 2 + y0))))
