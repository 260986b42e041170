"""The coupled PFEM-DEM step. Newton's third law over a step, the stability of the
semi-implicit drag where the explicit one fails (h < d), and the dam break with grains."""

from dataclasses import replace
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest

from pfemdem_fenicsx.case import CaseError, case_from_dict, load_case
from pfemdem_fenicsx.coupling.exchange import fluid_force_on_grains, force_on_fluid, grain_exchange
from pfemdem_fenicsx.io import read_csv
from pfemdem_fenicsx.pfem import alpha_shape
from pfemdem_fenicsx.run.loop import run_case

ROOT = Path(__file__).resolve().parents[1]
D = 2.7e-3  # grain diameter of the dam break (radius 1.35 mm)


def unstructured_mesh(n: int, seed: int = 0):
    """Delaunay triangulation of a jittered grid on the unit square."""
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(seed)
    s = np.linspace(0, 1, n + 1)
    X, Y = np.meshgrid(s, s)
    x = np.column_stack([X.ravel(), Y.ravel()])
    inner = (x > 0).all(axis=1) & (x < 1).all(axis=1)
    x[inner] += rng.uniform(-0.3, 0.3, (inner.sum(), 2)) / n
    return x, Delaunay(x).simplices


def assembled_exchange(solver, u, p, drop_surface_term=False):
    """The grains' part of the momentum residual the solver assembles at the state (u, p):
    the residual A x - b with the exchange fields as set, less the same with K = phi = 0
    (the only momentum terms they enter), summed over the velocity rows of each component:
    minus the force the fluid receives from the grains. ``drop_surface_term``: also take
    away int_free phi p n (a test-local form), to show the check would miss it."""
    import dolfinx
    import ufl

    from pfemdem_fenicsx.tags import Boundary as B

    def residual():
        solver.assemble(1e-3)
        system = solver.system
        w = system.x.array.reshape(-1, 3)
        w[:, :2], w[:, 2] = u, p
        r = system.b.duplicate()
        system.A.mult(system.x, r)
        r.axpy(-1.0, system.b)
        out = r.array.reshape(-1, 3)[:, :2].sum(axis=0)
        r.destroy()
        return out

    full = residual()
    saved = {k: solver.fields[k].x.array.copy() for k in ("K", "phi")}
    for k in saved:
        solver.fields[k].x.array[:] = 0.0
    without = residual()
    for k, v in saved.items():
        solver.fields[k].x.array[:] = v
    exchange = full - without
    if drop_surface_term:
        msh, ft = solver.msh, solver.facet_tags
        ds = ufl.Measure("ds", domain=msh, subdomain_data=ft)
        pf, phi = dolfinx.fem.Function(solver.Q), solver.fields["phi"]
        pf.x.array[:] = p
        n = ufl.FacetNormal(msh)
        free = ds(int(B.FREE_SURFACE))
        term = [
            dolfinx.fem.assemble_scalar(dolfinx.fem.form(phi * pf * n[k] * free)) for k in (0, 1)
        ]
        exchange = exchange - np.array(term)
    return exchange


@pytest.mark.parametrize(
    "scheme, closure",
    [
        ("semi-implicit", "paper"),
        ("explicit", "paper"),
        ("semi-implicit", "fixed-width"),
        ("semi-implicit", "fixed-width, volume 0.8"),
    ],
)
@pytest.mark.parametrize("n", [6, 60])
def test_third_law_holds_against_the_assembled_fluid_residual(scheme, closure, n, record_property):
    """Newton's third law between the phases, against the vector dolfinx assembles: the
    force the fluid's momentum equation receives from the grains (drag with vertex
    quadrature, the pressure share, and the free-surface term phi p n of ``forms.vans_form``)
    is minus the sum of the forces ``coupling.fluid_force_on_grains`` gives the grains, to
    round-off (measured 0.6-2.8e-14 of sum |F|; asserted 1e-12), for any fluid state, on meshes
    coarser (n = 6) and finer (n = 60) than the grains, with grains cut by the free surface.
    Leaving the free-surface term out of either side breaks it by far more than the bound
    (the grains' side without it; the fluid's with a test-local copy of the term removed).
    The same with the fixed-width closure (kernel of 8 radii, cut by the walls and
    the free surface, with the self-induced correction), and with the grains' volume scaled
    by 0.8 (``coupling.volume_factor``)."""
    from pfemdem_fenicsx.coupling.closure import PAPER, Closure
    from pfemdem_fenicsx.coupling.exchange import surface_loads
    from pfemdem_fenicsx.fluid.settings import FluidProperties, SolverSettings
    from pfemdem_fenicsx.fluid.solver import FluidSolver
    from pfemdem_fenicsx.pfem.polygons import rectangle_mesh
    from pfemdem_fenicsx.tags import Boundary as B

    comm = MPI.COMM_SELF
    msh, ft = rectangle_mesh(comm, [0, 0], [1, 0.5], [2 * n, n],
                             [B.WALL, B.WALL, B.FREE_SURFACE, B.WALL])  # fmt: skip
    settings = SolverSettings(kind="mumps", grain_exchange=True, explicit_drag=scheme == "explicit")
    solver = FluidSolver(comm, FluidProperties(1000.0, 1e-3, (0.0, -9.81)), settings)
    solver.set_mesh(msh, ft)
    x = solver.Q.tabulate_dof_coordinates()[:, :2]
    cells = alpha_shape.orient(x, solver.Q.dofmap.list.astype(np.int64))
    edges, _ = alpha_shape.boundary_edges(cells)
    surface = edges[np.isclose(x[edges, 1], 0.5).all(axis=1)]  # fluid on their left
    rng = np.random.default_rng(n)
    y, r = [], []
    while len(y) < 40:  # test set-up: non-overlapping discs, some cut by the surface y = 0.5
        c, rc = np.array([rng.uniform(0.1, 0.9), rng.uniform(0.05, 0.55)]), rng.uniform(0.01, 0.05)
        if all(np.hypot(*(c - q)) > rc + rq for q, rq in zip(y, r)):
            y.append(c)
            r.append(rc)
    y, r = np.array(y), np.array(r)
    k = len(y)
    m = 2500 * np.pi * r**2
    u_n, u = rng.normal(size=(2, len(x), 2))
    p = rng.normal(size=len(x)) * 100
    ex = grain_exchange(
        y, r, m, rng.normal(size=(k, 2)), rng.normal(size=(k, 2)), x, cells, u_n,
        1000.0, 1e-3, 1e-3, [0.0, -9.81],
        closure=replace(PAPER if closure == "paper" else
                        Closure(8.0, volume_factor=0.8 if "0.8" in closure else 1.0),
                        scheme=scheme),
        age=np.full(k, 0.01),
    )  # fmt: skip
    for name, arr in ex.fields.items():
        solver.fields[name].x.array[:] = np.ravel(arr)
    solver.fields["u_n"].x.array[:] = u_n.ravel()
    u_drag = u_n if scheme == "explicit" else u
    F = fluid_force_on_grains(ex, x, cells, u_drag, p, surface=surface)
    scale = np.abs(F).sum()
    assert scale > 1.0 and (ex.fields["phi"][np.unique(surface)] > 0).any()  # a real exchange
    gap = np.abs(assembled_exchange(solver, u, p) - F.sum(axis=0)).max()
    print(f"{scheme}, n = {n}: third-law mismatch {gap / scale:.2e} of sum |F|")
    record_property("measured", f"{gap / scale:.0e}")
    assert gap < 1e-12 * scale
    # the free-surface term counts: without it on either side the balance is off by far
    # more than the bound (measured 6e-4 to 1.4e-3 of sum |F|)
    missing = np.abs(surface_loads(x, surface, p) * ex.fields["phi"][:, None]).sum()
    assert missing > 1e-6 * scale
    F_without = fluid_force_on_grains(ex, x, cells, u_drag, p)  # the grains' side without it
    off = np.abs(assembled_exchange(solver, u, p) - F_without.sum(axis=0)).max()
    fluid_without = assembled_exchange(solver, u, p, drop_surface_term=True)
    off_fluid = np.abs(fluid_without - F.sum(axis=0)).max()
    print(f"  without the surface term: grains {off / scale:.1e}, fluid {off_fluid / scale:.1e}")
    assert off > 1e-6 * scale and off_fluid > 1e-6 * scale
    # the run's own diagnostic (numpy) agrees with the assembled vector
    diagnostic = force_on_fluid(ex, x, cells, u_drag, p, surface=surface)
    assert np.abs(diagnostic + F.sum(axis=0)).max() < 1e-12 * scale
    # the semi-implicit coefficient never exceeds the grain's m / dt, however strong the drag
    if scheme == "semi-implicit":
        assert (ex.K_p <= m / 1e-3 * (1 + 1e-12)).all()
        assert ((ex.c_p > 0) & (ex.c_p <= 1)).all()
    solver.destroy()


def settling_grains(h: float, dt: float, scheme: str, closure=None):
    from pfemdem_fenicsx.dem.grains import Grains
    from pfemdem_fenicsx.fluid.settings import FluidProperties, SolverSettings
    from pfemdem_fenicsx.fluid.solver import FluidSolver
    from pfemdem_fenicsx.pfem.polygons import rectangle_mesh
    from pfemdem_fenicsx.run.verification import march_fixed_mesh
    from pfemdem_fenicsx.tags import Boundary as B

    W = 0.02
    msh, ft = rectangle_mesh(
        MPI.COMM_SELF, [-W / 2, 0], [W / 2, W], [round(W / h)] * 2,
        [B.WALL, B.WALL, B.FREE_SURFACE, B.WALL],
    )  # fmt: skip
    solver = FluidSolver(
        MPI.COMM_SELF,
        FluidProperties(1000.0, 1e-3, (0.0, -9.81)),
        SolverSettings(kind="mumps", grain_exchange=True, explicit_drag=scheme == "explicit"),
    )
    solver.set_mesh(msh, ft)
    centres = [[-0.004, 0.012], [0.0, 0.012], [0.004, 0.012], [-0.002, 0.0085], [0.002, 0.0085]]
    g = Grains.discs(centres, D / 2, 2500.0)
    from pfemdem_fenicsx.coupling.closure import PAPER

    rows = march_fixed_mesh(
        solver, g, dt, 30, np.array([0.0, -9.81]), closure=replace(closure or PAPER, scheme=scheme)
    )
    solver.destroy()
    return rows


def test_semi_implicit_drag_is_stable_where_the_explicit_one_diverges(record_property):
    """Five glass grains settling in water on a mesh with h = d/4, so that
    elements are fully covered (eps = eps_min). At the fluid's time step (1 ms) the
    semi-implicit scheme of eqs (20)-(21) runs 30 steps with speeds bounded by free fall
    (g t = 0.3 m/s), with the paper's closure and with the fixed-width one; the
    explicit (lagged) drag exceeds 1e3 m/s within the same steps. On a mesh coarser than the
    grains (h = 4d) both are stable: the failure is the covered elements', as section 4.6
    says."""
    from pfemdem_fenicsx.coupling.closure import Closure

    fine = D / 4
    for closure in (None, Closure()):
        semi = settling_grains(fine, 1e-3, "semi-implicit", closure)
        assert len(semi) == 30 and not semi[-1]["blown_up"]
        assert max(r["fluid_max_speed"] for r in semi) < 0.3
        assert max(r["grain_max_speed"] for r in semi) < 0.3
    expl = settling_grains(fine, 1e-3, "explicit")
    record_property(
        "measured",
        f"semi-implicit {max(r['grain_max_speed'] for r in semi):.2f} m/s; "
        f"explicit blew up at step {len(expl)}",
    )
    assert expl[-1]["blown_up"] and len(expl) < 30
    coarse = settling_grains(4 * D, 1e-3, "explicit")
    assert len(coarse) == 30 and not coarse[-1]["blown_up"]


def test_coupled_case_sections_are_checked():
    base = load_case(ROOT / "cases" / "demo.toml")
    assert (
        base.grains is not None
        and base.pfem is not None
        and base.coupling.scheme == "semi-implicit"
    )
    from dataclasses import asdict

    data = {k: v for k, v in asdict(base).items() if v is not None and k != "source"}
    data["coupling"]["scheme"] = "lagged"
    data["coupling"]["eps_min"] = 0.0
    with pytest.raises(CaseError) as e:
        case_from_dict(data)
    text = str(e.value)
    assert "coupling.scheme" in text and "coupling.eps_min" in text
    # grains in a fluid on a fixed mesh: not a coupled run this code makes
    data = {k: v for k, v in asdict(base).items() if v is not None and k not in ("source", "pfem")}
    data["domain"] = {"shape": "polygon", "vertices": [[0, 0], [1, 0], [0, 1]],
                      "boundaries": ["wall"] * 3}  # fmt: skip
    data["mesh"] = {"h": 0.1}
    with pytest.raises(CaseError, match="need \\[pfem\\]"):
        case_from_dict(data)


@pytest.mark.slow
@pytest.mark.mpi
def test_dam_break_with_grains_until_the_far_wall(tmp_path, record_property):
    """The dam break with 279 grains to t = 0.25 s, with the
    volume measured, not steered (``pfem.volume_correction = false``). The fluid front
    leads the grain front along the floor at every output once the gate is open (T > 1;
    to the fluid front's resolution h_min),
    both advance, the water reaches the far wall (Z = 4) and the grains have left the
    column. Until the water reaches the far wall the fluid volume (mesh area minus immersed
    grain area) loses less than the paper's 2.5% (its section 5.1; measured 1.1% on one
    rank, and 1.5% by 0.25 s). The exchange obeys Newton's third law at every step (round-
    off: measured 9e-16, asserted 1e-13); no grain leaves the tank and overlaps stay below
    1% of the radius (measured 1e-3)."""
    case = load_case(
        ROOT / "cases" / "dam_break_grains.toml",
        ["time.end=0.25", "output.png=false", "output.vtk=false", "output.every=10",
         "pfem.volume_correction=false"],
    )  # fmt: skip
    out = MPI.COMM_WORLD.bcast(tmp_path / "db", root=0)
    run_case(case, out, MPI.COMM_WORLD)
    MPI.COMM_WORLD.barrier()
    m = read_csv(out / "metrics.csv")
    open_ = m["T"] > 1.0
    # to the fluid front's resolution, h_min / a: at the first output after the opening
    # both fronts are still at the gate (the fixed-width closure: Z 1.047 against 1.065)
    res = case.pfem.h_min / case.metrics.front_length
    assert (m["Z"][open_] >= m["Z_grain"][open_] - res).all()
    assert m["Z"].max() > 3.9 and m["Z_grain"][-1] > 2.0
    far = int(np.argmax(m["Z"] > 3.9))  # the first output with the water at the far wall
    loss = -m["fluid_volume_change"][: far + 1].min()
    record_property("measured", f"volume lost by the far wall {loss:.2%}")
    assert loss < 0.025
    assert (m["area_correction"] == 0).all()  # nothing given back
    assert m["third_law_error"].max() < 1e-13
    assert m["max_overlap"].max() < 0.01 * case.grains.radius
    if MPI.COMM_WORLD.rank == 0:
        g = np.load(out / "grains_final.npz")
        lo, hi = g["y"] - g["r"][:, None], g["y"] + g["r"][:, None]
        tol = 0.01 * case.grains.radius
        assert lo[:, 0].min() > -tol and hi[:, 0].max() < 0.2 + tol and lo[:, 1].min() > -tol


@pytest.mark.slow
def test_dam_break_with_grains_to_one_second_without_filling_air(tmp_path, record_property):
    """The dam break with 279 grains to t = 1 s, through the impact on the far
    wall and the splash, as the case runs it: ``pfem.fill_air = false`` (with the plain alpha
    shape the fluid area grows without bound from about 0.5 s) and ``pfem.volume_correction``,
    which gives back each step what the alpha shape's cuts and the wall projection removed.
    Tested on what the correction gives back: the area budget of metrics.csv closes with it
    (round-off, 1e-9), it is a gain of a few percent of the area (what the remeshing removes
    over the impact and the splash: measured 1.6% with the bump kernel, 2.7% with the
    top-hat and 3.5% with an earlier code, the splash differing run to run; asserted
    0.8-7%, half the smallest and twice the largest), and the fluid volume it aims at is held
    (measured within 0.08%; asserted 0.12%). The fluid front leads the grain front until the
    water reaches the far wall (to the fluid front's resolution h_min), Newton's third law
    holds at every step and no grain leaves the tank."""
    case = load_case(
        ROOT / "cases" / "dam_break_grains.toml",
        ["output.png=false", "output.vtk=false"],  # the case: fill_air = false, to 1 s
    )
    out = MPI.COMM_WORLD.bcast(tmp_path / "db1", root=0)
    run_case(case, out, MPI.COMM_WORLD)
    MPI.COMM_WORLD.barrier()
    m = read_csv(out / "metrics.csv")
    assert m["t"][-1] == pytest.approx(1.0)
    before = (m["T"] > 1.0) & (m["Z"] < 3.9)
    # to the fluid front's resolution, h_min / a: at the first output after the opening
    # both fronts are still at the gate (the fixed-width closure: Z 1.047 against 1.062)
    res = case.pfem.h_min / case.metrics.front_length
    assert before.sum() > 5 and (m["Z"][before] >= m["Z_grain"][before] - res).all()
    budget = sum(m[f"area_{k}"] for k in ("advection", "walls", "alpha", "adaptation"))
    assert np.allclose(budget + m["area_correction"], m["area_change"], rtol=0, atol=1e-9)
    given, held = m["area_correction"][-1], np.abs(m["fluid_volume_change"]).max()
    record_property("measured", f"given back {given:.2%}, volume held to {held:.3%}")
    assert 0.008 < given < 0.07
    assert held < 0.0012
    assert m["third_law_error"].max() < 1e-13
    g = np.load(out / "grains_final.npz")
    lo, hi = g["y"] - g["r"][:, None], g["y"] + g["r"][:, None]
    tol = 0.01 * case.grains.radius
    assert lo[:, 0].min() > -tol and hi[:, 0].max() < 0.2 + tol and lo[:, 1].min() > -tol


@pytest.mark.slow
def test_landslide_into_water_raises_a_wave(tmp_path, record_property):
    """A dry granular column collapses into a 4 cm water bed (cases/landslide_water.toml,
    to 0.3 s), its volume measured, not steered (``pfem.volume_correction = false``).
    Newton's third law holds at every step to round-off (measured 7e-16, asserted 1e-13),
    also while the grains only graze the water (their forces are then 1e-16 N; measured
    against the buoyancy of all grains, not against those forces); the fluid loses less
    than 0.5% of its volume (measured 0.20%); the grains enter
    the water and stay in the tank; the water they push rises into a wave more than half
    as high as the bed is deep (the full run: A / h0 = 0.79, crest speed within 2% of
    sqrt(g (h0 + A)), cases/landslide_study.py)."""
    case = load_case(
        ROOT / "cases" / "landslide_water.toml",
        [
            "time.end=0.3",
            "output.png=false",
            "output.vtk=false",
            "output.every=10",
            "pfem.volume_correction=false",
        ],
    )
    out = tmp_path / "ls"
    run_case(case, out, MPI.COMM_WORLD)
    m = read_csv(out / "metrics.csv")
    h0 = 0.04
    loss = -m["fluid_volume_change"].min()
    record_property("measured", f"volume lost {loss:.2%}, wave {m['top_height'][-1] / h0:.2f} h0")
    assert m["third_law_error"].max() < 1e-13
    assert loss < 0.005 and m["fluid_volume_change"].max() < 1e-3
    assert m["top_height"][0] == pytest.approx(h0, abs=1e-9)
    assert m["top_height"][-1] > 1.5 * h0
    g = np.load(out / "grains_final.npz")
    lo, hi = g["y"] - g["r"][:, None], g["y"] + g["r"][:, None]
    tol = 0.01 * case.grains.radius
    assert lo[:, 0].min() > -tol and hi[:, 0].max() < 1.0 + tol and lo[:, 1].min() > -tol
    assert hi[:, 0].max() > 0.06 + 0.05  # the front ran 5 cm into the water


@pytest.mark.slow
def test_fine_mesh_grains_dam_break_stays_bounded(tmp_path):
    """At twice the default resolution (h_min = 0.75 mm = r / 1.8), with the default
    eps_min = 1e-8, the grains dam break stays sound to t = 0.15 s: the kinetic energy stays
    below the energy the column had to give (its potential energy at the start; the grains'
    own is 2% of it, hence the 1.1), and the time step never collapses towards dt_min
    (measured: at least 5.8e-5 s). Until the free-surface traction acted on the fluid's
    share (1 - phi) only (``forms.vans_form``), free-surface nodes covered by a grain that
    was mostly in air had no inertia and a weak drag, and the traction of the free-surface
    pressure drove them to km/s near t = 0.1 s (dt at dt_min = 1e-6 s)."""
    case = load_case(
        ROOT / "cases" / "dam_break_grains.toml",
        [
            "pfem.h_min=0.00075",
            "pfem.h_max=0.002025",
            "time.end=0.15",
            "output.png=false",
            "output.vtk=false",
            "output.every=1",
        ],
    )
    out = MPI.COMM_WORLD.bcast(tmp_path / "fine", root=0)
    run_case(case, out, MPI.COMM_WORLD)
    m = read_csv(out / "metrics.csv")
    assert m["t"][-1] == pytest.approx(0.15)
    assert m["kinetic_energy"].max() < 1.1 * m["potential_energy"][0]
    assert m["dt"][1:-1].min() > 2e-5
