"""The fluid phase of a PFEM run: the VANS solver (forms compiled once per run) and the
solve of each step on the particles' mesh (Figure 4, point 6)."""

from __future__ import annotations

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.case import Case
from pfemdem_fenicsx.errors import SimulationError
from pfemdem_fenicsx.fluid import metrics
from pfemdem_fenicsx.pfem.walls import WallSet
from pfemdem_fenicsx.run.build import fluid_solver_for, newton_note
from pfemdem_fenicsx.run.cloud import CloudPhase, FEMesh
from pfemdem_fenicsx.run.progress import say
from pfemdem_fenicsx.timing import StageTimer


class FluidPhase:
    """The fluid solver of a run and its last solve (collective)."""

    def __init__(self, case: Case, comm: MPI.Comm, timer: StageTimer, cloud: CloudPhase,
                 residual=None):  # fmt: skip
        """The fluid of ``cloud``'s particles; ``residual``: the weak form, if not the case's
        (``run.build.fluid_solver_for``)."""
        self.comm, self.timer, self.cloud = comm, timer, cloud
        self.warm_start = case.solver.warm_start
        # the form compilation under a stage of its own (once per run)
        with timer("compile"):
            self.solver = fluid_solver_for(case, comm, residual)
        note = newton_note(case, self.solver)
        if note:
            say(comm, note)
        self.iterations = 0  # the last solve's

    def largest_speed(self, walls: WallSet) -> float:
        """The largest speed at the start of the step, the walls' among them (a wall must
        not pass more than C h_min in a step either)."""
        return max(metrics.max_abs(self.solver.fields["u_n"]), walls.max_speed())

    def solve(self, fe: FEMesh, dt: float) -> tuple:
        """Assemble and solve the VANS step; returns u^{n+1}, p^{n+1} on the particles (rank
        0; None elsewhere). With ``solver.warm_start`` GMRES starts from u^n + dt du/dt,
        p^n + dt dp/dt. A non-finite solution stops the run on every rank."""
        solver, parts = self.solver, self.cloud.parts
        root = self.cloud.local or self.comm.rank == 0  # this rank holds particles
        with self.timer("assembly"):
            solver.assemble(dt)
        with self.timer("solve"):
            if self.warm_start:
                fe.vmap.to_function(parts.u + dt * parts.dudt if root else None, solver.guess_u)
                fe.qmap.to_function(parts.p + dt * parts.dpdt if root else None, solver.guess_p)
            self.iterations = solver.solve_linear(guess=(solver.guess_u, solver.guess_p))
        with self.timer("advection"):
            u_new = np.zeros_like(parts.u) if root else None
            p_new = np.zeros_like(parts.p) if root else None
            fe.vmap.from_function(solver.u, u_new)
            fe.qmap.from_function(solver.p, p_new)
        problem = next((m for m in self.comm.allgather(_not_finite(u_new, p_new) if root
                                                       else None) if m), None)  # fmt: skip
        if problem:
            raise SimulationError(problem)
        return u_new, p_new

    def fields(self) -> list:
        """The fields an output shows: the velocity at the start of the step and the
        pressure (their names as the files give them)."""
        return [self.solver.fields["u_n"], self.solver.p]

    def report(self) -> int | str:
        """The last solve's iterations, as the progress line shows them."""
        if self.solver.newton:
            return f"{self.iterations} in {self.solver.newton_iterations} Newton"
        return self.iterations

    def columns(self, fe: FEMesh) -> dict:
        cols = {"iterations": self.iterations, "fallbacks": self.solver.fallbacks}
        if self.solver.newton:
            cols["newton_iterations"] = self.solver.newton_iterations
        return cols

    def state(self) -> dict:
        return {
            "iterations": self.iterations,
            "fallbacks": self.solver.fallbacks,
            "newton_iterations": self.solver.newton_iterations,
        }

    def restore(self, state: dict) -> None:
        self.iterations = state["iterations"]
        self.solver.fallbacks = state["fallbacks"]
        self.solver.newton_iterations = state.get("newton_iterations", 0)

    def close(self) -> None:
        self.solver.destroy()


def _not_finite(u: np.ndarray, p: np.ndarray) -> str | None:
    """Rank 0: why the solved velocity or pressure cannot go on (None: it can)."""
    bad = [n for n, a in (("velocity", u), ("pressure", p)) if not np.isfinite(a).all()]
    return f"non-finite {' and '.join(bad)} after the fluid solve" if bad else None
