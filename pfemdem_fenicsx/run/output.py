"""What a run reports: progress lines, the metrics.csv rows, the area budget, the volume
target of the correction, ParaView files and PNGs, the cost table.

Everything is collective unless its docstring says "rank 0": the arrays of the particles,
the triangulation and the grains live on rank 0 (``None`` on the others), and the numbers
made from them are broadcast so that every rank writes the same row.
"""

from __future__ import annotations

from pathlib import Path

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.case import Case
from pfemdem_fenicsx.dem.contacts import max_overlap
from pfemdem_fenicsx.dem.grains import Grains, main_body
from pfemdem_fenicsx.fluid import metrics
from pfemdem_fenicsx.io import (
    CSVWriter,
    PVDWriter,
    gather_p1,
    plot_front,
    plot_state,
    read_csv,
    read_reference,
)
from pfemdem_fenicsx.pfem import alpha_shape
from pfemdem_fenicsx.pfem.budget import BUDGET_TERMS, AreaBudget
from pfemdem_fenicsx.pfem.surface import surface_elevation
from pfemdem_fenicsx.run.progress import on_root
from pfemdem_fenicsx.tags import Boundary
from pfemdem_fenicsx.timing import StageTimer


# -- rows of metrics.csv -------------------------------------------------------------------------
def pfem_metrics(case: Case, t: float, msh, solver, parts, tri, counts, comm: MPI.Comm) -> dict:
    """Diagnostics of the step's mesh and the velocities at its start; ``parts``, ``tri`` and
    ``counts`` (inserted, removed) are rank 0's."""

    def of_cloud():
        xs = parts.x[tri.used]
        up = -np.asarray(case.physics.gravity, dtype=float)
        up = up / max(float(np.linalg.norm(up)), 1e-300)
        return dict(
            front_x=float(xs[:, 0].max()),
            top_height=float((xs @ up).max()),  # the fluid's highest point against gravity
            n_regions=alpha_shape.n_regions(tri.cells, parts.n),
            min_quality=float(alpha_shape.quality(parts.x, tri.cells).min()),
            n_free=len(tri.free),
            inserted=counts[0],
            removed=counts[1],
        )

    local = comm.bcast(on_root(comm, of_cloud), root=0)
    n_nodes, n_cells = metrics.sizes(msh)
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


def grain_metrics(case: Case, g: Grains, walls) -> dict:
    """Kinetic energy, overlap, and the deposit's front and height measured on the main body
    of the contact network (grains within ``metrics.main_body_gap`` mean radii of one
    another; grains that rolled away from the pile do not count)."""
    body = main_body(g, case.metrics.main_body_gap * case.grains.radius)
    yb, rb = g.y[body], g.r[body]
    front = float((yb[:, 0] + rb).max())
    height = float((yb[:, 1] + rb).max() - (yb[:, 1] - rb).min())
    row = {
        "kinetic_energy": g.kinetic_energy(),
        "max_speed": g.max_speed(),
        "max_overlap": max_overlap(g, walls),
        "front_grain_x": front,
        "grain_height": height,
        "main_body": int(body.sum()),
    }
    L0 = case.metrics.column_width
    if L0 > 0:
        row["runout"] = (front - case.metrics.front_origin - L0) / L0
        row["height"] = height / L0
    return row


# -- the outputs of a PFEM run -------------------------------------------------------------------
class PFEMOutput:
    """metrics.csv, fluid.pvd and the PNGs of a PFEM run (collective; rank 0 writes), for the
    run's fluid solver, area budget, grains (or None) and walls."""

    def __init__(self, case: Case, out: Path, comm: MPI.Comm, timer: StageTimer, solver,
                 budget: AreaBudget, grains, walls):  # fmt: skip
        self.case, self.out, self.comm, self.timer = case, out, comm, timer
        self.solver, self.budget, self.grains, self.walls = solver, budget, grains, walls
        self.csv = CSVWriter(out / "metrics.csv", comm)
        self.gauges = CSVWriter(out / "gauges.csv", comm) if case.gauges else None
        self.pvd = PVDWriter(out, "fluid", comm) if case.output.vtk else None
        self.area0: float | None = None

    def due(self, step: int, done: bool) -> bool:
        return step % self.case.output.every == 0 or done

    def write(self, s, fe) -> None:
        """One row of metrics.csv and, as the case asks, a VTU and a PNG of the step's mesh
        (the velocity at the start of the step), with the grains and walls drawn. ``s`` is
        the loop's state (t, dt, step, iterations; rank 0: the particles, the
        triangulation and the adaptation's counts), ``fe`` the step's mesh (msh, ft)."""
        comm, solver, budget, grains = self.comm, self.solver, self.budget, self.grains
        with self.timer("output"):
            area = metrics.fluid_area(fe.msh)
            self.area0 = area if self.area0 is None else self.area0
            counts = (s.inserted, s.removed)
            row = pfem_metrics(self.case, s.t, fe.msh, solver, s.parts, s.tri, counts, comm)
            shares = on_root(comm, lambda: {f"area_{k}": getattr(budget, k) / self.area0
                                            for k in BUDGET_TERMS})  # fmt: skip
            row = {
                "t": s.t,
                "dt": s.dt,
                "step": s.step,
                **row,
                "area_change": area / self.area0 - 1,
                **comm.bcast(shares, root=0),
                "iterations": s.iterations,
                "fallbacks": solver.fallbacks,
            }
            discs = None
            if grains is not None:
                row.update(grains.metrics(s.parts, s.tri, area, self.walls))
                discs = on_root(comm, grains.write, s.t)
            self.csv.write(row)
            write_state(self.case, self.out, self.pvd, fe.msh, solver, fe.ft, s.t, s.step, comm,
                        discs, self.walls)  # fmt: skip

    def write_gauges(self, s, done: bool) -> None:
        """A row of gauges.csv every ``output.gauges_every`` steps and at the end."""
        if self.gauges is not None and (s.step % self.case.output.gauges_every == 0 or done):
            with self.timer("output"):
                self.gauges.write(self.gauge_row(s))

    def gauge_row(self, s) -> dict:
        """A row of gauges.csv: the free surface's height at each gauge (rank 0's mesh)."""
        gauges = self.case.gauges

        def heights():
            free = s.tri.edges[s.tri.colours == Boundary.FREE_SURFACE]
            return surface_elevation(s.parts.x, free, [gg.x for gg in gauges])

        h = self.comm.bcast(on_root(self.comm, heights), root=0)
        return {"t": s.t, "step": s.step, **{gg.name: float(v) for gg, v in zip(gauges, h)}}

    def close(self) -> None:
        self.csv.close()
        if self.gauges is not None:
            self.gauges.close()

    def front_plot(self) -> None:
        """Rank 0: front.png, Z(T) of this run against the case's reference data, if any."""
        case, out = self.case, self.out
        if not (case.metrics.front_length > 0 and case.output.png):
            return
        m = read_csv(out / "metrics.csv")
        ref = None
        if case.metrics.front_reference:
            ref = read_reference(Path(case.source).parent / case.metrics.front_reference)
        more = {"grain front": m["Z_grain"]} if "Z_grain" in m else None
        plot_front(out / "front.png", m["T"], m["Z"], ref, case.case.name, more=more)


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
