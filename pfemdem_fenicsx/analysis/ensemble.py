"""Statistics of an ensemble of runs that differ only in a seed or a swept value: each
scalar's mean, standard deviation and 95% interval of the mean (Student's t, as the members
are few), and the band of a time series over the members. Pure functions over arrays."""

from __future__ import annotations

import numpy as np
from scipy import stats


def interval(values, level: float = 0.95) -> dict[str, float]:
    """n, mean, sample standard deviation and the ``level`` interval of the mean,
    mean -+ t_{(1 + level)/2, n - 1} s / sqrt(n), of the finite ``values`` (NaN ones, a
    member whose run did not give the quantity, are left out and not counted)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    n = len(v)
    if n == 0:
        return {"n": 0, "mean": np.nan, "std": np.nan, "lo": np.nan, "hi": np.nan}
    mean = float(v.mean())
    if n == 1:
        return {"n": 1, "mean": mean, "std": np.nan, "lo": np.nan, "hi": np.nan}
    s = float(v.std(ddof=1))
    half = float(stats.t.ppf(0.5 + level / 2, n - 1)) * s / np.sqrt(n)
    return {"n": n, "mean": mean, "std": s, "lo": mean - half, "hi": mean + half}


def band(series: list[tuple[np.ndarray, np.ndarray]], points: int = 200, level: float = 0.95):
    """The members' time series (t, y) on a common grid over the time they all cover: the
    grid, the mean and the ``level`` interval of the mean at each time."""
    if not series:
        raise ValueError("no series")
    t0 = max(float(t[0]) for t, _ in series)
    t1 = min(float(t[-1]) for t, _ in series)
    grid = np.linspace(t0, t1, points)
    ys = np.array([np.interp(grid, t, y) for t, y in series])
    n = len(ys)
    mean = ys.mean(axis=0)
    if n < 2:
        return grid, mean, mean, mean
    half = stats.t.ppf(0.5 + level / 2, n - 1) * ys.std(axis=0, ddof=1) / np.sqrt(n)
    return grid, mean, mean - half, mean + half
