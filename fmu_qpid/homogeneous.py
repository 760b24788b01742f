"""The implicit homogeneous Lyapunov function V of Eq. (27).

V(zeta) > 0 is the unique positive root of

    Q(V, zeta) = zeta^T D_r(V^-1) P D_r(V^-1) zeta - 1 = 0,

and V(0) := 0. With lambda = 1/V = e^s the left-hand side is
f(s) = sum_k c_k e^{k s}, c_k = sum_{r_i + r_j = k} P_ij zeta_i zeta_j, and

    d ln f / ds = y^T (PH + HP) y / (y^T P y),   y = D_r(e^s) zeta,

lies between the extreme generalised eigenvalues mu_min > 0 and mu_max of
(PH + HP, P). So ln f is strictly increasing with a slope bracketed by
two constants computed once per P: one evaluation of ln f gives a bracket
of the root, and a Newton iteration on ln f in s = -ln V, safeguarded by that
bracket, converges from any start (the approach of Polyakov's HCS toolbox,
Newton in ln V with a warm start).
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np

from .coordinates import WEIGHTS

#: |Delta ln V| below which an iteration counts as converged; the next step
#: would change V by ~1e-20 relative (quadratic convergence).
_STEP_TOL = 1e-10
_MAX_ITER = 200
#: Halley's method is cubic: a step below this leaves an error ~1e-15.
_HALLEY_TOL = 2e-5


def _horner_sums(k0: int, k1: int):
    """A function (c, x) -> (sum c_k x^k, sum k c_k x^k, sum k^2 c_k x^k), k0..k1.

    Generated once per exponent range with the Horner scheme unrolled and the
    coefficients in locals: in CPython a loop (or indexing) over seven
    coefficients costs more than the arithmetic.
    """
    ks = list(range(k0, k1 + 1))
    names = [f"c{k}" for k in ks]

    def horner(mult):
        expr = f"{mult(k1)}*c{k1}"
        for k in range(k1 - 1, k0 - 1, -1):
            expr = f"({expr})*x + {mult(k)}*c{k}"
        return expr
    src = (f"def sums(c, x):\n"
           f"    {', '.join(names)}, = c\n"
           f"    xk0 = x**{k0}\n"
           f"    return (({horner(lambda k: 1)})*xk0, ({horner(lambda k: k)})*xk0, "
           f"({horner(lambda k: k * k)})*xk0)\n")
    ns: dict = {}
    exec(src, ns)  # noqa: S102 - the source is built above from two ints
    return ns["sums"]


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
        self.PH_HP = PH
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
        # Integer exponents (every integer weight vector): Horner on a polynomial
        # in lam, coefficients zeta^T W3_k zeta from two mat-vecs.
        self._poly: int | None = None
        if np.all(self.exponents == np.round(self.exponents)):
            k0, k1 = int(self.exponents[0]), int(self.exponents[-1])
            W3 = np.zeros((n, n, k1 - k0 + 1))
            for i in range(n):
                for j in range(n):
                    W3[i, j, int(sums[i, j]) - k0] = P[i, j]
            self._W3 = np.ascontiguousarray(W3.reshape(n, -1))
            self._poly = k0
            self._sums = _horner_sums(k0, k1)
            # Accept the fast path's root only for |ln V| <= this: then a term
            # P_ij zeta_i zeta_j lost to underflow (< 1e-292) weighs < 1e-92 at
            # the root, and lam^k cannot overflow.
            self._poly_lnV_max = math.log(1e200) / max(k1, 1)

    # -- scalar ---------------------------------------------------------------
    def __call__(self, zeta: np.ndarray, V0: float | None = None) -> float:
        """V(zeta) for one state, shape (n,); V0 is an optional warm start."""
        return self.solve(zeta, V0)[0]

    def solve(self, zeta: np.ndarray, V0: float | None = None) -> tuple[float, float]:
        """V(zeta) and the slope y^T (PH + HP) y at y = D_r(1/V) zeta.

        The slope is d/ds of y^T P y at the root, i.e. the denominator of K_I in
        Eq. (31); it comes out of the Newton iteration for free.
        """
        zeta = np.asarray(zeta, dtype=float)
        if zeta.shape != self.weights.shape:
            raise ValueError(f"zeta has shape {zeta.shape}; expected {self.weights.shape}")
        if self._poly is not None:
            # Fast path: integer exponents, raw coefficients, polynomial in lam.
            # (for |zeta| beyond ~1e150 numpy warns of overflow here and the
            # normalised path below takes over)
            c = zeta.dot(zeta.dot(self._W3).reshape(self._n, -1)).tolist()
            if V0 is not None and 1e-25 < V0 < 1e25:
                out = self._warm_halley(c, -math.log(V0))
                if out is not None:
                    return out
            try:
                csum = math.fsum(c)
            except (ValueError, OverflowError):  # inf - inf, or overflow, in fsum
                csum = math.nan
            if math.isfinite(csum) and csum > 0.0:
                # The root lies between -ln(csum)/mu_max and -ln(csum)/mu_min.
                g0 = math.log(csum)
                b1, b2 = -g0 / self.mu_min, -g0 / self.mu_max
                s0 = b1  # cold start: coarse; the bracket fixes it
                if V0 is not None and V0 > 0.0 and math.isfinite(V0):
                    # warm start, clamped into the bracket (a wild V0 would overflow)
                    s0 = min(max(-math.log(V0), min(b1, b2)), max(b1, b2))
                out = self._newton_poly(c, s0)
                if out is not None:
                    return out
        a = np.abs(zeta)
        amax = a.max()
        if not math.isfinite(amax):
            raise ValueError(f"zeta contains non-finite entries: {zeta!r}")
        if amax == 0.0:
            return 0.0, 0.0
        # Robust path for extreme scales: normalise by the homogeneous norm first.
        s0, y = self._normalise(zeta, a)
        c = (self._W @ np.outer(y, y).ravel()).tolist()
        t, slope = self._newton(c)
        return math.exp(-(s0 + t)), slope

    def _warm_halley(self, c: list[float], s: float) -> tuple[float, float] | None:
        """Up to two unguarded Halley steps from a warm start (the previous sample).

        Accepted only if the steps shrink cubically to below the tolerance;
        anything else (a poor start, overflow, a non-finite input) returns None
        and the bracketed iteration takes over.
        """
        sums = self._sums
        step_prev = math.inf
        try:
            for _ in range(3):
                S0, S1, S2 = sums(c, math.exp(s))
                if not S0 > 0.0:
                    return None
                g = math.log(S0)
                d1 = S1 / S0
                d2 = S2 / S0 - d1 * d1
                den = 2.0 * d1 * d1 - g * d2
                if not den > 0.0:
                    return None
                step = -2.0 * g * d1 / den
                s += step
                a = abs(step)
                if a < _HALLEY_TOL and a < 0.5 * step_prev:
                    return (math.exp(-s), d1 + d2 * step) if abs(s) <= self._poly_lnV_max else None
                step_prev = a
        except (OverflowError, ValueError):
            return None
        return None

    def _newton_poly(self, c: list[float], s: float) -> tuple[float, float] | None:
        """Root of ln p(e^s), p(lam) = sum_k c_k lam^k; Halley steps in a bracket.

        Returns (V, slope), or None when p overflows or the root is too extreme
        for raw coefficients (the caller falls back to the normalised path).
        """
        sums = self._sums
        mu_min, mu_max = self.mu_min, self.mu_max
        lo = hi = None
        step_old = step_older = math.inf
        for _ in range(_MAX_ITER):
            try:
                S0, S1, S2 = sums(c, math.exp(s))
            except OverflowError:  # Python floats raise instead of returning inf
                return None
            if not (S0 > 0.0 and math.isfinite(S0) and math.isfinite(S2)):
                return None
            g = math.log(S0)
            d1 = S1 / S0
            if g == 0.0:
                return (math.exp(-s), d1) if abs(s) <= self._poly_lnV_max else None
            if lo is None:
                if g > 0:
                    lo, hi = s - g / mu_min, s - g / mu_max
                else:
                    lo, hi = s - g / mu_max, s - g / mu_min
                lo -= 1e-12 * abs(lo) + 1e-300
                hi += 1e-12 * abs(hi) + 1e-300
            elif g > 0:
                hi = s if s < hi else hi
            else:
                lo = s if s > lo else lo
            d2 = S2 / S0 - d1 * d1
            den = 2.0 * d1 * d1 - g * d2
            step = -2.0 * g * d1 / den if den > 0.0 else -g / d1
            s_new = s + step
            # Safeguard as in rtsafe: bisect when the step leaves the open bracket
            # or is not half the step before last. Some c_k may be negative, so
            # ln f need not be convex in s and Newton/Halley alone can cycle.
            bisect = not lo < s_new < hi or abs(step) > 0.5 * abs(step_older)
            if bisect:
                s_new = 0.5 * (lo + hi)
                step = s_new - s
            step_older, step_old = step_old, step
            s = s_new
            if (not bisect and abs(step) < _HALLEY_TOL) or hi - lo <= 1e-15 * (1.0 + abs(s)):
                # The last step leaves an error ~ C |step|^3 (C <= ~100 here).
                # The slope d ln f/ds = S1/S0 was evaluated at the previous
                # iterate, an O(step) ~ 1e-5 error; a first-order Taylor step
                # (d2 = its derivative) moves it to the returned root, O(step^2).
                if abs(s) > self._poly_lnV_max:
                    return None  # roots this extreme go to the normalised path
                return math.exp(-s), d1 + d2 * step
        raise RuntimeError(f"implicit Lyapunov solve did not converge in {_MAX_ITER} iterations")

    def _normalise(self, zeta, a):
        """s0 with max_i |zeta_i| e^{r_i s0} = 1 and y = D_r(e^s0) zeta, overflow-free."""
        with np.errstate(divide="ignore"):
            la = np.log(a)
        s0 = -float(np.max(la / self.weights))
        y = np.sign(zeta) * np.exp(la + self.weights * s0)
        return s0, y

    def _newton(self, c: list[float]) -> tuple[float, float]:
        """Root t of ln(sum_k c_k e^{e_k t}) = 0 (any real exponents), safeguarded Newton."""
        exps = self._exps
        t = 0.0
        lo = hi = None
        step_old = step_older = math.inf
        for _ in range(_MAX_ITER):
            terms = [ck * math.exp(e * t) for ck, e in zip(c, exps)]
            f = math.fsum(terms)
            if not f > 0.0:  # only reachable through round-off at absurd scales
                raise FloatingPointError("implicit Lyapunov equation lost positivity")
            df = sum(e * term for e, term in zip(exps, terms)) / f
            g = math.log(f)
            if g == 0.0:
                return t, df
            if lo is None:
                # Slope of ln f lies in [mu_min, mu_max]: a guaranteed bracket.
                if g > 0:
                    lo, hi = -g / self.mu_min, -g / self.mu_max
                else:
                    lo, hi = -g / self.mu_max, -g / self.mu_min
                lo, hi = lo - 1e-12 * abs(lo) - 1e-300, hi + 1e-12 * abs(hi) + 1e-300
            elif g > 0:
                hi = min(hi, t)
            else:
                lo = max(lo, t)
            step = -g / df
            t_new = t + step
            bisect = not lo < t_new < hi or abs(step) > 0.5 * abs(step_older)  # as above
            if bisect:
                t_new = 0.5 * (lo + hi)
                step = t_new - t
            step_older, step_old = step_old, step
            t = t_new
            if (not bisect and abs(step) < _STEP_TOL) or hi - lo <= 1e-15 * (1.0 + abs(t)):
                # slope d ln f/dt at the returned root (f = y^T P y = 1 there)
                terms = [ck * math.exp(e * t) for ck, e in zip(c, exps)]
                f = math.fsum(terms)
                return t, math.fsum(e * term for e, term in zip(exps, terms)) / f
        raise RuntimeError("implicit Lyapunov solve did not converge in "
                           f"{_MAX_ITER} iterations (bracket [{lo}, {hi}])")

    # -- batch ----------------------------------------------------------------
    def batch(self, zeta: np.ndarray, V0: np.ndarray | float | None = None) -> np.ndarray:
        """V for a batch of states, shape (N, n) -> (N,); vectorised Newton.

        V0 (scalar or shape (N,)) is an optional warm start; entries that are
        not finite and > 0 are ignored (cold start for that row).
        """
        zeta = np.asarray(zeta, dtype=float)
        if zeta.ndim != 2 or zeta.shape[1] != self.weights.shape[0]:
            raise ValueError(f"zeta has shape {zeta.shape}; expected (N, {self.weights.shape[0]})")
        if not np.all(np.isfinite(zeta)):
            raise ValueError("zeta contains non-finite entries")
        N = zeta.shape[0]
        if V0 is not None:
            V0 = np.broadcast_to(np.asarray(V0, dtype=float), (N,))
        V = np.zeros(N)
        a = np.abs(zeta)
        nz = a.max(axis=1) > 0
        if not np.any(nz):
            return V
        z, a = zeta[nz], a[nz]
        with np.errstate(divide="ignore"):
            la = np.log(a)
        s0 = -np.max(la / self.weights, axis=1)
        y = np.sign(z) * np.exp(la + self.weights * s0[:, None])
        c = np.einsum("kp,np->nk", self._W, (y[:, :, None] * y[:, None, :]).reshape(len(z), -1))
        e = self.exponents
        t = np.zeros(len(z))
        lo = np.full(len(z), -np.inf)
        hi = np.full(len(z), np.inf)
        active = np.ones(len(z), dtype=bool)
        step_old = np.full(len(z), np.inf)
        step_older = np.full(len(z), np.inf)
        for it in range(_MAX_ITER):
            idx = np.flatnonzero(active)
            if idx.size == 0:
                break
            terms = c[idx] * np.exp(np.outer(t[idx], e))
            f = terms.sum(axis=1)
            g = np.log(f)
            df = (terms * e).sum(axis=1) / f
            if it == 0:
                lo[idx] = np.where(g > 0, -g / self.mu_min, -g / self.mu_max)
                hi[idx] = np.where(g > 0, -g / self.mu_max, -g / self.mu_min)
                lo[idx] -= 1e-12 * np.abs(lo[idx]) + 1e-300
                hi[idx] += 1e-12 * np.abs(hi[idx]) + 1e-300
            else:
                hi[idx] = np.where(g > 0, np.minimum(hi[idx], t[idx]), hi[idx])
                lo[idx] = np.where(g <= 0, np.maximum(lo[idx], t[idx]), lo[idx])
            t_new = t[idx] - g / df
            if it == 0 and V0 is not None:
                # warm start (t is relative to the normalisation s0); bisected below
                # if it falls outside the bracket
                v0 = V0[nz]
                ok = np.isfinite(v0) & (v0 > 0)
                with np.errstate(divide="ignore", invalid="ignore"):
                    tw = -np.log(np.where(ok, v0, 1.0)) - s0
                t_new = np.where(ok, tw, t_new)
            root = g == 0
            t_new[root] = t[idx][root]
            # safeguard of the scalar paths: bisect when outside the open bracket
            # or when the step is not half the step before last
            lo_i, hi_i = lo[idx], hi[idx]
            bad = ~((lo_i < t_new) & (t_new < hi_i)) | (
                np.abs(t_new - t[idx]) > 0.5 * np.abs(step_older[idx]))
            bad &= ~root
            t_new[bad] = 0.5 * (lo_i[bad] + hi_i[bad])
            step = t_new - t[idx]
            step_older[idx] = step_old[idx]
            step_old[idx] = step
            t[idx] = t_new
            active[idx] = ~(root | (~bad & (np.abs(step) < _STEP_TOL))
                            | (hi_i - lo_i <= 1e-15 * (1.0 + np.abs(t_new))))
        else:
            raise RuntimeError("batched implicit Lyapunov solve did not converge")
        V[nz] = np.exp(-(s0 + t))
        return V


_CACHE: "OrderedDict[tuple, ImplicitLyapunov]" = OrderedDict()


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
