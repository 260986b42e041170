"""Accuracy against cost for the water dam break (Martin & Moyce 1952, n^2 = 2).

Runs ``dam_break_water.toml`` to the far wall (0.2 s) at several free-surface sizes h_min
(h_max = h_min * 8 / 3, as in the case) and compares the surge front Z = x / a against
T = t sqrt(2 g / a) with the measurements in ``cases/data/martin_moyce_1952_front.csv``
(Martin, J.C. and Moyce, W.J. (1952), Phil. Trans. R. Soc. A 244, 312-324, Tables 2 and 6).
Writes into --out one directory per run, ``mesh_study.csv`` (per run: nodes, steps, wall
time, cost per step, the front's deviation from the data for 1 <= T <= 3.3, its change
against the next finer run, the largest area change) and ``mesh_study.png`` (the fronts
with the data, and the deviation and the area change against the run's cost).

    python cases/dam_break_mesh_study.py --out results/db_mesh_study             # ~3 min
    python cases/dam_break_mesh_study.py --report --out results/db_mesh_study    # table, plot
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
REFERENCE = HERE / "data" / "martin_moyce_1952_front.csv"
T_RANGE = (1.0, 3.3)  # the window compared with the data


def run_name(h: float) -> str:
    return f"h{1e3 * h:.2f}mm"


def reference() -> np.ndarray:
    """(T, Z) rows of the data: the lines after the '#' comments and the 'T,Z' header."""
    lines = [ln for ln in REFERENCE.read_text().splitlines() if ln and not ln.startswith("#")]
    return np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])


def front_on_reference_times(run: Path) -> tuple[np.ndarray, np.ndarray]:
    """The data's T in T_RANGE and the run's Z interpolated there."""
    m = read_csv(run / "metrics.csv")
    ref = reference()
    sel = (ref[:, 0] >= T_RANGE[0]) & (ref[:, 0] <= T_RANGE[1])
    return ref[sel, 0], np.interp(ref[sel, 0], np.asarray(m["T"]), np.asarray(m["Z"]))


def timed_run(case, run: Path, comm: MPI.Comm) -> None:
    """Run the case into ``run`` and keep its wall time in ``run/wall_time.txt``."""
    t0 = time.perf_counter()
    run_case(case, run, comm)
    if comm.rank == 0:
        (run / "wall_time.txt").write_text(f"{time.perf_counter() - t0}\n")


def front_axes(ax, runs: list[tuple[Path, str]], band: bool = False) -> None:
    """The data and the runs' fronts Z(T) (``runs``: directory, label) on ``ax``; with
    ``band`` the data's +-5% too."""
    ref = reference()
    ax.plot(ref[:, 0], ref[:, 1], "ko", label="Martin & Moyce (1952)")
    if band:
        ax.fill_between(ref[:, 0], 0.95 * ref[:, 1], 1.05 * ref[:, 1], color="0.85",
                        label="data ±5%")  # fmt: skip
    for run, label in runs:
        m = read_csv(run / "metrics.csv")
        ax.plot(m["T"], m["Z"], label=label)
    ax.axvspan(*T_RANGE, color="0.93", zorder=0)
    ax.set_xlabel("T = t sqrt(2g/a)")
    ax.set_ylabel("Z = x / a")
    ax.set_xlim(0, 3.6)
    ax.set_ylim(1, 4.2)
    ax.legend(fontsize=8)
    ax.set_title("surge front")


def run_all(sizes: list[float], out: Path, comm: MPI.Comm) -> None:
    for h in sizes:
        over = [f"pfem.h_min={h}", f"pfem.h_max={h * 8 / 3}", "output.vtk=false",
                "output.png=false", "output.every=5", "output.progress_every=0"]  # fmt: skip
        timed_run(load_case(HERE / "dam_break_water.toml", over), out / run_name(h), comm)


def report(sizes: list[float], out: Path) -> list[dict]:
    rows = []
    finer = None
    for h in sorted(sizes):  # finest first, so that each run is compared with the next finer
        run = out / run_name(h)
        m = read_csv(run / "metrics.csv")
        wall = float((run / "wall_time.txt").read_text())
        T, Z = front_on_reference_times(run)
        ref = reference()
        data = np.interp(T, ref[:, 0], ref[:, 1])
        steps = int(m["step"][-1])
        row = {
            "h_min": h,
            "nodes": int(np.max(m["n_nodes"])),
            "steps": steps,
            "wall_s": wall,
            "ms_per_step": 1e3 * wall / max(steps, 1),
            "front_dev_min": float((Z / data - 1).min()),
            "front_dev_max": float((Z / data - 1).max()),
            "change_vs_finer": float(np.abs(Z / finer - 1).max()) if finer is not None else "",
            "area_change_max": float(np.abs(np.asarray(m["area_change"])).max()),
        }
        finer = Z
        rows.append(row)
    rows.sort(key=lambda r: -r["h_min"])
    with open(out / "mesh_study.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"{'h_min':>8} {'nodes':>6} {'steps':>6} {'s':>7} {'ms/step':>8} "
          f"{'front vs data':>16} {'vs finer':>9} {'|dA| max':>9}")  # fmt: skip
    for r in rows:
        chg = f"{100 * r['change_vs_finer']:.2f}%" if r["change_vs_finer"] != "" else "-"
        dev = f"{100 * r['front_dev_min']:+.1f}..{100 * r['front_dev_max']:+.1f}%"
        area = f"{100 * r['area_change_max']:.3f}%"
        print(f"{1e3 * r['h_min']:>6.2f}mm {r['nodes']:>6} {r['steps']:>6} {r['wall_s']:>7.1f} "
              f"{r['ms_per_step']:>8.1f} {dev:>16} {chg:>9} {area:>9}")  # fmt: skip
    plot(rows, out)
    return rows


def plot(rows: list[dict], out: Path) -> None:
    import matplotlib as mpl

    mpl.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    runs = [(out / run_name(r["h_min"]), f"h_min = {1e3 * r['h_min']:.2f} mm ({r['nodes']} nodes)")
            for r in rows]  # fmt: skip
    front_axes(a1, runs)
    cost = [r["wall_s"] for r in rows]
    a2.plot(cost, [100 * r["front_dev_max"] for r in rows], "o-", label="front lead, max (%)")
    a2.plot(cost, [100 * r["area_change_max"] for r in rows], "s-", label="|area change|, max (%)")
    for r, c in zip(rows, cost):
        a2.annotate(f"{1e3 * r['h_min']:.2f} mm", (c, 100 * r["front_dev_max"]), fontsize=8,
                    textcoords="offset points", xytext=(4, 4))  # fmt: skip
    a2.set_xscale("log")
    a2.set_yscale("log")
    a2.set_xticks(cost, [f"{c:.3g}" for c in cost])
    a2.xaxis.set_minor_formatter(mpl.ticker.NullFormatter())
    a2.set_xlabel("wall time of the run to 0.2 s (s, one rank)")
    a2.set_ylabel("% (log scale)")
    a2.set_title("accuracy against cost")
    a2.legend(fontsize=8)
    a2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "mesh_study.png", dpi=110)
    plt.close(fig)
    print(f"wrote {out / 'mesh_study.png'}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--h-min", type=float, nargs="+", default=[0.003, 0.0015, 0.00075])
    ap.add_argument("--out", default="results/db_mesh_study")
    ap.add_argument("--report", action="store_true", help="only tabulate and plot")
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    out = Path(args.out)
    if not args.report:
        run_all(args.h_min, out, comm)
    if comm.rank == 0:
        report(args.h_min, out)


if __name__ == "__main__":
    main()
