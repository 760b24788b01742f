"""Sampling as a design input (issue 19, item 2): ``[design] sample_time`` and ``law``.

A design whose spec names a period is flown, after synthesis, as the runtime flies it
(batched, :mod:`toolbox.studies.sampled_check`); the references here are independent of that
runner: :func:`toolbox.sim.simulate.simulate_sampled` (one run, RK4 under the hold) for
the agreement and for the issue's failing airframe.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from conftest import spec_toml
from fmu_qpid.artifacts.design import Design, gains_fingerprint
from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid.artifacts.validate import InputError
from fmu_qpid.params import DesignSpec

ROOT = Path(__file__).resolve().parents[1]
PAPER_TOML = ROOT / "examples" / "specs" / "paper.toml"
ROTORS_TOML = ROOT / "examples" / "specs" / "rotors.toml"
#: The 0.5 kg airframe of issue 19 (otherwise paper.toml).
ISSUE_AIRFRAME = {"mass": 0.5, "Ixx": 3.65e-3, "Iyy": 3.68e-3, "Izz": 7.03e-3, "g": 9.81,
                  "k_thrust": 6.108e-8, "c_drag": 1.491e-9, "L_roll": 0.1202,
                  "L_pitch": 0.1202, "rpm_min": 0.0, "rpm_max": 14324.0}


def _spec(base: Path, params: dict | None = None, **design) -> DesignSpec:
    from toolbox.design.spec import load_spec

    data = load_spec(base).to_dict()
    data["params"].update(params or {})
    data["design"].update(design)
    return DesignSpec.from_dict(data, where="spec")


def designed(base: Path, name: str, folder: Path | None = None, **design):
    """The spec ``base`` with ``design`` keys set, synthesised and tested as ``qpid design``
    does (SampledLoopError if its test fails); with ``folder``, also written to
    folder/name.json. Returns (Design, path or None)."""
    from toolbox.cli.design import _synthesised_design
    from toolbox.design.lmi.synthesis import synthesize

    spec = _spec(base, **design)
    d = _synthesised_design(spec, synthesize(spec), name)
    path = None if folder is None else folder / f"{name}.json"
    if path is not None:
        d.to_json(path)
    return d, path


# -- the spec keys -------------------------------------------------------------------------
def test_without_sample_time_the_spec_and_its_file_are_unchanged():
    spec = _spec(PAPER_TOML)
    assert spec.sample_time is None and spec.law is None
    assert not {"sample_time", "law", "sample_runs", "sample_seed"} & set(spec.to_dict()["design"])


def test_sample_time_round_trips_and_defaults_to_the_semi_implicit_law():
    spec = _spec(PAPER_TOML, sample_time=1e-3)
    assert spec.law == "semi_implicit" and spec.sample_runs == 64
    again = DesignSpec.from_dict(spec.to_dict())
    assert (again.sample_time, again.law, again.sample_runs) == (1e-3, "semi_implicit", 64)


@pytest.mark.parametrize("key, value, words", [
    ("sample_time", -1e-3, "design.sample_time"),
    ("sample_time", 0.0, "design.sample_time"),
    ("sample_time", 2.0, "design.sample_time"),
    ("sample_time", "1ms", "design.sample_time"),
    ("law", "tustin", "design.law"),
    ("sample_runs", -1, "design.sample_runs"),
    ("sample_runs", True, "design.sample_runs"),
    ("sample_runs", 2.5, "design.sample_runs"),
    ("sample_seed", -3, "design.sample_seed"),
])
def test_a_bad_sampled_key_is_one_clear_error(key, value, words):
    design = {"sample_time": 1e-3, key: value}
    with pytest.raises(InputError, match=words) as exc:
        _spec(PAPER_TOML, **design)
    assert repr(value) in str(exc.value) or str(value) in str(exc.value)


def test_a_law_without_a_period_is_refused():
    with pytest.raises(InputError, match="design.law.*together with design.sample_time"):
        _spec(PAPER_TOML, law="explicit")


def test_an_unknown_design_key_is_still_refused():
    with pytest.raises(InputError, match="sample_period"):
        _spec(PAPER_TOML, sample_period=1e-3)


def test_an_old_design_file_has_no_record_and_keeps_its_wording():
    d = load_design("paper-pid")
    assert "tested" not in d.sample_time
    assert "frozen-V hold" in d.sample_time_label()


def test_the_starts_lie_on_the_certified_set_boundary():
    """Every start but sigma0 has Vbar(0) = V(zeta_0) + q ||d||^2 = 1 with d at a corner;
    the extreme points have the largest |zeta_j| of that level set (a second method: the
    support function of the ellipsoid zeta^T P zeta <= 1, dilated)."""
    from fmu_qpid.coordinates import sigma_to_zeta
    from fmu_qpid.homogeneous import ImplicitLyapunov
    from toolbox.studies.sampled_check import starts

    d = load_design("paper-pid")
    st = starts(d, 5, seed=3)
    dbar = np.abs(np.asarray(d.design_spec().disturbance))
    lyap = ImplicitLyapunov(d.P, d.weights)
    level = 1 - d.q * float(dbar @ dbar)
    assert np.allclose(np.abs(st["d"]), dbar, rtol=0, atol=0)
    for s, lab in zip(st["sigma0"], st["label"]):
        if not lab.startswith("sigma0"):
            assert lyap(sigma_to_zeta(s)) == pytest.approx(level, rel=1e-9)
    Pi = np.linalg.inv(d.P)
    j = 4                                   # phi
    i = list(st["label"]).index("extreme point +phi")
    assert sigma_to_zeta(st["sigma0"][i])[j] == pytest.approx(
        level ** d.weights[j] * math.sqrt(Pi[j, j]), rel=1e-12)
    again = starts(d, 5, seed=3)
    assert np.array_equal(again["sigma0"], st["sigma0"])


# -- a design that passes ------------------------------------------------------------------
@pytest.fixture(scope="module")
def tested(tmp_path_factory):
    """rotors.toml at a 2.5 ms semi-implicit hold, 2 random starts besides the 26 fixed ones
    (it passes there: the check below re-flies one start independently; at 5 ms its loop has
    an attracting rest point above the level, tests/test_rest_points.py)."""
    return designed(ROTORS_TOML, "rotors_sampled", tmp_path_factory.mktemp("sampled"),
                    sample_time=2.5e-3, law="semi_implicit", sample_runs=2)


@pytest.mark.slow
def test_a_design_with_sample_time_records_a_test_that_passed_and_loads(tested):
    from fmu_qpid.artifacts.certificate import check_certificate

    d, path = tested
    rec = d.sample_time["tested"]
    assert rec["passed"] is True and rec["h"] == 2.5e-3 and rec["law"] == "semi_implicit"
    assert rec["runs"] == 28 and rec["integral"] is True and rec["diverged"] == 0
    spec = d.design_spec()
    assert rec["max_abs"]["phi"] <= spec.constraints.eps_phi
    assert rec["max_abs"]["psi_dot"] <= spec.constraints.eps_psi_dot
    assert rec["V_end_max"] <= rec["V_end_level"] and rec["command_ratio"] <= 1
    back = load_design(str(path))
    assert back.sample_time["tested"] == json.loads(json.dumps(rec))
    assert check_certificate(back).certified
    assert rec["fingerprint"] == gains_fingerprint(back) == gains_fingerprint(d)
    label = back.sample_time_label()
    assert label.startswith("tested sample time 0.0025 s (semi-implicit, integral on, 28 sampled "
                            "runs of ") and "not a proof" in label and "safe" not in label
    assert "untested" in back.sample_time_label(1e-3)


@pytest.mark.slow
def test_the_fmu_of_a_tested_design_flies_its_tested_law_and_period_by_default(tested, tmp_path):
    """Built with no parameter set, the controller FMU is the loop the sampled test flew:
    the semi-implicit law with the declared period, steps of that length accepted and longer ones
    refused, the commands those of the test's controller, and the default experiment's
    step the tested period (a design without a test keeps the explicit law and 1 ms)."""
    pytest.importorskip("fmpy")
    pytest.importorskip("pythonfmu")
    from fmpy import read_model_description
    from fmu_qpid.fmu.slave import ControllerAdapter, default_parameters
    from fmu_qpid.params import STATE_NAMES
    from toolbox.fmi.controller_fmu import build_controller_fmu
    from toolbox.studies.sampled_check import controller, starts

    d, path = tested
    h = d.sampled_test["h"]
    par = default_parameters(d)
    assert par["discretization"] == "semi_implicit" and par["sample_time"] == h
    assert default_parameters(load_design("paper-pid"))["discretization"] == "explicit"
    a = ControllerAdapter(str(path))
    a.exit_initialization()
    assert a.safe_dt == pytest.approx(h, rel=1e-12)
    ref = controller(d, h, "semi_implicit")
    sigma = np.asarray(starts(d, 0, 0)["sigma0"][0], dtype=float)
    for k in range(20):                      # (states moving in, as a stand-in for a plant)
        s = sigma * math.exp(-2.0 * k * h)
        for name, v in zip(STATE_NAMES, s):
            a.set(name, float(v))
        cmd = ref.step(k * h, s)
        # (the same code on the same inputs; the clocks differ in the last bit. The
        # explicit law's commands differ from these by about 3 %)
        scale = max(abs(v) for v in cmd.tau)
        assert a.get("u1") == pytest.approx(cmd.u1, rel=1e-10)
        assert [a.get(n) for n in ("tau_phi", "tau_theta", "tau_psi")] == pytest.approx(
            list(cmd.tau), rel=1e-10, abs=1e-10 * scale)
        assert a.do_step(k * h, h), a.messages
    assert not a.do_step(20 * h, 2 * h)
    assert "exceeds" in a.messages[-1][1]
    fmu = build_controller_fmu(str(path), tmp_path / "tested.fmu")
    md = read_model_description(str(fmu))
    assert float(md.defaultExperiment.stepSize) == h
    start = {v.name: v.start for v in md.modelVariables}
    assert start["discretization"] == "semi_implicit" and float(start["sample_time"]) == h


@pytest.mark.slow
def test_verify_flies_the_sampled_claim_again_from_starts_the_test_did_not_fly(tested):
    """qpid verify judges the sampled claim by a flight of its own: 12 boundary starts
    drawn with another seed than the test's, at the tested 2.5 ms and law; the claim holds.
    A record whose horizon is too short for V to fall below the test's level (edited in
    memory: the loader would refuse it) is a counterexample naming the start."""
    from dataclasses import replace

    from toolbox.studies.sampled_check import reflight, starts
    from toolbox.verify.check import SAMPLED_RUNS_PER_START, STARTS, verify

    d, _ = tested
    rep = verify(d, models=("paper",), sampled_flight=reflight)
    assert sorted(c.name for c in rep.checks if c.kind == "sampled") == [
        "sampled:paper", "sampled:rest_points"]
    chk = rep.check("sampled:paper")
    assert chk.claim and chk.held, chk.detail
    # at 2.5 ms its rest point (V 0.074 at 5 ms, V ~ h) lies below the V floor: none found
    rest = rep.check("sampled:rest_points")
    assert rest.claim and rest.held and rest.value == 0.0, rest.detail
    assert rest.detail["rest_points"] == [] and rest.detail["V_range"][0] == d.V_floor
    assert chk.detail["runs"] == SAMPLED_RUNS_PER_START * STARTS
    assert chk.detail["seed"] != d.sampled_test["seed"] and chk.detail["h"] == 2.5e-3
    assert 0 < chk.value <= chk.bound == d.sampled_test["V_end_level"]
    fresh = starts(d, chk.detail["runs"], chk.detail["seed"])["sigma0"][-chk.detail["runs"]:]
    tested_starts = starts(d, 2, d.sampled_test["seed"])["sigma0"]
    assert not any(np.allclose(f, t) for f in fresh for t in tested_starts)
    rec = {**d.sampled_test, "horizon": 0.05}
    short = replace(d, sample_time={**d.sample_time, "tested": rec})
    rep = verify(short, models=("paper",), sampled_flight=reflight)
    chk = rep.check("sampled:paper")
    assert not chk.held and chk.value > chk.bound
    assert "at the end, above 0.05" in chk.detail["counterexamples"][0], chk.detail
    assert "boundary point" in chk.detail["counterexamples"][0]
    # without the flight (the library call of a layer below studies) it is not judged,
    # and a claim not judged does not pass
    rep = verify(d, models=("paper",))
    chk = rep.check("sampled:paper")
    assert chk.claim and not chk.held and "sampled_flight" in chk.detail["skipped"]


@pytest.mark.slow
def test_qpid_design_lists_the_rest_points_of_the_tested_period(tested):
    """The summary's row "rest points" (--json: rest_points) of the 2.5 ms design: none in
    the V range the law uses; at 10 ms (not tested) the same gains have two, one repelling
    inside the set and one attracting outside it, each as the exact scan gives it."""
    from toolbox.cli.design import _rest_points, _rest_words
    from toolbox.sim.rest import rest_points

    d, _ = tested
    rest = _rest_points(d)
    assert rest["h"] == 2.5e-3 and rest["V_range"] == [d.V_floor, 1.0] and rest["found"] == []
    assert "none found" in _rest_words(rest)
    rest = {"h": 1e-2, "V_range": [d.V_floor, 1.0],
            "found": [r.to_dict() for r in rest_points(d, 1e-2)]}
    inside, outside = rest["found"]
    assert inside["Vbar"] <= 1 < outside["Vbar"] and not inside["attracting"]
    assert outside["attracting"] and outside["rho"] < 1 < inside["rho"]
    assert "outside the set" in _rest_words(rest)
    assert json.loads(json.dumps(rest)) == rest


def _edited(path: Path, edit) -> dict:
    data = json.loads(path.read_text())
    edit(data)
    return data


@pytest.mark.slow
@pytest.mark.parametrize("edit, words", [
    (lambda d: d["K"][0].__setitem__(0, d["K"][0][0] * (1 + 1e-9)), "fingerprint"),
    (lambda d: d["sample_time"]["tested"].__setitem__("h", 1e-3), "not the spec's"),
    (lambda d: d["sample_time"]["tested"].__setitem__("passed", False), "passed"),
    (lambda d: d["sample_time"]["tested"].__setitem__("law", "explicit"), "not the spec's"),
    (lambda d: d["sample_time"]["tested"].pop("horizon"), "missing field"),
    (lambda d: d["sample_time"]["tested"].__setitem__("V_end_max", 0.5), "passed"),
    (lambda d: d["sample_time"]["tested"].__setitem__("runs", 0), "runs"),
    (lambda d: d["sample_time"]["tested"].__setitem__("rigid_body", {
        "model": "rigid_body", "passed": True, "max_abs": {"phi": 0.1}, "V_end_max": 0.01}),
     "does not ask for the rigid body"),
])
def test_a_record_edited_after_the_fact_is_refused(tested, edit, words):
    _, path = tested
    with pytest.raises(InputError, match=words):
        Design.from_dict(_edited(path, edit), where="edited.json")


@pytest.mark.slow
def test_an_independent_rerun_agrees_with_the_batch(tested):
    """One recorded start (sigma0 with d = +dbar) flown by simulate_sampled (RK4, 4
    substeps under the hold) against the batch runner (the exact hold of Eq. 17)."""
    from toolbox.sim.batch import simulate_batch
    from toolbox.studies.sampled_check import controller, starts
    from toolbox.sim.simulate import simulate_sampled

    d, _ = tested
    rec = d.sample_time["tested"]
    h, T = rec["h"], rec["horizon"]
    st = starts(d, 0, rec["seed"])
    b = simulate_batch(controller(d, h, rec["law"]), st["sigma0"][0], T, h, d=st["d"][0])
    r = simulate_sampled(controller(d, h, rec["law"]), st["sigma0"][0], T, h, d=st["d"][0])
    # RK4's error per sample ~ 4 (lambda h/4)^5 / 120 at the fastest mode, summed over the
    # samples, relative to the signal's size
    lam = float(d.sample_time["fastest_mode"])
    tol = (T / h) * 4 * (lam * h / 4) ** 5 / 120 + 1e-12
    for j, name in ((4, "phi"), (5, "theta"), (11, "psi_dot")):
        ref = np.abs(r[name]).max()
        assert abs(b.stats["max_abs"][0, j] - ref) <= tol * max(ref, 1e-3)
        assert ref <= rec["max_abs"][name] * (1 + tol)
    assert b.stats["V_final"][0] == pytest.approx(r["V"][-1], rel=tol)
    assert r["V"][-1] <= rec["V_end_max"] * (1 + tol)


# -- the issue's airframe ------------------------------------------------------------------
@pytest.mark.slow
def test_the_issue_airframe_at_1ms_semi_implicit_fails_with_one_message(tmp_path):
    """The 0.5 kg airframe of issue 19 at 1 ms, semi-implicit, integral on: qpid design
    exits 1, writes nothing, and names the period, the law, the start, the time and what
    to try; simulate_sampled flying the same start turns over too."""
    from click.testing import CliRunner

    from toolbox.cli import main
    from toolbox.studies.sampled_check import controller
    from toolbox.sim.simulate import simulate_sampled

    spec = _spec(PAPER_TOML, ISSUE_AIRFRAME, sample_time=1e-3, law="semi_implicit",
                 sample_runs=0)
    spec_file = tmp_path / "small.toml"
    spec_file.write_text(spec_toml(spec.to_dict()))
    out = tmp_path / "small.json"
    res = CliRunner().invoke(main, ["design", "--spec", str(spec_file), "--out", str(out),
                                            "--json"])
    assert res.exit_code == 1, res.output
    assert not out.exists()
    msg = next(json.loads(line) for line in res.output.splitlines()
               if line.startswith("{"))["error"]
    for words in ("sample_time = 0.001 s", "law = 'semi_implicit'", "integral on", " from ",
                  "at t = ", "try a shorter [design] sample_time"):
        assert words in msg, msg
    # the failing start and its d, as the message gives them, flown by the other simulator
    start = json.loads(msg.split("sigma0 = ")[1].split(", d = ")[0])
    dist = json.loads(msg.split(", d = ")[1].split(")")[0])
    from toolbox.design.lmi.synthesis import synthesize
    from toolbox.design.builtin import PAPER_PID_V_FLOOR
    from toolbox.sim.hold import safe_sample_time

    res_syn = synthesize(spec)
    d = Design(name="small", K=res_syn.K, P=res_syn.P, q=spec.q, gamma=res_syn.gamma,
               input_scaling=spec.params.input_scaling(), spec=spec.to_dict(),
               certificate=res_syn.summary())
    d = Design(**{**d.__dict__, "sample_time": safe_sample_time(d, (PAPER_PID_V_FLOOR, 1.0))})
    with pytest.raises(RuntimeError, match="diverged"):
        simulate_sampled(controller(d, 1e-3, "semi_implicit"), start, 5.0, 1e-3,
                         d=dist)


@pytest.mark.slow
def test_a_period_the_runtime_refuses_fails_the_test_before_any_run():
    """paper-pid's explicit law is refused above its frozen-V bound (36 us): the record
    fails with the runtime's reason and the message points to the semi-implicit law."""
    from toolbox.studies.sampled_check import SampledLoopError, require_sampled, sampled_test

    d = load_design("paper-pid")
    rec = sampled_test(d, 1e-3, "explicit", 0)
    assert rec["passed"] is False and "the runtime refuses it" in rec["failure"]["what"]
    with pytest.raises(SampledLoopError, match=r"sample_time = 0.001 s with law = 'explicit'"
                                               r".*tested sample time 3.587e-05 s.*law = "
                                               r"'semi_implicit'"):
        require_sampled(rec, d)


def test_without_sample_time_no_test_is_flown():
    from toolbox.studies.sampled_check import with_sampled_test

    d = load_design("paper-pid")
    assert with_sampled_test(d) is d


@pytest.mark.slow
def test_a_campaign_at_the_tested_period_counts_the_tested_claims(tested):
    """qpid campaign flying the tested law at the tested period is covered for what a
    sampled run can judge (the state, thrust and rotor claims and the tested V level,
    Theorem 2's continuous-time decrease left out), its horizon reaches the tested one,
    and a run whose final V is above the level counts as a violation (so the count can
    fail); at another period the same design is not covered."""
    from toolbox.studies.campaign import CampaignConfig, evaluate, run_chunk

    d, _ = tested
    rec = d.sample_time["tested"]
    cfg = CampaignConfig.make(d, 4, dt=rec["h"], discretization=rec["law"])
    assert cfg.tested_record() is not None and cfg.covered(), cfg.uncovered_because()
    assert cfg.t_end >= rec["horizon"]
    R = run_chunk(cfg.to_dict(), 0)
    report = evaluate(cfg, R)
    kinds = {c["kind"] for c in report["claims"].values()}
    assert "sampled" in kinds and "decrease" not in kinds and "settling" not in kinds
    assert report["violations_covered"] == 0, report["claims"]
    bad = dict(R)
    bad["V_final"] = np.array(R["V_final"], copy=True)
    bad["V_final"][0] = 1.5 * rec["V_end_level"]
    assert evaluate(cfg, bad)["claims"]["sampled"]["violations_covered"] == 1
    other = CampaignConfig.make(d, 4, dt=rec["h"] / 2, discretization=rec["law"])
    assert other.tested_record() is None and not other.covered()
    default = CampaignConfig.make(d, 4)            # without dt and law: what it tested
    assert (default.dt, default.discretization) == (rec["h"], rec["law"]) and default.covered()


@pytest.mark.slow
def test_the_frozen_v_bound_backs_no_claim(paper_toml_design):
    """Why a campaign covers only a tested period: the design paper.toml makes (no
    sample_time), flown as the runtime accepts it at its frozen-V bound (explicit law,
    integral on, d at a corner, from sigma0 and the 24 extreme points of its certified
    set), turns over from some of those starts; so the bound is a screen, not a claim, and
    a campaign at any period without a passed sampled test is findings."""
    from toolbox.studies.campaign import CampaignConfig
    from toolbox.studies.sampled_check import sampled_test

    d = load_design(str(paper_toml_design[0]))
    rec = sampled_test(d, d.safe_dt, "explicit", 0)
    assert not rec["passed"] and rec["diverged"] >= 1, rec
    why = CampaignConfig.make(d, 4, dt=d.safe_dt).uncovered_because()
    assert len(why) == 1 and why[0].startswith("no sampled test") and "frozen-V" in why[0]


def test_the_integral_sweep_time_is_the_runtime_s_rate_over_the_pd_range():
    """integral_sweep_times against the runtime's own law: at points of {V = 1} (where
    y = zeta) the largest |zeta_I_dot_j| ImplicitPID.law returns is R_j of the same points,
    and the PD part's command K_j y reaches A_j exactly at y = P^-1 k_j / sqrt(k_j^T P^-1 k_j)
    and nowhere exceeds it."""
    from fmu_qpid.controller import ImplicitPID
    from toolbox.studies.sampled_check import integral_sweep_times

    d = load_design("paper-pid")
    ctrl = ImplicitPID(d, integral=True)
    P, K = np.asarray(d.P), np.asarray(d.K)
    rng = np.random.default_rng(7)
    u = rng.standard_normal((300, 12))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    Y = np.linalg.solve(np.linalg.cholesky(P).T, u.T).T
    Pi = np.linalg.inv(P)
    tops = [Pi @ K[j] / math.sqrt(K[j] @ Pi @ K[j]) for j in range(4)]
    Yall = np.vstack([Y, tops])
    out = [ctrl.law(y, [0.0] * 4) for y in Yall]
    assert all(abs(o.V - 1) < 1e-9 for o in out)
    ub = np.abs([o.ubar for o in out])
    rate = np.abs([o.zeta_I_dot for o in out])
    T = integral_sweep_times(d, Y=Yall)
    A = T * rate.max(axis=0)
    np.testing.assert_allclose(A, [ub[300 + j, j] for j in range(4)], rtol=1e-9)
    assert np.all(ub.max(axis=0) <= A * (1 + 1e-9))
