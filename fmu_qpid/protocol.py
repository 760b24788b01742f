"""The controller protocol: what every controller of the project implements.

:class:`fmu_qpid.controller.ImplicitPID` and the baselines of :mod:`fmu_qpid.baselines`
offer one face (``step``, ``reset``, ``state``, ``continuous``, ``physical``, ``kind``,
``certified``, ``signal_names``, ``safe_dt``, ...), so that the simulators, the FMU
adapter and the comparison need not know which one they drive. numpy only.

The protocol, name by name: docs/architecture.md ("The controller protocol").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from fmu_qpid.artifacts import validate as val
from fmu_qpid.params import INPUT_NAMES, STATE_NAMES, QuadrotorParams
from fmu_qpid.artifacts.validate import InputError

#: sigma indices of the setpoint channels x, y, z, psi (also ImplicitPID's).
SETPOINT_INDEX = (0, 1, 6, 7)
SETPOINT_NAMES = ("x_ref", "y_ref", "z_ref", "psi_ref")
#: The internal state of ImplicitPID: the integral state zeta_I, units of ubar.
IMPLICIT_INTERNAL_NAMES = tuple(f"zeta_I_{n}" for n in INPUT_NAMES)
#: The extra signals an implicit design reports (Eq. 27 and the V inside D_r).
IMPLICIT_SIGNAL_NAMES = ("V", "V_used")


class ContinuousOutput(NamedTuple):
    """A controller's law evaluated at (t, sigma, x); nothing is changed.

    ``ubar`` (4,) the virtual input of Eq. (21) (N m, N m, m/s^2, N m);
    ``x_dot`` (n,) the rate of the internal state; ``signals`` the values
    of the controller's ``signal_names`` (empty for a baseline).
    """

    ubar: tuple[float, float, float, float]
    x_dot: tuple[float, ...]
    signals: tuple[float, ...] = ()


@runtime_checkable
class Controller(Protocol):
    """The face every controller shows (module docstring)."""

    kind: str
    params: QuadrotorParams
    certified: bool | None
    internal_names: tuple[str, ...]
    signal_names: tuple[str, ...]

    @property
    def name(self) -> str:
        """The controller's name (its design's or its baseline's)."""

    @property
    def safe_dt(self) -> float:
        """The longest zero-order-hold period the controller's analysis accepts, s."""

    def reset(self) -> None:
        """Forget the internal state, the time of the last step and any warm start."""

    def step(self, t: float, sigma: Sequence[float], setpoint: Sequence[float] | None = None
             ) -> Any:
        """One sample: advance the internal state over the time since the previous step,
        evaluate the law at sigma and return the command to hold until the next sample.

        Parameters
        ----------
        t : float
            Time of the sample, s; not before the previous step's.
        sigma : sequence of 12 floats
            The measured state, sigma order, SI units (m, m/s, rad, rad/s).
        setpoint : sequence of 4 floats, optional
            (x_ref, y_ref, z_ref, psi_ref), m and rad.

        Returns
        -------
        Command
            :class:`fmu_qpid.controller.Command`: u1 (N), tau (N m), the rotor speeds
            (RPM), ubar, and for an implicit design V, V_used and
            ``outside_certificate`` (None for a baseline).

        Raises
        ------
        ValueError
            For a non-finite measurement, a time before the previous step's or a
            command that is not finite; the state is then unchanged.
        """

    def internal_initial(self) -> np.ndarray:
        """The internal state x at t = 0, shape (n,), n = len(internal_names)."""

    def internal_vector(self) -> np.ndarray:
        """The internal state x after the last step, shape (n,)."""

    def continuous(self, t: float, sigma: Sequence[float], x: Sequence[float],
                   setpoint: Sequence[float] | None = None, warm: list | None = None
                   ) -> ContinuousOutput:
        """The law at (t, sigma, x) for a continuous-time simulation; pure (``state`` is
        neither used nor changed).

        Parameters
        ----------
        t : float
            Time, s.
        sigma : sequence of 12 floats
            The state, sigma order, SI units.
        x : sequence of n floats
            The internal state (``internal_names``).
        setpoint : sequence of 4 floats, optional
            (x_ref, y_ref, z_ref, psi_ref), m and rad.
        warm : list of one float, optional
            The warm start of an implicit V solve, updated in place (a baseline ignores
            it).

        Returns
        -------
        ContinuousOutput
            ubar (4,) in (N m, N m, m/s^2, N m), x_dot (n,) and the values of
            ``signal_names``.
        """

    def physical(self, ubar: Sequence[float], phi: float, theta: float) -> tuple:
        """The physical input for the virtual input ubar at the attitude (phi, theta).

        Parameters
        ----------
        ubar : sequence of 4 floats
            (tau_phi, tau_theta, a_z, tau_psi) in (N m, N m, m/s^2, N m).
        phi, theta : float
            Roll and pitch, rad.

        Returns
        -------
        tuple
            (u1 in N, (tau_phi, tau_theta, tau_psi) in N m, the four rotor speeds in
            RPM, whether a rotor speed was clipped).

        Raises
        ------
        fmu_qpid.dynamics.TurnedOverError
            If cos(phi) cos(theta) <= 0.
        """


#: What :func:`is_controller` looks for.
PROTOCOL_MEMBERS = ("kind", "params", "certified", "internal_names", "signal_names", "name",
                    "safe_dt", "reset", "step", "state", "internal_initial", "internal_vector",
                    "continuous", "physical")


def is_controller(obj: Any) -> bool:
    """Whether ``obj`` implements the protocol: every member of :data:`PROTOCOL_MEMBERS`
    exists, found without evaluating properties (``safe_dt`` of a design without a
    sample-time table raises; that is not the question here)."""
    import inspect

    missing = object()
    return not isinstance(obj, type) and all(
        inspect.getattr_static(obj, m, missing) is not missing for m in PROTOCOL_MEMBERS)


def measured_sigma(sigma: Any, where: str) -> list[float]:
    """sigma as a list of 12 finite floats; InputError naming the non-finite entries."""
    if type(sigma) is np.ndarray and sigma.dtype == np.float64 and sigma.shape == (12,):
        s = sigma.tolist()
    else:
        s = list(val.vector(sigma, "sigma", where, 12, names=STATE_NAMES))
    if not all(map(math.isfinite, s)):
        raise InputError(f"{where}: sigma contains non-finite entries: "
                         + ", ".join(f"{n} = {v!r}" for n, v in zip(STATE_NAMES, s)
                                     if not math.isfinite(v)))
    return s


def tracking_zeta(sigma: Any, setpoint: Any, where: str) -> np.ndarray:
    """zeta = T(psi) (sigma - sigma_ref), shape (12,), with R(psi) from the measured psi
    (the coordinates of Eq. 23, :func:`fmu_qpid.coordinates.sigma_to_zeta`)."""
    s = measured_sigma(sigma, where)
    psi = s[7]
    if setpoint is not None:
        sp = val.vector(setpoint, "setpoint", where, 4, names=SETPOINT_NAMES)
        for i, v in zip(SETPOINT_INDEX, sp):
            s[i] -= v
    return _rotate(np.array(s), psi)


def _rotate(s: np.ndarray, psi: float) -> np.ndarray:
    """T(psi) s with the given psi (s[7] is the yaw error, not the angle of the rotation)."""
    out = s.copy()
    sn, cs = math.sin(psi), math.cos(psi)
    for i in (0, 2):
        a, b = s[i], s[i + 1]
        out[i], out[i + 1] = sn * a - cs * b, cs * a + sn * b
    return out


def check_time(t: Any, previous: float | None, where: str) -> tuple[float, float]:
    """(t, elapsed time since ``previous``) for a step at t; InputError for a non-finite t
    or one before the previous step."""
    if type(t) is not float:
        t = val.real(t, "t", where)
    elif not math.isfinite(t):
        raise InputError(f"{where}: t = {t!r}: expected a finite time")
    if previous is None:
        return t, 0.0
    h = t - previous
    if h < 0:
        raise InputError(f"{where}: t = {t!r} is before the previous step's t = {previous!r}; "
                         "restore a saved state to roll back")
    return t, h
