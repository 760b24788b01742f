"""Measurement noise: the V floor a noise bound needs and the decrease it leaves.

A design whose spec bounds the measurement error of sigma (``[design] noise``) flies
the explicit law with V floored at V_floor inside D_r. On {V >= V_floor} the command
and the integral rate are Lipschitz with constants ~ V_floor^-r, so a bounded error
costs a bounded part of the certified decrease; :func:`noise_bounds` computes the
sound constants from K, P, q and the dilation, :func:`choose_V_floor` the smallest
floor that keeps a stated fraction of gamma, :func:`noise_record` what a design stores
and :func:`check_noise_record` its re-check on load. Derivation and assumptions:
docs/theory/noise.md.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from fmu_qpid.artifacts.validate import InputError
from fmu_qpid.params import q_vector

#: The fraction of gamma the noise may cost: c_B L_u nu + 2 sqrt(q) L_rho nu <= this * gamma.
NOISE_RATE_FRACTION = 0.5
#: The largest ln(V_1 / V_floor) allowed: a noisy measurement of a state with V >= V_1
#: keeps the whole segment between them in {V >= V_floor}; V_1 <= 2 V_floor.
NOISE_LOG_SPREAD = math.log(2.0)
#: The rule of a record (``certificate["noise"]["rule"]``): 2 keeps the design's own floor
#: where no floor admits the sound claim; records without the key are rule 1's, which
#: raised it to min(1, V_FLOOR_FACTOR_RULE1 V_noise) (docs/theory/noise.md, "The rule").
RULE = 2
V_FLOOR_FACTOR_RULE1 = 2.0
#: The level V of the true state is claimed to stay below from the settling bound on,
#: V_claim = min(1, this * max(V_floor, V_noise)) (rule 1: this * V_floor); tested by the
#: sampled test's noisy flights, not derived (docs/theory/noise.md).
V_CLAIM_FACTOR = 2.0
#: Relative tolerance of the re-check of a stored record (eigenvalues and norms of P).
RECHECK_RTOL = 1e-6

_SIGNS = np.array(list(itertools.product((-1.0, 1.0), repeat=12)))      # (4096, 12)


def _sym_sqrt(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ev, U = np.linalg.eigh(0.5 * (P + P.T))
    return (U * np.sqrt(ev)) @ U.T, (U / np.sqrt(ev)) @ U.T


def zeta_noise(noise: Any, P: np.ndarray) -> np.ndarray:
    """The bound on the error of zeta = T(psi)(sigma - sigma_ref), shape (12,), from the
    bound ``noise`` on the error of sigma (12, sigma order), for a true state in {V <= 1}.

    The pairs (x, y) and (vx, vy) are rotated by the measured psi: their error is at
    most |nu_pair|_2 + nu_psi |pair|_2 (|R(a) - R(b)|_2 <= |a - b|), |pair|_2 bounded by
    the extents sqrt((P^-1)_ii) of {V <= 1}; the other states are not rotated.
    """
    nu = np.asarray(noise, dtype=float)
    ext = np.sqrt(np.diag(np.linalg.inv(P)))
    n = nu.copy()
    for i, j in ((0, 1), (2, 3)):
        n[i] = n[j] = math.hypot(nu[i], nu[j]) + nu[7] * math.hypot(ext[i], ext[j])
    return n


def noise_bounds(K: np.ndarray, P: np.ndarray, q: float, weights: np.ndarray,
                 input_scaling: np.ndarray, n_zeta: np.ndarray, V_floor: float,
                 integral: bool = True) -> dict[str, float]:
    """The constants of docs/theory/noise.md at a floor V_floor (0 < V_floor <= 1).

    For |Delta_i| <= n_zeta_i and V >= V_floor, Delta' = D_r(1/V) Delta lies in the box
    |Delta'_i| <= w_i = V_floor^-r_i n_zeta_i; maxima over the box are taken over its
    4096 vertices (the functions are convex), the rest by norms on {y^T P y = 1}.

    Returns
    -------
    dict
        ``L_u`` bound on |Delta ubar|_2 (units of ubar); ``c_B`` (1/s per unit of ubar),
        |dV/dt change| <= c_B |Delta ubar|; ``L_rho`` bound on the error of the integral
        rate (ubar/s; 0 without the integral); ``beta`` bound on |ln V(zeta + Delta) -
        ln V(zeta)|; ``cost`` = c_B L_u + 2 sqrt(q) L_rho, the decrease the noise may
        take (1/s). A channel-wise q (P_I = diag(q)) enters as its smallest q_j:
        |P_I^-1 x| <= |x| / q_min and |P_I^1/2 P_I^-1 x| <= |x| / sqrt(q_min).
    """
    q = float(np.min(q_vector(q)))
    r = np.asarray(weights, dtype=float)
    H = np.diag(r)
    B = np.zeros((12, 4))
    B[8:, :] = np.diag(input_scaling)
    Ph, Pih = _sym_sqrt(P)
    S = P @ H + H @ P
    mu = float(np.linalg.eigvalsh(Pih @ S @ Pih)[0])          # min y^T S y on y^T P y = 1
    w = np.asarray(n_zeta, dtype=float) * V_floor ** -r
    vert = _SIGNS * w                                          # (4096, 12)

    def vmax(M: np.ndarray) -> float:
        return float(np.sqrt(((vert @ M.T) ** 2).sum(axis=1)).max())

    a_P = vmax(Ph)
    L_u = vmax(K) + 2.0 * np.linalg.norm(K @ H @ Pih, 2) * a_P / mu
    c_B = 2.0 * np.linalg.norm(Ph @ B, 2) / mu
    # the same change of dV/dt bounded directly: 2 y^T P B K M(y) Delta' / den
    PBKH = P @ B @ K @ H
    s_BKH = float(np.abs(np.linalg.eigvalsh(Pih @ (0.5 * (PBKH + PBKH.T)) @ Pih)).max())
    direct = 2.0 * (vmax(Ph @ B @ K) + 2.0 * s_BKH * a_P / mu) / mu
    L_rho = 0.0
    if integral:
        BP = B.T @ P
        SH = S @ H
        s_SH = float(np.abs(np.linalg.eigvalsh(Pih @ (0.5 * (SH + SH.T)) @ Pih)).max())
        num = vmax(BP) + 2.0 * np.linalg.norm(BP @ H @ Pih, 2) * a_P / mu
        den = vmax(Pih @ S) + 2.0 * s_SH * a_P / mu
        L_rho = (num / mu + np.linalg.norm(B.T @ Ph, 2) * 2.0 * den / mu ** 2) / q
    beta = 2.0 * a_P / mu
    cost = min(c_B * L_u, direct) + 2.0 * math.sqrt(q) * L_rho
    return {"L_u": float(L_u), "c_B": float(c_B), "dV_u": float(min(c_B * L_u, direct)),
            "L_rho": float(L_rho), "beta": float(beta), "cost": float(cost)}


def _admissible(b: Mapping[str, float], gamma: float) -> bool:
    return b["cost"] <= NOISE_RATE_FRACTION * gamma and b["beta"] <= NOISE_LOG_SPREAD


def choose_V_floor(K, P, q, weights, input_scaling, n_zeta, gamma, integral=True,
                   lower: float = 0.0) -> float:
    """The smallest V_floor in (0, 1] (not below ``lower``) at which the noise costs at
    most NOISE_RATE_FRACTION of gamma and ln(V_1/V_floor) <= NOISE_LOG_SPREAD, by
    bisection in ln V (both bounds decrease with V_floor); InputError if V_floor = 1
    does not do, naming the largest scale of the noise that would."""
    args = (K, P, q, weights, input_scaling, n_zeta)
    b = noise_bounds(*args, 1.0, integral)
    if not _admissible(b, gamma):
        # every bound is linear in the noise at a fixed floor: the largest admissible scale
        scale = min(NOISE_RATE_FRACTION * gamma / b["cost"], NOISE_LOG_SPREAD / b["beta"])
        raise InputError(
            f"[design] noise: no V floor in (0, 1] keeps the decrease: even at V_floor = 1 "
            f"the noise costs {b['cost']:.3g} 1/s of it (allowed {NOISE_RATE_FRACTION:g} "
            f"gamma = {NOISE_RATE_FRACTION * gamma:.3g} 1/s) and ln(V_1/V_floor) = "
            f"{b['beta']:.3g} (allowed {NOISE_LOG_SPREAD:.3g}); the bounds of "
            f"docs/theory/noise.md hold for this design up to {scale:.3g} times the given "
            "noise: lower [design] noise or gamma")
    lo, hi = math.log(1e-12), 0.0
    if lower > 0 and _admissible(noise_bounds(*args, lower, integral), gamma):
        return float(lower)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if _admissible(noise_bounds(*args, math.exp(mid), integral), gamma):
            hi = mid
        else:
            lo = mid
        if hi - lo < 1e-4:
            break
    return float(max(math.exp(hi), lower))


def noise_level(P: np.ndarray, weights: np.ndarray, n_zeta: np.ndarray) -> float:
    """V_noise: the largest V(Delta) over the box |Delta_i| <= n_zeta_i, exact.

    {V <= c} = {zeta : D_r(1/c) zeta in the ellipsoid y^T P y <= 1} is an ellipsoid for
    each c, so V is quasi-convex and its maximum over a box is at one of the 4096 vertices.
    """
    from fmu_qpid.homogeneous import ImplicitLyapunov

    return float(ImplicitLyapunov(P, weights).batch(_SIGNS * np.asarray(n_zeta)).max())


def noise_record(design, lower: float) -> dict[str, Any]:
    """What a design with a noise bound stores under ``certificate["noise"]``
    (docs/theory/noise.md, "The rule").

    ``V_sound`` is :func:`choose_V_floor`'s V, or None where no floor in (0, 1] admits
    the sound decrease claim; V_floor = max(``lower``, V_sound), else ``lower`` (the
    design's own floor) with ``decrease`` "not claimed". The constants of
    :func:`noise_bounds` at V_floor, the rate left (gamma - cost), V_noise and V_claim are
    stored with it, and ``rule`` = :data:`RULE`.
    """
    spec = design.design_spec()
    nz = zeta_noise(spec.noise, design.P)
    args = (design.K, design.P, design.q, design.weights, design.input_scaling, nz)
    try:
        sound = choose_V_floor(*args, design.gamma, design.integral)
    except InputError:
        sound = None
    return _record(design, spec.noise, nz, sound, lower, RULE)


def _floor(sound: float | None, V_noise: float, lower: float, rule: int) -> float:
    if sound is not None:
        return max(lower, sound)
    return lower if rule == 2 else max(lower, min(1.0, V_FLOOR_FACTOR_RULE1 * V_noise))


def _claim_level(V_floor: float, V_noise: float, rule: int) -> float:
    return min(1.0, V_CLAIM_FACTOR * (max(V_floor, V_noise) if rule == 2 else V_floor))


def _record(design, noise, nz, sound, lower, rule: int) -> dict[str, Any]:
    V_noise = noise_level(design.P, design.weights, nz)
    V_floor = _floor(sound, V_noise, lower, rule)
    b = noise_bounds(design.K, design.P, design.q, design.weights, design.input_scaling, nz,
                     V_floor, design.integral)
    return {"noise": list(noise), "zeta_noise": nz.tolist(), "V_noise": V_noise,
            "V_sound": sound, "lower": lower, "V_floor": V_floor, **b,
            "rate": design.gamma - b["cost"], "fraction": NOISE_RATE_FRACTION,
            "V_1": V_floor * math.exp(min(b["beta"], 600.0)),     # (capped: finite in JSON)
            "decrease": "sound" if sound is not None else "not claimed",
            "V_claim": _claim_level(V_floor, V_noise, rule), "V_claim_status": "tested",
            **({"rule": rule} if rule != 1 else {})}


def check_noise_record(design) -> str | None:
    """Why the design's noise record does not hold, or None: recomputed from K, P, q,
    gamma and the spec's noise at the design's V floor (the lower end of its V range)."""
    spec = design.design_spec()
    rec = (design.certificate or {}).get("noise")
    if spec.noise is None:
        return None if rec is None else "its certificate has a noise record but its spec no noise bound"
    if not isinstance(rec, Mapping):
        return ("its spec bounds the noise ([design] noise) but its certificate has no noise "
                "record; re-design it (qpid design --out)")
    if design.saturation is not None:
        return "a noise bound needs the unsaturated law with a V floor; the design is saturated"
    Vf, sound, lower = design.V_floor, rec.get("V_sound"), rec.get("lower")
    if not (_real(lower) and lower >= 0 and (sound is None or _real(sound) and sound > 0)):
        return f"its noise record's lower = {lower!r} or V_sound = {sound!r} is not a number >= 0"
    rule = rec.get("rule", 1)
    if isinstance(rule, bool) or rule not in (1, 2):
        return f"its noise record's rule = {rule!r}; expected 1 or 2"
    nz = zeta_noise(spec.noise, design.P)
    fresh = _record(design, spec.noise, nz, sound, lower, rule)
    if Vf is None or abs(Vf - fresh["V_floor"]) > RECHECK_RTOL * fresh["V_floor"]:
        return (f"its V floor {Vf!r} (the lower end of its sample-time V range) is not the "
                f"rule's {fresh['V_floor']!r}")
    for key in ("V_noise", "V_floor", "L_u", "c_B", "dV_u", "L_rho", "beta", "rate", "V_1",
                "V_claim"):
        v = rec.get(key)
        if not (_real(v) and abs(v - fresh[key]) <= RECHECK_RTOL * max(abs(fresh[key]), 1e-300)):
            return (f"its noise record's {key} = {v!r} is not what K, P, q and the noise bound "
                    f"give at V_floor = {fresh['V_floor']:g} ({fresh[key]!r}); the file was edited")
    if rec.get("decrease") != fresh["decrease"]:
        return f"its noise record's decrease = {rec.get('decrease')!r}; expected {fresh['decrease']!r}"
    b = {k: fresh[k] for k in ("cost", "beta")}
    if sound is not None and not _admissible(b, design.gamma):
        return (f"at its V floor {fresh['V_floor']:g} the noise costs {b['cost']:.3g} 1/s of "
                f"gamma = {design.gamma:.3g} (allowed {NOISE_RATE_FRACTION:g} gamma) or "
                f"ln(V_1/V_floor) = {b['beta']:.3g} > {NOISE_LOG_SPREAD:.3g}")
    return None


def _real(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
