"""Cost of an NSCD step on the dry collapse at several grain counts, side by side with a C peer.

The column of cases/granular_collapse_dry.toml (mean radius 2.5 mm, polydispersity 1.2,
friction 0.9, a = 2), resized to about 2k, 8k and 30k grains: packed by the ballistic
deposit, relaxed under gravity with its gate for --relax seconds, then released (the gate
removed) and stepped at dt = 1e-4 s with the contact tolerance 1e-3 r. The packed column is
written to benchmarks/results/column_<n>.npz, and the peer (the paper group's NSCD code,
MigFlow's scontact, in C; ../shared/notes/peer-nscd.md) steps the same column in the same run
(benchmarks/peer_collapse.py, with the peer's Python, --peer-python). Prints per grain count
our milliseconds per step (detection and solver parts), sweeps per step, listed and active
contacts, the peer's figures and the ratio, the exponent b of cost ~ N^b, and writes
benchmarks/results/grains_step.csv and a chart beside it (grains_step.png). Without the peer
installed the ratio is taken to the figures last measured in ../shared/notes, labelled
"notes" in the peer_source column: those come from another day, and timings here drift by
2x from day to day.

    .venv/bin/python benchmarks/grains_step.py [--grains 2000 8000 30000] [--steps 200]
        [--method gauss-seidel] [--kernels auto] [--peer-python ~/peer-venv/bin/python]
    .venv/bin/python benchmarks/grains_step.py --case cases/lituya_bay.toml \
        --out benchmarks/results/grains_step_lituya.csv    # the Lituya slab as released
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import time
from pathlib import Path

import numpy as np

from pfemdem_fenicsx import kernels
from pfemdem_fenicsx.dem.grains import Grains, fill_polygon
from pfemdem_fenicsx.dem.solver import METHODS
from pfemdem_fenicsx.dem.step import ContactLaw, step
from pfemdem_fenicsx.io import write_table
from pfemdem_fenicsx.pfem.walls import Wall, WallSet
from pfemdem_fenicsx.timing import StageTimer

ROOT = Path(__file__).resolve().parents[1]
NOTES_PEER_MS = {2000: 4.24, 8000: 23.6, 30000: 66.6}  # ../shared/notes/peer-nscd.md
R, K, RHO, MU = 2.5e-3, 1.2, 2500.0, 0.9
GRAVITY = np.array([0.0, -9.81])
PACKING = "ballistic"


def column(n: int, a: float = 2.0) -> tuple[Grains, WallSet, WallSet]:
    """n grains deposited in a column of aspect ratio a, its walls with the gate and without."""
    area = n * math.pi * R**2 * (K**2 + 1 + K**-2) / 3 / 0.78
    L0 = math.sqrt(area / a)
    H = 1.5 * a * L0 + 10 * R
    g = fill_polygon(
        [[0, 0], [L0, 0], [L0, H], [0, H]], R, RHO, K, count=n, seed=1, packing=PACKING
    )
    floor = Wall("floor", [[L0 * (3 + 3 * a), 0.0], [-0.01, 0.0]])
    back = Wall("back", [[0.0, 0.0], [0.0, 2 * H]])
    gate = Wall("gate", [[L0, 2 * H], [L0, 0.0]])
    return g, WallSet([floor, back, gate]), WallSet([floor, back])


def relax(g: Grains, walls: WallSet, law: ContactLaw, dt: float, duration: float) -> float:
    """Step the column with its gate for ``duration`` s, then set it at rest; the wall time."""
    t0 = time.perf_counter()
    for _ in range(round(duration / dt)):
        step(g, dt, GRAVITY, walls, law)
    g.v[:] = 0.0
    g.w[:] = 0.0
    g.last_contacts = None
    return time.perf_counter() - t0


def run_peer(python: str, path: Path, args) -> dict | None:
    if not python or not Path(python).exists():
        return None
    cmd = [python, str(ROOT / "benchmarks" / "peer_collapse.py"), str(path),
           "--steps", str(args.steps), "--skip", str(args.skip), "--dt", str(args.dt),
           "--tol", str(args.tol * getattr(args, "radius", R)),
           "--mu", str(getattr(args, "mu", MU))]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        print(f"  the peer failed: {done.stderr.strip().splitlines()[-1:]}")
        return None
    return json.loads(done.stdout.strip().splitlines()[-1])


def plot(rows: list[dict], path: Path) -> None:
    """ms per step against grains, ours and the peer's, log-log, with N^1 for reference."""
    import matplotlib as mpl

    mpl.use("Agg")
    import matplotlib.pyplot as plt

    n = np.array([r["grains"] for r in rows], dtype=float)
    fig, ax = plt.subplots(figsize=(6, 4.2))
    ax.loglog(n, [r["ms_per_step"] for r in rows], "o-", label="pfemdem-fenicsx")
    label = "peer (MigFlow scontact, C)" + ("" if rows[0]["peer_source"] == "same run" else
                                            ", figures from the notes")  # fmt: skip
    ax.loglog(n, [r["peer_ms"] for r in rows], "s--", label=label)
    ax.loglog(n, rows[0]["ms_per_step"] * n / n[0], "k:", lw=1, label="cost ~ N")
    for r in rows:
        ax.annotate(f"x{r['ratio_to_peer']:.2f}", (r["grains"], r["ms_per_step"]),
                    textcoords="offset points", xytext=(6, -12), fontsize=8)  # fmt: skip
    ax.set_xlabel("grains")
    ax.set_ylabel("ms per step (one core)")
    ax.set_title("Dry collapse, dt = 1e-4 s, tolerance 1e-3 r, side by side")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grains", type=int, nargs="+", default=[2000, 8000, 30000])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--skip", type=int, default=20)
    ap.add_argument("--dt", type=float, default=1e-4)
    ap.add_argument("--tol", type=float, default=1e-3, help="tolerance, in units of r")
    ap.add_argument("--relax", type=float, default=0.02, help="relaxation with the gate (s)")
    ap.add_argument("--method", default="gauss-seidel", choices=list(METHODS))
    ap.add_argument("--kernels", default="auto", choices=kernels.CHOICES)
    ap.add_argument("--no-queue", action="store_true", help="full sweeps, not the queue")
    ap.add_argument("--convergence", default="change", choices=["change", "normal", "overlap"])
    ap.add_argument("--peer-python", default=str(Path.home() / "peer-venv" / "bin" / "python"))
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "grains_step.csv"))
    ap.add_argument(
        "--case",
        help="instead of the columns: the grains and walls of this case "
        "(its packing, radius and friction; e.g. the Lituya slab), released as packed",
    )
    args = ap.parse_args()
    kernels.use(args.kernels)
    mu, radius = MU, R
    if args.case:
        from pfemdem_fenicsx.case import load_case
        from pfemdem_fenicsx.run.build import grains_for, walls_for

        case = load_case(args.case)
        mu, radius = case.contacts.friction, case.grains.radius
        args.mu, args.radius = mu, radius
        args.grains = [case.grains.count]
    law = ContactLaw(mu=mu, mu_wall=mu, tol=args.tol * radius, method=args.method,
                     queue=not args.no_queue,
                     criterion=args.convergence)  # fmt: skip
    rows = []
    for n in args.grains:
        t0 = time.perf_counter()
        if args.case:
            g = grains_for(case)
            held = free = walls_for(case)
        else:
            g, held, free = column(n)
        t_deposit = time.perf_counter() - t0
        t_relax = relax(g, held, law, args.dt, args.relax) if not args.case else 0.0
        name = Path(args.case).stem if args.case else f"column_{n}"
        path = ROOT / "benchmarks" / "results" / f"{name}.npz"
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, y=g.y, r=g.r, m=g.m, wall_a=free.a, wall_b=free.b)
        for _ in range(args.skip):
            step(g, args.dt, GRAVITY, free, law)
        timer = StageTimer()
        its, active, cand = [], [], []
        t0 = time.perf_counter()
        for _ in range(args.steps):
            info = step(g, args.dt, GRAVITY, free, law, timer=timer)
            its.append(info.iterations)
            active.append(info.contacts.active)
            cand.append(info.contacts.count)
        ms = 1e3 * (time.perf_counter() - t0) / args.steps
        peer = run_peer(args.peer_python, path, args)
        row = {
            "grains": g.count,
            "method": args.method,
            "backend": "compiled"
            if kernels.compiled() and law.method == "gauss-seidel"
            else "numpy",
            "queue": int(law.queue),
            "convergence": law.criterion,
            "deposit_s": t_deposit,
            "relax_s": t_relax,
            "ms_per_step": ms,
            "detect_ms": 1e3 * timer.totals["dem-detect"] / args.steps,
            "solve_ms": 1e3 * timer.totals["dem-solve"] / args.steps,
            "sweeps": float(np.mean(its)),
            "max_sweeps": int(np.max(its)),
            "candidates": float(np.mean(cand)),
            "active": float(np.mean(active)),
            "verlet_builds": g.neighbours.builds,
            "runout": float((g.y[:, 0] + g.r).max()),
            "peer_source": "same run" if peer else "notes (another day)",
            "peer_ms": peer["ms_per_step"] if peer else NOTES_PEER_MS.get(n, float("nan")),
            "peer_sweeps": peer["sweeps"] if peer else float("nan"),
            "peer_listed": peer["listed"] if peer else float("nan"),
            "peer_runout": peer["runout"] if peer else float("nan"),
        }
        row["ratio_to_peer"] = ms / row["peer_ms"]
        rows.append(row)
        print(
            f"{g.count:>6} grains (deposit {t_deposit:.2f} s, relax {t_relax:.1f} s): "
            f"{ms:7.2f} ms/step (detect {row['detect_ms']:.2f}, solve {row['solve_ms']:.2f}), "
            f"{row['sweeps']:.1f} sweeps (max {row['max_sweeps']}), {row['active']:.0f} active / "
            f"{row['candidates']:.0f} listed contacts; peer ({row['peer_source']}) "
            f"{row['peer_ms']:.2f} ms/step, {row['peer_sweeps']:.1f} sweeps: "
            f"x{row['ratio_to_peer']:.2f} the peer",
            flush=True,
        )
    if len(rows) > 1:
        lo, hi = rows[0], rows[-1]
        b = math.log(hi["ms_per_step"] / lo["ms_per_step"]) / math.log(hi["grains"] / lo["grains"])
        print(f"cost ~ N^{b:.2f} between {lo['grains']} and {hi['grains']} grains")
    write_table(args.out, rows)
    plot(rows, Path(args.out).with_suffix(".png"))


if __name__ == "__main__":
    main()
