"""PFEM runs end to end: water at rest stays at rest; the dam break moves, stays in its tank
and accounts for every bit of area it gains or loses."""

from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest

from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.io import read_csv
from pfemdem_fenicsx.stepper import run_case

ROOT = Path(__file__).resolve().parents[1]
G = 9.81


def run(tmp_path, name, *overrides):
    case = load_case(ROOT / "cases" / f"{name}.toml", list(overrides))
    out = MPI.COMM_WORLD.bcast(tmp_path / name, root=0)
    run_case(case, out, MPI.COMM_WORLD)
    return case, read_csv(out / "metrics.csv"), out


def check_rest(case, m):
    H = 0.1
    assert m["max_speed"].max() < 1e-3 * np.sqrt(G * H)
    assert np.abs(m["area_change"]).max() < 2e-3
    assert (m["n_free"] == 0).all()


@pytest.mark.mpi
def test_water_at_rest_stays_at_rest_1s(tmp_path):
    case, m, _out = run(tmp_path, "tank_at_rest", "time.end=1.0", "output.vtk=false")
    check_rest(case, m)


@pytest.mark.slow
def test_water_at_rest_stays_at_rest_5s(tmp_path):
    case, m, out = run(tmp_path, "tank_at_rest", "output.vtk=true")
    assert m["t"][-1] == pytest.approx(5.0)
    check_rest(case, m)
    # the free surface stays flat to h_min / 10: the highest mesh nodes of the last output
    pv = pytest.importorskip("pyvista")
    grid = pv.read(sorted(out.glob("fluid_*.vtu"))[-1])
    top = grid.points[grid.points[:, 1] > 0.1 - 0.5 * case.pfem.h_min, 1]
    assert np.abs(top - 0.1).max() < case.pfem.h_min / 10


def test_dam_break_short(tmp_path):
    case, m, out = run(tmp_path, "demo", "time.end=0.06", "output.png=false", "output.every=5")
    # the column collapses: the front advances every output
    assert (np.diff(m["front_x"]) > 0).all() and m["Z"][-1] > 1.3
    # the area budget closes: total change = flow + walls + alpha shape + adaptation
    parts = m["area_advection"] + m["area_walls"] + m["area_alpha"] + m["area_adaptation"]
    assert np.allclose(parts, m["area_change"], rtol=0, atol=1e-9)
    assert abs(m["area_change"][-1]) < 0.05  # and is a few percent at most at T ~ 1.1
    # mesh nodes never leave the tank (0 <= x <= 5a, y >= 0)
    pv = pytest.importorskip("pyvista")
    L = 5 * case.metrics.front_length
    for f in sorted(out.glob("fluid_*.vtu")):
        p = pv.read(f).points
        assert p[:, 0].min() >= -1e-12 and p[:, 0].max() <= L + 1e-12 and p[:, 1].min() >= -1e-12
