"""Golden outputs: short runs whose metrics.csv is stored under tests/data and must be
reproduced to 1e-12 (relative to each column's scale), so that any change that moves a
result shows up (``tests/test_golden.py``).

Regenerate them only for a change that is meant to move results, and say so in the commit:

    .venv/bin/python tests/golden.py                       # serial goldens
    .venv/bin/mpiexec -n 2 .venv/bin/python tests/golden.py  # the 2-rank goldens
"""

from __future__ import annotations

import sys
from pathlib import Path

from mpi4py import MPI

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data"
QUIET = ["output.png=false", "output.vtk=false", "output.progress_every=0"]
# How the PFEM goldens solve, by the number of ranks: with the runs' own solver (GMRES with
# the fieldsplit) on both. Until linear.repeatable_vector_kernels it did not repeat bit for
# bit (PETSc's VecMDot summed in an order that depended on where malloc put the Krylov
# vectors), and the goldens solved with MUMPS on one rank and compared two-rank runs only up
# to a horizon; docs/solvers.md, "Repeatability".
SOLVE: dict[int, list[str]] = {1: [], 2: []}

#: name -> (case file, overrides). The water dam break to T = t sqrt(2 g / a) = 3 (its
#: particle cloud on rank 0, and spread), the grains dam break to 0.1 s (its grains on rank
#: 0, spread, and spread with the cloud), and a dry collapse
#: (300 grains, settled) for 200 steps.
RUNS = {
    "dam_break_water": (
        "dam_break_water.toml",
        [f"time.end={3.0 / np.sqrt(2 * 9.81 / 0.05715):.12g}", "output.every=5"],
    ),
    # the water dam break with the cloud spread over the ranks (a golden for 2 ranks; on
    # one rank it is dam_break_water)
    "dam_break_water_spread": (
        "dam_break_water.toml",
        [
            f"time.end={3.0 / np.sqrt(2 * 9.81 / 0.05715):.12g}",
            "output.every=5",
            "pfem.spread=true",
        ],
    ),
    "dam_break_grains": ("dam_break_grains.toml", ["time.end=0.1", "output.every=10"]),
    # the grains dam break with the grains stepped on every rank (a golden for 2 ranks; on
    # one rank it is dam_break_grains)
    "dam_break_grains_spread": (
        "dam_break_grains.toml",
        ["time.end=0.1", "output.every=10", "contacts.spread=true"],
    ),
    # and with the particle cloud spread too: every rank projects all the grains on its own
    # elements (a golden for 2 ranks)
    "dam_break_grains_all_spread": (
        "dam_break_grains.toml",
        ["time.end=0.1", "output.every=10", "contacts.spread=true", "pfem.spread=true"],
    ),
    "collapse_dry": (
        "granular_collapse_dry.toml",
        ["grains.count=300", "time.end=0.02", "output.every=10"],
    ),
}

#: Times past which a golden is not compared, by ranks and run (none: every row is).
HORIZON: dict[int, dict[str, float]] = {}

#: Columns that measure round-off: compared as "both below the bound", not digit by digit.
ROUND_OFF = {"third_law_error": 1e-10}


def golden_path(name: str, ranks: int) -> Path:
    return DATA / f"golden_{name}_np{ranks}.csv"


def run(name: str, out: Path, comm: MPI.Comm, more: list[str] | None = None) -> Path:
    """Run golden ``name`` into ``out`` (``more``: further overrides); returns the
    metrics.csv path."""
    from pfemdem_fenicsx.case import load_case
    from pfemdem_fenicsx.run.loop import run_case

    case_file, overrides = RUNS[name]
    solve = SOLVE[min(comm.size, 2)] if "dam_break" in name else []
    case = load_case(ROOT / "cases" / case_file, [*overrides, *solve, *QUIET, *(more or [])])
    run_case(case, out, comm)
    comm.barrier()
    return out / "metrics.csv"


def compare(got: dict, want: dict, rtol: float = 1e-12, until: float = np.inf) -> list[str]:
    """Differences between two metrics tables beyond rtol times each column's largest value,
    in the rows with t <= ``until``."""
    problems = []
    got = {k: v[got["t"] <= until] for k, v in got.items()}
    want = {k: v[want["t"] <= until] for k, v in want.items()}
    if list(got) != list(want):
        return [f"columns differ: {sorted(set(got) ^ set(want))}"]
    for k, w in want.items():
        g = got[k]
        if len(g) != len(w):
            return [f"{len(g)} rows, the golden output has {len(w)}"]
        if w.dtype.kind not in "fi":
            if not np.array_equal(g, w):
                problems.append(f"{k}: differs")
            continue
        if k in ROUND_OFF:
            if np.abs(g).max(initial=0) > ROUND_OFF[k]:
                problems.append(f"{k}: {np.abs(g).max():.3g} above {ROUND_OFF[k]:g}")
            continue
        scale = max(float(np.abs(w).max(initial=0.0)), 1e-300)
        if k.startswith("area_"):  # fractions of the fluid area: their scale is 1
            scale = 1.0
        err = np.abs(g - w) / scale
        if err.max(initial=0.0) > rtol:
            i = int(err.argmax())
            problems.append(f"{k}: row {i} {g[i]!r} against {w[i]!r} ({err[i]:.2g} of its scale)")
    return problems


if __name__ == "__main__":
    import shutil
    import tempfile

    import pfemdem_fenicsx  # noqa: F401

    comm = MPI.COMM_WORLD
    names = sys.argv[1:] or list(RUNS)
    tmp = Path(comm.bcast(tempfile.mkdtemp() if comm.rank == 0 else None, root=0))
    for name in names:
        path = run(name, tmp / name, comm)
        if comm.rank == 0:
            DATA.mkdir(exist_ok=True)
            shutil.copy(path, golden_path(name, comm.size))
            print(f"wrote {golden_path(name, comm.size)}")
