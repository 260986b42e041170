"""The sections of a case file as typed, frozen dataclasses: every key with its type,
default, check, unit and meaning (``spec``), and the consistency checks across sections
(``Case.problems``). ``case`` reads TOML into them; ``pfemdem keys`` prints them.
"""

from __future__ import annotations

import math
import typing
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field, fields
from typing import Any

from pfemdem_fenicsx.tags import Boundary

# -- value checks -----------------------------------------------------------------------------
Check = Callable[[Any], str | None]


def positive(x) -> str | None:
    return None if x > 0 else f"must be positive, got {x}"


def nonnegative(x) -> str | None:
    return None if x >= 0 else f"must be non-negative, got {x}"


def one_of(*choices: str) -> Check:
    def check(x):
        return None if x in choices else f"must be one of {', '.join(choices)}; got {x!r}"

    return check


def in_range(lo: float, hi: float) -> Check:
    def check(x):
        return None if lo <= x <= hi else f"must be in [{lo}, {hi}], got {x}"

    return check


def _boundary_names(x) -> str | None:
    names = {m.name.lower() for m in Boundary}
    bad = [b for b in x if b not in names]
    return f"unknown boundary kind(s) {bad}; expected {sorted(names)}" if bad else None


def spec(default=MISSING, check: Check | None = None, doc: str = "", unit: str = ""):
    """A case field: default (MISSING = required), a value check, a description and unit."""
    md = {"check": check, "doc": doc, "unit": unit}
    if isinstance(default, list | dict):
        return field(default_factory=lambda d=default: type(d)(d), metadata=md)
    return field(default=default, metadata=md)


# -- sections ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class CaseInfo:
    name: str = spec(doc="short identifier of the case")
    description: str = spec("", doc="what the case reproduces")
    reference: str = spec("", doc="where the reference data or solution comes from")


@dataclass(frozen=True)
class PhysicsSection:
    gravity: list[float] = spec([0.0, -9.81], doc="gravitational acceleration", unit="m/s^2")


@dataclass(frozen=True)
class FluidSection:
    density: float = spec(check=positive, doc="fluid density rho", unit="kg/m^3")
    viscosity: float = spec(check=positive, doc="dynamic viscosity eta", unit="Pa s")
    surface_tension: float = spec(0.0, nonnegative, "surface tension gamma", "N/m")
    p0: float = spec(0.0, doc="external (atmospheric) pressure at the free surface", unit="Pa")


@dataclass(frozen=True)
class DomainSection:
    shape: str = spec(check=one_of("polygon", "disc"), doc="polygon or disc")
    vertices: list[list[float]] = spec([], doc="polygon vertices in order (polygon)", unit="m")
    boundaries: list[str] = spec(
        [], _boundary_names, "boundary kind of each polygon edge i -> i+1 (polygon)"
    )
    center: list[float] = spec([0.0, 0.0], doc="disc centre (disc)", unit="m")
    radius: float = spec(0.0, nonnegative, "disc radius (disc)", "m")
    boundary: str = spec("free_surface", doc="boundary kind of the disc (disc)")

    def problems(self) -> list[str]:
        out = []
        if self.shape == "polygon":
            if len(self.vertices) < 3:
                out.append("domain.vertices: a polygon needs at least 3 vertices")
            elif any(len(v) != 2 for v in self.vertices):
                out.append("domain.vertices: each vertex must have 2 coordinates")
            elif len(self.boundaries) != len(self.vertices):
                out.append(
                    f"domain.boundaries: {len(self.vertices)} vertices need "
                    f"{len(self.vertices)} edge kinds, got {len(self.boundaries)}"
                )
            elif _polygon_area(self.vertices) <= 0:
                out.append("domain.vertices: polygon must be counter-clockwise with positive area")
        elif self.shape == "disc":
            if not self.radius > 0:
                out.append("domain.radius: a disc needs a positive radius")
            if len(self.center) != 2:
                out.append("domain.center: must have 2 coordinates")
            if (msg := _boundary_names([self.boundary])) is not None:
                out.append(f"domain.boundary: {msg}")
        return out


@dataclass(frozen=True)
class MeshSection:
    h: float = spec(check=positive, doc="element size", unit="m")


@dataclass(frozen=True)
class TimeSection:
    end: float = spec(check=positive, doc="end time", unit="s")
    dt: float = spec(0.0, nonnegative, "time step (fixed-mesh runs; PFEM runs use [pfem])", "s")


def _polygon_problems(key: str, poly) -> list[str]:
    """The problems of a region polygon given as ``key``, or none."""
    if len(poly) < 3 or any(len(v) != 2 for v in poly):
        return [f"{key}: a polygon of at least 3 points with 2 coordinates each"]
    if _polygon_area(poly) <= 0:
        return [f"{key}: polygon must be counter-clockwise with positive area"]
    return []


@dataclass(frozen=True)
class PFEMSection:
    region: list[list[float]] = spec(
        doc="polygon of the initial fluid, counter-clockwise", unit="m"
    )
    h_min: float = spec(check=positive, doc="element size at the free surface", unit="m")
    h_max: float = spec(check=positive, doc="largest element size in the bulk", unit="m")
    more_regions: list[list[list[float]]] = spec([], doc="further initial fluid polygons")
    initial_velocity: list[float] = spec(
        [0.0, 0.0], doc="u0 of u(x) = u0 + G (x - x_c)", unit="m/s"
    )
    initial_velocity_gradient: list[list[float]] = spec(
        [[0.0, 0.0], [0.0, 0.0]], doc="G of u(x) = u0 + G (x - x_c), x_c the region's centroid"
    )
    growth: float = spec(0.5, positive, "growth of the size with distance to the surface")
    alpha: float = spec(1.2, in_range(1.0, 10.0), "alpha-shape tolerance of eq (19)")
    cfl: float = spec(0.5, positive, "C in dt = C h_min / max|u|")
    dt_min: float = spec(1e-6, positive, "smallest time step", "s")
    dt_max: float = spec(1e-3, positive, "largest time step", "s")
    advection: str = spec(
        "eq22-half", one_of("eq22-half", "eq22", "euler", "trapezoidal"), "scheme of eq (22)"
    )
    insert_ratio: float = spec(0.75, positive, "insert a node when circumradius > ratio * h")
    remove_ratio: float = spec(0.5, in_range(0.0, 1.0), "remove a node when an edge < ratio * h")
    wall_tol: float = spec(0.01, positive, "on a wall: within wall_tol * h (section 4.3)")
    alpha_surface: float = spec(
        10.0,
        in_range(0.5, 10.0),
        "alpha of eq (19) for elements whose nodes all lie on the free surface",
    )
    fill_air: bool = spec(
        True, doc="accept alpha-shape elements lying in the last steps' air (gaps, cavities)"
    )
    air_memory: int = spec(2, nonnegative, "with fill_air off: steps fluid is remembered")
    volume_correction: bool = spec(
        False,
        doc="give back the area the remeshing lost (fluid volume with grains) by moving the "
        "free surface along its normal, at most volume_correction_cap h_min per step",
    )
    volume_correction_cap: float = spec(
        0.05,
        in_range(0.0, 1.0),
        "largest offset of the free surface per step of the volume correction, in h_min "
        "(a small fraction: the surface is moved, not re-shaped)",
    )
    triangulator: str = spec(
        "auto",
        one_of("auto", "triangle", "gmsh", "qhull"),
        "Delaunay triangulation of the cloud (auto: Triangle if installed, else gmsh from 30k"
        " points, else Qhull)",
    )
    adapt_now: bool = spec(
        False, doc="adapt before the solve and triangulate twice (exact area split)"
    )

    def problems(self) -> list[str]:
        out = _polygon_problems("pfem.region", self.region)
        for i, r in enumerate(self.more_regions):
            if len(r) < 3 or any(len(v) != 2 for v in r) or _polygon_area(r) <= 0:
                out.append(f"pfem.more_regions[{i}]: a counter-clockwise polygon of >= 3 points")
        if len(self.initial_velocity) != 2:
            out.append("pfem.initial_velocity: must have 2 components")
        G = self.initial_velocity_gradient
        if len(G) != 2 or any(len(r) != 2 for r in G):
            out.append("pfem.initial_velocity_gradient: must be a 2 x 2 matrix")
        elif abs(G[0][0] + G[1][1]) > 1e-12 * (1 + max(abs(v) for r in G for v in r)):
            out.append("pfem.initial_velocity_gradient: must be trace-free (incompressible)")
        if self.h_min > self.h_max:
            out.append(f"pfem.h_min: {self.h_min} exceeds pfem.h_max = {self.h_max}")
        if self.dt_min > self.dt_max:
            out.append(f"pfem.dt_min: {self.dt_min} exceeds pfem.dt_max = {self.dt_max}")
        if self.triangulator == "triangle":
            from pfemdem_fenicsx.pfem import alpha_shape

            if not alpha_shape.HAVE_TRIANGLE:
                out.append(
                    "pfem.triangulator: 'triangle' needs the triangle package (pip install"
                    " triangle, or the fast extra); 'auto' falls back to gmsh / Qhull"
                )
        return out


@dataclass(frozen=True)
class GrainsSection:
    region: list[list[float]] = spec(
        doc="polygon filled with grains, counter-clockwise (bottom rows first)", unit="m"
    )
    radius: float = spec(check=positive, doc="mean grain radius r", unit="m")
    density: float = spec(check=positive, doc="grain density", unit="kg/m^3")
    count: int = spec(0, nonnegative, "number of grains (give count or mass)")
    mass: float = spec(0.0, nonnegative, "total grain mass per unit depth (or count)", "kg/m")
    polydispersity: float = spec(1.0, in_range(1.0, 10.0), "k: radii uniform in [r/k, r k]")
    friction: float = spec(0.5, nonnegative, "Coulomb coefficient between grains")
    wall_friction: float = spec(0.5, nonnegative, "Coulomb coefficient between grains and walls")
    seed: int = spec(0, nonnegative, "seed of the radii (same seed, same grains)")
    tolerance: float = spec(
        1e-3,
        positive,
        "contact solver: converged once its residual (grains.convergence) times dt is below "
        "tolerance * r",
    )
    max_iter: int = spec(1000, positive, "contact solver: most sweeps per step")
    method: str = spec(
        "gauss-seidel",
        one_of("gauss-seidel", "jacobi", "apgd"),
        "contact solver (benchmarks/contact_solvers.py compares them; docs/grains.md)",
    )
    convergence: str = spec(
        "change",
        one_of("change", "normal", "overlap"),
        "contact solver's stopping test, against tolerance * r / dt: the largest change of a "
        "contact velocity, normal complementarity after a sweep, or end-of-step overlap",
    )
    queue: bool = spec(
        True,
        doc="compiled Gauss-Seidel with convergence = change: solve the contacts from a queue "
        "(a contact is solved again when a neighbour changed by more than the tolerance) "
        "instead of in full sweeps",
    )
    backend: str = spec(
        "auto",
        one_of("auto", "numpy", "compiled"),
        "contact solver's kernel: compiled (numba, the fast extra) or the numpy reference; "
        "auto: compiled where numba is installed (docs/grains.md)",
    )
    verlet_skin: float = spec(
        0.5, in_range(1e-3, 10.0), "skin of the neighbour list, in units of the smallest radius"
    )
    packing: str = spec(
        "ballistic",
        one_of("ballistic", "level", "lattice"),
        "how the region is filled: each grain dropped to rest on two others (level: dropped "
        "over the deposit's lowest part), or a loose hexagonal lattice dropped straight down",
    )
    packing_direction: list[float] = spec(
        [0.0, -1.0],
        doc="the direction the deposit packs the grains towards (the region turned so that "
        "it points down, filled, turned back): towards a slope, for a slab that lies on it; "
        "any length but zero",
    )
    substep_fraction: float = spec(
        0.1, in_range(1e-3, 1.0), "sub-steps: a grain moves at most this fraction of d_min"
    )
    settle: bool = spec(True, doc="pack the grains under gravity before t = 0")
    settle_dt: float = spec(5e-4, positive, "time step of the settling phase", "s")
    settle_speed: float = spec(
        0.01,
        positive,
        "settled when the grains' rms displacement in a settle_hold window, over settle_hold, "
        "is lower (and no higher than in the window before)",
        "m/s",
    )
    settle_hold: float = spec(
        0.05, positive, "the window over which the settling speed is measured", "s"
    )
    settle_max_time: float = spec(5.0, positive, "give up settling after this long", "s")
    settle_max_iter: int = spec(200, positive, "contact sweeps per settling step")
    settle_statics: bool = spec(
        False,
        doc="first look for contact forces that hold the deposit at rest (a linear programme, "
        "docs/grains.md); where they exist no settling step is taken",
    )
    rest_speed: float = spec(
        0.0, nonnegative, "end the run once the pile's rms speed is lower (0: never)", "m/s"
    )
    drag: str = spec(
        "semi-implicit",
        one_of("semi-implicit", "explicit"),
        "fluid-grain force: eqs (20)-(21), or lagged (explicit; unstable once h < d)",
    )
    eps_min: float = spec(1e-8, in_range(1e-300, 0.5), "lower bound of the void fraction (eq 16)")
    drag_eps_scale: float = spec(
        4.0,
        in_range(1.0, 100.0),
        "the drag law's void fraction is measured on the grains in a disc of this many radii "
        "around each (docs/coupling.md)",
    )
    drag_law: str = spec(
        "paper",
        one_of("paper", "sphere"),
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
    closure: str = spec(
        "fixed-width",
        one_of("fixed-width", "paper"),
        "how the fluid-grain force is closed on the mesh (docs/coupling.md): each grain spread "
        "over a fixed-width kernel, its drag at the voidage of its surroundings and at the "
        "undisturbed fluid velocity (kernel_radius, drag_eps, self_induced); or the paper's: "
        "the grain on the elements it covers, its drag at the velocity there and at the "
        "voidage of the disc of drag_eps_scale radii it is part of (a lone grain sees "
        "1 - 1/scale^2)",
    )
    kernel_radius: float = spec(
        8.0,
        in_range(1.0, 50.0),
        "closure fixed-width: the width of the kernel each grain is spread over, in grain "
        "radii: the top-hat's radius, or the top-hat radius with the bump's second moment (its "
        "support is sqrt 2 times that)",
    )
    kernel: str = spec(
        "bump",
        one_of("bump", "top-hat"),
        "closure fixed-width: the kernel's shape, a smooth bump taken at the cell centroids "
        "(cheap) or the exact pieces of a top-hat disc (docs/coupling.md)",
    )
    drag_eps: str = spec(
        "surroundings",
        one_of("surroundings", "disc"),
        "closure fixed-width: the drag's void fraction, of the grain's surroundings (a lone "
        "grain sees 1) or of the disc it is part of (1 - 1/drag_eps_scale^2)",
    )
    self_induced: bool = spec(
        True,
        doc="closure fixed-width: take the grain's own disturbance out of the velocity its drag "
        "sees (an unsteady-Stokes estimate, docs/coupling.md)",
    )
    rest_check_every: int = spec(50, positive, "steps between checks of rest_speed")
    rest_hold: float = spec(
        0.05, positive, "the pile is at rest once below rest_speed this long", "s"
    )

    def problems(self) -> list[str]:
        out = _polygon_problems("grains.region", self.region)
        if self.backend == "compiled":
            from pfemdem_fenicsx.dem import contact_kernels

            if not contact_kernels.HAVE_NUMBA:
                out.append(
                    "grains.backend: 'compiled' needs numba (pip install numba, or the fast "
                    "extra); 'auto' falls back to numpy"
                )
            if self.method != "gauss-seidel":
                out.append(f"grains.backend: 'compiled' has gauss-seidel only, not {self.method!r}")
        if (self.count > 0) == (self.mass > 0):
            out.append("grains: give exactly one of grains.count and grains.mass")
        d = self.packing_direction
        if len(d) != 2 or not all(math.isfinite(v) for v in d) or math.hypot(*d) == 0:
            out.append(f"grains.packing_direction: a non-zero 2D vector, got {d}")
        return out


@dataclass(frozen=True)
class WallSection:
    name: str = spec(doc="wall name")
    points: list[list[float]] = spec(doc="polyline; the fluid is on the left of each segment")
    velocity: list[float] = spec([0.0, 0.0], doc="rigid translation velocity", unit="m/s")
    angular_velocity: float = spec(0.0, doc="rotation rate, counter-clockwise", unit="rad/s")
    centre: list[float] | None = spec(
        None, doc="pivot of the rotation at t = 0 (default: the first point)", unit="m"
    )
    start: float = spec(0.0, nonnegative, "time the wall starts moving", "s")
    stop: float = spec(1e30, nonnegative, "time the wall stops moving (default: never)", "s")
    remove: float = spec(1e30, nonnegative, "time after which the wall is gone (a gate)", "s")
    friction: float | None = spec(
        None,
        lambda x: None if x is None else nonnegative(x),
        "Coulomb coefficient between grains and this wall (default: grains.wall_friction)",
    )


@dataclass(frozen=True)
class MetricsSection:
    front_length: float = spec(0.0, nonnegative, "a: adds T = t sqrt(2 g / a), Z = x_front / a")
    front_origin: float = spec(0.0, doc="x from which the front is measured", unit="m")
    front_reference: str = spec("", doc="CSV of measured (T, Z), relative to the case file")
    column_width: float = spec(
        0.0, nonnegative, "L0: adds runout = (x_front - origin - L0) / L0, height = H / L0", "m"
    )
    grain_front_layer: float = spec(
        2.0,
        positive,
        "grain front (coupled runs): the furthest grain whose bottom lies within this many mean "
        "radii of the lowest grain's (the layer along the floor)",
    )
    main_body_gap: float = spec(
        0.05,
        positive,
        "grains closer than this many mean radii belong to one contact network; the dry "
        "runout, height and rest are measured on the largest",
    )


@dataclass(frozen=True)
class SolverSection:
    kind: str = spec("gmres-fieldsplit", one_of("gmres-fieldsplit", "mumps"), "linear solver")
    rtol: float = spec(1e-10, in_range(0.0, 1.0), "relative tolerance of GMRES")
    max_it: int = spec(1000, positive, "maximum GMRES iterations")
    nitsche_beta: float = spec(10.0, positive, "Nitsche penalty factor on walls")
    implicit_tension: bool = spec(True, doc="semi-implicit surface tension (x + dt u)")
    fallback_to_direct: bool = spec(True, doc="retry a failed GMRES solve with MUMPS")
    warm_start: bool = spec(True, doc="GMRES starts from the previous velocity and pressure")
    schur: str = spec(
        "selfp", one_of("selfp", "laplacian"), "GAMG's Schur matrix (laplacian: water only)"
    )
    petsc: list[str] = spec(
        [], doc='extra PETSc options under the solver prefix: ["fieldsplit_u_pc_type=jacobi"]'
    )

    def problems(self) -> list[str]:
        return [f"solver.petsc: {o!r} is not key=value" for o in self.petsc if "=" not in o]


@dataclass(frozen=True)
class OutputSection:
    every: int = spec(10, positive, "steps between outputs")
    gauges_every: int = spec(1, positive, "steps between rows of gauges.csv ([[gauges]])")
    vtk: bool = spec(True, doc="write ParaView files (VTU + PVD)")
    png: bool = spec(True, doc="write PNG snapshots")
    progress_every: float = spec(5.0, nonnegative, "seconds between progress lines (0: off)")
    checkpoint_every: int = spec(
        0, nonnegative, "PFEM runs: a checkpoint (checkpoint.pkl) every this many steps (0: off)"
    )
    keep_last_state: bool = spec(
        True,
        doc="PFEM runs: keep each step's starting state in memory, so that a step that fails "
        "(a solver failure, a non-finite state) writes it as the checkpoint, with failure.json",
    )
    checkpoint_minutes: float = spec(
        10.0,
        nonnegative,
        "PFEM runs: a checkpoint at the first step after this many minutes of wall time since "
        "the last (0: off); SIGINT and SIGTERM write one too",
    )


@dataclass(frozen=True)
class GaugeSection:
    name: str = spec(doc="the gauge's column in gauges.csv")
    x: float = spec(
        doc="abscissa of the wave gauge: gauges.csv has the free surface's height there", unit="m"
    )


@dataclass(frozen=True)
class Case:
    case: CaseInfo
    time: TimeSection
    fluid: FluidSection | None = None
    domain: DomainSection | None = None
    mesh: MeshSection | None = None
    pfem: PFEMSection | None = None
    grains: GrainsSection | None = None
    walls: list[WallSection] = field(default_factory=list)
    gauges: list[GaugeSection] = field(default_factory=list)
    metrics: MetricsSection = field(default_factory=MetricsSection)
    physics: PhysicsSection = field(default_factory=PhysicsSection)
    solver: SolverSection = field(default_factory=SolverSection)
    output: OutputSection = field(default_factory=OutputSection)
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
            out += self.grains.problems()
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
        out += self.solver.problems()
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


def _polygon_area(v) -> float:
    return 0.5 * sum(
        v[i][0] * v[(i + 1) % len(v)][1] - v[(i + 1) % len(v)][0] * v[i][1] for i in range(len(v))
    )
