"""A cost model of a PFEM step on P ranks, fitted to what this repository measured on one
and two ranks, and what it predicts at 8, 64 and 512 ranks (docs/parallel.md).

Per stage s of the water step (remesh, mesh, setup, assembly, solve, advection) the time at
N particles on P ranks is

    t_s(N, P) = (N / N0)^b (a_s / P + c_s),

with a_s = 2 (t_s(1) - t_s(2)) the part that halved from one rank to two and
c_s = t_s(1) - a_s the part that did not (clipped at zero), from the rows of
docs/data/parallel_pfem_step.csv (``benchmarks/pfem_step.py`` at N0 = 1e5 on one rank and,
spread, on two), and b = 0.94 the growth of the one-rank step with N (docs/pfem.md).
Two terms that two ranks cannot measure are added, with their assumptions printed:

- the halo: the bytes each rank sends a step, measured on two ranks
  (``sent_kb_per_step`` in docs/data/parallel_spread_water_metrics.csv), grow as the
  perimeter of a rank's box, sqrt(N / P), sent at ``--bandwidth``;
- the latency of the collective calls: ``--collectives`` per step (allreduces and
  exchanges; the GMRES iterations' inner products among them), each ``--latency`` times
  log2 P.

Lituya Bay with ten times the grains, with ``contacts.spread`` and ``pfem.spread``, from
runs of cases/lituya_bay.toml to 20 s (the slide and its impact) on one rank and on two
(``benchmarks/parallel_speedup.py``). Their exchange with the fluid (``coupling``, on every
rank's own elements, every grain on every rank) is fitted as a / P + c from
docs/data/parallel_lituya20_all_spread.csv, the runs with both keys; the grains' step
(``dem``) the same way from ``--grains`` (default docs/data/parallel_spread_grains_runs.csv,
the sitting whose machine gave two cores: the grains' step varies by 2x between sittings
with the frictional solve's stalls, docs/parallel.md). Both take ten times their seconds;
the fluid and the remeshing speed up as the water model's step at N0 does.

    python benchmarks/cost_model.py [--particles 1e7] [--ranks 1 2 8 64 512]

Prints the predicted seconds per step and the stage that takes the most at each P, and
writes benchmarks/results/cost_model.csv. It is a model: the two-rank fit cannot tell a
stage that stops scaling at 8 ranks from one that scales to 512; whoever runs on a cluster
can check it against ``benchmarks/parallel_speedup.py``.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "docs" / "data"
STAGES = ["remesh", "mesh", "setup", "assembly", "solve", "advection"]
B = 0.94  # growth of the one-rank step with N (docs/pfem.md, benchmarks/pfem_step.py)
FLUID = ["remesh", "mesh", "setup", "assembly", "solve", "advection"]


def lituya(path: Path) -> tuple[dict, dict]:
    """Seconds per fluid step of Lituya's run on one rank (the grains' step, their exchange,
    the fluid and the remeshing) and the fits (a, c) of the grains' step and exchange from
    the one- and two-rank rows."""
    rows = [r for r in csv.DictReader(open(path)) if r["case"] == "lituya_bay"]
    one = next(r for r in rows if r["ranks"] == "1")
    two = next(r for r in rows if r["ranks"] == "2")
    per = {k: float(one[k]) / float(one["steps"]) for k in ("dem", "coupling", *FLUID)}
    fits = {}
    for k in ("dem", "coupling"):
        t1, t2 = per[k], float(two[k]) / float(two["steps"])
        c = max(t1 - 2.0 * (t1 - t2), 0.0)
        fits[k] = {"a": t1 - c, "c": c}
    return per, fits


def fit(path: Path) -> tuple[dict, dict, float]:
    rows = list(csv.DictReader(open(path)))
    one = next(r for r in rows if r["mode"] == "one rank")
    two = next(r for r in rows if r["mode"] == "spread" and r["ranks"] == "2")
    a, c = {}, {}
    for s in STAGES:
        t1, t2 = float(one[s]) / 1e3, float(two[s]) / 1e3
        a[s] = 2.0 * (t1 - t2)
        c[s] = max(t1 - a[s], 0.0)
        a[s] = t1 - c[s]
    return a, c, float(one["nodes"])


def halo_kb(path: Path) -> float:
    rows = list(csv.DictReader(open(path)))
    return float(np.median([float(r["sent_kb_per_step"]) for r in rows[1:]]))


def water(n: float, p: int, a: dict, c: dict, n0: float, kb2: float, bw: float,
          latency: float, collectives: int) -> dict:  # fmt: skip
    scale = (n / n0) ** B
    t = {s: scale * (a[s] / p + c[s]) for s in STAGES}
    if p > 1:  # two ranks sent kb2 in all, kb2 / 2 each; a rank's share grows as sqrt(N / P)
        t["halo"] = 0.5 * kb2 * 1e3 * np.sqrt((n / n0) / (p / 2)) / bw
        t["collectives"] = collectives * latency * np.log2(p)
    else:
        t["halo"] = t["collectives"] = 0.0
    return t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--particles", type=float, default=1e7)
    ap.add_argument("--ranks", type=int, nargs="+", default=[1, 2, 8, 64, 512])
    ap.add_argument("--bandwidth", type=float, default=5e9, help="bytes/s a rank sends")
    ap.add_argument("--latency", type=float, default=5e-6, help="s per collective stage")
    ap.add_argument("--collectives", type=int, default=120, help="collective calls a step")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "cost_model.csv")
    ap.add_argument("--grains", type=Path, default=DATA / "parallel_spread_grains_runs.csv",
                    help="the Lituya runs the grains' step is fitted to")  # fmt: skip
    args = ap.parse_args()
    a, c, n0 = fit(DATA / "parallel_pfem_step.csv")
    lit, fits = lituya(DATA / "parallel_lituya20_all_spread.csv")
    grains, coupling = lituya(args.grains)[1]["dem"], fits["coupling"]
    kb2 = halo_kb(DATA / "parallel_spread_water_metrics.csv")
    print(f"fit at N0 = {n0:.0f} nodes (s per step): halving part a, fixed part c")
    for s in STAGES:
        print(f"  {s:<10} a = {a[s]:.4f}  c = {c[s]:.4f}")
    print(f"Lituya, both spread, per fluid step: grains a = {grains['a']:.4f}, "
          f"c = {grains['c']:.4f}; exchange a = {coupling['a']:.4f}, "
          f"c = {coupling['c']:.4f}")  # fmt: skip
    print(f"halo on two ranks: {kb2:.0f} kB a step; bandwidth {args.bandwidth:.1e} B/s, "
          f"latency {args.latency:.1e} s x log2 P x {args.collectives} calls")  # fmt: skip
    rows = []
    for p in args.ranks:
        w = water(args.particles, p, a, c, n0, kb2, args.bandwidth, args.latency,
                  args.collectives)  # fmt: skip
        lit_fluid = water(n0, p, a, c, n0, kb2, args.bandwidth, args.latency,
                          args.collectives)  # fmt: skip
        one = water(n0, 1, a, c, n0, kb2, args.bandwidth, args.latency, 0)
        # the fluid and remeshing of Lituya's run, scaled as the water model scales them
        ratio = sum(lit_fluid.values()) / sum(one.values())
        fluid = sum(lit[k] for k in FLUID) * ratio
        lit10 = {"grains": 10 * (grains["a"] / p + grains["c"]),
                 "coupling": 10 * (coupling["a"] / p + coupling["c"]),
                 "fluid and remesh": fluid}  # fmt: skip
        rows.append({"ranks": p, "water_s": sum(w.values()), "water_top": max(w, key=w.get),
                     "lituya10_s": sum(lit10.values()),
                     "lituya10_top": max(lit10, key=lit10.get),
                     **{f"water_{k}_s": v for k, v in w.items()},
                     **{f"lituya10_{k.split()[0]}_s": v for k, v in lit10.items()}})  # fmt: skip
    print(f"\n{'ranks':>6} {'water ' + format(args.particles, '.0e') + ' s/step':>20} "
          f"{'largest stage':>14} {'Lituya x10 grains s/step':>25} {'largest':>10}")  # fmt: skip
    for r in rows:
        print(f"{r['ranks']:>6} {r['water_s']:>20.3f} {r['water_top']:>14} "
              f"{r['lituya10_s']:>25.3f} {r['lituya10_top']:>10}")  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w", newline="") as fh:
        wr = csv.DictWriter(fh, list(rows[0]), lineterminator="\n")
        wr.writeheader()
        wr.writerows(rows)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
