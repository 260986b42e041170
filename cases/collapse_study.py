"""Dry granular collapse for several aspect ratios against Lube et al. (2005).

Runs ``granular_collapse_dry.toml`` with the column resized to each aspect ratio a = H0/L0
(the same number of grains, so L0 shrinks as a grows), until the deposit is at rest, and
compares the final runout (L - L0)/L0 and height H/L0 with the 2D fits of Lube, Huppert,
Sparks and Freundt (2005), J. Fluid Mech. 508, 175-199:

    runout = 1.6 a (a < 1.8),  2.2 a^(2/3) (a > 2.8);   height = a (a < 1.15),  a^(2/5) above.

The aspect ratio a is the one measured on the settled column (the fill aims at the asked one
with a packing fraction of 0.8). Writes ``collapse_study.csv`` and ``collapse_study.png``
into --out; each run keeps its own directory (metrics.csv, PNGs, grains.pvd).

    python cases/collapse_study.py --aspect 0.5 1 2 4 8 --count 1000 --out results/collapse
    python cases/collapse_study.py --report --out results/collapse   # table and plot only
    python cases/collapse_study.py --set grains.seed=2 --out results/collapse_seed2  # a replica
"""

from __future__ import annotations

import argparse
import csv
import math
import tomllib
from pathlib import Path

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.case import apply_overrides, case_from_dict
from pfemdem_fenicsx.io import read_csv
from pfemdem_fenicsx.run.loop import run_case

HERE = Path(__file__).parent
PACKING = 0.8  # area fraction the fill assumes for the settled column


def lube_runout(a):
    a = np.asarray(a, dtype=float)
    return np.where(a < 1.8, 1.6 * a, 2.2 * a ** (2 / 3))


def lube_height(a):
    a = np.asarray(a, dtype=float)
    return np.where(a < 1.15, a, a**0.4)


def regime(a: float) -> str:
    return "linear" if a < 1.8 else ("power" if a > 2.8 else "transition")


def column_case(base: dict, a: float, count: int) -> dict:
    """The base case with a column of ``count`` grains sized for aspect ratio ``a``."""
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base.items()}
    g = d["grains"]
    r, k = g["radius"], g.get("polydispersity", 1.0)
    area = count * math.pi * r**2 * (k**2 + 1 + k**-2) / 3 / PACKING
    L0 = math.sqrt(area / a)
    H = 1.6 * a * L0 + 10 * r  # room for the fill (the lattice is the loosest)
    far = L0 * (3 + 3 * a)  # beyond the longest runout expected
    g.update(count=count, region=[[0.0, 0.0], [L0, 0.0], [L0, H], [0.0, H]])
    d["walls"] = [
        {"name": "floor", "points": [[far, 0.0], [-0.01, 0.0]]},
        {"name": "back", "points": [[0.0, 0.0], [0.0, 2 * H]]},
        {"name": "gate", "points": [[L0, 2 * H], [L0, 0.0]], "remove": 0.0},
    ]
    d["metrics"] = {"front_origin": 0.0, "column_width": L0}
    d["case"] = dict(d["case"], name=f"collapse_a{a:g}")
    d["time"] = dict(d["time"], end=max(2.0, 0.8 * math.sqrt(a)))
    return d


def repose(out: Path) -> None:
    """Angle of the deposit's flank for the runs made with --friction (a{a}_mu{mu})."""
    from pfemdem_fenicsx.dem.grains import Grains, main_body, surface_slope

    rows = []
    for run in sorted(out.glob("a*_mu*/grains_final.npz")):
        d = np.load(run)
        g = Grains(y=d["y"], v=d["v"], w=d["w"], r=d["r"], m=d["m"])
        mu = float(run.parent.name.split("_mu")[1])
        angle = surface_slope(g, main_body(g, 0.05 * float(np.mean(g.r))))
        rows.append({"run": run.parent.name, "friction": mu, "angle_deg": angle})
    if not rows:
        return
    rows.sort(key=lambda r: r["friction"])
    with open(out / "repose.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    for r in rows:
        print(f"friction {r['friction']:.2f}: deposit flank {r['angle_deg']:.1f} deg ({r['run']})")


def report(out: Path) -> None:
    rows = []
    runs = [p for p in out.glob("a*/metrics.csv") if "_mu" not in p.parent.name]
    for run in sorted(runs, key=lambda p: float(p.parent.name[1:])):
        m = read_csv(run)
        a = float(m["height"][0])  # settled column: H0 / L0
        ro, h = float(m["runout"][-1]), float(m["height"][-1])
        rows.append(
            {
                "a_asked": float(run.parent.name[1:]),
                "a": a,
                "runout": ro,
                "runout_lube": float(lube_runout(a)),
                "runout_dev": ro / float(lube_runout(a)) - 1,
                "height": h,
                "height_lube": float(lube_height(a)),
                "height_dev": h / float(lube_height(a)) - 1,
                "regime": regime(a),
                "t_rest": float(m["t"][-1]),
                "grains": int(m["n_grains"][0]),
            }
        )
    if not rows:
        raise SystemExit(f"no runs in {out}")
    with open(out / "collapse_study.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"{'a':>6} {'runout':>7} {'Lube':>6} {'dev':>7} {'height':>7} {'Lube':>6} {'dev':>7}")
    for r in rows:
        print(
            f"{r['a']:6.2f} {r['runout']:7.2f} {r['runout_lube']:6.2f} {r['runout_dev']:+7.1%}"
            f" {r['height']:7.2f} {r['height_lube']:6.2f} {r['height_dev']:+7.1%}  {r['regime']}"
        )
    import matplotlib as mpl

    mpl.use("Agg")
    import matplotlib.pyplot as plt

    a = np.array([r["a"] for r in rows])
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    s = np.geomspace(0.3, 12, 200)
    axs[0].loglog(s[s < 1.8], 1.6 * s[s < 1.8], "k-", label="Lube et al. 2005: 1.6 a")
    axs[0].loglog(s[s > 2.8], 2.2 * s[s > 2.8] ** (2 / 3), "k--", label="2.2 a^(2/3)")
    axs[0].loglog(a, [r["runout"] for r in rows], "o", label="pfemdem-fenicsx (NSCD)")
    axs[0].set_ylabel("runout (L - L0) / L0")
    axs[1].loglog(s[s < 1.15], s[s < 1.15], "k-", label="Lube et al. 2005: a")
    axs[1].loglog(s[s > 1.15], s[s > 1.15] ** 0.4, "k--", label="a^(2/5)")
    axs[1].loglog(a, [r["height"] for r in rows], "o", label="pfemdem-fenicsx (NSCD)")
    axs[1].set_ylabel("final height H / L0")
    for ax in axs:
        ax.set_xlabel("aspect ratio a = H0 / L0")
        ax.grid(alpha=0.3, which="both")
        ax.legend()
    fig.suptitle(f"Dry collapse, {rows[0]['grains']} discs, deposits against Lube et al. (2005)")
    fig.tight_layout()
    fig.savefig(out / "collapse_study.png", dpi=110)
    print(f"wrote {out / 'collapse_study.csv'} and {out / 'collapse_study.png'}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--aspect", type=float, nargs="+", default=[0.5, 1, 2, 4, 8])
    p.add_argument("--count", type=int, default=1000)
    p.add_argument("--out", type=Path, default=Path("results/collapse"))
    p.add_argument(
        "--friction", type=float, nargs="+", help="runs for the angle of repose: a{a}_mu{mu}"
    )
    p.add_argument("--report", action="store_true", help="only tabulate and plot the runs")
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="case override for every run, e.g. contacts.convergence=change (repeatable)",
    )  # fmt: skip
    args = p.parse_args()
    if not args.report:
        with open(HERE / "granular_collapse_dry.toml", "rb") as fh:
            base = tomllib.load(fh)
        for a in args.aspect:
            for mu in args.friction or [None]:
                d = column_case(base, a, args.count)
                name = f"a{a:g}"
                if mu is not None:
                    d["grains"].update(friction=mu, wall_friction=mu)
                    name += f"_mu{mu:g}"
                d.setdefault("output", {}).update(every=2000, progress_every=30.0)
                d = apply_overrides(d, args.set)
                run_case(case_from_dict(d, f"collapse {name}"), args.out / name, MPI.COMM_SELF)
    if any(p for p in args.out.glob("a*/metrics.csv") if "_mu" not in p.parent.name):
        report(args.out)
    repose(args.out)


if __name__ == "__main__":
    main()
