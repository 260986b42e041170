"""Verification problems shared by the tests: each returns the solved FluidSolver."""

from __future__ import annotations

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.fluid.settings import FluidProperties, SolverSettings
from pfemdem_fenicsx.fluid.solver import FluidSolver
from pfemdem_fenicsx.pfem.polygons import disc_vertices, polygon_mesh, rectangle_mesh
from pfemdem_fenicsx.tags import Boundary as B

RHO, ETA, G = 1000.0, 1.0e-3, 9.81


def march(s: FluidSolver, steps: int, dt: float) -> FluidSolver:
    """Take ``steps`` implicit-Euler steps on the solver's fixed mesh."""
    for _ in range(steps):
        s.solve(dt)
        s.fields["u_n"].x.array[:] = s.u.x.array
    return s


def hydrostatic_tank(
    comm: MPI.Comm,
    kind: str,
    tilted: bool,
    h: float = 0.05,
    H: float = 1.0,
    steps: int = 3,
    dt: float = 0.01,
) -> FluidSolver:
    """Water at rest: free-slip walls, free surface at y = H. Tilted: side walls at 45 deg."""
    W = 1.0
    if tilted:  # a trapezoid widening upwards, walls at 45 degrees
        verts = [[0.0, 0.0], [W, 0.0], [W + H, H], [-H, H]]
    else:
        verts = [[0.0, 0.0], [W, 0.0], [W, H], [0.0, H]]
    msh, ft = polygon_mesh(comm, verts, [B.WALL, B.WALL, B.FREE_SURFACE, B.WALL], h=h)
    s = FluidSolver(
        comm, FluidProperties(RHO, ETA, (0.0, -G)), SolverSettings(kind=kind, rtol=1e-12)
    )
    s.set_mesh(msh, ft)
    return march(s, steps, dt)


def poiseuille(comm: MPI.Comm, kind: str, ny: int = 32, length: float = 4.0) -> FluidSolver:
    """Flow between no-slip plates y = 0, 1 driven by a body force G along x; open ends with
    zero normal traction and no tangential velocity. Exact: u = G y (1 - y) / (2 nu)."""
    msh, ft = rectangle_mesh(
        comm,
        [0.0, 0.0],
        [length, 1.0],
        [int(length * ny), ny],
        [B.NO_SLIP, B.OPEN, B.NO_SLIP, B.OPEN],
    )
    s = FluidSolver(
        comm, FluidProperties(1.0, 1.0, (8.0, 0.0)), SolverSettings(kind=kind, rtol=1e-12)
    )
    s.set_mesh(msh, ft)
    s.solve(1.0e6)  # a step much longer than the viscous time: steady state
    return s


def droplet(
    comm: MPI.Comm,
    kind: str,
    h: float,
    radius: float = 0.1,
    gamma: float = 0.0728,
    steps: int = 10,
    dt: float = 1e-3,
) -> FluidSolver:
    """A disc of water with surface tension and no gravity."""
    verts = disc_vertices([0.0, 0.0], radius, h)
    msh, ft = polygon_mesh(comm, verts, [B.FREE_SURFACE] * len(verts), h)
    props = FluidProperties(RHO, ETA, (0.0, 0.0), surface_tension=gamma)
    s = FluidSolver(comm, props, SolverSettings(kind=kind, rtol=1e-12))
    s.set_mesh(msh, ft)
    return march(s, steps, dt)


def l2(comm: MPI.Comm, expr, msh) -> float:
    import dolfinx
    import ufl

    val = dolfinx.fem.assemble_scalar(dolfinx.fem.form(ufl.inner(expr, expr) * ufl.dx(domain=msh)))
    return float(np.sqrt(comm.allreduce(val, op=MPI.SUM)))
