"""The PFEM remesher: a particle cloud in, a coloured, adapted triangulation out.

Leysens et al. (2025), Figure 4 points 1-3 and section 4.4: Delaunay triangulation of the
particles, alpha-shape filter R_e < alpha h(x) (eq 19), boundary edges coloured against the
walls, and mesh adaptation in the spirit of the paper's reference [25]: a size field that is
h_min at the free surface and grows with the distance to it up to h_max, nodes inserted in
elements too large for the size field (fields interpolated linearly) and nodes removed where
they crowd together. Everything is numpy over whole arrays and runs on one rank (rank 0 in a
parallel run); dolfinx distributes the result.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from pfemdem_fenicsx.pfem import alpha_shape
from pfemdem_fenicsx.pfem.walls import WallSet, crosses_walls, in_solid
from pfemdem_fenicsx.tags import Boundary


@dataclass(frozen=True)
class RemeshSettings:
    h_min: float
    h_max: float
    growth: float = 0.5  # dh/dd: how fast the size grows away from the free surface
    alpha: float = 1.2  # eq (19)
    wall_tol: float = 0.01  # fraction of h: "on a wall" (section 4.3)
    insert_ratio: float = 0.75  # insert a node when an element's circumradius exceeds this * h
    remove_ratio: float = 0.5  # remove a node when an edge is shorter than this * h
    surface_remove_ratio: float = 0.2  # the same for two free-surface nodes
    alpha_surface: float = 10.0  # eq (19) for elements with all nodes on the free surface
    fill_air: bool = True  # accept elements that lie in the last steps' air (see triangulate)
    air_memory: int = 2  # with fill_air off: steps for which fluid may be fluid again
    triangulator: str = "auto"  # alpha_shape.delaunay method (auto: Triangle if installed)

    def __post_init__(self):
        if not (0 < self.h_min <= self.h_max):
            raise ValueError(f"need 0 < h_min <= h_max, got {self.h_min}, {self.h_max}")
        if self.triangulator not in alpha_shape.DELAUNAY_METHODS:
            raise ValueError(
                f"triangulator must be one of {alpha_shape.DELAUNAY_METHODS},"
                f" not {self.triangulator!r}"
            )
        if self.alpha < 1:
            raise ValueError(f"alpha must be >= 1 (eq 19), got {self.alpha}")
        if not self.insert_ratio < self.alpha:
            raise ValueError(
                "insert_ratio must be below alpha: elements are refined before the"
                f" alpha shape would remove them ({self.insert_ratio} >= {self.alpha})"
            )


@dataclass
class Triangulation:
    """The fluid mesh of one step, in particle numbering."""

    cells: np.ndarray  # (M, 3) CCW triangles, particle indices
    edges: np.ndarray  # (B, 2) boundary edges, fluid on the left
    colours: np.ndarray  # (B,) Boundary tag of each edge
    used: np.ndarray  # sorted particle indices that are mesh nodes
    free: np.ndarray  # particles in no element (they fly ballistically)

    @property
    def free_surface_nodes(self) -> np.ndarray:
        return np.unique(self.edges[self.colours == Boundary.FREE_SURFACE])


def _triple_keys(cells: np.ndarray, n: int) -> np.ndarray:
    """One integer per triangle, the same for any order of its n-numbered vertices."""
    k = np.sort(cells, axis=1).astype(np.int64)
    return (k[:, 0] * n + k[:, 1]) * n + k[:, 2]


@dataclass
class FluidMemory:
    """The elements of the last ``steps`` triangulations, by particle identity. Where their
    particles are now is fluid that recently was: ``triangulate(previous=...)`` accepts
    elements there, and no others (``region``). A particle removed by the adaptation since keeps its
    last position, so that its elements still count."""

    steps: int
    cells: list[np.ndarray] = field(default_factory=list)  # each (M, 3), in particle ids
    nodes: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # (ids, x)

    def remember(self, cells: np.ndarray, ids: np.ndarray, x: np.ndarray) -> None:
        used = np.unique(cells)
        self.cells = [*self.cells, ids[cells]][-self.steps :] if self.steps > 0 else []
        self.nodes = [*self.nodes, (ids[used], x[used])][-self.steps :] if self.steps else []

    def region(self, x: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The remembered elements (each once) as a mesh (points, cells): the points are x,
        the positions of the particles ``ids``, then the last positions of particles removed
        since."""
        if not self.cells:
            return None
        old_ids = np.concatenate([i for i, _ in self.nodes])
        old_x = np.concatenate([p for _, p in self.nodes])
        # newest position of every remembered particle that no longer exists
        last = len(old_ids) - 1 - np.unique(old_ids[::-1], return_index=True)[1]
        gone = last[~np.isin(old_ids[last], ids)]
        all_ids = np.concatenate([ids, old_ids[gone]])
        points = np.concatenate([x, old_x[gone]])
        order = np.argsort(all_ids)
        c = np.concatenate(self.cells)
        pos = order[np.searchsorted(all_ids[order], c)]
        _, first = np.unique(_triple_keys(pos, len(all_ids)), return_index=True)
        return points, pos[first]


def colour_edges(x0: np.ndarray, x1: np.ndarray, walls: WallSet, tol: np.ndarray) -> np.ndarray:
    """Boundary tag of each edge (x0_k, x1_k): WALL / MOVING_WALL when both ends and the
    midpoint are within ``tol`` (per edge) of a wall (section 4.3: "the two particles are on a
    wall edge"; the midpoint test stops an edge joining two walls across a corner, or a free
    surface ending on two walls, from being taken for a wall), FREE_SURFACE otherwise."""
    colours = np.full(len(x0), int(Boundary.FREE_SURFACE), dtype=np.int32)
    if walls.n_segments == 0 or len(x0) == 0:
        return colours
    r = float(np.max(tol))
    d0, _, _ = walls.nearest(x0, r)
    d1, _, _ = walls.nearest(x1, r)
    dm, sm, _ = walls.nearest(0.5 * (x0 + x1), r)
    on = (d0 <= tol) & (d1 <= tol) & (dm <= tol)
    moving = np.zeros(len(x0), dtype=bool)
    moving[on] = walls.moving[sm[on]]
    colours[on] = np.where(moving[on], int(Boundary.MOVING_WALL), int(Boundary.WALL))
    return colours


def size_field(x: np.ndarray, surface: np.ndarray, s: RemeshSettings) -> np.ndarray:
    """h(x) = min(h_max, h_min + growth * distance to the nearest free-surface point)."""
    reach = (s.h_max - s.h_min) / s.growth if s.growth > 0 else np.inf  # h_max beyond it
    if len(surface) == 0 or reach <= 0:
        return np.full(len(x), s.h_max)
    # points farther than ``reach`` from the surface get d = inf (h_max) without a search
    d, _ = cKDTree(surface).query(x, workers=-1, distance_upper_bound=reach)
    return np.minimum(s.h_max, s.h_min + s.growth * d)


def through_walls(x: np.ndarray, cells: np.ndarray, h: np.ndarray, walls: WallSet) -> np.ndarray:
    """Elements that reach into a solid: an edge through a wall, or the centroid or an edge
    midpoint on a wall's solid side. Walls are geometry only, so the Delaunay triangulation
    connects particles across a thin wall or around a wedge tip; these elements must go."""
    bad = np.zeros(len(cells), dtype=bool)
    if walls.n_segments == 0 or len(cells) == 0:
        return bad
    reach = float(alpha_shape.edge_lengths(x, cells).max())
    d, _, _ = walls.nearest(x, reach)
    near = np.flatnonzero(np.isfinite(d[cells]).any(axis=1))  # only elements by a wall
    if len(near) == 0:
        return bad
    p = x[cells[near]]  # (m, 3, 2)
    m = len(near)
    mids = 0.5 * (p[:, [1, 2, 0]] + p[:, [2, 0, 1]])
    solid = in_solid(walls, np.concatenate([p.mean(axis=1), mids.reshape(-1, 2)]), reach)
    hit = solid[:m] | solid[m:].reshape(m, 3).any(axis=1)
    hit |= (
        crosses_walls(walls, p.reshape(-1, 2), p[:, [1, 2, 0]].reshape(-1, 2)).reshape(m, 3).any(1)
    )
    bad[near] = hit
    return bad


def inside_mesh(q: np.ndarray, x: np.ndarray, cells: np.ndarray, k: int = 12) -> np.ndarray:
    """Mask of the points q that lie in one of the simplices (x, cells), which may overlap or
    be inverted. Candidates are the k simplices with the nearest centroids."""
    if len(cells) == 0 or len(q) == 0:
        return np.zeros(len(q), dtype=bool)
    p = x[cells]  # (M, d + 1, d)
    k = min(k, len(cells))
    _, cand = cKDTree(p.mean(axis=1)).query(q, k=k, workers=-1)
    v = p[cand.reshape(len(q), k)]  # (n, k, d + 1, d)
    T = np.swapaxes(v[..., 1:, :] - v[..., :1, :], -1, -2)  # columns: edges from vertex 0
    ok = np.abs(np.linalg.det(T)) > 0
    T[~ok] = np.eye(x.shape[1])
    lam = np.linalg.solve(T, (q[:, None, :] - v[..., 0, :])[..., None])[..., 0]
    ins = ok & (lam >= 0).all(axis=-1) & (lam.sum(axis=-1) <= 1)
    return ins.any(axis=1)


def surface_alpha_filter(x: np.ndarray, cells: np.ndarray, h: np.ndarray,
                         s: RemeshSettings) -> np.ndarray:  # fmt: skip
    """Mask of the elements kept by ``alpha_surface``: an element whose three nodes lay on
    the last free surface (h = h_min) and that is large spans a hole or a gap between two
    surfaces, and a stricter alpha applies to it (all kept when alpha_surface >= alpha)."""
    keep = np.ones(len(cells), dtype=bool)
    if s.alpha_surface < s.alpha:
        surface = h <= s.h_min * (1 + 1e-9)
        all_surface = surface[cells].all(axis=1)
        R = alpha_shape.circumradii(x, cells[all_surface])
        keep[all_surface] = R < s.alpha_surface * s.h_min
    return keep


def recent_fluid(x: np.ndarray, cells: np.ndarray,
                 previous: tuple[np.ndarray, np.ndarray]) -> np.ndarray:  # fmt: skip
    """Mask of the elements (x, cells) whose centroid lies in the mesh ``previous`` (points,
    cells; its first len(x) points are those of x): ``FluidMemory.region``'s recent fluid."""
    points, old_cells = previous
    # an element made of the same particles as a remembered one (most of them) is fluid
    # without a search
    m = len(points)
    fluid = np.isin(_triple_keys(cells, m), _triple_keys(old_cells, m))
    rest = np.flatnonzero(~fluid)
    fluid[rest] = inside_mesh(x[cells[rest]].mean(axis=1), points, old_cells)
    return fluid


def triangulate(
    x: np.ndarray,
    h: np.ndarray,
    walls: WallSet,
    s: RemeshSettings,
    previous: tuple[np.ndarray, np.ndarray] | None = None,
) -> Triangulation:
    """Delaunay + alpha shape + colouring of the cloud x with per-particle sizes h.

    ``previous`` is a mesh (points, cells) that covers what was fluid: the elements of the
    last steps on their particles' current positions (``FluidMemory.region``). Unless
    ``s.fill_air``, an element of the alpha shape whose centroid lies outside it,
    in what was air, is dropped: two surfaces that come within alpha h of each other (a
    plunging front over a film, the walls of a closing cavity, a free particle landing)
    stay apart until their particles meet, instead of being bridged by elements of air,
    while a notch the alpha shape cut out of fluid a step ago may close again.
    """
    cells = alpha_shape.orient(x, alpha_shape.delaunay(x, s.triangulator))
    keep = alpha_shape.alpha_filter(x, cells, h, s.alpha)
    if previous is not None and not s.fill_air:
        keep[np.flatnonzero(keep)] = recent_fluid(x, cells[keep], previous)
    keep &= surface_alpha_filter(x, cells, h, s)
    cells = cells[keep]
    cells = cells[~through_walls(x, cells, h, walls)]
    edges, _ = alpha_shape.boundary_edges(cells)
    tol = s.wall_tol * np.minimum(h[edges[:, 0]], h[edges[:, 1]])
    colours = colour_edges(x[edges[:, 0]], x[edges[:, 1]], walls, tol)
    in_mesh = np.zeros(len(x), dtype=bool)
    in_mesh[cells.ravel()] = True  # np.unique(cells), without the sort
    return Triangulation(cells, edges, colours, np.flatnonzero(in_mesh), np.flatnonzero(~in_mesh))


def _outward(x: np.ndarray, e: np.ndarray) -> np.ndarray:
    """The outward normals (right of a -> b) of the edges e, times their lengths."""
    dx = x[e[:, 1]] - x[e[:, 0]]
    return np.column_stack([dx[:, 1], -dx[:, 0]])


def surface_offsets(x: np.ndarray, edges: np.ndarray, colours: np.ndarray) -> np.ndarray:
    """(N, 2): at each node, the length-weighted mean of its free-surface edges' outward unit
    normals (the boundary ``edges``, fluid on their left); 0 at the nodes off the free surface
    and at those on a wall edge (contact points with walls stay on them)."""
    n = len(x)
    fs = colours == Boundary.FREE_SURFACE
    e = edges[fs]
    N = _outward(x, e)
    length = np.hypot(N[:, 1], N[:, 0])  # |(dx, dy)|, in the order of its components
    ends = e.ravel()
    # (float even with no edge here: a rank's part may hold none of the free surface)
    den = np.bincount(ends, np.repeat(length, 2), minlength=n).astype(float, copy=False)
    m = np.column_stack([np.bincount(ends, np.repeat(N[:, k], 2), minlength=n) for k in (0, 1)])
    m = np.divide(m, den[:, None], out=np.zeros(m.shape), where=den[:, None] > 0)
    m[np.unique(edges[~fs])] = 0.0
    return m


def offset_rate(x: np.ndarray, edges: np.ndarray, colours: np.ndarray, m: np.ndarray) -> float:
    """The area that moving every node by m (``surface_offsets``) adds, to first order:
    sum over the free-surface edges of (m_a + m_b) / 2 . N_e."""
    e = edges[colours == Boundary.FREE_SURFACE]
    return float(np.einsum("kd,kd->k", 0.5 * (m[e[:, 0]] + m[e[:, 1]]), _outward(x, e)).sum())


def restore_area(
    x: np.ndarray, edges: np.ndarray, colours: np.ndarray, deficit: float, max_offset: float
) -> np.ndarray:
    """Displacements (N, 2) of the free-surface nodes that add ``deficit`` (m^2, signed) to
    the area of the fluid bounded by ``edges`` (fluid on their left), to first order: one
    offset d along the outward normal of the whole free surface, |d| <= ``max_offset``.

    A node moves by d times the length-weighted mean of its free-surface edges' unit
    normals; nodes on a wall edge (where the free surface meets a wall) stay. Moving the
    ends of edge e by delta_a, delta_b adds (delta_a + delta_b) / 2 . N_e, with N_e the
    outward normal times the length, so d = deficit / sum_e (m_a + m_b) / 2 . N_e."""
    out = np.zeros((len(x), x.shape[1]))
    if not (colours == Boundary.FREE_SURFACE).any() or deficit == 0.0:
        return out
    m = surface_offsets(x, edges, colours)
    rate = offset_rate(x, edges, colours, m)
    if rate <= 0.0:
        return out
    d = float(np.clip(deficit / rate, -max_offset, max_offset))
    return d * m


def insertion_pairs(x: np.ndarray, cells: np.ndarray, h: np.ndarray, s: RemeshSettings,
                    walls: WallSet | None = None) -> np.ndarray:  # fmt: skip
    """The edges (sorted vertex pairs, each once) whose midpoints ``adapt`` inserts: the
    longest edge of every element whose circumradius exceeds insert_ratio * h, a margin
    below the alpha-shape limit alpha * h (eq 19), none whose midpoint lies in a solid."""
    h_cell = h[cells].max(axis=1)
    big = alpha_shape.circumradii(x, cells) > s.insert_ratio * h_cell
    ell = alpha_shape.edge_lengths(x, cells)
    longest = np.argmax(ell[big], axis=1)  # edge opposite to vertex k joins the other two
    pairs = np.stack([cells[big][np.arange(big.sum()), (longest + 1) % 3],
                      cells[big][np.arange(big.sum()), (longest + 2) % 3]], axis=1)  # fmt: skip
    pairs = np.unique(np.sort(pairs, axis=1), axis=0)
    if walls is not None and len(pairs):
        # an element advected around a wedge tip may span it: no node inside a solid
        mid = x[pairs].mean(axis=1)
        reach = float(np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1).max())
        pairs = pairs[~in_solid(walls, mid, reach)]
    return pairs


def protection(cells: np.ndarray, edges: np.ndarray, surface_nodes: np.ndarray,
               n: int) -> np.ndarray:  # fmt: skip
    """The nodes ``adapt`` removes only when nearly degenerate: boundary nodes (they carry the
    outline) and nodes of elements with a free-surface node (they keep the fine elements
    there)."""
    surface = np.zeros(n, dtype=bool)
    surface[surface_nodes] = True
    protected = np.zeros(n, dtype=bool)
    protected[edges.ravel()] = True
    protected[cells[surface[cells].any(axis=1)].ravel()] = True
    return protected


def removal_mask(x: np.ndarray, cells: np.ndarray, h: np.ndarray, s: RemeshSettings,
                 protected: np.ndarray, key: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """The nodes ``adapt`` removes: one end of every edge shorter than remove_ratio * h
    (surface_remove_ratio for an edge between two protected nodes, which go only when nearly
    degenerate); a node that is the kept end of another short edge stays, so that no short
    edge loses both ends. Of two unprotected (or two protected) ends the one with the higher
    ``key`` goes (default: the index)."""
    n = len(x)
    ell = alpha_shape.edge_lengths(x, cells)
    e = np.concatenate([cells[:, [1, 2]], cells[:, [2, 0]], cells[:, [0, 1]]])
    e_len = np.concatenate([ell[:, 0], ell[:, 1], ell[:, 2]])
    e_h = 0.5 * (h[e[:, 0]] + h[e[:, 1]])
    if key is None:
        lo, hi = np.minimum(e[:, 0], e[:, 1]), np.maximum(e[:, 0], e[:, 1])
    else:
        first = key[e[:, 0]] < key[e[:, 1]]
        lo, hi = np.where(first, e[:, 0], e[:, 1]), np.where(first, e[:, 1], e[:, 0])
    tiny = e_len < s.surface_remove_ratio * e_h
    short = (e_len < s.remove_ratio * e_h) & ~(protected[lo] & protected[hi]) | tiny
    lo, hi, tiny = lo[short], hi[short], tiny[short]
    # remove the unprotected end if there is one (else the higher one, tiny edges only)
    swap = protected[hi] & ~protected[lo]
    cand = np.where(swap, lo, hi)
    keeper = np.where(swap, hi, lo)
    ok = ~protected[cand] | tiny
    remove = np.zeros(n, dtype=bool)
    remove[cand[ok]] = True
    remove[keeper] = False  # no short edge loses both ends in one pass
    return remove


def adapt(
    x: np.ndarray,
    fields: dict[str, np.ndarray],
    tri: Triangulation,
    h: np.ndarray,
    s: RemeshSettings,
    walls: WallSet | None = None,
) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray, int, int]:
    """Insert nodes in elements too large for h, remove nodes that crowd together.

    Returns the new cloud, its fields (inserted nodes get the linear interpolant along the
    split edge: exact for the P1 fields of the last solve), the index of each new
    particle's source (-1 for inserted ones) and the numbers inserted and removed.
    Free-surface nodes are removed only when two of them nearly coincide, so the alpha shape
    keeps its outline.

    Insertion (``insertion_pairs``): where the size field shrinks (a free surface coming
    near) the mesh is refined before the alpha shape would cut elements out and lose area.
    Splitting an edge rather than inserting a centroid keeps boundary nodes on the outline
    (a centroid next to a long boundary edge makes thin triangles that the alpha shape then
    removes), and a shared edge gets one node however many of its elements ask for it.
    Removal (``removal_mask``): boundary nodes and nodes next to the free surface are
    protected (``protection``; removing one enlarges triangles that the alpha shape would
    then cut) and go only when an edge is nearly degenerate (shorter than
    surface_remove_ratio * h, such as two particles put on a wall at almost the same point),
    the case where keeping them makes slivers.
    """
    cells = tri.cells
    pairs = insertion_pairs(x, cells, h, s, walls)
    new_x = x[pairs].mean(axis=1)
    new_fields = {k: v[pairs].mean(axis=1) for k, v in fields.items()}
    protected = protection(cells, tri.edges, tri.free_surface_nodes, len(x))
    remove = removal_mask(x, cells, h, s, protected)
    kept = np.flatnonzero(~remove)
    out_x = np.concatenate([x[kept], new_x])
    out_fields = {k: np.concatenate([v[kept], new_fields[k]]) for k, v in fields.items()}
    source = np.concatenate([kept, np.full(len(new_x), -1)])
    return out_x, out_fields, source, len(new_x), int(remove.sum())
