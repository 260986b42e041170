"""The peer's side of benchmarks/grains_step.py: the same packed column collapsing, stepped by
the paper group's NSCD code (MigFlow's scontact, C), run with the peer's own Python.

Not part of the package: it runs in the peer's virtual environment (see
../shared/notes/peer-nscd.md for the install), reads the column written by grains_step.py
(positions, radii, masses, the column's walls) and prints one JSON line with its cost per
step, the contact solver's iterations and the contacts it lists and loads. Only the peer's
public Python API is called.

    ~/peer-venv/bin/python benchmarks/peer_collapse.py COLUMN.npz --steps 200 --skip 20 \
        --dt 1e-4 --tol 2.5e-6 --mu 0.9
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from migflow import scontact, time_integration


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("column")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--skip", type=int, default=20)
    ap.add_argument("--dt", type=float, default=1e-4)
    ap.add_argument("--tol", type=float, required=True, help="contact tolerance (m)")
    ap.add_argument("--mu", type=float, default=0.9)
    args = ap.parse_args()
    d = np.load(args.column)
    p = scontact.ParticleProblem(2)
    p.set_fixed_contact_geometry(0)
    body = p.add_body((0.0, 0.0), 0, 0)
    for a, b in zip(d["wall_a"], d["wall_b"]):
        p.add_segment_to_body(a, b, body, "Wall", material="Wall")
        p.add_particle_to_body(a, 0, body, material="Wall")
        p.add_particle_to_body(b, 0, body, material="Wall")
    for x, r, m in zip(d["y"], d["r"], d["m"]):
        p.add_particle(x, r, m, "Grain")
    p.set_friction_coefficient(args.mu, "Grain", "Grain")
    p.set_friction_coefficient(args.mu, "Grain", "Wall")
    gravity = np.array([0.0, -9.81])
    f = np.zeros((p.n_particles(), 2))  # the walls' corner points come first
    f[-len(d["m"]) :] = d["m"][:, None] * gravity
    for _ in range(args.skip):
        time_integration._advance_particles(p, f, args.dt, 1, args.tol)
    its, active, listed, det, sol, nsub = [], [], [], 0.0, 0.0, []
    t0 = time.perf_counter()
    for _ in range(args.steps):
        nsub.append(time_integration._advance_particles(p, f, args.dt, 1, args.tol))
        its.append(p.get_iters_contacts_solve() / max(len(p.contacts()), 1))
        det += p.get_time_detection()
        sol += p.get_time_contacts_solve()
        c = p.contact_forces()
        listed.append(len(p.contacts()))
        active.append(int(np.count_nonzero(np.linalg.norm(np.atleast_2d(c), axis=1) > 0)))
    ms = 1e3 * (time.perf_counter() - t0) / args.steps
    print(
        json.dumps(
            {
                "grains": len(d["r"]),
                "ms_per_step": ms,
                "detect_ms": 1e3 * det / args.steps,
                "solve_ms": 1e3 * sol / args.steps,
                "sweeps": float(np.mean(its)),  # its counter: contact updates, per listed contact
                "substeps": float(np.mean(nsub)),
                "listed": float(np.mean(listed)),
                "active_grains": float(np.mean(active)),
                "runout": float((p.position()[:, 0] + p.r().ravel()).max()),
            }
        )
    )


if __name__ == "__main__":
    main()
