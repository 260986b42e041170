"""PFEM runs with the particle cloud spread over the ranks (``pfem.spread``).

Under ``mpiexec -n 2`` (``make test``) and ``-n 3`` (``make test-mpi3``): the spread run of
the Martin & Moyce column follows the one-rank run, conserves the fluid and the particles,
restarts bit for bit on its ranks, and refuses what it does not spread yet. On one rank
``pfem.spread`` is the one-rank run itself (the serial goldens cover it).
"""

import dataclasses
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest

from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.case.sections import GaugeSection
from pfemdem_fenicsx.errors import SimulationError
from pfemdem_fenicsx.io import read_csv
from pfemdem_fenicsx.run.clock import RunInterrupted
from pfemdem_fenicsx.run.loop import run_case

ROOT = Path(__file__).resolve().parents[1]
QUIET = ["output.png=false", "output.vtk=false", "output.progress_every=0"]
H_MIN = 0.0015  # the case's


def _needs_ranks():
    if MPI.COMM_WORLD.size < 2:
        pytest.skip("needs mpiexec -n 2 or more")


@pytest.mark.mpi
@pytest.mark.parametrize("memory", ["fill_air", "memory", "memory_and_correction"])
def test_the_spread_column_follows_the_one_rank_run(tmp_path, memory):
    """The column to t = 0.15 s (its front reaches the far wall at 0.2 s); with the memory of
    recent fluid (``pfem.fill_air = false``) or without, and with the volume correction
    (which must then keep the area): at every output
    the spread run's front is within 2 h_min of the one-rank run's and its kinetic energy
    within 2% of its largest; their fluid areas agree to 0.1% and neither changes by more
    than 0.2% of its first; the spread fluid stays in one piece; two wave gauges read the
    same free surface to 2 h_min."""
    _needs_ranks()
    comm = MPI.COMM_WORLD
    extra = {
        "fill_air": [],
        "memory": ["pfem.fill_air=false"],
        "memory_and_correction": ["pfem.fill_air=false", "pfem.volume_correction=true"],
    }
    sets = ["time.end=0.15", "output.every=10", *extra[memory], *QUIET]
    base = Path(comm.bcast(str(tmp_path), root=0))
    # two wave gauges: in the column and where the front passes
    gauges = [GaugeSection("column", 0.02), GaugeSection("tank", 0.12)]

    def case(extra):
        c = load_case(ROOT / "cases" / "dam_break_water.toml", [*sets, *extra])
        return dataclasses.replace(c, gauges=gauges)

    if comm.rank == 0:
        run_case(case([]), base / "one", MPI.COMM_SELF)
    run_case(case(["pfem.spread=true"]), base / "spread", comm)
    comm.barrier()
    a = read_csv(base / "one" / "metrics.csv")
    b = read_csv(base / "spread" / "metrics.csv")
    # the step follows the largest speed, so the runs' outputs fall at slightly different
    # times: the one-rank run's columns at the spread run's times, linearly
    t_a, t_b = np.asarray(a["t"], float), np.asarray(b["t"], float)
    assert t_b[-1] == pytest.approx(0.15) and abs(len(t_a) - len(t_b)) <= 1
    cols = ("front_x", "kinetic_energy", "fluid_area")
    ta = {k: np.interp(t_b, t_a, np.asarray(a[k], float)) for k in cols}
    tb = {k: np.asarray(b[k], float) for k in cols}
    assert np.abs(ta["front_x"] - tb["front_x"]).max() <= 2 * H_MIN
    assert (
        np.abs(tb["kinetic_energy"] - ta["kinetic_energy"]).max()
        <= 0.02 * ta["kinetic_energy"].max()
    )
    assert np.abs(tb["fluid_area"] / ta["fluid_area"] - 1).max() <= 1e-3
    for t in (ta, tb):
        assert np.abs(t["fluid_area"] / t["fluid_area"][0] - 1).max() <= 2e-3
    assert set(np.asarray(b["n_regions"], int)) == {1}
    if memory == "memory_and_correction":
        # the correction gives back what the remeshing lost: without it the area changes by
        # 4.5e-4 here, with it by 6.5e-6 on one rank and 5.9e-6 spread; the areas it gave
        # back follow each run's remeshing (3.79e-4 of the first on one rank, 3.61e-4 on two
        # and 4.55e-4 on three), so they are held to the same order only
        for m in (a, b):
            assert np.abs(np.asarray(m["area_change"], float)).max() <= 5e-5
        given = [float(m["area_correction"][-1]) for m in (a, b)]
        assert given[0] > 1e-4 and given[1] == pytest.approx(given[0], rel=0.5)
    # the free surface the gauges read, gathered from the ranks' edges
    ga, gb = read_csv(base / "one" / "gauges.csv"), read_csv(base / "spread" / "gauges.csv")
    tg = np.asarray(gb["t"], float)
    for name in ("column", "tank"):
        want = np.interp(tg, np.asarray(ga["t"], float), np.asarray(ga[name], float))
        got = np.asarray(gb[name], float)
        both = np.isfinite(want) & np.isfinite(got)
        assert both.sum() > len(tg) // 2
        assert np.abs(got[both] - want[both]).max() <= 2 * H_MIN, name
    # every rank's stage times, and their spread
    t = read_csv(base / "spread" / "timings_ranks.csv")
    per = np.array([t[f"rank{r}_s"] for r in range(comm.size)], float)
    assert "remesh" in t["stage"] and np.allclose(per.max(axis=0), t["max_s"], atol=1e-6)
    mean = per.mean(axis=0)
    want = np.divide(per.max(axis=0), mean, out=np.ones_like(mean), where=mean > 0) - 1
    assert np.allclose(np.asarray(t["imbalance"], float), want, atol=1e-3)


@pytest.mark.mpi
@pytest.mark.parametrize("fill_air", ["true", "false"])
def test_a_spread_run_restarts_bit_for_bit_on_its_ranks(tmp_path, fill_air):
    """Stopped at step k and restarted (each rank's particles, and with ``fill_air = false``
    the elements it remembers, from the gathered checkpoint), the spread run's metrics.csv
    is the uninterrupted one's: the rows before the checkpoint every digit, the others to
    1e-12 of each column's scale on two ranks (measured: bit for bit). On three ranks two
    runs from the same start already differ, spread or not (the sums of what a rank
    receives from two others follow the order the messages arrive in): measured to
    t = 0.03 s, two straight runs differed by up to 2.4e-14 of a column's scale spread and
    8.7e-12 with rank 0 remeshing, and the restarted run from the straight one by up to
    1.2e-10 (min_quality), a difference the remeshing amplifies step by step. There the
    bound is 1e-8, about a hundred times that."""
    _needs_ranks()
    comm = MPI.COMM_WORLD
    case = load_case(ROOT / "cases" / "dam_break_water.toml",
                     ["time.end=0.03", "output.every=3", "pfem.spread=true",
                      f"pfem.fill_air={fill_air}", *QUIET])  # fmt: skip
    base = Path(comm.bcast(str(tmp_path), root=0))
    run_case(case, base / "straight", comm)
    a = read_csv(base / "straight" / "metrics.csv")
    k = int(a["step"][-1]) // 2
    with pytest.raises(RunInterrupted):
        run_case(case, base / "stopped", comm, stop_at=k)
    comm.barrier()
    before = (base / "stopped" / "metrics.csv").read_text().splitlines()
    run_case(case, base / "stopped", comm, restart=True)
    comm.barrier()
    after = (base / "stopped" / "metrics.csv").read_text().splitlines()
    assert after[: len(before)] == before and 2 < len(before) < len(after)
    b = read_csv(base / "stopped" / "metrics.csv")
    assert list(a) == list(b) and len(a["t"]) == len(b["t"])
    bound = 1e-12 if comm.size == 2 else 1e-8
    for col in a:
        x, y = np.asarray(a[col], float), np.asarray(b[col], float)
        # the area budget's terms are shares of the first area: round-off there is 1e-16
        scale = max(np.abs(x).max(), 1e-6 if col.startswith("area_") else 1e-300)
        assert np.abs(x - y).max() <= bound * scale, (col, np.abs(x - y).max(), scale)


@pytest.mark.mpi
def test_what_is_not_spread_yet_is_refused(tmp_path):
    """Grains stepped on rank 0 (no contacts.spread) with pfem.spread on several ranks: a
    SimulationError that says why and how to run the case, on every rank, before anything
    is written."""
    _needs_ranks()
    comm = MPI.COMM_WORLD
    case = load_case(ROOT / "cases" / "dam_break_grains.toml", ["pfem.spread=true", *QUIET])
    out = Path(comm.bcast(str(tmp_path), root=0)) / "run"
    with pytest.raises(SimulationError,
                       match=r"pfem.spread: not yet with grains stepped on rank 0 \(set "
                             r"contacts.spread = true\).*spread = false"):  # fmt: skip
        run_case(case, out, comm)
    assert not (out / "metrics.csv").exists()
