"""The cvxpy route (toolbox.design.lmi.cvxpy_route): Eq. (29) written block by block in cvxpy,
cross-checked against the direct route (toolbox.design.lmi.direct.LMIProblem, the conic data
assembled with numpy).

The two routes are two formulations of one SDP. Given the same coordinates T
they maximise the same margin t of (a), (b) under the same (c)-(f), so their
optimal t* and its slope dt*/dgamma must agree to the solvers' accuracy
(Clarabel's default gap and feasibility tolerances, 1e-8 relative); their
gamma_max searches (each to a relative 1e-3) must agree within the sum of
the two tolerances; an infeasible request must fail on both with the same
diagnosis. Every point either returns is re-checked here in P-form with numpy
on Lemma 1's vertices rebuilt from the formulas (tests/test_lmi.py).
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fmu_qpid.artifacts.certificate import CERTIFY_MARGIN
from fmu_qpid.coordinates import H
from fmu_qpid.params import STATE_NAMES, DesignSpec
from fmu_qpid.artifacts.validate import InputError
from toolbox.design.lmi import data
from toolbox.design.lmi import direct as lmi_direct
from toolbox.design.builtin import BUILTINS, PAPER_K1, PAPER_K2
from toolbox.design.lmi import InfeasibleError, certify, synthesize
from toolbox.design.lmi.cvxpy_route import Eq29
from toolbox.design.spec import load_spec

from test_lmi import independent_vertices

ROOT = Path(__file__).resolve().parents[1]
PAPER_TOML = ROOT / "examples" / "specs" / "paper.toml"
PID_SPEC = BUILTINS["paper-pid"]["spec"]
SAT_SPEC = BUILTINS["paper-sat"]["spec"]
#: Each route's gamma_max search stops at a relative bracket of 1e-3 below the true
#: gamma_max, so two searches may differ by up to that much (measured: 8.8e-5 on
#: paper-pid, 1.3e-4 on paper-sat, 1.0e-4 on paper.toml's synthesis).
SEARCH_TOL = 1e-3
#: The same SDP solved through both routes: |t*_direct - t*_cvxpy| <= T_ABS + T_REL |t*|.
#: Both stop at Clarabel's default tolerances; on these LMIs t* agreed to at most
#: 3.6e-5 absolute (paper.toml at gamma = 0.22, t* = -0.05) and 1.1e-5 near t* = 0.
T_ABS, T_REL = 2e-5, 1e-3


def check_P_form(spec, K, P, gamma, kappa=0.0):
    """(a), (b) in P-form with numpy on the independently rebuilt vertices."""
    B = spec.params.input_matrix()
    for A in independent_vertices(spec):
        Acl = A + B @ K
        M = P @ Acl + Acl.T @ P + (gamma + kappa) * (P @ H + H @ P)
        assert np.linalg.eigvalsh(0.5 * (M + M.T))[-1] < 0
    assert np.linalg.eigvalsh(P @ H + H @ P)[0] > 0 and np.linalg.eigvalsh(P)[0] > 0


# -- Eq. (29) as code -----------------------------------------------------------------
def test_the_blocks_are_named_as_the_numpy_check_names_them():
    """The cvxpy blocks carry the names of fmu_qpid.artifacts.certificate.block_rooms, so each
    constraint a student reads is the block the design's certificate lists; block (c),
    [[eps^2 X, X e_j], [e_j^T X, 1]] >= 0, holds exactly when X_jj <= eps^2 (its Schur
    complement), here at the tightened (1 - TIGHTEN) (pi/6)^2."""
    problem = Eq29(PID_SPEC, K=PAPER_K1)
    status, X, Y, _ = problem.solve(0.225)
    assert status == "optimal" and X is not None
    rooms = data.point_blocks(problem.data_at(0.225), X, Y, STATE_NAMES, ["thrust"])
    assert list(problem.blocks) == list(rooms)
    j = STATE_NAMES.index("phi")
    assert X[j, j] <= (1 - data.TIGHTEN) * (math.pi / 6) ** 2 * (1 + 1e-8)
    assert list(Eq29(SAT_SPEC, K=PAPER_K2).blocks) == (
        [f"a{i}" for i in range(1, 9)] + ["b:XH+HX", "b:X", "f:initial"])


# -- the same SDP through both routes ---------------------------------------------------
CASES = {
    "paper-pid": (PAPER_K1, PID_SPEC, (0.21, 0.24)),
    "paper-sat": (PAPER_K2, SAT_SPEC, (0.16, 0.17)),
    "paper.toml": (None, None, (0.2, 0.22)),
}


@pytest.mark.parametrize("case", [c if c == "paper-sat" else pytest.param(c, marks=pytest.mark.slow)
                                  for c in sorted(CASES)])
def test_both_routes_solve_the_same_sdp(case):
    """Same coordinates, same gamma: the same optimal margin t* (a feasible and an
    infeasible gamma each) and the same slope dt*/dgamma (the dual's sensitivity)."""
    K, spec, gammas = CASES[case]
    spec = spec or load_spec(PAPER_TOML)
    groups = data.default_groups(spec)
    T = lmi_direct.scale_from_small_gamma(data.quadrotor_data(spec, 0.01, groups, K=K))
    direct = lmi_direct.LMIProblem(data.quadrotor_data(spec, 1.0, groups, K=K), "clarabel", T)
    cvx = Eq29(spec, K=K, T=T)
    signs = []
    for g in gammas:
        direct.solve(g)
        cvx.solve(g)
        t_d, t_c = direct.margin, cvx.margin
        assert abs(t_d - t_c) <= T_ABS + T_REL * abs(t_d), (case, g, t_d, t_c)
        s_d, s_c = direct.margin_slope(), cvx.margin_slope()
        if abs(s_d) > 1e-2:                     # (at the cap t = 1 the slope is ~0)
            assert s_c == pytest.approx(s_d, rel=1e-2), (case, g, s_d, s_c)
        signs.append(t_d > 0)
    assert signs == [True, False]             # each case has one gamma on either side


@pytest.mark.slow
def test_margin_slope_is_the_derivative_of_the_margin():
    """dt*/dgamma from the duals of (a) against a finite difference of two solves."""
    problem = Eq29(load_spec(PAPER_TOML))
    problem.solve(0.1)
    t0, slope = problem.margin, problem.margin_slope()
    problem.solve(0.1 + 1e-4)
    assert slope == pytest.approx((problem.margin - t0) / 1e-4, rel=1e-2)


# -- gamma_max, verdicts, diagnoses --------------------------------------------------------
@pytest.fixture(scope="module")
def certified_max():
    """certify(K, "max") for the paper's two gains on both routes."""
    return {(name, route): certify(K, "max", spec, route=route)
            for name, K, spec in (("paper-pid", PAPER_K1, PID_SPEC),
                                  ("paper-sat", PAPER_K2, SAT_SPEC))
            for route in ("direct", "cvxpy")}


@pytest.mark.slow
@pytest.mark.parametrize("name, K", [("paper-pid", PAPER_K1), ("paper-sat", PAPER_K2)])
def test_certified_gamma_max_agrees(certified_max, name, K):
    d, c = certified_max[(name, "direct")], certified_max[(name, "cvxpy")]
    assert (d.route, c.route) == ("direct", "cvxpy")
    assert abs(d.gamma - c.gamma) <= 2 * SEARCH_TOL * max(d.gamma, c.gamma), (d.gamma, c.gamma)
    for cert in (d, c):
        check_P_form(cert.spec, K, cert.P, cert.gamma)
        assert cert.min_margin >= CERTIFY_MARGIN * (1 - 1e-6)
        assert cert.verify() and list(cert.blocks) == list(d.blocks)
    # paper-pid's K certifies the paper's gamma = 0.21 on both, with room up to gamma_max
    if name == "paper-pid":
        assert min(d.gamma, c.gamma) > 0.21


@pytest.mark.slow
def test_fixed_gamma_verdicts_agree():
    """paper-pid's K at the paper's gamma: certified on both routes, the same blocks held;
    at gamma = 0.4 refused on both with the same message, naming (a)."""
    certs = [certify(PAPER_K1, 0.21, PID_SPEC, route=r) for r in ("direct", "cvxpy")]
    for cert in certs:
        assert cert.gamma == 0.21 and cert.verify()
        check_P_form(PID_SPEC, PAPER_K1, cert.P, 0.21)
    assert list(certs[0].blocks) == list(certs[1].blocks)
    messages = []
    for route in ("direct", "cvxpy"):
        with pytest.raises(InfeasibleError) as exc:
            certify(PAPER_K1, 0.4, PID_SPEC, route=route)
        messages.append(str(exc.value))
    assert messages[0] == messages[1]
    assert messages[0].startswith("decrease LMI (a) with (b) is infeasible for this K at "
                                  "gamma = 0.4 on Lemma 1's vertices")


@pytest.mark.slow
def test_a_conflicting_pair_of_blocks_is_named_alike_by_both_routes():
    """paper.toml asked for gamma = 0.3 > gamma_max: (a)+(b) hold, so does each group
    alone, but (c) with (f) do not; both routes find the same pair and say so."""
    spec = replace(load_spec(PAPER_TOML), gamma=0.3)
    messages = []
    for route in ("direct", "cvxpy"):
        with pytest.raises(InfeasibleError) as exc:
            synthesize(spec, route=route)
        messages.append(str(exc.value))
    assert messages[0] == messages[1]
    assert messages[0].startswith("no design at gamma = 0.3: each block group holds with "
                                  "(a)+(b) alone, but state bounds (c)/(d) with initial "
                                  "condition (f) conflict jointly")


@pytest.mark.slow
def test_synthesis_agrees_and_the_design_holds():
    """paper.toml's gamma_max on both routes; the cvxpy design (backed off 5 %, effort
    bounded) holds every block in P-form and binds the same blocks as the direct one."""
    spec = load_spec(PAPER_TOML)
    d, c = synthesize(spec, route="direct"), synthesize(spec, route="cvxpy")
    assert abs(d.gamma_max - c.gamma_max) <= 2 * SEARCH_TOL * d.gamma_max, (d.gamma_max,
                                                                          c.gamma_max)
    assert c.gamma == pytest.approx(0.95 * c.gamma_max, rel=1e-12)
    check_P_form(spec, c.K, c.P, c.gamma)
    assert c.verify() and c.summary()["route"] == "cvxpy"
    assert sorted(c.binding()) == sorted(d.binding())
    print(f"gamma_max: direct {d.gamma_max:.6g} ({d.wall_time_s:.2f} s), "
          f"cvxpy {c.gamma_max:.6g} ({c.wall_time_s:.2f} s)")


# -- a failed solve never returns gains ------------------------------------------------------
@pytest.mark.parametrize("route", ["direct", pytest.param("cvxpy", marks=pytest.mark.slow)])
def test_a_point_numpy_rejects_is_never_returned(route, monkeypatch):
    """A solver that reports "optimal" for a point outside the bounds (X ten times the
    solved one: (c) and (e) fail) makes certify raise, naming the blocks."""
    cls = lmi_direct.LMIProblem if route == "direct" else Eq29
    solve = cls.solve

    def inflated(self, gamma=None):
        status, X, Y, obj = solve(self, gamma)
        return (status, None if X is None else 10 * X, None if Y is None else 10 * Y, obj)

    monkeypatch.setattr(cls, "solve", inflated)
    with pytest.raises(InfeasibleError, match=r"numpy finds block\(s\) \[.*'c:phi'.*\]"):
        certify(PAPER_K1, 0.21, PID_SPEC, route=route)


def test_a_solver_error_is_never_a_design(monkeypatch):
    """A solver that fails (an exception in every solve) ends in InfeasibleError saying
    so, not in gains and not in a verdict on Eq. (29)."""
    import cvxpy as cp

    def broken(self, *a, **k):
        raise cp.error.SolverError("solver crashed")

    monkeypatch.setattr(cp.Problem, "solve", broken)
    with pytest.raises(InfeasibleError, match=r"the solver failed \(SolverError: solver "
                                              r"crashed\) and decided nothing"):
        synthesize(load_spec(PAPER_TOML), route="cvxpy", gamma=0.1)
    with pytest.raises(InfeasibleError, match="the solver failed"):
        certify(PAPER_K2, 0.1, SAT_SPEC, route="cvxpy")


# -- selecting the route ---------------------------------------------------------------------
def test_route_in_the_spec_is_checked_strictly(tmp_path):
    bad = tmp_path / "bad.toml"
    text = PAPER_TOML.read_text()
    assert 'route = "direct"' in text
    bad.write_text(text.replace('route = "direct"', 'route = "cvxpi"'))
    with pytest.raises(InputError) as exc:
        load_spec(bad)
    assert str(exc.value) == (f"spec file {str(bad)!r}: design.route = 'cvxpi': expected one "
                              "of 'direct', 'cvxpy'")
    for value in (1, True, None, ["cvxpy"]):
        with pytest.raises(InputError, match=r"design\.route = .*: expected one of 'direct'"):
            DesignSpec(route=value)
    good = tmp_path / "good.toml"
    good.write_text(bad.read_text().replace('"cvxpi"', '"cvxpy"'))
    spec = load_spec(good)
    assert spec.route == "cvxpy" and DesignSpec.from_dict(spec.to_dict()) == spec
    with pytest.raises(InputError, match="route = 'fast': expected one of 'direct', 'cvxpy'"):
        certify(PAPER_K1, 0.21, PID_SPEC, route="fast")


def test_cli_route_option(qpid):
    code, out = qpid("certify", "--K", "paper-sat", "--gamma", "0.1", "--route", "cvxpy",
                     "--json")
    assert code == 0, out
    doc = json.loads(out.splitlines()[-1])
    assert doc["route"] == "cvxpy" and doc["gamma"] == 0.1
    code, out = qpid("certify", "--K", "paper-sat", "--gamma", "0.1", "--route", "fast")
    assert code == 2 and "qpid: --route = 'fast': expected one of 'direct', 'cvxpy'" in out
    code, out = qpid("design", "--route", "CVXPY")
    assert code == 2 and "--route = 'CVXPY'" in out


def test_a_spec_without_delta_is_refused_at_once():
    """Lemma 1's vertices need Delta: every entry refuses such a spec before any solve."""
    spec = DesignSpec(Delta=None, sigma0=PID_SPEC.sigma0)
    for call in (lambda: certify(PAPER_K1, 0.21, spec),
                 lambda: certify(PAPER_K1, 0.21, spec, route="cvxpy"),
                 lambda: synthesize(spec), lambda: synthesize(spec, route="cvxpy"),
                 lambda: Eq29(spec)):
        with pytest.raises(InputError, match=r"design\.Delta = None: expected a value in "
                                             r"\[0\.333333, 1\] \(Theorem 2\): Lemma 1"):
            call()
