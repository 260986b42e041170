"""The peer's side of ``benchmarks/settling_grain.py --regime peer``: its 2D falling-disc case
(one disc, d = 5 mm, rho_p = 1.01 rho_f, nu = 8e-7 m2/s, in a 0.04 m x 0.4 m box with slip
walls), stepped by the paper group's own solver (MigFlow's ``fluid`` and ``scontact``) on a
mesh of uniform size --h, run with the peer's Python.

Not part of the package: it runs in the peer's virtual environment (../shared/notes/
peer-nscd.md), calls only the peer's public Python API, and prints one JSON line: the disc's
speed at the end, its ratio to the peer's reference 0.02501 m/s (the terminal speed of its
sphere drag), the mesh's node count and the wall time.

    ~/peer-venv/bin/python benchmarks/peer_falling_disc.py --h 1.25e-3 [--dt 4e-3] [--time 4]
"""

from __future__ import annotations

import argparse
import json
import time

import gmsh
import numpy as np
from migflow import fluid, scontact

L, H, D = 0.04, 0.4, 5e-3
RHO, NU = 996.0, 8e-7
REFERENCE = 0.02501  # m/s, the peer's own figure for this case


def box_mesh(h: float) -> None:
    """A box [-L/2, L/2] x [-H/2, H/2] of triangles of size h in the current gmsh model."""
    gmsh.model.add("box")
    pts = [
        gmsh.model.geo.add_point(x, y, 0, h)
        for x, y in ((-L / 2, H / 2), (-L / 2, -H / 2), (L / 2, -H / 2), (L / 2, H / 2))
    ]
    lines = [gmsh.model.geo.add_line(pts[k], pts[(k + 1) % 4]) for k in range(4)]
    gmsh.model.geo.add_plane_surface([gmsh.model.geo.add_curve_loop(lines)])
    gmsh.model.geo.synchronize()
    gmsh.model.add_physical_group(1, [lines[1]], name="Bottom")
    gmsh.model.add_physical_group(1, [lines[3]], name="Top")
    gmsh.model.add_physical_group(1, [lines[0], lines[2]], name="Lateral")
    gmsh.model.add_physical_group(2, [1], name="domain")
    gmsh.model.mesh.generate(2)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--h", type=float, required=True, help="mesh size (m)")
    ap.add_argument("--dt", type=float, default=4e-3)
    ap.add_argument("--time", type=float, default=4.0)
    args = ap.parse_args()
    gmsh.initialize()
    gmsh.option.set_number("General.Terminal", 0)
    box_mesh(args.h)
    nodes = len(gmsh.model.mesh.get_nodes()[0])
    g = np.array([0.0, -9.81])
    r = D / 2
    p = scontact.ParticleProblem(2)
    p.add_particle(np.array([0.0, H / 2 - 4 * r]), r, r**2 * np.pi * 1.01 * RHO)
    f = fluid.FluidProblem(2, g, NU * RHO, RHO)
    f.load_msh(None)
    for tag in ("Bottom", "Lateral", "Top"):
        f.set_symmetry_boundary(tag)
    f.set_mean_pressure(0)
    mass = p.r() ** 2 * np.pi * 1.01 * RHO
    t0 = time.perf_counter()
    for _ in range(round(args.time / args.dt)):
        f.set_particles(p.delassus(), p.volume(), p.position() + p.velocity() * args.dt,
                        p.velocity(), p.omega(), p.contact_forces())  # fmt: skip
        f.implicit_euler(args.dt)
        p.iterate(args.dt, f.compute_node_force() + g * mass)
    v = float(-p.velocity()[-1, 1])
    print(json.dumps({"h": args.h, "nodes": nodes, "v_end": v, "reference": REFERENCE,
                      "ratio": v / REFERENCE, "wall_s": time.perf_counter() - t0}))  # fmt: skip


if __name__ == "__main__":
    main()
