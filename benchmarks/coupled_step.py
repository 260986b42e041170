"""Per-stage cost of a coupled PFEM-DEM step: the dam break with 279 grains.

Runs cases/dam_break_grains.toml over its first phase (to --end, default 0.15 s: the gate
opens and water and grains run out along the floor) at the given free-surface sizes h_min
(h_max = 2.7 h_min as in the case), and prints milliseconds per step for each stage of the
paper's Figure 4: remesh (triangulate, alpha shape, colour, adapt), mesh (dolfinx mesh),
setup (spaces, forms, maps), assembly, solve, coupling (overlaps, exchange fields, forces),
dem (NSCD, sub-steps included) and advection, then whether the coupling costs no more than
the fluid solve. Writes benchmarks/results/coupled_step.csv.

    .venv/bin/python benchmarks/coupled_step.py [--h-min 0.0025 0.0015] [--end 0.15]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from mpi4py import MPI

from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.io import read_csv, write_table
from pfemdem_fenicsx.run.loop import run_case
from pfemdem_fenicsx.timing import STAGES

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--h-min", type=float, nargs="+", default=[0.0025, 0.0015])
    ap.add_argument("--end", type=float, default=0.15)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "coupled_step.csv"))
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    rows = []
    for h in args.h_min:
        over = [f"pfem.h_min={h}", f"pfem.h_max={2.7 * h}", f"time.end={args.end}",
                "output.vtk=false", "output.png=false", "output.every=1000000",
                "output.progress_every=0"]  # fmt: skip
        case = load_case(ROOT / "cases" / "dam_break_grains.toml", over)
        with tempfile.TemporaryDirectory() as d:
            d = comm.bcast(d, root=0)
            summary = run_case(case, Path(d) / "run", comm)
            if comm.rank == 0:
                t = read_csv(Path(d) / "run" / "timings.csv")
                m = read_csv(Path(d) / "run" / "metrics.csv")
                tot = dict(zip(t["stage"], t["total_s"]))
                per = {s: 1e3 * tot.get(s, 0.0) / summary.steps for s in STAGES}
                per["total"] = sum(per.values()) - per["output"]
                rows.append({"h_min": h, "nodes": int(m["n_nodes"][-1]), "steps": summary.steps,
                             "grains": case.grains.count, **per})  # fmt: skip
    if comm.rank != 0:
        return
    cols = [s for s in STAGES if s != "output"] + ["total"]
    print(f"{'h_min':>8} {'nodes':>6} {'steps':>6} " + " ".join(f"{c:>10}" for c in cols)
          + "   [ms per step]")  # fmt: skip
    for r in rows:
        print(f"{r['h_min']:>8.4f} {r['nodes']:>6} {r['steps']:>6} "
              + " ".join(f"{r[c]:>10.1f}" for c in cols))  # fmt: skip
        verdict = "no more than" if r["coupling"] <= r["solve"] else "MORE than"
        print(
            f"{'':>22}coupling {r['coupling']:.1f} ms costs {verdict} the solve {r['solve']:.1f} ms"
        )
    write_table(args.out, rows)


if __name__ == "__main__":
    main()
