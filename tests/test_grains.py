"""NSCD discs: analytic single-disc motions with Coulomb friction, packing, sub-steps,
the resting column, the gate release and the dry runner's outputs."""

from pathlib import Path

import numpy as np
import pytest

from pfemdem_fenicsx.dem.contacts import max_overlap
from pfemdem_fenicsx.dem.grains import Grains, fill_polygon
from pfemdem_fenicsx.dem.settle import settle
from pfemdem_fenicsx.dem.step import ContactLaw, advance, step, substeps
from pfemdem_fenicsx.pfem.walls import Wall, WallSet

G = 9.81
R = 0.01


def on_slope(theta_deg, mu, T=0.3, dt=1e-3, wall_mu=None, law_mu=None, method="gauss-seidel"):
    """A disc on a slope; ``wall_mu``: the slope's own friction (``Wall.friction``), with the
    contact law's wall friction ``law_mu`` (default mu); ``method``: the contact solver."""
    th = np.radians(theta_deg)
    down = np.array([np.cos(th), -np.sin(th)])
    normal = np.array([np.sin(th), np.cos(th)])  # fluid (free) side of the slope
    walls = WallSet([Wall("slope", [-0.1 * down, 2.0 * down], friction=wall_mu)])
    g = Grains.discs(normal * R, R, 2500.0)
    law = ContactLaw(mu=mu, mu_wall=mu if law_mu is None else law_mu, tol=1e-10 * dt, method=method)
    for _ in range(round(T / dt)):
        info = step(g, dt, [0.0, -G], walls, law)
    return g, down, normal, T, info


METHODS = ["gauss-seidel", "jacobi", "apgd"]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("theta,mu", [(20, 0.3), (10, 0.1)])
def test_disc_rolls_without_slipping(theta, mu, method, record_property):
    """Every contact solver a case can choose (``contacts.method``)."""
    assert np.tan(np.radians(theta)) < 3 * mu
    g, down, _, T, _ = on_slope(theta, mu, method=method)
    a = g.v[0] @ down / T
    record_property("measured", f"{a / (2 / 3 * G * np.sin(np.radians(theta))) - 1:+.1e}")
    # implicit Euler with exact contact impulses gives the constant acceleration exactly:
    # measured 2.4e-15 relative, bound 1e-12 (the contact solver's tolerance is 1e-10 dt)
    assert a == pytest.approx(2 / 3 * G * np.sin(np.radians(theta)), rel=1e-12)
    assert -g.w[0] * R == pytest.approx(g.v[0] @ down, rel=1e-12)  # omega r = v


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("theta,mu", [(30, 0.1), (45, 0.2)])
def test_disc_slides_and_spins(theta, mu, method, record_property):
    """Gauss-Seidel and Jacobi solve Coulomb's law exactly. APGD solves its convex
    relaxation (Anitescu's: a sliding contact separates at mu |u_t| instead of staying
    closed, docs/grains.md), so a sliding disc hops off the slope by a little every step:
    measured 1.9e-5 and 6.7e-5 in the acceleration, 9e-5 and 2.7e-4 in the spin; bound 1e-3,
    and its rolling above is exact."""
    th = np.radians(theta)
    assert np.tan(th) > 3 * mu
    g, down, _, T, _ = on_slope(theta, mu, method=method)
    a = g.v[0] @ down / T
    record_property("measured", f"{a / (G * (np.sin(th) - mu * np.cos(th))) - 1:+.1e}")
    rel = 1e-3 if method == "apgd" else 1e-12  # Coulomb's exactly: 4e-16 measured
    assert a == pytest.approx(G * (np.sin(th) - mu * np.cos(th)), rel=rel)
    # the friction torque spins it up at 2 mu g cos(theta) / r
    assert -g.w[0] == pytest.approx(2 * mu * G * np.cos(th) / R * T, rel=rel)


def test_a_wall_of_its_own_friction_overrides_the_law():
    """The collapse cases' gate has no friction while the other walls have 0.9: ``Wall.friction``. A
    disc on a 30 degree slope of friction 0 slides without turning at g sin(theta) although
    the contact law's wall friction (0.9) would make it roll at 2/3 of that; a slope of
    friction 0.1 under a frictionless law slides at g (sin - 0.1 cos) (to 1e-12, as above)."""
    th = np.radians(30)
    g, down, _, T, _ = on_slope(30, 0.9, wall_mu=0.0)
    assert g.v[0] @ down / T == pytest.approx(G * np.sin(th), rel=1e-12)
    assert abs(g.w[0]) < 1e-12
    g, down, _, T, _ = on_slope(30, 0.0, wall_mu=0.1)
    assert g.v[0] @ down / T == pytest.approx(G * (np.sin(th) - 0.1 * np.cos(th)), rel=1e-12)
    with pytest.raises(ValueError, match="friction"):
        Wall("bad", [[0, 0], [1, 0]], friction=-0.1)


def test_disc_at_rest_on_a_floor_stays_at_rest():
    g, _, normal, _, _ = on_slope(0, 0.5)
    assert np.abs(g.v).max() < 1e-12 and abs(g.w[0]) < 1e-9
    assert abs(g.y[0] @ normal - R) < 1e-12


def test_dropped_disc_stops_without_bouncing():
    walls = WallSet([Wall("floor", [[-1.0, 0.0], [1.0, 0.0]])])
    g = Grains.discs([[0.0, 0.05]], R, 2500.0)
    dt = 1e-3
    heights = []
    for _ in range(300):
        step(g, dt, [0.0, -G], walls, ContactLaw(mu=0.5, mu_wall=0.5, tol=1e-12 * dt))
        heights.append(g.y[0, 1])
    h = np.array(heights)
    landed = np.argmax(h <= R + 1e-9)
    assert landed > 0
    assert np.abs(h[landed:] - R).max() < 1e-3 * R  # no bounce; overlap below 1e-3 r
    assert abs(g.v[0, 1]) < 1e-12


def test_disc_on_a_moving_belt_is_carried_by_friction():
    """A belt moving at U under a disc at rest: friction accelerates it at mu g and spins it
    at 2 mu g / r until the contact point moves with the belt, at v = U / 3, omega r = 2 U / 3."""
    U, mu, dt = 0.3, 0.4, 1e-4
    walls = WallSet([Wall("belt", [[-10.0, 0.0], [10.0, 0.0]], velocity=[U, 0.0])])
    g = Grains.discs([[0.0, R]], R, 2500.0)
    t_star = U / (3 * mu * G)
    n = round(0.5 * t_star / dt)
    for k in range(n):
        walls.move_to(k * dt)
        step(g, dt, [0.0, -G], walls, ContactLaw(mu=mu, mu_wall=mu, tol=1e-12 * dt))
    assert g.v[0, 0] == pytest.approx(mu * G * 0.5 * t_star, rel=1e-2)  # still slipping
    for k in range(n, n + round(1.5 * t_star / dt)):
        walls.move_to(k * dt)
        step(g, dt, [0.0, -G], walls, ContactLaw(mu=mu, mu_wall=mu, tol=1e-12 * dt))
    assert g.v[0, 0] == pytest.approx(U / 3, rel=1e-2)
    assert g.w[0] * R == pytest.approx(2 * U / 3, rel=1e-2)


def test_disc_on_a_turning_plate_is_carried_by_its_surface_speed():
    """The belt again, made by rotation: a plate turning at omega about a pivot Rp below it
    moves at omega Rp under the disc (the wall velocity at the contact point, omega z x r,
    not the wall's translation, which is zero). Over the run the plate tilts by 1e-4 rad,
    so the disc ends as on the belt: v = U / 3, omega r = 2 U / 3."""
    U, mu, dt, Rp = 0.3, 0.4, 1e-4, 100.0
    plate = Wall("plate", [[-10.0, 0.0], [10.0, 0.0]], angular_velocity=-U / Rp,
                 centre=[0.0, -Rp])  # fmt: skip
    walls = WallSet([plate])
    g = Grains.discs([[0.0, R]], R, 2500.0)
    t_star = U / (3 * mu * G)
    n = round(2 * t_star / dt)
    for k in range(n):
        walls.move_to(k * dt)
        step(g, dt, [0.0, -G], walls, ContactLaw(mu=mu, mu_wall=mu, tol=1e-12 * dt))
    assert g.v[0, 0] == pytest.approx(U / 3, rel=1e-2)
    assert g.w[0] * R == pytest.approx(2 * U / 3, rel=1e-2)


def test_column_at_rest_carries_its_weight():
    """Five discs stacked on the floor for 1 s: overlaps below 1e-3 r, no drift above 1e-4 r,
    and the floor's normal impulse per step equals the column's weight times dt."""
    walls = WallSet([Wall("floor", [[-1.0, 0.0], [1.0, 0.0]])])
    y = np.column_stack([np.zeros(5), R + 2 * R * np.arange(5)])
    g = Grains.discs(y, R, 2500.0)
    dt = 1e-3
    for _ in range(1000):
        info = step(g, dt, [0.0, -G], walls, ContactLaw(mu=0.5, mu_wall=0.5, tol=1e-8 * dt))
    c = info.contacts
    floor = c.j < 0
    assert c.p_n[floor].sum() == pytest.approx(g.m.sum() * G * dt, rel=1e-2)
    d = np.linalg.norm(np.diff(g.y, axis=0), axis=1)
    assert (2 * R - d).max() < 1e-3 * R and R - g.y[0, 1] < 1e-3 * R
    assert np.abs(g.y - y).max() < 1e-4 * R


def test_contact_colours_share_no_body():
    from pfemdem_fenicsx.dem.contacts import colour_contacts

    rng = np.random.default_rng(5)
    i = rng.integers(0, 200, 2000)
    j = np.where(rng.random(2000) < 0.2, -1, rng.integers(0, 200, 2000))
    j = np.where(j == i, -1, j)  # no body in contact with itself
    groups = colour_contacts(i, j)
    assert np.array_equal(np.sort(np.concatenate(groups)), np.arange(2000))
    for k in groups:
        bodies = np.concatenate([i[k], j[k][j[k] >= 0]])
        assert len(np.unique(bodies)) == len(bodies)
    # colours kept from a previous step stay, and only the other contacts are coloured
    colour = np.empty(2000, dtype=np.int64)
    for c, k in enumerate(groups):
        colour[k] = c
    keep = np.where(rng.random(2000) < 0.7, colour, -1)
    again = colour_contacts(i, j, keep=keep)
    new = np.empty(2000, dtype=np.int64)
    for c, k in enumerate(again):
        bodies = np.concatenate([i[k], j[k][j[k] >= 0]])
        assert len(np.unique(bodies)) == len(bodies)
        new[k] = c
    kept = keep >= 0  # same partition of the kept contacts (colours may be renumbered)
    assert len(np.unique(np.column_stack([keep[kept], new[kept]]), axis=0)) == len(
        np.unique(keep[kept])
    )
    # a triangle of three discs in mutual contact needs three colours
    tri = colour_contacts(np.array([0, 1, 2]), np.array([1, 2, 0]))
    assert sorted(len(k) for k in tri) == [1, 1, 1]


@pytest.mark.parametrize("method", ["gauss-seidel", "jacobi"])
def test_both_contact_solvers_roll_the_disc(method):
    th = np.radians(20)
    down, normal = np.array([np.cos(th), -np.sin(th)]), np.array([np.sin(th), np.cos(th)])
    walls = WallSet([Wall("slope", [-0.1 * down, 2.0 * down])])
    g = Grains.discs(normal * R, R, 2500.0)
    for _ in range(100):
        law = ContactLaw(mu=0.3, mu_wall=0.3, tol=1e-10 * 1e-3, method=method)
        step(g, 1e-3, [0.0, -G], walls, law)
    assert g.v[0] @ down / 0.1 == pytest.approx(2 / 3 * G * np.sin(th), rel=1e-2)


# -- packing, sub-steps, outputs ------------------------------------------------------------

BOX = [[0.0, 0.0], [0.03, 0.0], [0.03, 0.2], [0.0, 0.2]]


def box_walls(width=0.03):
    return WallSet(
        [
            Wall("floor", [[width, 0.0], [0.0, 0.0]]),
            Wall("left", [[0.0, 0.0], [0.0, 0.3]]),
            Wall("right", [[width, 0.3], [width, 0.0]]),
        ]
    )


def test_fill_polygon_count_mass_and_seed():
    g = fill_polygon(BOX, 1e-3, 2500.0, ratio=1.2, count=150, seed=3)
    assert g.count == 150
    assert g.r.min() >= 1e-3 / 1.2 and g.r.max() <= 1.2e-3
    assert max_overlap(g, box_walls()) < 1e-12  # placed without touching
    assert (g.y[:, 0] - g.r >= -1e-12).all() and (g.y[:, 0] + g.r <= 0.03 + 1e-12).all()
    again = fill_polygon(BOX, 1e-3, 2500.0, ratio=1.2, count=150, seed=3)
    assert np.array_equal(g.y, again.y) and np.array_equal(g.r, again.r)
    by_mass = fill_polygon(BOX, 1e-3, 2500.0, ratio=1.2, mass=0.5, seed=3)
    assert abs(by_mass.m.sum() - 0.5) <= 0.5 * by_mass.m.max()
    with pytest.raises(ValueError, match="holds"):
        fill_polygon(BOX, 1e-3, 2500.0, count=100000)


@pytest.mark.parametrize("packing", ["ballistic", "level"])
def test_fill_polygon_packs_towards_a_given_direction(packing):
    """A slab lying on a 45-degree slope, packed towards the slope (``direction``), is the
    same deposit as the level box it is, turned: the centres agree to round-off with those
    of the box turned by -45 degrees, the radii exactly; none overlaps, and all lie in the
    slab. A zero or non-2D direction is refused."""
    q = np.sqrt(0.5)
    turn = np.array([[q, q], [-q, q]])  # -45 degrees (a proper rotation)
    box = np.array([[0.0, 0.0], [0.2, 0.0], [0.2, 0.03], [0.0, 0.03]])
    flat = fill_polygon(box, 1e-3, 2500.0, ratio=1.2, count=400, seed=2, packing=packing)
    slab = box @ turn.T
    tilted = fill_polygon(slab, 1e-3, 2500.0, ratio=1.2, count=400, seed=2, packing=packing,
                          direction=turn @ [0.0, -1.0])  # fmt: skip
    assert np.array_equal(tilted.r, flat.r)
    assert np.abs(tilted.y - flat.y @ turn.T).max() < 1e-12
    back = tilted.y @ turn  # in the box's frame: inside it, no overlaps
    assert (back - tilted.r[:, None] > -1e-12).all() and (back[:, 0] + tilted.r < 0.2 + 1e-12).all()
    assert max_overlap(tilted) < 1e-12
    for bad in ([0.0, 0.0], [1.0, 0.0, 0.0], [np.nan, 1.0]):
        with pytest.raises(ValueError, match="direction"):
            fill_polygon(slab, 1e-3, 2500.0, count=10, direction=bad)


def test_substeps_limit_motion_to_a_fraction_of_the_smallest_diameter():
    g = Grains.discs([[0.0, 0.0], [1.0, 0.0]], [1e-3, 2e-3], 2500.0)
    g.v[1] = [3.0, 0.0]
    dt = 1e-3
    n = substeps(dt, g, fraction=0.1)
    assert n == int(np.ceil(3.0 * dt / (0.1 * 2e-3)))  # 15: 0.2 mm per sub-step
    info = advance(g, 0.0, dt, [0.0, 0.0], None, ContactLaw(), fraction=0.1)
    assert info.substeps == n
    assert g.y[1, 0] == pytest.approx(1.0 + 3.0 * dt, rel=1e-12)


def test_relative_substeps_follow_the_grains_relative_motion():
    """The relative rule on a row of touching discs on a floor (r = 1 mm, skin 4 r): sliding
    together at 3 m/s along the floor, nothing moves relative to anything along a contact
    normal, and the skin bounds the sub-step (a quarter of it, 1 mm, per sub-step: 3 of
    dt = 1 ms) where the absolute rule takes 15. Approaching each other at 3 m/s relative, the
    pair's relative motion bounds it again at 15; pressed into the floor at 3 m/s, so do its
    motion along the floor's normal and past its neighbours, and the step leaves no overlap
    beyond the contact tolerance."""
    r, dt = 1e-3, 1e-3
    floor = WallSet([Wall("floor", np.array([[1.0, 0.0], [-1.0, 0.0]]))])
    law = ContactLaw(skin=4.0, substep_rule="relative")
    g = Grains.discs([[k * 2 * r, r] for k in range(5)], r, 2500.0)
    step(g, 1e-6, [0.0, 0.0], floor, law)  # the contacts of a last step
    skin = law.skin * r
    g.v[:] = [3.0, 0.0]
    assert substeps(dt, g, 0.1, rule="absolute") == 15
    assert substeps(dt, g, 0.1, rule="relative", skin=skin, walls=floor) == 3
    g.v[:] = 0.0
    g.v[0] = [3.0, 0.0]
    assert substeps(dt, g, 0.1, rule="relative", skin=skin, walls=floor) == 15
    g.v[:] = 0.0
    g.v[2] = [0.0, -3.0]  # pressed into the floor (and sliding past its neighbours)
    assert substeps(dt, g, 0.1, rule="relative", skin=skin, walls=floor) == 15
    info = advance(g, 0.0, dt, [0.0, 0.0], floor, law, fraction=0.1)
    assert info.substeps == 15 and max_overlap(g, floor) < 1e-3 * r
    with pytest.raises(ValueError, match="substep_rule"):
        ContactLaw(substep_rule="loose")


@pytest.fixture(scope="module")
def packed_column():
    """About 80 polydisperse discs settled in a box, then held until the settling's overlaps
    (up to its tolerance, 1e-3 r) are resolved at a tight one: a column packed and at rest."""
    walls = box_walls()
    # seed 4: the deposit of seed 2 (since the deposit's edges are segments) settles to a
    # slow creep, a window speed of 1.05e-8 m/s at the tight tolerance, not to rest
    g = fill_polygon(BOX, 1e-3, 2500.0, ratio=1.2, count=80, seed=4)
    # frictionless walls: with friction the side walls would carry part of the weight
    # (Janssen), and the floor's share would not be the column's weight
    law = ContactLaw(mu=0.5, mu_wall=0.0, tol=1e-3 * 1e-3, max_iter=200)
    settle(g, walls, [0.0, -G], law, 5e-4, 0.005, 5.0)
    tight = ContactLaw(mu=0.5, mu_wall=0.0, tol=1e-10 * 1e-3)
    settle(g, walls, [0.0, -G], tight, 1e-3, 1e-8, 1.0, hold=0.05)
    return g, walls


def test_packed_column_stays_at_rest_and_the_floor_carries_its_weight(
    packed_column, record_property
):
    """Section 3.2: at rest for 1 s, overlaps below 1e-3 r_min, no drift above 1e-4 r_min,
    and the floor's normal impulses per step add up to the column's weight times dt."""
    g0, walls = packed_column
    g = Grains(y=g0.y.copy(), v=g0.v.copy(), w=g0.w.copy(), r=g0.r, m=g0.m)
    g.last_contacts = g0.last_contacts  # the contact forces that hold it at rest
    rmin = g.r.min()
    dt = 1e-3
    law = ContactLaw(mu=0.5, mu_wall=0.0, tol=1e-10 * rmin)
    y0 = g.y.copy()
    for _ in range(1000):
        info = step(g, dt, [0.0, -G], walls, law)
    record_property(
        "measured",
        f"overlap {max_overlap(g, walls) / rmin:.0e} r_min, "
        f"drift {np.abs(g.y - y0).max() / rmin:.0e} r_min",
    )
    # measured (seed 4): overlap 1e-10 r_min and drift 4e-9 r_min (seed 2, before the
    # deposit's edges were segments: 5e-11 and 1e-9) at the tight contact tolerance, 1e-10
    # r_min; the bounds are 25 to 50 times above
    assert max_overlap(g, walls) < 5e-9 * rmin
    assert np.abs(g.y - y0).max() < 1e-7 * rmin
    c = info.contacts
    floor = (c.j < 0) & (np.abs(c.n[:, 1] + 1) < 1e-9)  # normal pointing down: the floor
    assert c.p_n[floor].sum() == pytest.approx(g.m.sum() * G * dt, rel=1e-2)


def test_removed_gate_releases_the_column(packed_column):
    g0, _ = packed_column
    g = Grains(y=g0.y.copy(), v=g0.v.copy(), w=g0.w.copy(), r=g0.r, m=g0.m)
    g.last_contacts = g0.last_contacts  # the contact forces that hold it at rest
    walls = WallSet(
        [
            Wall("floor", [[0.3, 0.0], [0.0, 0.0]]),
            Wall("left", [[0.0, 0.0], [0.0, 0.3]]),
            Wall("gate", [[0.03, 0.3], [0.03, 0.0]], remove=0.0),
        ]
    )
    assert walls.n_segments == 3
    law = ContactLaw(mu=0.5, mu_wall=0.5, tol=1e-3 * 1e-3)
    h0 = (g.y[:, 1] + g.r).max()
    for k in range(1000):
        walls.move_to(k * 2e-4)  # the caller's clock places the walls (the gate goes at 0)
        step(g, 2e-4, [0.0, -G], walls, law)
    assert walls.n_segments == 2  # the gate is gone
    assert (g.y[:, 0] + g.r).max() > 0.045  # grains spread past it
    assert (g.y[:, 1] + g.r).max() < h0  # and the column lowered
    assert (g.y[:, 1] - g.r).min() > -1e-3 * g.r.min()  # nothing through the floor


def test_dry_case_writes_its_outputs(tmp_path):
    """The dry runner: settled column, metrics (runout, height, contacts, overlap), VTP
    discs in a PVD series, PNGs and the final state; the column starts at rest."""
    import xml.etree.ElementTree as ET

    from mpi4py import MPI

    from pfemdem_fenicsx.case import load_case
    from pfemdem_fenicsx.io import read_csv
    from pfemdem_fenicsx.run.loop import run_case

    src = Path(__file__).parents[1] / "cases" / "granular_collapse_dry.toml"
    text = src.read_text().replace("0.16", "0.012").replace("count = 2000", "count = 60")
    case_file = tmp_path / "small.toml"
    case_file.write_text(text)
    case = load_case(case_file, ["time.end=0.02", "output.every=100", "grains.radius=1e-3"])
    run_case(case, tmp_path / "out", MPI.COMM_SELF)
    m = read_csv(tmp_path / "out" / "metrics.csv")
    assert len(m["t"]) == 3 and m["t"][-1] == pytest.approx(0.02)
    assert m["kinetic_energy"][0] == 0.0 and m["kinetic_energy"][-1] > 0  # released
    assert m["max_overlap"].max() < 1e-2 * 1e-3 / 1.2
    L0 = 0.012
    assert m["runout"][0] == pytest.approx(0.0, abs=1e-3 / L0 * 1.3)  # front at the gate
    assert m["height"][0] > 1.5  # a tall column
    root = ET.parse(tmp_path / "out" / "grains_00002.vtp").getroot()
    assert root.find("PolyData/Piece").get("NumberOfPoints") == "60"
    pvd = ET.parse(tmp_path / "out" / "grains.pvd").getroot()
    assert len(pvd.findall("Collection/DataSet")) == 3
    assert (tmp_path / "out" / "snapshot_000200.png").stat().st_size > 1000
    final = np.load(tmp_path / "out" / "grains_final.npz")
    assert final["y"].shape == (60, 2)


def test_a_key_that_left_the_grains_section_names_its_new_place():
    """The contact solver, the packing, the closure and rest detection have sections of
    their own; a case that still puts their keys under [grains] is told where each went."""
    from pfemdem_fenicsx.case import CaseError, load_case

    with pytest.raises(CaseError) as e:
        load_case(
            Path(__file__).resolve().parents[1] / "cases" / "demo.toml",
            [
                "grains.friction=0.3",
                "grains.settle=false",
                "grains.drag=explicit",
                "grains.rest_speed=0.1",
            ],
        )
    text = str(e.value)
    for old, new in (("friction", "contacts.friction"), ("settle", "packing.settle"),
                     ("drag", "coupling.scheme"), ("rest_speed", "rest.speed")):  # fmt: skip
        assert f"grains.{old}: this key is now {new}" in text
    assert "4 problem(s)" in text


def test_grains_case_problems_are_all_reported():
    from pfemdem_fenicsx.case import CaseError, case_from_dict

    bad = {
        "case": {"name": "bad"},
        "time": {"end": 1.0},
        "grains": {
            "region": [[0, 0], [0, 1], [1, 1], [1, 0]],  # clockwise
            "radius": 1e-3,
            "density": 2500.0,
            "count": 10,
            "mass": 1.0,
        },
        "contacts": {"method": "sor"},
    }
    with pytest.raises(CaseError) as e:
        case_from_dict(bad)
    text = str(e.value)
    assert "contacts.method" in text
    bad["contacts"]["method"] = "jacobi"
    with pytest.raises(CaseError) as e:
        case_from_dict(bad)
    text = str(e.value)
    for part in ("counter-clockwise", "exactly one of grains.count", "[[walls]]", "time.dt"):
        assert part in text


def test_warm_start_survives_a_wall_removal_and_a_step_change():
    """A resting stack keeps its contact impulses when a wall listed before the floor is
    removed (wall contacts are keyed by a segment number that does not shift) and when the
    step changes (impulses are rescaled by the new step): one sweep per step then holds it
    at rest, as it does before either event."""
    y = np.column_stack([np.zeros(5), R + 2 * R * np.arange(5)])
    walls = WallSet(
        [
            Wall("gate", [[0.5, 1.0], [0.5, 0.0]], remove=0.15),  # far away, then gone
            Wall("floor", [[1.0, 0.0], [-1.0, 0.0]]),
        ]
    )
    g = Grains.discs(y, R, 2500.0)
    for k in range(100):  # to rest, converged
        walls.move_to(k * 1e-3)
        step(g, 1e-3, [0.0, -G], walls, ContactLaw(tol=1e-12 * 1e-3))
    one = ContactLaw(tol=1e-12 * 1e-3, max_iter=1)  # from here on: the warm start alone
    for k in range(100, 200):
        walls.move_to(k * 1e-3)  # the gate goes at t = 0.15 s
        step(g, 1e-3, [0.0, -G], walls, one)
    assert walls.n_segments == 1
    assert g.max_speed() < 1e-2 * G * 1e-3  # 1% of what one step of gravity adds
    for _ in range(10):
        step(g, 1e-4, [0.0, -G], walls, one)  # a finer step
    assert g.max_speed() < 0.5 * G * 1e-4  # unscaled impulses would kick it at ~9 g dt


def test_settling_stops_on_the_test_it_states_and_says_so_when_it_fails():
    """Settling ends at the first window whose speed (rms displacement / window) is below the
    rest speed and no higher than the window before's; when it gives up, its message names
    the lowest window speed, which is the lowest the progress reports saw (a
    message said 0.0167 m/s was not below 0.02)."""
    import itertools
    import re

    from pfemdem_fenicsx.dem.settle import SettlingError

    def column():
        g = fill_polygon(BOX, 1e-3, 2500.0, ratio=1.2, count=80, seed=2, packing="lattice")
        return g, box_walls()

    law = ContactLaw(mu=0.5, mu_wall=0.5, tol=1e-3 * 1e-3)
    seen = []
    g, walls = column()
    t, n = settle(g, walls, [0.0, -G], law, 5e-4, 0.005, 5.0, hold=0.02, progress=seen.append)
    windows = [s.window_speed for s in seen if s.steps % 40 == 0]
    assert windows[-1] < 0.005 and windows[-1] <= windows[-2]
    assert not any(b < 0.005 and b <= a for a, b in itertools.pairwise(windows[:-1]))
    assert n == seen[-1].steps and t == pytest.approx(0.02 * len(windows))
    assert np.abs(g.v).max() == 0.0
    # the lattice falls for longer than 0.03 s: give up then
    seen = []
    g, walls = column()
    with pytest.raises(SettlingError) as e:
        settle(g, walls, [0.0, -G], law, 5e-4, 0.005, 0.03, hold=0.01, progress=seen.append)
    lowest = float(re.search(r"the lowest was ([0-9.e+-]+) m/s", str(e.value)).group(1))
    assert lowest == pytest.approx(min(s.lowest_window_speed for s in seen), rel=1e-2)
    windows = [s.window_speed for s in seen if s.steps % 20 == 0]
    assert not any(b < 0.005 and b <= a for a, b in itertools.pairwise(windows))


def test_settling_that_slides_the_grains_away_stops_before_the_run(tmp_path):
    """A slab of grains on a slope steeper than their friction angle slides down while it
    settles (and rolls on along the floor, never at rest): the run stops before t = 0 naming
    packing.settle and packing.settle_statics (a slab that is to start on the slope needs
    one of them), and with packing.settle = false it starts where it is."""
    from mpi4py import MPI

    from pfemdem_fenicsx.case import case_from_dict
    from pfemdem_fenicsx.errors import SimulationError
    from pfemdem_fenicsx.run.loop import run_case

    data = {
        "case": {"name": "slab_on_a_slope"},
        "time": {"end": 0.002, "dt": 1e-3},
        "grains": {
            "region": [[0.0, 0.5], [0.2, 0.4], [0.2, 0.45], [0.0, 0.55]],
            "radius": 4e-3,
            "density": 2500.0,
            "count": 8,
        },
        "packing": {"direction": [-0.447, -0.894]},  # packed towards the slope
        "contacts": {"friction": 0.1, "wall_friction": 0.1},  # tan(26.6 degrees) = 0.5
        "walls": [{"name": "slope", "points": [[-0.2, 0.6], [1.0, 0.0], [3.0, 0.0]]}],
        "output": {"vtk": False, "png": False, "progress_every": 0},
    }
    with pytest.raises(SimulationError, match=r"packing\.settle = false") as e:
        run_case(case_from_dict(data), tmp_path / "settled", MPI.COMM_SELF)
    assert "did not come to rest" in str(e.value)
    data["packing"]["settle"] = False
    summary = run_case(case_from_dict(data), tmp_path / "kept", MPI.COMM_SELF)
    assert summary.steps == 2


def test_settling_that_moves_the_grains_off_their_region_is_refused():
    """The check after settling: the grains' centroid moved by more than a fifth of the
    region's size, or a quarter of them left the region by more than ``margin``, is a
    problem that says how far; grains that roll a radius off a loose layer's edge are not;
    the few millimetres a column sinks while it packs are not (the shipped cases that settle
    move theirs by 4e-5 m to 3.6 mm)."""
    from pfemdem_fenicsx.run.build import kept_scene_problem

    region = np.array([[0.0, 0.0], [0.1, 0.0], [0.1, 0.2], [0.0, 0.2]])
    y0 = np.stack(np.meshgrid(np.linspace(0.01, 0.09, 5), np.linspace(0.01, 0.19, 10)),
                  axis=-1).reshape(-1, 2)  # fmt: skip
    assert kept_scene_problem(y0, y0 - np.array([0.0, 0.004]), region) is None
    # two columns of five (40%) 5 cm to the right: 2 to 4 cm out of the region
    spread = y0 + np.where(y0[:, :1] > 0.06, 0.05, 0.0) * np.array([1.0, 0.0])
    assert kept_scene_problem(y0, spread, region, margin=0.05) is None
    assert "40% of them out" in kept_scene_problem(y0, spread, region, margin=0.01)
    slid = kept_scene_problem(y0, y0 + np.array([0.5, -0.1]), region)
    assert slid is not None and "100% of them out of grains.region" in slid
    assert "of the region's size" in slid
