"""The forms/ folder ships inside a built (non-editable) wheel as pfemdem_fenicsx.forms."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_contains_forms(tmp_path):
    pytest.importorskip("setuptools")
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for name in ("pfemdem_fenicsx", "forms"):
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path / "dist"),
            str(src),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    (wheel,) = (tmp_path / "dist").glob("pfemdem_fenicsx-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for f in ("__init__.py", "vans.py", "boundaries.py"):
        assert f"pfemdem_fenicsx/forms/{f}" in names
    # every module of the source tree, subpackages included, is in the wheel
    package = Path(__file__).resolve().parents[1] / "pfemdem_fenicsx"
    for module in package.rglob("*.py"):
        assert f"pfemdem_fenicsx/{module.relative_to(package).as_posix()}" in names
    assert not any(n.startswith("forms/") for n in names)  # not a stray top-level package
    # the installed wheel imports the forms under the package name
    target = tmp_path / "site"
    with zipfile.ZipFile(wheel) as z:
        z.extractall(target)
    code = "import pfemdem_fenicsx.forms as f, sys; print(f.__file__); f.vans_form"
    r = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env={"PYTHONPATH": str(target), "PATH": ""},
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    assert str(target) in r.stdout
