"""The grains spread over the ranks step as the serial grains do.

A deposit of 2000 discs (``cases/granular_collapse_dry.toml``) is cut into the ranks' boxes
across its height, so that the upper half rests on the lower through the cut: the gluing of
the grains split between ranks carries the column's weight. The ``mpi`` tests run under
``mpiexec`` (2 ranks in ``make test``, 3 in ``make test-mpi3``); on one process they run on
one rank.
"""

import dataclasses
import pickle
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest

from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.dem import distributed as dd
from pfemdem_fenicsx.dem import parts
from pfemdem_fenicsx.dem.contacts import max_overlap
from pfemdem_fenicsx.dem.step import advance
from pfemdem_fenicsx.run.build import contact_law_for, grains_for, walls_for

ROOT = Path(__file__).resolve().parents[1]
COMM = MPI.COMM_WORLD


@pytest.fixture(scope="module")
def column():
    """The deposit (rank 0's, sent to all), its walls and contact law, and gravity."""
    case = load_case(ROOT / "cases" / "granular_collapse_dry.toml")
    g = COMM.bcast(grains_for(case) if COMM.rank == 0 else None, root=0)
    return case, g, walls_for(case), contact_law_for(case), np.asarray(case.physics.gravity)


def _copy(g):
    return pickle.loads(pickle.dumps(g))


def test_one_process_steps_as_the_serial_grains(column):
    """On one rank the spread grains are the serial step, their contacts solved from the
    queue in another order: frictionless, within the tolerance the serial test allows
    the ranks (below)."""
    v, v_serial, tol_v = _frictionless_step(column, MPI.COMM_SELF, 1e-2)
    assert np.abs(v - v_serial).max() < 100 * tol_v


def _frictionless_step(column, comm, tol_factor):
    """(spread, serial) velocities after one frictionless step of 2 ms from the deposit, and
    the velocity tolerance of the contact solve."""
    _, g0, walls, law, gravity = column
    law = dataclasses.replace(law, mu=0.0, mu_wall=0.0, tol=law.tol * tol_factor,
                              max_iter=100000)  # fmt: skip
    dt = 2e-3
    g = _copy(g0)
    walls.move_to(0.0)
    advance(g, 0.0, dt, gravity, walls, law)
    part = parts.spread_grains(comm, _copy(g0) if comm.rank == 0 else None)
    walls.move_to(0.0)
    info = dd.advance_part(comm, part, 0.0, dt, gravity, walls, law)
    assert info.converged
    out = parts.gather_grains(comm, part)
    out = comm.bcast(out, root=0)
    assert np.array_equal(out["ids"], np.arange(g0.count))
    return out["v"], g.v, law.tol / dt


@pytest.mark.mpi
@pytest.mark.parametrize("tol_factor", [1e-2, 1e-4])
def test_the_ranks_converge_to_the_serial_step(column, tol_factor):
    """Frictionless, where the contact problem's velocities are unique: the ranks' step
    approaches the serial step's as the tolerance falls. Both stop when no correction
    exceeds the tolerance, which leaves each some tens of tolerances from the solution
    (measured on 1, 2 and 3 ranks: 18-67 tolerances at 1e-2 and 1e-4 of the case's)."""
    v, v_serial, tol_v = _frictionless_step(column, COMM, tol_factor)
    assert np.abs(v - v_serial).max() < 100 * tol_v


@pytest.mark.mpi
def test_a_collapse_keeps_its_grains_and_its_momentum_balance(column):
    """The column collapses with its gate pulled (friction 0.9, the case's tolerance) for
    0.1 s: grains cross from rank to rank, and the split grains carry the column's weight.
    Every grain stays on exactly one rank, and at every step the grains' momentum changes by
    gravity's impulse less what they gave the walls, to round-off: Newton's third law
    between the ranks' contacts and in the gluing (measured: 2e-14 of gravity's impulse)."""
    _, g0, walls, law, gravity = column
    part = parts.spread_grains(COMM, _copy(g0) if COMM.rank == 0 else None)
    serial = _copy(g0)
    mass = float(g0.m.sum())
    dt = 2e-3
    owned0 = set(part.ids[part.own].tolist())
    worst, glued, rounds, converged = 0.0, 0, 0, []
    overlaps, serial_overlaps = [], []
    solve = dd.solve_part

    def counted(*args, **kw):
        nonlocal glued, rounds
        info = solve(*args, **kw)
        glued, rounds = max(glued, info.glued), max(rounds, info.rounds)
        return info

    dd.solve_part = counted
    try:
        for k in range(50):
            o = part.own
            p0 = COMM.allreduce((part.g.m[o, None] * part.g.v[o]).sum(axis=0))
            walls.move_to(k * dt)
            info = dd.advance_part(COMM, part, k * dt, dt, gravity, walls, law)
            converged.append(info.converged)
            o = part.own
            p1 = COMM.allreduce((part.g.m[o, None] * part.g.v[o]).sum(axis=0))
            expected = dt * mass * gravity - info.wall_impulse[:, :2].sum(axis=0)
            worst = max(worst, float(np.abs(p1 - p0 - expected).max()) / (dt * mass * 9.81))
            out = COMM.bcast(parts.gather_grains(COMM, part), root=0)
            spread = _copy(g0)
            spread.y = out["y"]
            overlaps.append(max_overlap(spread, walls))
            walls.move_to(k * dt)
            advance(serial, k * dt, dt, gravity, walls, law)
            serial_overlaps.append(max_overlap(serial, walls))
    finally:
        dd.solve_part = solve
    assert np.array_equal(out["ids"], np.arange(g0.count))  # each grain once
    assert worst < 1e-12
    assert part.builds > 1
    if COMM.size > 1:
        assert glued > 0 and rounds > 1
        moved = owned0 != set(part.ids[part.own].tolist())
        assert COMM.allreduce(moved, op=MPI.LOR)  # grains changed rank
    # every step converges within the spread budget (contacts.spread_budget = 2: 2000 solves
    # per contact; measured on 3 ranks: up to 1411, where the serial solve needs up to 784;
    # with the serial budget of 1000, 8 of the 50 steps ran out), and the overlaps the
    # tolerance leaves are the serial run's (measured: mean 1.41e-5 m and largest 2.23e-5 m
    # on 2 ranks, 1.55e-5 m and 2.55e-5 m on 3, against 1.09e-5 m and 1.74e-5 m serial)
    assert all(converged)
    assert np.mean(overlaps) < 1.5 * np.mean(serial_overlaps)
    assert max(overlaps) < 2.0 * max(serial_overlaps)


@pytest.mark.mpi
def test_the_ranks_voidage_is_the_serial_voidage(column):
    """The void fraction each grain's drag sees (``coupling.drag_void_fraction``, over discs
    of eps_scale radii), computed by each rank for its own grains from its own and ghost
    grains after a step that moved them, is the serial one to round-off (1e-14): the ghosts
    reach the discs' neighbours (``GrainPart.halo``). With the default skin alone they would
    not: eps_scale = 4 needs 5 r_max, the contacts 2 r_max + skin."""
    from pfemdem_fenicsx.coupling.closure import PAPER
    from pfemdem_fenicsx.coupling.exchange import drag_void_fraction
    from pfemdem_fenicsx.run.grain_parts import void_fractions, voidage_reach

    _, g0, walls, law, gravity = column
    part = parts.spread_grains(COMM, _copy(g0) if COMM.rank == 0 else None)
    part.halo = voidage_reach(PAPER, law, part)
    walls.move_to(0.0)
    dd.advance_part(COMM, part, 0.0, 2e-3, gravity, walls, law)
    eps = void_fractions(COMM, part, PAPER)
    out = parts.gather_grains(COMM, part)
    if COMM.rank == 0:
        serial = drag_void_fraction(out["y"], out["r"], PAPER)
        assert np.abs(eps - serial).max() <= 1e-14
        assert (serial < 1.0 - 1.0 / PAPER.eps_scale**2 - 0.1).mean() > 0.9  # in a packing
