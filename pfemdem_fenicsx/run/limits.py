"""Where the methods were measured to fail (``benchmarks/stability_map.py``, docs/stability.md),
and the warnings a run gives when its case goes past those limits: once, naming the limit and
the key to change. The run still runs: a warning is a measured risk, not an error.

- ``PFEM_CFL_LIMIT``: the smallest largest-stable CFL number of the particles' advection over
  the map's grid (the water dam break and the sloshing tank, alpha 1.1 to 1.8, uniform and
  graded meshes); above it some scene of the grid inverted elements.
- ``GRAIN_FRACTION_LIMIT``: the largest sub-step fraction (``contacts.substep_fraction``) with
  which the dense flow of the map (the dry collapse) kept every overlap below 1e-2 r_min, with
  either sub-step rule; the next value tried, twice as large, did not.
- The explicit drag (``coupling.scheme = "explicit"``) is stable, over the map, for steps up
  to about the fluid's drag relaxation time rho_f eps / K at a node (0.08 to 16 times it),
  and in a packed bed not even at 0.05 times its first step's (docs/stability.md);
  ``explicit_drag_time`` gives it for a step's exchange fields.
"""

from __future__ import annotations

import numpy as np

from pfemdem_fenicsx.case import Case

PFEM_CFL_LIMIT = 0.738
GRAIN_FRACTION_LIMIT = 0.1


def case_warnings(case: Case) -> list[str]:
    """The limits the case's keys pass, each with the key to change (empty: none)."""
    out = []
    if case.pfem is not None and case.pfem.cfl > PFEM_CFL_LIMIT:
        out.append(f"pfem.cfl = {case.pfem.cfl:g} is above {PFEM_CFL_LIMIT:g}, the largest CFL "
                   "number with which every scene of the stability map advected its particles "
                   "without inverting an element (docs/stability.md): lower pfem.cfl")  # fmt: skip
    if case.grains is not None and case.contacts.substep_fraction > GRAIN_FRACTION_LIMIT:
        out.append(f"contacts.substep_fraction = {case.contacts.substep_fraction:g} is above "
                   f"{GRAIN_FRACTION_LIMIT:g}, the largest with which the stability map's dense "
                   "flow kept the grains' overlaps below 1e-2 r_min (docs/stability.md): lower "
                   "contacts.substep_fraction")  # fmt: skip
    if case.pfem is not None and case.pfem.spread and spread_problems(case):
        out.append("pfem.spread: on several ranks the run is refused, as it is not yet spread "
                   "with " + "; ".join(spread_problems(case)) + " (on one rank it runs as "
                   "pfem.spread = false)")  # fmt: skip
    return out


def spread_problems(case: Case) -> list[str]:
    """Why ``case`` cannot run with ``pfem.spread`` on several ranks (empty: it can; the
    spread cloud of ``run.spread_cloud`` does not spread these yet)."""
    pf, out = case.pfem, []
    if case.grains and not case.contacts.spread:
        out.append("grains stepped on rank 0 (set contacts.spread = true)")
    if pf.adapt_now:
        out.append("pfem.adapt_now = true")
    if any(getattr(w, "manning", 0.0) for w in case.walls):
        out.append("rough walls (manning)")
    if case.probes or case.pressure_sensors or case.output.wall_loads:
        out.append("probes, pressure sensors or wall loads")
    return out


def explicit_drag_time(eps: np.ndarray, K: np.ndarray, rho: float) -> float:
    """The shortest drag relaxation time of the fluid, rho eps / K, over the nodes with drag
    (inf where none has any): a step much longer makes the explicit drag unstable."""
    eps, K = np.asarray(eps).ravel(), np.asarray(K).ravel()
    on = K > 0
    return float((rho * eps[on] / K[on]).min()) if on.any() else np.inf


def explicit_drag_warning(dt: float, t: float, bound: float) -> str | None:
    """The warning for a step of the explicit drag longer than ``bound``
    (``explicit_drag_time``), or None."""
    if not dt > bound:
        return None
    return (f"t = {t:.6g} s: dt = {dt:.3g} s is {dt / bound:.3g} times the fluid's drag "
            f"relaxation time rho_f eps / K = {bound:.3g} s, beyond which the stability map "
            "found the explicit drag unstable (docs/stability.md): set coupling.scheme = "
            '"semi-implicit", or lower pfem.dt_max')  # fmt: skip
