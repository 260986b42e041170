"""How the grains' fluid force is closed on the mesh: the ``[coupling]`` section of a case."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pfemdem_fenicsx.coupling.laws import DRAG_LAWS
from pfemdem_fenicsx.params import field_problems, in_range, one_of, spec

KERNELS = ("bump", "top-hat")
DRAG_SCHEMES = ("semi-implicit", "explicit")
BUMP_SUPPORT = np.sqrt(2.0)  # the bump's support over the top-hat radius of equal moment
#: what ``closure = "paper"`` fixes: the grain's own pieces, the disc's voidage, no correction
PAPER_CHOICES = {"kernel_radius": 1.0, "drag_eps": "disc", "self_induced": False}


def _open_unit(x) -> str | None:
    return None if 0.0 < x < 1.0 else f"must be in (0, 1), got {x}"


@dataclass(frozen=True)
class Closure:
    """How the grains' fluid force is closed on the mesh (docs/coupling.md), and the scheme of
    the exchange. Each field's meaning is its ``doc`` (``pfemdem keys``); in short:

    - a grain's drag is spread over a kernel of ``kernel_radius`` radii (``kernel``: the bump
      at the cell centroids or the exact top-hat pieces), scaled to its immersed area; its
      flux in the continuity equation stays on its own pieces; 1 is the paper's projection
      (eqs 16-18);
    - the drag's void fraction is that of the grain's surroundings or of the disc it is part
      of (``drag_eps``, over discs of ``eps_scale`` radii);
    - ``self_induced`` takes the grain's own disturbance M F out of the velocity its drag
      sees, F = beta (u_sampled - v) / (1 - beta M); beta M at ``max_beta_m`` stops the run;
    - ``closure = "paper"`` is the paper's choice of those three (``PAPER_CHOICES``).

    The fields' checks are those of the case file, applied here once (``field_problems``).
    """

    kernel_radius: float = spec(
        8.0,
        in_range(1.0, 50.0),
        "the width of the kernel each grain is spread over, in grain radii: the top-hat's "
        "radius, or the top-hat radius with the bump's second moment (its support is sqrt 2 "
        "times that); 1: the grain's own pieces (the paper's projection)",
    )
    drag_eps: str = spec(
        "surroundings",
        one_of("surroundings", "disc"),
        "the drag's void fraction, of the grain's surroundings (a lone grain sees 1) or of the "
        "disc it is part of (1 - 1/eps_scale^2)",
    )
    eps_scale: float = spec(
        4.0,
        in_range(1.0, 100.0),
        "the drag law's void fraction is measured on the grains in a disc of this many radii "
        "around each (docs/coupling.md)",
    )
    self_induced: bool = spec(
        True,
        doc="take the grain's own disturbance out of the velocity its drag sees (an "
        "unsteady-Stokes estimate, docs/coupling.md)",
    )
    max_beta_m: float = spec(
        0.5,
        _open_unit,
        "the self-induced correction's bound on beta M: beyond it the run stops (widen the "
        "kernel), as the correction grows without limit as beta M -> 1",
    )
    drag_law: str = spec(
        "paper",
        one_of(*DRAG_LAWS),
        "gamma of eq (15): the paper's, eps^-2.8 (0.77 sqrt(eps Re) + 5.88)^2, or the sphere's "
        "(3/4) Cd Re, Cd = (0.63 + 4.8 / sqrt(eps Re))^2, with the same eps^-2.8 (the peer's; "
        "half the paper's)",
    )
    volume_factor: float = spec(
        1.0,
        in_range(0.05, 1.0),
        "the grains' volume in the coupling over their discs' area (the peer uses 0.8, for the "
        "2D-3D difference; docs/coupling.md)",
    )
    kernel: str = spec(
        "bump",
        one_of(*KERNELS),
        "the kernel's shape, a smooth bump taken at the cell centroids (cheap) or the exact "
        "pieces of a top-hat disc (docs/coupling.md)",
    )
    closure: str = spec(
        "fixed-width",
        one_of("fixed-width", "paper"),
        "fixed-width: each grain spread over a kernel of fixed width, its drag at the voidage "
        "of its surroundings and at the undisturbed fluid velocity (kernel_radius, drag_eps, "
        "self_induced); paper: the grain on the elements it covers, its drag at the velocity "
        "there and at the voidage of the disc of eps_scale radii it is part of (it sets "
        "kernel_radius = 1, drag_eps = disc, self_induced = false; leave those unset)",
    )
    scheme: str = spec(
        "semi-implicit",
        one_of(*DRAG_SCHEMES),
        "fluid-grain force: eqs (20)-(21), or lagged (explicit; unstable once h < d)",
    )
    eps_min: float = spec(1e-8, in_range(1e-300, 0.5), "lower bound of the void fraction (eq 16)")

    def __post_init__(self):
        problems = field_problems(self)
        if problems:
            raise ValueError("; ".join(problems))
        if self.closure == "paper":
            defaults = {k: type(self).__dataclass_fields__[k].default for k in PAPER_CHOICES}
            for key, value in PAPER_CHOICES.items():
                if getattr(self, key) not in (value, defaults[key]):
                    raise ValueError(f"{key}: closure = 'paper' sets it to {value!r}")
                object.__setattr__(self, key, value)


PAPER = Closure(closure="paper")
