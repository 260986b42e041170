"""Scenes whose keys are valid but whose geometry is not: ``pfemdem validate`` names each
problem with exit 2, and ``pfemdem run`` refuses them before writing anything
(``run.scene``)."""

import subprocess
import sys
from pathlib import Path

import pytest

from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.run.scene import interior_points, scene_problems

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "cases" / "demo.toml"
TANK = "points = [[0.0, 0.5], [0.0, 0.0], [0.2, 0.0], [0.2, 0.5]]"

#: name -> (a change to the demo's text, the --set overrides, what the message must say)
BAD = {
    "reversed wall": (
        (TANK, "points = [[0.2, 0.5], [0.2, 0.0], [0.0, 0.0], [0.0, 0.5]]"),
        [],
        # the part of the column nearest the gate, which faces the water, is not counted
        "% of it lies on the solid side of wall(s) ['tank']",
    ),
    "too many grains": (None, ["grains.count=2000"], "grains.count: the region holds 378 discs"),
    "grains under the floor": (
        None,
        ["grains.region=[[0.0, -0.06], [0.05, -0.06], [0.05, -0.01], [0.0, -0.01]]"],
        "grains.region: 100% of the grains' region has no wall below it",
    ),
    "grains outside the walls": (
        None,
        ["grains.region=[[0.25, 0.0], [0.3, 0.0], [0.3, 0.05], [0.25, 0.05]]"],
        "grains.region: 100% of the grains' region has no wall below it",
    ),
    "a gauge outside": (
        ("[metrics]", '[[gauges]]\nname = "far"\nx = 0.5\n\n[metrics]'),
        [],
        "gauges[0] 'far': x = 0.5 m lies outside the walls' span [0, 0.2] m",
    ),
}


def pfemdem(*args):
    return subprocess.run([sys.executable, "-m", "pfemdem_fenicsx.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=300)  # fmt: skip


def bad_case(tmp_path: Path, name: str) -> tuple[Path, list[str], str]:
    change, sets, says = BAD[name]
    text = DEMO.read_text()
    if change is not None:
        assert change[0] in text
        text = text.replace(change[0], change[1])
    # the reference data file is read relative to the case's folder
    path = tmp_path / "case.toml"
    path.write_text(text.replace('"data/martin', f'"{ROOT / "cases" / "data"}/martin'))
    return path, [a for s in sets for a in ("--set", s)], says


def test_the_shipped_cases_have_sound_scenes():
    for path in sorted((ROOT / "cases").glob("*.toml")):
        assert scene_problems(load_case(path)) == [], path.name


@pytest.mark.parametrize("name", list(BAD))
def test_a_bad_scene_is_named_and_nothing_is_written(tmp_path, name):
    path, sets, says = bad_case(tmp_path, name)
    r = pfemdem("validate", path, *sets)
    assert r.returncode == 2, r.stdout + r.stderr
    assert says in r.stderr, r.stderr
    out = tmp_path / "out"
    r = pfemdem("run", path, "--out", out, *sets)
    assert r.returncode == 2 and says in r.stderr
    assert not out.exists()


def test_interior_points_lie_inside_a_concave_region():
    """The samples of an L-shaped region: none in its notch, some in each arm."""
    L = [[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]]
    pts = interior_points(L)
    assert not ((pts[:, 0] > 1) & (pts[:, 1] > 1)).any()
    assert ((pts[:, 0] > 1) & (pts[:, 1] < 1)).any() and ((pts[:, 0] < 1) & (pts[:, 1] > 1)).any()


def test_a_form_that_cannot_be_found_is_named():
    demo = ROOT / "cases" / "demo.toml"
    r = pfemdem("validate", demo, "--set", "fluid.form=no_such_module:residual")
    assert r.returncode == 2 and "fluid.form: cannot import 'no_such_module'" in r.stderr
    r = pfemdem("validate", demo, "--set", "fluid.form=residual")
    assert r.returncode == 2 and "fluid.form: must be module:function" in r.stderr


SLOPE = ROOT / "cases" / "slope_into_reservoir.toml"


@pytest.mark.parametrize("waterline, note", [(-0.1732, False), (-0.170, True)])
def test_a_waterline_drawn_off_the_slope_is_noted(waterline, note):
    """The reservoir's waterline vertex 3 mm short of the 30-degree slope leaves a gap (up to
    1.6 mm) between the water and the slope, into which the water starts to flow at t = 0
    (0.04 m/s at once): validate passes the case and notes the edge and the wall; the shipped
    vertex (-0.1732, on the wall to 1e-5 m) has no note. Every shipped case has none."""
    region = f"pfem.region=[[0.0, 0.0], [0.6, 0.0], [0.6, 0.1], [{waterline}, 0.1]]"
    r = pfemdem("validate", SLOPE, "--set", region)
    assert r.returncode == 0, r.stderr
    assert ("note: pfem.region: the edge from (-0.17, 0.1) to (0, 0) m runs beside wall(s) "
            "['slope'], up to 0.0016 m" in r.stdout) == note  # fmt: skip
    if not note:
        assert "note" not in r.stdout


def test_no_shipped_case_has_a_note():
    from pfemdem_fenicsx.run.scene import scene_notes

    for path in sorted((ROOT / "cases").glob("*.toml")):
        assert scene_notes(load_case(path)) == [], path.name


@pytest.mark.parametrize(
    "change, says",
    [
        ("probes.mid.point=[0.9, 0.05]",
         "probes[0] 'mid': (0.9, 0.05) m has no wall below it along gravity"),
        ("pressure_sensors.dam_2cm.centre=[0.59, 0.02]",
         "pressure_sensors[0] 'dam_2cm': its centre (0.59, 0.02) m is 0.01 m from wall 'dam'"),
        ("pressure_sensors.dam_2cm.wall=damm",
         "pressure_sensors[0].wall: no wall is named 'damm'"),
    ],
)  # fmt: skip
def test_a_probe_or_sensor_off_its_place_is_named(tmp_path, change, says):
    """A probe outside the tank, a sensor off its wall or on a wall that does not exist:
    exit 2, the problem named, nothing written by run."""
    r = pfemdem("validate", SLOPE, "--set", change)
    assert r.returncode == 2 and says in r.stderr, r.stderr
    r = pfemdem("run", SLOPE, "--out", tmp_path / "out", "--set", change)
    assert r.returncode == 2 and not (tmp_path / "out").exists()
