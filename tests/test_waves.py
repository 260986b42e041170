"""The impulse-wave measures (``pfemdem_fenicsx.waves``) on arrangements whose answer is known,
and the paper's case 2 of the granular collapse into water run to 0.3 s."""

from __future__ import annotations

import sys
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest

from pfemdem_fenicsx.analysis import waves
from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.io import read_csv
from pfemdem_fenicsx.run.loop import run_case

ROOT = Path(__file__).resolve().parents[1]


def test_regime_follows_the_papers_bounds():
    """Fr_f < 0.35 transition, 0.35-0.87 solitary, above bore (Sarlin et al. 2021 in the
    paper, section 5.2); Table 1's experiments fall one in each."""
    assert [waves.regime(f) for f in (0.19, 0.65, 1.39)] == ["transition", "solitary", "bore"]
    assert waves.regime(0.3499) == "transition" and waves.regime(0.35) == "solitary"
    assert waves.regime(0.8699) == "solitary" and waves.regime(0.87) == "bore"
    for bad in (np.nan, -0.1, np.inf):
        with pytest.raises(ValueError, match="Froude"):
            waves.regime(bad)


def _row(n: int, r: float, y: float, x0: float = 0.0) -> np.ndarray:
    """n touching discs of radius r in a row at height y, the first edge at x0."""
    return np.column_stack([x0 + r + 2 * r * np.arange(n), np.full(n, y)])


def test_granular_front_is_the_farthest_grain_cutting_the_level():
    """Grains resting on a bed at the level (centres r above it, or a rounding 1e-3 r below)
    are not a front; a grain sunk across the line is, by its far edge."""
    r, h0 = 0.002, 0.08
    bed = _row(20, r, h0 + r)
    bed[::2, 1] -= 1e-3 * r  # the contact solver's tolerance, on both sides
    assert np.isnan(waves.granular_front(bed, np.full(20, r), h0))
    sunk = np.array([[0.05, h0 + 0.3 * r], [0.07, h0 - 0.9 * r], [0.2, h0 - 3 * r]])
    y = np.vstack([bed, sunk])
    rr = np.full(len(y), r)
    assert waves.granular_front(y, rr, h0) == pytest.approx(0.07 + r, rel=1e-12)


def test_network_runout_ignores_grains_that_left_the_mass():
    """A touching row of 30 discs plus one thrown 10 r ahead: the runout is the row's end,
    the farthest grain's edge is the thrown one; a gap above the tolerance splits the row."""
    r = 0.002
    y = np.vstack([_row(30, r, r), [[60 * r + 10 * r, r]]])
    rr = np.full(len(y), r)
    assert waves.network_runout(y, rr, 0.05 * r) == pytest.approx(60 * r, rel=1e-12)
    y2 = y.copy()
    y2[20:30, 0] += 0.1 * r  # the last ten move 0.1 r away: the first twenty remain
    assert waves.network_runout(y2, rr, 0.05 * r) == pytest.approx(40 * r, rel=1e-12)


def test_largest_speed_fits_the_fastest_window():
    """x = 0 until 0.1 s, then 2 m/s, then at rest from 0.3 s, sampled every 5 ms with a
    whole-grain jitter of +-2 mm: v_fm over 40 ms windows within 5% of 2 m/s; an exact line
    gives its slope to round-off."""
    t = np.arange(0, 0.5, 0.005)
    x = np.clip(2.0 * (t - 0.1), 0, 0.4)
    assert waves.largest_speed(t, x, 0.04) == pytest.approx(2.0, rel=1e-9)
    jitter = 0.002 * np.where(np.arange(len(t)) % 3 == 0, 1.0, -0.5)
    assert waves.largest_speed(t, x + jitter, 0.04) == pytest.approx(2.0, rel=0.05)
    x_nan = x.copy()
    x_nan[::7] = np.nan  # outputs without a front are skipped
    assert waves.largest_speed(t, x_nan, 0.04) == pytest.approx(2.0, rel=1e-9)
    # a jump in the last few samples, a window cut short by the data's end, is not a speed
    tail = x.copy()
    tail[-2:] += 0.05
    assert waves.largest_speed(t, tail, 0.04) < 2.5
    short = t <= t[0] + 0.02  # shorter than a window: fitted whole
    assert waves.largest_speed(t[short], x[short], 0.04) == pytest.approx(
        np.polyfit(t[short], x[short], 1)[0], rel=1e-12
    )


def test_crest_and_crossings_of_a_surface():
    """A solitary bump of 0.3 h0 at x = 1 on a flat surface: its crest, ahead of the grains;
    a flat surface has none. A single-valued surface is crossed once by every vertical line;
    an overturned crest (an S-fold) three times over its overhang."""
    h0 = 0.1
    xs = np.linspace(0, 2, 401)
    ys = h0 + 0.3 * h0 / np.cosh(5 * (xs - 1.0)) ** 2
    pts = np.column_stack([xs, ys])
    cx, cy = waves.crest(pts, 0.2, h0, 0.05 * h0)
    assert cx == pytest.approx(1.0, abs=1e-12) and cy == pytest.approx(1.3 * h0, rel=1e-12)
    assert np.isnan(waves.crest(pts, 1.5, h0, 0.05 * h0)[0])  # the crest is behind x = 1.5
    flat = np.column_stack([xs, np.full_like(xs, h0)])
    assert np.isnan(waves.crest(flat, 0.0, h0, 0.05 * h0)[0])
    edges = np.column_stack([np.arange(400), np.arange(1, 401)])
    at = np.linspace(0.01, 1.99, 50)
    assert (waves.surface_crossings(pts, edges, at) == 1).all()
    # the fold: forward to x = 1.2, back to 0.9 higher up, forward again
    fold = np.array([[0.0, 0.1], [1.2, 0.15], [0.9, 0.2], [2.0, 0.21]])
    fe = np.array([[0, 1], [1, 2], [2, 3]])
    n = waves.surface_crossings(fold, fe, np.array([0.5, 1.0, 1.1, 1.5]))
    assert n.tolist() == [1, 3, 3, 1]


def test_front_overturn_finds_a_plunging_lip_and_not_grains_breaking_through():
    """A surface that folds over air between x = 0.9 and 1.2 overturns there (the first
    vertical in the fold); the same surface over a grain whose top reaches above the fold's
    lower branch does not count, nor a fold whose air lies below the still-water level; a
    single-valued surface, or a fold outside the bounds, gives NaN."""
    fold = np.array([[0.0, 0.1], [1.2, 0.15], [0.9, 0.2], [2.0, 0.21]])
    fe = np.array([[0, 1], [1, 2], [2, 3]])
    at = waves.front_overturn(fold, fe, (0.0, 2.0), n=201)
    assert 0.9 <= at <= 0.91
    assert np.isnan(waves.front_overturn(fold, fe, (1.3, 2.0)))
    grain = np.array([[1.05, 0.1]])
    assert np.isnan(waves.front_overturn(fold, fe, (0.0, 2.0), grain, np.array([0.3])))
    # a small grain deep under the fold does not hide it
    assert np.isfinite(waves.front_overturn(fold, fe, (0.0, 2.0), grain, np.array([0.01])))
    # the same fold under the still-water level (a cavity): not a breaking crest
    assert np.isnan(waves.front_overturn(fold, fe, (0.0, 2.0), level=0.25))
    assert np.isfinite(waves.front_overturn(fold, fe, (0.0, 2.0), level=0.12))
    flat = np.array([[0.0, 0.1], [1.0, 0.1], [2.0, 0.1]])
    assert np.isnan(waves.front_overturn(flat, np.array([[0, 1], [1, 2]]), (0.0, 2.0)))


def test_crossing_speeds_of_falling_grains():
    """Grains dropped from rest at heights 5, 20 and 80 m above the water level reach it at
    sqrt(2 g h) (sampled every 0.05 s, interpolated between the outputs that bracket the
    crossing: within 0.5%); a grain that starts below, or stays above, has none."""
    g, t = 9.81, np.arange(0, 6, 0.05)
    h0 = np.array([5.0, 20.0, 80.0, -1.0, 500.0])
    h = h0[None, :] - 0.5 * g * t[:, None] ** 2
    h[:, 4] = 500.0  # held above the water
    v = g * t[:, None] * np.ones(5)
    got = waves.crossing_speeds(t, h, v, 0.0)
    assert got[:3] == pytest.approx(np.sqrt(2 * g * h0[:3]), rel=5e-3)
    assert np.isnan(got[3:]).all()


@pytest.mark.slow
def test_collapse_into_water_case_2_to_0_3_s(tmp_path, record_property):
    """The paper's case 2 (cases/collapse_into_water_2.toml: the column 0.29 m x 0.1 m into
    8 cm of water, Table 1's Fr_f 0.83 simulated, 0.65 measured) to t = 0.3 s, at the study's
    resolution: the front at y = h0 already moves in the solitary regime (0.35 <= Fr_f <
    0.87; the study's full run: 0.70); the volume correction holds the fluid's volume to
    0.1% (the study's full runs: within 4e-4); Newton's third law between the phases holds
    at every step to round-off (1e-13; measured about 1e-15); a wave rises ahead of the
    grains."""
    sys.path.insert(0, str(ROOT / "cases"))
    import collapse_into_water_study as study

    case = load_case(ROOT / "cases" / "collapse_into_water_2.toml",
                     ["time.end=0.3", "output.png=false", "output.every=5",
                      f"pfem.h_min={study.PICK[2]}"])  # fmt: skip
    out = MPI.COMM_WORLD.bcast(tmp_path / "c2", root=0)
    run_case(case, out, MPI.COMM_WORLD)
    if MPI.COMM_WORLD.rank != 0:
        return
    res = study.measure(out, 2)
    m = read_csv(out / "metrics.csv")
    record_property("measured", f"Fr_f {res['Fr_f']:.3f}, volume {res['volume_change']:.1e}, "
                                f"third law {m['third_law_error'].max():.1e}, "
                                f"A_m/h0 {res['A_max_over_h0']:.2f}")  # fmt: skip
    assert res["regime"] == "solitary"
    assert abs(res["volume_change"]) < 1e-3
    assert m["third_law_error"].max() < 1e-13
    assert res["A_max_over_h0"] > 0.25


def test_the_front_is_gone_from_the_last_output_without_it():
    """The collapse study's "front going to zero": the time from which no grain cuts the
    still-water line to the end of the run (NaN while one still does at the end)."""
    sys.path.insert(0, str(ROOT / "cases"))
    import collapse_into_water_study as study

    t = np.arange(6) * 0.1
    nan = np.nan
    assert study._front_gone(t, np.array([0.1, 0.2, nan, 0.2, nan, nan])) == pytest.approx(0.4)
    assert np.isnan(study._front_gone(t, np.array([0.1, nan, nan, nan, nan, 0.1])))
    assert study._front_gone(t, np.full(6, nan)) == 0.0


def test_sloshing_period_is_lambs(tmp_path, record_property):
    """cases/sloshing_tank.toml, the first mode of a tank 0.2 m wide and 0.1 m deep with an
    amplitude of 5 mm: the surface beside the left wall crosses the still level with the
    period of linear theory, 2 pi / sqrt(g k tanh(k d)) = 0.5285 s (Lamb 1932, section
    227), within 2% (the nonlinear shift at A k = 0.08 is below 1%; measured -0.5%); the
    area stays within 1e-4 of the start's and no element inverts at the case's CFL."""
    case = load_case(ROOT / "cases" / "sloshing_tank.toml",
                     ["time.end=0.8", "output.png=false", "output.vtk=false",
                      "output.progress_every=0"])  # fmt: skip
    out = MPI.COMM_WORLD.bcast(tmp_path / "slosh", root=0)
    run_case(case, out, MPI.COMM_WORLD)
    if MPI.COMM_WORLD.rank != 0:
        return
    g, m = read_csv(out / "gauges.csv"), read_csv(out / "metrics.csv")
    t, eta = g["t"], g["left"] - 0.1
    k = np.flatnonzero(np.sign(eta[:-1]) * np.sign(eta[1:]) < 0)
    crossings = t[k] - eta[k] * (t[k + 1] - t[k]) / (eta[k + 1] - eta[k])
    period = 2 * (crossings[-1] - crossings[0]) / (len(crossings) - 1)
    kx = np.pi / 0.2
    exact = 2 * np.pi / np.sqrt(9.81 * kx * np.tanh(kx * 0.1))
    record_property("measured", f"period {period:.4f} s against {exact:.4f} s")
    assert len(crossings) >= 3
    assert abs(period / exact - 1) < 0.02
    assert np.abs(m["area_change"]).max() < 1e-4
    assert m["inverted"][-1] == 0 and m["n_holes"].max() == 0
