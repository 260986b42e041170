"""Static droplet, Laplace pressure jump gamma / R and spurious currents."""

from mpi4py import MPI

import pytest
from problems import ETA, droplet

from pfemdem_fenicsx.fluid import metrics

#: The pressure jump's error, measured: +0.48% at h = R/5 and +0.12% at h = R/10 (second
#: order); bounds at twice that.
JUMP_BOUND = {0.02: 1e-2, 0.01: 2.5e-3}


@pytest.mark.mpi
@pytest.mark.parametrize("h", [0.02, 0.01])
def test_droplet_pressure_jump(solver_kind, h, record_property):
    R, gamma = 0.1, 0.0728
    s = droplet(MPI.COMM_WORLD, solver_kind, h, radius=R, gamma=gamma)
    jump = metrics.integral(s.p) / metrics.fluid_area(s.msh)  # p0 = 0 outside
    u_spurious = metrics.max_abs(s.u)
    record_property("measured", f"jump {jump / (gamma / R) - 1:+.2%}, max |u| {u_spurious:.0e} m/s")
    print(f"h={h}: jump/(gamma/R) = {jump / (gamma / R):.5f}, max |u| = {u_spurious:.3e} m/s")
    assert abs(jump - gamma / R) < JUMP_BOUND[h] * gamma / R
    # spurious currents: round-off against the capillary velocity scale gamma / eta (72.8
    # m/s); measured below 3.1e-15 m/s, bound two orders above
    assert u_spurious < 1e-15 * gamma / ETA
