"""Shared fixtures and helpers.

- Built artifacts (the FMUs, the design of ``examples/specs/paper.toml``) are built
  once for the whole run: under pytest-xdist the workers share one build folder and
  a file lock, so two workers never build the same FMU twice.
- ``qpid``: the CLI in-process, with its exit code and output.
- ``tamper``: a copy of a design file with some fields changed (a design file is a
  claim; the tests edit it the way a user could).
- The marker ``gcc``: a test that compiles C skips, with the reason, when gcc is
  missing (the plant FMU fixtures skip the same way).
- Temporary files of the code under test and of fmpy (``extract`` of an FMU, its
  ``simulate_fmu``) go below pytest's own temporary folder, which pytest prunes,
  not loose into the system's: ``tempfile.tempdir`` and ``TMPDIR`` (for the
  subprocesses) point there for the whole run.
"""

from __future__ import annotations

import contextlib
import fcntl
import itertools
import json
import os
import shutil
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER_TOML = ROOT / "examples" / "specs" / "paper.toml"
DESIGNS = ROOT / "fmu_qpid" / "designs"

#: the compiler of every compiled FMU (toolbox.compiled.cbuild, build_plant_fmu(cc="gcc"))
GCC = shutil.which("gcc")
NO_GCC = ("gcc is not on PATH: the plant FMU and every compiled FMU are C built with gcc "
          "(apt-get install gcc)")


def pytest_collection_modifyitems(config, items):
    """Tests marked ``gcc`` skip with the reason when there is no gcc."""
    if GCC is not None:
        return
    skip = pytest.mark.skip(reason=NO_GCC)
    for item in items:
        if "gcc" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session", autouse=True)
def _temporary_files_below_pytests_folder(tmp_path_factory):
    folder = str(tmp_path_factory.mktemp("tempfile"))
    old_dir, old_env = tempfile.tempdir, os.environ.get("TMPDIR")
    tempfile.tempdir, os.environ["TMPDIR"] = folder, folder
    yield
    tempfile.tempdir = old_dir
    if old_env is None:
        os.environ.pop("TMPDIR", None)
    else:
        os.environ["TMPDIR"] = old_env


# -- builds shared by the whole run ------------------------------------------------------
@contextlib.contextmanager
def _locked(path: Path):
    with open(path, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


@pytest.fixture(scope="session")
def shared_build(tmp_path_factory):
    """shared_build(name, build) -> Path: ``build(path)`` run once for the whole test run.

    Under pytest-xdist every worker's temporary folder lies in the run's own folder, so
    the workers share ``<run>/shared-builds``; the first one to ask builds under a lock,
    the others wait and reuse the file. A failed build leaves no file (the builders move
    the result in place only once it is complete), so the next request tries again.
    """
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent
    folder = root / "shared-builds"
    folder.mkdir(exist_ok=True)

    def get(name: str, build) -> Path:
        out = folder / name
        out.parent.mkdir(parents=True, exist_ok=True)
        with _locked(folder / (name.replace("/", "__") + ".lock")):
            if not out.exists():
                build(out)
            assert out.exists(), f"the build of {name} wrote nothing"
        return out
    return get


def _controller_fmu(shared_build, design: str) -> Path:
    pytest.importorskip("fmpy")
    pytest.importorskip("pythonfmu")
    from toolbox.fmi.controller_fmu import build_controller_fmu
    return shared_build(f"{design}/QPID.fmu", lambda out: build_controller_fmu(design, out))


@pytest.fixture(scope="session")
def controller_fmu(shared_build):
    """QPID.fmu of paper-sat (PythonFMU), built once."""
    return _controller_fmu(shared_build, "paper-sat")


@pytest.fixture(scope="session")
def pid_fmu(shared_build):
    """QPID.fmu of paper-pid (the first K, explicit safe sample time 36 us), built once."""
    return _controller_fmu(shared_build, "paper-pid")


@pytest.fixture(scope="session")
def plant_fmus(shared_build):
    """plant_fmus(model) -> the plant FMU of ``model`` ("paper" = Eq. 17, "rigid_body",
    "rotor_input"), pymoca -> CasADi C -> gcc, each built once."""
    pytest.importorskip("fmpy")
    pytest.importorskip("pymoca")
    if GCC is None:
        pytest.skip(NO_GCC)
    from toolbox.fmi.plant_fmu import build_plant_fmu

    def get(model: str) -> Path:
        return shared_build(f"plant-{model}.fmu", lambda out: build_plant_fmu(out, model=model))
    return get


@pytest.fixture(scope="session")
def plant_fmu(plant_fmus):
    """Quadrotor.fmu of Eq. (17), built once."""
    return plant_fmus("paper")


@pytest.fixture(scope="session")
def paper_toml_design(shared_build):
    """(path, summary): the design ``qpid design --spec examples/specs/paper.toml --json``
    writes (the unsaturated law of Theorem 2, synthesised), and the JSON it prints."""
    def build(out: Path) -> None:
        r = _invoke("design", "--spec", PAPER_TOML, "--json", "--out", out)
        assert r.exit_code == 0, r.output
        out.with_suffix(".summary").write_text(r.stdout)
    path = shared_build("paper-toml.json", build)
    return path, json.loads(path.with_suffix(".summary").read_text())


@pytest.fixture(scope="session")
def spec_design(shared_build):
    """spec_design(spec) -> the design ``qpid design --spec SPEC --out`` writes (its
    default route), built once per spec file for the whole run."""
    def get(spec: Path) -> Path:
        def build(out: Path) -> None:
            r = _invoke("design", "--spec", spec, "--out", out)
            assert r.exit_code == 0, r.output
        return shared_build(f"spec-{Path(spec).stem}.json", build)
    return get


# -- the CLI -------------------------------------------------------------------------------
def _invoke(*args):
    from click.testing import CliRunner

    from toolbox.cli import main
    return CliRunner().invoke(main, [str(a) for a in args])


class Qpid:
    """``qpid(*args) -> (exit code, output)``; ``qpid.invoke(*args)``: click's Result
    (``.stdout`` alone, ``.output`` with stderr)."""

    def __call__(self, *args):
        r = _invoke(*args)
        return r.exit_code, r.output

    @staticmethod
    def invoke(*args):
        return _invoke(*args)


@pytest.fixture
def qpid():
    """The qpid CLI in-process (click's runner)."""
    return Qpid()


# -- spec files ----------------------------------------------------------------------------
def spec_toml(data: dict) -> str:
    """A spec dict (``DesignSpec.to_dict()`` or a parsed TOML) as TOML text; None values
    are left out."""
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)
    lines = []
    for section, table in data.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {val(v)}" for k, v in table.items() if v is not None]
    return "\n".join(lines) + "\n"


# -- tampered design files --------------------------------------------------------------------
def design_dict(source) -> dict:
    """The JSON of a design: a built-in name, a path, or a Design."""
    from fmu_qpid.artifacts.design import Design

    if isinstance(source, Design):
        return json.loads(source.to_json())
    path = Path(source)
    if not path.suffix:
        path = DESIGNS / f"{source}.json"
    return json.loads(path.read_text())


@pytest.fixture
def tamper(tmp_path):
    """tamper(source="paper-pid", **change) -> path of a copy of the design ``source``
    whose field ``key`` is ``change[key](old value)``; each call writes a new file."""
    count = itertools.count()

    def make(source="paper-pid", **change) -> Path:
        d = design_dict(source)
        for key, fn in change.items():
            d[key] = fn(d[key])
        stem = source if isinstance(source, str) and not Path(source).suffix else "design"
        p = tmp_path / f"{stem}-tampered-{next(count)}.json"
        p.write_text(json.dumps(d))
        return p
    return make
