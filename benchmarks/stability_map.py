"""Where the methods fail: the largest stable step of the coupling, the PFEM step and the grains'
sub-steps, each over a grid, written to benchmarks/results/stability_<what>.csv with a chart
beside it; the full map's are copied into docs/data and docs/img (docs/stability.md).

    .venv/bin/python benchmarks/stability_map.py --what coupling|pfem|grains|all [--quick]

coupling
    Five glass-like grains (d = 2.7 mm) settling in water on fixed structured meshes
    (``verification.march_fixed_mesh``), over h/d, the density ratio, the drag's scheme and the
    closure. A step dt is stable when 30 steps run with no speed above ten times the settling
    scale sqrt((s - 1) g d) (s = rho_s / rho_f). The largest stable dt is bisected on a log
    scale between 1e-12 s and 50 ms (fifty times the dam break's largest step) to a factor 1.3.
    Beside it: the fluid's own step at CFL 0.5 on that scale, and the explicit drag's
    relaxation time m / beta of the slowest-relaxing grain at rest.
pfem
    The water dam break (to T = 2, before the front meets the far wall) and the sloshing tank
    (cases/sloshing_tank.toml, one period), each on a uniform mesh and the case's graded
    one, for alpha in {1.1, 1.2, 1.4, 1.8}: the largest stable CFL number of the
    particles' advection, bisected between 0.1 and 8 to a factor 1.15. A run is stable when,
    to its end, no element inverts (the solver stops), the area stays within 2% of the
    start's, and the free surface neither tears a hole (a boundary loop inside the fluid)
    nor fills air (a sloshing tank's surface points more than 3 h above the analytic
    surface). ``first_failure`` names the test that failed first above the limit.
grains
    A dense flow (the dry collapse of a 300-grain column, a = 2) and a fast one (a block of
    grains sliding down a 45-degree slope into the floor at 5.4 m/s, the Lituya slide's
    140 m/s at the Froude scale of the 1:675 model). The grains' sub-step length is swept
    by the rule's fraction; for each the largest overlap over the run (against the contact
    tolerance, 1e-3 r), pass-through (a centre beyond a wall or two centres closer than
    their larger radius) and the flow's result (runout; the rebound height) are measured.
    ``ratio_max_stable`` is the largest v dt / d_min (for the relative rule, the relative
    displacement) that passes; ``ratio_rule`` the code's default (0.1).
"""

from __future__ import annotations

import argparse
import copy
import csv
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.dem.contacts import max_overlap
from pfemdem_fenicsx.dem.grains import Grains
from pfemdem_fenicsx.dem.step import ContactLaw, advance

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
G = 9.81


def log(msg: str) -> None:
    print(msg, flush=True)


def write_csv(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = list(rows[0])
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def bisect_log(stable, lo: float, hi: float, factor: float) -> tuple[float, bool]:
    """The largest value in [lo, hi] that ``stable`` passes, on a log scale to ``factor``;
    (hi, True) when hi passes, (0, False) when lo fails."""
    if stable(hi):
        return hi, True
    if not stable(lo):
        return 0.0, False
    a, b = math.log(lo), math.log(hi)
    while b - a > math.log(factor):
        m = 0.5 * (a + b)
        a, b = (m, b) if stable(math.exp(m)) else (a, m)
    return math.exp(a), False


# -- coupling ----------------------------------------------------------------------------------
D = 2.7e-3
CENTRES = [[-0.004, 0.012], [0.0, 0.012], [0.004, 0.012], [-0.002, 0.0085], [0.002, 0.0085]]
DT_LO, DT_HI = 1e-12, 5e-2
H_OVER_D = [0.125, 0.25, 0.5, 1.0, 2.0, 4.0]
DENSITY_RATIOS = [1.01, 1.2, 2.65, 8.0]


def _closures():
    from pfemdem_fenicsx import coupling

    return {"paper": coupling.PAPER, "default": coupling.Closure()}


def settling_scale(ratio: float) -> float:
    """sqrt((s - 1) g d): the settling speed's scale at high grain Reynolds number."""
    return math.sqrt((ratio - 1.0) * G * D)


class CouplingCase:
    """Five grains in a water tank 20 mm wide on a structured mesh of h = h_over_d d; the
    tank's walls hold the grains (at the largest steps they reach the floor within the 30
    steps)."""

    def __init__(self, h_over_d: float, ratio: float, scheme: str, closure: str):
        self.h, self.ratio, self.scheme = h_over_d * D, ratio, scheme
        self.closure = replace(_closures()[closure], scheme=scheme)
        self.bound = 10.0 * settling_scale(ratio)

    def solver(self):
        from pfemdem_fenicsx.fluid.settings import FluidProperties, SolverSettings
        from pfemdem_fenicsx.fluid.solver import FluidSolver
        from pfemdem_fenicsx.pfem.polygons import rectangle_mesh
        from pfemdem_fenicsx.tags import Boundary as B

        W = 0.02
        msh, ft = rectangle_mesh(MPI.COMM_SELF, [-W / 2, 0], [W / 2, W], [round(W / self.h)] * 2,
                                 [B.WALL, B.WALL, B.FREE_SURFACE, B.WALL])  # fmt: skip
        s = FluidSolver(
            MPI.COMM_SELF,
            FluidProperties(1000.0, 1e-3, (0.0, -G)),
            SolverSettings(
                kind="mumps", grain_exchange=True, explicit_drag=self.scheme == "explicit"
            ),
        )
        s.set_mesh(msh, ft)
        return s

    def grains(self) -> Grains:
        return Grains.discs(CENTRES, D / 2, 1000.0 * self.ratio)

    def stable(self, dt: float) -> bool:
        from pfemdem_fenicsx.run.verification import march_fixed_mesh

        s = self.solver()
        tank = _walls([[[-0.01, 0.03], [-0.01, 0.0], [0.01, 0.0], [0.01, 0.03]]])
        rows = march_fixed_mesh(s, self.grains(), dt, 30, np.array([0.0, -G]), walls=tank,
                                blow_up=self.bound, closure=self.closure)  # fmt: skip
        s.destroy()
        return len(rows) == 30 and not rows[-1]["blown_up"]

    def relaxation_times(self) -> tuple[float, float]:
        """At rest on this mesh: the smallest m / beta over the grains (the explicit drag's
        relaxation time for a grain alone) and the smallest rho_f eps / K over the nodes (the
        same for the fluid the drag acts on, which on a mesh finer than the grains holds
        little mass: eps is small where a grain covers the node)."""
        from pfemdem_fenicsx import coupling

        s = self.solver()
        x = s.Q.tabulate_dof_coordinates()[:, : s.gdim]
        g = self.grains()
        ex = coupling.grain_exchange(g.y, g.r, g.m, g.v, np.zeros_like(g.v), x, s.Q.dofmap.list,
                                     np.zeros_like(x), 1000.0, 1e-3, 1e-4, np.array([0.0, -G]),
                                     closure=self.closure)  # fmt: skip
        s.destroy()
        eps, K = np.asarray(ex.fields["eps"]).ravel(), np.asarray(ex.fields["K"]).ravel()
        fluid = float((1000.0 * eps[K > 0] / K[K > 0]).min()) if (K > 0).any() else np.inf
        return float((g.m / ex.beta).min()), fluid


def coupling_map(quick: bool) -> list[dict]:
    hs = [0.25, 1.0, 4.0] if quick else H_OVER_D
    ratios = [1.2, 2.65] if quick else DENSITY_RATIOS
    rows = []
    for closure in ("paper", "default"):
        for ratio in ratios:
            for f in hs:
                for scheme in ("semi-implicit", "explicit"):
                    t0 = time.perf_counter()
                    case = CouplingCase(f, ratio, scheme, closure)
                    dt, capped = bisect_log(case.stable, DT_LO, DT_HI, 1.3)
                    grain, fluid = case.relaxation_times()
                    row = {"h_over_d": f, "density_ratio": ratio, "scheme": scheme,
                           "closure": closure, "dt_max_stable": dt,
                           "dt_fluid": 0.5 * f * D / settling_scale(ratio),
                           "dt_relaxation": grain, "dt_relaxation_fluid": fluid,
                           "reached_dt_tried": int(capped), "dt_tried": DT_HI}  # fmt: skip
                    rows.append(row)
                    shown = f">= {dt:.3g}" if capped else f"{dt:.3g}"
                    log(f"  coupling {closure:7s} s = {ratio:4g} h/d = {f:5g} {scheme:13s}: "
                        f"dt_max {shown} s (fluid's step {row['dt_fluid']:.2g}, m/beta "
                        f"{grain:.2g}, rho eps / K {fluid:.2g}; "
                        f"{time.perf_counter() - t0:.1f} s)")  # fmt: skip
    return rows


# -- PFEM step --------------------------------------------------------------------------------
ALPHAS = [1.1, 1.2, 1.4, 1.8]
AREA_BOUND = 0.02  # largest |area change| over the run
#: case file and end (s): the dam break to T = 2 (before the front reaches the far wall, so
#: that no air pocket is physical), the sloshing tank over one period
PFEM_CASES = {
    "dam_break": ("dam_break_water.toml", 2.0 / math.sqrt(2 * G / 0.05715)),
    "sloshing": ("sloshing_tank.toml", 0.5285),
}
CFL_LO, CFL_HI = 0.25, 8.0


class PFEMRun:
    def __init__(self, name: str, alpha: float, mesh: str, scratch: Path):
        from pfemdem_fenicsx.case import load_case

        self.name, self.alpha, self.mesh, self.scratch = name, alpha, mesh, scratch
        file, self.end = PFEM_CASES[name]
        base = load_case(ROOT / "cases" / file)
        self.h_min = base.pfem.h_min
        # the step's cap scales with the CFL number, so that the whole run's steps do (the
        # first steps from rest are the cap's)
        self.dt_max_per_cfl = base.pfem.dt_max / base.pfem.cfl
        self.file, self.h_max = file, base.pfem.h_max if mesh == "graded" else base.pfem.h_min
        self.failures: dict[float, str] = {}

    def __call__(self, cfl: float) -> bool:
        """Stable at this CFL: to the end, no element inverted, the area within AREA_BOUND,
        no hole, no solver failure; otherwise ``failures[cfl]`` names what failed first. The
        tests are made after every step, and the run stops at the first failure (as a
        signal would stop it: the run's own stop request)."""
        import signal

        from pfemdem_fenicsx.case import load_case
        from pfemdem_fenicsx.errors import SimulationError
        from pfemdem_fenicsx.pfem import alpha_shape
        from pfemdem_fenicsx.run import loop
        from pfemdem_fenicsx.run.clock import RunInterrupted

        dt_max = cfl * self.dt_max_per_cfl
        sets = [f"pfem.alpha={self.alpha}", f"pfem.cfl={cfl}", f"pfem.dt_max={dt_max}",
                f"pfem.h_max={self.h_max}", f"time.end={self.end}", "output.every=1000000",
                "output.vtk=false", "output.png=false", "output.progress_every=0",
                "output.checkpoint_minutes=0"]  # fmt: skip
        out = self.scratch / f"{self.name}_{self.mesh}_{self.alpha}_{cfl:.4f}"
        failed: list[str] = []
        original = loop.PFEMRun.end_of_step

        def end_of_step(run) -> None:
            cloud = run.cloud  # its first output, before the first step, set area0
            change = cloud.budget.last_area / cloud.area0 - 1 if cloud.area0 else 0.0
            for test, bad in (
                ("inverted", cloud.inverted > 0),
                ("area", abs(change) > AREA_BOUND),
                ("hole", alpha_shape.n_holes(cloud.tri.cells, cloud.parts.n) > 0),
            ):
                if bad and not failed:
                    failed.append(test)
                    run.clock.stop.signum = signal.SIGTERM
            original(run)

        loop.PFEMRun.end_of_step = end_of_step
        try:
            loop.run_case(load_case(ROOT / "cases" / self.file, sets), out, MPI.COMM_SELF)
        except RunInterrupted:
            pass
        except SimulationError:
            failed.append("solver")
        finally:
            loop.PFEMRun.end_of_step = original
        if failed:
            self.failures[cfl] = failed[0]
        return not failed


def pfem_map(quick: bool) -> list[dict]:
    import tempfile

    alphas = [1.2, 1.8] if quick else ALPHAS
    meshes = ["graded"] if quick else ["uniform", "graded"]
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        for name in PFEM_CASES:
            for mesh in meshes:
                for alpha in alphas:
                    t0 = time.perf_counter()
                    run = PFEMRun(name, alpha, mesh, Path(scratch))
                    cfl, capped = bisect_log(run, CFL_LO, CFL_HI, 1.25)
                    above = sorted(c for c in run.failures if c > cfl)
                    first = run.failures[above[0]] if above else "none"
                    rows.append({"case": name, "alpha": alpha, "mesh": mesh,
                                 "cfl_max_stable": cfl, "first_failure": first,
                                 "reached_cfl_tried": int(capped), "cfl_tried": CFL_HI,
                                 "h_min": run.h_min, "h_max": run.h_max})  # fmt: skip
                    shown = f">= {cfl:.3g}" if capped else f"{cfl:.3g}"
                    log(f"  pfem {name:9s} {mesh:7s} alpha {alpha:3g}: CFL_max {shown} "
                        f"(above it: {first}; {time.perf_counter() - t0:.0f} s)")  # fmt: skip
    return rows


# -- grains ------------------------------------------------------------------------------------
OVERLAP_BOUND = 1e-2  # in r_min: ten times contacts.tolerance (see the module's docstring)
SKIN = 4.0  # the Verlet skin of both scenes, in r_min (Lituya's)


@dataclass
class GrainScene:
    name: str
    grains: Grains
    walls: object
    law: ContactLaw
    t_end: float
    dt: float  # the outer step the sub-steps divide
    result_name: str
    exact: float | None = None  # the result's analytic value, where there is one

    def result(self, g: Grains) -> float:
        if self.name == "dense":  # the centre of mass's travel over L0 = 0.06 m
            return float((g.m @ g.y[:, 0] / g.m.sum() - 0.03) / 0.06)
        return float(np.linalg.norm(g.v[0]))  # the rolling grain's speed, m/s


def _walls(polylines):
    from pfemdem_fenicsx.pfem.walls import Wall, WallSet

    return WallSet([Wall(f"w{k}", np.asarray(p, dtype=float)) for k, p in enumerate(polylines)])


def dense_scene(rule: str, seed: int = 1) -> GrainScene:
    """300 grains (d = 5 mm, polydispersity 1.2, friction 0.9) settled in a column 0.06 m
    wide (a = 2, as cases/granular_collapse_dry.toml), released at rest; 0.6 s."""
    from pfemdem_fenicsx.dem.grains import fill_polygon
    from pfemdem_fenicsx.dem.settle import settle

    region = [[0.0, 0.0], [0.06, 0.0], [0.06, 0.3], [0.0, 0.3]]
    floor, back = [[1.0, 0.0], [-0.01, 0.0]], [[0.0, 0.0], [0.0, 0.5]]
    g = fill_polygon(region, 2.5e-3, 2500.0, 1.2, count=300, seed=seed)
    law = ContactLaw(mu=0.9, mu_wall=0.9, tol=1e-3 * 2.5e-3, skin=SKIN, substep_rule=rule)
    settle(g, _walls([floor, back, [[0.06, 0.5], [0.06, 0.0]]]), np.array([0.0, -G]), law,
           5e-4, 0.02, 5.0)  # fmt: skip
    g.v[:], g.w[:], g.last_contacts = 0.0, 0.0, None
    return GrainScene("dense", g, _walls([floor, back]), law, 0.6, 0.01, "travel")


def fast_scene(rule: str, seed: int = 1) -> GrainScene:
    """One grain (d = 5 mm) shot at the floor at 45 degrees and 5.4 m/s (the Lituya slide's
    140 m/s at the Froude scale of its 1:675 model) from 20 mm up, friction 0.5. The impact
    is inelastic and the friction impulse it allows (0.5 m |v_n|) exceeds what rolling needs
    (m v_t / 3): the grain leaves it rolling at 2/3 of its tangential speed, and keeps it."""
    r = 2.5e-3
    g = Grains.discs([[0.0, 0.02 + r]], r, 2640.0)
    s = math.sqrt(0.5)
    g.v[:] = [5.4 * s, -5.4 * s]
    law = ContactLaw(mu=0.5, mu_wall=0.5, tol=1e-3 * r, skin=SKIN, substep_rule=rule)
    walls = _walls([[[0.3, 0.2], [0.3, 0.0], [-0.1, 0.0]]])
    return GrainScene("fast", g, walls, law, 0.05, 0.01, "rolling speed", exact=2 / 3 * 5.4 * s)


def _passed_through(g: Grains, walls) -> bool:
    """A centre on the far side of a wall segment (the walls are drawn with the grains on
    their right), or two centres closer than the larger radius."""
    from scipy.spatial import cKDTree

    if g.count > 1 and len(cKDTree(g.y).query_pairs(float(g.r.max()))):
        return True
    e = walls.b - walls.a
    L2 = np.einsum("sd,sd->s", e, e)
    rel = g.y[:, None, :] - walls.a[None]
    t = np.einsum("nsd,sd->ns", rel, e) / L2
    side = (rel[..., 0] * e[:, 1] - rel[..., 1] * e[:, 0]) / np.sqrt(L2)  # > 0: the right
    return bool(((t > 0) & (t < 1) & (side < 0) & (side > -4 * g.r[:, None])).any())


def run_grain_scene(scene: GrainScene, fraction: float) -> dict:
    from pfemdem_fenicsx.dem.step import relative_speed

    g = copy.deepcopy(scene.grains)
    gravity = np.array([0.0, -G])
    t, worst, ratio, through, substeps = 0.0, 0.0, 0.0, False, 0
    d_min = 2 * float(g.r.min())
    t0 = time.perf_counter()
    while t < scene.t_end - 1e-12:
        c = g.last_contacts
        if scene.law.substep_rule == "relative" and c is not None:
            speed = relative_speed(g, c)
        else:
            speed = float(np.linalg.norm(g.v, axis=1).max())
        info = advance(g, t, scene.dt, gravity, scene.walls, scene.law, fraction=fraction)
        h = scene.dt / info.substeps
        substeps += info.substeps
        ratio = max(ratio, speed * h / d_min)
        worst = max(worst, max_overlap(g, scene.walls) / float(g.r.min()))
        through = through or _passed_through(g, scene.walls)
        t += scene.dt
    return {
        "ratio": ratio,
        "overlap": worst,
        "through": through,
        "result": scene.result(g),
        "substeps": substeps,
        "wall_s": time.perf_counter() - t0,
    }


FRACTIONS = [0.025, 0.05, 0.1, 0.2, 0.4, 0.8, 1.6, 3.2, 6.4]


SEEDS = {"dense": (1, 2, 3), "fast": (1,)}  # the dense flow's overlap peak varies by packing


def grains_map(quick: bool) -> list[dict]:
    fractions = FRACTIONS[::2] if quick else FRACTIONS
    rows, detail = [], []
    for flow, build in (("dense", dense_scene), ("fast", fast_scene)):
        for rule in ("absolute", "relative"):
            scenes = [build(rule, seed) for seed in SEEDS[flow][: 1 if quick else None]]
            ref, best, first = scenes[0].exact, 0.0, ""
            for f in fractions:
                runs = [run_grain_scene(sc, f) for sc in scenes]
                m = {k: float(np.mean([r[k] for r in runs])) for k in ("ratio", "overlap",
                     "result", "substeps", "wall_s")}  # fmt: skip
                m["through"] = any(r["through"] for r in runs)
                ref = m["result"] if ref is None else ref
                ok = m["overlap"] <= OVERLAP_BOUND and not m["through"]
                if not ok and not first:
                    first = "pass-through" if m["through"] else "overlap"
                change = (m["result"] - ref) / abs(ref)
                log(f"  grains {flow:5s} {rule:8s} fraction {f:6.3f}: ratio {m['ratio']:.3g}, "
                    f"overlap {m['overlap']:.2e} r, through {m['through']}, "
                    f"{scenes[0].result_name} {m['result']:.4g} ({100 * change:+.1f}%), "
                    f"{m['substeps']:.0f} sub-steps, {m['wall_s']:.1f} s")  # fmt: skip
                detail.append({"flow": flow, "rule": rule, "fraction": f, "packings": len(runs),
                               **m, "result_change": change, "stable": ok})  # fmt: skip
                if ok and not first:
                    best = max(best, m["ratio"])
            tried = max(d["ratio"] for d in detail if d["flow"] == flow and d["rule"] == rule)
            rows.append({"flow": flow, "rule": rule, "ratio_max_stable": best, "ratio_rule": 0.1,
                         "first_failure": first or "none", "ratio_max_tried": tried})  # fmt: skip
    write_csv(RESULTS / f"stability_grains_runs{'_quick' if quick else ''}.csv", detail)
    return rows


def lituya_frame(path: str, steps: int = 5) -> list[dict]:
    """The Lituya slab from a grains frame of a run (a VTP of grains.pvd, e.g. at 15 s, the
    slide at full speed), stepped ``steps`` fluid steps of 20 ms dry with each rule at the
    case's fraction: sub-steps per step, wall time per step, the largest overlap."""
    import dataclasses

    import pyvista as pv

    from pfemdem_fenicsx.case import load_case
    from pfemdem_fenicsx.run.build import contact_law_for, walls_for

    case = load_case(ROOT / "cases" / "lituya_bay.toml")
    walls, gravity = walls_for(case), np.asarray(case.physics.gravity, dtype=float)
    f = pv.read(path)
    g0 = Grains.discs(np.asarray(f.points[:, :2]), np.asarray(f.point_data["radius"]),
                      case.grains.density)  # fmt: skip
    g0.v[:] = np.asarray(f.point_data["velocity"])[:, :2]
    rows = []
    for rule in ("absolute", "relative"):
        law = dataclasses.replace(contact_law_for(case), substep_rule=rule)
        g = dataclasses.replace(g0, y=g0.y.copy(), v=g0.v.copy(), w=g0.w.copy(),
                                neighbours=None, last_contacts=None)  # fmt: skip
        advance(g, 0.0, 0.02, gravity, walls, law, fraction=case.contacts.substep_fraction)
        n, worst, t0 = 0, 0.0, time.perf_counter()
        for _ in range(steps):
            n += advance(g, 0.0, 0.02, gravity, walls, law,
                         fraction=case.contacts.substep_fraction).substeps  # fmt: skip
            worst = max(worst, max_overlap(g, walls) / float(g.r.min()))
        row = {"rule": rule, "substeps_per_step": n / steps,
               "s_per_step": (time.perf_counter() - t0) / steps, "overlap": worst,
               "fastest": float(np.linalg.norm(g0.v, axis=1).max())}  # fmt: skip
        log(f"  Lituya frame {Path(path).name}, {rule}: {row['substeps_per_step']:.1f} sub-steps "
            f"per 20 ms step, {row['s_per_step']:.3f} s per step, largest overlap "
            f"{worst:.2e} r_min")  # fmt: skip
        rows.append(row)
    return rows


# -- charts ------------------------------------------------------------------------------------
def _plt():
    import matplotlib as mpl

    mpl.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)


def read_rows(path: Path) -> list[dict]:
    with open(path) as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for k, v in r.items():
            try:
                r[k] = float(v)
            except ValueError:
                pass
    return rows


def chart_coupling(rows: list[dict], path: Path) -> None:
    """Per closure (rows) and density ratio (columns): the largest stable dt of each scheme
    against h/d, open markers where the largest step tried passed; the fluid's step and the
    two relaxation times beside them."""
    plt = _plt()
    ratios = sorted({r["density_ratio"] for r in rows})
    closures = [c for c in ("paper", "default") if any(r["closure"] == c for r in rows)]
    size = (3.2 * len(ratios), 2.9 * len(closures))
    fig, axes = plt.subplots(len(closures), len(ratios), figsize=size, sharex=True, sharey=True,
                             squeeze=False)  # fmt: skip
    for i, closure in enumerate(closures):
        for j, ratio in enumerate(ratios):
            ax = axes[i, j]
            here = [r for r in rows if r["closure"] == closure and r["density_ratio"] == ratio]
            for scheme, c, ls in (("semi-implicit", "C0", "-"), ("explicit", "C3", "--")):
                sel = sorted(
                    (r for r in here if r["scheme"] == scheme), key=lambda r: r["h_over_d"]
                )
                x = np.array([r["h_over_d"] for r in sel])
                y = np.array([max(r["dt_max_stable"], DT_LO) for r in sel])
                capped = np.array([r["reached_dt_tried"] > 0 for r in sel], dtype=bool)
                ax.plot(x, y, ls, color=c, label=scheme)
                ax.plot(x[~capped], y[~capped], "o", color=c, ms=4)
                ax.plot(x[capped], y[capped], "^", color=c, mfc="none", ms=6)
            sel = sorted(
                (r for r in here if r["scheme"] == "explicit"), key=lambda r: r["h_over_d"]
            )
            x = [r["h_over_d"] for r in sel]
            ax.plot(
                x, [r["dt_fluid"] for r in sel], color="grey", lw=1, label="fluid's step (CFL 0.5)"
            )
            ax.plot(x, [r["dt_relaxation"] for r in sel], ":", color="k", lw=1, label="m / beta")
            ax.plot(x, [r["dt_relaxation_fluid"] for r in sel], "-.", color="C1", lw=1,
                    label="rho_f eps / K")  # fmt: skip
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xticks(H_OVER_D, ["1/8", "1/4", "1/2", "1", "2", "4"])
            ax.minorticks_off()
            ax.set_ylim(DT_LO / 2, DT_HI * 20)
            ax.set_title(f"{closure} closure, rho_s / rho_f = {ratio:g}", fontsize=8)
            if i == len(closures) - 1:
                ax.set_xlabel("h / d")
            if j == 0:
                ax.set_ylabel("largest stable dt (s)")
    axes[0, 0].legend(fontsize=6, loc="lower right")
    fig.suptitle("Coupling: largest stable step (open triangles: the largest step tried, "
                 f"{DT_HI:g} s, passed)", fontsize=9)  # fmt: skip
    _save(fig, path)


def chart_pfem(rows: list[dict], path: Path) -> None:
    plt = _plt()
    cases = list(dict.fromkeys(r["case"] for r in rows))
    fig, axes = plt.subplots(1, len(cases), figsize=(4.5 * len(cases), 3.6), sharey=True,
                             squeeze=False)  # fmt: skip
    marks = {"inverted": "x", "area": "s", "hole": "D", "solver": "*", "none": "^"}
    for ax, case in zip(axes[0], cases):
        for mesh, c, lw in (("uniform", "C0", 4), ("graded", "C2", 1.5)):
            sel = sorted((r for r in rows if r["case"] == case and r["mesh"] == mesh),
                         key=lambda r: r["alpha"])  # fmt: skip
            if not sel:
                continue
            ax.plot([r["alpha"] for r in sel], [r["cfl_max_stable"] for r in sel], "-", color=c,
                    lw=lw, alpha=0.7, label=f"{mesh} mesh")  # fmt: skip
            for r in sel:
                ax.plot(r["alpha"], r["cfl_max_stable"], marks[r["first_failure"]], color=c, ms=7,
                        mfc="none")  # fmt: skip
        ax.axhline(0.5, color="k", ls=":", lw=1, label="the cases' CFL, 0.5")
        ax.set_title(case.replace("_", " "), fontsize=9)
        ax.set_xlabel("alpha")
    for name, mk in marks.items():
        axes[0, 0].plot([], [], mk, color="grey", mfc="none", label=f"above it: {name}")
    axes[0, 0].set_ylabel("largest stable CFL")
    axes[0, 0].legend(fontsize=6)
    _save(fig, path)


def chart_grains(runs: list[dict], path: Path) -> None:
    plt = _plt()
    flows = list(dict.fromkeys(r["flow"] for r in runs))
    fig, axes = plt.subplots(1, len(flows), figsize=(4.5 * len(flows), 3.6), squeeze=False)
    for ax, flow in zip(axes[0], flows):
        for rule, c in (("absolute", "C0"), ("relative", "C2")):
            sel = [r for r in runs if r["flow"] == flow and r["rule"] == rule]
            ax.plot([r["ratio"] for r in sel], [max(r["overlap"], 1e-16) for r in sel], "o-",
                    color=c, label=f"{rule} rule")  # fmt: skip
        ax.axhline(OVERLAP_BOUND, color="r", ls=":", lw=1, label="overlap bound, 1e-2 r_min")
        ax.axvline(0.1, color="k", ls="--", lw=1, label="the code's rule, 0.1")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("v dt / d_min per sub-step (relative rule: relative v)")
        ax.set_title(f"{flow} flow", fontsize=9)
    axes[0, 0].set_ylabel("largest overlap / r_min")
    axes[0, 0].legend(fontsize=6)
    _save(fig, path)


def chart(what: str, tag: str = "") -> Path:
    """The chart of a map from its CSV; the full map's (no tag) is copied with its tables
    into docs/img and docs/data, which docs/stability.md shows."""
    import shutil

    path = RESULTS / f"stability_{what}{tag}.png"
    if what == "grains":
        chart_grains(read_rows(RESULTS / f"stability_grains_runs{tag}.csv"), path)
    else:
        {"coupling": chart_coupling, "pfem": chart_pfem}[what](
            read_rows(RESULTS / f"stability_{what}{tag}.csv"), path
        )
    if not tag:
        shutil.copy(path, ROOT / "docs" / "img" / path.name)
        for table in RESULTS.glob(f"stability_{what}*.csv"):
            if "_quick" not in table.name:
                shutil.copy(table, ROOT / "docs" / "data" / table.name)
    return path


def margins() -> list[dict]:
    """For every case in cases/: the largest stable value of each map over the value the case
    uses (the coupling: the smallest largest-stable dt of its scheme and closure over the
    grid, over its pfem.dt_max; the PFEM step: the smallest largest-stable CFL over the grid,
    over its pfem.cfl; the grains: the largest passing sub-step fraction of the dense flow,
    over its contacts.substep_fraction). Empty where the case has no such phase."""
    from pfemdem_fenicsx.case import load_case
    from pfemdem_fenicsx.run import limits

    coupling = read_rows(RESULTS / "stability_coupling.csv")
    rows = []
    for f in sorted((ROOT / "cases").glob("*.toml")):
        case = load_case(f)
        row = {"case": f.stem, "coupling": "", "pfem": "", "grains": ""}
        if case.pfem is not None:
            row["pfem"] = round(limits.PFEM_CFL_LIMIT / case.pfem.cfl, 2)
        if case.grains is not None:
            row["grains"] = round(limits.GRAIN_FRACTION_LIMIT / case.contacts.substep_fraction, 2)
            if case.pfem is not None:
                closure = "paper" if case.coupling.closure == "paper" else "default"
                stable = min(r["dt_max_stable"] for r in coupling if r["closure"] == closure
                             and r["scheme"] == case.coupling.scheme)  # fmt: skip
                shown = f"{stable / case.pfem.dt_max:.3g}"
                row["coupling"] = f">= {shown}" if stable >= DT_HI else shown
        rows.append(row)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--what", choices=("coupling", "pfem", "grains", "all"), default="all")
    ap.add_argument("--quick", action="store_true", help="a coarse subset of each grid")
    ap.add_argument("--chart-only", action="store_true", help="redraw the charts from the CSVs")
    ap.add_argument("--lituya-frame", metavar="VTP",
                    help="grains: also step the Lituya slab from this frame of a run with each "
                    "rule (stability_grains_lituya.csv)")  # fmt: skip
    ap.add_argument(
        "--margins",
        action="store_true",
        help="each case's margin in each map (docs/data/stability_margins.csv)",
    )
    args = ap.parse_args(argv)
    if args.margins:
        rows = margins()
        write_csv(ROOT / "docs" / "data" / "stability_margins.csv", rows)
        log("| case | coupling (dt) | PFEM step (CFL) | grains (sub-step) |")
        log("|---|---|---|---|")
        for r in rows:
            cells = [str(r[k]) if r[k] != "" else "-" for k in ("coupling", "pfem", "grains")]
            log(f"| {r['case']} | " + " | ".join(cells) + " |")
        return 0
    if args.lituya_frame:
        write_csv(RESULTS / "stability_grains_lituya.csv", lituya_frame(args.lituya_frame))
    tag = "_quick" if args.quick else ""
    for what in ("coupling", "pfem", "grains") if args.what == "all" else (args.what,):
        if args.chart_only:
            log(f"wrote {chart(what, tag)}")
            continue
        t0 = time.perf_counter()
        log(f"[stability map: {what}]")
        rows = {"coupling": coupling_map, "pfem": pfem_map, "grains": grains_map}[what](args.quick)
        write_csv(RESULTS / f"stability_{what}{tag}.csv", rows)
        log(f"wrote {chart(what, tag)}")
        log(f"[{what}: {time.perf_counter() - t0:.0f} s; {RESULTS / f'stability_{what}{tag}.csv'}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
