"""Compiled loops of the projections' linear algebra (optional: numba, in the ``fast`` extra):
the projection matrix of the grains' pieces as CSR arrays (``piece_matrix``), its products
(``csr_dot``, ``csr_tdot``), cell means and cell-to-node sums (``cell_mean``,
``cells_to_nodes``), and ``overlaps.nodal_gradient`` and ``overlaps.lumped_mass``
(``_nodal_gradient``, ``_lumped_mass``). Each has a numpy reference in ``overlaps``, which
``tests/test_closure.py`` compares it with."""

from __future__ import annotations

import numpy as np

from pfemdem_fenicsx.kernels import HAVE_NUMBA, numba


def _piece_matrix(cells, cell, grain, lam, area, n_nodes, n_grains):
    """CSR over the nodes of P_ig = sum over the pieces of grain g in the cells around node
    i of lam_i area (duplicates summed in piece order; grains unsorted within a row)."""
    rows = np.zeros(n_nodes + 1, dtype=np.int64)
    for k in range(len(cell)):
        for v in range(3):
            rows[cells[cell[k], v] + 1] += 1
    for i in range(n_nodes):
        rows[i + 1] += rows[i]
    fill = rows[:-1].copy()
    g_raw = np.empty(rows[n_nodes], dtype=np.int64)
    d_raw = np.empty(rows[n_nodes])
    for k in range(len(cell)):
        for v in range(3):
            i = cells[cell[k], v]
            g_raw[fill[i]] = grain[k]
            d_raw[fill[i]] = lam[k, v] * area[k]
            fill[i] += 1
    marker = np.full(n_grains, -1, dtype=np.int64)
    indptr = np.zeros(n_nodes + 1, dtype=np.int64)
    indices = np.empty(rows[n_nodes], dtype=np.int64)
    data = np.empty(rows[n_nodes])
    out = 0
    for i in range(n_nodes):
        first = out
        for s in range(rows[i], rows[i + 1]):
            g = g_raw[s]
            if marker[g] >= first:
                data[marker[g]] += d_raw[s]
            else:
                marker[g] = out
                indices[out] = g
                data[out] = d_raw[s]
                out += 1
        indptr[i + 1] = out
    return data[:out], indices[:out], indptr


if HAVE_NUMBA:
    _piece_matrix = numba.njit(cache=True)(_piece_matrix)


def piece_matrix(cells, cell, grain, lam, area, n_nodes, n_grains):
    """(data, indices, indptr) of the projection matrix of ``overlaps.Overlaps.matrix``, in
    compiled loops (a counting sort by node, the duplicates of a node summed)."""
    return _piece_matrix(np.ascontiguousarray(cells, dtype=np.int64),
                         np.ascontiguousarray(cell, dtype=np.int64),
                         np.ascontiguousarray(grain, dtype=np.int64),
                         np.ascontiguousarray(lam, dtype=float),
                         np.ascontiguousarray(area, dtype=float), n_nodes, n_grains)  # fmt: skip


def _nodal_gradient(x, cells, p, mass, out):
    """``overlaps.nodal_gradient``, cell by cell (its numpy form is the reference)."""
    out[:] = 0.0
    for c in range(len(cells)):
        i, j, k = cells[c, 0], cells[c, 1], cells[c, 2]
        ax, ay = x[j, 0] - x[i, 0], x[j, 1] - x[i, 1]
        bx, by = x[k, 0] - x[i, 0], x[k, 1] - x[i, 1]
        d1, d2 = p[j] - p[i], p[k] - p[i]
        det = ax * by - ay * bx
        s = (1.0 if det > 0 else (-1.0 if det < 0 else 0.0)) / 6.0
        gx, gy = s * (d1 * by - d2 * ay), s * (ax * d2 - bx * d1)
        for v in (i, j, k):
            out[v, 0] += gx
            out[v, 1] += gy
    for v in range(len(mass)):
        if mass[v] > 0:
            out[v, 0] /= mass[v]
            out[v, 1] /= mass[v]
        else:
            out[v, 0] = 0.0
            out[v, 1] = 0.0


if HAVE_NUMBA:
    _nodal_gradient = numba.njit(cache=True)(_nodal_gradient)


def _lumped_mass(x, cells, out):
    """``overlaps.lumped_mass``, cell by cell: a third of each triangle's area to each node."""
    for c in range(len(cells)):
        i, j, k = cells[c, 0], cells[c, 1], cells[c, 2]
        a = abs((x[j, 0] - x[i, 0]) * (x[k, 1] - x[i, 1])
                - (x[j, 1] - x[i, 1]) * (x[k, 0] - x[i, 0])) / 6.0  # fmt: skip
        out[i] += a
        out[j] += a
        out[k] += a


if HAVE_NUMBA:
    _lumped_mass = numba.njit(cache=True)(_lumped_mass)


def _csr_dot(indptr, indices, data, X, out, transpose):
    """out += A X, or A^T X if ``transpose``, for A in CSR (indptr, indices, data)."""
    k = X.shape[1]
    for i in range(len(indptr) - 1):
        for j in range(indptr[i], indptr[i + 1]):
            a, c = data[j], indices[j]
            for m in range(k):
                if transpose:
                    out[c, m] += a * X[i, m]
                else:
                    out[i, m] += a * X[c, m]


def _cell_mean(cells, nodal, out):
    """out[c] = the mean of nodal over cell c's three nodes."""
    for c in range(len(cells)):
        for m in range(nodal.shape[1]):
            out[c, m] = (nodal[cells[c, 0], m] + nodal[cells[c, 1], m]
                         + nodal[cells[c, 2], m]) / 3.0  # fmt: skip


def _cells_to_nodes(cells, per_cell, out):
    """out[i] += per_cell[c] / 3 at the three nodes i of every cell c."""
    for c in range(len(cells)):
        for v in range(3):
            i = cells[c, v]
            for m in range(per_cell.shape[1]):
                out[i, m] += per_cell[c, m] / 3.0


if HAVE_NUMBA:
    _csr_dot = numba.njit(cache=True)(_csr_dot)
    _cell_mean = numba.njit(cache=True)(_cell_mean)
    _cells_to_nodes = numba.njit(cache=True)(_cells_to_nodes)


def _as2d(X):
    X = np.ascontiguousarray(X, dtype=float)
    return X.reshape(len(X), -1)


def csr_dot(csr, X, n_rows: int):
    """A X for A given as (data, indices, indptr) with n_rows rows; X (cols, ...)."""
    X = np.asarray(X, dtype=float)
    out = np.zeros((n_rows, int(np.prod(X.shape[1:], dtype=int))))
    data, indices, indptr = csr
    _csr_dot(indptr, indices, data, _as2d(X), out, False)
    return out.reshape((n_rows, *X.shape[1:]))


def csr_tdot(csr, X, n_cols: int):
    """A^T X for A given as (data, indices, indptr) with n_cols columns; X (rows, ...)."""
    X = np.asarray(X, dtype=float)
    out = np.zeros((n_cols, int(np.prod(X.shape[1:], dtype=int))))
    data, indices, indptr = csr
    _csr_dot(indptr, indices, data, _as2d(X), out, True)
    return out.reshape((n_cols, *X.shape[1:]))


def cell_mean(cells, nodal):
    """The mean over each cell's three nodes of a nodal field (nodes, ...)."""
    nodal = np.asarray(nodal, dtype=float)
    out = np.empty((len(cells), int(np.prod(nodal.shape[1:], dtype=int))))
    _cell_mean(cells, _as2d(nodal), out)
    return out.reshape((len(cells), *nodal.shape[1:]))


def cells_to_nodes(cells, per_cell, n_nodes: int):
    """A third of each cell's value (cells, ...) to each of its three nodes."""
    per_cell = np.asarray(per_cell, dtype=float)
    out = np.zeros((n_nodes, int(np.prod(per_cell.shape[1:], dtype=int))))
    _cells_to_nodes(cells, _as2d(per_cell), out)
    return out.reshape((n_nodes, *per_cell.shape[1:]))
