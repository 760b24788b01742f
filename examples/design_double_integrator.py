"""Implicit homogeneous control beyond the quadrotor: design K for your own plant.

    python examples/design_double_integrator.py

The LMIs of Theorem 2 need only vertex matrices A_i, an input matrix B and
dilation weights r with D_r(l) A_i D_r(l)^-1 = l A_i and D_r(l) B = l B
(homogeneity of degree -1). Two course plants:

1. the double integrator x1' = x2, x2' = u, weights r = (2, 1), with
   |x2| <= 1.5 (block c), |u| <= 0.8 (block e: K X K^T <= 0.8^2) and the initial
   state x0 = (1, 0) inside {V <= 1} (block f);
2. a cart on a rail with an uncertain mass m in [0.5, 2] kg, driven through
   its force F whose rate is the input: x1' = x2, x2' = F/m, F' = u, weights
   r = (3, 2, 1). The uncertain gain 1/m sits in A, so the two vertices are
   A(1/m) for m = 0.5 and m = 2 (like the quadrotor's Lemma 1 box); with
   |x2| <= 1 m/s, |F| <= 2 N, |u| <= 5 N/s and x0 = (0.5, 0, 0), simulated
   with m = 1.3 kg.

For each plant the example prints gamma_max, K and P, then simulates the
implicit controller u = K D_r(1/V) x, V = V(x) the implicit Lyapunov function
(the root of x^T D_r(1/V) P D_r(1/V) x = 1), in closed loop. Theorem 2 gives
V' <= -gamma, hence x = 0 at the latest at T = V(x0)/gamma <= 1/gamma.

The floor on V. The gains of u = K D_r(1/V) x grow like V^-r_j as x -> 0, so
the closed loop is not Lipschitz at the settling instant and an adaptive
integrator stalls there. Inside D_r we use max(V, V_FLOOR) with
V_FLOOR = 1e-4: above the floor the law is exactly the implicit one; below it
the law is the linear u = K D_r(1/V_FLOOR) x, whose matrix is similar to
(A_i + B K)/V_FLOOR (Hurwitz by block (a)), so the state keeps converging,
exponentially, at rates ~1/V_FLOOR. The settling time reported is the last
instant at which max |x_j| >= SETTLE_TOL = 1e-3; with V_FLOOR = 1e-4 it is
reached above the floor, so it measures the finite-time law itself (check
"V_at_settling" in the output). The input bound holds with the floor too:
D_r(1/max(V, V_FLOOR)) x lies in {y^T P y <= 1}.
"""

from __future__ import annotations


import numpy as np
from scipy.integrate import solve_ivp

from fmu_qpid.homogeneous import solve_V
from toolbox.design.lmi.synthesis import synthesize_generic

#: Lower saturation of V inside D_r(1/V) (see the module docstring).
V_FLOOR = 1e-4
#: |x_j| below this counts as settled.
SETTLE_TOL = 1e-3


def double_integrator():
    """(A_list, B, weights) of x1' = x2, x2' = u."""
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    return [A], B, (2.0, 1.0)


def cart(masses=(0.5, 2.0)):
    """(A_list, B, weights) of the cart x1' = x2, x2' = F/m, F' = u, one vertex per mass."""
    def A(m):
        return np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0 / m], [0.0, 0.0, 0.0]])
    B = np.array([[0.0], [0.0], [1.0]])
    return [A(m) for m in masses], B, (3.0, 2.0, 1.0)


def implicit_control(K, P, weights, floor=V_FLOOR):
    """x -> (u, V) for u = K D_r(1/max(V, floor)) x."""
    r = np.asarray(weights, dtype=float)

    def control(x):
        V = float(solve_V(np.asarray(x, dtype=float), P, r))
        lam = 1.0 / max(V, floor)
        return K @ (lam ** r * x), V
    return control


def simulate(A, B, K, P, weights, x0, t_end, floor=V_FLOOR, n_eval=4001):
    """Closed loop x' = A x + B u(x) with the implicit law; dense samples of x, u, V."""
    control = implicit_control(K, P, weights, floor)

    def rhs(t, x):
        u, _ = control(x)
        return A @ x + B @ u

    sol = solve_ivp(rhs, (0.0, t_end), np.asarray(x0, dtype=float), method="Radau",
                    rtol=1e-8, atol=1e-10, dense_output=True)
    if not sol.success:
        raise RuntimeError(f"integration failed: {sol.message}")
    t = np.linspace(0.0, t_end, n_eval)
    x = sol.sol(t).T
    uV = [control(xi) for xi in x]
    u = np.array([a for a, _ in uV])
    V = np.array([b for _, b in uV])
    return t, x, u, V


def settling_time(t, x, tol=SETTLE_TOL):
    """The last sample time with max_j |x_j| >= tol (0 if never; None if not settled)."""
    big = np.abs(x).max(axis=1) >= tol
    if big[-1]:
        return None
    if not big.any():
        return 0.0
    return float(t[np.nonzero(big)[0][-1] + 1])


def design_and_simulate(name, A_list, B, weights, x0, *, state_bounds=(), u_max=None,
                        A_true=None, verbose=True):
    """Synthesise (gamma maximised, 5 % back-off), simulate from x0, report."""
    input_bounds = [([1.0], u_max ** 2)] if u_max is not None else []
    res = synthesize_generic(A_list, B, weights, gamma="max", x0=x0,
                             state_bounds=state_bounds, input_bounds=input_bounds)
    K, P, gamma = res.K, res.P, res.gamma
    V0 = float(solve_V(np.asarray(x0, dtype=float), P, np.asarray(weights, dtype=float)))
    T_bound = V0 / gamma
    A_sim = A_list[0] if A_true is None else A_true
    t, x, u, V = simulate(A_sim, B, K, P, weights, x0, 1.5 * T_bound)
    ts = settling_time(t, x)
    V_at = None if ts is None else float(np.interp(ts, t, V))
    out = {"name": name, "gamma": gamma, "gamma_max": res.gamma_max, "K": K, "P": P,
           "weights": tuple(weights), "x0": tuple(x0), "V0": V0, "T_bound": T_bound,
           "settling_time": ts, "V_at_settling": V_at, "max_abs_u": float(np.abs(u).max()),
           "u_max": u_max, "max_abs_x": np.abs(x).max(axis=0), "verified": res.verify(),
           "A_list": [np.asarray(A) for A in A_list], "B": np.asarray(B), "A_sim": A_sim}
    if verbose:
        np.set_printoptions(precision=4, suppress=False)
        print(f"== {name}")
        print(f"gamma_max = {res.gamma_max:.5g}, used gamma = {gamma:.5g} "
              f"(1/gamma = {1 / gamma:.3g} s); blocks verified with numpy: {out['verified']}")
        print(f"K = {K}")
        print(f"P =\n{P}")
        st = "not within the run" if ts is None else f"{ts:.3f} s"
        print(f"V(x0) = {V0:.4g}: settling (max |x_j| < {SETTLE_TOL:g}) at {st}, "
              f"Theorem 2's bound V(x0)/gamma = {T_bound:.3f} s (V floor {V_FLOOR:g})")
        if u_max is not None:
            print(f"max |u| = {out['max_abs_u']:.4g} (bound {u_max:g})")
    return out


def main(verbose: bool = True) -> dict:
    """Both plants; returns the double integrator's results with the cart's under "cart"."""
    A_list, B, r = double_integrator()
    di = design_and_simulate("double integrator x1' = x2, x2' = u", A_list, B, r, (1.0, 0.0),
                             state_bounds=[(1, 1.5)], u_max=0.8, verbose=verbose)
    A_list, B, r = cart()
    A_true = cart(masses=(1.3,))[0][0]  # a mass inside [0.5, 2] kg, not a vertex
    di["cart"] = design_and_simulate("cart, m in [0.5, 2] kg (simulated with m = 1.3 kg)",
                                     A_list, B, r, (0.5, 0.0, 0.0), A_true=A_true,
                                     state_bounds=[(1, 1.0), (2, 2.0)], u_max=5.0,
                                     verbose=verbose)
    return di


if __name__ == "__main__":
    main()
