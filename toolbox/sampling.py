"""The largest safe zero-order-hold period of a design.

Frozen at a value V, the closed loop zeta_dot = (A_i + B K D_r(1/V)) zeta is
linear; under a zero-order hold of period h it becomes
zeta_{k+1} = (Phi(h) + Gamma(h) K D_r(1/V)) zeta_k. The safe period is the
largest h for which that map has spectral radius < 1 on every vertex A_i of
Lemma 1 and every V of the range the design meets ([V_a, V_b] for the
saturated law, [V_floor, 1] otherwise). Since D_r(1/V) A D_r(V) = A/V, the
rates grow like 1/V and the smallest V binds. The integral state, much
slower, is left out.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from fmu_qpid.coordinates import dilation
from fmu_qpid.design import Design

from .embedding import vertices


def _zoh(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = scipy.linalg.expm(M * h)
    return E[:n, :n], E[:n, n:]


def spectral_radius(A: np.ndarray, B: np.ndarray, KV: np.ndarray, h: float) -> float:
    Phi, Gam = _zoh(A, B, h)
    return float(np.abs(np.linalg.eigvals(Phi + Gam @ KV)).max())


def safe_sample_time(design: Design, V_range: tuple[float, float], n_V: int = 5,
                     rel_tol: float = 1e-3) -> dict:
    """Largest h with spectral radius < 1 at every vertex and V in V_range.

    Returns a dict for ``Design.sample_time``: ``safe_dt`` (s), ``V_range``,
    ``binding`` (vertex, V) and the fastest frozen closed-loop mode at the
    smallest V (1/s).
    """
    spec = design.design_spec()
    A_list = vertices(spec)
    B = design.B
    Vs = np.geomspace(V_range[0], V_range[1], n_V) if V_range[1] > V_range[0] else [V_range[0]]
    best = np.inf
    binding = None
    fastest = 0.0
    for V in Vs:
        KV = design.K @ dilation(1.0 / V, design.weights)
        for i, A in enumerate(A_list, 1):
            Acl = A + B @ KV
            rate = float(np.abs(np.linalg.eigvals(Acl)).max())
            fastest = max(fastest, rate)
            # scan up geometrically from a surely stable h, then bisect
            lo = 0.01 / rate
            if spectral_radius(A, B, KV, lo) >= 1:
                lo = 1e-3 / rate
            hi = lo
            while spectral_radius(A, B, KV, hi) < 1:
                lo, hi = hi, hi * 1.5
                if hi > 100:
                    break
            while hi - lo > rel_tol * lo:
                mid = 0.5 * (lo + hi)
                if spectral_radius(A, B, KV, mid) < 1:
                    lo = mid
                else:
                    hi = mid
            if lo < best:
                best, binding = lo, {"vertex": i, "V": float(V)}
    return {"safe_dt": float(best), "V_range": [float(V_range[0]), float(V_range[1])],
            "binding": binding, "fastest_mode": fastest,
            "method": "ZOH of A_i + B K D_r(1/V), spectral radius < 1, integral state left out"}
