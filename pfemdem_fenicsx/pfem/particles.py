"""The fluid as a cloud of particles: positions, velocities, pressure (numpy arrays).

Every array lives on rank 0 in a parallel run (the remesher is serial); the fluid solver
receives and returns nodal values through ``ParticleMap``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class FluidParticles:
    """Particle state at the start of a step: x^n, u^n, p^n, the target size h and a
    persistent identity per particle (kept through adaptation; new particles get new ones)."""

    x: np.ndarray  # (N, 2) positions
    u: np.ndarray  # (N, 2) velocities
    p: np.ndarray  # (N,) pressure
    h: np.ndarray  # (N,) size-field value at the particle
    ids: np.ndarray | None = None  # (N,) int64 identities (default 0..N-1)
    # (N, 2) and (N,): du/dt and dp/dt over the last step (zero at the start), for the
    # solver's initial guess u^n + dt du/dt, p^n + dt dp/dt
    dudt: np.ndarray | None = None
    dpdt: np.ndarray | None = None

    def __post_init__(self):
        if self.ids is None:
            self.ids = np.arange(len(self.x), dtype=np.int64)
        if self.dudt is None:
            self.dudt = np.zeros_like(self.u)
        if self.dpdt is None:
            self.dpdt = np.zeros_like(self.p)

    @property
    def n(self) -> int:
        return len(self.x)

    def fields(self) -> dict[str, np.ndarray]:
        return {"u": self.u, "p": self.p, "h": self.h, "dudt": self.dudt, "dpdt": self.dpdt}

    @classmethod
    def from_fields(cls, x: np.ndarray, f: dict[str, np.ndarray]) -> FluidParticles:
        return cls(x=x, u=f["u"], p=f["p"], h=f["h"], dudt=f.get("dudt"), dpdt=f.get("dpdt"))

    def check(self) -> None:
        n = self.n
        for name in ("u", "p", "h", "ids"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"particle field {name} has {len(getattr(self, name))} != {n}")
        if not (np.isfinite(self.x).all() and np.isfinite(self.u).all()):
            raise ValueError("non-finite particle positions or velocities")


#: x^{n+1} = x^n + dt u^{n+1} + c dt (u^{n+1} - u^n): the coefficient c of each scheme.
ADVECTION_SCHEMES = {"euler": 0.0, "trapezoidal": -0.5, "eq22": 1.0, "eq22-half": 0.5}


def advect(
    x: np.ndarray, u_old: np.ndarray, u_new: np.ndarray, dt: float, scheme: str = "eq22-half"
) -> np.ndarray:
    """New positions from the velocities at the start and end of the step.

    All schemes are x^n + dt u^{n+1} + c dt (u^{n+1} - u^n), the family of eq (22):
    ``"eq22"`` (c = 1) is eq (22) as printed; ``"eq22-half"`` (c = 1/2) is its Taylor form
    with the factor 1/2 on the acceleration term, a (u^{n+1} - u^n)/dt dt^2 / 2;
    ``"trapezoidal"`` (c = -1/2) is x^n + dt (u^n + u^{n+1}) / 2, exact for a constant
    acceleration; ``"euler"`` (c = 0) is x^n + dt u^{n+1}.
    Measured on the dam break (docs/pfem.md), the area change over the run is linear in c:
    -2.0% (trapezoidal), -1.0% (euler), +0.9% (eq22), and close to zero for c = 1/2.
    """
    try:
        c = ADVECTION_SCHEMES[scheme]
    except KeyError:
        raise ValueError(f"unknown advection scheme {scheme!r}") from None
    return x + dt * u_new + c * dt * (u_new - u_old)
