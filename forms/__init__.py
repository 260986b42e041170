"""UFL weak forms of pfemdem-fenicsx (installed as ``pfemdem_fenicsx.forms``).

Plain functions of UFL objects that return UFL expressions or forms. They import nothing from
dolfinx, so a user can read them, test them on an abstract ``ufl.Mesh`` and replace them.
See ``docs/forms.md`` for the equations they implement.
"""

from pfemdem_fenicsx.forms.boundaries import (
    free_surface_form,
    nitsche_wall_form,
    normal_projector,
    tangential_projector,
    traction_form,
    wall_friction_form,
)
from pfemdem_fenicsx.forms.rheology import (
    bingham_viscosity,
    herschel_bulkley_viscosity,
    power_law_viscosity,
    shear_rate,
)
from pfemdem_fenicsx.forms.vans import (
    continuity_form,
    grain_exchange_form,
    grain_exchange_residual,
    momentum_form,
    momentum_strong_residual,
    pspg_parameter,
    pspg_parameter_with_drag,
    strain_rate,
    stress,
    vans_form,
)

__all__ = [
    "bingham_viscosity",
    "continuity_form",
    "free_surface_form",
    "grain_exchange_form",
    "grain_exchange_residual",
    "herschel_bulkley_viscosity",
    "momentum_form",
    "momentum_strong_residual",
    "nitsche_wall_form",
    "normal_projector",
    "power_law_viscosity",
    "pspg_parameter",
    "pspg_parameter_with_drag",
    "shear_rate",
    "strain_rate",
    "stress",
    "tangential_projector",
    "traction_form",
    "vans_form",
    "wall_friction_form",
]
