"""Boundary terms of the VANS weak form: walls (Nitsche), free surface, prescribed traction.

Each function returns the boundary part of ``-int (sigma n) . u_t`` (plus, for walls, the
consistency and penalty terms of Nitsche's method) on the measure it is given, so the caller
chooses the facets by tag: ``ds(WALL)``, ``ds(FREE_SURFACE)``. Section 5 of Leysens et al. (2025)
uses free-slip walls and the free-surface traction t = p0 n - kappa gamma n.
Nothing here assumes two dimensions or axis-aligned walls.
"""

from __future__ import annotations

import ufl

from pfemdem_fenicsx.forms.vans import stress


def _facet_normal(u):
    return ufl.FacetNormal(ufl.domain.extract_unique_domain(u))


def normal_projector(n):
    """n (x) n: constrains the normal component (free slip)."""
    return ufl.outer(n, n)


def tangential_projector(n):
    """I - n (x) n: constrains the tangential components (parallel in/outflow)."""
    return ufl.Identity(ufl.shape(n)[0]) - ufl.outer(n, n)


def nitsche_wall_form(
    u, p, u_t, p_t, *, w, eps, eta, rho, dt, ds, beta=10.0, projector="normal", h=None
):
    """Weak imposition of P (u - w) = 0 on a wall moving at velocity ``w`` (Nitsche's method).

    ``projector`` selects the constrained components: ``"normal"`` (free slip: u.n = w.n and
    zero tangential traction), ``"full"`` (no slip: u = w) or ``"tangential"`` (u.t = w.t with
    the normal traction left natural), or a UFL tensor P. With P applied to the traction the
    form is

        - int (P sigma(u, p) n) . u_t - int (P sigma(u_t, -p_t) n) . (u - w)
        + beta eps (eta / h + rho h / dt) int P (u - w) . u_t

    The adjoint term carries -p_t (the continuity residual has the sign of eq 7), so that the
    pressure couples skew-symmetrically and the wall flux in the continuity equation is w.n.
    The penalty scales with both the viscous (eta/h) and the inertial (rho h/dt) stiffness, so
    walls hold at the large time steps of PFEM where the viscous scale alone is far too weak.
    """
    n = _facet_normal(u)
    if isinstance(projector, str):
        try:
            P = {
                "normal": normal_projector,
                "tangential": tangential_projector,
                "full": lambda n: ufl.Identity(ufl.shape(n)[0]),
            }[projector](n)
        except KeyError:
            raise ValueError(
                f"projector must be 'normal', 'tangential' or 'full', not {projector!r}"
            ) from None
    else:
        P = projector
    if h is None:
        h = ufl.CellDiameter(ufl.domain.extract_unique_domain(u))
    jump = u - w
    penalty = beta * eps * (eta / h + rho * h / dt)
    return (
        -ufl.inner(P * stress(u, p, eps, eta) * n, u_t) * ds
        - ufl.inner(P * stress(u_t, -p_t, eps, eta) * n, jump) * ds
        + penalty * ufl.inner(P * jump, u_t) * ds
    )


def free_surface_form(u, u_t, *, p0, gamma, dt, ds, implicit_tension=True):
    """Free-surface traction sigma n = -p0 n + gamma kappa n, curvature by Laplace-Beltrami.

    The curvature vector is the surface Laplacian of the position, kappa n = Delta_G x, so
    ``-int gamma Delta_G x . u_t = int gamma grad_G x : grad_G u_t`` (the contact-line term at
    the ends of an open surface is dropped). With ``implicit_tension`` the position is taken at
    the end of the step, x + dt u (Baensch's semi-implicit scheme), which adds the stabilising
    ``dt gamma int grad_G u : grad_G u_t`` and lifts the capillary time-step limit.
    A disc of radius R then carries the pressure jump gamma / R.
    """
    domain = ufl.domain.extract_unique_domain(u)
    n = ufl.FacetNormal(domain)
    x = ufl.SpatialCoordinate(domain)
    P = tangential_projector(n)
    position = x + dt * u if implicit_tension else x
    form = p0 * ufl.inner(n, u_t) * ds
    return form + gamma * ufl.inner(ufl.grad(position) * P, ufl.grad(u_t) * P) * ds


def traction_form(u_t, t, ds):
    """A prescribed traction t = sigma n: ``-int t . u_t``."""
    return -ufl.inner(t, u_t) * ds


def wall_friction_form(u, u_t, *, w, k, ds):
    """A slip wall's friction, linear in u: int k ((I - n n^T)(u - w)) . u_t ds, the
    tangential traction -k (u - w)_t on the fluid. With k = rho g n_M^2 |u_t - w_t| / d^(1/3)
    at the last step's velocity (``pfem.friction.manning_coefficient``) it is Manning's
    quadratic friction of an unresolved rough boundary layer, tau = rho g n_M^2 |u| u /
    d^(1/3) (d the local depth, n_M Manning's coefficient)."""
    P = tangential_projector(_facet_normal(u_t))
    return k * ufl.inner(P * (u - w), u_t) * ds
