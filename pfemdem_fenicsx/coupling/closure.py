"""How the grains' fluid force is closed on the mesh: the [coupling] section of a case."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pfemdem_fenicsx.coupling.laws import DRAG_LAWS

KERNELS = ("bump", "top-hat")


BUMP_SUPPORT = np.sqrt(2.0)  # the bump's support over the top-hat radius of equal moment


@dataclass(frozen=True)
class Closure:
    """How the grains' fluid force is closed on the mesh (issue 16, docs/coupling.md).

    - ``kernel_radius``: each grain's drag is spread over the mesh by a kernel of this many
      radii (the drag force the fluid receives and the fluid velocity the drag sees).
      ``kernel``: ``"bump"`` (the default), the smooth bump (1 - rho^2 / H^2)^2 taken at the
      cell centroids (``overlaps.bump_projection``), with support H = sqrt 2 kernel_radius r
      so that its second moment is the top-hat's; or ``"top-hat"``, the exact pieces of the disc of
      kernel_radius r (issue 16's first kernel: eleven times the grain's own pieces, the
      coupling's largest cost). Either is scaled so that the grain still projects
      exactly its immersed area (near a wall or the free surface the kernel's weight stays
      in the fluid); so are its void fraction and pressure share in the momentum equation
      (at rest the fluid is hydrostatic only where eps and phi come from the same pieces).
      The grains' flux in the continuity equation (phi_c, q, kappa) stays on the grain's own
      pieces: the mesh's area changes by that flux through its boundary, and a kernel
      reaching the free surface made the grains below it carry fluid volume through it
      (the landslide lost 2.7% more area). 1: the grain's own pieces for everything, the
      paper's projection (eqs 16-18).
    - ``drag_eps``: the void fraction of eq (15), ``"surroundings"`` (a lone grain sees 1)
      or ``"disc"`` (the grain counted in, a lone grain sees 1 - 1/eps_scale^2), over discs
      of ``eps_scale`` radii (``grain_void_fraction``).
    - ``self_induced``: the drag sees an estimate of the undisturbed fluid velocity: the
      grain's own disturbance M F (``self_mobility``) is taken out implicitly, so that
      F = beta (u_sampled - v) / (1 - beta M). ``max_beta_m`` bounds beta M: beyond it the
      run stops (a wider kernel is needed), since the correction grows without limit as
      beta M -> 1.
    - ``drag_law``: gamma of eq (15), ``"paper"`` or ``"sphere"`` (``drag_gamma``).
    - ``volume_factor``: the grains' volume in the coupling, relative to their discs' area
      (the peer scales it by 0.8, "to account for 2D-3D discrepancies"): their projected
      solid fraction, immersed volume (buoyancy, drag, flux) and the solid fraction their
      drag's voidage counts. 1: the discs' area.

    ``PAPER`` is the paper's closure; the default is the one docs/coupling.md measures.
    """

    kernel_radius: float = 8.0
    drag_eps: str = "surroundings"
    eps_scale: float = 4.0
    self_induced: bool = True
    max_beta_m: float = 0.5
    drag_law: str = "paper"
    volume_factor: float = 1.0
    kernel: str = "bump"

    def __post_init__(self):
        if self.kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {KERNELS}, not {self.kernel!r}")
        if not self.kernel_radius >= 1.0:
            raise ValueError(f"kernel_radius must be >= 1, not {self.kernel_radius}")
        if self.drag_eps not in ("surroundings", "disc"):
            raise ValueError(f"drag_eps must be 'surroundings' or 'disc', not {self.drag_eps!r}")
        if not self.eps_scale >= 1.0:
            raise ValueError(f"eps_scale must be >= 1, not {self.eps_scale}")
        if not 0.0 < self.max_beta_m < 1.0:
            raise ValueError(f"max_beta_m must be in (0, 1), not {self.max_beta_m}")
        if self.drag_law not in DRAG_LAWS:
            raise ValueError(f"drag_law must be one of {DRAG_LAWS}, not {self.drag_law!r}")
        if not 0.0 < self.volume_factor <= 1.0:
            raise ValueError(f"volume_factor must be in (0, 1], not {self.volume_factor}")


PAPER = Closure(kernel_radius=1.0, drag_eps="disc", self_induced=False)
