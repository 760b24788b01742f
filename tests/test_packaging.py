"""The wheel carries everything an installed copy needs: every module, the shipped designs
and baselines, the C sources of the FMUs and the Modelica package; installed away from the
repository, it finds its own copies."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    # a copy of the source tree (setuptools writes build/ and *.egg-info where it builds);
    # the build backend comes from the package index, as for any pip install
    src = out / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".git", ".venv", "results", "build", "*.egg-info", "__pycache__", ".pytest_cache"))
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                        str(out), str(src)], capture_output=True, text=True, cwd=out)
    assert r.returncode == 0, r.stderr
    (whl,) = out.glob("fmu_qpid-*.whl")
    return whl


def _repository_files(folder: str, pattern: str) -> set[str]:
    return {p.relative_to(ROOT).as_posix() for p in (ROOT / folder).glob(pattern)}


def test_the_wheel_holds_every_module_and_data_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    c_sources = _repository_files("toolbox/compiled/c", "*.[ch]")
    assert c_sources                                  # (the folder's name is right)
    expected = (_repository_files("fmu_qpid", "**/*.py") | _repository_files("fmu_qpid", "designs/*.json")
                | _repository_files("toolbox", "**/*.py") | c_sources)
    missing = sorted(expected - names)
    assert not missing, missing
    modelica = {f"toolbox/fmi/modelica/{p.relative_to(ROOT / 'modelica').as_posix()}"
                for p in (ROOT / "modelica").rglob("*") if p.is_file()}
    assert modelica and not sorted(modelica - names)
    assert not [n for n in names if n.startswith(("tests/", "examples/", "benchmarks/"))]
    assert any(n.endswith("entry_points.txt") for n in names)


def test_an_installed_wheel_finds_its_designs_c_sources_and_modelica_package(wheel, tmp_path):
    site = tmp_path / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target",
                        str(site), str(wheel)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    probe = (
        "import toolbox.fmi.plant_fmu as p, toolbox.compiled.cbuild as c, fmu_qpid.artifacts.design as d;"
        "import fmu_qpid.artifacts.resolve as r;"
        "print(p.modelica_path()); print(c.C_DIR); print(d.builtin_path('paper-pid'));"
        "print(r.load_design('paper-pid').name)")
    env = {**os.environ, "PYTHONPATH": str(site)}
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env,
                       cwd=tmp_path)            # (away from the repository)
    assert r.returncode == 0, r.stderr
    modelica, c_dir, design, name = r.stdout.split()
    for path in (modelica, c_dir, design):
        assert Path(path).resolve().is_relative_to(site.resolve()), path
    assert (Path(modelica) / "package.mo").is_file() and (Path(c_dir) / "fmi2_cs.c").is_file()
    assert name == "paper-pid"
