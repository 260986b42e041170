"""Measures of a granular impulse wave, as pure functions over arrays of grains and of the
free surface: the granular front, the runout of the contact network, the front's largest
speed, the Froude number's regime and the wave's crest.

The definitions are those of Leysens et al. (2025), section 5.2, which takes the regimes from
Sarlin et al. (2021), its [35]:

- the granular front is "the furthest grain at a height y = h0", the still-water level
  (here: the farthest edge among the grains that cut the line y = h0);
- the runout is "the position of the farthest grain still connected to the contact
  network" (its [9]), here the farthest edge in the largest set of grains that touch;
- Fr_f = v_fm / sqrt(g h0), with v_fm the largest horizontal speed of the front, and the
  regimes Fr_f < 0.35 nonlinear transition wave, 0.35 to 0.87 solitary non-breaking wave,
  above 0.87 transient bore.

Arrays hold one row per grain or node and one column per space dimension; "horizontal" is
the first column and "up" the last, so the functions serve 3D as they are.
"""

from __future__ import annotations

import numpy as np

from pfemdem_fenicsx.dem.grains import Grains, main_body

#: the bounds of Fr_f between the three regimes (Sarlin et al. 2021, in the paper, section 5.2)
REGIME_BOUNDS = (0.35, 0.87)
REGIMES = ("transition", "solitary", "bore")


def regime(fr: float) -> str:
    """The wave regime of a front Froude number: 'transition', 'solitary' or 'bore'."""
    if not np.isfinite(fr) or fr < 0:
        raise ValueError(f"a Froude number must be finite and non-negative, got {fr}")
    return REGIMES[int(np.searchsorted(REGIME_BOUNDS, fr, side="right"))]


def granular_front(y: np.ndarray, r: np.ndarray, level: float, depth: float = 0.05) -> float:
    """The farthest edge, in x, of the grains (centres ``y``, radii ``r``) that cut the
    horizontal line at height ``level`` by at least ``depth`` of their radius; NaN if none
    does (the front "goes to zero"). The depth keeps out the grains that rest on a bed at
    that level: they touch the line to the contact solver's tolerance, some on one side and
    some on the other from one output to the next."""
    y, r = np.asarray(y, dtype=float), np.asarray(r, dtype=float)
    cut = np.abs(y[:, -1] - level) < (1 - depth) * r
    return float((y[cut, 0] + r[cut]).max()) if cut.any() else np.nan


def network_runout(y: np.ndarray, r: np.ndarray, gap: float) -> float:
    """The farthest edge, in x, of the grains in the largest cluster of the contact network
    (grains closer than ``gap``, ``grains.main_body``): grains thrown ahead of the mass, or
    carried off by the water, do not count."""
    y, r = np.asarray(y, dtype=float), np.asarray(r, dtype=float)
    if len(r) == 0:
        return np.nan
    body = main_body(Grains.discs(y, r, 1.0), gap)
    return float((y[body, 0] + r[body]).max())


def largest_speed(t: np.ndarray, x: np.ndarray, window: float) -> float:
    """The largest slope of ``x(t)`` fitted by least squares over any ``window`` of time with
    at least three samples (NaNs skipped). A front moves by whole grains, one grain entering
    or leaving the line, so a difference between two outputs would be noise. The windows lie
    within the samples' span: one cut short by the end of the data (a few outputs over a
    few ms) would be that noise again. Data shorter than a window are fitted whole."""
    t, x = np.asarray(t, dtype=float), np.asarray(x, dtype=float)
    ok = np.isfinite(t) & np.isfinite(x)
    t, x = t[ok], x[ok]
    best = np.nan
    if len(t) == 0:
        return best
    last = t[-1] - window * (1.0 - 1e-9) if t[-1] - t[0] >= window else t[0]
    for k in range(len(t)):  # over the outputs, not in the time loop
        if t[k] > last:
            break
        sel = (t >= t[k]) & (t <= t[k] + window)
        if sel.sum() >= 3:
            s = np.polyfit(t[sel], x[sel], 1)[0]
            best = s if not np.isfinite(best) else max(best, s)
    return float(best)


def push_phase(x: np.ndarray, retreat: float) -> np.ndarray:
    """Mask of the samples of a front ``x`` (NaN: no front) before it first falls back by
    more than ``retreat`` from the farthest it reached: the phase in which the grains push
    the water. Once the mass is submerged, its top wavers about the still-water level and
    the front at that level jumps back and forth by many grains (the paper, section 5.2:
    the measure "does not lead to consistent results if grains are fully submerged")."""
    x = np.asarray(x, dtype=float)
    reach = np.fmax.accumulate(np.where(np.isfinite(x), x, -np.inf))
    back = np.isfinite(x) & (reach - x > retreat)
    end = int(np.argmax(back)) if back.any() else len(x)
    return np.arange(len(x)) < end


def crest(points: np.ndarray, ahead_of: float, level: float, rise: float) -> tuple[float, float]:
    """The wave crest: the highest of the free-surface ``points`` beyond x = ``ahead_of``
    (the grains' farthest edge), if it stands at least ``rise`` above ``level``; (NaN, NaN)
    otherwise (before the wave forms, the highest point is anywhere on a flat surface)."""
    p = np.asarray(points, dtype=float)
    p = p[p[:, 0] > ahead_of]
    if len(p) == 0 or p[:, -1].max() < level + rise:
        return np.nan, np.nan
    k = int(np.argmax(p[:, -1]))
    return float(p[k, 0]), float(p[k, -1])


def surface_crossings(x: np.ndarray, edges: np.ndarray, at: np.ndarray) -> np.ndarray:
    """How many free-surface edges (node pairs of ``x``) cross the vertical line at each
    abscissa of ``at``. A single-valued surface over a bed crosses once; an overturning
    crest, or a drop of its spray, more than once. Edges are taken half-open in x, so that
    a line through a node counts the surface there once."""
    at = np.atleast_1d(np.asarray(at, dtype=float))
    if edges is None or len(edges) == 0:
        return np.zeros(len(at), dtype=int)
    return _crossings(x, edges, at)[0].sum(axis=1)


def _crossings(x: np.ndarray, edges: np.ndarray, at: np.ndarray):
    """Which edges cross each vertical line x = at (verticals, edges; half-open in x), and
    the height where they do (inf where they do not)."""
    a, b = x[edges[:, 0]], x[edges[:, 1]]
    left, right = np.minimum(a[:, 0], b[:, 0]), np.maximum(a[:, 0], b[:, 0])
    hit = (left[None, :] <= at[:, None]) & (at[:, None] < right[None, :])
    dx = np.where(b[:, 0] == a[:, 0], 1.0, b[:, 0] - a[:, 0])
    y = a[None, :, -1] + (at[:, None] - a[None, :, 0]) / dx[None, :] * (b - a)[None, :, -1]
    return hit, np.where(hit, y, np.inf)


def front_overturn(
    x: np.ndarray,
    edges: np.ndarray,
    bounds: tuple[float, float],
    grains: np.ndarray | None = None,
    radii: np.ndarray | None = None,
    level: float = -np.inf,
    n: int = 400,
) -> float:
    """Where the free surface overturns between the abscissae ``bounds`` (e.g. the wave's
    front face, from its crest to the far shore): the first of ``n`` verticals there that
    crosses the surface more than once, with the air under the fold (between its lowest and
    second-lowest crossings) reaching above ``level`` (the still-water level) and no grain
    (centres ``grains``, ``radii``) reaching above its lowest crossing; NaN if none does. A
    plunging crest folds the surface over air above the still water; a cavity below it (a
    slide's impact crater) and water lifted over grains that break through are not
    counted."""
    lo, hi = bounds
    if edges is None or len(edges) == 0 or not lo < hi:
        return np.nan
    at = np.linspace(lo, hi, n)
    hit, y = _crossings(x, edges, at)
    ys = np.sort(y, axis=1)
    lowest = ys[:, 0]
    folded = (hit.sum(axis=1) > 1) & (ys[:, min(1, ys.shape[1] - 1)] > level)
    if grains is not None and len(grains):
        # only the grains that reach into the bounds (a slide's thousands stay behind)
        g = (grains[:, 0] + radii >= lo) & (grains[:, 0] - radii <= hi)
        gy, gr = grains[g], radii[g]
        near = np.abs(gy[None, :, 0] - at[:, None]) < gr[None, :]
        top = np.where(near, gy[None, :, -1] + gr[None, :], -np.inf).max(axis=1, initial=-np.inf)
        folded &= top < lowest
    return float(at[np.argmax(folded)]) if folded.any() else np.nan


def crossing_speeds(
    t: np.ndarray, height: np.ndarray, speed: np.ndarray, level: float
) -> np.ndarray:
    """Each grain's speed when its centre first falls through ``level`` (the still-water
    level: its impact speed), interpolated linearly in time between the two outputs that
    bracket the crossing. ``height`` and ``speed`` have one row per output time ``t`` and
    one column per grain; NaN for a grain that never crosses (or starts below)."""
    h, v = np.asarray(height, dtype=float), np.asarray(speed, dtype=float)
    below = h < level
    out = np.full(h.shape[1], np.nan)
    if len(h) < 2:
        return out
    crossed = below[1:] & ~below[:-1]  # above at output k, below at k + 1
    has = crossed.any(axis=0) & ~below[0]
    k = np.argmax(crossed, axis=0)[has]
    j = np.flatnonzero(has)
    w = (h[k, j] - level) / (h[k, j] - h[k + 1, j])  # the crossing's share of the interval
    out[j] = (1 - w) * v[k, j] + w * v[k + 1, j]
    return out


def linear_phase_speed(period: float, depth: float, g: float = 9.81) -> float:
    """The phase speed omega / k of a linear water wave of ``period`` on water ``depth`` deep:
    k solves the dispersion relation omega^2 = g k tanh(k depth) (Newton's method from the
    shallow-water guess; it is monotone in k). Long waves tend to sqrt(g depth), short ones
    to g / omega."""
    if not (period > 0 and depth > 0 and g > 0):
        raise ValueError("period, depth and g must be positive")
    w = 2.0 * np.pi / period
    k = w / np.sqrt(g * depth)
    for _ in range(50):
        th = np.tanh(k * depth)
        f = g * k * th - w**2
        k_new = k - f / (g * th + g * k * depth * (1.0 - th**2))
        if abs(k_new - k) < 1e-14 * k:
            break
        k = k_new
    return float(w / k)


def crest_times(t: np.ndarray, heights: np.ndarray) -> tuple[float, float]:
    """The time of a gauge record's highest point and of the lowest point after it (the
    first crest and its trough: half a period apart for a wave of one period)."""
    i = int(np.argmax(heights))
    j = i + int(np.argmin(heights[i:]))
    return float(t[i]), float(t[j])
