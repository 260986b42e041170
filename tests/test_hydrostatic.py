"""Issue test 1: a tank of water at rest, straight and with 45-degree walls."""

from mpi4py import MPI

import pytest
import ufl
from problems import RHO, G, hydrostatic_tank, l2

from pfemdem_fenicsx import metrics


@pytest.mark.mpi
@pytest.mark.parametrize("tilted", [False, True], ids=["straight", "tilted45"])
def test_hydrostatic_pressure_and_rest(solver_kind, tilted):
    comm = MPI.COMM_WORLD
    H = 1.0
    s = hydrostatic_tank(comm, solver_kind, tilted, H=H)
    x = ufl.SpatialCoordinate(s.msh)
    area = metrics.fluid_area(s.msh)
    # L2 norm of the pressure error relative to rho g H (RMS over the tank)
    err = l2(comm, s.p - RHO * G * (H - x[1]), s.msh) / area**0.5 / (RHO * G * H)
    assert err < 1e-2
    assert metrics.max_abs(s.u) < 1e-6
