"""Block (velocity, pressure) linear systems and their PETSc solvers.

``BlockLinearSolver`` is MUMPS or right-preconditioned GMRES with a Schur fieldsplit (ILU on
the velocity, GAMG on the "selfp" approximation of the Schur complement), under a PETSc
options prefix of its own. ``MixedSystem`` assembles one interleaved form on P1^(gdim + 1)
(what ``fluid.FluidSolver`` uses); ``BlockSystem`` takes 2x2 block forms a user writes by
hand. Nothing here knows the physics: the forms come from ``fluid``.
"""

from __future__ import annotations

import itertools
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

import dolfinx
import dolfinx.fem.petsc
import numpy as np

from pfemdem_fenicsx.fluid.settings import SolverSettings

_counter = itertools.count()


class SolverError(RuntimeError):
    """The linear solve failed (divergence, breakdown, non-finite solution)."""


def repeatable_vector_kernels() -> None:
    """Make PETSc's ``VecMDot`` (GMRES's Gram-Schmidt) sum in one order whatever the heap.

    PETSc >= 3.21 forms ``VecMDot`` with one BLAS gemv when the Krylov vectors happen to sit
    next to one another in memory (``-vec_mdot_use_gemv``, on by default) and with its own
    loops otherwise; the two sum in different orders, and which one runs depends on where
    malloc put the vectors, which changes from process to process. Identical systems then gave
    solutions differing in the last bits in some runs, which remeshing amplifies into different
    runs (docs/solvers.md, "Repeatability"). The option is read when a vector is created, so
    it is set here, before the solver's vectors exist, unless the user has set it.
    """
    opts = PETSc.Options()
    for name in ("vec_mdot_use_gemv", "vec_maxpy_use_gemv"):
        if not opts.hasName(name):
            opts[name] = 0
            # read once, so that a run that stops before its first vector exists does not
            # end with PETSc's "options you set that were not used" warning
            opts.getBool(name)


class BlockLinearSolver:
    """PETSc solver for the 2x2 (velocity, pressure) block system, with a unique options prefix.

    ``kind="mumps"``: LU with MUMPS. ``kind="gmres-fieldsplit"``: right-preconditioned GMRES with
    a Schur-complement fieldsplit (block-Jacobi/ILU on velocity, GAMG on the pressure Schur
    complement approximation "selfp").
    """

    def __init__(self, comm: MPI.Comm, settings: SolverSettings, prefix: str | None = None):
        repeatable_vector_kernels()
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
        self.assemble_matrices()
        self.assemble_vector(self.b)

    def assemble_matrices(self) -> None:
        """A (and the Schur matrix, if any) from the bilinear forms."""
        _assemble_shared(self._csr, self.A, self.a)
        if self.S is not None:
            _assemble_shared(self._schur_csr, self.S, self.schur)

    def assemble_vector(self, b: PETSc.Vec) -> None:
        """``b`` from the linear form."""
        with b.localForm() as bl:
            bl.set(0.0)
        dolfinx.fem.petsc.assemble_vector(b, self.L)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)

    def setup_solver(self) -> None:
        self.linear_solver.set_operator(self.A, self.fields, self.S)

    def set_initial_guess(self, u0: dolfinx.fem.Function, p0: dolfinx.fem.Function) -> None:
        """Start the next iterative solve from (u0, p0) instead of zero."""
        self.put(u0, p0)
        self.linear_solver.ksp.setInitialGuessNonzero(True)

    def put(self, u0: dolfinx.fem.Function, p0: dolfinx.fem.Function) -> None:
        """Write (u0, p0) into the solution vector x."""
        with self.x.localForm() as xl:
            w = xl.array_w.reshape(-1, self.gdim + 1)
            w[:, : self.gdim] = u0.x.array.reshape(-1, self.gdim)
            w[:, self.gdim] = p0.x.array

    def solve(self) -> int:
        its = self.linear_solver.solve(self.b, self.x)
        self.to_functions()
        return its

    def to_functions(self) -> None:
        """Copy the solution vector x into ``u`` and ``p``; a non-finite one raises."""
        self.x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        with self.x.localForm() as xl:
            w = xl.array_r.reshape(-1, self.gdim + 1)
            self.u.x.array[:] = w[:, : self.gdim].ravel()
            self.p.x.array[:] = w[:, self.gdim]
        _check_finite(self.u, self.p)

    def destroy(self) -> None:
        for obj in (self.A, self.S, self.b, self.x):
            if obj is not None:
                obj.destroy()
