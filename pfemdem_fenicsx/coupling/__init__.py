"""The exchange between the grains and the fluid (sections 3.3, 4.5 and 4.6): the drag and
voidage laws, the closure of the grains' fluid force on the mesh, the disc-triangle overlaps
and projections, and the forces on both sides."""

from pfemdem_fenicsx.coupling.closure import BUMP_SUPPORT, DRAG_SCHEMES, KERNELS, PAPER, Closure
from pfemdem_fenicsx.coupling.exchange import (
    Exchange,
    fluid_force_on_grains,
    force_on_fluid,
    grain_exchange,
    step_grains_in_fluid,
    surface_loads,
)
from pfemdem_fenicsx.coupling.laws import (
    DRAG_LAWS,
    drag_factor,
    drag_gamma,
    grain_void_fraction,
    self_mobility,
    voidage_disc_overlaps,
)

__all__ = [
    "BUMP_SUPPORT",
    "DRAG_LAWS",
    "DRAG_SCHEMES",
    "KERNELS",
    "PAPER",
    "Closure",
    "Exchange",
    "drag_factor",
    "drag_gamma",
    "fluid_force_on_grains",
    "force_on_fluid",
    "grain_exchange",
    "grain_void_fraction",
    "self_mobility",
    "step_grains_in_fluid",
    "surface_loads",
    "voidage_disc_overlaps",
]
