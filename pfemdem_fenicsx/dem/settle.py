"""Settling a packing under gravity before a run, or holding it by static contact forces."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pfemdem_fenicsx.dem.contacts import detect
from pfemdem_fenicsx.dem.grains import Grains
from pfemdem_fenicsx.dem.neighbours import Contacts
from pfemdem_fenicsx.dem.statics import StaticsError, StaticsInfo, equilibrium_forces
from pfemdem_fenicsx.dem.step import ContactLaw, step
from pfemdem_fenicsx.pfem.walls import Wall, WallSet


@dataclass
class SettleInfo:
    """How a settling goes: simulated time and steps, the speed of the last full window (the
    mass-weighted rms displacement over it, divided by its length), the lowest window speed
    so far, and the instantaneous rms speed."""

    time: float
    steps: int
    window_speed: float
    lowest_window_speed: float
    rms_speed: float


class SettlingError(RuntimeError):
    """The grains did not come to rest in the time allowed."""


def settle(
    g: Grains,
    walls: WallSet,
    gravity,
    law: ContactLaw,
    dt: float,
    rest_speed: float,
    max_time: float,
    hold: float = 0.05,
    damping: float = 0.0,
    progress: Callable[[SettleInfo], None] | None = None,
    statics: bool = False,
    statics_progress: Callable[[int, int], None] | None = None,
    statics_failed: Callable[[StaticsError], None] | None = None,
) -> tuple[float, int]:
    """Let the grains fall and pack under gravity, with the walls held where they are, until
    their speed over a window of ``hold`` seconds (the mass-weighted rms displacement over
    it, divided by ``hold``) is below ``rest_speed`` and no higher than over the window
    before; then set them at rest. The speed is measured on the displacement over a window,
    not on the velocities: with a loose contact tolerance the grains jitter at a few times
    tol / dt (the solver pushes apart overlaps of up to the tolerance), back and forth from
    step to step, while their positions move less (the 2000-grain column of
    ``benchmarks/packing.py`` when it settled: instantaneous rms 0.026 m/s, window speed
    0.017 m/s). The second condition keeps a column from counting as settled while it starts
    to slump: that deposit moved at 0.021 m/s over its first 0.05 s and at 0.089 m/s over
    its third. ``damping``
    (per step, in [0, 1)) takes that fraction of every velocity away before each step.
    ``progress`` is called after every step with a ``SettleInfo``. Returns the time and steps
    it took; raises ``SettlingError`` if they are not at rest after ``max_time``.

    ``statics``: first look for contact forces that hold the grains at rest where they are
    (``static_contacts``; ``statics_progress(slab, slabs)`` reports its slabs). Where they
    exist (a small ballistic deposit: 2,000 grains, not 8,000, docs/grains.md) the grains
    are at rest from the start, with those forces as the next step's warm start, and no
    settling is done (it returns 0 s, 0 steps). Where there are none (a lattice, whose
    grains do not yet touch; a deposit a grain of which would roll) ``statics_failed``
    receives the ``StaticsError`` and it settles.
    """
    if not 0.0 <= damping < 1.0:
        raise ValueError(f"damping must be in [0, 1), got {damping}")
    if not (rest_speed > 0 and hold > 0 and max_time > 0 and dt > 0):
        raise ValueError("rest_speed, hold, max_time and dt must be positive")
    t0 = walls.t
    still = WallSet(
        [Wall(w.name, w.points_at(t0), friction=w.friction) for w in walls.walls if w.present(t0)]
    )
    g.last_contacts = None
    if statics and g.count:
        try:
            c, _ = static_contacts(g, still, gravity, law, progress=statics_progress)
        except StaticsError as e:
            if statics_failed is not None:
                statics_failed(e)
        else:
            g.v[:] = 0.0
            g.w[:] = 0.0
            g.last_contacts = c
            return 0.0, 0
    steps_per_window = max(1, round(hold / dt))
    t, n, speed, lowest, before = 0.0, 0, np.inf, np.inf, np.inf
    y0 = g.y.copy()
    while t < max_time - 0.5 * dt:
        g.v *= 1.0 - damping
        g.w *= 1.0 - damping
        step(g, dt, gravity, still, law)
        t, n = t + dt, n + 1
        at_rest = False
        if n % steps_per_window == 0:
            d = g.y - y0
            before, speed = (
                speed,
                float(np.sqrt((g.m * np.einsum("nd,nd->n", d, d)).sum() / g.m.sum()))
                / (steps_per_window * dt),
            )
            lowest = min(lowest, speed)
            y0 = g.y.copy()
            at_rest = speed < rest_speed and speed <= before < np.inf
        if progress is not None:
            progress(SettleInfo(t, n, speed, lowest, g.rms_speed()))
        if at_rest:
            g.v[:] = 0.0
            g.w[:] = 0.0
            return t, n  # the last impulses, which hold the grains at rest, stay
    raise SettlingError(
        f"the grains did not come to rest in {max_time:g} s: their rms speed over windows of "
        f"{hold:g} s (displacement / window) was never below the rest speed {rest_speed:g} m/s "
        f"while no higher than over the window before; the lowest was {lowest:.3g} m/s, the "
        f"last {speed:.3g} m/s"
    )


def static_contacts(
    g: Grains,
    walls: WallSet | None,
    gravity,
    law: ContactLaw,
    force: np.ndarray | None = None,
    slab: int = 500,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[Contacts, StaticsInfo]:
    """The contacts of grains that touch (a ballistic deposit) with the forces that hold them
    at rest under ``gravity`` (and ``force``), found by ``statics.equilibrium_forces``: a
    warm start (impulses per second: ``dt`` 1, scaled to the step) with which the contact
    solver's first step finds every grain in equilibrium. Contacts are those with gaps
    below 1e-9 r_min (a contact with a gap cannot carry a force at rest). Raises
    ``StaticsError`` if no forces hold them (a grain that touches nothing, one that the
    loads from above would roll off its supports)."""
    c = detect(g, walls, 1e-9 * float(g.r.min()), law.mu, law.mu_wall)
    f = g.m[:, None] * np.asarray(gravity, dtype=float)[None, :]
    if force is not None:
        f = f + force
    N, T, info = equilibrium_forces(c.i, c.j, c.n, c.mu, f, g.y[:, -1], slab=slab,
                                    progress=progress)  # fmt: skip
    c.p_n[:], c.p_t[:] = N, T
    c.dt = 1.0
    return c, info
