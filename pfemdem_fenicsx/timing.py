"""Per-stage wall-clock timers that every part of a run reports into."""

from __future__ import annotations

import csv
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

#: The stages every run reports, in this order (others may be added by name): remesh
#: (triangulation, alpha shape, colouring, adaptation; numpy), mesh (dolfinx create_mesh and
#: facet tags), setup (spaces, forms from the compiled ones, matrix, particle maps), assembly,
#: solve, advection (gather, advect, wall projection), dem, coupling, output.
STAGES = ("remesh", "mesh", "setup", "assembly", "solve", "advection", "dem", "coupling", "output")


@dataclass
class StageTimer:
    """Accumulates calls and seconds per stage; ``with timer("solve"): ...``."""

    totals: dict[str, float] = field(default_factory=lambda: dict.fromkeys(STAGES, 0.0))
    calls: dict[str, int] = field(default_factory=lambda: dict.fromkeys(STAGES, 0))

    @contextmanager
    def __call__(self, stage: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.add(stage, time.perf_counter() - t0)

    def add(self, stage: str, seconds: float, calls: int = 1) -> None:
        self.totals[stage] = self.totals.get(stage, 0.0) + seconds
        self.calls[stage] = self.calls.get(stage, 0) + calls

    def rows(self) -> list[tuple[str, int, float]]:
        return [(s, self.calls[s], self.totals[s]) for s in self.totals]

    def table(self) -> str:
        """Calls, seconds, ms per call and share of the total; a sub-stage ("dem-solve") is
        part of its stage ("dem") and is left out of the total."""
        total = sum(v for k, v in self.totals.items() if "-" not in k) or 1.0
        lines = [f"{'stage':<10} {'calls':>7} {'total [s]':>10} {'per call [ms]':>14} {'share':>6}"]
        for stage, calls, secs in self.rows():
            per = 1e3 * secs / calls if calls else 0.0
            lines.append(f"{stage:<10} {calls:>7d} {secs:>10.3f} {per:>14.2f} {secs / total:>6.1%}")
        return "\n".join(lines)

    def write_csv(self, path: str | Path) -> None:
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(["stage", "calls", "total_s"])
            for stage, calls, secs in self.rows():
                w.writerow([stage, calls, f"{secs:.6f}"])
