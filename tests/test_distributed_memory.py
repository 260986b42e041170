"""The memory of recent fluid (``fill_air = false``) spread over ranks gives the serial
remesher's elements.

A drop falls onto a water column over three triangulations. When it comes within alpha h of
the surface the alpha shape alone would bridge the gap with elements of air, and the memory
drops them. The kernel test runs the parts one after the other in one process; the ``mpi``
test runs them on the ranks of ``mpiexec``.
"""

from dataclasses import replace

from mpi4py import MPI

import numpy as np
import pytest

from pfemdem_fenicsx.pfem.decomposition import Decomposition, bisect, halo, owners
from pfemdem_fenicsx.pfem.distributed import triangulate_distributed, triangulate_part
from pfemdem_fenicsx.pfem.migration import send_rows
from pfemdem_fenicsx.pfem.part_memory import PartMemory, memory_width, recent_region
from pfemdem_fenicsx.pfem.remesh import FluidMemory, RemeshSettings, size_field, triangulate
from pfemdem_fenicsx.pfem.walls import Wall, WallSet

TANK = WallSet([Wall("tank", [[0.0, 1.0], [0.0, 0.0], [2.0, 0.0], [2.0, 1.0]])])
S = RemeshSettings(h_min=0.01, h_max=0.04, fill_air=False)
FALL = 0.02  # the drop's fall per step (m): gaps of 0.045, 0.025 and 0.005 m


def clouds():
    """Three clouds (x, h, ids), in general position (the ranks' jitter changes no element):
    a column 0.8 m x 0.4 m and a drop of radius 0.05 m whose
    lowest point is 0.045 m above it, then 0.025 m and 0.005 m; the column's particles sway
    and each step removes 1% of them (their remembered places stand in for them)."""
    rng = np.random.default_rng(3)
    column = rng.random((6000, 2)) * [0.8, 0.4]
    a, rad = 2 * np.pi * rng.random(400), 0.05 * np.sqrt(rng.random(400))
    drop = np.column_stack([0.42 + rad * np.cos(a), 0.495 + rad * np.sin(a)])
    x = np.concatenate([column, drop])
    ids = (rng.permutation(len(x)) * 3 + 7).astype(np.int64)
    in_drop = np.zeros(len(x), dtype=bool)
    in_drop[len(column) :] = True
    out = []
    for step in range(3):
        top = np.column_stack([np.linspace(0, 0.8, 81), np.full(81, 0.4)])
        h = np.where(in_drop, S.h_min, size_field(x, top, S))
        out.append((x.copy(), h, ids.copy()))
        sway = 0.002 * np.sin(7.0 * x[:, ::-1] + step)
        x = np.where(in_drop[:, None], x - [0.0, FALL], x + sway * (x[:, 1:] < 0.38))
        keep = in_drop | (rng.random(len(x)) > 0.01)
        x, ids, in_drop = x[keep], ids[keep], in_drop[keep]
    return out


def cell_set(cells, ids):
    return {tuple(t) for t in np.sort(ids[cells], axis=1)}


def strips(cuts) -> Decomposition:
    p = len(cuts) + 1
    lo, hi = np.full((p, 2), -np.inf), np.full((p, 2), np.inf)
    lo[1:, 0], hi[:-1, 0] = cuts, cuts
    return Decomposition(lo, hi)


def serial_steps():
    """The serial remesher's elements (as id triples) at each step, and the number of
    elements the memory dropped at each."""
    memory, out, dropped = FluidMemory(S.air_memory), [], []
    for xs, h, ids in clouds():
        tri = triangulate(xs, h, TANK, S, memory.region(xs, ids))
        with_air = triangulate(xs, h, TANK, replace(S, fill_air=True))
        memory.remember(tri.cells, ids, xs)
        out.append(cell_set(tri.cells, ids))
        dropped.append(len(with_air.cells) - len(tri.cells))
    return out, dropped


def test_the_memory_drops_the_bridges_of_air():
    """What the other tests compare matters: the alpha shape alone bridges the last gap
    (measured: 22 elements more), and the memory takes them off."""
    _, dropped = serial_steps()
    assert dropped[0] == 0 and dropped[2] > 10


# cuts through the drop and the column, and a part of the column alone
@pytest.mark.parametrize("cuts", [[0.42], [0.2, 0.45, 0.6]])
def test_the_parts_remember_as_the_serial_remesher(cuts):
    """Each part remembers its own elements; each receives those whose centroid lies in its
    box or within ``memory_width`` of it, and tests its elements on its own particles and a
    halo that wide: the union over the parts is the serial triangulation at every step."""
    serial, _ = serial_steps()
    dec = strips(cuts)
    width = memory_width(S)
    memories = [PartMemory(S.air_memory) for _ in range(dec.size)]
    for step, (xs, h, ids) in enumerate(clouds()):
        own = owners(dec, xs)
        rows, ranks = halo(dec, xs, width)
        records = [m.records() for m in memories]
        union = []
        for r in range(dec.size):
            mine = np.flatnonzero(own == r)
            loc = np.concatenate([mine, rows[ranks == r]])
            previous = None
            if not memories[r].empty:
                # what gather_recent sends rank r: every part's elements about its box
                got = [[], [], []]
                for c, p, a in records:
                    cen = p.mean(axis=1)
                    near = owners(dec, cen) == r
                    hr, hk = halo(dec, cen, width)
                    near[hr[hk == r]] = True
                    for lst, v in zip(got, (c, p, a)):
                        lst.append(v[near])
                previous = recent_region(*(np.concatenate(v) for v in got), S.air_memory,
                                         ids[loc], xs[loc])  # fmt: skip
            part = triangulate_part(xs[loc], h[loc], ids[loc], len(mine), TANK, S, previous)
            memories[r].remember(ids[loc][part.cells], xs[loc][part.cells])
            union.append(ids[loc][part.cells])
        got = np.concatenate(union)
        assert len(got) == len(serial[step]), step  # each element once
        assert cell_set(np.arange(len(got) * 3).reshape(-1, 3), got.ravel()) == serial[step]


@pytest.mark.mpi
def test_the_ranks_remember_as_the_serial_remesher():
    """On the ranks (bisected, the halo and the memory sent through DMSwarm): the union of
    the parts is the serial triangulation at every step."""
    comm = MPI.COMM_WORLD
    serial, _ = serial_steps()
    memory = PartMemory(S.air_memory)
    for step, (xs, h, ids) in enumerate(clouds()):
        mine = slice(None) if comm.rank == 0 else slice(0, 0)
        dec = bisect(comm, xs[mine])
        got = send_rows(comm, dec.owners(xs[mine]), {"x": xs[mine], "h": h[mine],
                                                     "ids": ids[mine]})  # fmt: skip
        part, halo_ = triangulate_distributed(comm, dec, got["x"], got["h"], got["ids"],
                                              TANK, S, memory)  # fmt: skip
        local = np.concatenate([got["ids"], halo_.ids])
        cells = comm.gather(np.sort(local[part.cells], axis=1), root=0)
        if comm.rank == 0:
            cells = np.concatenate(cells)
            assert len(cells) == len(serial[step]), step
            assert {tuple(t) for t in cells} == serial[step]
