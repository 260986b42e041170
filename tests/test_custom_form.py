"""A user's own residual goes through the same compile-once solver (docs/forms.md)."""

from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest
import ufl
from problems import RHO, G, l2

from pfemdem_fenicsx.fluid import metrics
from pfemdem_fenicsx.fluid.settings import FluidProperties, SolverSettings
from pfemdem_fenicsx.fluid.solver import FluidSolver, fluid_residual
from pfemdem_fenicsx.pfem.polygons import polygon_mesh
from pfemdem_fenicsx.tags import Boundary as B

EXTRA = 5.0  # m/s^2 of extra downward body force added by the user's form


def heavier(u, p, u_t, p_t, c, *, dx, ds, beta, implicit_tension):
    """Swap a coefficient of the standard residual: it then enters momentum and PSPG alike."""
    c = dict(c, g=c["g"] + ufl.as_vector([0.0, -EXTRA]))
    return fluid_residual(
        u, p, u_t, p_t, c, dx=dx, ds=ds, beta=beta, implicit_tension=implicit_tension
    )


def test_custom_residual_changes_the_physics():
    comm = MPI.COMM_WORLD
    msh, ft = polygon_mesh(
        comm, [[0, 0], [1, 0], [1, 1], [0, 1]], [B.WALL, B.WALL, B.FREE_SURFACE, B.WALL], h=0.1
    )
    s = FluidSolver(
        comm, FluidProperties(RHO, 1e-3), SolverSettings(kind="mumps"), residual=heavier
    )
    s.set_mesh(msh, ft)
    s.solve(0.01)
    x = ufl.SpatialCoordinate(msh)
    scale = RHO * (G + EXTRA)
    assert l2(comm, s.p - scale * (1.0 - x[1]), msh) < 1e-8 * scale
    assert metrics.max_abs(s.u) < 1e-9


POWER_LAW = '''
from pfemdem_fenicsx.fluid import fluid_residual
from pfemdem_fenicsx.forms import power_law_viscosity

K, N, DELTA = 1.0, 0.5, 0.01


def residual(u, p, u_t, p_t, c, **measures):
    """A power-law fluid: the built-in residual with the viscosity lagged to u_n."""
    eta = power_law_viscosity(c["u_n"], K, N, DELTA)
    return fluid_residual(u, p, u_t, p_t, dict(c, eta=eta), **measures)
'''


def power_law_channel(tmp_path, h: float) -> float:
    """``pfemdem run`` on the Poiseuille channel (4 m x 1 m, body force 8 m/s^2, rho = 1)
    with ``fluid.form`` naming a power-law residual in a module beside the case file (K = 1
    Pa s^n, n = 0.5), to t = 8 s (steady: 16 s moves the profile by 1e-4 of u_max); returns
    the largest difference of u_x on the line x = 2 m from the power law's channel profile
    u(y) = n/(n + 1) (rho G / K)^(1/n) [(H/2)^(1 + 1/n) - |y - H/2|^(1 + 1/n)], over u_max."""
    import subprocess
    import sys

    import pyvista as pv

    from pfemdem_fenicsx.io import pvd_frames

    root = Path(__file__).resolve().parents[1]
    tmp_path.mkdir(parents=True, exist_ok=True)
    (tmp_path / "power_law.py").write_text(POWER_LAW)
    text = (root / "cases" / "poiseuille.toml").read_text()
    assert "viscosity = 1.0\n" in text
    case = tmp_path / "channel.toml"
    case.write_text(
        text.replace("viscosity = 1.0\n", 'viscosity = 1.0\nform = "power_law:residual"\n')
    )
    sets = ["time.end=8.0", "time.dt=0.2", f"mesh.h={h}", "output.every=400", "output.png=false"]
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "pfemdem_fenicsx.cli", "run", str(case), "--out",
                        str(out), *[a for s in sets for a in ("--set", s)]],
                       capture_output=True, text=True, timeout=600)  # fmt: skip
    assert r.returncode == 0, r.stderr
    t, path = pvd_frames(out, "fluid")[-1]
    assert t == pytest.approx(8.0)
    m = pv.read(str(path))
    x, u = m.points[:, :2], m.point_data["velocity"]
    line = np.abs(x[:, 0] - 2.0) < 0.6 * h
    y, ux = x[line, 1], u[line, 0]
    n, G, K, H = 0.5, 8.0, 1.0, 1.0
    exact = (
        n
        / (n + 1)
        * (G / K) ** (1 / n)
        * ((H / 2) ** (1 + 1 / n) - np.abs(y - H / 2) ** (1 + 1 / n))
    )
    return float(np.abs(ux - exact).max() / exact.max())


def test_a_power_law_fluid_from_the_case_file_has_the_channel_profile(tmp_path, record_property):
    """A user's own fluid plugged in through the case file (``fluid.form``) and ``pfemdem
    run``: the steady channel profile of a shear-thinning power-law fluid. Measured 5.1e-3
    of u_max at h = H/20; bound 1e-2."""
    err = power_law_channel(tmp_path, 0.05)
    record_property("measured", f"{err:.1e} of u_max")
    assert err < 1e-2


@pytest.mark.slow
def test_the_power_law_profile_converges_under_refinement(tmp_path, record_property):
    """Halving h from H/20 to H/40 divides the profile's error by 3.6 (measured 5.1e-3 and
    1.4e-3: rate 1.9; from H/10, 1.4). Bound: a rate of 1.5."""
    coarse = power_law_channel(tmp_path / "coarse", 0.05)
    fine = power_law_channel(tmp_path / "fine", 0.025)
    rate = float(np.log2(coarse / fine))
    record_property("measured", f"rate {rate:.2f} ({coarse:.1e}, {fine:.1e})")
    assert rate > 1.5
