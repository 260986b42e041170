"""The fluid: the VANS solver compiled once per run (its forms are in ``pfemdem_fenicsx.forms``),
its block systems and PETSc solvers, and integrals of the fluid fields."""
