"""Volume-averaged Navier-Stokes (VANS) weak form with P1/P1 PSPG stabilisation.

Leysens et al. (2025), section 3.1: equations (2)-(4) in the strong form, (7)-(9) discretised.
Everything here is a plain function of UFL objects and returns UFL expressions or forms, so the
same code runs on an abstract ``ufl.Mesh`` (compiled once per run) and on a dolfinx mesh.

Sign convention. With test functions (u_t, p_t) the residual is ``F = F_momentum + F_continuity``:

    F_momentum   = int eps rho (u - u_n)/dt . u_t + int eps eta (grad u + grad u^T) : grad u_t
                   - int p div u_t - int eps rho g . u_t - int (1 - eps) f . u_t
                   - int_boundary (sigma n) . u_t                     (see ``boundaries``)
    F_continuity = int div(eps u + (1 - eps) v) p_t + sum_K xi_K int_K R(u, p) . grad p_t

where R is the momentum residual of eq (8) without the viscous term (zero for P1). This is the
sign of eq (7) in the paper; it makes the pressure-pressure block ``(xi / rho) * Laplacian``
positive definite, which is what the algebraic multigrid on the pressure split expects.

The factor 1/rho. Eq (9) gives xi in seconds, and R is a force density, so xi R in eq (7) as
printed has units of rho times a velocity where the continuity residual needs a velocity. We
divide by rho, as in the PSPG of Tezduyar (1992) that the paper cites as [21]: the term is
``(xi / rho) R . grad p_t``. Without it the stabilisation of water would be 1000 times too
strong, and the discrete divergence (hence the PFEM volume error) 1000 times too large.

Time integration is implicit Euler; there is no advection term because the mesh moves with the
fluid (eq 1). Nothing in this module is specific to two dimensions.
"""

from __future__ import annotations

import ufl


def pspg_parameter(rho, eta, dt, h):
    """PSPG parameter xi of eq (9): [(2/dt)^2 + (4 eta / (rho h^2))^2]^(-1/2)."""
    return ((2.0 / dt) ** 2 + (4.0 * eta / (rho * h**2)) ** 2) ** (-0.5)


def strain_rate(u):
    """Symmetric velocity gradient (grad u + grad u^T) / 2."""
    return ufl.sym(ufl.grad(u))


def stress(u, p, eps, eta):
    """Cauchy stress of eq (4): sigma = -p I + eps eta (grad u + grad u^T)."""
    dim = ufl.shape(u)[0]
    return -p * ufl.Identity(dim) + 2.0 * eps * eta * strain_rate(u)


def momentum_strong_residual(u, p, u_n, eps, f, rho, dt, g):
    """R(u, p) of eq (8): eps rho du/dt + grad p - eps rho g - (1 - eps) f.

    The viscous term is left out: its divergence vanishes on P1 elements (paper, after eq 9).
    """
    return eps * rho * (u - u_n) / dt + ufl.grad(p) - eps * rho * g - (1.0 - eps) * f


def momentum_form(u, p, u_t, *, u_n, eps, f, rho, eta, dt, g, dx):
    """Volume terms of the momentum residual, eq (8) integrated by parts.

    The boundary term -int (sigma n) . u_t is left to the boundary forms in ``boundaries``: on
    a boundary with none of them it is zero traction (a free surface at zero pressure).
    """
    return (
        eps * rho / dt * ufl.inner(u - u_n, u_t) * dx
        + ufl.inner(2.0 * eps * eta * strain_rate(u), ufl.grad(u_t)) * dx
        - p * ufl.div(u_t) * dx
        - ufl.inner(eps * rho * g + (1.0 - eps) * f, u_t) * dx
    )


def grain_exchange_residual(u, p, eps, K, v_hat, phi=None):
    """Strong form of the grains' reaction on the fluid, implicit in u and p: the drag
    K (u - v_hat) and minus the pressure-gradient force the grains feel, -phi grad p with
    phi = 1 - eps by default (eqs 14-15 and 18, with the semi-implicit grain velocity of
    eqs 20-21 folded into K, v_hat and phi; see ``grain_exchange_form``)."""
    phi = 1.0 - eps if phi is None else phi
    return K * (u - v_hat) - phi * ufl.grad(p)


def grain_exchange_form(u, p, u_t, *, eps, K, v_hat, dx, dx_lumped, phi=None):
    """The grains' reaction on the fluid in the momentum residual, -int (1 - eps) f . u_t of
    eq (8) with the force of eq (18) written implicitly:

        int_lumped K (u - v_hat) . u_t  -  int phi grad p . u_t

    (pass u = u_n for an explicit drag).

    phi is the solid fraction 1 - eps for fixed grains; for moving ones the semi-implicit
    prediction scales each grain's share by m/dt / (m/dt + beta).

    K (a drag coefficient per unit area) and v_hat (the grains' velocity without fluid
    forces) are nodal fields built by the coupling so that, with the vertex (lumped)
    quadrature ``dx_lumped``, the momentum the fluid loses is exactly the drag the grains
    gain, and that K stays bounded by the grains' m / dt however strong the drag is (the
    semi-implicit scheme of section 4.6).
    """
    phi = 1.0 - eps if phi is None else phi
    return ufl.inner(K * (u - v_hat), u_t) * dx_lumped - ufl.inner(phi * ufl.grad(p), u_t) * dx


def pspg_parameter_with_drag(rho, eta, dt, h, eps, K):
    """PSPG factor tau (in place of xi / rho) when the momentum equation carries a drag
    reaction K u: eps [(2 eps rho / dt)^2 + (4 eps eta / h^2)^2 + (2 K)^2]^(-1/2).

    It is xi / rho of eq (9) where K = 0 and eps = 1. The extension is ours: in a packed bed
    the reaction dominates (K ~ 1e6 kg/m^3/s against eps rho / dt ~ 1e5), and with xi / rho
    the term tau K u . grad p_t outweighs the Galerkin flux -eps u . grad p_t, reversing the
    sign of the discrete mass flux: the pressure then oscillates and grows threefold every
    two steps (measured on the dam break with grains). With this tau the stabilisation's
    share of the flux stays below eps / 2, as it is for the inertia of pure water."""
    return eps * ((2.0 * eps * rho / dt) ** 2 + (4.0 * eps * eta / h**2) ** 2 + (2.0 * K) ** 2) ** (
        -0.5
    )


def continuity_form(
    u,
    p,
    p_t,
    *,
    u_n,
    eps,
    v,
    f,
    rho,
    eta,
    dt,
    g,
    dx,
    h=None,
    extra_residual=None,
    K=None,
    grain_flux=None,
    ds_outflow=None,
):
    """Continuity residual with PSPG, eq (7): div(eps u + (1 - eps) v) + (xi / rho) R . grad p_t.

    ``h`` is the element size in eq (9); ``ufl.CellDiameter`` by default. ``extra_residual``
    is added to R (the grains' reaction, when it is implicit), so that PSPG stays consistent;
    with the drag coefficient ``K`` of that reaction the factor xi / rho becomes
    ``pspg_parameter_with_drag``.

    ``grain_flux = (phi, q, kappa)`` makes the grains' flux implicit, as section 4.6 asks:
    (1 - eps) v* with the prediction v* = c v_hat + (1 - c) u - c (dt V / m) grad p of eq (21)
    projected node by node is (1 - eps - phi) u + q - kappa grad p, where phi, q and kappa
    are the projections of c, c v_hat and c dt V / m. The flux becomes
    (1 - phi) u + q - kappa grad p; its grain part G = q - kappa grad p is integrated by parts
    and its boundary term kept only on ``ds_outflow`` (the free surface), so that the grains'
    predicted flux through walls vanishes weakly. (Integrating only the pressure part left
    q . n on the floor: a bed at rest lost four fifths of its buoyancy, the predicted v_hat
    of a resting grain pointing into the floor. Dropping the term on the free surface too
    made the mesh grow wherever grains ride the surface: +24% in 0.28 s of the dam break.)
    With lagged grain velocities (the ``v`` of eq 17) the flux fed back into the pressure
    and a packed bed went unstable within a few steps (the loop gain is about
    c beta dt / (eps m), 8 there).
    """
    if h is None:
        h = ufl.CellDiameter(ufl.domain.extract_unique_domain(u))
    if K is None:
        tau = pspg_parameter(rho, eta, dt, h) / rho
    else:
        tau = pspg_parameter_with_drag(rho, eta, dt, h, eps, K)
    residual = momentum_strong_residual(u, p, u_n, eps, f, rho, dt, g)
    if extra_residual is not None:
        residual = residual + extra_residual
    stab = tau * ufl.inner(residual, ufl.grad(p_t)) * dx
    if grain_flux is None:
        return ufl.div(eps * u + (1.0 - eps) * v) * p_t * dx + stab
    phi, q, kappa = grain_flux
    G = q - kappa * ufl.grad(p)  # the grains' predicted flux (1 - eps) v*, less its u part
    F = ufl.div((1.0 - phi) * u) * p_t * dx - ufl.inner(G, ufl.grad(p_t)) * dx + stab
    if ds_outflow is not None:
        n = ufl.FacetNormal(ufl.domain.extract_unique_domain(u))
        F = F + ufl.inner(G, n) * p_t * ds_outflow
    return F


def vans_form(
    u,
    p,
    u_t,
    p_t,
    *,
    u_n,
    eps,
    v,
    f,
    rho,
    eta,
    dt,
    g,
    dx,
    h=None,
    exchange=None,
    dx_lumped=None,
    explicit_drag=False,
    ds_outflow=None,
):
    """The whole volume residual F_momentum + F_continuity (eqs 7-8) for one implicit-Euler step.

    Args:
        u, p: velocity and pressure (trial functions for the linear step, or Functions).
        u_t, p_t: their test functions.
        u_n: velocity at the previous step.
        eps: void fraction (1 for pure fluid), v: grain velocity, f: fluid-grain force density,
            as projected by the coupling (eqs 16-18).
        rho, eta: density and dynamic viscosity; dt: time step; g: gravity (a vector).
        dx: the volume measure (its metadata sets the quadrature).
        h: element size for the PSPG parameter (default ``ufl.CellDiameter``).
        exchange: None, or (K, v_hat) or (K, v_hat, phi) for the implicit grain reaction of
            ``grain_exchange_form`` (then ``dx_lumped`` is the vertex-quadrature measure), or
            (K, v_hat, phi, q, kappa) to make the grains' continuity flux implicit too (see
            ``continuity_form``), or (K, v_hat, phi, q, kappa, phi_c) with the flux's own
            share phi_c in (1 - phi_c) u (phi is then the momentum's pressure share only).
        explicit_drag: the drag of the exchange at u_n instead of u (the lagged force that
            section 4.6 replaces; kept to show where it fails).
        ds_outflow: boundary (free surface) through which grains may flow with the fluid,
            with the implicit grain flux. With the grains' pressure share phi, the traction
            that the term -p div u_t leaves on it (the free-surface condition, p n) is put on
            the fluid's share only, -(1 - phi) p n: the fluid feels (1 - phi) grad p inside,
            and a free-surface node covered by a grain, with no inertia left (eps ~ 0), would
            otherwise take the whole pressure traction against the drag alone. It vanishes
            where p = 0 on the surface; without it the dam break with grains at h_min = r / 1.8
            blew up (docs/coupling.md).
    """
    kw = dict(u_n=u_n, eps=eps, f=f, rho=rho, dt=dt, g=g, dx=dx)
    extra = K = grain_flux = None
    F = momentum_form(u, p, u_t, eta=eta, **kw)
    if exchange is not None:
        K, v_hat, *rest = exchange
        phi = rest[0] if rest else None
        if len(rest) >= 3:
            # the flux's share (a sixth field) may come from other pieces than the
            # momentum's pressure share (a drag kernel wider than the grain)
            grain_flux = (rest[3] if len(rest) == 4 else rest[0], rest[1], rest[2])
        u_drag = u_n if explicit_drag else u
        F = F + grain_exchange_form(
            u_drag, p, u_t, eps=eps, K=K, v_hat=v_hat, dx=dx, dx_lumped=dx_lumped, phi=phi
        )
        extra = grain_exchange_residual(u_drag, p, eps, K, v_hat, phi)
        if ds_outflow is not None and phi is not None:
            # the free-surface traction acts on the fluid's share: -(1 - phi) p n, not -p n
            n = ufl.FacetNormal(ufl.domain.extract_unique_domain(u))
            F = F + phi * p * ufl.inner(u_t, n) * ds_outflow
    return F + continuity_form(
        u,
        p,
        p_t,
        v=v,
        eta=eta,
        h=h,
        extra_residual=extra,
        K=K,
        grain_flux=grain_flux,
        ds_outflow=ds_outflow,
        **kw,
    )
