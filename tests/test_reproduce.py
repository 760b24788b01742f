"""``qpid reproduce``: all of Section 7 into a folder, with figures and metrics."""

import json
import math
import subprocess
import sys

import pytest

from toolbox.reproduce import evaluate_claims


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    p = subprocess.run([sys.executable, "-m", "toolbox.cli", "reproduce", "--out", str(out),
                        "--no-q-sweep"], capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    return out, json.loads((out / "metrics.json").read_text())


@pytest.mark.slow
def test_every_figure_and_scenario(reproduced):
    out, doc = reproduced
    for n in range(2, 18):
        f = out / f"fig{n:02d}.png"
        assert f.is_file() and f.read_bytes()[:4] == b"\x89PNG"
    assert set(doc["scenarios"]) == {"pid_d", "pd_d", "pid_d_f1", "pid_d_f2", "pid_delay",
                                     "pid_delay_sat"}
    for name, s in doc["scenarios"].items():
        for key in ("design", "gamma", "settling_time", "max_abs", "final_error",
                    "band_xy_after_3s", "V_last_second", "wall_time_s"):
            assert key in s, (name, key)
        assert s["t_end"] >= 6.0
    assert doc["scenarios"]["pid_delay"]["design"] == "paper-sat"
    assert doc["scenarios"]["pid_d"]["design"] == "paper-pid"


@pytest.mark.slow
def test_measured_claims(reproduced):
    """The claims that hold under the reconstruction (REPRODUCTION.md lists the rest)."""
    _, doc = reproduced
    s = doc["scenarios"]
    assert s["pid_d"]["max_abs"]["phi"] <= math.pi / 6
    assert s["pid_d"]["max_abs"]["theta"] <= math.pi / 6
    assert s["pid_d"]["max_abs"]["psi_dot"] <= 0.9
    assert s["pid_d"]["settling_time"] is not None
    pd, pid = s["pd_d"]["final_error"], s["pid_d"]["final_error"]
    assert abs(pd["z"]) > 100 * abs(pid["z"])
    lo, hi = s["pid_delay"]["V_last_second"]
    assert 0.1 < lo < 0.2 and 0.25 < hi < 0.4          # the paper: (0.170, 0.370)
    assert s["pid_delay"]["V_oscillation_last_second"]["turns"] >= 10
    assert s["pid_delay_sat"]["settling_time"] is not None
    c = doc["claims"]
    assert c["pid_delay_chatters"]["holds"] and c["pd_d_keeps_offset"]["holds"]
    assert c["pid_d_constraints"]["holds"]


def test_claims_evaluation_can_fail():
    base = {"gamma": 0.21, "settling_time": 5.0,
            "max_abs": {"phi": 0.1, "theta": 0.1, "psi_dot": 1.2}}
    c = evaluate_claims({"pid_d": base})
    assert not c["pid_d_settles_before_1_over_gamma"]["holds"]
    assert not c["pid_d_constraints"]["holds"]
    c = evaluate_claims({"pid_d": {**base, "settling_time": 4.0,
                                   "max_abs": {"phi": 0.1, "theta": 0.1, "psi_dot": 0.5}}})
    assert c["pid_d_settles_before_1_over_gamma"]["holds"] and c["pid_d_constraints"]["holds"]
