"""Tests of fmu_qpid.dynamics: Eq. (17), the Euler-Lagrange model, rotor mixing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fmu_qpid import dynamics as dyn
from fmu_qpid.coordinates import rotation
from fmu_qpid.params import QuadrotorParams

P = QuadrotorParams()
MODELS = ("paper", "rigid_body")
ROT = [8, 9, 11]          # phi_dot, theta_dot, psi_dot in sigma
ANG = [4, 5, 7]           # phi, theta, psi in sigma


def hover_input(params=P):
    return np.array([params.mass * params.g, 0.0, 0.0, 0.0])


def random_states(rng, n, angle=0.5, rate=2.0):
    s = rng.normal(size=(n, 12))
    s[:, ANG] = rng.uniform(-angle, angle, size=(n, 3))
    s[:, ROT] = rng.uniform(-rate, rate, size=(n, 3))
    return s


# ---------------------------------------------------------------------------
# equilibrium, ordering, disturbance
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("model", MODELS)
def test_hover_is_an_equilibrium(model):
    ds = dyn.rhs(0.0, np.zeros(12), hover_input(), P, model=model)
    assert ds.shape == (12,)
    np.testing.assert_allclose(ds, 0.0, atol=1e-15)
    # and a hover at another position and heading is one too
    s = np.zeros(12)
    s[[0, 1, 6, 7]] = (1.0, -2.0, 3.0, 0.7)
    np.testing.assert_allclose(dyn.rhs(0.0, s, hover_input(), P, model=model), 0.0, atol=1e-14)


@pytest.mark.parametrize("model", MODELS)
def test_hover_with_disturbance_compensated(model):
    d = np.array([0.1, -0.2, 0.65, 0.05])
    u = np.array([P.mass * (P.g - d[2]), -d[0], -d[1], -d[3]])
    np.testing.assert_allclose(dyn.rhs(0.0, np.zeros(12), u, P, model=model, disturbance=d),
                               0.0, atol=1e-14)
    # uncompensated: d enters as B d with B = diag(1/Ixx, 1/Iyy, 1, 1/Izz)
    ds = dyn.rhs(0.0, np.zeros(12), hover_input(), P, model=model, disturbance=d)
    expected = np.zeros(12)
    expected[8:] = d * np.array([1 / P.Ixx, 1 / P.Iyy, 1.0, 1 / P.Izz])
    np.testing.assert_allclose(ds, expected, rtol=1e-13, atol=1e-14)


@pytest.mark.parametrize("model", MODELS)
def test_kinematic_rows_follow_sigma_order(model):
    s = np.zeros(12)
    s[[2, 3, 8, 9, 10, 11]] = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)   # vx vy phid thd vz psid
    ds = dyn.rhs(0.0, s, hover_input(), P, model=model)
    # dx = vx, dy = vy, dphi = phi_dot, dtheta = theta_dot, dz = vz, dpsi = psi_dot
    np.testing.assert_array_equal(ds[[0, 1, 4, 5, 6, 7]], [1.0, 2.0, 3.0, 4.0, 5.0, 6.0])


# ---------------------------------------------------------------------------
# Eq. (17)
# ---------------------------------------------------------------------------

def test_eq17_hand_numbers():
    phi, theta, psi = 0.1, -0.2, 0.3
    u = np.array([12.0, 0.01, -0.02, 0.003])
    s = np.zeros(12)
    s[ANG] = (phi, theta, psi)
    ds = dyn.rhs_paper(0.0, s, u, P)
    # by hand: cos .1 = .995004165, sin .1 = .099833417, cos .2 = .980066578,
    # sin -.2 = -.198669331, cos .3 = .955336489, sin .3 = .295520207; u1/m = 11.214953271
    a = 12.0 / 1.07
    cph, sph, cth, sth, cps, sps = .995004165, .099833417, .980066578, -.198669331, .955336489, .295520207
    xdd = a * (cph * sth * cps + sph * sps)
    ydd = a * (cph * sth * sps - sph * cps)
    zdd = a * cph * cth - 9.8
    # reference values, to 5 decimals, from the rounded trigonometric values above
    assert xdd == pytest.approx(-1.78705, abs=2e-5)
    assert ydd == pytest.approx(-1.72477, abs=2e-5)
    assert zdd == pytest.approx(1.13649, abs=2e-5)
    np.testing.assert_allclose(ds[[2, 3, 10]], [xdd, ydd, zdd], rtol=1e-7)
    np.testing.assert_allclose(ds[[8, 9, 11]], [0.01 / 6.85e-3, -0.02 / 6.62e-3, 0.003 / 1.29e-2],
                               rtol=1e-12)


def test_eq17_equals_zyx_rotation_of_thrust_in_flu_frame():
    """Eq. (17) = R_z(psi) R_y(theta) R_x(phi) (0, 0, u1/m) - g e3 (module docstring)."""
    rng = np.random.default_rng(1)

    def Rx(a):
        return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])

    def Ry(a):
        return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])

    def Rz(a):
        return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])

    for _ in range(20):
        s = random_states(rng, 1, angle=1.2)[0]
        u1 = rng.uniform(0, 30)
        acc = Rz(s[7]) @ Ry(s[5]) @ Rx(s[4]) @ np.array([0, 0, u1 / P.mass]) - [0, 0, P.g]
        ds = dyn.rhs_paper(0.0, s, [u1, 0, 0, 0], P)
        np.testing.assert_allclose(ds[[2, 3, 10]], acc, rtol=1e-12, atol=1e-12)


def test_eq17_small_angles():
    eps = 1e-4
    s = np.zeros(12)
    s[4], s[5] = eps, -2 * eps                      # psi = 0
    ds = dyn.rhs_paper(0.0, s, hover_input(), P)
    # xdd ~ g theta, ydd ~ -g phi, zdd ~ 0 to first order
    np.testing.assert_allclose(ds[[2, 3]], [P.g * (-2 * eps), -P.g * eps], rtol=1e-6)
    assert abs(ds[10]) < 1e-6


def test_eq17_yaw_rotation_identity():
    rng = np.random.default_rng(2)
    for _ in range(20):
        s = random_states(rng, 1, angle=1.0)[0]
        s[7] = rng.uniform(-math.pi, math.pi)
        u1 = rng.uniform(1, 25)
        ds = dyn.rhs_paper(0.0, s, [u1, 0.0, 0.0, 0.0], P)
        phi, theta = s[4], s[5]
        expected = (u1 / P.mass) * rotation(s[7]) @ np.array([math.sin(phi), math.cos(phi) * math.sin(theta)])
        np.testing.assert_allclose(ds[[2, 3]], expected, rtol=1e-12, atol=1e-13)


def test_thrust_from_ubar():
    assert dyn.thrust_from_ubar(0.0, 0.0, 0.0, P) == pytest.approx(P.mass * P.g, rel=1e-15)
    rng = np.random.default_rng(3)
    for _ in range(10):
        a = rng.uniform(-3, 3)
        phi, theta = rng.uniform(-0.5, 0.5, size=2)
        u1 = dyn.thrust_from_ubar(a, phi, theta, P)
        s = np.zeros(12)
        s[4], s[5] = phi, theta
        # the thrust realises the commanded vertical acceleration through Eq. (17)
        assert dyn.rhs_paper(0.0, s, [u1, 0, 0, 0], P)[10] == pytest.approx(a, abs=1e-12)
    arr = dyn.thrust_from_ubar(np.array([0.0, 1.0]), np.array([0.0, 0.2]), 0.1, P)
    assert arr.shape == (2,)
    with pytest.raises(ValueError, match="cos"):
        dyn.thrust_from_ubar(0.0, math.pi / 2 + 0.1, 0.0, P)


# ---------------------------------------------------------------------------
# batching
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("model", MODELS)
def test_batched_equals_rowwise(model):
    rng = np.random.default_rng(4)
    S = random_states(rng, 7)
    U = rng.normal(size=(7, 4)) + hover_input()
    D = rng.normal(size=(7, 4)) * 0.1
    f = dyn.rhs_paper if model == "paper" else dyn.rhs_rigid_body
    out = f(0.0, S, U, P)
    assert out.shape == (7, 12)
    rows = np.array([f(0.0, s, u, P) for s, u in zip(S, U)])
    np.testing.assert_allclose(out, rows, rtol=1e-14, atol=1e-14)
    # broadcasting a single input and a per-row disturbance
    out = f(0.0, S, U[0], P, disturbance=D)
    rows = np.array([f(0.0, s, U[0], P, disturbance=d) for s, d in zip(S, D)])
    np.testing.assert_allclose(out, rows, rtol=1e-14, atol=1e-14)
    out = f(0.0, S[0], U, P)
    assert out.shape == (7, 12)
    np.testing.assert_allclose(out, np.array([f(0.0, S[0], u, P) for u in U]), rtol=1e-14, atol=1e-14)


# ---------------------------------------------------------------------------
# Euler-Lagrange rotational model
# ---------------------------------------------------------------------------

def test_rigid_body_matches_paper_at_level_attitude_and_zero_rates():
    rng = np.random.default_rng(5)
    for _ in range(5):
        s = np.zeros(12)
        s[[0, 1, 2, 3, 6, 7, 10]] = rng.normal(size=7)     # psi free: J does not depend on it
        u = hover_input() + rng.normal(size=4) * [1, 0.01, 0.01, 0.01]
        rb = dyn.rhs_rigid_body(0.0, s, u, P)
        np.testing.assert_allclose(rb[ROT], u[1:] / P.inertia, rtol=1e-13)
        np.testing.assert_allclose(rb, dyn.rhs_paper(0.0, s, u, P), rtol=1e-13, atol=1e-14)
    # away from level attitude with rates they differ (the Coriolis term is not zero)
    s = random_states(rng, 1)[0]
    assert not np.allclose(dyn.rhs_rigid_body(0, s, hover_input(), P)[ROT],
                           dyn.rhs_paper(0, s, hover_input(), P)[ROT])


def _casadi_eta_dd():
    """eta_dd(eta, eta_dot, tau) from the Euler-Lagrange equations of L = 1/2 eta_dot^T J eta_dot."""
    ca = pytest.importorskip("casadi")
    eta = ca.SX.sym("eta", 3)
    ed = ca.SX.sym("ed", 3)
    tau = ca.SX.sym("tau", 3)
    ph, th = eta[0], eta[1]
    W = ca.vertcat(
        ca.horzcat(1, 0, -ca.sin(th)),
        ca.horzcat(0, ca.cos(ph), ca.sin(ph) * ca.cos(th)),
        ca.horzcat(0, -ca.sin(ph), ca.cos(ph) * ca.cos(th)),
    )
    inertia = ca.diag(ca.vertcat(P.Ixx, P.Iyy, P.Izz))
    L = 0.5 * ca.mtimes([ed.T, W.T, inertia, W, ed])
    dL_ded = ca.gradient(L, ed)
    dL_deta = ca.gradient(L, eta)
    M = ca.jacobian(dL_ded, ed)          # d^2 L / d eta_dot^2 (= J)
    N = ca.jacobian(dL_ded, eta)         # d^2 L / d eta_dot d eta
    # d/dt(dL/d eta_dot) - dL/d eta = tau, d/dt(dL/d eta_dot) = N eta_dot + M eta_dd
    edd = ca.solve(M, tau - ca.mtimes(N, ed) + dL_deta)
    return ca.Function("edd", [eta, ed, tau], [edd]), ca.Function("J", [eta], [M])


def test_rigid_body_coriolis_against_casadi():
    edd_fn, J_fn = _casadi_eta_dd()
    rng = np.random.default_rng(6)
    for _ in range(50):
        s = random_states(rng, 1, angle=1.2, rate=3.0)[0]
        u = hover_input() + rng.normal(size=4) * [1, 0.02, 0.02, 0.02]
        d = rng.normal(size=4) * 0.1
        ref = np.asarray(edd_fn(s[ANG], s[ROT], u[1:] + d[[0, 1, 3]])).ravel()
        got = dyn.rhs_rigid_body(0.0, s, u, P, disturbance=d)[ROT]
        np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())
        # the matrix helpers agree with casadi's J and with the inline Coriolis term
        np.testing.assert_allclose(dyn.euler_inertia(s[4], s[5], P), np.asarray(J_fn(s[ANG])),
                                   rtol=1e-12, atol=1e-16)
        J = dyn.euler_inertia(s[4], s[5], P)
        via_matrix = np.linalg.solve(J, u[1:] + d[[0, 1, 3]] - dyn.coriolis_vector(s[ANG], s[ROT], P))
        np.testing.assert_allclose(via_matrix, ref, rtol=1e-9, atol=1e-10 * np.abs(ref).max())


def test_rigid_body_torque_free_conserves_rotational_energy():
    solve_ivp = pytest.importorskip("scipy.integrate").solve_ivp
    s0 = np.zeros(12)
    s0[ANG] = (0.3, -0.4, 0.2)
    s0[ROT] = (1.5, -1.0, 2.0)
    u = np.array([P.mass * P.g, 0.0, 0.0, 0.0])

    def energy_drift(f):
        sol = solve_ivp(lambda t, s: f(t, s, u, P), (0.0, 5.0), s0, method="DOP853",
                        rtol=1e-11, atol=1e-12, dense_output=False)
        assert sol.success
        E = dyn.rotational_energy(sol.y.T, P)
        E0 = dyn.rotational_energy(s0, P)
        assert E0 > 0
        # the attitude actually moves through a range of J(eta)
        assert np.ptp(sol.y[4]) > 0.3 and np.ptp(sol.y[5]) > 0.3
        return np.max(np.abs(E - E0)) / E0

    assert energy_drift(dyn.rhs_rigid_body) < 1e-8
    # the check can fail: the paper model (eta_dd = tau/I) does not conserve 1/2 eta_dot^T J eta_dot
    assert energy_drift(dyn.rhs_paper) > 1e-3


# ---------------------------------------------------------------------------
# rotor mixing
# ---------------------------------------------------------------------------

def test_mixing_matrix_from_geometry():
    """Build M from r_i x f_i e3 and the spin directions, independently of the formula."""
    k, c = P.k_thrust, P.c_drag
    pos = [(+P.L_pitch, -P.L_roll), (-P.L_pitch, +P.L_roll), (+P.L_pitch, +P.L_roll), (-P.L_pitch, -P.L_roll)]
    spin_ccw = [True, True, False, False]
    M = np.zeros((4, 4))
    for i, ((x, y), ccw) in enumerate(zip(pos, spin_ccw)):
        torque = np.cross([x, y, 0.0], [0.0, 0.0, k])      # per unit omega^2
        M[:, i] = [k, torque[0], torque[1], -c if ccw else c]
    np.testing.assert_allclose(dyn.mixing_matrix(P), M, rtol=1e-15, atol=0)


def test_mixing_round_trip():
    rng = np.random.default_rng(7)
    for _ in range(200):
        w = rng.uniform(P.rpm_min + 100, P.rpm_max - 100, size=4)
        u = dyn.inputs_from_rotor_speeds(w, P)
        rpm, sat = dyn.rotor_speeds(u, P)
        assert not sat
        assert isinstance(sat, bool)
        np.testing.assert_allclose(rpm, w, rtol=1e-9)
    # and the other way round
    u = np.array([P.mass * P.g * 1.2, 0.05, -0.04, 0.02])
    rpm, sat = dyn.rotor_speeds(u, P)
    assert not sat
    np.testing.assert_allclose(dyn.inputs_from_rotor_speeds(rpm, P), u, rtol=1e-9, atol=1e-12)
    # batched forward map
    W = rng.uniform(1000, 15000, size=(5, 4))
    # a matrix product against mat-vecs (another summation order): four terms, each at
    # most u1 (tau's are differences, which cancel: per component rtol would not hold)
    one = np.array([dyn.inputs_from_rotor_speeds(w, P) for w in W])
    assert np.all(np.abs(dyn.inputs_from_rotor_speeds(W, P) - one) <= 1e-14 * one[:, :1])


def test_hover_rotor_speeds():
    rpm, sat = dyn.rotor_speeds(hover_input(), P)
    assert not sat
    expected = math.sqrt(P.mass * P.g / (4 * P.k_thrust))
    np.testing.assert_allclose(rpm, expected, rtol=1e-12)
    assert expected == pytest.approx(11657, rel=1e-3)


@pytest.mark.parametrize("u", [
    [1.07 * 9.8, 0.0, 0.0, -1.0],          # large negative yaw torque: CW rotors below zero
    [1.07 * 9.8, 0.0, 0.0, +1.0],          # and positive: CCW rotors below zero
    [-5.0, 0.0, 0.0, 0.0],                 # negative thrust
    [1.07 * 9.8, 3.0, 0.0, 0.0],           # huge roll torque
    [100.0, 0.0, 0.0, 0.0],                # beyond rpm_max
])
def test_saturation(u):
    rpm, sat = dyn.rotor_speeds(np.array(u), P)
    assert sat is True
    assert np.all(np.isfinite(rpm))
    assert np.all(rpm >= P.rpm_min) and np.all(rpm <= P.rpm_max)


def test_saturation_clips_to_both_limits():
    p = QuadrotorParams(rpm_min=2000.0, rpm_max=15000.0)
    rpm, sat = dyn.rotor_speeds([-5.0, 0.0, 0.0, 0.0], p)
    assert sat
    np.testing.assert_allclose(rpm, 2000.0, rtol=1e-15)
    rpm, sat = dyn.rotor_speeds([100.0, 0.0, 0.0, 0.0], p)
    assert sat
    np.testing.assert_allclose(rpm, 15000.0, rtol=1e-15)
    # hover is within these limits; the cache is per params (no stale M^-1 / limits)
    assert not dyn.rotor_speeds(hover_input(p), p)[1]
    heavy = QuadrotorParams(mass=2.0)
    np.testing.assert_allclose(dyn.rotor_speeds(hover_input(heavy), heavy)[0],
                               math.sqrt(2.0 * heavy.g / (4 * heavy.k_thrust)), rtol=1e-12)
    np.testing.assert_allclose(dyn.rotor_speeds(hover_input(), P)[0],
                               math.sqrt(P.mass * P.g / (4 * P.k_thrust)), rtol=1e-12)


@pytest.mark.parametrize("axis, faster", [
    (1, (2, 3)),      # +tau_phi: left rotors
    (2, (2, 4)),      # +tau_theta: rear rotors
    (3, (3, 4)),      # +tau_psi: CW rotors
])
def test_mixing_signs(axis, faster):
    hover = dyn.rotor_speeds(hover_input(), P)[0]
    u = hover_input()
    u[axis] = 0.01
    rpm, sat = dyn.rotor_speeds(u, P)
    assert not sat
    for i in range(1, 5):
        if i in faster:
            assert rpm[i - 1] > hover[i - 1] + 1.0
        else:
            assert rpm[i - 1] < hover[i - 1] - 1.0


def test_mixing_signs_produce_the_expected_motion():
    """+tau_theta from the rotors pitches nose down, which Eq. (17) turns into +x acceleration."""
    u = hover_input()
    u[2] = 0.01
    rpm, _ = dyn.rotor_speeds(u, P)
    ds = dyn.rhs_paper(0.0, np.zeros(12), dyn.inputs_from_rotor_speeds(rpm, P), P)
    assert ds[9] > 0
    s = np.zeros(12)
    s[5] = 0.05
    assert dyn.rhs_paper(0.0, s, hover_input(), P)[2] > 0


def test_rotor_speeds_is_fast():
    import timeit
    u = hover_input() + [0.5, 0.01, -0.01, 0.002]
    dyn.rotor_speeds(u, P)
    n = 2000
    per_call = min(timeit.repeat(lambda: dyn.rotor_speeds(u, P), number=n, repeat=5)) / n
    assert per_call < 50e-6    # a few microseconds in practice; generous for slow CI machines


# ---------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("kwargs, name", [
    (dict(sigma=np.zeros(11)), "sigma"),
    (dict(sigma=np.zeros((2, 3, 12))), "sigma"),
    (dict(sigma=0.0), "sigma"),
    (dict(u=np.zeros(3)), "u"),
    (dict(u=np.zeros((2, 5))), "u"),
    (dict(disturbance=np.zeros(5)), "disturbance"),
])
def test_bad_shapes_name_the_argument(model, kwargs, name):
    args = dict(sigma=np.zeros(12), u=hover_input(), disturbance=None)
    args.update(kwargs)
    with pytest.raises(ValueError, match=rf"^{name} has shape"):
        dyn.rhs(0.0, args["sigma"], args["u"], P, model=model, disturbance=args["disturbance"])


def test_bad_shapes_mixing():
    with pytest.raises(ValueError, match=r"^u has shape .*expected \(4,\)"):
        dyn.rotor_speeds(np.zeros(3), P)
    with pytest.raises(ValueError, match=r"^u has shape"):
        dyn.rotor_speeds(np.zeros((2, 4)), P)
    with pytest.raises(ValueError, match=r"^rpm has shape"):
        dyn.inputs_from_rotor_speeds(np.zeros(5), P)
    with pytest.raises(ValueError, match=r"^eta has shape"):
        dyn.coriolis_vector(np.zeros(2), np.zeros(3), P)
    with pytest.raises(ValueError, match=r"^eta_dot has shape"):
        dyn.coriolis_vector(np.zeros(3), np.zeros(4), P)


def test_unknown_model():
    with pytest.raises(ValueError, match=r"'euler'.*'paper'.*'rigid_body'"):
        dyn.rhs(0.0, np.zeros(12), hover_input(), P, model="euler")


def test_a_turned_over_state_is_named_in_plain_numbers():
    """The refusal gave phi = np.float64(1.53...) (a repr) in compare's rows and the
    tuning records; it names the angles in rad, as numbers."""
    with pytest.raises(dyn.TurnedOverError) as err:
        dyn.thrust_from_ubar(0.0, np.float64(1.6), np.float64(0.1), QuadrotorParams())
    text = str(err.value)
    assert "np.float64" not in text and "phi = 1.6, theta = 0.1 rad" in text
    assert "turned over" in text
