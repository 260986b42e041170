"""Manufactured solution of the VANS system with non-constant eps and v.

Exact fields: eps = 0.7 + 0.2 sin(pi x) cos(pi y), a grain velocity v, a mixture flux
q = curl psi (so div(eps u + (1 - eps) v) = 0 holds with u = (q - (1 - eps) v) / eps) and
p = cos(pi x) sin(pi y). The momentum source enters through g. No-slip (Nitsche) walls with
the exact velocity on three sides, the exact traction on x = 1. One implicit-Euler step long
enough to be steady. P1/P1 PSPG: velocity L2 error O(h^2), pressure at least O(h).
"""

from mpi4py import MPI

import dolfinx
import numpy as np
import pytest
import ufl
from problems import l2

from pfemdem_fenicsx import forms
from pfemdem_fenicsx.fluid.linear import BlockLinearSolver, BlockSystem
from pfemdem_fenicsx.fluid.settings import SolverSettings
from pfemdem_fenicsx.fluid.solver import split_blocks
from pfemdem_fenicsx.pfem.polygons import rectangle_mesh


def exact(x):
    pi = ufl.pi
    eps = 0.7 + 0.2 * ufl.sin(pi * x[0]) * ufl.cos(pi * x[1])
    v = ufl.as_vector([0.3 * ufl.cos(x[1]), 0.2 * ufl.sin(x[0])])
    psi = 0.5 * ufl.sin(pi * x[0]) * ufl.sin(pi * x[1])
    q = ufl.as_vector([psi.dx(1), -psi.dx(0)])
    u = (q - (1 - eps) * v) / eps
    p = ufl.cos(pi * x[0]) * ufl.sin(pi * x[1])
    return eps, v, u, p


def solve_mms(comm, n, kind):
    msh, ft = rectangle_mesh(comm, [0, 0], [1, 1], [n, n], [1, 1, 2, 1], diagonal="right")
    V = dolfinx.fem.functionspace(msh, ("Lagrange", 1, (2,)))
    Q = dolfinx.fem.functionspace(msh, ("Lagrange", 1))
    W = ufl.MixedFunctionSpace(V, Q)
    u, p = ufl.TrialFunctions(W)
    ut, pt = ufl.TestFunctions(W)
    x = ufl.SpatialCoordinate(msh)
    eps, v, ue, pe = exact(x)
    rho, eta, dt = 1.0, 1.0, 1e8
    source = ufl.grad(pe) - ufl.div(forms.stress(ue, 0.0, eps, eta))
    md = {"quadrature_degree": 6}
    dx = ufl.Measure("dx", msh, metadata=md)
    ds = ufl.Measure("ds", msh, subdomain_data=ft, metadata=md)
    n_ = ufl.FacetNormal(msh)
    zero = ufl.as_vector([0.0, 0.0])
    F = forms.vans_form(
        u,
        p,
        ut,
        pt,
        u_n=ue,
        eps=eps,
        v=v,
        f=zero,
        rho=rho,
        eta=eta,
        dt=dt,
        g=source / (eps * rho),
        dx=dx,
    )
    F += forms.nitsche_wall_form(
        u, p, ut, pt, w=ue, eps=eps, eta=eta, rho=rho, dt=dt, ds=ds(1), projector="full"
    )
    F += forms.traction_form(ut, forms.stress(ue, pe, eps, eta) * n_, ds(2))
    a, L = split_blocks(F)
    uh, ph = dolfinx.fem.Function(V), dolfinx.fem.Function(Q)
    lin = BlockLinearSolver(comm, SolverSettings(kind=kind, rtol=1e-12, max_it=2000))
    system = BlockSystem(dolfinx.fem.form(a), dolfinx.fem.form(L), uh, ph, lin)
    system.assemble()
    system.solve()
    eu, ep = l2(comm, uh - ue, msh), l2(comm, ph - pe, msh)
    system.destroy()
    lin.destroy()
    return eu, ep


@pytest.mark.mpi
def test_mms_convergence_rates(solver_kind, record_property):
    """L2 rates on h = 1/32 -> 1/64 of a manufactured VANS solution with non-constant eps
    and v: measured 1.99 (velocity) and 1.58 (pressure; P1/P1 PSPG is 3/2 in pressure);
    asserted 1.9 and 1.45, the errors falling on every refinement."""
    ns = [8, 16, 32, 64]
    errs = np.array([solve_mms(MPI.COMM_WORLD, n, solver_kind) for n in ns])
    rates = np.log2(errs[:-1] / errs[1:])
    print("errors (u, p):", errs.tolist(), "rates:", rates.tolist())
    record_property("measured", f"rates u {rates[-1, 0]:.2f}, p {rates[-1, 1]:.2f}")
    # finest pair of meshes: asymptotic orders
    assert rates[-1, 0] >= 1.9
    assert rates[-1, 1] >= 1.45
    # and the errors decrease monotonically on the whole sequence
    assert (np.diff(errs, axis=0) < 0).all()
