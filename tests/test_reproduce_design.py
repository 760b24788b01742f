"""``qpid reproduce --design`` with a design synthesised by ``qpid design`` (issue 3).

One scenario only (``--scenario pid_d``: Section 7's first simulation, Figs.
2-5), so the test stays quick; the full set is tests/test_reproduce.py's.
"""

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from toolbox.cli import main

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "examples" / "specs" / "paper.toml"


@pytest.fixture(scope="module")
def synthesised(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "synth.json"
    res = CliRunner().invoke(main, ["design", "--spec", str(SPEC), "--json", "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out, json.loads(res.stdout)


def test_reproduce_runs_a_synthesised_design(synthesised, tmp_path):
    design_path, summary = synthesised
    out = tmp_path / "repro"
    res = CliRunner().invoke(main, ["reproduce", "--design", str(design_path), "--scenario",
                                    "pid_d", "--no-q-sweep", "--jobs", "1", "--out", str(out)])
    assert res.exit_code == 0, res.output
    doc = json.loads((out / "metrics.json").read_text())
    assert set(doc["scenarios"]) == {"pid_d"}
    s = doc["scenarios"]["pid_d"]
    assert s["design"] == design_path.stem          # the synthesised design, not paper-pid
    assert s["gamma"] == pytest.approx(summary["gamma"], rel=1e-12)
    for n in (2, 3, 4, 5):                          # pid_d's figures
        assert (out / f"fig{n:02d}.png").read_bytes()[:4] == b"\x89PNG"
    # Theorem 2 for the synthesised gains: settling before 1/gamma, within the
    # attitude and yaw-rate bounds the design enforced
    c = doc["claims"]
    assert c["pid_d_settles_before_1_over_gamma"]["holds"], c["pid_d_settles_before_1_over_gamma"]
    assert c["pid_d_constraints"]["holds"], c["pid_d_constraints"]


def test_reproduce_rejects_an_unknown_scenario(tmp_path):
    res = CliRunner().invoke(main, ["reproduce", "--scenario", "nope", "--no-q-sweep",
                                    "--out", str(tmp_path / "never")])
    assert res.exit_code != 0
    assert "nope" in res.output and "pid_d" in res.output
    assert not (tmp_path / "never" / "metrics.json").exists()
