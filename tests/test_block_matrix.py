"""The fluid's linear system: the interleaved (velocity, pressure) matrix of FluidSolver is
dolfinx's entry for entry and solves the same discrete problem as the block system; the
default quadrature is exact for water; the Laplacian Schur preconditioner and the warm start
change the iterations, not the solution."""

from __future__ import annotations

from mpi4py import MPI

import dolfinx.fem.petsc
import numpy as np
import pytest
import ufl

from pfemdem_fenicsx.fluid.linear import BlockLinearSolver, BlockSystem
from pfemdem_fenicsx.fluid.settings import FluidProperties, SolverSettings
from pfemdem_fenicsx.fluid.solver import FluidSolver, fluid_residual, split_blocks
from pfemdem_fenicsx.pfem.polygons import polygon_mesh
from pfemdem_fenicsx.tags import Boundary as B


def _solver(comm, **settings):
    """The full VANS system with surface tension, free-slip walls and a free surface (facet
    integrals), random wall and previous velocities, on an unstructured mesh."""
    verts = [[0.0, 0.0], [1.0, 0.0], [1.2, 0.7], [0.1, 0.9]]
    msh, ft = polygon_mesh(comm, verts, [B.WALL, B.MOVING_WALL, B.FREE_SURFACE, B.WALL], 0.07)
    props = FluidProperties(1000.0, 1e-3, (0.0, -9.81), 0.07)
    s = FluidSolver(comm, props, SolverSettings(**settings))
    s.set_mesh(msh, ft)
    rng = np.random.default_rng(comm.rank)
    for f in (s.fields["u_n"], s.fields["w"]):
        f.x.array[:] = rng.normal(size=f.x.array.shape)
        f.x.scatter_forward()
    return s, msh, ft


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="the shared CSR is the one-rank path")
def test_shared_csr_matrix_equals_dolfinx_petsc_assembly_and_follows_new_values():
    s, _, _ = _solver(MPI.COMM_SELF)
    theirs = dolfinx.fem.petsc.create_matrix(s.a)
    for dt in (1e-3, 2e-2):  # the second assembly must reach the PETSc matrix too
        s.assemble(dt)
        theirs.zeroEntries()
        dolfinx.fem.petsc.assemble_matrix(theirs, s.a)
        theirs.assemble()
        ours = s.system.A
        assert ours.getInfo()["nz_used"] == theirs.getInfo()["nz_used"]
        i0, j0, v0 = ours.getValuesCSR()
        i1, j1, v1 = theirs.getValuesCSR()
        assert np.array_equal(i0, i1) and np.array_equal(j0, j1)
        assert np.abs(v0 - v1).max() <= 1e-13 * np.abs(v1).max()


@pytest.mark.mpi
def test_interleaved_system_solves_the_block_system():
    """The same residual written on separate P1^2 and P1 spaces (dolfinx's block matrix)
    gives the same velocity and pressure, serial and on several ranks."""
    comm = MPI.COMM_WORLD
    s, msh, ft = _solver(comm)
    s.solve(1e-3)
    V, Q = s.V, s.Q
    VQ = ufl.MixedFunctionSpace(V, Q)
    (u, p), (u_t, p_t) = ufl.TrialFunctions(VQ), ufl.TestFunctions(VQ)
    c = {**s.fields, **s.constants}
    md = {"quadrature_degree": s.settings.quadrature_degree}
    F = fluid_residual(
        u,
        p,
        u_t,
        p_t,
        c,
        dx=ufl.Measure("dx", domain=msh, metadata=md),
        ds=ufl.Measure("ds", domain=msh, subdomain_data=ft, metadata=md),
        beta=s.settings.nitsche_beta,
        implicit_tension=True,
    )
    a, L = split_blocks(F)
    ub, pb = dolfinx.fem.Function(V), dolfinx.fem.Function(Q)
    lin = BlockLinearSolver(comm, SolverSettings(kind="mumps"))
    system = BlockSystem(dolfinx.fem.form(a), dolfinx.fem.form(L), ub, pb, lin)
    system.assemble()
    system.solve()
    for ours, theirs in ((s.u, ub), (s.p, pb)):
        scale = comm.allreduce(np.abs(theirs.x.array).max(), op=MPI.MAX)
        err = comm.allreduce(np.abs(ours.x.array - theirs.x.array).max(), op=MPI.MAX)
        assert err <= 1e-7 * scale  # the GMRES tolerance (rtol 1e-10) against a direct solve
    system.destroy()
    lin.destroy()


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="one-rank matrices compared")
def test_default_quadrature_is_exact_for_the_fluid_alone():
    """Without grains every integrand is a product of two P1 functions and element-wise
    constants, so the default degree 2 gives the degree-6 matrix and vector to round-off;
    with the grain exchange (eps a third P1 factor) the default is 3."""
    comm = MPI.COMM_SELF
    out = []
    for qd in (None, 6):
        s, _, _ = _solver(comm, quadrature_degree=qd)
        s.assemble(1e-3)
        out.append((s.system.A.getValuesCSR()[2], s.system.b.array.copy()))
    assert s.settings.quadrature_degree == 6
    assert SolverSettings().quadrature_degree == 2
    assert SolverSettings(grain_exchange=True).quadrature_degree == 3
    (a2, b2), (a6, b6) = out
    assert np.abs(a2 - a6).max() <= 1e-13 * np.abs(a6).max()
    assert np.abs(b2 - b6).max() <= 1e-13 * np.abs(b6).max()


@pytest.mark.mpi
def test_laplacian_schur_preconditioner_gives_the_same_solution():
    comm = MPI.COMM_WORLD
    sols = []
    for schur in ("selfp", "laplacian"):
        s, _, _ = _solver(comm, schur=schur, rtol=1e-12, warm_start=False)
        its = s.solve(1e-3)
        assert 0 < its < 100
        sols.append((s.u.x.array.copy(), s.p.x.array.copy()))
    for a, b in zip(*sols):
        scale = comm.allreduce(np.abs(a).max(), op=MPI.MAX)
        assert comm.allreduce(np.abs(a - b).max(), op=MPI.MAX) <= 1e-8 * scale
    with pytest.raises(ValueError, match="fluid alone"):
        SolverSettings(schur="laplacian", grain_exchange=True)
    with pytest.raises(ValueError, match="schur must be"):
        SolverSettings(schur="ilu")


@pytest.mark.mpi
def test_warm_start_takes_fewer_iterations_for_the_same_solution():
    """A tank settling from rest: from the second step on the previous velocity and pressure
    are close to the solution, and GMRES started there stops earlier, at the same answer."""
    from problems import hydrostatic_tank

    comm = MPI.COMM_WORLD
    runs = {}
    for warm in (True, False):
        s = hydrostatic_tank(comm, "gmres-fieldsplit", tilted=False, steps=2)
        s.settings.__dict__["warm_start"] = warm  # frozen dataclass: set for this test only
        its = s.solve(0.01)
        runs[warm] = (its, s.u.x.array.copy(), s.p.x.array.copy())
    assert runs[True][0] < runs[False][0]
    # the tank is at rest: velocities on the scale sqrt(g H), pressures on rho g H (H = 1 m)
    for a, b, scale in zip(runs[True][1:], runs[False][1:], (np.sqrt(9.81), 1000.0 * 9.81)):
        assert comm.allreduce(np.abs(a - b).max(), op=MPI.MAX) <= 1e-8 * scale


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="one-rank matrices compared")
def test_fluid_alone_forms_equal_the_general_ones_at_eps_one():
    """grain_fields=False compiles eps = 1, v = f = 0 into the forms: the same matrix and
    right-hand side as the general forms with those Function values, without the Functions."""
    comm = MPI.COMM_SELF
    out = []
    for grain_fields in (True, False):
        s, _, _ = _solver(comm, grain_fields=grain_fields)
        s.assemble(1e-3)
        out.append((s.system.A.getValuesCSR()[2], s.system.b.array.copy()))
        assert ("eps" in s.fields) == grain_fields
    (a1, b1), (a0, b0) = out
    assert np.abs(a1 - a0).max() <= 1e-13 * np.abs(a1).max()
    assert np.abs(b1 - b0).max() <= 1e-13 * np.abs(b1).max()
    with pytest.raises(ValueError, match="needs the grain fields"):
        SolverSettings(grain_exchange=True, grain_fields=False)
