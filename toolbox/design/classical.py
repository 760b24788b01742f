"""Classical baselines at design time: LQR with integral action, H-infinity, the PX4-style
cascade PID and the homogenised LQR, each tuned by one written rule.

Every baseline acts on the implicit PID's virtual input ubar (Eq. 21) in zeta
coordinates (Eq. 23) and is designed on the hover model (Eq. 24-25 with E = g I_2,
psi_dot = 0). :data:`TUNING_RULE` is the fair-tuning rule (Bryson's weights from the
reference design's certified set, one scalar on a grid, one test);
:func:`homogenised_lqr` the certified LQR gain; :func:`tuned_baselines` tunes the four
for any design, cached in :func:`cache_folder`. The shipped ``qpid.baseline/1``
artifacts (``fmu_qpid/designs/``, run by :mod:`fmu_qpid.baselines`) are recomputed by
``python -m toolbox.design.classical``.

The rule in full and the tuned values: docs/baselines.md.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import tempfile
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg

from fmu_qpid.baselines import (
    CASCADE_KEYS,
    BASELINE_NAMES,
    Baseline,
    CascadePID,
    LinearController,
    baseline_path,
    load_baseline,
)
from fmu_qpid.artifacts.design import Design
from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid.embedding import system_matrix
from fmu_qpid.params import (
    SECTION7_DISTURBANCE,
    SECTION7_SIGMA0,
    STATE_NAMES,
    DesignSpec,
    QuadrotorParams,
)

from toolbox.sim.metrics import settling_time
from toolbox.sim.simulate import simulate_continuous

#: The reference implicit design whose certified set and settling bound set the weights.
REFERENCE_DESIGN = "paper-pid"
#: zeta indices of the regulated outputs (x, y, z, psi), integrated by the LQR and H-inf.
INTEGRATED = (0, 1, 6, 7)
#: The sensor noise (standard deviation per state, sigma order, SI units) of the noise
#: scenario of ``qpid compare``, which the H-infinity design also assumes: 5 mm, 1 cm/s,
#: 0.005 rad (0.3 deg), 0.02 rad/s.
NOISE_LEVELS = (0.005, 0.005, 0.01, 0.01, 0.005, 0.005, 0.005, 0.005, 0.02, 0.02, 0.01, 0.02)
#: The integrators of the H-infinity generalised plant sit at -EPS_INTEGRATOR (1/s): at 0
#: they would be undetectable from the measurement (the Riccati equations of sb10ad need
#: detectability and the rank conditions on the j omega axis).
EPS_INTEGRATOR = 1e-3
#: The grid of the one scalar (four points a decade).
RHO_GRID = tuple(10 ** (k / 4) for k in range(-8, 17))       # 1e-2 .. 1e4
LAMBDA_GRID = tuple(10 ** (k / 4) for k in range(-4, 9))     # 0.1 .. 100
#: The test horizon and margin of the rule.
TUNING_T_END = 30.0
TUNING_MARGIN = 0.10
#: Slycot runs in a child process with this time limit (s) and one BLAS thread.
HINF_TIMEOUT = 120.0
#: The synthesis back-off from gamma_max of the homogenised LQR's certificate.
HLQR_BACKOFF = 0.05
HLQR_MAX_HALVINGS = 12

TUNING_RULE = (
    "Bryson's rule: Q_jj = 1/xbar_j^2 with xbar the extent of the reference design's certified "
    "set {V <= 1} (capped by its spec's bounds), Q_I = 1/(xbar_j/gamma)^2 for x, y, z, psi, "
    "R_ii = 1/ubar_i^2 with ubar the rotors' authority at hover; then one scalar (rho on Q "
    "and Q_I; the cascade: lambda on the time scale of all its loops) on a grid of 4 points a decade; "
    "chosen: the grid point with the shortest settling time among those whose run from "
    "Section 7's sigma_0 with d (or the compared design's own, qpid compare --conditions "
    "design) (Eq. 17, continuous, 30 s) keeps |phi|, |theta| <= 0.9 pi/6, "
    "|psi_dot| <= 0.81 and u1 in m g [1 - 0.9 Delta, 1 + 0.9 Delta]")


# -- the hover model and the weights -------------------------------------------------------
def reference_design() -> Design:
    """The reference implicit design :data:`REFERENCE_DESIGN` (``paper-pid``), loaded."""
    return load_design(REFERENCE_DESIGN)


def hover_model(design: Design | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(A0, B): Eq. (24) at hover, E = g I_2 and psi_dot = 0, shape (12, 12) and (12, 4)."""
    d = design or reference_design()
    g = d.design_spec().params.g
    return system_matrix(g * np.eye(2)), d.B


def integral_selector() -> np.ndarray:
    """C_y (4, 12): the rows of zeta the integral states integrate (x, y, z, psi)."""
    C = np.zeros((4, 12))
    for i, j in enumerate(INTEGRATED):
        C[i, j] = 1.0
    return C


def input_authority(params: QuadrotorParams) -> np.ndarray:
    """ubar_max (4,): the largest |ubar_i| the rotors can give at hover, one channel at a
    time, none leaving [rpm_min, rpm_max] (N m, N m, m/s^2, N m).

    With the hover thrust per rotor f_h = m g/4 and room delta = min(f_max - f_h, f_h -
    f_min): tau_phi = 4 L_roll delta, tau_theta = 4 L_pitch delta, tau_psi = 4 (c/k)
    delta; a_z: min(4 f_max/m - g, g). These also normalise the control effort of
    ``qpid compare``.
    """
    p = params
    fh = p.mass * p.g / 4
    fmax, fmin = p.k_thrust * p.rpm_max ** 2, p.k_thrust * p.rpm_min ** 2
    delta = min(fmax - fh, fh - fmin)
    return np.array([4 * p.L_roll * delta, 4 * p.L_pitch * delta,
                     min(4 * fmax / p.mass - p.g, p.g), 4 * p.c_drag / p.k_thrust * delta])


def bryson_weights(design: Design | None = None) -> dict[str, Any]:
    """The weights of step 1 of the rule: Q (12,), Q_I (4,), R (4,) diagonals and the
    sizes they come from."""
    d = design or reference_design()
    spec = d.design_spec()
    X = np.linalg.inv(d.P)
    xbar = np.sqrt(np.diag(X))
    for name, eps in spec.constraints.bounds.items():
        j = STATE_NAMES.index(name)
        xbar[j] = min(xbar[j], eps)
    xbar_I = xbar[list(INTEGRATED)] / d.gamma
    ubar = input_authority(spec.params)
    return {"Q": 1 / xbar ** 2, "Q_I": 1 / xbar_I ** 2, "R": 1 / ubar ** 2,
            "xbar": xbar, "xbar_I": xbar_I, "ubar": ubar, "reference": d.name,
            "gamma": d.gamma}


# -- the test of step 3 ----------------------------------------------------------------------
def tuning_limits(spec: DesignSpec) -> dict[str, Any]:
    """The bounds of step 3: the spec's, tightened by TUNING_MARGIN."""
    c, p = spec.constraints, spec.params
    k = 1 - TUNING_MARGIN
    return {"phi": k * c.eps_phi, "theta": k * c.eps_theta, "psi_dot": k * c.eps_psi_dot,
            "u1": (p.mass * p.g * (1 - k * spec.Delta), p.mass * p.g * (1 + k * spec.Delta))}


#: (sigma_0, d) of a tuning test: Section 7's, or the compared design's own
#: (``qpid compare --conditions design``); shapes (12,) and (4,).
Start = tuple[Sequence[float], Sequence[float]]


def tuning_run(ctrl, spec: DesignSpec, start: Start | None = None) -> dict[str, Any]:
    """Fly the test of step 3 from ``start`` (default Section 7's sigma_0 and d) and judge
    it: admissible (bounds with the margin), settling.

    The run stops the first time |phi|, |theta| or |psi_dot| reaches its bound (the point
    is inadmissible from then on, whatever follows: a diverging or stiff run would
    otherwise be flown to its end for the same verdict); its peaks are then those up to
    that time and its settling time None."""
    lim = tuning_limits(spec)
    sigma0, d = (SECTION7_SIGMA0, SECTION7_DISTURBANCE) if start is None else start
    attitude = {n: lim[n] for n in ("phi", "theta", "psi_dot")}
    try:
        res = simulate_continuous(ctrl, np.asarray(sigma0, dtype=float), TUNING_T_END,
                                  d=np.asarray(d, dtype=float), max_rhs=400_000,
                                  output_dt=5e-3, stop_beyond=attitude)
    except (RuntimeError, ValueError, ArithmeticError) as exc:
        return {"admissible": False, "settling_time": None, "why": f"run failed: {exc}"}
    peaks = {n: float(np.abs(res[n]).max()) for n in attitude}
    u1 = (float(res["u1"].min()), float(res["u1"].max()))
    stop = res.meta["stopped"]
    why = [f"|{n}| = {v:.3f} > {lim[n]:.3f}" for n, v in peaks.items()
           if v > lim[n] and (stop is None or n != stop["state"])]
    if stop is not None:
        why.insert(0, f"|{stop['state']}| reached {stop['bound']:.3f} at t = {stop['t']:.3g} s "
                      "(the run stops there)")
    tol = 1e-9 * lim["u1"][1]     # (a thrust clamp at the bound itself is inside)
    if u1[0] < lim["u1"][0] - tol or u1[1] > lim["u1"][1] + tol:
        why.append(f"u1 in [{u1[0]:.2f}, {u1[1]:.2f}] N outside [{lim['u1'][0]:.2f}, "
                   f"{lim['u1'][1]:.2f}]")
    return {"admissible": not why,
            "settling_time": None if stop is not None else settling_time(res), "max_abs": peaks,
            "u1_range": list(u1), "why": "; ".join(why)}


def tune(make: Callable[[float], Any], grid: Sequence[float], spec: DesignSpec,
         progress: Callable[[str], None] | None = None, label: str = "scalar",
         start: Start | None = None) -> tuple[float, list[dict[str, Any]]]:
    """Step 2-3 of the rule: the grid point with the shortest settling time among the
    admissible ones (ties: the smaller). ``make(scalar)`` builds the controller (or
    raises ValueError/RuntimeError: that point fails)."""
    probes = []
    for s in grid:
        try:
            ctrl = make(s)
        except (ValueError, RuntimeError) as exc:
            rec = {"admissible": False, "settling_time": None, "why": f"cannot be built: {exc}"}
        else:
            rec = tuning_run(ctrl, spec, start)
        rec = {label: s, **rec}
        probes.append(rec)
        if progress:
            st = rec["settling_time"]
            progress(f"{label} = {s:.4g}: {'ok' if rec['admissible'] else 'fails'}, settling "
                     f"{'-' if st is None else f'{st:.2f} s'} {rec['why']}")
    ok = [p for p in probes if p["admissible"] and p["settling_time"] is not None]
    if not ok:
        raise RuntimeError(f"no {label} on the grid passes the tuning test: " + "; ".join(
            f"{p[label]:.3g}: "
            + (p["why"] or f"within the bounds but not settled in {TUNING_T_END:g} s")
            for p in probes))
    best = min(ok, key=lambda p: (p["settling_time"], p[label]))
    return best[label], probes


# -- LQR with integral action ----------------------------------------------------------------
def lqr_gains(rho: float, weights: dict | None = None, design: Design | None = None
              ) -> dict[str, Any]:
    """python-control ``lqr`` on the hover model augmented with the integrals of x, y, z,
    psi (``integral_action``): u = -K [zeta; int C_y zeta], K = [K_x, K_I] (4, 16).

    Returns K_x (4, 12), K_I (4, 4), the Riccati solution S and the closed-loop
    eigenvalues E python-control reports.
    """
    import control

    w = weights or bryson_weights(design)
    A0, B = hover_model(design)
    Q = np.diag(np.concatenate([rho * w["Q"], rho * w["Q_I"]]))
    R = np.diag(w["R"])
    sys_ = control.ss(A0, B, np.eye(12), np.zeros((12, 4)))
    K, S, E = control.lqr(sys_, Q, R, integral_action=integral_selector())
    K = np.asarray(K)
    return {"K_x": K[:, :12], "K_I": K[:, 12:], "S": np.asarray(S), "E": np.asarray(E),
            "Q": Q, "R": R}


def lqr_baseline(rho: float, weights: dict | None = None, design: Design | None = None,
                 name: str = "lqr") -> Baseline:
    """The LQR as an LTI controller: x = int C_y zeta, dx/dt = C_y zeta, ubar = -K_I x - K_x zeta."""
    g = lqr_gains(rho, weights, design)
    d = design or reference_design()
    ctrl = {"A": np.zeros((4, 4)), "B": integral_selector(), "C": -g["K_I"], "D": -g["K_x"],
            "internal_names": [f"lqr_int_{n}" for n in ("x", "y", "z", "psi")],
            "discretization": "tustin"}
    return Baseline(name=name, kind="lti", controller=ctrl, params=d.design_spec().params,
                    description="LQR with integral action on x, y, z, psi (python-control lqr, "
                                "hover model in zeta coordinates)",
                    tuning={"rho": rho, "closed_loop_eigenvalues_re": g["E"].real,
                            "closed_loop_eigenvalues_im": g["E"].imag})


# -- sample time of a baseline ------------------------------------------------------------------
def _zoh(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(M * h)
    return E[:n, :n], E[:n, n:]


def sampled_radius(A: np.ndarray, B: np.ndarray, lti: dict[str, np.ndarray], h: float,
                   method: str = "tustin", steps: np.ndarray | None = None) -> float:
    """Spectral radius of the hover loop sampled at h: the plant under a zero-order hold,
    the controller (A_c, B_c, C_c, D_c) as its runtime discretises it ("tustin": the
    trapezoid of :class:`~fmu_qpid.baselines.LinearController`; "euler": explicit Euler
    with per-state step ``steps(h)``, as :class:`~fmu_qpid.baselines.CascadePID`)."""
    Ac, Bc, Cc, Dc = (np.asarray(lti[k], dtype=float) for k in ("A", "B", "C", "D"))
    n = Ac.shape[0]
    Phi, Gam = _zoh(A, B, h)
    Pz = Phi + Gam @ Dc
    if method == "tustin":
        Minv = np.linalg.inv(np.eye(n) - 0.5 * h * Ac)
        Ax, Bx = Minv @ (np.eye(n) + 0.5 * h * Ac), 0.5 * h * Minv @ Bc
        top = np.hstack([Pz, Gam @ Cc])
        bot = np.hstack([Bx @ (np.eye(12) + Pz), Ax + Bx @ Gam @ Cc])
    else:
        H = np.diag(steps)
        top = np.hstack([Pz, Gam @ Cc])
        bot = np.hstack([H @ Bc, np.eye(n) + H @ Ac])
    return float(np.abs(np.linalg.eigvals(np.vstack([top, bot]))).max())


def safe_sample_time(lti: dict[str, np.ndarray], design: Design | None = None,
                     method: str = "tustin", steps: Callable[[float], np.ndarray] | None = None,
                     h_max: float = 0.1, rel_tol: float = 1e-3) -> dict[str, Any]:
    """The largest h (s, at most h_max) for which the sampled hover loop is stable
    (:func:`sampled_radius` < 1), scanning up from 0.1 ms by factors 1.25, then bisecting."""
    A, B = hover_model(design)

    def stable(h):
        return sampled_radius(A, B, lti, h, method, None if steps is None else steps(h)) < 1

    lo = 1e-4
    if not stable(lo):
        return {"safe_dt": None, "method": f"hover loop unstable at 0.1 ms ({method})"}
    hi = lo * 1.25
    while hi <= h_max and stable(hi):
        lo, hi = hi, hi * 1.25
    if hi > h_max:
        lo = h_max if stable(h_max) else lo
    else:
        while hi - lo > rel_tol * lo:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return {"safe_dt": lo, "method": (
        f"largest zero-order-hold period (<= {h_max:g} s) with the hover model A0 sampled "
        f"exactly and the controller discretised as its runtime does ({method}) stable "
        "(spectral radius < 1)")}


def linearised_controller(ctrl, eps: float = 1e-6) -> dict[str, np.ndarray]:
    """(A_c, B_c, C_c, D_c) of a controller's continuous law at hover (zeta = 0, x = 0) in
    zeta coordinates, by central differences of ``ctrl.continuous`` (sigma = T(psi)^-1 zeta;
    at psi = 0, zeta_1 = -y and zeta_2 = x)."""
    from fmu_qpid.coordinates import zeta_to_sigma

    n = len(ctrl.internal_names)
    x0, s0 = np.zeros(n), np.zeros(12)

    def f(z, x):
        out = ctrl.continuous(0.0, zeta_to_sigma(z), x)
        return np.array(out.ubar), np.array(out.x_dot)

    A, B, C, D = np.zeros((n, n)), np.zeros((n, 12)), np.zeros((4, n)), np.zeros((4, 12))
    for j in range(n):
        e = np.zeros(n)
        e[j] = eps
        (up, xp), (um, xm) = f(s0, x0 + e), f(s0, x0 - e)
        A[:, j], C[:, j] = (xp - xm) / (2 * eps), (up - um) / (2 * eps)
    for j in range(12):
        e = np.zeros(12)
        e[j] = eps
        (up, xp), (um, xm) = f(s0 + e, x0), f(s0 - e, x0)
        B[:, j], D[:, j] = (xp - xm) / (2 * eps), (up - um) / (2 * eps)
    return {"A": A, "B": B, "C": C, "D": D}


def with_sample_time(b: Baseline, ctrl=None, design: Design | None = None) -> Baseline:
    """The baseline with its safe sample time (the hover-loop analysis of its runtime, on
    the hover model of ``design``, default ``paper-pid``)."""
    if b.kind == "lti":
        st = safe_sample_time(b.controller, design)
    else:
        c = ctrl or CascadePID(b)
        Tv, Tr = c._Tv, c._Tr

        def steps(h):
            av, ar = (1 - math.exp(-h / Tv)) * Tv, (1 - math.exp(-h / Tr)) * Tr
            return np.array([h] * 6 + [av] * 3 + [ar] * 3)
        st = safe_sample_time(linearised_controller(c), design, method="euler", steps=steps)
        st["method"] += "; the cascade linearised at hover (central differences)"
    return replace(b, sample_time=st)


# -- H-infinity ------------------------------------------------------------------------------
def hinf_plant(rho: float, weights: dict | None = None, design: Design | None = None
               ) -> dict[str, Any]:
    """The generalised plant of the H-infinity design (state-space matrices).

    States (16): zeta and xi, the integrals of x, y, z, psi moved to -EPS_INTEGRATOR:
    xi_dot = C_y zeta - eps xi. Exogenous w (16): the disturbance d = W_d w_d (W_d =
    diag of the spec's bound, entering like d: B W_d) and sensor noise n = W_n w_n
    (W_n = diag(NOISE_LEVELS)). Performance z (20): sqrt(rho Q) zeta, sqrt(rho Q_I) xi,
    sqrt(R) ubar (the LQR's cost). Measurement y (12): zeta + n. Control u: ubar.
    """
    w = weights or bryson_weights(design)
    d = design or reference_design()
    A0, B = hover_model(d)
    Cy = integral_selector()
    Wd = np.diag(np.abs(d.design_spec().disturbance))
    Wn = np.diag(NOISE_LEVELS)
    A = np.block([[A0, np.zeros((12, 4))], [Cy, -EPS_INTEGRATOR * np.eye(4)]])
    B1 = np.block([[B @ Wd, np.zeros((12, 12))], [np.zeros((4, 16))]])
    B2 = np.vstack([B, np.zeros((4, 4))])
    C1 = np.block([[np.diag(np.sqrt(rho * w["Q"])), np.zeros((12, 4))],
                   [np.zeros((4, 12)), np.diag(np.sqrt(rho * w["Q_I"]))],
                   [np.zeros((4, 16))]])
    D12 = np.vstack([np.zeros((16, 4)), np.diag(np.sqrt(w["R"]))])
    C2 = np.hstack([np.eye(12), np.zeros((12, 4))])
    D21 = np.hstack([np.zeros((12, 4)), Wn])
    Bfull = np.hstack([B1, B2])
    Cfull = np.vstack([C1, C2])
    Dfull = np.block([[np.zeros((20, 16)), D12], [D21, np.zeros((12, 4))]])
    return {"A": A, "B": Bfull, "C": Cfull, "D": Dfull, "nmeas": 12, "ncon": 4}


_HINF_WORKER = r"""
import json, sys
import numpy as np
import control
out = []
for p in json.load(sys.stdin):
    P = control.ss(np.array(p["A"]), np.array(p["B"]), np.array(p["C"]), np.array(p["D"]))
    try:
        K, CL, gam, rcond = control.hinfsyn(P, p["nmeas"], p["ncon"])
        out.append({"A": np.asarray(K.A).tolist(), "B": np.asarray(K.B).tolist(),
                    "C": np.asarray(K.C).tolist(), "D": np.asarray(K.D).tolist(),
                    "gamma": float(gam), "rcond": [float(r) for r in rcond],
                    "cl_poles_max_re": float(np.max(np.real(CL.poles())))})
    except Exception as exc:
        out.append({"error": f"{type(exc).__name__}: {exc}"})
json.dump(out, sys.stdout)
"""


def hinfsyn_isolated(plants: Sequence[dict[str, Any]], timeout: float = HINF_TIMEOUT
                     ) -> list[dict[str, Any]]:
    """python-control ``hinfsyn`` (slycot sb10ad) on each generalised plant, in a child
    process with one BLAS thread and a time limit (sb10ad can hang when no stabilising
    controller exists, and cannot be interrupted in-process). Raises RuntimeError on
    the time limit; a plant the routine refuses gives ``{"error": ...}``."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1"}
    payload = json.dumps([{k: (v.tolist() if isinstance(v, np.ndarray) else v)
                           for k, v in p.items()} for p in plants])
    try:
        r = subprocess.run([sys.executable, "-c", _HINF_WORKER], input=payload, text=True,
                           capture_output=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        raise RuntimeError(f"hinfsyn did not finish within {timeout:g} s (slycot sb10ad can "
                           "hang when no stabilising controller exists); the child was "
                           "killed") from None
    if r.returncode != 0:
        raise RuntimeError(f"the hinfsyn child process failed ({r.returncode}): "
                           f"{r.stderr.strip()[-500:]}")
    return json.loads(r.stdout)


def hinf_baseline(rho: float, weights: dict | None = None, design: Design | None = None,
                  synthesis: dict | None = None, name: str = "hinf") -> Baseline:
    """The H-infinity controller for the generalised plant of :func:`hinf_plant` at rho."""
    d = design or reference_design()
    k = synthesis or hinfsyn_isolated([hinf_plant(rho, weights, d)])[0]
    if "error" in k:
        raise RuntimeError(f"hinfsyn at rho = {rho:g}: {k['error']}")
    n = len(k["A"])
    ctrl = {"A": k["A"], "B": k["B"], "C": k["C"], "D": k["D"],
            "internal_names": [f"hinf_x{i + 1}" for i in range(n)], "discretization": "tustin"}
    return Baseline(name=name, kind="lti", controller=ctrl, params=d.design_spec().params,
                    description="H-infinity (python-control hinfsyn, slycot sb10ad) on the hover "
                                "model with integrals at -eps; weights of the LQR cost, "
                                "disturbance and sensor-noise inputs",
                    tuning={"rho": rho, "gamma": k["gamma"], "rcond": k["rcond"],
                            "closed_loop_max_re": k["cl_poles_max_re"],
                            "eps_integrator": EPS_INTEGRATOR,
                            "noise_levels": list(NOISE_LEVELS)})


# -- the cascade PID -----------------------------------------------------------------------------
#: PX4's defaults (mc_pos_control, mc_att_control, mc_rate_control parameters).
PX4_DEFAULTS = {
    "MPC_XY_P": 0.95, "MPC_Z_P": 1.0,
    "MPC_XY_VEL_P_ACC": 1.8, "MPC_XY_VEL_I_ACC": 0.4, "MPC_XY_VEL_D_ACC": 0.2,
    "MPC_Z_VEL_P_ACC": 4.0, "MPC_Z_VEL_I_ACC": 2.0, "MPC_Z_VEL_D_ACC": 0.0,
    "MPC_XY_VEL_MAX": 12.0, "MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5,
    "MPC_VELD_LP": 5.0,
    "MC_ROLL_P": 4.0, "MC_PITCH_P": 4.0, "MC_YAW_P": 2.8, "MC_YAW_WEIGHT": 0.4,
    "MC_ROLLRATE_MAX": 220.0, "MC_PITCHRATE_MAX": 220.0, "MC_YAWRATE_MAX": 200.0,
    "MC_ROLLRATE_P": 0.15, "MC_ROLLRATE_I": 0.2, "MC_ROLLRATE_D": 0.003, "MC_RR_INT_LIM": 0.3,
    "MC_PITCHRATE_P": 0.15, "MC_PITCHRATE_I": 0.2, "MC_PITCHRATE_D": 0.003,
    "MC_PR_INT_LIM": 0.3,
    "MC_YAWRATE_P": 0.2, "MC_YAWRATE_I": 0.1, "MC_YAWRATE_D": 0.0, "MC_YR_INT_LIM": 0.3,
    "IMU_DGYRO_CUTOFF": 30.0,
}

#: The rate integrals' limit (normalised torque). PX4's MC_*_INT_LIM = 0.3 is a share of
#: full authority on PX4's airframes; Section 7's yaw disturbance d_psi = 0.1 N m is 71 %
#: of Table 1's yaw authority at hover (0.141 N m), which 0.3 cannot hold (under PX4's
#: default the yaw spins: psi reaches 19 rad in 10 s), so the limit is the whole authority.
CASCADE_INT_LIM = 1.0

CASCADE_SCALING = (
    "PX4's position and velocity gains are in SI units (1/s, m/s^2 per m/s) and are kept; "
    "the attitude gains (1/s) are kept; the rate controller's normalised torque (1 = full "
    "differential thrust) is mapped to N m by the rotors' authority at hover "
    "(input_authority: tau_max = 4 L delta, 4 (c/k) delta), and PX4's normalised collective "
    "thrust by hover thrust = m g (PX4's MPC_THR_HOVER, here known exactly); the limits come "
    "from the spec with the rule's 10 % margin: tilt <= 0.9 pi/6, yaw rate <= 0.81 rad/s, "
    "thrust in m g [1 - 0.9 Delta, 1 + 0.9 Delta] (PX4: MPC_TILTMAX_AIR, MC_YAWRATE_MAX, "
    "MPC_THR_MIN/MAX); roll and pitch rate limits stay PX4's 220 deg/s; the rate integrals' "
    "limit is 1 (the whole authority) instead of PX4's 0.3, which cannot hold Section 7's "
    "yaw disturbance on this airframe (CASCADE_INT_LIM)")


def cascade_defaults(design: Design | None = None) -> dict[str, Any]:
    """PX4's defaults scaled to the airframe and limits of ``design``'s spec (default
    ``paper-pid``: Table 1) (:data:`CASCADE_SCALING`)."""
    d = design or reference_design()
    spec = d.design_spec()
    P = PX4_DEFAULTS
    lim = tuning_limits(spec)
    auth = input_authority(spec.params)
    return {
        "pos_p": [P["MPC_XY_P"], P["MPC_XY_P"], P["MPC_Z_P"]],
        "vel_p": [P["MPC_XY_VEL_P_ACC"], P["MPC_XY_VEL_P_ACC"], P["MPC_Z_VEL_P_ACC"]],
        "vel_i": [P["MPC_XY_VEL_I_ACC"], P["MPC_XY_VEL_I_ACC"], P["MPC_Z_VEL_I_ACC"]],
        "vel_d": [P["MPC_XY_VEL_D_ACC"], P["MPC_XY_VEL_D_ACC"], P["MPC_Z_VEL_D_ACC"]],
        "vel_max_xy": P["MPC_XY_VEL_MAX"], "vel_max_up": P["MPC_Z_VEL_MAX_UP"],
        "vel_max_down": P["MPC_Z_VEL_MAX_DN"], "vel_d_cutoff_hz": P["MPC_VELD_LP"],
        "tilt_max": min(lim["phi"], lim["theta"]),
        "thrust_min": lim["u1"][0], "thrust_max": lim["u1"][1],
        "att_p": [P["MC_ROLL_P"], P["MC_PITCH_P"], P["MC_YAW_P"]],
        "yaw_weight": P["MC_YAW_WEIGHT"],
        "rate_max": [math.radians(P["MC_ROLLRATE_MAX"]), math.radians(P["MC_PITCHRATE_MAX"]),
                     min(math.radians(P["MC_YAWRATE_MAX"]), lim["psi_dot"])],
        "rate_p": [P["MC_ROLLRATE_P"], P["MC_PITCHRATE_P"], P["MC_YAWRATE_P"]],
        "rate_i": [P["MC_ROLLRATE_I"], P["MC_PITCHRATE_I"], P["MC_YAWRATE_I"]],
        "rate_d": [P["MC_ROLLRATE_D"], P["MC_PITCHRATE_D"], P["MC_YAWRATE_D"]],
        "rate_int_lim": [CASCADE_INT_LIM] * 3,
        "rate_d_cutoff_hz": P["IMU_DGYRO_CUTOFF"],
        "torque_scale": [float(auth[0]), float(auth[1]), float(auth[3])],
    }


def cascade_baseline(lam: float, design: Design | None = None, name: str = "cascade-pid"
                     ) -> Baseline:
    """The cascade with every loop sped up by lambda: each P gain times lambda, each I gain
    times lambda^2, the D gains kept (the cascade's time scale divided by lambda: on the
    chain of integrators at hover every closed-loop pole moves by the factor lambda)."""
    d = design or reference_design()
    g = cascade_defaults(d)
    for k in ("pos_p", "vel_p", "att_p", "rate_p"):
        g[k] = [lam * v for v in g[k]]
    for k in ("vel_i", "rate_i"):
        g[k] = [lam * lam * v for v in g[k]]
    assert set(g) == set(CASCADE_KEYS)
    return Baseline(name=name, kind="cascade", controller=g, params=d.design_spec().params,
                    description="PX4-style cascade: position P, velocity PID, attitude P "
                                "(quaternion, yaw weight), rate PID; tilt, rate and thrust "
                                "limits, anti-windup",
                    tuning={"lambda": lam, "scaling": CASCADE_SCALING,
                            "px4_defaults": dict(PX4_DEFAULTS)})


# -- the homogenised LQR ---------------------------------------------------------------------
def plain_lqr_gain(rho: float, weights: dict | None = None, design: Design | None = None
                   ) -> np.ndarray:
    """The plain LQR (no integral) on the hover model: ubar = K zeta, K = -K_lqr (4, 12)."""
    import control

    w = weights or bryson_weights(design)
    A0, B = hover_model(design)
    K, _, _ = control.lqr(A0, B, np.diag(rho * w["Q"]), np.diag(w["R"]))
    return -np.asarray(K)


def homogenised_lqr(rho: float, weights: dict | None = None, design: Design | None = None,
                    progress: Callable[[str], None] | None = None, name: str = "hlqr"
                    ) -> Baseline:
    """The LQR gain as the K of an implicit design (an analogue of HCS ``lpc2hpc``).

    K = the plain LQR gain at rho; P from :func:`toolbox.design.lmi.certification.certify` on the reference
    design's spec: gamma_max first, then P at (1 - HLQR_BACKOFF) gamma_max; the integral
    is the implicit K_I of the spec's q. On {V = 1} the law is ubar = K zeta + zeta_I,
    the LQR's; inside it is the finite-time implicit law. If K cannot be certified, rho
    is halved (at most HLQR_MAX_HALVINGS times) and every failing block is recorded.
    """
    from toolbox.design.lmi import InfeasibleError, certify
    from toolbox.sim.hold import safe_sample_time as implicit_safe_dt
    from toolbox.design.builtin import PAPER_PID_V_FLOOR

    d = design or reference_design()
    spec = d.design_spec()
    attempts = []
    r = rho
    for _ in range(HLQR_MAX_HALVINGS + 1):
        K = plain_lqr_gain(r, weights, d)
        try:
            cmax = certify(K, "max", spec)
        except InfeasibleError as exc:
            attempts.append({"rho": r, "certified": False, "why": str(exc)})
            if progress:
                progress(f"hlqr: rho = {r:.4g} not certifiable: {exc}")
            r /= 2
            continue
        break
    else:
        raise RuntimeError(f"the LQR gain could not be certified after {HLQR_MAX_HALVINGS} "
                           f"halvings of rho: {attempts[-1]['why']}")
    gamma = (1 - HLQR_BACKOFF) * cmax.gamma
    cert = certify(K, gamma, spec)
    attempts.append({"rho": r, "certified": True, "gamma_max": cmax.gamma})
    if progress:
        progress(f"hlqr: rho = {r:.4g}: gamma_max = {cmax.gamma:.4g}, P at {gamma:.4g}")
    des = Design(name=name, K=K, P=cert.P, q=spec.q, gamma=gamma,
                 input_scaling=spec.params.input_scaling(), saturation=None, integral=True,
                 spec=spec.to_dict(), certificate=cert.summary())
    des = replace(des, sample_time=implicit_safe_dt(des, (PAPER_PID_V_FLOOR, 1.0)))
    init = cert.initial_state() or {}
    return Baseline(name=name, kind="implicit", controller={"design": des.to_dict()},
                    params=spec.params,
                    description="homogenised LQR: the plain LQR gain as K of the implicit PID, "
                                "P from certify (lpc2hpc analogue)",
                    tuning={"rho_requested": rho, "rho": r, "gamma_max": cmax.gamma,
                            "gamma": gamma, "backoff": HLQR_BACKOFF,
                            "V_sigma0": init.get("V0"), "attempts": attempts,
                            "spec_of": d.name})


# -- regenerate the shipped baselines ----------------------------------------------------------
def _provenance(reference: str = REFERENCE_DESIGN) -> dict[str, Any]:
    import control
    import slycot
    return {"generated_by": "python -m toolbox.design.classical", "control": control.__version__,
            "slycot": getattr(slycot, "__version__", "?"), "numpy": np.__version__,
            "reference_design": reference, "rule": TUNING_RULE}


def _with_tuning(b: Baseline, probes, label, weights, wall, reference: str = REFERENCE_DESIGN
                 ) -> Baseline:
    t = {**b.tuning, "rule": TUNING_RULE, "grid": label, "probes": probes,
         "weights": {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                     for k, v in weights.items()}, "wall_time_s": wall}
    return replace(b, tuning=t, provenance=_provenance(reference))


def build_all(progress: Callable[[str], None] | None = print, only: Sequence[str] | None = None,
              design: Design | None = None, start: Start | None = None) -> dict[str, Baseline]:
    """Tune every baseline by the rule for ``design`` (default :data:`REFERENCE_DESIGN`),
    its test flown from ``start`` (default Section 7's sigma_0 and d), and return the
    artifacts (lqr, hinf, cascade-pid, hlqr)."""
    d = design or reference_design()
    spec = d.design_spec()
    w = bryson_weights(d)
    out: dict[str, Baseline] = {}
    want = set(only or ("lqr", "hinf", "cascade-pid", "hlqr"))
    rho_lqr = None
    if want & {"lqr", "hlqr"}:
        t0 = time.perf_counter()
        rho_lqr, probes = tune(lambda r: LinearController(lqr_baseline(r, w, d)), RHO_GRID,
                               spec, progress, "rho", start)
        b = with_sample_time(lqr_baseline(rho_lqr, w, d), design=d)
        out["lqr"] = _with_tuning(b, probes, "rho", w, time.perf_counter() - t0, d.name)
    if "hinf" in want:
        t0 = time.perf_counter()
        syn = hinfsyn_isolated([hinf_plant(r, w, d) for r in RHO_GRID])
        table = dict(zip(RHO_GRID, syn))
        rho, probes = tune(lambda r: LinearController(hinf_baseline(r, w, d, table[r])),
                           RHO_GRID, spec, progress, "rho", start)
        b = with_sample_time(hinf_baseline(rho, w, d, table[rho]), design=d)
        out["hinf"] = _with_tuning(b, probes, "rho", w, time.perf_counter() - t0, d.name)
    if "cascade-pid" in want:
        t0 = time.perf_counter()
        lam, probes = tune(lambda s: CascadePID(cascade_baseline(s, d)), LAMBDA_GRID, spec,
                           progress, "lambda", start)
        b = with_sample_time(cascade_baseline(lam, d), design=d)
        out["cascade-pid"] = _with_tuning(b, probes, "lambda", w, time.perf_counter() - t0, d.name)
    if "hlqr" in want:
        t0 = time.perf_counter()
        b = homogenised_lqr(rho_lqr, w, d, progress)
        out["hlqr"] = replace(b, tuning={**b.tuning, "rule": TUNING_RULE,
                                         "wall_time_s": time.perf_counter() - t0},
                              provenance=_provenance(d.name))
    where = tuned_for(d)
    if start is not None:
        where["start"] = {"sigma0": [float(v) for v in start[0]],
                          "d": [float(v) for v in start[1]]}
    return {k: replace(b, tuning={**b.tuning, "tuned_for": where}) for k, b in out.items()}


def tuned_for(design: Design) -> dict[str, Any]:
    """What a baseline was tuned for: the reference design's name, airframe (Table 1
    fields) and constraints (|phi|, |theta|, |psi_dot| bounds in rad, rad/s; Delta)."""
    spec = design.design_spec()
    c = spec.constraints
    return {"design": design.name, "params": spec.params.to_dict(),
            "constraints": {"phi": c.eps_phi, "theta": c.eps_theta, "psi_dot": c.eps_psi_dot,
                            "Delta": spec.Delta}}


# -- baselines tuned for another design, cached ------------------------------------------------
#: Bumped when the tuning code changes what it computes (part of the cache key).
TUNER_VERSION = 2
CACHE_SCHEMA = "qpid.baseline-set/1"


def cache_folder() -> Path:
    """Where :func:`tuned_baselines` keeps its results: ``$QPID_CACHE_DIR/baselines``, else
    ``$XDG_CACHE_HOME/fmu-qpid/baselines``, else ``~/.cache/fmu-qpid/baselines`` (beside
    the kernels of ``qpid build-kernel``, :func:`fmu_qpid.kernel.cache_dir`)."""
    if os.environ.get("QPID_CACHE_DIR"):
        return Path(os.environ["QPID_CACHE_DIR"]) / "baselines"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "fmu-qpid" / "baselines"


def tuning_key(design: Design, start: Start | None = None) -> str:
    """sha256 (hex) of what the tuned baselines depend on: the design's content (its gains,
    P, gamma and spec; not its name), the rule and its constants, the test's start when it
    is not Section 7's, the tuner's version and python-control's and slycot's versions."""
    import control
    import slycot
    d = design.to_dict()
    d.pop("name", None)
    rule = {"rule": TUNING_RULE, "rho": RHO_GRID, "lambda": LAMBDA_GRID, "t_end": TUNING_T_END,
            "margin": TUNING_MARGIN, "noise": NOISE_LEVELS, "eps": EPS_INTEGRATOR,
            "px4": PX4_DEFAULTS, "int_lim": CASCADE_INT_LIM, "hlqr": [HLQR_BACKOFF,
                                                                       HLQR_MAX_HALVINGS],
            "version": TUNER_VERSION, "control": control.__version__,
            "slycot": getattr(slycot, "__version__", "?")}
    if start is not None:       # (only then: the keys of Section 7's tunings stay as they were)
        rule["start"] = [[float(v) for v in start[0]], [float(v) for v in start[1]]]
    text = json.dumps({"design": d, "rule": rule}, sort_keys=True, separators=(",", ":"),
                      allow_nan=False, default=lambda o: o.tolist())
    return hashlib.sha256(text.encode()).hexdigest()


def _is_shipped_reference(design: Design) -> bool:
    if design.name != REFERENCE_DESIGN:
        return False
    return tuning_key(design) == tuning_key(reference_design())


def tuned_baselines(design: Design, progress: Callable[[str], None] | None = None,
                    cache: bool = True, start: Start | None = None
                    ) -> tuple[dict[str, Baseline], str]:
    """The four baselines tuned by the rule for ``design`` and where they come from.

    ``paper-pid`` itself gets the shipped artifacts; any other design gets
    :func:`build_all` for it, read from (or written to) :func:`cache_folder`, file
    ``<key>.json`` (:func:`tuning_key`), written atomically (a temporary file in the
    same folder, then ``os.replace``). A cache file that cannot be read or whose key
    differs is tuned again and replaced. ``start`` (sigma_0, d) flies the rule's test
    from there instead of Section 7's (``qpid compare --conditions design``); it is part
    of the key, and such a set is tuned even for ``paper-pid``.

    Returns
    -------
    baselines : dict name -> Baseline (:data:`fmu_qpid.baselines.BASELINE_NAMES`)
    origin : str, "shipped", "cache FILE" or "tuned now, cached in FILE"
    """
    if start is None and _is_shipped_reference(design):
        return {n: load_baseline(n) for n in BASELINE_NAMES}, "shipped"
    key = tuning_key(design, start)
    path = cache_folder() / f"{key[:32]}.json"
    if cache and path.is_file():
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            if data.get("schema") == CACHE_SCHEMA and data.get("key") == key:
                return ({n: Baseline.from_dict(data["baselines"][n], where=str(path))
                         for n in BASELINE_NAMES}, f"cache {path}")
        except (OSError, ValueError, KeyError, TypeError):
            pass        # (tuned again and replaced below)
    out = build_all(progress, design=design, start=start)
    if not cache:
        return out, "tuned now"
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"schema": CACHE_SCHEMA, "key": key, "design": design.name,
            "baselines": {n: b.to_dict() for n, b in out.items()}}
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(data, fh)
        os.replace(tmp, path)       # (atomic: a concurrent reader sees all or nothing)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return out, f"tuned now, cached in {path}"


def main(argv: Sequence[str] | None = None) -> None:
    """Recompute and write the shipped baselines (``fmu_qpid/designs/<name>.json``)."""
    args = list(sys.argv[1:] if argv is None else argv)
    only = [a for a in args if not a.startswith("-")] or None
    for name, b in build_all(only=only).items():
        b.to_json(baseline_path(name))
        print(f"wrote {baseline_path(name)} (hover-loop bound on the sample time {b.safe_dt})")


if __name__ == "__main__":
    main()
