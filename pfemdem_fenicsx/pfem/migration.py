"""Rows of particle arrays sent between ranks, through PETSc's DMSwarm.

A DMSwarm of the BASIC type is a distributed particle container whose ``migrate`` sends each
point to the rank in its ``DMSwarm_rank`` field. ``send_rows`` packs the columns of any
number of arrays (floats, and integers up to 2**53) into one field of a swarm made for the
call and migrates it: each rank gets the rows meant for it, its own among them.
"""

from __future__ import annotations

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

from pfemdem_fenicsx.pfem.particles import FluidParticles

_EXACT = 2**53  # integers a float64 holds exactly

#: what ``send_rows`` has sent from this process to other ranks: calls, rows and bytes
TRAFFIC = {"calls": 0, "rows": 0, "bytes": 0}


def send_rows(
    comm: MPI.Comm, dest: np.ndarray, columns: dict[str, np.ndarray]
) -> dict[str, np.ndarray]:
    """Send row i of every array in ``columns`` to rank ``dest[i]`` (collective). Returns the
    rows this rank receives, in the arrays' dtypes and trailing shapes; the order of the rows
    is PETSc's (sort them by a key column where order matters)."""
    dest = np.asarray(dest, dtype=np.int64)
    n = len(dest)
    for name, a in columns.items():
        if len(a) != n:
            raise ValueError(f"column {name!r} has {len(a)} rows, not {n}")
        if np.issubdtype(a.dtype, np.integer) and a.size and np.abs(a).max() >= _EXACT:
            raise ValueError(f"column {name!r} holds integers beyond 2**53")
    if n and (dest.min() < 0 or dest.max() >= comm.size):
        raise ValueError(f"destination ranks must lie in [0, {comm.size})")
    if comm.size == 1:
        return {k: np.asarray(a)[dest == 0] for k, a in columns.items()}
    widths = [int(np.prod(np.shape(a)[1:])) for a in columns.values()]
    width = sum(widths)
    away = int((dest != comm.rank).sum())
    TRAFFIC["calls"] += 1
    TRAFFIC["rows"] += away
    TRAFFIC["bytes"] += 8 * away * width
    swarm = PETSc.DMSwarm().create(comm=comm)
    try:
        swarm.setDimension(1)
        swarm.setType(PETSc.DMSwarm.Type.BASIC)
        swarm.registerField("rows", max(width, 1), dtype=PETSc.RealType)
        swarm.finalizeFieldRegister()
        swarm.setLocalSizes(n, 0)
        if n:
            packed = np.concatenate(
                [np.asarray(a, dtype=float).reshape(n, -1) for a in columns.values()], axis=1
            )
            rows = swarm.getField("rows")
            try:
                rows.reshape(n, -1)[:, :width] = packed
            finally:
                swarm.restoreField("rows")
            ranks = swarm.getField("DMSwarm_rank")
            try:
                ranks.reshape(n)[:] = dest
            finally:
                swarm.restoreField("DMSwarm_rank")
        swarm.migrate(remove_sent_points=True)
        m = swarm.getLocalSize()
        rows = swarm.getField("rows")
        try:
            got = np.array(rows.reshape(m, max(width, 1))[:, :width], copy=True)
        finally:
            swarm.restoreField("rows")
    finally:
        swarm.destroy()
    out, at = {}, 0
    for (name, a), w in zip(columns.items(), widths):
        a = np.asarray(a)
        block = got[:, at : at + w].reshape((m, *a.shape[1:]))
        integer = np.issubdtype(a.dtype, np.integer)
        out[name] = (np.rint(block) if integer else block).astype(a.dtype)
        at += w
    return out


def send_particles(comm: MPI.Comm, dest: np.ndarray, p: FluidParticles) -> FluidParticles:
    """The particles sent to ranks ``dest``: this rank's own afterwards, in the order of
    their ids (collective)."""
    got = send_rows(comm, dest, {"x": p.x, "u": p.u, "p": p.p, "h": p.h, "ids": p.ids,
                                 "dudt": p.dudt, "dpdt": p.dpdt})  # fmt: skip
    order = np.argsort(got["ids"], kind="stable")
    return FluidParticles(**{k: v[order] for k, v in got.items()})
