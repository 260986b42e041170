"""Everything a PFEM run writes besides its checkpoint: metrics.csv, gauges.csv, the ParaView
series of the fluid and the grains, the PNGs, timings.csv, grains_final.npz, front.png and
gauges.png.

The output asks each phase for its columns (``columns(fe)``) and for what it draws (the
fluid's ``fields()``, the grains' ``discs()``); it never steps a phase. Collective unless a
docstring says "rank 0": the numbers are the same on every rank, and rank 0 writes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.case import Case
from pfemdem_fenicsx.charts import plot_front, plot_gauges
from pfemdem_fenicsx.io import (
    CSVWriter,
    PVDWriter,
    SeriesWriter,
    gather_p1,
    plot_state,
    read_csv,
    read_reference,
    write_disc_frame,
)
from pfemdem_fenicsx.pfem.walls import WallSet
from pfemdem_fenicsx.run.clock import TimeControl
from pfemdem_fenicsx.run.cloud import CloudPhase, FEMesh
from pfemdem_fenicsx.run.instruments import Instruments
from pfemdem_fenicsx.timing import StageTimer


class Reporting(Protocol):
    """What a phase gives an output: its columns of metrics.csv on this step's mesh."""

    def columns(self, fe: FEMesh) -> dict: ...


class PFEMOutput:
    """The files of a PFEM run in ``out``: a row of metrics.csv and, as the case asks, a VTU,
    a VTP of the grains and a PNG every ``output.every`` steps and at the end; a row of
    gauges.csv every ``output.gauges_every`` steps."""

    def __init__(self, case: Case, out: Path, comm: MPI.Comm, timer: StageTimer,
                 cloud: CloudPhase, fluid, grains, walls: WallSet):  # fmt: skip
        self.case, self.out, self.comm, self.timer = case, out, comm, timer
        self.cloud, self.fluid, self.grains, self.walls = cloud, fluid, grains, walls
        self.phases: tuple[Reporting, ...] = (cloud, fluid, grains)
        root, o = comm.rank == 0, case.output
        self.csv = CSVWriter(out / "metrics.csv", comm)
        self.gauges = CSVWriter(out / "gauges.csv", comm) if case.gauges else None
        self.instruments = Instruments(case, out, comm, cloud, grains, walls)
        self.pvd = PVDWriter(out, "fluid", comm) if o.vtk else None
        grains_vtk = o.vtk and root and case.grains is not None
        self.series = SeriesWriter(out, "grains", "vtp") if grains_vtk else None
        self.pictures: list[int] = []  # the steps of the PNGs written
        self.extent: tuple | None = None  # the PNGs' view, fixed at the first

    def write(self, clock: TimeControl, fe: FEMesh) -> None:
        """At the step's mesh (the velocity at its start): the outputs that are due."""
        done = clock.done
        if clock.step % self.case.output.every == 0 or done:
            with self.timer("output"):
                row = {"t": clock.t, "dt": clock.dt, "step": clock.step}
                for phase in self.phases:
                    row.update(phase.columns(fe))
                discs = self.grains.discs() if self.comm.rank == 0 else None
                if discs is not None and self.series is not None:
                    write_disc_frame(self.series, self.out, clock.t, discs[0], discs[2])
                self.csv.write(row)
                self.picture(clock, fe, discs)
        if self.gauges is not None and (clock.step % self.case.output.gauges_every == 0 or done):
            with self.timer("output"):
                at = [gg.x for gg in self.case.gauges]
                h = self.cloud.surface_heights(at)
                self.gauges.write(
                    {
                        "t": clock.t,
                        "step": clock.step,
                        **{gg.name: float(v) for gg, v in zip(self.case.gauges, h)},
                    }
                )
        # from the first step on: the pressure exists after the first solve
        if clock.step > 0 and (clock.step % self.case.output.gauges_every == 0 or done):
            with self.timer("output"):
                self.instruments.write(clock.t, clock.step)

    def picture(self, clock: TimeControl, fe: FEMesh, discs) -> None:
        """VTU (velocity at the start of the step, pressure) and PNG of the mesh, with the
        grains and the walls (where they are now) drawn over it."""
        case = self.case
        if self.pvd is None and not case.output.png:
            return
        u, p = self.fluid.fields()
        name = u.name
        u.name = "velocity"
        try:
            got = (self.pvd.write(clock.t, fe.msh, [u, p], fe.ft) if self.pvd is not None
                   else gather_p1(fe.msh, [u, p], fe.ft))  # fmt: skip
        finally:
            u.name = name
        if case.output.png and self.comm.rank == 0:
            self.pictures.append(clock.step)
            segments = np.stack([self.walls.a, self.walls.b], axis=1)
            if self.extent is None:
                self.extent = view(got["points"], discs, segments)
            plot_state(self.out / f"snapshot_{clock.step:06d}.png", got,
                       f"{case.case.name}, t = {clock.t:.4g} s",
                       discs=discs[:2] if discs is not None else None,
                       segments=segments, extent=self.extent)  # fmt: skip

    def close(self, t: float) -> None:
        """Close the tables; rank 0 writes timings.csv (its stages), on several ranks
        timings_ranks.csv (every rank's seconds per stage, their largest, mean and imbalance:
        the largest over the mean, minus one), and the grains' final state."""
        self.csv.close()
        if self.gauges is not None:
            self.gauges.close()
        self.instruments.close()
        ranks = self.comm.gather(dict(self.timer.totals), root=0) if self.comm.size > 1 else None
        if self.comm.rank == 0:
            self.timer.write_csv(self.out / "timings.csv")
            if ranks is not None:
                _write_rank_timings(self.out / "timings_ranks.csv", ranks)
            final = self.grains.final()
            if final is not None:
                np.savez(self.out / "grains_final.npz", **final, t=t)

    def plots(self) -> None:
        """Rank 0: the run's charts, front.png, gauges.png and the instruments', where the case
        has them."""
        self.front_plot()
        case = self.case
        if self.comm.rank == 0 and case.gauges and case.output.png:
            g = read_csv(self.out / "gauges.csv")
            heights = {gg.name: g[gg.name] for gg in case.gauges}
            plot_gauges(self.out / "gauges.png", g["t"], heights, case.case.name)
        self.instruments.plots()

    def front_plot(self) -> None:
        """Rank 0: front.png, Z(T) of this run against the case's reference data, if any."""
        case, out = self.case, self.out
        if self.comm.rank != 0 or not (case.metrics.front_length > 0 and case.output.png):
            return
        m = read_csv(out / "metrics.csv")
        ref = None
        if case.metrics.front_reference:
            ref = read_reference(Path(case.source).parent / case.metrics.front_reference)
        more = {"grain front": m["Z_grain"]} if "Z_grain" in m else None
        plot_front(out / "front.png", m["T"], m["Z"], ref, case.case.name, more=more)

    def state(self) -> dict:
        """The rows and frames written so far, and the cost so far."""
        return {
            "metrics": (self.csv.columns, self.csv.rows),
            "gauges": (self.gauges.columns, self.gauges.rows) if self.gauges else None,
            "instruments": self.instruments.state(),
            "pvd": list(self.pvd.entries) if self.pvd is not None else None,
            "series": list(self.series.entries) if self.series is not None else None,
            "pictures": list(self.pictures),
            "extent": self.extent,
            "timer": (dict(self.timer.totals), dict(self.timer.calls)),
        }

    def restore(self, state: dict) -> None:
        """Continue the outputs as the checkpoint left them: the tables cut back to the rows
        it had written (rank 0) and appended to, the series' frames listed again, and the
        frames and PNGs written after it removed (they belong to the run it continues)."""
        root = self.comm.rank == 0
        for writer, kept in ((self.csv, state["metrics"]), (self.gauges, state["gauges"])):
            if writer is None:
                continue
            columns, rows = kept if kept is not None else (None, 0)
            if root:
                _truncate(writer.path, rows)
            writer.resume(columns, rows)
        self.instruments.restore(state.get("instruments", {}), _truncate)
        if self.pvd is not None and state["pvd"] is not None:
            self.pvd.entries = list(state["pvd"])
        if self.series is not None and state["series"] is not None:
            self.series.entries = list(state["series"])
        self.pictures, self.extent = list(state["pictures"]), state["extent"]
        if root:
            self._remove_later_frames(state)
        totals, calls = state["timer"]
        self.timer.totals.update(totals)
        self.timer.calls.update(calls)

    def _remove_later_frames(self, state: dict) -> None:
        """Rank 0: the VTU, VTP and PNG files past those the checkpoint had written."""
        kept = {"fluid": len(state["pvd"] or []), "grains": len(state["series"] or [])}
        for name, count in kept.items():
            suffix = "vtu" if name == "fluid" else "vtp"
            for f in self.out.glob(f"{name}_*.{suffix}"):
                if f.stem.split("_")[-1].isdigit() and int(f.stem.split("_")[-1]) >= count:
                    f.unlink()
        last = max(self.pictures, default=-1)
        for f in self.out.glob("snapshot_*.png"):
            if f.stem.split("_")[-1].isdigit() and int(f.stem.split("_")[-1]) > last:
                f.unlink()


def view(points: np.ndarray, discs, segments: np.ndarray) -> tuple[float, float, float, float]:
    """The PNGs' view of a run, from its first frame: the fluid and the grains, widened to the
    walls' horizontal span and to the parts of the walls up to half the contents' height above
    their top (a dam's crest, not a wall that reaches far up), with a margin."""
    content = [points[:, :2]]
    if discs is not None:
        y, r = discs[0], discs[1]
        content += [y - r[:, None], y + r[:, None]]
    content = np.concatenate(content)
    lo, hi = content.min(axis=0), content.max(axis=0)
    ends = segments.reshape(-1, 2)
    near = ends[ends[:, 1] <= hi[1] + 0.5 * (hi[1] - lo[1])]
    lo, hi = (
        np.minimum(lo, near.min(axis=0, initial=np.inf)),
        np.maximum(hi, near.max(axis=0, initial=-np.inf)),
    )
    pad = 0.03 * float(max(hi - lo))
    return (float(lo[0] - pad), float(hi[0] + pad), float(lo[1] - pad), float(hi[1] + pad))


def _truncate(path: Path, rows: int) -> None:
    """Keep the header and the first ``rows`` data rows of a CSV file."""
    if not path.exists():
        return
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[: rows + 1]))


def _write_rank_timings(path: Path, ranks: list[dict]) -> None:
    import csv

    stages = list(dict.fromkeys(k for r in ranks for k in r))
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["stage", *[f"rank{i}_s" for i in range(len(ranks))], "max_s", "mean_s",
                    "imbalance"])  # fmt: skip
        for stage in stages:
            v = np.array([r.get(stage, 0.0) for r in ranks])
            mean = v.mean()
            w.writerow([stage, *[f"{x:.6f}" for x in v], f"{v.max():.6f}", f"{mean:.6f}",
                        f"{v.max() / mean - 1 if mean > 0 else 0.0:.4f}"])  # fmt: skip
