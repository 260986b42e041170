"""The closure of the grains' fluid force on the mesh (``coupling.Closure``): the
fixed-width kernel, the voidage of a grain's surroundings and the self-induced velocity
correction, each against a fact it must reproduce."""

import numpy as np
import pytest
from scipy.integrate import quad

from pfemdem_fenicsx import kernels
from pfemdem_fenicsx.coupling import overlap_kernels
from pfemdem_fenicsx.coupling.closure import PAPER, Closure
from pfemdem_fenicsx.coupling.exchange import grain_exchange
from pfemdem_fenicsx.coupling.laws import grain_void_fraction, self_mobility
from pfemdem_fenicsx.coupling.overlaps import lumped_mass, mesh_overlaps
from pfemdem_fenicsx.errors import SimulationError


def structured_mesh(n: int, L: float = 1.0):
    s = np.linspace(0, L, n + 1)
    X, Y = np.meshgrid(s, s)
    x = np.column_stack([X.ravel(), Y.ravel()])
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = (
        idx[:-1, :-1].ravel(),
        idx[:-1, 1:].ravel(),
        idx[1:, 1:].ravel(),
        idx[1:, :-1].ravel(),
    )
    return x, np.vstack([np.column_stack([a, b, c]), np.column_stack([a, c, d])])


def test_self_mobility_at_rest_is_the_regularised_unsteady_stokeslet(record_property):
    """A kernel at rest pulling for a time T: the 2D unsteady Stokeslet averaged twice over
    a Gaussian of variance s2 gives M = ln(1 + nu T / s2) / (8 pi eta) in closed form (the
    log growth of the Stokes paradox). The 8-node Gauss-Legendre quadrature of
    ``self_mobility`` meets it to 1e-9 (measured 6e-12) over six decades of nu T / s2."""
    rho, eta = 1000.0, 0.05
    nu, s2 = eta / rho, 1e-5
    T = s2 / nu * np.logspace(-3, 3, 7)
    M = self_mobility(s2, nu, rho, 0.0, T)
    exact = np.log1p(nu * T / s2) / (8 * np.pi * eta)
    err = np.abs(M / exact - 1).max()
    record_property("measured", f"{err:.0e}")
    assert err < 1e-9
    assert self_mobility(s2, nu, rho, 0.0, 0.0) == 0.0  # no time in the fluid, no disturbance


def test_self_mobility_of_a_moving_kernel_forgets_what_it_left_behind():
    """Moving at the slip w, the kernel's memory is the time it takes to cross it, 2 sigma /
    w: past that, M no longer grows with the age (the far forcing acts on fluid the grain has
    left). Up to it, M is the quadrature of the closed-form integrand (1e-9 relative); a
    Brinkman screening lowers it."""
    rho, nu, s2, w = 1000.0, 1e-6, 4e-6, 0.2
    cross = 2 * np.sqrt(s2) / w

    def integrand(t):
        a = s2 + nu * t
        x = (w * t) ** 2 / (4 * a)
        return (-np.expm1(-x) / x if x > 0 else 1.0) / a

    for age in (0.3 * cross, cross):
        exact = quad(integrand, 0, age, limit=200)[0] / (8 * np.pi * rho)
        assert self_mobility(s2, nu, rho, w, age) == pytest.approx(exact, rel=1e-9)
    at_cross = self_mobility(s2, nu, rho, w, cross)
    assert self_mobility(s2, nu, rho, w, 50 * cross) == pytest.approx(at_cross, rel=1e-12)
    assert self_mobility(s2, nu, rho, w, cross, screening=1 / cross) < 0.8 * at_cross


def test_voidage_of_the_surroundings():
    """A lone grain's surroundings are all fluid (eps = 1, where the paper's disc gives
    1 - 1/16); inside a hexagonal packing of touching discs the surroundings have about the
    packing's void fraction, 1 - pi / (2 sqrt 3) = 0.0931 (measured 0.089 over 4 radii;
    asserted within 0.01)."""
    one = np.array([[0.0, 0.0]])
    assert grain_void_fraction(one, np.array([1.0]), 4.0, own=False)[0] == 1.0
    assert grain_void_fraction(one, np.array([1.0]), 4.0, own=True)[0] == pytest.approx(1 - 1 / 16)
    i, j = np.meshgrid(np.arange(-12, 13), np.arange(-12, 13))
    y = np.column_stack([2.0 * i.ravel() + (j.ravel() % 2), np.sqrt(3.0) * j.ravel()])
    r = np.ones(len(y))
    centre = np.argmin(np.linalg.norm(y, axis=1))
    eps = grain_void_fraction(y, r, 4.0, own=False)[centre]
    assert eps == pytest.approx(1 - np.pi / (2 * np.sqrt(3)), abs=0.01)


@pytest.mark.parametrize("kernel", ["bump", "top-hat"])
@pytest.mark.parametrize("k", [4.0, 8.0])
def test_kernel_projects_each_grain_area_and_stays_in_the_fluid(k, kernel, record_property):
    """The fixed-width kernel (the bump at the cell centroids, or the exact pieces of a
    top-hat disc of k radii) is scaled so that the grain still projects exactly its immersed
    area: next to a wall (the kernel cut by it) and half out of the mesh (a grain at the
    free surface) alike. The nodal solid fraction
    integrates to the grains' immersed area (round-off: measured 1e-16 relative, asserted
    1e-12), and the drag the fluid receives, sum M K, is the grains' K_p in total."""
    x, cells = structured_mesh(100, 0.1)
    r = np.full(4, 2e-3)
    y = np.array([[0.05, 0.05], [0.0025, 0.05], [0.05, 0.1], [0.03, 0.0021]])
    m = 2500 * np.pi * r**2
    zero = np.zeros_like(y)
    u_n = np.zeros_like(x)
    ex = grain_exchange(y, r, m, zero, zero, x, cells, u_n, 1e3, 1e-3, 1e-3, [0, -9.81],
                        closure=Closure(k, "surroundings", 4.0, False, kernel=kernel))  # fmt: skip
    paper = grain_exchange(y, r, m, zero, zero, x, cells, u_n, 1e3, 1e-3, 1e-3, [0, -9.81],
                           closure=PAPER)  # fmt: skip
    assert np.allclose(ex.volume, paper.volume, rtol=1e-14)
    assert ex.volume[2] == pytest.approx(0.5 * np.pi * r[2] ** 2, rel=1e-12)  # half out
    M = lumped_mass(x, cells)
    err = np.abs(np.asarray(ex.ov.matrix(x, cells, 4).sum(axis=0)).ravel() / ex.volume - 1).max()
    record_property("measured", f"{err:.0e}")
    assert err < 1e-12
    solid = ((1 - ex.fields["eps"]) * M).sum()  # the kernel's void fraction: no node covered
    assert solid == pytest.approx(ex.volume.sum(), rel=1e-12)
    # the grains' flux in the continuity equation stays on their own pieces (the paper's)
    assert np.array_equal(ex.fields["phi_c"] > 0, paper.fields["phi_c"] > 0)
    assert (M * ex.fields["phi_c"]).sum() == pytest.approx((ex.c_p * ex.volume).sum(), rel=1e-12)
    assert np.array_equal(paper.fields["phi_c"], paper.fields["phi"])
    assert (M * ex.fields["K"]).sum() == pytest.approx(ex.K_p.sum(), rel=1e-12)
    # wider than the grain: the kernel reaches nodes the grain does not cover
    assert np.count_nonzero(ex.fields["K"]) > 4 * np.count_nonzero(paper.fields["K"])


def test_self_induced_correction_stops_where_it_cannot_hold():
    """beta M >= max_beta_m means the grain's own disturbance is most of what it samples: the
    correction beta / (1 - beta M) would blow up, so the exchange stops with a message that
    names the remedy instead of clamping it."""
    x, cells = structured_mesh(40, 0.04)
    y, r = np.array([[0.02, 0.02]]), np.array([1e-3])
    m = 1200 * np.pi * r**2
    zero = np.zeros((1, 2))
    args = (y, r, m, zero, zero, x, cells, np.zeros_like(x), 1e3, 0.05, 1e-3, [0, -9.81])
    ok = grain_exchange(*args, closure=Closure(8.0), age=np.array([0.05]))
    assert 0 < ok.beta_m[0] < 0.5 and ok.beta[0] > ok.beta[0] * (1 - ok.beta_m[0])
    with pytest.raises(SimulationError, match="widen the kernel"):
        grain_exchange(*args, closure=Closure(1.0), age=np.array([0.05]))


def test_closure_rejects_bad_settings():
    with pytest.raises(ValueError, match="kernel_radius"):
        Closure(0.5)
    with pytest.raises(ValueError, match="drag_eps"):
        Closure(8.0, "mesh")
    with pytest.raises(ValueError, match="kernel"):
        Closure(8.0, kernel="gaussian")
    with pytest.raises(ValueError, match="max_beta_m"):
        Closure(max_beta_m=1.0)


def settling_speed(regime: str, closure: Closure, h_over_d: float = 4.0) -> tuple[float, float]:
    """A lone grain settling in a still tank on a fixed mesh, as
    ``benchmarks/settling_grain.py`` runs it: (its speed at the end, the drag law's terminal
    speed at eps = 1)."""
    from mpi4py import MPI

    from scipy.optimize import brentq

    from pfemdem_fenicsx.coupling.laws import drag_factor, drag_gamma
    from pfemdem_fenicsx.dem.grains import Grains
    from pfemdem_fenicsx.fluid.settings import FluidProperties, SolverSettings
    from pfemdem_fenicsx.fluid.solver import FluidSolver
    from pfemdem_fenicsx.pfem.polygons import rectangle_mesh
    from pfemdem_fenicsx.run.verification import march_fixed_mesh
    from pfemdem_fenicsx.tags import Boundary as B

    rho, eta, rho_s, d, W, H, dt, T = {
        "viscous": (1000.0, 0.05, 1200.0, 2e-3, 0.12, 0.06, 1e-3, 0.08),
        "water": (1000.0, 1e-3, 2500.0, 2.7e-3, 0.04, 0.12, 1e-3, 0.24),
    }[regime]
    h = h_over_d * d
    msh, ft = rectangle_mesh(
        MPI.COMM_SELF, [-W / 2, 0], [W / 2, H], [round(W / h), round(H / h)],
        [B.WALL, B.WALL, B.FREE_SURFACE, B.WALL], diagonal="crossed",
    )  # fmt: skip
    s = FluidSolver(
        MPI.COMM_SELF,
        FluidProperties(rho, eta, (0.0, -9.81)),
        SolverSettings(kind="mumps", grain_exchange=True),
    )
    s.set_mesh(msh, ft)
    g = Grains.discs([[0.0, 0.75 * H]], d / 2, rho_s)
    rows = march_fixed_mesh(s, g, dt, round(T / dt), np.array([0.0, -9.81]), closure=closure)
    s.destroy()
    V = np.pi * d**2 / 4

    def residual(v):
        return (rho_s - rho) * V * 9.81 - drag_factor(
            drag_gamma(1.0, v, d, rho, eta), V, d, eta
        ) * v

    return -rows[-1]["grain_velocity"][0, 1], brentq(residual, 1e-9, 1.0)


@pytest.mark.parametrize("regime", ["viscous", "water"])
def test_fixed_width_closure_settles_a_lone_grain_at_the_law_speed(regime, record_property):
    """The cheap cases of ``benchmarks/settling_grain.py`` (h = 4d, its tanks): with
    the fixed-width closure (the bump of 8 radii, the surroundings' voidage, the self-induced
    correction) a lone grain settles within 5% of the drag law's terminal speed in unbounded
    fluid (measured 0.996 at Re 0.2, 0.985 at Re 500), where the paper's closure is 49% and
    8% fast (measured 1.49 and 1.08)."""
    v, law = settling_speed(regime, Closure(8.0))
    v_paper, _ = settling_speed(regime, PAPER)
    record_property("measured", f"{v / law:.3f} (paper's closure {v_paper / law:.3f})")
    assert v / law == pytest.approx(1.0, abs=0.05)
    assert v_paper / law > 1.07


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba (the fast extra) not installed")
@pytest.mark.parametrize("k", [1.0, 8.0])
def test_compiled_overlaps_equal_the_numpy_reference(k):
    """``overlap_kernels`` (numba) cuts the same pieces as the numpy reference of
    ``overlaps.mesh_overlaps``, to round-off (areas, and centroids times areas, to 1e-12 of
    the largest piece), for the grains' own discs and for a top-hat kernel of 8 radii, on an
    unstructured mesh."""
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(3)
    x = rng.uniform(0, 0.1, (600, 2))
    cells = Delaunay(x).simplices
    y = rng.uniform(0.01, 0.09, (60, 2))
    r = rng.uniform(1e-3, 3e-3, 60) * k
    # pieces below 1e-14 of the disc are round-off of a cell the circle misses (the three
    # edges' signed sectors summing to zero), in either code
    with kernels.using("numpy"):
        a = mesh_overlaps(y, r, x, cells, tol=1e-14)
    with kernels.using("compiled"):
        b = mesh_overlaps(y, r, x, cells, tol=1e-14)
    ka, kb = np.lexsort((a.cell, a.grain)), np.lexsort((b.cell, b.grain))
    assert np.array_equal(a.grain[ka], b.grain[kb]) and np.array_equal(a.cell[ka], b.cell[kb])
    assert np.allclose(a.area[ka], b.area[kb], rtol=1e-12, atol=1e-12 * a.area.max())
    # the centroids as the projection uses them, weighted by the pieces' areas (a round-off
    # sliver where a circle grazes a cell has a centroid moment / area that is noise in
    # either code, and weighs nothing)
    moment = np.abs(a.area[ka, None] * (a.centroid[ka] - b.centroid[kb])).max()
    assert moment < 1e-12 * a.area.max() * 0.1


@pytest.mark.parametrize(
    "closure", [PAPER, Closure(8.0, self_induced=False)], ids=["paper", "kernel"]
)
def test_volume_factor_scales_the_grains_volume_in_the_coupling(closure, record_property):
    """``coupling.volume_factor`` (the peer's 0.8 for the 2D-3D difference): with
    f = 0.8 the projected solid integrates to 0.8 of the immersed area, and in hydrostatic
    water a grain resting on its contacts receives 0.8 of its disc's buoyancy (to 1e-12:
    a linear pressure, exact grain averages)."""
    from dataclasses import replace

    from pfemdem_fenicsx.coupling.exchange import fluid_force_on_grains

    x, cells = structured_mesh(40, 0.1)
    y, r = np.array([[0.05, 0.04], [0.03, 0.06]]), np.full(2, 2e-3)
    rho, g = 1000.0, 9.81
    m = 2500 * np.pi * r**2
    f_contact = m[:, None] * np.array([0.0, g])  # resting: the contacts carry the weight
    args = (y, r, m, np.zeros((2, 2)), f_contact, x, cells, np.zeros_like(x), rho, 1e-3, 1e-3,
            [0.0, -g])  # fmt: skip
    full = grain_exchange(*args, closure=closure)
    ex = grain_exchange(*args, closure=replace(closure, volume_factor=0.8))
    M = lumped_mass(x, cells)
    assert ex.volume == pytest.approx(0.8 * full.volume, rel=1e-12)
    solid = ((1 - ex.fields["eps"]) * M).sum()
    assert solid == pytest.approx(0.8 * np.pi * (r**2).sum(), rel=1e-10)
    p = rho * g * (0.1 - x[:, 1])  # hydrostatic
    F = fluid_force_on_grains(ex, x, cells, np.zeros_like(x), p)
    ratio = F[:, 1] / (ex.c_p * rho * g * np.pi * r**2)
    record_property("measured", f"{np.abs(ratio - 0.8).max():.0e}")
    assert np.allclose(ratio, 0.8, rtol=0, atol=1e-12) and np.abs(F[:, 0]).max() < 1e-12
    with pytest.raises(ValueError, match="volume_factor"):
        Closure(volume_factor=1.5)


def test_bump_has_the_top_hat_second_moment_and_moves_smoothly(record_property):
    """The bump (1 - rho^2 / H^2)^2 with H = sqrt 2 k r, taken at the cell centroids, has the
    second moment of the top-hat of k r, (k r)^2 / 2, which ``self_mobility`` assumes: on a
    mesh of h = r / 2 the moment of its centroid weights meets it within 1% (measured
    0.1%), as do the top-hat's exact pieces. It projects exactly the grain's area, and its
    weights move with the grain continuously: shifting it by 1e-4 h changes no nodal weight
    by more than 1e-3 of the largest (where a top-hat sampled at points would jump by a
    whole cell's area)."""
    from pfemdem_fenicsx.coupling.closure import BUMP_SUPPORT
    from pfemdem_fenicsx.coupling.overlaps import bump_projection

    r, k = 1e-3, 8.0
    x, cells = structured_mesh(200, 0.1)  # h = 0.5 mm
    y = np.array([[0.0503, 0.0497]])
    V = np.array([np.pi * r**2])
    H = np.array([BUMP_SUPPORT * k * r])
    t = x[cells]
    cen = t.mean(axis=1)
    area = 0.5 * np.abs((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
                        - (t[:, 1, 1] - t[:, 0, 1]) * (t[:, 2, 0] - t[:, 0, 0]))  # fmt: skip
    q2 = ((cen - y) ** 2).sum(axis=1) / H[0] ** 2
    w = np.where(q2 < 1, area * (1 - q2) ** 2, 0.0)
    moment = (w * ((cen - y) ** 2).sum(axis=1)).sum() / w.sum()
    tophat = mesh_overlaps(y, np.array([k * r]), x, cells)
    moment_th = (tophat.area * ((tophat.centroid - y) ** 2).sum(axis=1)).sum() / tophat.area.sum()
    target = (k * r) ** 2 / 2
    err, err_th = abs(moment / target - 1), abs(moment_th / target - 1)
    record_property("measured", f"{err:.1e} (top-hat pieces {err_th:.1e})")
    assert err < 0.01 and err_th < 0.01
    P = bump_projection(y, H, V, x, cells).matrix().toarray()[:, 0]
    assert P.sum() == pytest.approx(V[0], rel=1e-12)
    moved = bump_projection(y + 5e-8, H, V, x, cells).matrix().toarray()[:, 0]
    assert np.abs(moved - P).max() < 1e-3 * P.max()


def test_bump_falls_back_on_the_own_pieces_where_the_mesh_is_coarser_than_it():
    """A grain none of whose cells' centroids is within the bump's support (a mesh much
    coarser than the kernel) keeps its immersed area: it is projected by its own pieces."""
    x, cells = structured_mesh(2, 0.1)  # nodes 50 mm apart; centroids >= 16 mm from a node
    y, r = np.array([[0.003, 0.003], [0.05, 0.05]]), np.full(2, 1e-3)
    m = 2500 * np.pi * r**2
    zero = np.zeros_like(y)
    args = (y, r, m, zero, zero, x, cells, np.zeros_like(x), 1e3, 1e-3, 1e-3, [0, -9.81])
    ex = grain_exchange(*args, closure=Closure(8.0, self_induced=False))
    paper = grain_exchange(*args, closure=PAPER)
    P, P0 = ex.ov.matrix(x, cells, 2).toarray(), paper.ov.matrix(x, cells, 2).toarray()
    assert np.allclose(P.sum(axis=0), np.pi * r**2, rtol=1e-12)
    assert np.allclose(P, P0, rtol=1e-12, atol=0)  # the fallback: their own pieces


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba (the fast extra) not installed")
def test_compiled_exchange_kernels_equal_their_numpy_references():
    """The compiled loops of the exchange give what their numpy references give, to
    round-off: the bump's weights, the pairs within per-point reaches, the voidage's lenses,
    the projection matrix, the nodal gradient and mass."""
    from scipy import sparse
    from scipy.spatial import Delaunay

    from pfemdem_fenicsx.coupling import overlaps
    from pfemdem_fenicsx.coupling.overlaps import bump_projection, lens_area, nodal_gradient

    rng = np.random.default_rng(7)
    x = rng.uniform(0, 0.1, (800, 2))
    cells = Delaunay(x).simplices
    y = rng.uniform(0.0, 0.1, (80, 2))
    r = rng.uniform(1e-3, 3e-3, 80)
    V = np.pi * r**2
    with kernels.using("compiled"):
        a = bump_projection(y, 6 * r, V, x, cells).matrix().toarray()
    with kernels.using("numpy"):
        b = bump_projection(y, 6 * r, V, x, cells).matrix().toarray()
    assert np.abs(a - b).max() <= 1e-14 * np.abs(b).max() and np.count_nonzero(b) > 1000
    i, j = overlap_kernels.near_pairs(y, 4 * r, y, r, skip_self=True)
    dist = np.linalg.norm(y[:, None] - y[None], axis=2)
    ii, jj = np.nonzero((dist < 4 * r[:, None] + r[None]) & ~np.eye(80, dtype=bool))
    assert sorted(zip(i, j)) == sorted(zip(ii, jj))
    p, q, lens = overlap_kernels.lens_pairs(y, 4 * r, r)
    ref = lens_area(np.linalg.norm(y[q] - y[p], axis=1), 4 * r[p], r[q])
    assert np.allclose(lens, ref, rtol=1e-12, atol=1e-13 * ref.max())  # a grazing lens cancels
    ov = mesh_overlaps(y, r, x, cells)
    w = ov.weights(x, cells) * ov.area[:, None]
    P_ref = sparse.csr_matrix((w.ravel(), (cells[ov.cell].ravel(), np.repeat(ov.grain, 3))),
                              shape=(800, 80)).toarray()  # fmt: skip
    assert np.abs(ov.matrix(x, cells, 80).toarray() - P_ref).max() <= 1e-15 * P_ref.max()
    pres = rng.normal(size=800)
    full = lumped_mass(x, cells)
    ref = overlaps._nodal_gradient_numpy(x, cells, pres, full)
    assert np.allclose(nodal_gradient(x, cells, pres, full), ref, rtol=1e-12,
                       atol=1e-12 * np.abs(ref).max())  # fmt: skip
    t = x[cells]
    area = 0.5 * np.abs((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
                        - (t[:, 1, 1] - t[:, 0, 1]) * (t[:, 2, 0] - t[:, 0, 0]))  # fmt: skip
    assert np.allclose(full, np.bincount(cells.ravel(), np.repeat(area / 3, 3), minlength=800),
                       rtol=1e-13)  # fmt: skip
