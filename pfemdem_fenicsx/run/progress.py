"""What a run says while it runs: rank 0's lines, progress with its ETA, the closing cost
table, and the output directory it prepares."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TypeVar

from mpi4py import MPI

from pfemdem_fenicsx.case import Case
from pfemdem_fenicsx.errors import SimulationError
from pfemdem_fenicsx.timing import StageTimer

T = TypeVar("T")


def on_root(comm: MPI.Comm, f: Callable[..., T], *args, **kwargs) -> T | None:
    """``f(*args, **kwargs)`` on rank 0, the rank that holds the particles and the grains;
    None on the others. The run layer branches on the rank through it."""
    return f(*args, **kwargs) if comm.rank == 0 else None


def say(comm: MPI.Comm, msg: str) -> None:
    """Print on rank 0."""
    if comm.rank == 0:
        print(msg, flush=True)


@dataclass
class RunSummary:
    steps: int
    t: float
    wall_s: float
    out: Path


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


def finish(
    case: Case, out: Path, comm: MPI.Comm, timer: StageTimer, step: int, t: float, wall0: float
) -> RunSummary:
    """Report the run's cost (table on rank 0) and summarise it."""
    wall = time.perf_counter() - wall0
    say(comm, f"[{case.case.name}] {step} steps to t = {t:.6g} s in {wall:.2f} s\n" + timer.table())
    return RunSummary(steps=step, t=t, wall_s=wall, out=out)


class Progress:
    """A progress line (rank 0) at most every ``every`` seconds of wall time: step, time,
    time step, iterations, cost per step and the time left. The cost and the time left count
    from ``step0`` and ``t0``, where a restarted run took over."""

    def __init__(self, comm: MPI.Comm, every: float, t_end: float, step0: int = 0, t0: float = 0.0):
        self.comm, self.every, self.t_end = comm, every, t_end
        self.step0, self.t0 = step0, t0
        self.start = self.last = time.perf_counter()

    def __call__(self, step: int, t: float, dt: float, its: int | str) -> None:
        now = time.perf_counter()
        if not self.every or now - self.last < self.every or step <= self.step0:
            return
        self.last = now
        el = now - self.start
        eta = el / (t - self.t0) * (self.t_end - t) if t > self.t0 else float("nan")
        say(
            self.comm,
            f"  step {step}  t = {t:.4g} / {self.t_end:g} s  dt = {dt:.3g}  its = {its}"
            f"  {1e3 * el / (step - self.step0):.0f} ms/step  ETA {eta:.0f} s",
        )
