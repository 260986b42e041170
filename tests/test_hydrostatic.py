"""A tank of water at rest, straight and with 45-degree walls."""

from mpi4py import MPI

import pytest
import ufl
from problems import RHO, G, hydrostatic_tank, l2

from pfemdem_fenicsx.fluid import metrics

#: Round-off bounds, two orders above what was measured (one rank): the L2 pressure error
#: relative to rho g H is 2e-16 with MUMPS and 0.7-1.2e-9 with GMRES (rtol 1e-12); the
#: largest speed 6e-15 and 1.4-3.6e-10 m/s.
BOUNDS = {"mumps": (1e-14, 1e-12), "gmres-fieldsplit": (1e-7, 1e-8)}


@pytest.mark.mpi
@pytest.mark.parametrize("tilted", [False, True], ids=["straight", "tilted45"])
def test_hydrostatic_pressure_and_rest(solver_kind, tilted, record_property):
    """Water at rest in a tank with free-slip walls (straight, and at 45 degrees): the
    pressure is rho g (H - y) and the water stays at rest, to the solver's round-off."""
    comm = MPI.COMM_WORLD
    H = 1.0
    s = hydrostatic_tank(comm, solver_kind, tilted, H=H)
    x = ufl.SpatialCoordinate(s.msh)
    area = metrics.fluid_area(s.msh)
    # L2 norm of the pressure error relative to rho g H (RMS over the tank)
    err = l2(comm, s.p - RHO * G * (H - x[1]), s.msh) / area**0.5 / (RHO * G * H)
    speed = metrics.max_abs(s.u)
    record_property("measured", f"p error {err:.1e}, max |u| {speed:.1e} m/s")
    p_bound, u_bound = BOUNDS[solver_kind]
    assert err < p_bound
    assert speed < u_bound
