"""Mesh sensitivity of the dam break with grains: the paper's Figures 13 and 14.

Runs ``dam_break_grains.toml`` over its first phase (to --end, default 0.3 s: the gate
opens, water and grains run out, the water hits the far wall) at several free-surface sizes
h_min (h_max = 2.7 h_min, as in the case), each with the case's volume correction and
without it. Leysens et al. (2025), section 5.1, report that the fluid front hardly depends
on h_min / r (their Figure 13) and that the volume is conserved better as the mesh is
refined (Figure 14). Writes into --out one directory per run, ``mesh_study.csv`` (per run:
nodes, steps, cost per step, when the water reaches the far wall, the grain front then,
the volume change without the correction and what the correction gave back) and
``mesh_study.png`` (fronts, and volume without the correction, against T = t sqrt(2 g / a)).

    python cases/grains_mesh_study.py --out results/mesh_study            # 3 sizes, ~5 min
    python cases/grains_mesh_study.py --report --out results/mesh_study   # table, plot only
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.io import read_csv
from pfemdem_fenicsx.run.loop import run_case

HERE = Path(__file__).parent
RADIUS = 1.35e-3  # the case's grain radius
FAR_WALL = 4.0  # Z of the far wall (tank 4 a)


def run_name(h: float, corrected: bool) -> str:
    return f"h{1e3 * h:.2f}mm_{'corrected' if corrected else 'plain'}"


def summarise(h: float, corrected: bool, out: Path, seconds: float | None) -> dict:
    m = read_csv(out / run_name(h, corrected) / "metrics.csv")
    hit = np.flatnonzero(m["Z"] >= FAR_WALL - 0.02)
    i = int(hit[0]) if len(hit) else len(m["t"]) - 1
    row = {
        "h_min_mm": 1e3 * h,
        "h_over_r": h / RADIUS,
        "correction": int(corrected),
        "max_nodes": int(m["n_nodes"].max()),
        "steps": int(m["step"][-1]),
        "T_far_wall": float(m["T"][i]) if len(hit) else float("nan"),
        "Z_grain_at_far_wall": float(m["Z_grain"][i]),
        "volume_change_at_far_wall": float(m["fluid_volume_change"][i]),
        "volume_change_min": float(m["fluid_volume_change"].min()),
        "given_back": float(m["area_correction"][-1]),
    }
    if seconds is not None:
        row["ms_per_step"] = 1e3 * seconds / max(row["steps"], 1)
    return row


def plot(rows: list[dict], out: Path) -> None:
    import matplotlib as mpl

    mpl.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    hs = sorted({r["h_min_mm"] for r in rows}, reverse=True)
    for k, hmm in enumerate(hs):
        colour = f"C{k}"
        lab = f"h_min = {hmm:.2f} mm = {hmm / (RADIUS * 1e3):.2f} r"
        m = read_csv(out / run_name(hmm * 1e-3, True) / "metrics.csv")
        ax.plot(m["T"], m["Z"], "-", color=colour, label=lab + ", fluid")
        ax.plot(m["T"], m["Z_grain"], "--", color=colour, label="grains")
        p = out / run_name(hmm * 1e-3, False) / "metrics.csv"
        if p.exists():
            m = read_csv(p)
            bx.plot(m["T"], 100 * m["fluid_volume_change"], "-", color=colour, label=lab)
    ax.set_xlabel("T = t sqrt(2 g / a)")
    ax.set_ylabel("front Z = x / a")
    ax.set_title("fronts along the floor (volume correction on)")
    ax.legend(fontsize=7)
    bx.set_xlabel("T = t sqrt(2 g / a)")
    bx.set_ylabel("fluid volume change [%]")
    bx.set_title("fluid volume without the correction")
    bx.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "mesh_study.png", dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--h-min", type=float, nargs="+", default=[0.0025, 0.0015, 0.00075])
    ap.add_argument("--end", type=float, default=0.3)
    ap.add_argument("--out", type=Path, default=Path("results/mesh_study"))
    ap.add_argument("--report", action="store_true", help="only the table and the plot")
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    rows = []
    timed = {}  # (h_min_mm, correction) -> ms per step of an earlier run, for --report
    if args.report and (args.out / "mesh_study.csv").exists():
        with open(args.out / "mesh_study.csv") as f:
            for r in csv.DictReader(f):
                if r.get("ms_per_step"):
                    key = (round(float(r["h_min_mm"]), 6), int(r["correction"]))
                    timed[key] = float(r["ms_per_step"])
    for h in args.h_min:
        for corrected in (True, False):
            seconds = None
            if not args.report:
                over = [f"pfem.h_min={h}", f"pfem.h_max={2.7 * h}", f"time.end={args.end}",
                        f"pfem.volume_correction={str(corrected).lower()}",
                        "output.vtk=false", "output.png=false", "output.every=5"]  # fmt: skip
                case = load_case(HERE / "dam_break_grains.toml", over)
                t0 = time.perf_counter()
                run_case(case, args.out / run_name(h, corrected), comm)
                seconds = time.perf_counter() - t0
            if comm.rank == 0:
                row = summarise(h, corrected, args.out, seconds)
                key = (round(1e3 * h, 6), int(corrected))
                if seconds is None and key in timed:
                    row["ms_per_step"] = timed[key]
                rows.append(row)
    if comm.rank != 0:
        return
    keys = list(rows[0])
    with open(args.out / "mesh_study.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    print(" ".join(f"{k:>14}" for k in keys))
    for r in rows:
        print(
            " ".join(f"{r[k]:>14.4g}" if isinstance(r[k], float) else f"{r[k]:>14}" for k in keys)
        )
    plot(rows, args.out)
    print(f"wrote {args.out / 'mesh_study.csv'} and {args.out / 'mesh_study.png'}")


if __name__ == "__main__":
    main()
