"""Implicit PD / PID / saturated PID control of the quadrotor (Eq. 30, 31, 53).

    ubar      = K D_r(1/V) zeta + zeta_I
    d zeta_I  = K_I D_r(1/V) zeta = -q^-1 B^T P y / (y^T (PH + HP) y),  y = D_r(1/V) zeta

with V the implicit Lyapunov function of Eq. (27) (:mod:`fmu_qpid.homogeneous`).
K_I = 0 gives the implicit PD of the ECC 2019 paper. The saturated law of
Eq. (53) replaces V by sat(V) = min(max(V, V_a), V_b) inside D_r and, so that
the cancellation of Eq. (37) still holds, in K_I's denominator too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np

from .design import Design, load_design
from .dynamics import rotor_speeds_list
from .homogeneous import ImplicitLyapunov
from .params import QuadrotorParams

#: sigma indices of the setpoint channels x, y, z, psi.
SETPOINT_INDEX = (0, 1, 6, 7)


class LawOutput(NamedTuple):
    """The control law evaluated at one state (no state is changed)."""

    ubar: tuple[float, float, float, float]        # (N m, N m, m/s^2, N m)
    zeta_I_dot: tuple[float, float, float, float]  # d zeta_I / dt, units of ubar per s
    V: float                                       # implicit Lyapunov value, Eq. (27)
    V_used: float                                  # the V inside D_r (saturated or floored)


class Command(NamedTuple):
    """What one controller step outputs.

    ``u1`` total thrust (N), ``tau`` (tau_phi, tau_theta, tau_psi) (N m),
    ``rotor_rpm`` the four rotor speeds (RPM, layout in :mod:`fmu_qpid.dynamics`),
    ``ubar`` the virtual input of Eq. (21), ``V`` and ``V_used`` as in
    :class:`LawOutput`; ``outside_certificate`` is V > 1 (outside the certified
    set {V <= 1}); ``saturated`` is True when a rotor speed was clipped.
    """

    t: float
    ubar: tuple[float, float, float, float]
    u1: float
    tau: tuple[float, float, float]
    rotor_rpm: tuple[float, float, float, float]
    V: float
    V_used: float
    outside_certificate: bool
    saturated: bool


@dataclass
class ControllerState:
    """The controller's memory: integral state, its pending rate, time, and the
    last two V (the warm start of the next solve extrapolates them)."""

    zeta_I: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    zeta_I_dot: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    t: float | None = None
    V: float | None = None
    V_prev: float | None = None

    def warm_start(self) -> float | None:
        """2 V - V_prev (a linear extrapolation over one sample), kept within [V/2, 2V]."""
        V, Vp = self.V, self.V_prev
        if V is None or Vp is None:
            return V
        return min(max(2.0 * V - Vp, 0.5 * V), 2.0 * V)

    def to_dict(self) -> dict[str, Any]:
        return {"zeta_I": list(self.zeta_I), "zeta_I_dot": list(self.zeta_I_dot),
                "t": self.t, "V": self.V, "V_prev": self.V_prev}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ControllerState":
        def vec(key):
            v = tuple(float(x) for x in d.get(key, (0.0,) * 4))
            if len(v) != 4 or not all(map(math.isfinite, v)):
                raise ValueError(f"controller state {key!r} = {v!r}; expected 4 finite numbers")
            return v
        def opt(key):
            v = d.get(key)
            if v is None:
                return None
            v = float(v)
            if not math.isfinite(v):
                raise ValueError(f"controller state {key!r} = {v!r}; expected a finite number")
            return v
        return cls(vec("zeta_I"), vec("zeta_I_dot"), opt("t"), opt("V"), opt("V_prev"))


class ImplicitPID:
    """The implicit PID controller of Eq. (30), with the variants of the paper.

    Parameters
    ----------
    design : Design, built-in name or JSON path
        Gains K, P, q and the saturation (V_a, V_b) of Eq. (53).
    integral : bool, optional
        Override the design's integral switch (False: implicit PD).
    saturation : (V_a, V_b), None or "design"
        Override the design's saturation; None switches it off.
    V_floor : float, optional
        For the unsaturated law only: a documented lower bound on the V used
        inside D_r, so that a simulation can run past the settling instant
        (gains grow like V^-r as V -> 0). Default: no floor.
    params : QuadrotorParams, optional
        Airframe for the physical inputs and rotor speeds (default: the
        design spec's).
    ki_denominator : "saturated" or "implicit"
        Which V enters K_I's denominator y^T (PH + HP) y when the saturated
        V differs from the implicit one (a V floor always keeps the implicit V). "saturated" (NOTES.md)
        keeps Eq. (37)'s cancellation for V in [V_a, V_b], but below V_a the
        integral rate grows like 1/|zeta| as zeta -> 0; "implicit" (Theorem 2's
        K_I read literally, V solving Eq. 31) keeps it bounded.
    """

    def __init__(self, design: Design | str, *, integral: bool | None = None,
                 saturation: Sequence[float] | None | str = "design",
                 V_floor: float | None = None, params: QuadrotorParams | None = None,
                 ki_denominator: str = "saturated") -> None:
        self.design = load_design(design)
        d = self.design
        self.integral = d.integral if integral is None else bool(integral)
        sat = d.saturation if isinstance(saturation, str) and saturation == "design" else saturation
        if sat is not None:
            sat = tuple(float(v) for v in sat)
            if len(sat) != 2 or not 0 < sat[0] < sat[1]:
                raise ValueError(f"saturation = {sat!r}; expected (V_a, V_b) with 0 < V_a < V_b")
        self.saturation = sat
        if V_floor is not None and not (math.isfinite(V_floor) and V_floor > 0):
            raise ValueError(f"V_floor = {V_floor!r}; expected a finite number > 0 or None")
        self.V_floor = V_floor
        if ki_denominator not in ("saturated", "implicit"):
            raise ValueError(f"ki_denominator = {ki_denominator!r}; expected 'saturated' or 'implicit'")
        self.ki_denominator = ki_denominator
        self.params = params if params is not None else d.design_spec().params
        self.lyapunov = ImplicitLyapunov(d.P, d.weights)
        # One mat-vec gives K y and P y.
        self._KP = np.vstack([d.K, d.P])
        self._weights = d.weights.tolist()
        self._w_arr = d.weights.copy()
        self._iq = 1.0 / d.q
        self._bscale = d.input_scaling.tolist()
        self._state = ControllerState()

    # -- state ----------------------------------------------------------------
    def reset(self) -> None:
        """Forget the integral state, the time and the V warm start."""
        self._state = ControllerState()

    @property
    def state(self) -> ControllerState:
        return ControllerState(**self._state.__dict__)

    @state.setter
    def state(self, value: ControllerState | Mapping[str, Any]) -> None:
        if not isinstance(value, ControllerState):
            value = ControllerState.from_dict(value)
        self._state = ControllerState(**value.__dict__)

    # -- the law --------------------------------------------------------------
    def zeta(self, sigma: Sequence[float], setpoint: Sequence[float] | None = None) -> list[float]:
        """zeta = T(psi) (sigma - sigma_ref) as a list; R(psi) uses the measured psi."""
        s = list(map(float, sigma)) if not isinstance(sigma, np.ndarray) else sigma.tolist()
        if len(s) != 12:
            raise ValueError(f"sigma has {len(s)} entries; expected 12 "
                             "(x, y, vx, vy, phi, theta, z, psi, phi_dot, theta_dot, vz, psi_dot)")
        if not math.isfinite(sum(s)) and not all(map(math.isfinite, s)):
            raise ValueError(f"sigma contains non-finite entries: {s}")
        psi = s[7]
        if setpoint is not None:
            sp = [float(v) for v in setpoint]
            if len(sp) != 4 or not all(map(math.isfinite, sp)):
                raise ValueError(f"setpoint = {setpoint!r}; expected 4 finite numbers (x, y, z, psi)")
            for i, v in zip(SETPOINT_INDEX, sp):
                s[i] -= v
        sn, cs = math.sin(psi), math.cos(psi)
        x, y, vx, vy = s[0], s[1], s[2], s[3]
        s[0], s[1] = sn * x - cs * y, cs * x + sn * y      # R(psi)^T (x, y)
        s[2], s[3] = sn * vx - cs * vy, cs * vx + sn * vy
        return s

    def law(self, zeta: Sequence[float], zeta_I: Sequence[float],
            V0: float | None = None) -> LawOutput:
        """Evaluate Eq. (30)/(53) at zeta (list or array, shape (12,)); pure."""
        za = zeta if isinstance(zeta, np.ndarray) else np.array(zeta, dtype=float)
        V, slope = self.lyapunov.solve(za, V0)
        if self.saturation is not None:
            Vu = min(max(V, self.saturation[0]), self.saturation[1])
        elif self.V_floor is not None:
            Vu = max(V, self.V_floor)
        else:
            Vu = V
        zI = list(zeta_I)
        if V == 0.0:  # zeta = 0 exactly: no error, no integration (whatever the floor)
            return LawOutput((zI[0], zI[1], zI[2], zI[3]), (0.0, 0.0, 0.0, 0.0), 0.0, 0.0)
        lam = 1.0 / Vu
        y = za * lam ** self._w_arr
        out = self._KP.dot(y).tolist()
        ub = (out[0] + zI[0], out[1] + zI[1], out[2] + zI[2], out[3] + zI[3])
        if not self.integral:
            return LawOutput(ub, (0.0, 0.0, 0.0, 0.0), V, Vu)
        Py = out[4:]
        if Vu == V or self.saturation is None or self.ki_denominator == "implicit":
            # (the V floor of an unsaturated law is a numerical device: it
            # changes the gain only, K_I keeps Theorem 2's implicit V)
            den = slope  # y^T (PH+HP) y from the Newton iteration, y^T P y = 1
        else:
            den = 2.0 * math.fsum(p * r * yi for p, r, yi in zip(Py, self._weights, y.tolist()))
        g = -self._iq / den
        b = self._bscale
        zdot = (g * b[0] * Py[8], g * b[1] * Py[9], g * b[2] * Py[10], g * b[3] * Py[11])
        return LawOutput(ub, zdot, V, Vu)

    def physical(self, ubar: Sequence[float], phi: float, theta: float
                 ) -> tuple[float, tuple[float, float, float], tuple[float, ...], bool]:
        """u1 = m (ubar_3 + g)/(cos phi cos theta), tau = (ubar_1, ubar_2, ubar_4), rotor speeds."""
        p = self.params
        u1 = p.mass * (ubar[2] + p.g) / (math.cos(phi) * math.cos(theta))
        tau = (ubar[0], ubar[1], ubar[3])
        rpm, sat = rotor_speeds_list(u1, tau[0], tau[1], tau[2], p)
        return u1, tau, tuple(rpm), sat

    def step(self, t: float, sigma: Sequence[float], setpoint: Sequence[float] | None = None
             ) -> Command:
        """One sample: advance the integral to t, evaluate the law, return the command.

        The integral state moves by explicit Euler over the elapsed time with
        the rate of the previous sample. A non-finite measurement raises
        ValueError and leaves the state untouched.
        """
        if not math.isfinite(t):
            raise ValueError(f"t = {t!r}; expected a finite time")
        zeta = self.zeta(sigma, setpoint)
        st = self._state
        zI = st.zeta_I
        if st.t is not None:
            h = t - st.t
            if h < 0:
                raise ValueError(f"t = {t} is before the previous step's t = {st.t}; "
                                 "restore a saved state to roll back")
            zd = st.zeta_I_dot
            zI = (zI[0] + h * zd[0], zI[1] + h * zd[1], zI[2] + h * zd[2], zI[3] + h * zd[3])
        out = self.law(zeta, zI, st.warm_start())
        u1, tau, rpm, sat = self.physical(out.ubar, float(sigma[4]), float(sigma[5]))
        V_new = out.V if out.V > 0 else st.V
        self._state = ControllerState(zI, out.zeta_I_dot, float(t), V_new, st.V)
        return Command(float(t), out.ubar, u1, tau, rpm, out.V, out.V_used, out.V > 1.0, sat)
