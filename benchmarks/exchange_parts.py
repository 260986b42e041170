"""Where one grain-fluid exchange's time goes (issue 16: the coupling must cost no more than the
fluid solve): the grains dam break is run to --end (default 0.1 s) at its default resolution,
the arguments of its last ``coupling.grain_exchange`` are kept, and that exchange and its parts
are timed on them (best of --repeat): the candidate search (two k-d trees and their pair
query), the grain's own pieces, the wide kernel's pieces, the two projection matrices, and
the whole exchange. The run's own fluid solve per step, from its timings, is printed beside
them. Prints a table and writes benchmarks/results/exchange_parts.csv.

    .venv/bin/python benchmarks/exchange_parts.py [--end 0.1] [--repeat 20]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np
from scipy.spatial import cKDTree

from pfemdem_fenicsx import coupling, overlap_kernels, overlaps
from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.io import read_csv, write_table
from pfemdem_fenicsx.stepper import run_case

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
    original = coupling.grain_exchange

    def keep(*a, **k):
        kept["args"] = (a, k)
        return original(*a, **k)

    coupling.grain_exchange = keep
    case = load_case(ROOT / "cases" / "dam_break_grains.toml",
                     [f"time.end={args.end}", "output.vtk=false", "output.png=false",
                      "output.progress_every=0"])  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        run_case(case, Path(tmp), MPI.COMM_SELF)
        timings = _stage_totals(Path(tmp) / "timings.csv")
    coupling.grain_exchange = original
    a, k = kept["args"]
    y, r, x, cells = a[0], a[1], a[5], a[6]
    closure = k["closure"]
    wide = closure.kernel_radius * np.asarray(r)
    tri = x[cells][:, :, :2]
    cen = tri.mean(axis=1)
    off = tri - cen[:, None, :]
    reach = np.sqrt(np.einsum("cvd,cvd->cv", off, off).max(axis=1))

    def search():
        return cKDTree(y).sparse_distance_matrix(
            cKDTree(cen), float(wide.max()) + float(reach.max()), output_type="ndarray"
        )

    pairs = search()
    g0, c0 = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
    near = pairs["v"] < (r[g0] + reach[c0]) * (1.0 + 1e-9)
    own, ker = overlaps.mesh_overlaps_of(y, [r, wide], x, cells)

    def matrix(ov):
        def build():
            ov._P = None
            return ov.matrix(x, cells, len(y))

        return build

    rows = [
        ("candidate search (k-d trees, pairs)", best_ms(search, args.repeat), len(g0)),
        ("own pieces (near candidates)", best_ms(lambda: overlap_kernels.candidate_pieces(
            y, r, tri, cen, reach, g0[near], c0[near]), args.repeat), int(near.sum())),
        ("kernel pieces (all candidates)", best_ms(lambda: overlap_kernels.candidate_pieces(
            y, wide, tri, cen, reach, g0, c0), args.repeat), len(ker.grain)),
        ("own matrix (sparse P)", best_ms(matrix(own), args.repeat), 3 * len(own.grain)),
        ("kernel matrix (sparse P)", best_ms(matrix(ker), args.repeat), 3 * len(ker.grain)),
        ("mesh_overlaps_of (search + pieces)", best_ms(
            lambda: overlaps.mesh_overlaps_of(y, [r, wide], x, cells), args.repeat), 0),
        ("grain_exchange (all of it)", best_ms(lambda: original(*a, **k), args.repeat), 0),
    ]  # fmt: skip
    print(f"grains dam break at t = {args.end:g} s: {len(y)} grains, {len(x)} nodes, "
          f"{len(cells)} cells, kernel {closure.kernel_radius:g} r")  # fmt: skip
    print(f"  {'part':<38}{'ms':>9}{'items':>9}")
    for name, ms, n in rows:
        print(f"  {name:<38}{ms:>9.2f}{n if n else '':>9}")
    steps = timings["solve"][0]  # one solve a step
    solve, cpl = (timings[k][1] / steps for k in ("solve", "coupling"))
    ratio = cpl / solve
    print(f"  the run's stages per step: coupling {cpl:.2f} ms (two calls), fluid solve "
          f"{solve:.2f} ms: coupling / solve = {ratio:.1f} (issue 16: at most 1)")  # fmt: skip
    table = [{"part": n, "ms": round(ms, 3), "items": c} for n, ms, c in rows]
    table += [{"part": "run: fluid solve per step", "ms": round(solve, 3), "items": ""},
              {"part": "run: coupling per step", "ms": round(cpl, 3), "items": ""}]  # fmt: skip
    write_table(args.out, table)


def _stage_totals(path: Path) -> dict[str, tuple[int, float]]:
    """Each stage's (calls, total ms) from a run's timings.csv."""
    t = read_csv(path)
    return {s: (int(c), 1e3 * v) for s, c, v in zip(t["stage"], t["calls"], t["total_s"])}


if __name__ == "__main__":
    main()
