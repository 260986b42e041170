"""The time loop of a run: build, step, measure, write.

This version runs the fluid on the fixed mesh of the case's domain (implicit Euler, no
advection): the configuration of the verification cases (hydrostatic tank, Poiseuille flow,
static droplet). The PFEM loop of the paper's Figure 4 (triangulate, alpha-shape, colour,
adapt, solve, advect) plugs its remeshing and advection stages into the same loop, timers and
outputs.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from dataclasses import fields as dataclass_fields
from pathlib import Path

from mpi4py import MPI

import numpy as np

from . import alpha_shape, coupling, metrics
from . import grains as grains_mod
from .case import Case
from .fluid import FluidProperties, FluidSolver, SolverError, SolverSettings
from .io import (
    CSVWriter,
    PVDWriter,
    SeriesWriter,
    gather_p1,
    plot_discs,
    plot_front,
    plot_state,
    read_csv,
    read_reference,
    write_vtp_discs,
)
from .mesh import (
    ParticleMap,
    create_mesh_with_facet_tags,
    disc_vertices,
    polygon_mesh,
    polygon_points_cells,
)
from .particles import FluidParticles, advect
from .remesh import (
    FluidMemory,
    RemeshSettings,
    Triangulation,
    adapt,
    colour_edges,
    restore_area,
    size_field,
    triangulate,
)
from .tags import Boundary
from .timing import StageTimer
from .walls import Wall, WallSet, left_normals, project_crossings


class SimulationError(RuntimeError):
    """A run could not go on (solver failure, non-finite state); outputs so far are kept."""


@dataclass
class RunSummary:
    steps: int
    t: float
    wall_s: float
    out: Path


def build_domain(case: Case, comm: MPI.Comm):
    """Mesh and facet tags of the case's fixed domain."""
    d, h = case.domain, case.mesh.h
    if d.shape == "polygon":
        verts = np.asarray(d.vertices, dtype=float)
        tags = [int(Boundary.from_name(b)) for b in d.boundaries]
    else:
        verts = disc_vertices(d.center, d.radius, h)
        tags = [int(Boundary.from_name(d.boundary))] * len(verts)
    return polygon_mesh(comm, verts, tags, h)


def same_named(section, target: type) -> dict:
    """The fields of a case section that ``target`` (a dataclass) has under the same name."""
    names = {f.name for f in dataclass_fields(target)}
    return {f.name: getattr(section, f.name) for f in dataclass_fields(section) if f.name in names}


def fluid_solver_for(case: Case, comm: MPI.Comm) -> FluidSolver:
    props = FluidProperties(
        density=case.fluid.density,
        viscosity=case.fluid.viscosity,
        gravity=tuple(case.physics.gravity),
        surface_tension=case.fluid.surface_tension,
        p0=case.fluid.p0,
    )
    coupled = case.grains is not None
    settings = SolverSettings(
        **same_named(case.solver, SolverSettings),
        petsc_options=dict(o.split("=", 1) for o in case.solver.petsc),
        grain_exchange=coupled,
        grain_fields=coupled,  # water alone: eps = 1, v = f = 0 compiled into the forms
        explicit_drag=coupled and case.grains.drag == "explicit",
    )
    return FluidSolver(comm, props, settings)


def _say(comm: MPI.Comm, msg: str) -> None:
    if comm.rank == 0:
        print(msg, flush=True)


class Progress:
    """A progress line (rank 0) at most every ``every`` seconds of wall time: step, time,
    time step, iterations, cost per step and the time left."""

    def __init__(self, comm: MPI.Comm, every: float, t_end: float):
        self.comm, self.every, self.t_end = comm, every, t_end
        self.start = self.last = time.perf_counter()

    def __call__(self, step: int, t: float, dt: float, its: int | str) -> None:
        now = time.perf_counter()
        if not self.every or now - self.last < self.every or step == 0:
            return
        self.last = now
        el = now - self.start
        eta = el / t * (self.t_end - t) if t > 0 else float("nan")
        _say(
            self.comm,
            f"  step {step}  t = {t:.4g} / {self.t_end:g} s  dt = {dt:.3g}  its = {its}"
            f"  {1e3 * el / step:.0f} ms/step  ETA {eta:.0f} s",
        )


def finish(
    case: Case, out: Path, comm: MPI.Comm, timer: StageTimer, step: int, t: float, wall0: float
) -> RunSummary:
    """Report the run's cost (table on rank 0) and summarise it."""
    wall = time.perf_counter() - wall0
    _say(
        comm, f"[{case.case.name}] {step} steps to t = {t:.6g} s in {wall:.2f} s\n" + timer.table()
    )
    return RunSummary(steps=step, t=t, wall_s=wall, out=out)


def prepare_output(case: Case, out: str | Path, comm: MPI.Comm) -> Path:
    """Create the output directory (rank 0) and write the case as run; every rank agrees."""
    out = Path(out)
    problem = None
    if comm.rank == 0:
        try:
            if out.exists() and not out.is_dir():
                raise OSError("exists and is not a directory")
            out.mkdir(parents=True, exist_ok=True)
            (out / "case.json").write_text(json.dumps(asdict(case), indent=2))
        except OSError as e:
            problem = f"output path {out}: {e}"
    problem = comm.bcast(problem, root=0)  # every rank stops, none waits for the others
    if problem:
        raise SimulationError(problem)
    return out


def run_case(case: Case, out: str | Path, comm: MPI.Comm) -> RunSummary:
    """Run ``case`` writing metrics.csv, timings.csv, ParaView files and PNGs into ``out``."""
    if case.is_pfem:
        return run_pfem(case, out, comm)
    if case.is_dry:
        return run_grains(case, out, comm)
    out = prepare_output(case, out, comm)
    timer = StageTimer()
    wall0 = time.perf_counter()
    with timer("remesh"):
        msh, ft = build_domain(case, comm)
    with timer("assembly"):
        solver = fluid_solver_for(case, comm)
        solver.set_mesh(msh, ft)
    n_nodes, n_cells = metrics.sizes(msh)
    _say(comm, f"[{case.case.name}] mesh: {n_nodes} nodes, {n_cells} cells, {comm.size} rank(s)")

    metrics_csv = CSVWriter(out / "metrics.csv", comm)
    pvd = PVDWriter(out, "fluid", comm) if case.output.vtk else None
    dt, t_end = case.time.dt, case.time.end
    n_steps = math.ceil(t_end / dt - 1e-9)
    area0 = metrics.fluid_area(msh)

    def output(step: int, t: float, its: int) -> None:
        with timer("output"):
            pmin, pmax = metrics.extrema(solver.p)
            area = metrics.fluid_area(msh)
            metrics_csv.write(
                {
                    "t": t,
                    "dt": dt,
                    "step": step,
                    "n_nodes": n_nodes,
                    "n_cells": n_cells,
                    "fluid_area": area,
                    "area_change": area / area0 - 1.0,
                    "kinetic_energy": metrics.kinetic_energy(solver.u, case.fluid.density),
                    "max_speed": metrics.max_abs(solver.u),
                    "p_min": pmin,
                    "p_max": pmax,
                    "p_mean": metrics.integral(solver.p) / area,
                    "iterations": its,
                }
            )
            if pvd is not None or case.output.png:
                fields = [solver.u, solver.p]
                if pvd is not None:
                    g = pvd.write(t, msh, fields, ft)
                else:
                    g = gather_p1(msh, fields, ft)
                if case.output.png and comm.rank == 0:
                    plot_state(
                        out / f"snapshot_{step:06d}.png", g, f"{case.case.name}, t = {t:.4g} s"
                    )

    t, step, its = 0.0, 0, 0
    progress = Progress(comm, case.output.progress_every, t_end)
    try:
        output(0, t, 0)
        while step < n_steps:
            step_dt = min(dt, t_end - t) if step == n_steps - 1 else dt
            with timer("assembly"):
                solver.assemble(step_dt)
            with timer("solve"):
                its = solver.solve_linear()
            solver.fields["u_n"].x.array[:] = solver.u.x.array
            t += step_dt
            step += 1
            if step % case.output.every == 0 or step == n_steps:
                output(step, t, its)
            progress(step, t, step_dt, its)
    except SolverError as e:
        raise SimulationError(f"step {step + 1} (t = {t:.6g} s): {e}") from e
    finally:
        metrics_csv.close()
        if comm.rank == 0:
            timer.write_csv(out / "timings.csv")
        solver.destroy()
    return finish(case, out, comm, timer, step, t, wall0)


# -- PFEM ---------------------------------------------------------------------------------------
def walls_for(case: Case) -> WallSet:
    return WallSet(
        [
            Wall(
                w.name,
                np.asarray(w.points),
                np.asarray(w.velocity),
                w.start,
                w.stop,
                w.remove,
                w.angular_velocity,
                None if w.centre is None else np.asarray(w.centre),
            )
            for w in case.walls
        ]
    )


def remesh_settings_for(case: Case) -> RemeshSettings:
    return RemeshSettings(**same_named(case.pfem, RemeshSettings))


def initial_particles(case: Case, walls: WallSet, s: RemeshSettings) -> FluidParticles:
    """Particles at the nodes of gmsh meshes of the initial regions, fine at their free edges
    (the edges not lying on a wall), coarsening inwards as the size field does."""
    xs, surface = [], []
    for region in [case.pfem.region, *case.pfem.more_regions]:
        region = np.asarray(region, dtype=float)
        ends = np.roll(region, -1, axis=0)
        tol = np.full(len(region), s.wall_tol * s.h_min)
        free = np.flatnonzero(colour_edges(region, ends, walls, tol) == Boundary.FREE_SURFACE)
        x, _ = polygon_points_cells(
            region, s.h_min, refine_edges=free, h_max=s.h_max, growth=s.growth
        )
        xs.append(x)
        for i in free:  # the same size field as gmsh's: distance to the free edges
            n_i = int(np.ceil(np.linalg.norm(ends[i] - region[i]) / s.h_min)) + 1
            surface.append(region[i] + np.linspace(0, 1, n_i)[:, None] * (ends[i] - region[i]))
    x = np.concatenate(xs)
    surface = np.concatenate(surface) if surface else np.empty((0, 2))
    n = len(x)
    region = np.asarray(case.pfem.region, dtype=float)
    G = np.asarray(case.pfem.initial_velocity_gradient, dtype=float)
    u = np.asarray(case.pfem.initial_velocity, dtype=float) + (x - region.mean(axis=0)) @ G.T
    return FluidParticles(x=x, u=u, p=np.zeros(n), h=size_field(x, surface, s))


@dataclass
class StepMesh:
    """What the remesher hands to the solver each step (rank 0 arrays)."""

    tri: Triangulation
    inserted: int
    removed: int


@dataclass
class AreaBudget:
    """Where the fluid area goes, summed over the run (m^2, signed; negative = lost):
    the flow itself (discrete divergence, advection), particles put back on walls, the alpha
    shape (triangles it cuts or adds when a new cloud is triangulated), the adaptation and
    the volume correction (``pfem.volume_correction``), which gives back what the others lost."""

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

    def area(self, mesh_area: float, grains) -> float:
        """The target for a step whose mesh has ``mesh_area``."""
        immersed = float(grains.ex.volume.sum()) if grains is not None else 0.0
        if self.fluid is None:
            self.fluid = mesh_area - immersed
        return self.fluid + immersed


def remesh_particles(
    parts: FluidParticles,
    walls: WallSet,
    s: RemeshSettings,
    budget: AreaBudget | None = None,
    adapt_now: bool = False,
    memory: FluidMemory | None = None,
) -> tuple[FluidParticles, StepMesh]:
    """Triangulate, alpha-shape, colour and (with ``adapt_now``) adapt: Figure 4 points 1-4.

    Rank 0 only. The size field for the next adaptation is set from this step's free surface.
    With ``adapt_now`` the cloud is adapted here and triangulated a second time, which keeps
    the area budget's alpha-shape and adaptation terms apart; otherwise ``adapt_particles``
    adapts the advected cloud at the end of the step and one triangulation per step serves
    (the alpha term then includes the re-triangulation of the adapted cloud). ``memory``
    holds the last steps' elements for the ``fill_air = False`` test and learns this one's.
    """
    budget = budget or AreaBudget()
    recent = memory.region(parts.x, parts.ids) if memory is not None else None
    tri = triangulate(parts.x, parts.h, walls, s, recent)
    area = alpha_shape.signed_areas(parts.x, tri.cells).sum()
    if budget.last_area is not None:
        budget.add(alpha=area - budget.last_area)
    parts.h = size_field(parts.x, parts.x[tri.free_surface_nodes], s)
    inserted = removed = 0
    if adapt_now:
        parts, inserted, removed = adapt_particles(parts, tri, s, walls)
        if inserted or removed:
            tri = triangulate(parts.x, parts.h, walls, s, recent)
            adapted = alpha_shape.signed_areas(parts.x, tri.cells).sum()
            budget.add(adaptation=adapted - area)
            area = adapted
    budget.mesh_area = float(area)
    if memory is not None:
        memory.remember(tri.cells, parts.ids, parts.x)
    return parts, StepMesh(tri, inserted, removed)


def adapt_particles(
    parts: FluidParticles, tri: Triangulation, s: RemeshSettings, walls: WallSet
) -> tuple[FluidParticles, int, int]:
    """Insert and remove particles against the size field (section 4.4), using the elements
    of ``tri`` on the cloud's current positions."""
    x, f, source, inserted, removed = adapt(parts.x, parts.fields(), tri, parts.h, s, walls)
    if inserted or removed:
        new = source < 0
        ids = parts.ids[np.maximum(source, 0)]
        ids[new] = parts.ids.max() + 1 + np.arange(np.count_nonzero(new))
        parts = FluidParticles.from_fields(x, f)
        parts.ids = ids
    return parts, inserted, removed


def run_pfem(case: Case, out: str | Path, comm: MPI.Comm) -> RunSummary:
    """The loop of the paper's Figure 4: remesh (triangulate, alpha-shape, colour, adapt),
    with grains project them and linearise their force, solve the VANS step, solve the
    contacts with the fluid force on each grain, advect both phases."""
    out = prepare_output(case, out, comm)
    root = comm.rank == 0
    timer = StageTimer()
    wall0 = time.perf_counter()
    pf = case.pfem
    s = remesh_settings_for(case)
    walls = walls_for(case)
    g = np.asarray(case.physics.gravity, dtype=float)
    # the one-off initial fill and the form compilation under stages of their own, so that
    # the per-step stages (and benchmarks that difference two runs) do not carry them
    with timer("fill"):
        parts = initial_particles(case, walls, s) if root else None
    with timer("compile"):
        solver = fluid_solver_for(case, comm)
    metrics_csv = CSVWriter(out / "metrics.csv", comm)
    pvd = PVDWriter(out, "fluid", comm) if case.output.vtk else None
    t, step, its, dt = 0.0, 0, 0, pf.dt_max
    t_end = case.time.end
    area0 = None
    budget = AreaBudget()
    volume_target = VolumeTarget()
    memory = None if s.fill_air else FluidMemory(s.air_memory)
    pending = None
    progress = Progress(comm, case.output.progress_every, t_end)
    _say(comm, f"[{case.case.name}] PFEM: {parts.n if root else 0} particles, {comm.size} rank(s)")
    grains = GrainPhase(case, comm, timer, out) if case.grains is not None else None
    if grains is not None:
        grains.settle(walls)

    try:
        while True:
            walls.move_to(t)
            with timer("remesh"):
                if root:
                    parts, sm = remesh_particles(parts, walls, s, budget, pf.adapt_now, memory)
                    if pending is not None:  # the counts of the end-of-step adaptation
                        sm.inserted, sm.removed = pending
                    tri = sm.tri
                    used = tri.used
                    local = np.full(parts.n, -1, dtype=np.int64)
                    local[used] = np.arange(len(used))
                    pts, cells = parts.x[used], local[tri.cells]
                    edges, colours = local[tri.edges], tri.colours
                else:
                    pts = cells = edges = colours = used = tri = None
            with timer("mesh"):
                msh, ft = create_mesh_with_facet_tags(comm, pts, cells, edges, colours)
            with timer("setup"):
                solver.set_mesh(msh, ft)
                vmap, qmap = ParticleMap(solver.V, used), ParticleMap(solver.Q, used)
                vmap.to_function(parts.u if root else None, solver.fields["u_n"])
                qmap.to_function(parts.p if root else None, solver.p)
                w = wall_velocity(parts.x, walls, s) if root else None
                vmap.to_function(w, solver.fields["w"])
            done = t >= t_end * (1 - 1e-12)
            if step % case.output.every == 0 or done:
                with timer("output"):
                    area = metrics.fluid_area(msh)
                    area0 = area if area0 is None else area0
                    row = pfem_metrics(case, t, msh, solver, parts, sm if root else None, comm)
                    parts_of_loss = comm.bcast(
                        {
                            f"area_{k}": getattr(budget, k) / area0
                            for k in ("advection", "walls", "alpha", "adaptation", "correction")
                        }
                        if root
                        else None,
                        root=0,
                    )
                    row = {
                        "t": t,
                        "dt": dt,
                        "step": step,
                        **row,
                        "area_change": area / area0 - 1,
                        **parts_of_loss,
                        "iterations": its,
                        "fallbacks": solver.fallbacks,
                    }
                    discs = None
                    if grains is not None:
                        row.update(grains.metrics(t, parts, tri if root else None, area, walls))
                        discs = grains.write(t) if root else None
                    metrics_csv.write(row)
                    write_state(case, out, pvd, msh, solver, ft, t, step, comm, discs, walls)
            if done:
                break
            # time step from the velocities at the start of the step (section 4.7), the
            # walls' among them: a wall must not pass more than C h_min in a step either
            umax = max(metrics.max_abs(solver.fields["u_n"]), walls.max_speed())
            dt = float(np.clip(pf.cfl * pf.h_min / max(umax, 1e-300), pf.dt_min, pf.dt_max))
            dt = min(dt, t_end - t)
            if grains is not None:
                grains.exchange(parts, tri if root else None, dt, vmap, qmap, solver)
            with timer("assembly"):
                solver.assemble(dt)
            with timer("solve"):
                if case.solver.warm_start:  # start GMRES from u^n + dt du/dt, p^n + dt dp/dt
                    vmap.to_function(parts.u + dt * parts.dudt if root else None, solver.guess_u)
                    qmap.to_function(parts.p + dt * parts.dpdt if root else None, solver.guess_p)
                its = solver.solve_linear(guess=(solver.guess_u, solver.guess_p))
            with timer("advection"):
                u_new = np.zeros_like(parts.u) if root else None
                p_new = np.zeros_like(parts.p) if root else None
                vmap.from_function(solver.u, u_new)
                qmap.from_function(solver.p, p_new)
            if grains is not None and root:
                walls.move_to(t)
                grains.advance(parts, tri, u_new, p_new, dt, walls)
            with timer("advection"):
                if root:
                    target = None
                    if pf.volume_correction:
                        target = volume_target.area(budget.mesh_area, grains)
                    parts = advance(parts, tri, u_new, p_new, dt, g, walls, t, pf.advection,
                                    budget, target, 0.05 * pf.h_min)  # fmt: skip
            if root and not pf.adapt_now:
                with timer("remesh"):
                    parts, *counts = adapt_particles(parts, tri, s, walls)
                    pending = tuple(counts)
            t += dt
            step += 1
            progress(step, t, dt, its)
    except SolverError as e:
        raise SimulationError(f"step {step + 1} (t = {t:.6g} s): {e}") from e
    finally:
        metrics_csv.close()
        if root:
            timer.write_csv(out / "timings.csv")
            if grains is not None:
                grains.save(out, t)
        solver.destroy()
    if root and case.metrics.front_length > 0 and case.output.png:
        front_plot(case, out)
    return finish(case, out, comm, timer, step, t, wall0)


def front_plot(case: Case, out: Path) -> None:
    """front.png: Z(T) of this run against the case's reference data, if any."""
    m = read_csv(out / "metrics.csv")
    ref = None
    if case.metrics.front_reference:
        ref = read_reference(Path(case.source).parent / case.metrics.front_reference)
    more = {"grain front": m["Z_grain"]} if "Z_grain" in m else None
    plot_front(out / "front.png", m["T"], m["Z"], ref, case.case.name, more=more)


def wall_velocity(x: np.ndarray, walls: WallSet, s: RemeshSettings) -> np.ndarray:
    """Normal velocity (w.n) n of the wall each particle sits on (zero off walls), for the
    free-slip Nitsche term, which constrains only u.n = w.n.

    Only the normal part is given: w is a nodal (P1) field, and a node where a moving wall
    meets a fixed one (the foot of a lifted gate on the floor) carries it into the fixed
    wall's facets too. With the whole velocity there, a gate sliding up its own line
    imposed u.n = w.n on the floor next to it and threw the water up at the gate's speed."""
    w = np.zeros_like(x)
    if walls.moving.any():
        _d, seg, c = walls.nearest(x, s.wall_tol * s.h_max)
        on = np.flatnonzero(seg >= 0)
        on = on[walls.moving[seg[on]]]
        n = left_normals(walls.a[seg[on]], walls.b[seg[on]])
        vn = np.einsum("kd,kd->k", walls.velocity(seg[on], c[on]), n)
        w[on] = vn[:, None] * n
    return w


def advance(
    parts: FluidParticles,
    tri: Triangulation,
    u_new: np.ndarray,
    p_new: np.ndarray,
    dt: float,
    g: np.ndarray,
    walls: WallSet,
    t: float,
    scheme: str,
    budget: AreaBudget,
    target_area: float | None = None,
    max_offset: float = 0.0,
) -> FluidParticles:
    """Advect the particles (eq 22), free ones ballistically, and put back on the walls those
    that went through one (Figure 9), with their velocity made tangent to it.
    ``target_area``: then the free surface is moved along its normal (at most
    ``max_offset``) so that the mesh's area after advection is that (``remesh.restore_area``)."""
    free = tri.free
    u_new[free] = parts.u[free] + dt * g
    p_new[free] = 0.0
    x_new = advect(parts.x, parts.u, u_new, dt, scheme)
    x_new[free] = advect(parts.x[free], parts.u[free], u_new[free], dt, "trapezoidal")  # exact
    area_before, budget.mesh_area = budget.mesh_area, None  # remesh_particles' for tri
    if area_before is None:
        area_before = alpha_shape.signed_areas(parts.x, tri.cells).sum()
    area_moved = alpha_shape.signed_areas(x_new, tri.cells).sum()
    budget.add(advection=area_moved - area_before)
    if target_area is not None:
        x_new += restore_area(x_new, tri.edges, tri.colours, target_area - area_moved, max_offset)
        area_corrected = alpha_shape.signed_areas(x_new, tri.cells).sum()
        budget.add(correction=area_corrected - area_moved)
        area_moved = area_corrected
    walls.move_to(t + dt)
    x_new, hit, seg = project_crossings(walls, parts.x, x_new, dt)
    if len(hit):
        n = left_normals(walls.a[seg], walls.b[seg])
        rel = u_new[hit] - walls.velocity(seg, x_new[hit])
        u_new[hit] -= np.minimum(np.einsum("kd,kd->k", rel, n), 0.0)[:, None] * n
    area_projected = alpha_shape.signed_areas(x_new, tri.cells).sum()
    budget.add(walls=area_projected - area_moved)
    budget.last_area = area_projected
    return FluidParticles(
        x=x_new,
        u=u_new,
        p=p_new,
        h=parts.h,
        ids=parts.ids,
        dudt=(u_new - parts.u) / dt,
        dpdt=(p_new - parts.p) / dt,
    )


def pfem_metrics(case: Case, t: float, msh, solver, parts, sm, comm: MPI.Comm) -> dict:
    """Diagnostics of the step's mesh and the velocities at its start."""
    n_nodes, n_cells = metrics.sizes(msh)
    if comm.rank == 0:
        tri = sm.tri
        xs = parts.x[tri.used]
        up = -np.asarray(case.physics.gravity, dtype=float)
        up = up / max(float(np.linalg.norm(up)), 1e-300)
        local = dict(
            front_x=float(xs[:, 0].max()),
            top_height=float((xs @ up).max()),  # the fluid's highest point against gravity
            n_regions=n_regions(tri.cells, parts.n),
            min_quality=float(alpha_shape.quality(parts.x, tri.cells).min()),
            n_free=len(tri.free),
            inserted=sm.inserted,
            removed=sm.removed,
        )
    else:
        local = None
    local = comm.bcast(local, root=0)
    ke = metrics.kinetic_energy(solver.fields["u_n"], case.fluid.density)
    pe = metrics.potential_energy(msh, case.fluid.density, case.physics.gravity)
    row = {
        "n_nodes": n_nodes,
        "n_cells": n_cells,
        "fluid_area": metrics.fluid_area(msh),
        "kinetic_energy": ke,
        "potential_energy": pe,
        "mechanical_energy": ke + pe,
        "max_speed": metrics.max_abs(solver.fields["u_n"]),
        **local,
    }
    a = case.metrics.front_length
    if a > 0:
        gmag = float(np.linalg.norm(case.physics.gravity))
        row["T"] = t * np.sqrt(2 * gmag / a)
        row["Z"] = (local["front_x"] - case.metrics.front_origin) / a
    return row


def n_regions(cells: np.ndarray, n: int) -> int:
    """Number of connected pieces of fluid (elements sharing a node are connected)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if len(cells) == 0:
        return 0
    i = np.repeat(cells[:, 0], 2)
    j = cells[:, 1:].ravel()
    graph = coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return len(np.unique(labels[np.unique(cells)]))


def write_state(case, out, pvd, msh, solver, ft, t, step, comm, discs=None, walls=None) -> None:
    """VTU (velocity at the start of the step, pressure) and PNG of the current mesh, with
    ``discs`` (centres, radii) and the ``walls`` (a WallSet, where they are now) drawn over
    it."""
    if pvd is None and not case.output.png:
        return
    u = solver.fields["u_n"]
    name = u.name
    u.name = "velocity"
    try:
        fields = [u, solver.p]
        g = pvd.write(t, msh, fields, ft) if pvd is not None else gather_p1(msh, fields, ft)
    finally:
        u.name = name
    if case.output.png and comm.rank == 0:
        segments = np.stack([walls.a, walls.b], axis=1) if walls is not None else None
        plot_state(
            out / f"snapshot_{step:06d}.png",
            g,
            f"{case.case.name}, t = {t:.4g} s",
            discs=discs,
            segments=segments,
        )


# -- grains alone -------------------------------------------------------------------------------
def grains_for(case: Case) -> grains_mod.Grains:
    gs = case.grains
    return grains_mod.fill_polygon(
        gs.region,
        gs.radius,
        gs.density,
        gs.polydispersity,
        count=gs.count or None,
        mass=gs.mass or None,
        seed=gs.seed,
    )


def contact_law_for(case: Case, settling: bool = False) -> grains_mod.ContactLaw:
    gs = case.grains
    return grains_mod.ContactLaw(
        mu=gs.friction,
        mu_wall=gs.wall_friction,
        tol=gs.tolerance * gs.radius,
        max_iter=gs.settle_max_iter if settling else gs.max_iter,
        method=gs.method,
    )


def grain_metrics(case: Case, g: grains_mod.Grains, walls: WallSet) -> dict:
    """Kinetic energy, overlap, and the deposit's front and height measured on the main body
    of the contact network (grains that rolled away from the pile do not count)."""
    body = grains_mod.main_body(g, 0.05 * case.grains.radius)
    yb, rb = g.y[body], g.r[body]
    front = float((yb[:, 0] + rb).max())
    height = float((yb[:, 1] + rb).max() - (yb[:, 1] - rb).min())
    row = {
        "kinetic_energy": g.kinetic_energy(),
        "max_speed": g.max_speed(),
        "max_overlap": grains_mod.max_overlap(g, walls),
        "front_grain_x": front,
        "grain_height": height,
        "main_body": int(body.sum()),
    }
    L0 = case.metrics.column_width
    if L0 > 0:
        row["runout"] = (front - case.metrics.front_origin - L0) / L0
        row["height"] = height / L0
    return row


def settle_grains(case: Case, g: grains_mod.Grains, walls: WallSet, timer: StageTimer):
    """Pack the case's grains under gravity with the walls held (``grains.settle`` with the
    case's settling settings); returns the time and steps it took."""
    gs = case.grains
    with timer("settle"):
        try:
            return grains_mod.settle(
                g,
                walls,
                np.asarray(case.physics.gravity, dtype=float),
                contact_law_for(case, settling=True),
                gs.settle_dt,
                gs.settle_speed,
                gs.settle_max_time,
            )
        except RuntimeError as e:
            raise SimulationError(f"settling: {e}") from e


def write_disc_frame(series: SeriesWriter, out: Path, t: float, g: grains_mod.Grains, **extra):
    """One VTP of the discs (radius, velocity, angular velocity and ``extra`` point data)
    added to the grains time series."""
    name = series.next_name()
    data = {"radius": g.r, "velocity": g.v, "angular_velocity": g.w, **extra}
    write_vtp_discs(out / name, g.y, data)
    series.add(t, name)


def run_grains(case: Case, out: str | Path, comm: MPI.Comm) -> RunSummary:
    """A dry granular run: grains filled into their region, settled, then stepped with NSCD
    (sub-stepped as the grains' speed requires) while the walls move. Every rank computes the
    same (deterministic) grains; rank 0 writes metrics.csv, timings.csv, grains.pvd with one
    VTP per output, and PNGs."""
    out = prepare_output(case, out, comm)
    timer = StageTimer()
    wall0 = time.perf_counter()
    gs = case.grains
    gravity = np.asarray(case.physics.gravity, dtype=float)
    walls = walls_for(case)
    with timer("dem"):
        g = grains_for(case)
    _say(comm, f"[{case.case.name}] {g.count} grains, r in [{g.r.min():.4g}, {g.r.max():.4g}] m")
    if gs.settle:
        ts, ns = settle_grains(case, g, walls, timer)
        _say(comm, f"  settled in {ts:.3g} s ({ns} steps, {timer.totals['settle']:.1f} s wall)")
    law = contact_law_for(case)
    metrics_csv = CSVWriter(out / "metrics.csv", comm)
    series = SeriesWriter(out, "grains", "vtp") if case.output.vtk and comm.rank == 0 else None
    dt, t_end = case.time.dt, case.time.end
    n_steps = math.ceil(t_end / dt - 1e-9)
    extent = None

    def output(step: int, t: float, info) -> dict:
        nonlocal extent
        with timer("output"):
            row = {"t": t, "dt": dt, "step": step, "n_grains": g.count}
            row.update(
                substeps=info.substeps if info else 0,
                iterations=info.iterations if info else 0,
                residual=info.residual if info else 0.0,
                converged=int(info.converged) if info else 1,
                contacts=info.contacts.count if info and info.contacts else 0,
                active_contacts=info.contacts.active if info and info.contacts else 0,
            )
            row.update(grain_metrics(case, g, walls))
            metrics_csv.write(row)
            if comm.rank == 0:
                speed = np.linalg.norm(g.v, axis=1)
                if series is not None:
                    write_disc_frame(series, out, t, g, speed=speed)
                if case.output.png:
                    if extent is None:  # the whole box the walls span, fixed for all frames
                        pts = np.concatenate([walls.a, walls.b, g.y])
                        lo, hi = pts.min(axis=0), pts.max(axis=0)
                        hi[1] = min(hi[1], lo[1] + 1.3 * float((g.y[:, 1] + g.r).max() - lo[1]))
                        extent = (lo[0], hi[0], lo[1], hi[1])
                    plot_discs(
                        out / f"snapshot_{step:06d}.png",
                        g.y,
                        g.r,
                        speed,
                        (walls.a, walls.b),
                        f"{case.case.name}, t = {t:.4g} s",
                        extent=extent,
                    )
        return row

    t, step, info, quiet = 0.0, 0, None, 0.0
    progress = Progress(comm, case.output.progress_every, t_end)
    try:
        output(0, t, None)
        while step < n_steps:
            step_dt = min(dt, t_end - t)
            with timer("dem"):
                info = grains_mod.advance(
                    g, step_dt, gravity, walls, law, fraction=gs.substep_fraction, timer=timer
                )
            t += step_dt
            step += 1
            if not np.isfinite(g.y).all():
                raise SimulationError(f"step {step} (t = {t:.6g} s): non-finite grain state")
            at_rest = False
            if gs.rest_speed > 0 and step % 50 == 0:  # the pile, not grains rolling away
                body = grains_mod.main_body(g, 0.05 * gs.radius)
                slow = np.sqrt(np.einsum("nd,nd->n", g.v[body], g.v[body]).mean())  # rms
                quiet = quiet + 50 * step_dt if slow < gs.rest_speed else 0.0
                at_rest = quiet >= 0.05
            if step % case.output.every == 0 or step == n_steps or at_rest:
                output(step, t, info)
            progress(step, t, step_dt, f"{info.iterations} ({info.substeps} sub-steps)")
            if at_rest:
                _say(comm, f"  at rest at t = {t:.4g} s (pile rms speed < {gs.rest_speed} m/s)")
                break
    finally:
        metrics_csv.close()
        if comm.rank == 0:
            timer.write_csv(out / "timings.csv")
            np.savez(out / "grains_final.npz", y=g.y, v=g.v, w=g.w, r=g.r, m=g.m, t=t)
    summary = finish(case, out, comm, timer, step, t, wall0)
    if case.metrics.column_width > 0:
        last = grain_metrics(case, g, walls)
        _say(comm, f"  deposit: runout {last['runout']:.3f}, height {last['height']:.3f} (/ L0)")
    return summary


# -- grains in the fluid ------------------------------------------------------------------------
class GrainPhase:
    """The grains of a coupled PFEM-DEM run and their exchange with the fluid.

    Rank 0 holds the grains, as it holds the fluid particles; the nodal exchange fields are
    scattered to the fluid solver's ranks through the particle maps. Per step: ``exchange``
    projects the grains on the new mesh and hands eps, K, v_hat, phi and v to the solver
    (Figure 4, "project grains"); after the fluid solve ``advance`` takes the fluid force on
    each grain and runs the sub-stepped NSCD step with it ("solve contacts", "advect"). The
    contact force of that step is kept as F_c^n of eq (20) for the next prediction.
    """

    def __init__(self, case: Case, comm: MPI.Comm, timer: StageTimer, out: Path):
        self.case, self.comm, self.timer, self.out = case, comm, timer, out
        self.root = comm.rank == 0
        self.gs = case.grains
        self.gravity = np.asarray(case.physics.gravity, dtype=float)
        self.law = contact_law_for(case)
        # the third law's scale: the buoyancy of every grain immersed (set with the grains)
        self.force_scale = 0.0
        self.g = grains_for(case) if self.root else None
        n = self.g.count if self.root else 0
        self.f_contact = np.zeros((n, 2))
        self.f_fluid = np.zeros((n, 2))
        self.ex: coupling.Exchange | None = None
        self.info: grains_mod.AdvanceInfo | None = None
        self.balance = 0.0  # largest |what the fluid gets + what the grains get| / force scale
        self.volume0: float | None = None  # fluid volume of the first output
        self.series = SeriesWriter(out, "grains", "vtp") if case.output.vtk and self.root else None
        if self.root:
            r = self.g.r
            g_abs = float(np.linalg.norm(self.gravity))
            self.force_scale = case.fluid.density * g_abs * float(np.pi * (r**2).sum())
            _say(comm, f"  {n} grains, r in [{r.min():.4g}, {r.max():.4g}] m, {self.gs.drag} drag")

    def settle(self, walls: WallSet) -> None:
        """Pack the grains under gravity with the walls held, before t = 0 (dry)."""
        if not self.gs.settle or not self.root:
            return
        ts, ns = settle_grains(self.case, self.g, walls, self.timer)
        _say(self.comm, f"  grains settled in {ts:.3g} s ({ns} steps)")
        # at rest the contacts carry the grains' weight: F_c^0 of eq (20)
        self.f_contact = -self.g.m[:, None] * self.gravity

    def exchange(self, parts, tri, dt: float, vmap, qmap, solver) -> None:
        """Project the grains on this step's mesh and set the solver's exchange fields."""
        with self.timer("coupling"):
            f = None
            if self.root:
                g = self.g
                self.ex = coupling.grain_exchange(
                    g.y,
                    g.r,
                    g.m,
                    g.v,
                    self.f_contact,
                    parts.x,
                    tri.cells,
                    parts.u,
                    self.case.fluid.density,
                    self.case.fluid.viscosity,
                    dt,
                    self.gravity,
                    eps_min=self.gs.eps_min,
                    scheme=self.gs.drag,
                )
                f = self.ex.fields
            for name in ("eps", "K", "phi", "kappa", "v_hat", "q", "v"):
                m = vmap if name in ("v_hat", "q", "v") else qmap
                m.to_function(f[name] if f else None, solver.fields[name])

    def advance(self, parts, tri, u_new: np.ndarray, p_new: np.ndarray, dt: float, walls):
        """Rank 0: the fluid force on each grain from the solved u, p, Newton's third law
        checked against what the fluid received, then the NSCD step over dt with it."""
        g = self.g
        F, imbalance, self.f_contact, self.info = step_grains_in_fluid(
            g, self.ex, parts.x, tri.cells, parts.u, u_new, p_new, dt, self.gravity, walls,
            self.law, self.gs.substep_fraction, self.timer, self.force_scale,
        )  # fmt: skip
        self.balance = max(self.balance, imbalance)
        if not np.isfinite(g.y).all() or not np.isfinite(g.v).all():
            raise SimulationError(f"t = {walls.t:.6g} s: non-finite grain state")
        self.f_fluid = F

    def metrics(self, t: float, parts, tri, mesh_area: float, walls: WallSet) -> dict:
        """Grain columns of metrics.csv (computed on rank 0, the same on every rank)."""
        row = None
        if self.root:
            g, gs = self.g, self.gs
            ov = coupling.mesh_overlaps(g.y, g.r, parts.x, tri.cells)
            immersed = float(ov.area.sum())
            bottom = g.y[:, 1] - g.r
            floor = bottom <= bottom.min() + 2.0 * gs.radius  # the layer along the floor
            info = self.info
            row = {
                "fluid_volume": mesh_area - immersed,
                "immersed_grain_area": immersed,
                "front_fluid_x": float(parts.x[tri.used, 0].max()),
                "front_grain_x": float((g.y[floor, 0] + g.r[floor]).max()),
                "grain_kinetic_energy": g.kinetic_energy(),
                "grain_max_speed": g.max_speed(),
                "max_overlap": grains_mod.max_overlap(g, walls),
                "contacts": info.contacts.count if info and info.contacts else 0,
                "substeps": info.substeps if info else 0,
                "dem_iterations": info.iterations if info else 0,
                "dem_converged": int(info.converged) if info else 1,
                "third_law_error": self.balance,
                "eps_overshoot": self.ex.overshoot if self.ex else 0,
            }
            a = self.case.metrics.front_length
            if a > 0:
                row["Z_grain"] = (row["front_grain_x"] - self.case.metrics.front_origin) / a
        row = self.comm.bcast(row, root=0)
        self.balance = 0.0
        if self.volume0 is None:
            self.volume0 = row["fluid_volume"]
        row["fluid_volume_change"] = row["fluid_volume"] / self.volume0 - 1.0
        return row

    def write(self, t: float):
        """Rank 0: one VTP of the discs in the grains series; returns (centres, radii)."""
        g = self.g
        if self.series is not None:
            with self.timer("output"):
                write_disc_frame(self.series, self.out, t, g, fluid_force=self.f_fluid)
        return g.y, g.r

    def save(self, out: Path, t: float) -> None:
        g = self.g
        np.savez(out / "grains_final.npz", y=g.y, v=g.v, w=g.w, r=g.r, m=g.m, t=t)


def step_grains_in_fluid(
    g: grains_mod.Grains,
    ex: coupling.Exchange,
    x: np.ndarray,
    cells: np.ndarray,
    u_n: np.ndarray,
    u: np.ndarray,
    p: np.ndarray,
    dt: float,
    gravity: np.ndarray,
    walls: WallSet | None,
    law: grains_mod.ContactLaw,
    fraction: float = 0.1,
    timer: StageTimer | None = None,
    force_scale: float = 0.0,
):
    """After the fluid solve (u, p on the nodes x, cells of the exchange ``ex``; u_n the
    velocity the explicit scheme's drag used): the fluid force on each grain, the relative
    mismatch of Newton's third law against what the fluid received, then the sub-stepped NSCD
    step over dt with that force. Returns (F, mismatch, contact force of the step, advance
    info); the contact force is m dv/dt - m g - F, the F_c^n of eq (20) for the next step.

    The mismatch is relative to the larger of sum |F| and ``force_scale`` (the run passes the
    buoyancy of all its grains immersed): while the grains only graze the water (a landslide
    before it enters) the forces are 1e-16 N and their round-off, 1e-17 N, is not a
    relative error of 50%."""
    timer = timer or StageTimer()
    with timer("coupling"):
        u_drag = u_n if ex.scheme == "explicit" else u
        gp = coupling.nodal_gradient(x, cells, p, ex.mass)
        F = coupling.fluid_force_on_grains(ex, x, cells, u_drag, p, gp)
        back = coupling.force_on_fluid(ex, x, cells, u_drag, p, gp)
        scale = max(float(np.abs(F).sum()), force_scale)
        mismatch = float(np.abs(back + F.sum(axis=0)).max()) / scale if scale > 0 else 0.0
    with timer("dem"):
        v0 = g.v.copy()
        info = grains_mod.advance(g, dt, gravity, walls, law, force=F, fraction=fraction,
                                  timer=timer)  # fmt: skip
    m = g.m[:, None]
    return F, mismatch, m * (g.v - v0) / dt - m * np.asarray(gravity) - F, info


def march_fixed_mesh(
    solver: FluidSolver,
    g: grains_mod.Grains,
    dt: float,
    n_steps: int,
    gravity,
    walls: WallSet | None = None,
    law: grains_mod.ContactLaw | None = None,
    scheme: str = "semi-implicit",
    blow_up: float = 1e3,
) -> list[dict]:
    """Grains coupled to the fluid on the solver's present (fixed) mesh, serial: the
    exchange, fluid solve and NSCD step of ``GrainPhase`` without remeshing or advection
    of the fluid. Returns one row per step (largest fluid and grain speeds, the fluid force
    on the grains); stops early, with ``blown_up`` set in the last row, once a speed
    exceeds ``blow_up`` or the solve fails. For verification and stability studies."""
    x = solver.Q.tabulate_dof_coordinates()[:, : solver.gdim]
    cells = solver.Q.dofmap.list
    if not np.array_equal(solver.V.dofmap.list, cells):
        raise ValueError("velocity and pressure spaces must share one node numbering")
    pr = solver.properties
    f_contact = np.zeros_like(g.v)
    rows = []
    for n in range(n_steps):
        u_n = solver.fields["u_n"].x.array.reshape(-1, solver.gdim).copy()
        ex = coupling.grain_exchange(
            g.y, g.r, g.m, g.v, f_contact, x, cells, u_n, pr.density, pr.viscosity, dt, gravity,
            scheme=scheme,
        )  # fmt: skip
        for name, arr in ex.fields.items():
            solver.fields[name].x.array[:] = np.ravel(arr)
        try:
            solver.assemble(dt)
            solver.solve_linear()
        except SolverError:
            rows.append({"step": n + 1, "blown_up": True})
            break
        u = solver.u.x.array.reshape(-1, solver.gdim)
        F, _, f_contact, _ = step_grains_in_fluid(
            g, ex, x, cells, u_n, u, solver.p.x.array, dt, gravity, walls,
            law or grains_mod.ContactLaw(),
        )  # fmt: skip
        solver.fields["u_n"].x.array[:] = solver.u.x.array
        umax = float(np.abs(u).max())
        row = {
            "step": n + 1,
            "fluid_max_speed": umax,
            "grain_max_speed": g.max_speed(),
            "force": F.sum(axis=0),
            "grain_velocity": g.v.copy(),
            "fluid_at_grains": coupling.grain_averages(ex.ov, x, cells, u, g.count),
            "blown_up": not (umax < blow_up and g.max_speed() < blow_up),
        }
        rows.append(row)
        if row["blown_up"]:
            break
    return rows
