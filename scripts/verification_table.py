"""Regenerate README.md's verification table: run the tests (serial, then the MPI ones on two
ranks), read the value each test records as its "measured" property from the JUnit XML, and
rewrite the table between the markers in README.md. Each row names its test function, what
it asserts and the bound; the measured column is what this run gave.

    make verification-table        # or: .venv/bin/python scripts/verification_table.py

Options: --no-run reads the XML of the last run (build/verification/*.xml); --no-mpi skips
the two-rank run (its rows then keep the serial values or say "not run").
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "build" / "verification"
BEGIN = "<!-- verification table (scripts/verification_table.py) -->"
END = "<!-- end of verification table -->"

#: (test function, what it asserts, the bound it asserts)
ROWS = [
    (
        "test_hydrostatic.py::test_hydrostatic_pressure_and_rest",
        "water at rest, straight and 45-degree walls: p = rho g (H - y), u = 0",
        "p (L2, / rho g H) < 1e-14 MUMPS, 1e-7 GMRES; max \\|u\\| < 1e-12, 1e-8 m/s",
    ),
    (
        "test_mms.py::test_mms_convergence_rates",
        "manufactured VANS solution, non-constant eps and v: L2 rates, h = 1/32 to 1/64",
        "velocity >= 1.9, pressure >= 1.45",
    ),
    (
        "test_poiseuille.py::test_poiseuille_max_velocity",
        "Poiseuille flow at H/h = 32: u_max = G H^2 / (8 nu)",
        "0.5%",
    ),
    (
        "test_droplet.py::test_droplet_pressure_jump",
        "static droplet: pressure jump gamma / R; spurious velocities",
        "1% (h = R/5), 0.25% (R/10)",
    ),
    (
        "test_parallel.py::test_serial_equals_parallel",
        "1 rank against 2: hydrostatic and Poiseuille functionals",
        "1e-11 MUMPS, 1e-7 GMRES",
    ),
    (
        "test_io_metrics.py::test_distributed_mesh_is_the_input_mesh_on_every_rank",
        "the remesher's mesh split over 2 ranks is dolfinx's: points, cells, area, tags",
        "integral to 1e-13, every tag once",
    ),
    (
        "test_grains.py::test_disc_rolls_without_slipping",
        "disc rolling down a slope: a = (2/3) g sin(theta); Gauss-Seidel, Jacobi, APGD",
        "1e-12",
    ),
    (
        "test_grains.py::test_disc_slides_and_spins",
        "disc sliding down a slope: a = g (sin - mu cos); Gauss-Seidel, Jacobi, APGD",
        "1e-12; APGD (its convex relaxation) 1e-3",
    ),
    (
        "test_contact_kernels.py::test_apgd_reaches_the_gauss_seidel_answer_without_friction",
        "frictionless loaded pile (400 discs): APGD's velocities against Gauss-Seidel's",
        "1e-5 of the largest speed",
    ),
    (
        "test_grains.py::test_packed_column_stays_at_rest_and_the_floor_carries_its_weight",
        "packed column (80 discs) at rest for 1 s; the floor carries its weight",
        "overlap < 5e-9 r_min, drift < 1e-7 r_min, weight 1%",
    ),
    (
        "test_statics.py::test_a_deposit_held_by_its_static_forces_stays_at_rest",
        "ballistic deposit (500 discs) started from its static forces (an LP): at rest 0.3 s",
        "drift < 1e-5 r_min; walls carry the weight to 1e-8",
    ),
    (
        "test_coupling.py::test_random_configurations_match_quadrature",
        "disc-triangle overlaps against adaptive quadrature (2000 pairs)",
        "1e-10",
    ),
    (
        "test_coupling.py::test_void_fraction_conserves_grain_area_and_stays_bounded",
        "void fraction of the runs' exchange at h = d/4, d, 4d: int (1 - eps) = grain area",
        "1e-12; eps in [eps_min, 1]",
    ),
    (
        "test_coupling.py::test_run_exchange_is_the_semi_implicit_force_of_eqs_20_21",
        "the runs' grain force is eqs (20)-(21)'s beta (u - v*) - V grad p",
        "1e-10",
    ),
    (
        "test_coupling.py::test_pressure_drop_across_a_fixed_bed_matches_the_drag_law",
        "fixed bed through the runs' exchange: pressure drop = drag law",
        "3%",
    ),
    (
        "test_closure.py::test_fixed_width_closure_settles_a_lone_grain_at_the_law_speed",
        "lone grain settling, fixed-width closure (the bump, h = 4d): terminal speed / the law's",
        "within 5% (the paper's closure: > 7% fast)",
    ),
    (
        "test_closure.py::test_self_mobility_at_rest_is_the_regularised_unsteady_stokeslet",
        "self-induced correction: M at rest = ln(1 + nu t / sigma^2) / (8 pi eta)",
        "1e-9",
    ),
    (
        "test_checkpoint.py::test_restart_repeats_the_uninterrupted_run_bit_for_bit",
        "2k steps straight, and stopped at step k and restarted: metrics.csv against the "
        "uninterrupted run (water and grains dam breaks; GMRES, and MUMPS for the grains)",
        "the same text (1 rank)",
    ),
    (
        "test_checkpoint.py::test_restart_on_the_ranks_of_the_run",
        "the coupled grains dam break, 2k steps, stopped at k and restarted on the run's ranks",
        "every metric to 1e-12 of its scale",
    ),
    (
        "test_pfem.py::test_wave_gauges_read_still_water_level",
        "wave gauges in the tank at rest read the still-water level",
        "h_min / 10",
    ),
    (
        "test_coupled.py::test_third_law_holds_against_the_assembled_fluid_residual",
        "Newton's third law against the residual dolfinx assembles (free-surface term in)",
        "1e-12 of sum \\|F\\|; off by > 1e-6 without the surface term",
    ),
    (
        "test_coupled.py::test_semi_implicit_drag_is_stable_where_the_explicit_one_diverges",
        "five grains settling at h = d/4: semi-implicit stable, explicit diverges",
        "speeds < 0.3 m/s; explicit > 1e3 m/s",
    ),
    (
        "test_coupled.py::test_dam_break_with_grains_until_the_far_wall",
        "grains dam break to 0.25 s, no volume correction: fronts, third law, volume",
        "volume lost < 2.5% (the paper) by the far wall",
    ),
    (
        "test_coupled.py::test_dam_break_with_grains_to_one_second_without_filling_air",
        "grains dam break to 1 s with the volume correction: what it gives back",
        "0.8-7% given back, volume held to 0.12%",
    ),
    (
        "test_coupled.py::test_landslide_into_water_raises_a_wave",
        "landslide into water to 0.3 s, no volume correction: wave, third law, volume",
        "volume lost < 0.5%; wave > 1.5 h0",
    ),
    (
        "test_pfem.py::test_dam_break_front_converges",
        "water dam break: halving h_min moves the front Z(T)",
        "2%",
    ),
    (
        "test_pfem.py::test_gate_sliding_along_itself_does_not_push_the_water",
        "first step behind a gate lifted at 8 m/s: the column stays at rest",
        "1e-5 g dt",
    ),
    (
        "test_pfem.py::test_turning_flap_pushes_the_water_with_its_normal_velocity",
        "turning flap: u.n = omega s on the flap (L2)",
        "median 1% after 50 ms, every output 3%",
    ),
    (
        "test_golden.py::test_golden_output_is_reproduced",
        "three short runs reproduce their stored metrics.csv",
        "1e-12 of each column's scale",
    ),
    (
        "test_golden.py::test_numpy_kernels_reproduce_the_compiled_golden",
        "the grains dam break on the numpy kernels against the compiled golden (0.1 s)",
        "fronts 3e-2 (grains 0.1), area 1e-2, energies 5e-3 of scale",
    ),
    (
        "test_custom_form.py::test_a_power_law_fluid_from_the_case_file_has_the_channel_profile",
        "a power-law fluid (n = 0.5) from a case's fluid.form, pfemdem run: channel profile",
        "1e-2 of u_max at h = H/20",
    ),
    (
        "test_checkpoint.py::test_a_finished_run_extended_repeats_the_longer_run_bit_for_bit",
        "a finished run extended with --restart and a later time.end: metrics.csv, frames",
        "the same bytes (1 rank)",
    ),
    (
        "test_bingham.py::test_a_bingham_fluid_has_the_plug_flow_of_the_channel",
        "a regularised Bingham fluid from the case's own module, by Newton: plug flow at H/20",
        "profile 8e-3 of u_plug, plug edges 5e-3 m",
    ),
    (
        "test_bingham.py::test_the_bingham_plug_flow_converges_under_refinement",
        "the Bingham plug flow at H/20, H/40, H/80",
        "profile rates 1.3, edges 1.2",
    ),
    (
        "test_bingham.py::test_newton_converges_quadratically_on_the_bingham_form",
        "Newton's residual norms on the Bingham form (SNES, the Jacobian UFL derives)",
        "order of the last two steps 1.5",
    ),
    (
        "test_bingham.py::test_newton_steps_a_pfem_run_as_the_linear_solve_does",
        "a PFEM dam break stepped by Newton against the linear solve (30 steps)",
        "kinetic energy and area 1e-7",
    ),
    (
        "test_slope_scene.py::test_the_slab_sends_a_wave_to_the_dam",
        "a user's scene: a slab down a 30-degree slope, its wave's crest speed and volume",
        "15% of linear wave theory at the measured period, volume 1e-3",
    ),
    (
        "test_instruments.py::test_each_wall_carries_its_share_of_the_weight",
        "tank at rest: each wall's force and moment from the fluid (MUMPS)",
        "1e-10 of the weight",
    ),
    (
        "test_instruments.py::test_grains_at_rest_load_the_floor_with_their_submerged_weight",
        "grains at rest under water: the walls' total load, the grains' on the floor",
        "weight 1e-3, submerged weight 1e-2",
    ),
    (
        "test_instruments.py::test_a_turning_flap_puts_in_the_energy_the_water_gains",
        "a flap's work against the water's gain of kinetic and potential energy",
        "work above the gain by less than 2%",
    ),
    (
        "test_friction.py::test_uniform_flow_down_a_rough_incline_has_mannings_velocity",
        "Manning's friction on a rough bed: uniform flow down an incline",
        "bed velocity 1e-3 of Manning's, rate 1.5",
    ),
    (
        "test_ensemble.py::test_the_interval_is_students_and_covers_the_mean_95_times_in_100",
        "the ensembles' 95% interval of the mean: coverage over 4000 draws of 5",
        "0.95 +- 0.014",
    ),
]


def run(no_mpi: bool) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    py = ROOT / ".venv" / "bin" / "python"
    subprocess.run([str(py), "-m", "pytest", "-q", f"--junitxml={OUT / 'serial.xml'}"],
                   cwd=ROOT, check=False)  # fmt: skip
    if not no_mpi:
        mpiexec = ROOT / ".venv" / "bin" / "mpiexec"
        cmd = (f"{py} -m mpi4py -m pytest -q -m mpi -p no:cacheprovider "
               f"--junitxml={OUT}/mpi-$PMI_RANK.xml")  # fmt: skip
        subprocess.run([str(mpiexec), "-n", "2", "sh", "-c", cmd], cwd=ROOT, check=False)


def measured(xml: Path) -> dict[str, list[tuple[str, str]]]:
    """function id -> [(parameters, measured or outcome)] from a JUnit file."""
    out: dict[str, list[tuple[str, str]]] = {}
    if not xml.exists():
        return out
    for case in ET.parse(xml).getroot().iter("testcase"):
        module = case.get("classname", "").split(".")[-1]
        name = case.get("name", "")
        func, _, params = name.partition("[")
        value = next((p.get("value") for p in case.iter("property") if p.get("name") == "measured"),
                     None)  # fmt: skip
        if case.find("failure") is not None or case.find("error") is not None:
            value = "FAILED"
        elif case.find("skipped") is not None:
            continue
        out.setdefault(f"{module}.py::{func}", []).append((params.rstrip("]"), value or "passed"))
    return out


def table(serial: dict, mpi: dict) -> str:
    lines = ["| test | asserts | bound | measured (1 rank) | measured (2 ranks) |",
             "|---|---|---|---|---|"]  # fmt: skip

    def cell(results):
        if not results:
            return "not run"
        parts = [f"{v} ({p})" if p and len(results) > 1 else v for p, v in results]
        return "; ".join(parts).replace("|", "\\|")

    for func, what, bound in ROWS:
        two = cell(mpi.get(func)) if func in mpi else "-"
        lines.append(f"| `{func}` | {what} | {bound} | {cell(serial.get(func))} | {two} |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-run", action="store_true")
    ap.add_argument("--no-mpi", action="store_true")
    args = ap.parse_args()
    if not args.no_run:
        run(args.no_mpi)
    text = table(measured(OUT / "serial.xml"), measured(OUT / "mpi-0.xml"))
    readme = ROOT / "README.md"
    old = readme.read_text()
    if BEGIN not in old or END not in old:
        print(f"README.md lacks the markers {BEGIN!r} ... {END!r}", file=sys.stderr)
        return 1
    head, rest = old.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    readme.write_text(f"{head}{BEGIN}\n{text}\n{END}{tail}")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
