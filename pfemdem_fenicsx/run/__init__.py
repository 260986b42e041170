"""The run layer: the loop of the paper's Figure 4 over phases that own their state, the time
control, the output, checkpoints and restart, and the drivers of dry and fixed-mesh runs.
Only this layer composes the physics with the case, prints and writes files."""

from pfemdem_fenicsx.run.loop import run_case, run_pfem

__all__ = ["run_case", "run_pfem"]
