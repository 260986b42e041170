"""Packing a column of grains, and whether the packed column then stands at rest.

The column of benchmarks/grains_step.py (mean radius 2.5 mm, polydispersity 1.2, friction
0.9, a = 2) of --grains discs is packed the way a case packs it: the ballistic deposit
(``packing.ballistic_deposit``), then settling under gravity behind its gate with the
contact solver until the rms speed has stayed below --rest-speed for --hold s
(``packing.settle``, progress printed). With --statics the deposit is first given the contact
forces that hold it at rest (``statics``, a linear programme solved in slabs): where they
exist it needs no settling at all; where the deposit is not statically admissible (a disc
that the loads from above would roll off its supports) it says so and settles.
--statics-only stops there. Then the column is stepped for --hold-time s (dt = --dt) at the
tolerance --stand-tol (in r; a settled column is first polished at that tolerance), and its
largest displacement is measured against 1e-4 r_min. Prints the stages' wall times and
writes benchmarks/results/packing.csv.

    .venv/bin/python benchmarks/packing.py [--grains 2000 8000 30000] [--statics]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import grains_step
from grains_step import GRAVITY, MU, R, column

from pfemdem_fenicsx.dem.contacts import max_overlap
from pfemdem_fenicsx.dem.settle import settle, static_contacts
from pfemdem_fenicsx.dem.statics import StaticsError
from pfemdem_fenicsx.dem.step import ContactLaw, step
from pfemdem_fenicsx.io import write_table

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grains", type=int, nargs="+", default=[2000, 8000, 30000])
    ap.add_argument("--settle-dt", type=float, default=5e-4)
    ap.add_argument("--rest-speed", type=float, default=0.02, help="m/s, rms")
    ap.add_argument("--hold", type=float, default=0.05, help="s below the rest speed")
    ap.add_argument("--hold-time", type=float, default=1.0, help="s of standing still")
    ap.add_argument("--dt", type=float, default=1e-3, help="time step while standing")
    ap.add_argument("--tol", type=float, default=1e-3, help="settling tolerance, in r")
    ap.add_argument("--settle-max-iter", type=int, default=200, help="as packing.settle_max_iter")
    ap.add_argument("--packing", default="ballistic", choices=["ballistic", "level", "lattice"])
    ap.add_argument("--statics", action="store_true", help="static forces first (an LP)")
    ap.add_argument("--statics-only", action="store_true", help="stop after the static solve")
    ap.add_argument("--stand-tol", type=float, default=1e-9, help="tolerance standing, in r")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "packing.csv"))
    args = ap.parse_args()
    grains_step.PACKING = args.packing
    rows = []
    for n in args.grains:
        t0 = time.perf_counter()
        g, held, _ = column(n)
        t_dep = time.perf_counter() - t0
        law = ContactLaw(mu=MU, mu_wall=MU, tol=args.tol * R, max_iter=args.settle_max_iter)
        last = [time.perf_counter()]

        windows = []  # (window speed, instantaneous rms) at the end of each window
        steps_per_window = round(args.hold / args.settle_dt)

        def progress(info, n=n, last=last, windows=windows, every=steps_per_window):
            if info.steps % every == 0:
                windows.append((info.window_speed, info.rms_speed))
            now = time.perf_counter()
            if now - last[0] > 5.0:
                last[0] = now
                speed = f"{info.window_speed:.3g} m/s (rms {info.rms_speed:.3g})"
                print(f"  {n} grains settling: t = {info.time:.3f} s, window speed {speed}",
                      flush=True)  # fmt: skip

        start, t_statics = "settled", 0.0
        if args.statics or args.statics_only:
            t0 = time.perf_counter()

            def slabs(k, total, n=n, t0=t0):
                if k % 10 == 0 or k == total:
                    print(f"  {n} grains, static forces: slab {k} / {total} "
                          f"({time.perf_counter() - t0:.1f} s)", flush=True)  # fmt: skip

            try:
                c, info = static_contacts(g, held, GRAVITY, law, progress=slabs)
                g.last_contacts, start = c, "statics"
                print(f"  {n} grains held by static forces: {info.slabs} slabs, residual "
                      f"{info.residual:.1e} weights", flush=True)  # fmt: skip
            except StaticsError as e:
                print(f"  {n} grains: {e}", flush=True)
                start = "not admissible"
            t_statics = time.perf_counter() - t0
            if args.statics_only:
                rows.append({"grains": g.count, "packing": args.packing, "start": start,
                             "deposit_s": t_dep, "statics_s": t_statics})  # fmt: skip
                continue
        t0 = time.perf_counter()
        if start == "statics":
            ts, ns = 0.0, 0
        else:
            ts, ns = settle(g, held, GRAVITY, law, args.settle_dt, args.rest_speed, 10.0,
                            hold=args.hold, progress=progress)  # fmt: skip
        t_settle = time.perf_counter() - t0
        rmin = float(g.r.min())
        # standing: first a polish at a tight tolerance (the loose one leaves overlaps of up
        # to 1e-3 r that the solver would push apart), then hold-time seconds
        t0 = time.perf_counter()
        tight = ContactLaw(mu=MU, mu_wall=MU, tol=args.stand_tol * R, max_iter=2000)
        for _ in range(20 if start != "statics" else 0):
            step(g, args.dt, GRAVITY, held, tight)
            g.v[:] = 0.0
            g.w[:] = 0.0
        t_polish = time.perf_counter() - t0
        y0 = g.y.copy()
        t0 = time.perf_counter()
        stand = tight
        its = []
        n_stand = round(args.hold_time / args.dt)
        for k in range(n_stand):
            its.append(step(g, args.dt, GRAVITY, held, stand).iterations)
            if (k + 1) % max(1, n_stand // 10) == 0 and k + 1 < n_stand:
                eta = (time.perf_counter() - t0) / (k + 1) * (n_stand - k - 1)
                print(f"  {n} grains standing: t = {(k + 1) * args.dt:.3f} s, drift "
                      f"{np.abs(g.y - y0).max() / rmin:.1e} r_min, {np.mean(its):.1f} sweeps "
                      f"per step, ETA {eta:.0f} s", flush=True)  # fmt: skip
        t_stand = time.perf_counter() - t0
        drift = float(np.abs(g.y - y0).max())
        row = {
            "grains": g.count,
            "packing": args.packing,
            "start": start,
            "deposit_s": t_dep,
            "statics_s": t_statics,
            "settle_s": t_settle,
            "settle_time": ts,
            "settle_steps": ns,
            "pack_s": t_dep + t_statics + t_settle,
            "polish_s": t_polish,
            "stand_s": t_stand,
            "stand_sweeps": float(np.mean(its)),
            "stand_tol": args.stand_tol,
            "drift_over_rmin": drift / rmin,
            "window_speeds": " ".join(f"{w:.3g}" for w, _ in windows),
            "rms_at_windows": " ".join(f"{v:.3g}" for _, v in windows),
            "overlap_over_rmin": max_overlap(g, held) / rmin,
        }
        rows.append(row)
        print(f"{g.count:>6} grains ({start}): packed in {row['pack_s']:.1f} s (deposit "
              f"{t_dep:.2f} s, statics {t_statics:.1f} s, settling {t_settle:.1f} s = {ts:.3f} s "
              f"in {ns} steps); standing {args.hold_time:g} s at tol {args.stand_tol:g} r"
              f": drift {row['drift_over_rmin']:.1e} r_min, overlap "
              f"{row['overlap_over_rmin']:.1e} r_min, {row['stand_sweeps']:.1f} sweeps "
              f"({t_stand:.1f} s)", flush=True)  # fmt: skip
        print(f"  window speeds (m/s): {row['window_speeds']}; instantaneous rms then: "
              f"{row['rms_at_windows']}", flush=True)  # fmt: skip
    write_table(args.out, rows)


if __name__ == "__main__":
    main()
