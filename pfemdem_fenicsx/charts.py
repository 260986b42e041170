"""Charts of a run's time series, drawn once at its end (rank 0): the front against the
measured one (front.png), the wave gauges (gauges.png) and the instruments (probes.png,
pressure_sensors.png, wall_loads.png)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np


def plot_front(
    path: str | Path,
    T: np.ndarray,
    Z: np.ndarray,
    ref: np.ndarray | None,
    title: str = "",
    more: Mapping[str, np.ndarray] | None = None,
) -> None:
    """PNG of the dimensionless front Z(T) against measured points; ``more`` adds curves
    (label: Z values at the same T), e.g. the grain front of a coupled run."""
    import matplotlib as mpl

    mpl.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.plot(T, Z, "-", label="fluid front" if more else "pfemdem-fenicsx")
    for label, z in (more or {}).items():
        ax.plot(T, z, "-", label=label)
    if ref is not None and len(ref):
        ax.plot(ref[:, 0], ref[:, 1], "o", mfc="none", label="Martin & Moyce (1952)")
    ax.set_xlabel("T = t sqrt(2 g / a)")
    ax.set_ylabel("Z = x_front / a")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_gauges(
    path: str | Path, t: np.ndarray, heights: Mapping[str, np.ndarray], title: str = ""
) -> None:
    """PNG of the free surface's height at each wave gauge against time (label: heights)."""
    plot_series(path, t, heights, "free surface height [m]", title, "gauge")


def plot_series(
    path: str | Path,
    t: np.ndarray,
    curves: Mapping[str, np.ndarray],
    ylabel: str,
    title: str = "",
    legend: str = "",
) -> None:
    """PNG of named curves against time (NaN: a gap, as a dry probe's)."""
    import matplotlib as mpl

    mpl.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    for label, y in curves.items():
        ax.plot(t, y, "-", label=label)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(title=legend or None, fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
