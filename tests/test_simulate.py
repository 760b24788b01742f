"""Closed-loop simulation: Theorem 2's decrease, sampled vs continuous, disturbances."""

import warnings

import numpy as np
import pytest

from fmu_qpid.controller import ImplicitPID
from fmu_qpid.params import SECTION7_DISTURBANCE, SECTION7_SIGMA0
from toolbox.sim.metrics import metrics, settling_time
from toolbox.sim.result import Result
from toolbox.sim.simulate import (Actuator, Perturbation, SampleTimeError, simulate_continuous,
                              simulate_sampled)

SIGMA0 = np.array(SECTION7_SIGMA0)


def vbar(res, q):
    ZI = np.column_stack([res[n] for n in res.names if n.startswith("zeta_I")])
    return res["V"] + q * np.sum(ZI ** 2, axis=1)


# paper-sat stops at 3 s: by then V < V_a and, with the saturated V in K_I's
# denominator and d = 0, the integral rate grows like 1/|zeta| and an adaptive
# integrator crawls (REPRODUCTION.md).
@pytest.mark.parametrize("name,floor,lo,t_end", [("paper-pid", 0.05, 0.05, 6.0),
                                                 ("paper-sat", None, 0.2, 3.0)])
def test_theorem2_extended_V_decreases_at_rate_gamma(name, floor, lo, t_end):
    """Eq. (37): d Vbar/dt <= -gamma while the certificate applies (d = 0, so
    Vbar(0) = V(0) <= 1), hence Vbar(t) <= Vbar(0) - gamma t; the settling time
    is at most V(0)/gamma <= 1/gamma (Eq. 39)."""
    c = ImplicitPID(name, V_floor=floor)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # must not leave {V <= 1}
        res = simulate_continuous(c, SIGMA0, t_end, method="LSODA")
    g, q = c.design.gamma, c.design.q
    Vb = vbar(res, q)
    active = res["V"] > lo
    assert Vb[0] <= 1
    assert np.all(Vb[active] <= Vb[0] - g * res.t[active] + 1e-6)
    assert res["V"][res.t >= min(Vb[0] / g, t_end)].max() <= lo + 1e-6


def test_paper_pid_respects_state_constraints_with_d():
    c = ImplicitPID("paper-pid", V_floor=0.05)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = simulate_continuous(c, SIGMA0, 4.0, d=SECTION7_DISTURBANCE)
    m = metrics(res)
    assert m["max_abs"]["phi"] <= np.pi / 6 and m["max_abs"]["theta"] <= np.pi / 6
    assert m["max_abs"]["psi_dot"] <= 0.9


def test_stop_beyond_ends_the_run_where_the_bound_is_first_reached():
    """paper-pid from Section 7's sigma_0 (phi = 0) swings phi out; stopped at 0.8 of its
    peak, the run is the unstopped one up to the first time it gets there, and ends within
    one output step of the event, |phi| within the bound."""
    c = ImplicitPID("paper-pid", V_floor=0.05)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        full = simulate_continuous(c, SIGMA0, 1.0, d=SECTION7_DISTURBANCE)
    bound = 0.8 * float(np.abs(full["phi"]).max())
    above = np.abs(full["phi"]) >= bound
    assert SIGMA0[4] == 0 and above.any()       # (phi starts inside: a real crossing)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cut = simulate_continuous(c, SIGMA0, 1.0, d=SECTION7_DISTURBANCE,
                                  stop_beyond={"phi": bound, "psi_dot": 10.0})
    stop = cut.meta["stopped"]
    assert stop["state"] == "phi" and stop["bound"] == bound
    t_first = full.t[np.flatnonzero(above)[0]]
    dt = full.t[1] - full.t[0]
    assert t_first - dt <= stop["t"] <= t_first
    assert cut.t[-1] <= stop["t"] < cut.t[-1] + dt
    k = len(cut.t)
    # (the same integration up to the event: agreement at the solver's tolerances)
    np.testing.assert_allclose(cut["phi"], full["phi"][:k], rtol=1e-4, atol=1e-6)
    assert np.abs(cut["phi"]).max() <= bound * (1 + 1e-9)
    assert full.meta["stopped"] is None


def test_stop_beyond_refuses_what_it_cannot_honour():
    c = ImplicitPID("paper-sat")
    with pytest.raises(ValueError, match="stop_beyond.*'rho'"):
        simulate_continuous(c, SIGMA0, 0.1, stop_beyond={"rho": 1.0})
    with pytest.raises(ValueError, match=r"stop_beyond\['phi'\]"):
        simulate_continuous(c, SIGMA0, 0.1, stop_beyond={"phi": -1.0})
    with pytest.raises(ValueError, match="actuator"):
        simulate_continuous(c, SIGMA0, 0.1, stop_beyond={"phi": 1.0},
                            actuator=Actuator(eps=0.01, tau=0.02))


@pytest.mark.slow
def test_sampled_matches_continuous_at_small_dt():
    """ZOH at 1 ms against the continuous loop, saturated design: O(dt) agreement."""
    c = ImplicitPID("paper-sat")
    cont = simulate_continuous(c, SIGMA0, 2.0, d=SECTION7_DISTURBANCE, rtol=1e-8, atol=1e-10)
    samp = simulate_sampled(c, SIGMA0, 2.0, 1e-3, d=SECTION7_DISTURBANCE)
    err = np.abs(cont.states() - samp.states()).max()
    assert err < 0.02, err
    samp2 = simulate_sampled(c, SIGMA0, 2.0, 5e-4, d=SECTION7_DISTURBANCE)
    err2 = np.abs(cont.states() - samp2.states()[::2]).max()
    assert err2 < 0.7 * err  # halving dt moves towards the continuous loop


@pytest.mark.slow
def test_sampled_run_records_what_the_controller_returned_with_a_setpoint():
    """Regression: the recorded V, u1, ubar, rotor speeds and flags were re-evaluated
    without the setpoint (V 0.598 recorded against 0.615 commanded)."""
    sp = (0.5, 0.0, 1.0, 0.0)
    res = simulate_sampled(ImplicitPID("paper-sat"), SIGMA0, 0.5, 1e-3,
                           d=SECTION7_DISTURBANCE, setpoint=sp)
    ctrl = ImplicitPID("paper-sat")
    cmds = [ctrl.step(t, s, sp) for t, s in zip(res.t, res.states())]
    np.testing.assert_array_equal(res["V"], [c.V for c in cmds])
    np.testing.assert_array_equal(res["V_used"], [c.V_used for c in cmds])
    np.testing.assert_array_equal(res["u1"], [c.u1 for c in cmds])
    np.testing.assert_array_equal(res["ubar_a_z"], [c.ubar[2] for c in cmds])
    np.testing.assert_array_equal(res["rotor_rpm_3"], [c.rotor_rpm[2] for c in cmds])
    np.testing.assert_array_equal(res["rotor_saturated"], [c.saturated for c in cmds])
    # and the setpoint matters: without it the same states give another V
    free = ImplicitPID("paper-sat")
    V_free = [free.step(t, s).V for t, s in zip(res.t, res.states())]
    assert np.abs(np.array(V_free) - res["V"]).max() > 1e-2
    assert res.meta["setpoint"] == list(sp)


@pytest.mark.slow
def test_sample_time_beyond_safe_is_refused():
    c = ImplicitPID("paper-pid", V_floor=0.05)
    assert c.design.safe_dt < 1e-3
    with pytest.raises(SampleTimeError, match="tested sample time"):
        simulate_sampled(c, SIGMA0, 0.1, 1e-3)
    with pytest.warns(RuntimeWarning, match="tested sample time"):
        res = simulate_sampled(c, SIGMA0, 2.0, 1e-3, allow_unsafe=True)
    # NOTES.md: under a 1 ms hold the first K is unstable at V = 1: the loop
    # leaves the certified set {V <= 1} at once, while in continuous time (and
    # under a hold shorter than the safe sample time) V only decreases
    assert res["V"].max() > 1.5
    cont = simulate_continuous(c, SIGMA0, 2.0, method="LSODA")
    assert cont["V"].max() <= cont["V"][0] + 1e-9
    fine = simulate_sampled(c, SIGMA0, 0.3, 2e-5)
    assert np.abs(fine["V"][::50] - cont["V"][:301]).max() < 1e-3


@pytest.mark.slow
def test_integral_rejects_d_and_pd_does_not():
    kw = dict(d=SECTION7_DISTURBANCE, rtol=1e-6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pid = simulate_continuous(ImplicitPID("paper-sat"), SIGMA0, 6.0, **kw)
        pd = simulate_continuous(ImplicitPID("paper-sat", integral=False), SIGMA0, 6.0, **kw)
    # the integral converges to -d (ubar + d = 0 at rest)
    zI = np.array([pid[n][-1] for n in pid.names if n.startswith("zeta_I")])
    assert zI[2] == pytest.approx(-SECTION7_DISTURBANCE[2], rel=0.02)
    assert abs(pd["z"][-1]) > 20 * abs(pid["z"][-1])


#: Section 7, Eq. (49)-(50): f1 = F sin t, f2 = F * zeta (elementwise), zeta order
F_PAPER = np.array([0.05, 0.05, 0.01, 0.01, 0.01, 0.01, 0, 0, 0, 0, 0.01, 0.01])


def test_perturbations_are_eq49_and_eq50():
    """f1(t, zeta) = F sin t whatever zeta; f2(t, zeta) = F * zeta whatever t."""
    f1, f2 = Perturbation("f1"), Perturbation("f2")
    rng = np.random.default_rng(8)
    for t in (0.0, 0.3, np.pi / 2, 2.0, 7.1):
        z = rng.normal(size=12)
        np.testing.assert_allclose(f1(t, z), F_PAPER * np.sin(t), rtol=1e-15, atol=0)
        np.testing.assert_allclose(f2(t, z), F_PAPER * z, rtol=1e-15, atol=0)
    assert np.all(f1(0.0, z) == 0) and np.all(f2(1.0, np.zeros(12)) == 0)
    with pytest.raises(ValueError, match="kind = 'f3'"):
        Perturbation("f3")


@pytest.mark.parametrize("kind", ["f1", "f2"])
def test_perturbation_adds_F_to_zeta_dot(kind):
    """Eq. (42): zeta_dot = (A + D) zeta + B (ubar + d) + F(t, zeta), F in zeta coordinates
    (NOTES.md: not in sigma_dot). With and without the perturbation, d/dt T(psi) sigma
    along the plant's own sigma_dot (central differences) differs by exactly F."""
    from fmu_qpid.coordinates import sigma_to_zeta
    from toolbox.sim.simulate import make_plant

    c = ImplicitPID("paper-sat")
    d = np.array(SECTION7_DISTURBANCE)
    plain = make_plant(c.params, "paper", d, None)
    pert = make_plant(c.params, "paper", d, Perturbation(kind))
    rng = np.random.default_rng(9)
    for t in (0.4, 1.3, 2.9):
        s = rng.normal(scale=0.3, size=12)
        s[7] = rng.uniform(-np.pi, np.pi)            # psi: T(psi) is not the identity
        s[11] = 0.7                                 # psi_dot: T(psi) moves
        ubar = rng.normal(scale=0.05, size=4)

        def zeta_dot(f, h=1e-6):
            sd = f(t, s, ubar)
            return (sigma_to_zeta(s + h * sd) - sigma_to_zeta(s - h * sd)) / (2 * h)
        F = F_PAPER * (np.sin(t) if kind == "f1" else sigma_to_zeta(s))
        np.testing.assert_allclose(zeta_dot(pert) - zeta_dot(plain), F, rtol=0, atol=1e-8)


def test_perturbations_in_the_closed_loop():
    """Section 7: under f1 x, y stay within +-0.0215 after about 3 s (and keep moving: the
    band is ~100 times the unperturbed loop's), under f2 the loop converges before 3.5 s.
    The paper shows the first K in continuous time (qpid reproduce checks that); here the
    second K under a 10 ms hold (its safe sample time is 32 ms) keeps the same bounds."""
    def run(p):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return simulate_sampled(ImplicitPID("paper-sat"), SIGMA0, 6.0, 1e-2,
                                    d=SECTION7_DISTURBANCE, perturbation=p)

    def band(r):
        late = r.t >= 3.0
        return max(np.abs(r["x"][late]).max(), np.abs(r["y"][late]).max())

    none, f1, f2 = run(None), run(Perturbation("f1")), run(Perturbation("f2"))
    assert band(f1) <= 0.0215 and band(f1) > 30 * band(none)
    assert settling_time(f1) is None
    assert settling_time(f2) is not None and settling_time(f2) <= 3.5
    assert settling_time(none) is not None and settling_time(none) <= 3.5


def test_delayed_actuator_lags_the_command():
    c = ImplicitPID("paper-sat")
    res = simulate_continuous(c, SIGMA0, 0.05, d=SECTION7_DISTURBANCE, actuator=Actuator())
    # before tau = 10 ms the actuator has received nothing: ubar_applied = 0, hover thrust
    early = res.t < 0.0099
    assert np.allclose(res["ubar_a_z"][early], 0.0)
    assert not np.allclose(res["ubar_a_z"][res.t > 0.03], 0.0)


def test_result_csv_and_structured_roundtrip(tmp_path):
    c = ImplicitPID("paper-sat")
    res = simulate_sampled(c, SIGMA0, 0.05, 1e-3)
    res.to_csv(tmp_path / "r.csv")
    back = Result.from_csv(tmp_path / "r.csv")
    np.testing.assert_allclose(back.t, res.t)
    np.testing.assert_allclose(back["x"], res["x"], rtol=1e-11)     # CSV's %.12g: <= 5e-12
    s = res.to_structured()
    assert s.dtype.names[0] == "time" and "psi_dot" in s.dtype.names
    with pytest.raises(KeyError, match="no signal"):
        res["nope"]


def test_settling_time_definition():
    t = np.linspace(0, 1, 11)
    sig = {n: np.zeros(11) for n in ("x", "y", "z", "psi")}
    sig["x"][:4] = 0.5
    assert settling_time(Result(t, sig)) == pytest.approx(0.4)
    sig["z"][-1] = 0.5
    assert settling_time(Result(t, sig)) is None


def test_bad_inputs():
    c = ImplicitPID("paper-sat")
    with pytest.raises(ValueError, match="sigma0"):
        simulate_continuous(c, SIGMA0[:5], 1.0)
    with pytest.raises(ValueError, match="t_end"):
        simulate_continuous(c, SIGMA0, -1.0)
    with pytest.raises(ValueError, match="dt"):
        simulate_sampled(c, SIGMA0, 1.0, 0.0)


def test_closed_loop_jacobian_matches_finite_differences():
    """The law part of the Jacobian is analytic (dV/dzeta from Eq. 27); against
    central differences of the full right-hand side, sigma rows, every column
    but psi (T(psi) is frozen there)."""
    from fmu_qpid.coordinates import sigma_to_zeta
    from fmu_qpid.dynamics import rhs as plant_rhs
    from fmu_qpid.homogeneous import solve_V
    from toolbox.sim.simulate import _plant_input, closed_loop_jacobian, make_plant

    c = ImplicitPID("paper-pid")
    X = np.concatenate([SIGMA0 * 0.7, [0.01, -0.02, 0.1, 0.03]])
    p = c.params

    plant = make_plant(p, "paper", np.zeros(4), None)

    def f(X):
        law = c.law(c.zeta(X[:12]), X[12:])
        return np.concatenate([plant_rhs(0.0, X[:12], _plant_input(p, law.ubar, X[:12]), p),
                               law.zeta_I_dot])

    J = closed_loop_jacobian(c, plant, 0.0, X)
    Jfd = np.empty((16, 16))
    for j in range(16):
        h = 1e-6 * max(1.0, abs(X[j]))
        e = np.zeros(16); e[j] = h
        Jfd[:, j] = (f(X + e) - f(X - e)) / (2 * h)
    cols = [j for j in range(16) if j != 7]
    scale = np.abs(Jfd[:12, cols]).max()
    assert np.abs(J[:12, cols] - Jfd[:12, cols]).max() < 1e-5 * scale
    # The integral rows hold the frozen-denominator approximation of Eq. (31): the
    # derivative of -q^-1 B^T P y(zeta) / den with den = y^T (PH + HP) y held at its value
    # here (central differences of that, written out with numpy: 1e-11 measured) ...
    d = c.design
    Hm = np.diag(d.weights)

    def parts(s):
        z = sigma_to_zeta(s)
        y = z / solve_V(z, d.P) ** d.weights
        return -(d.B.T @ d.P @ y) / d.q, y @ (d.P @ Hm + Hm @ d.P) @ y

    den0 = parts(X[:12])[1]
    Jfrozen = np.empty((4, 12))
    for j in range(12):
        h = 1e-6 * max(1.0, abs(X[j]))
        e = np.zeros(12); e[j] = h
        Jfrozen[:, j] = (parts(X[:12] + e)[0] - parts(X[:12] - e)[0]) / (2 * h * den0)
    c12 = [j for j in range(12) if j != 7]
    assert np.abs(J[12:, c12] - Jfrozen[:, c12]).max() < 1e-6 * np.abs(Jfrozen[:, c12]).max()
    # ... so against the full derivative it misses the denominator's own variation: 23 % of
    # the largest entry at this state (measured; 11-28 % over states of both designs)
    full = np.abs(Jfd[12:, :12]).max()
    assert 0.1 * full < np.abs(J[12:, :12] - Jfd[12:, :12]).max() < 0.3 * full
