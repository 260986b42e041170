"""The NSCD step of the grains spread over the ranks (``dem.parts``), its contact problem
solved by domain decomposition.

Each rank detects its own contacts: the listed pairs whose lower-id grain it owns, and its
own grains' walls. The contact problem is decomposed as in NSCDD (Alart, Iceta and
Dureisseix, Comput. Methods Appl. Mech. Engrg. 205-208, 59-67, 2012; LMGC90's parallel
solver). A grain that contacts of n ranks touch is split among those ranks, each copy with
mass m / n (and inertia I / n). After each rank's local projected Gauss-Seidel, the copies
are glued by averaging their velocities. At convergence every copy moves alike, and the
average obeys the grain's momentum balance m (v - v_free) = the sum of the impulses of all
its contacts on all ranks: the serial problem, solved to its tolerance. The averaging keeps
the copies' total momentum, so the step keeps Newton's third law to round-off. The local
solve is the queue of ``contact_kernels``: after a gluing only the contacts of grains whose
velocity it changed by more than the tolerance are solved again.

On one rank this is the serial step with the compiled queue, its pairs from the top down
but ties in another order; ``advance_part`` takes ``substeps``' absolute rule with the
largest speed and the smallest diameter over all ranks, as the serial step does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mpi4py import MPI

import dolfinx
import numpy as np

from pfemdem_fenicsx.dem import contact_kernels as ck
from pfemdem_fenicsx.dem.contacts import detect, warm_start
from pfemdem_fenicsx.dem.neighbours import Contacts
from pfemdem_fenicsx.dem.parts import GrainPart, forward, ghost_vector, rebuild, reverse_add
from pfemdem_fenicsx.dem.solver import _body_arrays
from pfemdem_fenicsx.dem.step import AdvanceInfo, ContactLaw, wall_impulses
from pfemdem_fenicsx.pfem.migration import send_rows
from pfemdem_fenicsx.pfem.walls import WallSet


# -- detection ---------------------------------------------------------------------------------
class _Listed:
    """The part's pair list in the place of ``detect``'s Verlet list."""

    token, builds = 0, 0

    def __init__(self, pairs: np.ndarray):
        self.pairs = pairs

    def pairs_for(self, y, r, margin) -> np.ndarray:
        return self.pairs


def _subset(c: Contacts, keep: np.ndarray) -> Contacts:
    return Contacts(c.i[keep], c.j[keep], c.n[keep], c.gap[keep], c.wall_velocity[keep],
                    c.mu[keep], c.key[keep], c.wall_segment[keep], pair=c.pair[keep])  # fmt: skip


def detect_part(part: GrainPart, walls: WallSet | None, margin: float, law: ContactLaw,
                ) -> Contacts:  # fmt: skip
    """This rank's contacts: the listed pairs and its own grains' walls with gaps below
    ``margin``, keyed by the grains' ids (and the walls' segment ids) so that the warm start
    finds them after a migration."""
    c = detect(part.g, walls, margin, law.mu, law.mu_wall, _Listed(part.pairs))
    mine = (c.j >= 0) | (c.i < part.n_own)  # not the ghosts' walls
    if not mine.all():
        c = _subset(c, mine)
    disc = c.j >= 0
    key = np.empty(c.count, dtype=np.int64)
    key[disc] = part.ids[c.i[disc]] * (part.count + 1) + part.ids[c.j[disc]]
    if walls is not None and (~disc).any():
        sid = walls.segment_id[c.wall_segment[~disc]]
        key[~disc] = -(part.ids[c.i[~disc]] * (walls.n_all_segments + 1) + sid + 1)
    # between list builds the disc contacts match the last sub-step's by their pair index;
    # after one (the pairs renumbered, the impulses migrated) by key
    c.key, c.listing = key, (part.token, part.builds)
    return c


# -- the contact problem -----------------------------------------------------------------------
@dataclass
class PartSolveInfo:
    iterations: int  # local solves per contact, the largest over the ranks, rounded up
    residual: float
    converged: bool
    glued: int  # grains split among ranks (over all ranks)
    rounds: int  # local solves and gluings


def solve_part(comm: MPI.Comm, part: GrainPart, c: Contacts, dt: float, tol: float,
               max_iter: int) -> PartSolveInfo:  # fmt: skip
    """The contact problem of ``c`` (this rank's contacts) by the domain decomposition of the
    module's text; updates the part's velocities (own and ghost rows) and c's impulses
    (collective). ``tol`` (m/s) bounds both the local queue's corrections and the gluing's
    change of a copy's velocity (the rotation times the radius); ``max_iter`` bounds the
    solves per contact, as in the serial queue."""
    g, nl = part.g, part.g.count
    touched = np.zeros(nl)
    touched[c.i] = 1.0
    touched[c.j[c.j >= 0]] = 1.0
    mult = np.empty(nl)
    mult[: part.n_own] = reverse_add(part, touched)[:, 0]
    mult[part.n_own :] = forward(part, mult[: part.n_own])[:, 0]
    glue = (touched > 0) & (mult > 1)
    glued = comm.allreduce(int(np.count_nonzero(glue[: part.n_own] | (mult[: part.n_own] > 1))))
    V, inv, a, b, ra, rb = _body_arrays(g, c)
    split = np.maximum(mult, 1.0)
    inv[:nl] *= split[:, None]
    P = np.column_stack([c.p_n, c.p_t])
    n = np.ascontiguousarray(c.n)
    inv_m, inv_i = inv[:, 0].copy(), inv[:, 2].copy()
    target = -c.gap / dt
    if c.count:
        w, iw = ck.prepare(a, b, n, ra, rb, inv_m, inv_i, V, P)
        start, contacts = ck.contacts_of_bodies(a, b, len(V))
    queued = np.zeros(c.count, dtype=np.bool_)
    seeds, rows = np.arange(c.count), np.empty(0, dtype=np.int64)
    budget = max_iter * max(c.count, 1)
    updates, rounds, res, ok = 0, 0, 0.0, True
    lever = np.where(touched > 0, g.r, 0.0)
    # the rows a gluing changes: own grains that are ghosts elsewhere, and the ghosts
    vec = ghost_vector(part, 3)
    arr = vec.array.reshape(-1, 3)
    shared, ghosts = part.shared, np.arange(part.n_own, nl)
    copies = np.concatenate([shared[mult[shared] > 0], ghosts[touched[ghosts] > 0]])
    m_shared = mult[shared, None]
    while True:
        rounds += 1
        local_res, local_ok = 0.0, True
        if c.count and (len(seeds) or len(rows)):
            u, local_res, local_ok = ck.queue_solve(a, b, n, ra, rb, inv_m, inv_i, V, P, target,
                                                    c.mu, w, iw, tol, budget - updates, start,
                                                    contacts, queued, seeds, rows)  # fmt: skip
            updates += int(u)
        seeds = rows = np.empty(0, dtype=np.int64)
        jump = 0.0
        if glued:
            # the gluing: every copy takes the average of the copies that contacts touch
            arr[ghosts] = V[ghosts] * touched[ghosts, None]
            arr[shared] = V[shared] * touched[shared, None]
            vec.scatter_reverse(dolfinx.la.InsertMode.add)
            arr[shared] = np.where(m_shared > 0, arr[shared] / np.maximum(m_shared, 1.0),
                                   V[shared])  # fmt: skip
            vec.scatter_forward()
            dv = np.abs(arr[copies] - V[copies])
            change = np.maximum(np.maximum(dv[:, 0], dv[:, 1]), dv[:, 2] * lever[copies])
            V[copies] = arr[copies]
            rows = copies[change > tol]
            jump = float(change.max(initial=0.0))
        state = np.array([max(local_res, jump), float(not local_ok), float(updates >= budget)])
        comm.Allreduce(MPI.IN_PLACE, state, op=MPI.MAX)
        res = float(state[0])
        if state[1] or state[2]:
            ok = False
            break
        if res <= tol or not glued:
            break
    c.p_n, c.p_t = P[:, 0].copy(), P[:, 1].copy()
    g.v[:] = V[:nl, :2]
    g.w[:] = V[:nl, 2]
    its = comm.allreduce(-(-updates // max(c.count, 1)), op=MPI.MAX)
    return PartSolveInfo(its, res, ok and res <= tol, glued, rounds)


# -- the step ----------------------------------------------------------------------------------
def step_part(comm: MPI.Comm, part: GrainPart, dt: float, gravity, walls: WallSet | None,
              law: ContactLaw, force: np.ndarray | None = None,
              timer=None) -> PartSolveInfo:  # fmt: skip
    """One Moreau-Jean step of the spread grains, as ``step.step`` (collective): free
    velocities of the own grains (``force``: per own grain), the list rebuilt (with the
    migration) once some grain has moved too far, the ghosts' positions and free velocities
    from their owners, detection, the decomposed contact solve (on several ranks with a
    budget of ``law.spread_budget`` times ``law.max_iter`` solves per contact), then the
    positions."""
    import time

    t0 = time.perf_counter()
    g, o = part.g, part.own
    g.v[o] += dt * np.asarray(gravity, dtype=float)
    if force is not None:
        g.v[o] += dt * force / g.m[o, None]
    vmax = comm.allreduce(float(np.sqrt(np.einsum("nd,nd->n", g.v[o], g.v[o]).max(initial=0.0))),
                          op=MPI.MAX)  # fmt: skip
    margin = 2.0 * vmax * dt + 1e-3 * part.r_min
    if walls is not None:
        margin += 2.0 * walls.max_speed() * dt
    skin = law.skin * part.r_min
    stale = part.imap is None or margin >= skin
    if not stale:
        d = g.y[o] - part.y0
        far = float(np.einsum("nd,nd->n", d, d).max(initial=0.0))
        stale = comm.allreduce(far > (0.5 * (skin - margin)) ** 2, op=MPI.LOR)
    if stale:
        rebuild(comm, part, 2 * part.r_max + max(skin, margin))
        g = part.g
    else:
        rows = forward(part, np.column_stack([g.y[o], g.v[o], g.w[o]]))
        ng = part.n_own
        g.y[ng:], g.v[ng:], g.w[ng:] = rows[:, :2], rows[:, 2:4], rows[:, 4]
    c = detect_part(part, walls, margin, law)
    c.dt = dt
    warm_start(c, part.last)
    t1 = time.perf_counter()
    budget = law.max_iter if comm.size == 1 else round(law.spread_budget * law.max_iter)
    info = solve_part(comm, part, c, dt, law.tol / dt, budget)
    part.last = c
    g.y[part.own] += dt * g.v[part.own]
    if timer is not None:
        timer.add("dem-detect", t1 - t0)
        timer.add("dem-solve", time.perf_counter() - t1)
    return info


def substeps_part(comm: MPI.Comm, part: GrainPart, dt: float, fraction: float,
                  force: np.ndarray | None, gravity) -> int:  # fmt: skip
    """``step.substeps``' absolute rule over all ranks (collective)."""
    g, o = part.g, part.own
    v = np.sqrt(np.einsum("nd,nd->n", g.v[o], g.v[o]))
    g_acc = float(np.linalg.norm(gravity)) if gravity is not None else 0.0
    f_acc = np.linalg.norm(force, axis=1) / g.m[o] if force is not None else 0.0
    vmax = comm.allreduce(float((v + (g_acc + f_acc) * dt).max(initial=0.0)), op=MPI.MAX)
    return max(1, math.ceil(vmax * dt / (fraction * 2 * part.r_min)))


def advance_part(comm: MPI.Comm, part: GrainPart, t: float, dt: float, gravity,
                 walls: WallSet | None = None, law: ContactLaw | None = None,
                 force: np.ndarray | None = None, fraction: float = 0.1,
                 timer=None) -> AdvanceInfo:  # fmt: skip
    """``step.advance`` for the spread grains (collective): the sub-steps of the absolute
    rule, each a ``step_part``, the walls placed at each sub-step's start. ``force`` is per
    own grain, constant over the step (the grains keep their ranks within it only between
    list builds, so it is mapped by id at each build). The wall impulses are summed over the
    ranks; ``contacts`` is this rank's last contacts."""
    law = law or ContactLaw()
    if law.method != "gauss-seidel" or law.criterion != "change":
        raise ValueError("the spread grains solve by Gauss-Seidel with the 'change' criterion, "
                         f"not {law.method!r} with {law.criterion!r}")  # fmt: skip
    if law.substep_rule != "absolute":
        raise ValueError("the spread grains take the absolute sub-step rule, not "
                         f"{law.substep_rule!r}")  # fmt: skip
    n = substeps_part(comm, part, dt, fraction, force, gravity)
    its, res, ok, h, tk = 0, 0.0, True, dt / n, t
    impulse = np.zeros((len(walls.walls), 4)) if walls is not None else None
    ids, built, f = part.ids[part.own].copy(), part.builds, force
    for _ in range(n):
        if walls is not None:
            walls.move_to(tk)
        if force is not None and part.builds != built:  # the grains moved rank: f by id
            f, built = _forces_by_id(comm, part, ids, force), part.builds
        info = step_part(comm, part, h, gravity, walls, law, f, timer)
        if walls is not None:
            impulse += wall_impulses(part.last, part.g, walls)
        its, res, ok = max(its, info.iterations), max(res, info.residual), ok and info.converged
        tk = tk + h
    if impulse is not None:
        impulse = comm.allreduce(impulse, op=MPI.SUM)
    return AdvanceInfo(n, its, res, part.last, ok, impulse)


def _forces_by_id(comm: MPI.Comm, part: GrainPart, ids: np.ndarray, force: np.ndarray):
    """The step's force at the part's own grains, from rows given per id at the step's start
    (the grains may have moved rank since)."""
    own = part.ids[part.own]
    got = send_rows(comm, _owner_ranks(comm, part, ids), {"ids": ids, "f": force})
    at = np.searchsorted(own, got["ids"])
    out = np.empty((part.n_own, force.shape[1]))
    out[at] = got["f"]
    return out


def _owner_ranks(comm: MPI.Comm, part: GrainPart, ids: np.ndarray) -> np.ndarray:
    """The rank that owns each grain id now: every rank's own ids, gathered (a rebuild's
    worth of traffic, once per list build)."""
    all_ids = np.concatenate(comm.allgather(part.ids[part.own]))
    ranks = np.concatenate([np.full(k, r, dtype=np.int64)
                            for r, k in enumerate(comm.allgather(part.n_own))])  # fmt: skip
    order = np.argsort(all_ids)
    return ranks[order][np.searchsorted(all_ids[order], ids)]
