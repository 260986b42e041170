"""The grain phase's exchange when the particle cloud is spread too (``pfem.spread`` with
``contacts.spread`` on several ranks): every rank holds all the grains, projects them on the
elements it owns and computes their fluid force there, the ranks' sums adding up
(``coupling.part_sums``); each rank steps its own grains (``grain_parts``) and every rank
receives all of them back."""

from __future__ import annotations

from mpi4py import MPI

import numpy as np

from pfemdem_fenicsx.coupling.exchange import fluid_force_and_balance, grain_exchange
from pfemdem_fenicsx.coupling.part_sums import PartSums
from pfemdem_fenicsx.run import limits
from pfemdem_fenicsx.run.progress import say
from pfemdem_fenicsx.tags import Boundary


def share(phase) -> None:
    """Every rank: rank 0's grains and the state their exchange starts from (after the
    settling), once (collective)."""
    comm = phase.comm
    got = comm.bcast((phase.g, phase.f_contact, phase.f_fluid, phase.age, phase.drag_eps)
                     if phase.root else None, root=0)  # fmt: skip
    if not phase.root:
        phase.g, phase.f_contact, phase.f_fluid, phase.age, phase.drag_eps = got
    phase.shared = True


def local_mesh(cloud) -> tuple[np.ndarray, np.ndarray]:
    """This rank's points (its own particles, then its halo) and its own elements."""
    return np.concatenate([cloud.parts.x, cloud.halo.x]), cloud.part.cells


def with_halo(cloud, own: np.ndarray) -> np.ndarray:
    """Values at this rank's own particles, then at its halo (from their owners)."""
    from pfemdem_fenicsx.pfem.distributed import update_halo  # PETSc: only in spread runs

    return np.concatenate([own, update_halo(cloud.comm, cloud.halo, cloud.parts.ids, own)])


def project(phase, fe, dt: float) -> None:
    """``GrainPhase.project`` on the ranks' parts of the mesh (collective)."""
    if not phase.shared:
        share(phase)
    cloud, g, c, comm = phase.cloud, phase.g, phase.closure, phase.comm
    x, cells = local_mesh(cloud)
    phase.u_n = with_halo(cloud, cloud.parts.u)
    sums = PartSums(comm, cloud.parts.ids, cloud.halo)
    ex = phase.ex = grain_exchange(
        g.y, g.r, g.m, g.v, phase.f_contact, x, cells, phase.u_n, phase.density,
        phase.viscosity, dt, phase.gravity, closure=c, age=phase.age,
        pieces=phase._own_pieces(fe), drag_eps=phase.drag_eps, sums=sums,
    )  # fmt: skip
    phase.age = np.where(ex.volume > 0, phase.age + dt, 0.0)
    if c.scheme == "explicit" and not phase.warned_drag:
        n = cloud.parts.n
        own = limits.explicit_drag_time(ex.fields["eps"][:n], ex.fields["K"][:n], phase.density)
        bound = comm.allreduce(own, op=MPI.MIN)
        if warning := limits.explicit_drag_warning(dt, fe.t, bound):
            say(comm, f"warning: {warning}")
            phase.warned_drag = True
    phase.summary = {"eps_overshoot": ex.overshoot,
                     "beta_m_max": float(ex.beta_m.max(initial=0.0))}  # fmt: skip
    for names, m in ((("eps", "K", "phi", "phi_c", "kappa"), fe.qmap),
                     (("v_hat", "q", "v"), fe.vmap)):  # fmt: skip
        for k in names:
            m.to_function_local(ex.fields[k], fe.fields[k])


def fluid_force(phase, u_new: np.ndarray, p_new: np.ndarray) -> tuple[np.ndarray, float]:
    """The fluid force on every grain (on every rank) from the solved u, p at this rank's
    own particles, and the third law's relative mismatch over the ranks (collective)."""
    cloud = phase.cloud
    x, cells = local_mesh(cloud)
    part = cloud.part
    surface = part.edges[part.colours == Boundary.FREE_SURFACE]
    return fluid_force_and_balance(
        phase.ex, x, cells, phase.u_n, with_halo(cloud, u_new), with_halo(cloud, p_new),
        phase.timer, phase.force_scale, surface,
    )  # fmt: skip


def mesh_columns(phase, fe) -> tuple[float | None, float | None]:
    """The grains' immersed area in this step's mesh (times the volume factor) and the
    fluid's front: over the ranks with the cloud spread (collective), else on rank 0 (None
    elsewhere)."""
    cloud, comm, vf = phase.cloud, phase.comm, phase.closure.volume_factor
    if phase.everywhere and not phase.shared:
        share(phase)
    if not phase.everywhere:
        if not phase.root:
            return None, None
        return (float(phase._own_pieces(fe).area.sum()) * vf,
                float(cloud.parts.x[cloud.tri.used, 0].max()))  # fmt: skip
    immersed = comm.allreduce(float(phase._own_pieces(fe).area.sum())) * vf
    n = cloud.parts.n
    in_mesh = np.zeros(n + cloud.halo.n, dtype=bool)
    in_mesh[cloud.part.near.ravel()] = True
    own = cloud.parts.x[in_mesh[:n], 0]
    front = comm.allreduce(float(own.max()) if len(own) else -np.inf, op=MPI.MAX)
    return immersed, front
