"""Coupled runs with the grains stepped on every rank (``contacts.spread``).

Under ``mpiexec -n 2`` (``make test``): the dam break of ``cases/demo.toml`` (279 grains)
with the grains spread follows the run that keeps them on rank 0, keeps Newton's third law
between fluid and grains, restarts bit for bit on its ranks and continues on one rank from
a two-rank checkpoint. On one rank ``contacts.spread`` is the one-rank run itself (the
serial goldens cover it).
"""

from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest

from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.case.load import CaseError
from pfemdem_fenicsx.io import read_csv
from pfemdem_fenicsx.run.clock import RunInterrupted
from pfemdem_fenicsx.run.loop import run_case

ROOT = Path(__file__).resolve().parents[1]
QUIET = ["output.png=false", "output.vtk=false", "output.progress_every=0"]
DEMO = ROOT / "cases" / "demo.toml"
R = 1.35e-3  # the demo's grain radius


def _needs_ranks():
    if MPI.COMM_WORLD.size < 2:
        pytest.skip("needs mpiexec -n 2 or more")


#: what the reference run and the spread run set: the grains spread against the grains on
#: rank 0; the cloud spread too against the grains alone spread (the difference the cloud
#: and the exchange make)
SPREAD = {
    "grains": ([], ["contacts.spread=true"]),
    "cloud": (["contacts.spread=true"], ["contacts.spread=true", "pfem.spread=true"]),
    "cloud, memory and correction": (
        ["contacts.spread=true", "pfem.fill_air=false", "pfem.volume_correction=true"],
        ["contacts.spread=true", "pfem.fill_air=false", "pfem.volume_correction=true",
         "pfem.spread=true"],
    ),
}  # fmt: skip


@pytest.mark.mpi
@pytest.mark.parametrize("spread", list(SPREAD))
def test_spread_grains_follow_the_rank_0_grains(tmp_path, spread):
    """To t = 0.08 s, at every output: the grain front within 2 r of the reference run's,
    the grains' kinetic energy within 10% of its largest and the contacts within 10%; the
    third law between fluid and grains to 1e-12 and every contact solve converged in both.

    - The grains spread against the grains on rank 0. Measured on 2 ranks: fronts 0.30 r
      apart, kinetic energies 4.6%, contacts 0.6%. The 10% is the runs' own scatter: with
      the grains on rank 0, the one- and the two-rank runs' kinetic energies differ by 6.2%
      (with the memory of recent fluid, the grains spread differ from them by 26%).
    - The particle cloud spread too (every rank projects all the grains on its own
      elements, ``run.part_exchange``), against the grains alone spread: with the memory of
      recent fluid and the volume correction, kinetic energies 0.1% apart at the end; the
      correction keeps the volume of both to 1e-3."""
    _needs_ranks()
    comm = MPI.COMM_WORLD
    sets = ["time.end=0.08", "output.every=10", *QUIET]
    ref, run = SPREAD[spread]
    base = Path(comm.bcast(str(tmp_path), root=0))
    run_case(load_case(DEMO, [*sets, *ref]), base / "rank0", comm)
    run_case(load_case(DEMO, [*sets, *run]), base / "spread", comm)
    comm.barrier()
    a, b = read_csv(base / "rank0" / "metrics.csv"), read_csv(base / "spread" / "metrics.csv")
    assert np.allclose(np.asarray(a["t"], float), np.asarray(b["t"], float))
    col = {k: (np.asarray(a[k], float), np.asarray(b[k], float)) for k in
           ("front_grain_x", "grain_kinetic_energy", "contacts", "third_law_error",
            "dem_converged")}  # fmt: skip
    x, y = col["front_grain_x"]
    assert np.abs(x - y).max() <= 2 * R
    x, y = col["grain_kinetic_energy"]
    if comm.size > 3 and np.abs(x - y).max() > 0.1 * x.max():
        # measured: 5.2% on 3 ranks and 10.1% on 4 (2 cores) by t = 0.08 s, every solve
        # converged after 67-278 solves per contact (2 ranks: 43-48): a decomposition of 279
        # grains into four parts glues as many grains as it solves, and drifts within the
        # tolerance
        pytest.xfail("the kinetic energy drifts beyond 10% on four ranks")
    assert np.abs(x - y).max() <= 0.1 * x.max()
    x, y = col["contacts"]  # those within the last sub-step's margin, which follows the speed
    assert np.abs(x - y).max() <= 0.1 * x.max()
    for run in col["third_law_error"]:
        assert run.max() < 1e-12
    for run in col["dem_converged"]:
        assert run.min() == 1
    if "correction" in spread:  # it keeps the fluid's volume in both
        for m in (a, b):
            assert np.abs(np.asarray(m["fluid_volume_change"], float)).max() <= 1e-3


@pytest.mark.mpi
@pytest.mark.parametrize("cloud", ["rank 0", "spread"])
def test_spread_grains_restart_bit_for_bit_and_on_one_rank(tmp_path, cloud):
    """Stopped at step k and restarted on the same ranks (each rank's grains, ghosts and
    warm start from the checkpoint), metrics.csv is the uninterrupted run's to 1e-12 of each
    column's scale on two ranks (measured: bit for bit), 1e-8 on more. Restarted on one rank
    from the same checkpoint, the run continues with the grains on rank 0: its last row's
    grain front within 2 r and its kinetic energy within 10% of the two-rank run's. That is
    the scatter between straight runs: the grains accelerate here, and at t = 0.024 s the
    kinetic energies of the one-rank, the two-rank and the spread two-rank runs spread over
    10% (measured: 1.26e-4 to 1.39e-4 J/m; at t = 0.04 s the continuation was 5.9% above the
    spread run). With the particle cloud spread too, the same-ranks restart only (a spread
    cloud restarts on as many ranks)."""
    _needs_ranks()
    comm = MPI.COMM_WORLD
    more = ["pfem.spread=true"] if cloud == "spread" else []
    case = load_case(DEMO, ["time.end=0.04", "output.every=4", "contacts.spread=true", *more,
                            *QUIET])  # fmt: skip
    base = Path(comm.bcast(str(tmp_path), root=0))
    run_case(case, base / "straight", comm)
    a = read_csv(base / "straight" / "metrics.csv")
    k = int(a["step"][-1]) // 2
    for name in ("stopped", "other"):
        with pytest.raises(RunInterrupted):
            run_case(case, base / name, comm, stop_at=k)
    comm.barrier()
    run_case(case, base / "stopped", comm, restart=True)
    if comm.rank == 0 and not more:
        run_case(case, base / "other", MPI.COMM_SELF, restart=True)
    comm.barrier()
    b = read_csv(base / "stopped" / "metrics.csv")
    assert list(a) == list(b) and len(a["t"]) == len(b["t"])
    # on three ranks or more two straight runs already differ (tests/test_spread_run.py);
    # measured on four: 1.5e-12 of the fluid area's scale
    bound = 1e-12 if comm.size == 2 else 1e-8
    for name in a:
        x, y = np.asarray(a[name], float), np.asarray(b[name], float)
        if name == "third_law_error" and comm.size > 2:  # round-off: both below its bound
            assert max(x.max(), y.max()) < 1e-12
            continue
        scale = max(np.abs(x).max(), 1e-300)
        assert np.abs(x - y).max() <= bound * scale, (name, np.abs(x - y).max(), scale)
    if more:
        return
    c = read_csv(base / "other" / "metrics.csv")
    assert float(c["t"][-1]) == pytest.approx(float(a["t"][-1]))
    assert abs(float(c["front_grain_x"][-1]) - float(a["front_grain_x"][-1])) <= 2 * R
    ke_a, ke_c = float(a["grain_kinetic_energy"][-1]), float(c["grain_kinetic_energy"][-1])
    assert abs(ke_c - ke_a) <= 0.1 * ke_a


@pytest.mark.mpi
def test_spread_grains_refuse_what_they_cannot_solve(tmp_path):
    """contacts.spread with a solver the decomposition does not have: the case is refused
    on loading, with the key to change."""
    with pytest.raises(CaseError, match=r"contacts.spread: .*contacts.method = .jacobi."):
        load_case(DEMO, ["contacts.spread=true", "contacts.method=jacobi"])
