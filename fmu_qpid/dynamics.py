"""Quadrotor dynamics (Section 3) and rotor mixing.

:func:`rhs_paper` is Eq. (17) as the paper simulates it, :func:`rhs_rigid_body` the
full Euler-Lagrange rotational model of Eq. (5)-(14); both map the state sigma
(shape (12,), :data:`fmu_qpid.params.STATE_NAMES`, SI units) and the physical input
u = (u1 [N], tau_phi, tau_theta, tau_psi [N m]) to dsigma/dt, with the disturbance d
entering as B (ubar + d). :func:`mixing_matrix` and :func:`rotor_speeds` map thrust
and torques to and from the four rotors (quad X, FLU body frame, PX4 numbering).

Derivation, frame convention and rotor layout: docs/theory/model.md.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from fmu_qpid.errors import QpidError
from fmu_qpid.params import QuadrotorParams

__all__ = [
    "MODELS",
    "MODEL_WORDS",
    "rhs",
    "rhs_paper",
    "rhs_rigid_body",
    "rhs_components",
    "euler_inertia",
    "coriolis_vector",
    "rotational_energy",
    "mixing_matrix",
    "rotor_speeds",
    "inputs_from_rotor_speeds",
    "thrust_from_ubar",
    "TurnedOverError",
]

#: Names accepted by :func:`rhs`.
MODELS: tuple[str, ...] = ("paper", "rigid_body")
#: Each model in words, as claims and summaries name it.
MODEL_WORDS: dict[str, str] = {"paper": "Eq. (17)", "rigid_body": "the rigid body"}


# ---------------------------------------------------------------------------
# input validation (cheap shape checks only)
# ---------------------------------------------------------------------------

def _vec(name: str, value, n: int, batch: bool) -> np.ndarray:
    """``value`` as a float array of shape (n,) -- or (N, n) if ``batch``."""
    a = np.asarray(value, dtype=float)
    ok = a.ndim >= 1 and a.shape[-1] == n and (a.ndim == 1 or (batch and a.ndim == 2))
    if not ok:
        expected = f"({n},) or (N, {n})" if batch else f"({n},)"
        raise ValueError(f"{name} has shape {a.shape}; expected {expected}")
    return a


def _disturbance(disturbance, batch: bool) -> np.ndarray | None:
    if disturbance is None:
        return None
    return _vec("disturbance", disturbance, 4, batch)


# ---------------------------------------------------------------------------
# Right-hand sides, Eq. (17) and Eq. (5)-(14)
# ---------------------------------------------------------------------------
#
# One core, _derivative, works on either Python floats (single state: math.sin,
# about 10x faster than numpy on scalars -- this is the integrators' hot path)
# or on broadcasting numpy arrays (batched states: np.sin).

def _derivative(s, u, d, params: QuadrotorParams, rigid: bool, sin, cos) -> list:
    """dsigma/dt components (sigma order) from the 12 state and 4 input components."""
    x, y, vx, vy, phi, theta, z, psi, phid, thd, vz, psid = s
    u1, tp, tt, ts = u
    sph, cph = sin(phi), cos(phi)
    sth, cth = sin(theta), cos(theta)
    sps, cps = sin(psi), cos(psi)
    a = u1 / params.mass
    xdd = a * (cph * sth * cps + sph * sps)                  # Eq. (17)
    ydd = a * (cph * sth * sps - sph * cps)
    zdd = a * cph * cth - params.g
    if d is not None:
        tp, tt, ts = tp + d[0], tt + d[1], ts + d[3]
        zdd = zdd + d[2]
    Ixx, Iyy, Izz = params.Ixx, params.Iyy, params.Izz
    if not rigid:
        phidd, thdd, psidd = tp / Ixx, tt / Iyy, ts / Izz
    else:
        # C(eta, eta_dot) eta_dot = Jdot eta_dot - 1/2 grad(eta_dot^T J eta_dot),
        # Eq. (13), from the closed-form partials of J (see _inertia_and_partials).
        dI = Iyy - Izz
        s2ph, c2ph = 2.0 * sph * cph, cph * cph - sph * sph
        Jph22 = -dI * s2ph
        Jph23 = dI * c2ph * cth
        Jph33 = dI * s2ph * cth * cth
        Jth13 = -Ixx * cth
        Jth23 = -dI * sph * cph * sth
        Jth33 = 2.0 * sth * cth * (Ixx - Iyy * sph * sph - Izz * cph * cph)
        Jd13 = Jth13 * thd
        Jd22 = Jph22 * phid
        Jd23 = Jph23 * phid + Jth23 * thd
        Jd33 = Jph33 * phid + Jth33 * thd
        grad_ph = Jph22 * thd * thd + 2.0 * Jph23 * thd * psid + Jph33 * psid * psid
        grad_th = 2.0 * Jth13 * phid * psid + 2.0 * Jth23 * thd * psid + Jth33 * psid * psid
        b1 = tp - Jd13 * psid + 0.5 * grad_ph
        b2 = tt - (Jd22 * thd + Jd23 * psid) + 0.5 * grad_th
        b3 = ts - (Jd13 * phid + Jd23 * thd + Jd33 * psid)
        # J^-1 b = W^-1 I^-1 W^-T b with the closed-form
        # W^-1 = [[1, s_ph t_th, c_ph t_th], [0, c_ph, -s_ph], [0, s_ph/c_th, c_ph/c_th]].
        tth, sec = sth / cth, 1.0 / cth
        w1 = b1 / Ixx
        w2 = (sph * tth * b1 + cph * b2 + sph * sec * b3) / Iyy
        w3 = (cph * tth * b1 - sph * b2 + cph * sec * b3) / Izz
        phidd = w1 + sph * tth * w2 + cph * tth * w3
        thdd = cph * w2 - sph * w3
        psidd = (sph * w2 + cph * w3) * sec
    return [vx, vy, xdd, ydd, phid, thd, vz, psid, phidd, thdd, zdd, psidd]


def _evaluate(sigma, u, params: QuadrotorParams, disturbance, rigid: bool) -> np.ndarray:
    sigma = _vec("sigma", sigma, 12, batch=True)
    u = _vec("u", u, 4, batch=True)
    d = _disturbance(disturbance, batch=True)
    if sigma.ndim == 1 and u.ndim == 1 and (d is None or d.ndim == 1):
        parts = _derivative(sigma.tolist(), u.tolist(), None if d is None else d.tolist(),
                            params, rigid, math.sin, math.cos)
        return np.array(parts)
    shape = np.broadcast_shapes(sigma.shape[:-1], u.shape[:-1], () if d is None else d.shape[:-1])
    parts = _derivative([sigma[..., i] for i in range(12)], [u[..., i] for i in range(4)],
                        None if d is None else [d[..., i] for i in range(4)],
                        params, rigid, np.sin, np.cos)
    out = np.empty(shape + (12,))
    for i, p in enumerate(parts):
        out[..., i] = p
    return out


def rhs_paper(t, sigma, u, params: QuadrotorParams, disturbance=None) -> np.ndarray:
    """dsigma/dt of Eq. (17), the model the paper simulates (no Coriolis term).

    ::

        xdd = (u1/m)(cos phi sin theta cos psi + sin phi sin psi)
        ydd = (u1/m)(cos phi sin theta sin psi - sin phi cos psi)
        zdd = (u1/m) cos phi cos theta - g + d2
        phi_dd   = (tau_phi + d0) / Ixx
        theta_dd = (tau_theta + d1) / Iyy
        psi_dd   = (tau_psi + d3) / Izz

    Parameters
    ----------
    t : float
        Time in s (unused; the model is autonomous).
    sigma : array_like, shape (12,) or (N, 12)
        State in sigma order, SI units, radians.
    u : array_like, shape (4,) or (N, 4)
        Physical input (u1 [N], tau_phi, tau_theta, tau_psi [N m]).
    params : QuadrotorParams
        Table 1 parameters.
    disturbance : array_like, shape (4,) or (N, 4), optional
        Constant d in units of ubar (N m, N m, m/s^2, N m), entering as
        B (ubar + d) (Eq. 24 with the inertia-scaled B of NOTES.md).

    Returns
    -------
    numpy.ndarray, shape (12,) or (N, 12)
        dsigma/dt in sigma order. A batch axis in any of ``sigma``, ``u``,
        ``disturbance`` broadcasts against the others.

    Raises
    ------
    ValueError
        If an argument has the wrong shape (the message names it).
    """
    return _evaluate(sigma, u, params, disturbance, rigid=False)


def rhs_rigid_body(t, sigma, u, params: QuadrotorParams, disturbance=None) -> np.ndarray:
    """dsigma/dt of the full Euler-Lagrange model, Eq. (5)-(14) and (15).

    Rotational part (Eq. 14, 16)::

        eta_dd = J(eta)^-1 (tau + tau_d - C(eta, eta_dot) eta_dot)

    with ``J = W^T I W`` (Eq. 5-6) and ``C eta_dot = Jdot eta_dot - 1/2
    d/deta (eta_dot^T J eta_dot)`` (Eq. 12-13), all in closed form (J^-1 as
    W^-1 I^-1 W^-T), and ``tau_d = (d0, d1, d3)``. The translational part is
    Eq. (17) (same sign convention, see the module docstring), with
    ``zdd += d2``. At phi = theta = 0 and zero rates it coincides with
    :func:`rhs_paper`.

    Parameters
    ----------
    t : float
        Time in s (unused).
    sigma : array_like, shape (12,) or (N, 12)
        State in sigma order, SI units, radians. J is singular at
        cos(theta) = 0 (the ZYX Euler-angle singularity); results there are
        inf/NaN.
    u : array_like, shape (4,) or (N, 4)
        Physical input (u1 [N], tau_phi, tau_theta, tau_psi [N m]).
    params : QuadrotorParams
    disturbance : array_like, shape (4,) or (N, 4), optional
        Constant d in units of ubar (N m, N m, m/s^2, N m).

    Returns
    -------
    numpy.ndarray, shape (12,) or (N, 12)

    Raises
    ------
    ValueError
        If an argument has the wrong shape (the message names it).
    """
    return _evaluate(sigma, u, params, disturbance, rigid=True)


def rhs(t, sigma, u, params: QuadrotorParams, model: str = "paper", disturbance=None) -> np.ndarray:
    """Dispatch to :func:`rhs_paper` (``model="paper"``, Eq. 17) or
    :func:`rhs_rigid_body` (``model="rigid_body"``, Eq. 5-14).

    Raises
    ------
    ValueError
        If ``model`` is not one of :data:`MODELS`.
    """
    if model == "paper":
        return rhs_paper(t, sigma, u, params, disturbance)
    if model == "rigid_body":
        return rhs_rigid_body(t, sigma, u, params, disturbance)
    raise ValueError(f"model = {model!r} is unknown; expected one of {list(MODELS)}")


def rhs_components(sigma, u, params: QuadrotorParams, model: str = "paper",
                   disturbance=None) -> list:
    """dsigma/dt component by component: the structure-of-arrays form of :func:`rhs`.

    For batched simulation with states stored as rows (12, N): no stacking,
    no copies of the inputs; the same expressions as :func:`rhs_paper` and
    :func:`rhs_rigid_body`.

    Parameters
    ----------
    sigma : sequence of 12 floats or broadcasting arrays
        The state components in sigma order (SI units, rad).
    u : sequence of 4 floats or arrays
        (u1 [N], tau_phi, tau_theta, tau_psi [N m]).
    params : QuadrotorParams
    model : "paper" or "rigid_body"
    disturbance : sequence of 4 floats or arrays, optional
        Constant d in units of ubar (N m, N m, m/s^2, N m).

    Returns
    -------
    list of 12 arrays (or floats)
        dsigma/dt in sigma order; entries 0, 1, 4, 5, 6, 7 are the velocity
        components of ``sigma`` themselves (the same objects).
    """
    if model not in MODELS:
        raise ValueError(f"model = {model!r} is unknown; expected one of {list(MODELS)}")
    if len(sigma) != 12 or len(u) != 4 or (disturbance is not None and len(disturbance) != 4):
        raise ValueError(f"sigma, u, disturbance have {len(sigma)}, {len(u)}, "
                         f"{None if disturbance is None else len(disturbance)} components; "
                         "expected 12, 4, 4")
    return _derivative(sigma, u, disturbance, params, model == "rigid_body", np.sin, np.cos)


# ---------------------------------------------------------------------------
# J(eta) and the Coriolis vector as matrices (helpers for analysis and tests)
# ---------------------------------------------------------------------------

def _inertia_and_partials(phi, theta, params: QuadrotorParams):
    """J(eta) = W^T I W (Eq. 6) and its closed-form partials dJ/dphi, dJ/dtheta.

    Shapes (..., 3, 3). J does not depend on psi. With W's columns
    w1 = (1, 0, 0), w2 = (0, c_ph, -s_ph), w3 = (-s_th, s_ph c_th, c_ph c_th)::

        J11 = Ixx, J12 = 0, J13 = -Ixx s_th
        J22 = Iyy c_ph^2 + Izz s_ph^2
        J23 = (Iyy - Izz) s_ph c_ph c_th
        J33 = Ixx s_th^2 + (Iyy s_ph^2 + Izz c_ph^2) c_th^2
    """
    Ixx, Iyy, Izz = params.Ixx, params.Iyy, params.Izz
    phi = np.asarray(phi, dtype=float)
    theta = np.asarray(theta, dtype=float)
    shape = np.broadcast_shapes(phi.shape, theta.shape)
    sph, cph = np.sin(phi), np.cos(phi)
    sth, cth = np.sin(theta), np.cos(theta)
    s2ph, c2ph = 2.0 * sph * cph, cph * cph - sph * sph
    dI = Iyy - Izz

    J = np.zeros(shape + (3, 3))
    J[..., 0, 0] = Ixx
    J[..., 0, 2] = J[..., 2, 0] = -Ixx * sth
    J[..., 1, 1] = Iyy * cph * cph + Izz * sph * sph
    J[..., 1, 2] = J[..., 2, 1] = dI * sph * cph * cth
    J[..., 2, 2] = Ixx * sth * sth + (Iyy * sph * sph + Izz * cph * cph) * cth * cth

    Jph = np.zeros(shape + (3, 3))
    Jph[..., 1, 1] = -dI * s2ph
    Jph[..., 1, 2] = Jph[..., 2, 1] = dI * c2ph * cth
    Jph[..., 2, 2] = dI * s2ph * cth * cth

    Jth = np.zeros(shape + (3, 3))
    Jth[..., 0, 2] = Jth[..., 2, 0] = -Ixx * cth
    Jth[..., 1, 2] = Jth[..., 2, 1] = -dI * sph * cph * sth
    Jth[..., 2, 2] = 2.0 * sth * cth * (Ixx - Iyy * sph * sph - Izz * cph * cph)
    return J, Jph, Jth


def euler_inertia(phi, theta, params: QuadrotorParams) -> np.ndarray:
    """J(phi, theta) = W^T I W of Eq. (6), kg m^2; shape (3, 3) (or (..., 3, 3)).

    Singular at cos(theta) = 0 (the ZYX Euler-angle singularity).
    """
    return _inertia_and_partials(phi, theta, params)[0]


def coriolis_vector(eta, eta_dot, params: QuadrotorParams) -> np.ndarray:
    """Coriolis-centripetal vector C(eta, eta_dot) eta_dot of Eq. (13), N m.

    Matrix form of what :func:`rhs_rigid_body` computes inline.

    Parameters
    ----------
    eta : array_like, shape (3,)
        Euler angles (phi, theta, psi), rad.
    eta_dot : array_like, shape (3,)
        Euler-angle rates, rad/s.

    Returns
    -------
    numpy.ndarray, shape (3,)
        ``Jdot eta_dot - 1/2 d/deta (eta_dot^T J eta_dot)``, analytic.
    """
    eta = _vec("eta", eta, 3, batch=False)
    eta_dot = _vec("eta_dot", eta_dot, 3, batch=False)
    _, Jph, Jth = _inertia_and_partials(eta[0], eta[1], params)
    Jdot = Jph * eta_dot[0] + Jth * eta_dot[1]
    grad = np.array([eta_dot @ Jph @ eta_dot, eta_dot @ Jth @ eta_dot, 0.0])   # J indep. of psi
    return Jdot @ eta_dot - 0.5 * grad


def rotational_energy(sigma, params: QuadrotorParams):
    """T_rot = 1/2 eta_dot^T J(eta) eta_dot of Eq. (8), J.

    sigma shape (12,) -> float; (N, 12) -> shape (N,).
    """
    sigma = _vec("sigma", sigma, 12, batch=True)
    J = euler_inertia(sigma[..., 4], sigma[..., 5], params)
    ed = sigma[..., [8, 9, 11]]
    e = 0.5 * np.einsum("...i,...ij,...j->...", ed, J, ed)
    return float(e) if e.ndim == 0 else e


# ---------------------------------------------------------------------------
# Rotor mixing
# ---------------------------------------------------------------------------

def mixing_matrix(params: QuadrotorParams) -> np.ndarray:
    """M, shape (4, 4): ``(u1, tau_phi, tau_theta, tau_psi) = M @ omega^2``.

    omega^2 in RPM^2, outputs in N and N m; layout in the module docstring::

        M = [[      k,        k,        k,       k],
             [-k L_r,     k L_r,    k L_r,  -k L_r],
             [-k L_p,     k L_p,   -k L_p,   k L_p],
             [     -c,       -c,        c,       c]]
    """
    k, c = params.k_thrust, params.c_drag
    Lr, Lp = params.L_roll, params.L_pitch
    return np.array([
        [k, k, k, k],
        [-k * Lr, k * Lr, k * Lr, -k * Lr],
        [-k * Lp, k * Lp, -k * Lp, k * Lp],
        [-c, -c, c, c],
    ])


@lru_cache(maxsize=16)
def _mixing_inverse(params: QuadrotorParams):
    """Cached (M^-1 as nested tuples, rpm_min^2, rpm_max^2), keyed on the frozen params."""
    Minv = np.linalg.inv(mixing_matrix(params))
    return tuple(tuple(row) for row in Minv.tolist()), params.rpm_min ** 2, params.rpm_max ** 2


#: one-slot identity cache in front of the lru_cache: hashing the dataclass
#: costs about 1 us, comparable to the whole of rotor_speeds. Holds one
#: (params, cached) tuple, replaced as a whole (safe under threads).
_last_mixing: list = [(None, None)]


def rotor_speeds(u, params: QuadrotorParams) -> tuple[np.ndarray, bool]:
    """Rotor speeds realising the physical input ``u``, with saturation.

    Computes ``omega^2 = M^-1 u`` (:func:`mixing_matrix`), clips it into
    ``[rpm_min^2, rpm_max^2]`` (a negative omega^2 is clipped, never
    square-rooted) and returns the square root. M^-1 is computed once per
    params and cached; one call costs a few microseconds (it runs every
    controller step, so it does only a shape check).

    Parameters
    ----------
    u : array_like, shape (4,)
        (u1 [N], tau_phi, tau_theta, tau_psi [N m]).
    params : QuadrotorParams

    Returns
    -------
    rpm : numpy.ndarray, shape (4,)
        Rotor speeds in RPM, rotors 1..4 (module docstring), within
        [rpm_min, rpm_max]. A NaN in ``u`` propagates to NaN speeds (not
        flagged as saturated); +-inf saturates.
    saturated : bool
        True iff at least one omega^2 was clipped. With rpm_min = 0, an
        omega^2 that is negative only by rounding (a rotor commanded to
        exactly 0 RPM) also counts.
    """
    u = np.asarray(u, dtype=float)
    if u.shape != (4,):
        raise ValueError(f"u has shape {u.shape}; expected (4,)")
    out, saturated = rotor_speeds_list(*u.tolist(), params)
    return np.array(out), saturated


def rotor_speeds_list(a: float, b: float, c: float, d: float, params: QuadrotorParams
                      ) -> tuple[list[float], bool]:
    """:func:`rotor_speeds` on Python floats (u1, tau_phi, tau_theta, tau_psi):
    the controller's hot path, without array conversions."""
    last_params, cached = _last_mixing[0]
    if last_params is not params:
        cached = _mixing_inverse(params)
        _last_mixing[0] = (params, cached)
    Minv, lo, hi = cached
    saturated = False
    out = []
    for r0, r1, r2, r3 in Minv:
        w2 = r0 * a + r1 * b + r2 * c + r3 * d
        if w2 < lo:
            w2, saturated = lo, True
        elif w2 > hi:
            w2, saturated = hi, True
        out.append(math.sqrt(w2))
    return out, saturated


def inputs_from_rotor_speeds(rpm, params: QuadrotorParams) -> np.ndarray:
    """Physical input from rotor speeds: ``u = M @ rpm^2``.

    Parameters
    ----------
    rpm : array_like, shape (4,) or (N, 4)
        Rotor speeds in RPM, rotors 1..4.

    Returns
    -------
    numpy.ndarray, shape (4,) or (N, 4)
        (u1 [N], tau_phi, tau_theta, tau_psi [N m]).
    """
    rpm = _vec("rpm", rpm, 4, batch=True)
    return (rpm * rpm) @ mixing_matrix(params).T


_REAL = (int, float)


class TurnedOverError(QpidError, ValueError):
    """cos(phi) cos(theta) <= 0: the quadrotor is turned over, and no thrust produces the
    commanded vertical acceleration (a state the loop reached, not bad input)."""


def thrust_from_ubar(ubar3, phi, theta, params: QuadrotorParams):
    """Total thrust u1 = m (ubar3 + g) / (cos phi cos theta), N (NOTES.md, Eq. 21).

    Parameters
    ----------
    ubar3 : float or array_like
        Vertical-acceleration virtual input a_z, m/s^2.
    phi, theta : float or array_like
        Roll and pitch, rad; need cos(phi) cos(theta) > 0.

    Returns
    -------
    float or numpy.ndarray (broadcast shape)

    Raises
    ------
    TurnedOverError
        If cos(phi) cos(theta) <= 0 (thrust cannot produce a_z there).
    """
    if isinstance(ubar3, _REAL) and isinstance(phi, _REAL) and isinstance(theta, _REAL):
        # scalars (numpy float64 included): the per-step path, kept to math
        c = math.cos(phi) * math.cos(theta)
        if not c > 0:
            raise TurnedOverError(f"cos(phi)*cos(theta) = {c:.3g} with phi = {float(phi):.6g}, "
                                  f"theta = {float(theta):.6g} rad; expected > 0 (|phi|, "
                                  "|theta| < pi/2: turned over)")
        return params.mass * (float(ubar3) + params.g) / c
    c = np.cos(phi) * np.cos(theta)
    if not (c > 0).all():
        raise TurnedOverError("cos(phi)*cos(theta) <= 0 somewhere; expected > 0 "
                              "(|phi|, |theta| < pi/2)")
    return params.mass * (np.asarray(ubar3, dtype=float) + params.g) / c
