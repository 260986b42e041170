"""The time control of a PFEM run: the clock (t, dt, the step count), the time step of
section 4.7 within its bounds, the end, the checkpoint cadence and the stop requests
(SIGINT, SIGTERM).

``StopRequest`` turns a signal into a request that the loop honours at the end of the step,
on every rank at the same step, after writing a checkpoint; ``RunInterrupted`` then ends
the run.
"""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.case import Case


class RunInterrupted(RuntimeError):
    """The run stopped at a signal after writing a checkpoint; ``--restart`` continues it."""

    def __init__(self, message: str, signum: int, out: Path):
        super().__init__(message)
        self.signum, self.out = signum, out


@dataclass
class StopRequest:
    """SIGINT / SIGTERM set ``signum``; the loop asks ``requested`` once per step (collective:
    every rank stops at the same step). The previous handlers come back on ``close``."""

    comm: MPI.Comm
    signum: int = 0
    _old: dict = field(default_factory=dict)

    def install(self) -> StopRequest:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: no handlers, no request
                pass
        return self

    def _handle(self, signum, frame) -> None:
        self.signum = signum

    def requested(self) -> int:
        return self.comm.allreduce(self.signum, op=MPI.MAX)

    def close(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()


#: the shortest last step, as a fraction of the one before it (``choose_step``)
TAIL = 0.05


class TimeControl:
    """The clock of a PFEM run and when it checkpoints or stops (collective where it asks
    the ranks: ``checkpoint_due``, ``stop_requested``).

    ``stop_at``: behave at that step as if SIGTERM had come (the tests' interruption)."""

    def __init__(self, case: Case, comm: MPI.Comm, stop_at: int = 0):
        pf, out = case.pfem, case.output
        self.comm = comm
        self.end, self.cfl, self.h_min = case.time.end, pf.cfl, pf.h_min
        self.dt_min, self.dt_max = pf.dt_min, pf.dt_max
        self.every, self.minutes = out.checkpoint_every, out.checkpoint_minutes
        self.t, self.dt, self.step = 0.0, pf.dt_max, 0
        self.shortened = False
        self.stop_at = stop_at
        self.stop = StopRequest(comm)
        self.last_checkpoint = time.perf_counter()

    @property
    def done(self) -> bool:
        return self.t >= self.end * (1 - 1e-12)

    def choose_step(self, speed: float) -> float:
        """Section 4.7: dt = C h_min / (the largest speed at the start of the step, the
        walls' among them), within [dt_min, dt_max], and no step past the end. Where that
        step would leave less than ``TAIL`` of itself to the end, the two steps left share
        the time (no sliver of a last step); ``shortened`` says the end cut this one."""
        dt = float(np.clip(self.cfl * self.h_min / max(speed, 1e-300), self.dt_min, self.dt_max))
        left = self.end - self.t
        if left <= dt * (1.0 + 1e-9):  # the last step (longer than dt by round-off at most)
            self.dt = left
        elif left < dt * (1.0 + TAIL):
            self.dt = 0.5 * left
        else:
            self.dt = dt
        self.shortened = self.dt < dt
        return self.dt

    def tick(self) -> None:
        self.t += self.dt
        self.step += 1

    def stop_requested(self) -> int:
        """The signal that asks the run to stop at this step (0: none; collective)."""
        return self.stop.requested() or (signal.SIGTERM if self.step == self.stop_at else 0)

    def checkpoint_due(self) -> bool:
        """Every ``output.checkpoint_every`` steps or ``output.checkpoint_minutes`` of wall
        time (rank 0's clock decides for all)."""
        by_steps = self.every > 0 and self.step % self.every == 0
        late = self.minutes > 0 and (
            time.perf_counter() - self.last_checkpoint > 60.0 * self.minutes
        )
        return by_steps or bool(self.comm.bcast(late, root=0))

    def checkpointed(self) -> None:
        self.last_checkpoint = time.perf_counter()

    def state(self) -> dict:
        return {"t": self.t, "dt": self.dt, "step": self.step}

    def restore(self, state: dict) -> None:
        self.t, self.dt, self.step = state["t"], state["dt"], state["step"]
