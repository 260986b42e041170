"""How the release of the column moves the water dam break's front (Martin & Moyce 1952).

The model of ``dam_break_water.toml`` releases the column at once; an experiment cannot. This
study runs the same case with the column held by a vertical gate at x = a that is lifted at a
constant speed v_g from t = 0 (a moving wall, removed once it clears the column), for several
v_g, and compares the surge front Z = x / a against T = t sqrt(2 g / a) with the measurements
in ``cases/data/martin_moyce_1952_front.csv`` (Martin, J.C. and Moyce, W.J. (1952), Phil.
Trans. R. Soc. A 244, 312-324, Tables 2 and 6) over the window 1 <= T <= 3.3.

For every run it reports the front's deviation from the data and the time shift Delta T that
best aligns the run with the data (least squares on Z over the window) together with the
deviation that remains after that shift: a release model that only delays the flow shows as
a change of Delta T with an unchanged residual. Nothing here changes the case's defaults: it
is the information for choosing a release model.

Writes into --out one directory per run, ``release_study.csv`` and ``release_study.png``.

    python cases/dam_break_release_study.py --out results/db_release      # ~1.5 min
    python cases/dam_break_release_study.py --report --out results/db_release
"""

from __future__ import annotations

import argparse
import csv
import tomllib
from pathlib import Path

from mpi4py import MPI

import numpy as np
from dam_break_mesh_study import T_RANGE, front_axes, reference, timed_run

from pfemdem_fenicsx.case import apply_overrides, case_from_dict
from pfemdem_fenicsx.io import read_csv

HERE = Path(__file__).parent
CASE = HERE / "dam_break_water.toml"
A = 0.05715  # column width (m), as in the case
SQRT_2G_A = float(np.sqrt(2 * 9.81 / A))


def run_name(v_gate: float) -> str:
    return "instant" if v_gate == 0 else f"gate{v_gate:.2f}"


def gated_case(v_gate: float, overrides: list[str]):
    """The case, with a gate at x = a lifted at v_gate (0: no gate, the instant release)."""
    with open(CASE, "rb") as fh:
        data = tomllib.load(fh)
    data = apply_overrides(data, overrides)
    if v_gate > 0:
        top = 0.6
        data["walls"].append(
            {
                "name": "gate",
                "points": [[A, 0.0], [A, top]],
                "velocity": [0.0, v_gate],
                # the gate's foot clears the column top (2a) at 2a / v_gate; remove it then
                "remove": 2 * A / v_gate,
            }
        )
    return case_from_dict(data, source=f"{CASE} + gate at {v_gate} m/s")


def best_shift(T: np.ndarray, Z: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
    """Delta T minimising the squared misfit of Z_run(T - Delta T) against the data in
    T_RANGE (scanned on a 0.005 grid in [-1, 1]), and the largest relative deviation left."""
    sel = (ref[:, 0] >= T_RANGE[0]) & (ref[:, 0] <= T_RANGE[1])
    Td, Zd = ref[sel, 0], ref[sel, 1]
    shifts = np.arange(-1.0, 1.0 + 1e-12, 0.005)
    # the run's Z at T_data - shift; beyond the run's range np.interp holds its ends
    Zs = np.interp(Td[None, :] - shifts[:, None], T, Z)
    k = int(np.argmin(((Zs - Zd) ** 2).sum(axis=1)))
    return float(shifts[k]), float(np.abs(Zs[k] / Zd - 1).max())


def run_all(speeds: list[float], out: Path, comm: MPI.Comm) -> None:
    over = ["output.vtk=false", "output.png=false", "output.every=5", "output.progress_every=0"]
    for v in speeds:
        timed_run(gated_case(v, over), out / run_name(v), comm)


def report(speeds: list[float], out: Path) -> list[dict]:
    ref = reference()
    sel = (ref[:, 0] >= T_RANGE[0]) & (ref[:, 0] <= T_RANGE[1])
    rows = []
    for v in speeds:
        m = read_csv(out / run_name(v) / "metrics.csv")
        T, Z = np.asarray(m["T"]), np.asarray(m["Z"])
        dev = np.interp(ref[sel, 0], T, Z) / ref[sel, 1] - 1
        shift, left = best_shift(T, Z, ref)
        rows.append(
            {
                "v_gate": v,
                "gate_clears_T": 2 * A / v * SQRT_2G_A if v > 0 else 0.0,
                "front_dev_min": float(dev.min()),
                "front_dev_max": float(dev.max()),
                "best_shift_T": shift,
                "best_shift_ms": 1e3 * shift / SQRT_2G_A,
                "dev_after_shift": left,
                "area_change_max": float(np.abs(np.asarray(m["area_change"])).max()),
                "wall_s": float((out / run_name(v) / "wall_time.txt").read_text()),
            }
        )
    with open(out / "release_study.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"{'release':>12} {'clears at T':>11} {'front vs data':>16} {'best shift':>16} "
          f"{'left':>6} {'|dA| max':>9} {'s':>6}")  # fmt: skip
    for r in rows:
        name = "instant" if r["v_gate"] == 0 else f"gate {r['v_gate']:.2f} m/s"
        dev = f"{100 * r['front_dev_min']:+.1f}..{100 * r['front_dev_max']:+.1f}%"
        shift = f"{r['best_shift_T']:+.3f} ({r['best_shift_ms']:+.1f} ms)"
        clears = f"{r['gate_clears_T']:.2f}" if r["v_gate"] > 0 else "-"
        print(f"{name:>12} {clears:>11} {dev:>16} {shift:>16} {100 * r['dev_after_shift']:>5.1f}% "
              f"{100 * r['area_change_max']:>8.2f}% {r['wall_s']:>6.1f}")  # fmt: skip
    plot(rows, out)
    return rows


def plot(rows: list[dict], out: Path) -> None:
    import matplotlib as mpl

    mpl.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    runs = [(out / run_name(r["v_gate"]),
             "instant release" if r["v_gate"] == 0 else f"gate lifted at {r['v_gate']:g} m/s")
            for r in rows]  # fmt: skip
    front_axes(a1, runs, band=True)
    gated = [r for r in rows if r["v_gate"] > 0]
    v = [r["v_gate"] for r in gated]
    a2.plot(v, [100 * r["front_dev_max"] for r in gated], "o-", label="largest deviation")
    a2.plot(v, [100 * r["front_dev_min"] for r in gated], "o--", label="smallest deviation")
    for r in rows:
        if r["v_gate"] == 0:
            for key, c, what in (
                ("front_dev_max", "C0", "largest"),
                ("front_dev_min", "C1", "smallest"),
            ):
                a2.axhline(100 * r[key], color=c, lw=0.8, ls=":", label=f"instant, {what}")
    a2.axhspan(-5, 5, color="0.9", zorder=0, label="±5%")
    a2.set_xscale("log")
    a2.set_xlabel("gate speed v_g (m/s)")
    a2.set_ylabel("front against the data, 1 <= T <= 3.3 (%)")
    a2.set_title("release by a lifted gate")
    a2.legend(fontsize=8)
    a2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "release_study.png", dpi=110)
    plt.close(fig)
    print(f"wrote {out / 'release_study.png'}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--gate-speed", type=float, nargs="+", default=[0.0, 1.0, 2.0, 4.0, 8.0],
                    help="gate speeds in m/s; 0 is the instant release of the case")  # fmt: skip
    ap.add_argument("--out", default="results/db_release")
    ap.add_argument("--report", action="store_true", help="only tabulate and plot")
    args = ap.parse_args()
    if any(v < 0 for v in args.gate_speed):
        ap.error("gate speeds must be >= 0 (0 = instant release)")
    comm = MPI.COMM_WORLD
    out = Path(args.out)
    if not args.report:
        run_all(args.gate_speed, out, comm)
    if comm.rank == 0:
        report(args.gate_speed, out)


if __name__ == "__main__":
    main()
