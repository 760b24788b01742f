"""Issue 19 item 4: the rigid body as a Corollary-1 perturbation of Eq. (17).

F against the difference of the two right-hand sides; the computed kappa_hat against
sampled and optimised maxima of the term it bounds; a design that asks for the rigid
body synthesises, re-certifies on load, passes verify's rigid-body claim and flies on
the rigid body; a design that does not ask keeps the rigid body as a finding.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from fmu_qpid.artifacts.certificate import CertificateError, check_certificate, check_design
from fmu_qpid.artifacts.design import Design
from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid.artifacts.validate import InputError
from fmu_qpid.coordinates import WEIGHTS, sigma_to_zeta, zeta_to_sigma
from fmu_qpid.dynamics import rhs_paper, rhs_rigid_body
from fmu_qpid.homogeneous import solve_V
from fmu_qpid.params import TORQUE_INDICES, DesignSpec, QuadrotorParams
from fmu_qpid.rigid import RATE_INDICES, design_kappa, kappa_bound, perturbation

ROOT = Path(__file__).resolve().parents[1]
RIGID_TOML = ROOT / "examples" / "specs" / "rigid_body.toml"
EPS = np.finfo(float).eps


def _spec_dict(**design):
    import tomllib
    data = tomllib.loads(RIGID_TOML.read_text())
    data["design"].update(design)
    return data


# -- the perturbation ---------------------------------------------------------------------
def test_F_is_the_difference_of_the_two_right_hand_sides():
    """F(zeta, tau) = rhs_rigid_body - rhs_paper at random states, inputs and disturbances,
    to the round-off of the larger of the two rhs (about 40 operations)."""
    p = QuadrotorParams()
    rng = np.random.default_rng(19)
    for _ in range(200):
        s = rng.uniform(-1, 1, 12) * np.array([5, 5, 3, 3, 1.2, 1.2, 5, 3, 4, 4, 3, 4])
        u = np.array([p.mass * p.g * rng.uniform(0.5, 1.5), *rng.uniform(-0.5, 0.5, 3)])
        d = rng.uniform(-0.2, 0.2, 4)
        diff = rhs_rigid_body(0, s, u, p, d) - rhs_paper(0, s, u, p, d)
        tau = u[1:] + d[[0, 1, 3]]
        F = perturbation(sigma_to_zeta(s), tau, p)
        scale = np.abs(rhs_rigid_body(0, s, u, p, d)).max() + np.abs(rhs_paper(0, s, u, p, d)).max()
        assert np.abs(F - diff).max() <= 64 * EPS * scale
        others = [i for i in range(12) if i not in RATE_INDICES]
        assert np.all(diff[others] == 0)           # the translational parts coincide


def test_F_vanishes_where_the_models_agree():
    """phi = theta = 0 and zero rates: J = I and C = 0, so F = 0 for any torque."""
    p = QuadrotorParams()
    z = np.zeros(12); z[7] = 0.7
    assert np.all(perturbation(z, np.array([0.3, -0.2, 0.1]), p) == 0)


# -- the bound ----------------------------------------------------------------------------
def _samples(design, rng, n):
    """States of {Vbar <= 1}: y on {y^T P y = 1}, V in (0, 1], zeta_I + d in the ball."""
    P = design.P
    L = np.linalg.cholesky(P)
    U = rng.normal(size=(n, 12))
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    # push some samples to the ellipsoid's extremes along the axes F depends on
    Y = np.linalg.solve(L.T, U.T).T
    V = np.where(rng.uniform(size=n) < 0.5, 1.0, rng.uniform(1e-3, 1.0, n))
    W = rng.normal(size=(n, 4))
    W *= (rng.uniform(size=(n, 1)) * np.sqrt((1 - V[:, None]) / design.q)
          / np.linalg.norm(W, axis=1, keepdims=True))
    return Y, V, W


def _term(design, y, V, w):
    """The rigid body's term in dV/dt, 2 V y^T P D_r(V^-1) F / y^T (PH + HP) y (Eq. 43)."""
    P, K, r = design.P, design.K, WEIGHTS
    zeta = y * V ** r
    tau = (K @ y + w)[list(TORQUE_INDICES)]
    F = perturbation(zeta, tau, design.design_spec().params)
    H = np.diag(r)
    return 2 * V * (y @ P @ (F / V ** r)) / (y @ (P @ H + H @ P) @ y), F


def _bound_against_search(d, n: int, n_best: int, seed: int = 4):
    """(kappa_hat, sampled max, optimised max) of term / V^2 over {Vbar <= 1}; asserts
    |F_i| <= V^2 F_hat_i at every sample."""
    from scipy.optimize import minimize

    kb = design_kappa(d.design_spec(), d.K, d.P, d.q)
    assert math.isfinite(kb.kappa) and kb.kappa > 0
    Y, V, W = _samples(d, np.random.default_rng(seed), n)
    vals = []
    for y, v, w in zip(Y, V, W):
        t, F = _term(d, y, v, w)
        vals.append(t / v ** 2)
        assert np.all(np.abs(F[list(RATE_INDICES)]) <= v ** 2 * kb.F_bound * (1 + 1e-12))
    vals = np.array(vals)
    L = np.linalg.cholesky(d.P)

    def neg(x):        # x = (u (12), s, w (4)): y = L^-T u/|u|, V = sigmoid(s)
        u = x[:12] / np.linalg.norm(x[:12])
        y = np.linalg.solve(L.T, u)
        v = min(max(1 / (1 + math.exp(-min(max(x[12], -30.0), 30.0))), 1e-6), 1.0)
        w = x[13:]
        room = math.sqrt((1 - v) / d.q)
        if np.linalg.norm(w) > room:
            w = w * room / np.linalg.norm(w)
        return -_term(d, y, v, w)[0] / v ** 2

    best = vals.max()
    for i in np.argsort(vals)[-n_best:]:
        v = min(V[i], 1 - 1e-9)
        x0 = np.concatenate([L.T @ Y[i], [math.log(v / (1 - v))], W[i]])
        res = minimize(neg, x0, method="Nelder-Mead", options={"maxiter": 800})
        best = max(best, -res.fun)
    return kb.kappa, vals.max(), best


@pytest.mark.slow
def test_kappa_hat_bounds_the_sampled_and_optimised_term():
    """paper-pid: term <= kappa_hat V^2 and |F_i| <= V^2 F_hat_i at 2000 sampled states of
    {Vbar <= 1} and at the local maxima of term / V^2 from the 8 best (Nelder-Mead)."""
    k, sampled, best = _bound_against_search(load_design("paper-pid"), 2000, 8)
    assert sampled <= best <= k
    print(f"paper-pid: kappa_hat {k:.4g}, sampled {sampled:.4g}, optimised {best:.4g}")


def test_kappa_hat_infinite_when_the_set_reaches_the_euler_singularity():
    """A P whose set reaches |theta| >= pi/2 has no finite bound (J is singular there)."""
    P = np.eye(12) * 0.1            # |theta| <= sqrt(10) > pi/2
    kb = kappa_bound(P, np.zeros((4, 12)), 1.0, QuadrotorParams())
    assert kb.kappa == math.inf


# -- the spec -----------------------------------------------------------------------------
def test_spec_keys_are_strict_and_default_off():
    """rigid_body must be a Boolean, rigid_body_level in (0, 1] and only with rigid_body;
    a spec without them writes neither key (earlier design files are unchanged)."""
    with pytest.raises(InputError, match="rigid_body"):
        DesignSpec.from_dict(_spec_dict(rigid_body="yes"), where="s.toml")
    for bad in (0.0, 1.5, -0.1):
        with pytest.raises(InputError, match=r"rigid_body_level.*\(0, 1\]"):
            DesignSpec.from_dict(_spec_dict(rigid_body_level=bad), where="s.toml")
    with pytest.raises(InputError, match="rigid_body_level.*unless design.rigid_body"):
        DesignSpec.from_dict(_spec_dict(rigid_body=False), where="s.toml")
    spec = DesignSpec.from_dict(_spec_dict())
    assert spec.rigid_body and spec.rigid_body_level == 0.01
    assert DesignSpec.from_dict(spec.to_dict()) == spec
    plain = DesignSpec()
    assert not plain.rigid_body and "rigid_body" not in plain.to_dict()["design"]


# -- a design that asks for it ------------------------------------------------------------
@pytest.fixture(scope="module")
def rigid_design(shared_build):
    """(path, summary) of ``qpid design --spec examples/specs/rigid_body.toml``: 20-60 s."""
    from click.testing import CliRunner

    from toolbox.cli import main

    def build(out: Path) -> None:
        r = CliRunner().invoke(main, ["design", "--spec", str(RIGID_TOML), "--json",
                                      "--out", str(out)])
        assert r.exit_code == 0, r.output
        out.with_suffix(".summary").write_text(r.stdout)
    path = shared_build("rigid-body.json", build)
    return path, json.loads(path.with_suffix(".summary").read_text())


@pytest.mark.slow
def test_rigid_design_synthesises_and_recertifies(rigid_design):
    """The design keeps kappa_rb >= kappa_hat L^2 of its own K, P (block rigid_body:kappa),
    re-checked on load; a certificate that reserves less is refused by that block."""
    path, summary = rigid_design
    d = load_design(path)
    cert = d.certificate
    k_rb = cert["rigid_body_kappa"]
    assert cert["kappa"] >= k_rb > 0 and d.gamma > 0
    rooms = check_design(d)
    assert rooms["rigid_body:kappa"].held
    need = design_kappa(d.design_spec(), d.K, d.P, d.q).kappa * 0.01 ** 2
    assert rooms["rigid_body:kappa"].value == pytest.approx(need, rel=1e-12)
    assert need <= k_rb
    assert check_certificate(d).certified
    k, sampled, best = _bound_against_search(d, 2000, 8)
    assert sampled <= best <= k
    print(f"rigid_body.toml: kappa_hat {k:.4g}, sampled {sampled:.4g}, optimised {best:.4g}")
    print(f"rigid_body.toml: gamma {d.gamma:.4g}, kappa_rb {k_rb:.4g}, kappa_hat "
          f"{need / 0.01 ** 2:.4g}, rounds {len(cert['rigid_body_rounds'])}, "
          f"{summary.get('wall_time_s')} s")
    low = dataclasses.replace(d, certificate={**cert, "rigid_body_kappa": 0.5 * need,
                                              "kappa": cert["kappa"]})
    c = check_certificate(low)
    assert not c.certified and "rigid_body:kappa" in c.problem
    # a certificate without the reservation is refused with a message naming it
    bare = dict(cert); bare.pop("rigid_body_kappa")
    with pytest.raises(CertificateError, match="rigid_body_kappa"):
        check_design(dataclasses.replace(d, certificate=bare))


@pytest.mark.slow
def test_rigid_design_verify_passes_the_rigid_body_claim(rigid_design):
    """verify: the rigid body's decrease is a claim (judged), and it holds on {Vbar <= L}."""
    from toolbox.verify.check import verify

    d = load_design(rigid_design[0])
    rep = verify(d, starts=2, models=("rigid_body",))
    for name in ("decrease:rigid_body", "decrease_integral:rigid_body"):
        c = rep.check(name)
        assert c.claim and c.held and c.value is not None and c.value <= c.tol
        assert c.block == "a1..a8+rigid_body:kappa"
    assert "rigid_body" in [cl.name for cl in rep.claims]
    assert rep.ok, [c.name for c in rep.failed()]


def _fly(d, sigma0, t_end, model="rigid_body"):
    from fmu_qpid.controller import ImplicitPID
    from toolbox.sim.simulate import simulate_continuous
    ctrl = ImplicitPID(d, V_floor=0.05)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = simulate_continuous(ctrl, sigma0, t_end, d=d.design_spec().disturbance,
                                  model=model, output_dt=0.01)
    return res.t, res.states()


@pytest.mark.slow
def test_rigid_design_flies_on_the_rigid_body_within_its_box(rigid_design):
    """On rhs_rigid_body from sigma_0 and from 3 states of the certified set with
    zeta_I = 0: |phi|, |theta| <= 0.1, |phi_dot|, |theta_dot| <= 0.5, |psi_dot| <= 0.9
    (the spec's box, 1e-6 relative slack for the integrator) and V falls (tested, 4 runs;
    the claim itself is for {Vbar <= 0.01})."""
    d = load_design(rigid_design[0])
    spec = d.design_spec()
    box = {4: 0.1, 5: 0.1, 8: 0.5, 9: 0.5, 11: 0.9}
    rng = np.random.default_rng(7)
    L = np.linalg.cholesky(d.P)
    starts = [np.array(spec.sigma0)]
    for _ in range(3):
        u = rng.normal(size=12); u /= np.linalg.norm(u)
        starts.append(zeta_to_sigma(0.5 * np.linalg.solve(L.T, u)))     # V < 1
    for s0 in starts:
        t, X = _fly(d, s0, 20.0)
        assert np.all(np.isfinite(X))
        for j, eps in box.items():
            assert np.abs(X[:, j]).max() <= eps * (1 + 1e-6), (j, np.abs(X[:, j]).max())
        V0 = solve_V(sigma_to_zeta(s0), d.P)
        assert solve_V(sigma_to_zeta(X[-1]), d.P) < 0.5 * V0


@pytest.mark.slow
def test_paper_toml_design_keeps_the_rigid_body_as_a_finding(paper_toml_design):
    """A design without rigid_body claims nothing on the rigid body: its searches are
    findings, and the paper.toml design's is violated (worst dV/dt + gamma > 0)."""
    from toolbox.verify.check import verify

    d = load_design(paper_toml_design[0])
    assert not d.design_spec().rigid_body
    rep = verify(d, starts=2, models=("rigid_body",))
    c = rep.check("decrease:rigid_body")
    assert not c.claim and c.value > 0
    assert "rigid_body" not in [cl.name for cl in rep.claims]


# -- campaigns ----------------------------------------------------------------------------
def test_sampling_a_level_set_scales_vbar():
    """sample_initial_set(level=L) maps each draw of {Vbar <= 1} to {Vbar <= L} (V is
    homogeneous of degree 1 and q ||d||^2 scales with d^2): Vbar(0) is L times the
    draw's, to solve_V's relative accuracy."""
    from toolbox.sim.initial_sets import sample_initial_set

    d = load_design("paper-pid")
    full = sample_initial_set(d, 32, 3)
    part = sample_initial_set(d, 32, 3, level=0.01)
    assert np.allclose(part.Vbar0, 0.01 * full.Vbar0, rtol=1e-9, atol=0)
    assert np.all(part.Vbar0 <= 0.01 * (1 + 1e-9))
    with pytest.raises(ValueError, match="level"):
        sample_initial_set(d, 4, 3, level=0.0)


@pytest.mark.slow
def test_campaign_covers_the_rigid_body_only_for_a_design_that_claims_it(rigid_design):
    """plant rigid_body: paper-pid makes no claim there; the rigid-body design's runs are
    drawn from {Vbar <= L}, its claim's set, but a campaign flies the sampled loop and no
    sampled test covers the rigid body, so they are findings (docs/campaigns.md), and the V
    floor is named when it lies above L."""
    from toolbox.studies.campaign import CampaignConfig

    pid = CampaignConfig.make(load_design("paper-pid"), 4, plant="rigid_body")
    assert pid.claim_level() is None
    assert any("plant 'rigid_body'" in w for w in pid.uncovered_because())
    d = load_design(rigid_design[0])
    low = CampaignConfig.make(d, 4, plant="rigid_body", V_floor=0.005)
    assert low.claim_level() == 0.01
    assert [w[:15] for w in low.uncovered_because()] == ["no sampled test"]
    high = CampaignConfig.make(d, 4, plant="rigid_body", V_floor=0.05)
    assert any("V floor" in w for w in high.uncovered_because())


# -- refusals -----------------------------------------------------------------------------
@pytest.mark.slow
def test_synthesis_over_the_whole_set_fails_naming_the_rigid_body():
    """rigid_body.toml with L = 1: kappa_hat of the first P is 3e3 times its gamma, and the
    next round has no design; the error names the rigid body and the kappa_rb reached."""
    from toolbox.design.lmi.data import InfeasibleError
    from toolbox.design.lmi.synthesis import synthesize

    spec = DesignSpec.from_dict(_spec_dict(rigid_body_level=1.0))
    with pytest.raises(InfeasibleError, match=r"rigid body .*kappa_rb reached \d"):
        synthesize(spec)


def test_certify_refuses_the_rigid_body():
    """Certifying a fixed K with the rigid body is not implemented: one clear refusal."""
    from toolbox.design.lmi.certification import certify

    spec = DesignSpec.from_dict(_spec_dict())
    with pytest.raises(InputError, match="rigid_body"):
        certify(load_design("paper-pid").K, 0.01, spec)


@pytest.mark.slow
def test_verify_searches_a_rigid_body_level_below_its_default_V_min(rigid_design):
    """A rigid-body level L below verify's V_MIN (1e-4; robust.toml asks for 1e-5) is
    searched on [L/100, L]: verify ran into an empty interval there and stopped with exit 2.
    The same design with L = 1e-5 (a smaller L only eases kappa_rb >= kappa_hat L^2)."""
    from toolbox.verify.check import V_MIN, verify

    data = json.loads(Path(rigid_design[0]).read_text())
    data["spec"]["design"]["rigid_body_level"] = 1e-5
    assert 1e-5 < V_MIN
    rep = verify(Design.from_dict(data), starts=2, models=("rigid_body",))
    rb = [c for c in rep.checks if c.name.endswith(":rigid_body")]
    assert [c.name for c in rb] == ["decrease:rigid_body", "decrease_integral:rigid_body"]
    assert all(c.claim and c.held for c in rb), rb
    assert all(c.detail["V_min"] == pytest.approx(1e-7, rel=1e-12) for c in rb)


@pytest.mark.slow
def test_a_sampled_test_of_a_rigid_body_spec_flies_the_rigid_body_too(tmp_path, qpid):
    """rotors.toml asking for the rigid body (on {Vbar <= 1e-5}) and a 2.5 ms semi-implicit
    sampled test: the test flies its starts on Eq. (17) and on the rigid body, the design
    keeps both and says so; a campaign on the rigid body at the tested period is then
    covered (drawn from the whole set, judged on the sampled claims) with no violation,
    and the same design edited to say the rigid-body flight failed is refused."""
    from toolbox.studies.campaign import CampaignConfig, evaluate, run_chunk

    text = (ROOT / "examples" / "specs" / "rotors.toml").read_text().replace(
        "rotors = true", 'rotors = true\nrigid_body = true\nrigid_body_level = 1e-5\n'
        'sample_time = 2.5e-3\nlaw = "semi_implicit"\nsample_runs = 0')
    (tmp_path / "rb.toml").write_text(text)
    code, out = qpid("design", "--spec", tmp_path / "rb.toml", "--out", tmp_path / "rb.json")
    assert code == 0, out
    d = load_design(str(tmp_path / "rb.json"))
    rec = d.sample_time["tested"]
    assert rec["passed"] and rec["rigid_body"]["passed"] and rec["runs"] == 26
    assert rec["rigid_body"]["V_end_max"] <= rec["V_end_level"]
    assert "on Eq. (17) and the rigid body" in d.sample_time_label()
    cfg = CampaignConfig.make(d, 8, plant="rigid_body")
    assert (cfg.dt, cfg.discretization) == (2.5e-3, "semi_implicit")
    assert cfg.covered() and cfg.claim_level() == 1.0, cfg.uncovered_because()
    rep = evaluate(cfg, run_chunk(cfg.to_dict(), 0))
    assert rep["covered_runs"] == 8 and rep["violations_covered"] == 0, rep["claims"]
    assert "sampled" in rep["claims"] and "rigid_body" not in rep["claims"]
    assert not CampaignConfig.make(d, 8, plant="rigid_body", dt=1.25e-3,
                                   discretization="semi_implicit").covered()
    data = json.loads((tmp_path / "rb.json").read_text())
    data["sample_time"]["tested"]["rigid_body"]["passed"] = False
    with pytest.raises(InputError, match="rigid_body"):
        Design.from_dict(data, where="edited.json")
