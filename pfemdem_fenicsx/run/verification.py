"""Verification runs on a fixed mesh: the fluid alone on a case's domain (the hydrostatic
tank, Poiseuille flow, the static droplet), and grains coupled to the fluid without
remeshing (``march_fixed_mesh``: the settling grain, the drag's stability).

Both are the PFEM-DEM step without its Lagrangian parts, so that the fluid solver and the
coupling can be checked against analytic solutions on a mesh that does not move.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

from mpi4py import MPI

import dolfinx
import numpy as np

from pfemdem_fenicsx import coupling
from pfemdem_fenicsx.case import Case
from pfemdem_fenicsx.coupling import overlaps
from pfemdem_fenicsx.dem.grains import Grains
from pfemdem_fenicsx.dem.step import ContactLaw
from pfemdem_fenicsx.errors import SimulationError
from pfemdem_fenicsx.fluid import metrics
from pfemdem_fenicsx.fluid.linear import SolverError
from pfemdem_fenicsx.fluid.solver import FREE_TAGS, OPEN_TAGS, FluidSolver
from pfemdem_fenicsx.io import CSVWriter, PVDWriter, gather_p1, plot_state
from pfemdem_fenicsx.pfem.alpha_shape import boundary_edges, orient
from pfemdem_fenicsx.pfem.friction import wall_friction
from pfemdem_fenicsx.pfem.mesh import boundary_edge_dofs
from pfemdem_fenicsx.pfem.walls import Wall, WallSet
from pfemdem_fenicsx.run.build import domain_mesh, fluid_solver_for, newton_note
from pfemdem_fenicsx.run.progress import Progress, RunSummary, finish, prepare_output, say
from pfemdem_fenicsx.timing import StageTimer


def run_fixed_mesh(case: Case, out: str | Path, comm: MPI.Comm, residual=None) -> RunSummary:
    """The fluid alone on the case's fixed domain (implicit Euler, no advection), writing
    metrics.csv, timings.csv, ParaView files and PNGs into ``out``; ``residual``: the weak
    form, if not the case's."""
    out = prepare_output(case, out, comm)
    timer = StageTimer()
    wall0 = time.perf_counter()
    with timer("remesh"):
        msh, ft = domain_mesh(case, comm)
    with timer("assembly"):
        solver = fluid_solver_for(case, comm, residual)
        solver.set_mesh(msh, ft)
    n_nodes, n_cells = metrics.sizes(msh)
    say(comm, f"[{case.case.name}] mesh: {n_nodes} nodes, {n_cells} cells, {comm.size} rank(s)")
    note = newton_note(case, solver)
    if note:
        say(comm, note)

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
                    **({"newton_iterations": solver.newton_iterations} if solver.newton else {}),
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

    friction = rough_walls(case, solver, msh, comm)
    t, step, its = 0.0, 0, 0
    progress = Progress(comm, case.output.progress_every, t_end)
    try:
        output(0, t, 0)
        while step < n_steps:
            step_dt = min(dt, t_end - t) if step == n_steps - 1 else dt
            if friction is not None:
                with timer("setup"):
                    friction()
            with timer("assembly"):
                solver.assemble(step_dt)
            with timer("solve"):
                its = solver.solve_linear()
            solver.fields["u_n"].x.array[:] = solver.u.x.array
            t += step_dt
            step += 1
            if step % case.output.every == 0 or step == n_steps:
                output(step, t, its)
            progress(
                step,
                t,
                step_dt,
                f"{its} in {solver.newton_iterations} Newton" if solver.newton else its,
            )
    except SolverError as e:
        raise SimulationError(f"step {step + 1} (t = {t:.6g} s): {e}") from e
    finally:
        metrics_csv.close()
        if comm.rank == 0:
            timer.write_csv(out / "timings.csv")
        solver.destroy()
    return finish(case, out, comm, timer, step, t, wall0)


def rough_walls(case: Case, solver: FluidSolver, msh, comm: MPI.Comm):
    """For a domain with ``domain.manning``: a function that sets the solver's friction
    coefficient k_wall from the velocity at the start of the step (``pfem.friction``, the
    depth over each rough edge measured across this rank's part of the mesh; so one rank).
    None without."""
    d = case.domain
    if not any(n > 0 for n in d.manning):
        return None
    if comm.size > 1:
        raise SimulationError("domain.manning: a fixed-mesh run with rough walls takes one rank")
    verts = np.asarray(d.vertices, dtype=float)
    walls = WallSet([Wall(f"edge {i}", np.stack([verts[i], verts[(i + 1) % len(verts)]]),
                          manning=float(n))
                     for i, n in enumerate(d.manning) if d.boundaries[i] == "wall"])  # fmt: skip
    x = solver.Q.tabulate_dof_coordinates()[:, : solver.gdim]
    edges = boundary_edge_dofs(msh, solver.Q)
    nodes = np.unique(edges)
    tol = 1e-6 * case.mesh.h
    pr = solver.properties
    g = float(np.linalg.norm(pr.gravity))

    def update() -> None:
        u = solver.fields["u_n"].x.array.reshape(-1, solver.gdim)
        k = wall_friction(x, u, nodes, edges, walls, tol, pr.density, g, case.mesh.h)
        solver.fields["k_wall"].x.array[:] = k

    return update


def march_fixed_mesh(
    solver: FluidSolver,
    g: Grains,
    dt: float,
    n_steps: int,
    gravity,
    walls: WallSet | None = None,
    law: ContactLaw | None = None,
    blow_up: float = 1e3,
    closure: coupling.Closure = coupling.PAPER,
) -> list[dict]:
    """Grains coupled to the fluid on the solver's present (fixed) mesh, serial: the
    exchange, fluid solve and NSCD step of ``GrainPhase`` without remeshing or advection
    of the fluid, with the exchange's ``closure``. Returns one row per step (largest fluid
    and grain speeds, the fluid force on the grains); stops early, with ``blown_up`` set in
    the last row, once a speed exceeds ``blow_up`` or the solve fails.
    For verification and stability studies."""
    x = solver.Q.tabulate_dof_coordinates()[:, : solver.gdim]
    cells = solver.Q.dofmap.list
    if not np.array_equal(solver.V.dofmap.list, cells):
        raise ValueError("velocity and pressure spaces must share one node numbering")
    surface = outflow_edges(solver, x, cells)
    pr = solver.properties
    f_contact = np.zeros_like(g.v)
    age = np.zeros(g.count)  # time in the fluid, for the self-induced correction
    rows = []
    for n in range(n_steps):
        u_n = solver.fields["u_n"].x.array.reshape(-1, solver.gdim).copy()
        ex = coupling.grain_exchange(
            g.y, g.r, g.m, g.v, f_contact, x, cells, u_n, pr.density, pr.viscosity, dt, gravity,
            closure=closure, age=age,
        )  # fmt: skip
        age = np.where(ex.volume > 0, age + dt, 0.0)
        for name, arr in ex.fields.items():
            solver.fields[name].x.array[:] = np.ravel(arr)
        try:
            solver.assemble(dt)
            solver.solve_linear()
        except SolverError:
            rows.append({"step": n + 1, "blown_up": True})
            break
        u = solver.u.x.array.reshape(-1, solver.gdim)
        F, _, f_contact, _ = coupling.step_grains_in_fluid(
            g, ex, x, cells, u_n, u, solver.p.x.array, n * dt, dt, gravity, walls,
            law or ContactLaw(), surface=surface,
        )  # fmt: skip
        solver.fields["u_n"].x.array[:] = solver.u.x.array
        umax = float(np.abs(u).max())
        row = {
            "step": n + 1,
            "fluid_max_speed": umax,
            "grain_max_speed": g.max_speed(),
            "force": F.sum(axis=0),
            "grain_velocity": g.v.copy(),
            "fluid_at_grains": overlaps.grain_averages(ex.ov, x, cells, u, g.count),
            "beta_m": ex.beta_m.copy(),
            "blown_up": not (umax < blow_up and g.max_speed() < blow_up),
        }
        rows.append(row)
        if row["blown_up"]:
            break
    return rows


def outflow_edges(solver: FluidSolver, x: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """The solver's free-surface and open boundary facets (the forms' ``ds_outflow``) as
    edges in its dof numbering, fluid on their left (one rank, triangles)."""
    ft = solver.facet_tags
    if ft is None:
        return np.empty((0, 2), dtype=np.int64)
    facets = ft.indices[np.isin(ft.values, FREE_TAGS + OPEN_TAGS)]
    nodes = dolfinx.mesh.entities_to_geometry(solver.msh, 1, facets)
    tagged = np.sort(metrics.node_to_dof(solver.Q)[nodes], axis=1)
    edges, _ = boundary_edges(orient(x, np.asarray(cells, dtype=np.int64)))
    key = np.sort(edges, axis=1)
    n = len(x)
    keep = np.isin(key[:, 0] * n + key[:, 1], tagged[:, 0] * n + tagged[:, 1])
    return edges[keep]
