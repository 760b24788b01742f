"""Rest points of the sampled semi-implicit loop away from the origin.

Under a hold of period h the semi-implicit law (:class:`fmu_qpid.controller.SemiImplicit`)
applies ubar = K x + zeta_I and integrates zeta_I_dot = -P_I^-1 B^T P x / den, with the
prediction x = (I - s F)^-1 y, y = D_r(1/V) zeta, s = h / V and F = A_0 + B K. Take the
plant at rest with only position errors e = (x, y, z, psi): the angles, velocities and
rates are zero, so Eq. (17) and the rigid body are at their hover point A_0, and they stay
there under a held input that balances the disturbance. The sampled loop is then at rest
wherever

    B^T P x = 0   (the integral stands still)   and   K x + zeta_I + d = 0   (balance),

and y = E_pos D_r(1/V) e, so the first condition reads N(s) v = 0 with
N(s) = B^T P (I - s F)^-1 E_pos (4 x 4) and v = D_r(1/V) e restricted to the positions.
At s = 0 (continuous time, or the explicit law, whose rate takes y) N is B^T P E_pos and,
where that is nonsingular, the only rest point is e = 0, zeta_I = -d: the constant
disturbance is rejected. Under the hold N(s) can be singular at some s* = h / V*: then the
loop has a rest point at V = V*, with e != 0 and zeta_I + d = -K x* != 0, for every d
(docs/sample-time.md, "Rest points of the semi-implicit law").

:func:`rest_points` finds the sign changes of det N(s) over the V the law uses inside the
certified set, V in [max(V_floor, h/c), 1]. A rest point found is exact (checked by its
residual); a root of even multiplicity is not found, so an empty list is no proof that
none exists.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.optimize

from fmu_qpid.coordinates import dilation, zeta_to_sigma
from fmu_qpid.params import STATE_NAMES

#: The position errors of zeta that can be nonzero at rest.
POSITIONS = tuple(STATE_NAMES.index(n) for n in ("x", "y", "z", "psi"))
#: Points of the log-spaced scan of V for sign changes of det N(h/V).
SCAN_POINTS = 4000
#: The largest relative |B^T P x| of a rest point kept (a root is at round-off, ~1e-14).
RESIDUAL = 1e-9
#: The step of the central differences of :func:`step_jacobian` (sigma and zeta_I + d
#: units): the differences' round-off ~1e-16 |x| / STEP with |x| <= 1 is ~1e-10, their
#: truncation ~STEP^2 ~1e-12.
STEP = 1e-6
#: A rest point is attracting where the spectral radius of the sampled map is below
#: 1 + RHO_TOL: within the differences' error of 1 it is counted as attracting (it is not
#: shown to repel). Measured radii: 0.999978 and 1.00022 (rotors.toml at 5 and 10 ms),
#: 1 - 5e-8 and 1 + 5e-8 (the pair of paper-pid at 1 ms).
RHO_TOL = 1e-8


@dataclass(frozen=True)
class RestPoint:
    """A rest point of the sampled semi-implicit loop at period ``h``.

    Attributes
    ----------
    V : float
        V(zeta) at the rest point (the V the law uses there: above its floors).
    sigma : ndarray, shape (12,)
        The state, SI units, sigma order: only x, y, z and psi are nonzero.
    balance : ndarray, shape (4,)
        zeta_I + d at rest, = -K x (units of ubar): with zeta_I(0) = 0 the loop is at rest
        from ``sigma`` under the constant disturbance d = ``balance``.
    Vbar : float
        V + balance^T P_I balance: the start (sigma, zeta_I = 0, d = balance) lies in
        Theorem 2's set where this is <= 1.
    d_ratio : float
        max_j |balance_j| / dbar_j: the d of that start lies in the spec's box where this is
        <= 1 (with zeta_I(0) = 0 a start of the sampled test's kind).
    residual : float
        max |B^T P x| / max |B^T P| over the rest point, relative (round-off only).
    rho : float
        The spectral radius of the sampled loop's one-period map at the rest point, in the
        state (sigma, zeta_I + d) (:func:`step_jacobian`): below 1 the rest point attracts
        the flights near it, above 1 it repels them.
    """

    V: float
    sigma: np.ndarray
    balance: np.ndarray
    Vbar: float
    d_ratio: float
    residual: float
    rho: float

    @property
    def attracting(self) -> bool:
        """Whether the rest point is not shown to repel: ``rho`` < 1 + RHO_TOL."""
        return self.rho < 1.0 + RHO_TOL

    def to_dict(self) -> dict[str, float | bool | list[float]]:
        """V, Vbar, d_ratio, rho, attracting, sigma and balance, JSON-ready (what the
        reports keep)."""
        return {"V": self.V, "Vbar": self.Vbar, "d_ratio": self.d_ratio, "rho": self.rho,
                "attracting": self.attracting, "sigma": self.sigma.tolist(),
                "balance": self.balance.tolist()}


def scan_range(design, h: float) -> tuple[float, float]:
    """The V range :func:`rest_points` scans at period ``h`` (s): from the V the law uses at
    least, max(V_floor, h/c), to the certified set's boundary, 1."""
    return max(design.V_floor or 0.0, h / design.semi_implicit_c), 1.0


def rest_points(design, h: float, points: int = SCAN_POINTS) -> list[RestPoint]:
    """The rest points of ``design``'s semi-implicit loop at hold period ``h`` (s) away from
    the origin, inside the certified set (V in [max(V_floor, h/c), 1]), one per sign change
    of det N(h/V) (module docstring), the sign of e chosen so that balance_1 >= 0 (the
    other sign is a rest point too, with -balance).

    Parameters
    ----------
    design : Design
        With its semi-implicit analysis (``sample_time.semi_implicit``).
    h : float
        The hold period, s.
    points : int
        Points of the scan of V (log-spaced).

    Returns
    -------
    list of RestPoint, by increasing V.
    """
    from fmu_qpid.controller import SemiImplicit

    F = SemiImplicit(design, h).F        # (F = A_0 + B K; an InputError without c)
    V_lo, V_hi = scan_range(design, h)
    if not V_lo < V_hi:
        return []
    P, K = np.asarray(design.P), np.asarray(design.K)
    w = np.asarray(design.weights, dtype=float)
    BtP = design.B.T @ P                                  # (4, 12)
    E = np.eye(12)[:, POSITIONS]                          # (12, 4)
    dbar = np.abs(np.asarray(design.design_spec().disturbance, dtype=float))

    def N(s: float) -> np.ndarray:
        return BtP @ np.linalg.solve(np.eye(12) - s * F, E)

    def det(s: float) -> float:
        return float(np.linalg.det(N(s)))

    Vs = np.geomspace(V_lo, V_hi, points)
    dets = np.array([det(h / V) for V in Vs])
    scale = float(np.max(np.abs(BtP)))
    out = []
    for i in np.nonzero(np.sign(dets[1:]) != np.sign(dets[:-1]))[0]:
        s_star = scipy.optimize.brentq(det, h / Vs[i + 1], h / Vs[i], xtol=1e-15, rtol=1e-14)
        V_star = h / s_star
        M = N(s_star)
        v = np.linalg.svd(M)[2][-1]                       # the kernel direction
        y = E @ v
        y /= math.sqrt(float(y @ P @ y))                  # y^T P y = 1: V(zeta) = V_star
        x = np.linalg.solve(np.eye(12) - s_star * F, y)
        balance = -(K @ x)
        if balance[0] < 0:
            y, x, balance = -y, -x, -balance
        zeta = dilation(V_star, w) @ y
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios = np.where(dbar > 0, np.abs(balance) / dbar,
                              np.where(np.abs(balance) > 0, math.inf, 0.0))
        residual = float(np.max(np.abs(BtP @ x)) / scale)
        if not residual <= RESIDUAL:      # a sign change through a pole, not a root
            continue
        sigma = zeta_to_sigma(zeta)
        J = step_jacobian(design, h, sigma, balance)
        out.append(RestPoint(
            V=float(V_star), sigma=sigma, balance=balance,
            Vbar=float(V_star + balance @ (np.asarray(design.q_vec) * balance)),
            d_ratio=float(np.max(ratios)), residual=residual,
            rho=float(np.max(np.abs(np.linalg.eigvals(J))))))
    return out


def step_jacobian(design, h: float, sigma: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The Jacobian, shape (16, 16), of the sampled semi-implicit loop's map over one period
    ``h`` (s) on Eq. (17), in the state (sigma, w = zeta_I + d), at (``sigma``, ``w``), by
    central differences of step STEP of the runtime's own batch loop
    (:func:`toolbox.sim.batch.simulate_batch`, one sample, zeta_I(0) = 0 and d = w: the law
    and the plant read zeta_I and d only as their sum). At a rest point the rigid body has
    the same Jacobian: its extra terms are quadratic in the rates, which are 0 there."""
    import warnings

    from fmu_qpid.controller import ImplicitPID
    from toolbox.sim.batch import simulate_batch

    ctrl = ImplicitPID(design, integral=True, V_floor=design.V_floor,
                       discretization="semi_implicit", sample_time=h)
    x0 = np.concatenate([np.asarray(sigma, dtype=float), np.asarray(w, dtype=float)])
    X = np.tile(x0, (32, 1))
    X[0::2] += STEP * np.eye(16)
    X[1::2] -= STEP * np.eye(16)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = simulate_batch(ctrl, X[:, :12], h, h, d=X[:, 12:], record=True,
                             allow_unsafe=True)
    Y = np.concatenate([res.traj["sigma"][:, 1, :], res.traj["zeta_I"][:, 1, :] + X[:, 12:]],
                       axis=1)
    return ((Y[0::2] - Y[1::2]) / (2.0 * STEP)).T


def trapping(found: list[RestPoint], level: float) -> list[RestPoint]:
    """The rest points of ``found`` (:func:`rest_points` at a period h) that no sampled test
    at h can pass: with V above ``level``, the V a test's flights must end below, and
    either inside Theorem 2's set (Vbar <= 1: a start there stays at rest, with
    zeta_I = balance - d for every d) or attracting (flights from the set that come near
    it end there, however slowly: rotors.toml at 5 ms climbs back from V 0.04 at 2/gamma
    to its rest point at V 0.074; docs/sample-time.md)."""
    return [r for r in found if r.V > level and (r.Vbar <= 1.0 or r.attracting)]
