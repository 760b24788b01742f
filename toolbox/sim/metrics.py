"""Metrics of a closed-loop run, as ``metrics.json`` records them."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from toolbox.sim.result import Result

#: Settling threshold on max(|x|, |y|, |z|, |psi|) (m, rad).
SETTLE_TOL = 0.01
#: The signals whose largest magnitude settling_time watches (the regulated outputs).
SETTLE_SIGNALS = ("x", "y", "z", "psi")


def settling_time(res: Result, tol: float = SETTLE_TOL) -> float | None:
    """First time after which max(|x|, |y|, |z|, |psi|) stays <= tol to the end, or None."""
    m = np.max(np.abs(np.column_stack([res[n] for n in SETTLE_SIGNALS])), axis=1)
    above = np.flatnonzero(m > tol)
    if above.size == 0:
        return 0.0
    k = above[-1] + 1
    return float(res.t[k]) if k < len(res.t) else None


def oscillation(v: np.ndarray) -> dict[str, float]:
    """Amplitude and number of direction changes of a signal (chattering measure)."""
    dv = np.diff(v)
    dv = dv[np.abs(dv) > 1e-12 * max(1.0, float(np.abs(v).max()))]
    turns = int(np.count_nonzero(np.diff(np.sign(dv)) != 0)) if dv.size > 1 else 0
    return {"amplitude": float(v.max() - v.min()), "turns": turns}


#: The virtual inputs ubar as a Result records them (N m, N m, m/s^2, N m).
UBAR_SIGNALS = ("ubar_tau_phi", "ubar_tau_theta", "ubar_a_z", "ubar_tau_psi")


def chattering(res: Result, window: float = 1.0) -> dict[str, float]:
    """The chattering index: the total variation of each component of ubar over the last
    ``window`` seconds (N m or m/s^2), sum_k |ubar_i(t_k+1) - ubar_i(t_k)|."""
    last = res.t >= res.t[-1] - window - 1e-12
    return {n: float(np.abs(np.diff(res[n][last])).sum()) for n in UBAR_SIGNALS}


def metrics(res: Result) -> dict[str, Any]:
    """The metrics of one run, as the ``scenarios`` entries of ``metrics.json`` hold them.

    Parameters
    ----------
    res : Result
        A run of an implicit design (it needs the state signals, ``V``, ``u1`` and
        ``rotor_saturated``).

    Returns
    -------
    dict
        The run's settings from ``res.meta`` (design, certified, gamma, q, integral,
        saturation, V_floor); ``t_end`` (s); ``settling_time`` (s, :func:`settling_time`,
        None if not settled) and ``settle_tol`` (m, rad); ``max_abs`` of phi, theta (rad)
        and psi_dot (rad/s); ``final_error`` of x, y, z (m) and psi (rad);
        ``band_xy_after_3s`` and ``band_xy_last_second``, max(|x|, |y|) in m (the first
        None for a run shorter than 3 s); ``V_last_second`` [min, max],
        ``V_oscillation_last_second`` (:func:`oscillation`), ``V_max``,
        ``left_certified_set`` (V > 1 somewhere); ``max_rotor_saturated_fraction``, the
        fraction of recorded samples with a rotor speed clipped; ``u1_range`` [min, max]
        (N); ``wall_time_s`` and ``solver`` (method, rtol, atol, nfev from the meta).
    """
    t = res.t
    last = t >= t[-1] - 1.0 - 1e-12
    after3 = t >= 3.0
    V = res["V"]
    out: dict[str, Any] = {
        "design": res.meta.get("design"),
        "certified": res.meta.get("certified"),
        "gamma": res.meta.get("gamma"),
        "q": res.meta.get("q"),
        "integral": res.meta.get("integral"),
        "saturation": res.meta.get("saturation"),
        "V_floor": res.meta.get("V_floor"),
        "t_end": float(t[-1]),
        "settling_time": settling_time(res),
        "settle_tol": SETTLE_TOL,
        "max_abs": {n: float(np.abs(res[n]).max()) for n in ("phi", "theta", "psi_dot")},
        "final_error": {n: float(res[n][-1]) for n in ("x", "y", "z", "psi")},
        "band_xy_after_3s": float(np.max(np.abs(np.concatenate([res["x"][after3], res["y"][after3]]))))
        if np.any(after3) else None,
        "band_xy_last_second": float(np.max(np.abs(np.concatenate([res["x"][last], res["y"][last]])))),
        "V_last_second": [float(V[last].min()), float(V[last].max())],
        "V_oscillation_last_second": oscillation(V[last]),
        "V_max": float(V.max()),
        "left_certified_set": bool(np.any(V > 1)),
        "max_rotor_saturated_fraction": float(np.mean(res["rotor_saturated"])),
        "u1_range": [float(res["u1"].min()), float(res["u1"].max())],
        "wall_time_s": float(res.meta.get("wall_time_s", math.nan)),
        "solver": {k: res.meta.get(k) for k in ("method", "rtol", "atol", "nfev")},
    }
    return out
