"""The one switch between the compiled kernels and their numpy twins (``kernels``): the
environment sets it, ``use``/``using`` (a case's ``kernels.backend``) override it, a bad
value is refused with its source named, and the kernels that have twins follow it."""

from pathlib import Path

import numpy as np
import pytest

from pfemdem_fenicsx import kernels
from pfemdem_fenicsx.case import CaseError, load_case
from pfemdem_fenicsx.dem.packing import ballistic_deposit

ROOT = Path(__file__).resolve().parents[1]


def test_the_environment_sets_the_choice_and_use_overrides_it(monkeypatch):
    monkeypatch.setenv(kernels.ENVIRONMENT, "numpy")
    assert kernels.choice() == "numpy" and not kernels.compiled()
    if kernels.HAVE_NUMBA:
        with kernels.using("compiled"):
            assert kernels.compiled()
    assert kernels.choice() == "numpy"  # using() puts the previous choice back
    monkeypatch.setenv(kernels.ENVIRONMENT, "auto")
    assert kernels.compiled() == kernels.HAVE_NUMBA


def test_a_bad_choice_names_where_it_came_from(monkeypatch):
    monkeypatch.setenv(kernels.ENVIRONMENT, "fortran")
    with pytest.raises(ValueError, match=f"{kernels.ENVIRONMENT}: the kernels are one of"):
        kernels.compiled()
    monkeypatch.delenv(kernels.ENVIRONMENT)
    with pytest.raises(ValueError, match="kernels: the kernels are one of"):
        kernels.use("fortran")
    with pytest.raises(CaseError, match=r"kernels\.backend"):
        load_case(ROOT / "cases" / "demo.toml", ["kernels.backend=fortran"])


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba (the fast extra) not installed")
def test_the_kernels_follow_the_switch(monkeypatch):
    """The ballistic deposit runs its compiled kernel or its plain-Python twin as the switch
    says: the same deposit either way (the twins are equal), and the compiled one is the one
    a numba failure would show in."""
    r = np.full(50, 1e-3)
    box = [[0, 0], [0.02, 0], [0.02, 0.05], [0, 0.05]]
    calls = []
    real = ballistic_deposit.__globals__["_deposit_kernel"]

    def spy(*args):
        calls.append("compiled")
        return real(*args)

    monkeypatch.setitem(ballistic_deposit.__globals__, "_deposit_kernel", spy)
    with kernels.using("numpy"):
        a = ballistic_deposit(box, r, seed=1)
    assert calls == []
    with kernels.using("compiled"):
        b = ballistic_deposit(box, r, seed=1)
    assert calls == ["compiled"]
    np.testing.assert_array_equal(a, b)
