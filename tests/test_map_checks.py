"""The co-simulation map is checked against both components before the first step:
a setpoint that a connection would overwrite, a connection between variables of other
types, a String parameter outside its accepted values and an absurd setpoint are
refused with exit 2, naming the map key (issue 20)."""

from __future__ import annotations

import pytest

pytestmark = [pytest.mark.fmu, pytest.mark.gcc]


def _cosim(qpid, controller, plant, tmp_path, text: str, *extra):
    m = tmp_path / "m.toml"
    m.write_text(text)
    out = tmp_path / "r.csv"
    code, output = qpid("cosim", "--controller", controller, "--plant", plant, "--map", m,
                        "--t-end", "0.002", "--dt", "1e-3", "--out", out, *extra)
    return code, output, out


CASES = {
    "setpoint also connected": (
        '[to_controller]\nz_ref = "z"\n[setpoint]\nz_ref = 1.0\n',
        ["setpoint.z_ref = 1.0", "[to_controller] z_ref", "set it once"]),
    "Boolean output into a Real input": (
        '[to_plant]\nu1 = "saturated"\n',
        ["[to_plant] u1 = 'saturated'", "Boolean", "Real"]),
    "String parameter outside its values": (
        '[controller.parameters]\ndiscretization = "implicitly"\n',
        ["discretization", "implicitly", "semi_implicit"]),
    "setpoint 1e300": (
        "[setpoint]\nz_ref = 1e300\n", ["setpoint.z_ref = 1e+300", "10000"]),
    "setpoint yaw of ten turns": (
        "[setpoint]\npsi_ref = 62.8\n", ["setpoint.psi_ref = 62.8", "rad"]),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(CASES))
def test_map_is_refused_before_the_first_step(qpid, plant_fmu, tmp_path, case):
    text, words = CASES[case]
    code, out, csv = _cosim(qpid, "paper-sat", plant_fmu, tmp_path, text)
    assert code == 2, out
    assert "m.toml" in out, out
    for w in words:
        assert w in out, (w, out)
    assert not csv.exists()


@pytest.mark.slow
def test_a_setpoint_alone_moves_the_quadrotor(qpid, plant_fmu, tmp_path):
    """The other side: the same setpoint without the conflicting connection is flown (the
    controller's V leaves 0 at once: the error z - z_ref is 1 m)."""
    import numpy as np

    code, out, csv = _cosim(qpid, "paper-sat", plant_fmu, tmp_path, "[setpoint]\nz_ref = 1.0\n")
    assert code == 0, out
    data = np.genfromtxt(csv, delimiter=",", names=True)
    assert data["V"][0] > 0.1


@pytest.mark.slow
def test_a_c_fmu_refusing_a_parameter_is_exit_2(qpid, plant_fmu, tmp_path, shared_build):
    """An FMU does not list a String's accepted values in its model description: its own
    refusal at set-up is the map's error (exit 2, the table named), not a run failure."""
    from toolbox.fmi.controller_fmu import build_controller_fmu

    fmu = shared_build("map-checks/pid_c2.fmu",
                       lambda out: build_controller_fmu("paper-pid", out, backend="c"))
    code, out, csv = _cosim(qpid, fmu, plant_fmu, tmp_path,
                            '[controller.parameters]\ndiscretization = "implicitly"\n',
                            "--dt", "2e-5")
    assert code == 2, out
    assert "[controller.parameters]" in out and "implicitly" in out, out
    assert not csv.exists()
