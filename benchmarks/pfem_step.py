"""Per-stage cost of a PFEM water step at several resolutions, and how each stage grows.

The Martin & Moyce column (cases/dam_break_water.toml) with a uniform size h (no grading), so
that the particle count is set by h: about 5k, 20k and 100k particles by default. Each size
runs a few steps (the first, with the JIT and set-up, is left out of the per-step figures).
Prints a table of milliseconds per step and stage, the exponent b of each stage's cost ~ N^b
between the smallest and largest size, and writes benchmarks/results/pfem_step.csv and a
stacked chart of the stages against N, pfem_step.png (docs/img/pfem_step_cost.png).

    .venv/bin/python benchmarks/pfem_step.py [--particles 5000 20000 100000] [--steps 8]
    .venv/bin/mpiexec -n 2 .venv/bin/python benchmarks/pfem_step.py --particles 100000
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.io import read_csv, write_table
from pfemdem_fenicsx.run.loop import run_case
from pfemdem_fenicsx.timing import STAGES

ROOT = Path(__file__).resolve().parents[1]
COLUMN_AREA = 2 * 0.05715**2


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--particles", type=int, nargs="+", default=[5000, 20000, 100000])
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--solver", default="gmres-fieldsplit")
    ap.add_argument(
        "--set",
        dest="extra",
        action="append",
        default=[],
        help="more case overrides, e.g. --set solver.rtol=1e-6",
    )
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "pfem_step.csv"))
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    rows = []
    for n in args.particles:
        h = float(np.sqrt(2 * COLUMN_AREA / (np.sqrt(3) * n)))  # triangular lattice density
        res = {}
        # a warm-up run (imports, JIT cache, first-touch memory) is discarded; the difference
        # of the other two removes the one-off set-up and first step
        for steps in (1, 1, 1 + args.steps):
            dt = 0.5 * h / 1.0  # fixed step of the order of the CFL step at 1 m/s
            over = [f"pfem.h_min={h}", f"pfem.h_max={h}", f"pfem.dt_max={dt}",
                    f"pfem.dt_min={dt}", f"time.end={steps * dt}", f"solver.kind={args.solver}",
                    "output.vtk=false", "output.png=false", f"output.every={10**6}",
                    "output.progress_every=0", *args.extra]  # fmt: skip
            case = load_case(ROOT / "cases" / "dam_break_water.toml", over)
            with tempfile.TemporaryDirectory() as d:
                d = comm.bcast(d, root=0)
                run_case(case, Path(d) / "run", comm)
                if comm.rank == 0:
                    t = read_csv(Path(d) / "run" / "timings.csv")
                    m = read_csv(Path(d) / "run" / "metrics.csv")
                    res[steps] = (dict(zip(t["stage"], t["total_s"])), int(m["n_nodes"][0]))
        if comm.rank == 0:
            (t1, nodes), (tn, _) = res[1], res[1 + args.steps]
            per = {s: 1e3 * (tn.get(s, 0.0) - t1.get(s, 0.0)) / args.steps for s in STAGES}
            per["total"] = sum(per.values()) - per["output"]
            rows.append({"ranks": comm.size, "solver": args.solver, "h": h, "nodes": nodes, **per})
    if comm.rank != 0:
        return
    cols = [s for s in STAGES if s not in ("dem", "coupling", "output")] + ["total"]
    print(f"{'nodes':>8} {'ranks':>5} " + " ".join(f"{c:>10}" for c in cols) + "   [ms per step]")
    for r in rows:
        print(f"{r['nodes']:>8} {r['ranks']:>5} " + " ".join(f"{r[c]:>10.1f}" for c in cols))
    if len(rows) > 1:
        lo, hi = rows[0], rows[-1]
        ratio = np.log(hi["nodes"] / lo["nodes"])
        exps = {c: np.log(max(hi[c], 1e-9) / max(lo[c], 1e-9)) / ratio for c in cols}
        print(f"{'N^b, b =':>14} " + " ".join(f"{exps[c]:>10.2f}" for c in cols))
    write_table(args.out, rows)
    if len(rows) > 1:
        plot(rows, cols, Path(args.out).with_suffix(".png"))


def plot(rows: list[dict], cols: list[str], path: Path) -> None:
    """Stacked per-stage milliseconds per step against nodes, with the 1.5 s goal at 1e5
    and the fixed-mesh code's 0.26 s at 17.6k nodes scaled linearly."""
    import matplotlib as mpl

    mpl.use("Agg")
    import matplotlib.pyplot as plt

    stages = [c for c in cols if c != "total"]
    n = np.array([r["nodes"] for r in rows], dtype=float)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.stackplot(n, *[[r[c] / 1e3 for r in rows] for c in stages], labels=stages, alpha=0.85)
    ax.plot(n, 0.26 * n / 17.6e3, "k--", lw=1, label="fixed-mesh FEM, 0.26 s at 17.6k (x N)")
    ax.plot([1e5], [1.5], "r*", ms=10, label="goal: 1.5 s at 1e5")
    ax.set_xlabel("nodes")
    ax.set_ylabel("s per step (one rank)")
    ax.set_title("PFEM water step: where the time goes")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
