"""synthesize_generic on non-quadrotor plants (examples/design_double_integrator.py).

The example is run once; its designs are re-checked here with numpy from
matrices rebuilt in this file (never from the synthesis' own data), and its
closed loops must settle before Theorem 2's bound V(x0)/gamma.
"""

import runpy
from pathlib import Path

import numpy as np
import pytest

from toolbox.design.lmi import InfeasibleError
from toolbox.design.lmi.synthesis import synthesize_generic

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "design_double_integrator.py"

A_DI = np.array([[0.0, 1.0], [0.0, 0.0]])
B_DI = np.array([[0.0], [1.0]])
R_DI = np.array([2.0, 1.0])


def A_cart(m):
    return np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0 / m], [0.0, 0.0, 0.0]])


B_CART = np.array([[0.0], [0.0], [1.0]])
R_CART = np.array([3.0, 2.0, 1.0])


@pytest.fixture(scope="module")
def example():
    mod = runpy.run_path(str(EXAMPLE))
    return mod, mod["main"](verbose=False)


def check_P_form(A_list, B, r, K, P, gamma):
    """Block (a) in P form on every vertex and (b); returns the worst max eigenvalue of (a)."""
    H = np.diag(r)
    PH = P @ H + H @ P
    assert np.linalg.eigvalsh(0.5 * (P + P.T)).min() > 0
    assert np.linalg.eigvalsh(PH).min() > 0, "P H + H P is not positive definite"
    worst = -np.inf
    for A in A_list:
        Acl = A + B @ K
        M = P @ Acl + Acl.T @ P + gamma * PH
        worst = max(worst, np.linalg.eigvalsh(0.5 * (M + M.T)).max())
    assert worst < 0, f"(a) fails in P form: max eig {worst:.3g}"
    return worst


def V_residual(x, V, P, r):
    """x^T D_r(1/V) P D_r(1/V) x - 1: zero at the implicit V (Eq. 27)."""
    y = (1.0 / V) ** r * np.asarray(x)
    return float(y @ P @ y - 1.0)


def test_double_integrator_design_verifies(example):
    _, out = example
    K, P, gamma = np.asarray(out["K"]), np.asarray(out["P"]), out["gamma"]
    assert K.shape == (1, 2) and P.shape == (2, 2)
    assert out["verified"]
    assert 0 < gamma <= out["gamma_max"]
    check_P_form([A_DI], B_DI, R_DI, K, P, gamma)
    X = np.linalg.inv(P)
    x0 = np.array(out["x0"])
    assert x0 @ P @ x0 <= 1 + 1e-9                      # (f): V(x0) <= 1
    assert X[1, 1] <= 1.5 ** 2 * (1 + 1e-9)             # (c): |x2| <= 1.5 on {V <= 1}
    assert float(K[0] @ X @ K[0]) <= out["u_max"] ** 2 * (1 + 1e-9)  # (e): |u| <= u_max


def test_double_integrator_settles_before_bound(example):
    _, out = example
    P, r = np.asarray(out["P"]), R_DI
    assert abs(V_residual(out["x0"], out["V0"], P, r)) < 1e-9
    assert out["V0"] <= 1 + 1e-9
    ts, T = out["settling_time"], out["T_bound"]
    assert ts is not None, "the closed loop did not settle within 1.5 V(x0)/gamma"
    assert ts <= T * 1.01 + 1e-2, f"settled at {ts:.3f} s, after V(x0)/gamma = {T:.3f} s"
    assert T <= 1 / out["gamma"] + 1e-9
    # the settling happens above the V floor: it measures the implicit law itself
    mod, _ = example
    assert out["V_at_settling"] > mod["V_FLOOR"]


def test_double_integrator_input_bound(example):
    _, out = example
    assert out["max_abs_u"] <= out["u_max"] * (1 + 1e-6)
    assert np.abs(out["max_abs_x"][1]) <= 1.5 * (1 + 1e-6)


def test_cart_uncertain_mass(example):
    _, out = example
    c = out["cart"]
    K, P, gamma = np.asarray(c["K"]), np.asarray(c["P"]), c["gamma"]
    assert K.shape == (1, 3)
    # both mass vertices, and a few masses between them (convexity in 1/m)
    masses = [0.5, 2.0, 0.7, 1.0, 1.3, 1.8]
    check_P_form([A_cart(m) for m in masses], B_CART, R_CART, K, P, gamma)
    ts, T = c["settling_time"], c["T_bound"]
    assert ts is not None and ts <= T * 1.01 + 1e-2, (ts, T)
    assert c["max_abs_u"] <= c["u_max"] * (1 + 1e-6)
    assert c["max_abs_x"][1] <= 1.0 * (1 + 1e-6) and c["max_abs_x"][2] <= 2.0 * (1 + 1e-6)


def test_example_prints(capsys):
    mod = runpy.run_path(str(EXAMPLE))
    # printing path only, on the cheap plant: one design, one simulation
    A_list, B, r = mod["double_integrator"]()
    mod["design_and_simulate"]("di", A_list, B, r, (1.0, 0.0), u_max=0.8)
    text = capsys.readouterr().out
    for word in ("gamma_max", "K =", "P =", "settling", "V(x0)/gamma"):
        assert word in text


def test_fixed_gamma():
    res = synthesize_generic([A_DI], B_DI, R_DI, gamma=0.2, x0=(1.0, 0.0))
    assert res.gamma == 0.2 and res.verify()
    check_P_form([A_DI], B_DI, R_DI, res.K, res.P, 0.2)
    with pytest.raises(InfeasibleError, match="infeasible at gamma = 5"):
        synthesize_generic([A_DI], B_DI, R_DI, gamma=5.0, x0=(1.0, 0.0),
                           state_bounds=[(1, 1.5)], input_bounds=[([1.0], 0.64)])


def test_rejects_non_homogeneous():
    A_bad = np.array([[0.0, 1.0], [1.0, 0.0]])  # (2,1) entry: degree -3 for r = (2, 1)
    with pytest.raises(ValueError, match="homogeneous"):
        synthesize_generic([A_DI, A_bad], B_DI, R_DI, x0=(1.0, 0.0))
    with pytest.raises(ValueError, match="homogeneous"):
        synthesize_generic([A_DI], np.array([[1.0], [0.0]]), R_DI, x0=(1.0, 0.0))
    with pytest.raises(ValueError, match="homogeneous"):  # weights swapped
        synthesize_generic([A_DI], B_DI, (1.0, 2.0), x0=(1.0, 0.0))
    with pytest.raises(ValueError, match="shape"):
        synthesize_generic([np.eye(3)], B_DI, R_DI)
