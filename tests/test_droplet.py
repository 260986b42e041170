"""Issue test 4: static droplet, Laplace pressure jump gamma / R and spurious currents."""

from mpi4py import MPI

import pytest
from problems import ETA, droplet

from pfemdem_fenicsx import metrics


@pytest.mark.mpi
@pytest.mark.parametrize("h", [0.02, 0.01])
def test_droplet_pressure_jump(solver_kind, h, record_property):
    R, gamma = 0.1, 0.0728
    s = droplet(MPI.COMM_WORLD, solver_kind, h, radius=R, gamma=gamma)
    jump = metrics.integral(s.p) / metrics.fluid_area(s.msh)  # p0 = 0 outside
    u_spurious = metrics.max_abs(s.u)
    record_property("pressure_jump_over_gamma_R", jump / (gamma / R))
    record_property("spurious_velocity_m_s", u_spurious)
    print(f"h={h}: jump/(gamma/R) = {jump / (gamma / R):.5f}, max |u| = {u_spurious:.3e} m/s")
    assert abs(jump - gamma / R) < 0.03 * gamma / R
    # spurious currents: compare with the capillary velocity scale gamma / eta (72.8 m/s)
    assert u_spurious < 1e-9 * gamma / ETA
