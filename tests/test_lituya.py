"""Lituya Bay (cases/lituya_bay.toml) at test size: the same bay, slope and slab, with 400
grains instead of 27,960 (radius 5.26 m, the slab filled to about the same height) and a mesh
twice as coarse, through the impact."""

from __future__ import annotations

import sys
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest

from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.io import pvd_frames, read_csv
from pfemdem_fenicsx.run.loop import run_case

ROOT = Path(__file__).resolve().parents[1]
G = 9.81
H0 = 122.0


@pytest.mark.slow
def test_lituya_bay_at_test_size(tmp_path, record_property):
    """The slab slides 1.3 km, hits the water at about 100 m/s (Fr about 3) and raises a wave.
    Asserted: the volume correction holds the fluid to 1% (the target) through the
    impact; Newton's third law between the phases to round-off (1e-13) at every step; the
    energy bound: the grains' and the water's kinetic energy (the grains' translation only)
    never exceeds the potential energy both have given up, to 1% of the grains' drop (no
    step makes energy); the water rises into a wave above 0.25 h0 within 5 s of the first
    grain's impact. The mean impact speed is recorded (not asserted: the test-size grains
    are seven times the case's)."""
    pv = pytest.importorskip("pyvista")
    sys.path.insert(0, str(ROOT / "cases"))
    import lituya_study

    case = load_case(ROOT / "cases" / "lituya_bay.toml",
                     ["grains.count=400", "grains.radius=5.26", "pfem.h_min=8.0",
                      "pfem.h_max=24.0", "time.end=26.0", "output.every=5",
                      "output.checkpoint_minutes=0"])  # fmt: skip
    out = MPI.COMM_WORLD.bcast(tmp_path / "lituya", root=0)
    run_case(case, out, MPI.COMM_WORLD)
    if MPI.COMM_WORLD.rank != 0:
        return
    res = lituya_study.measure(out)
    m = read_csv(out / "metrics.csv")
    frames = pvd_frames(out, "grains")
    rho = case.grains.density
    t, ke, pe = [], [], []
    for tt, f in frames:
        g = pv.read(f)
        mass = rho * np.pi * np.asarray(g.point_data["radius"]) ** 2
        v = np.asarray(g.point_data["velocity"])[:, :2]
        t.append(tt)
        ke.append(0.5 * float(mass @ np.einsum("nd,nd->n", v, v)))
        pe.append(G * float(mass @ np.asarray(g.points[:, 1])))
    t, ke, pe = np.array(t), np.array(ke), np.array(pe)
    fke = np.interp(t, m["t"], m["kinetic_energy"])
    fpe = np.interp(t, m["t"], m["potential_energy"])
    given = (pe[0] - pe) + (fpe[0] - fpe)
    drop = pe[0] - pe
    excess = float(np.max((ke + fke - given) / np.maximum(drop.max(), 1e-300)))
    hit = m["t"][np.argmax(m["immersed_grain_area"] > 0)]
    after = (m["t"] > hit) & (m["t"] <= hit + 5.0)
    record_property("measured", f"impact {res['impact_speed']:.1f} m/s over "
                                f"{100 * res['impacted']:.0f}% of grains; volume "
                                f"{res['volume_change']:.1e}; energy excess {excess:.1e}; "
                                f"top {m['top_height'][after].max():.1f} m")  # fmt: skip
    assert abs(res["volume_change"]) < 0.01
    assert np.nanmax(m["third_law_error"]) < 1e-13
    assert excess < 0.01
    assert m["top_height"][after].max() > 0.25 * H0
