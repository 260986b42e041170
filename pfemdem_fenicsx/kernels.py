"""One switch between the compiled kernels (numba, in the ``fast`` extra) and their numpy
twins, for every loop that has both: contact detection and the projected Gauss-Seidel, the
ballistic deposit, and the grain-fluid overlaps and projections.

The choice is, from the first that is set: ``use(...)`` (a run calls it with its case's
``kernels.backend`` unless that is ``auto``), the environment variable ``PFEMDEM_KERNELS``,
then ``auto``: compiled where numba is installed. ``using(...)`` sets it for a block.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

try:
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None
    HAVE_NUMBA = False

CHOICES = ("auto", "compiled", "numpy")
ENVIRONMENT = "PFEMDEM_KERNELS"
_choice: str | None = None  # set by use(); None: the environment's, else auto


def _checked(choice: str, where: str) -> str:
    if choice not in CHOICES:
        raise ValueError(f"{where}: the kernels are one of {', '.join(CHOICES)}, not {choice!r}")
    if choice == "compiled" and not HAVE_NUMBA:
        raise ValueError(f"{where}: compiled kernels need numba (pip install numba, or the fast "
                         "extra); 'auto' falls back to numpy")  # fmt: skip
    return choice


def choice() -> str:
    """The choice in force: ``use``'s, else the environment's, else ``auto``."""
    if _choice is not None:
        return _choice
    return _checked(os.environ.get(ENVIRONMENT, "auto"), ENVIRONMENT)


def use(kind: str | None) -> None:
    """Set the choice (``auto``, ``compiled`` or ``numpy``); None goes back to the
    environment's."""
    global _choice
    _choice = None if kind is None else _checked(kind, "kernels")


def compiled() -> bool:
    """Whether the compiled kernels run."""
    kind = choice()
    return HAVE_NUMBA if kind == "auto" else kind == "compiled"


@contextmanager
def using(kind: str | None) -> Iterator[None]:
    """``use(kind)`` for the block, then the previous choice again."""
    global _choice
    before = _choice
    use(kind)
    try:
        yield
    finally:
        _choice = before
