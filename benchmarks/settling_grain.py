"""One grain settling in a still tank, coupled on a fixed mesh: its terminal speed against the
drag law's, in three regimes.

``--regime``:

- ``viscous`` (default): a disc d = 2 mm, 1200 kg/m3, in a liquid of 1000 kg/m3 and 0.05 Pa s
  (Re ~ 0.2), tank 0.12 m x 0.06 m (60 d wide: at Re 0.2 in 2D a tank of 20 d, 0.04 m,
  holds the grain's disturbance measurably below the unbounded fluid's; ``--tank-width
  0.04`` gives that tank), dt = 1 ms, 0.08 s;
- ``peer``: the peer's 2D falling-disc case (MigFlow's ``2d_falling_disc.py``, its test
  case of the same kind): d = 5 mm, rho_p = 1.01 rho_f, rho_f = 996 kg/m3, nu = 8e-7 m2/s,
  box 0.04 m x 0.4 m, dt = 4 ms, 4 s, with the peer's drag law (``--drag-law sphere``, the
  default here: Cd = (0.63 + 4.8 / sqrt(Re))^2); its terminal speed is the peer's reference,
  0.02501 m/s (Re ~ 156);
- ``water``: the paper's glass grain in water, d = 2.7 mm, 2500 kg/m3, 1e-3 Pa s (Re ~ 500),
  tank 0.04 m x 0.12 m, dt = 1 ms, 0.24 s.

Meshes h = 4d, d and d/4 (``--h-over-d``), crossed rectangles, stepped by
``verification.march_fixed_mesh``: the semi-implicit exchange of eqs (20)-(21) with the
closure ``--closure`` (``paper``, the default, or ``fixed-width``: a kernel of
``--kernel-radius`` radii, the smooth bump at the cell centroids or the exact top-hat
(``--kernel``), the voidage ``--drag-eps``, and the self-induced correction unless
``--no-self-induced``; ``coupling.Closure``, docs/coupling.md). The reference is the drag
law's terminal speed for a lone grain in unbounded fluid (eps = 1): buoyant weight =
beta(eps = 1, v) v. Also printed: the law's speed at the void fraction the lone grain sees
in the run, the fluid velocity at the grain and beta M of the correction. Writes
benchmarks/results/settling_grain_<regime>[_kernel<k>[_tophat]][_noself][_w<W>][_<law>].csv
(columns h_over_d, v_end, v_law, ratio, ...); ``--regime peer`` also runs the peer's own
solver on the same meshes when its Python is there (``--peer-python``; ``--no-peer`` not).

    .venv/bin/python benchmarks/settling_grain.py [--regime viscous|peer|water]
        [--h-over-d 4 1 0.25] [--closure paper|fixed-width] [--kernel-radius 8]
        [--kernel bump|top-hat] [--no-peer]
        [--drag-eps surroundings|disc] [--no-self-induced] [--tank-width W]
        [--drag-law paper|sphere]
"""

import argparse
import json
import subprocess
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np
from scipy.optimize import brentq

from pfemdem_fenicsx import coupling
from pfemdem_fenicsx.coupling.laws import drag_factor, drag_gamma
from pfemdem_fenicsx.dem.grains import Grains
from pfemdem_fenicsx.fluid.settings import FluidProperties, SolverSettings
from pfemdem_fenicsx.fluid.solver import FluidSolver
from pfemdem_fenicsx.io import write_table
from pfemdem_fenicsx.pfem.polygons import rectangle_mesh
from pfemdem_fenicsx.run.verification import march_fixed_mesh
from pfemdem_fenicsx.tags import Boundary as B

REGIMES = {
    # rho_f, eta, rho_p, d, tank width, tank height, dt, duration, start height / tank height
    "viscous": (1000.0, 0.05, 1200.0, 2e-3, 0.12, 0.06, 1e-3, 0.08, 0.75),
    "peer": (996.0, 996.0 * 8e-7, 1.01 * 996.0, 5e-3, 0.04, 0.4, 4e-3, 4.0, 0.95),
    "water": (1000.0, 1e-3, 2500.0, 2.7e-3, 0.04, 0.12, 1e-3, 0.24, 0.75),
}
PEER_REFERENCE = 0.02501  # m/s, the peer's 2d_falling_disc.py (its sphere drag's speed)

ap = argparse.ArgumentParser()
ap.add_argument("--regime", choices=sorted(REGIMES), default="viscous")
ap.add_argument("--h-over-d", type=float, nargs="+", default=[4.0, 1.0, 0.25])
ap.add_argument(
    "--peer-python",
    default=str(Path.home() / "peer-venv" / "bin" / "python"),
    help="the peer's Python (regime peer: its own solver on the same meshes)",
)
ap.add_argument(
    "--closure",
    choices=("paper", "fixed-width"),
    default="paper",
    help="the exchange's closure: the paper's, or a fixed-width kernel",
)
ap.add_argument(
    "--kernel-radius",
    type=float,
    default=8.0,
    help="fixed-width: the kernel width in grain radii (the top-hat radius of equal moment)",
)
ap.add_argument(
    "--kernel",
    choices=coupling.KERNELS,
    default="bump",
    help="fixed-width: the kernel shape (the bump at the cell centroids, or the exact top-hat)",
)
ap.add_argument("--no-peer", action="store_true", help="regime peer: do not run the peer")
ap.add_argument(
    "--drag-eps",
    choices=("surroundings", "disc"),
    default="surroundings",
    help="fixed-width: the drag's void fraction (a lone grain sees 1 or 1 - 1/16)",
)
ap.add_argument(
    "--no-self-induced",
    action="store_true",
    help="fixed-width: no correction of the grain's own disturbance",
)
ap.add_argument(
    "--tank-width", type=float, default=None, help="tank width in m (default the regime's)"
)
ap.add_argument(
    "--drag-law",
    choices=("paper", "sphere"),
    default=None,
    help="gamma of eq (15) (default: the sphere's for the peer's case, as the peer runs it; "
    "the paper's otherwise)",
)
args = ap.parse_args()
LAW = args.drag_law or ("sphere" if args.regime == "peer" else "paper")
CLOSURE = (
    coupling.Closure(1.0, "disc", 4.0, False, drag_law=LAW)
    if args.closure == "paper"
    else coupling.Closure(
        args.kernel_radius,
        args.drag_eps,
        4.0,
        not args.no_self_induced,
        drag_law=LAW,
        kernel=args.kernel,
    )
)
rho, eta, rho_s, d, TANK_W, TANK_H, DT, T_END, START = REGIMES[args.regime]
TANK_W = args.tank_width or TANK_W
gvec = np.array([0.0, -9.81])
EPS_LONE = 1.0 if CLOSURE.drag_eps == "surroundings" else 1 - 1 / CLOSURE.eps_scale**2


def run(h: float, W: float = TANK_W, H: float = TANK_H, dt: float = DT, T: float = T_END):
    """The grain's and the fluid's vertical velocity at the grain after T (m/s, downward > 0)."""
    msh, ft = rectangle_mesh(
        MPI.COMM_SELF,
        [-W / 2, 0],
        [W / 2, H],
        [round(W / h), round(H / h)],
        [B.WALL, B.WALL, B.FREE_SURFACE, B.WALL],
        diagonal="crossed",
    )
    s = FluidSolver(
        MPI.COMM_SELF,
        FluidProperties(rho, eta, tuple(gvec)),
        SolverSettings(kind="mumps", grain_exchange=True),
    )
    s.set_mesh(msh, ft)
    g = Grains.discs([[0.0, START * H]], d / 2, rho_s)
    rows = march_fixed_mesh(s, g, dt, round(T / dt), gvec, closure=CLOSURE)
    s.destroy()
    last = rows[-1]
    return -last["grain_velocity"][0, 1], -last["fluid_at_grains"][0, 1], float(last["beta_m"][0])


def law_speed(eps: float) -> float:
    """The drag law's terminal speed at void fraction eps: buoyant weight = beta v."""
    V = np.pi * (d / 2) ** 2

    def residual(v: float) -> float:
        return (rho_s - rho) * V * 9.81 - drag_factor(
            drag_gamma(eps, v, d, rho, eta, LAW), V, d, eta
        ) * v

    return brentq(residual, 1e-9, 1.0)


vt, vt_lone = law_speed(1.0), law_speed(EPS_LONE)
re_t = rho * d * vt / eta
print(
    f"{args.regime}: {LAW} drag law's terminal speed {vt:.5g} m/s at eps = 1 (Re {re_t:.3g}),"
    f" {vt_lone:.5g} m/s at the lone grain's eps = {EPS_LONE:g}",
    flush=True,
)
if args.regime == "peer":
    re_p = rho * d * PEER_REFERENCE / eta
    sphere = 0.75 * (0.63 + 4.8 / np.sqrt(re_p)) ** 2 * re_p  # (3/4) Cd Re, the sphere's gamma
    ours = float(drag_gamma(1.0, PEER_REFERENCE, d, rho, eta, "paper"))
    print(
        f"  the peer's reference (its sphere drag) {PEER_REFERENCE} m/s; at its Re "
        f"{re_p:.3g} eq (15)'s gamma is {ours / sphere:.3f} x the sphere's (3/4) Cd Re",
        flush=True,
    )
rows = []
for f in args.h_over_d:
    t0 = time.perf_counter()
    v, u, bm = run(f * d)
    wall = time.perf_counter() - t0
    rows.append(
        {
            "regime": args.regime,
            "closure": args.closure,
            "kernel_radius": CLOSURE.kernel_radius,
            "kernel": CLOSURE.kernel if args.closure == "fixed-width" else "own pieces",
            "drag_eps": CLOSURE.drag_eps,
            "self_induced": CLOSURE.self_induced,
            "drag_law": LAW,
            "tank_width": TANK_W,
            "h_over_d": f,
            "v_end": v,
            "v_law": vt,
            "ratio": v / vt,
            "ratio_lone_eps": v / vt_lone,
            "u_at_grain": u,
            "beta_m": bm,
            "wall_s": wall,
        }
    )
    if args.regime == "peer":  # the reference for this case: the peer's figure
        rows[-1]["ratio_to_peer_reference"] = v / PEER_REFERENCE
    print(
        f"h = {f} d: v = {v:.5g} m/s ({v / vt:.3g} x the law at eps = 1, {v / vt_lone:.3g} at "
        f"eps = {EPS_LONE:g}), fluid at the grain {u:.4g} m/s ({u / v:.2f} of the grain's), "
        f"beta M {bm:.3f}, {wall:.0f} s",
        flush=True,
    )


def run_peer(h: float) -> dict | None:
    """The peer's solver on its own falling-disc case, a mesh of size h (benchmarks/
    peer_falling_disc.py with the peer's Python); None if the peer is not installed."""
    if args.no_peer or not Path(args.peer_python).exists():
        return None
    cmd = [
        args.peer_python,
        str(Path(__file__).resolve().parent / "peer_falling_disc.py"),
        "--h",
        str(h),
        "--dt",
        str(DT),
        "--time",
        str(T_END),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith('{"h"')]
    if done.returncode != 0 or not lines:
        print(f"  the peer failed: {done.stderr.strip().splitlines()[-1:]}")
        return None
    return json.loads(lines[-1])


if args.regime == "peer":
    for row in rows:
        peer = run_peer(row["h_over_d"] * d)
        if peer is not None:
            row.update(
                peer_v=peer["v_end"],
                peer_ratio=peer["ratio"],
                peer_nodes=peer["nodes"],
                peer_wall_s=peer["wall_s"],
            )
            print(
                f"h = {row['h_over_d']} d, the peer: v = {peer['v_end']:.5g} m/s "
                f"({peer['ratio']:.3g} x its reference {PEER_REFERENCE}; ours "
                f"{row['v_end'] / PEER_REFERENCE:.3g} x), {peer['nodes']} nodes, "
                f"{peer['wall_s']:.0f} s",
                flush=True,
            )
ratios = np.array([r["ratio"] for r in rows])
print(f"spread over the meshes: {ratios.max() / ratios.min() - 1:.1%}")
tag = ""
if args.closure == "fixed-width":
    tag = f"_kernel{CLOSURE.kernel_radius:g}" + ("_tophat" if CLOSURE.kernel == "top-hat" else "")
    tag += "_disc" if CLOSURE.drag_eps == "disc" else ""
    tag += "" if CLOSURE.self_induced else "_noself"
tag += "" if args.tank_width is None else f"_w{args.tank_width:g}"
tag += "" if args.drag_law is None else f"_{args.drag_law}"
write_table(
    Path(__file__).resolve().parent / "results" / f"settling_grain_{args.regime}{tag}.csv", rows
)
