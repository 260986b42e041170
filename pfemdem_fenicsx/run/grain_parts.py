"""The grain phase's step with ``contacts.spread`` on several ranks: the grains stepped on
every rank (``dem.parts``, ``dem.distributed``), rank 0 keeping all of them for the exchange
with the fluid, which it computes alone; and the phase's checkpoint of the ranks' parts."""

from __future__ import annotations

import copy
import dataclasses

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.coupling.exchange import fluid_force_and_balance
from pfemdem_fenicsx.dem import distributed, parts
from pfemdem_fenicsx.errors import SimulationError
from pfemdem_fenicsx.tags import Boundary


def advance(phase, u_new: np.ndarray | None, p_new: np.ndarray | None, t: float,
            dt: float) -> None:  # fmt: skip
    """``GrainPhase.advance`` spread (collective): rank 0 computes the fluid force on each
    grain from the solved u, p (and checks the third law against what the fluid received);
    each rank takes its own grains' rows of it and steps its grains from t to t + dt; rank 0
    gathers them all back and keeps the contact force of the step, F_c^n of eq (20). The
    grains are spread over the ranks at the first step, from rank 0's (settled) grains and
    their last contacts."""
    comm, g = phase.comm, phase.g
    F = None
    if phase.root:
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
        force = parts.scatter_from_root(comm, phase.part, F)
        info = distributed.advance_part(
            comm, phase.part, t, dt, phase.gravity, phase.walls, phase.law, force=force,
            fraction=phase.fraction, timer=phase.timer,
        )  # fmt: skip
        out = parts.gather_grains(comm, phase.part)
    phase.contact_count = comm.allreduce(info.contacts.count if info.contacts else 0)
    phase.info = dataclasses.replace(info, contacts=None)
    phase.dt = dt
    problem = None
    if phase.root:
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
