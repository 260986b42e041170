"""Where the fluid area of a PFEM run goes, and the area the volume correction keeps."""

from __future__ import annotations

from dataclasses import dataclass

# -- the fluid area of a PFEM run ----------------------------------------------------------------
BUDGET_TERMS = ("advection", "walls", "alpha", "adaptation", "correction")


@dataclass
class AreaBudget:
    """Where the fluid area goes, summed over the run (m^2, signed; negative = lost):
    the flow itself (discrete divergence, advection), particles put back on walls, the alpha
    shape (triangles it cuts or adds when a new cloud is triangulated), the adaptation and
    the volume correction (``pfem.volume_correction``), which gives back what the others lost.
    Rank 0."""

    advection: float = 0.0
    walls: float = 0.0
    alpha: float = 0.0
    adaptation: float = 0.0
    correction: float = 0.0
    last_area: float | None = None  # area of the old cells at the advected positions
    mesh_area: float | None = None  # area of this step's mesh, before its advection

    def add(self, **kw: float) -> None:
        for k, v in kw.items():
            setattr(self, k, getattr(self, k) + float(v))


@dataclass
class VolumeTarget:
    """The mesh area ``pfem.volume_correction`` keeps (rank 0): the first step's, plus, with
    grains, the change of the grains' immersed area, so that the fluid volume (mesh area
    less immersed grain area) is what is kept."""

    fluid: float | None = None  # the first step's mesh area less its immersed grain area

    def area(self, mesh_area: float, immersed: float) -> float:
        """The target for a step whose mesh has ``mesh_area`` and ``immersed`` grain area."""
        if self.fluid is None:
            self.fluid = mesh_area - immersed
        return self.fluid + immersed
