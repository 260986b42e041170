"""NSCD discs (issue 4, in progress): analytic single-disc motions with Coulomb friction."""

import numpy as np
import pytest

from pfemdem_fenicsx.grains import Grains, step
from pfemdem_fenicsx.walls import Wall, WallSet

G = 9.81
R = 0.01


def on_slope(theta_deg, mu, T=0.3, dt=1e-3):
    th = np.radians(theta_deg)
    down = np.array([np.cos(th), -np.sin(th)])
    normal = np.array([np.sin(th), np.cos(th)])  # fluid (free) side of the slope
    walls = WallSet([Wall("slope", [-0.1 * down, 2.0 * down])])
    g = Grains.discs(normal * R, R, 2500.0)
    for _ in range(round(T / dt)):
        info = step(g, dt, [0.0, -G], walls, mu=mu, mu_wall=mu, tol=1e-10)
    return g, down, normal, T, info


@pytest.mark.parametrize("theta,mu", [(20, 0.3), (10, 0.1)])
def test_disc_rolls_without_slipping(theta, mu):
    assert np.tan(np.radians(theta)) < 3 * mu
    g, down, _, T, _ = on_slope(theta, mu)
    a = g.v[0] @ down / T
    assert a == pytest.approx(2 / 3 * G * np.sin(np.radians(theta)), rel=1e-2)
    assert -g.w[0] * R == pytest.approx(g.v[0] @ down, rel=1e-2)  # omega r = v


@pytest.mark.parametrize("theta,mu", [(30, 0.1), (45, 0.2)])
def test_disc_slides_and_spins(theta, mu):
    th = np.radians(theta)
    assert np.tan(th) > 3 * mu
    g, down, _, T, _ = on_slope(theta, mu)
    a = g.v[0] @ down / T
    assert a == pytest.approx(G * (np.sin(th) - mu * np.cos(th)), rel=1e-2)
    # the friction torque spins it up at 2 mu g cos(theta) / r
    assert -g.w[0] == pytest.approx(2 * mu * G * np.cos(th) / R * T, rel=1e-2)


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
        step(g, dt, [0.0, -G], walls, mu=0.5, mu_wall=0.5, tol=1e-12)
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
    for _ in range(round(0.5 * t_star / dt)):
        step(g, dt, [0.0, -G], walls, mu=mu, mu_wall=mu, tol=1e-12)
    assert g.v[0, 0] == pytest.approx(mu * G * 0.5 * t_star, rel=1e-2)  # still slipping
    for _ in range(round(1.5 * t_star / dt)):
        step(g, dt, [0.0, -G], walls, mu=mu, mu_wall=mu, tol=1e-12)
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
        info = step(g, dt, [0.0, -G], walls, mu=0.5, mu_wall=0.5, tol=1e-8)
    c = info.contacts
    floor = c.j < 0
    assert c.p_n[floor].sum() == pytest.approx(g.m.sum() * G * dt, rel=1e-2)
    d = np.linalg.norm(np.diff(g.y, axis=0), axis=1)
    assert (2 * R - d).max() < 1e-3 * R and R - g.y[0, 1] < 1e-3 * R
    assert np.abs(g.y - y).max() < 1e-4 * R


def test_contact_colours_share_no_body():
    from pfemdem_fenicsx.grains import colour_contacts

    rng = np.random.default_rng(5)
    i = rng.integers(0, 200, 2000)
    j = np.where(rng.random(2000) < 0.2, -1, rng.integers(0, 200, 2000))
    j = np.where(j == i, -1, j)  # no body in contact with itself
    groups = colour_contacts(i, j)
    assert np.array_equal(np.sort(np.concatenate(groups)), np.arange(2000))
    for k in groups:
        bodies = np.concatenate([i[k], j[k][j[k] >= 0]])
        assert len(np.unique(bodies)) == len(bodies)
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
        step(g, 1e-3, [0.0, -G], walls, mu=0.3, mu_wall=0.3, tol=1e-10, method=method)
    assert g.v[0] @ down / 0.1 == pytest.approx(2 / 3 * G * np.sin(th), rel=1e-2)
