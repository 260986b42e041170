"""The contact solvers side by side on the same contact problems: iterations and cost to the
same tolerance.

Contact problems are taken from the dry collapse of benchmarks/grains_step.py (a packed
column of --grains discs, relaxed with its gate, then released) every --every steps. Each is
solved from its warm start by every candidate, with the same stopping test (the default,
"change": no contact velocity corrected by more than tolerance * r / dt):

- gauss-seidel / numpy: projected Gauss-Seidel, colour by colour (the reference);
- gauss-seidel / compiled: the same sweep as one compiled loop, top down;
- gauss-seidel / compiled / queue: the same local solves taken from a queue, a contact
  solved again only when a neighbour's correction exceeded the tolerance (the default);
- jacobi (relax 1.0 and 1.5): projected Jacobi, each body's corrections shared, over-relaxed;
- apgd: accelerated projected gradient descent on the cone complementarity problem
  (Mazhar et al. 2015), which solves Anitescu's convexified friction problem.

Three settings: the benchmark's (mu = 0.9, tolerance 1e-3 r), a tight tolerance (1e-6 r) and
the tight tolerance without friction (where the convexified and the Coulomb problems agree).
Prints a table (mean iterations: sweeps, or updates per contact for the queue; mean ms,
converged share, the velocity difference to the full-sweep compiled Gauss-Seidel's answer)
and writes benchmarks/results/contact_solvers.csv.

    .venv/bin/python benchmarks/contact_solvers.py [--grains 2000] [--snapshots 5]
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from grains_step import GRAVITY, MU, R, column, relax

from pfemdem_fenicsx import kernels
from pfemdem_fenicsx.dem.contacts import detect, warm_start
from pfemdem_fenicsx.dem.solver import solve_contacts
from pfemdem_fenicsx.dem.step import ContactLaw, step
from pfemdem_fenicsx.io import write_table

ROOT = Path(__file__).resolve().parents[1]
#: (method, kernels, relax, queue)
CANDIDATES = [
    ("gauss-seidel", "numpy", 1.0, False),
    ("gauss-seidel", "compiled", 1.0, False),
    ("gauss-seidel", "compiled", 1.0, True),
    ("jacobi", "numpy", 1.0, False),
    ("jacobi", "numpy", 1.5, False),
    ("apgd", "numpy", 1.0, False),
]


def snapshots(n: int, count: int, every: int, dt: float):
    """(grains, contacts with their warm start) at every ``every`` steps of the collapse."""
    law = ContactLaw(mu=MU, mu_wall=MU, tol=1e-3 * R)
    g, held, free = column(n)
    relax(g, held, law, dt, 0.02)
    out = []
    for k in range(1, count * every + 1):
        if k % every == 0:
            h = copy.deepcopy(g)
            h.v += dt * GRAVITY
            margin = 2.0 * h.max_speed() * dt + 1e-3 * float(h.r.min())
            c = detect(h, free, margin, MU, MU)
            c.dt = dt
            warm_start(c, h.last_contacts)
            out.append((h, c))
        step(g, dt, GRAVITY, free, law)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grains", type=int, default=2000)
    ap.add_argument("--snapshots", type=int, default=5)
    ap.add_argument("--every", type=int, default=40)
    ap.add_argument("--dt", type=float, default=1e-4)
    ap.add_argument("--max-iter", type=int, default=5000)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "contact_solvers.csv"))
    args = ap.parse_args()
    snaps = snapshots(args.grains, args.snapshots, args.every, args.dt)
    settings = [("mu 0.9, tol 1e-3 r", MU, 1e-3), ("mu 0.9, tol 1e-6 r", MU, 1e-6),
                ("mu 0, tol 1e-6 r", 0.0, 1e-6)]  # fmt: skip
    rows = []
    print(f"{len(snaps)} contact problems of the {args.grains}-grain collapse, "
          f"{np.mean([c.count for _, c in snaps]):.0f} contacts each on average")  # fmt: skip
    for name, mu, tol in settings:
        ref_v = []
        for g, c in snaps:  # the compiled Gauss-Seidel's answer, to compare the others with
            gg, cc = copy.deepcopy(g), copy.deepcopy(c)
            cc.mu[:] = mu
            with kernels.using("compiled"):
                solve_contacts(gg, cc, args.dt, tol * R / args.dt, max_iter=args.max_iter,
                               criterion="change")  # fmt: skip
            ref_v.append(gg.v.copy())
        for method, backend, rel, queue in CANDIDATES:
            its, ms, ok, dv = [], [], [], []
            for (g, c), vref in zip(snaps, ref_v):
                gg, cc = copy.deepcopy(g), copy.deepcopy(c)
                cc.mu[:] = mu
                t0 = time.perf_counter()
                with kernels.using(backend):
                    info = solve_contacts(gg, cc, args.dt, tol * R / args.dt,
                                          max_iter=args.max_iter, relax=rel, method=method,
                                          criterion="change", queue=queue)  # fmt: skip
                ms.append(1e3 * (time.perf_counter() - t0))
                its.append(info.iterations)
                ok.append(info.converged)
                dv.append(float(np.abs(gg.v - vref).max()))
            row = {
                "setting": name,
                "method": method,
                "backend": backend,
                "relax": rel,
                "queue": int(queue),
                "iterations": float(np.mean(its)),
                "max_iterations": int(np.max(its)),
                "ms": float(np.mean(ms)),
                "converged": float(np.mean(ok)),
                "max_dv_to_compiled_gs": float(np.max(dv)),
            }
            rows.append(row)
            print(f"{name:20s} {method:13s} {backend:9s}{' queue' if queue else '      '} "
                  f"relax {rel:3.1f}: "
                  f"{row['iterations']:8.1f} its (max {row['max_iterations']:5d}), "
                  f"{row['ms']:9.2f} ms, converged {row['converged']:4.0%}, "
                  f"|v - v_gs| <= {row['max_dv_to_compiled_gs']:.1e} m/s", flush=True)  # fmt: skip
    write_table(args.out, rows)


if __name__ == "__main__":
    main()
