"""The objects of a run, built from its validated case: fluid solver, walls, remesher
settings, grains and their contact law, the fixed mesh of a verification case.

One place maps case keys to the library's own dataclasses, so that the drivers (``loop``,
``dry``, ``verification``) read as algorithms rather than as key look-ups.
"""

from __future__ import annotations

import importlib
import sys
import time
from collections.abc import Callable
from dataclasses import fields as dataclass_fields
from pathlib import Path
from typing import Any

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.case import Case
from pfemdem_fenicsx.dem.grains import Grains, fill_polygon, inside_polygon
from pfemdem_fenicsx.dem.settle import SettleInfo, SettlingError, settle
from pfemdem_fenicsx.dem.step import ContactLaw
from pfemdem_fenicsx.errors import SimulationError
from pfemdem_fenicsx.fluid.settings import FluidProperties, SolverSettings
from pfemdem_fenicsx.fluid.solver import FluidSolver
from pfemdem_fenicsx.pfem.polygons import disc_vertices, polygon_mesh
from pfemdem_fenicsx.pfem.remesh import RemeshSettings
from pfemdem_fenicsx.pfem.walls import Wall, WallSet, closest_on_segments
from pfemdem_fenicsx.run.progress import say
from pfemdem_fenicsx.tags import Boundary
from pfemdem_fenicsx.timing import StageTimer


def same_named(section, target: type) -> dict:
    """The fields of a case section that ``target`` (a dataclass) has under the same name."""
    names = {f.name for f in dataclass_fields(target)}
    return {f.name: getattr(section, f.name) for f in dataclass_fields(section) if f.name in names}


def residual_for(case: Case) -> Callable[..., Any] | None:
    """The residual the case names (``fluid.form = "module:function"``), its module imported
    from beside the case file or from the Python path; None: the built-in VANS form."""
    spec = case.fluid.form if case.fluid is not None else ""
    if not spec:
        return None
    module, name = spec.split(":")
    folder = str(Path(case.source).resolve().parent)
    sys.path.insert(0, folder)
    try:
        found = importlib.import_module(module)
    except ImportError as e:
        raise SimulationError(f"fluid.form: cannot import {module!r} (beside the case, in "
                              f"{folder}, or on the Python path): {e}") from e  # fmt: skip
    finally:
        sys.path.remove(folder)
    residual = getattr(found, name, None)
    if not callable(residual):
        raise SimulationError(f"fluid.form: {module!r} has no function {name!r}")
    return residual


def fluid_solver_for(case: Case, comm: MPI.Comm, residual=None) -> FluidSolver:
    """The case's fluid solver, its forms compiled (collective): with ``residual`` (a function
    with ``fluid_residual``'s signature), else the case's ``fluid.form``, else the built-in."""
    props = FluidProperties(
        density=case.fluid.density,
        viscosity=case.fluid.viscosity,
        gravity=tuple(case.physics.gravity),
        surface_tension=case.fluid.surface_tension,
        p0=case.fluid.p0,
    )
    coupled = case.grains is not None
    settings = SolverSettings(
        **same_named(case.solver, SolverSettings),
        petsc_options=dict(o.split("=", 1) for o in case.solver.petsc),
        grain_exchange=coupled,
        grain_fields=coupled,  # water alone: eps = 1 and v = 0 compiled into the forms
        explicit_drag=coupled and case.coupling.scheme == "explicit",
        wall_friction=any(w.manning > 0 for w in case.walls)
        or (case.domain is not None and any(n > 0 for n in case.domain.manning)),
    )
    return FluidSolver(comm, props, settings, residual=residual or residual_for(case))


def newton_note(case: Case, solver: FluidSolver) -> str | None:
    """The line a run prints when its fluid steps by Newton (None: the linear solve)."""
    if not solver.newton:
        return None
    why = "the form is nonlinear in u or p" if solver.nonlinear else "solver.newton = always"
    return f"[{case.case.name}] fluid: Newton (PETSc SNES) at every step: {why}"


def walls_for(case: Case) -> WallSet:
    return WallSet(
        [
            Wall(
                w.name,
                np.asarray(w.points),
                np.asarray(w.velocity),
                w.start,
                w.stop,
                w.remove,
                w.angular_velocity,
                None if w.centre is None else np.asarray(w.centre),
                w.friction,
                w.manning,
            )
            for w in case.walls
        ]
    )


def remesh_settings_for(case: Case) -> RemeshSettings:
    return RemeshSettings(**same_named(case.pfem, RemeshSettings))


def domain_mesh(case: Case, comm: MPI.Comm):
    """Mesh and facet tags of a fixed-mesh case's domain."""
    d, h = case.domain, case.mesh.h
    if d.shape == "polygon":
        verts = np.asarray(d.vertices, dtype=float)
        tags = [int(Boundary.from_name(b)) for b in d.boundaries]
    else:
        verts = disc_vertices(d.center, d.radius, h)
        tags = [int(Boundary.from_name(d.boundary))] * len(verts)
    return polygon_mesh(comm, verts, tags, h)


def grains_for(case: Case) -> Grains:
    gs = case.grains
    return fill_polygon(
        gs.region,
        gs.radius,
        gs.density,
        gs.polydispersity,
        count=gs.count or None,
        mass=gs.mass or None,
        seed=gs.seed,
        packing=case.packing.method,
        direction=case.packing.direction,
    )


def contact_law_for(case: Case, settling: bool = False) -> ContactLaw:
    cs = case.contacts
    return ContactLaw(
        mu=cs.friction,
        mu_wall=cs.wall_friction,
        tol=cs.tolerance * case.grains.radius,
        max_iter=case.packing.settle_max_iter if settling else cs.max_iter,
        method=cs.method,
        skin=cs.verlet_skin,
        criterion=cs.convergence,
        queue=cs.queue,
        substep_rule=cs.substep_rule,
        spread_budget=cs.spread_budget,
    )


def settle_grains(case: Case, g: Grains, walls: WallSet, timer: StageTimer, comm: MPI.Comm):
    """Pack the case's grains under gravity with the walls held (``[packing]``'s settling
    settings), printing a progress line (rank 0) every
    ``output.progress_every`` seconds; returns the time and steps it took."""
    gs = case.packing
    every = case.output.progress_every
    last = [time.perf_counter()]
    start = last[0]

    def progress(info: SettleInfo) -> None:
        now = time.perf_counter()
        if every and now - last[0] >= every:
            last[0] = now
            ms = 1e3 * (now - start) / info.steps
            say(comm, f"  settling: t = {info.time:.3g} / {gs.settle_max_time:g} s, speed over "
                      f"{gs.settle_hold:g} s windows {info.window_speed:.3g} m/s (at rest below "
                      f"{gs.settle_speed:g}; lowest so far {info.lowest_window_speed:.3g}), "
                      f"{ms:.0f} ms/step")  # fmt: skip

    def slabs(k: int, total: int) -> None:
        now = time.perf_counter()
        if (every and now - last[0] >= every) or k == total:
            last[0] = now
            say(comm, f"  static forces: slab {k} / {total} ({now - start:.1f} s)")

    region = np.asarray(case.grains.region, dtype=float)
    y0 = g.y.copy()
    with timer("settle"):
        try:
            done = settle(
                g,
                walls,
                np.asarray(case.physics.gravity, dtype=float),
                contact_law_for(case, settling=True),
                gs.settle_dt,
                gs.settle_speed,
                gs.settle_max_time,
                hold=gs.settle_hold,
                progress=progress,
                statics=gs.settle_statics,
                statics_progress=slabs,
                statics_failed=lambda e: say(comm, f"  no static forces ({e}): settling"),
            )
        except SettlingError as e:
            raise SimulationError(f"settling: {e}; {KEEP}") from e
    moved = kept_scene_problem(y0, g.y, region, margin=2.0 * float(g.r.max()))
    if moved:
        raise SimulationError(f"settling {moved}; {KEEP}")
    return done


#: what a case whose grains must start where they are sets
KEEP = (
    "grains that are to start where they are (a slab on a slope) need packing.settle = "
    "false, or packing.settle_statics = true to be held by static contact forces"
)

#: settling keeps the scene when the grains' centroid moves by less than this share of the
#: region's size (the square root of its area) and no more than this share of them ends
#: outside it by more than ``margin`` (a grain rolling off a loose layer's edge is not lost)
MOVE_SHARE, OUT_SHARE = 0.2, 0.25


def kept_scene_problem(y0: np.ndarray, y: np.ndarray, region: np.ndarray,
                       margin: float = 0.0) -> str | None:  # fmt: skip
    """Why settling from ``y0`` to ``y`` did not keep the grains' scene (None: it did): their
    centroid moved by more than ``MOVE_SHARE`` of the region's size, or more than
    ``OUT_SHARE`` of them ended farther than ``margin`` outside the region."""
    x, y_ = region[:, 0], region[:, 1]
    size = float(np.sqrt(abs(0.5 * np.sum(x * np.roll(y_, -1) - np.roll(x, -1) * y_))))
    shift = float(np.linalg.norm(y.mean(axis=0) - y0.mean(axis=0)))
    outside = ~inside_polygon(y, region)
    if margin > 0 and outside.any():
        a, b = region, np.roll(region, -1, axis=0)
        q = np.repeat(y[outside], len(a), axis=0)
        _, d = closest_on_segments(
            q, np.tile(a, (outside.sum(), 1)), np.tile(b, (outside.sum(), 1))
        )
        outside[outside] = d.reshape(-1, len(a)).min(axis=1) > margin
    out = float(outside.mean())
    if shift > MOVE_SHARE * size or out > OUT_SHARE:
        return (f"moved the grains' centroid by {shift:.3g} m ({shift / size:.0%} of the region's "
                f"size) and {out:.0%} of them out of grains.region")  # fmt: skip
    return None
