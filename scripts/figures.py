"""Make every figure of README.md and docs/ (docs/img/*.png) from the commands of the repo.

    make figures                                    # all of them (hours on 2 cores)
    .venv/bin/python scripts/figures.py demo flap   # some of them

Each figure is listed with the command that makes it; the docs name that command under the
figure. Runs go into build/figures/<name>; the PNGs are copied into docs/img.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BIN = ROOT / ".venv" / "bin"
PY = str(BIN / "python")
OUT = ROOT / "build" / "figures"
IMG = ROOT / "docs" / "img"


def snapshot_at(run: Path, t: float) -> Path:
    """The PNG snapshot of a run closest to time t (metrics.csv gives the output times)."""
    sys.path.insert(0, str(ROOT))
    from pfemdem_fenicsx.io import read_csv

    m = read_csv(run / "metrics.csv")
    step = int(m["step"][np.argmin(np.abs(m["t"] - t))])
    return run / f"snapshot_{step:06d}.png"


#: name -> (command, [(file it writes, or a callable of the run directory), docs/img name])
FIGURES = {
    "demo": (
        [str(BIN / "pfemdem"), "run", "cases/demo.toml", "--out", "{out}", "--overwrite"],
        [(lambda d: snapshot_at(d, 0.16), "demo_dam_break_grains.png"),
         ("front.png", "demo_grains_front.png")],
    ),
    "flap": (
        [str(BIN / "pfemdem"), "run", "cases/flap_wavemaker.toml", "--out", "{out}", "--overwrite"],
        [(lambda d: snapshot_at(d, 0.4), "flap_wavemaker.png")],
    ),
    "slope": (
        [str(BIN / "pfemdem"), "run", "cases/slope_into_reservoir.toml", "--out", "{out}",
         "--overwrite"],
        [(lambda d: snapshot_at(d, 0.3), "slope_into_reservoir_0.3.png"),
         (lambda d: snapshot_at(d, 0.9), "slope_into_reservoir_0.9.png"),
         ("gauges.png", "slope_into_reservoir_gauges.png"),
         ("wall_loads.png", "slope_into_reservoir_wall_loads.png"),
         ("pressure_sensors.png", "slope_into_reservoir_dam_sensor.png")],
    ),
    "ensemble": (
        [str(BIN / "pfemdem"), "ensemble", "cases/granular_collapse_dry.toml", "--out", "{out}",
         "--seeds", "8", "--jobs", "2", "--set", "grains.count=200",
         "--set", "grains.region=[[0.0,0.0],[0.05,0.0],[0.05,0.2],[0.0,0.2]]",
         "--set", "walls.gate.points=[[0.05,1.0],[0.05,0.0]]", "--set", "time.end=0.4",
         "--set", "metrics.column_width=0.05", "--set", "output.png=false",
         "--set", "output.vtk=false", "--set", "output.every=100"],
        [("ensemble.png", "ensemble_dry_collapse.png")],
    ),
    "bingham": (
        [PY, "cases/bingham_channel_study.py", "--out", "{out}"],
        [("bingham_profile.png", "bingham_profile.png")],
    ),
    "dam_break_mesh_study": (
        [PY, "cases/dam_break_mesh_study.py", "--out", "{out}"],
        [("mesh_study.png", "dam_break_mesh_study.png")],
    ),
    "dam_break_release_study": (
        [PY, "cases/dam_break_release_study.py", "--out", "{out}"],
        [("release_study.png", "dam_break_release_study.png")],
    ),
    "grains_mesh_study": (
        [PY, "cases/grains_mesh_study.py", "--out", "{out}"],
        [("mesh_study.png", "grains_mesh_study.png")],
    ),
    "landslide_study": (
        [PY, "cases/landslide_study.py", "--out", "{out}"],
        [("landslide_study.png", "landslide_study.png"),
         ("landslide_snapshots.png", "landslide_snapshots.png")],
    ),
    "collapse_study": (
        [PY, "cases/collapse_study.py", "--aspect", "0.5", "1", "2", "4", "8", "--count", "1000",
         "--out", "{out}"],
        [("collapse_study.png", "collapse_study.png"),
         (lambda d: snapshot_at(d / "a2", 0.2), "collapse_a2_t0.2.png"),
         (lambda d: snapshot_at(d / "a2", 1e9), "collapse_a2_final.png")],
    ),
    "collapse_into_water": (
        [PY, "cases/collapse_into_water_study.py", "--mesh-study", "--sensitivity", "--seeds", "3",
         "--jobs", "2", "--out", "{out}"],
        [("collapse_into_water_froude.png", "collapse_into_water_froude.png"),
         ("collapse_into_water_histories.png", "collapse_into_water_histories.png"),
         ("collapse_into_water_cost.png", "collapse_into_water_cost.png"),
         *[(f"collapse_into_water_{c}_snapshots.png", f"collapse_into_water_{c}_snapshots.png")
           for c in (1, 2, 3)]],
    ),
    "lituya": (
        [PY, "cases/lituya_study.py", "--out", "{out}"],
        [("lituya_snapshots.png", "lituya_snapshots.png"), ("lituya_runup.png", "lituya_runup.png"),
         ("lituya_gauge.png", "lituya_gauge.png")],
    ),
    "grains_step_cost": (
        [PY, "benchmarks/grains_step.py", "--out", "{out}/grains_step.csv"],
        [("grains_step.png", "grains_step_cost.png")],
    ),
    "pfem_step_cost": (
        [PY, "benchmarks/pfem_step.py", "--out", "{out}/pfem_step.csv"],
        [("pfem_step.png", "pfem_step_cost.png")],
    ),
}  # fmt: skip


def make(name: str) -> None:
    cmd, products = FIGURES[name]
    out = OUT / name
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    cmd = [c.replace("{out}", str(out)) for c in cmd]
    print(f"[{name}] {' '.join(cmd)}", flush=True)
    subprocess.run(cmd, cwd=ROOT, check=True)
    for src, dst in products:
        path = src(out) if callable(src) else out / src
        shutil.copy(path, IMG / dst)
        print(f"[{name}] docs/img/{dst} <- {path.relative_to(ROOT)}", flush=True)


def main(names: list[str]) -> int:
    unknown = [n for n in names if n not in FIGURES]
    if unknown:
        print(f"unknown figure(s) {unknown}; known: {', '.join(FIGURES)}", file=sys.stderr)
        return 2
    for name in names or list(FIGURES):
        make(name)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
