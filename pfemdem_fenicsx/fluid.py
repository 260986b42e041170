"""The VANS fluid solver: forms compiled once per run, re-instantiated on every new mesh.

``FluidSolver`` writes the weak form of ``pfemdem_fenicsx.forms`` on an abstract ``ufl.Mesh``,
compiles its four blocks once with ``dolfinx.fem.compile_form`` and, for each mesh handed to
``set_mesh`` (a PFEM run hands it a new one every step), creates the spaces, the Functions and
the forms from the compiled ones (no JIT, no UFL traversal: ``FluidSolver._create_form``), the
block matrix and the Krylov solver.

The unknowns are P1 velocity and P1 pressure in two separate spaces; the matrix is a PETSc
"mpi" block matrix whose local rows are [velocity owned, pressure owned], so that both a direct
solver (MUMPS) and GMRES with a Schur fieldsplit preconditioner (ILU on the velocity, GAMG on
the "selfp" Schur-complement approximation) work on it.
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
    quadrature_degree: int = 3
    grain_exchange: bool = False  # grain reaction: fields K, v_hat and phi (coupling)
    explicit_drag: bool = False  # the exchange's drag at u_n (lagged) instead of u
    petsc_options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if self.kind not in SOLVER_KINDS:
            raise ValueError(f"solver kind must be one of {SOLVER_KINDS}, not {self.kind!r}")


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
                "pc_fieldsplit_schur_precondition": "selfp",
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

    def set_operator(self, A: PETSc.Mat, n_u_owned: int, n_p_owned: int) -> None:
        """Give the assembled block matrix; local sizes of the velocity and pressure rows.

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
            r0 = A.getOwnershipRange()[0]
            is_u = PETSc.IS().createStride(n_u_owned, first=r0, step=1, comm=self.comm)
            is_p = PETSc.IS().createStride(n_p_owned, first=r0 + n_u_owned, step=1, comm=self.comm)
            pc.setFieldSplitIS(("u", is_u), ("p", is_p))
        # Options live in the global database only while this solver and its sub-solvers read
        # them, so that solvers of other prefixes and later meshes see a clean database.
        opts = PETSc.Options()
        for k, v in self.options.items():
            opts[f"{self.prefix}{k}"] = v
        self.ksp.setFromOptions()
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


def node_graph(cells: np.ndarray, n: int):
    """Sorted CSR (indptr, indices) of the node-to-node graph of a mesh: i and j are
    adjacent when a cell holds both (every node is its own neighbour)."""
    from scipy import sparse

    nv = cells.shape[1]
    rows = np.repeat(cells, nv, axis=1).ravel()
    cols = np.tile(cells, (1, nv)).ravel()
    G = sparse.csr_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n, n))
    G.sum_duplicates()
    G.sort_indices()
    return G.indptr, G.indices


def block_sparsity(indptr: np.ndarray, indices: np.ndarray, bs: int):
    """CSR (indptr, indices) of the (velocity, pressure) block matrix of P1^bs / P1 on one
    rank, from the node graph: rows and columns [u of node 0 (bs), ..., u of node n - 1,
    p of node 0, ..., p of node n - 1], the layout of dolfinx's "mpi" block matrix there.
    Each row of node i holds, in ascending order, the bs velocity columns of every
    neighbour j, then the pressure column of every neighbour."""
    n = len(indptr) - 1
    deg = np.diff(indptr)
    length = (bs + 1) * deg  # columns of each of node i's rows
    base = np.concatenate([[0], np.cumsum(length)])
    node = np.repeat(np.arange(n), deg)  # the node of each graph entry
    k = np.arange(len(indices)) - indptr[:-1][node]  # its rank among the node's neighbours
    cols = np.empty(base[-1], dtype=PETSc.IntType)  # node i's column list at base[i]
    for c in range(bs):
        cols[base[node] + bs * k + c] = bs * indices + c
    cols[base[node] + bs * deg[node] + k] = bs * n + indices
    # velocity rows repeat their node's list bs times, then one pressure row per node: entry e
    # of velocity row r (of node i) is cols[base[i] + e - u_ptr[r]]
    u_len = np.repeat(length, bs)
    u_ptr = np.concatenate([[0], np.cumsum(u_len)])
    n_u = int(u_ptr[-1])
    shift = np.repeat((u_ptr[:-1] - np.repeat(base[:-1], bs)).astype(PETSc.IntType), u_len)
    out = np.empty(n_u + len(cols), dtype=PETSc.IntType)
    np.subtract(np.arange(n_u, dtype=PETSc.IntType), shift, out=shift)
    np.take(cols, shift, out=out[:n_u])
    out[n_u:] = cols
    ptr = np.concatenate([u_ptr, n_u + base[1:]]).astype(PETSc.IntType)
    return ptr, out


def create_block_matrix(a, V: dolfinx.fem.FunctionSpace, Q: dolfinx.fem.FunctionSpace):
    """The PETSc matrix of the (velocity, pressure) block forms ``a`` on the spaces V (P1^bs)
    and Q (P1): on one rank, with all four
    blocks present and both spaces on the same nodes, its sparsity comes straight from the
    cells (``node_graph``, ``block_sparsity``): 60 ms at 5e4 nodes against dolfinx's
    0.14-0.22 s, for the same matrix. Otherwise dolfinx's ``create_matrix``."""
    comm = V.mesh.comm
    same_nodes = (
        comm.size == 1
        and all(f is not None for row in a for f in row)
        and Q.dofmap.index_map_bs == 1
        and np.array_equal(V.dofmap.list, Q.dofmap.list)
    )
    if not same_nodes:
        return dolfinx.fem.petsc.create_matrix(a, kind="mpi")
    n = V.dofmap.index_map.size_local
    bs = V.dofmap.index_map_bs
    ptr, idx = block_sparsity(*node_graph(V.dofmap.list, n), bs)
    size = (bs + 1) * n
    A = PETSc.Mat().createAIJ((size, size), csr=(ptr, idx), comm=comm)
    lg = PETSc.LGMap().create(np.arange(size, dtype=PETSc.IntType), comm=comm)
    A.setLGMap(lg, lg)
    return A


class BlockSystem:
    """Matrix, vector and solve for 2x2 block forms ``a`` (bilinear) and ``L`` (linear).

    Any (velocity, pressure) block forms work, from ``create_form`` or ``dolfinx.fem.form``;
    the solution goes into the Functions ``u`` and ``p``.
    """

    def __init__(self, a, L, u, p, linear_solver: BlockLinearSolver):
        self.a, self.L, self.u, self.p = a, L, u, p
        self.linear_solver = linear_solver
        self.A = create_block_matrix(a, u.function_space, p.function_space)
        spaces = [u.function_space, p.function_space]
        self.b = dolfinx.fem.petsc.create_vector(spaces, kind="mpi")
        self.x = dolfinx.fem.petsc.create_vector(spaces, kind="mpi")  # ghosted, for assign
        V, Q = u.function_space, p.function_space
        self.n_u_owned = V.dofmap.index_map.size_local * V.dofmap.index_map_bs
        self.n_p_owned = Q.dofmap.index_map.size_local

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
        self.linear_solver.set_operator(self.A, self.n_u_owned, self.n_p_owned)

    def solve(self) -> int:
        its = self.linear_solver.solve(self.b, self.x)
        dolfinx.fem.petsc.assign(self.x, [self.u, self.p])
        self.u.x.scatter_forward()
        self.p.x.scatter_forward()
        if not (np.isfinite(self.u.x.array).all() and np.isfinite(self.p.x.array).all()):
            raise SolverError("fluid solve produced non-finite velocity or pressure")
        return its

    def destroy(self) -> None:
        for obj in (self.A, self.b, self.x):
            obj.destroy()


class FluidSolver:
    """One implicit-Euler step of the VANS equations on whatever mesh it is given.

    Build it once per run; call ``set_mesh`` with each new mesh and its facet tags, set the
    Functions (``u_n``, ``eps``, ``v``, ``f``, ``w``) and call ``solve(dt)``.

    The Functions ``eps`` (void fraction, 1 by default), ``v`` (grain velocity) and ``f``
    (fluid-grain force density) are how the coupling hands the grain fields to the fluid.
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
        W = ufl.MixedFunctionSpace(V, Q)
        u, p = ufl.TrialFunctions(W)
        u_t, p_t = ufl.TestFunctions(W)
        self._coeff_spaces = {"u_n": "V", "eps": "Q", "v": "V", "f": "V", "w": "V"}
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
        a, L = split_blocks(F)
        if any(blk is None for row in a for blk in row) or any(blk is None for blk in L):
            raise ValueError("the residual must give all four bilinear and both linear blocks")
        self._compiled_a = [[dolfinx.fem.compile_form(self.comm, blk) for blk in row] for row in a]
        self._compiled_L = [dolfinx.fem.compile_form(self.comm, blk) for blk in L]
        self._slots = {
            id(cf): _form_slots(cf, self._ufl_coeffs, self._ufl_consts)
            for cf in [*(cf for row in self._compiled_a for cf in row), *self._compiled_L]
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
        self.fields = {
            name: dolfinx.fem.Function(spaces[sp], name=name)
            for name, sp in self._coeff_spaces.items()
        }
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
        VQ = [self.V, self.Q]
        self.a = [
            [self._create_form(cf, [VQ[i], VQ[j]], msh, subdomains) for j, cf in enumerate(row)]
            for i, row in enumerate(self._compiled_a)
        ]
        self.L = [
            self._create_form(cf, [VQ[i]], msh, subdomains) for i, cf in enumerate(self._compiled_L)
        ]
        self.system = BlockSystem(self.a, self.L, self.u, self.p, self.linear_solver)

    # -- once per step ----------------------------------------------------------------------
    def assemble(self, dt: float) -> None:
        """Assemble the block matrix and right-hand side for a step of length ``dt``."""
        if self.msh is None:
            raise RuntimeError("call set_mesh before assemble")
        if not dt > 0.0:
            raise ValueError(f"time step must be positive, got {dt}")
        self.constants["dt"].value = dt
        self.system.assemble()

    def solve_linear(self) -> int:
        """Solve the assembled system into ``u`` and ``p``; returns the iteration count.

        If GMRES fails and ``fallback_to_direct`` is set, the step is solved again with MUMPS
        (counted in ``fallbacks``); a failure of the direct solver raises ``SolverError``.
        """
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
