"""The compiled contact solver, the Verlet neighbour list and the ballistic deposit against
their references: the numpy Gauss-Seidel, a fresh k-d tree search and the deposit's own
geometric invariants."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from pfemdem_fenicsx import kernels
from pfemdem_fenicsx.dem.contacts import colour_contacts, detect, max_overlap
from pfemdem_fenicsx.dem.grains import fill_polygon, polydisperse_radii
from pfemdem_fenicsx.dem.neighbours import NeighbourList
from pfemdem_fenicsx.dem.packing import ballistic_deposit
from pfemdem_fenicsx.dem.solver import _body_arrays, solve_contacts
from pfemdem_fenicsx.dem.step import ContactLaw, step
from pfemdem_fenicsx.pfem.walls import Wall, WallSet

needs_numba = pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba not installed")
KIND = {False: "numpy", True: "compiled"}
G = 9.81
R = 2.5e-3


def column_walls(width: float, height: float) -> WallSet:
    return WallSet(
        [
            Wall("floor", [[width, 0.0], [0.0, 0.0]]),
            Wall("left", [[0.0, 0.0], [0.0, height]]),
            Wall("right", [[width, height], [width, 0.0]]),
        ]
    )


@pytest.fixture(scope="module")
def loaded_pile():
    """400 grains deposited and stepped for 20 ms (loaded contacts), then the free
    velocities and the contacts of one more step."""
    g = fill_polygon([[0, 0], [0.08, 0], [0.08, 0.2], [0, 0.2]], R, 2500.0, 1.2, count=400)
    walls = column_walls(0.08, 0.3)
    law = ContactLaw(mu=0.9, mu_wall=0.9, tol=1e-3 * R)
    dt = 5e-4
    with kernels.using("numpy"):
        for _ in range(40):
            step(g, dt, [0.0, -G], walls, law)
        g.v += dt * np.array([0.0, -G])
        c = detect(g, walls, 2 * g.max_speed() * dt + 1e-3 * R, 0.9, 0.9)
    return g, c, dt


@needs_numba
def test_compiled_gauss_seidel_computes_the_numpy_iterates(loaded_pile, record_property):
    """Swept in the numpy solver's colour order, the compiled loop gives the same impulses
    and velocities after every number of sweeps (round-off: the sums are taken in another
    order)."""
    g, c, dt = loaded_pile
    _, _, a, b, _, _ = _body_arrays(g, c)
    order = np.concatenate(colour_contacts(a, np.where(c.j < 0, -1, b), keep=c.colour))
    worst = 0.0
    for sweeps in (1, 7, 40):
        out = []
        for kind, o in (("numpy", None), ("compiled", order)):
            gg, cc = copy.deepcopy(g), copy.deepcopy(c)
            with kernels.using(kind):
                info = solve_contacts(gg, cc, dt, 1e-30, max_iter=sweeps, order=o)
            assert info.iterations == sweeps
            out.append((gg, cc, info))
        (g1, c1, i1), (g2, c2, i2) = out
        err = max(
            np.abs(g1.v - g2.v).max() / np.abs(g1.v).max(),
            np.abs(g1.w - g2.w).max() / np.abs(g1.w).max(),
            np.abs(c1.p_n - c2.p_n).max() / c1.p_n.max(),
            np.abs(c1.p_t - c2.p_t).max() / c1.p_n.max(),
        )
        worst = max(worst, err)
        assert i2.residual == pytest.approx(i1.residual, rel=1e-9)
    record_property("measured", f"largest relative difference {worst:.1e}")
    # measured 1e-15 to 1e-14: the same arithmetic in another summation order
    assert worst < 1e-11


@needs_numba
@pytest.mark.parametrize("queue", [False, True])
def test_compiled_solver_meets_the_contact_laws(loaded_pile, queue):
    """In its own order (top down) the compiled solver converges to a solution of the
    contact problem: no approach beyond the gap, impulses in the Coulomb cone, complementarity.
    (At mu = 0.3: with mu = 0.9 and a tight tolerance the frictional Gauss-Seidel often does
    not converge, benchmarks/contact_solvers.py; at 0.3 this pile converges to 1e-8 m/s.)"""
    g, c, dt = loaded_pile
    gg, cc = copy.deepcopy(g), copy.deepcopy(c)
    cc.mu[:] = 0.3
    tol = 1e-8
    with kernels.using("compiled"):
        info = solve_contacts(gg, cc, dt, tol, max_iter=300_000, criterion="change")
    assert info.converged, info.residual
    V, _, a, b, ra, rb = _body_arrays(gg, cc)
    t = np.column_stack([-cc.n[:, 1], cc.n[:, 0]])
    dv = V[b, :2] - V[a, :2]
    un = np.einsum("kd,kd->k", dv, cc.n)
    ut = np.einsum("kd,kd->k", dv, t) - rb * V[b, 2] - ra * V[a, 2]
    target = -cc.gap / dt
    scale = np.abs(target).max() + g.max_speed()
    assert (cc.p_n >= 0).all()
    assert (np.abs(cc.p_t) <= cc.mu * cc.p_n * (1 + 1e-12) + 1e-300).all()
    assert (un - target).min() > -1e-6 * scale  # Signorini
    loaded = cc.p_n > 1e-6 * cc.p_n.max()
    assert np.abs(un - target)[loaded].max() < 1e-6 * scale  # complementarity
    sliding = loaded & (np.abs(cc.p_t) < cc.mu * cc.p_n * (1 - 1e-6))
    assert np.abs(ut[sliding]).max() < 1e-6 * scale  # sticking where inside the cone


def test_verlet_list_finds_every_contact_a_fresh_search_finds():
    """Over 200 steps of a collapsing column the reused neighbour list gives the same
    contacts as a fresh k-d tree each step, while rebuilding far less often than every step."""
    g = fill_polygon([[0, 0], [0.05, 0], [0.05, 0.15], [0, 0.15]], R, 2500.0, 1.2, count=150)
    walls = WallSet([Wall("floor", [[0.4, 0.0], [-0.01, 0.0]]), Wall("back", [[0, 0], [0, 0.2]])])
    law = ContactLaw(mu=0.5, mu_wall=0.5, tol=1e-3 * R)
    nl = NeighbourList(0.5 * float(g.r.min()))
    dt = 2e-4
    with kernels.using("numpy"):
        for _ in range(200):
            margin = 2 * g.max_speed() * dt + 1e-3 * float(g.r.min())
            fresh = detect(g, walls, margin, 0.5, 0.5)
            listed = detect(g, walls, margin, 0.5, 0.5, nl)
            np.testing.assert_array_equal(np.sort(fresh.key), np.sort(listed.key))
            step(g, dt, [0.0, -G], walls, law)
    assert 1 <= nl.builds < nl.uses / 4


def test_verlet_list_refuses_a_margin_beyond_its_skin():
    nl = NeighbourList(1e-4)
    with pytest.raises(ValueError, match="exceeds the Verlet skin"):
        nl.pairs_for(np.zeros((2, 2)), np.ones(2), 2e-4)


@pytest.mark.parametrize("compiled", [False, True])
def test_ballistic_deposit_packs_without_overlap_inside_the_region(compiled):
    """Every disc rests inside the box without overlap, the discs against the walls touch
    them (no gap: the edges are segments in the deposit), the packing is as dense as
    settled discs (area fraction 0.76-0.86 below the ragged top), and the compiled kernel
    places them where the Python one does."""
    if compiled and not kernels.HAVE_NUMBA:
        pytest.skip("numba not installed")
    r = polydisperse_radii(600, R, 1.2, np.random.default_rng(3))
    W, H = 0.1, 0.2
    with kernels.using(KIND[compiled]):
        y = ballistic_deposit([[0, 0], [W, 0], [W, H], [0, H]], r, seed=3)
    # round-off of the contact geometry: the discs on the walls measured -2.6e-18 m outside
    # (1e-15 R); the former lined edges kept them 0.01 r_min inside, which this excludes
    eps = 1e-12 * R
    assert ((y[:, 0] - r) >= -eps).all() and ((y[:, 0] + r) <= W + eps).all()
    assert ((y[:, 1] - r) >= -eps).all() and ((y[:, 1] + r) <= H + eps).all()
    # the bottom row stands on the floor, and discs lean on both side walls
    assert np.count_nonzero(np.abs(y[:, 1] - r) < eps) >= 0.3 * W / (2 * R)
    assert np.count_nonzero(np.abs(y[:, 0] - r) < eps) >= 5
    assert np.count_nonzero(np.abs(W - y[:, 0] - r) < eps) >= 5
    from pfemdem_fenicsx.dem.grains import Grains

    g = Grains.discs(y, r, 2500.0)
    assert max_overlap(g) < 1e-12 * R
    top = float(np.quantile(y[:, 1] + r, 0.9))
    below = y[:, 1] < 0.8 * top
    phi = float((np.pi * r[below] ** 2).sum() / (0.8 * top * W))
    assert 0.76 < phi < 0.86, phi
    if compiled:
        with kernels.using("numpy"):
            ref = ballistic_deposit([[0, 0], [W, 0], [W, H], [0, H]], r, seed=3)
        np.testing.assert_array_equal(y, ref)


def test_ballistic_deposit_says_when_the_region_is_full():
    r = np.full(500, R)
    with pytest.raises(ValueError, match="the region holds"):
        ballistic_deposit([[0, 0], [0.05, 0], [0.05, 0.05], [0, 0.05]], r)


@pytest.mark.parametrize("compiled", [False, True])
def test_warm_start_by_verlet_index_matches_the_one_by_key(compiled):
    """Within one Verlet list the warm start matches pairs by their index in it; it must
    give every contact the impulse the search by key gives (walls included)."""
    if compiled and not kernels.HAVE_NUMBA:
        pytest.skip("numba not installed")
    from pfemdem_fenicsx.dem.contacts import warm_start

    g = fill_polygon([[0, 0], [0.05, 0], [0.05, 0.15], [0, 0.15]], R, 2500.0, 1.2, count=150)
    walls = WallSet([Wall("floor", [[0.4, 0.0], [-0.01, 0.0]]), Wall("back", [[0, 0], [0, 0.2]])])
    law = ContactLaw(mu=0.5, mu_wall=0.5, tol=1e-3 * R)
    nl = NeighbourList(0.5 * float(g.r.min()))
    dt, matched, prev = 2e-4, 0, None
    for _ in range(100):
        margin = 2 * g.max_speed() * dt + 1e-3 * float(g.r.min())
        with kernels.using(KIND[compiled]):
            c = detect(g, walls, margin, 0.5, 0.5, nl)
        c.dt = dt
        ref = copy.deepcopy(c)
        ref.listing = None  # forces the search by key
        warm_start(c, prev)
        warm_start(ref, prev)
        np.testing.assert_array_equal(c.p_n, ref.p_n)
        np.testing.assert_array_equal(c.p_t, ref.p_t)
        matched += int(np.count_nonzero(c.p_n))
        with kernels.using("numpy"):
            solve_contacts(g, c, dt, law.tol / dt, criterion="normal")
        g.y += dt * g.v
        g.v += dt * np.array([0.0, -G])
        prev = c
    assert matched > 1000  # the comparison saw warm-started contacts


@needs_numba
def test_queued_gauss_seidel_reaches_the_sweeps_answer(loaded_pile, record_property):
    """Without friction the contact problem has one solution in velocities: the queue and
    the full sweeps reach it to their tolerance, and the queue needs no more updates."""
    g, c, dt = loaded_pile
    out = []
    for queue in (False, True):
        gg, cc = copy.deepcopy(g), copy.deepcopy(c)
        cc.mu[:] = 0.0
        with kernels.using("compiled"):
            info = solve_contacts(gg, cc, dt, 1e-9, max_iter=100_000, criterion="change",
                                  queue=queue)  # fmt: skip
        assert info.converged
        out.append((gg.v.copy(), info.iterations))
    (v1, it1), (v2, it2) = out
    scale = np.abs(v1).max()
    record_property("measured", f"|dv| {np.abs(v1 - v2).max() / scale:.1e} of the largest speed; "
                    f"sweeps {it1}, queue updates per contact {it2}")  # fmt: skip
    # measured: 8.5e-8 of the largest speed (106 queue updates per contact against 219
    # sweeps), where the stopping tolerance is 1e-9 m/s per update; bound two orders above
    assert np.abs(v1 - v2).max() < 1e-5 * scale
    assert it2 <= it1


@pytest.mark.parametrize("compiled", [False, True])
def test_level_deposit_keeps_its_top_level(compiled, record_property):
    """Dropped over the deposit's lowest part, the discs fill the box with a level top: no
    overlap, everything inside, the area fraction up to the highest disc above 0.77 (the
    random drop: below 0.72, its top ragged), and the compiled kernel places them where the
    Python one does."""
    if compiled and not kernels.HAVE_NUMBA:
        pytest.skip("numba not installed")
    from pfemdem_fenicsx.dem.grains import Grains

    r = polydisperse_radii(600, R, 1.2, np.random.default_rng(3))
    W, H = 0.1, 0.2
    box = [[0, 0], [W, 0], [W, H], [0, H]]
    out = {}
    for level in (False, True):
        with kernels.using(KIND[compiled]):
            y = ballistic_deposit(box, r, seed=3, level=level)
        eps = 1e-12 * R  # discs touch the walls, to round-off (measured 1e-15 R outside)
        assert ((y[:, 0] - r) >= -eps).all() and ((y[:, 0] + r) <= W + eps).all()
        assert ((y[:, 1] - r) >= -eps).all()
        assert max_overlap(Grains.discs(y, r, 2500.0)) < 1e-12 * R
        out[level] = float((np.pi * r**2).sum() / (W * (y[:, 1] + r).max()))
    record_property("measured", f"area fraction to the top: random {out[False]:.3f}, level "
                    f"{out[True]:.3f}")  # fmt: skip
    assert out[True] > 0.77 and out[False] < 0.72
    if compiled:
        with kernels.using("numpy"):
            ref = ballistic_deposit(box, r, seed=3, level=True)
        with kernels.using("compiled"):
            np.testing.assert_array_equal(ballistic_deposit(box, r, seed=3, level=True), ref)


def test_apgd_reaches_the_gauss_seidel_answer_without_friction(loaded_pile, record_property):
    """Without friction the contact problem has one solution in velocities, and APGD's
    convex relaxation is the problem itself: APGD and the Gauss-Seidel sweeps (both numpy)
    reach it on the loaded pile to their tolerance. Measured 2.2e-7 of the largest speed at
    1e-9 m/s; bound 1e-5, as for the queue above."""
    g, c, dt = loaded_pile
    out = {}
    with kernels.using("numpy"):
        for method in ("gauss-seidel", "apgd"):
            gg, cc = copy.deepcopy(g), copy.deepcopy(c)
            cc.mu[:] = 0.0
            info = solve_contacts(gg, cc, dt, 1e-9, max_iter=200_000, method=method,
                                  criterion="change")  # fmt: skip
            assert info.converged, method
            out[method] = gg.v.copy()
    scale = np.abs(out["gauss-seidel"]).max()
    dv = np.abs(out["apgd"] - out["gauss-seidel"]).max() / scale
    record_property("measured", f"|dv| {dv:.1e} of the largest speed")
    assert dv < 1e-5
