import pytest

import pfemdem_fenicsx  # noqa: F401  (orders the dolfinx-solver imports first)

SOLVERS = ["gmres-fieldsplit", "mumps"]


@pytest.fixture(params=SOLVERS)
def solver_kind(request):
    return request.param
