"""The fluid: the VANS solver compiled once per run (its forms are in ``pfemdem_fenicsx.forms``),
its block systems and PETSc solvers, and integrals of the fluid fields."""

from pfemdem_fenicsx.fluid.linear import SolverError
from pfemdem_fenicsx.fluid.settings import FluidProperties, SolverSettings
from pfemdem_fenicsx.fluid.solver import FluidSolver, fluid_residual, split_blocks

__all__ = [
    "FluidProperties",
    "FluidSolver",
    "SolverError",
    "SolverSettings",
    "fluid_residual",
    "split_blocks",
]
