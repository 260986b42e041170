"""The grain phase of a coupled run: the grains and their exchange with the fluid (Figure 4,
"project grains", "solve contacts", "advect"); ``NoGrains`` stands for it in a run of the
fluid alone."""

from __future__ import annotations

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.case import Case
from pfemdem_fenicsx.coupling.closure import PAPER
from pfemdem_fenicsx.coupling.exchange import grain_exchange, step_grains_in_fluid
from pfemdem_fenicsx.coupling.overlaps import Overlaps, mesh_overlaps
from pfemdem_fenicsx.dem.contacts import max_overlap
from pfemdem_fenicsx.dem.parts import GrainPart
from pfemdem_fenicsx.errors import SimulationError
from pfemdem_fenicsx.pfem.walls import WallSet
from pfemdem_fenicsx.run import grain_parts, limits, part_exchange
from pfemdem_fenicsx.run.build import contact_law_for, grains_for, settle_grains
from pfemdem_fenicsx.run.cloud import CloudPhase, FEMesh
from pfemdem_fenicsx.run.progress import say
from pfemdem_fenicsx.tags import Boundary
from pfemdem_fenicsx.timing import StageTimer

#: the exchange's columns of metrics.csv before the first projection
NO_EXCHANGE = {"eps_overshoot": 0, "beta_m_max": 0.0}


class GrainPhase:
    """The grains of a coupled PFEM-DEM run and their exchange with the fluid.

    Rank 0 holds the grains, as it holds the fluid particles (with both spread, every rank
    holds them and projects them on its own elements: ``part_exchange``). Per step
    ``project`` projects the grains on the new mesh and hands eps, K, v_hat, phi and v to
    the solver; after the fluid solve ``advance`` takes the fluid force on each grain and
    runs the sub-stepped NSCD step with it. The contact force of that step is kept as F_c^n
    of eq (20) for the next prediction. Every method is collective.
    """

    def __init__(self, case: Case, comm: MPI.Comm, timer: StageTimer, cloud: CloudPhase,
                 walls: WallSet, build: bool = True):  # fmt: skip
        """The grains in the fluid of ``cloud``, between ``walls``; ``build=False``: no grains
        yet (a restart puts them back)."""
        self.comm, self.timer, self.root = comm, timer, comm.rank == 0
        self.case, self.cloud, self.walls = case, cloud, walls
        self.gravity = np.asarray(case.physics.gravity, dtype=float)
        self.density, self.viscosity = case.fluid.density, case.fluid.viscosity
        self.law = contact_law_for(case)
        self.closure = case.coupling
        self.fraction = case.contacts.substep_fraction
        self.g = grains_for(case) if self.root and build else None
        n = self.g.count if self.g is not None else 0
        self.f_contact, self.f_fluid = np.zeros((n, 2)), np.zeros((n, 2))
        self.age = np.zeros(n)  # time each grain has been in the fluid (self-induced correction)
        self.ex = None  # this step's exchange (rank 0)
        self.warned_drag = False  # the explicit drag's step warning, given once
        self.summary = dict(NO_EXCHANGE)  # the last exchange's columns of metrics.csv
        self.info, self.dt = None, 0.0  # the last NSCD step's AdvanceInfo, and its length
        self.balance = 0.0  # largest |what the fluid gets + what the grains get| / force scale
        self.volume0: float | None = None  # fluid volume of the first output
        self._pieces: tuple[int, Overlaps] | None = None  # (mesh number, own pieces on it)
        # contacts.spread on several ranks: every rank steps the grains of its region
        # (dem.distributed); rank 0 keeps all of them, gathered after each step, for the exchange
        self.spread = case.contacts.spread and comm.size > 1
        self.collective_state = self.spread
        self.part: GrainPart | None = None  # spread: this rank's grains (from the 1st step)
        self.contact_count = 0  # the last sub-step's contacts, over all ranks
        self.drag_eps = None  # spread: the drag's void fractions the ranks computed (rank 0)
        # and with the cloud spread too, every rank holds every grain (run.part_exchange)
        self.everywhere, self.shared, self.u_n = self.spread and cloud.local, False, None
        if self.g is not None:
            c, r = self.closure, self.g.r
            how = "the paper's closure" if c == PAPER else (
                f"kernel {c.kernel_radius:g} r, {c.drag_eps} voidage"
                + (", self-induced correction" if c.self_induced else ""))  # fmt: skip
            say(comm, f"  {n} grains, r in [{r.min():.4g}, {r.max():.4g}] m, {c.scheme} drag, "
                      f"{how}")  # fmt: skip

    @property
    def force_scale(self) -> float:
        """Rank 0: the third law's scale, the buoyancy of every grain immersed."""
        g_abs = float(np.linalg.norm(self.gravity))
        return self.density * g_abs * float(np.pi * (self.g.r**2).sum())

    @property
    def immersed(self) -> float:
        """Rank 0: the grains' area inside this step's mesh (0 before the first projection)."""
        return float(self.ex.volume.sum()) if self.ex is not None else 0.0

    def settle(self) -> None:
        """Pack the grains under gravity with the walls held, before t = 0 (dry)."""
        if not self.case.packing.settle or not self.root:
            return
        ts, ns = settle_grains(self.case, self.g, self.walls, self.timer, self.comm)
        how = f"settled in {ts:.3g} s ({ns} steps)" if ns else "held at rest by static forces"
        say(self.comm, f"  grains {how}")
        # at rest the contacts carry the grains' weight: F_c^0 of eq (20)
        self.f_contact = -self.g.m[:, None] * self.gravity

    def _own_pieces(self, fe: FEMesh) -> Overlaps:
        """Rank 0 (every rank, in its own elements, with the cloud spread): the grains' own
        pieces in this step's mesh, computed once per mesh."""
        if self._pieces is None or self._pieces[0] != fe.number:
            x, cells = (part_exchange.local_mesh(self.cloud) if self.everywhere
                        else (self.cloud.parts.x, self.cloud.tri.cells))  # fmt: skip
            ov = mesh_overlaps(self.g.y, self.g.r, x, cells)
            self._pieces = (fe.number, ov)
        return self._pieces[1]

    def project(self, fe: FEMesh, dt: float) -> None:
        """Project the grains on this step's mesh and set the solver's exchange fields (on
        rank 0; a failure, the self-induced correction past its bound, stops every rank)."""
        with self.timer("coupling"):
            if self.everywhere:
                return part_exchange.project(self, fe, dt)
            f, problem = None, None
            if self.root:
                try:
                    f = self._exchange(fe, dt)
                except SimulationError as e:
                    problem = str(e)
            problem = self.comm.bcast(problem, root=0)
            if problem:
                raise SimulationError(problem)
            fields = fe.fields
            for names, m in ((("eps", "K", "phi", "phi_c", "kappa"), fe.qmap),
                             (("v_hat", "q", "v"), fe.vmap)):  # fmt: skip
                m.to_functions([f[k] for k in names] if f else None, [fields[k] for k in names])

    def _exchange(self, fe: FEMesh, dt: float) -> dict:
        g, c, cloud = self.g, self.closure, self.cloud
        pieces = self._own_pieces(fe) if c.kernel != "top-hat" else None
        self.ex = grain_exchange(
            g.y, g.r, g.m, g.v, self.f_contact, cloud.parts.x, cloud.tri.cells, cloud.parts.u,
            self.density, self.viscosity, dt, self.gravity, closure=c, age=self.age,
            pieces=pieces, drag_eps=self.drag_eps,
        )  # fmt: skip
        self.age = np.where(self.ex.volume > 0, self.age + dt, 0.0)
        if c.scheme == "explicit" and not self.warned_drag:
            bound = limits.explicit_drag_time(self.ex.fields["eps"], self.ex.fields["K"],
                                              self.density)  # fmt: skip
            if warning := limits.explicit_drag_warning(dt, fe.t, bound):
                say(self.comm, f"warning: {warning}")
                self.warned_drag = True
        self.summary = {"eps_overshoot": self.ex.overshoot,
                        "beta_m_max": float(self.ex.beta_m.max(initial=0.0))}  # fmt: skip
        return self.ex.fields

    def advance(self, u_new: np.ndarray | None, p_new: np.ndarray | None, t: float,
                dt: float) -> None:  # fmt: skip
        """The fluid force on each grain from the solved u, p, Newton's third law checked
        against what the fluid received, then the NSCD step from t to t + dt (on rank 0, or
        spread over the ranks; a failure stops every rank)."""
        if self.spread:
            grain_parts.advance(self, u_new, p_new, t, dt)
            return
        problem = None
        if self.root:
            try:
                self._advance(u_new, p_new, t, dt)
            except SimulationError as e:
                problem = str(e)
        problem = self.comm.bcast(problem, root=0)
        if problem:
            raise SimulationError(problem)

    def _advance(self, u_new, p_new, t, dt) -> None:
        g, cloud, tri = self.g, self.cloud, self.cloud.tri
        surface = tri.edges[tri.colours == Boundary.FREE_SURFACE]
        F, imbalance, self.f_contact, self.info = step_grains_in_fluid(
            g, self.ex, cloud.parts.x, tri.cells, cloud.parts.u, u_new, p_new, t, dt,
            self.gravity, self.walls, self.law, self.fraction, self.timer, self.force_scale,
            surface,
        )  # fmt: skip
        self.balance = max(self.balance, imbalance)
        self.dt = dt
        self.contact_count = self.info.contacts.count if self.info.contacts else 0
        if not np.isfinite(g.y).all() or not np.isfinite(g.v).all():
            raise SimulationError(f"t = {t + dt:.6g} s: non-finite grain state")
        self.f_fluid = F

    def columns(self, fe: FEMesh) -> dict:
        """The grains' columns of metrics.csv for this step's mesh (computed on rank 0, the
        same on every rank); the third law's error is the largest since the last output."""
        row = None
        immersed, front = part_exchange.mesh_columns(self, fe)
        if self.root:
            g, radius, mc = self.g, self.case.grains.radius, self.case.metrics
            bottom = g.y[:, 1] - g.r
            # the grain front: the furthest grain of the layer along the floor
            floor = bottom <= bottom.min() + mc.grain_front_layer * radius
            info = self.info
            row = {
                "fluid_volume": fe.area - immersed,
                "immersed_grain_area": immersed,
                "front_fluid_x": front,
                "front_grain_x": float((g.y[floor, 0] + g.r[floor]).max()),
                "grain_kinetic_energy": g.kinetic_energy(),
                "grain_max_speed": g.max_speed(),
                "max_overlap": max_overlap(g, self.walls),
                "contacts": self.contact_count,
                "substeps": info.substeps if info else 0,
                "dem_iterations": info.iterations if info else 0,
                "dem_converged": int(info.converged) if info else 1,
                "third_law_error": self.balance,
                **self.summary,
            }
            if mc.front_length > 0:
                row["Z_grain"] = (row["front_grain_x"] - mc.front_origin) / mc.front_length
        row = self.comm.bcast(row, root=0)
        self.balance = 0.0
        if self.volume0 is None:
            self.volume0 = row["fluid_volume"]
        row["fluid_volume_change"] = row["fluid_volume"] / self.volume0 - 1.0
        return row

    def wall_loads(self) -> np.ndarray:
        """Rank 0: per wall, the mean force (x, y) the grains' contacts gave it over the last
        step, its moment about the origin, and the power the wall put into the grains (zeros
        before the first step)."""
        info = self.info
        if info is None or info.wall_impulse is None or not self.dt > 0:
            return np.zeros((len(self.walls.walls), 4))
        return info.wall_impulse / self.dt

    def discs(self) -> tuple | None:
        """Rank 0: the discs an output draws: centres, radii and their point data."""
        g = self.g
        return g.y, g.r, {"radius": g.r, "velocity": g.v, "angular_velocity": g.w,
                          "fluid_force": self.f_fluid}  # fmt: skip

    def final(self) -> dict:
        """Rank 0: the grains' state at the end of the run (grains_final.npz)."""
        g = self.g
        return {"y": g.y, "v": g.v, "w": g.w, "r": g.r, "m": g.m}

    def state(self) -> dict | None:
        """The grains (their contacts of the last step, which warm start the next, and the
        Verlet list), the forces and ages the next exchange starts from, and the columns the
        next output reports; the exchange itself is rebuilt at the next step. Spread: also
        every rank's part, in rank order (collective; None on the other ranks)."""
        states, g = None, self.g
        if self.spread:
            states, g = grain_parts.gather_state(self)
            if not self.root:
                return None
        return {"g": g, "f_contact": self.f_contact, "f_fluid": self.f_fluid,
                "age": self.age, "info": self.info, "summary": self.summary,
                "balance": self.balance, "volume0": self.volume0, "dt": self.dt,
                "contact_count": self.contact_count, "parts": states,
                "drag_eps": self.drag_eps}  # fmt: skip

    def restore(self, state: dict) -> None:
        """The state of ``state``. Spread on as many ranks as the checkpoint's, each rank
        takes its part back; on another count (or from a run on rank 0) the grains are
        spread afresh at the next step, their warm start lost (collective)."""
        self.volume0 = state["volume0"]
        self.contact_count = state.get("contact_count", 0)
        self.shared = self.everywhere  # every rank reads the checkpoint
        if self.root or self.everywhere:
            self.g, self.info, self.dt = state["g"], state["info"], state.get("dt", 0.0)
            self.f_contact, self.f_fluid = state["f_contact"], state["f_fluid"]
            self.age = state["age"]
            self.summary, self.balance = state["summary"], state["balance"]
            self.ex = None
            self.drag_eps = state.get("drag_eps") if self.spread else None
        if self.spread:
            self.part = grain_parts.restored_part(self.comm, state.get("parts"))


class NoGrains:
    """The grain phase of a run of the fluid alone: nothing to project, advance or report."""

    immersed = 0.0

    def settle(self) -> None:
        pass

    def project(self, fe: FEMesh, dt: float) -> None:
        pass

    def advance(self, u_new, p_new, t: float, dt: float) -> None:
        pass

    def columns(self, fe: FEMesh) -> dict:
        return {}

    def discs(self) -> None:
        return None

    def final(self) -> None:
        return None

    def state(self) -> dict:
        return {}

    def restore(self, state: dict) -> None:
        pass
