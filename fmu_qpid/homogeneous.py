"""The implicit homogeneous Lyapunov function V of Eq. (27), solved in numpy.

:class:`ImplicitLyapunov` evaluates V(zeta), the unique positive root of
Q(V, zeta) = zeta^T D_r(1/V) P D_r(1/V) zeta - 1 = 0 (V(0) := 0), one state or a batch;
:func:`safeguarded_newton` is its one bracketed Newton iteration on ln f in s = -ln V,
bracketed by the pencil (PH + HP, P) and stopped by :data:`HALLEY_TOL`.

Derivation (bracket, stopping rule, warm start): docs/theory/lyapunov.md.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from functools import partial

import numpy as np

from fmu_qpid.coordinates import WEIGHTS

#: Converged when |s - s*| <= HALLEY_TOL is guaranteed (|g| <= mu_min * HALLEY_TOL):
#: the final Halley step then leaves an error ~C * HALLEY_TOL^3 ~ 1e-14 (C <= ~100).
HALLEY_TOL = 2e-5
#: Iterations of the bracketed solve: each one at least halves the bracket
#: (rtsafe's rule), so 200 covers any bracket of floats.
MAX_ITER = 200
#: Vectorised Halley passes of :meth:`ImplicitLyapunov.batch` before the rows
#: still unsettled go to :func:`safeguarded_newton` one by one.
BATCH_PASSES = 8


def _horner_source(d: int, second: bool = True) -> list[str]:
    """Source lines: q = sum_{j<=d} a_j x^j, dq = q'(x) and hq = q''(x)/2 by Horner.

    The three recurrences run together (hq <- hq x + dq, dq <- dq x + q,
    q <- q x + a_j, in this order), unrolled, with the coefficients a0..ad in
    locals: in CPython a loop (or indexing) over seven coefficients costs more
    than the arithmetic. Terms that are still zero are left out; hq only if
    ``second``.
    """
    lines = [f"q = a{d}"]
    for j in range(d - 1, -1, -1):
        if second and j <= d - 3:
            lines.append("hq = hq*x + dq")
        elif second and j == d - 2:
            lines.append("hq = dq")
        lines.append("dq = dq*x + q" if j <= d - 2 else "dq = q")
        lines.append(f"q = q*x + a{j}")
    if d < 1:
        lines.append("dq = 0.0")
    if second and d < 2:
        lines.append("hq = 0.0")
    return lines


def _poly_kernels(k0: int, k1: int, g_tol: float, lnV_max: float):
    """Four functions of the coefficients c = [c_k0, ..., c_k1] (a list of floats)
    of f(s) = sum_k c_k e^{ks} = y^T P y, y = D_r(e^s) zeta (Eq. 27), with
    x = e^s = 1/V and f = x^k0 q(x), q(x) = sum_j c_{k0+j} x^j:

    ``log_derivatives(c, s)``: (g, d1, d2) = (ln f, (ln f)', (ln f)'') at s,
    or None where f <= 0 or e^s overflows; with u = x q'/q and w = x^2 q''/q,
    ln f = k0 s + ln q, (ln f)' = k0 + u and (ln f)'' = u + w - u^2.

    ``warm_halley(c, V0)``: up to three unguarded Halley steps on ln f from a
    warm start s = -ln V0, the evaluation inlined; (V, slope, evaluations)
    as soon as an iterate passes the root test |g| <= ``g_tol`` (the final
    Halley step taken), else None (no V0 or one outside (1e-25, 1e25), a poor
    start, f <= 0, overflow, a root with |ln V| > ``lnV_max``):
    :func:`safeguarded_newton` takes over. The slope is d1 moved to the
    root by d2 * step.

    ``slope_sum(c, x)``: sum_k k c_k x^k = x^k0 (k0 q + x q'), i.e.
    y^T (PH + HP) y at lam = x.

    ``log_slope(c, x)``: (ln f)' = k0 + x q'/q at lam = x, the slope of
    :meth:`ImplicitLyapunov.solve` (= y^T (PH + HP) y at the root, where f = 1),
    evaluated at the returned root rather than extrapolated to it.
    """
    d = k1 - k0
    unpack = f"{', '.join(f'a{j}' for j in range(d + 1))}, = c"

    def block(lines: list[str], n: int) -> str:
        return "".join(" " * n + line + "\n" for line in lines)

    evaluate = _horner_source(d) + [
        "if not q > 0.0:",
        "    return None",
        "u = x*dq/q",
        f"g = {float(k0)!r}*s + log(q)",  # (float literals: CPython's fast float ops)
        f"d1 = {float(k0)!r} + u",
        "d2 = u + 2.0*x*x*hq/q - u*u",
    ]
    src = ("def log_derivatives(c, s):\n"
           + block([unpack, "try:", "    x = exp(s)", "except OverflowError:",
                    "    return None"] + evaluate + ["return g, d1, d2"], 4)
           + "\ndef warm_halley(c, V0):\n"
           + block(["if V0 is None or not 1e-25 < V0 < 1e25:",
                    "    return None",
                    unpack,
                    "s = -log(V0)",
                    "try:",
                    "    for it in range(1, 4):",
                    "        x = exp(s)"], 4)
           + block(evaluate + [
               "den = 2.0*d1*d1 - g*d2",
               "if not den > 0.0:",
               "    return None",
               "step = -2.0*g*d1/den",
               "s += step",
               f"if abs(g) <= {g_tol!r}:",
               f"    if abs(s) > {lnV_max!r}:",
               "        return None",
               "    x = exp(s)"]
               # the slope (ln f)' = k0 + x q'/q evaluated again at the root
               + ["    " + line for line in _horner_source(d, second=False)]
               + [f"    return 1.0/x, {float(k0)!r} + x*dq/q, it"], 12)
           + block(["except (OverflowError, ValueError):",
                    "    return None",
                    "return None"], 4)
           + "\ndef slope_sum(c, x):\n"
           + block([unpack] + _horner_source(d, second=False)
                   + [f"return x**{k0} * ({float(k0)!r}*q + x*dq)"], 4)
           + "\ndef log_slope(c, x):\n"
           + block([unpack] + _horner_source(d, second=False)
                   + [f"return {float(k0)!r} + x*dq/q"], 4))
    ns: dict = {"exp": math.exp, "log": math.log}
    exec(src, ns)  # noqa: S102 - the source is built above from integers and floats
    return ns["log_derivatives"], ns["warm_halley"], ns["slope_sum"], ns["log_slope"]


def safeguarded_newton(evaluate, s: float, mu_min: float, mu_max: float
                       ) -> tuple[float, float, int] | None:
    """The root s* of g(s) = ln f(s), f increasing with (ln f)' in [mu_min, mu_max].

    Halley steps (Newton where Halley's denominator is not positive) inside a
    bracket, with rtsafe's safeguard (Press et al., Numerical Recipes, Sec.
    9.4): a step that leaves the bracket, or is not half the step before
    last, is replaced by the midpoint. Some c_k may be negative, so ln f
    need not be convex and Newton or Halley alone can cycle.

    Every evaluation tightens the bracket by the slope bounds (the root lies
    in [s - g/mu_min, s - g/mu_max] for g > 0, mirrored for g < 0), and the
    root test is on the residual alone: |g| <= mu_min * HALLEY_TOL means
    |s - s*| <= HALLEY_TOL, and the Halley step from there is returned.

    Parameters
    ----------
    evaluate : callable
        s -> (g, d1, d2) = (ln f, (ln f)', (ln f)'') at s, or None where f is
        not positive or not finite.
    s : float
        Start (any real; a warm start where there is one).
    mu_min, mu_max : float
        Bounds of (ln f)', mu_min > 0.

    Returns
    -------
    (s*, slope, evaluations), slope = (ln f)'(s*) = y^T (PH + HP) y at the
    root; None where ``evaluate`` returned None or a non-finite value at the
    start. A later trial point where it does (over- or underflow, far from the
    root) is halved back towards the last point evaluated.
    """
    g_tol = mu_min * HALLEY_TOL
    lo, hi = -math.inf, math.inf
    step_old = step_older = math.inf
    good = None          # the last point where f could be evaluated
    for it in range(1, MAX_ITER + 1):
        out = evaluate(s)
        if out is not None and not all(map(math.isfinite, out)):
            out = None
        if out is None:
            # f > 0 everywhere, so this is over- or underflow far from the root (a long
            # Halley step where the slope bound mu_min is small): the root lies between
            # the last good point and s; halve the step back towards it
            if good is None:
                return None
            if s > good:
                hi = min(hi, s)
            else:
                lo = max(lo, s)
            s = 0.5 * (good + s)
            step_older = step_old = math.inf
            continue
        good = s
        g, d1, d2 = out
        den = 2.0 * d1 * d1 - g * d2
        step = -2.0 * g * d1 / den if den > 0.0 else -g / d1
        if abs(g) <= g_tol:
            return s + step, d1 + d2 * step, it
        # the slope bounds bracket the root; widened by a few ulps for rounding
        a, b = (s - g / mu_min, s - g / mu_max) if g > 0 else (s - g / mu_max, s - g / mu_min)
        slack = 4e-16 * (abs(a) + abs(b)) + 1e-300
        lo, hi = max(lo, a - slack), min(hi, b + slack)
        s_new = s + step
        if not lo <= s_new <= hi or abs(step) > 0.5 * abs(step_older):
            s_new = 0.5 * (lo + hi)
            step = s_new - s
        step_older, step_old = step_old, step
        if hi - lo <= 1e-15 * (1.0 + abs(s_new)):
            return s_new, d1 + d2 * step, it
        s = s_new
    raise RuntimeError(f"implicit Lyapunov solve did not converge in {MAX_ITER} iterations "
                       f"(bracket [{lo!r}, {hi!r}])")


def _exp_sum_derivatives(c: list[float], exps: list[float]):
    """s -> (ln f, (ln f)', (ln f)'') of f(s) = sum_k c_k e^{e_k s} (any real exponents)."""
    def evaluate(s: float):
        try:
            terms = [ck * math.exp(e * s) for ck, e in zip(c, exps)]
            f = math.fsum(terms)
            if not 0.0 < f < math.inf:
                return None
            m1 = math.fsum(e * term for e, term in zip(exps, terms)) / f
            m2 = math.fsum(e * e * term for e, term in zip(exps, terms)) / f
        except (OverflowError, ValueError):    # (fsum of inf - inf)
            return None
        return math.log(f), m1, m2 - m1 * m1
    return evaluate


def _quadratic_forms(A: np.ndarray, L: np.ndarray | None = None):
    """A function z -> [z^T A_0 z, ..., z^T A_{m-1} z, (L z)_0, ..., (L z)_{p-1}] (floats).

    A has shape (m, n, n), L shape (p, n); z must be a float array of shape
    (n,). Two BLAS calls and no temporaries: the first writes the rows
    M_k = z^T A_k into the head of a scratch matrix R = [M; L], the second is
    R z. (Here a numpy call costs ~1 us, more than the arithmetic; a reshape,
    a slice or a second ``tolist`` each cost nearly as much.) Scratch matrices
    are borrowed from a pool, so concurrent calls from several threads never
    share one (list.pop and list.append are atomic).
    """
    m, n, _ = A.shape
    # W[i, k n + j] = A_k[i, j]: z.dot(W) is M flattened row by row
    W = np.ascontiguousarray(np.transpose(A, (1, 0, 2)).reshape(n, m * n))
    L = np.zeros((0, n)) if L is None else np.array(L, dtype=float)
    pool: list[tuple[np.ndarray, np.ndarray]] = []

    def forms(z: np.ndarray) -> list[float]:
        try:
            R, head = pool.pop()
        except IndexError:
            R = np.vstack([np.zeros((m, n)), L])
            head = R.reshape(-1)[:m * n]
        z.dot(W, head)
        out = R.dot(z).tolist()
        pool.append((R, head))
        return out
    return forms


class ImplicitLyapunov:
    """V(zeta) for a fixed P and weights r, with the checks done once.

    Parameters
    ----------
    P : array, shape (n, n)
        Symmetric positive definite with P H + H P positive definite,
        H = diag(weights).
    weights : array, shape (n,), optional
        Dilation weights r_i > 0 (default: the quadrotor's (4,4,3,3,2,...,1)).
    """

    def __init__(self, P: np.ndarray, weights: np.ndarray | None = None) -> None:
        P = np.array(P, dtype=float)
        r = np.array(WEIGHTS if weights is None else weights, dtype=float)
        if r.ndim != 1 or r.size == 0 or not np.all(np.isfinite(r)) or np.any(r <= 0):
            raise ValueError(f"weights = {r!r} must be a 1-D array of finite numbers > 0")
        n = r.shape[0]
        if P.shape != (n, n):
            raise ValueError(f"P has shape {P.shape}; expected ({n}, {n}) to match the weights")
        if not np.all(np.isfinite(P)):
            raise ValueError("P contains non-finite entries")
        if not np.allclose(P, P.T, rtol=1e-10, atol=1e-12 * np.abs(P).max()):
            raise ValueError(f"P is not symmetric (max |P - P^T| = {np.abs(P - P.T).max():.3g})")
        P = 0.5 * (P + P.T)
        H = np.diag(r)
        PH = P @ H + H @ P
        for name, M in (("P", P), ("P H + H P", PH)):
            try:
                np.linalg.cholesky(M)
            except np.linalg.LinAlgError:
                raise ValueError(f"{name} is not positive definite (min eigenvalue "
                                 f"{np.linalg.eigvalsh(M).min():.3g}); expected > 0") from None
        self.P = P
        self.weights = r
        # Generalised eigenvalues of PH+HP w.r.t. P bound the slope of ln f.
        L = np.linalg.cholesky(P)
        Li = np.linalg.inv(L)
        mu = np.linalg.eigvalsh(Li @ PH @ Li.T)
        self.mu_min, self.mu_max = float(mu[0]), float(mu[-1])
        # f(s) = sum_k c_k exp(e_k s): group P_ij by exponent r_i + r_j.
        sums = r[:, None] + r[None, :]
        self.exponents = np.unique(sums)
        self._W = np.stack([np.where(sums == e, P, 0.0).ravel() for e in self.exponents])
        self._exps = self.exponents.tolist()
        self._n = n
        self._shape = (n,)
        # Integer exponents (every integer weight vector): Horner on a polynomial
        # in lam, coefficients zeta^T W_k zeta from two mat-vecs.
        self._poly: int | None = None
        if np.all(self.exponents == np.round(self.exponents)):
            k0, k1 = int(self.exponents[0]), int(self.exponents[-1])
            #: W_k: the entries P_ij with r_i + r_j = k, k = k0..k1; c_k = zeta^T W_k zeta
            self._Wk = np.stack([np.where(sums == k, P, 0.0) for k in range(k0, k1 + 1)])
            self._coefficients = _quadratic_forms(self._Wk)
            self._poly = k0
            # Accept the fast path's root only for |ln V| <= this: then a term
            # P_ij zeta_i zeta_j lost to underflow (< 1e-292) weighs < 1e-92 at
            # the root, and lam^k cannot overflow.
            self._poly_lnV_max = math.log(1e200) / max(k1, 1)
            (self._log_derivatives, self._warm_halley, self._slope_sum,
             self._log_slope) = _poly_kernels(
                k0, k1, self.mu_min * HALLEY_TOL, self._poly_lnV_max)

    # -- scalar ---------------------------------------------------------------
    def __call__(self, zeta: np.ndarray, V0: float | None = None) -> float:
        """V(zeta) for one state, shape (n,); V0 is an optional warm start."""
        return self.solve(zeta, V0)[0]

    def solve(self, zeta: np.ndarray, V0: float | None = None, *,
              full_output: bool = False) -> tuple[float, float] | tuple[float, float, int]:
        """V(zeta) and the slope y^T (PH + HP) y at y = D_r(1/V) zeta.

        The slope is d/ds of y^T P y at the root, i.e. the denominator of K_I in
        Eq. (31); it comes out of the Newton iteration for free. With
        ``full_output``, also the number of evaluations of ln f the solve took
        (0 at zeta = 0).
        """
        zeta = np.asarray(zeta, dtype=float)
        if zeta.shape != self._shape:
            raise ValueError(f"zeta has shape {zeta.shape}; expected {self.weights.shape}")
        if self._poly is not None:
            c = self._coefficients(zeta)
            out = self._warm_halley(c, V0) or self.solve_coefficients(c, zeta, V0)
        else:
            out = self._solve_normalised(zeta, V0)
        return out if full_output else out[:2]

    def solve_coefficients(self, c: list[float], zeta: np.ndarray, V0: float | None
                           ) -> tuple[float, float, int]:
        """(V, slope, evaluations) from the polynomial coefficients c_k0..c_k1 of
        y^T P y in lam = 1/V (integer weights), bracketed; the overflow-free
        normalised path where raw coefficients do not do (f not positive or not
        finite, zeta = 0, |ln V| beyond ``_poly_lnV_max``: for |zeta| beyond
        ~1e150 numpy warns of overflow in the coefficients)."""
        out = self._solve_poly(c, V0)
        return self._solve_normalised(zeta, V0) if out is None else out

    def _solve_poly(self, c: list[float], V0: float | None) -> tuple[float, float, int] | None:
        """:func:`safeguarded_newton` on the polynomial, from V0 or a cold start."""
        try:
            csum = math.fsum(c)
        except (ValueError, OverflowError):  # inf - inf, or overflow, in fsum
            return None
        if not (math.isfinite(csum) and csum > 0.0):
            return None
        # ln f(0) = ln(csum): the root lies between -ln(csum)/mu_max and -ln(csum)/mu_min
        b1, b2 = sorted((-math.log(csum) / self.mu_min, -math.log(csum) / self.mu_max))
        s0 = b1
        if V0 is not None and V0 > 0.0 and math.isfinite(V0):
            s0 = min(max(-math.log(V0), b1), b2)  # a wild V0 would overflow
        out = safeguarded_newton(partial(self._log_derivatives, c), s0, self.mu_min, self.mu_max)
        if out is None or abs(out[0]) > self._poly_lnV_max:
            return None
        s, _, it = out
        x = math.exp(s)
        return 1.0 / x, self._log_slope(c, x), it

    def _solve_normalised(self, zeta: np.ndarray, V0: float | None = None
                          ) -> tuple[float, float, int]:
        """(V, slope, evaluations) for any finite zeta, overflow-free; (0, 0, 0) at zeta = 0.

        zeta is first scaled by the dilation to y = D_r(e^s0) zeta with
        max_i |y_i| = 1, then :func:`safeguarded_newton` solves for t = s - s0
        on f(t) = sum_k c_k e^{e_k t} (any real exponents).
        """
        a = np.abs(zeta)
        amax = a.max()
        if not math.isfinite(amax):
            raise ValueError(f"zeta contains non-finite entries: {zeta!r}")
        if amax == 0.0:
            return 0.0, 0.0, 0
        s0, y = self._normalise(zeta, a)
        c = (self._W @ np.outer(y, y).ravel()).tolist()
        return self._solve_exp_sum(c, s0, V0)

    def _solve_exp_sum(self, c: list[float], s0: float, V0: float | None = None
                       ) -> tuple[float, float, int]:
        t0 = 0.0
        if V0 is not None and 0.0 < V0 < math.inf:
            t0 = -math.log(V0) - s0
        out = safeguarded_newton(_exp_sum_derivatives(c, self._exps), t0, self.mu_min,
                                 self.mu_max)
        if out is None and t0 != 0.0:  # a wild warm start: from the normalised point
            out = safeguarded_newton(_exp_sum_derivatives(c, self._exps), 0.0, self.mu_min,
                                     self.mu_max)
        if out is None:  # only reachable through round-off at absurd scales
            raise FloatingPointError("implicit Lyapunov equation lost positivity")
        t, slope, it = out
        if -(s0 + t) > 709.7:    # exp overflows: V itself is beyond the floats
            raise ValueError(f"V = exp({-(s0 + t):.6g}) is beyond the largest float: the state "
                             "is too large (max |zeta_i| near the float limit)")
        return math.exp(-(s0 + t)), slope, it

    def _normalise(self, zeta, a):
        """s0 with max_i |zeta_i| e^{r_i s0} = 1 and y = D_r(e^s0) zeta, overflow-free."""
        with np.errstate(divide="ignore"):
            la = np.log(a)
        s0 = -float(np.max(la / self.weights))
        y = np.sign(zeta) * np.exp(la + self.weights * s0)
        return s0, y

    # -- batch ----------------------------------------------------------------
    def batch(self, zeta: np.ndarray, V0: np.ndarray | float | None = None, *,
              full_output: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """V for a batch of states, shape (N, n) -> (N,).

        Vectorised Halley passes on the normalised coefficients (as in
        :meth:`_solve_normalised`) with the root test of
        :func:`safeguarded_newton`; the rows still unsettled after
        ``BATCH_PASSES`` passes (or whose iterate left the floats) are solved
        one by one by :func:`safeguarded_newton`. V0 (scalar or shape (N,)) is
        an optional warm start; entries that are not finite and > 0 are
        ignored (cold start for that row). With ``full_output``, also the
        evaluations of ln f per row, shape (N,) (0 where zeta = 0).
        """
        zeta = np.asarray(zeta, dtype=float)
        if zeta.ndim != 2 or zeta.shape[1] != self.weights.shape[0]:
            raise ValueError(f"zeta has shape {zeta.shape}; expected (N, {self.weights.shape[0]})")
        if not np.all(np.isfinite(zeta)):
            raise ValueError("zeta contains non-finite entries")
        N = zeta.shape[0]
        V = np.zeros(N)
        evaluations = np.zeros(N, dtype=int)
        a = np.abs(zeta)
        nz = np.flatnonzero(a.max(axis=1) > 0)
        if nz.size:
            z, a = zeta[nz], a[nz]
            with np.errstate(divide="ignore"):
                la = np.log(a)
            s0 = -np.max(la / self.weights, axis=1)
            y = np.sign(z) * np.exp(la + self.weights * s0[:, None])
            c = np.einsum("kp,np->nk", self._W, (y[:, :, None] * y[:, None, :]).reshape(len(z), -1))
            t = np.zeros(len(z))
            if V0 is not None:
                v0 = np.broadcast_to(np.asarray(V0, dtype=float), (N,))[nz]
                ok = np.isfinite(v0) & (v0 > 0)
                with np.errstate(divide="ignore", invalid="ignore"):
                    t = np.where(ok, -np.log(np.where(ok, v0, 1.0)) - s0, 0.0)
            t, it, settled = self._batch_halley(c, t)
            Vz = np.exp(-(s0 + t))
            for i in np.flatnonzero(~settled):   # the safeguarded iteration, row by row
                Vz[i], _, n_i = self._solve_exp_sum(c[i].tolist(), float(s0[i]), float(Vz[i]))
                it[i] += n_i
            V[nz] = Vz
            evaluations[nz] = it
        return (V, evaluations) if full_output else V

    def _batch_halley(self, c: np.ndarray, t: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unguarded Halley passes on f(t) = sum_k c_k e^{e_k t}, rows (N, K) of c.

        Returns t, the evaluations per row, and which rows passed the root
        test |g| <= mu_min * HALLEY_TOL (their final Halley step taken).
        """
        e = self.exponents
        g_tol = self.mu_min * HALLEY_TOL
        n = len(t)
        t = t.copy()
        it = np.zeros(n, dtype=int)
        settled = np.zeros(n, dtype=bool)
        active = np.arange(n)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            for _ in range(BATCH_PASSES):
                if active.size == 0:
                    break
                terms = c[active] * np.exp(np.outer(t[active], e))
                f = terms.sum(axis=1)
                m1 = (terms * e).sum(axis=1) / f
                m2 = (terms * (e * e)).sum(axis=1) / f
                g, d2 = np.log(f), m2 - m1 * m1
                den = 2.0 * m1 * m1 - g * d2
                step = np.where(den > 0, -2.0 * g * m1 / den, -g / m1)
                it[active] += 1
                t[active] += step
                finite = np.isfinite(step) & (f > 0)
                done = finite & (np.abs(g) <= g_tol)
                settled[active[done]] = True
                # rows that left the floats go to the safeguarded iteration as they stand
                active = active[finite & ~done]
        t[~np.isfinite(t)] = 0.0
        return t, it, settled


_CACHE: OrderedDict[tuple, ImplicitLyapunov] = OrderedDict()


def implicit_lyapunov(P: np.ndarray, weights: np.ndarray | None = None) -> ImplicitLyapunov:
    """A cached :class:`ImplicitLyapunov` for (P, weights): P is checked once."""
    P = np.ascontiguousarray(P, dtype=float)
    w = WEIGHTS if weights is None else np.ascontiguousarray(weights, dtype=float)
    key = (P.shape, P.tobytes(), w.tobytes())
    obj = _CACHE.get(key)
    if obj is None:
        obj = ImplicitLyapunov(P, w)
        _CACHE[key] = obj
        if len(_CACHE) > 32:
            _CACHE.popitem(last=False)
    return obj


def solve_V(zeta: np.ndarray, P: np.ndarray, weights: np.ndarray | None = None,
            V0: float | np.ndarray | None = None) -> float | np.ndarray:
    """Solve Eq. (27) for V: zeta^T D_r(1/V) P D_r(1/V) zeta = 1.

    Parameters
    ----------
    zeta : array, shape (n,) or (N, n)
        State(s) in zeta coordinates (Eq. 23).
    P : array, shape (n, n)
        Positive definite, with P H + H P positive definite (checked once per P).
    weights : array, shape (n,), optional
        Dilation weights r (default: the quadrotor's).
    V0 : float or array of shape (N,), optional
        Warm start (e.g. the previous sample's V).

    Returns
    -------
    V : float or array of shape (N,)
        Relative accuracy better than 1e-12; exactly 0 at zeta = 0.
    """
    lyap = implicit_lyapunov(P, weights)
    zeta = np.asarray(zeta, dtype=float)
    if zeta.ndim == 2:
        return lyap.batch(zeta, V0)
    return lyap(zeta, V0)
