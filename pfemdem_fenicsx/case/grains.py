"""The case sections of the grains: the material, count and sizes (``[grains]``), how they are
packed and settled (``[packing]``), the contact solver (``[contacts]``), when a dry pile is at
rest (``[rest]``) and which kernels run (``[kernels]``). The closure of their fluid force is
``[coupling]``, ``coupling.closure.Closure``."""

from __future__ import annotations

import math
from dataclasses import dataclass

from pfemdem_fenicsx import kernels
from pfemdem_fenicsx.case.sections import polygon_problems
from pfemdem_fenicsx.params import in_range, nonnegative, one_of, positive, spec


@dataclass(frozen=True)
class GrainsSection:
    region: list[list[float]] = spec(
        doc="polygon filled with grains, counter-clockwise (bottom rows first)", unit="m"
    )
    radius: float = spec(check=positive, doc="mean grain radius r", unit="m")
    density: float = spec(check=positive, doc="grain density", unit="kg/m^3")
    count: int = spec(0, nonnegative, "number of grains (give count or mass)")
    mass: float = spec(0.0, nonnegative, "total grain mass per unit depth (or count)", "kg/m")
    polydispersity: float = spec(1.0, in_range(1.0, 10.0), "k: radii uniform in [r/k, r k]")
    seed: int = spec(0, nonnegative, "seed of the radii and the packing (same seed, same grains)")

    def problems(self) -> list[str]:
        out = polygon_problems("grains.region", self.region)
        if (self.count > 0) == (self.mass > 0):
            out.append("grains: give exactly one of grains.count and grains.mass")
        return out


@dataclass(frozen=True)
class PackingSection:
    method: str = spec(
        "ballistic",
        one_of("ballistic", "level", "lattice"),
        "how the region is filled: each grain dropped to rest on two others (level: dropped "
        "over the deposit's lowest part), or a loose hexagonal lattice dropped straight down",
    )
    direction: list[float] = spec(
        [0.0, -1.0],
        doc="the direction the deposit packs the grains towards (the region turned so that "
        "it points down, filled, turned back): towards a slope, for a slab that lies on it; "
        "any length but zero",
    )
    settle: bool = spec(True, doc="pack the grains under gravity before t = 0")
    settle_dt: float = spec(5e-4, positive, "time step of the settling phase", "s")
    settle_speed: float = spec(
        0.01,
        positive,
        "settled when the grains' rms displacement in a settle_hold window, over settle_hold, "
        "is lower (and no higher than in the window before)",
        "m/s",
    )
    settle_hold: float = spec(
        0.05, positive, "the window over which the settling speed is measured", "s"
    )
    settle_max_time: float = spec(5.0, positive, "give up settling after this long", "s")
    settle_max_iter: int = spec(200, positive, "contact sweeps per settling step")
    settle_statics: bool = spec(
        False,
        doc="first look for contact forces that hold the deposit at rest (a linear programme, "
        "docs/grains.md); where they exist no settling step is taken",
    )

    def problems(self) -> list[str]:
        d = self.direction
        if len(d) != 2 or not all(math.isfinite(v) for v in d) or math.hypot(*d) == 0:
            return [f"packing.direction: a non-zero 2D vector, got {d}"]
        return []


@dataclass(frozen=True)
class ContactsSection:
    friction: float = spec(0.5, nonnegative, "Coulomb coefficient between grains")
    wall_friction: float = spec(0.5, nonnegative, "Coulomb coefficient between grains and walls")
    tolerance: float = spec(
        1e-3,
        positive,
        "contact solver: converged once its residual (contacts.convergence) times dt is below "
        "tolerance * r",
    )
    max_iter: int = spec(1000, positive, "contact solver: most sweeps per step")
    method: str = spec(
        "gauss-seidel",
        one_of("gauss-seidel", "jacobi", "apgd"),
        "contact solver (benchmarks/contact_solvers.py compares them; docs/grains.md)",
    )
    convergence: str = spec(
        "change",
        one_of("change", "normal", "overlap"),
        "contact solver's stopping test, against tolerance * r / dt: the largest change of a "
        "contact velocity, normal complementarity after a sweep, or end-of-step overlap",
    )
    queue: bool = spec(
        True,
        doc="compiled Gauss-Seidel with convergence = change: solve the contacts from a queue "
        "(a contact is solved again when a neighbour changed by more than the tolerance) "
        "instead of in full sweeps",
    )
    verlet_skin: float = spec(
        0.5, in_range(1e-3, 10.0), "skin of the neighbour list, in units of the smallest radius"
    )
    substep_fraction: float = spec(
        0.1, in_range(1e-3, 1.0), "sub-steps: a grain moves at most this fraction of d_min"
    )
    substep_rule: str = spec(
        "absolute",
        one_of("absolute", "relative"),
        "what substep_fraction bounds: each grain's displacement (absolute, the paper's) or "
        "the displacement between grains in contact range and against a wall's normal, with "
        "no grain moving more than a quarter of the Verlet skin (relative)",
    )
    spread: bool = spec(
        False,
        doc="on several ranks, each rank steps the grains of its region (owned grains and "
        "ghosts, the contact problem decomposed: docs/parallel.md); the grain-fluid exchange "
        "stays on rank 0 unless pfem.spread is on too. Needs method = gauss-seidel, "
        "convergence = change and substep_rule = absolute",
    )
    spread_budget: float = spec(
        2.0,
        in_range(1.0, 100.0),
        "with spread on several ranks: the decomposed contact solve may take this many times "
        "max_iter solves per contact (its gluing re-solves the contacts at the cuts: the "
        "2000-grain collapse of cases/granular_collapse_dry.toml needs up to 1411 on 3 ranks "
        "where the serial solve needs 784; docs/parallel.md)",
    )

    def problems(self) -> list[str]:
        if not self.spread:
            return []
        out = []
        if self.method != "gauss-seidel":
            out.append(f"contacts.spread: the spread grains solve by Gauss-Seidel, not "
                       f"contacts.method = {self.method!r}")  # fmt: skip
        if self.convergence != "change":
            out.append(f"contacts.spread: the spread grains test convergence by 'change', not "
                       f"contacts.convergence = {self.convergence!r}")  # fmt: skip
        if self.substep_rule != "absolute":
            out.append("contacts.spread: the spread grains take the absolute sub-step rule, not "
                       f"contacts.substep_rule = {self.substep_rule!r}")  # fmt: skip
        return out


@dataclass(frozen=True)
class RestSection:
    speed: float = spec(
        0.0, nonnegative, "dry runs: end once the pile's rms speed is lower (0: never)", "m/s"
    )
    check_every: int = spec(50, positive, "steps between checks of rest.speed")
    hold: float = spec(0.05, positive, "the pile is at rest once below rest.speed this long", "s")


@dataclass(frozen=True)
class KernelsSection:
    backend: str = spec(
        "auto",
        one_of(*kernels.CHOICES),
        "the loops of contact detection and solve, packing and the grain-fluid overlaps: "
        "compiled (numba, the fast extra) or their numpy twins; auto: the environment's "
        f"{kernels.ENVIRONMENT}, else compiled where numba is installed",
    )

    def problems(self) -> list[str]:
        if self.backend == "compiled" and not kernels.HAVE_NUMBA:
            return ["kernels.backend: 'compiled' needs numba (pip install numba, or the fast "
                    "extra); 'auto' falls back to numpy"]  # fmt: skip
        return []


#: keys that moved out of [grains]: old key -> its place now
MOVED = {
    **{
        k: f"contacts.{k}"
        for k in (
            "friction",
            "wall_friction",
            "tolerance",
            "max_iter",
            "method",
            "convergence",
            "queue",
            "verlet_skin",
            "substep_fraction",
        )
    },
    "backend": "kernels.backend",
    "packing": "packing.method",
    "packing_direction": "packing.direction",
    **{
        k: f"packing.{k}"
        for k in (
            "settle",
            "settle_dt",
            "settle_speed",
            "settle_hold",
            "settle_max_time",
            "settle_max_iter",
            "settle_statics",
        )
    },
    "rest_speed": "rest.speed",
    "rest_check_every": "rest.check_every",
    "rest_hold": "rest.hold",
    "drag": "coupling.scheme",
    "eps_min": "coupling.eps_min",
    "drag_eps_scale": "coupling.eps_scale",
    **{
        k: f"coupling.{k}"
        for k in (
            "drag_law",
            "volume_factor",
            "closure",
            "kernel_radius",
            "kernel",
            "drag_eps",
            "self_induced",
        )
    },
}
