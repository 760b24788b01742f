"""Batch simulation: N sampled-data closed loops advanced together in numpy.

:func:`simulate_batch` has the semantics of :func:`toolbox.sim.simulate.simulate_sampled`
for every run at once (the controller's step at each sample, a zero-order hold of
(u1, tau), d entering as B (ubar + d), rotor clipping counted, not applied); the law comes
from the controller's settings (:func:`batch_law`, :data:`LAWS`), the plant between samples
from RK4 substeps or, for Eq. (17), its exact hold. Runs keep the numbers a campaign needs
(:class:`BatchResult`). How the exact hold works and how it is checked: docs/campaigns.md
("Simulation").
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from fmu_qpid.controller import SETPOINT_INDEX, ImplicitPID, describe_V_range
from fmu_qpid.artifacts.design import SampleTimeError
from fmu_qpid.dynamics import MODELS, mixing_matrix, rhs_components
from fmu_qpid.params import STATE_NAMES, TORQUE_INDICES, QuadrotorParams, q_norm2

from toolbox.sim.metrics import SETTLE_SIGNALS, SETTLE_TOL
from toolbox.sim.hold import flyable
from toolbox.sim.result import sample_count
from toolbox.sim.simulate import Perturbation

__all__ = ["BatchResult", "BatchLaw", "ExplicitEulerLaw", "LAWS", "batch_law",
           "simulate_batch", "GaussianNoise"]

#: sigma indices of (phi, theta, psi) and of their rates.
_ANGLES = (4, 5, 7)
_RATES = (8, 9, 11)
#: sigma indices of the signals toolbox.sim.metrics.settling_time watches
_SETTLE = tuple(STATE_NAMES.index(n) for n in SETTLE_SIGNALS)


# ---------------------------------------------------------------------------
# the implicit V, batched
# ---------------------------------------------------------------------------

class BatchLyapunov:
    """V of Eq. (27) for many states at once, warm-started (integer weights).

    With lam = 1/V = e^s, zeta^T D_r(lam) P D_r(lam) zeta = f(s) = sum_k c_k
    lam^k; the coefficients c_k = sum_{r_i + r_j = k} P_ij zeta_i zeta_j come
    from two matrix products per batch. From a warm start (the previous
    sample's V) up to three Halley steps on ln f end where a step is below
    ``HALLEY_TOL`` (cubic convergence); the other rows
    take Newton steps on ln f safeguarded by the bracket that the slope bounds
    mu_min, mu_max of :class:`fmu_qpid.homogeneous.ImplicitLyapunov` give,
    which converge from any start (the scheme of that class's scalar solve).
    Rows that still fail (overflow at absurd scales) are solved by that
    class's own :meth:`~fmu_qpid.homogeneous.ImplicitLyapunov.solve`.

    Parameters
    ----------
    lyap : fmu_qpid.homogeneous.ImplicitLyapunov
        The controller's V (P, weights, mu_min, mu_max).
    """

    #: |Newton step| in ln V below which a row counts as converged (the next
    #: step would be ~1e-20: quadratic convergence), as in ImplicitLyapunov.
    STEP_TOL = 1e-10
    #: a Halley step (of at most three from the warm start) smaller than this
    #: ends the iteration, as in ImplicitLyapunov (cubic: the error left is
    #: ~|step|^3 < 1e-14)
    HALLEY_TOL = 2e-5
    MAX_ITER = 60

    def __init__(self, lyap) -> None:
        r = np.asarray(lyap.weights, dtype=float)
        if not np.all(r == np.round(r)):
            raise ValueError(f"the batch simulator needs integer dilation weights; found {r.tolist()}")
        ri = r.astype(int)
        P = np.asarray(lyap.P, dtype=float)
        n = r.size
        self.lyap = lyap
        self.n = n
        self.k0 = int(2 * ri.min())
        self.k1 = int(2 * ri.max())
        groups = sorted(set(ri.tolist()))
        # G = Pbig zeta: G[g n + i] = sum_{j: r_j = w_g} P_ij zeta_j; c = S G*zeta
        Pbig = np.zeros((n * len(groups), n))
        S = np.zeros((self.k1 - self.k0 + 1, n * len(groups)))
        for g, w in enumerate(groups):
            cols = ri == w
            Pbig[g * n:(g + 1) * n, cols] = P[:, cols]
            for i in range(n):
                S[ri[i] + w - self.k0, g * n + i] = 1.0
        self._Pbig, self._S, self._ng = Pbig, S, len(groups)
        self._k = np.arange(self.k0, self.k1 + 1, dtype=float)
        self._kpow = np.stack([self._k ** j for j in range(3)])
        self.mu_min, self.mu_max = float(lyap.mu_min), float(lyap.mu_max)

    def coefficients(self, zetaT: np.ndarray) -> np.ndarray:
        """c_k, k = k0..k1, shape (k1 - k0 + 1, N), from zeta^T of shape (n, N)."""
        G = self._Pbig @ zetaT
        G.reshape(self._ng, self.n, -1)[...] *= zetaT[None]
        return self._S @ G

    def sums(self, c: np.ndarray, lam: np.ndarray, orders: int = 2) -> np.ndarray:
        """sum_k k^j c_k lam^k for j = 0..orders-1, shape (orders, N).

        j = 0 is y^T P y, j = 1 is y^T (PH + HP) y (the derivative in s = ln lam).
        """
        X = np.empty_like(c)
        X[0] = lam ** self.k0
        for i in range(1, X.shape[0]):
            np.multiply(X[i - 1], lam, out=X[i])
        X *= c
        return self._kpow[:orders] @ X

    def solve(self, zetaT: np.ndarray, V0: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(V, slope, c) for zeta^T of shape (n, N); V0 (N,) warm start or None.

        ``slope`` is y^T (PH + HP) y at the root, y = D_r(1/V) zeta (the
        unsaturated denominator of K_I); V = slope = 0 where zeta = 0.
        """
        N = zetaT.shape[1]
        c = self.coefficients(zetaT)
        V = np.zeros(N)
        slope = np.zeros(N)
        with np.errstate(all="ignore"):
            nonzero = np.abs(zetaT).max(axis=0) > 0
            todo = nonzero.copy()
            if V0 is not None:
                v0 = np.asarray(V0, dtype=float)
                warm = np.flatnonzero(nonzero & np.isfinite(v0) & (v0 > 0))
                if warm.size:
                    cw = c[:, warm]
                    s = -np.log(v0[warm])
                    acc = np.zeros(warm.size, dtype=bool)
                    for _ in range(3):
                        f, f1, f2 = self.sums(cw, np.exp(s), 3)
                        g = np.log(f)
                        d1 = f1 / f
                        d2 = f2 / f - d1 * d1
                        den = 2.0 * d1 * d1 - g * d2
                        step = -2.0 * g * d1 / den
                        ok = ((np.abs(step) < self.HALLEY_TOL) & (den > 0) & (f > 0)
                              & np.isfinite(step) & ~acc)
                        i = warm[ok]
                        V[i] = np.exp(-(s[ok] + step[ok]))
                        slope[i] = d1[ok] + d2[ok] * step[ok]
                        acc |= ok
                        if acc.all():
                            break
                        s = np.where(np.isfinite(step), s + step, s)
                    todo[warm[acc]] = False
            rows = np.flatnonzero(todo)
            if rows.size:
                Vr, sr, done = self._bracketed(c[:, rows], None if V0 is None else
                                               np.asarray(V0, dtype=float)[rows])
                V[rows], slope[rows] = Vr, sr
                fail = rows[~done]
            else:
                fail = rows
        for i in fail:
            V[i], slope[i] = self.lyap.solve(zetaT[:, i])
        return V, slope, c

    def _bracketed(self, c: np.ndarray, V0: np.ndarray | None):
        """Safeguarded Newton on ln f for the columns of c; (V, slope, converged)."""
        csum = c.sum(axis=0)
        ok = np.isfinite(csum) & (csum > 0)
        g0 = np.log(np.where(ok, csum, 1.0))
        b1, b2 = g0 / self.mu_min, g0 / self.mu_max          # a bracket of ln V
        lo, hi = np.minimum(b1, b2), np.maximum(b1, b2)
        lo -= 1e-12 * np.abs(lo) + 1e-300
        hi += 1e-12 * np.abs(hi) + 1e-300
        s = -b1
        if V0 is not None:
            good = np.isfinite(V0) & (V0 > 0)
            s = np.where(good, -np.clip(np.log(np.where(good, V0, 1.0)), lo, hi), s)
        slo, shi = -hi, -lo                                   # the bracket of s = -ln V
        done = ~ok
        for _ in range(self.MAX_ITER):
            f, f1 = self.sums(c, np.exp(s))
            over = ~np.isfinite(f) | ~np.isfinite(f1)        # lam^k overflowed: s too large
            bad = over | ~(f > 0)
            g = np.log(np.where(bad, 1.0, f))
            d1 = f1 / np.where(bad, 1.0, f)
            shi = np.where(over | (~bad & (g > 0)), np.minimum(shi, s), shi)
            slo = np.where(~bad & (g <= 0), np.maximum(slo, s), slo)
            step = np.where(bad, 0.0, -g / d1)
            root = (g == 0) & ~bad
            small = (np.abs(step) < self.STEP_TOL) & ~bad
            s_new = s + step
            out = ~((slo < s_new) & (s_new < shi)) & ~small | bad
            s_new = np.where(out, 0.5 * (slo + shi), s_new)
            s_new = np.where(root, s, s_new)
            conv = root | small | (shi - slo <= 1e-15 * (1.0 + np.abs(s)))
            s = np.where(done, s, s_new)
            done |= conv
            if done.all():
                break
        f, f1 = self.sums(c, np.exp(s))
        slope = f1 / f
        done &= ok & np.isfinite(s) & (slope > 0)
        return np.exp(-s), slope, done


# ---------------------------------------------------------------------------
# the law, batched
# ---------------------------------------------------------------------------

class BatchLaw:
    """One discretisation of the implicit PID law, advanced for N runs at once.

    Subclasses implement :meth:`step` with the semantics of the scalar
    controller whose settings :meth:`supports` accepts.
    """

    #: the value of the controller's ``discretization`` setting this class implements
    discretization: str = ""

    def __init__(self, ctrl: ImplicitPID) -> None:
        self.ctrl = ctrl
        self.V = BatchLyapunov(ctrl.lyapunov)

    @classmethod
    def supports(cls, ctrl: ImplicitPID) -> bool:  # pragma: no cover - interface
        """Whether this class implements ``ctrl``'s settings (its ``discretization``)."""
        raise NotImplementedError

    @staticmethod
    def zeta(sigma: np.ndarray, setpoint: np.ndarray | None) -> np.ndarray:
        """T(psi) (sigma - sigma_ref) for sigma of shape (12, N); R(psi) at the measured psi."""
        z = sigma.copy()
        if setpoint is not None:
            z[list(SETPOINT_INDEX)] -= setpoint[:, None]
        psi = sigma[7]
        sn, cs = np.sin(psi), np.cos(psi)
        for i in (0, 2):
            a, b = z[i].copy(), z[i + 1].copy()
            z[i] = sn * a - cs * b          # R(psi)^T (a, b), as ImplicitPID.zeta
            z[i + 1] = cs * a + sn * b
        return z

    def true_V(self, sigma: np.ndarray, setpoint: np.ndarray | None, V0: np.ndarray | None
               ) -> np.ndarray:
        """V(T(psi)(sigma - sigma_ref)) of states (12, N): the certificate's V of the true
        state, when the controller measures another (noise)."""
        return self.V.solve(self.zeta(sigma, setpoint), V0)[0]

    def reset(self, N: int) -> None:  # pragma: no cover - interface
        """Start N runs: the controller's initial state (no time, no V warm start) in each."""
        raise NotImplementedError

    def step(self, t: float, sigma: np.ndarray, setpoint: np.ndarray | None):  # pragma: no cover
        """One sample at t (s) for every run: sigma, shape (12, N), is what the controller
        measures, setpoint (4,) or None; the dict of :meth:`ExplicitEulerLaw.step`."""
        raise NotImplementedError


def _discretization(ctrl) -> str:
    """The controller's discretisation of the law ("explicit_euler" when it has no such setting)."""
    d = getattr(ctrl, "discretization", None)
    return "explicit_euler" if d in (None, "explicit", "explicit_euler") else str(d)


class ExplicitEulerLaw(BatchLaw):
    """:meth:`ImplicitPID.step` as it is: explicit-Euler integral, Eq. (30)/(53).

    Every option of :class:`~fmu_qpid.controller.ImplicitPID` is honoured:
    ``integral``, ``saturation`` (V_a, V_b), ``V_floor`` and
    ``ki_denominator``. The V warm start is the controller's extrapolation
    2 V - V_prev clamped to [V/2, 2V] (it changes the iterations, not the root).
    """

    discretization = "explicit_euler"

    @classmethod
    def supports(cls, ctrl) -> bool:
        """True for the explicit law (``discretization`` "explicit", or no such setting)."""
        return _discretization(ctrl) == cls.discretization

    def __init__(self, ctrl: ImplicitPID) -> None:
        super().__init__(ctrl)
        d = ctrl.design
        self.weights = np.asarray(d.weights, dtype=float)
        self._wi = self.weights.astype(int)
        self._wmax = int(self._wi.max())
        # ubar = K y + zeta_I, zeta_I_dot = -P_I^-1 b * (P y)[8:12] / den  (B^T P = b * P[8:12])
        self._M = np.vstack([d.K, d.input_scaling[:, None] * d.P[8:12]])   # (8, 12)
        self._iq = (1.0 / d.q_vec)[:, None]                               # (4, 1)
        self.integral = bool(ctrl.integral)
        self.saturation = ctrl.saturation
        self.V_floor = ctrl.V_floor
        self.ki_implicit = ctrl.ki_denominator == "implicit"
        p = ctrl.params
        self.mass, self.g = float(p.mass), float(p.g)
        self._Minv = np.linalg.inv(mixing_matrix(p))
        self._w2 = (float(p.rpm_min) ** 2, float(p.rpm_max) ** 2)

    #: whether K_I's denominator may take the saturated V (ImplicitPID's ki_denominator)
    _saturated_den = True

    def _V_used(self, V: np.ndarray) -> np.ndarray:
        """The V inside D_r: V clipped to (V_a, V_b), floored at V_floor, or V itself."""
        if self.saturation is not None:
            return np.clip(V, self.saturation[0], self.saturation[1])
        if self.V_floor is not None:
            return np.maximum(V, self.V_floor)
        return V

    def _parts(self, y: np.ndarray, Vu: np.ndarray) -> np.ndarray:
        """(8, N): K y and b * (P y)[8:12] at y = D_r(1/V_used) zeta, shape (12, N)."""
        return self._M @ y

    def reset(self, N: int) -> None:
        """Zero integral state and rate, no time, no V warm start, for N runs."""
        self.zeta_I = np.zeros((4, N))
        self.zeta_I_dot = np.zeros((4, N))
        self.t_prev: float | None = None
        self.V_last = np.full(N, np.nan)
        self.V_prev = np.full(N, np.nan)

    def step(self, t: float, sigma: np.ndarray, setpoint: np.ndarray | None = None
             ) -> dict[str, np.ndarray]:
        """One sample for every run; sigma, shape (12, N), is what the controller measures.

        Returns ``ubar`` (4, N), ``U`` (4, N) = (u1, tau_phi, tau_theta, tau_psi),
        ``V``, ``V_used``, ``cos_prod`` = cos phi cos theta (N,), ``rotor_w2``
        (4, N) omega^2 before clipping, ``saturated`` (N,) and ``zeta_I`` (4, N),
        the integral state at t.
        """
        zeta = self.zeta(sigma, setpoint)
        N = zeta.shape[1]
        if self.t_prev is not None:
            self.zeta_I = self.zeta_I + (t - self.t_prev) * self.zeta_I_dot
        # warm start: the controller's extrapolation (ControllerState.warm_start)
        V, Vp = self.V_last, self.V_prev
        with np.errstate(invalid="ignore"):
            V0 = np.where(np.isnan(Vp), V, np.minimum(np.maximum(2.0 * V - Vp, 0.5 * V), 2.0 * V))
        Vl, slope, c = self.V.solve(zeta, V0)
        Vu = self._V_used(Vl)
        zero = Vl == 0.0
        lam = 1.0 / np.where(zero, 1.0, Vu)
        pw = np.empty((self._wmax + 1, N))
        pw[0] = 1.0
        for w in range(1, self._wmax + 1):
            np.multiply(pw[w - 1], lam, out=pw[w])
        y = zeta * pw[self._wi]                 # D_r(1/V_used) zeta
        out = self._parts(y, Vu)                # (8, N): K y, b * (P y)[8:12]
        ub = out[:4] + self.zeta_I
        if self.integral:
            den = slope
            if self.saturation is not None and not self.ki_implicit and self._saturated_den:
                moved = Vu != Vl
                if moved.any():
                    den = np.where(moved, self.V.sums(c, lam, 2)[1], slope)
            with np.errstate(divide="ignore", invalid="ignore"):
                zdot = out[4:] * (-self._iq / den)
        else:
            zdot = np.zeros_like(ub)
        if zero.any():  # zeta = 0 exactly: no error, no integration (ImplicitPID.law)
            ub[:, zero] = self.zeta_I[:, zero]
            zdot[:, zero] = 0.0
        # physical input and rotor speeds (ImplicitPID.physical); phi, theta = zeta[4:6]
        cprod = np.cos(zeta[4]) * np.cos(zeta[5])
        U = np.empty((4, N))
        U[0] = self.mass * (ub[2] + self.g) / cprod
        U[1:3] = ub[0:2]
        U[3] = ub[3]
        w2 = self._Minv @ U
        lo, hi = self._w2
        sat = ((w2 < lo) | (w2 > hi)).any(axis=0)
        # the new state (ImplicitPID.step: V_prev takes the old V, V the new one where > 0)
        self.zeta_I_dot = zdot
        self.t_prev = t
        old = self.V_last
        self.V_prev = old
        self.V_last = np.where(Vl > 0, Vl, old)
        return {"ubar": ub, "U": U, "V": Vl, "V_used": np.where(zero, 0.0, Vu),
                "cos_prod": cprod, "rotor_w2": w2, "saturated": sat, "zeta_I": self.zeta_I}


class SemiImplicitLaw(ExplicitEulerLaw):
    """:meth:`ImplicitPID.step` with ``discretization="semi_implicit"``: the gain frozen
    at the sample and applied to the implicit-Euler prediction of the hover loop,
    x = (I - (h/V_used) F)^-1 y, F = A_0 + B K (:class:`fmu_qpid.controller.SemiImplicit`,
    the same formula for N runs); V_used floored at h/c; K_I's denominator is Theorem 2's
    implicit V (the explicit-Euler integral update is the same)."""

    discretization = "semi_implicit"
    _saturated_den = False

    @classmethod
    def supports(cls, ctrl) -> bool:
        """True for ``discretization`` "semi_implicit"."""
        return _discretization(ctrl) == cls.discretization

    def __init__(self, ctrl: ImplicitPID) -> None:
        super().__init__(ctrl)
        from fmu_qpid.controller import SemiImplicit

        self.h = float(ctrl.sample_time)
        self.semi = SemiImplicit(ctrl.design, self.h)

    def _V_used(self, V: np.ndarray) -> np.ndarray:
        return np.maximum(super()._V_used(V), self.semi.V_min)

    def _parts(self, y: np.ndarray, Vu: np.ndarray) -> np.ndarray:
        return self.semi.parts_batch(y, self.h / Vu)


#: The batched law variants, tried in order by :func:`batch_law`.
LAWS: list[type[BatchLaw]] = [ExplicitEulerLaw, SemiImplicitLaw]


def batch_law(ctrl: ImplicitPID) -> BatchLaw:
    """The :class:`BatchLaw` implementing ``ctrl``'s settings, or a ValueError.

    Only :class:`~fmu_qpid.controller.ImplicitPID` itself is accepted (a
    subclass may change ``step``); its ``discretization`` setting (absent:
    explicit Euler) selects the class.
    """
    if type(ctrl) is not ImplicitPID:
        raise TypeError(f"the batch simulator runs fmu_qpid.controller.ImplicitPID; found "
                        f"{type(ctrl).__module__}.{type(ctrl).__qualname__}")
    for cls in LAWS:
        if cls.supports(ctrl):
            return cls(ctrl)
    raise ValueError(f"the batch simulator has no law for discretization = "
                     f"{_discretization(ctrl)!r}; it implements "
                     f"{[c.discretization for c in LAWS]}")


# ---------------------------------------------------------------------------
# measurement noise
# ---------------------------------------------------------------------------

class GaussianNoise:
    """White Gaussian measurement noise, one reproducible stream per run.

    Run ``i`` of a batch draws from ``numpy.random.default_rng(SeedSequence(seed,
    spawn_key=(run_ids[i], 1)))``, so its noise does not depend on which other
    runs share its batch (a campaign's run replays alone with the same noise).

    Parameters
    ----------
    level : float or array of shape (12,)
        Standard deviation added to each measured state, sigma units (m, m/s,
        rad, rad/s).
    seed : int
        The campaign seed.
    run_ids : array of int, shape (N,)
        Global index of each run of the batch.
    """

    def __init__(self, level, seed: int, run_ids: Sequence[int]) -> None:
        lv = np.broadcast_to(np.asarray(level, dtype=float), (12,)).copy()
        if not (np.all(np.isfinite(lv)) and np.all(lv >= 0)):
            raise ValueError(f"noise level = {level!r}; expected finite numbers >= 0")
        self.level = lv
        self._rngs = [np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(r), 1)))
                      for r in run_ids]

    def block(self, n: int) -> np.ndarray:
        """The next n samples of every run, shape (n, 12, N)."""
        out = np.empty((n, 12, len(self._rngs)))
        for i, g in enumerate(self._rngs):
            out[:, :, i] = g.standard_normal((n, 12))
        out *= self.level[:, None]
        return out


class UniformNoise(GaussianNoise):
    """Bounded measurement noise, uniform in the box |nu_i| <= bound_i, one reproducible
    stream per run (as :class:`GaussianNoise`, spawn key (run, 2)): the noise a design's
    ``[design] noise`` bound speaks of (docs/theory/noise.md).

    Parameters
    ----------
    bound : array of shape (12,)
        The half-widths, sigma units (m, m/s, rad, rad/s).
    seed, run_ids : as :class:`GaussianNoise`.
    """

    def __init__(self, bound, seed: int, run_ids: Sequence[int]) -> None:
        super().__init__(bound, seed, run_ids)
        self._rngs = [np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(r), 2)))
                      for r in run_ids]

    def block(self, n: int) -> np.ndarray:
        """The next n samples of every run, shape (n, 12, N), each in its box."""
        out = np.empty((n, 12, len(self._rngs)))
        for i, g in enumerate(self._rngs):
            out[:, :, i] = g.uniform(-1.0, 1.0, (n, 12))
        out *= self.level[:, None]
        return out


class BiasNoise(GaussianNoise):
    """A constant measurement error per run, at a corner of the box |nu_i| <= bound_i (a
    sensor bias, the other extreme of what a ``[design] noise`` bound admits besides
    :class:`UniformNoise`): run i's signs from ``SeedSequence(seed, spawn_key=(run_ids[i],
    3))``, or ``corners`` given.

    Parameters
    ----------
    bound : array of shape (12,)
        The half-widths, sigma units (m, m/s, rad, rad/s).
    seed, run_ids : as :class:`GaussianNoise`.
    corners : array of shape (N, 12) of +-1 (or any values in [-1, 1]), optional
        The error of each run as a fraction of ``bound``, in place of the random corners.
    """

    def __init__(self, bound, seed: int, run_ids: Sequence[int], corners=None) -> None:
        super().__init__(bound, seed, run_ids)
        if corners is None:
            corners = [np.where(np.random.default_rng(np.random.SeedSequence(
                int(seed), spawn_key=(int(r), 3))).random(12) < 0.5, -1.0, 1.0) for r in run_ids]
        c = np.asarray(corners, dtype=float)
        if c.shape != (len(self._rngs), 12) or not np.all(np.abs(c) <= 1.0):
            raise ValueError(f"corners of shape {c.shape}; expected ({len(self._rngs)}, 12) "
                             "values in [-1, 1] (fractions of the bound)")
        self.error = (c * self.level).T                     # (12, N)

    def block(self, n: int) -> np.ndarray:
        """The next n samples of every run, shape (n, 12, N): the same error each time."""
        return np.broadcast_to(self.error, (n, *self.error.shape)).copy()


#: The signals a ``[design] noise`` box is flown with (:func:`box_noise`), in words.
BOX_SIGNALS = {"uniform": "noise uniform in [design] noise",
               "bias": "a constant bias at a corner of [design] noise"}


def box_noise(signal: str, bound, seed: int, run_ids: Sequence[int]) -> GaussianNoise:
    """The measurement error of runs ``run_ids`` within the box ``bound`` (shape (12,)) for
    ``signal`` ("uniform": :class:`UniformNoise`; "bias": :class:`BiasNoise`), seeded per run."""
    kinds = {"uniform": UniformNoise, "bias": BiasNoise}
    if signal not in kinds:
        raise ValueError(f"noise signal {signal!r}; expected one of {list(BOX_SIGNALS)}")
    return kinds[signal](bound, seed, run_ids)


# ---------------------------------------------------------------------------
# plants under a zero-order hold
# ---------------------------------------------------------------------------

#: 4-point Gauss-Lobatto nodes on [0, 1] and weights (exact for degree 5).
_LOBATTO_NODES = (0.0, 0.5 - 0.5 / math.sqrt(5.0), 0.5 + 0.5 / math.sqrt(5.0), 1.0)
_LOBATTO_WEIGHTS = (1.0 / 12.0, 5.0 / 12.0, 5.0 / 12.0, 1.0 / 12.0)
_POS = [0, 1, 6]          # x, y, z
_VEL = [2, 3, 10]         # vx, vy, vz
_ANG = list(_ANGLES)
_RAT = list(_RATES)


@dataclass(frozen=True)
class _PlantInertias:
    """The parameters the right-hand side reads, with the inertias per run (arrays of
    shape (N,), kg m^2): the nominal mass (the mass factor is folded into u1)."""

    mass: float
    g: float
    Ixx: np.ndarray
    Iyy: np.ndarray
    Izz: np.ndarray


class _Plant:
    """The plant's right-hand side on states stored as rows, shape (12, N).

    ``U`` (4, N) is the held input and ``D`` (4, N) the disturbance; a mass
    and common inertia mismatch (factors ``sm``, ``si`` of shape (N,)) is
    folded into the input: Eq. (17) and the rigid body depend on u1/m and,
    for a common inertia factor, on (tau + d_tau)/I only.
    """

    def __init__(self, params, model, D, sm, si, perturbation, sk=None, sc=None):
        self.params, self.model, self.perturbation = params, model, perturbation
        self.sm, self.si = sm, si
        # si of shape (3, N): per-axis inertia factors (Eq. 17: eta'' = tau / I per axis,
        # folded into the input; the rigid body below); sk, sc: the rotors' k_thrust,
        # c_drag factors (u_true = diag(sk, sk, sk, sc) u, the mixer's rows scale with k, c)
        self.sk, self.sc = (1.0 if sk is None else sk), (1.0 if sc is None else sc)
        self._si = (si, si, si) if si is None or np.ndim(si) == 1 else tuple(si)
        # the rigid body with per-axis factors: J(eta) and C(eta, eta_dot) mix the three
        # inertias, so they cannot be folded into the torques; the plant's own inertias
        # (arrays over the batch) go to the right-hand side instead
        self._rigid_axes = (model == "rigid_body" and si is not None and np.ndim(si) == 2
                            and np.any(si != si[0]))
        if self._rigid_axes:
            self.params = _PlantInertias(params.mass, params.g, params.Ixx * si[0],
                                         params.Iyy * si[1], params.Izz * si[2])
        if sm is None:
            self.D = list(D)
        else:
            Dz = np.zeros_like(D)
            Dz[2] = D[2]
            self.D = list(Dz)
            self._Dt = D
        self.U: list = []
        self._reps, self._Drep = 1, self.D

    def hold(self, U: np.ndarray) -> None:
        """Set the input held over the next sample, (u1, tau_phi, tau_theta, tau_psi), (4, N)."""
        if self.sm is None:
            self.U = list(U)
        else:
            D, (ix, iy, iz), k = self._Dt, self._si, self.sk
            if self._rigid_axes:
                ix = iy = iz = 1.0          # (the plant's inertias are in self.params)
            self.U = [k * U[0] / self.sm, (k * U[1] + D[0]) / ix, (k * U[2] + D[1]) / iy,
                      (self.sc * U[3] + D[3]) / iz]

    def components(self, S, reps: int = 1) -> list:
        """dsigma/dt components at the rows of S; ``reps`` stacked copies of the batch."""
        U, D = self.U, self.D
        if reps > 1:
            U = [np.tile(v, reps) for v in U]
            if self._reps != reps:
                self._Drep, self._reps = [np.tile(v, reps) for v in D], reps
            D = self._Drep
        return rhs_components(S, U, self.params, self.model, D)

    def __call__(self, t: float, S: np.ndarray) -> np.ndarray:
        """dsigma/dt, shape (12, N)."""
        F = self.components(S)
        out = np.empty_like(S)
        for i, v in enumerate(F):
            out[i] = v
        if self.perturbation is not None:
            from toolbox.sim.simulate import perturbed
            out = perturbed(out.T, t, S.T, self.perturbation).T
        return out


def _hold_rk4(f: Callable, t: float, S: np.ndarray, dt: float, substeps: int) -> np.ndarray:
    """RK4 substeps over one hold, as simulate_sampled takes them."""
    h = dt / substeps
    tt = t
    for _ in range(substeps):
        k1 = f(tt, S)
        k2 = f(tt + h / 2, S + h / 2 * k1)
        k3 = f(tt + h / 2, S + h / 2 * k2)
        k4 = f(tt + h, S + h * k3)
        S = S + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        tt += h
    return S


def _hold_exact_paper(plant: _Plant, S: np.ndarray, dt: float) -> np.ndarray:
    """One hold of Eq. (17): attitude exact, translation by Gauss-Lobatto quadrature.

    Under a constant (u1, tau, d) the angular accelerations alpha of Eq. (17)
    are constant, so (phi, theta, psi)(s) = eta0 + omega0 s + alpha s^2/2
    exactly, and v(h) = v0 + int_0^h a(s) ds, p(h) = p0 + h v0 + int_0^h
    (h - s) a(s) ds, a(s) the translational acceleration at the attitude of
    time s (Eq. 17 is autonomous). States as rows, (12, N).
    """
    N = S.shape[1]
    F0 = plant.components(S)
    alpha = [F0[i] for i in _RAT]
    a0 = [F0[i] for i in _VEL]
    # the three later nodes side by side: rows of length 3N
    Sn = np.tile(S, 3)
    for j, c in enumerate(_LOBATTO_NODES[1:]):
        s = c * dt
        cols = slice(j * N, (j + 1) * N)
        for a, i in enumerate(_ANG):
            Sn[i, cols] = S[i] + S[_RAT[a]] * s + alpha[a] * (0.5 * s * s)
    F = plant.components(Sn, reps=3)
    w = _LOBATTO_WEIGHTS
    x1, x2 = _LOBATTO_NODES[1], _LOBATTO_NODES[2]
    wp1, wp2 = w[1] * (1 - x1), w[2] * (1 - x2)
    out = Sn[:, 2 * N:].copy()  # its angles hold eta(h)
    for a0i, i, p in zip(a0, _VEL, _POS):
        A = F[i]
        a1, a2, a3 = A[:N], A[N:2 * N], A[2 * N:]
        out[i] = S[i] + dt * (w[0] * a0i + w[1] * a1 + w[2] * a2 + w[3] * a3)
        out[p] = S[p] + dt * (S[i] + dt * (w[0] * a0i + wp1 * a1 + wp2 * a2))
    for a, i in enumerate(_RAT):
        out[i] = S[i] + alpha[a] * dt
    return out


# ---------------------------------------------------------------------------
# the batch result
# ---------------------------------------------------------------------------

@dataclass
class BatchResult:
    """What a batch run keeps: per-run numbers, and trajectories if recorded.

    ``stats[name]`` has a leading axis of length N (one entry per run); every
    number is of the true state (with measurement noise, V too is solved again
    for it):

    ``V0`` V(sigma_0); ``Vbar0`` V(sigma_0) + d^T P_I d (zeta_I(0) = 0);
    ``V_max``; ``t_left`` first sample time with V > 1 (NaN: never);
    ``max_abs`` (N, 12) max |sigma_j| over the samples; ``max_xy``,
    ``max_vxy`` max radius of (x, y) and (vx, vy); ``u1_min``, ``u1_max``
    commanded thrust (N); ``u1_eff_min``, ``u1_eff_max`` the thrust acting with
    d, m (ubar_3 + d_3 + g)/(cos phi cos theta) (N); ``rotor_saturated_samples``;
    ``rotor_w2_min``, ``rotor_w2_max`` (N, 4) the extremes of the commanded omega^2
    before clipping (RPM^2); ``torque_max`` (N, 3) max |commanded tau_phi, tau_theta,
    tau_psi| (N m);
    ``settling_time`` as :func:`toolbox.sim.metrics.settling_time` on the samples
    (NaN: not settled by t_end); ``decrease_excess`` max over the samples before
    V first falls to the law's lower V (floor or V_a) of Vbar(t) - (Vbar(0) -
    gamma t), Vbar = V + (zeta_I + d)^T P_I (zeta_I + d) (Theorem 2: <= 0 in continuous
    time); ``V_max_settled`` max V at the samples from the run's settling bound
    Vbar(0)/gamma on (NaN: t_end before it); ``final_error`` max(|x|, |y|, |z|, |psi|) at
    t_end; ``V_final`` V at t_end (of the true state, not floored; that of the frozen state
    for a diverged run); ``diverged``
    and ``t_diverged``.

    ``traj`` (``record=True``): ``sigma`` (N, n+1, 12), ``zeta_I`` (N, n+1, 4),
    ``ubar`` (N, n+1, 4), ``u1``, ``V``, ``V_used`` (N, n+1; the controller's,
    as simulate_sampled records them), ``rotor_w2``
    (N, n+1, 4) omega^2 before clipping (RPM^2), ``saturated`` (N, n+1).
    """

    t: np.ndarray
    stats: dict[str, np.ndarray]
    traj: dict[str, np.ndarray] | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n_runs(self) -> int:
        """N, the number of runs of the batch."""
        return int(self.stats["V0"].shape[0])

    def result(self, i: int):
        """Run i as a :class:`toolbox.sim.result.Result` with simulate_sampled's signals."""
        from toolbox.sim.result import UBAR_NAMES, ZETA_I_NAMES, Result

        if self.traj is None:
            raise ValueError("the batch was run with record=False: no trajectories to return")
        tr = self.traj
        sig = {n: tr["sigma"][i, :, j].copy() for j, n in enumerate(STATE_NAMES)}
        ub = tr["ubar"][i]
        lo, hi = self.meta["rpm_limits"]
        rpm = np.sqrt(np.clip(tr["rotor_w2"][i], lo * lo, hi * hi))
        sig.update({"V": tr["V"][i].copy(), "V_used": tr["V_used"][i].copy(),
                    "u1": tr["u1"][i].copy(), "tau_phi": ub[:, 0].copy(),
                    "tau_theta": ub[:, 1].copy(), "tau_psi": ub[:, 3].copy()})
        for j, n in enumerate(UBAR_NAMES):
            sig[n] = ub[:, j].copy()
        for j, n in enumerate(ZETA_I_NAMES):
            sig[n] = tr["zeta_I"][i, :, j].copy()
        for j in range(4):
            sig[f"rotor_rpm_{j + 1}"] = rpm[:, j]
        sig["rotor_saturated"] = tr["saturated"][i].astype(float)
        sig["outside_certificate"] = (tr["V"][i] > 1).astype(float)
        meta = {k: v for k, v in self.meta.items() if k != "rpm_limits"}
        meta.update({"run": i, "d": self.meta["d"][i].tolist() if "d" in self.meta else None})
        return Result(self.t.copy(), sig, meta)


# ---------------------------------------------------------------------------
# the batch simulation
# ---------------------------------------------------------------------------

def _as_batch(name: str, value, N: int | None, n: int) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != n or (N is not None and a.shape[0] not in (1, N)):
        raise ValueError(f"{name} has shape {np.shape(value)}; expected ({n},) or (N, {n})"
                         + (f" with N = {N}" if N is not None else ""))
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite entries")
    return a if N is None or a.shape[0] == N else np.repeat(a, N, axis=0)


def simulate_batch(ctrl: ImplicitPID, sigma0, t_end: float, dt: float, *,
                   d=None, model: str = "paper", substeps: int = 4,
                   setpoint: Sequence[float] | None = None,
                   perturbation: Perturbation | None = None,
                   noise: GaussianNoise | None = None,
                   plant_scale: Mapping[str, Any] | None = None,
                   integrator: str = "auto", allow_unsafe: bool = False,
                   record: bool = False, settle_tol: float = SETTLE_TOL,
                   noise_block: int = 256, vbar_of_plant: bool = False) -> BatchResult:
    """N sampled-data closed loops at once, with simulate_sampled's semantics.

    Parameters
    ----------
    ctrl : ImplicitPID
        The controller; its settings choose the batched law (:func:`batch_law`),
        its state is not used or changed.
    sigma0 : array, shape (N, 12) or (12,)
        Initial states, sigma order, SI units, rad.
    t_end, dt : float
        Horizon and sample time, s; t_end = n dt (:func:`toolbox.sim.result.sample_count`).
    d : array, shape (N, 4) or (4,), optional
        Constant disturbances in ubar units (N m, N m, m/s^2, N m), B (ubar + d).
    model : "paper" or "rigid_body"
        The plant (:func:`fmu_qpid.dynamics.rhs`).
    substeps : int
        RK4 substeps per sample (``integrator="rk4"``), as simulate_sampled.
    setpoint : (x, y, z, psi), optional
        One setpoint for every run.
    perturbation : Perturbation, optional
        f1 / f2 of Eq. (49)-(50) (RK4 integrator only).
    noise : GaussianNoise, optional
        Measurement noise on the sigma the controller sees (the plant and the
        statistics use the true sigma).
    plant_scale : {"mass": (N,), "inertia": (N,) or (N, 3), "k_thrust": (N,), "c_drag": (N,)}, optional
        Plant mismatch: the plant's mass, its three inertias (one common factor, or one
        per axis for the paper plant) and its rotors' k_thrust, c_drag are the
        controller's times these factors (the controller keeps its own).
    integrator : "auto", "rk4" or "exact_hold"
        "auto": "exact_hold" for the paper plant without perturbation, else "rk4".
    allow_unsafe : bool
        As in simulate_sampled: a dt above the design's safe sample time raises
        :class:`~fmu_qpid.artifacts.design.SampleTimeError` unless this is set (then it warns).
    record : bool
        Keep the trajectories (memory ~ 30 N n floats).
    vbar_of_plant : bool
        With ``plant_scale``: ``Vbar0`` and ``decrease_excess`` of each run's own plant,
        Vbar = V + q (zeta_I + d_eff)^T diag(beta) (zeta_I + d_eff) (the Lyapunov function
        of a plant of a spec's ``[uncertainty]``, docs/theory/uncertainty.md), instead of
        the controller's V + q ||zeta_I + d||^2.
    settle_tol : float
        Threshold of the settling time, m / rad.

    Returns
    -------
    BatchResult
    """
    if not (isinstance(dt, (int, float)) and dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt = {dt!r}; expected a sample time > 0")
    if not (isinstance(t_end, (int, float)) and math.isfinite(t_end) and t_end >= dt):
        raise ValueError(f"t_end = {t_end!r}; expected a time >= dt = {dt}")
    if model not in MODELS:
        raise ValueError(f"model = {model!r} is unknown; expected one of {list(MODELS)}")
    if not (isinstance(substeps, int) and substeps >= 1):
        raise ValueError(f"substeps = {substeps!r}; expected an integer >= 1")
    law = batch_law(ctrl)
    S0 = _as_batch("sigma0", sigma0, None, 12)
    N = S0.shape[0]
    D = _as_batch("d", np.zeros(4) if d is None else d, N, 4)
    sp = None if setpoint is None else _as_batch("setpoint", setpoint, 1, 4)[0]
    if integrator == "auto":
        integrator = "exact_hold" if model == "paper" and perturbation is None else "rk4"
    if integrator not in ("rk4", "exact_hold"):
        raise ValueError(f"integrator = {integrator!r}; expected 'auto', 'rk4' or 'exact_hold'")
    if integrator == "exact_hold" and (model != "paper" or perturbation is not None):
        raise ValueError("integrator 'exact_hold' holds for the paper plant (Eq. 17) without "
                         f"perturbation only; found model = {model!r}, perturbation = "
                         f"{None if perturbation is None else perturbation.kind!r}")
    design = ctrl.design
    n = sample_count(t_end, dt, "simulate_batch")
    if ctrl.sample_time is not None and dt > ctrl.sample_time * (1 + 1e-9):
        raise SampleTimeError(f"sample time dt = {dt:.6g} s is longer than the "
                              f"controller's declared sample_time = {ctrl.sample_time:.6g} s")
    # the safe period of the configuration flown, from a table checked against K
    ctrl.checked = flyable(ctrl.checked)          # (once per controller: a value, kept)
    safe = ctrl.safe_dt_by(ctrl.checked.design)
    if dt > safe * (1 + 1e-9):
        msg = (f"sample time dt = {dt:.6g} s exceeds the tested sample time {safe:.6g} s of "
               f"{design.label} with {describe_V_range(*ctrl.V_range)} "
               "(zero-order hold of the frozen-V loop)")
        if (design.sample_time or {}).get("tested"):           # (the sampled test's period)
            msg += f"; {design.sample_time_label(dt)}"
        if not allow_unsafe:
            raise SampleTimeError(msg)
        warnings.warn(msg, RuntimeWarning, stacklevel=2)
    params: QuadrotorParams = ctrl.params
    sm = si = sk = sc = None
    if plant_scale is not None:
        unknown = sorted(set(plant_scale) - {"mass", "inertia", "k_thrust", "c_drag"})
        if unknown:
            raise ValueError(f"plant_scale keys {unknown}; expected 'mass', 'inertia', "
                             "'k_thrust', 'c_drag'")

        def factor(key):
            return _as_batch(f"plant_scale[{key!r}]",
                             np.reshape(plant_scale.get(key, 1.0), (-1, 1)), N, 1)[:, 0]

        sm, sk, sc = factor("mass"), factor("k_thrust"), factor("c_drag")
        inertia = np.asarray(plant_scale.get("inertia", 1.0), dtype=float)
        if inertia.ndim == 2 and inertia.shape[-1] == 3:      # per axis, (N, 3)
            si = _as_batch("plant_scale['inertia']", inertia, N, 3).T.copy()
        else:
            si = factor("inertia")
        if any(np.any(f <= 0) for f in (sm, si, sk, sc)):
            raise ValueError("plant_scale factors must be > 0")
    S = np.ascontiguousarray(S0.T)          # states as rows, (12, N)
    DT = np.ascontiguousarray(D.T)          # (4, N)
    plant = _Plant(params, model, DT, sm, si, perturbation, sk, sc)

    t = np.arange(n + 1) * dt
    gamma, q = float(design.gamma), design.q
    qcol = design.q_vec[:, None]                         # P_I's diagonal, (4, 1)
    V_lo = ctrl.V_range[0]       # (V_a, the V floor, the semi-implicit floor h/c, or 0)
    law.reset(N)
    max_abs = np.zeros((12, N))
    st = {
        "max_xy": np.zeros(N), "max_vxy": np.zeros(N),
        "V_max": np.zeros(N), "t_left": np.full(N, np.nan),
        "u1_min": np.full(N, np.inf), "u1_max": np.full(N, -np.inf),
        "u1_eff_min": np.full(N, np.inf), "u1_eff_max": np.full(N, -np.inf),
        "rotor_saturated_samples": np.zeros(N, dtype=np.int64),
        "rotor_w2_min": np.full((4, N), np.inf), "rotor_w2_max": np.full((4, N), -np.inf),
        "torque_max": np.zeros((3, N)),
        "decrease_excess": np.full(N, -np.inf),
        "V_max_settled": np.full(N, -np.inf),
        "diverged": np.zeros(N, dtype=bool), "t_diverged": np.full(N, np.nan),
    }
    beta, D_eff = np.ones((4, N)), DT
    if vbar_of_plant and sm is not None:
        rho = sk / sm
        ix, iy, iz = plant._si
        beta = np.vstack([sk / ix, sk / iy, rho, sc / iz])
        D_eff = np.vstack([DT[0] / sk, DT[1] / sk,
                           DT[2] / rho + params.g * (1.0 - 1.0 / rho), DT[3] / sc])
    qdd = (np.sum(qcol * beta * D_eff * D_eff, axis=0) if vbar_of_plant else q_norm2(q, D))
    last_above = np.full(N, -1, dtype=np.int64)
    decreasing = np.ones(N, dtype=bool)
    dead = np.zeros(N, dtype=bool)
    frozen = None
    keys = ("sigma", "zeta_I", "ubar", "u1", "V", "V_used", "rotor_w2", "saturated")
    rec: dict[str, list] | None = {k: [] for k in keys} if record else None
    mass, g = float(params.mass), float(params.g)
    noise_buf, noise_pos = None, 0
    V_true = None
    settle_rows = list(_SETTLE)
    wall = time.perf_counter()
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for k in range(n + 1):
            meas = S
            if noise is not None:
                if noise_buf is None or noise_pos == noise_buf.shape[0]:
                    noise_buf, noise_pos = noise.block(min(noise_block, n + 1 - k)), 0
                meas = S + noise_buf[noise_pos]
                noise_pos += 1
            out = law.step(float(t[k]), meas, sp)
            ub, U, zI = out["ubar"], out["U"], out["zeta_I"]
            # the certificate's V is that of the true state; under noise the law's is another
            V = out["V"] if noise is None else law.true_V(S, sp, V_true)
            V_true = V
            # -- the running numbers, on the true state
            np.maximum(max_abs, np.abs(S), out=max_abs)
            np.maximum(st["max_xy"], np.hypot(S[0], S[1]), out=st["max_xy"])
            np.maximum(st["max_vxy"], np.hypot(S[2], S[3]), out=st["max_vxy"])
            np.maximum(st["V_max"], V, out=st["V_max"])
            if (V > 1.0).any():
                left = (V > 1.0) & np.isnan(st["t_left"])
                st["t_left"][left] = t[k]
            u1 = U[0]
            u1_eff = mass * (ub[2] + DT[2] + g) / out["cos_prod"]
            np.minimum(st["u1_min"], u1, out=st["u1_min"])
            np.maximum(st["u1_max"], u1, out=st["u1_max"])
            np.minimum(st["u1_eff_min"], u1_eff, out=st["u1_eff_min"])
            np.maximum(st["u1_eff_max"], u1_eff, out=st["u1_eff_max"])
            st["rotor_saturated_samples"] += out["saturated"]
            np.minimum(st["rotor_w2_min"], out["rotor_w2"], out=st["rotor_w2_min"])
            np.maximum(st["rotor_w2_max"], out["rotor_w2"], out=st["rotor_w2_max"])
            np.maximum(st["torque_max"], np.abs(ub[list(TORQUE_INDICES)]), out=st["torque_max"])
            if k == 0:
                st["V0"] = V.copy()
                st["Vbar0"] = V + qdd
            decreasing &= V > V_lo
            # the true V after the run's settling bound Vbar(0)/gamma (the noise claim)
            np.maximum(st["V_max_settled"], np.where(t[k] >= st["Vbar0"] / gamma, V, -np.inf),
                       out=st["V_max_settled"])
            zd = zI + D_eff
            zQz = (float(q) * np.einsum("in,in->n", zd, zd) if isinstance(q, float) and not vbar_of_plant
                   else np.einsum("in,in->n", qcol * beta * zd, zd))
            excess = V + zQz - (st["Vbar0"] - gamma * t[k])
            np.maximum(st["decrease_excess"], np.where(decreasing, excess, -np.inf),
                       out=st["decrease_excess"])
            err = np.abs(S[settle_rows]).max(axis=0)
            last_above[err > settle_tol] = k
            if rec is not None:
                for key, v in (("sigma", S), ("zeta_I", zI), ("ubar", ub), ("u1", u1), ("V", out["V"]),
                               ("V_used", out["V_used"]), ("rotor_w2", out["rotor_w2"]),
                               ("saturated", out["saturated"])):
                    rec[key].append(np.array(v, copy=True))
            if k == n:
                break
            # -- the plant over [t_k, t_k + dt] under the held input
            plant.hold(U)
            if integrator == "rk4":
                S_new = _hold_rk4(plant, float(t[k]), S, dt, substeps)
            else:
                S_new = _hold_exact_paper(plant, S, dt)
            bad = ~np.isfinite(S_new).all(axis=0) | (np.abs(S_new[4:6]).max(axis=0) >= 0.5 * np.pi)
            if bad.any() or dead.any():
                new_dead = bad & ~dead
                if new_dead.any():
                    st["diverged"][new_dead] = True
                    st["t_diverged"][new_dead] = t[k] + dt
                    frozen = S.copy() if frozen is None else np.where(new_dead, S, frozen)
                    dead |= new_dead
                S_new = np.where(dead, frozen, S_new)
            S = S_new
    st["V_max_settled"][np.isneginf(st["V_max_settled"])] = np.nan   # (t_end before the bound)
    st["max_abs"] = max_abs.T.copy()
    for key in ("rotor_w2_min", "rotor_w2_max", "torque_max"):
        st[key] = st[key].T.copy()
    settle = np.where(last_above < 0, 0.0, t[np.minimum(last_above + 1, n)])
    settle[(last_above == n) | dead] = np.nan
    st["settling_time"] = settle
    st["final_error"] = np.abs(S[settle_rows]).max(axis=0)
    st["V_final"] = np.array(V_true, copy=True)
    meta = {"mode": "sampled-batch", "dt": dt, "substeps": substeps, "model": model,
            "integrator": integrator, "design": design.name, "integral": ctrl.integral,
            "saturation": ctrl.saturation, "V_floor": ctrl.V_floor, "law": law.discretization,
            "gamma": gamma, "q": q, "V_lo": V_lo, "n_runs": N, "n_samples": n + 1,
            "settle_tol": settle_tol, "d": D, "rpm_limits": (params.rpm_min, params.rpm_max),
            "perturbation": None if perturbation is None else perturbation.kind,
            "wall_time_s": time.perf_counter() - wall}
    traj = None
    if rec is not None:
        # (n+1, rows, N) -> (N, n+1, rows)
        traj = {k: np.moveaxis(np.stack(v), -1, 0) for k, v in rec.items()}
    return BatchResult(t, st, traj, meta)
