"""Overlaps and the exchange the runs compute: exact disc-triangle intersections against an
independent adaptive quadrature; the void fraction, the semi-implicit force of eqs (20)-(21)
and a fixed bed's pressure drop, all through ``coupling.grain_exchange``, the function the
coupled runs call."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import quad

from pfemdem_fenicsx.coupling.closure import PAPER
from pfemdem_fenicsx.coupling.exchange import fluid_force_on_grains, grain_exchange
from pfemdem_fenicsx.coupling.laws import drag_factor, drag_gamma, grain_void_fraction
from pfemdem_fenicsx.coupling.overlaps import disc_triangle_overlap, grain_averages, mesh_overlaps

pytestmark = pytest.mark.filterwarnings("ignore::scipy.integrate.IntegrationWarning")


def reference(c, R, tri):
    """Area and centroid by integrating, along x, the vertical chord of triangle and disc;
    quad is told every kink (vertices, the disc's extremes, edge-circle crossings)."""
    tri = np.asarray(tri, dtype=float)
    xs = [*tri[:, 0], c[0] - R, c[0] + R]
    for e in range(3):
        p, q = tri[e], tri[(e + 1) % 3]
        d = q - p
        a, b, cc = d @ d, (p - c) @ d, (p - c) @ (p - c) - R * R
        disc = b * b - a * cc
        if disc > 0:
            for s in ((-b - np.sqrt(disc)) / a, (-b + np.sqrt(disc)) / a):
                if 0 <= s <= 1:
                    xs.append(p[0] + s * d[0])
    lo, hi = max(tri[:, 0].min(), c[0] - R), min(tri[:, 0].max(), c[0] + R)
    if hi <= lo:
        return 0.0, np.array(c, dtype=float)

    def span(x):
        ys = []
        for e in range(3):
            p, q = tri[e], tri[(e + 1) % 3]
            if (p[0] - x) * (q[0] - x) <= 0 and p[0] != q[0]:
                ys.append(p[1] + (x - p[0]) * (q[1] - p[1]) / (q[0] - p[0]))
        if len(ys) < 2:
            return 0.0, 0.0
        h = np.sqrt(max(R * R - (x - c[0]) ** 2, 0.0))
        y0, y1 = max(min(ys), c[1] - h), min(max(ys), c[1] + h)
        return (y0, y1) if y1 > y0 else (0.0, 0.0)

    pts = sorted(v for v in xs if lo < v < hi)
    kw = {"points": pts, "limit": 500, "epsabs": 1e-16, "epsrel": 1e-13}
    A = quad(lambda x: np.subtract(*span(x)[::-1]), lo, hi, **kw)[0]
    if A <= 0:
        return 0.0, np.array(c, dtype=float)
    Mx = quad(lambda x: x * np.subtract(*span(x)[::-1]), lo, hi, **kw)[0]
    My = quad(lambda x: 0.5 * (span(x)[1] ** 2 - span(x)[0] ** 2), lo, hi, **kw)[0]
    return A, np.array([Mx / A, My / A])


def special_cases():
    T = np.array([[0.0, 0.0], [1.0, 0.0], [0.3, 0.9]])
    return [
        ([0.4, 0.3], 0.1, T),  # disc inside the triangle
        ([0.4, 0.3], 5.0, T),  # triangle inside the disc
        ([0.0, 0.0], 0.2, T),  # centred on a vertex
        ([0.5, 0.0], 0.2, T),  # centred on an edge
        ([0.5, -0.2], 0.2, T),  # tangent to an edge from outside
        ([3.0, 3.0], 0.5, T),  # no contact
        ([1.2, 0.0], 0.2, T),  # tangent at a vertex
        ([0.5, 0.4], 0.6, T[::-1]),  # clockwise triangle, partial overlap
    ]


@pytest.mark.parametrize("case", range(8))
def test_special_configurations_match_quadrature(case):
    c, R, T = special_cases()[case]
    A, cen = disc_triangle_overlap(np.array([c]), np.array([R]), T[None])
    Aref, cref = reference(np.array(c), R, T)
    assert A[0] == pytest.approx(Aref, rel=1e-10, abs=1e-14)
    if Aref > 0:
        assert np.allclose(cen[0], cref, rtol=0, atol=1e-10 * np.sqrt(Aref))


def test_random_configurations_match_quadrature(record_property):
    """2000 random pairs, from no contact to a triangle inside the disc. Areas agree to 1e-10
    relative (pieces under 1e-6 of the disc, to 1e-10 of that); centroids to 1e-10 of the
    radius for pieces of at least 1e-6 of the disc (a sliver's centroid is a ratio of two
    round-off-sized numbers, and carries no weight)."""
    rng = np.random.default_rng(7)
    n = 2000
    tri = rng.uniform(-1, 1, (n, 3, 2))
    c = rng.uniform(-1.2, 1.2, (n, 2))
    R = rng.uniform(0.05, 1.5, n)
    A, cen = disc_triangle_overlap(c, R, tri)
    worst_a = worst_c = 0.0
    kinds = set()
    for k in range(n):
        Aref, cref = reference(c[k], R[k], tri[k])
        disc = np.pi * R[k] ** 2
        worst_a = max(worst_a, abs(A[k] - Aref) / max(Aref, 1e-6 * disc))
        if Aref >= 1e-6 * disc:
            worst_c = max(worst_c, np.linalg.norm(cen[k] - cref) / R[k])
        kinds.add("none" if Aref == 0 else "whole" if Aref > disc * (1 - 1e-12) else "part")
    record_property("measured", f"area {worst_a:.0e}, centroid {worst_c:.0e} r")
    assert worst_a < 1e-10
    assert worst_c < 1e-10
    assert {"none", "part"} <= kinds  # the special cases cover the rest


def structured_mesh(n, L=1.0):
    s = np.linspace(0, L, n + 1)
    X, Y = np.meshgrid(s, s)
    x = np.column_stack([X.ravel(), Y.ravel()])
    i, j = np.meshgrid(np.arange(n), np.arange(n))
    v0 = (j * (n + 1) + i).ravel()
    cells = np.concatenate(
        [np.column_stack([v0, v0 + 1, v0 + n + 2]), np.column_stack([v0, v0 + n + 2, v0 + n + 1])]
    )
    return x, cells


def test_pieces_of_a_disc_add_up_to_its_area():
    x, cells = structured_mesh(40)
    rng = np.random.default_rng(3)
    y = rng.uniform(0.2, 0.8, (50, 2))
    r = rng.uniform(0.01, 0.15, 50)  # from much smaller to much larger than h = 0.025
    ov = mesh_overlaps(y, r, x, cells)
    assert np.allclose(ov.grain_area(50), np.pi * r**2, rtol=1e-12, atol=0)
    # the centroid of the pieces is the disc centre
    M = np.zeros((50, 2))
    for d in range(2):
        M[:, d] = np.bincount(ov.grain, ov.area * ov.centroid[:, d], minlength=50)
    assert np.allclose(M / (np.pi * r**2)[:, None], y, rtol=0, atol=1e-12)


@pytest.mark.parametrize("h_over_d", [0.25, 1.0, 4.0])
def test_void_fraction_conserves_grain_area_and_stays_bounded(h_over_d, record_property):
    """Eq (16), lumped, as the runs project it (``grain_exchange``): int (1 - eps) = total
    grain area to round-off (measured 1e-15 relative; asserted 1e-12), eps in [eps_min, 1],
    on meshes finer than, as fine as and coarser than the grains."""
    d = 0.02
    n = max(2, round(1.0 / (h_over_d * d)))
    x, cells = structured_mesh(n)
    # a loose random packing of non-overlapping discs in the middle of the box
    rng = np.random.default_rng(1)
    pts = rng.uniform(0.2, 0.8, (4000, 2))
    keep = []
    for k, p in enumerate(pts):  # test set-up only: dart throwing
        if all(np.linalg.norm(p - pts[q]) > d * 1.001 for q in keep):
            keep.append(k)
        if len(keep) == 300:
            break
    y = pts[keep]
    r = np.full(len(y), d / 2)
    m = 2500 * np.pi * r**2
    zero = np.zeros_like(y)
    ex = grain_exchange(y, r, m, zero, zero, x, cells, np.zeros_like(x), 1e3, 1e-3, 1e-3,
                        [0.0, -9.81], closure=replace(PAPER, eps_min=1e-8))  # fmt: skip
    eps, M = ex.fields["eps"], ex.mass
    total = np.pi * (r**2).sum()
    assert ex.volume.sum() == pytest.approx(total, rel=1e-12)  # every piece found
    # the bound eps >= eps_min takes eps_min of the mass of fully covered nodes (h < d)
    covered = M[eps <= 1e-8].sum()
    record_property("measured", f"{abs(((1 - eps) * M).sum() / total - 1):.0e}")
    assert ((1 - eps) * M).sum() == pytest.approx(total, rel=1e-12, abs=1e-8 * covered * 1.01)
    assert ex.overshoot == 0 and eps.min() >= 1e-8 and eps.max() <= 1.0
    if h_over_d < 1:
        assert covered > 0  # the fine mesh does have nodes inside grains


def test_grain_averages_are_exact_for_linear_fields():
    """A P1 field averaged over each grain's pieces is its value at the centre, on meshes
    finer and coarser than the grains (measured to 1e-15; asserted 1e-12)."""
    rng = np.random.default_rng(2)
    for n in (8, 80):
        x, cells = structured_mesh(n)
        y = rng.uniform(0.2, 0.8, (40, 2))
        r = rng.uniform(0.01, 0.05, 40)
        ov = mesh_overlaps(y, r, x, cells)
        lin = np.column_stack([1 + 2 * x[:, 0] - x[:, 1], 3 * x[:, 1]])
        avg = grain_averages(ov, x, cells, lin, 40)
        exact = np.column_stack([1 + 2 * y[:, 0] - y[:, 1], 3 * y[:, 1]])
        assert np.abs(avg - exact).max() < 1e-12 * np.abs(exact).max()


def test_drag_law_values():
    """Eq (15) at Re -> 0 is 5.88^2 eps^-2.8, and at eps = 1 (0.77 sqrt(Re) + 5.88)^2."""
    assert drag_gamma(0.5, 0.0, 1e-3, 1000.0, 1e-3) == pytest.approx(5.88**2 * 0.5**-2.8)
    g = drag_gamma(np.array([1.0]), np.array([0.1]), np.array([1e-3]), 1000.0, 1e-3)
    assert g[0] == pytest.approx((0.77 * np.sqrt(100.0) + 5.88) ** 2)


@pytest.mark.parametrize("density", [2500.0, 0.1])
def test_run_exchange_is_the_semi_implicit_force_of_eqs_20_21(density, record_property):
    """The force the runs give each grain, K_p (u - v_hat) - c_p V grad p from
    ``grain_exchange``, is eq (20)'s beta (u - v*) - V grad p with v* the grain velocity of
    eq (21), solved here from the equation itself (uniform u, linear p: the grain averages
    are exact), to round-off (measured 1e-16; asserted 1e-10); for light grains (the drag
    dominates, beta dt / m of 40-90)
    the coefficient stays below m / dt and v* tends to the fluid's velocity."""
    rng = np.random.default_rng(4)
    x, cells = structured_mesh(20)
    k = 6
    y = rng.uniform(0.3, 0.7, (k, 2))
    y[:, 0] = 0.15 + 0.13 * np.arange(k)  # apart: no overlaps
    r = np.full(k, 0.02)
    m = density * np.pi * r**2
    dt, rho, eta, grav = 1e-3, 1000.0, 1e-3, np.array([0.0, -9.81])
    v_n, Fc = rng.normal(size=(k, 2)) * 0.1, rng.normal(size=(k, 2)) * m[:, None]
    U0, U1, gp = np.array([0.2, -0.1]), np.array([0.3, 0.05]), np.array([5.0, -9810.0])
    u_n = np.tile(U0, (len(x), 1))
    ex = grain_exchange(y, r, m, v_n, Fc, x, cells, u_n, rho, eta, dt, grav)
    p = x @ gp
    F = fluid_force_on_grains(ex, x, cells, np.tile(U1, (len(x), 1)), p)
    V, d = np.pi * r**2, 2 * r
    beta = drag_factor(drag_gamma(grain_void_fraction(y, r), np.linalg.norm(U0 - v_n, axis=1),
                                  d, rho, eta), V, d, eta)  # fmt: skip
    a = m / dt
    rhs = a[:, None] * v_n + m[:, None] * grav + Fc - V[:, None] * gp + beta[:, None] * U1
    v_star = rhs / (a + beta)[:, None]  # eq (21)
    expected = beta[:, None] * (U1 - v_star) - V[:, None] * gp  # eq (20)'s fluid force
    err = np.abs(F - expected).max() / np.abs(expected).max()
    record_property("measured", f"{err:.0e}")
    assert err < 1e-10
    assert (ex.K_p <= a * (1 + 1e-12)).all() and ((ex.c_p > 0) & (ex.c_p <= 1)).all()
    if density < 10:
        assert (beta * dt / m > 10).all()
        # the velocity the grains reach with this force and their other loads is v*
        v_new = v_n + dt * (grav + (Fc + F) / m[:, None])
        assert np.allclose(v_new, v_star, rtol=0, atol=1e-9)


@pytest.mark.parametrize("closure", ["paper", "fixed-width"])
def test_pressure_drop_across_a_fixed_bed_matches_the_drag_law(closure, record_property):
    """Through the runs' own exchange: water driven by a body force G along
    a free-slip channel through a square lattice of grains (d = 2 mm, spacing 3 mm) held by
    their contacts (F_c = -m g, heavy enough that the semi-implicit share c_p is 1 to 1e-9).
    The fields the fluid receives come from ``grain_exchange`` at every step, as in a run,
    with the drag's void fraction measured on the grains (``coupling.eps_scale``). In
    the bed the averaged momentum balance of each grain's row is eps dp/dx = eps rho G -
    (1 - eps) gamma(eps_p, Re_p) eta u_p / d^2 (u_p: the velocity the grain sees); the
    pressure drop between two sections inside the bed matches its mean over the grains
    there within 3% (measured +1.7%: the P1 velocity between grain rows). With the
    fixed-width closure the law is taken at the voidage of each grain's
    surroundings and at the undisturbed velocity u_p / (1 - beta M) the closure estimates
    (measured -0.8%, with the sections 14 mm from the ends: the kernels of the grains
    between them stay inside the bed; at 8 mm, +3.0%)."""
    from mpi4py import MPI

    from pfemdem_fenicsx.coupling.closure import PAPER, Closure
    from pfemdem_fenicsx.fluid.settings import FluidProperties, SolverSettings
    from pfemdem_fenicsx.fluid.solver import FluidSolver
    from pfemdem_fenicsx.pfem.polygons import rectangle_mesh
    from pfemdem_fenicsx.tags import Boundary as B

    rho, eta, G, d, s = 1000.0, 1e-3, 0.01, 2e-3, 3e-3
    Lx, Hy, h, dt = 0.12, 0.024, 6e-3, 0.005
    gx, gy = np.meshgrid(0.04 + s / 2 + s * np.arange(13), s / 2 + s * np.arange(8))
    y = np.column_stack([gx.ravel(), gy.ravel()])
    r = np.full(len(y), d / 2)
    m = 1e12 * np.pi * r**2  # fixed: the fluid cannot move them within a step
    gravity = np.array([G, 0.0])
    f_contact = -m[:, None] * gravity  # the contacts carry their weight, as after settling
    msh, ft = rectangle_mesh(
        MPI.COMM_SELF, [0, 0], [Lx, Hy], [round(Lx / h), round(Hy / h)],
        [B.WALL, B.OPEN, B.WALL, B.OPEN], diagonal="right",
    )  # fmt: skip
    solver = FluidSolver(
        MPI.COMM_SELF,
        FluidProperties(rho, eta, tuple(gravity)),
        SolverSettings(kind="mumps", grain_exchange=True),
    )
    solver.set_mesh(msh, ft)
    Q = solver.Q
    x = Q.tabulate_dof_coordinates()[:, :2]
    cells = Q.dofmap.list
    assert np.array_equal(solver.V.dofmap.list, cells)  # one node numbering for both
    cl = PAPER if closure == "paper" else Closure(8.0)
    age = np.zeros(len(y))
    for _ in range(160):  # implicit Euler to the steady state
        u_n = solver.fields["u_n"].x.array.reshape(-1, 2)
        ex = grain_exchange(y, r, m, np.zeros_like(y), f_contact, x, cells, u_n, rho, eta,
                            dt, gravity, closure=cl, age=age)  # fmt: skip
        age = age + dt
        for name, arr in ex.fields.items():
            solver.fields[name].x.array[:] = np.ravel(arr)
        solver.assemble(dt)
        solver.solve_linear()
        solver.fields["u_n"].x.array[:] = solver.u.x.array
    assert np.abs(ex.c_p - 1).max() < 1e-9
    p = solver.p.x.array
    u = solver.u.x.array.reshape(-1, 2)
    # mesh sections inside the bed, 8 mm from its ends; 14 mm with the kernel of 8 mm, so
    # that the kernels of the grains between them stay inside the bed
    a, b = (0.048, 0.072) if closure == "paper" else (0.054, 0.066)
    at_a, at_b = np.isclose(x[:, 0], a), np.isclose(x[:, 0], b)
    inside = (x[:, 0] > a - 1e-9) & (x[:, 0] < b + 1e-9)
    e = 1 - np.pi * (d / 2) ** 2 / s**2  # the lattice's void fraction
    if closure == "paper":  # the projection's eps, per node (a kernel blurs the bed's ends)
        assert np.allclose(ex.fields["eps"][inside], e, rtol=1e-10)
    ub = grain_averages(ex.ov, x, cells, u, len(y))[:, 0]  # what each grain's drag sees
    eps_p = grain_void_fraction(y, r, 4.0, own=cl.drag_eps == "disc")
    between = (y[:, 0] > a) & (y[:, 0] < b)
    und = ub[between] / (1 - ex.beta_m[between])  # the undisturbed velocity (1 for the paper)
    if closure == "fixed-width":
        assert (ex.beta_m[between] > 0).all()
    gam = drag_gamma(eps_p[between], und, d, rho, eta)
    dpdx = rho * G - (1 - e) * gam * eta * und / (e * d**2)
    measured = p[at_a].mean() - p[at_b].mean()
    predicted = -dpdx.mean() * (b - a)
    assert measured > 0 and (ub[between] > 0).all()
    dev = measured / predicted - 1
    print(f"fixed bed: measured {measured:.5g} Pa, predicted {predicted:.5g} Pa, {dev:+.2%}")
    record_property("measured", f"{dev:+.2%}")
    assert measured == pytest.approx(predicted, rel=0.03)


def test_free_surface_traction_acts_on_the_fluid_share_only():
    """With the grain exchange, the free-surface traction of -int p div u_t acts on the fluid's
    share: -(1 - phi) p n. A uniform pressure c (no gradient, no flow) on a free surface loads
    its nodes with -c int phi_i n ds where no grain covers them (phi = 0) and with nothing
    where a grain covers them all (phi = 1); a node covered by a grain in air has no inertia
    left to resist that load (docs/coupling.md, the fine-mesh blow-up)."""
    from mpi4py import MPI

    import dolfinx
    import ufl

    from pfemdem_fenicsx import forms
    from pfemdem_fenicsx.pfem.polygons import polygon_mesh
    from pfemdem_fenicsx.tags import Boundary as B

    comm = MPI.COMM_SELF
    msh, ft = polygon_mesh(
        comm, [[0, 0], [1, 0], [1, 0.5], [0, 0.5]], [B.WALL, B.WALL, B.FREE_SURFACE, B.WALL], 0.1
    )
    V = dolfinx.fem.functionspace(msh, ("Lagrange", 1, (2,)))
    Q = dolfinx.fem.functionspace(msh, ("Lagrange", 1))
    u, u_n, v, f, v_hat, q = (dolfinx.fem.Function(V) for _ in range(6))
    p, eps, K, phi, kappa = (dolfinx.fem.Function(Q) for _ in range(5))
    c = 1234.0
    p.x.array[:] = c
    eps.x.array[:] = 1.0
    ut, pt = ufl.TestFunctions(ufl.MixedFunctionSpace(V, Q))
    dx = ufl.Measure("dx", domain=msh)
    ds = ufl.Measure("ds", domain=msh, subdomain_data=ft)
    lumped = ufl.Measure("dx", domain=msh, metadata={"quadrature_rule": "vertex"})
    const = {
        k: dolfinx.fem.Constant(msh, val) for k, val in (("rho", 1e3), ("eta", 1e-3), ("dt", 1e-3))
    }
    F = forms.vans_form(
        u, p, ut, pt, u_n=u_n, eps=eps, v=v, f=f, g=ufl.as_vector([0.0, 0.0]), dx=dx,
        exchange=(K, v_hat, phi, q, kappa), dx_lumped=lumped,
        ds_outflow=ds(int(B.FREE_SURFACE)), **const,
    )  # fmt: skip
    F_u = ufl.extract_blocks(F)[0]
    xq = Q.tabulate_dof_coordinates()
    on_top = np.flatnonzero(np.isclose(xq[:, 1], 0.5))
    dofs = on_top[(xq[on_top, 0] > 1e-9) & (xq[on_top, 0] < 1 - 1e-9)]  # off the walls
    assert np.array_equal(V.dofmap.list, Q.dofmap.list) and len(dofs) >= 5
    loads = {}
    for share in (0.0, 1.0):
        phi.x.array[:] = share
        r = dolfinx.fem.assemble_vector(dolfinx.fem.form(F_u)).array.reshape(-1, 2)
        loads[share] = r[dofs]
    # uncovered: the traction -c n of the free surface (n = +y), summing to -c times its
    # length less the halves of the two end edges, which belong to the wall corners' nodes
    xs = np.sort(xq[on_top, 0])
    length = 1.0 - 0.5 * ((xs[1] - xs[0]) + (xs[-1] - xs[-2]))
    assert np.abs(loads[0.0][:, 0]).max() < 1e-9 * c
    assert loads[0.0][:, 1].max() < 0
    assert -loads[0.0][:, 1].sum() == pytest.approx(c * length, rel=1e-10)
    # covered: nothing
    assert np.abs(loads[1.0]).max() < 1e-9 * c
