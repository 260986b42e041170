"""The remesh and mesh stages of a PFEM step, on rank 0 (the run's path today) and spread over
the ranks (``pfem/distributed.py``), for the same cloud.

The cloud is the Martin & Moyce column of benchmarks/pfem_step.py at a uniform size, about
``--particles`` particles. Each path runs ``--repeats`` times and the fastest is kept:

- ``rank0``: ``remesh_particles`` (Delaunay, alpha shape, colours, size field) on rank 0,
  then ``mesh_arrays`` and ``create_mesh_with_facet_tags`` (the part of each rank packed by
  rank 0 and scattered), as ``CloudPhase.remesh`` and ``.mesh`` do;
- ``spread``: the cloud bisected and sent to its owners once (``decompose``, not part of a
  step), then per step the halo exchange, each rank's alpha shape and the edges sent to
  their elements' ranks (``remesh``), and ``part_mesh`` (``mesh``).

Prints a table and writes benchmarks/results/distributed_remesh.csv (one row per path:
ranks, particles, cells, the stages' seconds, the largest rank's; and the share of the
halo among a rank's points).

    .venv/bin/python benchmarks/distributed_remesh.py --particles 100000
    .venv/bin/mpiexec -n 2 .venv/bin/python benchmarks/distributed_remesh.py --particles 100000
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.io import write_table
from pfemdem_fenicsx.pfem.cloud import initial_particles, mesh_arrays, remesh_particles
from pfemdem_fenicsx.pfem.decomposition import bisect
from pfemdem_fenicsx.pfem.distributed import part_mesh, triangulate_distributed
from pfemdem_fenicsx.pfem.mesh import create_mesh_with_facet_tags
from pfemdem_fenicsx.pfem.migration import send_rows
from pfemdem_fenicsx.run.build import remesh_settings_for, walls_for

ROOT = Path(__file__).resolve().parents[1]
COLUMN_AREA = 2 * 0.05715**2


def timed(comm: MPI.Comm, f):
    """f() between two barriers; returns its result and the wall time."""
    comm.Barrier()
    t0 = time.perf_counter()
    out = f()
    comm.Barrier()
    return out, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--particles", type=int, default=100000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument(
        "--out", default=str(ROOT / "benchmarks" / "results" / "distributed_remesh.csv")
    )
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    h = float(np.sqrt(2 * COLUMN_AREA / (np.sqrt(3) * args.particles)))
    case = load_case(ROOT / "cases" / "dam_break_water.toml", [f"pfem.h_min={h}",
                                                              f"pfem.h_max={h}"])  # fmt: skip
    s, walls = remesh_settings_for(case), walls_for(case)
    walls.move_to(0.0)
    pf = case.pfem
    parts = (initial_particles([pf.region, *pf.more_regions], walls, s)
             if comm.rank == 0 else None)  # fmt: skip
    n = comm.bcast(parts.n if parts is not None else 0, root=0)
    rows = []

    # -- today's path: rank 0 remeshes, dolfinx gets rank 0's parts --
    best = {"remesh": np.inf, "mesh": np.inf}
    for _ in range(args.repeats):

        def remesh(parts=parts):
            if comm.rank != 0:
                return None
            p, tri, *_ = remesh_particles(parts, walls, s)
            return p, tri

        res, t_remesh = timed(comm, remesh)

        def mesh(res=res):
            arrays = mesh_arrays(*res) if comm.rank == 0 else (None,) * 5
            pts, cells, edges, colours, _ = arrays
            return create_mesh_with_facet_tags(comm, pts, cells, edges, colours)

        (msh, _), t_mesh = timed(comm, mesh)
        best["remesh"] = min(best["remesh"], t_remesh)
        best["mesh"] = min(best["mesh"], t_mesh)
    cells = comm.allreduce(msh.topology.index_map(2).size_local)
    rows.append({"path": "rank0", "ranks": comm.size, "particles": n, "cells": cells,
                 "decompose_s": 0.0, **{f"{k}_s": v for k, v in best.items()},
                 "step_s": best["remesh"] + best["mesh"], "halo_share": 0.0})  # fmt: skip

    # -- spread over the ranks --
    def decompose():
        mine = slice(None) if comm.rank == 0 else slice(0, 0)
        x = parts.x if comm.rank == 0 else np.empty((0, 2))
        hh = parts.h if comm.rank == 0 else np.empty(0)
        ids = parts.ids if comm.rank == 0 else np.empty(0, dtype=np.int64)
        dec = bisect(comm, x[mine])
        got = send_rows(comm, dec.owners(x), {"x": x, "h": hh, "ids": ids})
        return dec, got

    (dec, got), t_dec = timed(comm, decompose)
    best = {"remesh": np.inf, "mesh": np.inf}
    for _ in range(args.repeats):
        (part, halo), t_remesh = timed(comm, lambda: triangulate_distributed(
            comm, dec, got["x"], got["h"], got["ids"], walls, s))  # fmt: skip
        (msh, _), t_mesh = timed(comm, lambda p=part, h=halo: part_mesh(comm, p, got["x"], h))
        best["remesh"] = min(best["remesh"], t_remesh)
        best["mesh"] = min(best["mesh"], t_mesh)
    cells = comm.allreduce(msh.topology.index_map(2).size_local)
    share = comm.allreduce(halo.n / max(halo.n + len(got["x"]), 1), op=MPI.MAX)
    rows.append({"path": "spread", "ranks": comm.size, "particles": n, "cells": cells,
                 "decompose_s": t_dec, **{f"{k}_s": v for k, v in best.items()},
                 "step_s": best["remesh"] + best["mesh"], "halo_share": share})  # fmt: skip
    if comm.rank != 0:
        return
    cols = ["decompose_s", "remesh_s", "mesh_s", "step_s"]
    print(f"{'path':>7} {'ranks':>5} {'particles':>9} {'cells':>8} "
          + " ".join(f"{c:>11}" for c in cols) + f" {'halo':>6}")  # fmt: skip
    for r in rows:
        print(f"{r['path']:>7} {r['ranks']:>5} {r['particles']:>9} {r['cells']:>8} "
              + " ".join(f"{r[c]:>11.4f}" for c in cols) + f" {r['halo_share']:>6.1%}")  # fmt: skip
    out = Path(args.out)
    if comm.size > 1:
        out = out.with_name(f"{out.stem}_np{comm.size}{out.suffix}")
    write_table(out, rows)


if __name__ == "__main__":
    main()
