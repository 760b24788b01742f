"""Tests of fmu_qpid.homogeneous: the implicit Lyapunov function V of Eq. (27).

The reference is an independent bisection on ln V of
Q(V) = zeta^T D_r(1/V) P D_r(1/V) zeta - 1 with plain numpy matrices.
"""

from __future__ import annotations

import math
import numpy as np
import pytest

from fmu_qpid import homogeneous as hom
from fmu_qpid.coordinates import WEIGHTS
from fmu_qpid.homogeneous import ImplicitLyapunov, implicit_lyapunov, solve_V

SEEDS = (0, 1, 2, 3)


# -- helpers --------------------------------------------------------------------
def random_P(rng, weights=WEIGHTS, cond=30.0):
    """Random symmetric P > 0 with P H + H P > 0 (shifted by c I if needed)."""
    n = len(weights)
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    P = Q @ np.diag(np.geomspace(1.0, cond, n)) @ Q.T
    P = 0.5 * (P + P.T)
    H = np.diag(weights)
    lam = np.linalg.eigvalsh(P @ H + H @ P).min()
    if lam <= 0.1:
        # adding c I to P adds 2 c H to P H + H P
        P = P + ((0.1 - lam) / (2 * min(weights)) + 0.1) * np.eye(n)
    assert np.linalg.eigvalsh(P).min() > 0
    assert np.linalg.eigvalsh(P @ H + H @ P).min() > 0
    return P


def random_states(rng, N, n=12, lo=-6, hi=6):
    """Entries 10**uniform(lo, hi), mixed signs: 12 orders of magnitude."""
    return rng.choice([-1.0, 1.0], size=(N, n)) * 10.0 ** rng.uniform(lo, hi, size=(N, n))


def dil(lam, weights):
    return np.diag(np.power(float(lam), np.asarray(weights, dtype=float)))


def Q_residual(lnV, zeta, P, weights):
    D = dil(math.exp(-lnV), weights)
    return float(zeta @ D @ P @ D @ zeta) - 1.0


def bisection_V(zeta, P, weights=WEIGHTS, iters=200):
    """Independent reference: bisection on ln V, bracket grown until it changes sign."""
    lo, hi = -1.0, 1.0
    while Q_residual(lo, zeta, P, weights) <= 0:      # small V -> Q large
        lo *= 2
        assert lo > -1e3
    while Q_residual(hi, zeta, P, weights) >= 0:      # large V -> Q -> -1
        hi *= 2
        assert hi < 1e3
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if Q_residual(mid, zeta, P, weights) > 0:
            lo = mid
        else:
            hi = mid
    return math.exp(0.5 * (lo + hi))


def log_residual(V, zeta, P, weights=WEIGHTS):
    """y^T P y - 1 with y = D_r(1/V) zeta built in log space (no overflow)."""
    zeta = np.asarray(zeta, dtype=float)
    w = np.asarray(weights, dtype=float)
    with np.errstate(divide="ignore"):
        ly = np.log(np.abs(zeta)) - w * math.log(V)
    y = np.sign(zeta) * np.exp(ly)
    return float(y @ P @ y) - 1.0


# -- agreement with bisection ------------------------------------------------------
@pytest.mark.parametrize("seed", SEEDS)
def test_single_state_matches_bisection_cold_and_warm(seed):
    rng = np.random.default_rng(seed)
    P = random_P(rng)
    for zeta in random_states(rng, 12):
        ref = bisection_V(zeta, P)
        V = solve_V(zeta, P)
        assert V == pytest.approx(ref, rel=1e-10, abs=0)
        for factor in 10.0 ** rng.uniform(-3, 3, size=3):
            Vw = solve_V(zeta, P, V0=ref * factor)
            assert Vw == pytest.approx(ref, rel=1e-10, abs=0)
        for factor in (1e-3, 1e3):
            assert solve_V(zeta, P, V0=ref * factor) == pytest.approx(ref, rel=1e-10, abs=0)


@pytest.mark.parametrize("seed", SEEDS)
def test_batch_matches_bisection_cold_and_warm(seed):
    rng = np.random.default_rng(100 + seed)
    P = random_P(rng)
    Z = random_states(rng, 15)
    ref = np.array([bisection_V(z, P) for z in Z])
    V = solve_V(Z, P)
    assert V.shape == (15,)
    np.testing.assert_allclose(V, ref, rtol=1e-10, atol=0)
    V0 = ref * 10.0 ** rng.uniform(-3, 3, size=15)
    np.testing.assert_allclose(solve_V(Z, P, V0=V0), ref, rtol=1e-10, atol=0)
    np.testing.assert_allclose(implicit_lyapunov(P).batch(Z, V0=1e3 * ref), ref, rtol=1e-10, atol=0)
    # single and batch paths agree with each other too
    np.testing.assert_allclose([solve_V(z, P) for z in Z], V, rtol=1e-12, atol=0)


def test_ill_conditioned_P_matches_bisection():
    rng = np.random.default_rng(7)
    P = random_P(rng, cond=1e6)
    for zeta in random_states(rng, 8, lo=-3, hi=3):
        ref = bisection_V(zeta, P)
        assert solve_V(zeta, P) == pytest.approx(ref, rel=1e-10, abs=0)
        assert solve_V(zeta[None, :], P)[0] == pytest.approx(ref, rel=1e-10, abs=0)


def test_no_newton_cycle():
    """Regression: Newton/Halley used to cycle between the bracket ends here.

    Some c_k are negative for these states, so ln f is not convex in ln V; the
    old safeguard accepted steps landing on the bracket ends and raised
    RuntimeError after 200 iterations.
    """
    rng = np.random.default_rng(0)
    P = random_P(rng)
    Z = np.array([
        [5.20672727e+01, -9.87910481e+02, 8.72461724e+04, -1.48855648e+00,
         2.02210751e+05, -3.72663154e+05, -2.25083348e-05, -2.20984338e+01,
         5.03098749e-04, -1.16625707e-02, 1.24397561e-04, -2.38186275e-01],
        [2.07387963e+03, -1.95098262e-03, -7.09539073e+00, -1.96653275e+05,
         -1.92714565e-05, -2.50218889e+00, 6.72334172e+05, -1.03147912e+01,
         -7.70963600e-04, 2.78662586e-02, -1.12121582e-01, -1.89373950e-05]])
    for z in Z:
        ref = bisection_V(z, P)
        assert solve_V(z, P) == pytest.approx(ref, rel=1e-10, abs=0)
    # and a sweep: every state solves, single = batch, warm = cold
    Z = random_states(rng, 3000)
    Vb = solve_V(Z, P)
    Vs = np.array([solve_V(z, P) for z in Z])
    np.testing.assert_allclose(Vs, Vb, rtol=1e-12, atol=0)
    Vw = np.array([solve_V(z, P, V0=v * f) for z, v, f in zip(Z, Vb, 10.0 ** rng.uniform(-3, 3, len(Z)))])
    np.testing.assert_allclose(Vw, Vb, rtol=1e-12, atol=0)
    res = np.einsum("ni,ij,nj->n", Z / Vb[:, None] ** WEIGHTS, P, Z / Vb[:, None] ** WEIGHTS)
    np.testing.assert_allclose(res, 1.0, rtol=1e-12)


def test_warm_start_at_the_root_is_accepted_at_once():
    """A warm start at the root leaves every path one evaluation of ln f.

    Regression: there the residual is about one ulp, and the old safeguard
    moved the bracket end onto the iterate, found the Newton step below its
    ulp, took the unchanged iterate for one outside the open bracket and
    bisected some rows ~35 times back (the batch then did more work warm than
    cold). The counts are the solver's own (``full_output``).
    """
    rng = np.random.default_rng(21)
    P = random_P(rng)
    Z = random_states(rng, 50)
    lyap = implicit_lyapunov(P)
    V, cold = lyap.batch(Z, full_output=True)
    Vw, warm = lyap.batch(Z, V0=V, full_output=True)
    np.testing.assert_allclose(Vw, V, rtol=1e-12, atol=0)
    assert np.all(warm == 1), warm
    assert np.all(cold >= 2) and warm.sum() < cold.sum()
    for z, v in zip(Z, V):
        Vs, _, n = lyap.solve(z, v, full_output=True)          # the warm fast path
        assert n == 1 and Vs == pytest.approx(v, rel=1e-12, abs=0)
        # the bracketed polynomial iteration, given the same warm start
        Vs, _, n = lyap.solve_coefficients(lyap._coefficients(z), z, v)
        assert n == 1 and Vs == pytest.approx(v, rel=1e-12, abs=0)
    # a scalar V0 broadcasts; non-positive / non-finite entries fall back to cold
    np.testing.assert_allclose(lyap.batch(Z, V0=1.0), V, rtol=1e-10, atol=0)
    V0 = V.copy()
    V0[::3] = np.nan
    V0[1::3] = -1.0
    Vc, n = lyap.batch(Z, V0=V0, full_output=True)
    np.testing.assert_allclose(Vc, V, rtol=1e-10, atol=0)
    np.testing.assert_array_equal(n[::3], cold[::3])


def test_safeguarded_newton_stops_on_the_residual_not_on_the_bracket():
    """g(s) = ln f with f = e^{2s}(1 + e^{2s})/2: root s* = 0, slope in [2, 4].

    Started one ulp above the root, the residual is ~1e-16: the root test
    accepts it with no bisection; started far away the bracket of the slope
    bounds keeps Halley safe and the count stays small.
    """
    def evaluate(s):
        x = math.exp(2 * s)
        f = x * (1 + x) / 2
        d1 = 2 + 2 * x / (1 + x)
        d2 = 4 * x / (1 + x) ** 2
        return math.log(f), d1, d2

    s, slope, n = hom.safeguarded_newton(evaluate, math.ulp(0.5), 2.0, 4.0)
    assert n == 1 and abs(s) < 1e-15 and slope == pytest.approx(3.0, rel=1e-14)
    for s0 in (-50.0, -3.0, 0.7, 40.0):
        s, _, n = hom.safeguarded_newton(evaluate, s0, 2.0, 4.0)
        assert abs(s) < 1e-14 and n <= 12, (s0, s, n)
    assert hom.safeguarded_newton(lambda s: None, 0.0, 2.0, 4.0) is None


def test_a_halley_step_into_overflow_is_halved_back_not_given_up():
    """A state a 2000-run campaign met (the design of examples/specs/paper.toml, whose
    slope bound mu_min = 1.4e-4 is small): from s = 0 Halley's denominator nearly
    vanishes and the first step reaches s = 108, where e^{8 s} overflows. The solve
    halves back towards s = 0 and finds the root brentq finds."""
    from scipy.optimize import brentq

    c = [0.47522624181041695, -0.48208768041025224, 0.1697518131178913,
         -0.01583434931887117, 0.009721127515745626, -0.010491737433114875,
         0.004349722591235804]
    evaluate = hom._exp_sum_derivatives(c, [2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0])
    assert evaluate(108.4) is None               # (the overflow the first step meets)
    out = hom.safeguarded_newton(evaluate, 0.0, 0.000138467249731699, 11.886950036327423)
    assert out is not None
    s, slope, n = out
    assert s == pytest.approx(brentq(lambda t: evaluate(t)[0], 0.0, 1.0, xtol=1e-15), abs=1e-14)
    assert slope == pytest.approx(evaluate(s)[1], rel=1e-12) and n <= 15


# -- homogeneity and the unit level set --------------------------------------------
@pytest.mark.parametrize("seed", SEEDS[:2])
def test_homogeneity(seed):
    rng = np.random.default_rng(200 + seed)
    P = random_P(rng)
    Z = rng.normal(size=(6, 12))
    for zeta in Z:
        V = solve_V(zeta, P)
        for s in np.geomspace(1e-4, 1e4, 9):
            Vs = solve_V(dil(s, WEIGHTS) @ zeta, P)
            assert Vs == pytest.approx(s * V, rel=1e-11, abs=0)
    s = np.geomspace(1e-4, 1e4, 9)
    Zs = np.array([dil(si, WEIGHTS) @ Z[0] for si in s])
    np.testing.assert_allclose(solve_V(Zs, P), s * solve_V(Z[0], P), rtol=1e-11, atol=0)


def test_zero_state_gives_exactly_zero():
    P = random_P(np.random.default_rng(3))
    z = np.zeros(12)
    assert solve_V(z, P) == 0.0
    V, slope = implicit_lyapunov(P).solve(z)
    assert V == 0.0 and slope == 0.0
    Z = np.random.default_rng(4).normal(size=(4, 12))
    Z[2] = 0.0
    V = solve_V(Z, P)
    assert V[2] == 0.0
    assert np.all(V[[0, 1, 3]] > 0)
    assert np.all(solve_V(np.zeros((3, 12)), P) == 0.0)


@pytest.mark.parametrize("seed", SEEDS)
def test_unit_level_set_is_the_ellipsoid(seed):
    rng = np.random.default_rng(300 + seed)
    P = random_P(rng)
    for z in rng.normal(size=(10, 12)) * 10.0 ** rng.uniform(-3, 3, size=(10, 1)):
        on = z / math.sqrt(z @ P @ z)
        assert on @ P @ on == pytest.approx(1.0, rel=1e-14)
        assert solve_V(on, P) == pytest.approx(1.0, rel=1e-12)
    # the converse: V = 1 (built by the dilation of a state with V = v) => zeta^T P zeta = 1
    z = rng.normal(size=12)
    v = solve_V(z, P)
    on = dil(1.0 / v, WEIGHTS) @ z
    assert on @ P @ on == pytest.approx(1.0, rel=1e-11)


@pytest.mark.parametrize("seed", SEEDS)
def test_sublevel_set_V_le_1_iff_ellipsoid(seed):
    rng = np.random.default_rng(400 + seed)
    P = random_P(rng)
    dirs = rng.normal(size=(400, 12))
    dirs /= np.sqrt(np.einsum("ni,ij,nj->n", dirs, P, dirs))[:, None]
    Z = dirs * 10.0 ** rng.uniform(-1, 1, size=(400, 1))   # zeta^T P zeta in [0.01, 100]
    quad = np.einsum("ni,ij,nj->n", Z, P, Z)
    keep = np.abs(quad - 1) > 1e-9
    Z, quad = Z[keep], quad[keep]
    V = solve_V(Z, P)
    inside = quad <= 1
    assert 50 < inside.sum() < len(Z) - 50        # both sides are exercised
    np.testing.assert_array_equal(V <= 1, inside)
    np.testing.assert_array_equal(V < 1, quad < 1)
    Vs = np.array([solve_V(z, P) for z in Z[:60]])
    np.testing.assert_array_equal(Vs <= 1, inside[:60])


# -- extreme but finite input --------------------------------------------------------
TINY = 2.2250738585072014e-308      # smallest normal double
EXTREMES = [5e-324, 1e-300, 1e-200, 1e-160, 1e-155, 1e-150, 1e-100, 1e-50, 1.0,
            1e50, 1e100, 1e150, 1e200, 1e300]


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
@pytest.mark.parametrize("i", [0, 2, 4, 7, 11])
def test_single_entry_extremes_match_closed_form(i):
    """One nonzero entry: V = (P_ii zeta_i^2)^(1 / (2 r_i)), checked in log space."""
    P = random_P(np.random.default_rng(11))
    lyap = implicit_lyapunov(P)
    for a in EXTREMES:
        for sign in (1.0, -1.0):
            z = np.zeros(12)
            z[i] = sign * a
            lnV_exact = (0.5 * math.log(P[i, i]) + math.log(a)) / WEIGHTS[i]
            for V in (solve_V(z, P), solve_V(z[None], P)[0],
                      solve_V(z, P, V0=1.0), lyap(z, V0=1e-300), lyap(z, V0=1e300)):
                assert math.isfinite(V) and V > 0, (a, V)
                if lnV_exact > math.log(TINY):
                    # |ln V| reaches 708: the error in ln V is ~1e-16 |ln V|
                    assert math.log(V) == pytest.approx(lnV_exact, abs=1e-13 * max(1.0, abs(lnV_exact)))
                else:
                    # V itself is subnormal: correct to the spacing of doubles there
                    assert abs(V - math.exp(lnV_exact)) <= 2 * 5e-324


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_extreme_mixtures_never_nan_and_satisfy_equation():
    rng = np.random.default_rng(12)
    P = random_P(rng)
    pool = np.array([0.0, 0.0, 5e-324, 1e-300, 1e-170, 1e-150, 1e-100, 1e-6, 1.0,
                     1e6, 1e100, 1e150, 1e300])
    rows = [np.full(12, 1e-300), np.full(12, 1e300), np.full(12, 5e-324),
            np.r_[5e-324, np.zeros(11)], np.r_[np.zeros(11), 1e300],
            np.r_[1e300, 0, -1e-300, 0, 5e-324, 0, 1e300, 0, -1e-300, 0, 1.0, 0],
            # weight-4 entry tiny but dominant over a weight-1 entry: underflow trap
            np.r_[1e-170, np.zeros(7), 1e-100, 0, 0, 0]]
    for _ in range(60):
        z = rng.choice(pool, size=12) * rng.choice([-1.0, 1.0], size=12)
        if np.any(z):
            rows.append(z)
    Z = np.array(rows)
    Vb = solve_V(Z, P)
    for z, vb in zip(Z, Vb):
        V = solve_V(z, P)
        for v in (V, vb):
            assert math.isfinite(v) and v > 0, z
        if V < 1e-290:      # V subnormal (or nearly): only its sign and finiteness are meaningful
            continue
        for v in (V, vb):
            assert abs(log_residual(v, z, P)) < 1e-9, (z, v)
        assert vb == pytest.approx(V, rel=1e-11)
        # homogeneity as a second check: normalise to V ~ 1 and solve the tame state
        lnV = math.log(V)
        with np.errstate(divide="ignore"):
            tame = np.sign(z) * np.exp(np.log(np.abs(z)) - WEIGHTS * lnV)
        assert solve_V(tame, P) == pytest.approx(1.0, rel=1e-10)


# -- errors ------------------------------------------------------------------------------
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_non_finite_input_raises():
    P = random_P(np.random.default_rng(13))
    for bad in (np.nan, np.inf, -np.inf):
        z = np.ones(12)
        z[5] = bad
        with pytest.raises(ValueError, match="non-finite"):
            solve_V(z, P)
        Z = np.ones((3, 12))
        Z[1, 5] = bad
        with pytest.raises(ValueError, match="non-finite"):
            solve_V(Z, P)
    Pn = P.copy()
    Pn[0, 0] = np.nan
    with pytest.raises(ValueError, match="P"):
        solve_V(np.ones(12), Pn)


def test_P_not_positive_definite_raises():
    P = np.eye(12)
    P[3, 3] = -0.5
    with pytest.raises(ValueError, match=r"\bP is not positive definite"):
        solve_V(np.ones(12), P)
    with pytest.raises(ValueError, match="P"):
        ImplicitLyapunov(np.zeros((12, 12)))


def test_PH_plus_HP_not_positive_definite_raises():
    # P > 0 (|a| < 1), but the (x, phi_dot) block of P H + H P is [[8, 5a], [5a, 2]]: det < 0
    P = np.eye(12)
    P[0, 8] = P[8, 0] = 0.9
    assert np.linalg.eigvalsh(P).min() > 0
    with pytest.raises(ValueError, match=r"P H \+ H P"):
        solve_V(np.ones(12), P)
    # generic weights: 2 states, weights (1, 9)
    P2 = np.array([[1.0, 0.9], [0.9, 1.0]])
    with pytest.raises(ValueError, match=r"P H \+ H P"):
        ImplicitLyapunov(P2, weights=[1.0, 9.0])


def test_P_not_symmetric_raises():
    P = np.eye(12)
    P[0, 1] = 0.1
    with pytest.raises(ValueError, match="symmetric"):
        solve_V(np.ones(12), P)


@pytest.mark.parametrize("zeta, P, weights", [
    (np.ones(11), np.eye(12), None),
    (np.ones((4, 11)), np.eye(12), None),
    (np.ones((2, 3, 12)), np.eye(12), None),
    (np.ones(12), np.eye(11), None),
    (np.ones(12), np.ones((12, 11)), None),
    (np.ones(12), np.eye(12), np.ones(11)),
    (np.ones(3), np.eye(3), 3.0),                 # scalar weights
    (np.ones(3), np.eye(3), [3.0, 2.0, 0.0]),     # weight <= 0
    (np.ones(3), np.eye(3), [3.0, np.nan, 1.0]),
])
def test_wrong_shapes_raise_value_error(zeta, P, weights):
    with pytest.raises(ValueError):
        solve_V(zeta, P, weights=weights)


@pytest.mark.parametrize("weights", [3.0, [], [[1.0, 2.0]]])
def test_bad_weights_raise_value_error_in_constructor(weights):
    # a scalar used to raise IndexError before the weights check
    with pytest.raises(ValueError, match="weights"):
        ImplicitLyapunov(np.eye(1), weights)


# -- the P check happens once per P ------------------------------------------------------
def test_P_is_checked_once(monkeypatch):
    P = random_P(np.random.default_rng(14))     # fresh: not in the cache yet
    real = np.linalg.cholesky
    calls = []

    def spy(M, *a, **k):
        calls.append(M.shape)
        return real(M, *a, **k)

    inits = []
    real_init = hom.ImplicitLyapunov.__init__

    def counting_init(self, *a, **k):
        inits.append(1)
        real_init(self, *a, **k)

    monkeypatch.setattr(np.linalg, "cholesky", spy)
    monkeypatch.setattr(hom.ImplicitLyapunov, "__init__", counting_init)
    rng = np.random.default_rng(15)
    solve_V(rng.normal(size=12), P)
    n_first = len(calls)
    assert n_first >= 2 and len(inits) == 1      # P and P H + H P were factorised
    for _ in range(30):
        solve_V(rng.normal(size=12), P)
        solve_V(rng.normal(size=(3, 12)), P.copy())
        solve_V(rng.normal(size=12), np.asfortranarray(P), V0=0.5)
    assert len(calls) == n_first
    assert len(inits) == 1
    assert implicit_lyapunov(P) is implicit_lyapunov(P.copy())
    # a different P is a different entry
    P2 = P + 0.01 * np.eye(12)
    solve_V(np.ones(12), P2)
    assert len(inits) == 2 and len(calls) > n_first


# -- generic weights -----------------------------------------------------------------------
@pytest.mark.parametrize("weights", [(3.0, 2.0, 1.0), (2.5, 1.5, 1.0), (1.0, 1.0, 1.0)])
@pytest.mark.parametrize("seed", SEEDS[:3])
def test_generic_weights_match_bisection(weights, seed):
    rng = np.random.default_rng(500 + seed)
    w = np.array(weights)
    P = random_P(rng, weights=w)
    Z = random_states(rng, 10, n=3)
    ref = np.array([bisection_V(z, P, w) for z in Z])
    for z, r in zip(Z, ref):
        assert solve_V(z, P, weights=w) == pytest.approx(r, rel=1e-10, abs=0)
        assert solve_V(z, P, weights=w, V0=r * 1e3) == pytest.approx(r, rel=1e-10, abs=0)
        assert solve_V(z, P, weights=w, V0=r * 1e-3) == pytest.approx(r, rel=1e-10, abs=0)
    np.testing.assert_allclose(solve_V(Z, P, weights=w), ref, rtol=1e-10, atol=0)
    # homogeneity with the generic dilation
    s = 37.0
    np.testing.assert_allclose(solve_V(Z @ dil(s, w), P, weights=w), s * ref, rtol=1e-10, atol=0)
    if np.allclose(w, 1.0):
        # all weights equal: V = sqrt(zeta^T P zeta)
        np.testing.assert_allclose(ref, np.sqrt(np.einsum("ni,ij,nj->n", Z, P, Z)), rtol=1e-10)


# -- the slope returned by solve ---------------------------------------------------------------
@pytest.mark.parametrize("weights", [None, (3.0, 2.0, 1.0), (2.5, 1.5, 1.0)])
def test_solve_returns_slope(weights):
    rng = np.random.default_rng(600)
    w = WEIGHTS if weights is None else np.array(weights)
    P = random_P(rng, weights=w)
    lyap = ImplicitLyapunov(P, None if weights is None else w)
    H = np.diag(w)
    for z in random_states(rng, 40, n=len(w)):
        ref = bisection_V(z, P, w)
        for V0 in (None, 1e-2 * ref, 1e2 * ref):
            V, slope = lyap.solve(z, V0)
            assert V == pytest.approx(ref, rel=1e-10)
            y = dil(1.0 / V, w) @ z
            assert y @ P @ y == pytest.approx(1.0, rel=1e-11)
            expected = y @ (P @ H + H @ P) @ y
            assert slope == pytest.approx(expected, rel=1e-9)
            assert lyap.mu_min - 1e-9 <= slope <= lyap.mu_max + 1e-9


def test_coefficients_from_pooled_scratch_are_exact_and_thread_safe():
    """c_k = zeta^T W_k zeta (the polynomial in lam = 1/V of Eq. 27) from the
    two-mat-vec kernel with pooled scratch matrices: equal to the plain numpy
    quadratic forms, also when several threads call one solver at once."""
    import threading

    rng = np.random.default_rng(21)
    lyap = ImplicitLyapunov(random_P(rng))
    Z = rng.normal(size=(300, 12))
    ref = np.einsum("ni,kij,nj->nk", Z, lyap._Wk, Z)
    V_ref = [lyap(z) for z in Z]
    bad = []

    def worker():
        for _ in range(5):
            for z, r, v in zip(Z, ref, V_ref):
                c = lyap._coefficients(z)
                if not np.allclose(c, r, rtol=1e-13, atol=1e-13 * np.abs(r).max()) or lyap(z) != v:
                    bad.append(z)

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not bad
