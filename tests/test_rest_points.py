"""Rest points of the sampled semi-implicit loop away from the origin (toolbox.sim.rest).

The design here is paper.toml's setting with the yaw integral slowed (q = 0.25, 0.25, 0.25,
25). Its 1 ms semi-implicit loop has a rest point inside Theorem 2's set at V ~ 0.10, where
every flight of its sampled test ended. The rest point is computed from det N(s) alone;
the checks fly the runtime's own law (:func:`toolbox.sim.simulate.simulate_sampled`) from
it and from the spec's sigma0.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from test_sampled_design import PAPER_TOML, _spec

H = 1e-3


@pytest.fixture(scope="module")
def slow_yaw():
    """paper.toml's design with q_psi = 25 (no sampled test in its spec)."""
    from toolbox.cli.design import _synthesised_design
    from toolbox.design.lmi.synthesis import synthesize

    spec = _spec(PAPER_TOML, q=[0.25, 0.25, 0.25, 25.0])
    return _synthesised_design(spec, synthesize(spec), "slow_yaw")


def _sampled(design, sigma0, t_end, d):
    from fmu_qpid.controller import ImplicitPID
    from toolbox.sim.simulate import simulate_sampled

    ctrl = ImplicitPID(design, integral=True, V_floor=design.V_floor,
                       discretization="semi_implicit", sample_time=H)
    return simulate_sampled(ctrl, sigma0, t_end, H, d=np.asarray(d, dtype=float))


def test_the_runtime_stays_at_a_rest_point_it_finds(slow_yaw):
    from toolbox.sim.rest import rest_points

    found = rest_points(slow_yaw, H)
    assert found, "paper.toml with q_psi = 25 has rest points at 1 ms"
    for r in found:
        assert r.residual < 1e-10                    # B^T P x = 0, relative to B^T P
        moving = [i for i in range(12) if i not in (0, 1, 6, 7)]
        assert np.all(r.sigma[moving] == 0.0) and np.any(r.sigma[[0, 1, 6, 7]] != 0.0)
        # zeta_I(0) = 0 and d = zeta_I + d at rest: the loop stays there
        res = _sampled(slow_yaw, r.sigma, 300 * H, r.balance)
        V = res["V"]
        # (measured drift ~1e-14 over 3 000 samples: the V solve's round-off; 1e-9 leaves room)
        assert np.max(np.abs(V - r.V)) <= 1e-9 * r.V, (r.V, V.min(), V.max())
        zI = np.array([res[f"zeta_I_{n}"][-1] for n in ("tau_phi", "tau_theta", "a_z",
                                                         "tau_psi")])
        assert np.allclose(zI, 0.0, atol=1e-9 * np.max(np.abs(r.balance)))


@pytest.mark.slow
def test_the_rest_point_is_where_the_sampled_flights_end(slow_yaw):
    """From the spec's sigma0 with d at its bound the 1 ms loop does not settle: it comes
    to rest at the rest point inside the set, with zeta_I + d = its balance."""
    from toolbox.sim.rest import rest_points

    inside = [r for r in rest_points(slow_yaw, H) if r.Vbar <= 1.0 and r.V > 0.05]
    spec = slow_yaw.design_spec()
    d = np.array(spec.disturbance)
    res = _sampled(slow_yaw, spec.sigma0, 40.0, d)       # ~4 / gamma
    near = [r for r in inside if abs(res["V"][-1] - r.V) <= 1e-3 * r.V]
    assert len(near) == 1, (res["V"][-1], [r.V for r in inside])
    r = near[0]
    zI = np.array([res[f"zeta_I_{n}"][-1] for n in ("tau_phi", "tau_theta", "a_z", "tau_psi")])
    assert np.allclose(zI + d, r.balance, rtol=1e-3, atol=1e-6)


def test_rest_points_scale_with_the_period(slow_yaw):
    """N(s) depends on h and V only through s = h/V: halving h halves every V at rest (as
    long as it stays above the law's floors), and the continuous limit has none."""
    from toolbox.sim.rest import rest_points

    a, b = rest_points(slow_yaw, H), rest_points(slow_yaw, H / 2)
    kept = [r for r in a if r.V / 2 > max(slow_yaw.V_floor, H / 2 / slow_yaw.semi_implicit_c)]
    assert kept and len(b) == len(kept)
    for ra, rb in zip(kept, b):
        assert math.isclose(rb.V, ra.V / 2, rel_tol=1e-8)
    assert rest_points(slow_yaw, 1e-7) == []


@pytest.mark.slow
def test_the_failed_test_names_the_rest_point(slow_yaw):
    """Its flights fail (they end at the rest point), and the message adds the rest point
    and the period below which it lies under the end level."""
    from toolbox.studies.sampled_check import SampledLoopError, require_sampled, sampled_test

    rec = sampled_test(slow_yaw, H, "semi_implicit", 0)
    assert rec["passed"] is False and rec["failure"]["runs_failed"] == rec["runs"]
    assert "the rest point at V = 0.1013" in rec["failure"]["rest_point"]
    with pytest.raises(SampledLoopError, match=r"V = 0\.1 at the end.*and the loop has the "
                       r"rest point at V = 0\.1013.*for h < 0\.000493 s"):
        require_sampled(rec, slow_yaw)


def test_the_explicit_law_has_no_such_rest_point(slow_yaw):
    """The explicit law's integral takes y itself: N(0) = B^T P E_pos is nonsingular, so it
    rests only at the origin (the sampled test does not look for rest points there)."""
    from fmu_qpid.params import STATE_NAMES

    P = np.asarray(slow_yaw.P)
    BtP = np.asarray(slow_yaw.input_scaling)[:, None] * P[8:12]
    pos = [STATE_NAMES.index(n) for n in ("x", "y", "z", "psi")]
    s = np.linalg.svd(BtP[:, pos], compute_uv=False)
    assert s[-1] > 1e-8 * s[0]


@pytest.mark.slow
def test_verify_counts_a_rest_point_in_the_set_against_a_passed_record(slow_yaw):
    """A record that says the 1 ms test passed (edited in memory, as a file written before
    the test looked for rest points could say): qpid verify's rest-point check is a
    counterexample, exact and without a flight, naming V at rest and the balance."""
    from dataclasses import replace

    from toolbox.studies.sampled_check import reflight
    from toolbox.verify.check import verify

    from fmu_qpid.artifacts.design import gains_fingerprint

    spec = slow_yaw.design_spec().to_dict()
    spec["design"] = {**spec["design"], "sample_time": H, "law": "semi_implicit"}
    asked = replace(slow_yaw, spec=spec)
    rec = {"h": H, "law": "semi_implicit", "runs": 26, "horizon": math.ceil(2.0 / slow_yaw.gamma / H) * H,
           "seed": 0, "integral": True, "model": "paper", "passed": True, "V_end_level": 0.05,
           "fingerprint": gains_fingerprint(asked), "max_abs": {}, "V_end_max": 0.04}
    forged = replace(asked, sample_time={**asked.sample_time, "tested": rec})
    rep = verify(forged, models=("paper",), starts=1, sampled_flight=reflight)
    chk = rep.check("sampled:rest_points")
    assert chk.claim and not chk.held and "sampled:rest_points" in [c.name for c in rep.failed()]
    assert chk.value == pytest.approx(0.1013, rel=1e-3) and chk.bound == 0.05
    assert "the loop rests at V = 0.1013" in chk.detail["counterexamples"][-1], chk.detail
    assert not rep.ok


@pytest.fixture(scope="module")
def rotors():
    """rotors.toml's design (no sampled test in its spec)."""
    from test_sampled_design import ROTORS_TOML
    from toolbox.cli.design import _synthesised_design
    from toolbox.design.lmi.synthesis import synthesize

    spec = _spec(ROTORS_TOML)
    return _synthesised_design(spec, synthesize(spec), "rotors")


@pytest.mark.slow
def test_an_attracting_rest_point_outside_the_set_is_where_the_loop_ends(rotors):
    """rotors.toml at 5 ms: its one rest point (V* 0.074) lies outside Theorem 2's set (Vbar
    3.3) but attracts (spectral radius of the one-period map just below 1). A flight from the
    spec's sigma0 is below the test's level 0.05 at 2/gamma, and climbs back towards the
    rest point afterwards; so the sampled test refuses 5 ms although its flights pass."""
    from toolbox.sim.rest import rest_points, trapping
    from toolbox.studies.sampled_check import REST_START, sampled_test

    h = 5e-3
    (r,) = rest_points(rotors, h)
    assert r.Vbar > 1 and r.attracting and 0.999 < r.rho < 1 and trapping([r], 0.05) == [r]
    from fmu_qpid.controller import ImplicitPID
    from toolbox.sim.simulate import simulate_sampled

    spec = rotors.design_spec()
    ctrl = ImplicitPID(rotors, integral=True, V_floor=rotors.V_floor,
                       discretization="semi_implicit", sample_time=h)
    T = math.ceil(2.0 / rotors.gamma / h) * h
    res = simulate_sampled(ctrl, spec.sigma0, 250.0, h, d=np.array(spec.disturbance))
    V = res["V"]
    k = int(round(T / h))
    # (measured: 0.044 at 2/gamma, 0.0712 at 250 s)
    assert V[k] < 0.05 < V[-1] < r.V
    assert np.all(np.diff(V[k::1000]) > 0)          # rising towards the rest point
    rec = sampled_test(rotors, h, "semi_implicit", 0)
    assert rec["passed"] is False and rec["V_end_max"] <= rec["V_end_level"]
    assert rec["failure"]["start"].startswith(REST_START)
    assert "it attracts" in rec["failure"]["what"]
    # at half the period the rest point lies below the V floor: no rest point, the test passes
    assert rest_points(rotors, h / 2) == []
