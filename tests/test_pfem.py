"""PFEM runs end to end: water at rest stays at rest; the dam break moves, stays in its tank
and accounts for every bit of area it gains or loses."""

import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest

from pfemdem_fenicsx.case import apply_overrides, case_from_dict, load_case
from pfemdem_fenicsx.io import read_csv
from pfemdem_fenicsx.pfem import alpha_shape
from pfemdem_fenicsx.pfem.remesh import RemeshSettings
from pfemdem_fenicsx.pfem.walls import Wall, WallSet, wall_velocity
from pfemdem_fenicsx.run.loop import run_case

ROOT = Path(__file__).resolve().parents[1]
G = 9.81


@pytest.fixture
def pv():
    """pyvista, to read the VTU output back: a test that needs it asks for it, so that it is
    skipped before its run, not after."""
    return pytest.importorskip("pyvista")


def run(tmp_path, name, *overrides):
    case = load_case(ROOT / "cases" / f"{name}.toml", list(overrides))
    out = MPI.COMM_WORLD.bcast(tmp_path / name, root=0)
    run_case(case, out, MPI.COMM_WORLD)
    MPI.COMM_WORLD.barrier()  # rank 0 has written and closed every file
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
def test_water_at_rest_stays_at_rest_5s(tmp_path, pv):
    case, m, out = run(tmp_path, "tank_at_rest", "output.vtk=true")
    assert m["t"][-1] == pytest.approx(5.0)
    check_rest(case, m)
    # the free surface stays flat to h_min / 10: the highest mesh nodes of the last output
    grid = pv.read(sorted(out.glob("fluid_*.vtu"))[-1])
    top = grid.points[grid.points[:, 1] > 0.1 - 0.5 * case.pfem.h_min, 1]
    assert np.abs(top - 0.1).max() < case.pfem.h_min / 10


@pytest.mark.mpi
def test_water_at_rest_in_a_basin_with_sloping_shores(tmp_path):
    """The tank at rest with 45-degree shores (a trapezoid 0.4 m wide at the surface, 0.2 m
    at the floor, 0.1 m deep; the Lituya Bay case has such shores) stays at rest for 1 s:
    speeds below 1e-3 sqrt(g H), area to 2e-3, no particle set free (measured: 3e-8 m/s and
    5e-11). Until ``walls.crosses_walls`` asked the ends of an edge to lie on the two sides
    of a wall by more than round-off, edges between particles on an inclined shore (each
    within 1e-11 of it) counted as crossing it: the elements along the shore were removed,
    the water pulled away from it at up to 5 m/s and lost 4% of its area."""
    raw = tomllib.loads((ROOT / "cases" / "tank_at_rest.toml").read_text())
    raw["pfem"]["region"] = [[0.1, 0.0], [0.3, 0.0], [0.4, 0.1], [0.0, 0.1]]
    raw["walls"] = [{"name": "basin", "points": [[-0.1, 0.2], [0.1, 0.0], [0.3, 0.0], [0.5, 0.2]]}]
    raw["time"]["end"] = 1.0
    raw["output"].update(vtk=False)
    case = case_from_dict(raw, str(ROOT / "cases" / "tank_at_rest.toml"))
    out = MPI.COMM_WORLD.bcast(tmp_path / "basin", root=0)
    run_case(case, out, MPI.COMM_WORLD)
    MPI.COMM_WORLD.barrier()
    check_rest(case, read_csv(out / "metrics.csv"))


def test_edges_along_an_inclined_wall_do_not_cross_it():
    """Two particles on a 45-degree wall, 1e-11 m to either side of it (round-off), are no
    crossing; an edge from 1e-3 m inside the fluid to 1e-3 m inside the solid is, and so is
    one that runs through the wall's middle at any angle."""
    walls = WallSet([Wall("shore", [[0.3, 0.0], [0.5, 0.2]])])
    q = np.sqrt(0.5)
    n = np.array([-q, q])  # into the fluid
    on = np.array([0.3, 0.0]) + np.array([[0.01, 0.01], [0.02, 0.02], [0.05, 0.05]])
    p0 = np.array([on[0] - 1e-11 * n, on[1] + 1e-11 * n, on[2] + 1e-3 * n, [0.35, 0.1]])
    p1 = np.array([on[1] + 1e-11 * n, on[2] - 1e-11 * n, on[2] - 1e-3 * n, [0.45, 0.1]])
    from pfemdem_fenicsx.pfem.walls import crosses_walls

    assert crosses_walls(walls, p0, p1).tolist() == [False, False, True, True]


TRIANGULATORS = ["qhull", "gmsh", *(["triangle"] if alpha_shape.HAVE_TRIANGLE else [])]


@pytest.mark.mpi
@pytest.mark.parametrize("triangulator", TRIANGULATORS)
def test_dam_break_short(tmp_path, triangulator, pv):
    """Every triangulator runs the early dam break ("auto" is Triangle when installed, else
    gmsh / Qhull), with the same checks."""
    case, m, out = run(
        tmp_path,
        "demo_water",
        "time.end=0.06",
        "output.png=false",
        "output.every=5",
        f"pfem.triangulator={triangulator}",
    )
    # the column collapses: the front advances every output
    assert (np.diff(m["front_x"]) > 0).all() and m["Z"][-1] > 1.3
    # the area budget closes: total change = flow + walls + alpha shape + adaptation
    parts = m["area_advection"] + m["area_walls"] + m["area_alpha"] + m["area_adaptation"]
    parts = parts + m["area_correction"]
    assert np.allclose(parts, m["area_change"], rtol=0, atol=1e-9)
    assert abs(m["area_change"][-1]) < 0.05  # and is a few percent at most at T ~ 1.1
    # mesh nodes never leave the tank (0 <= x <= 5a, y >= 0)
    L = 5 * case.metrics.front_length
    for f in sorted(out.glob("fluid_*.vtu")):
        p = pv.read(f).points
        assert p[:, 0].min() >= -1e-12 and p[:, 0].max() <= L + 1e-12 and p[:, 1].min() >= -1e-12


def vtu_frames(out, fields=False):
    """(times, frames) of a run's VTU output; a frame is (points, triangles, boundary lines,
    their tags), and the nodal velocity too with ``fields``."""
    import pyvista as pv

    frames = []
    for f in sorted(out.glob("fluid_*.vtu")):
        g = pv.read(f)
        tri = g.cells_dict[5]
        lines = g.cells_dict.get(3, np.empty((0, 2), dtype=int))
        tags = g.cell_data["boundary"][g.celltypes == 3]
        # a file written on several ranks repeats the nodes their parts share: merge them
        _, first, node = np.unique(
            np.round(g.points[:, :2], 12), axis=0, return_index=True, return_inverse=True
        )
        node = node.ravel()
        frame = (g.points[first, :2], node[tri], node[lines], tags)
        frames.append((*frame, g.point_data["velocity"][first, :2]) if fields else frame)
    pvd = ET.parse(out / "fluid.pvd").getroot()
    times = [float(d.get("timestep")) for d in pvd.iter("DataSet")]
    return times, frames


def check_valid_mesh(points, tri, lines, tags):
    """No zero-area element; every boundary edge appears once, coloured."""
    from pfemdem_fenicsx.pfem import alpha_shape

    area = np.abs(alpha_shape.signed_areas(points, tri))
    assert area.min() > 0

    # boundary edges of the triangles, by coordinates (the VTU repeats nodes across ranks)
    def key(edge_list):
        return {tuple(sorted(map(tuple, np.round(points[k], 12)))) for k in edge_list}

    edges, _ = alpha_shape.boundary_edges(tri)
    assert len(lines) == len(edges) and key(lines) == key(edges)
    assert set(np.unique(tags)) <= {1, 2, 3}


@pytest.mark.parametrize("fill_air", ["true", "false"])
def test_drop_merges_with_pool(tmp_path, fill_air, pv):
    """The drop joins the pool, also when air may not be filled (the two meet particle to
    particle instead of across a gap of alpha h)."""
    _, m, out = run(
        tmp_path, "drop_into_pool", "time.end=0.08", "output.png=false", f"pfem.fill_air={fill_air}"
    )
    assert m["n_regions"][0] == 2 and m["n_regions"][-1] == 1
    for frame in vtu_frames(out)[1]:
        check_valid_mesh(*frame)
    if fill_air == "false":
        # no air bridged as the drop meets the pool: the area and the mechanical energy do
        # not grow (with the plain alpha shape, +11% of area and +26% of energy by 0.12 s)
        assert m["area_change"].max() < 1e-3
        E = m["mechanical_energy"]
        assert E.max() <= E[0] * (1 + 1e-3)


def test_gate_lifted_releases_the_column(tmp_path, pv):
    case, m, out = run(tmp_path, "gate_release", "time.end=0.05")
    a, speed = 0.05715, 0.68
    tol = case.pfem.wall_tol * case.pfem.h_max
    assert m["front_x"][-1] > a + 0.02  # water went out under the gate
    times, frames = vtu_frames(out)
    for t, (points, tri, lines, tags) in zip(times, frames):
        check_valid_mesh(points, tri, lines, tags)
        gate = lines[tags == 2]  # MOVING_WALL edges lie on the gate where it is at time t
        assert len(gate) > 0
        assert np.abs(points[gate][..., 0] - a).max() <= tol
        assert points[gate][..., 1].min() >= speed * t - tol
        # no node on the far side of the gate above its bottom edge (the gate is a wall there)
        right = points[:, 0] > a + tol
        assert (points[right, 1] <= speed * t + case.pfem.h_min).all()


def test_wall_velocity_is_the_normal_motion_of_the_wall():
    """The free-slip Nitsche term sees only w.n: a gate sliding up its own line gives the
    nodes on it no velocity (its foot sits on the floor too, and there a tangential w would
    become the floor's normal velocity); a piston's normal motion is kept; nodes off moving
    walls get none."""
    s = RemeshSettings(h_min=0.01, h_max=0.01)
    gate = Wall("gate", [[1.0, 0.0], [1.0, 1.0]], velocity=[0.3, 8.0])  # fluid at x < 1
    tank = Wall("tank", [[0.0, 1.0], [0.0, 0.0], [2.0, 0.0]])
    walls = WallSet([tank, gate])
    x = np.array([[1.0, 0.0], [1.0, 0.5], [0.5, 0.0], [0.5, 0.5]])  # foot, face, floor, inside
    w = wall_velocity(x, walls, s.wall_tol * s.h_max)
    # the gate's left normal is (-1, 0): w.n n = (0.3, 0) at its foot and on its face
    np.testing.assert_allclose(w[1], [0.3, 0.0], atol=1e-15)
    assert w[0, 1] == 0.0  # never the gate's vertical speed at the foot
    np.testing.assert_allclose(w[2:], 0.0, atol=0.0)


@pytest.mark.mpi
def test_gate_sliding_along_itself_does_not_push_the_water(tmp_path, record_property):
    """The first step of a column behind a gate lifted at 8 m/s is the step behind the same
    gate at rest, which holds the column (free slip: a wall's tangential motion does
    nothing). With the whole wall velocity at the nodes, the gate's foot threw the water
    next to it up at several m/s. The step is C h_min / 8 m/s: the walls' speed counts in
    the time step as the fluid's does."""
    with open(ROOT / "cases" / "gate_release.toml", "rb") as fh:
        base = tomllib.load(fh)
    dt = 0.5 * 0.002 / 8.0  # C h_min / the gate's speed: the time step counts the walls
    over = [f"time.end={dt}", "pfem.dt_max=0.001", "output.every=1", "output.vtk=false",
            "output.png=false", "solver.rtol=1e-10"]  # fmt: skip
    energy = {}
    for v in (0.0, 8.0):
        data = apply_overrides(base, over)
        data["walls"][1]["velocity"] = [0.0, v]
        out = MPI.COMM_WORLD.bcast(tmp_path / f"v{v}", root=0)
        run_case(case_from_dict(data), out, MPI.COMM_WORLD)
        MPI.COMM_WORLD.barrier()
        m = read_csv(out / "metrics.csv")
        assert m["step"][-1] == 1 and m["dt"][-1] == pytest.approx(dt, rel=1e-12)
        energy[v] = (m["kinetic_energy"][-1], m["max_speed"][-1])
    # behind the closed gate the column is at rest: both runs leave it so to round-off,
    # 1e-5 of the g dt that one step of gravity would give a free fluid (before the fix
    # the 8 m/s gate gave 0.57 J/m of kinetic energy after a step of 1 ms)
    scale = 1e-5 * G * dt  # measured 1-2e-10 m/s, 2e-7 of g dt (GMRES at rtol 1e-10)
    record_property("measured", f"max |u| {energy[8.0][1]:.0e} m/s (bound {scale:.0e})")
    for v in (0.0, 8.0):
        assert energy[v][1] < scale
        assert energy[v][0] < 1e3 * 0.0065 * scale**2  # rho * column area * speed^2


@pytest.mark.mpi
def test_turning_flap_pushes_the_water_with_its_normal_velocity(tmp_path, pv, record_property):
    """A flap hinged at the floor turning at omega = -1 rad/s (cases/flap_wavemaker.toml):
    at every output its moving-wall edges lie on it at its angle, the water's normal
    velocity there is the flap's, -omega s at distance s from the hinge (the free-slip
    condition, weakly imposed by Nitsche's method: to 1% in L2 on the flap at the median
    output once the impulsive start has passed, 3% at every output), no
    particle is behind it, and the water keeps its area (0.5%) in one piece."""
    case, m, out = run(tmp_path, "flap_wavemaker", "time.end=0.3", "output.every=15")
    om, hinge = -1.0, np.array([0.05, 0.0])
    tol = case.pfem.wall_tol * case.pfem.h_max
    # the flap starts at once: the first 15 steps cut 0.07-0.3% of the area at the contact
    # point (the spread is round-off deciding single cuts; later the area holds)
    assert np.abs(np.asarray(m["area_change"])).max() < 5e-3
    assert (np.asarray(m["n_regions"]) == 1).all()
    times, frames = vtu_frames(out, fields=True)
    assert len(times) >= 5
    err = []
    for t, (points, tri, lines, tags, u) in zip(times, frames):
        check_valid_mesh(points, tri, lines, tags)
        n = np.array([np.cos(om * t), np.sin(om * t)])  # the flap's normal into the water
        r = points - hinge
        assert (r @ n).min() >= -tol  # no particle behind the flap
        if t == 0:
            continue
        edges = lines[tags == 2]  # MOVING_WALL
        assert len(edges) > 10
        assert np.abs(r[edges] @ n).max() <= tol
        s = r @ np.array([-np.sin(om * t), np.cos(om * t)])
        miss = u @ n + om * s  # u.n - w.n at every node; (omega z x s t) . n = -omega s
        length = np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1)
        # the L2 norm on the flap (trapezoidal rule per edge), relative to w.n's
        num = (length * (miss[edges] ** 2).mean(axis=1)).sum()
        den = (length * ((om * s[edges]) ** 2).mean(axis=1)).sum()
        err.append((t, float(np.sqrt(num / den))))
    # weak (Nitsche) imposition, measured: the median over the outputs after the flap's
    # impulsive start 0.1-0.4% (1 and 2 ranks), single outputs up to 0.65% (and 1.9% in the
    # first 50 ms on a fresh clone). One fresh-clone run had an output above 1% after 50 ms
    # (its value was not printed; the line below prints them all): GMRES is not bitwise
    # repeatable (docs/solvers.md) and the contact point's elements then differ. Bounds: the
    # median 1%, every output 3%.
    late = sorted(e for t, e in err if t >= 0.05)
    median = late[len(late) // 2]
    largest = max(e for _, e in err)
    record_property("measured", f"u.n miss median {median:.2%}, largest {largest:.2%}")
    print("flap u.n miss (t, L2):", [(t, round(e, 5)) for t, e in err])
    assert median < 0.01, err
    assert all(e < 0.03 for _, e in err), err


@pytest.mark.slow
def test_dam_break_front_converges(tmp_path, record_property):
    """Halving h_min moves the front Z(T) by less than 2% (T in [1, 3.3])."""
    runs = []
    for h_min, h_max in ((0.0015, 0.004), (0.00075, 0.002)):
        _, m, _ = run(
            tmp_path / f"h{h_min}",
            "dam_break_water",
            f"pfem.h_min={h_min}",
            f"pfem.h_max={h_max}",
            "time.end=0.18",
            "output.png=false",
            "output.vtk=false",
            "output.every=10",
        )
        runs.append(m)
        assert np.abs(m["area_change"]).max() < 0.01  # area within 1% until the far wall
    T = np.linspace(1.0, 3.3, 24)
    z0 = np.interp(T, runs[0]["T"], runs[0]["Z"])
    z1 = np.interp(T, runs[1]["T"], runs[1]["Z"])
    record_property("measured", f"front moves {(np.abs(z0 - z1) / z1).max():.2%}")
    assert (np.abs(z0 - z1) / z1).max() < 0.02


def test_block_splits_on_a_wedge(tmp_path, pv):
    """A block falling on a wedge tip separates into two pieces, one each side, and no node
    ever gets inside the wedge or under the floor (walls exist only as geometry)."""
    from pfemdem_fenicsx.pfem.walls import in_solid
    from pfemdem_fenicsx.run.build import walls_for

    case, m, out = run(tmp_path, "wedge_split", "time.end=0.13", "output.png=false")
    walls = walls_for(case)
    assert m["n_regions"][0] == 1 and m["n_regions"].max() >= 2
    _, frames = vtu_frames(out)
    for points, tri, lines, tags in frames:
        check_valid_mesh(points, tri, lines, tags)
        assert not in_solid(walls, points, 0.05).any()
    points, tri = frames[-1][0], frames[-1][1]
    # no element joins the left and right halves any more
    assert not (
        (points[tri][:, :, 0].min(axis=1) < -1e-3) & (points[tri][:, :, 0].max(axis=1) > 1e-3)
    ).any()
    assert (points[:, 0] < -0.01).any() and (points[:, 0] > 0.01).any()


def test_stretched_ligament_breaks_up(tmp_path, pv):
    """A strip stretched by a straining flow (a jet's ligament) thins and tears into pieces;
    every piece is a valid mesh region."""
    _, m, out = run(
        tmp_path, "stretching_ligament", "time.end=0.3", "output.every=25", "output.png=false"
    )
    assert m["n_regions"][0] == 1 and m["n_regions"][-1] >= 2
    for frame in vtu_frames(out)[1]:
        check_valid_mesh(*frame)


@pytest.mark.slow
def test_no_fluid_or_energy_from_air_after_the_impact(tmp_path):
    """The small dam break run on past its impact on the far wall and the splash (0.75 s):
    with ``fill_air = false`` the re-triangulation bridges no air, so the water cannot gain
    area and a viscous flow in a fixed tank cannot gain mechanical energy. (With the plain
    alpha shape the same run gains 133% of area and its energy grows 2.7-fold.)"""
    _, m, _ = run(
        tmp_path,
        "demo_water",
        "time.end=0.75",
        "pfem.fill_air=false",
        "output.png=false",
        "output.vtk=false",
    )
    E = m["mechanical_energy"]
    assert E.max() <= E[0] * (1 + 1e-3)
    assert m["area_change"].max() < 1e-3
    assert m["area_change"].min() > -0.1  # what it loses instead (-3.2% measured)


def test_surface_elevation_reads_the_highest_free_surface_crossing():
    """``pfem.surface.surface_elevation``: exact on a straight edge, the higher of two
    surfaces above one x (a splash counts), NaN where no free surface crosses."""
    from pfemdem_fenicsx.pfem.surface import surface_elevation

    x = np.array([[0.0, 0.1], [0.2, 0.12], [0.05, 0.3], [0.1, 0.3], [0.5, 0.0]])
    edges = np.array([[1, 0], [2, 3]])  # a sloping surface and a drop above it
    h = surface_elevation(x, edges, [0.05, 0.15, 0.075, 0.3])
    assert h[0] == pytest.approx(0.3)  # the drop's edge, above the water
    assert h[1] == pytest.approx(0.1 + 0.02 * 0.75, rel=1e-14)  # the slope, interpolated
    assert h[2] == pytest.approx(0.3)
    assert np.isnan(h[3])  # beyond every free surface
    assert np.isnan(surface_elevation(x, np.empty((0, 2), int), [0.1])).all()


@pytest.mark.mpi
def test_wave_gauges_read_still_water_level(tmp_path, record_property):
    """A ``[[gauges]]`` table writes gauges.csv: the free surface's height at each gauge and
    ``output.gauges_every`` steps and at the end. In the tank at rest every gauge reads the
    still-water level 0.1 m to h_min / 10 (the flat-surface bound of the 5 s test), and a
    gauge outside the water reads NaN."""
    raw = tomllib.loads((ROOT / "cases" / "tank_at_rest.toml").read_text())
    raw["time"]["end"] = 0.2
    raw["output"].update(every=5, gauges_every=2, vtk=False)
    raw["gauges"] = [{"name": "left", "x": 0.02}, {"name": "mid", "x": 0.1},
                     {"name": "right", "x": 0.17}, {"name": "outside", "x": 0.3}]  # fmt: skip
    case = case_from_dict(raw, str(ROOT / "cases" / "tank_at_rest.toml"))
    out = MPI.COMM_WORLD.bcast(tmp_path / "gauges", root=0)
    run_case(case, out, MPI.COMM_WORLD)
    MPI.COMM_WORLD.barrier()
    g = read_csv(out / "gauges.csv")
    m = read_csv(out / "metrics.csv")
    steps = g["step"].astype(int)
    assert (steps[:-1] % 2 == 0).all() and np.all(np.diff(steps[:-1]) == 2)
    assert steps[-1] == int(m["step"][-1]) and np.isclose(g["t"][-1], m["t"][-1])
    dev = max(float(np.abs(g[name] - 0.1).max()) for name in ("left", "mid", "right"))
    record_property("measured", f"{dev:.1e} m")
    assert dev < case.pfem.h_min / 10
    assert np.isnan(g["outside"]).all()


def test_gauges_are_checked():
    raw = tomllib.loads((ROOT / "cases" / "tank_at_rest.toml").read_text())
    raw["gauges"] = [{"name": "a", "x": 0.1}, {"name": "a", "x": 0.2}, {"name": "t", "x": 0.0}]
    from pfemdem_fenicsx.case import CaseError

    with pytest.raises(CaseError) as e:
        case_from_dict(raw)
    assert "names must differ" in str(e.value) and "own columns" in str(e.value)
