"""Probes, pressure sensors and wall loads (``pfem.instruments``, ``run.instruments``)
against hydrostatics, and a moving wall's power against the energy it gives the water."""

from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest

from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.io import read_csv
from pfemdem_fenicsx.pfem import instruments as ins
from pfemdem_fenicsx.run.loop import run_case

ROOT = Path(__file__).resolve().parents[1]
RHO, G, H, W = 1000.0, 9.81, 0.1, 0.2  # cases/tank_at_rest.toml: water 0.2 m x 0.1 m

INSTRUMENTS = """
[[walls]]
name = "left"
points = [[0.0, 0.2], [0.0, 0.0]]

[[walls]]
name = "floor"
points = [[0.0, 0.0], [0.2, 0.0]]

[[walls]]
name = "right"
points = [[0.2, 0.0], [0.2, 0.2]]

[[probes]]
name = "air"
point = [0.1, 0.15]

[[pressure_sensors]]
name = "deep"
wall = "right"
centre = [0.2, 0.03]
width = 0.02

[[pressure_sensors]]
name = "surface"
wall = "right"
centre = [0.2, 0.1]
width = 0.02
"""


@pytest.fixture(scope="module")
def tank(tmp_path_factory) -> Path:
    """The tank at rest with its one wall split in three, probes and sensors, solved by
    MUMPS (to round-off), 0.05 s (11 steps), on every rank of the run (the tests read the
    files on rank 0)."""
    comm = MPI.COMM_WORLD
    tmp = comm.bcast(tmp_path_factory.mktemp("tank") if comm.rank == 0 else None, root=0)
    text = (ROOT / "cases" / "tank_at_rest.toml").read_text()
    wall = '[[walls]]\nname = "tank"\npoints = [[0.0, 0.2], [0.0, 0.0], [0.2, 0.0], [0.2, 0.2]]\n'
    assert wall in text
    path = tmp / "tank.toml"
    if comm.rank == 0:
        path.write_text(text.replace(wall, INSTRUMENTS))
    comm.barrier()
    sets = ["time.end=0.05", "solver.kind=mumps", "output.wall_loads=true", "output.vtk=false"]
    run_case(load_case(path, sets), tmp / "out", comm)
    return tmp / "out"


@pytest.mark.mpi
def test_probes_read_the_hydrostatic_pressure_and_nothing_in_the_air(tank):
    """p = rho g (H - y) at mid-depth (the case's own probe) to 1e-10 of rho g H (measured
    4e-16 with MUMPS), no velocity (below 1e-12 m/s), and empty cells for the probe above the
    water."""
    rows = read_csv(tank / "probes.csv")
    assert rows["step"][0] == 1  # from the first solve on
    assert np.abs(rows["mid_p"] - RHO * G * (H - 0.05)).max() < 1e-10 * RHO * G * H
    assert np.abs(rows["mid_ux"]).max() < 1e-12 and np.abs(rows["mid_uy"]).max() < 1e-12
    assert np.isnan(rows["air_p"]).all() and np.isnan(rows["air_ux"]).all()
    assert ",,,," in (tank / "probes.csv").read_text().splitlines()[1]  # step, then 3 empty


@pytest.mark.mpi
def test_a_sensor_reads_the_mean_over_its_face(tank):
    """A 2 cm face 7 cm deep reads rho g (H - y_c); one centred on the waterline is half wet
    and reads rho g (w/2)^2 / 2 over its width w: the hydrostatic mean over its wet half
    plus zero (p0) over the dry one. To 1e-10 relative."""
    rows = read_csv(tank / "pressure_sensors.csv")
    scale = RHO * G * H
    assert np.abs(rows["deep_p"] - RHO * G * (H - 0.03)).max() < 1e-10 * scale
    assert np.all(rows["deep_wet"] == 1.0)
    assert np.abs(rows["surface_p"] - RHO * G * 0.01**2 / 2 / 0.02).max() < 1e-10 * scale
    assert np.abs(rows["surface_wet"] - 0.5).max() < 1e-9


@pytest.mark.mpi
def test_each_wall_carries_its_share_of_the_weight(tank):
    """The floor carries the water's weight, rho g H W = 196.2 N/m; the side walls the
    horizontal thrust rho g H^2 / 2 = 49.05 N/m, acting at H / 3, so their moments about
    their first points are those of a force there. To 1e-10 relative (measured 3e-16)."""
    rows = read_csv(tank / "wall_loads.csv")
    weight, thrust = RHO * G * H * W, RHO * G * H**2 / 2
    tol = 1e-10 * weight
    expect = {
        "left_fluid_fx": -thrust, "left_fluid_fy": 0.0,
        "left_fluid_m": -(0.2 - H / 3) * thrust,  # about (0, 0.2): r = (0, H/3 - 0.2)
        "floor_fluid_fx": 0.0, "floor_fluid_fy": -weight,
        "floor_fluid_m": -W / 2 * weight,  # about (0, 0), the weight at x = W/2
        "right_fluid_fx": thrust, "right_fluid_fy": 0.0,
        "right_fluid_m": -H / 3 * thrust,  # about (0.2, 0)
    }  # fmt: skip
    for key, value in expect.items():
        assert np.abs(rows[key] - value).max() < tol, key
    assert "right_power" not in rows  # no wall moves


def test_a_turning_flap_puts_in_the_energy_the_water_gains(tmp_path, record_property):
    """cases/flap_wavemaker.toml (a flap hinged at the floor, 1 rad/s, 0.4 s): the flap's
    power is minus its moment about the hinge times its angular velocity (to round-off), and
    its work, the sum of the power of each step times the step, exceeds the water's gain of
    kinetic plus potential energy by what the step dissipated: measured 0.8129 J/m against
    0.8069 J/m, 0.74%. Bounds: the work exceeds the gain, by less than 2%."""
    sets = ["output.wall_loads=true", "output.png=false", "output.vtk=false", "output.every=1"]
    run_case(load_case(ROOT / "cases" / "flap_wavemaker.toml", sets), tmp_path, MPI.COMM_SELF)
    w, m = read_csv(tmp_path / "wall_loads.csv"), read_csv(tmp_path / "metrics.csv")
    power = w["flap_power"]
    omega = -1.0
    assert np.abs(power + w["flap_fluid_m"] * omega).max() < 1e-12 * np.abs(power).max()
    work = float(np.sum(power * np.diff(np.r_[0.0, w["t"]])))
    energy = m["potential_energy"] + m["kinetic_energy"]
    gain = float(energy[-1] - energy[0])
    record_property("measured", f"work {work:.4f} J/m, gain {gain:.4f} J/m")
    assert 0.0 < work - gain < 0.02 * work


def test_locate_and_sample_interpolate_p1_exactly():
    """A linear field is sampled exactly inside the mesh, NaN outside it."""
    x = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    cells = np.array([[0, 1, 2], [0, 2, 3]])
    f = 2.0 + 3.0 * x[:, 0] - x[:, 1]
    pts = np.array([[0.25, 0.5], [0.9, 0.1], [1.5, 0.5]])
    (vals,) = ins.sample(pts, x, cells, f)
    assert vals[:2] == pytest.approx(2.0 + 3.0 * pts[:2, 0] - pts[:2, 1], abs=1e-14)
    assert np.isnan(vals[2])


GRAINS = """
[grains]
region = [[0.05, 0.0], [0.15, 0.0], [0.15, 0.02], [0.05, 0.02]]
radius = 2.5e-3
density = 2500.0
count = 30
seed = 1

[packing]
method = "lattice"

[contacts]
friction = 0.5
wall_friction = 0.5

[time]"""


def test_grains_at_rest_load_the_floor_with_their_submerged_weight(tmp_path, record_property):
    """30 grains settled on the floor of the tank at rest, 0.3 s under water: the walls carry
    the water's and the grains' weight together, to 1e-3 (measured 6.7e-5; what is left is
    the grains' and the water's residual motion, 5e-4 and 2e-4 m/s), and the grains' contacts
    load the floor with their weight less their buoyancy, (rho_s - rho) g V, to 1e-2
    (measured 6e-4): the fluid carries the rest."""
    text = (ROOT / "cases" / "tank_at_rest.toml").read_text()
    wall = '[[walls]]\nname = "tank"\npoints = [[0.0, 0.2], [0.0, 0.0], [0.2, 0.0], [0.2, 0.2]]\n'
    path = tmp_path / "tank.toml"
    path.write_text(text.replace(wall, INSTRUMENTS).replace("[time]", GRAINS))
    sets = ["time.end=0.3", "solver.kind=mumps", "output.wall_loads=true", "output.vtk=false"]
    run_case(load_case(path, sets), tmp_path / "out", MPI.COMM_SELF)
    w, m = read_csv(tmp_path / "out" / "wall_loads.csv"), read_csv(tmp_path / "out" / "metrics.csv")
    mass = float(np.load(tmp_path / "out" / "grains_final.npz")["m"].sum())
    weight = G * (mass + RHO * m["fluid_volume"][-1])
    total = sum(w[k][-1] for k in w if k.endswith("_fy"))
    submerged = G * mass * (1.0 - RHO / 2500.0)
    record_property("measured", f"total {abs(total + weight) / weight:.1e}, floor "
                    f"{abs(w['floor_grains_fy'][-1] + submerged) / submerged:.1e}")  # fmt: skip
    assert abs(total + weight) < 1e-3 * weight
    assert abs(w["floor_grains_fy"][-1] + submerged) < 1e-2 * submerged
    assert abs(w["left_grains_fy"][-1]) + abs(w["right_grains_fy"][-1]) < 1e-2 * submerged


def test_a_piston_puts_in_the_water_the_work_of_raising_it(tmp_path, record_property):
    """The tank's right wall pushed in at 0.02 m/s for 0.5 s (its foot slides on the floor,
    which reaches past it), with the volume correction: no particle is lost at the foot,
    and the piston's work is the quasi-static rise of the water's centre of mass,
    rho g A (H1 - H0) / 2 with H1 = H0 W / (W - V t): measured 0.5101 J/m against 0.5163
    (1.2%; the waves it starts hold the rest). Bound 3%."""
    text = (ROOT / "cases" / "tank_at_rest.toml").read_text()
    wall = '[[walls]]\nname = "tank"\npoints = [[0.0, 0.2], [0.0, 0.0], [0.2, 0.0], [0.2, 0.2]]\n'
    piston = ('[[walls]]\nname = "tank"\npoints = [[0.0, 0.2], [0.0, 0.0], [0.3, 0.0]]\n\n'
              '[[walls]]\nname = "piston"\npoints = [[0.2, 0.0], [0.2, 0.2]]\n'
              'velocity = [-0.02, 0.0]\n')  # fmt: skip
    path = tmp_path / "piston.toml"
    path.write_text(text.replace(wall, piston))
    sets = ["time.end=0.5", "output.wall_loads=true", "output.vtk=false", "output.every=10",
            "pfem.volume_correction=true"]  # fmt: skip
    run_case(load_case(path, sets), tmp_path / "out", MPI.COMM_SELF)
    w, m = read_csv(tmp_path / "out" / "wall_loads.csv"), read_csv(tmp_path / "out" / "metrics.csv")
    assert m["n_free"].max() == 0
    work = float(np.sum(w["piston_power"] * np.diff(np.r_[0.0, w["t"]])))
    H1 = H * W / (W - 0.02 * 0.5)
    rise = RHO * G * H * W * (H1 - H) / 2
    record_property("measured", f"work {work:.4f} J/m against {rise:.4f} J/m")
    assert work == pytest.approx(rise, rel=0.03)
