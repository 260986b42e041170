"""Checkpoints of a PFEM run and its restart (issue 18).

A PFEM run keeps its whole state on rank 0 between two steps: the particles (positions,
velocities, pressures and their rates, the fluid state the next mesh is built from), the
triangulation the next adaptation starts from, the area budget, the remesher's memory of
recent elements, and the grains (state, the contact impulses of the last step that warm
start the next, the Verlet list and the exchange's running fields). The finite-element mesh
and the fluid solver are rebuilt from the particles every step, so they hold nothing that a
restart needs but the solver's fallback count. ``capture`` takes that state, ``restore``
puts it back into a freshly built run, and a restarted run repeats the uninterrupted one
bit for bit where its solve repeats (one rank with MUMPS; ``tests/test_checkpoint.py``).

The outputs continue: metrics.csv, gauges.csv and the ParaView series are cut back to the
rows and frames written before the checkpoint and appended to.

Signals: ``StopRequest`` turns SIGINT and SIGTERM into a request that the loop honours at
the end of the step (all ranks agree), writing a checkpoint first.
"""

from __future__ import annotations

import os
import pickle
import signal
from dataclasses import dataclass, field
from pathlib import Path

from mpi4py import MPI

from pfemdem_fenicsx.errors import SimulationError

FILE = "checkpoint.pkl"
VERSION = 1


class RunInterrupted(RuntimeError):
    """The run stopped at a signal after writing a checkpoint; ``--restart`` continues it."""

    def __init__(self, message: str, signum: int):
        super().__init__(message)
        self.signum = signum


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


def capture(run) -> dict | None:
    """Rank 0: the state of a PFEM run (``stepper.PFEMRun``) between two steps; None on the
    other ranks."""
    if run.comm.rank != 0:
        return None
    out = run.output
    state = {
        "version": VERSION,
        "case": run.case,
        "state": run.state,
        "budget": run.budget,
        "volume_target": run.volume_target,
        "memory": run.memory,
        "fallbacks": run.solver.fallbacks,
        "timer": (dict(run.timer.totals), dict(run.timer.calls)),
        "output": {
            "area0": out.area0,
            "metrics_columns": out.csv.columns,
            "metrics_rows": out.csv.rows,
            "gauge_columns": out.gauges.columns if out.gauges is not None else None,
            "gauge_rows": out.gauges.rows if out.gauges is not None else 0,
            "pvd": list(out.pvd.entries) if out.pvd is not None else None,
        },
        "grains": None,
    }
    gp = run.grains
    if gp is not None:
        g = gp.g
        listing = g.last_contacts.listing if g.last_contacts is not None else None
        same_list = (
            listing is not None
            and g.neighbours is not None
            and listing == (id(g.neighbours), g.neighbours.builds)
        )
        state["grains"] = {
            "g": g,
            "same_list": same_list,
            "f_contact": gp.f_contact,
            "f_fluid": gp.f_fluid,
            "age": gp.age,
            "info": gp.info,
            # of the last exchange only what the next output reports (the exchange itself,
            # its pieces and matrices, is rebuilt at the next step and would be most of it)
            "ex_summary": gp.exchange_summary(),
            "balance": gp.balance,
            "volume0": gp.volume0,
            "series": list(gp.series.entries) if gp.series is not None else None,
        }
    return state


def write(run) -> Path:
    """Write the run's checkpoint (rank 0; collective call): ``OUT/checkpoint.pkl``,
    replaced atomically, so that a run killed while writing keeps the previous one."""
    path = Path(run.out) / FILE
    data = capture(run)
    problem = None
    if run.comm.rank == 0:
        tmp = path.with_suffix(".tmp")
        try:
            with open(tmp, "wb") as fh:
                pickle.dump(data, fh, protocol=pickle.HIGHEST_PROTOCOL)
            os.replace(tmp, path)
        except OSError as e:
            problem = f"checkpoint {path}: {e}"
    problem = run.comm.bcast(problem, root=0)
    if problem:
        raise SimulationError(problem)
    return path


def read(out: str | Path, comm: MPI.Comm) -> dict | None:
    """Rank 0: the checkpoint in ``out`` (SimulationError on every rank if there is none or
    it cannot be read); None on the other ranks."""
    path = Path(out) / FILE
    data, problem = None, None
    if comm.rank == 0:
        try:
            with open(path, "rb") as fh:
                data = pickle.load(fh)
            if data.get("version") != VERSION:
                problem = f"{path}: checkpoint version {data.get('version')}, not {VERSION}"
        except (OSError, pickle.UnpicklingError, EOFError) as e:
            problem = f"no checkpoint to restart from: {path}: {e}"
    problem = comm.bcast(problem, root=0)
    if problem:
        raise SimulationError(problem)
    return data


def _truncate(path: Path, rows: int) -> None:
    """Keep the header and the first ``rows`` data rows of a CSV file."""
    if not path.exists():
        return
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[: rows + 1]))


def restore(run, data: dict | None) -> None:
    """Put a checkpoint's state (rank 0's ``data``) back into a run built for the same case
    (collective). The outputs are cut back to what the checkpoint had written."""
    comm = run.comm
    root = comm.rank == 0
    out = run.output
    shared = comm.bcast(
        {k: data["output"][k] for k in ("area0", "metrics_columns", "gauge_columns")}
        | {"t": data["state"].t, "dt": data["state"].dt, "step": data["state"].step,
           "fallbacks": data["fallbacks"], "timer": data["timer"],
           "volume0": data["grains"]["volume0"] if data["grains"] else None}
        if root
        else None,
        root=0,
    )  # fmt: skip
    if root:
        run.state = data["state"]
        run.budget = data["budget"]
        run.volume_target = data["volume_target"]
        run.memory = data["memory"]
        o = data["output"]
        _truncate(out.csv.path, o["metrics_rows"])
        if out.gauges is not None:
            _truncate(out.gauges.path, o["gauge_rows"])
        if out.pvd is not None and o["pvd"] is not None:
            out.pvd.entries = list(o["pvd"])
    else:
        from pfemdem_fenicsx.run.loop import StepState

        run.state = StepState(t=shared["t"], dt=shared["dt"], step=shared["step"])
    out.budget = run.budget
    out.area0 = shared["area0"]
    rows = comm.bcast(
        (data["output"]["metrics_rows"], data["output"]["gauge_rows"]) if root else None, root=0
    )
    out.csv.resume(shared["metrics_columns"], rows[0])
    if out.gauges is not None:
        out.gauges.resume(shared["gauge_columns"], rows[1])
    run.solver.fallbacks = shared["fallbacks"]
    totals, calls = shared["timer"]
    run.timer.totals.update(totals)
    run.timer.calls.update(calls)
    gp = run.grains
    if gp is not None:
        gp.volume0 = shared["volume0"]
        if root:
            d = data["grains"]
            gp.g = d["g"]
            gp.set_force_scale()
            if d["same_list"]:  # the warm start matches by the Verlet list's identity
                gp.g.last_contacts.listing = (id(gp.g.neighbours), gp.g.neighbours.builds)
            gp.f_contact, gp.f_fluid, gp.age = d["f_contact"], d["f_fluid"], d["age"]
            gp.info, gp.balance = d["info"], d["balance"]
            gp.ex, gp._summary = None, d["ex_summary"]
            if gp.series is not None and d["series"] is not None:
                gp.series.entries = list(d["series"])
