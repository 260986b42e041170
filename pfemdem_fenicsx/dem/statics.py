"""The contact forces that hold a packing at rest: a static equilibrium found as a linear
programme.

A packing of rigid discs under gravity (a ballistic deposit, ``packing``) is at rest if some
contact forces balance every disc's weight, force and torque, with every normal force
non-negative and every tangential force in its Coulomb cone, |T| <= mu N. Each contact force
is written as a non-negative combination of the cone's two edges, f = a (n + mu' t) +
b (n - mu' t), a, b >= 0, so that the balance is a set of linear equations over non-negative
unknowns: a linear programme (LP). Among the solutions the one with the least total normal
force is taken (HiGHS, through ``scipy.optimize.linprog``, method ``highs``). ``mu'`` is a fraction
(``cone_margin``) of mu: the forces found lie strictly inside the true cones, so that a
contact solver started from them (``grains.static_contacts``) finds every contact sticking
and has nothing to correct.

Why an LP: the contact solver reaches the same equilibrium only after many sweeps (with
friction 0.9 and a tight tolerance it does not converge in thousands, docs/grains.md), and
a column it leaves slightly out of balance creeps. A packing's forces are not unique (the
network is hyperstatic), and a top-down pass over each disc's two supports alone cannot
carry the loads: a disc often needs the neighbour it leans against.

The column is solved in horizontal slabs of ``slab`` discs from the top down: a slab's
unknowns are the forces of the contacts that touch it (with one another and with the discs
and walls below), the discs below it carry those forces as loads when their turn comes.
Each slab's LP also has the next slab's discs in it (a look-ahead: forces chosen for the slab
alone can load the discs below beyond what they can carry), but only the slab's own contacts
are kept. That keeps each LP small: the cost of one grows much faster than its size (a
30,000-disc column in one piece did not finish in 15 minutes).

Not every deposit has static forces. The sequential deposit rests each disc stably under its
own weight, but the discs dropped later load it along their contact normals, and a disc
pushed outside the cone of its supports rolls: friction cannot stop it, since the two
tangential forces must cancel each other's torque. ``benchmarks/packing.py --statics-only``
finds the 2,000-disc column of ``benchmarks/grains_step.py`` admissible and the 8,000 and
30,000 ones not; those are settled by the contact solver.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog


class StaticsError(RuntimeError):
    """No contact forces within the cones hold the packing at rest."""


@dataclass
class StaticsInfo:
    """How a static solve went: slabs, wall time, and the largest residual of the balance
    (force or torque over radius), relative to the mean weight."""

    slabs: int
    seconds: float
    residual: float


def _add_forces(load, torque, i, j, n, t, N, T, on_i, on_j) -> None:
    """Add contact forces to their bodies: N n + T t on body j, its opposite on body i, the
    torque per unit radius -T on both; only where ``on_i`` (for i) and ``on_j`` (for j)."""
    f = N[:, None] * n + T[:, None] * t
    np.add.at(load, i[on_i], -f[on_i])
    np.add.at(load, j[on_j], f[on_j])
    np.add.at(torque, i[on_i], -T[on_i])
    np.add.at(torque, j[on_j], -T[on_j])


def equilibrium_forces(
    i: np.ndarray,
    j: np.ndarray,
    n: np.ndarray,
    mu: np.ndarray,
    force: np.ndarray,
    height: np.ndarray,
    slab: int = 500,
    cone_margin: float = 0.9,
    progress: Callable[[int, int], None] | None = None,
    time_limit: float = 60.0,
) -> tuple[np.ndarray, np.ndarray, StaticsInfo]:
    """Normal and tangential contact forces (N, T per contact; the force on body j is
    N n + T t, t = (-n_y, n_x), and -that on body i; the torque -r T on both, the
    convention of ``contacts``) that balance the external ``force`` (bodies x dim, weight
    included) on every body. Contacts join body i and body j (j = -1: a wall, fixed), with
    normal n from i to j and friction ``mu`` (discs: a disc's contacts all have its radius
    as lever arm, so its torque balance is the sum of -T); ``height`` orders the bodies
    into slabs (the highest first). ``progress(slab, slabs)`` is called after each slab.
    Raises ``StaticsError`` if a slab has no solution (a disc that touches nothing that can
    hold it, or one that its loads would roll off its supports), or if its linear
    programme takes longer than ``time_limit`` seconds (HiGHS stalled for minutes on one
    664-disc deposit that took others 2 s)."""
    t_start = time.perf_counter()
    nb, k = len(force), len(i)
    if not 0.0 < cone_margin <= 1.0:
        raise ValueError(f"cone_margin must be in (0, 1], got {cone_margin}")
    if slab < 1:
        raise ValueError(f"slab must be at least 1, got {slab}")
    dim = n.shape[1] if k else 2
    if dim != 2:
        raise NotImplementedError("the static solve is written for discs (2D)")
    t = np.column_stack([-n[:, 1], n[:, 0]]) if k else np.zeros((0, 2))
    wall = j < 0
    jj = np.where(wall, 0, j)
    scale = float(np.mean(np.linalg.norm(force, axis=1))) or 1.0
    load = np.asarray(force, dtype=float) / scale  # what each body must be held against
    torque = np.zeros(nb)
    N, T = np.zeros(k), np.zeros(k)
    fixed = np.zeros(k, dtype=bool)
    order = np.argsort(-np.asarray(height), kind="stable")
    slab_of = np.empty(nb, dtype=np.int64)
    slab_of[order] = np.arange(nb) // slab
    count = int(slab_of.max()) + 1 if nb else 0
    mup = cone_margin * np.asarray(mu, dtype=float)
    for s in range(count):
        # the slab and the next one below (a look-ahead: forces the slab alone would choose
        # can load the discs below beyond what they can carry); only the slab's are kept
        inside = (slab_of == s) | (slab_of == s + 1)
        keep = slab_of == s
        cand = np.flatnonzero(~fixed & (inside[i] | (~wall & inside[jj])))
        bodies = np.flatnonzero(inside)
        row = np.full(nb, -1, dtype=np.int64)
        row[bodies] = np.arange(len(bodies))
        ci, cj = i[cand], jj[cand]
        on_i, on_j = inside[ci], ~wall[cand] & inside[cj]
        rows, cols, vals = [], [], []
        for var, sgn in ((0, 1.0), (1, -1.0)):  # a: T = +mu' N; b: T = -mu' N
            col = 2 * np.arange(len(cand)) + var
            tcoef = sgn * mup[cand]
            for comp in range(2):
                f = n[cand, comp] + tcoef * t[cand, comp]  # the force on j per unit
                rows += [3 * row[ci[on_i]] + comp, 3 * row[cj[on_j]] + comp]
                cols += [col[on_i], col[on_j]]
                vals += [-f[on_i], f[on_j]]
            rows += [3 * row[ci[on_i]] + 2, 3 * row[cj[on_j]] + 2]
            cols += [col[on_i], col[on_j]]
            # torque -r T over the disc's radius r: -T, on both bodies
            vals += [-tcoef[on_i], -tcoef[on_j]]
        A = sp.csr_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(3 * len(bodies), 2 * len(cand)),
        )
        b = np.empty(3 * len(bodies))
        b[0::3], b[1::3] = -load[bodies, 0], -load[bodies, 1]
        b[2::3] = -torque[bodies]
        res = linprog(
            np.ones(2 * len(cand)), A_eq=A, b_eq=b, bounds=(0, None), method="highs",
            options={"primal_feasibility_tolerance": 1e-10, "time_limit": time_limit},
        )  # fmt: skip
        if res.status == 1:
            raise StaticsError(
                f"the linear programme of slab {s + 1} of {count} did not finish in "
                f"{time_limit:g} s ({res.message})"
            )
        if res.status != 0 or res.x is None:
            low = bodies[np.argmin(np.asarray(height)[bodies])]
            raise StaticsError(
                f"no contact forces within the Coulomb cones hold slab {s + 1} of {count} "
                f"at rest (its lowest body {low}): {res.message}"
            )
        mine = keep[ci] | (~wall[cand] & keep[cj])  # the contacts of the slab itself
        cand, ci, cj = cand[mine], ci[mine], cj[mine]
        a_, b_ = res.x[0::2][mine], res.x[1::2][mine]
        Nc, Tc = a_ + b_, mup[cand] * (a_ - b_)
        N[cand], T[cand] = Nc, Tc
        fixed[cand] = True
        # the bodies below take these forces as loads
        _add_forces(load, torque, ci, cj, n[cand], t[cand], Nc, Tc, ~keep[ci],
                    ~wall[cand] & ~keep[cj])  # fmt: skip
        if progress is not None:
            progress(s + 1, count)
    # the balance with every force found, relative to the mean weight
    net, tq = np.asarray(force, dtype=float) / scale, np.zeros(nb)
    _add_forces(net, tq, i, jj, n, t, N, T, np.ones(k, dtype=bool), ~wall)
    resid = float(max(np.abs(net).max(initial=0.0), np.abs(tq).max(initial=0.0)))
    return N * scale, T * scale, StaticsInfo(count, time.perf_counter() - t_start, resid)
