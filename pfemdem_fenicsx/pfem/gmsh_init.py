"""gmsh started with the process's signal handlers kept.

``gmsh.initialize`` puts the default handlers of SIGINT and SIGTERM back, even when it is
not interruptible: a run that should stop at the end of its step, with a checkpoint, would
be killed instead. ``initialize`` hands the handlers the process had back to it.
"""

from __future__ import annotations

import signal

SIGNALS = (signal.SIGINT, signal.SIGTERM)


def initialize() -> None:
    """``gmsh.initialize(interruptible=False)``, quiet, keeping the SIGINT and SIGTERM
    handlers in force before it."""
    import gmsh

    kept = {s: signal.getsignal(s) for s in SIGNALS}
    gmsh.initialize(interruptible=False)
    gmsh.option.setNumber("General.Terminal", 0)
    for s, handler in kept.items():
        if handler is not None:
            try:
                signal.signal(s, handler)
            except ValueError:  # not the main thread: it cannot have set any either
                pass
