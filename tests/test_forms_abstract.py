"""The form functions build and validate on an abstract UFL mesh, no dolfinx."""

import subprocess
import sys

import basix.ufl
import pytest
import ufl

from pfemdem_fenicsx import forms
from pfemdem_fenicsx.fluid.solver import fluid_residual, split_blocks


def abstract_setup(cell="triangle", gdim=2):
    domain = ufl.Mesh(basix.ufl.element("Lagrange", cell, 1, shape=(gdim,)))
    V = ufl.FunctionSpace(domain, basix.ufl.element("Lagrange", cell, 1, shape=(gdim,)))
    Q = ufl.FunctionSpace(domain, basix.ufl.element("Lagrange", cell, 1))
    W = ufl.MixedFunctionSpace(V, Q)
    u, p = ufl.TrialFunctions(W)
    ut, pt = ufl.TestFunctions(W)
    c = {k: ufl.Coefficient(V) for k in ("u_n", "v", "f", "w")}
    c["eps"] = ufl.Coefficient(Q)
    for k in ("rho", "eta", "dt", "p0", "gamma"):
        c[k] = ufl.Constant(domain)
    c["g"] = ufl.Constant(domain, shape=(gdim,))
    return domain, (u, p, ut, pt), c


@pytest.mark.parametrize("cell,gdim", [("triangle", 2), ("tetrahedron", 3)])
def test_residual_blocks_validate(cell, gdim):
    domain, (u, p, ut, pt), c = abstract_setup(cell, gdim)
    dx = ufl.Measure("dx", domain=domain)
    ds = ufl.Measure("ds", domain=domain)
    F = fluid_residual(u, p, ut, pt, c, dx=dx, ds=ds, beta=10.0, implicit_tension=True)
    a, L = split_blocks(F)
    assert all(blk is not None for row in a for blk in row) and all(b is not None for b in L)
    for row in a:
        for blk in row:
            fd = ufl.algorithms.compute_form_data(blk)  # raises on an ill-formed form
            assert [arg.number() for arg in blk.arguments()] == [0, 1]
            assert fd.rank == 2
    for blk in L:
        assert ufl.algorithms.compute_form_data(blk).rank == 1
    # facet integrals exist for every boundary kind the solver colours
    ids = {
        itg.subdomain_id()
        for row in a
        for blk in row
        for itg in blk.integrals()
        if itg.integral_type() == "exterior_facet"
    }
    flat = {i for s in ids for i in (s if isinstance(s, tuple) else (s,))}
    assert {1, 2, 3, 4, 5} <= flat


def test_pure_fluid_is_eps_one():
    """With eps = 1, v and f drop out: the continuity residual is div u + PSPG."""
    domain, (u, p, _, pt), c = abstract_setup()
    dx = ufl.Measure("dx", domain=domain)
    one = ufl.as_ufl(1.0)
    kw = dict(u_n=c["u_n"], f=c["f"], rho=c["rho"], eta=c["eta"], dt=c["dt"], g=c["g"], dx=dx)
    with_v = forms.continuity_form(u, p, pt, eps=one, v=c["v"], **kw)
    coeffs = ufl.algorithms.extract_coefficients(ufl.algorithms.expand_derivatives(with_v))
    # v is multiplied by (1 - eps) = 0: after simplification it must not appear at all
    assert c["v"] not in coeffs


def test_forms_import_no_dolfinx():
    code = (
        "import sys; import pfemdem_fenicsx.forms; "
        "sys.exit(1 if any(m == 'dolfinx' or m.startswith('dolfinx.') for m in sys.modules) else 0)"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_pspg_parameter_limits():
    """Eq (9): xi -> dt/2 when inertia dominates, rho h^2 / (4 eta) when viscosity does."""
    assert abs(forms.pspg_parameter(1000.0, 1e-3, 1e-3, 1e-2) - 0.5e-3) < 1e-9
    xi = forms.pspg_parameter(1.0, 1.0, 1e8, 0.1)
    assert abs(xi - 0.1**2 / 4) < 1e-12
