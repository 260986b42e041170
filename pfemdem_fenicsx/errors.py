"""The error a run stops with."""

from __future__ import annotations


class SimulationError(RuntimeError):
    """A run could not go on (solver failure, non-finite state, a phase that would not
    settle); the outputs written so far are kept."""
