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

from collections.abc import Callable, Mapping
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

import basix.ufl
import dolfinx
import dolfinx.fem.petsc
import numpy as np
import ufl

from pfemdem_fenicsx import forms
from pfemdem_fenicsx.fluid.linear import BlockLinearSolver, BlockSystem, MixedSystem, SolverError
from pfemdem_fenicsx.fluid.settings import FluidProperties, SolverSettings
from pfemdem_fenicsx.tags import Boundary

__all__ = [
    "BlockLinearSolver",
    "BlockSystem",
    "FluidProperties",
    "FluidSolver",
    "MixedSystem",
    "SolverError",
    "SolverSettings",
    "fluid_residual",
    "split_blocks",
]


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

    ``c`` maps names to UFL objects: u_n, eps, v, w (wall velocity), rho, eta, dt, g, p0,
    gamma, with wall friction k_wall (the slip walls' friction coefficient), and with the
    grain reaction K, v_hat, phi, q and kappa (then ``dx_lumped`` is the
    vertex-quadrature measure); ``explicit_drag`` lags its drag to u_n. An explicit
    fluid-grain force density f of eq (8) may be given too; without it (the solver's case:
    its grains' force is the implicit exchange) f = 0. ``ds`` is a measure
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
        f=c["f"] if "f" in c else ufl.as_vector([0.0] * ufl.shape(u)[0]),
        rho=c["rho"],
        eta=c["eta"],
        dt=c["dt"],
        g=c["g"],
        dx=dx,
        exchange=tuple(c[k] for k in ("K", "v_hat", "phi", "q", "kappa", "phi_c") if k in c)
        if "K" in c
        else None,
        dx_lumped=dx_lumped,
        explicit_drag=explicit_drag,
        ds_outflow=ds(FREE_TAGS + OPEN_TAGS) if dx_lumped is not None else None,
    )
    wall = dict(w=c["w"], eps=c["eps"], eta=c["eta"], rho=c["rho"], dt=c["dt"], beta=beta)
    if "k_wall" in c:
        vol = vol + forms.wall_friction_form(u, u_t, w=c["w"], k=c["k_wall"], ds=ds(SLIP_TAGS))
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


class FluidSolver:
    """One implicit-Euler step of the VANS equations on whatever mesh it is given.

    Build it once per run; call ``set_mesh`` with each new mesh and its facet tags, set the
    Functions (``u_n``, ``eps``, ``v``, ``w``; with the grain exchange ``K``, ``v_hat``,
    ``phi``, ``q``, ``kappa``) and call ``solve(dt)``.

    The Functions ``eps`` (void fraction, 1 by default) and ``v`` (grain velocity) are how
    the coupling hands the grain fields to the fluid, with the exchange fields of
    ``coupling.grain_exchange``; with ``SolverSettings(grain_fields=False)`` (the fluid
    alone) they do not exist and the forms are compiled with eps = 1, v = 0. The explicit
    force density f of eq (8) is compiled as zero: the grains' force is the implicit
    exchange.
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
        if self.settings.wall_friction:
            self._coeff_spaces["k_wall"] = "Q"
        if self.settings.grain_fields:
            self._coeff_spaces.update(eps="Q", v="V")
        extra = {}
        if self.settings.grain_exchange:
            self._coeff_spaces.update(K="Q", v_hat="V", phi="Q", q="V", kappa="Q", phi_c="Q")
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
            c.update(eps=1.0, v=ufl.as_vector([0.0] * self.gdim))
        qd = self.settings.quadrature_degree
        md = {"quadrature_degree": qd} if qd > 0 else {}  # <= 0: UFL's estimate per term
        dx = ufl.Measure("dx", domain=domain, metadata=md)
        ds = ufl.Measure("ds", domain=domain, metadata=md)
        measures = dict(
            dx=dx,
            ds=ds,
            beta=self.settings.nitsche_beta,
            implicit_tension=self.settings.implicit_tension,
            **extra,
        )
        # the residual at an iterate w_k (a Coefficient): it is linear in (u, p) exactly when
        # its Jacobian does not contain w_k
        w_k = ufl.Coefficient(W)
        F_k = self._residual(
            ufl.as_vector([w_k[i] for i in range(self.gdim)]), w_k[self.gdim], u_t, p_t, c,
            **measures,
        )  # fmt: skip
        if F_k.empty():
            raise ValueError("the residual is empty")
        J = ufl.derivative(F_k, w_k, w)
        self.nonlinear = w_k in ufl.algorithms.extract_coefficients(
            ufl.algorithms.expand_derivatives(J)
        )
        self.newton = self.nonlinear or self.settings.newton == "always"
        self.newton_iterations = 0  # the last step's
        if self.newton:
            # Newton on PETSc's SNES: F(w_k) = 0 with the Jacobian dF/dw (set_mesh, solve_linear)
            self._ufl_coeffs["w_k"] = w_k
            self._compiled_a = dolfinx.fem.compile_form(self.comm, J)
            self._compiled_L = dolfinx.fem.compile_form(self.comm, F_k)
            self._snes = PETSc.SNES().create(self.comm)
            self._snes.setOptionsPrefix(self.linear_solver.prefix + "newton_")
            self._snes.setType("newtonls")
            s = self.settings
            self._snes.setTolerances(
                rtol=s.newton_rtol, atol=s.newton_atol, stol=0.0, max_it=s.newton_max_it
            )
            self._snes.setKSP(self.linear_solver.ksp)
        else:
            F = self._residual(u, p, u_t, p_t, c, **measures)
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
            {f"w{i}": self._functions[n]._cpp_object for i, n in enumerate(coeff_names)},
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
        self._functions = dict(self.fields)
        if self.newton:
            self._functions["w_k"] = self.iterate = dolfinx.fem.Function(self.W)
        self.a = self._create_form(self._compiled_a, [self.W, self.W], msh, subdomains)
        self.L = self._create_form(self._compiled_L, [self.W], msh, subdomains)
        schur = None
        if self._compiled_S is not None:
            schur = self._create_form(self._compiled_S, [self.Q, self.Q], msh, subdomains)
        if getattr(self, "system", None) is not None:
            # the last mesh's PETSc matrix and vectors: on several ranks nothing else frees
            # them, and each rank's memory grew by their size at every step
            self.system.destroy()
        self.system = MixedSystem(self.a, self.L, self.W, self.u, self.p, self.linear_solver, schur)
        if self.newton:
            self._snes.reset()  # its work vectors have the last mesh's size
            self._snes.setFunction(self._newton_residual, self.system.b)
            self._snes.setJacobian(self._newton_jacobian, self.system.A)

    # -- once per step ----------------------------------------------------------------------
    def assemble(self, dt: float) -> None:
        """Assemble the block matrix and right-hand side for a step of length ``dt``."""
        if self.msh is None:
            raise RuntimeError("call set_mesh before assemble")
        if not dt > 0.0:
            raise ValueError(f"time step must be positive, got {dt}")
        self.constants["dt"].value = dt
        if not self.newton:  # Newton assembles at each iterate, in solve_linear
            self.system.assemble()

    def _set_iterate(self, x: PETSc.Vec) -> None:
        x.copy(self.iterate.x.petsc_vec)
        self.iterate.x.scatter_forward()

    def _newton_residual(self, snes, x: PETSc.Vec, b: PETSc.Vec) -> None:
        self._set_iterate(x)
        self.system.assemble_vector(b)

    def _newton_jacobian(self, snes, x: PETSc.Vec, A: PETSc.Mat, P: PETSc.Mat) -> None:
        self._set_iterate(x)
        self.system.assemble_matrices()
        self.system.setup_solver()

    def _solve_newton(self, guess) -> int:
        u0, p0 = guess if guess is not None else (self.fields["u_n"], self.p)
        self.system.put(u0, p0)
        self.system.linear_solver.ksp.setInitialGuessNonzero(False)  # it solves for updates
        self._snes.setKSP(self.system.linear_solver.ksp)
        self._snes.solve(None, self.system.x)
        reason = self._snes.getConvergedReason()
        self.newton_iterations = self._snes.getIterationNumber()
        if reason < 0:
            names = {v: k for k, v in vars(PETSc.SNES.ConvergedReason).items() if k.isupper()}
            raise SolverError(
                f"Newton (SNES) failed: {names.get(reason, reason)} after "
                f"{self.newton_iterations} iterations, residual {self._snes.getFunctionNorm():.3e}"
                " (a shorter time step, or a form whose viscosity varies less, helps Newton)"
            )
        self.system.to_functions()
        return self._snes.getLinearSolveIterations()

    def solve_linear(
        self, guess: tuple[dolfinx.fem.Function, dolfinx.fem.Function] | None = None
    ) -> int:
        """Solve the assembled system into ``u`` and ``p``; returns the iteration count.

        If GMRES fails and ``fallback_to_direct`` is set, the step is solved again with MUMPS
        (counted in ``fallbacks``); a failure of the direct solver raises ``SolverError``.
        With ``warm_start`` GMRES starts from ``guess`` = (velocity, pressure) Functions, by
        default (``u_n``, ``p``): the previous velocity and the pressure the Function holds
        (a PFEM step passes u^n + dt du/dt and p^n + dt dp/dt of the particles instead).

        With ``newton`` (a nonlinear residual, or ``SolverSettings.newton = "always"``) this is
        PETSc's SNES (Newton with a backtracking line search) from ``guess``, on the same
        linear solver; ``newton_iterations`` holds its count and the return value the linear
        iterations summed over them. Newton assembles at every iterate, here, not in
        ``assemble``.
        """
        if self.newton:
            return self._with_fallback(lambda: self._solve_newton(guess))
        if self.settings.kind != "mumps":
            if self.settings.warm_start:
                u0, p0 = guess if guess is not None else (self.fields["u_n"], self.p)
                self.system.set_initial_guess(u0, p0)
            else:
                self.linear_solver.ksp.setInitialGuessNonzero(False)
        return self._with_fallback(self.system.solve)

    def _with_fallback(self, solve: Callable[[], int]) -> int:
        try:
            return solve()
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
            if not self.newton:
                self.system.setup_solver()
            return solve()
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
        if self.newton:
            self._snes.destroy()
        if self._direct is not None:
            self._direct.destroy()
