"""Checkpoints of a PFEM run and its restart.

Between two steps a run's state is that of its phases: the clock, the particle cloud (the
particles, the triangulation the next adaptation starts from, the area budget and the
remesher's memory), the fluid solver (its fallback count), the grains (their state, the
contact impulses that warm start the next step, the Verlet list) and the outputs (the rows
and frames written, the cost so far). A checkpoint is each phase's ``state()`` under its
name; a restart builds the run afresh and hands each phase its ``restore``. The finite-element
mesh and the exchange are rebuilt from the particles every step, so they hold nothing a
restart needs. A restarted run repeats the uninterrupted one bit for bit where its solve
repeats (``tests/test_checkpoint.py``).
"""

from __future__ import annotations

import dataclasses
import os
import pickle
from pathlib import Path

from mpi4py import MPI

from pfemdem_fenicsx.case import Case
from pfemdem_fenicsx.errors import SimulationError

FILE = "checkpoint.pkl"
VERSION = 2


def capture(case: Case, phases: dict, comm: MPI.Comm) -> dict | None:
    """Rank 0: the run's state between two steps, each phase's under its name; None on the
    other ranks (collective: a phase with ``collective_state`` gathers its ranks' parts)."""
    gathered = {k: p.state() for k, p in phases.items() if getattr(p, "collective_state", False)}
    if comm.rank != 0:
        return None
    return {"version": VERSION, "case": case} | {
        k: gathered[k] if k in gathered else p.state() for k, p in phases.items()
    }


def write(path: Path, data: dict | bytes | None, comm: MPI.Comm) -> Path:
    """Write rank 0's checkpoint ``data`` (a state, or one already pickled) to ``path``,
    replaced atomically so that a run killed while writing keeps the previous one
    (collective)."""
    problem = None
    if comm.rank == 0:
        tmp = path.with_suffix(".tmp")
        try:
            blob = data if isinstance(data, bytes) else pickle.dumps(data, pickle.HIGHEST_PROTOCOL)
            tmp.write_bytes(blob)
            os.replace(tmp, path)
        except OSError as e:
            problem = f"checkpoint {path}: {e}"
    problem = comm.bcast(problem, root=0)
    if problem:
        raise SimulationError(problem)
    return path


def read(out: str | Path, comm: MPI.Comm) -> dict:
    """The checkpoint in ``out``, on every rank (SimulationError on every rank if there is
    none or it cannot be read)."""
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
    return comm.bcast(data, root=0)


def restore(phases: dict, data: dict) -> None:
    """Hand each phase its state from the checkpoint (collective)."""
    for name, phase in phases.items():
        phase.restore(data[name])


def check_same_case(case: Case, data: dict) -> None:
    """A restart continues the run the checkpoint was taken from: only ``time.end`` and the
    ``[output]`` section may differ."""
    old, new = dataclasses.asdict(data["case"]), dataclasses.asdict(case)
    for d in (old, new):
        d.pop("output", None)
        d.pop("source", None)
        d["time"].pop("end", None)
    diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    if diff:
        named = []
        for section in diff:
            a, b = old.get(section), new.get(section)
            if isinstance(a, dict) and isinstance(b, dict):
                named += [f"{section}.{k} = {a.get(k)!r} in the checkpoint, {b.get(k)!r} here"
                          for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]  # fmt: skip
            else:
                named.append(f"[{section}]")
        raise SimulationError("--restart: the case differs from the checkpoint's: "
                              + "; ".join(named) + " (only time.end and [output] may change; "
                              "give the run's own --set values again)")  # fmt: skip
