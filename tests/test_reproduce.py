"""``qpid reproduce``: all of Section 7 into a folder, with figures and metrics."""

import json
import math
import subprocess
import sys

import pytest

from toolbox.studies.reproduce import evaluate_claims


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


# -- the eight claims of Section 7, each on both sides (synthetic metrics) ------------------
def _pid_d(settling_time=4.0, phi=0.1, theta=0.1, psi_dot=0.5, final=(1e-4, 1e-4, 1e-4)):
    return {"gamma": 0.21, "settling_time": settling_time,
            "max_abs": {"phi": phi, "theta": theta, "psi_dot": psi_dot},
            "final_error": dict(zip("xyz", final))}


def _osc(turns, amplitude):
    return {"V_last_second": [0.17, 0.17 + amplitude],
            "V_oscillation_last_second": {"turns": turns, "amplitude": amplitude}}


def _holds(metrics, claim):
    c = evaluate_claims(metrics)
    assert set(c) == CLAIMS_OF[frozenset(metrics)], set(c)
    return c[claim]["holds"]


#: which claims each set of scenarios gives (a claim needs all of its scenarios)
CLAIMS_OF = {
    frozenset({"pid_d"}): {"pid_d_settles_before_1_over_gamma", "pid_d_constraints"},
    frozenset({"pid_d", "pd_d"}): {"pid_d_settles_before_1_over_gamma", "pid_d_constraints",
                                   "pd_d_keeps_offset"},
    frozenset({"pid_d_f1"}): {"pid_d_f1_band"},
    frozenset({"pid_d_f2"}): {"pid_d_f2_settles_before_3_5s"},
    frozenset({"pid_delay"}): {"pid_delay_chatters"},
    frozenset({"pid_delay_sat"}): {"pid_delay_sat_settles_by_2s", "pid_delay_sat_no_chattering"},
}


@pytest.mark.parametrize("settling_time, holds", [(4.7, True), (4.8, False), (None, False)])
def test_claim_settles_before_1_over_gamma(settling_time, holds):
    """Theorem 2 with gamma = 0.21: settled before 1/gamma = 4.76 s (Section 7)."""
    assert _holds({"pid_d": _pid_d(settling_time)}, "pid_d_settles_before_1_over_gamma") is holds


@pytest.mark.parametrize("peaks, holds", [
    ({}, True),
    ({"phi": 0.52, "theta": 0.52, "psi_dot": 0.89}, True),      # just inside pi/6, 0.9
    ({"phi": 0.53}, False), ({"theta": 0.53}, False), ({"psi_dot": 0.91}, False),
])
def test_claim_constraints(peaks, holds):
    """|phi|, |theta| <= pi/6 (0.5236) and |psi_dot| <= 0.9: each bound alone can fail it."""
    assert _holds({"pid_d": _pid_d(**peaks)}, "pid_d_constraints") is holds


@pytest.mark.parametrize("pd_final, pid_final, holds", [
    ((0.0, 0.0, 0.1), (1e-4, 0.0, 0.0), True),       # Fig. 6: the PD keeps an offset
    ((0.0, 0.0, 5e-3), (0.0, 0.0, 1e-3), False),     # not ten times the PID's
    ((0.0, 0.0, 5e-4), (0.0, 0.0, 0.0), False),      # below a millimetre: no offset
])
def test_claim_pd_keeps_offset(pd_final, pid_final, holds):
    m = {"pid_d": _pid_d(final=pid_final), "pd_d": _pid_d(final=pd_final)}
    assert _holds(m, "pd_d_keeps_offset") is holds


@pytest.mark.parametrize("band, holds", [(0.0215, True), (0.023, True), (0.024, False),
                                         (None, False)])
def test_claim_f1_band(band, holds):
    """x, y within +-0.0215 after about 3 s, read with 10 % on the printed band."""
    m = {"pid_d_f1": {"band_xy_after_3s": band, "band_xy_last_second": band}}
    assert _holds(m, "pid_d_f1_band") is holds


@pytest.mark.parametrize("settling_time, holds", [(3.4, True), (3.6, False), (None, False)])
def test_claim_f2_settles_before_3_5s(settling_time, holds):
    assert _holds({"pid_d_f2": {"settling_time": settling_time}},
                  "pid_d_f2_settles_before_3_5s") is holds


@pytest.mark.parametrize("turns, amplitude, holds", [(10, 0.2, True), (4, 0.05, True),
                                                     (3, 0.2, False), (10, 0.04, False)])
def test_claim_delay_chatters(turns, amplitude, holds):
    """Fig. 12: V chatters in (0.170, 0.370): at least 4 turns of at least 0.05 a second."""
    assert _holds({"pid_delay": _osc(turns, amplitude)}, "pid_delay_chatters") is holds


@pytest.mark.parametrize("settling_time, holds", [(1.9, True), (2.1, False), (None, False)])
def test_claim_delay_sat_settles_by_2s(settling_time, holds):
    m = {"pid_delay_sat": {"settling_time": settling_time, **_osc(0, 0.0)}}
    assert _holds(m, "pid_delay_sat_settles_by_2s") is holds


@pytest.mark.parametrize("turns, amplitude, holds", [(10, 0.005, True), (2, 0.2, True),
                                                     (10, 0.02, False), (4, 0.01, False)])
def test_claim_delay_sat_no_chattering(turns, amplitude, holds):
    """No chattering: V's swing over the last second below 0.01, or fewer than 4 turns."""
    m = {"pid_delay_sat": {"settling_time": 1.5, **_osc(turns, amplitude)}}
    assert _holds(m, "pid_delay_sat_no_chattering") is holds


def test_no_scenario_no_claim():
    assert evaluate_claims({}) == {}
    assert set().union(*CLAIMS_OF.values()) == {
        "pid_d_settles_before_1_over_gamma", "pid_d_constraints", "pd_d_keeps_offset",
        "pid_d_f1_band", "pid_d_f2_settles_before_3_5s", "pid_delay_chatters",
        "pid_delay_sat_settles_by_2s", "pid_delay_sat_no_chattering"}


def test_a_claim_that_does_not_hold_says_why():
    """The reason of each "no" lives in WHY_NOT (REPRODUCTION.md's evidence, one line each);
    a claim that holds carries none, one with no known reason says so."""
    from toolbox.studies.reproduce import WHY_NOT

    assert set(WHY_NOT) <= set().union(*CLAIMS_OF.values())
    slow = {"pid_d": _pid_d(settling_time=5.35)}
    c = evaluate_claims(slow)
    assert c["pid_d_settles_before_1_over_gamma"]["why"] == WHY_NOT[
        "pid_d_settles_before_1_over_gamma"]
    assert "why" not in c["pid_d_constraints"]
    c = evaluate_claims({"pid_d": _pid_d(phi=1.0)})
    assert "no reason" in c["pid_d_constraints"]["why"]
    assert all("\n" not in w and len(w) < 250 for w in WHY_NOT.values())
