"""A user's scene: cases/slope_into_reservoir.toml, a slab on a 30-degree slope sliding into
a reservoir closed by a dam."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pfemdem_fenicsx.analysis.waves import crest_times, linear_phase_speed
from pfemdem_fenicsx.io import read_csv

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "cases" / "slope_into_reservoir.toml"
H0, G = 0.1, 9.81  # the reservoir's depth, gravity


def pfemdem_run(out: Path, *sets: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pfemdem_fenicsx.cli", "run", str(CASE),
                           "--out", str(out), *[a for s in sets for a in ("--set", s)]],
                          capture_output=True, text=True, timeout=900)  # fmt: skip


def test_default_settling_on_the_slope_stops_before_the_run_and_names_the_way_out(tmp_path):
    """Friction 0.3 on a 30-degree slope: settled under gravity, the slab slides into the
    reservoir. The run stops before t = 0, names packing.settle = false and
    packing.settle_statics, and writes no metrics."""
    r = pfemdem_run(tmp_path / "out", "packing.settle=true")
    assert r.returncode == 1
    assert "packing.settle = false" in r.stderr and "packing.settle_statics" in r.stderr
    assert "Traceback" not in r.stderr and "WARNING" not in r.stdout + r.stderr
    assert not (tmp_path / "out" / "metrics.csv").exists()


@pytest.mark.slow
def test_the_slab_sends_a_wave_to_the_dam(tmp_path, record_property):
    """The case as shipped (its slab packed on the slope and released at t = 0), to t =
    1.2 s. The first crest passes x = 0.1, 0.3 and 0.5 m and reaches the dam 21 mm high
    (bound: 10 mm). Its speed from x = 0.1 to 0.5 m, 0.85 m/s, is that of a linear wave of
    the period the first gauge records (twice its crest-to-trough time, 0.58 s: 0.79 m/s on
    10 cm of water) to 7% (bound 15%; the wave is 20% of the depth high, and nonlinear
    waves run faster), and below the long-wave speed sqrt(g (h0 + A)). The fluid's volume
    stays within 1.3e-4 of its start (bound 1e-3)."""
    out = tmp_path / "out"
    r = pfemdem_run(out, "output.vtk=false", "output.png=false")
    assert r.returncode == 0, r.stderr
    g = read_csv(out / "gauges.csv")
    t = g["t"]
    assert t[-1] == pytest.approx(1.2)
    crest0, trough0 = crest_times(t, g["x0.1"])
    crest2, _ = crest_times(t, g["x0.5"])
    A = float(g["x0.5"].max() - H0)
    speed = 0.4 / (crest2 - crest0)
    linear = linear_phase_speed(2.0 * (trough0 - crest0), H0, G)
    volume = np.abs(read_csv(out / "metrics.csv")["fluid_volume_change"]).max()
    record_property("measured", f"crest {1e3 * A:.0f} mm at the dam, speed {speed:.3f} m/s, "
                    f"linear {linear:.3f} m/s, volume {volume:.1e}")  # fmt: skip
    assert A > 0.01
    assert speed == pytest.approx(linear, rel=0.15)
    assert speed < np.sqrt(G * (H0 + A))
    assert volume < 1e-3
