"""Per-stage cost of one fluid step on a fresh mesh (what every PFEM step pays).

A 1 m x 1 m tank of water (free-slip walls, free surface), points from gmsh at three sizes,
both linear solvers. Stages: create_mesh (dolfinx from arrays), set_mesh (spaces, Functions,
create_form from forms compiled once, matrix sparsity), assemble, preconditioner/factorisation
set-up, solve. Prints a table and writes benchmarks/results/fluid_solver.csv.

    .venv/bin/python benchmarks/fluid_solver.py [--sizes 0.01 0.0058 0.0032] [--repeat 3]
    .venv/bin/mpiexec -n 2 .venv/bin/python benchmarks/fluid_solver.py
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.fluid.settings import FluidProperties, SolverSettings
from pfemdem_fenicsx.fluid.solver import FluidSolver
from pfemdem_fenicsx.io import write_table
from pfemdem_fenicsx.pfem.mesh import create_mesh, tag_facets_by_segments
from pfemdem_fenicsx.pfem.polygons import polygon_points_cells
from pfemdem_fenicsx.tags import Boundary as B

STAGES = ["create_mesh", "tag_facets", "set_mesh", "assemble", "setup", "solve"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=float, nargs="+", default=[0.01, 0.0058, 0.0032])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--solvers", nargs="+", default=["gmres-fieldsplit", "mumps"])
    ap.add_argument(
        "--opt",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra PETSc option under the solver prefix, e.g. fieldsplit_p_pc_type=lu",
    )
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "fluid_solver.csv"))
    args = ap.parse_args()
    comm = MPI.COMM_WORLD
    verts = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    segs = np.stack([verts, np.roll(verts, -1, 0)], axis=1)
    tags = [B.WALL, B.WALL, B.FREE_SURFACE, B.WALL]
    rows = []
    extra = dict(o.split("=", 1) for o in args.opt)
    for kind in args.solvers:
        settings = SolverSettings(kind=kind, rtol=1e-8, petsc_options=extra)
        solver = FluidSolver(comm, FluidProperties(1000.0, 1e-3), settings)
        for h in args.sizes:
            pts, tri = polygon_points_cells(verts, h) if comm.rank == 0 else (None, None)
            samples = {s: [] for s in STAGES}
            for _ in range(args.repeat):
                comm.barrier()
                t = [time.perf_counter()]
                msh = create_mesh(comm, pts, tri)
                t.append(time.perf_counter())
                ft = tag_facets_by_segments(msh, segs, tags, tol=1e-6 * h)
                t.append(time.perf_counter())
                solver.set_mesh(msh, ft)
                t.append(time.perf_counter())
                solver.constants["dt"].value = args.dt
                solver.system.assemble_forms()
                t.append(time.perf_counter())
                solver.system.setup_solver()
                t.append(time.perf_counter())
                its = solver.system.solve()
                t.append(time.perf_counter())
                for s, a, b in zip(STAGES, t[:-1], t[1:]):
                    samples[s].append(comm.allreduce(b - a, op=MPI.MAX))
            n_nodes = msh.geometry.index_map().size_global
            med = {s: float(np.median(v)) for s, v in samples.items()}
            rows.append(
                {
                    "solver": kind,
                    "ranks": comm.size,
                    "h": h,
                    "n_nodes": n_nodes,
                    "iterations": its,
                    **med,
                    "total": sum(med.values()),
                }
            )
        solver.destroy()
    if comm.rank == 0:
        cols = list(rows[0])
        head = f"{'solver':<17}{'ranks':>6}{'nodes':>9}{'its':>5}"
        head += "".join(f"{s:>12}" for s in [*STAGES, "total"])
        print(f"{head}   [seconds, median of {args.repeat}]")
        for r in rows:
            print(
                f"{r['solver']:<17}{r['ranks']:>6}{r['n_nodes']:>9}{r['iterations']:>5}"
                + "".join(f"{r[s]:>12.4f}" for s in [*STAGES, "total"])
            )
        write_table(args.out, rows, cols)


if __name__ == "__main__":
    main()
