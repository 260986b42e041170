"""The run's warnings past the limits the stability map measured (run/limits.py): each fires
just outside its limit and not just inside."""

import re
from pathlib import Path

from mpi4py import MPI

from pfemdem_fenicsx.case import load_case
from pfemdem_fenicsx.cli import main as cli
from pfemdem_fenicsx.io import read_csv
from pfemdem_fenicsx.run import limits
from pfemdem_fenicsx.run.loop import run_case

ROOT = Path(__file__).resolve().parents[1]
GRAINS = ROOT / "cases" / "dam_break_grains.toml"
QUIET = ["output.png=false", "output.vtk=false", "output.progress_every=0"]


def test_cfl_and_substep_warnings_fire_past_the_maps_limits(capsys):
    """pfem.cfl just above the map's smallest largest-stable CFL (0.738) warns, naming the
    key, and just below does not; so does contacts.substep_fraction at 0.2 (the value the
    map's dense flow failed at) against 0.1 (passed). `pfemdem validate` prints them."""

    def warnings(*sets):
        return limits.case_warnings(load_case(GRAINS, list(sets)))

    assert limits.PFEM_CFL_LIMIT == 0.738 and limits.GRAIN_FRACTION_LIMIT == 0.1
    assert warnings() == []
    (w,) = warnings("pfem.cfl=0.8")
    assert "pfem.cfl = 0.8" in w and "lower pfem.cfl" in w
    assert warnings("pfem.cfl=0.7") == []
    (w,) = warnings("contacts.substep_fraction=0.2")
    assert "contacts.substep_fraction" in w
    assert warnings("contacts.substep_fraction=0.1") == []
    assert cli(["validate", str(GRAINS), "--set", "pfem.cfl=0.8"]) == 0
    assert "warning: pfem.cfl = 0.8" in capsys.readouterr().out


def test_explicit_drag_warns_past_the_fluids_relaxation_time(tmp_path, capsys):
    """The grains dam break (279 grains) on a coarse mesh (h = 12 mm, 4.4 grain diameters)
    with the explicit drag: its first step's drag relaxation time rho_f eps / K is B. A
    first step of 1.25 B warns, once, naming coupling.scheme; one of 0.8 B does not. (Past
    its first steps this packed bed blows up even at 0.05 B, its speed reaching 1e9 m/s
    within 22 steps as K grows and B falls with it: the warning then fires at the step
    that passes the falling B.)"""
    coarse = ["coupling.scheme=explicit", "pfem.h_min=0.012", "pfem.h_max=0.012",
              "pfem.dt_min=1e-9", *QUIET]  # fmt: skip

    def first_step(dt: float, name: str) -> str:
        case = load_case(GRAINS, [*coarse, f"pfem.dt_max={dt}", f"time.end={dt}"])
        run_case(case, tmp_path / name, MPI.COMM_SELF)
        return capsys.readouterr().out

    found = re.findall(r"rho_f eps / K = ([0-9.e+-]+) s", first_step(1e-3, "probe"))
    assert len(found) == 1
    bound = float(found[0])
    out = first_step(1.25 * bound, "outside")
    assert out.count("warning:") == 1 and 'coupling.scheme = "semi-implicit"' in out
    assert "warning:" not in first_step(0.8 * bound, "inside")
    m = read_csv(tmp_path / "inside" / "metrics.csv")
    assert len(m["t"]) == 2
