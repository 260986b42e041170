"""The block matrix built from the cells on one rank is dolfinx's, entry for entry."""

from __future__ import annotations

from mpi4py import MPI

import dolfinx.fem.petsc
import numpy as np
import pytest

from pfemdem_fenicsx.fluid import (
    FluidProperties,
    FluidSolver,
    SolverSettings,
    block_sparsity,
    create_block_matrix,
    node_graph,
)
from pfemdem_fenicsx.mesh import polygon_mesh
from pfemdem_fenicsx.tags import Boundary as B


def test_node_graph_and_block_rows_of_two_triangles():
    # nodes 0-1-2 and 1-3-2: 0 and 3 are not neighbours
    indptr, indices = node_graph(np.array([[0, 1, 2], [1, 3, 2]]), 4)
    rows = [list(indices[indptr[i] : indptr[i + 1]]) for i in range(4)]
    assert rows == [[0, 1, 2], [0, 1, 2, 3], [0, 1, 2, 3], [1, 2, 3]]
    ptr, cols = block_sparsity(indptr, indices, bs=2)
    assert len(ptr) == 3 * 4 + 1
    # the velocity rows of node 3 (rows 6 and 7) and its pressure row (row 11)
    expect = [2, 3, 4, 5, 6, 7, 8 + 1, 8 + 2, 8 + 3]
    for row in (6, 7, 11):
        assert list(cols[ptr[row] : ptr[row + 1]]) == expect


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="the direct sparsity is the one-rank path")
def test_block_matrix_from_the_cells_equals_dolfinx_on_an_unstructured_mesh():
    """Same structure (non-zero count) and same values after assembling the full VANS
    system with surface tension, free-slip walls and a free surface (facet integrals)."""
    comm = MPI.COMM_SELF
    verts = [[0.0, 0.0], [1.0, 0.0], [1.2, 0.7], [0.1, 0.9]]
    msh, ft = polygon_mesh(comm, verts, [B.WALL, B.MOVING_WALL, B.FREE_SURFACE, B.WALL], 0.07)
    s = FluidSolver(comm, FluidProperties(1000.0, 1e-3, (0.0, -9.81), 0.07), SolverSettings())
    s.set_mesh(msh, ft)
    rng = np.random.default_rng(0)
    for f in (s.fields["u_n"], s.fields["w"]):
        f.x.array[:] = rng.normal(size=f.x.array.shape)
    s.constants["dt"].value = 1e-3
    mats = [create_block_matrix(s.a, s.V, s.Q), dolfinx.fem.petsc.create_matrix(s.a, kind="mpi")]
    for A in mats:
        A.zeroEntries()
        dolfinx.fem.petsc.assemble_matrix(A, s.a)
        A.assemble()
    ours, theirs = mats
    assert ours.getInfo()["nz_used"] == theirs.getInfo()["nz_used"]
    assert ours.getInfo()["nz_allocated"] == ours.getInfo()["nz_used"]  # no spare entries
    i0, j0, v0 = ours.getValuesCSR()
    i1, j1, v1 = theirs.getValuesCSR()
    assert np.array_equal(i0, i1) and np.array_equal(j0, j1)
    assert np.abs(v0 - v1).max() <= 1e-13 * np.abs(v1).max()
    # the solver's own matrix is the direct one
    assert s.system.A.getInfo()["nz_used"] == theirs.getInfo()["nz_used"]
