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
from pathlib import Path

from mpi4py import MPI

import numpy as np

from . import metrics
from .case import Case
from .fluid import FluidProperties, FluidSolver, SolverError, SolverSettings
from .io import CSVWriter, PVDWriter, gather_p1, plot_state
from .mesh import disc_vertices, polygon_mesh
from .tags import Boundary
from .timing import StageTimer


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


def fluid_solver_for(case: Case, comm: MPI.Comm) -> FluidSolver:
    props = FluidProperties(
        density=case.fluid.density,
        viscosity=case.fluid.viscosity,
        gravity=tuple(case.physics.gravity),
        surface_tension=case.fluid.surface_tension,
        p0=case.fluid.p0,
    )
    s = case.solver
    settings = SolverSettings(
        kind=s.kind,
        rtol=s.rtol,
        max_it=s.max_it,
        nitsche_beta=s.nitsche_beta,
        implicit_tension=s.implicit_tension,
    )
    return FluidSolver(comm, props, settings)


def _say(comm: MPI.Comm, msg: str) -> None:
    if comm.rank == 0:
        print(msg, flush=True)


def run_case(case: Case, out: str | Path, comm: MPI.Comm) -> RunSummary:
    """Run ``case`` writing metrics.csv, timings.csv, ParaView files and PNGs into ``out``."""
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
    last_report = time.perf_counter()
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
            now = time.perf_counter()
            if case.output.progress_every and now - last_report >= case.output.progress_every:
                last_report = now
                el = now - wall0
                eta = el / step * (n_steps - step)
                _say(
                    comm,
                    f"  step {step}/{n_steps}  t = {t:.4g} s  its = {its}  "
                    f"{1e3 * el / step:.1f} ms/step  ETA {eta:.0f} s",
                )
    except SolverError as e:
        raise SimulationError(f"step {step + 1} (t = {t:.6g} s): {e}") from e
    finally:
        metrics_csv.close()
        if comm.rank == 0:
            timer.write_csv(out / "timings.csv")
        solver.destroy()
    wall = time.perf_counter() - wall0
    _say(
        comm, f"[{case.case.name}] {step} steps to t = {t:.6g} s in {wall:.2f} s\n" + timer.table()
    )
    return RunSummary(steps=step, t=t, wall_s=wall, out=out)
