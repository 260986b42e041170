"""The grains' NSCD step on one rank (``dem.step.advance``, the run's path today) and spread
over the ranks (``dem.distributed.advance_part``), for the same slab.

The slab is the 27,960 grains of cases/lituya_bay.toml (its contact law: friction 0.93,
Verlet skin 4 r_min, tolerance 1e-3 r), released on the slope and slid dry for ``--relax``
seconds on rank 0 in steps of 5 ms; then ``--steps`` steps of ``--dt`` are timed (after one
untimed step that loads the compiled kernels), on one rank by both paths, on several by the
spread one. Per path: the sub-steps; per sub-step, the milliseconds of detection (with the
list builds and, spread, the ghosts and the migration) and of the contact solve, and the
mean and the median over the steps of the whole (the frictional solve stalls now and then at
its budget of solves, in one path's trajectory and not the other's: the median is the usual
step); the median solves per contact;
for the spread path the gluing rounds per sub-step, the grains split among ranks, the list
builds, the rebalances and the grain-count imbalance.

Prints a table and writes benchmarks/results/distributed_grains_np<ranks>.csv.

    .venv/bin/python benchmarks/distributed_grains.py
    .venv/bin/mpiexec -n 2 .venv/bin/python benchmarks/distributed_grains.py
"""

from __future__ import annotations

import argparse
import pickle
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.dem import distributed as dd
from pfemdem_fenicsx.dem import parts
from pfemdem_fenicsx.dem.step import advance
from pfemdem_fenicsx.io import write_table
from pfemdem_fenicsx.pfem.decomposition import imbalance
from pfemdem_fenicsx.run.build import contact_law_for, grains_for, walls_for
from pfemdem_fenicsx.timing import StageTimer

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--relax", type=float, default=0.5, help="dry slide before (s)")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--dt", type=float, default=5e-3)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    case = load_case(ROOT / "cases" / "lituya_bay.toml")
    walls, law = walls_for(case), contact_law_for(case)
    gravity = np.asarray(case.physics.gravity, dtype=float)
    g0 = None
    if comm.rank == 0:
        g0 = grains_for(case)
        t, dt = 0.0, 5e-3
        while t < args.relax - 1e-12:
            walls.move_to(t)
            advance(g0, t, dt, gravity, walls, law)
            t += dt
        g0.last_contacts = g0.neighbours = None
        print(f"{g0.count} grains slid {args.relax:g} s; {comm.size} rank(s)")
    t0 = comm.bcast(args.relax, root=0)
    rows = []
    if comm.size == 1:
        g = pickle.loads(pickle.dumps(g0))
        rows.append(serial_row(g, t0, args, gravity, walls, law))
    rows.append(spread_row(comm, g0, t0, args, gravity, walls, law))
    if comm.rank == 0:
        print(f"{'path':>7} {'ranks':>5} {'substeps':>8} {'detect ms':>9} {'solve ms':>9} "
              f"{'mean ms':>8} {'median ms':>9} {'solves/c':>8} {'rounds':>6} {'split':>6} "
              f"{'builds':>6}")  # fmt: skip
        for r in rows:
            print(f"{r['path']:>7} {r['ranks']:>5} {r['substeps']:>8} "
                  f"{r['detect_ms_per_substep']:>9.2f} {r['solve_ms_per_substep']:>9.2f} "
                  f"{r['total_ms_per_substep']:>8.2f} {r['median_ms_per_substep']:>9.2f} "
                  f"{r['solves_per_contact']:>8.1f} "
                  f"{r['rounds_per_substep']:>6.1f} {r['split_grains']:>6} "
                  f"{r['builds']:>6}")  # fmt: skip
        out = args.out or ROOT / "benchmarks" / "results" / f"distributed_grains_np{comm.size}.csv"
        write_table(out, rows)


def _row(path, ranks, grains, substeps, timer, wall, per_step, solves, rounds, split, builds,
         rebalances, imb) -> dict:  # fmt: skip
    detect, solve = timer.totals["dem-detect"], timer.totals["dem-solve"]
    return {"path": path, "ranks": ranks, "grains": grains, "substeps": substeps,
            "detect_ms_per_substep": 1e3 * detect / substeps,
            "solve_ms_per_substep": 1e3 * solve / substeps,
            "total_ms_per_substep": 1e3 * wall / substeps,
            "median_ms_per_substep": 1e3 * float(np.median(per_step)),
            "solves_per_contact": float(np.median(solves)), "rounds_per_substep": rounds,
            "split_grains": split, "builds": builds, "rebalances": rebalances,
            "count_imbalance": imb}  # fmt: skip


def serial_row(g, t0, args, gravity, walls, law) -> dict:
    walls.move_to(t0)
    advance(g, t0, args.dt, gravity, walls, law)  # loads the kernels
    timer, n, solves, per_step, t = StageTimer(), 0, [], [], t0 + args.dt
    builds0 = g.neighbours.builds
    start = time.perf_counter()
    for _ in range(args.steps):
        walls.move_to(t)
        s0 = time.perf_counter()
        info = advance(g, t, args.dt, gravity, walls, law, timer=timer)
        per_step.append((time.perf_counter() - s0) / info.substeps)
        n += info.substeps
        solves.append(info.iterations)
        t += args.dt
    wall = time.perf_counter() - start
    return _row("serial", 1, g.count, n, timer, wall, per_step, solves, 1.0, 0,
                g.neighbours.builds - builds0, 0, 0.0)  # fmt: skip


def spread_row(comm, g0, t0, args, gravity, walls, law) -> dict:
    part = parts.spread_grains(comm, pickle.loads(pickle.dumps(g0)) if comm.rank == 0 else None)
    walls.move_to(t0)
    dd.advance_part(comm, part, t0, args.dt, gravity, walls, law)  # loads the kernels
    solve, seen = dd.solve_part, []

    def counted(*a, **k):
        info = solve(*a, **k)
        seen.append(info)
        return info

    dd.solve_part = counted
    builds0 = part.builds
    timer, n, solves, per_step, t = StageTimer(), 0, [], [], t0 + args.dt
    comm.barrier()
    start = time.perf_counter()
    try:
        for _ in range(args.steps):
            walls.move_to(t)
            s0 = time.perf_counter()
            info = dd.advance_part(comm, part, t, args.dt, gravity, walls, law, timer=timer)
            per_step.append(comm.allreduce(time.perf_counter() - s0, op=MPI.MAX) / info.substeps)
            n += info.substeps
            solves.append(info.iterations)
            t += args.dt
        wall = comm.allreduce(time.perf_counter() - start, op=MPI.MAX)
    finally:
        dd.solve_part = solve
    for stage in ("dem-detect", "dem-solve"):  # the slowest rank's
        timer.totals[stage] = comm.allreduce(timer.totals[stage], op=MPI.MAX)
    return _row("spread", comm.size, part.count, n, timer, wall, per_step, solves,
                float(np.mean([s.rounds for s in seen])), max(s.glued for s in seen),
                part.builds - builds0, part.rebalances, imbalance(comm, part.n_own))  # fmt: skip


if __name__ == "__main__":
    main()
