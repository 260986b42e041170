"""The grain-fluid exchange on the ranks' parts of a spread mesh is the exchange on the whole
mesh.

Under ``mpiexec`` (2 ranks in ``make test``, 3 in ``make test-mpi3``): a water column with
300 grains through its free surface and across the ranks' cuts, and analytic u and p at the
particles. Every rank computes the exchange on its own elements for all the grains
(``coupling.part_sums``); the grains' coefficients, the nodal fields at each rank's own
particles, the fluid force on each grain and Newton's third law must be the serial ones to
round-off.
"""

from dataclasses import replace

from mpi4py import MPI

import numpy as np
import pytest

from pfemdem_fenicsx.coupling.closure import PAPER, Closure
from pfemdem_fenicsx.coupling.exchange import fluid_force_and_balance, grain_exchange
from pfemdem_fenicsx.coupling.part_sums import PartSums
from pfemdem_fenicsx.pfem.decomposition import bisect
from pfemdem_fenicsx.pfem.distributed import JITTER, jitter, triangulate_distributed
from pfemdem_fenicsx.pfem.migration import send_rows
from pfemdem_fenicsx.pfem.remesh import RemeshSettings, size_field, triangulate
from pfemdem_fenicsx.pfem.walls import Wall, WallSet
from pfemdem_fenicsx.tags import Boundary
from pfemdem_fenicsx.timing import StageTimer

TANK = WallSet([Wall("tank", [[0.0, 1.0], [0.0, 0.0], [2.0, 0.0], [2.0, 1.0]])])
S = RemeshSettings(h_min=0.01, h_max=0.04)
RHO, ETA, DT, G = 1000.0, 1e-3, 1e-3, np.array([0.0, -9.81])


def scene():
    """The column's particles (x, h, ids), the grains (y, r, m, v, contact force), and
    u, p as functions of position."""
    rng = np.random.default_rng(5)
    x = rng.random((6000, 2)) * [0.8, 0.4]
    top = np.column_stack([np.linspace(0, 0.8, 81), np.full(81, 0.4)])
    h = size_field(x, top, S)
    ids = (rng.permutation(len(x)) * 3 + 7).astype(np.int64)
    n = 300
    y = np.column_stack([0.03 + 0.74 * rng.random(n), 0.02 + 0.4 * rng.random(n)])
    r = 0.004 + 0.008 * rng.random(n)
    m = 2650.0 * np.pi * r**2
    v = rng.normal(0.0, 0.1, (n, 2))
    fc = rng.normal(0.0, 1.0, (n, 2)) * m[:, None]

    def u(p):
        return np.column_stack([np.sin(3 * p[:, 0]) + p[:, 1], p[:, 0] * p[:, 1]])

    def pressure(p):
        return RHO * 9.81 * (0.4 - p[:, 1]) + 10.0 * p[:, 0]

    return x, h, ids, (y, r, m, v, fc), u, pressure


def exchange_and_force(x, cells, edges, colours, grains, u, p, closure, sums=None):
    y, r, m, v, fc = grains
    ux, px = u(x), p(x)
    age = np.full(len(y), 0.005)  # in the fluid for 5 steps (the self-induced correction)
    ex = grain_exchange(y, r, m, v, fc, x, cells, ux, RHO, ETA, DT, G, closure=closure,
                        age=age, sums=sums)  # fmt: skip
    surface = edges[colours == Boundary.FREE_SURFACE]
    F, mismatch = fluid_force_and_balance(ex, x, cells, ux, ux, px, StageTimer(), 0.0, surface)
    return ex, F, mismatch


CLOSURES = {
    "paper": PAPER,  # the grain's own pieces
    "paper, 0.8 of the volume": replace(PAPER, volume_factor=0.8),
    "bump of 8 radii": Closure(self_induced=False),  # the default kernel
    "top-hat of 3 radii": Closure(kernel="top-hat", kernel_radius=3.0, self_induced=False),
    "bump, self-induced correction": Closure(),
}


@pytest.mark.mpi
@pytest.mark.parametrize("name", list(CLOSURES))
def test_the_ranks_exchange_is_the_serial_exchange(name):
    """Per grain (immersed area, drag factor, K_p, c_p, fluid force) to 1e-12 of each
    quantity's largest; the nodal fields at every rank's own particles to 1e-12; the third
    law to 1e-12 of the force sum over the ranks, as on one rank; for each kernel."""
    comm = MPI.COMM_WORLD
    x0, h0, ids0, grains, u, p = scene()
    closure = CLOSURES[name]
    xs = x0 + JITTER * S.h_min * jitter(ids0, 2)  # the ranks' triangulation
    tri = triangulate(xs, h0, TANK, S)
    ex0, F0, mis0 = exchange_and_force(x0, tri.cells, tri.edges, tri.colours, grains, u, p,
                                       closure)  # fmt: skip
    assert (ex0.volume > 0).sum() > 250 and (ex0.volume < np.pi * grains[1] ** 2 - 1e-9).any()
    mine = slice(None) if comm.rank == 0 else slice(0, 0)
    dec = bisect(comm, x0[mine])
    got = send_rows(comm, dec.owners(x0[mine]),
                    {"x": x0[mine], "h": h0[mine], "ids": ids0[mine]})  # fmt: skip
    part, halo = triangulate_distributed(comm, dec, got["x"], got["h"], got["ids"], TANK, S)
    xl = np.concatenate([got["x"], halo.x])
    sums = PartSums(comm, got["ids"], halo)
    ex, F, mis = exchange_and_force(xl, part.cells, part.edges, part.colours, grains, u, p,
                                    closure, sums)  # fmt: skip
    # grains cut by the ranks' boundaries: their pieces are on two ranks
    pieces = np.zeros(len(F0))
    pieces[np.unique(ex.own.grain)] = 1
    assert comm.allreduce(pieces).max() >= 2 if comm.size > 1 else True
    for name in ("volume", "beta", "K_p", "c_p"):
        a, b = getattr(ex0, name), getattr(ex, name)
        assert np.abs(a - b).max() <= 1e-12 * np.abs(a).max(), name
    assert np.abs(F - F0).max() <= 1e-12 * np.abs(F0).max()
    assert ex.overshoot == ex0.overshoot
    at = np.searchsorted(ids0, got["ids"], sorter=np.argsort(ids0))
    at = np.argsort(ids0)[at]  # the rank's own particles in the serial numbering
    for k, f0 in ex0.fields.items():
        f = ex.fields[k][: len(at)]
        if k == "v_hat":  # a K-weighted mean: where K is 1e-5 of its largest (a kernel's
            # rim, slivers of pieces) it carries their round-off; the fluid sees K v_hat
            f, f0 = f * ex.fields["K"][: len(at), None], f0 * ex0.fields["K"][:, None]
        scale = max(np.abs(f0).max(), 1e-300)
        assert np.abs(f - f0[at]).max() <= 1e-12 * scale, k
    assert mis0 <= 1e-12 and mis <= 1e-12
