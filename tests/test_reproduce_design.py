"""``qpid reproduce --design`` with a design synthesised by ``qpid design`` (issue 3).

One scenario only (``--scenario pid_d``: Section 7's first simulation, Figs.
2-5), so the test stays quick; the full set is tests/test_reproduce.py's.
"""

import json

import pytest


@pytest.mark.slow
def test_reproduce_runs_a_synthesised_design(paper_toml_design, tmp_path, qpid):
    """The design `qpid design --spec examples/specs/paper.toml` writes (conftest)."""
    design_path, summary = paper_toml_design
    out = tmp_path / "repro"
    res = qpid.invoke("reproduce", "--design", design_path, "--scenario", "pid_d",
                      "--no-q-sweep", "--jobs", "1", "--out", out)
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


def test_reproduce_rejects_an_unknown_scenario(tmp_path, qpid):
    res = qpid.invoke("reproduce", "--scenario", "nope", "--no-q-sweep",
                      "--out", tmp_path / "never")
    assert res.exit_code != 0
    assert "nope" in res.output and "pid_d" in res.output
    assert not (tmp_path / "never" / "metrics.json").exists()
