"""The grains spread over the ranks: each rank's own grains, its ghosts, and their migration.

Each rank owns the grains whose centres lay in its box of a ``pfem.decomposition`` when the
Verlet list was last built, and keeps copies (ghosts) of the other ranks' grains within
2 r_max + skin of its box: the partners of every listed pair that involves a grain it owns.
A pair belongs to the rank that owns its lower-id grain, a wall contact to its grain's
owner (``dem.distributed`` detects and solves them).

Ghost values go to and from their owners through a dolfinx ``IndexMap``'s scatters
(``forward``: the owners' values to the copies; ``reverse_add``: the copies' sums to the
owners). When the Verlet list is rebuilt (``rebuild``) the grains move to the rank of their
box, with the impulses of the contacts they own (the warm start), through
``pfem.migration.send_rows``; the boxes are cut again when the grain counts are out of
balance; then the ghosts are renewed. A part saves and restores itself (``part_state``,
``restore_part``).
"""

from __future__ import annotations

import dataclasses
import secrets
from dataclasses import dataclass, field

from mpi4py import MPI

import dolfinx
import numpy as np
from dolfinx import cpp
from scipy.spatial import cKDTree

from pfemdem_fenicsx.dem.grains import Grains
from pfemdem_fenicsx.dem.neighbours import Contacts
from pfemdem_fenicsx.pfem.decomposition import Decomposition, bisect, imbalance, whole
from pfemdem_fenicsx.pfem.migration import send_rows

_INDEXMAP_TAG = 7321  # the tag of the ghost maps' set-up messages
_GRAIN = ("ids", "y", "v", "w", "r", "m")  # a grain's row when it moves between ranks


@dataclass
class GrainPart:
    """This rank's grains: rows [0, n_own) its own, then the ghosts (copies of other ranks'
    grains), with their global ``ids``. ``count``, ``r_min`` and ``r_max`` are over all
    ranks."""

    g: Grains
    ids: np.ndarray
    n_own: int
    count: int
    r_min: float
    r_max: float
    dec: Decomposition
    rebalance: float = 0.1  # cut the boxes again above this grain-count imbalance
    ghost_rank: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=np.int32))
    shared: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=np.int64))  # own
    # rows that are ghosts on other ranks
    ghost_number: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    # the ghosts' global indices in the ghost map
    imap: object = None  # the ghosts' dolfinx IndexMap (None: to be built)
    pairs: np.ndarray = field(default_factory=lambda: np.empty((0, 2), dtype=np.int64))
    y0: np.ndarray | None = None  # own positions when the list was built
    last: Contacts | None = None  # this rank's contacts of the last sub-step (global keys)
    builds: int = 0  # Verlet list builds (each with a migration)
    token: int = field(default_factory=lambda: secrets.randbits(63))  # names the part's lists
    rebalances: int = 0
    halo: float = 0.0  # ghosts at least this far from the box (besides the contacts' reach)
    _vectors: dict = field(default_factory=dict)  # one dolfinx vector per block size

    @property
    def own(self) -> slice:
        return slice(0, self.n_own)

    def own_state(self) -> dict[str, np.ndarray]:
        """Copies of this rank's own grains' rows: ids, y, v, w, r, m."""
        g, o = self.g, self.own
        return {"ids": self.ids[o].copy(), "y": g.y[o].copy(), "v": g.v[o].copy(),
                "w": g.w[o].copy(), "r": g.r[o].copy(), "m": g.m[o].copy()}  # fmt: skip


def spread_grains(comm: MPI.Comm, g: Grains | None, ids: np.ndarray | None = None,
                  rebalance: float = 0.1) -> GrainPart:  # fmt: skip
    """Spread the grains each rank holds (``g``, None for none; ``ids`` default 0..n-1 on
    rank 0, which must then hold them all) over the ranks by recursive coordinate bisection
    (collective). The part is built (ghosts, list) at its first step."""
    if g is None:
        g = Grains(np.empty((0, 2)), np.empty((0, 2)), np.empty(0), np.empty(0), np.empty(0))
    if ids is None:
        if comm.rank != 0 and g.count:
            raise ValueError("grains without ids can only come from rank 0")
        ids = np.arange(g.count, dtype=np.int64)
    count = comm.allreduce(g.count)
    if not count:
        raise ValueError("no grains to spread")
    r_min = comm.allreduce(float(g.r.min(initial=np.inf)), op=MPI.MIN)
    r_max = comm.allreduce(float(g.r.max(initial=0.0)), op=MPI.MAX)
    d = g.y.shape[1]
    dec = bisect(comm, g.y) if comm.size > 1 else whole(d)
    dest = dec.owners(g.y) if g.count else np.empty(0, dtype=np.int64)
    # the last step's impulses warm start the first: their keys are the ids' (rank 0's rows)
    last = _send_contacts(comm, g.last_contacts if comm.rank == 0 else None, dest)
    got = send_rows(comm, dest, {"ids": ids, "y": g.y, "v": g.v, "w": g.w, "r": g.r,
                                 "m": g.m})  # fmt: skip
    order = np.argsort(got["ids"], kind="stable")
    got = {k: a[order] for k, a in got.items()}
    mine = Grains(got["y"], got["v"], got["w"], got["r"], got["m"])
    return GrainPart(mine, got["ids"].astype(np.int64), mine.count, count, r_min, r_max, dec,
                     rebalance, last=last)  # fmt: skip


def gather_contacts(comm: MPI.Comm, part: GrainPart, root: int = 0) -> Contacts | None:
    """Every rank's last contacts on ``root``, keyed as the serial step keys them when the ids
    are the rows (their impulses warm start a serial step; collective, None elsewhere)."""
    c = part.last
    rows = {"key": c.key, "p_n": c.p_n, "p_t": c.p_t} if c is not None else None
    rows = comm.gather(rows, root=root)
    dt = comm.allreduce(c.dt if c is not None else 0.0, op=MPI.MAX)
    if comm.rank != root:
        return None
    rows = [r for r in rows if r is not None]
    if not rows:
        return None
    cat = {k: np.concatenate([r[k] for r in rows]) for k in ("key", "p_n", "p_t")}
    k = len(cat["key"])
    out = Contacts(np.zeros(k, dtype=np.int64), np.zeros(k, dtype=np.int64), np.zeros((k, 2)),
                   np.zeros(k), np.zeros((k, 2)), np.zeros(k), cat["key"],
                   np.full(k, -1, dtype=np.int64), p_n=cat["p_n"], p_t=cat["p_t"])  # fmt: skip
    out.dt = dt
    return out


def gather_grains(comm: MPI.Comm, part: GrainPart, root: int | None = 0) -> dict | None:
    """Every rank's own grains on ``root`` (None: on every rank), in the order of their ids
    (collective; None on the other ranks)."""
    if root is None:
        rows = comm.allgather(part.own_state())
    else:
        rows = comm.gather(part.own_state(), root=root)
        if comm.rank != root:
            return None
    out = {k: np.concatenate([r[k] for r in rows]) for k in _GRAIN}
    order = np.argsort(out["ids"], kind="stable")
    return {k: a[order] for k, a in out.items()}


def scatter_from_root(comm: MPI.Comm, part: GrainPart, values: np.ndarray | None,
                      root: int = 0) -> np.ndarray:  # fmt: skip
    """Rows given on ``root`` for every grain, in id order (the others pass None), at this
    rank's own grains (collective)."""
    owners = comm.gather(part.ids[part.own], root=root)
    dest, ids = np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64)
    if comm.rank == root:
        values = np.asarray(values, dtype=float)
        if len(values) != part.count:
            raise ValueError(f"{len(values)} rows for {part.count} grains")
        dest = np.empty(part.count, dtype=np.int64)
        for r, own in enumerate(owners):  # a loop over the ranks
            dest[own] = r
        ids = np.arange(part.count, dtype=np.int64)
    width = comm.bcast(values.shape[1:] if comm.rank == root else None, root=root)
    rows = values if comm.rank == root else np.empty((0, *width))
    got = send_rows(comm, dest, {"ids": ids, "v": rows})
    out = np.empty((part.n_own, *width))
    out[np.searchsorted(part.ids[part.own], got["ids"])] = got["v"]
    return out


def part_state(part: GrainPart) -> dict:
    """The part's state, to pickle (its dolfinx ghost map is rebuilt by ``restore_part``)."""
    skip = {"imap", "_vectors"}
    return {f.name: getattr(part, f.name) for f in dataclasses.fields(part) if f.name not in skip}


def restore_part(comm: MPI.Comm, state: dict) -> GrainPart:
    """The part ``part_state`` saved on this rank, its ghost map rebuilt as it was
    (collective)."""
    part = GrainPart(**state)
    if part.y0 is not None:
        part.imap = cpp.common.IndexMap(comm, part.n_own, part.ghost_number, part.ghost_rank,
                                        _INDEXMAP_TAG)  # fmt: skip
    return part


# -- ghost values ------------------------------------------------------------------------------
def ghost_vector(part: GrainPart, bs: int):
    """The part's dolfinx vector of block size ``bs`` over its own grains and ghosts."""
    if bs not in part._vectors:
        part._vectors[bs] = dolfinx.la.vector(part.imap, bs=bs, dtype=np.float64)
    return part._vectors[bs]


def forward(part: GrainPart, own: np.ndarray) -> np.ndarray:
    """The owners' values ``own`` (n_own, bs) at this rank's ghosts (collective)."""
    own = own.reshape(part.n_own, -1)
    bs = own.shape[1]
    vec = ghost_vector(part, bs)
    vec.array[: part.n_own * bs] = own.ravel()
    vec.scatter_forward()
    return vec.array[part.n_own * bs : part.g.count * bs].reshape(-1, bs).copy()


def reverse_add(part: GrainPart, rows: np.ndarray) -> np.ndarray:
    """Per own grain, its value in ``rows`` (n_own + ghosts, bs) plus the values other ranks'
    copies of it hold (collective)."""
    rows = rows.reshape(part.g.count, -1)
    bs = rows.shape[1]
    vec = ghost_vector(part, bs)
    vec.array[: part.g.count * bs] = rows.ravel()
    vec.scatter_reverse(dolfinx.la.InsertMode.add)
    return vec.array[: part.n_own * bs].reshape(-1, bs).copy()


# -- the list, the migration and the ghosts ----------------------------------------------------
def _send_contacts(comm: MPI.Comm, c: Contacts | None,
                   dest_of_own: np.ndarray) -> Contacts | None:  # fmt: skip
    """The last contacts' impulses to the new owners of their lower-id grains, as keyed
    rows (the warm start needs no more)."""
    if c is None:
        c = Contacts(*(np.empty(0, dtype=np.int64) for _ in range(2)), np.empty((0, 2)),
                     np.empty(0), np.empty((0, 2)), np.empty(0), np.empty(0, dtype=np.int64),
                     np.empty(0, dtype=np.int64))  # fmt: skip
    dest = dest_of_own[c.i] if c.count else np.empty(0, dtype=np.int64)
    dt = np.full(c.count, c.dt)
    got = send_rows(comm, dest, {"key": c.key, "p_n": c.p_n, "p_t": c.p_t, "dt": dt})
    k = len(got["key"])
    kept = Contacts(np.zeros(k, dtype=np.int64), np.zeros(k, dtype=np.int64), np.zeros((k, 2)),
                    np.zeros(k), np.zeros((k, 2)), np.zeros(k), got["key"].astype(np.int64),
                    np.full(k, -1, dtype=np.int64), p_n=got["p_n"], p_t=got["p_t"])  # fmt: skip
    dts = comm.allreduce(float(got["dt"].max(initial=0.0)), op=MPI.MAX)
    kept.dt = dts
    return kept if k or dts else None


def rebuild(comm: MPI.Comm, part: GrainPart, reach: float) -> None:
    """Move the grains to the ranks of their boxes (cut again first if the counts are out of
    balance by more than ``part.rebalance``), renew the ghosts within ``reach`` (2 r_max + the
    skin), or ``part.halo`` if wider, and list the pairs within ``reach`` that this rank
    owns, from the top down (collective)."""
    g, o = part.g, part.own
    if comm.size > 1 and imbalance(comm, part.n_own) > part.rebalance:
        part.dec = bisect(comm, g.y[o])
        part.rebalances += 1
    dest = part.dec.owners(g.y[o]) if part.n_own else np.empty(0, dtype=np.int32)
    last = _send_contacts(comm, part.last, dest)
    got = send_rows(comm, dest, {k: v[o] for k, v in zip(_GRAIN, (part.ids, g.y, g.v, g.w,
                                                                   g.r, g.m))})  # fmt: skip
    order = np.argsort(got["ids"], kind="stable")
    own = {k: a[order] for k, a in got.items()}
    n_own = len(own["ids"])
    # the ghosts: other ranks' grains within reach of this rank's box
    rows, ranks = part.dec.halo(own["y"], max(reach, part.halo))
    ghost = send_rows(comm, ranks, {**{k: own[k][rows] for k in _GRAIN}, "row": rows,
                                    "rank": np.full(len(rows), comm.rank)})  # fmt: skip
    order = np.argsort(ghost["ids"], kind="stable")
    ghost = {k: a[order] for k, a in ghost.items()}
    cat = {k: np.concatenate([own[k], ghost[k]]) for k in _GRAIN}
    part.g = Grains(cat["y"], cat["v"], cat["w"], cat["r"], cat["m"])
    part.ids, part.n_own = cat["ids"].astype(np.int64), n_own
    part.ghost_rank = ghost["rank"].astype(np.int32)
    part.shared = np.unique(rows)
    counts = np.array(comm.allgather(n_own), dtype=np.int64)
    offsets = counts.cumsum() - counts
    number = offsets[part.ghost_rank] + ghost["row"].astype(np.int64)
    part.ghost_number = number
    part.imap = cpp.common.IndexMap(comm, n_own, number, part.ghost_rank, _INDEXMAP_TAG)
    part._vectors = {}
    part.pairs = _own_pairs(part.g.y, part.ids, n_own, reach)
    part.y0 = part.g.y[:n_own].copy()
    part.last = last
    part.builds += 1


def _own_pairs(y: np.ndarray, ids: np.ndarray, n_own: int, reach: float) -> np.ndarray:
    """Pairs of rows within ``reach`` whose lower-id grain is one of the first ``n_own`` rows,
    lower id first, from the top down (as ``NeighbourList`` orders them)."""
    if len(y) < 2:
        return np.empty((0, 2), dtype=np.int64)
    pairs = cKDTree(y).query_pairs(reach, output_type="ndarray")
    swap = ids[pairs[:, 0]] > ids[pairs[:, 1]]
    pairs[swap] = pairs[swap][:, ::-1]
    pairs = pairs[pairs[:, 0] < n_own]
    top = np.maximum(y[pairs[:, 0], 1], y[pairs[:, 1], 1])
    return np.ascontiguousarray(pairs[np.argsort(-top, kind="stable")])
