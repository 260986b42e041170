"""The Bingham channel (``bingham_channel.toml``) on three meshes: accuracy against cost.

Runs the case at h = H/10, H/20 and H/40 and measures each steady profile on x = 2 m against
the analytic plug flow (``pfemdem_fenicsx.analysis.channel``): the largest error of u_x over
the plug's speed and the error of the plug's edges. Writes ``bingham_study.csv`` (with the
wall time and Newton's iterations of each run) and ``bingham_profile.png``: the profiles
against the analytic one, and the error against the cost.

    python cases/bingham_channel_study.py --out results/bingham
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.analysis.channel import channel_errors, herschel_bulkley_channel
from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.io import pvd_frames, read_csv
from pfemdem_fenicsx.run.loop import run_case

HERE = Path(__file__).parent
G, ETA_P, TAU_Y, H = 8.0, 1.0, 1.0, 1.0  # the case's body force, the module's fluid


def frame(out: Path):
    import pyvista as pv

    _, path = pvd_frames(out, "fluid")[-1]
    m = pv.read(str(path))
    return m.points[:, :2], m.cells_dict[pv.CellType.TRIANGLE], m.point_data["velocity"][:, 0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="results/bingham")
    ap.add_argument("--h", type=float, nargs="+", default=[0.1, 0.05, 0.025])
    args = ap.parse_args()
    out = Path(args.out)
    comm = MPI.COMM_WORLD
    rows = []
    for h in args.h:
        sets = [f"mesh.h={h}", "output.every=1000", "output.png=false"]
        case = load_case(HERE / "bingham_channel.toml", sets)
        run = out / f"h{h:g}"
        summary = run_case(case, run, comm)
        x, cells, ux = frame(run)
        profile, edge = channel_errors(x, cells, ux, G=G, K=ETA_P, n=1.0, tau_y=TAU_Y, H=H,
                                       x_line=2.0, h=h, half_band=1.0)  # fmt: skip
        m = read_csv(run / "metrics.csv")
        rows.append(dict(h=h, nodes=int(m["n_nodes"][-1]), wall_s=round(summary.wall_s, 3),
                         profile_error=profile, edge_error_m=edge,
                         newton_last=int(m["newton_iterations"][-1])))  # fmt: skip
    if comm.rank:
        return
    with open(out / "bingham_study.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    print(f"{'h':>7} {'nodes':>6} {'wall [s]':>9} {'profile':>9} {'edges [m]':>10}")
    for r in rows:
        print(f"{r['h']:7.4f} {r['nodes']:6d} {r['wall_s']:9.2f} {r['profile_error']:9.2e} "
              f"{r['edge_error_m']:10.2e}")  # fmt: skip
    plot(out, rows)


def plot(out: Path, rows: list[dict]) -> None:
    import matplotlib as mpl

    mpl.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    y = np.linspace(0.0, H, 401)
    a.plot(herschel_bulkley_channel(y, G=G, K=ETA_P, n=1.0, tau_y=TAU_Y, H=H), y, "k-",
           lw=1, label="analytic")  # fmt: skip
    y0 = TAU_Y / G
    a.axhspan(H / 2 - y0, H / 2 + y0, color="0.9", label="plug (analytic)")
    for r, mk in zip(rows, "os^D"):
        x, _, ux = frame(out / f"h{r['h']:g}")
        line = np.abs(x[:, 0] - 2.0) < 0.6 * r["h"]
        order = np.argsort(x[line, 1])
        a.plot(ux[line][order], x[line, 1][order], mk, ms=3, label=f"h = H/{H / r['h']:.0f}")
    a.set(xlabel="u_x [m/s] on x = 2 m", ylabel="y [m]", title="Bingham fluid in a channel")
    a.legend(fontsize=8)
    cost = [r["wall_s"] for r in rows]
    b.loglog(cost, [r["profile_error"] for r in rows], "o-", label="profile (of u_plug)")
    b.loglog(cost, [r["edge_error_m"] / (2 * y0) for r in rows], "s-",
             label="plug edges (of the plug's width)")  # fmt: skip
    for r in rows:
        b.annotate(f"H/{H / r['h']:.0f}", (r["wall_s"], r["profile_error"]), fontsize=8)
    b.xaxis.set_minor_formatter(mpl.ticker.NullFormatter())
    b.set(xlabel="wall time of the run [s]", ylabel="largest error", title="accuracy and cost")
    b.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "bingham_profile.png", dpi=120)


if __name__ == "__main__":
    main()
