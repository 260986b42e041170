"""One NSCD step of the grains and its sub-steps (Moreau-Jean; section 3.2, eqs 10-13 and 23):
implicit Euler on the velocities, contact impulses that leave no contact overlapping at the
end of the step with every tangential impulse in the Coulomb cone, then the positions.
Walls are positioned by the caller's clock: ``step`` uses them where they are, and
``advance`` puts them at the time of each of its sub-steps."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from pfemdem_fenicsx.dem.contacts import detect, warm_start
from pfemdem_fenicsx.dem.grains import Grains
from pfemdem_fenicsx.dem.neighbours import Contacts, NeighbourList
from pfemdem_fenicsx.dem.solver import CRITERIA, METHODS, SolveInfo, solve_contacts
from pfemdem_fenicsx.pfem.walls import WallSet

# -- time stepping -----------------------------------------------------------------------------
#: ``absolute``: no grain moves more than the fraction of d_min per sub-step (section 4.7);
#: ``relative``: no two grains in contact range move more than it relative to each other, nor
#: a grain relative to a wall along the wall's normal, and no grain moves more than
#: ``SKIN_SHARE`` of the Verlet skin (so that no pair beyond the skin can meet within a
#: sub-step). A quarter: a sub-step's detection margin (twice the largest displacement) is
#: then half the skin, and the list lasts a sub-step or two; larger shares rebuild it every
#: sub-step and detect more pairs, smaller ones take more sub-steps
SUBSTEP_RULES = ("absolute", "relative")
SKIN_SHARE = 0.25


@dataclass(frozen=True)
class ContactLaw:
    """Coulomb friction between grains (mu) and with walls (mu_wall); the contact problem's
    tolerance ``tol`` on a displacement (m): the solver has converged when its residual
    (``criterion``, see ``contacts.solve_contacts``) times dt is below it. ``method`` chooses the
    solver (its compiled kernel or numpy twin: ``kernels``), ``skin`` the neighbour list's skin (in
    units of the smallest radius)."""

    mu: float = 0.5
    mu_wall: float = 0.5
    tol: float = 1e-9
    max_iter: int = 1000
    method: str = "gauss-seidel"
    relax: float = 1.0
    skin: float = 0.5  # Verlet skin of the neighbour list, in units of the smallest radius
    criterion: str = "change"  # the largest change of a sweep; "normal"; "overlap"
    queue: bool = True  # compiled Gauss-Seidel with "change": solve from a queue of contacts
    substep_rule: str = "absolute"  # what ``substeps`` bounds: see SUBSTEP_RULES
    spread_budget: float = 2.0  # the spread solve's budget: this many times max_iter

    def __post_init__(self):
        if self.mu < 0 or self.mu_wall < 0:
            raise ValueError("friction coefficients must be non-negative")
        if self.criterion not in CRITERIA:
            raise ValueError(f"criterion must be one of {CRITERIA}, not {self.criterion!r}")
        if not self.skin > 0:
            raise ValueError(f"the Verlet skin must be positive, got {self.skin}")
        if not self.tol > 0 or self.max_iter < 1:
            raise ValueError("tol must be positive and max_iter at least 1")
        if not self.spread_budget >= 1.0:
            raise ValueError(f"spread_budget must be at least 1, got {self.spread_budget}")
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, not {self.method!r}")
        if self.substep_rule not in SUBSTEP_RULES:
            raise ValueError(f"substep_rule must be one of {SUBSTEP_RULES}, "
                             f"not {self.substep_rule!r}")  # fmt: skip


def step(
    g: Grains,
    dt: float,
    gravity,
    walls: WallSet | None = None,
    law: ContactLaw | None = None,
    force: np.ndarray | None = None,
    timer=None,
) -> SolveInfo:
    """One Moreau-Jean step: free velocities with gravity (and ``force`` per grain, N per
    unit depth), contact impulses, then positions (eq 23). The walls are used where they
    are (at the step's start; the caller moves them). ``timer`` (a ``StageTimer``) receives
    "dem-detect" and "dem-solve"."""
    law = law or ContactLaw()
    t0 = time.perf_counter()
    g.v += dt * np.asarray(gravity, dtype=float)
    if force is not None:
        g.v += dt * force / g.m[:, None]
    margin = 2.0 * g.max_speed() * dt + 1e-3 * float(g.r.min())
    if walls is not None:
        margin += 2.0 * walls.max_speed() * dt
    if g.neighbours is None or g.neighbours.skin != law.skin * float(g.r.min()):
        g.neighbours = NeighbourList(law.skin * float(g.r.min()))
    # a step that moves the grains by more than the skin takes a fresh search
    nl = g.neighbours if margin < g.neighbours.skin else None
    c = detect(g, walls, margin, law.mu, law.mu_wall, nl)
    c.dt = dt
    warm_start(c, g.last_contacts)
    t1 = time.perf_counter()
    info = solve_contacts(
        g, c, dt, law.tol / dt, max_iter=law.max_iter, relax=law.relax, method=law.method,
        criterion=law.criterion, queue=law.queue,
    )  # fmt: skip
    g.last_contacts = c
    g.y += dt * g.v
    if timer is not None:
        timer.add("dem-detect", t1 - t0)
        timer.add("dem-solve", time.perf_counter() - t1)
    return info


def relative_speed(
    g: Grains, c: Contacts, dt: float = 0.0, f_acc: np.ndarray | None = None, g_acc: float = 0.0
) -> float:
    """The largest speed of the relative rule over the pairs of ``c``: between two grains,
    the norm of their relative velocity (plus what the force's difference, ``f_acc`` per
    grain in m/s^2, adds over dt; gravity is the same on both); between a grain and a wall,
    the relative velocity along the wall's normal (plus what gravity and the force add)."""
    if not c.count:
        return 0.0
    f_acc = np.zeros(g.count) if f_acc is None else f_acc
    disc = c.j >= 0
    i, j = c.i[disc], c.j[disc]
    dv = g.v[i] - g.v[j]
    pair = np.sqrt(np.einsum("kd,kd->k", dv, dv)) + (f_acc[i] + f_acc[j]) * dt
    iw = c.i[~disc]
    normal = np.abs(np.einsum("kd,kd->k", g.v[iw] - c.wall_velocity[~disc], c.n[~disc]))
    wall = normal + (g_acc + f_acc[iw]) * dt
    return float(max(pair.max(initial=0.0), wall.max(initial=0.0)))


def substeps(
    dt: float,
    g: Grains,
    fraction: float = 0.1,
    force=None,
    gravity=None,
    rule: str = "absolute",
    skin: float | None = None,
    walls: WallSet | None = None,
) -> int:
    """Number of solid sub-steps in a step dt, judged on the present speeds plus what gravity
    and ``force`` add over dt.

    - ``absolute``: enough that no grain moves more than ``fraction`` of the smallest diameter
      per sub-step (section 4.7).
    - ``relative``: what detection and the contact solve need. Each pair of the last
      sub-step's contacts (``g.last_contacts``, the pairs within its detection margin) moves
      by at most ``fraction`` of d_min relative to each other per sub-step; a grain against a
      wall, along the wall's normal (sliding along a straight wall keeps the linearised gap
      exact). And no grain moves more than ``SKIN_SHARE`` of the Verlet ``skin`` (m), wall
      motion included, so no pair outside the list can close its gap within a sub-step.
      Without contacts of a last step it is the absolute rule.
    """
    if not g.count:
        return 1
    v = np.sqrt(np.einsum("nd,nd->n", g.v, g.v))
    g_acc = float(np.linalg.norm(gravity)) if gravity is not None else 0.0
    f_acc = np.linalg.norm(force, axis=1) / g.m if force is not None else np.zeros(g.count)
    d_min = 2 * float(g.r.min())
    vmax = float((v + (g_acc + f_acc) * dt).max())
    c = g.last_contacts
    if rule == "absolute" or c is None or skin is None:
        return max(1, math.ceil(vmax * dt / (fraction * d_min)))
    wall_speed = walls.max_speed() if walls is not None else 0.0
    n_skin = math.ceil((vmax + wall_speed) * dt / (SKIN_SHARE * skin))
    rel = relative_speed(g, c, dt, f_acc, g_acc)
    n_rel = math.ceil(rel * dt / (fraction * d_min))
    return max(1, n_skin, n_rel)


@dataclass
class AdvanceInfo:
    substeps: int
    iterations: int  # the largest of the sub-steps
    residual: float
    contacts: Contacts | None
    converged: bool
    # per wall of ``walls.walls``, over the whole step: the contact impulse the grains gave
    # it (x, y), that impulse's moment about the origin, and the work the wall did on them
    wall_impulse: np.ndarray | None = None


def wall_impulses(c: Contacts, g: Grains, walls: WallSet) -> np.ndarray:
    """Per wall (rows of ``walls.walls``): the impulse the grains' contacts of one solved
    step gave it, p = p_n n + p_t t on the wall (``contacts``' frame), its moment about the
    origin at the contact points y_i + r_i n, and the work the wall did on the grains,
    -p . w with w the wall's velocity at the contact."""
    out = np.zeros((len(walls.walls), 4))
    on = np.flatnonzero(c.j < 0)
    if len(on) == 0:
        return out
    n = c.n[on]
    t = np.column_stack([-n[:, 1], n[:, 0]])
    p = c.p_n[on, None] * n + c.p_t[on, None] * t
    x = g.y[c.i[on]] + g.r[c.i[on], None] * n
    rows = np.column_stack([
        p,
        x[:, 0] * p[:, 1] - x[:, 1] * p[:, 0],
        -np.einsum("kd,kd->k", p, c.wall_velocity[on]),
    ])  # fmt: skip
    np.add.at(out, walls.owner(c.wall_segment[on]), rows)
    return out


def advance(
    g: Grains,
    t: float,
    dt: float,
    gravity,
    walls: WallSet | None = None,
    law: ContactLaw | None = None,
    force: np.ndarray | None = None,
    fraction: float = 0.1,
    timer=None,
) -> AdvanceInfo:
    """Advance the grains from t to t + dt in as many sub-steps as ``substeps`` asks for,
    with a constant external ``force`` over the step; the walls are placed at the start of
    each sub-step (and left there: the caller's clock places them next)."""
    law = law or ContactLaw()
    skin = law.skin * float(g.r.min())
    n = substeps(dt, g, fraction, force, gravity, law.substep_rule, skin, walls)
    its, res, ok, info = 0, 0.0, True, None
    h, tk = dt / n, t
    impulse = np.zeros((len(walls.walls), 4)) if walls is not None else None
    for _ in range(n):
        if walls is not None:
            walls.move_to(tk)
        info = step(g, h, gravity, walls, law, force, timer)
        if walls is not None:
            impulse += wall_impulses(g.last_contacts, g, walls)
        its, res, ok = max(its, info.iterations), max(res, info.residual), ok and info.converged
        tk = tk + h
    return AdvanceInfo(n, its, res, info.contacts, ok, impulse)
