"""Largest stable time step of the semi-implicit and the explicit drag.

Five glass grains (d = 2.7 mm, 2500 kg/m3) settling in water on fixed structured meshes of
h = d/4, d and 4d (``verification.march_fixed_mesh``). A time step is stable if 30 steps run with
every speed below 10 m/s; the largest stable step is bisected on a log scale between 1e-9 s
and --dt-max (default 5 ms, five times the dam break's largest step). ``--closure``: the
exchange's (``paper``, the default, or ``fixed-width``: ``coupling.Closure()``).
Prints a table and writes benchmarks/results/drag_stability[_fixed-width].csv.

    .venv/bin/python benchmarks/drag_stability.py [--closure paper|fixed-width]
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace
from pathlib import Path

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx import coupling
from pfemdem_fenicsx.dem.grains import Grains
from pfemdem_fenicsx.fluid.settings import FluidProperties, SolverSettings
from pfemdem_fenicsx.fluid.solver import FluidSolver
from pfemdem_fenicsx.io import write_table
from pfemdem_fenicsx.pfem.polygons import rectangle_mesh
from pfemdem_fenicsx.run.verification import march_fixed_mesh
from pfemdem_fenicsx.tags import Boundary as B

ROOT = Path(__file__).resolve().parents[1]
D = 2.7e-3
CENTRES = [[-0.004, 0.012], [0.0, 0.012], [0.004, 0.012], [-0.002, 0.0085], [0.002, 0.0085]]


CLOSURE = coupling.PAPER


def stable(h: float, dt: float, scheme: str) -> bool:
    W = 0.02
    msh, ft = rectangle_mesh(MPI.COMM_SELF, [-W / 2, 0], [W / 2, W], [round(W / h)] * 2,
                             [B.WALL, B.WALL, B.FREE_SURFACE, B.WALL])  # fmt: skip
    s = FluidSolver(
        MPI.COMM_SELF,
        FluidProperties(1000.0, 1e-3, (0.0, -9.81)),
        SolverSettings(kind="mumps", grain_exchange=True, explicit_drag=scheme == "explicit"),
    )
    s.set_mesh(msh, ft)
    g = Grains.discs(CENTRES, D / 2, 2500.0)
    rows = march_fixed_mesh(
        s, g, dt, 30, np.array([0.0, -9.81]), blow_up=10.0, closure=replace(CLOSURE, scheme=scheme)
    )
    s.destroy()
    return len(rows) == 30 and not rows[-1]["blown_up"]


def largest_stable(h: float, scheme: str, dt_max: float) -> float:
    if stable(h, dt_max, scheme):
        return dt_max
    lo, hi = math.log10(1e-9), math.log10(dt_max)
    if not stable(h, 10**lo, scheme):
        return 0.0
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(h, 10**mid, scheme) else (lo, mid)
    return 10**lo


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dt-max", type=float, default=5e-3)
    ap.add_argument("--closure", choices=("paper", "fixed-width"), default="paper")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    global CLOSURE
    CLOSURE = coupling.PAPER if args.closure == "paper" else coupling.Closure()
    tag = "" if args.closure == "paper" else "_fixed-width"
    out = args.out or str(ROOT / "benchmarks" / "results" / f"drag_stability{tag}.csv")
    rows = []
    print(f"{'h / d':>6} {'semi-implicit':>15} {'explicit':>12}   largest stable dt [s]")
    for f in (0.25, 1.0, 4.0):
        r = {"h_over_d": f}
        for scheme in ("semi-implicit", "explicit"):
            r[scheme] = largest_stable(f * D, scheme, args.dt_max)
        cap = lambda v: f">={v:.3g}" if v >= args.dt_max else f"{v:.3g}"  # noqa: E731
        print(f"{f:>6} {cap(r['semi-implicit']):>15} {cap(r['explicit']):>12}", flush=True)
        rows.append(r)
    write_table(out, rows)


if __name__ == "__main__":
    main()
