"""Where one grain-fluid exchange's time goes (the target: the coupling costs no more than the
fluid solve): the grains dam break is run to --end (default 0.1 s) at its default resolution,
the arguments of its last ``coupling.grain_exchange`` and its last fluid forces are kept, and
the exchange, its parts and the forces are timed on them (best of --repeat): the cells'
geometry and the candidate pairs of the grains' own pieces, those pieces, their projection
matrix, the bump's cell weights, the voidage's lenses, the self-induced correction, the whole
exchange with the bump (the default) and with the exact top-hat (``coupling.kernel``), and the
forces on the grains after the solve. The run's own coupling stage and fluid solve per step,
from its timings, are printed beside them. Prints a table and writes
benchmarks/results/exchange_parts.csv.

    .venv/bin/python benchmarks/exchange_parts.py [--end 0.1] [--repeat 20]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx import coupling
from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.coupling import exchange, matrix_kernels, overlap_kernels, overlaps
from pfemdem_fenicsx.io import read_csv, write_table
from pfemdem_fenicsx.run import grains as grain_phase
from pfemdem_fenicsx.run.loop import run_case

ROOT = Path(__file__).resolve().parents[1]


def best_ms(f, repeat: int) -> float:
    f()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return 1e3 * min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--end", type=float, default=0.1)
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "exchange_parts.csv"))
    args = ap.parse_args()
    if args.end <= 0 or args.repeat < 1:
        ap.error("--end and --repeat must be positive")
    kept = {}
    original, forces = grain_phase.grain_exchange, grain_phase.step_grains_in_fluid

    def keep(*a, **k):
        kept["args"] = (a, k)
        return original(*a, **k)

    def keep_forces(g, ex, x, cells, u_n, u, p, *rest, **k):
        kept["forces"] = (ex, x, cells, u, p, k.get("surface"))
        return forces(g, ex, x, cells, u_n, u, p, *rest, **k)

    grain_phase.grain_exchange, grain_phase.step_grains_in_fluid = keep, keep_forces
    case = load_case(ROOT / "cases" / "dam_break_grains.toml",
                     [f"time.end={args.end}", "output.vtk=false", "output.png=false",
                      "output.progress_every=0"])  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        run_case(case, Path(tmp), MPI.COMM_SELF)
        timings = _stage_totals(Path(tmp) / "timings.csv")
    grain_phase.grain_exchange, grain_phase.step_grains_in_fluid = original, forces
    a, k = kept["args"]
    y, r, x, cells = a[0], a[1], a[5], a[6]
    closure = k["closure"]
    n = len(y)
    tx, ty, cen, reach, _ = overlap_kernels.cell_geometry(x, cells)
    g0, c0 = overlap_kernels.near_pairs(y, r, cen, reach)
    own = overlaps.mesh_overlaps(y, r, x, cells)
    lam = own.weights(x, cells)
    H = coupling.BUMP_SUPPORT * closure.kernel_radius * r
    V = own.grain_area(n)
    disc = coupling.voidage_disc_overlaps(y, r, closure.eps_scale)
    eps = coupling.grain_void_fraction(y, r, closure.eps_scale, False, disc)
    slip = np.full(n, 0.1)
    age = np.asarray(k["age"], dtype=float)
    rho, eta = a[8], a[9]
    tophat = dict(k, closure=replace(closure, kernel="top-hat"))
    ex, xf, cf, uf, pf, surface = kept["forces"]

    def step_forces():
        gp = overlaps.nodal_gradient(xf, cf, pf, ex.mass)
        S = coupling.surface_loads(xf, surface, pf) if surface is not None else None
        coupling.fluid_force_on_grains(ex, xf, cf, uf, pf, gp, loads=S)
        coupling.force_on_fluid(ex, xf, cf, uf, pf, gp, loads=S)

    bump = overlaps.bump_projection(y, H, V, x, cells)
    rows = [
        ("cell geometry and own candidates", best_ms(lambda: overlap_kernels.near_pairs(
            y, r, *overlap_kernels.cell_geometry(x, cells)[2:4]), args.repeat), len(g0)),
        ("own pieces", best_ms(lambda: overlap_kernels.candidate_pieces(
            y, r, tx, ty, cen, reach, g0, c0), args.repeat), len(own.grain)),
        ("own projection (CSR)", best_ms(lambda: matrix_kernels.piece_matrix(
            cells, own.cell, own.grain, lam, own.area, len(x), n), args.repeat),
         3 * len(own.grain)),
        ("bump (cell weights)", best_ms(lambda: overlaps.bump_projection(
            y, H, V, x, cells), args.repeat), len(bump.cell)),
        ("voidage lenses", best_ms(lambda: coupling.voidage_disc_overlaps(
            y, r, closure.eps_scale), args.repeat), len(disc[0])),
        ("self-induced correction", best_ms(lambda: exchange._undisturbed_drag(
            closure, y, r, 2 * r, V, eps, slip, rho, eta, age, disc), args.repeat), 0),
        ("grain_exchange, bump (default)", best_ms(lambda: original(*a, **k), args.repeat), 0),
        ("grain_exchange, top-hat", best_ms(lambda: original(*a, **tophat), args.repeat), 0),
        ("forces on the grains", best_ms(step_forces, args.repeat), 0),
    ]  # fmt: skip
    print(f"grains dam break at t = {args.end:g} s: {n} grains, {len(x)} nodes, "
          f"{len(cells)} cells, kernel {closure.kernel_radius:g} r ({closure.kernel})")  # fmt: skip
    print(f"  {'part':<38}{'ms':>9}{'items':>9}")
    for name, ms, c in rows:
        print(f"  {name:<38}{ms:>9.2f}{c if c else '':>9}")
    steps = timings["solve"][0]  # one solve a step
    solve, cpl = (timings[s][1] / steps for s in ("solve", "coupling"))
    ratio = cpl / solve
    print(f"  the run's stages per step: coupling {cpl:.2f} ms (two calls), fluid solve "
          f"{solve:.2f} ms: coupling / solve = {ratio:.2f} (the target: at most 1)")  # fmt: skip
    table = [{"part": name, "ms": round(ms, 3), "items": c} for name, ms, c in rows]
    table += [{"part": "run: fluid solve per step", "ms": round(solve, 3), "items": ""},
              {"part": "run: coupling per step", "ms": round(cpl, 3), "items": ""},
              {"part": "run: coupling / solve", "ms": round(ratio, 3), "items": ""}]  # fmt: skip
    write_table(args.out, table)


def _stage_totals(path: Path) -> dict[str, tuple[int, float]]:
    """Each stage's (calls, total ms) from a run's timings.csv."""
    t = read_csv(path)
    return {s: (int(c), 1e3 * v) for s, c, v in zip(t["stage"], t["calls"], t["total_s"])}


if __name__ == "__main__":
    main()
