"""The Lituya slab's sub-step cost against the neighbour list's skin (contacts.verlet_skin).

The slab of cases/lituya_bay.toml (27,960 grains, packed towards the 45-degree slope) is
released and slides for --relax seconds (dry, steps of 5 ms with the default skin), which
gives it the contacts of a flowing mass; then it is set sliding down the slope --speed
faster (the impact speed, 110 m/s: a uniform velocity added, which leaves the relative
motion as it was) and stepped with the sub-step the run takes at that speed (a tenth of the
smallest diameter per sub-step, section 4.7), for each skin. Or --state: start from a grains
frame of a run (a VTP of grains.pvd), stepped at the sub-step its fastest grain asks for.
The list is rebuilt when some disc has moved more than (skin - margin) / 2, and
at 110 m/s a disc moves 0.09 m per sub-step: with the default skin, 0.5 r_min = 0.21 m, the
list is rebuilt every sub-step. Prints ms per sub-step (detection and solve), list builds
and listed pairs; writes benchmarks/results/slab_skin.csv.

    .venv/bin/python benchmarks/slab_skin.py [--skins 0.5 1 2 4 8] [--substeps 40]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.dem.grains import Grains
from pfemdem_fenicsx.dem.step import advance, step
from pfemdem_fenicsx.io import write_table
from pfemdem_fenicsx.run.build import contact_law_for, grains_for, walls_for
from pfemdem_fenicsx.timing import StageTimer

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--skins", type=float, nargs="+", default=[0.5, 1.0, 2.0, 4.0, 8.0])
    ap.add_argument("--substeps", type=int, default=40)
    ap.add_argument("--speed", type=float, default=110.0, help="slide speed (m/s)")
    ap.add_argument("--relax", type=float, default=1.0, help="dry slide before (s)")
    ap.add_argument("--state", help="a grains VTP of a run to start from instead")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "slab_skin.csv"))
    args = ap.parse_args()
    case = load_case(ROOT / "cases" / "lituya_bay.toml")
    walls = walls_for(case)
    gravity = np.asarray(case.physics.gravity, dtype=float)
    t0 = time.perf_counter()
    g0 = grains_for(case)
    if args.state:
        import pyvista as pv

        f = pv.read(args.state)
        g0 = Grains.discs(np.asarray(f.points[:, :2]), np.asarray(f.point_data["radius"]),
                          case.grains.density)  # fmt: skip
        g0.v[:] = np.asarray(f.point_data["velocity"])[:, :2]
        speed = float(np.linalg.norm(g0.v, axis=1).max())
        boost = np.zeros(2)
        print(f"state {args.state}: {g0.count} grains, fastest {speed:.1f} m/s")
    else:
        print(f"slab: {g0.count} grains packed in {time.perf_counter() - t0:.1f} s")
        t0 = time.perf_counter()
        law0 = contact_law_for(case)
        for k in range(round(args.relax / 5e-3)):
            advance(g0, 5e-3 * k, 5e-3, gravity, walls, law0, fraction=0.1)
        print(f"slid {args.relax:g} s in {time.perf_counter() - t0:.1f} s: mean speed "
              f"{np.linalg.norm(g0.v, axis=1).mean():.1f} m/s")  # fmt: skip
        speed = args.speed
        boost = args.speed * np.array([np.sqrt(0.5), -np.sqrt(0.5)])
    h = 0.1 * 2 * float(g0.r.min()) / speed
    rows = []
    print(f"{'skin (r_min)':>12} {'ms/sub-step':>12} {'detect':>8} {'solve':>8} {'builds':>7} "
          f"{'pairs':>8}")  # fmt: skip
    for skin in args.skins:
        law = dataclasses.replace(contact_law_for(case), skin=skin)
        g = dataclasses.replace(g0, y=g0.y.copy(), v=g0.v + boost, w=g0.w.copy(),
                                neighbours=None, last_contacts=g0.last_contacts)  # fmt: skip
        step(g, h, gravity, walls, law)  # the first list and warm start
        timer = StageTimer()
        t0 = time.perf_counter()
        for _ in range(args.substeps):
            step(g, h, gravity, walls, law, timer=timer)
        ms = 1e3 * (time.perf_counter() - t0) / args.substeps
        tot = {stage: total for stage, _calls, total in timer.rows()}
        det = 1e3 * tot.get("dem-detect", np.nan) / args.substeps
        sol = 1e3 * tot.get("dem-solve", np.nan) / args.substeps
        rows.append(dict(skin_r_min=skin, ms_per_substep=round(ms, 2), detect_ms=round(det, 2),
                         solve_ms=round(sol, 2), builds=g.neighbours.builds - 1,
                         pairs=len(g.neighbours.pairs), grains=g.count, speed=speed,
                         substep_s=h))  # fmt: skip
        print(f"{skin:>12g} {ms:>12.1f} {det:>8.1f} {sol:>8.1f} {g.neighbours.builds - 1:>7d} "
              f"{len(g.neighbours.pairs):>8d}")  # fmt: skip
    write_table(args.out, rows)


if __name__ == "__main__":
    main()
