"""Case files: valid ones load; every kind of mistake is refused, all listed, key and file named."""

import tomllib
from pathlib import Path

import pytest

from pfemdem_fenicsx.case import (
    CaseError,
    apply_overrides,
    case_from_dict,
    load_case,
    parse_override,
)

ROOT = Path(__file__).resolve().parents[1]
GOOD = """
[case]
name = "t"
[fluid]
density = 1000.0
viscosity = 1e-3
[domain]
shape = "polygon"
vertices = [[0, 0], [1, 0], [1, 1], [0, 1]]
boundaries = ["wall", "wall", "free_surface", "wall"]
[mesh]
h = 0.1
[time]
end = 1.0
dt = 0.01
"""


def write(tmp_path, text, name="case.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("path", sorted((ROOT / "cases").glob("*.toml")), ids=lambda p: p.name)
def test_shipped_cases_are_valid(path):
    case = load_case(path)
    assert case.case.name and case.case.description and case.case.reference


def test_good_case_types_and_defaults(tmp_path):
    c = load_case(write(tmp_path, GOOD))
    assert c.fluid.density == 1000.0 and isinstance(c.fluid.density, float)
    assert c.domain.vertices[1] == [1.0, 0.0]
    assert c.solver.kind == "gmres-fieldsplit"  # default
    assert c.physics.gravity == [0.0, -9.81]


def problems_of(tmp_path, text):
    p = write(tmp_path, text)
    with pytest.raises(CaseError) as e:
        load_case(p)
    assert str(p) in str(e.value)  # the file is named
    return e.value.problems


def test_unknown_key_with_suggestion(tmp_path):
    probs = problems_of(tmp_path, GOOD.replace("density = 1000.0", "densty = 1000.0"))
    assert any("fluid.densty: unknown key" in p and "fluid.density" in p for p in probs)
    assert any("fluid.density: missing" in p for p in probs)


def test_unknown_section(tmp_path):
    probs = problems_of(tmp_path, GOOD + "\n[fluids]\nx = 1\n")
    assert any("[fluids]: unknown section" in p and "[fluid]" in p for p in probs)


def test_missing_section(tmp_path):
    probs = problems_of(tmp_path, GOOD.replace("[mesh]\nh = 0.1\n", ""))
    assert probs == ["[mesh]: missing section (needed with [domain])"]


def test_wrong_types(tmp_path):
    text = GOOD.replace('name = "t"', "name = 3").replace("h = 0.1", 'h = "fine"')
    probs = problems_of(tmp_path, text)
    assert any(p.startswith("case.name: must be a string") for p in probs)
    assert any(p.startswith("mesh.h: must be a number") for p in probs)


def test_bool_is_not_a_number(tmp_path):
    probs = problems_of(tmp_path, GOOD.replace("h = 0.1", "h = true"))
    assert any(p.startswith("mesh.h: must be a number") for p in probs)


def test_non_physical_values_all_listed(tmp_path):
    text = (
        GOOD.replace("density = 1000.0", "density = -1.0")
        .replace("viscosity = 1e-3", "viscosity = 0.0")
        .replace("dt = 0.01", "dt = -0.01")
    )
    probs = problems_of(tmp_path, text)
    keys = sorted(p.split(":")[0] for p in probs)
    assert keys == ["fluid.density", "fluid.viscosity", "time.dt"]
    assert all("must be positive" in p or "must be non-negative" in p for p in probs)


def test_domain_consistency(tmp_path):
    text = GOOD.replace('"wall", "wall", "free_surface", "wall"', '"wall", "free_surface"')
    probs = problems_of(tmp_path, text)
    assert any("domain.boundaries" in p and "need 4" in p for p in probs)
    text = GOOD.replace('"free_surface"', '"lava"')
    assert any("unknown boundary kind" in p for p in problems_of(tmp_path, text))
    clockwise = GOOD.replace("[[0, 0], [1, 0], [1, 1], [0, 1]]", "[[0, 0], [0, 1], [1, 1], [1, 0]]")
    assert any("counter-clockwise" in p for p in problems_of(tmp_path, clockwise))


def test_bad_choice_and_toml(tmp_path):
    probs = problems_of(tmp_path, GOOD + '[solver]\nkind = "cholesky"\n')
    assert any(p.startswith("solver.kind: must be one of") for p in probs)
    probs = problems_of(tmp_path, "[case\nname=")
    assert len(probs) == 1 and "not valid TOML" in probs[0]


def test_missing_file(tmp_path):
    with pytest.raises(CaseError, match="file not found"):
        load_case(tmp_path / "nope.toml")


def test_overrides(tmp_path):
    p = write(tmp_path, GOOD)
    c = load_case(p, ["mesh.h=0.05", "solver.kind=mumps", "time.end=2", "output.png=false"])
    assert c.mesh.h == 0.05 and c.solver.kind == "mumps" and c.time.end == 2.0
    assert c.output.png is False
    # overrides are validated like the file
    with pytest.raises(CaseError, match=r"mesh\.h: must be positive"):
        load_case(p, ["mesh.h=-1"])
    with pytest.raises(CaseError, match=r"mesh\.hh: unknown key"):
        load_case(p, ["mesh.hh=1"])
    with pytest.raises(CaseError, match=r"section\.key=value"):
        load_case(p, ["mesh.h"])


def test_parse_override_values():
    assert parse_override("a.b=1") == (["a", "b"], 1)
    assert parse_override("a.b=[1.0, 2]") == (["a", "b"], [1.0, 2])
    assert parse_override('a.b="x y"') == (["a", "b"], "x y")
    assert parse_override("a.b=word") == (["a", "b"], "word")
    with pytest.raises(ValueError):
        parse_override("novalue")
    d = apply_overrides({"a": {"b": 1}}, ["a.c=2"])
    assert d == {"a": {"b": 1, "c": 2}}


def test_laplacian_schur_is_refused_with_grains():
    path = ROOT / "cases" / "dam_break_grains.toml"
    with pytest.raises(CaseError, match=r"solver\.schur: 'laplacian' is for the fluid alone"):
        load_case(path, ["solver.schur=laplacian"])
    assert load_case(ROOT / "cases" / "dam_break_water.toml", ["solver.schur=laplacian"])


def test_triangle_triangulator_without_the_package_is_a_case_error(monkeypatch):
    from pfemdem_fenicsx.pfem import alpha_shape

    path = ROOT / "cases" / "dam_break_water.toml"
    monkeypatch.setattr(alpha_shape, "HAVE_TRIANGLE", False)
    with pytest.raises(CaseError, match=r"pfem\.triangulator: 'triangle' needs the triangle"):
        load_case(path, ["pfem.triangulator=triangle"])
    assert load_case(path, ["pfem.triangulator=auto"])  # falls back quietly
    monkeypatch.setattr(alpha_shape, "HAVE_TRIANGLE", True)
    assert load_case(path, ["pfem.triangulator=triangle"])


def test_rotating_wall_keys():
    """A wall's angular velocity and pivot are read; a pivot that is not a 2D point or a
    rate that is not a number is refused, naming the wall."""
    path = ROOT / "cases" / "flap_wavemaker.toml"
    walls = {w.name: w for w in load_case(path).walls}
    assert walls["flap"].angular_velocity == -1.0 and walls["flap"].centre == [0.05, 0.0]
    assert walls["tank"].angular_velocity == 0.0 and walls["tank"].centre is None
    data = tomllib.loads(path.read_text())
    data["walls"][1]["centre"] = [0.05, 0.0, 0.0]
    with pytest.raises(CaseError, match=r"walls\[1\]\.centre: must have 2 components"):
        case_from_dict(data)
    data = tomllib.loads(path.read_text())
    data["walls"][1]["angular_velocity"] = "fast"
    with pytest.raises(CaseError, match=r"angular_velocity"):
        case_from_dict(data)


def test_an_override_names_an_entry_of_a_list_of_tables():
    """``--set walls.NAME.key=value`` (or its index) sets one wall's key; an unknown entry,
    or a list without an entry named, is refused naming the entries there are."""
    demo = Path(__file__).resolve().parents[1] / "cases" / "demo.toml"
    c = load_case(demo, ["walls.gate.velocity=[0.0, 1.5]", "walls.0.friction=0.3"])
    assert c.walls[1].name == "gate" and c.walls[1].velocity == [0.0, 1.5]
    assert c.walls[0].friction == 0.3 and c.walls[0].velocity == [0.0, 0.0]
    with pytest.raises(
        CaseError, match=r"no entry named 'door' \(the entries: \['tank', 'gate'\]\)"
    ):
        load_case(demo, ["walls.door.velocity=[0, 1]"])
    with pytest.raises(CaseError, match="name an entry of walls"):
        load_case(demo, ["walls.velocity=[0, 1]"])
