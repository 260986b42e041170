"""The case sections of the scene, the fluid, the mesh, the time, the remesher, the walls,
the measurements, the fluid solver and the outputs: typed, frozen dataclasses whose fields
carry their default, check, unit and meaning (``params.spec``)."""

from __future__ import annotations

from dataclasses import dataclass

from pfemdem_fenicsx.params import in_range, nonnegative, one_of, positive, spec
from pfemdem_fenicsx.tags import Boundary


def _boundary_names(x) -> str | None:
    names = {m.name.lower() for m in Boundary}
    bad = [b for b in x if b not in names]
    return f"unknown boundary kind(s) {bad}; expected {sorted(names)}" if bad else None


def polygon_area(v) -> float:
    return 0.5 * sum(
        v[i][0] * v[(i + 1) % len(v)][1] - v[(i + 1) % len(v)][0] * v[i][1] for i in range(len(v))
    )


def polygon_problems(key: str, poly) -> list[str]:
    """The problems of a region polygon given as ``key``, or none."""
    if len(poly) < 3 or any(len(v) != 2 for v in poly):
        return [f"{key}: a polygon of at least 3 points with 2 coordinates each"]
    if polygon_area(poly) <= 0:
        return [f"{key}: polygon must be counter-clockwise with positive area"]
    return []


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
    form: str = spec(
        "",
        lambda x: (
            None
            if x == "" or (x.count(":") == 1 and all(x.split(":")))
            else (f"must be module:function, got {x!r}")
        ),
        "the fluid's weak form, module:function with the signature of "
        "pfemdem_fenicsx.fluid.fluid_residual; the module is found beside the case file, then "
        "on the Python path (empty: the built-in VANS form; docs/forms.md)",
    )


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
    manning: list[float] = spec(
        [],
        doc="Manning's n of each polygon edge's friction on the fluid, on edges of kind 'wall' "
        "(0: free slip; empty: none); a fixed-mesh run with it takes one rank",
        unit="s/m^(1/3)",
    )

    def problems(self) -> list[str]:
        out = []
        if self.manning:
            if self.shape != "polygon" or len(self.manning) != len(self.vertices):
                out.append("domain.manning: one value per polygon edge")
            elif any(n < 0 for n in self.manning):
                out.append("domain.manning: Manning's n must be >= 0")
            elif any(n > 0 and b != "wall" for n, b in zip(self.manning, self.boundaries)):
                out.append("domain.manning: friction acts on edges of kind 'wall' (free slip)")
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
            elif polygon_area(self.vertices) <= 0:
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
    spread: bool = spec(
        False,
        doc="on several ranks, each rank owns, adapts, remeshes and advects the particles of "
        "its region (docs/parallel.md; grains need contacts.spread, and are then projected on "
        "each rank's own elements; no probes, sensors, wall loads or rough walls)",
    )
    rebalance: float = spec(
        0.1,
        positive,
        "with spread: a new decomposition when a rank holds more than (1 + this) times the "
        "mean particle count",
    )

    def problems(self) -> list[str]:
        out = polygon_problems("pfem.region", self.region)
        for i, r in enumerate(self.more_regions):
            if len(r) < 3 or any(len(v) != 2 for v in r) or polygon_area(r) <= 0:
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
    manning: float = spec(
        0.0,
        nonnegative,
        "the fluid's friction on this wall, Manning's n (0: free slip): a rough or vegetated "
        "shore's unresolved boundary layer, tau = rho g n^2 |u| u / d^(1/3), d the local depth "
        "(Chow 1959, Table 5-6: 0.03 short grass to 0.10 a heavy stand of timber)",
        "s/m^(1/3)",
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
    newton: str = spec(
        "auto",
        one_of("auto", "always"),
        "auto: Newton (PETSc SNES) only when the fluid's form is nonlinear in u or p; always: "
        "Newton for any form",
    )
    newton_rtol: float = spec(1e-9, in_range(0.0, 1.0), "Newton: relative residual tolerance")
    newton_atol: float = spec(1e-10, positive, "Newton: absolute residual tolerance")
    newton_max_it: int = spec(30, positive, "Newton: maximum iterations per step")
    petsc: list[str] = spec(
        [], doc='extra PETSc options under the solver prefix: ["fieldsplit_u_pc_type=jacobi"]'
    )

    def problems(self) -> list[str]:
        return [f"solver.petsc: {o!r} is not key=value" for o in self.petsc if "=" not in o]


@dataclass(frozen=True)
class OutputSection:
    every: int = spec(10, positive, "steps between outputs")
    gauges_every: int = spec(
        1,
        positive,
        "steps between rows of gauges.csv, probes.csv, pressure_sensors.csv and wall_loads.csv",
    )
    wall_loads: bool = spec(
        False,
        doc="PFEM runs: wall_loads.csv, each wall's force and moment from the fluid and from "
        "the grains' contacts, and a moving wall's power",
    )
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
class ProbeSection:
    name: str = spec(doc="the probe's columns in probes.csv: NAME_p, NAME_ux, NAME_uy")
    point: list[float] = spec(
        doc="where it records the pressure and the velocity (empty in probes.csv while the "
        "point is dry)",
        unit="m",
    )


@dataclass(frozen=True)
class PressureSensorSection:
    name: str = spec(doc="the sensor's columns in pressure_sensors.csv: NAME_p, NAME_wet")
    wall: str = spec(doc="the wall it is mounted flush in (its name)")
    centre: list[float] = spec(doc="the centre of its face, a point of the wall", unit="m")
    width: float = spec(
        check=positive,
        doc="the diameter of its face: it reads the mean pressure over that width of the wall "
        "(the outer pressure fluid.p0 where dry); NAME_wet is the wetted fraction",
        unit="m",
    )


@dataclass(frozen=True)
class GaugeSection:
    name: str = spec(doc="the gauge's column in gauges.csv")
    x: float = spec(
        doc="abscissa of the wave gauge: gauges.csv has the free surface's height there", unit="m"
    )
