"""qpid verify (issue 12): the casadi graph of V and of the controller step
(toolbox.compiled.symbolic), the claims of a design (toolbox.design.claims) and their checks by
optimisation (toolbox.verify.check).

The references are independent computations: Eq. (27) written with dense
numpy matrices, a bisection on ln V, central differences of the runtime's
solve_V, the runtime's ImplicitPID.step, scipy's generalised eigenvalues and
toolbox.design.lmi.data.gamma_of_point, sqrt(X_jj) from numpy's inverse, and random
samples of the certified set.
"""

from __future__ import annotations

import json
import math
import subprocess
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

ca = pytest.importorskip("casadi")

from fmu_qpid.controller import ImplicitPID  # noqa: E402
from fmu_qpid.coordinates import WEIGHTS, sigma_to_zeta  # noqa: E402
from fmu_qpid.artifacts.resolve import load_design  # noqa: E402
from fmu_qpid.dynamics import rhs_paper, rhs_rigid_body  # noqa: E402
from fmu_qpid.homogeneous import solve_V  # noqa: E402
from fmu_qpid.params import SECTION7_DISTURBANCE, SECTION7_SIGMA0, STATE_NAMES  # noqa: E402
from toolbox.compiled import symbolic as sym  # noqa: E402
from toolbox.design.claims import KINDS, design_claims  # noqa: E402
from fmu_qpid.embedding import S, vertices  # noqa: E402
from toolbox.design.lmi.data import default_groups, gamma_of_point, quadrotor_data  # noqa: E402

from test_homogeneous import random_P, random_states  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "examples" / "specs" / "paper.toml"
EPS = np.finfo(float).eps


# -- helpers and fixtures -------------------------------------------------------------
def bisection_V(zeta, P, r=WEIGHTS, iters=200):
    """Independent reference: bisection on ln V of y^T P y - 1, y = D_r(1/V) zeta in log space."""
    a = np.abs(zeta)
    nz = a > 0
    if not nz.any():
        return 0.0
    la, sg, rr, Pn = np.log(a[nz]), np.sign(zeta[nz]), np.asarray(r)[nz], P[np.ix_(nz, nz)]

    def F(lnV):
        with np.errstate(over="ignore", invalid="ignore"):
            y = sg * np.exp(la - rr * lnV)
            v = y @ Pn @ y
        return v - 1 if np.isfinite(v) else np.inf

    c = float(np.max(la / rr))
    lo, hi = c - 40, c + 40
    while F(lo) <= 0:
        lo -= 40
    while F(hi) >= 0:
        hi += 40
    for _ in range(iters):
        m = 0.5 * (lo + hi)
        lo, hi = (m, hi) if F(m) > 0 else (lo, m)
    return math.exp(0.5 * (lo + hi))


def wide_states(rng, n):
    """|zeta| log-uniform over 1e-8 .. 1e6, random directions."""
    Z = rng.normal(size=(n, 12))
    return Z * 10.0 ** rng.uniform(-8, 6, size=(n, 1)) / np.linalg.norm(Z, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def synth(paper_toml_design):
    """The design `qpid design --spec examples/specs/paper.toml` writes (conftest)."""
    return load_design(paper_toml_design[0])


@pytest.fixture(scope="module")
def pid_report():
    """verify("paper-pid") with 3 starts per search (12 on the nonlinear plants), 2-7 s (so
    the tests that read it are slow); the default configuration runs in the CLI tests."""
    from toolbox.verify.check import verify
    return verify("paper-pid", starts=3)


def closed_loop(design, t_end=2.0, dt=0.01, **kw):
    from toolbox.sim.simulate import simulate_continuous
    floor = None if design.saturation or kw.get("saturation") else 0.05
    ctrl = ImplicitPID(design, V_floor=floor, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = simulate_continuous(ctrl, SECTION7_SIGMA0, t_end, d=SECTION7_DISTURBANCE,
                                  output_dt=dt)
    return res.t, res.states(), ctrl


# -- Eq. (27) and its derivatives ---------------------------------------------------------
@pytest.mark.parametrize("name", ["paper-pid", "paper-sat"])
def test_Q_is_eq27_and_dQdV_is_its_closed_form(name):
    """Q(V, zeta) = zeta^T D_r(1/V) P D_r(1/V) zeta - 1 (Eq. 27); dQ/dV by AD equals
    -V^-1 y^T (PH + HP) y (proof of Theorem 2) to 1e-12."""
    d = load_design(name)
    H = np.diag(d.weights)
    lyap = sym.Lyapunov(d.P, d.weights)
    part = lyap.partials()
    rng = np.random.default_rng(0)
    for _ in range(30):
        zeta = rng.normal(size=12) * 10.0 ** rng.uniform(-2, 2)
        V = 10.0 ** rng.uniform(-2, 1)
        D = np.diag(V ** -d.weights)
        Q, QV, Qz = part(V, zeta)
        y = D @ zeta
        assert float(Q) == pytest.approx(zeta @ D @ d.P @ D @ zeta - 1, rel=1e-12, abs=1e-12)
        assert float(QV) == pytest.approx(-(y @ (d.P @ H + H @ d.P) @ y) / V, rel=1e-12)
        np.testing.assert_allclose(np.array(Qz).ravel(), 2 * y @ d.P @ D, rtol=1e-11)


def test_dVdzeta_against_finite_differences_along_a_trajectory():
    """dV/dzeta = -(dQ/dV)^-1 dQ/dzeta against central differences of the runtime's
    solve_V at states of a closed loop (paper-sat), relative 1e-6 (issue 12)."""
    d = load_design("paper-sat")
    part = sym.Lyapunov(d.P, d.weights).partials()
    _, X, _ = closed_loop(d, t_end=3.0)
    for sigma in X[::15]:
        zeta = sigma_to_zeta(sigma)
        V = float(solve_V(zeta, d.P))
        _, QV, Qz = part(V, zeta)
        g = -np.array(Qz).ravel() / float(QV)
        h = 1e-5 * V ** d.weights
        fd = np.array([(solve_V(zeta + h[i] * np.eye(12)[i], d.P)
                        - solve_V(zeta - h[i] * np.eye(12)[i], d.P)) / (2 * h[i])
                       for i in range(12)])
        scale = V ** d.weights          # each zeta_i on its own homogeneous scale
        err = np.abs((fd - g) * scale).max() / np.abs(g * scale).max()
        assert err < 1e-6


# -- the two V nodes --------------------------------------------------------------------
@pytest.mark.parametrize("name", ["paper-pid", "paper-sat"])
def test_V_nodes_match_solve_V_from_1e_minus_8_to_1e6(name):
    """Both V nodes against the runtime's solve_V for |zeta| in [1e-8, 1e6]: 1e-10 relative."""
    d = load_design(name)
    lyap = sym.Lyapunov(d.P, d.weights)
    Z = wide_states(np.random.default_rng(1), 500)
    ref = np.array([solve_V(z, d.P) for z in Z])
    V_nw = np.array(lyap.newton_function().map(len(Z))(Z.T)[0]).ravel()
    V_rf, inside = (np.array(v).ravel() for v in lyap.rootfinder_function().map(len(Z))(Z.T))
    assert np.abs(V_nw / ref - 1).max() < 1e-10
    assert np.abs(V_rf / ref - 1).max() < 1e-10
    assert inside.min() == 1.0                   # every root inside its bracket
    assert ref.max() / ref.min() > 1e6           # the range is really covered


def test_V_nodes_at_zero_and_their_residual():
    """V(0) = 0 (by definition), and Q(V(zeta), zeta) = 0 to round-off."""
    d = load_design("paper-pid")
    lyap = sym.Lyapunov(d.P, d.weights)
    Vn, Vr = lyap.newton_function(), lyap.rootfinder_function()
    assert float(Vn(np.zeros(12))[0]) == 0.0 and float(Vn(np.zeros(12))[1]) == 0.0
    assert float(Vr(np.zeros(12))[0]) == 0.0
    part = lyap.partials()
    for zeta in wide_states(np.random.default_rng(2), 50):
        V = float(Vn(zeta)[0])
        assert abs(float(part(V, zeta)[0])) < 1e-13


@pytest.mark.slow
def test_V_nodes_match_bisection_where_the_slope_bound_is_tiny(synth):
    """A P with mu_min ~ 7e-5 (PH + HP nearly singular: a weight-4 and a weight-1 state
    coupled at b^2 = 0.64 - 1e-5, where 16 ac > 25 b^2 is lost), so the slope bracket alone
    is useless; with the eigenvalue bracket both nodes match an independent bisection to
    1e-13 there, on the synthesised design and on random P, and 8 Newton steps already do
    (the NEWTON_ITERATIONS margin in symbolic.py)."""
    rng = np.random.default_rng(3)
    tiny = np.eye(12)
    tiny[0, 8] = tiny[8, 0] = math.sqrt(0.64 - 1e-5)
    Ps = [tiny, synth.P] + [random_P(rng, cond=c) for c in (10.0, 1e5)]
    assert sym.Lyapunov(tiny, WEIGHTS).mu_min < 1e-4
    for P in Ps:
        lyap = sym.Lyapunov(P, WEIGHTS)
        Z = np.vstack([random_states(rng, 150, lo=-8, hi=6), wide_states(rng, 150)])
        ref = np.array([bisection_V(z, P) for z in Z])
        for fn in (lyap.newton_function(), lyap.newton_function(8), lyap.rootfinder_function()):
            V = np.array(fn.map(len(Z))(Z.T)[0]).ravel()
            assert np.abs(V / ref - 1).max() < 1e-13


# -- the homogeneity identities (Section 5) --------------------------------------------
def test_homogeneity_of_the_vertex_matrices_and_B_is_exact():
    """D_r(l) A(E) D_r(l)^-1 = l A(E) for the A(E) part of each vertex, D_r(l) G D_r(l)^-1 = G
    (G = +-eps_12 S, degree 0) and D_r(l) B = l B, bit for bit for l a power of two."""
    d = load_design("paper-pid")
    spec = d.design_spec()
    lam = ca.SX.sym("lam")
    M = ca.SX.sym("M", 12, 12)
    conj = ca.Function("conj", [lam, M], [ca.mtimes([sym.dilation(lam, WEIGHTS), M,
                                                     sym.dilation(1 / lam, WEIGHTS)])])
    G = spec.constraints.eps_psi_dot * S
    B = sym.input_matrix(d.input_scaling)
    np.testing.assert_array_equal(B, d.B)
    for A in vertices(spec):
        AE = A.copy()
        AE[0:2, 0:2] = 0.0       # the psi_dot coupling of the vertex
        AE[2:4, 2:4] = 0.0
        np.testing.assert_array_equal(sym.system_matrix(E=A[2:4, 4:6]), AE)
        for k in range(-20, 21):
            lam_k = 2.0 ** k
            np.testing.assert_array_equal(np.array(conj(lam_k, AE)), lam_k * AE)
    for sign in (1.0, -1.0):
        Gm = sym.system_matrix(G=sign * G)
        for k in range(-20, 21):
            np.testing.assert_array_equal(np.array(conj(2.0 ** k, Gm)), Gm)
    for k in range(-20, 21):
        lam_k = 2.0 ** k
        np.testing.assert_array_equal(
            np.array(ca.evalf(ca.mtimes(sym.dilation(ca.DM(lam_k), WEIGHTS), ca.DM(B)))),
            lam_k * B)


def test_V_is_homogeneous_of_degree_one_to_the_last_bit():
    """V(D_r(s) zeta) = s V(zeta) for s = 2^p on both nodes: exact (the normalisation is by
    a power of two), at most a few ulps where the floor picking it rounds differently."""
    d = load_design("paper-sat")
    lyap = sym.Lyapunov(d.P, d.weights)
    rng = np.random.default_rng(4)
    Z = rng.normal(size=(200, 12)) * 10.0 ** rng.uniform(-4, 3, size=(200, 1))
    for fn in (lyap.newton_function(), lyap.rootfinder_function()):
        f = fn.map(len(Z))
        V0 = np.array(f(Z.T)[0]).ravel()
        exact = 0
        for p in (-13, -4, 1, 6, 11):
            s = 2.0 ** p
            Vs = np.array(f((Z * s ** d.weights).T)[0]).ravel()
            ulps = np.abs(Vs - s * V0) / (EPS * s * V0)
            assert ulps.max() <= 4
            exact += int(np.sum(ulps == 0))
        assert exact >= 0.95 * 5 * len(Z)


def test_proportional_law_is_homogeneous_of_degree_zero():
    """K D_r(1/V) zeta, taken from the step graph, unchanged under zeta -> D_r(s) zeta."""
    d = load_design("paper-pid")
    F = sym.step_function(d)
    T0 = np.array(ca.evalf(sym.transform(ca.SX(0.0))))
    rng = np.random.default_rng(5)

    def u_P(zeta):
        sigma = np.linalg.solve(T0, zeta)     # psi measured 0: T(0) is exact, the psi error
        sigma[7] = 0.0                       # goes in through the setpoint
        return np.array(F(sigma, [0, 0, 0, -zeta[7]], np.zeros(4), np.zeros(4), 0.0,
                          0, 0, 1, 1, 0)[0]).ravel()
    for _ in range(30):
        zeta = rng.normal(size=12) * 10.0 ** rng.uniform(-3, 2)
        u0 = u_P(zeta)
        V = solve_V(zeta, d.P)
        np.testing.assert_allclose(u0, d.K @ (zeta * V ** -d.weights), rtol=1e-12,
                                   atol=1e-12 * np.abs(d.K).max() * np.abs(zeta * V ** -d.weights).max())
        scale = (np.abs(d.K) @ np.abs(zeta * V ** -d.weights)).max()
        for p in (-9, -2, 3, 8):
            assert np.abs(u_P(zeta * (2.0 ** p) ** d.weights) - u0).max() <= 4 * EPS * scale


# -- the controller step ----------------------------------------------------------------
STEP_CASES = {
    "pid_floor": ("paper-pid", {}, None),
    "sat": ("paper-sat", {}, None),
    "sat_pd": ("paper-sat", {"integral": False}, None),
    "pid_sat_setpoint": ("paper-pid", {"saturation": (0.3, 1.0)}, (0.05, -0.02, 0.1, 0.2)),
    "sat_implicit_den": ("paper-sat", {"ki_denominator": "implicit"}, None),
}


@pytest.mark.parametrize("case", sorted(STEP_CASES))
def test_step_graph_matches_ImplicitPID_step(case):
    """The graph of the whole step against ImplicitPID.step along a closed loop, each sample
    from the runtime's own previous state: 1e-10 relative on every output; zeta_I_dot
    against Eq. (31) evaluated exactly at the runtime's V (dense numpy) to 1e-10."""
    name, kw, setpoint = STEP_CASES[case]
    d = load_design(name)
    t, X, _ = closed_loop(d, t_end=2.0, saturation=kw.get("saturation", "design"))
    ctrl = ImplicitPID(d, **kw, V_floor=None if (d.saturation or "saturation" in kw) else 0.05)
    F = sym.step_function(d, ki_denominator=kw.get("ki_denominator", "saturated"))
    sat = ctrl.saturation
    pars = (1 if ctrl.integral else 0, 1 if sat else 0, *(sat or (0.0, 0.0)), ctrl.V_floor or 0.0)
    sp = np.zeros(4) if setpoint is None else np.array(setpoint)
    H = np.diag(d.weights)
    PH = d.P @ H + H @ d.P
    zI, zd, t_prev = np.zeros(4), np.zeros(4), None
    for tk, s in zip(t, X):
        h = 0.0 if t_prev is None else tk - t_prev
        out = [np.array(o).ravel() for o in F(s, sp, zI, zd, h, *pars)]
        cmd = ctrl.step(tk, s, setpoint)
        st = ctrl.state
        for got, ref in zip(out[:7], (cmd.ubar, [cmd.u1], cmd.tau, cmd.rotor_rpm, [cmd.V],
                                      [cmd.V_used], st.zeta_I)):
            ref = np.asarray(ref, dtype=float)
            assert np.abs(got - ref).max() <= 1e-10 * max(np.abs(ref).max(), 1e-300)
        assert out[8][0] == float(cmd.outside_certificate)
        assert out[9][0] == float(cmd.saturated)
        # zeta_I_dot: Eq. (31) with numpy at the runtime's V
        zeta = np.array(ctrl.zeta(s, setpoint))
        if ctrl.integral and cmd.V > 0:
            Vden = cmd.V_used if (sat and kw.get("ki_denominator") != "implicit") else cmd.V
            y, yd = zeta * cmd.V_used ** -d.weights, zeta * Vden ** -d.weights
            exact = -(d.B.T @ d.P @ y) / (d.q * (yd @ PH @ yd))
            assert np.abs(out[7] - exact).max() <= 1e-10 * np.abs(exact).max()
            # the runtime's own rate carries its approximate K_I denominator (~1e-9)
            assert np.abs(out[7] - st.zeta_I_dot).max() <= 1e-10 * np.abs(exact).max()
        else:
            assert np.all(out[7] == 0.0)
        zI, zd, t_prev = np.array(st.zeta_I), np.array(st.zeta_I_dot), tk


def test_step_graph_at_the_origin_and_rotor_clipping():
    """zeta = 0: V = 0, ubar = zeta_I and no integration (as the runtime); a thrust no rotor
    can give is clipped and flagged."""
    d = load_design("paper-pid")
    F = sym.step_function(d)
    out = F(np.zeros(12), np.zeros(4), [0.1, -0.2, 0.3, 0.05], np.zeros(4), 0.0, 1, 0, 0, 0, 0.05)
    out = [np.array(o).ravel() for o in out]
    assert out[4][0] == 0.0 and out[5][0] == 0.0
    np.testing.assert_array_equal(out[0], [0.1, -0.2, 0.3, 0.05])
    np.testing.assert_array_equal(out[7], np.zeros(4))
    assert np.all(np.isfinite(np.concatenate(out)))
    big = F(np.zeros(12), np.zeros(4), [0, 0, 80.0, 0], np.zeros(4), 0.0, 1, 0, 0, 0, 0)
    p = d.design_spec().params
    assert float(big[9]) == 1.0 and np.array(big[3]).max() == pytest.approx(p.rpm_max)


@pytest.mark.gcc
def test_step_graph_generates_c_that_compiles(tmp_path, monkeypatch):
    """The step is plain SX: casadi generates C from it and gcc compiles it (the compiled
    controller builds on this)."""
    F = sym.step_function(load_design("paper-sat"))
    assert F.is_a("SXFunction") and F.name_in() == list(sym.STEP_INPUTS)
    monkeypatch.chdir(tmp_path)          # casadi writes into the working directory
    src = tmp_path / "qpid_step.c"
    F.generate(src.name, {"with_header": True})
    assert src.is_file() and (tmp_path / "qpid_step.h").is_file()
    res = subprocess.run(["gcc", "-c", "-O1", str(src), "-o", str(tmp_path / "qpid_step.o")],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_paper_rhs_is_eq17():
    """symbolic.paper_rhs (written from Eq. 17) against fmu_qpid.dynamics.rhs_paper."""
    p = load_design("paper-pid").design_spec().params
    s, u, dd = ca.SX.sym("s", 12), ca.SX.sym("u", 4), ca.SX.sym("d", 4)
    f = ca.Function("f", [s, u, dd], [sym.paper_rhs(s, u, dd, p)])
    rng = np.random.default_rng(6)
    for _ in range(20):
        sig, uu, d = rng.normal(size=12), rng.normal(size=4) + [10, 0, 0, 0], rng.normal(size=4)
        np.testing.assert_allclose(np.array(f(sig, uu, d)).ravel(), rhs_paper(0, sig, uu, p, d),
                                   rtol=1e-13, atol=1e-13)


# -- claims ---------------------------------------------------------------------------------
def test_claims_of_the_builtin_designs():
    pid = {c.name: c for c in design_claims(load_design("paper-pid"))}
    assert [f"decrease:a{i}" for i in range(1, 9)] == [n for n in pid if n.startswith("decrease")]
    assert pid["decrease:a1"].bound == 0.21 and pid["decrease:a1"].block == "a1"
    assert pid["bound:phi"].bound == pytest.approx(math.pi / 6) and pid["bound:phi"].block == "c:phi"
    spec = load_design("paper-pid").design_spec()
    mg = spec.params.mass * spec.params.g
    assert pid["thrust"].bound == pytest.approx((0.5 * mg, 1.5 * mg))
    assert pid["initial_set"].bound == 1.0          # "inside"
    # Vbar(0) = 0.94 + 0.905 > 1: no settling claim with d, only for d = 0
    assert "settling" not in pid and pid["settling_d0"].bound == pytest.approx(
        solve_V(sigma_to_zeta(np.array(SECTION7_SIGMA0)), load_design("paper-pid").P) / 0.21)
    sat = {c.kind for c in design_claims(load_design("paper-sat"))}
    assert "state_bound" not in sat and "thrust" not in sat     # no (c), no (e)
    assert [c.kind for c in design_claims(load_design("paper-pid"))] == sorted(
        (c.kind for c in design_claims(load_design("paper-pid"))), key=KINDS.index)


@pytest.mark.slow
def test_claims_of_a_theorem2_design(synth):
    c = {x.name: x for x in design_claims(synth)}
    spec = synth.design_spec()
    assert c["initial_set"].bound == pytest.approx(1 - spec.q * np.dot(SECTION7_DISTURBANCE,
                                                                       SECTION7_DISTURBANCE))
    V0 = float(solve_V(sigma_to_zeta(np.array(spec.sigma0)), synth.P))
    assert c["settling"].bound == pytest.approx((V0 + spec.delta_d) / synth.gamma)
    assert c["settling"].bound <= 1 / synth.gamma * (1 + 1e-9)


def test_claims_follow_the_certificate_not_the_spec():
    d = load_design("paper-pid")
    assert design_claims(replace(d, certificate={})) == ()
    blocks = dict(d.certificate["blocks"])
    blocks["d:x,y"] = {"held": True, "margin": 0.1}      # a radius the spec does not give
    with pytest.raises(ValueError, match="radius"):
        design_claims(replace(d, certificate={**d.certificate, "blocks": blocks}))


# -- the claims by optimisation (paper-pid) ------------------------------------------------
@pytest.mark.slow
def test_paper_pid_verifies(pid_report):
    rep = pid_report
    assert rep.ok, [c.name for c in rep.failed()]
    doc = rep.to_dict()
    for key in ("V_rootfinder_agreement", "dVdzeta_fd_agreement", "homogeneity_ok",
                "step_graph_agreement", "worst_Vdot_plus_gamma_linear",
                "worst_Vdot_plus_gamma_nonlinear", "worst_Vdot_plus_gamma_rigid_body",
                "checks", "wall_time_s"):
        assert key in doc
    assert doc["V_rootfinder_agreement"] <= 1e-10 and doc["dVdzeta_fd_agreement"] <= 1e-6
    assert doc["homogeneity_ok"] and doc["step_graph_agreement"] <= 1e-10
    assert all({"value", "bound", "held", "state"} <= set(c) for c in doc["checks"].values())
    json.dumps(doc)                      # plain JSON
    assert doc["wall_time_s"] > 0          # (its speed is in BENCHMARKS.md, not asserted)


@pytest.mark.slow
def test_vertex_search_meets_the_generalised_eigenvalue(pid_report):
    """(i): IPOPT's max of dV/dt + gamma over {V = 1} equals the largest generalised eigenvalue,
    which is gamma - gamma_of_point of the LMI module (two routes, one number)."""
    d = load_design("paper-pid")
    spec = d.design_spec()
    X = np.linalg.inv(d.P)
    g_point = gamma_of_point(quadrotor_data(spec, d.gamma, default_groups(spec)), X, d.K @ X)
    worst = max(pid_report.check(f"decrease:a{i}").value for i in range(1, 9))
    assert worst == pytest.approx(d.gamma - g_point, abs=1e-9)
    for i in range(1, 9):
        c = pid_report.check(f"decrease:a{i}")
        assert c.detail["meets_exact"] and c.claim and c.held
        assert c.detail["seed"][0] == 0 and c.detail["starts"] >= 1


def _numpy_Vbar_dot(design, state, rhs):
    """dV/dt (+ 2 q w^T zeta_I_dot) at a reported state: the runtime's law, numpy's plant,
    central differences of solve_V along sigma_dot."""
    sig = np.array([state[n] for n in STATE_NAMES])
    p = design.design_spec().params
    w = np.array(state.get("zeta_I_plus_d", np.zeros(4)))
    dist = np.array(state.get("d", np.zeros(4)))
    law = ImplicitPID(design).law(sigma_to_zeta(sig), w - dist)
    ub = np.array(law.ubar)
    u = np.array([p.mass * (ub[2] + p.g) / (math.cos(sig[4]) * math.cos(sig[5])), ub[0], ub[1], ub[3]])
    sd = rhs(0, sig, u, p, dist)
    h = 1e-7
    Vdot = (solve_V(sigma_to_zeta(sig + h * sd), design.P)
            - solve_V(sigma_to_zeta(sig - h * sd), design.P)) / (2 * h)
    return Vdot + (2 * design.q * w @ np.array(law.zeta_I_dot) if "zeta_I_plus_d" in state else 0.0)


@pytest.mark.slow
def test_nonlinear_findings_come_with_states_that_reproduce_them(pid_report):
    """(ii) Eq. (17) under the bounds lies in Lemma 1's hull: its worst is at most the vertex
    worst; (iii) the rigid body violates the decrease for paper-pid (a finding), and numpy
    reproduces the reported value at the reported state."""
    d = load_design("paper-pid")
    vertex = max(pid_report.check(f"decrease:a{i}").value for i in range(1, 9))
    for name, rhs in (("decrease:paper", rhs_paper), ("decrease_integral:paper", rhs_paper),
                      ("decrease:paper+lemma1", rhs_paper),
                      ("decrease:rigid_body", rhs_rigid_body),
                      ("decrease_integral:rigid_body", rhs_rigid_body)):
        c = pid_report.check(name)
        assert not c.claim and c.state is not None and c.detail["worst_state_within_bounds"]
        assert c.value == pytest.approx(_numpy_Vbar_dot(d, c.state, rhs) + d.gamma,
                                        rel=1e-5, abs=1e-6)
        if "paper" in name:
            assert c.value <= vertex + 1e-9
    assert pid_report.check("decrease:rigid_body").value > 100       # plainly violated
    assert pid_report.check("decrease:paper+lemma1").value <= vertex + 1e-9


@pytest.mark.slow
def test_paper_sat_eq17_finding_is_its_thrust():
    """paper-sat claims no thrust range (no block e): on Eq. (17) over {V <= 1} within the
    attitude bounds the decrease fails where the law asks for a thrust outside
    m g [1 - Delta, 1 + Delta]; adding that range (all of Lemma 1's hypotheses) brings the
    worst back under the vertex maximum, as Lemma 1 says it must."""
    from toolbox.verify.check import verify
    rep = verify("paper-sat", models=("paper",), starts=4)
    assert rep.ok
    spec = load_design("paper-sat").design_spec()
    mg = spec.params.mass * spec.params.g
    c = rep.check("decrease:paper")
    assert c.value > 0 and not c.claim
    u1 = c.detail["thrust_at_worst"]
    assert not (1 - spec.Delta) * mg <= u1 <= (1 + spec.Delta) * mg
    vertex = max(rep.check(f"decrease:a{i}").value for i in range(1, 9))
    assert rep.check("decrease:paper+lemma1").value <= vertex + 1e-9


@pytest.mark.slow
def test_state_bounds_meet_sqrt_Xjj(pid_report):
    d = load_design("paper-pid")
    X = np.linalg.inv(d.P)
    for name in ("phi", "theta", "psi_dot"):
        c = pid_report.check(f"bound:{name}")
        j = STATE_NAMES.index(name)
        assert c.value == pytest.approx(math.sqrt(X[j, j]), rel=1e-7)
        assert c.held and c.block == f"c:{name}"


@pytest.mark.slow
def test_thrust_range_against_samples_of_the_set(pid_report):
    """The acting ubar_3 + d_3 found: sup = sqrt(K_3 X K_3^T) + q^-1/2 (numpy), and no random
    point of {Vbar <= 1} exceeds what IPOPT found (acting or u1)."""
    d = load_design("paper-pid")
    spec = d.design_spec()
    p = spec.params
    X = np.linalg.inv(d.P)
    acting = pid_report.check("thrust:acting")
    sup = math.sqrt(d.K[2] @ X @ d.K[2]) + 1 / math.sqrt(d.q)
    assert acting.value[1] == pytest.approx(sup, rel=1e-7) and acting.held
    rng = np.random.default_rng(7)
    L = np.linalg.cholesky(d.P)
    U = rng.normal(size=(12, 20000))
    Y = np.linalg.solve(L.T, U / np.linalg.norm(U, axis=0)).T
    V = rng.uniform(0, 1, size=20000)
    w3 = rng.uniform(-1, 1, size=20000) * np.sqrt((1 - V) / d.q)
    Z = Y * V[:, None] ** d.weights
    a3 = Y @ d.K[2] + w3
    ok = (np.abs(Z[:, 4]) <= spec.constraints.eps_phi) & (np.abs(Z[:, 5]) <= spec.constraints.eps_theta)
    u1 = p.mass * (a3 + p.g) / (np.cos(Z[:, 4]) * np.cos(Z[:, 5]))
    thrust = pid_report.check("thrust")
    assert np.abs(a3).max() <= acting.value[1] + 1e-12
    assert u1[ok].max() <= thrust.value[1] + 1e-9 and u1[ok].min() >= thrust.value[0] - 1e-9
    assert thrust.bound[0] <= thrust.value[0] and thrust.value[1] <= thrust.bound[1]


@pytest.mark.slow
def test_initial_set(pid_report):
    d = load_design("paper-pid")
    c = pid_report.check("initial_set")
    assert c.value == pytest.approx(float(solve_V(sigma_to_zeta(np.array(SECTION7_SIGMA0)), d.P)),
                                    rel=1e-12)
    assert c.claim and c.held and c.bound == 1.0
    vbar = pid_report.check("initial_set:Vbar0")
    assert not vbar.claim and not vbar.held      # "inside": Theorem 2's Vbar(0) <= 1 not claimed


# -- the CLI -------------------------------------------------------------------------------
def test_cli_rejects_bad_input(tmp_path, qpid, tamper):
    run = qpid.invoke
    assert run("verify", "--design", tmp_path / "missing.json").exit_code == 2
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert run("verify", "--design", bad).exit_code == 2
    spec = tmp_path / "spec.toml"
    spec.write_text("[design]\nnonsense = 1\n")
    res = run("verify", "--design", "paper-pid", "--spec", spec, "--json")
    assert res.exit_code == 2 and json.loads(res.stdout)["ok"] is False
    assert run("verify", "--design", "paper-pid", "--starts", 0).exit_code == 2
    no_delta = tamper("paper-pid", spec=lambda s: {**s, "design": {**s["design"], "Delta": None}})
    res = run("verify", "--design", no_delta)
    assert res.exit_code == 2 and "Delta" in res.output


def test_trajectory_falls_back_to_states_of_the_set(monkeypatch):
    """A loop that cannot be integrated (a broken design) still gets states to compare on:
    seeded states of {V <= 1}, and the note says so."""
    import toolbox.sim.simulate
    from toolbox.verify.check import trajectory

    def fail(*a, **k):
        raise RuntimeError("integration failed at t = 0.1 s")
    monkeypatch.setattr(toolbox.sim.simulate, "simulate_continuous", fail)
    d = load_design("paper-pid")
    t, X, note = trajectory(d, d.design_spec())
    assert "random states" in note and "integration failed" in note
    V = np.array([solve_V(sigma_to_zeta(s), d.P) for s in X])
    assert X.shape == (len(t), 12) and V.max() <= 1 + 1e-12 and V.min() >= 0.05 - 1e-12


@pytest.mark.slow
def test_broken_paper_pid_fails_naming_the_thrust_block(qpid, tamper):
    """K scaled by 1.5 with the old P: the vertex decrease survives (paper-pid's margin), the
    thrust block does not: |K_3 y + (zeta_I + d)_3| reaches 1.33 > tau = 1.225."""
    path = tamper("paper-pid", K=lambda K: (1.5 * np.array(K)).tolist())
    res = qpid.invoke("verify", "--design", path, "--json")
    assert res.exit_code == 1
    doc = json.loads(res.stdout)
    assert {f["block"] for f in doc["failed"] if f["name"] not in RECORDS} == {"e:thrust"}
    assert doc["checks"]["thrust:acting"]["value"][1] > 1.3
    assert "block e:thrust" in res.output          # the message on stderr names it too
    # what the loaders check is judged too: the P-form certificate (block e) and the
    # sample-time table, made for the old K
    assert {f["name"] for f in doc["failed"]} >= set(RECORDS)
    assert "e:thrust" in doc["checks"]["certificate"]["detail"]["reason"]
    assert "table" in doc["checks"]["sample_time_table"]["detail"]["reason"]


#: the checks of what every loader checks (toolbox.verify.check.record_checks)
RECORDS = ("certificate", "sample_time_table")


def test_the_records_a_loader_checks_are_judged(tamper):
    """A file every loader refuses is not 'all claims hold': a certificate that lists only
    f:initial (K = 0, so no decrease claim is left to search) and a sample-time table
    forged x30 each fail their record check, naming why; the shipped design passes both."""
    from toolbox.verify.check import record_checks

    trimmed = tamper("paper-sat", K=lambda K: np.zeros_like(np.array(K)).tolist(),
                     certificate=lambda c: {**c, "blocks": {"f:initial": c["blocks"]["f:initial"]}})
    forged = tamper("paper-sat", sample_time=lambda st: {
        **st, "safe_dt": 30 * st["safe_dt"], "table": [[V, 30 * h] for V, h in st["table"]]})
    ok = {c.name: c for c in record_checks(load_design("paper-sat"))}
    assert all(c.held and c.claim for c in ok.values()) and set(ok) == set(RECORDS)
    cert = {c.name: c for c in record_checks(load_design(trimmed))}["certificate"]
    assert not cert.held and "f:initial" in cert.detail["reason"]
    table = {c.name: c for c in record_checks(load_design(forged))}["sample_time_table"]
    assert not table.held and "sample-time table gives" in table.detail["reason"]


@pytest.mark.slow
def test_synthesised_design_verifies_and_its_broken_twin_fails(synth, qpid, tamper):
    """The design of examples/specs/paper.toml: every claim holds, the vertex searches meet
    their exact values, Vbar(0) <= 1 (Theorem 2); with K x 1.5 and the old P the decrease
    blocks a1..a8 and the thrust block fail, by name, exit 1."""
    from toolbox.verify.check import verify
    rep = verify(synth)
    assert rep.ok, [c.name for c in rep.failed()]
    assert all(rep.check(f"decrease:a{i}").detail["meets_exact"] for i in range(1, 9))
    assert rep.check("initial_set:Vbar0").claim and rep.check("initial_set:Vbar0").held
    assert rep.wall_time_s > 0             # (its speed is in BENCHMARKS.md, not asserted)
    # the runtime's failures the report lists are real
    for f in rep.check("solve_V_robustness").detail["scalar_failures"]:
        with pytest.raises((RuntimeError, FloatingPointError)):
            solve_V(np.array(f["zeta"]), synth.P)
    path = tamper(synth, K=lambda K: (1.5 * np.array(K)).tolist())
    res = qpid.invoke("verify", "--design", path, "--json")
    assert res.exit_code == 1
    failed = json.loads(res.stdout)["failed"]
    blocks = {f["block"] for f in failed if f["name"] not in RECORDS}
    assert blocks == {f"a{i}" for i in range(1, 9)} | {"e:thrust"}
    assert {f["name"] for f in failed} >= set(RECORDS)


@pytest.mark.slow
def test_demo_verify_step(tmp_path, capsys):
    """The verify part of `qpid demo`: paper-pid and the design of paper.toml, reports written."""
    from toolbox.design.builtin import SYNTHESIS_SPEC
    from toolbox.cli.design import _synthesised_design
    from toolbox.cli.studies import _demo_verify
    from toolbox.design.lmi.synthesis import synthesize
    design = _synthesised_design(SYNTHESIS_SPEC, synthesize(SYNTHESIS_SPEC), "paper_toml_design")
    returned = _demo_verify(tmp_path, design)
    out = capsys.readouterr().out
    assert out.count("claims hold") == 2
    docs = [json.loads(p.read_text()) for p in sorted(tmp_path.glob("*.json"))]
    assert {d["design"] for d in docs} == {"paper-pid", "paper_toml_design"}
    assert all(d["ok"] for d in docs) and sorted(d["design"] for d in returned) == sorted(
        d["design"] for d in docs)


# -- the judging rule (issue 17): a claim fails on a counterexample only -------------------
def test_judge_a_search_short_of_the_exact_value_is_a_note():
    """Found < exact <= bound: the claim holds, the reference stands, the search gets a
    note. The numbers are the issue's: IPOPT's worst -0.00200438 below the exact
    -0.00198015 (the old rule failed this claim)."""
    from toolbox.verify.check import judge
    v = judge(-0.00200438, -0.00198015, 0.0, tol_found=1e-12, tol_exact=1e-9, tol_meet=1e-10)
    assert v.held and v.reference_ok
    assert "short" in v.note and "2.42e-05" in v.note
    # within the round-offs: no note
    v = judge(-0.002 - 1e-10, -0.002, 0.0, tol_found=1e-12, tol_exact=1e-9, tol_meet=1e-10)
    assert v.held and v.reference_ok and v.note is None


def test_judge_a_value_above_the_bound_fails():
    """A counterexample fails the claim whether the search or the exact value gives it,
    and only beyond the round-off of the value."""
    from toolbox.verify.check import judge
    v = judge(3e-4, 5e-4, 0.0, tol_found=1e-12, tol_exact=1e-9)      # found > bound
    assert not v.held and v.reference_ok
    v = judge(-1e-3, 2e-4, 0.0, tol_found=1e-12, tol_exact=1e-9)     # exact > bound
    assert not v.held and v.reference_ok and "short" in v.note
    v = judge(1e-3, None, 0.0, tol_found=1e-12)                      # no reference
    assert not v.held and v.reference_ok and v.note is None
    v = judge(0.5e-12, 0.5e-9, 0.0, tol_found=1e-12, tol_exact=1e-9)  # round-off
    assert v.held and v.reference_ok


def test_judge_a_search_above_the_exact_maximum_contradicts_the_reference():
    """Found > exact + both round-offs: no point of the set exceeds its maximum, so the
    reference (or the search) is wrong; the claim itself fails only if a value is above
    its bound."""
    from toolbox.verify.check import judge
    v = judge(-1e-3, -2e-3, 0.0, tol_found=1e-12, tol_exact=1e-9)
    assert v.held and not v.reference_ok
    v = judge(1e-3, -2e-3, 0.0, tol_found=1e-12, tol_exact=1e-9)
    assert not v.held and not v.reference_ok
    v = judge(-2e-3 + 0.9e-9, -2e-3, 0.0, tol_found=1e-12, tol_exact=1e-9)
    assert v.held and v.reference_ok             # within the reference's round-off


def test_judge_lower_bounds_and_missing_values():
    from toolbox.verify.check import _judged, judge
    v = _judged(3.6, 3.5, 3.53, 1e-12, 1e-12, 0.0, lower=True)    # quantity >= 3.53
    assert not v.held and v.reference_ok and "short" in v.note    # exact min 3.5 < 3.53
    v = _judged(3.4, 3.5, 3.0, 1e-12, 1e-12, 0.0, lower=True)      # found below the exact min
    assert v.held and not v.reference_ok
    for nothing in (None, -math.inf, math.nan):
        v = judge(nothing, -1e-3, 0.0, tol_found=1e-12)
        assert v.held and v.reference_ok and "no finite value" in v.note
    assert not judge(None, 1e-3, 0.0, tol_found=1e-12).held


def test_pencil_reference_error_bound_holds_on_pencils_with_known_eigenvalues():
    """(W D W^T, W W^T) with W unit upper triangular of small integers has the eigenvalues
    D exactly, and both matrices are exact in floating point: the a posteriori bound of
    _pencil_max covers scipy's error on pencils with cond(N) 1e6 .. 1e10."""
    from toolbox.verify.check import _pencil_max
    rng = np.random.default_rng(0)
    conds = []
    for _ in range(8):
        W = np.eye(12) + np.triu(rng.integers(-3, 4, size=(12, 12)), 1)
        D = rng.permutation(np.arange(-12, 0)).astype(float)
        M, N = W @ np.diag(D) @ W.T, W @ W.T
        assert np.all(M == np.round(M)) and np.abs(M).max() < 2.0 ** 53
        lam, tol = _pencil_max(M, N)
        assert abs(lam - D.max()) <= tol
        assert tol < 1e-5 * np.abs(D).max()            # and it is a bound worth having
        conds.append(np.linalg.cond(N))
    assert max(conds) > 1e8


def test_report_names_a_contradicted_reference_apart_from_a_failed_claim():
    """ok is False on either; the JSON names both lists apart and carries no NaN (a null
    value comes with its reason)."""
    from toolbox.verify.check import Check, Report, verdict_lines
    checks = [Check("decrease:a1", "decrease", -1e-3, 0.0, True, 1e-12, True, block="a1",
                    reference_ok=False),
              Check("decrease:a2", "decrease", None, 0.0, True, 1e-12, True, block="a2",
                    note="the search found no finite value; the exact value decides"),
              Check("bound:phi", "state_bound", 0.6, 0.5, False, 1e-12, True, block="c:phi")]
    rep = Report("x", checks, (), 0, 1)
    assert not rep.ok
    assert [c.name for c in rep.failed()] == ["bound:phi"]
    assert [c.name for c in rep.contradicted()] == ["decrease:a1"]
    text = rep.to_json()
    assert "NaN" not in text and "Infinity" not in text
    doc = json.loads(text)
    assert doc["checks"]["decrease:a2"]["value"] is None
    assert "no finite value" in doc["checks"]["decrease:a2"]["value_null_reason"]
    assert [n["name"] for n in doc["notes"]] == ["decrease:a2"]
    lines = verdict_lines(rep)
    assert lines[0].startswith("claim(s) that do not hold") and "bound:phi" in lines[0]
    assert lines[1].startswith("exact reference(s) contradicted") and "decrease:a1" in lines[1]
    assert verdict_lines(Report("x", checks[1:2], (), 0, 1)) == []


# -- synthesised airframes (issue 17): no false failure, a real counterexample fails ------
#: airframes no shipped design was made for: mass (kg), inertia (kg m^2), arm (m), and q
#: (the 0.5 kg frame needs q = 0.5 for block e's thrust margin); the rest is paper.toml's
AIRFRAMES = {
    "0.5kg": {"mass": 0.5, "Ixx": 2.3e-3, "Iyy": 2.4e-3, "Izz": 4.3e-3, "L": 0.12, "q": 0.5},
    "1.2kg": {"mass": 1.2, "Ixx": 9.0e-3, "Iyy": 9.4e-3, "Izz": 1.7e-2, "L": 0.25, "q": 0.25},
    "2kg": {"mass": 2.0, "Ixx": 2.1e-2, "Iyy": 2.2e-2, "Izz": 4.0e-2, "L": 0.30, "q": 0.25},
}


def airframe_spec(a: dict) -> str:
    """paper.toml with the airframe's [params] and q."""
    import re
    text = SPEC.read_text()
    params = "".join(f"{k} = {a[k]!r}\n" for k in ("mass", "Ixx", "Iyy", "Izz"))
    params += f"L_roll = {a['L']!r}\nL_pitch = {a['L']!r}\n"
    text = re.sub(r"\[params\]\n(.*\n)*?\n", "[params]\n" + params + "\n", text, count=1)
    return re.sub(r"^q = .*$", f"q = {a['q']!r}", text, count=1, flags=re.M)


@pytest.fixture(scope="session")
def airframe_designs(shared_build):
    """{name: path} of `qpid design --spec` for each airframe, synthesised once per run
    (a few seconds each)."""
    from conftest import _invoke

    def build(name):
        def run(out):
            spec = out.with_suffix(".toml")
            spec.write_text(airframe_spec(AIRFRAMES[name]))
            r = _invoke("design", "--spec", spec, "--out", out)
            assert r.exit_code == 0, r.output
        return run
    return {n: shared_build(f"airframe-{n}.json", build(n)) for n in AIRFRAMES}


@pytest.fixture(scope="session")
def airframe_reports(airframe_designs):
    """verify of each airframe's design, 3 starts per search (12 on the nonlinear plants)."""
    from toolbox.verify.check import verify
    return {n: verify(str(p), starts=3) for n, p in airframe_designs.items()}


def test_airframe_spec_is_paper_toml_with_the_airframe():
    from toolbox.design.spec import load_spec
    s = load_spec(_write_tmp(airframe_spec(AIRFRAMES["1.2kg"])))
    ref = load_spec(SPEC)
    assert (s.params.mass, s.params.Ixx, s.params.L_roll, s.params.L_pitch) == (1.2, 9e-3, 0.25, 0.25)
    assert s.q == 0.25 and s.Delta == ref.Delta and s.sigma0 == ref.sigma0
    assert s.constraints == ref.constraints and s.disturbance == ref.disturbance


def _write_tmp(text: str) -> Path:
    import tempfile
    f = Path(tempfile.mkdtemp()) / "spec.toml"
    f.write_text(text)
    return f


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(AIRFRAMES))
def test_airframe_design_verifies_where_no_counterexample_exists(name, airframe_reports,
                                                                 airframe_designs):
    """Every claim holds on designs synthesised for other airframes: numpy's certificate
    check and the exact maxima (largest generalised eigenvalues by numpy, not scipy) say
    no counterexample exists, and verify fails none and contradicts no reference; every
    note is a search below its exact value."""
    from fmu_qpid.artifacts.certificate import certificate_problem
    rep = airframe_reports[name]
    d = load_design(airframe_designs[name])
    assert certificate_problem(d) is None
    H = np.diag(d.weights)
    N = d.P @ H + H @ d.P
    L = np.linalg.cholesky(N)
    for i, A in enumerate(vertices(d.design_spec()), 1):
        Acl = A + d.B @ d.K
        M = d.P @ Acl + Acl.T @ d.P
        C = np.linalg.solve(L, np.linalg.solve(L, M).T)        # L^-1 M L^-T
        lam = np.linalg.eigvalsh(0.5 * (C + C.T))[-1]
        c = rep.check(f"decrease:a{i}")
        assert lam + d.gamma < 0 and c.held and c.claim
        # two routes to one eigenvalue, each within an error of the pencil's bound
        assert c.detail["exact_generalised_eigenvalue"] == pytest.approx(
            lam + d.gamma, abs=2 * c.detail["exact_tol"])
    assert rep.ok, [(c.name, c.value, c.bound, c.note) for c in
                    rep.failed() + rep.contradicted()]
    for c in rep.notes():
        if c.claim:
            exact = c.detail.get("exact", c.detail.get("exact_generalised_eigenvalue"))
            assert "short" in c.note and c.value < exact
    doc = json.loads(rep.to_json())
    assert doc["ok"] and doc["failed"] == [] and doc["contradicted"] == []


@pytest.mark.slow
def test_airframe_cli_exit_0_with_notes_and_a_broken_twin_fails(airframe_designs, qpid,
                                                                 tamper):
    """The 0.5 kg design through the CLI: exit 0 (its integral searches may stop short of
    the exact value: notes); with K x 1.5 and the old P the decrease claims have real
    counterexamples: exit 1, named as failed claims, no reference contradicted."""
    path = airframe_designs["0.5kg"]
    res = qpid.invoke("verify", "--design", path, "--starts", 2)
    assert res.exit_code == 0, res.output
    assert "all claims hold" in res.output
    broken = tamper(path, K=lambda K: (1.5 * np.array(K)).tolist())
    res = qpid.invoke("verify", "--design", broken, "--starts", 2, "--json")
    assert res.exit_code == 1
    doc = json.loads(res.stdout)
    failed = {f["name"] for f in doc["failed"]}
    assert {f"decrease:a{i}" for i in range(1, 9)} <= failed
    assert doc["contradicted"] == []
    for i in range(1, 9):          # the exact value is the counterexample, and the search meets it
        c = doc["checks"][f"decrease:a{i}"]
        assert c["detail"]["exact_generalised_eigenvalue"] > 0 and c["value"] > 0
    assert "claim(s) that do not hold" in res.output
    assert "contradicted" not in res.output.split("claim(s) that do not hold")[1]


@pytest.mark.slow
def test_a_wrong_exact_reference_exits_1_named_as_such(airframe_designs, qpid, monkeypatch):
    """An exact reference 0.01/s below the truth: the searches find values above it at
    points of the set, so the reference is named wrong (exit 1), not the claim."""
    import toolbox.verify.check as tv
    true_max = tv._pencil_max
    def wrong(M, N, *terms):
        lam, tol = true_max(M, N, *terms)
        return lam - 0.01, tol
    monkeypatch.setattr(tv, "_pencil_max", wrong)
    res = qpid.invoke("verify", "--design", airframe_designs["2kg"], "--starts", 1, "--json")
    assert res.exit_code == 1
    doc = json.loads(res.stdout)
    contradicted = {f["name"] for f in doc["contradicted"]}
    assert {f"decrease:a{i}" for i in range(1, 9)} <= contradicted
    assert not any(f["name"].startswith("decrease") for f in doc["failed"])
    assert "exact reference(s) contradicted" in res.output
    assert "claim(s) that do not hold" not in res.output


@pytest.mark.slow
def test_a_search_cut_short_is_a_note_not_a_failure(airframe_designs, monkeypatch):
    """IPOPT allowed 2 iterations: the searches end below their exact maxima (every value
    is still at a point of the set), which is a note about the search; no claim fails."""
    import toolbox.verify.check as tv
    monkeypatch.setitem(tv.IPOPT_OPTIONS, "ipopt.max_iter", 2)
    rep = tv.verify(str(airframe_designs["1.2kg"]), starts=1, models=())
    assert rep.ok, [(c.name, c.value, c.bound) for c in rep.failed() + rep.contradicted()]
    short = [c for c in rep.notes() if c.claim and "short" in c.note]
    assert len(short) >= 8
    for c in short:
        exact = c.detail.get("exact", c.detail.get("exact_generalised_eigenvalue",
                                                   c.detail.get("exact_sqrt_X")))
        if isinstance(exact, float):
            assert c.value < exact
