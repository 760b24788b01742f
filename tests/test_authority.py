"""Rotor and torque authority as blocks (e) (issue 19, item 1).

The references are independent of the blocks' formula: the rotor map is checked against
the forward mixer ``u = M omega^2`` (:func:`fmu_qpid.dynamics.inputs_from_rotor_speeds`),
and a synthesised design's claim against the runtime's own mixer
(:func:`fmu_qpid.dynamics.rotor_speeds`, which flags a clipped speed) at states of the
certified set, drawn at random and pushed to the worst direction of each rotor.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from fmu_qpid.artifacts.certificate import CertificateError, input_blocks, rotor_rows
from fmu_qpid.artifacts.validate import InputError
from fmu_qpid.dynamics import inputs_from_rotor_speeds, rotor_speeds, thrust_from_ubar
from fmu_qpid.params import DesignSpec, QuadrotorParams

ROOT = Path(__file__).resolve().parents[1]
ROTORS_TOML = ROOT / "examples" / "specs" / "rotors.toml"


def _spec(**design) -> DesignSpec:
    from toolbox.design.spec import load_spec

    base = load_spec(ROTORS_TOML).to_dict()
    base["design"].update(design)
    return DesignSpec.from_dict(base)


def test_the_rotor_rows_are_the_mixer_at_both_attitude_ends():
    """omega_i^2 = h0 + c^T ubar at s = 1 and s = 1/(cos eps5 cos eps6): fed back through
    the forward mixer M omega^2 they give the thrust m s (ubar_3 + g) and the torques."""
    spec = _spec()
    p = spec.params
    rng = np.random.default_rng(7)
    rows = rotor_rows(spec)
    assert len(rows) == 8
    for s_name, s in (("level", 1.0), ("tilt", 1 / spec.constraints.cos_product)):
        mine = [(c, h0) for name, c, h0, _ in rows if name.endswith(s_name)]
        for _ in range(5):
            ubar = rng.normal(size=4) * (0.05, 0.05, 1.0, 0.01)
            w2 = np.array([h0 + c @ ubar for c, h0 in mine])
            u = inputs_from_rotor_speeds(np.sqrt(w2), p)
            want = np.array([p.mass * s * (ubar[2] + p.g), ubar[0], ubar[1], ubar[3]])
            # (each side is a 4-term sum of terms up to |M| |omega^2|)
            scale = np.abs(u) + 1e-8 * np.max(np.abs(u))
            np.testing.assert_array_less(np.abs(u - want), 64 * np.finfo(float).eps
                                         * (np.abs(want).max() + scale))


def test_the_authority_budget_adds_up_and_names_its_parts():
    """K y's share + the integral's ball + the disturbance = the rotor's headroom; the row
    is c / share, the bound 1."""
    spec = _spec()
    blocks = {e.name: e for e in input_blocks(spec)}
    assert set(blocks) == {"thrust"} | {f"rotor{i}_{s}" for i in range(1, 5)
                                        for s in ("level", "tilt")}
    for name, c, _, headroom in rotor_rows(spec):
        e = blocks[name]
        share = e.authority - e.ball - e.disturbance
        assert e.authority == headroom and share > 0 and e.bound == 1.0
        assert e.ball == pytest.approx(np.linalg.norm(c) / math.sqrt(spec.q), rel=1e-12)
        assert e.disturbance == pytest.approx(np.abs(c) @ np.array(spec.disturbance), rel=1e-12)
        np.testing.assert_allclose(np.array(e.row) * share, c, rtol=1e-12)


def test_torque_bounds_are_blocks_too():
    spec = _spec(rotors=False, torque=[0.3, 0.3, 0.05])
    blocks = {e.name: e for e in input_blocks(spec)}
    assert set(blocks) == {"thrust", "tau_phi", "tau_theta", "tau_psi"}
    e = blocks["tau_psi"]
    assert e.authority == 0.05 and e.ball == pytest.approx(1 / math.sqrt(spec.q))
    assert e.disturbance == pytest.approx(spec.disturbance[3])


@pytest.mark.parametrize("design, key", [
    ({"rotors": "yes"}, "design.rotors"),
    ({"torque": [0.1, -1.0, 0.1]}, "design.torque"),
    ({"torque": [0.1, 0.1]}, "design.torque"),
])
def test_bad_authority_keys_are_named(design, key):
    with pytest.raises(InputError, match=key.replace(".", r"\.")):
        _spec(**design)


def test_a_disturbance_beyond_the_authority_is_infeasible_and_said_so():
    """Before any solve: the disturbance alone, or with the integral's ball."""
    from toolbox.design.lmi.data import InfeasibleError, default_groups, quadrotor_data

    alone = _spec(q=20.0, disturbance=[0.01, 0.01, 0.05, 0.15])
    with pytest.raises(InfeasibleError, match="disturbance bound alone asks for more"):
        quadrotor_data(alone, 0.1, default_groups(alone))
    ball = _spec(q=0.25, Delta=0.7, disturbance=[0.1, 0.1, 0.65, 0.1])
    with pytest.raises(InfeasibleError, match=r"integral and the disturbance bound leave"
                                              r" the feedback no authority.*raise q"):
        quadrotor_data(ball, 0.1, default_groups(ball))
    doc = _spec().to_dict()
    doc["params"]["rpm_max"] = 8000.0        # (hover needs about 11 650 RPM per rotor)
    weak = DesignSpec.from_dict(doc)
    with pytest.raises(InfeasibleError, match=r"rotors cannot hold hover"):
        quadrotor_data(weak, 0.1, default_groups(weak))


def test_the_cli_exits_1_on_an_authority_it_cannot_meet(tmp_path):
    from click.testing import CliRunner

    from toolbox.cli import main

    text = ROTORS_TOML.read_text().replace("q = 200.0", "q = 20.0").replace(
        "disturbance = [0.01, 0.01, 0.05, 0.005]", "disturbance = [0.01, 0.01, 0.05, 0.15]")
    spec = tmp_path / "too_much.toml"
    spec.write_text(text)
    r = CliRunner().invoke(main, ["design", "--spec", str(spec)])
    assert r.exit_code == 1 and "e:rotor" in r.output and "no design can reject it" in r.output


@pytest.fixture(scope="module")
def rotor_design(spec_design):
    """examples/specs/rotors.toml synthesised by qpid design (direct route)."""
    return spec_design(ROTORS_TOML)


def _worst_states(design, rng, n):
    """States of {Vbar <= 1} with |phi|, |theta| within the bounds: (V, y, zeta_I + d, d),
    random and pushed along each rotor's worst direction c^T K y."""
    spec = design.design_spec()
    P, K, q, r = design.P, design.K, design.q, design.weights
    X = np.linalg.inv(P)
    L = np.linalg.cholesky(P)
    dbar = np.array(spec.disturbance)
    cons = spec.constraints
    dirs = [c for _, c, _, _ in rotor_rows(spec)]
    out = []
    while len(out) < n:
        u = rng.normal(size=12)
        y = np.linalg.solve(L.T, u / np.linalg.norm(u))
        if rng.uniform() < 0.5:       # the maximiser of +-c^T K y on y^T P y = 1
            c = dirs[rng.integers(len(dirs))] * rng.choice((-1, 1))
            g = X @ K.T @ c
            y = g / math.sqrt(c @ K @ g)
            e = c / np.linalg.norm(c)
            d = np.sign(c) * dbar * -1
        else:
            e = rng.normal(size=4)
            e /= np.linalg.norm(e)
            d = rng.uniform(-1, 1, 4) * dbar
        V = rng.uniform(0, 1) ** 4
        zeta = y * V ** r
        if abs(zeta[4]) > cons.eps_phi or abs(zeta[5]) > cons.eps_theta:
            continue
        out.append((zeta, K @ y + e * math.sqrt((1 - V) / q) - d))
    return out


@pytest.mark.slow
def test_no_certified_state_commands_more_than_the_rotors_give(rotor_design):
    """The claim, against the runtime's mixer: 4 000 states of the certified set (half of
    them along a rotor's worst direction), each commanded ubar = K y + zeta_I with
    |d_j| <= dbar_j, through u1 = m (ubar_3 + g)/(cos phi cos theta): no rotor clipped.
    The same K with rpm_min raised to 20 % of rpm_max (the lower side binds near hover) is
    refused on load, naming a rotor block."""
    from fmu_qpid.artifacts.resolve import load_design
    from toolbox.design.claims import design_claims

    d = load_design(rotor_design)
    assert {c.name for c in design_claims(d) if c.kind == "rotor"} == {
        "rotor1", "rotor2", "rotor3", "rotor4"}
    p: QuadrotorParams = d.design_spec().params
    worst = 0.0
    for zeta, ubar in _worst_states(d, np.random.default_rng(19), 4000):
        u1 = thrust_from_ubar(ubar[2], zeta[4], zeta[5], p)
        rpm, clipped = rotor_speeds(np.array([u1, ubar[0], ubar[1], ubar[3]]), p)
        assert not clipped, (zeta, ubar, rpm)
        worst = max(worst, float(np.max(rpm)) / p.rpm_max)
    assert worst > 0.5          # (the worst directions reach well into the rotors' range)

    doc = json.loads(Path(rotor_design).read_text())
    doc["spec"]["params"]["rpm_min"] = 0.2 * p.rpm_max
    slower = Path(rotor_design).with_name("slower.json")
    slower.write_text(json.dumps(doc))
    from fmu_qpid.controller import ImplicitPID

    with pytest.raises(CertificateError, match=r"block e:rotor\d_(level|tilt)"):
        ImplicitPID(str(slower))


@pytest.mark.slow
def test_both_routes_give_the_same_gamma_max_with_the_rotor_blocks():
    from toolbox.design.spec import load_spec
    from toolbox.design.lmi import synthesize

    spec = load_spec(ROTORS_TOML)
    a, b = synthesize(spec, route="direct"), synthesize(spec, route="cvxpy")
    # (each search stops within a relative 1e-3 below gamma_max)
    assert a.gamma_max == pytest.approx(b.gamma_max, rel=2.5e-3)
    for res in (a, b):
        names = set(res.blocks)
        assert {f"e:rotor{i}_{s}" for i in range(1, 5) for s in ("level", "tilt")} <= names


@pytest.mark.slow
def test_verify_judges_the_rotor_claims(rotor_design):
    """qpid verify: each rotor's range searched over the set (u1 at the point's attitude)
    holds, never beyond the blocks' closed form, and its lower end (reached at
    phi = theta = 0, where the level vertex is exact) meets it."""
    from fmu_qpid.artifacts.resolve import load_design
    from toolbox.verify.check import verify

    rep = verify(load_design(rotor_design), starts=3)
    checks = {c.name: c for c in rep.checks}
    for i in range(1, 5):
        c = checks[f"rotor{i}"]
        assert c.claim and c.held and c.reference_ok
        lo_exact = c.detail["exact_range"][0]
        assert c.value[0] == pytest.approx(lo_exact, abs=1e-6)


@pytest.mark.slow
def test_a_campaign_counts_the_rotor_claims(rotor_design):
    """A few runs from the certified set at the default dt (findings: the spec asks for no
    sampled test): the rotor claims are evaluated on the commanded omega^2 before clipping,
    none violated; the same runs judged against a rotor limit below what they commanded are
    violations (the count can fail)."""
    from dataclasses import replace

    from fmu_qpid.artifacts.resolve import load_design
    from toolbox.design.claims import design_claims
    from toolbox.studies import campaign as camp

    d = load_design(rotor_design)
    cfg = camp.CampaignConfig.make(d, 8, seed=3, chunk=8, t_end=2.0)
    R = camp.run_chunk(cfg.to_dict(), 0)
    R["chunk_wall_time_s"] = np.array([float(R["wall_time_s"])])
    rep = camp.evaluate(cfg, R)
    assert rep["covered_runs"] == 0 and rep["why_not_covered"][0].startswith("no sampled test")
    assert rep["runs_with_violations"] == 0, rep["claims"]
    assert {f"rotor{i}" for i in range(1, 5)} <= set(rep["claims"])
    w_max = float(np.max(R["rotor_w2_max"]))
    assert 0 < w_max < d.design_spec().params.rpm_max ** 2
    tight = [replace(c, bound=(0.0, 0.99 * math.sqrt(w_max))) if c.kind == "rotor" else c
             for c in design_claims(d)]
    ev = camp.evaluate_claims(cfg, tight, R)
    assert sum(int(np.sum(ev[f"rotor{i}"]["violated"])) for i in range(1, 5)) >= 1
