"""Checkpoints and restarts of PFEM runs (``checkpoint``). A restarted run repeats
the uninterrupted one's metrics.csv bit for bit on one rank, with the runs' own solver
(GMRES with the fieldsplit; repeatable since ``linear.repeatable_vector_kernels``) and with
MUMPS, and to 1e-12 on two ranks; SIGTERM stops a run cleanly with a checkpoint to continue
from."""

import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest

from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.errors import SimulationError
from pfemdem_fenicsx.run.clock import RunInterrupted
from pfemdem_fenicsx.run.loop import run_case

ROOT = Path(__file__).resolve().parents[1]
QUIET = ["output.png=false", "output.vtk=false", "output.progress_every=0"]


def _table(path: Path) -> list[str]:
    return path.read_text().splitlines()


@pytest.mark.parametrize(
    "name, overrides",
    [
        ("dam_break_water", ["time.end=0.08", "output.every=3"]),
        ("dam_break_grains", ["time.end=0.04", "output.every=3"]),
        ("dam_break_grains", ["time.end=0.04", "output.every=3", "solver.kind=mumps"]),
    ],
)
def test_restart_repeats_the_uninterrupted_run_bit_for_bit(tmp_path, name, overrides):
    """The same case run straight through (2k steps) and stopped at step k (as SIGTERM would
    stop it: a checkpoint, then RunInterrupted) then restarted: metrics.csv (and gauges.csv) are the
    same text, every digit, on one rank, with the default GMRES and with MUMPS; the grains
    case's too (contact warm starts, Verlet list, the exchange's running fields)."""
    from pfemdem_fenicsx.io import read_csv

    comm = MPI.COMM_SELF
    sets = [*overrides, *QUIET]
    case = load_case(ROOT / "cases" / f"{name}.toml", sets)
    run_case(case, tmp_path / "straight", comm)
    k = int(read_csv(tmp_path / "straight" / "metrics.csv")["step"][-1]) // 2  # 2k steps
    with pytest.raises(RunInterrupted):
        run_case(case, tmp_path / "stopped", comm, stop_at=k)
    assert (tmp_path / "stopped" / "checkpoint.pkl").exists()
    rows_at_stop = len(_table(tmp_path / "stopped" / "metrics.csv"))
    run_case(case, tmp_path / "stopped", comm, restart=True)
    a = _table(tmp_path / "straight" / "metrics.csv")
    b = _table(tmp_path / "stopped" / "metrics.csv")
    assert 2 < rows_at_stop < len(a)  # it did stop part-way
    assert a == b


def test_restart_refuses_a_changed_case_or_a_missing_checkpoint(tmp_path):
    """Only time.end and [output] may change on a restart; without a checkpoint there is
    nothing to restart from. Both say so."""
    comm = MPI.COMM_SELF
    sets = ["time.end=0.02", *QUIET]
    case = load_case(ROOT / "cases" / "dam_break_water.toml", sets)
    with pytest.raises(SimulationError, match="no checkpoint"):
        run_case(case, tmp_path / "none", comm, restart=True)
    with pytest.raises(RunInterrupted):
        run_case(case, tmp_path / "a", comm, stop_at=3)
    other = load_case(ROOT / "cases" / "dam_break_water.toml", [*sets, "fluid.viscosity=2e-3"])
    with pytest.raises(
        SimulationError, match=re.escape("fluid.viscosity = 0.001 in the checkpoint, 0.002")
    ):
        run_case(other, tmp_path / "a", comm, restart=True)
    longer = load_case(ROOT / "cases" / "dam_break_water.toml", ["time.end=0.03", *QUIET])
    summary = run_case(longer, tmp_path / "a", comm, restart=True)
    assert summary.t == pytest.approx(0.03)


@pytest.mark.slow
def test_sigterm_writes_a_checkpoint_and_the_restart_finishes(tmp_path):
    """``pfemdem run`` stopped by SIGTERM mid-run exits with 128 + 15 after writing a
    checkpoint; the command it prints to continue (with the run's own ``--set`` values)
    finishes the run, and its last metrics row is the uninterrupted run's."""
    exe = [
        sys.executable,
        "-m",
        "pfemdem_fenicsx.cli",
        "run",
        str(ROOT / "cases" / "dam_break_water.toml"),
    ]
    sets = ["time.end=0.3", *QUIET]
    args = [a for s in sets for a in ("--set", s)]
    out = tmp_path / "run"
    p = subprocess.Popen([*exe, *args, "--out", str(out)], stderr=subprocess.PIPE, text=True)
    while not (out / "metrics.csv").exists() or len(_table(out / "metrics.csv")) < 3:
        time.sleep(0.2)
        assert p.poll() is None, "the run finished before it could be stopped"
    os.kill(p.pid, signal.SIGTERM)
    _, err = p.communicate(timeout=300)
    assert p.returncode == 128 + signal.SIGTERM, err
    assert "checkpoint" in err and (out / "checkpoint.pkl").exists()
    command = shlex.split(err.split("continue with ")[-1])
    assert command[:2] == ["pfemdem", "run"] and command[-2:] == ["--restart", str(out)]
    assert command[2:-2] == [str(ROOT / "cases" / "dam_break_water.toml"), *args]
    done = subprocess.run([*exe[:3], *command[1:]], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    straight = tmp_path / "straight"
    subprocess.run([*exe, *args, "--out", str(straight)], check=True, capture_output=True)
    assert _table(out / "metrics.csv")[-1] == _table(straight / "metrics.csv")[-1]
    assert np.isclose(float(_table(out / "metrics.csv")[-1].split(",")[0]), 0.3)


@pytest.mark.mpi
def test_restart_on_the_ranks_of_the_run(tmp_path):
    """The restart criterion on every rank of the run (two under ``mpiexec -n 2``):
    the coupled grains dam break runs 2k steps straight through, and again stopped at step k
    and restarted (the checkpoint is rank 0's; the other ranks rebuild their part from it).
    The rows written before the checkpoint are kept as they were, every digit, and every
    column of every row after it agrees with the uninterrupted run's to 1e-12 of the
    column's scale (measured: bit for bit). Before ``linear.repeatable_vector_kernels`` two
    uninterrupted two-rank runs differed by up to 2e-9 and this compared only the front."""
    from pfemdem_fenicsx.io import read_csv

    comm = MPI.COMM_WORLD
    case = load_case(
        ROOT / "cases" / "dam_break_grains.toml", ["time.end=0.04", "output.every=3", *QUIET]
    )
    base = Path(comm.bcast(str(tmp_path), root=0))
    run_case(case, base / "straight", comm)
    a = read_csv(base / "straight" / "metrics.csv")
    k = int(a["step"][-1]) // 2
    with pytest.raises(RunInterrupted):
        run_case(case, base / "stopped", comm, stop_at=k)
    comm.barrier()
    before = _table(base / "stopped" / "metrics.csv")
    run_case(case, base / "stopped", comm, restart=True)
    comm.barrier()
    after = _table(base / "stopped" / "metrics.csv")
    assert after[: len(before)] == before and 2 < len(before) < len(after)
    b = read_csv(base / "stopped" / "metrics.csv")
    assert list(a) == list(b) and len(a["t"]) == len(b["t"])
    for col in a:
        x, y = np.asarray(a[col], float), np.asarray(b[col], float)
        scale = max(np.abs(x).max(), 1e-300)
        assert np.abs(x - y).max() <= 1e-12 * scale, (col, np.abs(x - y).max(), scale)


def test_a_failed_step_says_where_and_leaves_the_last_good_state(tmp_path, monkeypatch):
    """A step whose solve fails (here a SolverError injected at the 6th solve) stops the run
    with the stage, step and time in the message; failure.json holds the same, and the
    checkpoint is the state at the start of that step: a restart from it (with the solver
    working again) repeats the uninterrupted run's metrics.csv bit for bit."""
    import json

    from pfemdem_fenicsx.fluid.linear import SolverError
    from pfemdem_fenicsx.run.fluid import FluidPhase

    comm = MPI.COMM_SELF
    sets = ["time.end=0.05", "output.every=2", *QUIET, "solver.kind=mumps"]
    case = load_case(ROOT / "cases" / "dam_break_grains.toml", sets)
    run_case(case, tmp_path / "straight", comm)
    real, calls = FluidPhase.solve, []

    def failing(phase, fe, dt):
        calls.append(dt)
        if len(calls) == 6:
            raise SolverError("GMRES diverged (injected)")
        return real(phase, fe, dt)

    monkeypatch.setattr(FluidPhase, "solve", failing)
    with pytest.raises(SimulationError, match=r"step 6 .*stage solve: GMRES diverged"):
        run_case(case, tmp_path / "failed", comm)
    report = json.loads((tmp_path / "failed" / "failure.json").read_text())
    assert report["stage"] == "solve" and report["step"] == 6 and "injected" in report["error"]
    monkeypatch.setattr(FluidPhase, "solve", real)
    run_case(case, tmp_path / "failed", comm, restart=True)
    assert _table(tmp_path / "failed" / "metrics.csv") == _table(
        tmp_path / "straight" / "metrics.csv"
    )


@pytest.mark.parametrize(
    "name, end, longer, more",
    [
        ("dam_break_water", 0.04, 0.08, ["output.every=10", "output.vtk=true", "output.png=true"]),
        ("dam_break_grains", 0.02, 0.04, ["output.every=3", *QUIET]),
        # the end 1e-7 s past ten steps of dt_max: the last two steps share 1.0001e-3 s
        ("dam_break_water", 0.0100001, 0.02, ["output.every=1", *QUIET]),
    ],
)
def test_a_finished_run_extended_repeats_the_longer_run_bit_for_bit(tmp_path, name, end,
                                                                    longer, more):  # fmt: skip
    """A finished run leaves its checkpoint: the state at the start of its last step, or of
    the two that share the time left. A restart with a later time.end takes those steps as
    the longer run takes them (not cut at the old end): metrics.csv is the longer run's byte
    for byte (one line ending throughout), and the frames and PNGs are the longer run's,
    none left over from the shorter run's end."""
    comm = MPI.COMM_SELF
    sets = [*more, "output.progress_every=0"]
    path = ROOT / "cases" / f"{name}.toml"
    run_case(load_case(path, [*sets, f"time.end={longer}"]), tmp_path / "straight", comm)
    run_case(load_case(path, [*sets, f"time.end={end}"]), tmp_path / "extended", comm)
    assert (tmp_path / "extended" / "checkpoint.pkl").exists()
    short = (tmp_path / "extended" / "metrics.csv").read_bytes()
    if end == 0.0100001:
        dts = [float(line.split(b",")[1]) for line in short.splitlines()[-2:]]
        assert dts == pytest.approx([0.50005e-3, 0.50005e-3], rel=1e-9)
    run_case(load_case(path, [*sets, f"time.end={longer}"]), tmp_path / "extended", comm,
             restart=True)  # fmt: skip
    a = (tmp_path / "straight" / "metrics.csv").read_bytes()
    b = (tmp_path / "extended" / "metrics.csv").read_bytes()
    assert len(short) < len(b) and b"\r" not in b
    assert a == b
    for pattern in ("snapshot_*.png", "fluid_*.vtu", "fluid.pvd"):
        names = [sorted(p.name for p in (tmp_path / d).glob(pattern))
                 for d in ("straight", "extended")]  # fmt: skip
        assert names[0] == names[1], pattern
    if "output.vtk=true" in more:
        pvd = [(tmp_path / d / "fluid.pvd").read_text() for d in ("straight", "extended")]
        assert pvd[0] == pvd[1] and len(names[0]) > 0


@pytest.mark.parametrize("left", [1.0001e-3, 1.04e-3, 1.06e-3, 1.5e-3, 2.5e-3, 1.2])
def test_no_sliver_of_a_last_step(left):
    """With dt_max = 1 ms and the end ``left`` away, the steps reach it exactly, none shorter
    than TAIL (5%) of dt_max: 1.0001 ms and 1.04 ms in two halves, 1.06 ms as 1 ms and
    0.06 ms; 1.2 s, where the clock's sum of 1199 steps falls short of 1.199 s by round-off,
    in 1200 steps of dt_max, the last not halved."""
    from pfemdem_fenicsx.run.clock import TAIL, TimeControl

    case = load_case(ROOT / "cases" / "dam_break_water.toml", [f"time.end={left}"])
    clock = TimeControl(case, MPI.COMM_SELF)
    steps = []
    while not clock.done:
        steps.append(clock.choose_step(1e-9))  # at rest: dt_max
        clock.tick()
    assert sum(steps) == pytest.approx(left, rel=1e-12)
    assert min(steps) >= TAIL * case.pfem.dt_max
    assert max(steps) <= case.pfem.dt_max * (1 + 1e-9)
    if left == 1.2:
        assert len(steps) == 1200
