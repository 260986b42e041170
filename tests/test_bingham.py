"""Forms nonlinear in the unknowns: Newton on PETSc's SNES, chosen from the form itself, and
a Bingham fluid's plug flow in a channel (``cases/bingham_channel.toml`` and its module)."""

import csv
import subprocess
import sys
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest

from pfemdem_fenicsx.analysis.channel import channel_errors
from pfemdem_fenicsx.fluid import FluidProperties, FluidSolver, SolverSettings, fluid_residual
from pfemdem_fenicsx.forms import bingham_viscosity, power_law_viscosity
from pfemdem_fenicsx.pfem.polygons import rectangle_mesh
from pfemdem_fenicsx.tags import Boundary as B

ROOT = Path(__file__).resolve().parents[1]
G, ETA_P, TAU_Y, H = 8.0, 1.0, 1.0, 1.0  # the case's body force and the module's fluid


def with_viscosity(viscosity):
    def residual(u, p, u_t, p_t, c, **measures):
        return fluid_residual(u, p, u_t, p_t, dict(c, eta=viscosity(u, c)), **measures)

    return residual


@pytest.mark.parametrize(
    "name, viscosity, newton",
    [
        ("built-in", None, False),
        ("power law, lagged", lambda u, c: power_law_viscosity(c["u_n"], 1.0, 0.5, 0.01), False),
        ("Bingham, lagged", lambda u, c: bingham_viscosity(c["u_n"], 1.0, 1.0, 1e-3), False),
        ("Bingham in u", lambda u, c: bingham_viscosity(u, 1.0, 1.0, 1e-3), True),
        ("power law in u", lambda u, c: power_law_viscosity(u, 1.0, 0.5, 0.01), True),
    ],
)  # fmt: skip
def test_the_solver_takes_newton_exactly_for_forms_nonlinear_in_u(name, viscosity, newton):
    residual = None if viscosity is None else with_viscosity(viscosity)
    s = FluidSolver(MPI.COMM_WORLD, FluidProperties(1.0, 1.0), residual=residual)
    assert (s.newton, s.nonlinear) == (newton, newton), name
    s.destroy()


def channel_solver(comm, settings: SolverSettings, residual=None) -> FluidSolver:
    msh, ft = rectangle_mesh(comm, [0.0, 0.0], [2.0, 1.0], [16, 8],
                             [B.NO_SLIP, B.OPEN, B.NO_SLIP, B.OPEN])  # fmt: skip
    s = FluidSolver(comm, FluidProperties(1.0, 1.0, (G, 0.0)), settings, residual=residual)
    s.set_mesh(msh, ft)
    return s


@pytest.mark.mpi
@pytest.mark.parametrize("kind", ["mumps", "gmres-fieldsplit"])
def test_newton_on_a_linear_form_is_the_linear_solve(kind):
    """``solver.newton = "always"`` on the built-in (linear) form: one Newton iteration
    from rest gives the linear solve's step, to the linear solver's tolerance."""
    comm = MPI.COMM_WORLD
    lin = channel_solver(comm, SolverSettings(kind=kind, rtol=1e-12))
    new = channel_solver(comm, SolverSettings(kind=kind, rtol=1e-12, newton="always"))
    assert not lin.newton and new.newton and not new.nonlinear
    for s in (lin, new):
        s.solve(0.1)
    assert new.newton_iterations == 1
    scale = comm.allreduce(np.abs(lin.u.x.array).max(), op=MPI.MAX)
    du = comm.allreduce(np.abs(new.u.x.array - lin.u.x.array).max(), op=MPI.MAX)
    dp = comm.allreduce(np.abs(new.p.x.array - lin.p.x.array).max(), op=MPI.MAX)
    assert du < 1e-9 * scale and dp < 1e-9 * G
    lin.destroy()
    new.destroy()


@pytest.mark.mpi
def test_newton_converges_quadratically_on_the_bingham_form(record_property):
    """The Jacobian UFL derives is the exact one: from rest, Newton's residual norms on the
    regularised Bingham fluid fall 1.0, 0.71, 0.19, 9.4e-3, 2.2e-5, 6.2e-10. The order
    ln(r_k+1 / r_k) / ln(r_k / r_k-1) of the last two steps above round-off (1e-12 of the
    first norm) is 2.0 and 1.7 (a fixed-point iteration has 1). Bound: 1.5 for both."""
    comm = MPI.COMM_WORLD
    res = with_viscosity(lambda u, c: bingham_viscosity(u, ETA_P, TAU_Y, 0.1))
    s = channel_solver(comm, SolverSettings(kind="mumps", newton_rtol=1e-13, newton_atol=1e-14),
                       res)  # fmt: skip
    norms = []
    s._snes.setMonitor(lambda snes, it, norm: norms.append(norm))
    s.solve(0.2)
    r = np.log([n for n in norms if n > 1e-12 * norms[0]])
    orders = (r[2:] - r[1:-1]) / (r[1:-1] - r[:-2])
    record_property("measured", f"orders {orders[-2]:.2f}, {orders[-1]:.2f} "
                    f"({len(norms) - 1} iterations)")  # fmt: skip
    assert s.newton_iterations >= 3
    assert (orders[-2:] > 1.5).all(), norms
    s.destroy()


def run_channel(tmp_path: Path, h: float, every: int) -> tuple[Path, list[dict]]:
    """``pfemdem run cases/bingham_channel.toml`` at mesh size ``h``; the output folder and
    the rows of its metrics.csv."""
    out = tmp_path / f"h{h}"
    sets = [f"mesh.h={h}", f"output.every={every}", "output.png=false"]
    r = subprocess.run([sys.executable, "-m", "pfemdem_fenicsx.cli", "run",
                        str(ROOT / "cases" / "bingham_channel.toml"), "--out", str(out),
                        *[a for s in sets for a in ("--set", s)]],
                       capture_output=True, text=True, timeout=900)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "Newton (PETSc SNES) at every step" in r.stdout
    with open(out / "metrics.csv") as f:
        return out, list(csv.DictReader(f))


def measure(out: Path, h: float) -> tuple[float, float]:
    """The last frame's largest difference from the analytic profile on the line x = 2 m (over
    the plug's speed), and the largest error of the plug's two edges (m)."""
    import pyvista as pv

    from pfemdem_fenicsx.io import pvd_frames

    t, path = pvd_frames(out, "fluid")[-1]
    assert t == pytest.approx(6.0)
    m = pv.read(str(path))
    x, ux = m.points[:, :2], m.point_data["velocity"][:, 0]
    cells = m.cells_dict[pv.CellType.TRIANGLE]
    return channel_errors(x, cells, ux, G=G, K=ETA_P, n=1.0, tau_y=TAU_Y, H=H, x_line=2.0,
                          h=h, half_band=1.0)  # fmt: skip


def test_a_bingham_fluid_has_the_plug_flow_of_the_channel(tmp_path, record_property):
    """The worked example: a Bingham fluid from a case's own module, by Newton, at h = H/20.
    Measured: the profile within 4.0e-3 of the plug's speed (bound 8e-3), the plug's edges
    within 1.7e-3 m of y = 0.375 and 0.625 m (bound 5e-3 m: 2% of the plug's width); Newton
    takes 10 iterations on the first step, from rest, and none once the flow is steady
    (the guess meets the tolerance)."""
    out, rows = run_channel(tmp_path, 0.05, every=1)
    its = [int(r["newton_iterations"]) for r in rows[1:]]
    assert its[0] >= 3 and max(its[-5:]) <= 2, its
    profile, edge = measure(out, 0.05)
    record_property("measured", f"profile {profile:.1e} of u_plug, plug edges {edge:.1e} m, "
                    f"Newton {its[0]} then {its[-1]}")  # fmt: skip
    assert profile < 8e-3
    assert edge < 5e-3


@pytest.mark.slow
def test_the_bingham_plug_flow_converges_under_refinement(tmp_path, record_property):
    """h = H/20, H/40, H/80: the profile's error falls at rates 1.56 and 1.52 (4.0e-3,
    1.35e-3, 4.7e-4), the plug edges' from 1.7e-3 to 1.8e-4 m (rate 1.61). The profile's kink
    in curvature at the yield surface, which no mesh line follows, bounds the rate below 2.
    Bounds: rates of 1.3 for the profile, 1.2 for the edges over the two halvings."""
    errors = [measure(run_channel(tmp_path, h, every=30)[0], h) for h in (0.05, 0.025, 0.0125)]
    profile = np.array([e[0] for e in errors])
    edge = np.array([e[1] for e in errors])
    rates = np.log2(profile[:-1] / profile[1:])
    edge_rate = float(np.log2(edge[0] / edge[-1]) / 2)
    record_property("measured", f"profile rates {rates[0]:.2f}, {rates[1]:.2f}; edges "
                    f"{edge[0]:.1e} to {edge[-1]:.1e} m (rate {edge_rate:.2f})")  # fmt: skip
    assert (rates > 1.3).all(), profile
    assert edge_rate > 1.2, edge


def test_newton_steps_a_pfem_run_as_the_linear_solve_does(tmp_path, record_property):
    """A water dam break (cases/demo_water.toml, 30 steps, a new mesh each) stepped by Newton
    (``solver.newton = always``) follows the linear run: the kinetic energy and the fluid's
    area agree to 1e-7 (measured 1.0e-9 and 3.0e-9; the two stop at different residuals,
    Newton's 1e-9 and GMRES's 1e-10, and remeshing carries the difference on), and Newton
    takes at most 2 iterations a step."""
    rows = {}
    for name, sets in (("linear", []), ("newton", ["solver.newton=always"])):
        out = tmp_path / name
        sets = [*sets, "time.end=0.03", "output.every=1", "output.png=false", "output.vtk=false"]
        r = subprocess.run([sys.executable, "-m", "pfemdem_fenicsx.cli", "run",
                            str(ROOT / "cases" / "demo_water.toml"), "--out", str(out),
                            *[a for s in sets for a in ("--set", s)]],
                           capture_output=True, text=True, timeout=600)  # fmt: skip
        assert r.returncode == 0, r.stderr
        with open(out / "metrics.csv") as f:
            rows[name] = list(csv.DictReader(f))
    lin, new = rows["linear"][-1], rows["newton"][-1]
    assert len(rows["newton"]) > 25 and "newton_iterations" not in lin
    rel = max(abs(float(new[k]) / float(lin[k]) - 1) for k in ("kinetic_energy", "fluid_area"))
    record_property("measured", f"{rel:.1e}")
    for key in ("kinetic_energy", "fluid_area"):
        assert float(new[key]) == pytest.approx(float(lin[key]), rel=1e-7), key
    assert max(int(r["newton_iterations"]) for r in rows["newton"]) <= 2
