"""Viscosities of non-Newtonian fluids for the VANS forms, lagged to the velocity of the last
step so that the form stays linear in u: a steady flow is their exact solution, and the time
step is the fixed-point iteration that reaches it.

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
