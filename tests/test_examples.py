"""The examples run, and say what the paper says they show."""

import runpy
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.mark.slow
def test_simulate_paper_designs(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["simulate_paper_designs.py", "--t-end", "6"])
    mod = runpy.run_path(str(EXAMPLES / "simulate_paper_designs.py"))
    out = mod["main"](6.0)
    pid = out["implicit PID, first K"]
    pd = out["implicit PD, first K"]
    assert pid["max_abs"]["phi"] <= 0.5236 and pid["max_abs"]["psi_dot"] <= 0.9
    assert abs(pd["final_error"]["z"]) > 100 * abs(pid["final_error"]["z"])
    assert "settling time" in capsys.readouterr().out
