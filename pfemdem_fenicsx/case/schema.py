"""A case: its sections (``sections``, ``grains`` and the ``[coupling]`` section,
``coupling.closure.Closure``) and the consistency checks across them (``Case.problems``).
``load`` reads TOML into them; ``pfemdem keys`` prints them.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, field, fields

from pfemdem_fenicsx.case.grains import (
    ContactsSection,
    GrainsSection,
    KernelsSection,
    PackingSection,
    RestSection,
)
from pfemdem_fenicsx.case.sections import (
    CaseInfo,
    DomainSection,
    FluidSection,
    GaugeSection,
    MeshSection,
    MetricsSection,
    OutputSection,
    PFEMSection,
    PhysicsSection,
    PressureSensorSection,
    ProbeSection,
    SolverSection,
    TimeSection,
    WallSection,
)
from pfemdem_fenicsx.coupling.closure import Closure


@dataclass(frozen=True)
class Case:
    case: CaseInfo
    time: TimeSection
    fluid: FluidSection | None = None
    domain: DomainSection | None = None
    mesh: MeshSection | None = None
    pfem: PFEMSection | None = None
    grains: GrainsSection | None = None
    packing: PackingSection = field(default_factory=PackingSection)
    contacts: ContactsSection = field(default_factory=ContactsSection)
    coupling: Closure = field(default_factory=Closure)
    rest: RestSection = field(default_factory=RestSection)
    walls: list[WallSection] = field(default_factory=list)
    gauges: list[GaugeSection] = field(default_factory=list)
    probes: list[ProbeSection] = field(default_factory=list)
    pressure_sensors: list[PressureSensorSection] = field(default_factory=list)
    metrics: MetricsSection = field(default_factory=MetricsSection)
    physics: PhysicsSection = field(default_factory=PhysicsSection)
    solver: SolverSection = field(default_factory=SolverSection)
    output: OutputSection = field(default_factory=OutputSection)
    kernels: KernelsSection = field(default_factory=KernelsSection)
    source: str = "<memory>"

    @property
    def is_pfem(self) -> bool:
        return self.pfem is not None

    @property
    def is_dry(self) -> bool:
        """Grains alone: no fluid at all."""
        return self.grains is not None and self.domain is None and self.pfem is None

    def problems(self) -> list[str]:
        out = []
        if self.domain is not None and self.pfem is not None:
            out.append("case: give only one of [domain] (fixed mesh) and [pfem] (particles)")
        elif self.domain is None and self.pfem is None and self.grains is None:
            out.append(
                "case: give one of [domain] (fixed mesh), [pfem] (particles) or [grains] (dry)"
            )
        if (self.domain is not None or self.pfem is not None) and self.fluid is None:
            out.append("[fluid]: missing section (needed with [domain] or [pfem])")
        if self.grains is not None:
            out += self.grains.problems() + self.packing.problems() + self.contacts.problems()
            if (self.kernels.backend == "compiled"
                    and self.contacts.method != "gauss-seidel"):  # fmt: skip
                out.append(f"kernels.backend: the compiled contact solver is Gauss-Seidel only, "
                           f"not contacts.method = {self.contacts.method!r}")  # fmt: skip
            if self.domain is not None:
                out.append("[grains]: grains in a fluid need [pfem] (no fixed-mesh coupled runs)")
            if not self.walls:
                out.append("[[walls]]: a grains case needs at least one wall")
            if self.is_dry and not self.time.dt > 0:
                out.append("time.dt: must be positive for a grains run")
            if not self.is_dry and self.solver.schur == "laplacian":
                out.append("solver.schur: 'laplacian' is for the fluid alone; use selfp")
        if self.domain is not None:
            out += self.domain.problems()
            if self.mesh is None:
                out.append("[mesh]: missing section (needed with [domain])")
            if not self.time.dt > 0:
                out.append("time.dt: must be positive for a fixed-mesh run")
        if self.pfem is not None:
            out += self.pfem.problems()
            if not self.walls:
                out.append("[[walls]]: a PFEM case needs at least one wall")
        out += self.solver.problems() + self.kernels.problems()
        for i, w in enumerate(self.walls):
            if len(w.points) < 2 or any(len(p) != 2 for p in w.points):
                out.append(f"walls[{i}].points: a polyline of at least 2 points, 2 coordinates")
            if len(w.velocity) != 2:
                out.append(f"walls[{i}].velocity: must have 2 components")
            if w.centre is not None and len(w.centre) != 2:
                out.append(f"walls[{i}].centre: must have 2 components")
            if w.stop < w.start:
                out.append(f"walls[{i}].stop: {w.stop} is before walls[{i}].start = {w.start}")
        names = [gg.name for gg in self.gauges]
        if len(set(names)) != len(names):
            out.append(f"[[gauges]]: names must differ, got {names}")
        if any(n in ("t", "step") for n in names):
            out.append("[[gauges]]: 't' and 'step' are gauges.csv's own columns")
        if self.gauges and self.pfem is None:
            out.append("[[gauges]]: wave gauges need a free surface ([pfem])")
        for key, items in (("probes", self.probes), ("pressure_sensors", self.pressure_sensors)):
            names = [it.name for it in items]
            if len(set(names)) != len(names):
                out.append(f"[[{key}]]: names must differ, got {names}")
            if items and self.pfem is None:
                out.append(f"[[{key}]]: they need a PFEM run ([pfem])")
        for i, pr in enumerate(self.probes):
            if len(pr.point) != 2:
                out.append(f"probes[{i}].point: must have 2 coordinates")
        wall_names = {w.name for w in self.walls}
        for i, s in enumerate(self.pressure_sensors):
            if s.wall not in wall_names:
                out.append(f"pressure_sensors[{i}].wall: no wall is named {s.wall!r} "
                           f"(walls: {sorted(wall_names)})")  # fmt: skip
            if len(s.centre) != 2:
                out.append(f"pressure_sensors[{i}].centre: must have 2 coordinates")
        if self.output.wall_loads and self.pfem is None:
            out.append("output.wall_loads: wall loads are measured in PFEM runs ([pfem])")
        if len(self.physics.gravity) != 2:
            out.append("physics.gravity: must have 2 components (2D)")
        if self.time.dt > self.time.end:
            out.append(f"time.dt: {self.time.dt} is longer than time.end = {self.time.end}")
        return out


def _section_class(hint):
    """The dataclass behind a section's type: X, X | None or list[X]."""
    for arg in (hint, *typing.get_args(hint)):
        if isinstance(arg, type) and hasattr(arg, "__dataclass_fields__"):
            return arg
    raise TypeError(hint)  # pragma: no cover


_HINTS = typing.get_type_hints(Case)
SECTIONS: dict[str, type] = {
    f.name: _section_class(_HINTS[f.name]) for f in fields(Case) if f.name != "source"
}
LIST_SECTIONS = {f.name for f in fields(Case) if typing.get_origin(_HINTS[f.name]) is list}
