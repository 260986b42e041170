"""The PFEM-DEM time loop: the algorithm of the paper's Figure 4, one named stage per box.

``run_pfem`` is the loop. Each stage is a call into the module where its concept lives:
remesh (adapt, triangulate, alpha shape, colour: ``remesh``, ``alpha_shape``, ``walls``),
the finite-element mesh and its particle maps (``mesh``), output (``diagnostics``), the time
step (section 4.7), project the grains (``coupling``), solve the fluid (``fluid``), solve the
contacts and advect the grains (``coupling``, ``grains``), advect the fluid particles
(``particles``, ``walls``). What carries over between steps is one ``StepState``; what stays
fixed for the run is one ``PFEMRun``.

The particles, the triangulation and the grains live on rank 0 (``None`` elsewhere); stages
that work on them alone go through ``diagnostics.on_root``. The walls have one clock: the
loop places them at the step's start (``walls.move_to(t)``), ``grains.advance`` at each of
its sub-steps, and the loop again at the step's end for the advection.

``run_case`` dispatches a case to its driver: this loop, the dry granular run (``dry``) or
the fixed-mesh verification run (``verification``).
"""

from __future__ import annotations

import dataclasses
import json
import pickle
import signal
import time
from dataclasses import dataclass
from pathlib import Path

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.case import Case
from pfemdem_fenicsx.errors import SimulationError
from pfemdem_fenicsx.fluid.linear import SolverError
from pfemdem_fenicsx.fluid.metrics import max_abs
from pfemdem_fenicsx.pfem.budget import AreaBudget, VolumeTarget
from pfemdem_fenicsx.pfem.cloud import (
    adapt_particles,
    advect_particles,
    initial_particles,
    mesh_arrays,
    remesh_particles,
)
from pfemdem_fenicsx.pfem.mesh import ParticleMap, create_mesh_with_facet_tags
from pfemdem_fenicsx.pfem.particles import FluidParticles
from pfemdem_fenicsx.pfem.remesh import FluidMemory, Triangulation
from pfemdem_fenicsx.pfem.walls import wall_velocity
from pfemdem_fenicsx.run import checkpoint
from pfemdem_fenicsx.run.build import fluid_solver_for, remesh_settings_for, walls_for
from pfemdem_fenicsx.run.grains import GrainPhase
from pfemdem_fenicsx.run.output import PFEMOutput
from pfemdem_fenicsx.run.progress import Progress, RunSummary, finish, on_root, prepare_output, say
from pfemdem_fenicsx.timing import StageTimer

__all__ = ["SimulationError", "run_case", "run_pfem"]


def run_case(
    case: Case, out: str | Path, comm: MPI.Comm, restart: bool = False, stop_at: int = 0
) -> RunSummary:
    """Run ``case`` writing metrics.csv, timings.csv, ParaView files and PNGs into ``out``.
    ``restart``: continue from the checkpoint in ``out`` (PFEM runs). ``stop_at``: stop as
    a signal would, after that step (tests)."""
    if case.is_pfem:
        return run_pfem(case, out, comm, restart, stop_at)
    if restart:
        raise SimulationError("--restart: checkpoints are written by PFEM runs only")
    if case.is_dry:
        from pfemdem_fenicsx.run.dry import run_grains

        return run_grains(case, out, comm)
    from pfemdem_fenicsx.run.verification import run_fixed_mesh

    return run_fixed_mesh(case, out, comm)


# -- the state of the loop ----------------------------------------------------------------------
@dataclass
class StepState:
    """What carries over from one step to the next. ``parts`` and ``tri`` are rank 0's."""

    t: float
    dt: float
    step: int = 0
    iterations: int = 0  # the last fluid solve's
    parts: FluidParticles | None = None
    tri: Triangulation | None = None  # this step's mesh, in particle numbering
    inserted: int = 0  # by the adaptation of this step's cloud
    removed: int = 0


@dataclass
class FEMesh:
    """This step's finite-element mesh, its facet tags and the particle-to-dof maps."""

    msh: object
    ft: object
    vmap: ParticleMap
    qmap: ParticleMap


class PFEMRun:
    """What stays fixed through a PFEM run: the case, the walls, the remesher's settings, the
    fluid solver (forms compiled once), the grains, the outputs and the area budget.
    Built on every rank (collective)."""

    def __init__(self, case: Case, out: str | Path, comm: MPI.Comm, restart: bool = False):
        self.case, self.comm = case, comm
        data = checkpoint.read(out, comm) if restart else None
        if restart:
            _check_same_case(case, data, comm)
        self.out = prepare_output(case, out, comm)
        self.timer = StageTimer()
        self.wall0 = time.perf_counter()
        self.settings = remesh_settings_for(case)
        self.walls = walls_for(case)
        self.gravity = np.asarray(case.physics.gravity, dtype=float)
        self.t_end = case.time.end
        # the one-off initial fill and the form compilation under stages of their own, so
        # that the per-step stages (and benchmarks that difference two runs) do not carry them
        with self.timer("fill"):
            parts = None if restart else on_root(comm, initial_particles, case, self.walls,
                                                 self.settings)  # fmt: skip
        with self.timer("compile"):
            self.solver = fluid_solver_for(case, comm)
        self.budget = AreaBudget()
        self.volume_target = VolumeTarget()
        self.memory = None if self.settings.fill_air else FluidMemory(self.settings.air_memory)
        self.progress = Progress(comm, case.output.progress_every, self.t_end)
        n = parts.n if parts is not None else 0
        say(comm, f"[{case.case.name}] PFEM: {n} particles, {comm.size} rank(s)")
        self.grains = None
        if case.grains:
            self.grains = GrainPhase(case, comm, self.timer, self.out, build=not restart)
            if not restart:
                self.grains.settle(self.walls)
        self.output = PFEMOutput(case, self.out, comm, self.timer, self.solver, self.budget,
                                 self.grains, self.walls)  # fmt: skip
        self.state = StepState(t=0.0, dt=case.pfem.dt_max, parts=parts)
        if restart:
            checkpoint.restore(self, data)
            say(comm, f"  restarted from step {self.state.step}, t = {self.state.t:.6g} s")
        self.last_checkpoint = time.perf_counter()

    def checkpoint_due(self, step: int) -> bool:
        """Every ``output.checkpoint_every`` steps or ``output.checkpoint_minutes`` of wall
        time (rank 0's clock decides for all)."""
        o = self.case.output
        by_steps = o.checkpoint_every > 0 and step % o.checkpoint_every == 0
        late = o.checkpoint_minutes > 0 and (
            time.perf_counter() - self.last_checkpoint > 60.0 * o.checkpoint_minutes
        )
        return by_steps or bool(self.comm.bcast(late, root=0))

    def remember_state(self) -> None:
        """Rank 0: keep the state at the start of this step in memory (pickled), the last
        good state a failure writes (``output.keep_last_state``)."""
        if self.comm.rank == 0:
            self.last_state = pickle.dumps(checkpoint.capture(self), pickle.HIGHEST_PROTOCOL)

    def diagnose(self, stage: str, s: StepState, error: Exception) -> str:
        """A step failed: write failure.json (the stage, step, time and error) and the last
        good state as the checkpoint, then say so (collective)."""
        comm = self.comm
        report = {"stage": stage, "step": s.step + 1, "t": s.t, "dt": s.dt, "error": str(error)}
        good = None
        if comm.rank == 0:
            (self.out / "failure.json").write_text(json.dumps(report, indent=2))
            if getattr(self, "last_state", None) is not None:
                good = self.out / checkpoint.FILE
                good.write_bytes(self.last_state)
        good = comm.bcast(good, root=0)
        where = (f"; the last good state (step {s.step}, t = {s.t:.6g} s) is in {good}"
                 if good else "")  # fmt: skip
        return (f"step {s.step + 1} (t = {s.t:.6g} s), stage {stage}: {error}{where}; "
                f"diagnosis in {self.out / 'failure.json'}")  # fmt: skip

    def write_checkpoint(self) -> Path:
        with self.timer("output"):
            path = checkpoint.write(self)
        self.last_checkpoint = time.perf_counter()
        return path

    def close(self) -> None:
        """Close the files and free the solver; rank 0 writes timings.csv and the grains."""
        self.output.close()
        if self.comm.rank == 0:
            self.timer.write_csv(self.out / "timings.csv")
            if self.grains is not None:
                self.grains.save(self.state.t)
        self.solver.destroy()

    def finish(self) -> RunSummary:
        on_root(self.comm, self.output.front_plot)
        s = self.state
        return finish(self.case, self.out, self.comm, self.timer, s.step, s.t, self.wall0)


# -- the loop (Figure 4) ------------------------------------------------------------------------
def run_pfem(
    case: Case, out: str | Path, comm: MPI.Comm, restart: bool = False, stop_at: int = 0
) -> RunSummary:
    """The loop of the paper's Figure 4: remesh (adapt, triangulate, alpha-shape, colour),
    build the finite-element mesh, output, choose the time step, project the grains, solve
    the VANS step, solve the contacts with the fluid force on each grain, advect both
    phases."""
    run = PFEMRun(case, out, comm, restart)
    s, walls = run.state, run.walls
    stop = checkpoint.StopRequest(comm).install()
    stage = "start"
    try:
        while True:
            if case.output.keep_last_state:
                run.remember_state()
            stage = "remesh"
            walls.move_to(s.t)
            remesh(run, s)
            stage = "mesh"
            fe = finite_elements(run, s)
            done = s.t >= run.t_end * (1 - 1e-12)
            stage = "output"
            if run.output.due(s.step, done):
                run.output.write(s, fe)
            run.output.write_gauges(s, done)
            if done:
                break
            s.dt = time_step(run, s.t)
            if run.grains is not None:
                stage = "coupling"
                run.grains.project(s.parts, s.tri, s.dt, fe.vmap, fe.qmap, run.solver)
            stage = "solve"
            u_new, p_new = solve_fluid(run, s, fe)
            _collective(comm, on_root(comm, _finite, u_new, p_new))
            if run.grains is not None:
                stage = "grains"
                _collective(comm, on_root(comm, _try, run.grains.advance, s.parts, s.tri,
                                          u_new, p_new, s.t, s.dt, walls))  # fmt: skip
            walls.move_to(s.t + s.dt)
            stage = "advection"
            with run.timer("advection"):
                s.parts = on_root(comm, advect_fluid, run, s, u_new, p_new)
            s.t += s.dt
            s.step += 1
            run.progress(s.step, s.t, s.dt, s.iterations)
            signum = stop.requested() or (signal.SIGTERM if s.step == stop_at else 0)
            if signum or run.checkpoint_due(s.step):
                stage = "checkpoint"
                path = run.write_checkpoint()
            if signum:
                name = signal.Signals(signum).name
                raise checkpoint.RunInterrupted(
                    f"{name} at step {s.step}, t = {s.t:.6g} s: checkpoint {path}; continue "
                    f"with pfemdem run CASE --restart {run.out}", signum
                )  # fmt: skip
    except (SolverError, SimulationError) as e:
        raise SimulationError(run.diagnose(stage, s, e)) from e
    finally:
        stop.close()
        run.close()
    return run.finish()


def _finite(u: np.ndarray, p: np.ndarray) -> str | None:
    """Rank 0: why the solved velocity or pressure cannot go on (None: it can)."""
    bad = [n for n, a in (("velocity", u), ("pressure", p)) if not np.isfinite(a).all()]
    return f"non-finite {' and '.join(bad)} after the fluid solve" if bad else None


def _try(f, *args) -> str | None:
    """Rank 0: ``f(*args)``, its SimulationError as a message (None if it went through)."""
    try:
        f(*args)
    except SimulationError as e:
        return str(e)
    return None


def _collective(comm: MPI.Comm, problem: str | None) -> None:
    """Raise rank 0's ``problem`` on every rank (a stage that only rank 0 runs failed)."""
    problem = comm.bcast(problem, root=0)
    if problem:
        raise SimulationError(problem)


def _check_same_case(case: Case, data: dict | None, comm: MPI.Comm) -> None:
    """A restart continues the run the checkpoint was taken from: only ``time.end`` and the
    ``[output]`` section may differ."""
    problem = None
    if comm.rank == 0:
        old = dataclasses.asdict(data["case"])
        new = dataclasses.asdict(case)
        for d in (old, new):
            d.pop("output", None)
            d.pop("source", None)
            d["time"].pop("end", None)
        diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        if diff:
            problem = (
                f"--restart: the case differs from the checkpoint's in {diff} (only time.end "
                f"and [output] may change)"
            )
    problem = comm.bcast(problem, root=0)
    if problem:
        raise SimulationError(problem)


# -- the stages ---------------------------------------------------------------------------------
def remesh(run: PFEMRun, s: StepState) -> None:
    """Figure 4 points 1-4 on rank 0: adapt the cloud on the last step's elements (section
    4.4; with ``pfem.adapt_now`` after the triangulation instead), triangulate, alpha-shape
    and colour it."""

    def on_rank0():
        if s.tri is not None and not run.case.pfem.adapt_now:
            s.parts, s.inserted, s.removed = adapt_particles(
                s.parts, s.tri, run.settings, run.walls
            )
        s.parts, s.tri, *counts = remesh_particles(
            s.parts, run.walls, run.settings, run.budget, run.case.pfem.adapt_now, run.memory
        )
        if run.case.pfem.adapt_now:
            s.inserted, s.removed = counts

    with run.timer("remesh"):
        on_root(run.comm, on_rank0)


def finite_elements(run: PFEMRun, s: StepState) -> FEMesh:
    """Figure 4 point 5: the dolfinx mesh of this step's triangulation (split over the ranks),
    the solver's spaces and forms on it, the particle maps, and u^n, p^n and the walls'
    velocity on its nodes (collective)."""
    with run.timer("remesh"):
        arrays = on_root(run.comm, mesh_arrays, s.parts, s.tri)
        pts, cells, edges, colours, used = arrays if arrays is not None else (None,) * 5
    with run.timer("mesh"):
        msh, ft = create_mesh_with_facet_tags(run.comm, pts, cells, edges, colours)
    with run.timer("setup"):
        solver, parts = run.solver, s.parts
        solver.set_mesh(msh, ft)
        vmap, qmap = ParticleMap(solver.V, used), ParticleMap(solver.Q, used)
        vmap.to_function(parts.u if parts is not None else None, solver.fields["u_n"])
        qmap.to_function(parts.p if parts is not None else None, solver.p)
        tol = run.settings.wall_tol * run.settings.h_max
        w = on_root(run.comm, lambda: wall_velocity(parts.x, run.walls, tol))
        vmap.to_function(w, solver.fields["w"])
    return FEMesh(msh, ft, vmap, qmap)


def time_step(run: PFEMRun, t: float) -> float:
    """Section 4.7 from the velocities at the start of the step, the walls' among them (a
    wall must not pass more than C h_min in a step either), and no step past the end."""
    pf = run.case.pfem
    umax = max(max_abs(run.solver.fields["u_n"]), run.walls.max_speed())
    dt = float(np.clip(pf.cfl * pf.h_min / max(umax, 1e-300), pf.dt_min, pf.dt_max))
    return min(dt, run.t_end - t)


def solve_fluid(run: PFEMRun, s: StepState, fe: FEMesh):
    """Assemble and solve the VANS step; returns u^{n+1}, p^{n+1} on the particles (rank 0).
    With ``solver.warm_start`` GMRES starts from u^n + dt du/dt, p^n + dt dp/dt."""
    solver, parts, root = run.solver, s.parts, run.comm.rank == 0
    with run.timer("assembly"):
        solver.assemble(s.dt)
    with run.timer("solve"):
        if run.case.solver.warm_start:
            fe.vmap.to_function(parts.u + s.dt * parts.dudt if root else None, solver.guess_u)
            fe.qmap.to_function(parts.p + s.dt * parts.dpdt if root else None, solver.guess_p)
        s.iterations = solver.solve_linear(guess=(solver.guess_u, solver.guess_p))
    with run.timer("advection"):
        u_new = np.zeros_like(parts.u) if root else None
        p_new = np.zeros_like(parts.p) if root else None
        fe.vmap.from_function(solver.u, u_new)
        fe.qmap.from_function(solver.p, p_new)
    return u_new, p_new


def advect_fluid(run: PFEMRun, s: StepState, u_new: np.ndarray, p_new: np.ndarray):
    """Rank 0, with the walls where the step ends: advect the particles (eq 22), free ones
    ballistically, give back the area the remeshing lost (``pfem.volume_correction``) and
    put back on the walls those that went through one (Figure 9)."""
    pf = run.case.pfem
    target = None
    if pf.volume_correction:
        immersed = run.grains.immersed if run.grains is not None else 0.0
        target = run.volume_target.area(run.budget.mesh_area, immersed)
    return advect_particles(s.parts, s.tri, u_new, p_new, s.dt, run.gravity, run.walls,
                            pf.advection, run.budget, target,
                            pf.volume_correction_cap * pf.h_min)  # fmt: skip
