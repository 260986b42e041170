"""The dry granular run: grains filled into their region, settled, then stepped with NSCD
(sub-stepped as the grains' speed requires) while the walls move or are removed.

Every rank computes the same (deterministic) grains; with ``contacts.spread`` on several
ranks each rank steps the grains of its region (``dem.distributed``) after the settling, and
the grains are gathered on every rank only at outputs and rest checks. Rank 0 writes
metrics.csv, timings.csv, grains.pvd with one VTP per output, PNGs and grains_final.npz.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.case import Case
from pfemdem_fenicsx.dem import distributed, parts
from pfemdem_fenicsx.dem.contacts import max_overlap
from pfemdem_fenicsx.dem.grains import Grains, main_body
from pfemdem_fenicsx.dem.step import AdvanceInfo, advance
from pfemdem_fenicsx.errors import SimulationError
from pfemdem_fenicsx.io import CSVWriter, SeriesWriter, plot_discs, write_disc_frame
from pfemdem_fenicsx.run import limits
from pfemdem_fenicsx.run.build import contact_law_for, grains_for, settle_grains, walls_for
from pfemdem_fenicsx.run.progress import Progress, RunSummary, finish, prepare_output, say
from pfemdem_fenicsx.timing import StageTimer


class RestDetector:
    """Whether the pile has come to rest: every ``rest.check_every`` steps the rms
    speed of the main body (``metrics.main_body_gap``; not the grains that rolled away) is
    compared with ``rest.speed``, and the pile is at rest once it has stayed below
    it for ``rest.hold`` seconds. Off when rest_speed is 0."""

    def __init__(self, case: Case):
        rest = case.rest
        self.speed, self.every, self.hold = rest.speed, rest.check_every, rest.hold
        self.gap = case.metrics.main_body_gap * case.grains.radius
        self.quiet = 0.0

    def due(self, step: int) -> bool:
        """Whether ``step`` is one the detector looks at."""
        return self.speed > 0 and step % self.every == 0

    def __call__(self, g: Grains, step: int, dt: float) -> bool:
        if not self.due(step):
            return False
        body = main_body(g, self.gap)
        slow = np.sqrt(np.einsum("nd,nd->n", g.v[body], g.v[body]).mean())  # rms
        self.quiet = self.quiet + self.every * dt if slow < self.speed else 0.0
        return self.quiet >= self.hold


class DiscOutput:
    """metrics.csv, the grains' VTP series and PNGs of a dry run (rank 0 writes)."""

    def __init__(self, case: Case, out: Path, comm: MPI.Comm, timer: StageTimer, walls):
        self.case, self.out, self.comm, self.timer, self.walls = case, out, comm, timer, walls
        self.csv = CSVWriter(out / "metrics.csv", comm)
        vtk = case.output.vtk and comm.rank == 0
        self.series = SeriesWriter(out, "grains", "vtp") if vtk else None
        self.extent = None

    def write(self, step: int, t: float, dt: float, g: Grains, info) -> None:
        with self.timer("output"):
            row = {"t": t, "dt": dt, "step": step, "n_grains": g.count}
            row.update(
                substeps=info.substeps if info else 0,
                iterations=info.iterations if info else 0,
                residual=info.residual if info else 0.0,
                converged=int(info.converged) if info else 1,
                contacts=info.contacts.count if info and info.contacts else 0,
                active_contacts=info.contacts.active if info and info.contacts else 0,
            )
            row.update(grain_metrics(self.case, g, self.walls))
            self.csv.write(row)
            if self.comm.rank == 0:
                self._files(step, t, g)

    def _files(self, step: int, t: float, g: Grains) -> None:
        walls, speed = self.walls, np.linalg.norm(g.v, axis=1)
        if self.series is not None:
            data = {"radius": g.r, "velocity": g.v, "angular_velocity": g.w, "speed": speed}
            write_disc_frame(self.series, self.out, t, g.y, data)
        if not self.case.output.png:
            return
        if self.extent is None:  # the whole box the walls span, fixed for all frames
            pts = np.concatenate([walls.a, walls.b, g.y])
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            hi[1] = min(hi[1], lo[1] + 1.3 * float((g.y[:, 1] + g.r).max() - lo[1]))
            self.extent = (lo[0], hi[0], lo[1], hi[1])
        plot_discs(self.out / f"snapshot_{step:06d}.png", g.y, g.r, speed, (walls.a, walls.b),
                   f"{self.case.case.name}, t = {t:.4g} s", extent=self.extent)  # fmt: skip


class SpreadGrains:
    """The grains of a dry run spread over the ranks (``contacts.spread``): each rank steps
    its own; ``gather`` brings every grain's state back into each rank's copy (collective)."""

    def __init__(self, comm: MPI.Comm, g: Grains, case: Case):
        self.comm, self.fraction = comm, case.contacts.substep_fraction
        rebalance = case.pfem.rebalance if case.pfem is not None else 0.1
        self.part = parts.spread_grains(comm, g if comm.rank == 0 else None,
                                        rebalance=rebalance)  # fmt: skip

    def advance(self, t: float, dt: float, gravity, walls, law, timer) -> AdvanceInfo:
        """One step of the spread grains; its contacts are counted over all ranks (the
        returned info's ``contacts`` holds the counts only)."""
        info = distributed.advance_part(self.comm, self.part, t, dt, gravity, walls, law,
                                        fraction=self.fraction, timer=timer)  # fmt: skip
        c = info.contacts
        count = self.comm.allreduce(c.count if c is not None else 0)
        active = self.comm.allreduce(c.active if c is not None else 0)
        return dataclasses.replace(info, contacts=_Counts(count, active))

    def gather(self, g: Grains) -> None:
        """Every rank's own grains into ``g`` (rows in id order) on every rank."""
        out = self.comm.bcast(parts.gather_grains(self.comm, self.part), root=0)
        g.y[:], g.v[:], g.w[:] = out["y"], out["v"], out["w"]


@dataclasses.dataclass
class _Counts:
    """A spread step's contacts, counted over the ranks."""

    count: int
    active: int


def run_grains(case: Case, out: str | Path, comm: MPI.Comm) -> RunSummary:
    """A dry granular run to ``time.end`` (or until the pile is at rest)."""
    out = prepare_output(case, out, comm)
    timer = StageTimer()
    wall0 = time.perf_counter()
    gravity = np.asarray(case.physics.gravity, dtype=float)
    walls = walls_for(case)
    with timer("dem"):
        g = grains_for(case)
    say(comm, f"[{case.case.name}] {g.count} grains, r in [{g.r.min():.4g}, {g.r.max():.4g}] m")
    for warning in limits.case_warnings(case):
        say(comm, f"warning: {warning}")
    if case.packing.settle:
        ts, ns = settle_grains(case, g, walls, timer, comm)
        wall = f"{timer.totals['settle']:.1f} s wall"
        how = f"settled in {ts:.3g} s ({ns} steps, {wall})" if ns else (
            f"held at rest by static forces ({wall})")  # fmt: skip
        say(comm, f"  {how}")
    law = contact_law_for(case)
    spread = None
    if case.contacts.spread and comm.size > 1:
        with timer("dem"):
            spread = SpreadGrains(comm, g, case)
    output = DiscOutput(case, out, comm, timer, walls)
    at_rest = RestDetector(case)
    dt, t_end = case.time.dt, case.time.end
    n_steps = math.ceil(t_end / dt - 1e-9)
    t, step, info = 0.0, 0, None
    progress = Progress(comm, case.output.progress_every, t_end)
    try:
        output.write(0, t, dt, g, None)
        while step < n_steps:
            step_dt = min(dt, t_end - t)
            with timer("dem"):
                if spread is not None:
                    info = spread.advance(t, step_dt, gravity, walls, law, timer)
                else:
                    info = advance(g, t, step_dt, gravity, walls, law, timer=timer,
                                   fraction=case.contacts.substep_fraction)  # fmt: skip
            t += step_dt
            step += 1
            at_output = step % case.output.every == 0 or step == n_steps
            if spread is not None and (at_output or at_rest.due(step)):
                with timer("dem"):
                    spread.gather(g)
            if not np.isfinite(g.y).all():
                raise SimulationError(f"step {step} (t = {t:.6g} s): non-finite grain state")
            rest = at_rest(g, step, step_dt)
            if at_output or rest:
                output.write(step, t, dt, g, info)
            progress(step, t, step_dt, f"{info.iterations} ({info.substeps} sub-steps)")
            if rest:
                say(comm, f"  at rest at t = {t:.4g} s (pile rms speed < {case.rest.speed} m/s)")
                break
    finally:
        output.csv.close()
        if comm.rank == 0:
            timer.write_csv(out / "timings.csv")
            np.savez(out / "grains_final.npz", y=g.y, v=g.v, w=g.w, r=g.r, m=g.m, t=t)
    summary = finish(case, out, comm, timer, step, t, wall0)
    if case.metrics.column_width > 0:
        last = grain_metrics(case, g, walls)
        say(comm, f"  deposit: runout {last['runout']:.3f}, height {last['height']:.3f} (/ L0)")
    return summary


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
