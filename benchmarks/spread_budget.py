"""The decomposed contact solve's work on the collapse of ``tests/test_distributed_grains.py``:
the 2000-grain column of cases/granular_collapse_dry.toml, its gate pulled, 50 steps of
2 ms, for each spread budget given (``contacts.spread_budget``, times ``contacts.max_iter``
solves per contact). Per budget: the steps that ran out of it, the solves per contact (mean
and largest over the sub-steps), the gluing rounds and the largest and mean overlap. On one
rank the spread step is the serial queue (the budget is max_iter).

Prints a table and writes benchmarks/results/spread_budget_np<ranks>.csv.

    .venv/bin/mpiexec -n 3 .venv/bin/python benchmarks/spread_budget.py --budget 1 2 4
"""

from __future__ import annotations

import argparse
import dataclasses
import pickle
from pathlib import Path

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.dem import distributed as dd
from pfemdem_fenicsx.dem import parts
from pfemdem_fenicsx.dem.contacts import max_overlap
from pfemdem_fenicsx.io import write_table
from pfemdem_fenicsx.run.build import contact_law_for, grains_for, walls_for

ROOT = Path(__file__).resolve().parents[1]


def run(comm: MPI.Comm, case, g0, budget: float, steps: int, dt: float) -> dict:
    """The collapse with this budget: its row of the table."""
    walls, gravity = walls_for(case), np.asarray(case.physics.gravity, dtype=float)
    law = dataclasses.replace(contact_law_for(case), spread_budget=budget)
    part = parts.spread_grains(comm, pickle.loads(pickle.dumps(g0)) if comm.rank == 0 else None)
    solves, rounds, short, overlaps = [], [], 0, []
    solve = dd.solve_part

    def counted(*args, **kw):
        info = solve(*args, **kw)
        solves.append(info.iterations)
        rounds.append(info.rounds)
        return info

    dd.solve_part = counted
    try:
        for k in range(steps):
            walls.move_to(k * dt)
            info = dd.advance_part(comm, part, k * dt, dt, gravity, walls, law)
            short += not info.converged
            out = comm.bcast(parts.gather_grains(comm, part), root=0)
            g = pickle.loads(pickle.dumps(g0))
            g.y = out["y"]
            overlaps.append(max_overlap(g, walls))
    finally:
        dd.solve_part = solve
    return {"ranks": comm.size, "budget": budget, "max_solves": round(budget * law.max_iter),
            "steps": steps, "out_of_budget": short, "solves_mean": float(np.mean(solves)),
            "solves_max": int(max(solves)), "rounds_mean": float(np.mean(rounds)),
            "rounds_max": int(max(rounds)), "overlap_max": float(max(overlaps)),
            "overlap_mean": float(np.mean(overlaps))}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--budget", type=float, nargs="+", default=[1.0, 2.0])
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--dt", type=float, default=2e-3)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    case = load_case(ROOT / "cases" / "granular_collapse_dry.toml")
    g0 = comm.bcast(grains_for(case) if comm.rank == 0 else None, root=0)
    rows = [run(comm, case, g0, b, args.steps, args.dt) for b in args.budget]
    if comm.rank != 0:
        return
    cols = list(rows[0])
    print(" ".join(f"{c:>13}" for c in cols))
    for r in rows:
        print(" ".join(f"{r[c]:>13.4g}" if isinstance(r[c], float) else f"{r[c]:>13}"
                       for c in cols))  # fmt: skip
    out = Path(args.out or ROOT / "benchmarks" / "results" / f"spread_budget_np{comm.size}.csv")
    write_table(out, rows)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
