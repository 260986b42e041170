"""The VANS fluid solver: forms compiled once per run, re-instantiated on every new mesh.

``FluidSolver`` writes the weak form of ``pfemdem_fenicsx.forms`` on an abstract ``ufl.Mesh``,
compiles its bilinear and linear parts once with ``dolfinx.fem.compile_form`` and, for each
mesh handed to ``set_mesh`` (a PFEM run hands it a new one every step), creates the spaces,
the Functions and the forms from the compiled ones (no JIT, no UFL traversal:
``FluidSolver._create_form``), the matrix and the Krylov solver.

The forms see P1 velocity u and P1 pressure p as UFL expressions; underneath they are the
components of one unknown on the interleaved space W = P1^(gdim + 1), so that one kernel per
cell fills the whole matrix (``MixedSystem``). The solution goes into u and p Functions of
their own spaces. Both a direct solver (MUMPS) and GMRES with a Schur fieldsplit
preconditioner (ILU on the velocity, GAMG on the "selfp" Schur-complement approximation) work
on it; the fields of the split are index sets, not contiguous blocks.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

import basix.ufl
import dolfinx
import dolfinx.fem.petsc
import numpy as np
import ufl

from . import forms
from .tags import Boundary

SOLVER_KINDS = ("gmres-fieldsplit", "mumps")
SCHUR_KINDS = ("selfp", "laplacian")
_counter = itertools.count()


class SolverError(RuntimeError):
    """The linear solve failed (divergence, breakdown, non-finite solution)."""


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
    # and v = f = 0 folded into the compiled forms (60 ms less assembly at 1e5 nodes)
    grain_fields: bool = True
    schur: str = "selfp"  # what GAMG works on: PETSc's selfp, or schur_laplacian_form
    # None: 2 for the fluid alone, where every integrand is a product of two P1 functions
    # with element-constant factors (exact, 30% less matrix assembly than 3), and 3 with the
    # grain exchange, whose void fraction eps is a third P1 factor; <= 0: UFL's estimate
    quadrature_degree: int | None = None
    grain_exchange: bool = False  # grain reaction: fields K, v_hat and phi (coupling)
    explicit_drag: bool = False  # the exchange's drag at u_n (lagged) instead of u
    petsc_options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if self.kind not in SOLVER_KINDS:
            raise ValueError(f"solver kind must be one of {SOLVER_KINDS}, not {self.kind!r}")
        if self.quadrature_degree is None:
            object.__setattr__(self, "quadrature_degree", 3 if self.grain_exchange else 2)
        if self.schur not in SCHUR_KINDS:
            raise ValueError(f"schur must be one of {SCHUR_KINDS}, not {self.schur!r}")
        if self.grain_exchange and not self.grain_fields:
            raise ValueError("the grain exchange needs the grain fields (grain_fields=True)")
        if self.schur == "laplacian" and self.grain_exchange:
            raise ValueError("schur = 'laplacian' is for the fluid alone; with grains use selfp")


# Which facet tags each boundary term acts on.
SLIP_TAGS = (int(Boundary.WALL), int(Boundary.MOVING_WALL))
NO_SLIP_TAGS = (int(Boundary.NO_SLIP),)
FREE_TAGS = (int(Boundary.FREE_SURFACE),)
OPEN_TAGS = (int(Boundary.OPEN),)
ALL_TAGS = SLIP_TAGS + NO_SLIP_TAGS + FREE_TAGS + OPEN_TAGS


def fluid_residual(
    u,
    p,
    u_t,
    p_t,
    c: Mapping[str, Any],
    *,
    dx,
    ds,
    beta,
    implicit_tension,
    dx_lumped=None,
    explicit_drag=False,
):
    """The whole residual of one implicit-Euler step: volume (eqs 7-8) and boundary terms.

    ``c`` maps names to UFL objects: u_n, eps, v, f, w (wall velocity), rho, eta, dt, g, p0,
    gamma, and with the grain reaction K, v_hat, phi, q and kappa (then ``dx_lumped`` is the
    vertex-quadrature measure); ``explicit_drag`` lags its drag to u_n. ``ds`` is a measure
    whose subdomain ids are the ``Boundary`` tags.
    """
    vol = forms.vans_form(
        u,
        p,
        u_t,
        p_t,
        u_n=c["u_n"],
        eps=c["eps"],
        v=c["v"],
        f=c["f"],
        rho=c["rho"],
        eta=c["eta"],
        dt=c["dt"],
        g=c["g"],
        dx=dx,
        exchange=tuple(c[k] for k in ("K", "v_hat", "phi", "q", "kappa")) if "K" in c else None,
        dx_lumped=dx_lumped,
        explicit_drag=explicit_drag,
        ds_outflow=ds(FREE_TAGS + OPEN_TAGS) if dx_lumped is not None else None,
    )
    wall = dict(w=c["w"], eps=c["eps"], eta=c["eta"], rho=c["rho"], dt=c["dt"], beta=beta)
    return (
        vol
        + forms.nitsche_wall_form(u, p, u_t, p_t, ds=ds(SLIP_TAGS), projector="normal", **wall)
        + forms.nitsche_wall_form(u, p, u_t, p_t, ds=ds(NO_SLIP_TAGS), projector="full", **wall)
        + forms.nitsche_wall_form(u, p, u_t, p_t, ds=ds(OPEN_TAGS), projector="tangential", **wall)
        + forms.traction_form(
            u_t, -c["p0"] * ufl.FacetNormal(ufl.domain.extract_unique_domain(u_t)), ds(OPEN_TAGS)
        )
        + forms.free_surface_form(
            u,
            u_t,
            p0=c["p0"],
            gamma=c["gamma"],
            dt=c["dt"],
            ds=ds(FREE_TAGS),
            implicit_tension=implicit_tension,
        )
    )


def _form_slots(cf, coefficients: Mapping[str, Any], constants: Mapping[str, Any]):
    """Names of the Functions and Constants in the order the compiled form ``cf`` takes them
    (its slots w0, w1, ... and c0, c1, ...), as ``dolfinx.fem.create_form`` finds them."""
    names = {c: n for n, c in coefficients.items()}
    knames = {c: n for n, c in constants.items()}
    original = ufl.algorithms.extract_coefficients(cf.ufl_form)
    positions = cf.ufcx_form.original_coefficient_positions
    try:
        coeff = [names[original[positions[i]]] for i in range(cf.ufcx_form.num_coefficients)]
        const = [knames[k] for k in ufl.algorithms.analysis.extract_constants(cf.ufl_form)]
    except KeyError as e:
        raise ValueError(
            f"the residual uses a coefficient or constant the solver lacks: {e}"
        ) from e
    if len(const) != cf.ufcx_form.num_constants:
        raise RuntimeError("compiled form and UFL form disagree on their constants")
    return coeff, const


def split_blocks(F: ufl.Form) -> tuple[list[list[ufl.Form]], list[ufl.Form]]:
    """Bilinear and linear blocks of a residual that is linear in the trial functions."""
    a = [list(row) for row in ufl.extract_blocks(ufl.lhs(F))]
    L = list(ufl.extract_blocks(ufl.rhs(F)))
    return a, L


def schur_laplacian_form(p, p_t, *, rho, eta, dt, dx, ds_free, c_s=0.5, gamma=10.0):
    """A Laplacian that stands in for the pressure Schur complement of the fluid alone:
    (tau + c_s dt / rho) grad p . grad p_t on the cells, plus c_s (dt / rho) (gamma / h) p p_t
    on the free surface, where the pressure is held by the traction condition.

    With the mass term rho / dt dominating the velocity block, S = A_pp - A_pu diag(A_uu)^-1
    A_up is about tau K + 2 (dt / rho) B M_L^-1 B^T, a Laplacian with a wider stencil (K is
    the P1 stiffness matrix, B the divergence), zero on the free surface. This one has the
    compact P1 stencil (7 instead of about 19 entries a row), so GAMG sets up faster and no
    matrix product is formed. c_s = 0.5 and gamma = 10 gave the fewest iterations on a 1e5
    tank (14, as many as selfp), scanned over c_s in {0.5, 1, 2} and gamma in {3, 10, 30}."""
    h = ufl.CellDiameter(ufl.domain.extract_unique_domain(p))
    tau = forms.pspg_parameter(rho, eta, dt, h) / rho
    k = c_s * dt / rho
    volume = (tau + k) * ufl.inner(ufl.grad(p), ufl.grad(p_t)) * dx
    return volume + k * gamma / h * p * p_t * ds_free


class BlockLinearSolver:
    """PETSc solver for the 2x2 (velocity, pressure) block system, with a unique options prefix.

    ``kind="mumps"``: LU with MUMPS. ``kind="gmres-fieldsplit"``: right-preconditioned GMRES with
    a Schur-complement fieldsplit (block-Jacobi/ILU on velocity, GAMG on the pressure Schur
    complement approximation "selfp").
    """

    def __init__(self, comm: MPI.Comm, settings: SolverSettings, prefix: str | None = None):
        self.comm = comm
        self.settings = settings
        self.prefix = prefix or f"pfemdem_fluid{next(_counter)}_"
        self.ksp = PETSc.KSP().create(comm)
        self.ksp.setOptionsPrefix(self.prefix)
        self.iterations = 0
        self.options = self._options()
        self._A: PETSc.Mat | None = None

    def _options(self) -> dict[str, Any]:
        s = self.settings
        base: dict[str, Any]
        if s.kind == "mumps":
            base = {
                "ksp_type": "preonly",
                "pc_type": "lu",
                "pc_factor_mat_solver_type": "mumps",
                "mat_mumps_icntl_7": 2,  # AMF ordering: the fastest measured here
            }
        else:
            # Schur-complement fieldsplit: ILU on velocity, GAMG on the "selfp" approximation
            # A_pp - A_pu diag(A_uu)^-1 A_up. The PSPG block A_pp alone is a Neumann Laplacian,
            # singular when the pressure is fixed only by the free-surface traction, and an
            # additive (block-diagonal) split built on it breaks down; selfp carries the
            # free-surface coupling and stays definite.
            base = {
                "ksp_type": "gmres",
                "ksp_pc_side": "right",
                "ksp_gmres_restart": 100,
                "ksp_rtol": s.rtol,
                "ksp_atol": s.atol,
                "ksp_max_it": s.max_it,
                "pc_type": "fieldsplit",
                "pc_fieldsplit_type": "schur",
                "pc_fieldsplit_schur_fact_type": "upper",
                "pc_fieldsplit_schur_precondition": "user" if s.schur == "laplacian" else "selfp",
                "fieldsplit_u_ksp_type": "preonly",
                "fieldsplit_u_pc_type": "bjacobi",
                "fieldsplit_u_sub_pc_type": "ilu",
                "fieldsplit_p_ksp_type": "preonly",
                "fieldsplit_p_pc_type": "gamg",
                # GAMG's smoothers on the finest level apply selfp, not the exact Schur
                # complement (whose every product is an ILU solve with A_uu): 1.4 -> 1.0 s at
                # 1e5 nodes, same iterations. No aggressive coarsening (no squared graph).
                "fieldsplit_p_pc_use_amat": False,
                "fieldsplit_p_pc_gamg_aggressive_coarsening": 0,
            }
        base.update(s.petsc_options)
        return base

    def set_operator(
        self,
        A: PETSc.Mat,
        fields: tuple[np.ndarray, np.ndarray],
        schur: PETSc.Mat | None = None,
    ) -> None:
        """Give the assembled matrix and the global indices of this rank's velocity rows and
        pressure rows (``fields``, for the fieldsplit); ``schur`` is the matrix GAMG works on
        in place of PETSc's selfp (with ``schur = "laplacian"``).

        A new matrix (a new mesh) resets the solver and its splits; the same matrix with new
        values only triggers a new factorisation / preconditioner set-up at the next solve.
        """
        if A is self._A:
            self.ksp.setOperators(A)
            return
        self.ksp.reset()
        self._A = A
        self.ksp.setOperators(A)
        pc = self.ksp.getPC()
        if self.settings.kind == "gmres-fieldsplit":
            pc.setType("fieldsplit")
            is_u, is_p = (
                PETSc.IS().createGeneral(np.asarray(f, dtype=PETSc.IntType), comm=self.comm)
                for f in fields
            )
            pc.setFieldSplitIS(("u", is_u), ("p", is_p))
        # Options live in the global database only while this solver and its sub-solvers read
        # them, so that solvers of other prefixes and later meshes see a clean database.
        opts = PETSc.Options()
        for k, v in self.options.items():
            opts[f"{self.prefix}{k}"] = v
        self.ksp.setFromOptions()
        if schur is None and self.settings.schur == "laplacian":
            raise ValueError("schur = 'laplacian' needs the Laplacian's matrix")
        if schur is not None and self.settings.kind == "gmres-fieldsplit":
            pc.setFieldSplitSchurPreType(PETSc.PC.FieldSplitSchurPreType.USER, schur)
        self.ksp.setUp()  # creates the fieldsplit sub-solvers, which read their options here
        for k in self.options:
            del opts[f"{self.prefix}{k}"]

    def solve(self, b: PETSc.Vec, x: PETSc.Vec) -> int:
        self.ksp.solve(b, x)
        reason = self.ksp.getConvergedReason()
        self.iterations = self.ksp.getIterationNumber()
        if reason < 0:
            raise SolverError(
                f"fluid linear solver ({self.settings.kind}) failed: KSP reason {reason} "
                f"after {self.iterations} iterations"
            )
        return self.iterations

    def destroy(self) -> None:
        self.ksp.destroy()


class BlockSystem:
    """Matrix, vector and solve for 2x2 block forms ``a`` (bilinear) and ``L`` (linear).

    Any (velocity, pressure) block forms work, from ``create_form`` or ``dolfinx.fem.form``;
    the solution goes into the Functions ``u`` and ``p``. The matrix is dolfinx's "mpi" block
    matrix, whose local rows are [velocity owned, pressure owned]. ``FluidSolver`` uses the
    faster ``MixedSystem``; this one is for block forms a user writes by hand.
    """

    def __init__(self, a, L, u, p, linear_solver: BlockLinearSolver):
        self.a, self.L, self.u, self.p = a, L, u, p
        self.linear_solver = linear_solver
        self.A = dolfinx.fem.petsc.create_matrix(a, kind="mpi")
        spaces = [u.function_space, p.function_space]
        self.b = dolfinx.fem.petsc.create_vector(spaces, kind="mpi")
        self.x = dolfinx.fem.petsc.create_vector(spaces, kind="mpi")  # ghosted, for assign
        V, Q = u.function_space, p.function_space
        n_u = V.dofmap.index_map.size_local * V.dofmap.index_map_bs
        r0 = self.A.getOwnershipRange()[0]
        self.fields = (
            np.arange(r0, r0 + n_u),
            np.arange(r0 + n_u, r0 + n_u + Q.dofmap.index_map.size_local),
        )

    def assemble(self) -> None:
        """Assemble A and b and hand A to the linear solver."""
        self.assemble_forms()
        self.setup_solver()

    def assemble_forms(self) -> None:
        self.A.zeroEntries()
        dolfinx.fem.petsc.assemble_matrix(self.A, self.a)
        self.A.assemble()
        with self.b.localForm() as bl:
            bl.set(0.0)
        dolfinx.fem.petsc.assemble_vector(self.b, self.L)
        self.b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)

    def setup_solver(self) -> None:
        self.linear_solver.set_operator(self.A, self.fields)

    def solve(self) -> int:
        its = self.linear_solver.solve(self.b, self.x)
        dolfinx.fem.petsc.assign(self.x, [self.u, self.p])
        self.u.x.scatter_forward()
        self.p.x.scatter_forward()
        _check_finite(self.u, self.p)
        return its

    def destroy(self) -> None:
        for obj in (self.A, self.b, self.x):
            obj.destroy()


def _check_finite(u, p) -> None:
    if not (np.isfinite(u.x.array).all() and np.isfinite(p.x.array).all()):
        raise SolverError("fluid solve produced non-finite velocity or pressure")


def _shared_matrix(a) -> tuple[dolfinx.la.MatrixCSR | None, PETSc.Mat]:
    """A PETSc matrix for the bilinear form ``a``: on one rank an AIJ matrix on the arrays
    of a dolfinx ``MatrixCSR`` (returned too; assembling into it fills the PETSc matrix), on
    several ranks ``dolfinx.fem.petsc.create_matrix``'s."""
    comm = a.mesh.comm
    if comm.size > 1:
        return None, dolfinx.fem.petsc.create_matrix(a)
    csr = dolfinx.fem.create_matrix(a, block_mode=dolfinx.la.BlockMode.expanded)
    n = len(csr.indptr) - 1
    arrays = (csr.indptr.astype(PETSc.IntType), csr.indices.astype(PETSc.IntType), csr.data)
    return csr, PETSc.Mat().createAIJWithArrays((n, n), arrays, comm=comm)


def _assemble_shared(csr: dolfinx.la.MatrixCSR | None, A: PETSc.Mat, a) -> None:
    if csr is not None:
        csr.data[:] = 0.0
        dolfinx.fem.assemble_matrix(csr, a)
    else:
        A.zeroEntries()
        dolfinx.fem.petsc.assemble_matrix(A, a)
    A.assemble()  # also marks new values for the preconditioner


class MixedSystem:
    """Matrix, vector and solve for a (velocity, pressure) system written as one bilinear
    form ``a`` and one linear form ``L`` on the interleaved space ``W`` = P1^(gdim + 1): the
    unknowns of node i are (u_1, ..., u_gdim, p) at rows (gdim + 1) i + k.

    One kernel per cell fills all four blocks at once. On one rank the forms are assembled
    into a dolfinx ``MatrixCSR`` whose arrays the PETSc matrix shares (no PETSc insertion, no
    copy): 0.20 s for the matrix at 1e5 nodes against 0.35-0.42 s for dolfinx's PETSc block
    assembly, and 0.09 s for its sparsity against 0.24 s. On several ranks the PETSc matrix
    comes from ``dolfinx.fem.petsc.create_matrix``. The solution goes into ``u`` (P1^gdim)
    and ``p`` (P1), whose node numbering must be W's.
    """

    def __init__(
        self,
        a,
        L,
        W: dolfinx.fem.FunctionSpace,
        u,
        p,
        linear_solver: BlockLinearSolver,
        schur=None,
    ):
        self.a, self.L, self.u, self.p, self.schur = a, L, u, p, schur
        self.linear_solver = linear_solver
        self.gdim = u.function_space.dofmap.index_map_bs
        bs = W.dofmap.index_map_bs
        if bs != self.gdim + 1 or not (
            np.array_equal(W.dofmap.list, u.function_space.dofmap.list)
            and np.array_equal(W.dofmap.list, p.function_space.dofmap.list)
        ):
            raise ValueError("W must be P1^(gdim + 1) on the node numbering of u and p")
        n_local = W.dofmap.index_map.size_local
        self._csr, self.A = _shared_matrix(a)
        self._schur_csr, self.S = _shared_matrix(schur) if schur is not None else (None, None)
        self.b = dolfinx.fem.petsc.create_vector(W)
        self.x = dolfinx.fem.petsc.create_vector(W)
        r0 = self.A.getOwnershipRange()[0]
        rows = r0 + np.arange(bs * n_local).reshape(n_local, bs)
        self.fields = (rows[:, : self.gdim].ravel(), rows[:, self.gdim].copy())

    def assemble(self) -> None:
        """Assemble A and b and hand A to the linear solver."""
        self.assemble_forms()
        self.setup_solver()

    def assemble_forms(self) -> None:
        _assemble_shared(self._csr, self.A, self.a)
        if self.S is not None:
            _assemble_shared(self._schur_csr, self.S, self.schur)
        with self.b.localForm() as bl:
            bl.set(0.0)
        dolfinx.fem.petsc.assemble_vector(self.b, self.L)
        self.b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)

    def setup_solver(self) -> None:
        self.linear_solver.set_operator(self.A, self.fields, self.S)

    def set_initial_guess(self, u0: dolfinx.fem.Function, p0: dolfinx.fem.Function) -> None:
        """Start the next iterative solve from (u0, p0) instead of zero."""
        with self.x.localForm() as xl:
            w = xl.array_w.reshape(-1, self.gdim + 1)
            w[:, : self.gdim] = u0.x.array.reshape(-1, self.gdim)
            w[:, self.gdim] = p0.x.array
        self.linear_solver.ksp.setInitialGuessNonzero(True)

    def solve(self) -> int:
        its = self.linear_solver.solve(self.b, self.x)
        self.x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        with self.x.localForm() as xl:
            w = xl.array_r.reshape(-1, self.gdim + 1)
            self.u.x.array[:] = w[:, : self.gdim].ravel()
            self.p.x.array[:] = w[:, self.gdim]
        _check_finite(self.u, self.p)
        return its

    def destroy(self) -> None:
        for obj in (self.A, self.S, self.b, self.x):
            if obj is not None:
                obj.destroy()


class FluidSolver:
    """One implicit-Euler step of the VANS equations on whatever mesh it is given.

    Build it once per run; call ``set_mesh`` with each new mesh and its facet tags, set the
    Functions (``u_n``, ``eps``, ``v``, ``f``, ``w``) and call ``solve(dt)``.

    The Functions ``eps`` (void fraction, 1 by default), ``v`` (grain velocity) and ``f``
    (fluid-grain force density) are how the coupling hands the grain fields to the fluid;
    with ``SolverSettings(grain_fields=False)`` (the fluid alone) they do not exist and the
    forms are compiled with eps = 1, v = f = 0.
    """

    def __init__(
        self,
        comm: MPI.Comm,
        properties: FluidProperties,
        settings: SolverSettings | None = None,
        *,
        gdim: int = 2,
        residual: Callable[..., ufl.Form] | None = None,
        prefix: str | None = None,
    ):
        self.comm = comm
        self.properties = properties
        self.settings = settings or SolverSettings()
        self.gdim = gdim
        if len(properties.gravity) != gdim:
            raise ValueError(f"gravity has {len(properties.gravity)} components, gdim is {gdim}")
        self._residual = residual or fluid_residual
        self.linear_solver = BlockLinearSolver(comm, self.settings, prefix)
        self._direct: BlockLinearSolver | None = None
        self.fallbacks = 0
        self.msh = None
        self._compile()

    # -- once per run -----------------------------------------------------------------------
    def _compile(self) -> None:
        cell = {1: "interval", 2: "triangle", 3: "tetrahedron"}[self.gdim]
        coord = basix.ufl.element("Lagrange", cell, 1, shape=(self.gdim,))
        domain = ufl.Mesh(coord)
        Ve = basix.ufl.element("Lagrange", cell, 1, shape=(self.gdim,))
        Qe = basix.ufl.element("Lagrange", cell, 1)
        V, Q = ufl.FunctionSpace(domain, Ve), ufl.FunctionSpace(domain, Qe)
        # the unknowns on one interleaved space P1^(gdim + 1): velocity components, then p
        We = basix.ufl.element("Lagrange", cell, 1, shape=(self.gdim + 1,))
        W = ufl.FunctionSpace(domain, We)
        w, w_t = ufl.TrialFunction(W), ufl.TestFunction(W)
        u, p = ufl.as_vector([w[i] for i in range(self.gdim)]), w[self.gdim]
        u_t, p_t = ufl.as_vector([w_t[i] for i in range(self.gdim)]), w_t[self.gdim]
        self._coeff_spaces = {"u_n": "V", "w": "V"}
        if self.settings.grain_fields:
            self._coeff_spaces.update(eps="Q", v="V", f="V")
        extra = {}
        if self.settings.grain_exchange:
            self._coeff_spaces.update(K="Q", v_hat="V", phi="Q", q="V", kappa="Q")
            extra["dx_lumped"] = ufl.Measure(
                "dx", domain=domain, metadata={"quadrature_rule": "vertex", "quadrature_degree": 1}
            )
            if self.settings.explicit_drag:
                extra["explicit_drag"] = True
        self._ufl_coeffs = {
            name: ufl.Coefficient(V if sp == "V" else Q) for name, sp in self._coeff_spaces.items()
        }
        self._ufl_consts = {
            "rho": ufl.Constant(domain),
            "eta": ufl.Constant(domain),
            "dt": ufl.Constant(domain),
            "g": ufl.Constant(domain, shape=(self.gdim,)),
            "p0": ufl.Constant(domain),
            "gamma": ufl.Constant(domain),
        }
        c = {**self._ufl_coeffs, **self._ufl_consts}
        if not self.settings.grain_fields:  # UFL drops the terms these zeros and ones cancel
            zero = ufl.as_vector([0.0] * self.gdim)
            c.update(eps=1.0, v=zero, f=zero)
        qd = self.settings.quadrature_degree
        md = {"quadrature_degree": qd} if qd > 0 else {}  # <= 0: UFL's estimate per term
        dx = ufl.Measure("dx", domain=domain, metadata=md)
        ds = ufl.Measure("ds", domain=domain, metadata=md)
        F = self._residual(
            u,
            p,
            u_t,
            p_t,
            c,
            dx=dx,
            ds=ds,
            beta=self.settings.nitsche_beta,
            implicit_tension=self.settings.implicit_tension,
            **extra,
        )
        a, L = ufl.lhs(F), ufl.rhs(F)
        if a.empty() or L.empty():
            raise ValueError("the residual must have a bilinear and a linear part")
        self._compiled_a = dolfinx.fem.compile_form(self.comm, a)
        self._compiled_L = dolfinx.fem.compile_form(self.comm, L)
        compiled = [self._compiled_a, self._compiled_L]
        self._compiled_S = None
        if self.settings.schur == "laplacian":
            pq, pq_t = ufl.TrialFunction(Q), ufl.TestFunction(Q)
            S = schur_laplacian_form(
                pq,
                pq_t,
                rho=c["rho"],
                eta=c["eta"],
                dt=c["dt"],
                dx=dx,
                ds_free=ds(FREE_TAGS + OPEN_TAGS),
            )
            self._compiled_S = dolfinx.fem.compile_form(self.comm, S)
            compiled.append(self._compiled_S)
        self._slots = {
            id(cf): _form_slots(cf, self._ufl_coeffs, self._ufl_consts) for cf in compiled
        }

    def _create_form(self, cf, spaces, msh, subdomains) -> dolfinx.fem.Form:
        """``dolfinx.fem.create_form`` without its per-call UFL traversal: which Function and
        Constant goes in which slot of the compiled form was found once, in ``_compile``
        (``create_form`` walks the form's expression graph on every call, about 1.6 ms per
        form, 10 ms per coupled step whose mesh has 850 nodes)."""
        coeff_names, const_names = self._slots[id(cf)]
        creator = dolfinx.fem.forms.form_cpp_creator(cf.dtype)
        f = creator(
            cf.module.ffi.cast("uintptr_t", cf.module.ffi.addressof(cf.ufcx_form)),
            [V._cpp_object for V in spaces],
            {f"w{i}": self.fields[n]._cpp_object for i, n in enumerate(coeff_names)},
            {f"c{i}": self.constants[n]._cpp_object for i, n in enumerate(const_names)},
            subdomains,
            [],
            msh._cpp_object,
        )
        return dolfinx.fem.Form(f, cf.ufcx_form, cf.code)

    # -- once per mesh ----------------------------------------------------------------------
    def set_mesh(self, msh: dolfinx.mesh.Mesh, facet_tags: dolfinx.mesh.MeshTags | None) -> None:
        """Instantiate spaces, Functions, forms, matrix and preconditioner on ``msh``."""
        if msh.geometry.dim != self.gdim:
            raise ValueError(f"mesh has gdim {msh.geometry.dim}, solver was built for {self.gdim}")
        self.msh = msh
        self.facet_tags = facet_tags
        tdim = msh.topology.dim
        self.V = dolfinx.fem.functionspace(msh, ("Lagrange", 1, (self.gdim,)))
        self.Q = dolfinx.fem.functionspace(msh, ("Lagrange", 1))
        spaces = {"V": self.V, "Q": self.Q}
        self.u = dolfinx.fem.Function(self.V, name="velocity")
        self.p = dolfinx.fem.Function(self.Q, name="pressure")
        # where a caller may put an initial guess for solve_linear(guess=...)
        self.guess_u = dolfinx.fem.Function(self.V)
        self.guess_p = dolfinx.fem.Function(self.Q)
        self.fields = {
            name: dolfinx.fem.Function(spaces[sp], name=name)
            for name, sp in self._coeff_spaces.items()
        }
        if "eps" in self.fields:
            self.fields["eps"].x.array[:] = 1.0
        pr = self.properties
        self.constants = {
            "rho": dolfinx.fem.Constant(msh, float(pr.density)),
            "eta": dolfinx.fem.Constant(msh, float(pr.viscosity)),
            "dt": dolfinx.fem.Constant(msh, 1.0),
            "g": dolfinx.fem.Constant(msh, np.asarray(pr.gravity, dtype=np.float64)),
            "p0": dolfinx.fem.Constant(msh, float(pr.p0)),
            "gamma": dolfinx.fem.Constant(msh, float(pr.surface_tension)),
        }
        subdomains: dict = {}
        if facet_tags is not None:
            msh.topology.create_connectivity(tdim - 1, tdim)
            ext = dolfinx.fem.IntegralType.exterior_facet
            subdomains[ext] = [
                (
                    tag,
                    dolfinx.fem.compute_integration_domains(
                        ext, msh.topology, facet_tags.find(tag)
                    ),
                )
                for tag in ALL_TAGS
            ]
        for domains in subdomains.values():
            domains.sort(key=lambda d: d[0])
        self.W = dolfinx.fem.functionspace(msh, ("Lagrange", 1, (self.gdim + 1,)))
        self.a = self._create_form(self._compiled_a, [self.W, self.W], msh, subdomains)
        self.L = self._create_form(self._compiled_L, [self.W], msh, subdomains)
        schur = None
        if self._compiled_S is not None:
            schur = self._create_form(self._compiled_S, [self.Q, self.Q], msh, subdomains)
        self.system = MixedSystem(self.a, self.L, self.W, self.u, self.p, self.linear_solver, schur)

    # -- once per step ----------------------------------------------------------------------
    def assemble(self, dt: float) -> None:
        """Assemble the block matrix and right-hand side for a step of length ``dt``."""
        if self.msh is None:
            raise RuntimeError("call set_mesh before assemble")
        if not dt > 0.0:
            raise ValueError(f"time step must be positive, got {dt}")
        self.constants["dt"].value = dt
        self.system.assemble()

    def solve_linear(
        self, guess: tuple[dolfinx.fem.Function, dolfinx.fem.Function] | None = None
    ) -> int:
        """Solve the assembled system into ``u`` and ``p``; returns the iteration count.

        If GMRES fails and ``fallback_to_direct`` is set, the step is solved again with MUMPS
        (counted in ``fallbacks``); a failure of the direct solver raises ``SolverError``.
        With ``warm_start`` GMRES starts from ``guess`` = (velocity, pressure) Functions, by
        default (``u_n``, ``p``): the previous velocity and the pressure the Function holds
        (a PFEM step passes u^n + dt du/dt and p^n + dt dp/dt of the particles instead).
        """
        if self.settings.kind != "mumps":
            if self.settings.warm_start:
                u0, p0 = guess if guess is not None else (self.fields["u_n"], self.p)
                self.system.set_initial_guess(u0, p0)
            else:
                self.linear_solver.ksp.setInitialGuessNonzero(False)
        try:
            return self.system.solve()
        except SolverError:
            if not self.settings.fallback_to_direct or self.settings.kind == "mumps":
                raise
        if self._direct is None:
            from dataclasses import replace

            self._direct = BlockLinearSolver(
                self.comm, replace(self.settings, kind="mumps"), self.linear_solver.prefix + "lu_"
            )
        self.fallbacks += 1
        self.system.linear_solver = self._direct
        try:
            self.system.setup_solver()
            return self.system.solve()
        finally:
            self.system.linear_solver = self.linear_solver

    def solve(self, dt: float) -> int:
        """Assemble and solve one step; ``u``, ``p`` hold the result."""
        self.assemble(dt)
        return self.solve_linear()

    def destroy(self) -> None:
        if getattr(self, "system", None) is not None:
            self.system.destroy()
        self.linear_solver.destroy()
        if self._direct is not None:
            self._direct.destroy()
