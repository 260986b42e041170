"""Size field and mesh adaptation: insertion interpolates exactly, removal keeps the outline."""

import numpy as np
import pytest

from pfemdem_fenicsx.pfem import alpha_shape
from pfemdem_fenicsx.pfem.alpha_shape import n_regions
from pfemdem_fenicsx.pfem.remesh import (
    FluidMemory,
    RemeshSettings,
    adapt,
    inside_mesh,
    restore_area,
    size_field,
    triangulate,
)
from pfemdem_fenicsx.pfem.walls import Wall, WallSet
from pfemdem_fenicsx.tags import Boundary as B

TANK = WallSet([Wall("tank", [[0.0, 1.0], [0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])])


def test_size_field():
    s = RemeshSettings(h_min=0.01, h_max=0.05, growth=0.5)
    x = np.array([[0.0, 0.0], [0.0, 0.02], [0.0, 1.0]])
    h = size_field(x, np.array([[0.0, 0.0]]), s)
    assert h == pytest.approx([0.01, 0.02, 0.05])
    # the bounded search agrees with the formula on both sides of the reach (0.08 m)
    rng = np.random.default_rng(0)
    x, surf = rng.random((500, 2)) * 0.3, rng.random((7, 2)) * 0.3
    d = np.linalg.norm(x[:, None] - surf[None], axis=2).min(axis=1)
    assert (d < 0.08).any() and (d > 0.08).any()
    assert size_field(x, surf, s) == pytest.approx(np.minimum(0.05, 0.01 + 0.5 * d), rel=1e-12)
    uniform = RemeshSettings(h_min=0.02, h_max=0.02)
    assert (size_field(x, surf, uniform) == 0.02).all()
    with pytest.raises(ValueError, match="insert_ratio"):
        RemeshSettings(h_min=0.01, h_max=0.05, insert_ratio=1.3, alpha=1.2)


def square_cloud(n):
    g = np.linspace(0.0, 0.5, n + 1)
    x, y = np.meshgrid(g, g)
    return np.column_stack([x.ravel(), y.ravel()])


def test_insertion_is_linear_interpolation_and_keeps_area():
    x = square_cloud(5)  # spacing 0.1
    s = RemeshSettings(h_min=0.05, h_max=0.05)
    h = np.full(len(x), 0.05)
    tri = triangulate(x, np.full(len(x), 0.1), TANK, s)  # meshed at its own spacing
    f = {"u": np.column_stack([2 * x[:, 0] - x[:, 1], x[:, 1]]), "p": 3 + x[:, 0]}
    x2, f2, src, inserted, removed = adapt(x, f, tri, h, s)
    assert inserted > 0 and removed == 0  # every element is too big for h = 0.05
    new = src < 0
    assert np.allclose(f2["u"][new], np.column_stack([2 * x2[new, 0] - x2[new, 1], x2[new, 1]]))
    assert np.allclose(f2["p"][new], 3 + x2[new, 0])
    tri2 = triangulate(x2, np.full(len(x2), 0.1), TANK, s)
    assert alpha_shape.signed_areas(x2, tri2.cells).sum() == pytest.approx(0.25, rel=1e-12)


def test_removal_spares_the_outline():
    x = square_cloud(5)
    rng = np.random.default_rng(0)
    crowd = np.array([0.25, 0.25]) + rng.uniform(-0.01, 0.01, size=(4, 2))  # 4 near the centre
    x = np.vstack([x, crowd])
    s = RemeshSettings(h_min=0.1, h_max=0.1)
    h = np.full(len(x), 0.1)
    tri = triangulate(x, h, TANK, s)
    outline = np.unique(tri.edges)
    x2, total = x, 0
    for _ in range(3):  # one pass removes one end of each short edge; repeat as steps would
        t2 = triangulate(x2, np.full(len(x2), 0.1), TANK, s)
        x2, _, _, inserted, removed = adapt(x2, {"p": np.zeros(len(x2))}, t2, h[: len(x2)], s)
        assert inserted == 0
        total += removed
    assert total == 3  # the cluster of four crowded nodes becomes a single node

    assert set(map(tuple, x[outline])) <= set(map(tuple, x2))  # boundary nodes all kept
    tri2 = triangulate(x2, np.full(len(x2), 0.1), TANK, s)
    assert alpha_shape.signed_areas(x2, tri2.cells).sum() == pytest.approx(0.25, rel=1e-12)
    assert (tri2.colours[np.isclose(x2[tri2.edges][:, :, 1], 0.0).all(axis=1)] == B.WALL).all()


def test_elements_through_a_wall_are_removed():
    """Particles on both sides of a thin wall: Delaunay connects them, the mesh must not."""
    from pfemdem_fenicsx.pfem.remesh import through_walls

    g = np.linspace(-0.05, 0.05, 11)
    x, y = np.meshgrid(g, np.linspace(0.0, 0.05, 6))
    x = np.column_stack([x.ravel(), y.ravel()]) + np.array([0.005, 0.0])  # columns off x = 0
    # a thin vertical plate at x = 0 from the floor up, as a closed polyline (fluid outside)
    plate = WallSet(
        [
            Wall(
                "plate",
                [[-0.06, 0.0], [-1e-4, 0.0], [-1e-4, 0.1], [1e-4, 0.1], [1e-4, 0.0], [0.06, 0.0]],
            )
        ]
    )
    s = RemeshSettings(h_min=0.01, h_max=0.01)
    cells = alpha_shape.orient(x, alpha_shape.delaunay(x))
    cells = cells[alpha_shape.alpha_filter(x, cells, np.full(len(x), 0.01), 1.2)]
    bad = through_walls(x, cells, np.full(len(x), 0.01), plate)
    spans = (x[cells][:, :, 0].min(axis=1) < 0) & (x[cells][:, :, 0].max(axis=1) > 0)
    assert np.array_equal(bad, spans) and spans.sum() > 0
    tri = triangulate(x, np.full(len(x), 0.01), plate, s)
    assert not (
        (x[tri.cells][:, :, 0].min(axis=1) < 0) & (x[tri.cells][:, :, 0].max(axis=1) > 0)
    ).any()


def lattice(nx, ny, h, y0=0.0):
    """Points of a triangular lattice with spacing h, ny rows from height y0."""
    ix, iy = np.meshgrid(np.arange(nx), np.arange(ny))
    return np.column_stack(
        [((ix + 0.5 * (iy % 2)) * h).ravel(), (y0 + iy * h * np.sqrt(3) / 2).ravel()]
    )


def test_stricter_alpha_keeps_an_air_pocket_open():
    """A pocket of air (radius 1.3 h) inside water bounded by free-surface particles: eq (19)
    with alpha = 1.2 fills it with triangles whose circumradii are about h, which is area
    the fluid never had; with ``alpha_surface = 1.0`` for elements whose nodes all lie on the
    free surface the pocket stays open, and a lattice of such nodes keeps its own elements
    (R = h / sqrt 3)."""
    h = 0.01
    x = lattice(31, 27, h)
    centre = x.mean(axis=0)
    x = x[np.linalg.norm(x - centre, axis=1) > 1.3 * h]
    sizes = np.full(len(x), h)  # h = h_min everywhere: every node counts as on the surface
    walls = WallSet([])
    full = triangulate(x, sizes, walls, RemeshSettings(h_min=h, h_max=h, alpha=1.2))
    strict = triangulate(
        x, sizes, walls, RemeshSettings(h_min=h, h_max=h, alpha=1.2, alpha_surface=1.0)
    )
    a_full = alpha_shape.signed_areas(x, full.cells).sum()
    a_strict = alpha_shape.signed_areas(x, strict.cells).sum()
    assert a_full - a_strict > 0.5 * np.pi * (1.3 * h) ** 2  # the pocket, open again

    # around the pocket (3h to 8h from it, inside the lattice) the same elements: no lattice
    # triangle is lost (on the lattice's ragged outer edges a few notch-filling elements with
    # R of about h do go)
    def ring(cells):
        d = np.linalg.norm(x[cells].mean(axis=1) - centre, axis=1)
        return np.count_nonzero((d > 3 * h) & (d < 8 * h))

    assert ring(strict.cells) == ring(full.cells) > 200


def test_inside_mesh_matches_a_brute_force_search():
    """Points sampled in every triangle of a graded, partly inverted mesh are all found, and
    points off the mesh are not."""
    rng = np.random.default_rng(3)
    x = lattice(20, 20, 0.01)
    x += rng.normal(scale=0.002, size=x.shape)  # some triangles invert
    cells = alpha_shape.delaunay(lattice(20, 20, 0.01))
    w = rng.dirichlet([1, 1, 1], size=len(cells))
    q = np.einsum("mk,mkd->md", w, x[cells])
    assert inside_mesh(q, x, cells).all()
    far = np.array([[-0.05, 0.05], [0.5, 0.5], [0.1, -0.03]])
    assert not inside_mesh(far, x, cells).any()


def two_slabs(h, gap):
    """Two slabs of water (lattices 6 rows deep) facing each other across an air gap."""
    lower = lattice(21, 6, h)
    top = lower[:, 1].max()
    upper = lattice(21, 6, h, y0=top + gap)
    x = np.concatenate([lower, upper])
    return x, len(lower)


def test_closing_gap_is_not_filled_without_fill_air():
    """Two surfaces that have stood for many steps come within alpha h of each other (a
    plunging tongue over a film): eq (19) alone bridges the gap with elements of air, about
    the gap's area; with ``fill_air = False`` the two bodies stay apart and no area appears,
    unless the gap was fluid the step before; once the slabs overlap by a row, they are one
    body again."""
    h, gap = 0.01, 0.012
    x, n_lower = two_slabs(h, gap)
    # the last step's mesh: each slab on its own (the gap is air)
    prev = np.concatenate(
        [alpha_shape.delaunay(x[:n_lower]), n_lower + alpha_shape.delaunay(x[n_lower:])]
    )
    prev_area = np.abs(alpha_shape.signed_areas(x, prev)).sum()
    sizes = np.full(len(x), h)
    walls = WallSet([])
    on = RemeshSettings(h_min=h, h_max=h, alpha=1.2)
    off = RemeshSettings(h_min=h, h_max=h, alpha=1.2, fill_air=False)
    filled = triangulate(x, sizes, walls, on, (x, prev))
    kept = triangulate(x, sizes, walls, off, (x, prev))
    area = {k: alpha_shape.signed_areas(x, t.cells).sum() for k, t in
            (("filled", filled), ("kept", kept))}  # fmt: skip
    width = x[:, 0].max() - x[:, 0].min()
    assert area["filled"] - prev_area > 0.5 * gap * width  # eq (19) fills the gap
    assert area["kept"] == pytest.approx(prev_area, rel=1e-12)  # no element in the gap
    assert n_regions_of(kept.cells) == 2 and n_regions_of(filled.cells) == 1
    # fluid the step before (the gap a notch the alpha shape has just cut): it closes again
    again = triangulate(x, sizes, walls, off, (x, np.concatenate([prev, filled.cells])))
    assert alpha_shape.signed_areas(x, again.cells).sum() == pytest.approx(area["filled"])
    # the upper slab moved down into the lower one by one row: its bottom row now lies among
    # the lower slab's top particles, inside the last mesh, and the two join
    dy = gap + h * np.sqrt(3) / 2 + 0.25 * h
    x2 = x.copy()
    x2[n_lower:, 1] -= dy
    x2[n_lower:, 0] += 0.25 * h  # not on top of the lower slab's particles
    prev2 = (x2, prev)  # the last mesh, advected with the particles
    met = triangulate(x2, sizes, walls, off, prev2)
    assert n_regions_of(met.cells) == 1


def n_regions_of(cells):
    return n_regions(cells, int(cells.max()) + 1)


def test_fluid_memory_follows_the_particles():
    """Remembered elements move with their particles through a renumbering (adaptation), keep
    a removed particle at its last position, appear once however many steps hold them, and
    are forgotten after ``steps`` steps."""
    rng = np.random.default_rng(5)
    x = lattice(8, 8, 0.1)
    cells = alpha_shape.orient(x, alpha_shape.delaunay(x))
    ids = np.arange(len(x)) + 100
    mem = FluidMemory(steps=2)
    mem.remember(cells, ids, x)
    mem.remember(cells, ids, x)  # the same elements twice: listed once
    pts, c = mem.region(x, ids)
    assert len(c) == len(cells)
    # the cloud moves, is shuffled, loses particle 7 and gains two new ones
    moved = x + rng.normal(scale=0.005, size=x.shape)
    order = rng.permutation([i for i in range(len(x)) if i != 7])
    x2 = np.concatenate([moved[order], [[5.0, 5.0], [6.0, 6.0]]])
    ids2 = np.concatenate([ids[order], [1000, 1001]])
    pts, c = mem.region(x2, ids2)
    area = alpha_shape.signed_areas(pts, c).sum()
    expected = alpha_shape.signed_areas(np.where(np.arange(len(x))[:, None] == 7, x, moved), cells)
    assert area == pytest.approx(expected.sum(), rel=1e-12)
    mem.remember(np.array([[0, 1, 2]]), ids2, x2)
    mem.remember(np.array([[0, 1, 2]]), ids2, x2)  # the first two steps are forgotten
    pts, c = mem.region(x2, ids2)
    assert len(c) == 1


def test_restore_area_offsets_the_free_surface_by_the_deficit():
    """A tank of water (walls on three sides, free surface on top) with a wavy surface: the
    displacement adds the asked area to first order (error ~ offset^2 x curvature), moves
    only free-surface nodes along their normals, keeps the contact points on the walls, and
    is bounded by max_offset."""
    xs = np.linspace(0.0, 1.0, 41)
    ys = np.linspace(0.0, 0.5, 21)
    X, Y = np.meshgrid(xs, ys)
    Y = Y * (1.0 + 0.1 * np.sin(2 * np.pi * X))  # a wavy top
    x = np.column_stack([X.ravel(), Y.ravel()])
    s = RemeshSettings(h_min=0.03, h_max=0.03)
    tri = triangulate(x, np.full(len(x), 0.03), TANK, s)
    area = alpha_shape.signed_areas(x, tri.cells).sum()
    top = tri.free_surface_nodes
    for deficit in (1e-4, -1e-4, 1e-3):
        dx = restore_area(x, tri.edges, tri.colours, deficit, max_offset=1.0)
        gained = alpha_shape.signed_areas(x + dx, tri.cells).sum() - area
        assert gained == pytest.approx(deficit, rel=2e-3)
        moved = np.flatnonzero(np.abs(dx).sum(axis=1) > 0)
        assert set(moved) <= set(top)
        assert not np.any(np.isin([20 * 41, 20 * 41 + 40], moved))  # where the top meets a wall
        assert np.all(dx[moved, 1] * np.sign(deficit) > 0)  # outward (up) for a gain
    dx = restore_area(x, tri.edges, tri.colours, 1.0, max_offset=1e-3)  # far too much
    assert np.linalg.norm(dx, axis=1).max() <= 1e-3 * (1 + 1e-12)
    assert np.all(restore_area(x, tri.edges, tri.colours, 0.0, 1.0) == 0)


def test_rates_of_change_travel_with_the_particles_through_adaptation():
    """du/dt and dp/dt (the solver's initial guess u^n + dt du/dt) are particle fields:
    zero by default, carried by from_fields, and linear along split edges like u and p."""
    from pfemdem_fenicsx.pfem.cloud import adapt_particles
    from pfemdem_fenicsx.pfem.particles import FluidParticles

    x = square_cloud(5)
    parts = FluidParticles(x=x, u=np.zeros_like(x), p=np.zeros(len(x)), h=np.full(len(x), 0.05))
    assert not parts.dudt.any() and parts.dpdt.shape == (len(x),)
    parts.dudt = np.column_stack([x[:, 0], -2 * x[:, 1]])
    parts.dpdt = 1 + x[:, 0] + x[:, 1]
    s = RemeshSettings(h_min=0.05, h_max=0.05)
    tri = triangulate(x, np.full(len(x), 0.1), TANK, s)
    new, inserted, _ = adapt_particles(parts, tri, s, TANK)
    assert inserted > 0
    xn = new.x
    assert np.allclose(new.dudt, np.column_stack([xn[:, 0], -2 * xn[:, 1]]))
    assert np.allclose(new.dpdt, 1 + xn[:, 0] + xn[:, 1])
