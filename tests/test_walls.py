"""Walls as geometry: distances, colouring, crossings put back on the wall (Figure 9)."""

import numpy as np
import pytest

from pfemdem_fenicsx.pfem.remesh import colour_edges
from pfemdem_fenicsx.pfem.walls import (
    Wall,
    WallSet,
    closest_on_segments,
    in_solid,
    project_crossings,
)
from pfemdem_fenicsx.tags import Boundary as B

TANK = [[0.0, 1.0], [0.0, 0.0], [2.0, 0.0], [2.0, 1.0]]  # fluid on the left of each segment


def brute_distances(ws, p):
    """(N, M) distances from every point to every segment, one segment at a time."""
    return np.stack(
        [
            closest_on_segments(
                p, np.repeat(ws.a[[k]], len(p), 0), np.repeat(ws.b[[k]], len(p), 0)
            )[1]
            for k in range(ws.n_segments)
        ],
        axis=1,
    )


def test_nearest_matches_brute_force():
    rng = np.random.default_rng(1)
    ws = WallSet([Wall("tank", TANK), Wall("gate", [[1.0, 0.9], [1.0, 0.3]])])
    p = rng.uniform([-0.5, -0.5], [2.5, 1.5], size=(2000, 2))
    d, _seg, _c = ws.nearest(p, radius=10.0)
    brute = brute_distances(ws, p)
    assert np.allclose(d, brute.min(axis=1), rtol=0, atol=1e-14)
    d_small, _seg_small, _ = ws.nearest(p, radius=0.05)
    within = brute.min(axis=1) <= 0.05
    assert np.array_equal(np.isfinite(d_small), within)


def test_colour_edges():
    ws = WallSet([Wall("tank", TANK), Wall("gate", [[1.0, 1.0], [1.0, 0.2]], velocity=[0, 0.5])])
    x0 = np.array([[0.2, 0.0], [0.0, 0.5], [0.0, 0.1], [1.0, 0.4], [0.5, 0.5], [0.0, 0.8]])
    x1 = np.array([[0.3, 0.0], [0.0, 0.6], [0.1, 0.0], [1.0, 0.5], [0.6, 0.5], [0.3, 0.8]])
    tol = np.full(len(x0), 1e-3)
    c = colour_edges(x0, x1, ws, tol)
    # floor, left wall: wall; across the corner: free; on the moving gate; interior; an edge
    # from the wall into the fluid: free
    assert c.tolist() == [
        B.WALL,
        B.WALL,
        B.FREE_SURFACE,
        B.MOVING_WALL,
        B.FREE_SURFACE,
        B.FREE_SURFACE,
    ]


def test_crossing_particles_are_put_on_the_wall():
    rng = np.random.default_rng(2)
    ws = WallSet([Wall("tank", TANK)])
    x0 = rng.uniform([0.0, 0.0], [2.0, 1.0], size=(5000, 2))
    x1 = x0 + rng.normal(scale=0.2, size=x0.shape)
    x1c, hit, _ = project_crossings(ws, x0, x1)
    inside = (x1c[:, 0] >= -1e-12) & (x1c[:, 0] <= 2 + 1e-12) & (x1c[:, 1] >= -1e-12)
    over_the_top = x1c[:, 1] > 1.0  # the tank is open above y = 1: leaving there is allowed
    assert (inside | over_the_top).all()  # no particle ends inside a wall's solid side
    went_out = (x1[:, 0] < 0) | (x1[:, 0] > 2) | (x1[:, 1] < 0)
    assert went_out[hit].all() and len(hit) > 100
    # a particle that went through the floor keeps its motion along it
    x1c2, hit2, _ = project_crossings(ws, np.array([[0.5, 0.1]]), np.array([[0.8, -0.2]]))
    assert hit2.tolist() == [0] and x1c2[0] == pytest.approx([0.8, 0.0])


def test_moving_wall_translates():
    gate = Wall("gate", [[1.0, 1.0], [1.0, 0.0]], velocity=[0.0, 0.5], start=0.0, stop=1.0)
    ws = WallSet([gate])
    ws.move_to(0.5)
    assert ws.a[0] == pytest.approx([1.0, 1.25]) and ws.b[0] == pytest.approx([1.0, 0.25])
    ws.move_to(3.0)  # stopped at t = 1
    assert ws.b[0] == pytest.approx([1.0, 0.5])
    assert ws.seg_velocity[0] == pytest.approx([0.0, 0.0])


def test_rotating_wall_turns_about_its_centre():
    """A flap hinged at (1, 0) turning at omega: its tip at angle omega t, its material
    velocity omega z x (x - c), its speed largest at the tip; with a translation too the
    pivot moves; carry() takes a point of the wall at t - dt onto the wall at t."""
    om = np.pi / 2  # a quarter turn in 1 s
    flap = Wall("flap", [[1.0, 0.0], [1.0, 2.0]], angular_velocity=om, stop=1.0)
    ws = WallSet([flap])
    assert ws.moving.tolist() == [True]
    ws.move_to(1.0)  # turned counter-clockwise by 90 degrees about (1, 0)
    assert ws.a[0] == pytest.approx([1.0, 0.0]) and ws.b[0] == pytest.approx([-1.0, 0.0])
    ws.move_to(0.5)
    tip = np.array([[1.0 - np.sqrt(2.0), np.sqrt(2.0)]])
    assert ws.b[0] == pytest.approx(tip[0])
    assert ws.velocity(np.array([0]), tip)[0] == pytest.approx(
        om * np.array([-np.sqrt(2), -np.sqrt(2)])
    )
    assert ws.max_speed() == pytest.approx(2.0 * om)
    # translating and turning: the pivot moves with the translation
    both = Wall("b", [[0.0, 0.0], [1.0, 0.0]], velocity=[0.5, 0.0], angular_velocity=1.0)
    wb = WallSet([both])
    dt = 0.01
    wb.move_to(0.3 - dt)
    on_wall = 0.2 * wb.a + 0.8 * wb.b
    wb.move_to(0.3)
    assert wb.seg_centre[0] == pytest.approx([0.15, 0.0])
    carried = wb.carry(np.array([0]), on_wall, dt)
    assert carried[0] == pytest.approx(0.2 * wb.a[0] + 0.8 * wb.b[0], abs=1e-14)
    ws.move_to(2.0)  # stopped: no velocity, the position of t = 1
    assert ws.max_speed() == 0.0 and ws.b[0] == pytest.approx([-1.0, 0.0])
    with pytest.raises(ValueError, match="centre"):
        Wall("c", [[0.0, 0.0], [1.0, 0.0]], angular_velocity=1.0, centre=[0.0, 0.0, 0.0])


def test_walls_moving_into_particles_put_them_back_on_their_face():
    """Figure 9 for moving walls: a piston or a turning flap that overtakes particles at
    rest (their path x0 -> x1 is empty) puts them back on its face, never behind it; the
    same particles are left alone by the walls at rest."""
    dt = 0.01
    piston = Wall("piston", [[0.0, 1.0], [0.0, 0.0]], velocity=[1.0, 0.0])  # fluid at x > 0
    flap = Wall("flap", [[3.0, 1.0], [3.0, 0.0]], angular_velocity=-2.0, centre=[3.0, 0.0])
    ws = WallSet([piston, flap])
    x0 = np.array([[0.005, 0.5], [0.02, 0.5], [3.005, 0.9], [3.005, 0.1]])
    ws.move_to(dt)  # the piston is at x = 0.01, the flap's top has moved by 0.02
    x1, hit, seg = project_crossings(ws, x0, x0.copy(), dt)
    assert seg.tolist() == [0, 1]  # the piston, the flap
    assert hit.tolist() == [0, 2]  # overtaken: next to the piston, near the flap's top
    assert x1[0] == pytest.approx([0.01, 0.5])
    n = np.array([np.cos(-2 * dt), np.sin(-2 * dt)])  # the flap's normal, into the fluid
    assert np.dot(x1[2] - [3.0, 0.0], n) == pytest.approx(0.0, abs=1e-14)
    assert x1[1] == pytest.approx(x0[1]) and x1[3] == pytest.approx(x0[3])
    assert not in_solid(ws, x1, 0.1).any()
    _, hit0, _ = project_crossings(ws, x0, x0.copy())  # walls taken at rest: nothing crossed
    assert len(hit0) == 0


def test_nearest_with_the_search_tree_many_segments():
    """Above 16 segments the k-d tree prefilter is used: same answer as brute force."""
    th = np.linspace(0, np.pi, 101)
    ws = WallSet([Wall("bowl", np.column_stack([np.cos(th), -np.sin(th)])[::-1])])
    assert ws.n_segments == 100
    rng = np.random.default_rng(3)
    p = rng.uniform([-1.2, -1.2], [1.2, 0.2], size=(3000, 2))
    d, _, _ = ws.nearest(p, radius=0.1)
    brute = brute_distances(ws, p).min(axis=1)
    near = brute <= 0.1
    assert np.array_equal(np.isfinite(d), near)
    assert np.allclose(d[near], brute[near], rtol=0, atol=1e-14)


WEDGE = [[-0.1, 0.15], [-0.1, 0.0], [-0.01, 0.0], [0.0, 0.03], [0.01, 0.0], [0.1, 0.0], [0.1, 0.15]]


def test_in_solid_around_a_wedge():
    from pfemdem_fenicsx.pfem.walls import in_solid

    ws = WallSet([Wall("wedge", WEDGE)])
    p = np.array(
        [
            [0.0, 0.02],  # inside the wedge
            [0.0, 0.031],  # just above its tip: fluid
            [-0.005, 0.015],  # exactly on its left face: not solid
            [-0.006, 0.015],  # left of the left face: fluid
            [0.05, -0.001],  # under the floor
            [0.05, 0.001],  # above the floor
        ]
    )
    assert in_solid(ws, p, 0.05).tolist() == [True, False, False, False, True, False]


def test_path_through_a_wall_vertex_is_caught():
    """A particle falling exactly onto the wedge tip must not slip between the two faces."""
    ws = WallSet([Wall("wedge", WEDGE)])
    x0 = np.array([[0.0, 0.031], [-1e-12, 0.0305]])
    x1 = np.array([[0.0, 0.029], [1e-12, 0.0295]])
    x1c, hit, _ = project_crossings(ws, x0, x1)
    from pfemdem_fenicsx.pfem.walls import in_solid

    assert sorted(hit.tolist()) == [0, 1]
    assert not in_solid(ws, x1c, 0.05).any()


def test_nothing_is_solid_beyond_the_free_end_of_a_thin_wall():
    """A gate (one segment, fluid on its left) has a solid side only along its length: below
    its lower end, where the water flows out once it is lifted, nothing is solid, whichever
    side of its line a point is on. A closed polygon has no free end."""
    from pfemdem_fenicsx.pfem.walls import in_solid

    gate = WallSet([Wall("gate", [[0.05, 0.02], [0.05, 0.3]])])  # fluid at x < 0.05
    p = np.array(
        [
            [0.051, 0.1],  # behind the gate, along its length: solid
            [0.049, 0.1],  # in front: fluid
            [0.051, 0.019],  # behind its line but below its end: open
            [0.051, 0.301],  # above its top end: open
        ]
    )
    assert in_solid(gate, p, 0.05).tolist() == [True, False, False, False]
    square = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.0, 0.0]]  # fluid inside
    box = WallSet([Wall("box", square)])
    assert in_solid(box, np.array([[-0.01, 0.5], [0.5, -0.01], [0.5, 0.5]]), 0.05).tolist() == [
        True,
        True,
        False,
    ]


def test_the_wall_velocity_at_a_corner_satisfies_both_walls():
    """w at a point: (v.n) n on one wall; at a piston's foot on the floor, the velocity that
    meets both normal conditions (the piston's -0.02 m/s across it, nothing across the
    floor): (-0.02, 0); at a lifted gate's foot (it slides along itself) and on fixed walls,
    zero."""
    from pfemdem_fenicsx.pfem.walls import wall_velocity

    floor = Wall("floor", np.array([[0.0, 0.0], [0.3, 0.0]]))
    piston = Wall("piston", np.array([[0.2, 0.0], [0.2, 0.2]]), velocity=np.array([-0.02, 0.0]))
    gate = Wall("gate", np.array([[0.1, 0.2], [0.1, 0.0]]), velocity=np.array([0.0, 1.0]))
    pts = np.array([[0.2, 0.0], [0.2, 0.1], [0.1, 0.0], [0.05, 0.0], [0.1, 0.05]])
    w = wall_velocity(pts, WallSet([floor, piston, gate]), 1e-9)
    assert w[0] == pytest.approx([-0.02, 0.0], abs=1e-15)  # the piston's foot
    assert w[1] == pytest.approx([-0.02, 0.0], abs=1e-15)  # its face: (v.n) n
    assert np.abs(w[2:]).max() < 1e-15  # the gate's foot, the floor, the gate's face
