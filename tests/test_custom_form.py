"""A user's own residual goes through the same compile-once solver (docs/forms.md)."""

from mpi4py import MPI

import ufl
from problems import RHO, G, l2

from pfemdem_fenicsx.fluid import metrics
from pfemdem_fenicsx.fluid.settings import FluidProperties, SolverSettings
from pfemdem_fenicsx.fluid.solver import FluidSolver, fluid_residual
from pfemdem_fenicsx.pfem.polygons import polygon_mesh
from pfemdem_fenicsx.tags import Boundary as B

EXTRA = 5.0  # m/s^2 of extra downward body force added by the user's form


def heavier(u, p, u_t, p_t, c, *, dx, ds, beta, implicit_tension):
    """Swap a coefficient of the standard residual: it then enters momentum and PSPG alike."""
    c = dict(c, g=c["g"] + ufl.as_vector([0.0, -EXTRA]))
    return fluid_residual(
        u, p, u_t, p_t, c, dx=dx, ds=ds, beta=beta, implicit_tension=implicit_tension
    )


def test_custom_residual_changes_the_physics():
    comm = MPI.COMM_WORLD
    msh, ft = polygon_mesh(
        comm, [[0, 0], [1, 0], [1, 1], [0, 1]], [B.WALL, B.WALL, B.FREE_SURFACE, B.WALL], h=0.1
    )
    s = FluidSolver(
        comm, FluidProperties(RHO, 1e-3), SolverSettings(kind="mumps"), residual=heavier
    )
    s.set_mesh(msh, ft)
    s.solve(0.01)
    x = ufl.SpatialCoordinate(msh)
    scale = RHO * (G + EXTRA)
    assert l2(comm, s.p - scale * (1.0 - x[1]), msh) < 1e-8 * scale
    assert metrics.max_abs(s.u) < 1e-9
