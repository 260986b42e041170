"""One grain settling in a still tank, coupled on a fixed mesh (issue 5, item 4): a study.

By default a disc (d = 2 mm, 1200 kg/m3) in a viscous liquid (1000 kg/m3, 0.05 Pa s: Re ~
0.2); ``--water`` takes the paper's regime instead, a 2.7 mm grain of 2500 kg/m3 in water
(Re ~ 500) in a taller tank for longer. Meshes h = 4d, d and d/4, stepped by
``verification.march_fixed_mesh``: the semi-implicit exchange of eqs (20)-(21) and the drag of
eq (15) at the grain-scale void fraction of ``coupling.grain_void_fraction`` (1 - 1/16 for a
lone grain). Prints the grain's velocity at the end against the terminal velocity of the
drag law (buoyant weight = beta v_t) and the fluid velocity at the grain, and writes
benchmarks/results/settling_grain[_water].csv.

The grain drags the fluid of the elements it covers along, so the slip velocity the drag law
sees shrinks and the grain falls faster than the law's terminal velocity: the self-induced
velocity of unresolved CFD-DEM. docs/coupling.md has the figures and what they imply for an
undisturbed-velocity correction.

    .venv/bin/python benchmarks/settling_grain.py [--water] [--h-over-d 4 1 0.25]
"""

import argparse
from pathlib import Path

from mpi4py import MPI

import numpy as np
from scipy.optimize import brentq

from pfemdem_fenicsx.coupling import drag_factor, drag_gamma
from pfemdem_fenicsx.fluid import FluidProperties, FluidSolver, SolverSettings
from pfemdem_fenicsx.grains import Grains
from pfemdem_fenicsx.io import write_table
from pfemdem_fenicsx.mesh import rectangle_mesh
from pfemdem_fenicsx.tags import Boundary as B
from pfemdem_fenicsx.verification import march_fixed_mesh

ap = argparse.ArgumentParser()
ap.add_argument("--water", action="store_true", help="2.7 mm, 2500 kg/m3 grain in water")
ap.add_argument("--h-over-d", type=float, nargs="+", default=[4.0, 1.0, 0.25])
args = ap.parse_args()
rho = 1000.0
if args.water:
    eta, rho_s, d, TANK_H, T_END = 1e-3, 2500.0, 2.7e-3, 0.12, 0.24
else:
    eta, rho_s, d, TANK_H, T_END = 0.05, 1200.0, 2e-3, 0.06, 0.08
gvec = np.array([0.0, -9.81])
EPS_LONE = 1 - 1 / 16  # grain_void_fraction of a lone grain


def run(h: float, W: float = 0.04, H: float = TANK_H, dt: float = 1e-3, T: float = T_END):
    """The grain's and the fluid's vertical velocity at the grain after T (m/s, downward > 0)."""
    msh, ft = rectangle_mesh(
        MPI.COMM_SELF, [-W / 2, 0], [W / 2, H], [round(W / h), round(H / h)],
        [B.WALL, B.WALL, B.FREE_SURFACE, B.WALL], diagonal="crossed",
    )  # fmt: skip
    s = FluidSolver(
        MPI.COMM_SELF,
        FluidProperties(rho, eta, tuple(gvec)),
        SolverSettings(kind="mumps", grain_exchange=True),
    )
    s.set_mesh(msh, ft)
    g = Grains.discs([[0.0, 0.75 * H]], d / 2, rho_s)
    rows = march_fixed_mesh(s, g, dt, round(T / dt), gvec)
    s.destroy()
    last = rows[-1]
    return -last["grain_velocity"][0, 1], -last["fluid_at_grains"][0, 1]


def law_residual(v: float) -> float:
    """Buoyant weight minus the drag of eq (15) at speed v."""
    V = np.pi * (d / 2) ** 2
    return (rho_s - rho) * V * 9.81 - drag_factor(
        drag_gamma(EPS_LONE, v, d, rho, eta), V, d, eta
    ) * v


vt = brentq(law_residual, 1e-9, 1.0)
print(f"drag-law terminal velocity {vt:.5g} m/s")
rows = []
for f in args.h_over_d:
    v, u = run(f * d)
    rows.append({"h_over_d": f, "v_end": v, "v_law": vt, "ratio": v / vt, "u_at_grain": u})
    print(
        f"h = {f} d: v = {v:.5g} m/s ({v / vt:.3g} x the law), fluid at the grain {u:.4g} m/s"
        f" ({u / v:.2f} of the grain's)",
        flush=True,
    )
name = "settling_grain_water.csv" if args.water else "settling_grain.csv"
write_table(Path(__file__).resolve().parent / "results" / name, rows)
