"""Behaviour kept: short runs reproduce their stored metrics.csv (tests/golden.py) to 1e-12
of each column's scale, on one rank and on two (the spread cloud's and the spread grains' on
two only; each against its own golden file: the two-rank runs differ from the serial ones
at round-off, which the remeshing amplifies). The
runs solve with the runs' own GMRES, which repeats bit for bit on one rank and on two."""

from mpi4py import MPI

import numpy as np
import pytest
from golden import HORIZON, RUNS, compare, golden_path, run

from pfemdem_fenicsx import kernels
from pfemdem_fenicsx.io import read_csv

#: runs with grains: their goldens come from the compiled (numba) contact solver, the default
#: where numba is installed; the numpy solver stops at other solutions within the tolerance
WITH_GRAINS = {
    "dam_break_grains",
    "dam_break_grains_spread",
    "dam_break_grains_all_spread",
    "collapse_dry",
}


@pytest.mark.mpi
@pytest.mark.parametrize("name", list(RUNS))
def test_golden_output_is_reproduced(tmp_path, name, record_property):
    comm = MPI.COMM_WORLD
    want = golden_path(name, comm.size)
    if not want.exists():
        pytest.skip(f"no golden output for {comm.size} ranks")
    if name in WITH_GRAINS and not kernels.HAVE_NUMBA:
        pytest.skip("the grains goldens are made with the compiled contact solver (numba)")
    out = comm.bcast(tmp_path / name, root=0)
    got = run(name, out, comm)
    until = HORIZON.get(comm.size, {}).get(name, np.inf)
    problems = compare(read_csv(got), read_csv(want), until=until) if comm.rank == 0 else None
    problems = comm.bcast(problems, root=0)
    record_property("measured", "reproduced" if not problems else f"{len(problems)} columns off")
    assert not problems, "\n".join(problems)


#: the numpy kernels against the compiled golden of the grains dam break: the columns a user
#: reads the run by, and the largest difference to each column's scale over the 0.1 s (the
#: measured difference in the comment; the bound about three times it)
NUMPY_BOUNDS = {
    "Z": 3e-2,  # the water front: 1.1e-2
    "fluid_area": 1e-2,  # 4.0e-3
    "potential_energy": 5e-3,  # 1.7e-3
    "mechanical_energy": 5e-3,  # 1.1e-3
    "immersed_grain_area": 4e-2,  # 1.3e-2
    "Z_grain": 0.1,  # the grain front: 3.2e-2
    "contacts": 0.15,  # 4.9e-2
}


def test_numpy_kernels_reproduce_the_compiled_golden(tmp_path, record_property):
    """The grains dam break on the numpy kernels (``kernels.backend = "numpy"``: the contact
    detection and colour-by-colour Gauss-Seidel, the plain-Python deposit, the numpy
    overlaps and projections) against the golden the compiled kernels made. The two contact
    solvers stop at different solutions within the contact tolerance, the settled packing
    differs by as much, and 0.1 s of the flow amplifies it: the runs agree in their fronts,
    area and energies to the bounds above, not to round-off. Newton's third law holds to
    round-off on both. Needs no numba."""
    want = read_csv(golden_path("dam_break_grains", 1))
    got = read_csv(run("dam_break_grains", tmp_path / "numpy", MPI.COMM_SELF,
                       ["kernels.backend=numpy"]))  # fmt: skip
    assert list(got) == list(want) and len(got["t"]) == len(want["t"])
    worst = {}
    for k in NUMPY_BOUNDS:
        scale = max(float(np.abs(want[k]).max()), 1e-300)
        worst[k] = float(np.abs(got[k] - want[k]).max()) / scale
    record_property("measured", ", ".join(f"{k} {v:.1e}" for k, v in worst.items()))
    assert all(worst[k] <= b for k, b in NUMPY_BOUNDS.items()), worst
    assert np.abs(got["third_law_error"]).max() < 1e-10
