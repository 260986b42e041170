"""Checks of a case's scene, beyond its keys: what ``pfemdem validate`` and ``pfemdem run``
refuse before anything is written.

- The fluid regions lie on the fluid side of the walls (left of each segment a -> b): a wall
  drawn with the fluid on its right, or a region outside the tank, is named.
- The fluid and the grains rest on something: below every part of their regions, along
  gravity, lies a wall (a region below the floor or outside the walls has none).
- The grain region holds the count asked at the packing's fraction (the deposit itself is
  run: it says how many it holds).
- Every wave gauge lies over the walls' span, every probe over a wall, every pressure
  sensor on its wall.

``scene_notes`` names what a scene may hold but seldom means: a fluid region's edge beside a
wall but off it.

The walls are taken where they are at t = 0. The grains' region is not held to the walls'
orientation: it may lie behind a thin gate, on the side the fluid does not see.
"""

from __future__ import annotations

import numpy as np

from pfemdem_fenicsx.case import Case
from pfemdem_fenicsx.dem.grains import inside_polygon
from pfemdem_fenicsx.errors import SimulationError
from pfemdem_fenicsx.pfem.walls import WallSet, crosses_walls, in_solid
from pfemdem_fenicsx.run.build import grains_for, residual_for, walls_for

#: sample points per side of a region's bounding box
SAMPLES = 40


def scene_problems(case: Case) -> list[str]:
    """Every problem of the case's scene, each naming the key to change (empty: none)."""
    walls = walls_for(case)
    out = []
    try:
        residual_for(case)
    except SimulationError as e:
        out.append(str(e))
    gravity = np.asarray(case.physics.gravity, dtype=float)
    if case.pfem is not None:
        regions = [("pfem.region", case.pfem.region)]
        regions += [(f"pfem.more_regions[{i}]", r) for i, r in enumerate(case.pfem.more_regions)]
        for key, region in regions:
            out += _solid_side(key, region, walls) + _unsupported(key, region, walls, gravity)
    if case.grains is not None:
        out += _unsupported("grains.region", case.grains.region, walls, gravity)
        try:
            grains_for(case)
        except ValueError as e:
            out.append(f"grains.count: {e} (a larger grains.region, or another "
                       "packing.method)")  # fmt: skip
    for i, pr in enumerate(case.probes):
        if len(pr.point) == 2 and _unsupported("p", [pr.point] * 3, walls, gravity, points=True):
            out.append(f"probes[{i}] '{pr.name}': {tuple(pr.point)} m has no wall below it "
                       "along gravity: it lies outside the tank (it would record "
                       "nothing)")  # fmt: skip
    tol = case.pfem.wall_tol * case.pfem.h_max if case.pfem is not None else 0.0
    for i, s in enumerate(case.pressure_sensors):
        mine = [w for w in walls.walls if w.name == s.wall]
        if not mine or len(s.centre) != 2:
            continue  # the case's own checks name these
        one = WallSet(mine)
        d, _, _ = one.nearest(np.asarray([s.centre], dtype=float), max(tol, 1e-300) * 1e3)
        if not d[0] <= tol:
            out.append(f"pressure_sensors[{i}] '{s.name}': its centre {tuple(s.centre)} m is "
                       f"{d[0]:.3g} m from wall {s.wall!r} (a sensor is mounted on its "
                       f"wall: within pfem.wall_tol * pfem.h_max = {tol:.3g} m)")  # fmt: skip
    if case.gauges and walls.n_segments:
        lo = min(walls.a[:, 0].min(), walls.b[:, 0].min())
        hi = max(walls.a[:, 0].max(), walls.b[:, 0].max())
        for i, gg in enumerate(case.gauges):
            if not lo <= gg.x <= hi:
                out.append(f"gauges[{i}] '{gg.name}': x = {gg.x:g} m lies outside the walls' "
                           f"span [{lo:g}, {hi:g}] m (it would record no surface)")  # fmt: skip
    return out


def scene_notes(case: Case) -> list[str]:
    """What a scene may hold but seldom means (``validate`` and ``run`` print them; empty:
    none): an edge of a fluid region that runs beside a wall, closer than ``pfem.h_max``,
    without lying on it (within a hundredth of ``pfem.h_min``). The water starts to flow
    into the gap at t = 0, as from a waterline drawn a little off a slope."""
    if case.pfem is None:
        return []
    walls = walls_for(case)
    if walls.n_segments == 0:
        return []
    far, near = case.pfem.h_max, 0.01 * case.pfem.h_min
    regions = [("pfem.region", case.pfem.region)]
    regions += [(f"pfem.more_regions[{i}]", r) for i, r in enumerate(case.pfem.more_regions)]
    out = []
    s = np.linspace(0.0, 1.0, 21)[:, None]
    for key, region in regions:
        poly = np.asarray(region, dtype=float)
        for a, b in zip(poly, np.roll(poly, -1, axis=0)):
            d, seg, _ = walls.nearest(a + s * (b - a), far)
            if not (np.isfinite(d).all() and d.max() > near):
                continue
            out.append(f"{key}: the edge from ({a[0]:.4g}, {a[1]:.4g}) to ({b[0]:.4g}, "
                       f"{b[1]:.4g}) m runs beside wall(s) {walls.names(seg)}, up to "
                       f"{d.max():.2g} m from it, without lying on it: the fluid starts to "
                       "flow into the gap at t = 0 (put the region's vertices on the "
                       "wall)")  # fmt: skip
    return out


def _share(x: float) -> str:
    """A fraction as a percentage that is not 0% when it is not 0."""
    return "under 1%" if 0.0 < x < 0.005 else f"{x:.0%}"


def interior_points(polygon, n: int = SAMPLES) -> np.ndarray:
    """Points of a regular grid over the polygon's bounding box that lie inside it (even-odd
    rule), with its centroid of vertices if that is inside too."""
    poly = np.asarray(polygon, dtype=float)
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    axes = [np.linspace(lo[k], hi[k], n + 2)[1:-1] for k in range(2)]
    grid = np.stack(np.meshgrid(*axes), axis=-1).reshape(-1, 2)
    pts = np.concatenate([grid, poly.mean(axis=0)[None]])
    return pts[inside_polygon(pts, poly)]


def _reach(walls: WallSet, pts: np.ndarray) -> float:
    """A distance beyond which no wall lies from any of ``pts``."""
    every = np.concatenate([walls.a, walls.b, pts])
    return float(np.ptp(every, axis=0).max()) * 2.0 + 1.0


def _solid_side(key: str, region, walls: WallSet) -> list[str]:
    """The walls whose solid side (right of a -> b) holds part of ``region``."""
    pts = interior_points(region)
    if walls.n_segments == 0 or len(pts) == 0:
        return []
    solid = in_solid(walls, pts, _reach(walls, pts))
    if not solid.any():
        return []
    _, seg, _ = walls.nearest(pts[solid], _reach(walls, pts))
    names = walls.names(seg[seg >= 0])
    return [f"{key}: {_share(solid.mean())} of it lies on the solid side of wall(s) {names} "
            "(the fluid must be on the left of each wall segment a -> b: are a wall's points "
            "in reverse order, or does the region reach outside the walls?)"]  # fmt: skip


def _unsupported(key: str, region, walls: WallSet, gravity: np.ndarray,
                 points: bool = False) -> list[str]:  # fmt: skip
    """Points of ``region`` (or the points themselves, with ``points``) below which, along
    gravity, no wall lies."""
    g = float(np.linalg.norm(gravity))
    pts = np.asarray(region, dtype=float) if points else interior_points(region)
    if g == 0 or len(pts) == 0:
        return []
    reach = _reach(walls, pts)
    down = gravity / g * reach
    # a point on a wall rests on it; a ray through a wall's vertex is tried beside it too
    tol = 1e-9 * reach
    side = np.array([-down[1], down[0]]) / reach * 1e3 * tol
    rests = walls.nearest(pts, tol)[0] <= tol
    for shift in (0.0, 1.0, -1.0):
        q = pts + shift * side
        rests |= crosses_walls(walls, q, q + down)
    falls = ~rests
    if not falls.any():
        return []
    x, y = pts[falls][np.argmin(pts[falls] @ gravity)]
    what = "the grains' region" if key.startswith("grains") else "the fluid's region"
    return [f"{key}: {_share(falls.mean())} of {what} has no wall below it along gravity (at "
            f"({x:.4g}, {y:.4g}) m, for one): it lies below the floor or outside the "
            "walls"]  # fmt: skip
