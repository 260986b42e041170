"""The static contact forces of a packing (``statics``): analytic cases, and a deposit that the
contact solver then keeps at rest."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pfemdem_fenicsx.dem.contacts import max_overlap
from pfemdem_fenicsx.dem.grains import Grains, fill_polygon
from pfemdem_fenicsx.dem.settle import settle, static_contacts
from pfemdem_fenicsx.dem.statics import StaticsError, equilibrium_forces
from pfemdem_fenicsx.dem.step import ContactLaw, step
from pfemdem_fenicsx.pfem.walls import Wall, WallSet

G = 9.81
R = 2.5e-3


def test_a_disc_in_a_frictionless_v_carries_its_weight_on_both_walls():
    """A disc between two frictionless walls at 45 degrees: each wall pushes m g / sqrt(2)
    along its normal (force balance), with no tangential force."""
    n = np.array([[1.0, -1.0], [-1.0, -1.0]]) / math.sqrt(2)  # disc -> wall
    N, T, info = equilibrium_forces(
        np.array([0, 0]), np.array([-1, -1]), n, np.zeros(2), np.array([[0.0, -2.0 * G]]),
        np.zeros(1),
    )  # fmt: skip
    np.testing.assert_allclose(N, 2.0 * G / math.sqrt(2), rtol=1e-9)
    np.testing.assert_allclose(T, 0.0, atol=1e-9)
    assert info.residual < 1e-9


def test_a_linear_programme_that_does_not_finish_in_time_is_an_error():
    """HiGHS stalled for minutes on one deposit (case 1 of the collapse into water, seed 3)
    where the others take seconds: past ``time_limit`` the statics raise, so that the
    settling falls back to the dynamic one, with the reason, instead of hanging."""
    n = np.array([[1.0, -1.0], [-1.0, -1.0]]) / math.sqrt(2)
    with pytest.raises(StaticsError, match="did not finish in 0 s"):
        equilibrium_forces(np.array([0, 0]), np.array([-1, -1]), n, np.zeros(2),
                           np.array([[0.0, -2.0 * G]]), np.zeros(1), time_limit=0.0)  # fmt: skip


def test_a_stack_passes_the_weight_down_and_a_disc_on_a_slope_rolls():
    """Three discs stacked on a floor: the contacts carry 1, 2 and 3 weights. A lone disc on
    a 30-degree slope has no static forces whatever its friction (mu 2 > tan 30): the
    friction's torque about its centre would be unbalanced, so it rolls."""
    up = np.array([0.0, 1.0])
    i, j = np.array([0, 1, 2]), np.array([1, 2, -1])  # 0 above 1 above 2 on the floor
    n = np.array([-up, -up, -up])  # from i (above) to j (below)
    w = np.array([[0.0, -G]] * 3)
    N, T, _ = equilibrium_forces(i, j, n, np.full(3, 0.5), w, np.array([3.0, 2.0, 1.0]))
    np.testing.assert_allclose(N, [G, 2 * G, 3 * G], rtol=1e-9)
    np.testing.assert_allclose(T, 0.0, atol=1e-9)
    a = math.radians(30)
    nw = np.array([[math.sin(a), -math.cos(a)]])  # disc -> slope
    with pytest.raises(StaticsError, match="no contact forces"):
        equilibrium_forces(np.array([0]), np.array([-1]), nw, np.array([2.0]),
                           np.array([[0.0, -G]]), np.zeros(1))  # fmt: skip


def column_walls(width: float, height: float) -> WallSet:
    return WallSet(
        [
            Wall("floor", [[width, 0.0], [0.0, 0.0]]),
            Wall("left", [[0.0, 0.0], [0.0, height]]),
            Wall("right", [[width, height], [width, 0.0]]),
        ]
    )


def test_a_deposit_held_by_its_static_forces_stays_at_rest(record_property):
    """A ballistic deposit of 500 discs (mu 0.9) with the forces of the static solve as its
    warm start: the contact solver (tight tolerance) keeps it at rest for 0.3 s, the floor
    and the walls' friction carry its weight, and ``settle`` with ``statics`` takes no
    steps."""
    W = 0.08
    g = fill_polygon([[0, 0], [W, 0], [W, 0.3], [0, 0.3]], R, 2500.0, 1.2, count=500, seed=1)
    walls = column_walls(W, 0.4)
    law = ContactLaw(mu=0.9, mu_wall=0.9, tol=1e-9 * R, max_iter=3000)
    c, info = static_contacts(g, walls, [0.0, -G], law)
    assert info.residual < 1e-8  # relative to the mean weight; HiGHS's tolerance is 1e-10
    wall = c.j < 0
    lift = -(c.p_n[wall, None] * c.n[wall] + c.p_t[wall, None] * np.column_stack(
        [-c.n[wall, 1], c.n[wall, 0]]))[:, 1].sum()  # fmt: skip
    assert lift == pytest.approx(g.m.sum() * G, rel=1e-8)
    g.last_contacts = c
    y0 = g.y.copy()
    rmin = float(g.r.min())
    for _ in range(300):
        step(g, 1e-3, [0.0, -G], walls, law)
    drift = float(np.abs(g.y - y0).max() / rmin)
    record_property("measured", f"drift {drift:.1e} r_min in 0.3 s")
    # measured 1.6e-7 r_min; the bound is a tenth of the target's 1e-4 r_min in 1 s. Without
    # the static forces (settled dynamically) the 2,000-disc column drifted 0.16 r_min
    assert drift < 1e-5
    assert max_overlap(g, walls) < 1e-6 * rmin
    again = Grains.discs(y0, g.r, 2500.0)
    assert settle(again, walls, [0.0, -G], law, 5e-4, 0.01, 1.0, statics=True) == (0.0, 0)
    assert again.last_contacts is not None and again.last_contacts.active > 0
