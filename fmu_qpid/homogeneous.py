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


def _poly_kernels(k0: int, k1: int, halley_tol: float, lnV_max: float):
    """Three functions of the coefficients c = [c_k0, ..., c_k1] (a list of floats)
    of f(s) = sum_k c_k e^{ks} = y^T P y, y = D_r(e^s) zeta (Eq. 27), with
    x = e^s = 1/V and f = x^k0 q(x), q(x) = sum_j c_{k0+j} x^j:

    ``log_derivatives(c, s)``: (g, d1, d2) = (ln f, (ln f)', (ln f)'') at s,
    or None where f <= 0; with u = x q'/q and w = x^2 q''/q,
    ln f = k0 s + ln q, (ln f)' = k0 + u and (ln f)'' = u + w - u^2.

    ``warm_halley(c, V0)``: up to three unguarded Halley steps on ln f from a
    warm start s = -ln V0, the evaluation inlined; (V, slope) when the steps
    shrink cubically below ``halley_tol``, else None (no V0 or one outside
    (1e-25, 1e25), a poor start, f <= 0, overflow, a root with |ln V| >
    ``lnV_max``): the bracketed iteration (:meth:`ImplicitLyapunov._solve_poly`)
    takes over. The slope is d1 at the last iterate moved to the root by
    d2 * step, as in :meth:`ImplicitLyapunov._newton_poly`.

    ``slope_sum(c, x)``: sum_k k c_k x^k = x^k0 (k0 q + x q'), i.e.
    y^T (PH + HP) y at lam = x.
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
           + block([unpack, "x = exp(s)"] + evaluate + ["return g, d1, d2"], 4)
           + "\ndef warm_halley(c, V0):\n"
           + block(["if V0 is None or not 1e-25 < V0 < 1e25:",
                    "    return None",
                    unpack,
                    "s = -log(V0)",
                    "step_prev = inf",
                    "try:",
                    "    for _ in range(3):",
                    "        x = exp(s)"], 4)
           + block(evaluate + [
               "den = 2.0*d1*d1 - g*d2",
               "if not den > 0.0:",
               "    return None",
               "step = -2.0*g*d1/den",
               "s += step",
               "a = abs(step)",
               f"if a < {halley_tol!r} and a < 0.5*step_prev:",
               f"    return (exp(-s), d1 + d2*step) if abs(s) <= {lnV_max!r} else None",
               "step_prev = a"], 12)
           + block(["except (OverflowError, ValueError):",
                    "    return None",
                    "return None"], 4)
           + "\ndef slope_sum(c, x):\n"
           + block([unpack] + _horner_source(d, second=False)
                   + [f"return x**{k0} * ({float(k0)!r}*q + x*dq)"], 4))
    ns: dict = {"exp": math.exp, "log": math.log, "inf": math.inf}
    exec(src, ns)  # noqa: S102 - the source is built above from integers and floats
    return ns["log_derivatives"], ns["warm_halley"], ns["slope_sum"]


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
            self._log_derivatives, self._warm_halley, self._slope_sum = _poly_kernels(
                k0, k1, _HALLEY_TOL, self._poly_lnV_max)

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
        if zeta.shape != self._shape:
            raise ValueError(f"zeta has shape {zeta.shape}; expected {self.weights.shape}")
        if self._poly is not None:
            # Fast path: integer exponents, raw coefficients, polynomial in lam.
            # (for |zeta| beyond ~1e150 numpy warns of overflow here and the
            # normalised path below takes over)
            c = self._coefficients(zeta)
            out = self._warm_halley(c, V0) or self._solve_poly(c, V0)  # (V, slope) or None
            if out is not None:
                return out
        return self._solve_normalised(zeta)

    def _solve_poly(self, c: list[float], V0: float | None) -> tuple[float, float] | None:
        """(V, slope) from the coefficients c_k0..c_k1 of f(s) = sum_k c_k e^{ks}.

        The bracketed iteration, from V0 if given (callers try the unguarded
        ``self._warm_halley(c, V0)`` first). None where raw coefficients do not
        do (f not positive or not finite, zeta = 0, a root too extreme): the
        caller then takes :meth:`_solve_normalised`.
        """
        try:
            csum = math.fsum(c)
        except (ValueError, OverflowError):  # inf - inf, or overflow, in fsum
            return None
        if not (math.isfinite(csum) and csum > 0.0):
            return None
        # The root lies between -ln(csum)/mu_max and -ln(csum)/mu_min.
        g0 = math.log(csum)
        b1, b2 = -g0 / self.mu_min, -g0 / self.mu_max
        s0 = b1  # cold start: coarse; the bracket fixes it
        if V0 is not None and V0 > 0.0 and math.isfinite(V0):
            # warm start, clamped into the bracket (a wild V0 would overflow)
            s0 = min(max(-math.log(V0), min(b1, b2)), max(b1, b2))
        return self._newton_poly(c, s0)

    def _solve_normalised(self, zeta: np.ndarray) -> tuple[float, float]:
        """(V, slope) for any finite zeta, overflow-free; (0, 0) at zeta = 0."""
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

    def _newton_poly(self, c: list[float], s: float) -> tuple[float, float] | None:
        """Root of ln p(e^s), p(lam) = sum_k c_k lam^k; Halley steps in a bracket.

        Returns (V, slope), or None when p overflows or the root is too extreme
        for raw coefficients (the caller falls back to the normalised path).
        """
        log_derivatives = self._log_derivatives
        mu_min, mu_max = self.mu_min, self.mu_max
        lo = hi = None
        step_old = step_older = math.inf
        for _ in range(_MAX_ITER):
            try:
                out = log_derivatives(c, s)
            except OverflowError:  # exp(s): Python floats raise instead of returning inf
                return None
            if out is None:  # p(e^s) <= 0
                return None
            g, d1, d2 = out
            if not (math.isfinite(g) and math.isfinite(d2)):
                return None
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
                hi = min(hi, s)
            else:
                lo = max(lo, s)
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
                # The slope d ln f/ds was evaluated at the previous iterate, an
                # O(step) ~ 1e-5 error; a first-order Taylor step (d2 = its
                # derivative) moves it to the returned root, O(step^2).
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
