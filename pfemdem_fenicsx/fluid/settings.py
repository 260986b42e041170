"""The fluid's physical constants and the solver's options."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

SOLVER_KINDS = ("gmres-fieldsplit", "mumps")
SCHUR_KINDS = ("selfp", "laplacian")
NEWTON_KINDS = ("auto", "always")


@dataclass(frozen=True)
class FluidProperties:
    """Physical constants of the fluid phase (SI units)."""

    density: float
    viscosity: float
    gravity: tuple[float, ...] = (0.0, -9.81)
    surface_tension: float = 0.0
    p0: float = 0.0


@dataclass(frozen=True)
class SolverSettings:
    """Linear solver and discretisation options; ``petsc_options`` are added under the prefix."""

    kind: str = "gmres-fieldsplit"
    rtol: float = 1e-10
    atol: float = 1e-30
    max_it: int = 1000
    nitsche_beta: float = 10.0
    implicit_tension: bool = True
    fallback_to_direct: bool = True  # retry a failed GMRES solve with MUMPS
    warm_start: bool = True  # GMRES starts from (u_n, p), not from zero
    # the Functions eps, v and f of the grain fields; False: the fluid alone, with eps = 1
    # and v = 0 folded into the compiled forms (60 ms less assembly at 1e5 nodes)
    grain_fields: bool = True
    schur: str = "selfp"  # what GAMG works on: PETSc's selfp, or schur_laplacian_form
    # None: 2 for the fluid alone, where every integrand is a product of two P1 functions
    # with element-constant factors (exact, 30% less matrix assembly than 3), and 3 with the
    # grain exchange, whose void fraction eps is a third P1 factor; <= 0: UFL's estimate
    quadrature_degree: int | None = None
    grain_exchange: bool = False  # grain reaction: fields K, v_hat and phi (coupling)
    explicit_drag: bool = False  # the exchange's drag at u_n (lagged) instead of u
    wall_friction: bool = False  # the Function k_wall: friction on slip walls (Manning)
    # "auto": Newton (PETSc SNES) only for a residual nonlinear in u or p, the linear solve
    # otherwise; "always": Newton for any residual (a linear one converges in one iteration)
    newton: str = "auto"
    newton_rtol: float = 1e-9  # Newton stops at |F| < rtol |F(guess)| or |F| < atol
    newton_atol: float = 1e-10
    newton_max_it: int = 30
    petsc_options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if self.kind not in SOLVER_KINDS:
            raise ValueError(f"solver kind must be one of {SOLVER_KINDS}, not {self.kind!r}")
        if self.quadrature_degree is None:
            object.__setattr__(self, "quadrature_degree", 3 if self.grain_exchange else 2)
        if self.newton not in NEWTON_KINDS:
            raise ValueError(f"newton must be one of {NEWTON_KINDS}, not {self.newton!r}")
        if self.schur not in SCHUR_KINDS:
            raise ValueError(f"schur must be one of {SCHUR_KINDS}, not {self.schur!r}")
        if self.grain_exchange and not self.grain_fields:
            raise ValueError("the grain exchange needs the grain fields (grain_fields=True)")
        if self.schur == "laplacian" and self.grain_exchange:
            raise ValueError("schur = 'laplacian' is for the fluid alone; with grains use selfp")
