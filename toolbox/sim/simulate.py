"""Closed-loop simulation: continuous time (Section 7) and sampled data (ZOH).

The controller is :class:`fmu_qpid.controller.ImplicitPID`, the same object
the FMU wraps (or any controller of :mod:`fmu_qpid.protocol`). In continuous time
its law is evaluated inside an adaptive integrator of ``scipy.integrate.solve_ivp``:
by default LSODA (stiff-capable: it switches between Adams and BDF), or the
controller's ``preferred_method`` (RK45 for the cascade PID); the controller's
internal state (zeta_I for ImplicitPID) is part of the ODE state. In sampled data
``step`` runs at every sample and the plant is integrated between samples by RK4
substeps under a zero-order hold.

Disturbances: the constant d of Eq. (22) (``d``); the perturbations f1
(Eq. 49) and f2 (Eq. 50), which enter zeta_dot elementwise (Eq. 42), i.e.
sigma_dot += T(psi)^-1 F(t, zeta); and the delayed first-order actuator of
Eq. (51), eps u~' = ubar(t - tau) - u~, solved by the method of steps.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from scipy.integrate import solve_ivp

from fmu_qpid.controller import Command, ImplicitPID, describe_V_range
from fmu_qpid.coordinates import from_zeta_frame, sigma_to_zeta, transform
from fmu_qpid.errors import QpidError
from fmu_qpid.artifacts.design import SampleTimeError
from fmu_qpid.artifacts import validate as val
from fmu_qpid.dynamics import MODELS as PLANT_MODELS, TurnedOverError, mixing_matrix, \
    rhs as plant_rhs, thrust_from_ubar
from fmu_qpid.params import INPUT_NAMES, STATE_NAMES, QuadrotorParams
from fmu_qpid.protocol import is_controller

from toolbox.sim.result import UBAR_NAMES, Result, sample_count
from toolbox.sim.hold import flyable

#: Eq. (49)-(50): the perturbation direction, zeta order.
F_VECTOR = np.array([0.05, 0.05, 0.01, 0.01, 0.01, 0.01, 0, 0, 0, 0, 0.01, 0.01])


class IntegratorError(QpidError, RuntimeError):
    """The adaptive integrator stopped before ``t_end`` with the loop's state finite: a
    numerical failure of the simulation (its reason in the message), not a divergence of
    the loop (which is a non-finite state, a turned-over airframe or a non-finite
    command)."""



@dataclass(frozen=True)
class Perturbation:
    """F(t, zeta) of Eq. (42): ``kind`` "f1" (f sin t, Eq. 49) or "f2" (f * zeta, Eq. 50)."""

    kind: str
    vector: tuple[float, ...] = tuple(F_VECTOR)

    def __post_init__(self) -> None:
        val.text(self.kind, "kind", "Perturbation", choices=("f1", "f2"))
        object.__setattr__(self, "vector", val.vector(self.vector, "vector", "Perturbation", 12))

    def __call__(self, t: float, zeta: np.ndarray) -> np.ndarray:
        f = np.asarray(self.vector)
        return f * math.sin(t) if self.kind == "f1" else f * zeta


@dataclass(frozen=True)
class Actuator:
    """Eq. (51): eps u~' = ubar(t - tau) - u~ (eps in s, tau in s)."""

    eps: float = 1e-3
    tau: float = 0.01

    def __post_init__(self) -> None:
        object.__setattr__(self, "eps", val.positive(self.eps, "eps", "Actuator"))
        object.__setattr__(self, "tau", val.positive(self.tau, "tau", "Actuator"))


def _signals(ctrl, t: np.ndarray, sigma: np.ndarray, internal: np.ndarray,
             applied: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Re-evaluate the law along a continuous-time trajectory to record ubar, the inputs
    and the controller's own signals (``applied``: the actuator's output where there is
    one); ``internal`` is the controller's internal state, shape (N, n)."""
    # Python lists in the loop, one array at the end (row-wise array writes cost
    # more than the law here)
    rows = []
    warm = [None]  # the warm start of an implicit V solve
    xs = internal.tolist()
    ub_applied = None if applied is None else applied.tolist()
    for k, s in enumerate(sigma.tolist()):
        out = ctrl.continuous(float(t[k]), s, xs[k], warm=warm)
        u = out.ubar if ub_applied is None else ub_applied[k]
        u1, _, r, saturated = ctrl.physical(u, s[4], s[5])
        rows.append((*u, u1, *r, saturated, *out.signals))
    return _record(ctrl, sigma, internal, rows)


def _command_signals(ctrl, sigma: np.ndarray, internal: np.ndarray,
                     commands: Sequence[Command]) -> dict[str, np.ndarray]:
    """The signals of a sampled run: what ``ctrl.step`` returned at each sample."""
    implicit = getattr(ctrl, "kind", None) == "implicit"
    rows = [(*c.ubar, c.u1, *c.rotor_rpm, c.saturated) + ((c.V, c.V_used) if implicit else ())
            for c in commands]
    return _record(ctrl, sigma, internal, rows)


def _record(ctrl, sigma: np.ndarray, internal: np.ndarray, rows: list) -> dict[str, np.ndarray]:
    """Named signals from the states, the controller's internal states and rows of
    (ubar (4), u1, rotor_rpm (4), saturated, the controller's signal_names ...).

    An implicit design adds V, V_used and outside_certificate (V > 1); a baseline
    has no such signals.
    """
    out = {n: sigma[:, i] for i, n in enumerate(STATE_NAMES)}
    names = tuple(ctrl.signal_names)
    A = np.array(rows, dtype=float).reshape(len(sigma), 10 + len(names))
    ub, u1, rpm, sat = A[:, 0:4], A[:, 4], A[:, 5:9], A[:, 9]
    extra = {n: A[:, 10 + i] for i, n in enumerate(names)}
    if "V" in extra:
        out.update({"V": extra["V"], "V_used": extra["V_used"]})
    out.update({"u1": u1, "tau_phi": ub[:, 0], "tau_theta": ub[:, 1], "tau_psi": ub[:, 3]})
    for i, n in enumerate(UBAR_NAMES):
        out[n] = ub[:, i]
    for i, n in enumerate(ctrl.internal_names):
        out[n] = internal[:, i]
    for i in range(4):
        out[f"rotor_rpm_{i + 1}"] = rpm[:, i]
    out["rotor_saturated"] = sat
    if "V" in extra:
        out["outside_certificate"] = (extra["V"] > 1).astype(float)
    for n, v in extra.items():
        if n not in out:
            out[n] = v
    return out


def _warn_outside(V: np.ndarray | None, t: np.ndarray, meta: dict) -> None:
    if V is None:       # a baseline: no certified set to leave
        return
    out = V > 1.0
    meta["max_V"] = float(V.max())
    if np.any(out):
        k = int(np.argmax(out))
        msg = (f"the state left the certified set {{V <= 1}}: V = {V.max():.4g} at most, "
               f"first at t = {t[k]:.4g} s")
        meta["left_certified_set"] = True
        warnings.warn(msg, RuntimeWarning, stacklevel=3)
    else:
        meta["left_certified_set"] = False


def _plant_input(params, ubar: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """(u1, tau_phi, tau_theta, tau_psi) from ubar at sigma; (4,) or batched (N, 4).

    sigma (12,) or (N, 12) and ubar (4,) or (N, 4), numpy arrays.
    """
    if np.ndim(sigma) == 1:  # the integrator's hot path: floats, no stacking
        u1 = thrust_from_ubar(ubar[2], sigma[4], sigma[5], params)
        return np.array([u1, ubar[0], ubar[1], ubar[3]], dtype=float)
    u1 = thrust_from_ubar(ubar[:, 2], sigma[:, 4], sigma[:, 5], params)
    return np.column_stack([u1, ubar[:, 0], ubar[:, 1], ubar[:, 3]])


def clip_to_rotors(params, u: np.ndarray) -> np.ndarray:
    """The physical input the rotors can realise: u = M clip(M^-1 u, rpm_min^2, rpm_max^2)
    (:func:`fmu_qpid.dynamics.mixing_matrix`); u shape (4,) or (N, 4)."""
    M = mixing_matrix(params)
    w2 = np.clip(np.linalg.solve(M, np.asarray(u, dtype=float).T).T,
                 params.rpm_min ** 2, params.rpm_max ** 2)
    return w2 @ M.T


def rotor_map_gain(params, plant_params) -> np.ndarray | None:
    """(k/k_nom, k/k_nom, k/k_nom, c/c_nom), shape (4,): what a plant whose rotors have
    other k_thrust, c_drag makes of the physical input the controller's mixer commands
    (u_true = M_plant M_nom^-1 u, the rows of M scale with k and c); None if they agree."""
    if (plant_params.k_thrust == params.k_thrust and plant_params.c_drag == params.c_drag):
        return None
    k = plant_params.k_thrust / params.k_thrust
    return np.array([k, k, k, plant_params.c_drag / params.c_drag])


def make_plant(params, model: str, d: np.ndarray, perturbation: Perturbation | None,
               plant_params=None, rotor_limits: bool = False):
    """The plant under ubar: (t, sigma, ubar) -> sigma_dot, single state or batch.

    ubar becomes u1 with the current attitude and the controller's airframe
    ``params`` (continuous time); the plant itself has ``plant_params`` (default the
    same: a mismatch scenario gives it others); ``rotor_limits`` passes the input
    through the rotor-speed limits first (:func:`clip_to_rotors`, speeds from the
    controller's mixer); a plant with other k_thrust, c_drag scales the result
    (:func:`rotor_map_gain`); F(t, zeta) of Eq. (42) is added as T(psi)^-1 F.
    """
    pp = params if plant_params is None else plant_params
    gain = rotor_map_gain(params, pp)

    def plant(t, sigma, ubar):
        u = _plant_input(params, ubar, sigma)
        if rotor_limits:
            u = clip_to_rotors(pp if gain is None else params, u)
        if gain is not None:
            u = u * gain
        return perturbed(plant_rhs(t, sigma, u, pp, model=model, disturbance=d), t, sigma,
                         perturbation)
    return plant


def perturbed(dsigma: np.ndarray, t: float, sigma: np.ndarray,
              perturbation: Perturbation | None) -> np.ndarray:
    """dsigma + T(psi)^-1 F(t, zeta) (Eq. 42); single state or batch."""
    if perturbation is None:
        return dsigma
    sigma = np.asarray(sigma, dtype=float)
    F = np.broadcast_to(perturbation(t, sigma_to_zeta(sigma)), sigma.shape)
    return dsigma + from_zeta_frame(F, sigma[..., 7])


def simulate_continuous(ctrl, sigma0: Sequence[float], t_end: float, *,
                        d: Sequence[float] | None = None,
                        perturbation: Perturbation | None = None,
                        actuator: Actuator | None = None,
                        model: str = "paper", method: str | None = None,
                        rtol: float = 1e-6, atol: float = 1e-9,
                        output_dt: float = 1e-3,
                        progress: Callable[[float], None] | None = None,
                        max_rhs: int = 5_000_000,
                        plant_params: QuadrotorParams | None = None,
                        rotor_limits: bool = False,
                        stop_beyond: dict[str, float] | None = None) -> Result:
    """Simulate the closed loop in continuous time (Section 7).

    Parameters
    ----------
    ctrl : any controller of the protocol (:mod:`fmu_qpid.protocol`): ImplicitPID or a
        baseline; its ``state`` is not used or changed. Its internal state vector x
        (``ctrl.internal_names``; zeta_I for ImplicitPID) is integrated with sigma from
        ``ctrl.internal_initial()``, with dx/dt from ``ctrl.continuous``.
    sigma0 : initial state, shape (12,), sigma order.
    t_end : final time, s.
    d : constant disturbance, shape (4,), units of ubar; enters as B(ubar + d).
    perturbation : f1 / f2 of Eq. (49)-(50), or None.
    actuator : the delayed first-order actuator of Eq. (51), or None.
    model : "paper" (Eq. 17) or "rigid_body".
    method : scipy integrator (default: the controller's ``preferred_method`` if it has one,
        else LSODA, which switches between Adams and BDF).
    output_dt : spacing of the recorded signals, s.
    max_rhs : the most right-hand-side evaluations before the run is stopped with
        :class:`IntegratorError` (as is a run the integrator itself gives up on; a loop
        that diverges raises RuntimeError or ValueError instead).
    plant_params : the plant's airframe (default the controller's ``params``): a
        mass or inertia mismatch between design and plant.
    rotor_limits : pass the commanded input through the rotor-speed limits before the
        plant (the rotor-input model), instead of applying it as commanded.
    stop_beyond : state name -> bound > 0 (SI units, rad), or None: the run ends the first
        time some |sigma_name| reaches its bound from inside (a terminal event of the
        integrator; without an actuator only). The result then ends at the last recorded
        time before it, and ``meta["stopped"]`` is {"state", "bound", "t"}; else None.
    """
    w = "simulate_continuous"
    sigma0, d = _run_arguments(w, ctrl, sigma0, d, model)
    method = method or getattr(ctrl, "preferred_method", None) or "LSODA"
    t_end = val.positive(t_end, "t_end", w)
    output_dt = val.positive(output_dt, "output_dt", w)
    rtol, atol = val.positive(rtol, "rtol", w), val.positive(atol, "atol", w)
    max_rhs = val.integer(max_rhs, "max_rhs", w, lo=1)
    val.boolean(rotor_limits, "rotor_limits", w)
    events = _stop_events(w, stop_beyond, actuator)
    if plant_params is not None and not isinstance(plant_params, QuadrotorParams):
        raise val.fail(w, "plant_params", plant_params, "a QuadrotorParams or None")
    params = ctrl.params
    implicit = isinstance(ctrl, ImplicitPID)
    n_x = len(ctrl.internal_names)
    warm = {"now": [None], "delayed": [None]}
    t_eval = np.arange(0.0, t_end + 0.5 * output_dt, output_dt)
    wall = time.perf_counter()

    plant = make_plant(params, model, d, perturbation, plant_params, rotor_limits)

    calls = [0]

    def closed_loop(t, X, ubar_applied):
        calls[0] += 1
        if calls[0] > max_rhs:
            _stopped(ctrl, method, t, X, n_x, f"stopped at t = {t:.6g} s of {t_end:g} s",
                     f"{max_rhs} right-hand sides (max_rhs) used up")
        sigma = X[:12]
        law = ctrl.continuous(t, sigma, X[12:12 + n_x], warm=warm["now"])
        ub = law.ubar if ubar_applied is None else ubar_applied
        return plant(t, sigma, np.asarray(ub)), law

    if actuator is None:
        def f(t, X):
            dsig, law = closed_loop(t, X, None)
            return np.concatenate([dsig, law.x_dot])

        kw = {}
        if implicit and method in ("LSODA", "Radau", "BDF"):
            def jac(t, X):
                return closed_loop_jacobian(ctrl, plant, t, X, warm["now"][0])
            kw = {"jac": jac}
        X0 = np.concatenate([sigma0, ctrl.internal_initial()])
        sol = solve_ivp(f, (0.0, t_end), X0, method=method, rtol=rtol, atol=atol,
                        t_eval=t_eval, events=events or None, **kw)
        _check_solution(sol, ctrl, method, n_x)
        Y = sol.y.T
        stopped = _stopped_by(sol, events)
        t_eval = t_eval[:len(Y)]
        applied = None
        nfev = sol.nfev
    else:
        Y, applied, nfev = _simulate_delayed(ctrl, closed_loop, sigma0, t_end, actuator,
                                             t_eval, method, rtol, atol, warm, progress)
        stopped = None
    if not np.all(np.isfinite(Y)):
        raise RuntimeError("the continuous-time loop diverged (non-finite state)")
    sig = _signals(ctrl, t_eval, Y[:, :12], Y[:, 12:12 + n_x], applied)
    meta = {"mode": "continuous", "method": method,
            "rtol": rtol, "atol": atol, "nfev": int(nfev), "model": model,
            "design": ctrl.name, "controller_kind": ctrl.kind, "certified": ctrl.certified,
            "integral": getattr(ctrl, "integral", None),
            "saturation": getattr(ctrl, "saturation", None),
            "V_floor": getattr(ctrl, "V_floor", None),
            "d": d.tolist(), "perturbation": None if perturbation is None else perturbation.kind,
            "actuator": None if actuator is None else {"eps": actuator.eps, "tau": actuator.tau},
            "plant_params": None if plant_params is None else plant_params.to_dict(),
            "rotor_limits": rotor_limits, "stopped": stopped}
    _warn_outside(sig.get("V"), t_eval, meta)
    meta["wall_time_s"] = time.perf_counter() - wall
    return Result(t_eval, sig, meta)


def _state_text(ctrl, t: float, X: np.ndarray, n_x: int) -> str:
    """Where the loop was when the integrator stopped: its size, and V for an implicit law."""
    X = np.asarray(X, dtype=float)
    if not np.all(np.isfinite(X[:12])):
        return "the state no longer finite"
    text = f"the state finite (max |sigma_i| = {np.abs(X[:12]).max():.3g}"
    if isinstance(ctrl, ImplicitPID):
        try:
            V, Vu = ctrl.continuous(t, X[:12], X[12:12 + n_x]).signals
            text += f", V = {V:.3g}, V_used = {Vu:.3g}"
        except (ValueError, ArithmeticError):
            pass
    return text + ")"


#: A state component beyond this (m, m/s, rad, rad/s) is no flight: 100 m off, 100 m/s,
#: 100 rad/s, against scenarios that start within about 1 of the origin. An integrator
#: that stops there has met a loop that diverged, not a failure of its own.
DIVERGED_STATE = 100.0


def _stopped(ctrl, method: str, t: float, X: np.ndarray, n_x: int, event: str,
             reason: str) -> None:
    """Raise for an integrator that stopped early at (t, X): the loop diverged
    (RuntimeError) if the state is no longer finite, the quadrotor is turned over
    (cos phi cos theta <= 0, where Eq. (17)'s thrust map is singular) or a component is
    beyond :data:`DIVERGED_STATE`; else IntegratorError, the integrator's own failure
    (near a state a loop can fly), with its reason and the state."""
    X = np.asarray(X, dtype=float)
    if not np.all(np.isfinite(X[:12])):
        raise RuntimeError(f"the continuous-time loop diverged at t = {t:.6g} s (non-finite "
                           "state)")
    phi, theta = X[STATE_NAMES.index("phi")], X[STATE_NAMES.index("theta")]
    big = int(np.argmax(np.abs(X[:12])))
    where = f"when the integrator ({method}) {event}"
    if not np.cos(phi) * np.cos(theta) > 0:
        raise RuntimeError(f"the continuous-time loop diverged at t = {t:.6g} s: turned over "
                           f"(phi = {phi:.3g}, theta = {theta:.3g} rad) {where}")
    if abs(X[big]) > DIVERGED_STATE:
        raise RuntimeError(f"the continuous-time loop diverged at t = {t:.6g} s: "
                           f"{STATE_NAMES[big]} = {X[big]:.3g} (beyond {DIVERGED_STATE:g} in SI "
                           f"units) {where}")
    raise IntegratorError(f"the integrator ({method}) {event}: {reason}, "
                          f"{_state_text(ctrl, t, X, n_x)}")


def _stop_events(where: str, stop_beyond: dict[str, float] | None, actuator) -> list:
    """The terminal events of ``stop_beyond`` (checked), one per state, in its order."""
    if stop_beyond is None:
        return []
    if not isinstance(stop_beyond, dict) or not stop_beyond:
        raise val.fail(where, "stop_beyond", stop_beyond,
                       "a non-empty dict state name -> bound, or None")
    if actuator is not None:
        raise val.fail(where, "stop_beyond", stop_beyond, "None with an actuator (the "
                       "delayed loop has no terminal events)")
    events = []
    for name, bound in stop_beyond.items():
        val.text(name, "stop_beyond key", where, choices=STATE_NAMES)
        bound = val.positive(bound, f"stop_beyond[{name!r}]", where)
        j = STATE_NAMES.index(name)

        def event(t, X, j=j, bound=bound):
            return bound - abs(X[j])
        event.terminal, event.direction = True, -1
        event.state, event.bound = name, bound
        events.append(event)
    return events


def _stopped_by(sol, events: list) -> dict | None:
    """Which event of :func:`_stop_events` ended the run (the earliest), or None."""
    hits = [(float(te[0]), e) for te, e in zip(sol.t_events or [], events) if len(te)]
    if not hits:
        return None
    t, e = min(hits, key=lambda h: h[0])
    return {"state": e.state, "bound": e.bound, "t": t}


def _check_solution(sol, ctrl, method: str, n_x: int) -> None:
    """Raise (:func:`_stopped`) if solve_ivp stopped early."""
    if sol.success:
        return
    X = sol.y[:, -1] if sol.y.size else np.full(12, np.nan)
    _stopped(ctrl, method, sol.t[-1], X, n_x, f"failed at t = {sol.t[-1]:.6g} s", sol.message)


def _run_arguments(where: str, ctrl, sigma0, d, model) -> tuple[np.ndarray, np.ndarray]:
    """The checked arguments every simulation takes: (sigma0, d) as arrays."""
    if not is_controller(ctrl):
        raise val.fail(where, "ctrl", ctrl, "a controller (ImplicitPID or a baseline of "
                       "fmu_qpid.baselines)")
    sigma0 = np.array(val.vector(sigma0, "sigma0", where, 12, names=STATE_NAMES))
    d = np.zeros(4) if d is None else np.array(val.vector(d, "d", where, 4, names=INPUT_NAMES))
    val.text(model, "model", where, choices=PLANT_MODELS)
    return sigma0, d


def closed_loop_jacobian(ctrl: ImplicitPID, plant: Callable, t: float, X: np.ndarray,
                         V0: float | None = None) -> np.ndarray:
    """Jacobian of (sigma_dot, zeta_I_dot) w.r.t. (sigma, zeta_I), shape (16, 16).

    The plant part by forward differences (one batched plant call), the law part
    analytically: y = D_r(1/V) zeta with dV/dzeta = 2 V y^T P D_r(1/V) /
    y^T (PH + HP) y from Eq. (27) (implicit differentiation; zero where the
    saturation or the floor holds V), and T(psi) frozen. An adaptive stiff
    integrator only needs it for its Newton iterations: without it LSODA spent
    ~80 % of its right-hand sides on finite-difference Jacobians of the law.
    """
    d = ctrl.design
    sigma = X[:12]
    zeta = np.array(ctrl.zeta(sigma))
    law = ctrl.law(zeta, X[12:16], V0)
    # forward differences of the plant in one batched call: row 1 + i perturbs
    # entry i of (sigma, ubar), row 0 is the base point
    base = np.concatenate([sigma, law.ubar])
    h = 1e-7 * np.maximum(1.0, np.abs(base))
    SU = np.zeros((17, 16))
    SU.ravel()[16::17] = h           # SU[1 + i, i] = h[i]
    SU += base
    F = plant(t, SU[:, :12], SU[:, 12:])
    J = np.zeros((16, 16))
    J[:12] = ((F[1:] - F[0]) / h[:, None]).T      # [d plant/d sigma, d plant/d ubar]
    if law.V_used == 0.0:
        return J
    r = d.weights
    Dinv = np.power(1.0 / law.V_used, r)
    y = Dinv * zeta
    # the law's rows: ubar = K y + zeta_I and zeta_I_dot = -P_I^-1 B^T P y / den
    M = _law_rows(d)
    Py = d.P.dot(y)
    ry = r * y
    den = 2.0 * float(Py.dot(ry))
    # M dy/dzeta, dy/dzeta = D_r(1/V) - (r y) dV^T / V
    Mdy = M * Dinv
    moving = law.V_used == law.V
    if moving:                       # V moves with zeta
        dV = 2.0 * law.V * (Py * Dinv) / den
        Mdy -= (M.dot(ry) / law.V)[:, None] * dV
    Mdy_dsigma = Mdy.dot(transform(float(sigma[7])))
    J[:12, :12] += J[:12, 12:].dot(Mdy_dsigma[:4])
    if not ctrl.integral:
        return J
    if moving or not _implicit_denominator(ctrl):
        J[12:, :12] = Mdy_dsigma[4:] / (-d.q_vec[:, None] * den)
        return J
    # V held by the floor (or the saturation) while K_I keeps the implicit V's
    # denominator den(zeta) = y_V^T (PH + HP) y_V, y_V = D_r(1/V) zeta: the value
    # there, and its derivative, which the floor makes dominant (den is of degree 0
    # but y_V's entries move like V^-r_j, while the numerator is ~ (V/V_floor)^r):
    # d den = 2 (S y_V)^T (D_r(1/V) - (r y_V) dV^T / V), S = PH + HP
    Dv = np.power(1.0 / law.V, r)
    yv = Dv * zeta
    Pyv = d.P.dot(yv)
    ryv = r * yv
    den_v = 2.0 * float(Pyv.dot(ryv))
    dV = 2.0 * law.V * (Pyv * Dv) / den_v
    Syv = d.P.dot(ryv) + r * Pyv
    g = 2.0 * Syv * Dv - (2.0 * float(Syv.dot(ryv)) / law.V) * dV
    N = M[4:].dot(y)
    dI = (Mdy[4:] / den_v - np.outer(N, g) / den_v ** 2) / -d.q_vec[:, None]
    J[12:, :12] = dI.dot(transform(float(sigma[7])))
    return J


def _implicit_denominator(ctrl) -> bool:
    """Whether K_I's denominator is the implicit V's where V_used differs from V (the
    rule of :meth:`fmu_qpid.controller.ImplicitPID.law`)."""
    return ctrl.saturation is None or ctrl.ki_denominator == "implicit"


_last_law_rows: tuple = (None, None)


def _law_rows(design) -> np.ndarray:
    """[K; B^T P], shape (8, 12), for the last design asked (B^T P = b * rows 9..12
    of P, since B = [0; diag(b)], Eq. 24)."""
    global _last_law_rows
    d, M = _last_law_rows
    if d is not design:
        M = np.vstack([design.K, design.input_scaling[:, None] * design.P[8:]])
        _last_law_rows = (design, M)
    return M


def _simulate_delayed(ctrl, closed_loop, sigma0, t_end, act, t_eval, method, rtol, atol,
                      warm, progress):
    """Method of steps on segments of length tau: ubar(t - tau) comes from the
    dense output of the previous segment (ubar = 0 before t = 0)."""
    tau, eps = act.tau, act.eps
    n_x = len(ctrl.internal_names)
    X0 = np.concatenate([sigma0, ctrl.internal_initial(), np.zeros(4)])  # sigma, x, u~
    prev = None   # dense output of the previous segment
    ts, ys, nfev = [], [], 0

    def delayed_ubar(t):
        if prev is None or t - tau < 0:
            return (0.0, 0.0, 0.0, 0.0)
        Xd = prev(t - tau)
        return ctrl.continuous(t - tau, Xd[:12], Xd[12:12 + n_x], warm=warm["delayed"]).ubar

    n_seg = max(1, int(math.ceil(t_end / tau - 1e-9)))
    bounds = np.minimum(np.arange(n_seg + 1) * tau, t_end)
    bounds[-1] = t_end
    for k in range(n_seg):
        t0, t1 = bounds[k], bounds[k + 1]

        def f(t, X):
            u_tilde = X[12 + n_x:16 + n_x]
            dsig, law = closed_loop(t, X, u_tilde)
            ud = delayed_ubar(t)
            return np.concatenate([dsig, law.x_dot, (np.asarray(ud) - u_tilde) / eps])

        sol = solve_ivp(f, (t0, t1), X0, method=method, rtol=rtol, atol=atol, dense_output=True)
        _check_solution(sol, ctrl, method, n_x)
        nfev += sol.nfev
        last = k == n_seg - 1
        mask = (t_eval >= t0) & ((t_eval < t1) | last)
        if np.any(mask):
            ts.append(t_eval[mask])
            ys.append(np.atleast_2d(sol.sol(t_eval[mask]).T))
        prev = sol.sol
        X0 = sol.y[:, -1]
        if progress:
            progress(t1)
    Y = np.vstack(ys)
    return Y[:, :12 + n_x], Y[:, 12 + n_x:16 + n_x], nfev


def simulate_sampled(ctrl, sigma0: Sequence[float], t_end: float, dt: float, *,
                     d: Sequence[float] | None = None,
                     perturbation: Perturbation | None = None,
                     model: str = "paper", substeps: int = 4,
                     setpoint: Sequence[float] | None = None,
                     allow_unsafe: bool = False,
                     actuator: Actuator | None = None,
                     noise: np.ndarray | None = None,
                     plant_params: QuadrotorParams | None = None,
                     rotor_limits: bool = False) -> Result:
    """Sampled-data closed loop: ``ctrl.step`` every dt, ZOH, RK4 plant substeps.

    ``ctrl`` is any controller of the protocol (ImplicitPID or a baseline).
    Raises :class:`SampleTimeError` when dt exceeds the controller's safe sample
    time (an implicit design's from its table, a baseline's from its artifact),
    unless ``allow_unsafe`` (then it warns, with the numbers).
    The controller is reset first and left in its final state.

    With ``actuator`` (Eq. 51), the held ubar reaches the plant delayed by tau
    and through the first-order lag eps u~' = ubar(t - tau) - u~ (u~ integrated
    with the plant, its RK4 step kept <= eps/2), u1 formed from u~ at the
    current attitude; the recorded ubar is the controller's command.

    noise : array (n + 1, 12), optional
        Added to the state the controller measures at each sample (SI units); the
        recorded states are the plant's.
    plant_params, rotor_limits : as in :func:`simulate_continuous` (the rotor limits
        clip the held input before the plant, or the actuator's output).
    """
    w = "simulate_sampled"
    sigma, d = _run_arguments(w, ctrl, sigma0, d, model)
    dt = val.positive(dt, "dt", w)
    t_end = val.positive(t_end, "t_end", w)
    substeps = val.integer(substeps, "substeps", w, lo=1, hi=10_000)
    val.boolean(allow_unsafe, "allow_unsafe", w)
    n = sample_count(t_end, dt, w)
    val.boolean(rotor_limits, "rotor_limits", w)
    if plant_params is not None and not isinstance(plant_params, QuadrotorParams):
        raise val.fail(w, "plant_params", plant_params, "a QuadrotorParams or None")
    if noise is not None:
        noise = np.asarray(noise, dtype=float)
        if noise.shape != (n + 1, 12) or not np.all(np.isfinite(noise)):
            raise val.InputError(f"{w}: noise has shape {noise.shape}; expected ({n + 1}, 12) "
                                 "finite numbers (one row per sample)")
    hint = ""
    if isinstance(ctrl, ImplicitPID):
        ctrl.checked = flyable(ctrl.checked)      # (once per controller: a value, kept)
        safe = ctrl.safe_dt_by(ctrl.checked.design)
        if ctrl.sample_time is not None and dt > ctrl.sample_time * (1 + 1e-9):
            raise SampleTimeError(f"sample time dt = {dt:.6g} s is longer than the "
                                  f"controller's declared sample_time = {ctrl.sample_time:.6g} s")
        where = (f"{ctrl.design.label} with {describe_V_range(*ctrl.V_range)} "
                 f"(zero-order hold of the frozen-V loop, {ctrl.discretization} law)")
        if ctrl.discretization == "explicit" and ctrl.design.semi_implicit_c:
            hint = (f"; the semi-implicit law holds up to c V_hi = "
                    f"{ctrl.design.semi_implicit_c * ctrl.V_range[1]:.3g} s: "
                    "ImplicitPID(..., discretization='semi_implicit', sample_time=dt)")
        if (ctrl.design.sample_time or {}).get("tested"):       # (the sampled test's period)
            hint += f"; {ctrl.design.sample_time_label(dt)}"
    else:
        safe = ctrl.safe_dt
        where = f"baseline {ctrl.name!r} (zero-order hold of its sampled hover loop)"
    if dt > safe * (1 + 1e-9):
        msg = (f"sample time dt = {dt:.6g} s exceeds the tested sample time {safe:.6g} s of "
               f"{where}{hint}")
        if not allow_unsafe:
            raise SampleTimeError(msg)
        warnings.warn(msg, RuntimeWarning, stacklevel=2)
    if actuator is not None and not isinstance(actuator, Actuator):
        raise val.fail(w, "actuator", actuator, "an Actuator or None")
    params = ctrl.params
    pp = params if plant_params is None else plant_params
    t = np.arange(n + 1) * dt
    X = np.empty((n + 1, 12))
    ZI = np.empty((n + 1, len(ctrl.internal_names)))
    if actuator is not None:
        substeps = max(substeps, math.ceil(2 * dt / actuator.eps))
    h = dt / substeps
    wall = time.perf_counter()
    ctrl.reset()
    commands = []

    def f(tt, s, u):  # u = the held physical input of the sample
        return perturbed(plant_rhs(tt, s, u, pp, model=model, disturbance=d), tt, s,
                         perturbation)

    if actuator is not None:
        plant = make_plant(params, model, d, perturbation, plant_params=plant_params,
                           rotor_limits=rotor_limits)
        lag, delay = actuator.eps, actuator.tau
        zero = np.zeros(4)

        def delayed(tt):    # the held command at tt - tau (0 before t = 0)
            j = int(math.floor((tt - delay) / dt + 1e-9))
            return zero if j < 0 else np.asarray(commands[min(j, len(commands) - 1)].ubar)

        def f_act(tt, xs, u):   # xs = (sigma, u~); u unused: the actuator drives the plant
            return np.concatenate([plant(tt, xs[:12], xs[12:]), (delayed(tt) - xs[12:]) / lag])

        state = np.concatenate([sigma, zero])
        rhs = f_act
    else:
        state, rhs = sigma, f

    for k in range(n + 1):
        X[k] = state[:12]
        measured = state[:12] if noise is None else state[:12] + noise[k]
        try:
            cmd = ctrl.step(float(t[k]), measured, setpoint)
        except TurnedOverError as exc:
            raise RuntimeError(f"the sampled-data loop diverged at t = {t[k]:.6g} s "
                               f"(dt = {dt} s): {exc}") from None
        commands.append(cmd)
        ZI[k] = ctrl.internal_vector()
        if k == n:
            break
        u = np.array([cmd.u1, cmd.tau[0], cmd.tau[1], cmd.tau[2]])
        if rotor_limits:
            u = clip_to_rotors(pp, u)
        tt = t[k]
        try:
            for _ in range(substeps):
                k1 = rhs(tt, state, u)
                k2 = rhs(tt + h / 2, state + h / 2 * k1, u)
                k3 = rhs(tt + h / 2, state + h / 2 * k2, u)
                k4 = rhs(tt + h, state + h * k3, u)
                state = state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
                tt += h
        except TurnedOverError as exc:    # (the actuator's thrust_from_ubar)
            raise RuntimeError(f"the sampled-data loop diverged at t = {tt:.6g} s "
                               f"(dt = {dt} s): {exc}") from None
        if not np.all(np.isfinite(state)):
            raise RuntimeError(f"the sampled-data loop diverged at t = {tt:.6g} s (dt = {dt} s)")
    sig = _command_signals(ctrl, X, ZI, commands)
    meta = {"mode": "sampled", "dt": dt, "substeps": substeps, "model": model,
            "design": ctrl.name, "controller_kind": ctrl.kind, "certified": ctrl.certified,
            "integral": getattr(ctrl, "integral", None),
            "saturation": getattr(ctrl, "saturation", None),
            "V_floor": getattr(ctrl, "V_floor", None), "d": d.tolist(),
            "setpoint": None if setpoint is None else [float(v) for v in setpoint],
            "perturbation": None if perturbation is None else perturbation.kind,
            "discretization": getattr(ctrl, "discretization", None),
            "sample_time": getattr(ctrl, "sample_time", None),
            "actuator": None if actuator is None else {"eps": actuator.eps, "tau": actuator.tau},
            "noise": noise is not None,
            "plant_params": None if plant_params is None else plant_params.to_dict(),
            "rotor_limits": rotor_limits}
    _warn_outside(sig.get("V"), t, meta)
    meta["wall_time_s"] = time.perf_counter() - wall
    return Result(t, sig, meta)
