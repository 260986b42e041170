"""The grain phase's step with ``contacts.spread`` on several ranks: the grains stepped on
every rank (``dem.parts``, ``dem.distributed``), and each rank's grains' voidage for the
drag law computed there; rank 0 keeps all of them for the rest of the exchange with the
fluid, which it computes alone (with ``pfem.spread`` every rank keeps them, and computes
it on its own elements: ``part_exchange``); and the phase's checkpoint of the ranks'
parts."""

from __future__ import annotations

import copy
import dataclasses

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.coupling.exchange import drag_void_fraction, fluid_force_and_balance
from pfemdem_fenicsx.dem import distributed, parts
from pfemdem_fenicsx.errors import SimulationError
from pfemdem_fenicsx.run import part_exchange
from pfemdem_fenicsx.tags import Boundary


def advance(phase, u_new: np.ndarray | None, p_new: np.ndarray | None, t: float,
            dt: float) -> None:  # fmt: skip
    """``GrainPhase.advance`` spread (collective): rank 0 computes the fluid force on each
    grain from the solved u, p (and checks the third law against what the fluid received);
    each rank takes its own grains' rows of it and steps its grains from t to t + dt; rank 0
    gathers them all back and keeps the contact force of the step, F_c^n of eq (20), and the
    void fraction each grain's drag will see at the next step, which each rank computes for
    its own grains (``void_fractions``). The grains are spread over the ranks at the first
    step, from rank 0's (settled) grains and their last contacts."""
    comm, g, every = phase.comm, phase.g, phase.everywhere
    F = None
    if every:  # the cloud spread too: every rank's elements, every grain's force everywhere
        F, imbalance = part_exchange.fluid_force(phase, u_new, p_new)
        phase.balance = max(phase.balance, imbalance)
    elif phase.root:
        tri = phase.cloud.tri
        F, imbalance = fluid_force_and_balance(
            phase.ex, phase.cloud.parts.x, tri.cells, phase.cloud.parts.u, u_new, p_new,
            phase.timer, phase.force_scale, tri.edges[tri.colours == Boundary.FREE_SURFACE],
        )  # fmt: skip
        phase.balance = max(phase.balance, imbalance)
    with phase.timer("dem"):
        if phase.part is None:
            phase.part = parts.spread_grains(comm, copy.deepcopy(g) if phase.root else None,
                                             rebalance=phase.case.pfem.rebalance)  # fmt: skip
            phase.part.halo = voidage_reach(phase.closure, phase.law, phase.part)
        part = phase.part
        force = F[part.ids[part.own]] if every else parts.scatter_from_root(comm, part, F)
        info = distributed.advance_part(
            comm, phase.part, t, dt, phase.gravity, phase.walls, phase.law, force=force,
            fraction=phase.fraction, timer=phase.timer,
        )  # fmt: skip
        out = parts.gather_grains(comm, phase.part, root=None if every else 0)
    with phase.timer("coupling"):
        phase.drag_eps = void_fractions(comm, phase.part, phase.closure, every)
    phase.contact_count = comm.allreduce(info.contacts.count if info.contacts else 0)
    phase.info = dataclasses.replace(info, contacts=None)
    phase.dt = dt
    problem = None
    if phase.root or every:
        v0 = g.v.copy()
        g.y[:], g.v[:], g.w[:] = out["y"], out["v"], out["w"]
        m = g.m[:, None]
        phase.f_contact = m * (g.v - v0) / dt - m * phase.gravity - F
        phase.f_fluid = F
        if not np.isfinite(g.y).all() or not np.isfinite(g.v).all():
            problem = f"t = {t + dt:.6g} s: non-finite grain state"
    problem = comm.bcast(problem, root=0)
    if problem:
        raise SimulationError(problem)


def voidage_reach(closure, law, part: parts.GrainPart) -> float:
    """How far the ghosts must reach for ``void_fractions``: the voidage disc's neighbours,
    (eps_scale + 1) r_max, plus the Verlet skin the grains may move by between list builds
    (``GrainPart.halo``, set before the part's first build)."""
    return (closure.eps_scale + 1.0) * part.r_max + law.skin * part.r_min


def void_fractions(comm: MPI.Comm, part: parts.GrainPart, closure,
                   everywhere: bool = False) -> np.ndarray | None:  # fmt: skip
    """The void fraction of every grain's drag law (``coupling.drag_void_fraction``) on
    rank 0 (``everywhere``: on every rank), in id order, each rank computing its own
    grains' from its own and its ghosts' positions, the ghosts' brought up to date first
    (collective; None elsewhere). The part's ghosts must reach ``voidage_reach``
    (``GrainPart.halo``)."""
    o, n = part.own, part.n_own
    part.g.y[n:] = parts.forward(part, part.g.y[o])
    eps = drag_void_fraction(part.g.y, part.g.r, closure)[:n]
    got = comm.allgather((part.ids[o], eps)) if everywhere else comm.gather((part.ids[o], eps))
    if got is None:
        return None
    ids = np.concatenate([i for i, _ in got])
    return np.concatenate([e for _, e in got])[np.argsort(ids, kind="stable")]


def gather_state(phase) -> tuple[list | None, object]:
    """(every rank's part state in rank order, rank 0's grains with the ranks' last contacts
    as their warm start) on rank 0, for the checkpoint; (None, grains) elsewhere
    (collective). Before the first step there are no parts (None for each rank)."""
    part = phase.part
    states = phase.comm.gather(parts.part_state(part) if part is not None else None, root=0)
    last = parts.gather_contacts(phase.comm, part) if part is not None else None
    g = phase.g
    if last is not None:  # so that a restart with the grains on rank 0 warm starts too
        g = dataclasses.replace(g, last_contacts=last, neighbours=None)
    return states, g


def restored_part(comm: MPI.Comm, states: list | None) -> parts.GrainPart | None:
    """This rank's part from a checkpoint of as many ranks; None from one of another rank
    count or of a run with the grains on rank 0 (the grains are then spread afresh at the
    next step, from rank 0's grains and their warm start)."""
    same = isinstance(states, list) and len(states) == comm.size and all(
        s is not None for s in states)  # fmt: skip
    return parts.restore_part(comm, states[comm.rank]) if same else None
