"""Scalar diagnostics of a P1 fluid state, computed from arrays (no forms to compile).

All functions reduce over the ranks of the mesh's communicator and return the global value on
every rank. The cell integrals are exact for P1 fields on simplices of any dimension.
"""

from __future__ import annotations

from mpi4py import MPI

import dolfinx
import numpy as np


def _owned_cells(msh: dolfinx.mesh.Mesh) -> np.ndarray:
    tdim = msh.topology.dim
    n = msh.topology.index_map(tdim).size_local
    return msh.geometry.dofmaps[0][:n]


def cell_volumes(msh: dolfinx.mesh.Mesh) -> np.ndarray:
    """Volumes (areas in 2D) of the owned cells; negative never (absolute value)."""
    gdim, tdim = msh.geometry.dim, msh.topology.dim
    xc = msh.geometry.x[_owned_cells(msh)][..., :gdim]  # (nc, tdim+1, gdim)
    J = xc[:, 1:, :] - xc[:, :1, :]  # (nc, tdim, gdim)
    if gdim == tdim:
        det = np.abs(np.linalg.det(J))
    else:  # manifold: sqrt(det(J J^T))
        det = np.sqrt(np.abs(np.linalg.det(J @ J.transpose(0, 2, 1))))
    return det / np.prod(np.arange(1, tdim + 1))


def node_to_dof(V: dolfinx.fem.FunctionSpace) -> np.ndarray:
    """Map from local geometry node to local P1 dof (block index) of ``V``."""
    msh = V.mesh
    out = np.empty(msh.geometry.x.shape[0], dtype=np.int32)
    out[msh.geometry.dofmaps[0].ravel()] = V.dofmap.list.ravel()
    return out


def _cell_values(f: dolfinx.fem.Function) -> np.ndarray:
    """Values of a P1 Function at the vertices of the owned cells: (nc, nv, bs)."""
    V = f.function_space
    n = V.mesh.topology.index_map(V.mesh.topology.dim).size_local
    bs = V.dofmap.index_map_bs
    dofs = V.dofmap.list[:n]
    return f.x.array.reshape(-1, bs)[dofs]


def _sum(comm: MPI.Comm, x: float) -> float:
    return comm.allreduce(float(x), op=MPI.SUM)


def fluid_area(msh: dolfinx.mesh.Mesh) -> float:
    """Total area (volume in 3D) of the mesh."""
    return _sum(msh.comm, cell_volumes(msh).sum())


def kinetic_energy(u: dolfinx.fem.Function, rho: float, eps=None) -> float:
    """(1/2) int rho |u|^2 dx, exact for P1 (``eps`` ignored: pure fluid)."""
    msh = u.function_space.mesh
    vol = cell_volumes(msh)
    uc = _cell_values(u)  # (nc, nv, d)
    nv = uc.shape[1]
    # int_K u.u = |K| / (nv (nv + 1)) * (sum_i u_i.u_i + |sum_i u_i|^2) for P1 on a simplex
    s2 = np.einsum("cvd,cvd->c", uc, uc) + np.einsum("cd,cd->c", uc.sum(1), uc.sum(1))
    return 0.5 * rho * _sum(msh.comm, (vol * s2).sum() / (nv * (nv + 1)))


def potential_energy(msh: dolfinx.mesh.Mesh, rho: float, g: np.ndarray) -> float:
    """-int rho g . x dx (zero at the origin), exact: the integral of x over a simplex is its
    volume times its centroid."""
    gdim = msh.geometry.dim
    xc = msh.geometry.x[_owned_cells(msh)][..., :gdim].mean(axis=1)
    g = np.asarray(g, dtype=float)[:gdim]
    return -rho * _sum(msh.comm, (cell_volumes(msh) * (xc @ g)).sum())


def max_abs(f: dolfinx.fem.Function) -> float:
    """Largest nodal magnitude (Euclidean norm for vector fields)."""
    bs = f.function_space.dofmap.index_map_bs
    n = f.function_space.dofmap.index_map.size_local
    vals = f.x.array[: n * bs].reshape(-1, bs)
    local = float(np.linalg.norm(vals, axis=1).max()) if len(vals) else 0.0
    return f.function_space.mesh.comm.allreduce(local, op=MPI.MAX)


def extrema(f: dolfinx.fem.Function) -> tuple[float, float]:
    """(min, max) of a scalar Function over the owned dofs."""
    n = f.function_space.dofmap.index_map.size_local
    vals = f.x.array[:n]
    lo = float(vals.min()) if n else np.inf
    hi = float(vals.max()) if n else -np.inf
    comm = f.function_space.mesh.comm
    return comm.allreduce(lo, op=MPI.MIN), comm.allreduce(hi, op=MPI.MAX)


def integral(f: dolfinx.fem.Function) -> float:
    """int f dx for a scalar P1 Function (exact)."""
    msh = f.function_space.mesh
    vals = _cell_values(f)[..., 0]
    return _sum(msh.comm, (cell_volumes(msh) * vals.mean(axis=1)).sum())


def sizes(msh: dolfinx.mesh.Mesh) -> tuple[int, int]:
    """Global numbers of nodes and cells."""
    return msh.geometry.index_map().size_global, msh.topology.index_map(
        msh.topology.dim
    ).size_global
