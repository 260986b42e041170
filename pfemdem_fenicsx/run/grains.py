"""The grain phase of a coupled run: the grains and their exchange with the fluid."""

from __future__ import annotations

from pathlib import Path

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.case import Case
from pfemdem_fenicsx.coupling.closure import PAPER
from pfemdem_fenicsx.coupling.exchange import Exchange, grain_exchange, step_grains_in_fluid
from pfemdem_fenicsx.coupling.overlaps import mesh_overlaps
from pfemdem_fenicsx.dem.contacts import max_overlap
from pfemdem_fenicsx.dem.step import AdvanceInfo
from pfemdem_fenicsx.errors import SimulationError
from pfemdem_fenicsx.io import SeriesWriter, write_disc_frame
from pfemdem_fenicsx.pfem.walls import WallSet
from pfemdem_fenicsx.run.build import closure_for, contact_law_for, grains_for, settle_grains
from pfemdem_fenicsx.tags import Boundary
from pfemdem_fenicsx.timing import StageTimer


class GrainPhase:
    """The grains of a coupled PFEM-DEM run and their exchange with the fluid.

    Rank 0 holds the grains, as it holds the fluid particles; the nodal exchange fields are
    scattered to the fluid solver's ranks through the particle maps. Per step ``project``
    projects the grains on the new mesh and hands eps, K, v_hat, phi and v to the solver
    (Figure 4, "project grains"); after the fluid solve ``advance`` takes the fluid force on
    each grain and runs the sub-stepped NSCD step with it ("solve contacts", "advect"). The
    contact force of that step is kept as F_c^n of eq (20) for the next prediction.

    Collective: the constructor, ``settle``, ``project`` and ``metrics`` (call them on every
    rank). Rank 0 only: ``advance``, ``write`` and ``save``.
    """

    def __init__(
        self, case: Case, comm: MPI.Comm, timer: StageTimer, out: Path, build: bool = True
    ):
        """``build=False``: no grains yet (a restart puts them back, ``checkpoint``)."""
        self.case, self.comm, self.timer, self.out = case, comm, timer, out
        self.root = comm.rank == 0
        self.gs = case.grains
        self.gravity = np.asarray(case.physics.gravity, dtype=float)
        self.law = contact_law_for(case)
        self.closure = closure_for(case)
        # the third law's scale: the buoyancy of every grain immersed (set with the grains)
        self.force_scale = 0.0
        self.g = grains_for(case) if self.root and build else None
        n = self.g.count if self.g is not None else 0
        self.f_contact = np.zeros((n, 2))
        self.f_fluid = np.zeros((n, 2))
        self.age = np.zeros(n)  # time each grain has been in the fluid (self-induced correction)
        self.ex: Exchange | None = None
        self.info: AdvanceInfo | None = None
        self.balance = 0.0  # largest |what the fluid gets + what the grains get| / force scale
        self.volume0: float | None = None  # fluid volume of the first output
        self.series = SeriesWriter(out, "grains", "vtp") if case.output.vtk and self.root else None
        if self.g is not None:
            r = self.g.r
            self.set_force_scale()
            c = self.closure
            how = "the paper's closure" if c == PAPER else (
                f"kernel {c.kernel_radius:g} r, {c.drag_eps} voidage"
                + (", self-induced correction" if c.self_induced else ""))  # fmt: skip
            print(f"  {n} grains, r in [{r.min():.4g}, {r.max():.4g}] m, {self.gs.drag} drag, "
                  f"{how}", flush=True)  # fmt: skip

    def set_force_scale(self) -> None:
        """Rank 0: the third law's scale, the buoyancy of every grain immersed."""
        g_abs = float(np.linalg.norm(self.gravity))
        self.force_scale = self.case.fluid.density * g_abs * float(np.pi * (self.g.r**2).sum())

    def exchange_summary(self) -> dict:
        """Rank 0: the last exchange's columns of metrics.csv (a restart keeps only these)."""
        if self.ex is None:
            return dict(getattr(self, "_summary", {"eps_overshoot": 0, "beta_m_max": 0.0}))
        return {"eps_overshoot": self.ex.overshoot,
                "beta_m_max": float(self.ex.beta_m.max(initial=0.0))}  # fmt: skip

    @property
    def immersed(self) -> float:
        """Rank 0: the grains' area inside this step's mesh (0 before the first projection)."""
        return float(self.ex.volume.sum()) if self.ex is not None else 0.0

    def settle(self, walls: WallSet) -> None:
        """Pack the grains under gravity with the walls held, before t = 0 (dry)."""
        if not self.gs.settle or not self.root:
            return
        ts, ns = settle_grains(self.case, self.g, walls, self.timer, self.comm)
        how = f"settled in {ts:.3g} s ({ns} steps)" if ns else "held at rest by static forces"
        print(f"  grains {how}", flush=True)
        # at rest the contacts carry the grains' weight: F_c^0 of eq (20)
        self.f_contact = -self.g.m[:, None] * self.gravity

    def project(self, parts, tri, dt: float, vmap, qmap, solver) -> None:
        """Project the grains on this step's mesh and set the solver's exchange fields."""
        with self.timer("coupling"):
            f = None
            if self.root:
                g = self.g
                self.ex = grain_exchange(
                    g.y,
                    g.r,
                    g.m,
                    g.v,
                    self.f_contact,
                    parts.x,
                    tri.cells,
                    parts.u,
                    self.case.fluid.density,
                    self.case.fluid.viscosity,
                    dt,
                    self.gravity,
                    eps_min=self.gs.eps_min,
                    scheme=self.gs.drag,
                    closure=self.closure,
                    age=self.age,
                )
                self.age = np.where(self.ex.volume > 0, self.age + dt, 0.0)
                f = self.ex.fields
            for names, m in ((("eps", "K", "phi", "phi_c", "kappa"), qmap),
                             (("v_hat", "q", "v"), vmap)):  # fmt: skip
                m.to_functions([f[k] for k in names] if f else None,
                               [solver.fields[k] for k in names])  # fmt: skip

    def advance(self, parts, tri, u_new: np.ndarray, p_new: np.ndarray, t: float, dt: float,
                walls: WallSet) -> None:  # fmt: skip
        """Rank 0: the fluid force on each grain from the solved u, p, Newton's third law
        checked against what the fluid received, then the NSCD step from t to t + dt."""
        g = self.g
        surface = tri.edges[tri.colours == Boundary.FREE_SURFACE]
        F, imbalance, self.f_contact, self.info = step_grains_in_fluid(
            g, self.ex, parts.x, tri.cells, parts.u, u_new, p_new, t, dt, self.gravity, walls,
            self.law, self.gs.substep_fraction, self.timer, self.force_scale, surface,
        )  # fmt: skip
        self.balance = max(self.balance, imbalance)
        if not np.isfinite(g.y).all() or not np.isfinite(g.v).all():
            raise SimulationError(f"t = {t + dt:.6g} s: non-finite grain state")
        self.f_fluid = F

    def metrics(self, parts, tri, mesh_area: float, walls: WallSet) -> dict:
        """Grain columns of metrics.csv (computed on rank 0, the same on every rank)."""
        row = None
        if self.root:
            g, gs, mc = self.g, self.gs, self.case.metrics
            ov = mesh_overlaps(g.y, g.r, parts.x, tri.cells)
            immersed = float(ov.area.sum()) * self.closure.volume_factor
            bottom = g.y[:, 1] - g.r
            # the grain front: the furthest grain of the layer along the floor
            floor = bottom <= bottom.min() + mc.grain_front_layer * gs.radius
            info = self.info
            row = {
                "fluid_volume": mesh_area - immersed,
                "immersed_grain_area": immersed,
                "front_fluid_x": float(parts.x[tri.used, 0].max()),
                "front_grain_x": float((g.y[floor, 0] + g.r[floor]).max()),
                "grain_kinetic_energy": g.kinetic_energy(),
                "grain_max_speed": g.max_speed(),
                "max_overlap": max_overlap(g, walls),
                "contacts": info.contacts.count if info and info.contacts else 0,
                "substeps": info.substeps if info else 0,
                "dem_iterations": info.iterations if info else 0,
                "dem_converged": int(info.converged) if info else 1,
                "third_law_error": self.balance,
                **self.exchange_summary(),
            }
            if mc.front_length > 0:
                row["Z_grain"] = (row["front_grain_x"] - mc.front_origin) / mc.front_length
        row = self.comm.bcast(row, root=0)
        self.balance = 0.0
        if self.volume0 is None:
            self.volume0 = row["fluid_volume"]
        row["fluid_volume_change"] = row["fluid_volume"] / self.volume0 - 1.0
        return row

    def write(self, t: float):
        """Rank 0: one VTP of the discs in the grains series; returns (centres, radii)."""
        g = self.g
        if self.series is not None:
            with self.timer("output"):
                write_disc_frame(self.series, self.out, t, g, fluid_force=self.f_fluid)
        return g.y, g.r

    def save(self, t: float) -> None:
        """Rank 0: grains_final.npz, the state at the end of the run."""
        g = self.g
        np.savez(self.out / "grains_final.npz", y=g.y, v=g.v, w=g.w, r=g.r, m=g.m, t=t)
