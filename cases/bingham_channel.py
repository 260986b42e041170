"""A Bingham fluid for cases/bingham_channel.toml: the built-in residual with the viscosity
of the unknown velocity (not lagged), so that the solver takes each step by Newton."""

from pfemdem_fenicsx.fluid import fluid_residual
from pfemdem_fenicsx.forms import bingham_viscosity

ETA_P = 1.0  # plastic viscosity, Pa s
TAU_Y = 1.0  # yield stress, Pa
DELTA = 1e-3  # regularisation shear rate, 1/s


def residual(u, p, u_t, p_t, c, **measures):
    eta = bingham_viscosity(u, ETA_P, TAU_Y, DELTA)
    return fluid_residual(u, p, u_t, p_t, dict(c, eta=eta), **measures)
