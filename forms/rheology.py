"""Viscosities of non-Newtonian fluids for the VANS forms: UFL expressions of a velocity.

Given the velocity of the last step, ``u_n``, a viscosity is lagged and the form stays linear
in u (a steady flow is its exact solution; the time steps are the fixed-point iteration that
reaches it). Given the unknown ``u`` itself, the form is nonlinear, and the fluid solver
solves each step by Newton (PETSc's SNES), with the Jacobian UFL derives.

A residual with one of them replaces ``c["eta"]`` (docs/forms.md, "Using your own form").
"""

from __future__ import annotations

import ufl

from pfemdem_fenicsx.forms.vans import strain_rate


def shear_rate(u):
    """The scalar shear rate sqrt(2 D(u):D(u)) (|du/dy| in a simple shear flow)."""
    D = strain_rate(u)
    return ufl.sqrt(2.0 * ufl.inner(D, D))


def power_law_viscosity(u_n, K, n, delta):
    """eta = K (gamma_dot^2 + delta^2)^((n - 1) / 2) at the velocity ``u_n``: the power law
    of consistency K (Pa s^n) and index n (n < 1 shear-thinning), regularised below the shear
    rate ``delta`` (1/s), where a shear-thinning law's viscosity would grow without bound."""
    D = strain_rate(u_n)
    return K * (2.0 * ufl.inner(D, D) + delta**2) ** ((n - 1.0) / 2.0)


def herschel_bulkley_viscosity(u, K, n, tau_y, delta):
    """eta = K s^(n - 1) + tau_y / s with s = sqrt(gamma_dot^2 + delta^2): the
    Herschel-Bulkley fluid of yield stress ``tau_y`` (Pa), consistency K (Pa s^n) and index n,
    regularised as Bercovier and Engelman (1980) do, with ``delta`` (1/s) the shear rate
    below which the unyielded material flows as a fluid of viscosity about tau_y / delta.
    n = 1 is the Bingham fluid of plastic viscosity K. The regularised stress differs from
    the ideal one by at most tau_y delta / gamma_dot where the material yields."""
    D = strain_rate(u)
    s2 = 2.0 * ufl.inner(D, D) + delta**2
    return K * s2 ** ((n - 1.0) / 2.0) + tau_y / ufl.sqrt(s2)


def bingham_viscosity(u, eta_p, tau_y, delta):
    """The regularised Bingham fluid of plastic viscosity ``eta_p`` (Pa s) and yield stress
    ``tau_y`` (Pa): ``herschel_bulkley_viscosity`` with n = 1."""
    return herschel_bulkley_viscosity(u, eta_p, 1.0, tau_y, delta)
