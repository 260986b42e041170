"""Behaviour kept: three short runs reproduce their stored metrics.csv (tests/golden.py) to
1e-12 of each column's scale, on one rank and on two (each against its own golden file: the
two-rank runs differ from the serial ones at round-off, which the remeshing amplifies). The
runs solve with the runs' own GMRES, which repeats bit for bit on one rank and on two."""

from mpi4py import MPI

import numpy as np
import pytest
from golden import HORIZON, RUNS, compare, golden_path, run

from pfemdem_fenicsx.dem import contact_kernels
from pfemdem_fenicsx.io import read_csv

#: runs with grains: their goldens come from the compiled (numba) contact solver, the default
#: where numba is installed; the numpy solver stops at other solutions within the tolerance
WITH_GRAINS = {"dam_break_grains", "collapse_dry"}


@pytest.mark.mpi
@pytest.mark.parametrize("name", list(RUNS))
def test_golden_output_is_reproduced(tmp_path, name, record_property):
    comm = MPI.COMM_WORLD
    want = golden_path(name, comm.size)
    if not want.exists():
        pytest.skip(f"no golden output for {comm.size} ranks")
    if name in WITH_GRAINS and not contact_kernels.HAVE_NUMBA:
        pytest.skip("the grains goldens are made with the compiled contact solver (numba)")
    out = comm.bcast(tmp_path / name, root=0)
    got = run(name, out, comm)
    until = HORIZON.get(comm.size, {}).get(name, np.inf)
    problems = compare(read_csv(got), read_csv(want), until=until) if comm.rank == 0 else None
    problems = comm.bcast(problems, root=0)
    record_property("measured", "reproduced" if not problems else f"{len(problems)} columns off")
    assert not problems, "\n".join(problems)
