"""[design] noise: validation, the Lipschitz bounds of fmu_qpid.noise against sampled
slopes of the law, the design's noise record and its re-check on load."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from fmu_qpid import noise as N
from fmu_qpid.artifacts.certificate import check_certificate
from fmu_qpid.artifacts.design import Design
from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid.artifacts.validate import InputError
from fmu_qpid.controller import ImplicitPID
from fmu_qpid.homogeneous import ImplicitLyapunov
from fmu_qpid.params import DesignSpec

NOISE = (0.005, 0.005, 0.01, 0.01, 0.005, 0.005, 0.005, 0.005, 0.02, 0.02, 0.01, 0.02)


def _spec(noise):
    return DesignSpec.from_dict({"design": {"noise": noise}}, where="spec.toml")


def test_noise_key_takes_12_numbers_or_4_groups_and_round_trips():
    s = _spec(list(NOISE))
    assert s.noise == NOISE
    g = _spec([0.01, 0.02, 0.003, 0.04]).noise
    assert g[0] == g[1] == g[6] == 0.01 and g[2] == g[3] == g[10] == 0.02
    assert g[4] == g[5] == g[7] == 0.003 and g[8] == g[9] == g[11] == 0.04
    assert DesignSpec.from_dict(s.to_dict()).noise == s.noise
    assert "noise" not in DesignSpec().to_dict()["design"]      # default: no key, as today


@pytest.mark.parametrize("bad", [[0.1] * 5, [0.0] * 12, [-0.1, 0, 0, 0], "0.1", [True] * 4,
                                 [float("nan")] * 4, 0.1])
def test_noise_key_refuses_bad_values_naming_file_and_key(bad):
    with pytest.raises(InputError, match=r"spec\.toml.*design\.noise"):
        _spec(bad)


def _law_slopes(design, V_floor, n_zeta, rng, pairs=400, V_lo=None):
    """Sampled |Delta ubar| and |Delta rho| of the floored explicit law for pairs (zeta,
    zeta + Delta), V(zeta) in [V_lo, 1] (default V_floor), |Delta_i| <= n_zeta_i (at box
    vertices and inside)."""
    V_lo = V_floor if V_lo is None else V_lo
    ctrl = ImplicitPID(design, V_floor=V_floor)
    lyap = ImplicitLyapunov(design.P, design.weights)
    zI = (0.0, 0.0, 0.0, 0.0)
    du, dr = [], []
    C = np.linalg.cholesky(np.linalg.inv(design.P))
    while len(du) < pairs:
        u = rng.standard_normal(12)
        y = C @ (u / np.linalg.norm(u))                       # y^T P y = 1
        V = float(np.exp(rng.uniform(np.log(V_lo), 0.0)))
        z = y * V ** design.weights                           # V(z) = V
        delta = n_zeta * (np.sign(rng.standard_normal(12)) if len(du) % 2 else
                          rng.uniform(-1, 1, 12))
        assert lyap.solve(z)[0] >= V_floor * (1 - 1e-9)
        a, b = ctrl.law(z, zI), ctrl.law(z + delta, zI)
        du.append(np.linalg.norm(np.subtract(a.ubar, b.ubar)))
        dr.append(np.linalg.norm(np.subtract(a.zeta_I_dot, b.zeta_I_dot)))
    return np.array(du), np.array(dr)


@pytest.mark.slow
@pytest.mark.parametrize("scale, V_floor", [(1e-3, 0.5), (1e-2, 0.9), (1e-4, 0.2)])
def test_lipschitz_bounds_dominate_sampled_slopes_of_the_law(scale, V_floor):
    d = load_design("paper-pid")
    nz = N.zeta_noise(np.array(NOISE) * scale, d.P)
    b = N.noise_bounds(d.K, d.P, d.q, d.weights, d.input_scaling, nz, V_floor)
    du, _ = _law_slopes(d, V_floor, nz, np.random.default_rng(1))
    V1 = V_floor * np.exp(b["beta"])          # L_rho covers V in [V_1, 1]
    assert V1 <= 1
    _, dr = _law_slopes(d, V_floor, nz, np.random.default_rng(1), V_lo=V1)
    # every sampled difference must lie below the worst-case bound
    assert du.max() <= b["L_u"] and dr.max() <= b["L_rho"]
    assert du.max() > 0 and dr.max() > 0


def test_lipschitz_check_can_fail():
    """The same comparison breaks with a bound computed for a smaller noise."""
    d = load_design("paper-pid")
    nz = N.zeta_noise(np.array(NOISE) * 1e-2, d.P)
    du, _ = _law_slopes(d, 1.0, nz, np.random.default_rng(2), pairs=40)
    small = N.noise_bounds(d.K, d.P, d.q, d.weights, d.input_scaling, nz * 1e-3, 1.0)
    assert du.max() > small["L_u"]


def test_bounds_are_linear_in_the_noise_and_grow_as_the_floor_drops():
    d = load_design("paper-pid")
    nz = N.zeta_noise(np.array(NOISE) * 1e-3, d.P)
    args = (d.K, d.P, d.q, d.weights, d.input_scaling)
    b1, b2 = N.noise_bounds(*args, nz, 0.5), N.noise_bounds(*args, 2 * nz, 0.5)
    for k in ("L_u", "L_rho", "beta", "cost"):
        assert b2[k] == pytest.approx(2 * b1[k], rel=1e-12)
    assert N.noise_bounds(*args, nz, 0.25)["cost"] > b1["cost"]


def test_noise_level_is_the_largest_V_over_the_box():
    d = load_design("paper-pid")
    nz = N.zeta_noise(np.array(NOISE), d.P)
    V_noise = N.noise_level(d.P, d.weights, nz)
    lyap = ImplicitLyapunov(d.P, d.weights)
    inner = np.random.default_rng(3).uniform(-1, 1, (300, 12)) * nz
    assert lyap.batch(inner).max() <= V_noise * (1 + 1e-9)


def _noisy_paper_pid(noise, lower=0.05):
    """paper-pid with a noise bound in its spec, recorded as qpid design / certify --out do."""
    from toolbox.cli.design import _noise_floor
    from toolbox.sim.hold import safe_sample_time

    d = load_design("paper-pid")
    same, floor = _noise_floor(d, lower)
    assert same is d and floor == lower                   # no bound: the default floor
    spec = {**d.spec, "design": {**d.spec["design"], "noise": list(noise)}}
    d, V_floor = _noise_floor(replace(d, spec=spec, source=None), lower)
    rec = d.certificate["noise"]
    assert V_floor == rec["V_floor"]
    return replace(d, sample_time=safe_sample_time(d, (V_floor, 1.0))), rec


@pytest.mark.slow
def test_a_noise_bound_the_sound_bound_admits_sets_the_floor_and_is_rechecked():
    d, rec = _noisy_paper_pid(np.array(NOISE) * 1e-9, lower=0.0)
    assert rec["decrease"] == "sound" and rec["V_sound"] is not None
    assert d.V_floor == rec["V_floor"] == rec["V_sound"]
    assert rec["cost"] <= N.NOISE_RATE_FRACTION * d.gamma and rec["rate"] >= 0.5 * d.gamma
    assert check_certificate(d).problem is None
    again = Design.from_dict(d.to_dict())
    assert check_certificate(again).problem is None
    edited = d.to_dict()
    edited["certificate"]["noise"]["L_u"] *= 0.5
    assert "noise" in check_certificate(Design.from_dict(edited)).problem
    no_record = d.to_dict()
    del no_record["certificate"]["noise"]
    assert "no noise record" in check_certificate(Design.from_dict(no_record)).problem


@pytest.mark.slow
def test_compare_noise_is_beyond_the_sound_bound_and_the_floor_falls_back_to_the_rule(
        monkeypatch):
    d, rec = _noisy_paper_pid(NOISE)
    assert rec["decrease"] == "not claimed" and rec["V_sound"] is None and rec["rate"] < 0
    # rule 2: the design's own floor; V_claim from the noise box's level
    assert rec["rule"] == 2 and rec["V_floor"] == 0.05 == d.V_floor
    assert rec["V_claim"] == pytest.approx(min(1.0, N.V_CLAIM_FACTOR * rec["V_noise"]))
    assert check_certificate(d).problem is None
    with pytest.raises(InputError, match="no V floor"):
        N.choose_V_floor(d.K, d.P, d.q, d.weights, d.input_scaling,
                         N.zeta_noise(NOISE, d.P), d.gamma)
    # a record of rule 1 (no "rule" key: the floor raised to min(1, 2 V_noise)) still loads
    monkeypatch.setattr(N, "RULE", 1)
    old, rec1 = _noisy_paper_pid(np.array(NOISE) * 1e-2)
    assert "rule" not in rec1
    assert rec1["V_floor"] == pytest.approx(min(1.0, N.V_FLOOR_FACTOR_RULE1 * rec1["V_noise"]))
    assert rec1["V_floor"] > 0.05 and rec1["V_claim"] == pytest.approx(2 * rec1["V_floor"])
    assert check_certificate(Design.from_dict(old.to_dict())).problem is None
    # and a rule-1 record that claims to be rule 2 is refused (its floor is not rule 2's)
    edited = old.to_dict()
    edited["certificate"]["noise"]["rule"] = 2
    assert "V floor" in check_certificate(Design.from_dict(edited)).problem


def test_designs_without_a_noise_bound_are_unchanged():
    for name in ("paper-pid", "paper-sat"):
        d = load_design(name)
        assert "noise" not in d.certificate and d.design_spec().noise is None
        assert check_certificate(d).problem is None


@pytest.mark.slow
def test_the_noise_claims_come_from_the_record_and_verify_searches_them():
    from toolbox.design.claims import design_claims
    from toolbox.verify.check import _noise_checks

    d, rec = _noisy_paper_pid(np.array(NOISE) * 1e-2, lower=0.3)
    claims = {c.name: c for c in design_claims(d)}
    assert claims["noise:command"].bound == rec["L_u"]
    assert claims["noise:integral_rate"].bound == rec["L_rho"]
    # V_claim is a level of the sampled loop: not claimed without a noisy sampled test
    assert "noise:level" not in claims
    assert not any(c.kind.startswith("noise") for c in design_claims(load_design("paper-pid")))
    checks = _noise_checks(d, tuple(claims.values()),
                           lambda tag: np.random.default_rng([0, *tag.encode()]), 2)
    assert [c.name for c in checks] == ["noise:command", "noise:integral_rate"]
    assert all(c.held and c.claim and 0 < c.value <= c.bound for c in checks)
    # the search can break a claim: the same search against a bound 1000 times smaller
    small = replace(claims["noise:command"], bound=rec["L_u"] * 1e-3)
    broken = _noise_checks(d, (small,), lambda tag: np.random.default_rng([0, *tag.encode()]), 2)
    assert not broken[0].held


@pytest.mark.slow
def test_design_summary_rows_name_the_floor_and_the_claim():
    from toolbox.cli.design import _noise_rows

    d, rec = _noisy_paper_pid(NOISE)
    rows = dict(_noise_rows(d))
    assert "0.05 (noise box at V = 0.538)" in rows["noise: V floor"]
    assert "not claimed" in rows["noise: decrease"]
    assert "not claimed: no sampled test flew the noise" in rows["noise: V_claim"]
    assert _noise_rows(load_design("paper-pid")) == []
    flight = {"saturated_fraction": 0.25, "V_max_settled": 2.0, "diverged": False, "dt": 1e-3,
              "law": "semi_implicit"}
    text = dict(_noise_rows(d, flight))["noise: one flight"]
    assert "25.00%" in text and "ABOVE V_claim" in text


@pytest.mark.slow
def test_campaign_noise_box_needs_a_bound_and_keeps_earlier_digests():
    from toolbox.studies import campaign as camp

    plain = camp.CampaignConfig.make(load_design("paper-pid"), 2)
    assert "noise_box" not in plain.to_dict()
    with pytest.raises(ValueError, match="no \\[design\\] noise"):
        camp.CampaignConfig.make(load_design("paper-pid"), 2, noise_box=True)
    d, _ = _noisy_paper_pid(NOISE)
    with pytest.raises(ValueError, match="choose one noise"):
        camp.CampaignConfig.make(d, 2, noise_box=True, noise=0.01)


def test_uniform_noise_stays_in_its_box_and_is_reproducible_per_run():
    from toolbox.sim.batch import UniformNoise

    a = UniformNoise(NOISE, 3, [5, 6]).block(400)
    b = UniformNoise(NOISE, 3, [6]).block(400)
    assert np.all(np.abs(a) <= np.array(NOISE)[None, :, None])
    assert np.array_equal(a[:, :, 1], b[:, :, 0])
    assert np.abs(a).max(axis=(0, 2)) == pytest.approx(NOISE, rel=0.05)   # fills the box


def test_a_bias_is_a_constant_corner_of_the_box_reproducible_per_run():
    from toolbox.sim.batch import BiasNoise

    a = BiasNoise(NOISE, 3, [5, 6]).block(50)
    b = BiasNoise(NOISE, 3, [6]).block(7)
    assert a.shape == (50, 12, 2) and np.all(a == a[:1])               # constant in time
    assert np.array_equal(np.abs(a[0]), np.tile(np.array(NOISE)[:, None], (1, 2)))
    assert np.array_equal(a[0, :, 1], b[0, :, 0])                      # run 6's own corner
    assert not np.array_equal(a[0, :, 0], a[0, :, 1])
    half = np.full((1, 12), 0.5)
    assert np.array_equal(BiasNoise(NOISE, 0, [0], corners=half).block(2)[1, :, 0],
                          0.5 * np.array(NOISE))
    with pytest.raises(ValueError, match=r"corners of shape \(1, 12\); expected \(2, 12\)"):
        BiasNoise(NOISE, 0, [0, 1], corners=half)
    with pytest.raises(ValueError, match="values in \\[-1, 1\\]"):
        BiasNoise(NOISE, 0, [0], corners=3 * half)
    from toolbox.sim.batch import box_noise

    assert np.array_equal(box_noise("bias", NOISE, 3, [6]).block(7), b)
    with pytest.raises(ValueError, match="noise signal 'pink'; expected one of"):
        box_noise("pink", NOISE, 3, [6])


def test_a_position_bias_is_the_noise_free_loop_shifted():
    """Eq. (17) does not read x, y, z: a loop whose sensor reads the positions b too high
    is the noise-free loop started at sigma0 + b, shifted by -b, sample for sample (the
    noise reaches the controller only, and stays constant)."""
    from fmu_qpid.params import SECTION7_SIGMA0, STATE_NAMES
    from toolbox.sim.batch import BiasNoise, simulate_batch

    d = load_design("paper-pid")
    ctrl = ImplicitPID(d, integral=True, V_floor=d.V_floor, discretization="semi_implicit",
                       sample_time=1e-3)
    b = np.zeros(12)
    b[[STATE_NAMES.index(n) for n in ("x", "y", "z")]] = [0.004, -0.003, 0.002]
    s0, dist = 0.5 * np.asarray(SECTION7_SIGMA0, dtype=float), np.array([0.01, 0.01, 0.05, 0.01])
    biased = simulate_batch(ctrl, s0[None], 2.0, 1e-3, d=dist, record=True,
                            noise=BiasNoise(np.abs(b), 0, [0], corners=np.sign(b)[None]))
    shifted = simulate_batch(ctrl, (s0 + b)[None], 2.0, 1e-3, d=dist, record=True)
    a, c = biased.traj["sigma"][0], shifted.traj["sigma"][0]
    # (round-off of adding b at each of 2 000 samples: measured 9e-15 of a state of 9)
    assert np.max(np.abs(a + b - c)) <= 1e-10 * np.max(np.abs(c))
    assert np.max(np.abs(biased.traj["ubar"] - shifted.traj["ubar"])) <= 1e-10 * np.max(
        np.abs(shifted.traj["ubar"]))
    assert np.max(np.abs(a[-1] - a[0])) > 0.1 * np.max(np.abs(s0))     # (not a loop at rest)


@pytest.mark.slow
def test_a_noisy_campaign_stays_within_V_claim_and_a_higher_floor_saturates_less():
    """4 runs from Theorem 2's set, semi-implicit at 1 ms, noise uniform in compare's levels
    (as a bound): rule 1's floor (1) against the default 0.05 under the same noise. Without
    a noisy sampled test the design makes no noise:level claim, so none is counted."""
    from toolbox.studies import campaign as camp

    d, rec = _noisy_paper_pid(NOISE)
    reps = {}
    for Vf in (1.0, 0.05):
        cfg = camp.CampaignConfig.make(d, 4, noise_box=True, dt=1e-3, V_floor=Vf,
                                       discretization="semi_implicit")
        R = camp.run_chunk(cfg.to_dict(), 0)
        reps[Vf] = (camp.evaluate(cfg, R), R)
    for rep, R in reps.values():
        assert "noise:level" not in rep["claims"] and not rep["covered"]
        assert np.all(R["V_max_settled"] <= rec["V_claim"]) and rep["diverged"] == 0
    assert reps[1.0][0]["rotor_saturated"]["sample_fraction"] < \
        reps[0.05][0]["rotor_saturated"]["sample_fraction"]


def test_a_record_without_its_numbers_is_named_not_a_key_error():
    from toolbox.design.claims import design_claims

    d = load_design("paper-pid")
    bad = replace(d, certificate={**d.certificate, "noise": {"V_floor": 0.5}})
    with pytest.raises(ValueError, match=r"noise record has no number for \['L_u'"):
        design_claims(bad)


@pytest.mark.slow
def test_qpid_design_flies_a_noise_bound_once_and_reports_the_saturated_fraction():
    from toolbox.cli.design import _noise_flight

    d, rec = _noisy_paper_pid(np.array(NOISE) * 1e-2, lower=0.3)
    f = _noise_flight(d)
    assert f["law"] == "semi_implicit" and f["dt"] == 1e-3 and not f["diverged"]
    # from Section 7's sigma0 (Vbar(0) > 1): 10.9 %; the default floor 0.05 saturates 56 % of
    # the samples of 64 campaign runs at this noise (noise.md)
    assert 0 <= f["saturated_fraction"] < 0.5
    assert f["V_max_settled"] is not None and f["V_max_settled"] <= rec["V_claim"]


# -- the noisy sampled test: V_claim is the sampled loop's level, flown with the noise ------
@pytest.fixture(scope="module")
def noisy_tested(tmp_path_factory):
    """rotors.toml with the rigid body at a 2.5 ms semi-implicit hold with compare's noise
    levels as its bound (2 random starts besides the 26 fixed ones): its sampled test flies
    the starts on both models, without and with the noise."""
    from test_sampled_design import ROTORS_TOML, designed

    return designed(ROTORS_TOML, "rotors_noisy", tmp_path_factory.mktemp("noisy"),
                    sample_time=2.5e-3, law="semi_implicit", sample_runs=2, noise=list(NOISE),
                    rigid_body=True, rigid_body_level=1e-5)


@pytest.mark.slow
def test_a_noisy_spec_is_flown_with_its_noise_and_claims_the_level_it_kept(noisy_tested):
    from toolbox.design.claims import design_claims

    d, path = noisy_tested
    rec, noise = d.sampled_test, d.certificate["noise"]
    nz = rec["noise"]
    assert rec["passed"] and nz["passed"] and list(nz["flights"]) == ["paper", "rigid_body"]
    assert nz["bound"] == list(NOISE) and nz["V_claim"] == noise["V_claim"]
    for f in nz["flights"].values():
        assert 0 < f["V_max_settled_max"] <= noise["V_claim"] and f["diverged"] == 0
        assert 0 <= f["saturated_fraction"] <= 1 and f["command_ratio"] <= 1
        # physical sense: the noise keeps V up; without it V ends below the clean level
        assert rec["V_end_max"] <= rec["V_end_level"] == 0.05 < f["V_end_max"]
    # the rigid body's couplings are small at these angles: its noisy flight is Eq. (17)'s
    # to within a few per cent (the same starts, plants and noise streams)
    p, r = nz["flights"]["paper"], nz["flights"]["rigid_body"]
    assert r["V_max_settled_max"] == pytest.approx(p["V_max_settled_max"], rel=0.05)
    # the same starts again with a constant bias at a corner of the box, on both models
    bias = nz["bias"]
    assert bias["passed"] and list(bias["flights"]) == ["paper", "rigid_body"]
    assert "constant bias at a corner" in bias["signal"]
    for f in bias["flights"].values():
        assert 0 < f["V_max_settled_max"] <= noise["V_claim"] and f["diverged"] == 0
        assert f["command_ratio"] <= 1
        # a bias is a wrong set point: the loop settles there, V stays away from 0
        assert f["V_end_max"] > rec["V_end_level"]
    claims = {c.name: c for c in design_claims(d)}
    level = claims["noise:level"]
    assert level.bound == noise["V_claim"] and "tested, not derived" in level.description
    assert "uniform in [design] noise or constant at a corner of it" in level.description
    assert "h = 0.0025 s" in level.description and f"{rec['runs']} runs" in level.description
    assert claims["sampled"].bound == 0.05
    assert check_certificate(Design.from_dict(json.loads(path.read_text()))).problem is None


@pytest.mark.slow
@pytest.mark.parametrize("edit, words", [
    (lambda t: t["noise"]["flights"]["paper"].__setitem__("V_max_settled_max", 1.5),
     "V_max_settled_max <= V_claim"),
    (lambda t: t["noise"].__setitem__("V_claim", 2.0), "the certificate's"),
    (lambda t: t["noise"]["flights"].pop("rigid_body"), "flights \\['paper', 'rigid_body'\\]"),
    (lambda t: t["noise"].__setitem__("passed", False), "expected a passed record"),
    (lambda t: t["noise"]["flights"].__setitem__("paper", 3), "expected a passed flight"),
    (lambda t: t.__setitem__("V_end_level", 0.5), "V_end_level"),
    (lambda t: t["noise"]["bias"]["flights"]["paper"].__setitem__("V_max_settled_max", 1.5),
     "noise.bias.flights.paper"),
    (lambda t: t["noise"]["bias"]["flights"].pop("rigid_body"), "noise.bias = "),
    (lambda t: t["noise"]["bias"].__setitem__("passed", False), "noise.bias = "),
])
def test_a_noisy_record_edited_after_the_fact_is_refused(noisy_tested, edit, words):
    _, path = noisy_tested
    data = json.loads(path.read_text())
    edit(data["sample_time"]["tested"])
    with pytest.raises(InputError, match=words):
        Design.from_dict(data, where="edited.json")


@pytest.mark.slow
def test_a_noisy_record_from_before_the_bias_flights_loads_and_claims_uniform_noise(
        noisy_tested):
    from toolbox.design.claims import design_claims

    _, path = noisy_tested
    data = json.loads(path.read_text())
    del data["sample_time"]["tested"]["noise"]["bias"]
    old = Design.from_dict(data, where="older.json")
    level = {c.name: c for c in design_claims(old)}["noise:level"]
    assert "uniform in [design] noise, from" in level.description
    assert "constant" not in level.description


@pytest.mark.slow
def test_a_noise_box_campaign_at_the_tested_period_counts_the_level(noisy_tested):
    """Covered, judged on noise:level in place of the clean end level; a run above V_claim
    is a covered violation (the count can fail); at another period it is not covered."""
    from toolbox.studies.campaign import CampaignConfig, evaluate, run_chunk

    d, _ = noisy_tested
    rec = d.sampled_test
    cfg = CampaignConfig.make(d, 4, dt=rec["h"], discretization=rec["law"], noise_box=True)
    assert cfg.covered(), cfg.uncovered_because()
    R = run_chunk(cfg.to_dict(), 0)
    report = evaluate(cfg, R)
    assert "noise:level" in report["claims"] and "sampled" not in report["claims"]
    assert report["violations_covered"] == 0, report["claims"]
    bad = dict(R)
    bad["V_max_settled"] = np.array(R["V_max_settled"], copy=True)
    bad["V_max_settled"][1] = 1.01 * d.certificate["noise"]["V_claim"]
    assert evaluate(cfg, bad)["claims"]["noise:level"]["violations_covered"] == 1
    rb = CampaignConfig.make(d, 4, dt=rec["h"], discretization=rec["law"], noise_box=True,
                             plant="rigid_body")
    assert rb.covered(), rb.uncovered_because()       # (the test flew the noise there too)
    other = CampaignConfig.make(d, 4, dt=rec["h"] / 2, discretization=rec["law"],
                                noise_box=True)
    assert not other.covered() and any("noisy flight" in w for w in other.uncovered_because())
    # Gaussian noise (not the box the test flew) is not covered either
    assert not CampaignConfig.make(d, 4, dt=rec["h"], discretization=rec["law"],
                                   noise=0.005).covered()


@pytest.mark.slow
def test_a_bias_campaign_at_the_tested_period_counts_the_level_and_replays(noisy_tested,
                                                                          tmp_path):
    """--noise-bias: a constant corner of the box per run, covered where the test flew the
    bias, judged on noise:level; the stored runs replay; a record without bias flights
    (written before them) does not cover it; the default signal keeps earlier digests."""
    from toolbox.studies.campaign import CampaignConfig, replay, run_campaign

    d, _ = noisy_tested
    rec = d.sampled_test
    cfg = CampaignConfig.make(d, 4, dt=rec["h"], discretization=rec["law"], noise_box=True,
                              noise_signal="bias", t_end=rec["horizon"])
    assert cfg.covered(), cfg.uncovered_because()
    assert cfg.to_dict()["noise_signal"] == "bias"
    uniform = CampaignConfig.make(d, 4, dt=rec["h"], discretization=rec["law"], noise_box=True)
    assert "noise_signal" not in uniform.to_dict()
    report = run_campaign(cfg, tmp_path / "bias", workers=1)
    level = report["claims"]["noise:level"]
    assert report["violations_covered"] == 0 and report["diverged"] == 0, report["claims"]
    assert "constant bias" in level["what"] and report["noise_signal"] == "bias"
    assert -1 < level["max_margin"] < 0
    r = replay(tmp_path / "bias", 2)
    # (the same run alone: round-off of another batch width at most; the settling time, a
    # first crossing of a band the biased state may approach slowly, is left out)
    for key in ("V_max", "u1_eff_max", "u1_eff_min", "Vbar0"):
        assert r["replayed"][key] == pytest.approx(r["stored"][key], rel=1e-9), (key, r)
    older = {**rec, "noise": {k: v for k, v in rec["noise"].items() if k != "bias"}}
    old = replace(d, sample_time={**d.sample_time, "tested": older})
    cfg_old = CampaignConfig.make(old, 4, dt=rec["h"], discretization=rec["law"],
                                  noise_box=True, noise_signal="bias")
    assert not cfg_old.covered()
    assert any("a constant bias" in w for w in cfg_old.uncovered_because())
    with pytest.raises(ValueError, match="noise_signal = 'bias' without noise_box"):
        CampaignConfig.make(d, 4, noise_signal="bias")


@pytest.mark.slow
def test_verify_flies_the_noise_level_again_and_a_louder_noise_breaks_it(noisy_tested,
                                                                         monkeypatch):
    from toolbox.studies.sampled_check import reflight
    from toolbox.verify.check import verify

    d, _ = noisy_tested
    rep = verify(d, models=("paper",), sampled_flight=reflight)
    chk = rep.check("sampled:noise:paper")
    assert chk.claim and chk.held and chk.kind == "noise_level", chk.detail
    assert 0 < chk.value <= chk.bound == d.certificate["noise"]["V_claim"]
    assert chk.detail["seed"] != d.sampled_test["seed"]
    bias = rep.check("sampled:bias:paper")
    assert bias.claim and bias.held and bias.kind == "noise_level", bias.detail
    assert 0 < bias.value <= bias.bound and "constant bias" in bias.detail["noise"]
    assert rep.check("sampled:paper").held
    # the same flight with a noise 40 times louder than the record's (the flight's noise
    # class scaled: the record stays as the loader wants it) is judged and refused
    from toolbox.sim import batch

    class Louder(batch.UniformNoise):
        def __init__(self, bound, seed, run_ids):
            super().__init__(40 * np.asarray(bound), seed, run_ids)

    monkeypatch.setattr(batch, "UniformNoise", Louder)
    rep = verify(d, models=("paper",), sampled_flight=reflight)
    chk = rep.check("sampled:noise:paper")
    assert not chk.held and chk.detail["counterexamples"]
    assert any(w in chk.detail["counterexamples"][0]
               for w in ("above V_claim", "beyond its bound", "diverged")), chk.detail
    assert rep.check("sampled:paper").held          # (the flight without noise is unchanged)


@pytest.mark.slow
def test_a_noise_the_sampled_loop_cannot_keep_fails_the_design_naming_it():
    """40 times compare's levels (at 20 times one run of 28 ends at V = 1.01, too near
    V_claim = 1 to test on): the runs without noise pass, every one with it diverges;
    qpid design's error names the noise and says what to try."""
    from test_sampled_design import ROTORS_TOML, designed
    from toolbox.studies.sampled_check import SampledLoopError

    # (the first failure is named: here a bias run's, at 3.4 s)
    with pytest.raises(SampledLoopError, match=r"with (noise in|a constant bias at a corner "
                       r"of) \[design\] noise: .*a smaller \[design\] noise"):
        designed(ROTORS_TOML, "too_noisy", sample_time=2.5e-3, law="semi_implicit",
                 sample_runs=2, noise=[40 * v for v in NOISE])


@pytest.mark.slow
def test_one_batch_flies_the_runs_with_and_without_noise_as_two_would(noisy_tested):
    """fly_both shares one batch between the noise-free runs and the noisy ones (its cost is
    mostly per step): each half equals its own flight to round-off amplified over 2 s
    (measured 1e-15 relative), and the noisy half is not the clean one."""
    from toolbox.studies.sampled_check import fly, fly_both, starts

    d, _ = noisy_tested
    st = starts(d, 2, 0)
    both = fly_both(d, 5e-3, "semi_implicit", st, 2.0, "paper", 7)
    alone = [fly(d, 5e-3, "semi_implicit", st, 2.0, "paper"),
             fly(d, 5e-3, "semi_implicit", st, 2.0, "paper", noise_seed=7)]
    for a, b in zip(both, alone):
        assert a["V_end_max"] == pytest.approx(b["V_end_max"], rel=1e-8)
        assert a["max_abs"] == pytest.approx(b["max_abs"], rel=1e-8)
        assert a["diverged"] == b["diverged"] == 0
    # (the noise reached the second half: at 2 s V is still far above its noise level)
    assert both[1]["V_end_max"] != pytest.approx(both[0]["V_end_max"], rel=1e-4)
    assert "V_max_settled_max" in both[1] and "V_max_settled_max" not in both[0]
    # a third part with a constant bias: the first two as before, the bias as its own flight
    three = fly_both(d, 5e-3, "semi_implicit", st, 2.0, "paper", 7, bias=True)
    bias = fly_both(d, 5e-3, "semi_implicit", st, 2.0, "paper", 7, clean=False, bias=True)
    for a, b in zip(three, both + bias[1:]):
        assert a["V_end_max"] == pytest.approx(b["V_end_max"], rel=1e-8)
    assert three[2]["V_end_max"] != pytest.approx(three[1]["V_end_max"], rel=1e-4)
