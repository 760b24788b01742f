"""Classical baselines at runtime: LTI controllers (LQR with integral action, H-infinity)
and the PX4-style cascade PID, with their artifact ``qpid.baseline/1``.

The gains are computed at design time in :mod:`toolbox.design.classical` and stored as
JSON; this module only runs them (numpy), every class implementing
:mod:`fmu_qpid.protocol` like :class:`fmu_qpid.controller.ImplicitPID`
(:class:`LinearController`, :class:`CascadePID`, :func:`load_controller`).

The artifact: docs/formats/baseline.md; the baselines: docs/baselines.md.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fmu_qpid.artifacts import validate as val
from fmu_qpid.artifacts.baseline import (  # noqa: F401 - the artifact, re-exported here
    BASELINE_NAMES,
    CASCADE_KEYS,
    KINDS,
    SCHEMA,
    Baseline,
    baseline_path,
    implicit_design,
)
from fmu_qpid.artifacts.design import Design
from fmu_qpid.artifacts.resolve import builtin_names, load_baseline, resolve  # noqa: F401
from fmu_qpid.controller import Command, ImplicitPID
from fmu_qpid.dynamics import rotor_speeds_list, thrust_from_ubar
from fmu_qpid.params import STATE_NAMES, QuadrotorParams
from fmu_qpid.protocol import SETPOINT_INDEX, ContinuousOutput, check_time, tracking_zeta
from fmu_qpid.artifacts.validate import InputError


def load_controller(spec: Any, **options: Any):
    """Any controller of the project by name, JSON path or artifact.

    A built-in design name or a ``qpid.design/1`` file (or a Design) gives an
    :class:`ImplicitPID` (``options`` go to it); a baseline name or a
    ``qpid.baseline/1`` file (or a Baseline) gives its runtime class
    (:class:`LinearController`, :class:`CascadePID`, or ImplicitPID for the
    homogenised LQR). A name or path is resolved here, once
    (:func:`fmu_qpid.artifacts.resolve.resolve`).
    """
    a = spec if isinstance(spec, (Design, Baseline)) else resolve(spec)
    if isinstance(a, Design):
        return ImplicitPID(a, **options)
    if a.kind == "implicit":
        return ImplicitPID(implicit_design(a), **options)
    if options:
        raise InputError(f"baseline {a.name!r} ({a.kind}) takes no options; found "
                         f"{sorted(options)}")
    return LinearController(a) if a.kind == "lti" else CascadePID(a)


# -- the runtime state -----------------------------------------------------------------------
@dataclass
class BaselineState:
    """A baseline's memory: internal state x, what its update needs from the previous
    sample (``memory``: the last zeta for an LTI controller, the last dx/dt for the
    cascade) and the time of the last step."""

    x: tuple[float, ...]
    memory: tuple[float, ...] | None = None
    t: float | None = None

    KEYS = ("x", "memory", "t")

    def to_dict(self) -> dict[str, Any]:
        """The state as a JSON-ready dict with the keys :data:`KEYS`: ``x`` (a list, the
        internal state in the controller's own units), ``memory`` (a list, or None
        before the first step) and ``t`` (s, or None)."""
        return {"x": list(self.x), "memory": None if self.memory is None else list(self.memory),
                "t": self.t}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], n: int, n_memory: int,
                  where: str = "controller state") -> BaselineState:
        """The state :meth:`to_dict` wrote, checked: every key required, none unknown, no
        coercion.

        Parameters
        ----------
        d : mapping
            ``{"x", "memory", "t"}``.
        n : int
            The length of ``x``: the controller's number of internal states.
        n_memory : int
            The length of ``memory`` where it is not None (12 for both runtime
            classes: the last zeta of an LTI controller, the last dx/dt of the cascade).
        where : str
            Prefix of every message.

        Returns
        -------
        BaselineState

        Raises
        ------
        InputError
            For a missing or unknown key, or a value of the wrong length or type.
        """
        d = val.table(d, "state", where)
        val.known_keys(d, cls.KEYS, where)
        missing = [k for k in cls.KEYS if k not in d]
        if missing:
            raise InputError(f"{where}: missing key(s) {missing}; expected all of {list(cls.KEYS)}")
        mem = None if d["memory"] is None else val.vector(d["memory"], "memory", where, n_memory)
        t = None if d["t"] is None else val.real(d["t"], "t", where)
        return cls(val.vector(d["x"], "x", where, n), mem, t)


def _physical(params: QuadrotorParams, ub: Sequence[float], phi: float, theta: float):
    u1 = thrust_from_ubar(float(ub[2]), phi, theta, params)
    tau = (float(ub[0]), float(ub[1]), float(ub[3]))
    rpm, sat = rotor_speeds_list(u1, tau[0], tau[1], tau[2], params)
    return u1, tau, tuple(rpm), sat


def _baseline(b: Any, where: str) -> Baseline:
    """``b`` if it is a Baseline; InputError otherwise (a name or path is resolved by
    :func:`load_controller` or :func:`fmu_qpid.artifacts.resolve.load_baseline`)."""
    if not isinstance(b, Baseline):
        raise val.fail(where, "baseline", b, "a Baseline (resolve a name or path with "
                       "load_baseline or load_controller)")
    return b


class _BaselineBase:
    """What every baseline shares: the protocol's bookkeeping and the command."""

    kind = "baseline"
    certified = None
    signal_names: tuple[str, ...] = ()
    _n_memory = 0

    def __init__(self, baseline: Baseline, params: QuadrotorParams | None = None) -> None:
        self.baseline = _baseline(baseline, type(self).__name__)
        if params is not None and not isinstance(params, QuadrotorParams):
            raise val.fail(type(self).__name__, "params", params, "a QuadrotorParams or None")
        self.params = params if params is not None else self.baseline.params
        self._state = BaselineState(tuple(self.internal_initial().tolist()))

    @property
    def name(self) -> str:
        """The baseline's name (:attr:`Baseline.name`)."""
        return self.baseline.name

    @property
    def safe_dt(self) -> float:
        """The longest zero-order-hold period the baseline's analysis accepts, s
        (:mod:`toolbox.design.classical`; 0.0 if none was computed)."""
        return self.baseline.safe_dt or 0.0

    def internal_initial(self) -> np.ndarray:
        """The internal state at t = 0: zeros, shape (n,), n = len(internal_names)."""
        return np.zeros(len(self.internal_names))

    def internal_vector(self) -> np.ndarray:
        """The internal state x after the last step, shape (n,)."""
        return np.array(self._state.x)

    def reset(self) -> None:
        """Forget the internal state (back to zeros), the memory and the time."""
        self._state = BaselineState(tuple(self.internal_initial().tolist()))

    @property
    def state(self) -> BaselineState:
        """A copy of the runtime state (:class:`BaselineState`); assigning a BaselineState
        or its dict restores one (x must have len(internal_names) entries)."""
        s = self._state
        return BaselineState(s.x, s.memory, s.t)

    @state.setter
    def state(self, value: BaselineState | Mapping[str, Any]) -> None:
        """Restore a state (a BaselineState or its dict), checked; InputError otherwise."""
        if not isinstance(value, BaselineState):
            value = BaselineState.from_dict(value, len(self.internal_names), self._n_memory)
        elif len(value.x) != len(self.internal_names):
            raise InputError(f"{type(self).__name__}.state: x has {len(value.x)} entries; "
                             f"expected {len(self.internal_names)}")
        self._state = BaselineState(tuple(value.x), value.memory, value.t)

    def physical(self, ubar: Sequence[float], phi: float, theta: float):
        """u1 = m (ubar_3 + g)/(cos phi cos theta), tau = (ubar_1, ubar_2, ubar_4), rotor speeds."""
        return _physical(self.params, ubar, phi, theta)

    def _command(self, t: float, ub, sigma: list[float], where: str) -> Command:
        try:
            u1, tau, rpm, sat = _physical(self.params, ub, sigma[4], sigma[5])
            finite = math.isfinite(u1 + sum(tau) + sum(rpm))
        except (OverflowError, ValueError, ZeroDivisionError):
            finite = False
        if not finite:
            raise InputError(f"{where}: t = {t!r}: the command is not finite (max |sigma_i| = "
                             f"{max(map(abs, sigma)):.3g}); the controller state is unchanged")
        ub = tuple(float(v) for v in ub)
        return Command(t, ub, u1, tau, rpm, None, None, None, sat)


class LinearController(_BaselineBase):
    """An LTI baseline: dx/dt = A x + B zeta, ubar = C x + D zeta (module docstring).

    ``step`` advances x by the trapezoidal rule (Tustin) over the time since the
    previous step, with the previous and the current zeta::

        x_k = (I - h A/2)^-1 [(I + h A/2) x_{k-1} + (h/2) B (zeta_{k-1} + zeta_k)]

    then returns ubar_k = C x_k + D zeta_k. This is the bilinear discretisation of
    the controller at the sample time h (the same map as ``scipy.signal.cont2discrete``
    with ``method="bilinear"``, in the controller's own coordinates), recomputed
    when h changes; it is A-stable, so fast controller poles stay stable at any h.
    """

    _n_memory = 12

    def __init__(self, baseline: Baseline, params: QuadrotorParams | None = None) -> None:
        b = _baseline(baseline, type(self).__name__)
        if b.kind != "lti":
            raise InputError(f"LinearController: baseline {b.name!r} is of kind {b.kind!r}, not 'lti'")
        c = b.controller
        self.A = np.array(c["A"], dtype=float)
        self.B = np.array(c["B"], dtype=float)
        self.C = np.array(c["C"], dtype=float)
        self.D = np.array(c["D"], dtype=float)
        self.internal_names = tuple(c["internal_names"])
        self._CD = np.hstack([self.C, self.D])
        self._AB = np.hstack([self.A, self.B])
        self._h = None
        super().__init__(b, params)

    def _tustin(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        if h != self._h:
            n = self.A.shape[0]
            M = np.linalg.inv(np.eye(n) - 0.5 * h * self.A)
            self._Ax = M @ (np.eye(n) + 0.5 * h * self.A)
            self._Bx = 0.5 * h * (M @ self.B)
            self._h = h
        return self._Ax, self._Bx

    def continuous(self, t, sigma, x, setpoint=None, warm=None) -> ContinuousOutput:
        """The LTI law at (sigma, x): ubar = C x + D zeta, dx/dt = A x + B zeta with
        zeta = T(psi)(sigma - sigma_ref); pure (the controller's state is not used).

        Parameters
        ----------
        t : float
            Time, s (unused: the law is time-invariant).
        sigma : array_like, shape (12,)
            The state, sigma order, SI units.
        x : array_like, shape (n,)
            The controller state (``internal_names``).
        setpoint : array_like, shape (4,), optional
            (x_ref, y_ref, z_ref, psi_ref), m and rad.
        warm : optional
            Ignored (the protocol's V warm start; a baseline has no V).

        Returns
        -------
        ContinuousOutput
            ubar (4,) in (N m, N m, m/s^2, N m) and x_dot (n,); no signals.
        """
        zeta = tracking_zeta(sigma, setpoint, "LinearController")
        xz = np.concatenate([np.asarray(x, dtype=float), zeta])
        return ContinuousOutput(tuple(self._CD.dot(xz).tolist()), tuple(self._AB.dot(xz).tolist()))

    def step(self, t: float, sigma: Sequence[float], setpoint: Sequence[float] | None = None
             ) -> Command:
        """One sample (class docstring); a non-finite input raises and changes nothing."""
        w = "LinearController.step"
        st = self._state
        t, h = check_time(t, st.t, w)
        s = list(sigma.tolist() if isinstance(sigma, np.ndarray) else sigma)
        zeta = tracking_zeta(sigma, setpoint, w)
        x = np.array(st.x)
        if st.t is not None and h > 0:
            Ax, Bx = self._tustin(h)
            x = Ax.dot(x) + Bx.dot(np.asarray(st.memory) + zeta)
        ub = self._CD.dot(np.concatenate([x, zeta]))
        cmd = self._command(t, ub.tolist(), s, w)
        if not np.all(np.isfinite(x)):
            raise InputError(f"{w}: t = {t!r}: the controller state is not finite")
        self._state = BaselineState(tuple(x.tolist()), tuple(zeta.tolist()), t)
        return cmd


# -- the cascade PID -------------------------------------------------------------------------
_CASCADE_INTERNAL = ("vel_int_x", "vel_int_y", "vel_int_z", "rate_int_p", "rate_int_q",
                     "rate_int_r", "vel_filt_x", "vel_filt_y", "vel_filt_z", "rate_filt_p",
                     "rate_filt_q", "rate_filt_r")


def _qmul(a, b):
    a0, a1, a2, a3 = a
    b0, b1, b2, b3 = b
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3, a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1, a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


def _qinv(q):
    return (q[0], -q[1], -q[2], -q[3])


def _qnorm(q):
    n = math.sqrt(sum(v * v for v in q))
    return tuple(v / n for v in q)


def _qcanon(q):
    return q if q[0] >= 0 else tuple(-v for v in q)


def _q_from_euler(phi, theta, psi):
    """q = q_z(psi) q_y(theta) q_x(phi): body (FLU) to world (z up), ZYX angles (Eq. 17)."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return (cy * cp * cr + sy * sp * sr, cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr, sy * cp * cr - cy * sp * sr)


def _q_dcm_z(q):
    """R(q) e_3, the body z axis in the world frame."""
    w, x, y, z = q
    return (2 * (x * z + w * y), 2 * (y * z - w * x), w * w - x * x - y * y + z * z)


def _q_between(u, v):
    """The shortest rotation taking unit vector u to unit vector v."""
    c = (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])
    d = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
    if d < -1 + 1e-12:   # opposite: any perpendicular axis
        ax = (1.0, 0.0, 0.0) if abs(u[0]) < 0.9 else (0.0, 1.0, 0.0)
        c = (u[1] * ax[2] - u[2] * ax[1], u[2] * ax[0] - u[0] * ax[2], u[0] * ax[1] - u[1] * ax[0])
        return _qnorm((0.0, *c))
    return _qnorm((1.0 + d, *c))


def _q_from_dcm(R):
    """Quaternion of a rotation matrix (rows of 3), w >= 0."""
    tr = R[0][0] + R[1][1] + R[2][2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (R[2][1] - R[1][2]) / s, (R[0][2] - R[2][0]) / s, (R[1][0] - R[0][1]) / s)
    elif R[0][0] > R[1][1] and R[0][0] > R[2][2]:
        s = 2.0 * math.sqrt(1.0 + R[0][0] - R[1][1] - R[2][2])
        q = ((R[2][1] - R[1][2]) / s, 0.25 * s, (R[0][1] + R[1][0]) / s, (R[0][2] + R[2][0]) / s)
    elif R[1][1] > R[2][2]:
        s = 2.0 * math.sqrt(1.0 + R[1][1] - R[0][0] - R[2][2])
        q = ((R[0][2] - R[2][0]) / s, (R[0][1] + R[1][0]) / s, 0.25 * s, (R[1][2] + R[2][1]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + R[2][2] - R[0][0] - R[1][1])
        q = ((R[1][0] - R[0][1]) / s, (R[0][2] + R[2][0]) / s, (R[1][2] + R[2][1]) / s, 0.25 * s)
    return _qcanon(_qnorm(q))


def _bodyz_to_attitude(bz, yaw):
    """PX4's bodyzToAttitude in a z-up frame: body z along ``bz`` and the body x axis
    in the vertical plane of heading ``yaw``."""
    yc = (-math.sin(yaw), math.cos(yaw), 0.0)
    bx = (yc[1] * bz[2] - yc[2] * bz[1], yc[2] * bz[0] - yc[0] * bz[2], yc[0] * bz[1] - yc[1] * bz[0])
    n = math.sqrt(sum(v * v for v in bx))
    bx = tuple(v / n for v in bx)
    by = (bz[1] * bx[2] - bz[2] * bx[1], bz[2] * bx[0] - bz[0] * bx[2], bz[0] * bx[1] - bz[1] * bx[0])
    R = [[bx[i], by[i], bz[i]] for i in range(3)]
    return _q_from_dcm(R)


class CascadePID(_BaselineBase):
    """A cascade PID as PX4 flies a multicopter, on the project's airframe.

    Structure (PX4 ``PositionControl``, ``AttitudeControl``, ``RateControl``)::

        position P -> velocity setpoint (limited: vel_max_xy, vel_max_up/down, m/s)
        velocity PID -> acceleration setpoint a_sp (m/s^2): vel_p (1/s) e_v + integral
                        - vel_d (-) dv/dt, dv/dt from a first-order filter (vel_d_cutoff_hz)
        acceleration -> thrust vector: body z along (a_x, a_y, g), tilt limited to tilt_max
                        (rad); collective thrust m (a_z + g)/cos(tilt), its vertical part
                        clamped to [thrust_min, thrust_max] (N), the horizontal part to
                        sqrt(thrust_max^2 - T_z^2); vertical anti-windup stops the z integral
                        when the clamp holds it, horizontal anti-windup by tracking
                        (e_v - 2/vel_p (T_xy,sat - T_xy)/m)
        attitude P  -> body-rate setpoint: quaternion error with PX4's reduced attitude and
                        yaw weight (att_p, 1/s; the yaw gain divided by yaw_weight), limited
                        to rate_max (rad/s)
        rate PID    -> normalised torque: rate_p e + integral - rate_d dω/dt (dω/dt from a
                        first-order filter, rate_d_cutoff_hz); the integral freezes in a
                        saturated direction (|torque| > 1), is scaled by PX4's i-factor
                        1 - (e / 400 deg/s)^2 and clamped to rate_int_lim
        torque (N m) = torque_scale * normalised torque, converted from body axes to the
                        Euler-angle torques of Eq. (5)-(14) (tau_eta = W^T tau_body).

    ubar = (tau_phi, tau_theta, u1 cos(phi) cos(theta)/m - g, tau_psi), so the plant sees
    exactly the thrust u1 the cascade commands.

    Internal state (12): the velocity and rate integrals and the two derivative filters.
    ``step`` advances it by explicit Euler with the rate of the previous sample (as
    PX4's "first order method"), the filters exactly (first-order, e^(-h/T)).
    """

    internal_names = _CASCADE_INTERNAL
    _n_memory = 12
    #: The integrator a continuous-time simulation should use: the law switches (limits,
    #: anti-windup), where an explicit Runge-Kutta with step rejection copes and a stiff
    #: multistep one crawls.
    preferred_method = "RK45"

    def __init__(self, baseline: Baseline, params: QuadrotorParams | None = None) -> None:
        b = _baseline(baseline, type(self).__name__)
        if b.kind != "cascade":
            raise InputError(f"CascadePID: baseline {b.name!r} is of kind {b.kind!r}, not 'cascade'")
        g = {k: (tuple(float(x) for x in v) if isinstance(v, list) else float(v))
             for k, v in b.controller.items()}
        self.gains = g
        self._Tv = 1.0 / (2 * math.pi * g["vel_d_cutoff_hz"])
        self._Tr = 1.0 / (2 * math.pi * g["rate_d_cutoff_hz"])
        super().__init__(b, params)

    # the law: (ubar, x_dot) at (sigma, x)
    def _law(self, s: list[float], x: Sequence[float], sp: Sequence[float] | None):
        g, p = self.gains, self.params
        m, grav = p.mass, p.g
        xr, yr, zr, psir = (0.0, 0.0, 0.0, 0.0) if sp is None else sp
        px, py, vx, vy, phi, theta, pz, psi, phd, thd, vz, psd = s
        vi, ri, vf, rf = x[0:3], x[3:6], x[6:9], x[9:12]
        # position P -> velocity setpoint (limited)
        kp = g["pos_p"]
        vsp = [kp[0] * (xr - px), kp[1] * (yr - py), kp[2] * (zr - pz)]
        nxy = math.hypot(vsp[0], vsp[1])
        if nxy > g["vel_max_xy"]:
            vsp[0] *= g["vel_max_xy"] / nxy
            vsp[1] *= g["vel_max_xy"] / nxy
        vsp[2] = min(max(vsp[2], -g["vel_max_down"]), g["vel_max_up"])
        vel = (vx, vy, vz)
        ev = [vsp[i] - vel[i] for i in range(3)]
        vdot = [(vel[i] - vf[i]) / self._Tv for i in range(3)]
        acc = [g["vel_p"][i] * ev[i] + vi[i] - g["vel_d"][i] * vdot[i] for i in range(3)]
        # acceleration -> thrust vector (tilt limit, thrust clamp)
        bz = (acc[0], acc[1], grav)
        n = math.sqrt(bz[0] ** 2 + bz[1] ** 2 + bz[2] ** 2)
        bz = (bz[0] / n, bz[1] / n, bz[2] / n)
        tilt = math.acos(min(1.0, bz[2]))
        if tilt > g["tilt_max"]:
            hn = math.hypot(bz[0], bz[1])
            st, ct = math.sin(g["tilt_max"]), math.cos(g["tilt_max"])
            bz = (bz[0] / hn * st, bz[1] / hn * st, ct)
        T = m * (acc[2] + grav) / bz[2]
        thr = [bz[0] * T, bz[1] * T, bz[2] * T]
        tmin, tmax = g["thrust_min"], g["thrust_max"]
        if (thr[2] >= tmax and ev[2] >= 0) or (thr[2] <= tmin and ev[2] <= 0):
            ev_z_int = 0.0
        else:
            ev_z_int = ev[2]
        thr[2] = min(max(thr[2], tmin), tmax)
        txy_max = math.sqrt(max(tmax * tmax - thr[2] * thr[2], 0.0))
        txy = math.hypot(thr[0], thr[1])
        sat_xy = [thr[0], thr[1]]
        if txy > txy_max:
            sat_xy = [thr[0] / txy * txy_max, thr[1] / txy * txy_max]
        arw = 2.0 / g["vel_p"][0]
        ev_int = [ev[0] - arw * (sat_xy[0] - thr[0]) / m, ev[1] - arw * (sat_xy[1] - thr[1]) / m,
                  ev_z_int]
        thr = [sat_xy[0], sat_xy[1], thr[2]]
        u1 = math.sqrt(thr[0] ** 2 + thr[1] ** 2 + thr[2] ** 2)
        bz_d = (thr[0] / u1, thr[1] / u1, thr[2] / u1)
        # attitude P (PX4 AttitudeControl::update) -> body-rate setpoint
        q = _q_from_euler(phi, theta, psi)
        qd = _bodyz_to_attitude(bz_d, psir)
        ez, ezd = _q_dcm_z(q), _q_dcm_z(qd)
        qred = _q_between(ez, ezd)
        if abs(qred[1]) > 1 - 1e-5 or abs(qred[2]) > 1 - 1e-5:
            qred = qd
        else:
            qred = _qmul(qred, q)
        qmix = _qcanon(_qmul(_qinv(qred), qd))
        w0 = min(max(qmix[0], -1.0), 1.0)
        w3 = min(max(qmix[3], -1.0), 1.0)
        yw = g["yaw_weight"]
        qd = _qmul(qred, (math.cos(yw * math.acos(w0)), 0.0, 0.0, math.sin(yw * math.asin(w3))))
        qe = _qcanon(_qmul(_qinv(q), qd))
        ap = g["att_p"]
        gains = (ap[0], ap[1], ap[2] / yw if yw > 1e-4 else ap[2])
        rmax = g["rate_max"]
        rsp = [min(max(2.0 * qe[i + 1] * gains[i], -rmax[i]), rmax[i]) for i in range(3)]
        # body rates (ZYX): omega = W(phi, theta) eta_dot
        sph, cph, sth, cth = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
        om = (phd - sth * psd, cph * thd + sph * cth * psd, -sph * thd + cph * cth * psd)
        er = [rsp[i] - om[i] for i in range(3)]
        odot = [(om[i] - rf[i]) / self._Tr for i in range(3)]
        tn = [g["rate_p"][i] * er[i] + ri[i] - g["rate_d"][i] * odot[i] for i in range(3)]
        ri_dot = []
        for i in range(3):
            e = er[i]
            if tn[i] > 1.0:
                e = min(e, 0.0)
            elif tn[i] < -1.0:
                e = max(e, 0.0)
            f = e / math.radians(400.0)
            rate = max(0.0, 1.0 - f * f) * g["rate_i"][i] * e
            lim = g["rate_int_lim"][i]
            if (ri[i] >= lim and rate > 0) or (ri[i] <= -lim and rate < 0):
                rate = 0.0
            ri_dot.append(rate)
        ts = g["torque_scale"]
        tb = [ts[i] * tn[i] for i in range(3)]
        # Euler-angle torques of Eq. (5)-(14): tau_eta = W^T tau_body
        t_phi = tb[0]
        t_theta = cph * tb[1] - sph * tb[2]
        t_psi = -sth * tb[0] + sph * cth * tb[1] + cph * cth * tb[2]
        ub = (t_phi, t_theta, u1 * cph * cth / m - grav, t_psi)
        vi_dot = [g["vel_i"][i] * ev_int[i] for i in range(3)]
        vf_dot = [(vel[i] - vf[i]) / self._Tv for i in range(3)]
        rf_dot = [(om[i] - rf[i]) / self._Tr for i in range(3)]
        return ub, vi_dot + ri_dot + vf_dot + rf_dot, (vel, om)

    def _sigma_setpoint(self, sigma, setpoint, where):
        from fmu_qpid.protocol import measured_sigma
        s = measured_sigma(sigma, where)
        sp = None if setpoint is None else val.vector(setpoint, "setpoint", where, 4)
        return s, sp

    def continuous(self, t, sigma, x, setpoint=None, warm=None) -> ContinuousOutput:
        """The cascade's law at (sigma, x) (class docstring); pure.

        Parameters
        ----------
        t : float
            Time, s (unused).
        sigma : array_like, shape (12,)
            The state, sigma order, SI units.
        x : array_like, shape (12,)
            The integrals and filter states, in ``internal_names`` order.
        setpoint : array_like, shape (4,), optional
            (x_ref, y_ref, z_ref, psi_ref), m and rad.
        warm : optional
            Ignored (a baseline has no V).

        Returns
        -------
        ContinuousOutput
            ubar (4,) in (N m, N m, m/s^2, N m) and x_dot (12,); no signals.
        """
        s, sp = self._sigma_setpoint(sigma, setpoint, "CascadePID")
        ub, xdot, _ = self._law(s, list(x), sp)
        return ContinuousOutput(ub, tuple(xdot))

    def step(self, t: float, sigma: Sequence[float], setpoint: Sequence[float] | None = None
             ) -> Command:
        """One sample: the integrals move by explicit Euler with the previous sample's rate,
        the filters exactly over the elapsed time, then the law is evaluated."""
        w = "CascadePID.step"
        st = self._state
        t, h = check_time(t, st.t, w)
        s, sp = self._sigma_setpoint(sigma, setpoint, w)
        x = list(st.x)
        if st.t is not None and h > 0 and st.memory is not None:
            xd = st.memory
            x[:6] = [x[i] + h * xd[i] for i in range(6)]
            av, ar = math.exp(-h / self._Tv), math.exp(-h / self._Tr)
            # the filter inputs of the previous sample, recovered from its rates
            x[6:9] = [x[i] + (1 - av) * self._Tv * xd[i] for i in range(6, 9)]
            x[9:12] = [x[i] + (1 - ar) * self._Tr * xd[i] for i in range(9, 12)]
        ub, xdot, _ = self._law(s, x, sp)
        cmd = self._command(t, ub, s, w)
        if not all(map(math.isfinite, xdot)):
            raise InputError(f"{w}: t = {t!r}: the controller state rate is not finite")
        self._state = BaselineState(tuple(x), tuple(xdot), t)
        return cmd


__all__ = ["SCHEMA", "BASELINE_NAMES", "Baseline", "BaselineState", "LinearController",
           "CascadePID", "load_baseline", "load_controller", "builtin_names",
           "implicit_design", "SETPOINT_INDEX", "STATE_NAMES"]
