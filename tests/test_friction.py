"""Manning's friction on a rough wall (``pfem.friction``, ``forms.wall_friction_form``)
against the uniform flow it makes down an inclined channel."""

from pathlib import Path

from mpi4py import MPI

import dolfinx
import numpy as np
import pytest
from scipy.spatial import cKDTree

from pfemdem_fenicsx.fluid import FluidProperties, FluidSolver, SolverSettings
from pfemdem_fenicsx.pfem.friction import flow_depth, manning_coefficient, wall_friction
from pfemdem_fenicsx.pfem.polygons import rectangle_mesh
from pfemdem_fenicsx.pfem.walls import Wall, WallSet
from pfemdem_fenicsx.tags import Boundary as B

RHO, G = 1000.0, 9.81


def boundary_edges(msh, Q) -> np.ndarray:
    """The exterior facets as pairs of Q's dofs (P1: the dofs are the vertices)."""
    msh.topology.create_connectivity(1, 2)
    facets = dolfinx.mesh.exterior_facet_indices(msh.topology)
    geo = dolfinx.mesh.entities_to_geometry(msh, 1, facets)
    x = Q.tabulate_dof_coordinates()[:, :2]
    _, dof = cKDTree(x).query(msh.geometry.x[:, :2])
    return dof[geo]


def test_the_depth_is_measured_along_the_normal_to_the_first_other_edge():
    """A node on the floor of a 2 x 1 box sees the lid 1 m up; a ray that meets nothing
    reads inf."""
    x = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])
    edges = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [4, 0]])
    d = flow_depth(x, np.array([1, 1]), np.array([[0.0, 1.0], [0.0, -1.0]]), edges)
    assert d[0] == pytest.approx(1.0) and np.isinf(d[1])
    k = manning_coefficient(np.array([2.0]), np.array([8.0]), np.array([0.05]), RHO, G, 0.1)
    assert k[0] == pytest.approx(RHO * G * 0.05**2 * 2.0 / 2.0)


def manning_channel(n_manning: float, nx: int) -> tuple[float, float]:
    """A channel d = 0.1 m deep and 0.4 m long on a slope S = 0.01 (gravity along it), a
    rough bed of Manning's n, a free-slip lid and open ends, nx x nx/2 crossed cells, marched
    to steady state (60 steps of 2 s, k lagged one step); returns the largest error of the
    bed's velocity from Manning's U_b, and of the whole profile, over U_b."""
    comm = MPI.COMM_SELF
    d, S, L, eta = 0.1, 0.01, 0.4, 100.0
    msh, ft = rectangle_mesh(comm, [0.0, 0.0], [L, d], [nx, nx // 2],
                             [B.WALL, B.OPEN, B.WALL, B.OPEN])  # fmt: skip
    props = FluidProperties(RHO, eta, (G * S, 0.0))
    s = FluidSolver(comm, props, SolverSettings(kind="mumps", wall_friction=True))
    s.set_mesh(msh, ft)
    walls = WallSet([Wall("bed", np.array([[-1.0, 0.0], [L + 1.0, 0.0]]), manning=n_manning),
                     Wall("lid", np.array([[L + 1.0, d], [-1.0, d]]))])  # fmt: skip
    x = s.Q.tabulate_dof_coordinates()[:, :2]
    edges = boundary_edges(msh, s.Q)
    nodes = np.unique(edges)
    for _ in range(60):
        u_n = s.fields["u_n"].x.array.reshape(-1, 2)
        s.fields["k_wall"].x.array[:] = wall_friction(x, u_n, nodes, edges, walls, 1e-9, RHO,
                                                      G, 1e-3)  # fmt: skip
        s.solve(2.0)
        s.fields["u_n"].x.array[:] = s.u.x.array
    u = s.u.x.array.reshape(-1, 2)
    U_b = d ** (2 / 3) * S**0.5 / n_manning
    assert np.abs(u[:, 1]).max() < 1e-3 * U_b  # a cross flow only at the open ends' corners
    z = x[:, 1]
    exact = U_b + RHO * G * S / eta * (d * z - z**2 / 2)
    bed = np.abs(z) < 1e-12
    s.destroy()
    return (float(np.abs(u[bed, 0] - U_b).max() / U_b),
            float(np.abs(u[:, 0] - exact).max() / U_b))  # fmt: skip


@pytest.mark.parametrize("n_manning", [0.03, 0.1])
def test_uniform_flow_down_a_rough_incline_has_mannings_velocity(n_manning, record_property):
    """At steady state the bed carries the weight's slope component, rho g S d = rho g n^2
    U_b^2 / d^(1/3), so the bed slides at Manning's velocity U_b = d^(2/3) S^(1/2) / n (0.718
    and 0.215 m/s), and the viscosity (0.1 m^2/s, an eddy viscosity's order) adds the
    parabola (g S / nu)(d z - z^2 / 2) over it. Measured on 16 x 8 cells: the bed's velocity
    within 1.3e-4 and 4.5e-4 of U_b (bound 1e-3), the error second order in h (the open ends'
    corners; on 32 x 16, 3.6e-5 and 1.2e-4: rates 1.92 and 1.91, bound 1.5)."""
    bed, profile = manning_channel(n_manning, 16)
    fine, _ = manning_channel(n_manning, 32)
    rate = float(np.log2(bed / fine))
    record_property("measured", f"bed {bed:.1e}, profile {profile:.1e}, rate {rate:.2f}")
    assert bed < 1e-3 and profile < 1e-3
    assert rate > 1.5


def test_the_rough_channel_case_flows_at_mannings_velocity(tmp_path, record_property):
    """cases/manning_channel.toml through ``run_case``: a 2 m channel with gravity tilted by
    S = 0.01, whose open ends hold p0 against the hydrostatic pressure (a disturbance within
    a few depths of them). In the middle metre the bed slides at Manning's 0.718 m/s and the
    profile is the parabola over it, to 2.1e-4 of U (bound 1e-3)."""
    import pyvista as pv

    from pfemdem_fenicsx.case import load_case
    from pfemdem_fenicsx.io import pvd_frames
    from pfemdem_fenicsx.run.loop import run_case

    root = Path(__file__).resolve().parents[1]
    run_case(load_case(root / "cases" / "manning_channel.toml"), tmp_path, MPI.COMM_SELF)
    t, path = pvd_frames(tmp_path, "fluid")[-1]
    assert t == pytest.approx(120.0)
    m = pv.read(str(path))
    x, u = m.points[:, :2], m.point_data["velocity"][:, 0]
    d, S, n, nu = 0.1, 0.01, 0.03, 0.1
    U = d ** (2 / 3) * S**0.5 / n
    z = x[:, 1]
    exact = U + G * S / nu * (d * z - z**2 / 2)
    middle = np.abs(x[:, 0] - 1.0) < 0.5
    err = float(np.abs(u[middle] - exact[middle]).max() / U)
    record_property("measured", f"{err:.1e} of U = {U:.3f} m/s")
    assert err < 1e-3
