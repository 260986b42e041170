"""The command-line contract: validate, run, --set, outputs, exit codes."""

import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from pfemdem_fenicsx.io import read_csv

ROOT = Path(__file__).resolve().parents[1]
TANK = ROOT / "cases" / "hydrostatic_tank.toml"
REQUIRED = {"t", "dt", "n_nodes", "n_cells", "fluid_area", "kinetic_energy"}


def pfemdem(*args):
    return subprocess.run(
        [sys.executable, "-m", "pfemdem_fenicsx.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
    )


def run_tank(out, *overrides):
    """pfemdem run on the tank case with each override as a --set."""
    return pfemdem("run", TANK, "--out", out, *[a for o in overrides for a in ("--set", o)])


def test_validate_ok_and_bad(tmp_path):
    r = pfemdem("validate", TANK)
    assert r.returncode == 0, r.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text(TANK.read_text().replace("density = 1000.0", "density = -5.0"))
    r = pfemdem("validate", bad)
    assert r.returncode == 2
    assert "fluid.density: must be positive" in r.stderr and str(bad) in r.stderr
    r = pfemdem("validate", TANK, "--set", "time.dt=abc")
    assert r.returncode == 2 and "time.dt: must be a number" in r.stderr


def test_validate_names_what_a_spread_run_refuses():
    """``pfem.spread`` on a case with grains: validate says, with the reason, that several
    ranks refuse it; on a water case it says nothing of the kind."""
    grains = ROOT / "cases" / "dam_break_grains.toml"
    r = pfemdem("validate", grains, "--set", "pfem.spread=true")
    assert r.returncode == 0, r.stderr
    assert "warning: pfem.spread: on several ranks the run is refused" in r.stdout
    assert "grains" in r.stdout.split("pfem.spread:")[1]
    water = pfemdem("validate", ROOT / "cases" / "dam_break_water.toml", "--set",
                    "pfem.spread=true")  # fmt: skip
    assert water.returncode == 0 and "pfem.spread" not in water.stdout


def test_run_writes_contract_outputs(tmp_path):
    out = tmp_path / "run"
    r = run_tank(out, "time.end=0.04", "output.every=2", "mesh.h=0.05")
    assert r.returncode == 0, r.stderr
    m = read_csv(out / "metrics.csv")
    assert REQUIRED <= set(m)
    assert np.allclose(m["t"], [0.0, 0.02, 0.04])  # every 2 steps of 0.01, plus t = 0
    assert np.allclose(m["fluid_area"], 0.5)  # the 1 x 0.5 tank of the case
    assert (m["kinetic_energy"] < 1e-12).all()  # water at rest stays at rest
    timings = read_csv(out / "timings.csv")
    assert list(timings) == ["stage", "calls", "total_s"]
    assert {"remesh", "assembly", "solve", "dem", "coupling", "output"} <= set(timings["stage"])
    solve_calls = timings["calls"][list(timings["stage"]).index("solve")]
    assert solve_calls == 4
    pvd = ET.parse(out / "fluid.pvd").getroot()
    files = [d.get("file") for d in pvd.iter("DataSet")]
    assert len(files) == 3 and all((out / f).exists() for f in files)
    assert len(list(out.glob("snapshot_*.png"))) == 3
    assert "mesh:" in r.stdout and "stage" in r.stdout  # progress and the timing table


def test_failed_run_says_why_and_keeps_outputs(tmp_path):
    out = tmp_path / "fail"
    # one GMRES iteration to 1e-14 cannot converge: the solver reports divergence
    r = run_tank(
        out,
        "solver.max_it=1",
        "solver.rtol=1e-14",
        "solver.fallback_to_direct=false",
        "mesh.h=0.1",
    )
    assert r.returncode == 1
    assert "run failed" in r.stderr and "KSP reason" in r.stderr
    m = read_csv(out / "metrics.csv")  # the initial row was written and is readable
    assert len(m["t"]) == 1 and m["t"][0] == 0.0
    assert (out / "timings.csv").exists()


def test_out_must_be_a_directory(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    r = run_tank(f, "mesh.h=0.1")
    assert r.returncode == 1 and "not a directory" in r.stderr


def test_out_over_a_checkpoint_is_refused_without_overwrite(tmp_path):
    """``--out DIR`` over the checkpoint of an earlier run would start anew over its
    outputs: refused (exit 2, nothing written) unless ``--overwrite`` says so."""
    out = tmp_path / "earlier"
    out.mkdir()
    (out / "checkpoint.pkl").write_bytes(b"state")
    r = run_tank(out, "mesh.h=0.1", "time.end=0.01")
    assert r.returncode == 2 and "--restart" in r.stderr and "--overwrite" in r.stderr
    assert not (out / "metrics.csv").exists()
    r = pfemdem("run", TANK, "--out", out, "--overwrite", "--set", "mesh.h=0.1",
                "--set", "time.end=0.01")  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert (out / "metrics.csv").exists()


def test_gmres_failure_falls_back_to_mumps(tmp_path):
    out = tmp_path / "fallback"
    r = run_tank(out, "solver.max_it=1", "solver.rtol=1e-14", "mesh.h=0.1", "time.end=0.02")
    assert r.returncode == 0, r.stderr
    m = read_csv(out / "metrics.csv")
    assert (m["kinetic_energy"] < 1e-12).all()  # the direct solves are right


def test_keys_lists_every_case_key_and_the_docs_hold_the_same(capsys):
    """``pfemdem keys`` prints one table row per field of every case section, with its unit
    and meaning, and docs/case_keys.md is that text (regenerate it with
    ``pfemdem keys > docs/case_keys.md`` after adding a key)."""
    from dataclasses import fields

    from pfemdem_fenicsx.case import SECTIONS, reference
    from pfemdem_fenicsx.cli import main

    assert main(["keys"]) == 0
    text = capsys.readouterr().out
    assert text == reference()
    rows = [ln for ln in text.splitlines() if ln.startswith("| `")]
    assert len(rows) == sum(len(fields(cls)) for cls in SECTIONS.values())
    assert "| `angular_velocity` | float | 0.0 | rad/s |" in text
    docs = Path(__file__).resolve().parents[1] / "docs" / "case_keys.md"
    assert docs.read_text() == text


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_settling_stops_cleanly(tmp_path, sig):
    """SIGINT or SIGTERM while the grains settle (before the time loop): exit 128 + the
    signal's number, a message that no step was lost, no traceback."""
    demo = ROOT / "cases" / "demo.toml"
    sets = ["packing.settle_speed=1e-9", "packing.settle_max_time=60", "output.progress_every=0"]
    cmd = [sys.executable, "-m", "pfemdem_fenicsx.cli", "run", str(demo), "--out",
           str(tmp_path / "out"), *[a for s in sets for a in ("--set", s)]]  # fmt: skip
    # a shell's background job (``make test &``) ignores SIGINT, and a child inherits that:
    # the run is given the default disposition a terminal's foreground job has
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint)  # fmt: skip
    for line in proc.stdout:  # settling starts once the run has described its grains
        if " grains, r in " in line:
            break
    time.sleep(1.0)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + sig, err
    assert "no step of the run was lost" in err and "Traceback" not in err
