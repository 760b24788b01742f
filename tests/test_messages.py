"""Messages of the last probe's unclear cases (issue 20), through the CLI: each names the
file or key and the reason; JSON output is JSON (no NaN)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from conftest import PAPER_TOML


def _spec(tmp_path, **replace) -> str:
    text = PAPER_TOML.read_text()
    for key, value in replace.items():
        text, n = re.subn(rf"(?m)^{key}\s*=.*$", f"{key} = {value}", text)
        assert n == 1, key
    return text


@pytest.mark.parametrize("command", ["design", "certify"])
@pytest.mark.parametrize("value", ["1e155", "1e300"])
def test_a_constraint_whose_powers_overflow_is_a_clear_exit_2(qpid, tmp_path, command, value):
    p = tmp_path / "s.toml"
    p.write_text(_spec(tmp_path, psi_dot=value))
    args = ("--K", "paper-pid", "--gamma", "0.21") if command == "certify" else ()
    code, out = qpid(command, "--spec", p, *args)
    assert code == 2, out
    assert "s.toml" in out and "constraints.psi_dot" in out and "1e+06" in out, out
    assert "internal error" not in out


def test_a_spec_with_a_utf8_bom_reads_as_without(qpid, tmp_path):
    plain, bom = tmp_path / "plain.toml", tmp_path / "bom.toml"
    plain.write_text(PAPER_TOML.read_text())
    bom.write_bytes(b"\xef\xbb\xbf" + PAPER_TOML.read_bytes())
    results = [qpid.invoke("certify", "--K", "paper-pid", "--gamma", "0.21", "--spec", p,
                           "--json") for p in (plain, bom)]
    codes = [r.exit_code for r in results]      # (the verdict itself is not the point)
    assert codes[0] == codes[1] and codes[0] in (0, 1), [r.output for r in results]
    a, b = (json.loads(r.stdout) for r in results)
    a.pop("wall_time_s", None), b.pop("wall_time_s", None)
    assert a == b


def test_finite_json_writes_null_and_the_reason():
    from fmu_qpid.artifacts.validate import finite_json
    text = finite_json({"gamma_max": float("nan"), "x": [1.0, float("inf")]},
                       reasons={"gamma_max": "not searched"})
    doc = json.loads(text)    # (json.loads would accept NaN; the text must not hold it)
    assert "NaN" not in text and "Infinity" not in text
    assert doc["gamma_max"] is None and doc["x"] == [1.0, None]
    assert doc["null_reasons"] == {"gamma_max": "not searched", "x[1]": "not a finite number (inf)"}


@pytest.mark.slow
def test_design_json_with_a_fixed_gamma_is_json(qpid, tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(_spec(tmp_path, gamma="1.0"))
    r = qpid.invoke("design", "--spec", p, "--json")
    assert "NaN" not in r.stdout, r.stdout
    doc = json.loads(r.stdout) if r.stdout.strip() else {}
    if r.exit_code == 0:
        assert doc["gamma_max"] is None and "fixed" in doc["null_reasons"]["gamma_max"]
    else:
        assert r.exit_code in (1, 2), r.output


@pytest.mark.slow
def test_an_inside_sigma0_far_out_says_why(qpid, tmp_path):
    """sigma0 with x = 1 km that {V <= 1} must contain: either a design whose loader
    accepts it (certificate and sample-time tables) and whose set contains sigma0, or a
    refusal that names the reason, never a dump of a table of zeros."""
    from fmu_qpid.controller import ImplicitPID
    from fmu_qpid.coordinates import sigma_to_zeta
    from fmu_qpid.homogeneous import solve_V

    p = tmp_path / "s.toml"
    p.write_text(_spec(tmp_path, sigma0="[1e3, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]",
                       initial_condition='"inside"'))
    out_file = tmp_path / "far.json"
    code, out = qpid("design", "--spec", p, "--out", out_file)
    assert "[[0.001, 0.0]" not in out
    if code == 0:
        c = ImplicitPID(str(out_file))
        sigma0 = np.zeros(12)
        sigma0[0] = 1e3
        assert c.design.safe_dt > 0
        assert solve_V(sigma_to_zeta(sigma0), c.design.P) <= 1 + 1e-9
    else:
        assert code == 2, out
        assert "sigma0" in out and "x = 1000" in out and "'inside'" in out, out
