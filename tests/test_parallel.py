"""The same problem on 1 rank (COMM_SELF) and on all ranks gives the same answer.

Run under ``mpiexec -n 2`` by ``make test``; on one rank there is nothing to compare, so the
test is skipped there.
"""

from mpi4py import MPI

import numpy as np
import pytest
import ufl
from problems import RHO, G, hydrostatic_tank, l2, poiseuille

from pfemdem_fenicsx.fluid import metrics


def functionals(s, comm):
    """Mesh-numbering-independent numbers of a solution."""
    x = ufl.SpatialCoordinate(s.msh)
    return np.array(
        [
            l2(comm, s.p, s.msh),
            metrics.kinetic_energy(s.u, 1.0),
            metrics.max_abs(s.u),
            metrics.extrema(s.p)[1],
            l2(comm, s.u, s.msh),
            l2(comm, s.p * x[0], s.msh),
        ]
    )


CASES = {
    "hydrostatic": lambda comm, kind: hydrostatic_tank(comm, kind, tilted=True),
    "poiseuille": lambda comm, kind: poiseuille(comm, kind, ny=16),
}


@pytest.mark.mpi
@pytest.mark.parametrize("name", list(CASES))
def test_serial_equals_parallel(name, solver_kind, record_property):
    world = MPI.COMM_WORLD
    if world.size == 1:
        pytest.skip("needs mpiexec -n 2 or more")
    serial = functionals(CASES[name](MPI.COMM_SELF, solver_kind), MPI.COMM_SELF)
    par = functionals(CASES[name](world, solver_kind), world)
    scale = np.maximum(np.abs(serial), 1e-30)
    if name == "hydrostatic":  # u is round-off: compare it against the velocity scale instead
        scale[1:3] = [0.5 * RHO * G, (G * 1.0) ** 0.5]
        scale[4] = (G * 1.0) ** 0.5
    rel = np.abs(par - serial) / scale
    print(name, solver_kind, "relative differences:", rel)
    record_property("measured", f"{rel.max():.0e}")
    # round-off of each solve, two orders above the measured (2 ranks): MUMPS 6e-14, GMRES
    # 1.5e-9 (its rtol of 1e-12 on a partition-dependent preconditioner)
    assert (rel < (1e-11 if solver_kind == "mumps" else 1e-7)).all()
