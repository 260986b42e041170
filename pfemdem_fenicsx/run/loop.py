"""The PFEM-DEM time loop of the paper's Figure 4, over phases that own their state.

``run_pfem`` is the loop: one named call per box of the figure (docs/pfem.md shows them side
by side). The phases are the clock (``clock.TimeControl``), the particle cloud and its
remesher (``cloud.CloudPhase``), the fluid (``fluid.FluidPhase``), the grains
(``grains.GrainPhase``, or ``NoGrains``) and the output (``output.PFEMOutput``); ``PFEMRun``
builds them from the case and keeps what surrounds the loop: the last good state, failures,
checkpoints and signals. The walls have one clock: the cloud places them at the step's start
and, for the advection, at its end; the grains at each of their sub-steps.

``run_case`` dispatches a case to its driver: this loop, the dry granular run (``dry``) or
the fixed-mesh verification run (``verification``), with the case's kernels.
"""

from __future__ import annotations

import json
import pickle
import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path

from mpi4py import MPI

from pfemdem_fenicsx import kernels
from pfemdem_fenicsx.case import Case
from pfemdem_fenicsx.errors import SimulationError
from pfemdem_fenicsx.fluid.linear import SolverError
from pfemdem_fenicsx.run import checkpoint, limits
from pfemdem_fenicsx.run.build import walls_for
from pfemdem_fenicsx.run.clock import RunInterrupted, TimeControl
from pfemdem_fenicsx.run.cloud import CloudPhase
from pfemdem_fenicsx.run.fluid import FluidPhase
from pfemdem_fenicsx.run.grains import GrainPhase, NoGrains
from pfemdem_fenicsx.run.output import PFEMOutput
from pfemdem_fenicsx.run.progress import Progress, RunSummary, finish, prepare_output, say
from pfemdem_fenicsx.timing import StageTimer

__all__ = ["SimulationError", "run_case", "run_pfem"]


def run_case(
    case: Case,
    out: str | Path,
    comm: MPI.Comm,
    restart: bool = False,
    stop_at: int = 0,
    residual=None,
) -> RunSummary:
    """Run ``case`` writing metrics.csv, timings.csv, ParaView files and PNGs into ``out``.
    ``restart``: continue from the checkpoint in ``out`` (PFEM runs). ``stop_at``: stop as
    a signal would, after that step (tests). ``residual``: the fluid's weak form, a function
    with ``fluid.fluid_residual``'s signature (default: the case's ``fluid.form``, else the
    built-in one; docs/forms.md)."""
    backend = case.kernels.backend
    with kernels.using(backend) if backend != "auto" else nullcontext():
        if case.is_pfem:
            return run_pfem(case, out, comm, restart, stop_at, residual)
        if restart:
            raise SimulationError("--restart: checkpoints are written by PFEM runs only")
        if case.is_dry:
            from pfemdem_fenicsx.run.dry import run_grains

            return run_grains(case, out, comm)
        from pfemdem_fenicsx.run.verification import run_fixed_mesh

        return run_fixed_mesh(case, out, comm, residual)


def run_pfem(
    case: Case,
    out: str | Path,
    comm: MPI.Comm,
    restart: bool = False,
    stop_at: int = 0,
    residual=None,
) -> RunSummary:
    """The loop of the paper's Figure 4: remesh (adapt, triangulate, alpha-shape, colour),
    build the finite-element mesh, output, choose the time step, project the grains, solve
    the VANS step, solve the contacts with the fluid force on each grain, advect the fluid."""
    run = PFEMRun(case, out, comm, restart, stop_at, residual)
    clock, cloud, fluid, grains, output = run.clock, run.cloud, run.fluid, run.grains, run.output
    with run.guarded():
        while True:
            run.remember()
            run.at("remesh")
            cloud.remesh(clock.t)
            run.at("mesh")
            fe = cloud.mesh(fluid.solver, clock.t)
            run.at("output")
            output.write(clock, fe)
            if clock.done:
                break
            clock.choose_step(fluid.largest_speed(run.walls))
            run.at("coupling")
            grains.project(fe, clock.dt)
            run.at("solve")
            u, p = fluid.solve(fe, clock.dt)
            run.at("grains")
            grains.advance(u, p, clock.t, clock.dt)
            run.at("advection")
            cloud.advect(u, p, clock.t + clock.dt, clock.dt, grains.immersed)
            clock.tick()
            run.end_of_step()
    return run.finish()


class PFEMRun:
    """The phases of a PFEM run, built from its case on every rank (collective), and what
    surrounds the loop: the stage it is in, the last good state, failures, progress,
    checkpoints and signals."""

    def __init__(self, case: Case, out: str | Path, comm: MPI.Comm, restart: bool = False,
                 stop_at: int = 0, residual=None):  # fmt: skip
        self.case, self.comm = case, comm
        data = checkpoint.read(out, comm) if restart else None
        if data is not None:
            checkpoint.check_same_case(case, data)
        self.out = prepare_output(case, out, comm)
        self.timer = StageTimer()
        self.wall0 = time.perf_counter()
        self.walls = walls_for(case)
        self.clock = TimeControl(case, comm, stop_at)
        if case.pfem.spread and comm.size > 1:
            from pfemdem_fenicsx.run import spread_cloud

            why = limits.spread_problems(case)
            if why:
                raise SimulationError("pfem.spread: not yet with " + "; ".join(why)
                                      + " (set pfem.spread = false)")  # fmt: skip
            self.cloud = spread_cloud.SpreadCloudPhase(case, comm, self.walls, self.timer,
                                                       fill=not restart)  # fmt: skip
        else:
            self.cloud = CloudPhase(case, comm, self.walls, self.timer, fill=not restart)
        self.fluid = FluidPhase(case, comm, self.timer, self.cloud, residual)
        if data is None:
            say(comm, f"[{case.case.name}] PFEM: {self.cloud.count} particles, {comm.size} "
                      "rank(s)")  # fmt: skip
            for warning in limits.case_warnings(case):
                say(comm, f"warning: {warning}")
        self.grains = (GrainPhase(case, comm, self.timer, self.cloud, self.walls, not restart)
                       if case.grains else NoGrains())  # fmt: skip
        if not restart:
            self.grains.settle()
        self.output = PFEMOutput(case, self.out, comm, self.timer, self.cloud, self.fluid,
                                 self.grains, self.walls)  # fmt: skip
        self.phases = {"clock": self.clock, "cloud": self.cloud, "fluid": self.fluid,
                       "grains": self.grains, "output": self.output}  # fmt: skip
        if data is not None:
            checkpoint.restore(self.phases, data)
            c = self.clock
            say(comm, f"[{case.case.name}] PFEM: {self.cloud.count} particles, {comm.size} "
                      f"rank(s), restarted from step {c.step}, t = {c.t:.6g} s")  # fmt: skip
        self.progress = Progress(comm, case.output.progress_every, case.time.end,
                                 self.clock.step, self.clock.t)  # fmt: skip
        self.stage, self.last_state, self.step_state = "start", None, None
        self.end_state = None  # the start of the first step the end cut short
        self.clock.checkpointed()

    def at(self, stage: str) -> None:
        """The stage the step is in (a failure names it)."""
        self.stage = stage

    def remember(self) -> None:
        """Rank 0: keep the state at the start of this step in memory (pickled), the last
        good state a failure writes (``output.keep_last_state``), and the one before it: the
        start of the last step taken, which the final checkpoint holds."""
        if not self.case.output.keep_last_state:
            return
        collective = any(getattr(p, "collective_state", False) for p in self.phases.values())
        if collective or self.comm.rank == 0:
            state = checkpoint.capture(self.case, self.phases, self.comm)
        if self.comm.rank == 0:
            self.step_state = self.last_state
            self.last_state = pickle.dumps(state, pickle.HIGHEST_PROTOCOL)

    def end_of_step(self) -> None:
        """Progress; a checkpoint when due or when a signal asks the run to stop, which
        then ends it."""
        c = self.clock
        if c.shortened and self.end_state is None:
            self.end_state = self.last_state
        self.progress(c.step, c.t, c.dt, self.fluid.report())
        signum = c.stop_requested()
        if signum or c.checkpoint_due():
            self.at("checkpoint")
            path = self.write_checkpoint()
        if signum:
            raise RunInterrupted(
                f"{signal.Signals(signum).name} at step {c.step}, t = {c.t:.6g} s: checkpoint "
                f"{path}", signum, self.out
            )  # fmt: skip

    def write_checkpoint(self) -> Path:
        with self.timer("output"):
            state = checkpoint.capture(self.case, self.phases, self.comm)
            path = checkpoint.write(self.out / checkpoint.FILE, state, self.comm)
        self.clock.checkpointed()
        return path

    @contextmanager
    def guarded(self) -> Iterator[None]:
        """The loop with signals turned into stop requests, a failed step diagnosed, and the
        files closed however it ends."""
        self.clock.stop.install()
        try:
            yield
        except (SolverError, SimulationError) as e:
            raise SimulationError(self.diagnose(e)) from e
        finally:
            self.clock.stop.close()
            self.output.close(self.clock.t)
            self.fluid.close()

    def diagnose(self, error: Exception) -> str:
        """A step failed: write failure.json (the stage, step, time and error) and the last
        good state as the checkpoint; returns what to say (collective)."""
        c, comm = self.clock, self.comm
        report = {"stage": self.stage, "step": c.step + 1, "t": c.t, "dt": c.dt,
                  "error": str(error)}  # fmt: skip
        if comm.rank == 0:
            (self.out / "failure.json").write_text(json.dumps(report, indent=2))
        kept = comm.bcast(self.last_state is not None, root=0)
        good = checkpoint.write(self.out / checkpoint.FILE, self.last_state, comm) if kept else None
        where = (f"; the last good state (step {c.step}, t = {c.t:.6g} s) is in {good}"
                 if good else "")  # fmt: skip
        return (f"step {c.step + 1} (t = {c.t:.6g} s), stage {self.stage}: {error}{where}; "
                f"diagnosis in {self.out / 'failure.json'}")  # fmt: skip

    def final_checkpoint(self) -> Path:
        """The run's checkpoint at its end: the state at the start of the first step the end
        cut short, or of the last step (with ``output.keep_last_state``), so that a restart
        with a later ``time.end`` takes those steps as the longer run takes them, and repeats
        it bit for bit; else the state at the end."""
        state = self.end_state if self.end_state is not None else self.step_state
        kept = self.comm.bcast(state is not None, root=0)
        if kept:
            return checkpoint.write(self.out / checkpoint.FILE, state, self.comm)
        state = checkpoint.capture(self.case, self.phases, self.comm)
        return checkpoint.write(self.out / checkpoint.FILE, state, self.comm)

    def finish(self) -> RunSummary:
        with self.timer("output"):
            self.final_checkpoint()
        self.output.plots()
        c = self.clock
        return finish(self.case, self.out, self.comm, self.timer, c.step, c.t, self.wall0)
