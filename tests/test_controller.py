"""The implicit PD / PID / saturated controller (Eq. 30, 31, 53)."""

import math

import numpy as np
import pytest

from fmu_qpid.controller import ControllerState, ImplicitPID
from fmu_qpid.coordinates import dilation, sigma_to_zeta
from fmu_qpid.dynamics import inputs_from_rotor_speeds
from fmu_qpid.homogeneous import solve_V
from fmu_qpid.params import SECTION7_SIGMA0

SIGMA0 = np.array(SECTION7_SIGMA0)


@pytest.fixture(params=["paper-pid", "paper-sat"])
def ctrl(request):
    return ImplicitPID(request.param)


def reference_law(design, sigma, zeta_I, sat=None):
    """Eq. (30)/(53) written out with dense numpy matrices."""
    zeta = sigma_to_zeta(sigma)
    V = solve_V(zeta, design.P)
    Vu = V if sat is None else min(max(V, sat[0]), sat[1])
    y = dilation(1 / Vu) @ zeta
    ubar = design.K @ y + zeta_I
    PH = design.P @ np.diag(design.weights) + np.diag(design.weights) @ design.P
    zdot = -design.B.T @ design.P @ y / design.q / (y @ PH @ y)
    return ubar, zdot, V


def test_law_matches_dense_reference(ctrl):
    rng = np.random.default_rng(3)
    d = ctrl.design
    for _ in range(20):
        sigma = SIGMA0 * rng.uniform(0.01, 2) + rng.normal(scale=0.01, size=12)
        zI = rng.normal(scale=0.1, size=4)
        law = ctrl.law(ctrl.zeta(sigma), zI)
        ub, zd, V = reference_law(d, sigma, zI, ctrl.saturation)
        # relative to the size of the terms summed, not per component (a component of
        # K y + zeta_I can cancel); V from two solves, each to solve_V's stated 1e-12,
        # moves y = D_r(1/V) zeta by r 2e-12 <= 8e-12 (weights r <= 4)
        Vu = V if ctrl.saturation is None else min(max(V, ctrl.saturation[0]), ctrl.saturation[1])
        size = np.abs(d.K) @ (np.abs(sigma_to_zeta(sigma)) / Vu ** d.weights) + np.abs(zI)
        assert np.all(np.abs(np.subtract(law.ubar, ub)) <= 1e-11 * size)
        np.testing.assert_allclose(law.zeta_I_dot, zd, rtol=0, atol=1e-10 * np.abs(zd).max())
        assert law.V == pytest.approx(V, rel=2e-12)


#: at sigma0 the first K asks for more yaw torque than any rotor gives; the second fits
SATURATED_AT_SIGMA0 = {"paper-pid": True, "paper-sat": False}


def test_step_outputs_physical_inputs(ctrl):
    """u1 = m (ubar_3 + g) / (cos phi cos theta), tau = (ubar_1, ubar_2, ubar_4); the rotor
    speeds give back (u1, tau) when none is clipped, and a clipped one sits at a limit."""
    cmd = ctrl.step(0.0, SIGMA0)
    p = ctrl.params
    u1 = p.mass * (cmd.ubar[2] + p.g) / (math.cos(SIGMA0[4]) * math.cos(SIGMA0[5]))
    assert cmd.u1 == pytest.approx(u1)
    assert cmd.tau == (cmd.ubar[0], cmd.ubar[1], cmd.ubar[3])
    assert all(p.rpm_min <= w <= p.rpm_max for w in cmd.rotor_rpm)
    assert cmd.saturated is SATURATED_AT_SIGMA0[ctrl.design.name]
    if cmd.saturated:
        assert any(w in (p.rpm_min, p.rpm_max) for w in cmd.rotor_rpm)
        assert not np.allclose(inputs_from_rotor_speeds(np.array(cmd.rotor_rpm), p),
                               [cmd.u1, *cmd.tau], rtol=1e-3)
    else:
        np.testing.assert_allclose(inputs_from_rotor_speeds(np.array(cmd.rotor_rpm), p),
                                   [cmd.u1, *cmd.tau], rtol=1e-9)


def test_integral_advances_by_euler_and_state_roundtrip():
    c = ImplicitPID("paper-pid")
    c.step(0.0, SIGMA0)
    rate = c.state.zeta_I_dot
    saved = c.state
    c.step(0.01, SIGMA0)
    np.testing.assert_allclose(c.state.zeta_I, 0.01 * np.array(rate))
    after = c.step(0.02, SIGMA0)
    c.state = saved                     # roll back two steps
    c.step(0.01, SIGMA0)
    again = c.step(0.02, SIGMA0)
    assert again == after
    c.state = ControllerState.from_dict(saved.to_dict())
    assert c.state == saved


def test_nan_measurement_raises_and_keeps_state():
    c = ImplicitPID("paper-sat")
    c.step(0.0, SIGMA0)
    before = c.state
    bad = SIGMA0.copy(); bad[3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        c.step(0.001, bad)
    bad[3] = np.inf
    with pytest.raises(ValueError, match="non-finite"):
        c.step(0.001, bad)
    assert c.state == before
    with pytest.raises(ValueError, match=r"sigma = \[.*\]: expected 12 finite numbers"):
        c.step(0.001, SIGMA0[:11])


def test_time_going_backwards_is_refused():
    c = ImplicitPID("paper-sat")
    c.step(1.0, SIGMA0)
    with pytest.raises(ValueError, match="before the previous step"):
        c.step(0.5, SIGMA0)


def test_pd_has_no_integral():
    c = ImplicitPID("paper-pid", integral=False)
    c.step(0.0, SIGMA0)
    c.step(0.1, SIGMA0)
    assert c.state.zeta_I == (0.0, 0.0, 0.0, 0.0)


def test_saturation_bounds_V_used():
    c = ImplicitPID("paper-sat")
    small = SIGMA0 * 1e-3
    law = c.law(c.zeta(small), (0, 0, 0, 0))
    assert law.V < 0.2 and law.V_used == 0.2
    big = SIGMA0 * 30
    law = c.law(c.zeta(big), (0, 0, 0, 0))
    assert law.V > 1 and law.V_used == 1.0


def test_outside_certificate_flag():
    c = ImplicitPID("paper-pid")
    assert not c.step(0.0, SIGMA0).outside_certificate      # V(sigma0) <= 1 by the certificate
    c.reset()
    assert c.step(0.0, SIGMA0 * 3).outside_certificate


def test_rotor_saturation_flag():
    c = ImplicitPID("paper-pid")
    # the first K asks for several N m of yaw torque at sigma0: beyond any rotor
    cmd = c.step(0.0, SIGMA0)
    assert cmd.saturated
    c2 = ImplicitPID("paper-sat")
    assert not c2.step(0.0, SIGMA0 * 1e-3).saturated


def test_setpoint_is_an_offset_and_psi_uses_measurement():
    c = ImplicitPID("paper-sat")
    ref = (0.5, -0.2, 1.0, 0.3)
    sigma = SIGMA0.copy()
    shifted = sigma.copy()
    for i, v in zip((0, 1, 6, 7), ref):
        shifted[i] += v
    z_ref = c.zeta(shifted, ref)
    # R(psi) uses the measured psi (shifted[7]), not the yaw error
    psi = shifted[7]
    s, co = math.sin(psi), math.cos(psi)
    np.testing.assert_allclose(z_ref[0:2], [s * sigma[0] - co * sigma[1], co * sigma[0] + s * sigma[1]])
    assert z_ref[7] == pytest.approx(sigma[7])


def test_zero_state_gives_zero_command_and_no_integration():
    c = ImplicitPID("paper-pid")
    law = c.law([0.0] * 12, (0.1, 0.2, 0.3, 0.4))
    assert law.V == 0 and law.ubar == (0.1, 0.2, 0.3, 0.4) and law.zeta_I_dot == (0, 0, 0, 0)


def test_bad_options():
    with pytest.raises(ValueError, match="saturation"):
        ImplicitPID("paper-pid", saturation=(1.0, 0.2))
    with pytest.raises(ValueError, match="V_floor"):
        ImplicitPID("paper-pid", V_floor=-1)
    with pytest.raises(ValueError, match="ki_denominator"):
        ImplicitPID("paper-pid", ki_denominator="x")


def dense_law(c, z, zI):
    """Eq. (30)/(53) written out with dense numpy (the reference of the runtime's law):
    y = D_r(1/V_used) zeta, ubar = K y + zeta_I, zeta_I_dot = -q^-1 B^T P y / den with den
    = y^T (PH + HP) y at the implicit V, or at the saturated one (NOTES.md's reading)."""
    d = c.design
    z = np.array(z, dtype=float)
    V = float(solve_V(z, d.P))
    if c.saturation is not None:
        Vu = min(max(V, c.saturation[0]), c.saturation[1])
    else:
        Vu = max(V, c.V_floor or 0.0)
    H = np.diag(d.weights)
    y = z / Vu ** d.weights
    ub = d.K @ y + np.array(zI)
    y_den = z / V ** d.weights if (c.saturation is None or c.ki_denominator == "implicit") else y
    den = y_den @ (d.P @ H + H @ d.P) @ y_den
    zdot = -(d.B.T @ d.P @ y) / (d.q * den) if c.integral else np.zeros(4)
    return V, Vu, ub, zdot


@pytest.mark.parametrize("kw", [{}, {"V_floor": 0.05}, {"saturation": (0.2, 1.0)},
                                {"saturation": (0.2, 1.0), "ki_denominator": "implicit"},
                                {"integral": False}])
def test_law_matches_the_dense_formula(kw):
    """The runtime's law (coefficients of the V polynomial and the weight-grouped parts
    of K y, B^T P y from two mat-vecs; D_r(1/V) as powers of 1/V on floats) against the
    dense formula, below, inside and above (V_a, V_b) = (0.2, 1); and the general path
    (any array dtype) against the same."""
    c = ImplicitPID("paper-pid", **kw)
    general = ImplicitPID("paper-pid", **kw)
    general._forms = None          # the path for any weights: y = D_r(1/V) zeta, then K y, P y
    d = c.design
    rng = np.random.default_rng(7)
    V0 = None
    for scale in (1e-3, 0.05, 0.3, 1.0, 30.0):
        for _ in range(5):
            z = c.zeta(SIGMA0 * scale * rng.uniform(0.5, 1.5, 12))
            zI = tuple(rng.normal(scale=0.1, size=4))
            V, Vu, ub, zdot = dense_law(c, z, zI)
            for law in (c.law(z, zI, V0), general.law(z, zI)):
                assert law.V == pytest.approx(V, rel=2e-12)     # two solves, 1e-12 each
                assert law.V_used == pytest.approx(Vu, rel=2e-12)
                y = np.abs(np.array(z)) / Vu ** d.weights
                size = np.abs(d.K) @ y + np.abs(zI)   # the size of the terms summed
                # V to 2e-12 moves y = D_r(1/V) zeta by r 2e-12 <= 8e-12 (weights r <= 4)
                assert np.all(np.abs(np.subtract(law.ubar, ub)) <= 1e-11 * size)
                np.testing.assert_allclose(law.zeta_I_dot, zdot, rtol=0,
                                           atol=1e-10 * max(np.abs(zdot).max(), 1e-300))
            V0 = V


def test_zero_state_with_saturation_or_floor():
    """At zeta = 0 exactly the saturated law and the floored one hold the
    integral and add nothing (K_I's 0/0 is not evaluated), on both paths."""
    for c in (ImplicitPID("paper-sat"), ImplicitPID("paper-pid", V_floor=0.05)):
        law = c.law([0.0] * 12, (0.1, 0.2, 0.3, 0.4))
        assert law.V == 0 and law.ubar == (0.1, 0.2, 0.3, 0.4) and law.zeta_I_dot == (0, 0, 0, 0)
        c._forms = None            # (the general path)
        assert c.law(np.zeros(12), (0.1, 0.2, 0.3, 0.4)) == law
        c._forms = ImplicitPID(c.design)._forms
        cmd = c.step(0.0, np.zeros(12))
        assert cmd.V == 0 and cmd.ubar == (0.0, 0.0, 0.0, 0.0)
