"""Shared fixtures: the FMUs every FMU test drives are built once per session, and
the CLI is run in-process with its exit code and combined output."""

from __future__ import annotations

import shutil

import pytest


@pytest.fixture(scope="session")
def controller_fmu(tmp_path_factory):
    """QPID.fmu of paper-sat (PythonFMU), built once."""
    pytest.importorskip("pythonfmu")
    from toolbox.fmi.controller_fmu import build_controller_fmu
    return build_controller_fmu("paper-sat", tmp_path_factory.mktemp("ctrl_fmu") / "QPID.fmu")


@pytest.fixture(scope="session")
def plant_fmu(tmp_path_factory):
    """Quadrotor.fmu of Eq. (17) (pymoca -> CasADi C -> gcc), built once."""
    pytest.importorskip("pymoca")
    if shutil.which("gcc") is None:
        pytest.skip("the plant FMU needs gcc")
    from toolbox.fmi.plant_fmu import build_plant_fmu
    return build_plant_fmu(tmp_path_factory.mktemp("plant_fmu") / "Quadrotor.fmu", model="paper")


@pytest.fixture
def qpid():
    """qpid(*args) -> (exit code, output): the CLI in-process (click's runner)."""
    from click.testing import CliRunner

    from toolbox.cli import main

    def run(*args):
        r = CliRunner().invoke(main, [str(a) for a in args])
        return r.exit_code, r.output
    return run
