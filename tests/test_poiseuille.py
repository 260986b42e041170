"""Plane Poiseuille flow, maximum velocity against G H^2 / (8 nu)."""

from mpi4py import MPI

import pytest
from problems import poiseuille


@pytest.mark.mpi
def test_poiseuille_max_velocity(solver_kind, record_property):
    """u_max = G H^2 / (8 nu) at H/h = 32: measured +0.215% (PSPG drops the P1 viscous
    term from its residual); bound 0.5%."""
    s = poiseuille(MPI.COMM_WORLD, solver_kind)
    u_max_exact = 8.0 * 1.0**2 / (8.0 * 1.0)  # G H^2 / (8 nu) with G = 8, H = 1, nu = 1
    u_max = MPI.COMM_WORLD.allreduce(s.u.x.array[0::2].max(), op=MPI.MAX)
    record_property("measured", f"u_max {u_max / u_max_exact - 1:+.3%}")
    assert abs(u_max - u_max_exact) < 5e-3 * u_max_exact
