"""The channel-wise integral weight P_I = diag(q_1..q_4) (docs/theory/law.md, "A channel-wise
P_I"): the spec and design keys, the blocks it changes, the law in every runtime, and the
point of it: a z disturbance bound that no scalar q carries with the rotor blocks."""

from __future__ import annotations

import json
import math
import shutil
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fmu_qpid.artifacts.certificate import initial_vector, input_blocks, rotor_rows
from fmu_qpid.artifacts.design import Design
from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid.artifacts.validate import InputError
from fmu_qpid.controller import ImplicitPID
from fmu_qpid.params import SECTION7_SIGMA0, DesignSpec, q_ball, q_norm2

ROOT = Path(__file__).resolve().parents[1]
ROTORS_TOML = ROOT / "examples" / "specs" / "rotors.toml"
QVEC_TOML = ROOT / "examples" / "specs" / "rotors_qvec.toml"
#: a P_I far from a multiple of I, for paper-pid's K and P: q_3 = 2 is paper-pid's q, so
#: its thrust block (the only one that reads q; its initial block is "inside") is unchanged
#: and the design still certifies
Q_SPREAD = (1.0, 3.0, 2.0, 50.0)


def _spec_doc(path: Path, **design) -> dict:
    doc = tomllib.loads(path.read_text())
    doc["design"].update(design)
    return doc


def _with_q(name: str, q) -> Design:
    """A shipped design with another q (same K, P, spec)."""
    return replace(load_design(name), q=q)


# -- the keys -------------------------------------------------------------------------
def test_q_is_a_number_or_four_positive_numbers():
    s = DesignSpec(q=2)
    assert s.q == 2.0 and type(s.q) is float and s.to_dict()["design"]["q"] == 2.0
    v = DesignSpec(q=[1, 2.5, 0.5, 9], disturbance=[0.1, 0.1, 0.65, 0.1])
    assert v.q == (1.0, 2.5, 0.5, 9.0)
    assert v.to_dict()["design"]["q"] == [1.0, 2.5, 0.5, 9.0]
    assert DesignSpec.from_dict(v.to_dict()) == v
    assert v.delta_d == pytest.approx(0.01 + 0.025 + 0.5 * 0.65 ** 2 + 0.09, rel=1e-15)
    doc = _spec_doc(ROTORS_TOML)
    for bad in ([1.0, 2.0, 3.0], [200.0, -1.0, 2.0, 9.0], [200.0, 0.0, 2.0, 9.0],
                [1.0, "2", 3.0, 4.0], "2.0", True, None, {"a_z": 2.0}):
        doc["design"]["q"] = bad
        with pytest.raises(InputError, match=r"^my\.toml: .*design\.q = .*expected a finite "
                                             r"number > 0 \(P_I = q I\) or 4 numbers > 0"):
            DesignSpec.from_dict(doc, where="my.toml")
    doc["design"]["q"] = [200.0, 200.0, 5.0, 1000.0]     # 5 * 0.05^2 + ... < 1: accepted
    DesignSpec.from_dict(doc)
    doc["design"]["q"] = [200.0, 200.0, 500.0, 1000.0]   # 500 * 0.05^2 + ... >= 1
    with pytest.raises(InputError, match=r"sum_j design\.q\[j\] \* design\.disturbance\[j\]\^2"
                                         r" = 1\.315 is not admissible: expected < 1"):
        DesignSpec.from_dict(doc)


def test_a_scalar_design_file_keeps_its_scalar_and_a_list_round_trips(tmp_path):
    for name in ("paper-pid", "paper-sat"):
        raw = json.loads((ROOT / "fmu_qpid" / "designs" / f"{name}.json").read_text())
        d = Design.from_dict(raw)
        assert type(d.q) is float and d.to_dict()["q"] == raw["q"]
        assert json.loads(d.to_json()) == raw
    d = _with_q("paper-pid", list(Q_SPREAD))
    assert d.q == Q_SPREAD and d.q_vec.tolist() == list(Q_SPREAD)
    back = Design.from_dict(json.loads(d.to_json()))
    assert back.q == Q_SPREAD and json.loads(back.to_json())["q"] == list(Q_SPREAD)
    with pytest.raises(InputError, match=r"^broken\.json: q = \[1, 2\]: expected"):
        Design.from_dict({**json.loads(d.to_json()), "q": [1, 2]}, where="broken.json")


# -- the blocks -----------------------------------------------------------------------
def test_q_repeated_four_times_gives_the_scalar_blocks():
    """rotors.toml with q = 200 and q = [200]*4: the same rows and bounds (the ball's two
    formulas differ by the round-off of a 4-term sum and a square root), the same
    vector of block (f)."""
    a = DesignSpec.from_dict(_spec_doc(ROTORS_TOML))
    b = DesignSpec.from_dict(_spec_doc(ROTORS_TOML, q=[200.0] * 4))
    assert b.delta_d == pytest.approx(a.delta_d, rel=4e-16 * 4)
    np.testing.assert_allclose(initial_vector(b), initial_vector(a), rtol=1e-14, atol=0)
    ea, eb = input_blocks(a), input_blocks(b)
    assert [e.name for e in ea] == [e.name for e in eb] and len(ea) == 9
    for x, y in zip(ea, eb):
        # rows c/r: r = headroom - ball - dist with headroom ~ 1e8 RPM^2, ball ~ 7e7
        np.testing.assert_allclose(y.row, x.row, rtol=1e-13, atol=0)
        assert y.bound == pytest.approx(x.bound, rel=1e-13)
        assert y.ball == pytest.approx(x.ball, rel=1e-15 * 8)


def test_the_ball_is_the_support_of_the_ellipsoid_and_the_thrust_takes_q3():
    """sqrt(c^T Q^-1 c) = max c^T w over w^T Q w <= 1: attained at Q^-1 c / sqrt(c^T Q^-1 c),
    and never exceeded on 20 000 random points of the ellipsoid's surface."""
    rng = np.random.default_rng(5)
    q = np.array([150.0, 150.0, 1.7, 1000.0])
    for _ in range(20):
        c = rng.normal(size=4) * 10.0 ** rng.uniform(-3, 8, size=4)
        b = q_ball(tuple(q), c)
        w = (c / q) / b
        assert q_norm2(tuple(q), w) == pytest.approx(1.0, rel=1e-14)
        assert float(c @ w) == pytest.approx(b, rel=1e-14)
        u = rng.normal(size=(20_000, 4))
        W = u / np.sqrt(np.sum(q * u * u, axis=1))[:, None]
        assert np.max(W @ c) <= b * (1 + 1e-14)
    one = DesignSpec(q=2.0)
    spread = DesignSpec(q=[9.0, 9.0, 2.0, 9.0], disturbance=[0.1, 0.1, 0.2, 0.1])
    assert spread.thrust_bound() == one.thrust_bound()


def test_no_scalar_q_carries_dbar3_with_the_rotor_blocks_and_the_channel_wise_q_does():
    """rotors_qvec.toml's disturbance with a scalar q: d^T P_I d < 1 needs q < 1/||d||^2 = 4,
    and at every such q some rotor block's ball ||c|| q^-1/2 (> ||c|| ||d||) plus the
    disturbance's share exceeds its headroom: refused before a solve, saying so. With the
    file's q the blocks have room."""
    from toolbox.design.lmi.data import InfeasibleError, default_groups, quadrotor_data

    doc = _spec_doc(QVEC_TOML)
    d = np.array(doc["design"]["disturbance"])
    q_sup = 1.0 / float(d @ d)
    rows = rotor_rows(DesignSpec.from_dict(doc))
    # the argument, q-free: ||c|| ||d|| + sum |c_j| d_j >= headroom for some rotor row
    assert any(np.linalg.norm(c) * math.sqrt(float(d @ d)) + np.abs(c) @ d >= h
               for _, c, _, h in rows)
    for q in np.geomspace(1e-3, q_sup, 10)[:-1].tolist() + [q_sup * (1 - 1e-9)]:
        spec = DesignSpec.from_dict(_spec_doc(QVEC_TOML, q=q))
        assert any(e.bound <= 0 for e in input_blocks(spec) if e.name.startswith("rotor"))
        with pytest.raises(InfeasibleError, match=r"e:rotor\d_(level|tilt)|thrust margin"):
            quadrotor_data(spec, 0.01, default_groups(spec))
    with pytest.raises(InputError, match=r"design\.q \* \|\|design\.disturbance\|\|\^2"):
        DesignSpec.from_dict(_spec_doc(QVEC_TOML, q=q_sup))
    # the scalar's diagnosis points at the channel-wise q; a channel-wise q too small where
    # the authority is small (yaw) is named channel by channel, and so is the thrust's q_3
    with pytest.raises(InfeasibleError, match=r"give the channels their own q"):
        spec = DesignSpec.from_dict(_spec_doc(QVEC_TOML, q=3.9, Delta=1.0))
        quadrotor_data(spec, 0.01, default_groups(spec))
    spec = DesignSpec.from_dict(_spec_doc(QVEC_TOML, q=[150.0, 150.0, 1.7, 1.0]))
    with pytest.raises(InfeasibleError, match=r"zeta_I,j \+ d_j reach q_j\^-1/2 = 0\.08165, "
                                              r"0\.08165, 0\.767, 1 - raise the q_j"):
        quadrotor_data(spec, 0.01, default_groups(spec))
    spec = DesignSpec.from_dict(_spec_doc(QVEC_TOML, q=[150.0, 150.0, 1.2, 1000.0]))
    with pytest.raises(InfeasibleError, match=r"<= q_3\^-1/2 \+ q_3\^-1 = 1\.75 .*a_z's weight"):
        quadrotor_data(spec, 0.01, default_groups(spec))
    spec = DesignSpec.from_dict(doc)
    assert spec.q == tuple(doc["design"]["q"]) and spec.delta_d < 1
    data = quadrotor_data(spec, 0.01, default_groups(spec))
    assert len(data.input_names) == 9 and all(e.bound > 0 for e in input_blocks(spec))


# -- the law ----------------------------------------------------------------------------
def _states(rng, n):
    Z = rng.normal(size=(n, 12))
    Z *= 10.0 ** rng.uniform(-3, 0.5, size=(n, 1)) / np.linalg.norm(Z, axis=1, keepdims=True)
    Z[:, 4:6] = np.clip(Z[:, 4:6], -0.5, 0.5)
    return Z


@pytest.mark.parametrize("kw", [{}, {"discretization": "semi_implicit", "sample_time": 1e-3}],
                         ids=["explicit", "semi_implicit"])
def test_the_law_divides_each_channel_by_its_q(kw):
    """paper-pid's K and P: q = [2]*4 gives the scalar law's bits; q = Q_SPREAD gives the
    same ubar and channel j's integral rate times 2/q_j (one extra rounding each)."""
    rng = np.random.default_rng(11)
    ref = ImplicitPID("paper-pid", **kw)
    same = ImplicitPID(_with_q("paper-pid", [2.0] * 4), **kw)
    spread = ImplicitPID(_with_q("paper-pid", list(Q_SPREAD)), **kw)
    scale = 2.0 / np.array(Q_SPREAD)
    for zeta in _states(rng, 200):
        zI = tuple(rng.normal(size=4) * 0.1)
        a, b, c = ref.law(zeta, zI), same.law(zeta, zI), spread.law(zeta, zI)
        assert a.ubar == b.ubar and a.zeta_I_dot == b.zeta_I_dot and a.V == b.V
        assert a.ubar == c.ubar
        np.testing.assert_allclose(c.zeta_I_dot, np.array(a.zeta_I_dot) * scale,
                                   rtol=4e-16 * 4, atol=0)


def test_vbar_s_cross_term_cancels_with_the_channel_wise_law():
    """Theorem 2's step with P_I = Q: on a vertex model, dV/dt (the implicit function
    theorem on Eq. (27), Q(V, zeta) = zeta^T D_r(1/V) P D_r(1/V) zeta - 1, written out here,
    along zeta' = A_1 zeta + B(K y + w)) plus 2 w^T Q zeta_I' does not depend on
    w = zeta_I + d, zeta_I' the runtime's law. The scalar law with the same Q leaves a
    w-linear term (the check can fail)."""
    from fmu_qpid.embedding import vertices
    from fmu_qpid.homogeneous import solve_V

    design = _with_q("paper-pid", list(Q_SPREAD))
    A = vertices(design.design_spec())[0]
    P, r, Q = design.P, design.weights, np.array(Q_SPREAD)
    PH = P * r[None, :] + r[:, None] * P
    law_q = ImplicitPID(design, V_floor=None)
    law_1 = ImplicitPID("paper-pid", V_floor=None)
    rng = np.random.default_rng(3)
    worst, worst_scalar = 0.0, 0.0
    for zeta in _states(rng, 30):
        V = float(solve_V(zeta, P, r))
        y = zeta * V ** -r
        Q_zeta = 2 * (P @ y) * V ** -r             # dQ/dzeta
        Q_V = -float(y @ PH @ y) / V                # dQ/dV

        def vbar_dot(w, law):
            zdot = A @ zeta + design.B @ (design.K @ y + w)
            Vd = -float(Q_zeta @ zdot) / Q_V
            zId = np.array(law.law(zeta, (0.0,) * 4).zeta_I_dot)
            return Vd + 2 * w @ (Q * zId), abs(Vd)

        w1, w2 = rng.normal(size=4) * 0.3, rng.normal(size=4) * 0.3
        (f1, s1), (f2, s2) = vbar_dot(w1, law_q), vbar_dot(w2, law_q)
        (g1, _), (g2, _) = vbar_dot(w1, law_1), vbar_dot(w2, law_1)
        # sums of 12-term products on the scale of |dV/dt|: round-off ~1e-14 relative,
        # times V^-r_j (up to 1e12 at |zeta| ~ 1e-3) cancelling in y
        worst = max(worst, abs(f1 - f2) / max(s1, s2))
        worst_scalar = max(worst_scalar, abs(g1 - g2) / max(s1, s2))
    assert worst < 1e-10
    assert worst_scalar > 1e-2


@pytest.mark.parametrize("scale", [0.7, 1e-6], ids=["V_moves", "V_floor_holds"])
def test_the_stiff_integrators_jacobian_divides_each_integral_row_by_its_q(scale):
    """closed_loop_jacobian (continuous runs' Newton iterations; its law part is checked
    against differences in tests/test_simulate.py): with Q_SPREAD the sigma rows are
    paper-pid's and integral row j is paper-pid's (q = 2) times 2/q_j, where V moves with
    zeta and where the floor holds it."""
    from toolbox.sim.simulate import closed_loop_jacobian, make_plant

    X = np.concatenate([np.array(SECTION7_SIGMA0) * scale, [0.01, -0.02, 0.1, 0.03]])
    a = ImplicitPID("paper-pid", V_floor=0.05)
    b = ImplicitPID(_with_q("paper-pid", list(Q_SPREAD)), V_floor=0.05)
    if scale < 0.1:
        assert a.law(a.zeta(X[:12]), X[12:]).V_used == 0.05     # (the floor holds V)
    plant = make_plant(a.params, "paper", np.zeros(4), None)
    Ja, Jb = closed_loop_jacobian(a, plant, 0.0, X), closed_loop_jacobian(b, plant, 0.0, X)
    assert np.array_equal(Ja[:12], Jb[:12])
    want = Ja[12:] * (2.0 / np.array(Q_SPREAD))[:, None]
    np.testing.assert_allclose(Jb[12:], want, rtol=4e-16 * 8, atol=0)
    assert np.abs(want[:, :12]).max() > 0


@pytest.mark.slow
@pytest.mark.parametrize("kw", [{}, {"discretization": "semi_implicit", "sample_time": 1e-3}],
                         ids=["explicit", "semi_implicit"])
def test_batch_law_equals_the_runtime_with_a_channel_wise_q(kw):
    """simulate_batch (the campaigns' law) and simulate_sampled fly paper-sat with
    Q_SPREAD to the same states (one law, two evaluations: round-off over 500 steps)."""
    from toolbox.sim.batch import simulate_batch
    from toolbox.sim.simulate import simulate_sampled

    d = _with_q("paper-sat", list(Q_SPREAD))
    ctrl = ImplicitPID(d, **kw)
    dist = np.array([0.1, 0.1, 0.65, 0.1])
    one = simulate_sampled(ctrl, SECTION7_SIGMA0, 0.5, 1e-3, d=dist)
    many = simulate_batch(ctrl, np.array([SECTION7_SIGMA0]), 0.5, 1e-3, d=dist[None],
                          integrator="rk4", record=True)
    S = many.traj["sigma"][0]
    scale = np.abs(one.states()).max(axis=0) + 1e-3
    np.testing.assert_allclose(S / scale, one.states() / scale, rtol=0, atol=1e-9)
    zI = np.column_stack([one[f"zeta_I_{n}"] for n in ("tau_phi", "tau_theta", "a_z",
                                                       "tau_psi")])
    np.testing.assert_allclose(many.traj["zeta_I"][0], zI, rtol=1e-9, atol=1e-12)


@pytest.mark.slow
@pytest.mark.gcc
@pytest.mark.skipif(shutil.which("gcc") is None, reason="the compiled controller needs gcc")
def test_the_compiled_kernel_carries_the_four_q(tmp_path):
    """The C kernel (q baked into the graph) of paper-pid with Q_SPREAD equals ImplicitPID,
    explicit and semi-implicit, on random states (tests/test_compiled.py's tolerance)."""
    from toolbox.compiled import codegen

    d = _with_q("paper-pid", list(Q_SPREAD))
    lib = codegen.build_kernel(d, tmp_path / "k.so")
    rng = np.random.default_rng(23)
    for kw in ({"V_floor": 0.05}, {"discretization": "semi_implicit", "sample_time": 1e-3}):
        ref, fast = ImplicitPID(d, **kw), ImplicitPID(d, kernel=lib, **kw)
        for s in _states(rng, 60):
            state = {"zeta_I": tuple(rng.normal(size=4) * 0.1), "zeta_I_dot": (0.0,) * 4,
                     "t": 0.0, "V": None, "V_prev": None}
            ref.state, fast.state = state, state
            a, b = ref.step(1e-3, s), fast.step(1e-3, s)
            got = np.array([*b.ubar, *fast.state.zeta_I_dot, b.V])
            want = np.array([*a.ubar, *ref.state.zeta_I_dot, a.V])
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
            # each channel divided by its own q_j: times q_j / 2 it is paper-pid's (q = 2)
            one = ImplicitPID("paper-pid", **kw)
            one.state = state
            one.step(1e-3, s)
            np.testing.assert_allclose(np.array(fast.state.zeta_I_dot) * np.array(Q_SPREAD) / 2,
                                       one.state.zeta_I_dot, rtol=1e-9, atol=1e-12)


# -- synthesis and flight -------------------------------------------------------------
@pytest.mark.slow
def test_q_repeated_four_times_synthesises_the_scalar_design():
    """rotors.toml: q = 200 and [200]*4 give gamma_max and K within what the solver's
    stopping rule allows (data equal to round-off; Clarabel's relative gap 1e-8, amplified
    by cond(P) ~ 1e4 in K), and fly the same loop."""
    from toolbox.design.lmi import synthesize
    from toolbox.sim.batch import simulate_batch

    a = synthesize(DesignSpec.from_dict(_spec_doc(ROTORS_TOML)))
    b = synthesize(DesignSpec.from_dict(_spec_doc(ROTORS_TOML, q=[200.0] * 4)))
    assert b.gamma == pytest.approx(a.gamma, rel=1e-6)
    assert np.abs(b.K - a.K).max() <= 1e-4 * np.abs(a.K).max()
    runs = []
    for res, q in ((a, 200.0), (b, (200.0,) * 4)):
        d = Design(name="x", K=res.K, P=res.P, q=q, gamma=res.gamma)
        ctrl = ImplicitPID(d, allow_uncertified=True, V_floor=0.05)
        runs.append(simulate_batch(ctrl, np.array([SECTION7_SIGMA0]), 2.0, 1e-3,
                                   d=np.array([[0.01, 0.01, 0.05, 0.005]]), record=True,
                                   allow_unsafe=True).traj["sigma"][0])
    scale = np.abs(runs[0]).max(axis=0) + 1e-3
    np.testing.assert_allclose(runs[1] / scale, runs[0] / scale, rtol=0, atol=1e-3)


@pytest.mark.slow
def test_both_routes_give_one_gamma_max_with_a_channel_wise_q():
    """rotors_qvec.toml: the cvxpy route (blocks written one by one) and the direct route
    (conic data with numpy) read the same P_I: one gamma_max, within each search's
    relative 1e-3."""
    from toolbox.design.lmi import synthesize
    from toolbox.design.spec import load_spec

    spec = load_spec(QVEC_TOML)
    a, b = synthesize(spec, route="direct"), synthesize(spec, route="cvxpy")
    assert a.gamma_max == pytest.approx(b.gamma_max, rel=2.5e-3)
    assert {f"e:rotor{i}_{s}" for i in range(1, 5) for s in ("level", "tilt")} <= set(b.blocks)


@pytest.fixture(scope="module")
def qvec_design(spec_design):
    """examples/specs/rotors_qvec.toml synthesised by qpid design."""
    return spec_design(QVEC_TOML)


@pytest.mark.slow
def test_the_channel_wise_design_flies_with_its_z_disturbance(qvec_design):
    """From Section 7's sigma_0 with constant d at the corners +-dbar (and two more within
    the box), explicit law with a V floor at 1 ms (inside its tested sample time): it
    settles, holds the box of Lemma 1, and no rotor command leaves [rpm_min, rpm_max]
    (the claims: checked on load, rotor1..4 among them)."""
    from toolbox.design.claims import design_claims
    from toolbox.sim.batch import simulate_batch

    d = load_design(str(qvec_design))
    assert d.q == (150.0, 150.0, 1.7, 1000.0)
    assert {f"rotor{i}" for i in range(1, 5)} <= {c.name for c in design_claims(d)}
    spec = d.design_spec()
    p, cons = spec.params, spec.constraints
    dbar = np.array(spec.disturbance)
    D = np.array([dbar, -dbar, dbar * [1, -1, 1, -1], dbar * [-1, 1, 0.5, 1]])
    ctrl = ImplicitPID(d, V_floor=0.05)
    res = simulate_batch(ctrl, np.tile(SECTION7_SIGMA0, (4, 1)), 14.0, 1e-3, d=D,
                         record=True)
    st = res.stats
    assert not st["diverged"].any()
    assert np.all(np.isfinite(st["settling_time"])), st["settling_time"]
    assert np.all(st["max_abs"][:, 4] <= cons.eps_phi)
    assert np.all(st["max_abs"][:, 5] <= cons.eps_theta)
    assert np.all(st["max_abs"][:, 11] <= cons.eps_psi_dot)
    assert np.all(st["rotor_saturated_samples"] == 0)
    assert np.all(st["rotor_w2_max"] < p.rpm_max ** 2)
    assert np.all(st["rotor_w2_min"] > p.rpm_min ** 2)
    # the integral has taken up the large z disturbance (K_I,3 ~ 1/q_3: the fast channel)
    zI3 = res.traj["zeta_I"][:, -1, 2]
    np.testing.assert_allclose(zI3, -D[:, 2], rtol=0.05)


@pytest.mark.slow
def test_a_campaign_and_verify_judge_the_channel_wise_design(qvec_design):
    """Runs drawn from {V + d^T Q d <= 1}: Vbar(0) <= 1 with Q (not with a scalar), no claim
    violated (findings at the default dt: no sampled test); qpid verify's searches (Vbar
    with Q, the rotor ranges) hold every claim."""
    from toolbox.studies import campaign as camp
    from toolbox.verify.check import verify

    d = load_design(str(qvec_design))
    cfg = camp.CampaignConfig.make(d, 8, seed=3, chunk=8, t_end=2.0)
    R = camp.run_chunk(cfg.to_dict(), 0)
    R["chunk_wall_time_s"] = np.array([float(R["wall_time_s"])])
    rep = camp.evaluate(cfg, R)
    assert rep["covered_runs"] == 0 and rep["runs_with_violations"] == 0, rep["claims"]
    assert np.all(R["Vbar0"] <= 1 + 1e-12)
    Dq = q_norm2(d.q, R["d"])
    np.testing.assert_allclose(R["Vbar0"], R["V0"] + Dq, rtol=1e-14)
    assert np.max(R["V0"] + 150.0 * np.sum(R["d"] ** 2, axis=1)) > 1   # (a scalar would not do)

    rep = verify(d, starts=3)
    claims = [c for c in rep.checks if c.claim]
    assert claims and all(c.held for c in claims), [c.name for c in claims if not c.held]
    assert {f"rotor{i}" for i in range(1, 5)} <= {c.name for c in claims}


@pytest.mark.slow
@pytest.mark.fmu
def test_the_controller_fmu_flies_a_channel_wise_design(tmp_path):
    """QPID.fmu built from paper-sat with Q_SPREAD (the design file carries the four q; the
    FMU has no q parameter): its outputs are the in-process adapter's, bit for bit, and its
    integral is not the scalar design's."""
    pytest.importorskip("fmpy")
    pytest.importorskip("pythonfmu")
    from test_controller_fmu import Instance
    from test_slave import DT, OUTPUTS, STATES, drive, trajectory

    from fmu_qpid.fmu.slave import ControllerAdapter
    from toolbox.fmi.controller_fmu import build_controller_fmu

    src = tmp_path / "spread.json"
    src.write_text(_with_q("paper-sat", list(Q_SPREAD)).to_json())
    fmu = build_controller_fmu(str(src), tmp_path / "QPID.fmu")
    sig = trajectory(30)
    ref = ControllerAdapter(str(src)); ref.exit_initialization()
    want = drive(ref, sig)
    one = ControllerAdapter("paper-sat"); one.exit_initialization()
    scalar = drive(one, sig)
    a = Instance(fmu, "a")
    try:
        got = []
        for k, s in enumerate(sig):
            for n, v in zip(STATES, s):
                a.set(n, v)
            got.append([a.get(n) for n in OUTPUTS])
            a.do_step(k * DT, DT)
    finally:
        a.close()
    np.testing.assert_array_equal(got, want)
    col = OUTPUTS.index("tau_psi")
    assert np.array(want)[-1, col] != np.array(scalar)[-1, col]
