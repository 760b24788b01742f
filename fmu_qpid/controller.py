"""Implicit PD / PID / saturated PID control of the quadrotor (Eq. 30, 31, 53).

    ubar      = K D_r(1/V) zeta + zeta_I
    d zeta_I  = K_I D_r(1/V) zeta = -P_I^-1 B^T P y / (y^T (PH + HP) y),  y = D_r(1/V) zeta

with V the implicit Lyapunov function of Eq. (27) (:mod:`fmu_qpid.homogeneous`).
K_I = 0 gives the implicit PD of the ECC 2019 paper. The saturated law of
Eq. (53) replaces V by sat(V) = min(max(V, V_a), V_b) inside D_r and, so that
the cancellation of Eq. (37) still holds, in K_I's denominator too.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from fmu_qpid.artifacts.certificate import CheckedDesign, check_certificate, require_certificate
from fmu_qpid.artifacts.design import Design
from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid.dynamics import TurnedOverError, rotor_speeds_list, thrust_from_ubar
from fmu_qpid.embedding import hover_matrix
from fmu_qpid.homogeneous import ImplicitLyapunov, _quadratic_forms
from fmu_qpid.kernel import DISCRETIZATION_CODES, IN, KERNEL_STATUS, OUT, CompiledKernel, KernelError, \
    parameter_vector
from fmu_qpid.artifacts import validate as val
from fmu_qpid.params import INPUT_NAMES, STATE_NAMES, QuadrotorParams
from fmu_qpid.protocol import IMPLICIT_INTERNAL_NAMES, IMPLICIT_SIGNAL_NAMES, ContinuousOutput
from fmu_qpid.artifacts.validate import InputError

#: sigma indices of the setpoint channels x, y, z, psi.
SETPOINT_INDEX = (0, 1, 6, 7)
#: How the law is evaluated at a sample (:class:`ImplicitPID`, ``discretization``).
DISCRETIZATIONS = tuple(DISCRETIZATION_CODES)

_tuple_new = tuple.__new__  # NamedTuple(...) without its Python-level __new__ (same object)
_FLOAT = np.dtype(float)


def _dilation_kernel(w_max: int, n_out: int, skip: int = 0):
    """A function (a, lam) -> (sum_{w=1..w_max} lam^w a[skip + (w_max - w) n_out + i], i < n_out).

    With the columns of a matrix M grouped by weight, M D_r(lam) zeta =
    sum_w lam^w (M_w zeta_w): the parts M_w zeta_w are linear in zeta (one
    mat-vec before V is known) and the dilation of Eq. (28) is a polynomial in
    lam, evaluated here by Horner, unrolled, on Python floats.
    """
    names = [f"a{k}" for k in range(w_max * n_out)]
    outs = []
    for i in range(n_out):
        expr = f"a{i}"
        for w in range(1, w_max):
            expr = f"({expr})*lam + a{w * n_out + i}"
        outs.append(f"({expr})*lam")
    src = (f"def dilate(a, lam):\n"
           f"    {', '.join(names)}, = a[{skip}:]\n"
           f"    return ({', '.join(outs)},)\n")
    ns: dict = {}
    exec(src, ns)  # noqa: S102 - the source is built above from three ints
    return ns["dilate"]


def _measurement(sigma: Sequence[float]) -> list[float]:
    """sigma as a list of 12 finite floats, or InputError naming the entries that are not."""
    if (type(sigma) is np.ndarray and sigma.dtype is _FLOAT and sigma.shape == (12,)):
        s = sigma.tolist()       # (the hot path: a float array, numbers by construction)
    else:
        s = list(val.vector(sigma, "sigma", "ImplicitPID.step", 12, names=STATE_NAMES))
    if not math.isfinite(sum(s)) and not all(map(math.isfinite, s)):
        raise InputError("ImplicitPID.step: sigma contains non-finite entries: "
                         + ", ".join(f"{n} = {v!r}" for n, v in zip(STATE_NAMES, s)
                                     if not math.isfinite(v)))
    return s


def _setpoint(setpoint: Sequence[float]) -> tuple[float, ...]:
    return val.vector(setpoint, "setpoint", "ImplicitPID.step", 4,
                      names=("x_ref", "y_ref", "z_ref", "psi_ref"))


def describe_V_range(lo: float, hi: float) -> str:
    """How a message names the range of the V inside D_r (:attr:`ImplicitPID.V_range`):
    "V inside D_r in [lo, hi]", or, when the semi-implicit floor h/c lies above the
    upper end, that no V of the analysed range is left."""
    if lo <= hi:
        return f"V inside D_r in [{lo:g}, {hi:g}]"
    return f"V inside D_r floored at h/c = {lo:g}, above the analysed V_hi = {hi:g}"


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
        """The state as a JSON-ready dict with the keys :data:`KEYS`: ``zeta_I`` and
        ``zeta_I_dot`` (lists of 4, units of ubar and of ubar per s), ``t`` (s) and the
        last two V, ``V`` and ``V_prev`` (None before the first steps)."""
        return {"zeta_I": list(self.zeta_I), "zeta_I_dot": list(self.zeta_I_dot),
                "t": self.t, "V": self.V, "V_prev": self.V_prev}

    #: The keys of :meth:`to_dict`, all required by :meth:`from_dict`.
    KEYS = ("zeta_I", "zeta_I_dot", "t", "V", "V_prev")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "controller state") -> ControllerState:
        """The state :meth:`to_dict` wrote; every key required, none unknown, no coercion
        (an unknown or missing key would otherwise silently reset the controller)."""
        d = val.table(d, "state", where)
        val.known_keys(d, cls.KEYS, where)
        missing = [k for k in cls.KEYS if k not in d]
        if missing:
            raise InputError(f"{where}: missing key(s) {missing}; expected all of {list(cls.KEYS)}")

        def opt(key, lo=None):
            return None if d[key] is None else val.real(d[key], key, where, lo=lo)
        return cls(val.vector(d["zeta_I"], "zeta_I", where, 4, names=INPUT_NAMES),
                   val.vector(d["zeta_I_dot"], "zeta_I_dot", where, 4, names=INPUT_NAMES),
                   opt("t"), opt("V", 0.0), opt("V_prev", 0.0))


class SemiImplicit:
    """The semi-implicit evaluation of the law (HCS Toolbox ``si_hpc``; Polyakov, Efimov,
    Brogliato, SIAM J. Control Optim. 2019).

    With the gain frozen at the sample, K_h = K D_r(1/V), the proportional part
    is the gain applied to the implicit-Euler prediction of the frozen hover loop:

        ubar_P = K_h (I - h (A_0 + B K_h))^-1 zeta = K (I - s F)^-1 y,
        s = h / V,  F = A_0 + B K,  y = D_r(1/V) zeta,

    since D_r(1/V) A_0 D_r(V) = A_0 / V and D_r(1/V) B = B / V (A_0 is the hover
    model, E = g I_2: inside Lemma 1's box, near but not at its centre). As V -> 0,
    (I - sF)^-1 y ~ -(V/h) F^-1 y: the command goes to zero smoothly instead of
    jumping (the explicit K y is homogeneous of degree 0, discontinuous at the
    origin, and chatters under a hold). F is fixed per design, so it is diagonalised once, F = W diag(l) W^-1,
    and each sample costs two small complex mat-vecs: (I - sF)^-1 = W diag(1/(1 - s l)) W^-1
    (a defective or ill-conditioned W falls back to a linear solve).

    The integral takes the same prediction: zeta_I' = -q^-1 B^T P x / den with
    x = (I - sF)^-1 y (see :class:`ImplicitPID`).

    Parameters
    ----------
    design : Design
    h : float
        The declared hold period, s.
    """

    def __init__(self, design: Design, h: float) -> None:
        c = design.semi_implicit_c
        if c is None:
            raise InputError(f"{design.label} has no semi-implicit sample-time analysis "
                             "(sample_time.semi_implicit); re-certify it (qpid certify --out, "
                             "qpid design --out) to use discretization='semi_implicit'")
        self.c = c
        #: the floor on V inside D_r: the frozen loop is stable for h/V <= c (sampling.py)
        self.V_min = h / c
        F = hover_matrix(design.design_spec()) + design.B @ design.K
        self.F = F
        Z = np.vstack([design.K, design.input_scaling[:, None] * design.P[8:12]])   # (8, 12)
        self._Z = Z
        lam, W = np.linalg.eig(F)
        if np.linalg.cond(W) < 1e6:
            self._lam, self._Wi, self._ZW = lam, np.linalg.inv(W), Z @ W
        else:                       # (a near-defective F: a solve per sample instead)
            self._lam = None

    def parts(self, y: np.ndarray, s: float) -> list[float]:
        """[K x, b * (P x)[8:12]] at x = (I - sF)^-1 y: 8 floats; y shape (12,), s = h/V."""
        if self._lam is None:
            x = np.linalg.solve(np.eye(12) - s * self.F, y)
            return self._Z.dot(x).tolist()
        m = self._Wi.dot(y)
        m /= 1.0 - s * self._lam
        return self._ZW.dot(m).real.tolist()

    def parts_batch(self, Y: np.ndarray, s: np.ndarray) -> np.ndarray:
        """:meth:`parts` for N states at once: Y shape (12, N), s shape (N,); (8, N)."""
        if self._lam is None:
            A = np.eye(12)[None] - s[:, None, None] * self.F[None]
            return self._Z @ np.linalg.solve(A, Y.T[:, :, None])[:, :, 0].T
        m = self._Wi @ Y
        m /= 1.0 - self._lam[:, None] * s[None, :]
        return (self._ZW @ m).real


class ImplicitPID:
    """The implicit PID controller of Eq. (30), with the variants of the paper.

    Parameters
    ----------
    design : CheckedDesign, Design, built-in name or JSON path
        Gains K, P, q and the saturation (V_a, V_b) of Eq. (53); a name or path is
        resolved here (:func:`fmu_qpid.artifacts.resolve.load_design`).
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
        K_I read literally, V solving Eq. 31) keeps it bounded. The semi-implicit
        law always takes the implicit V's y^T (PH + HP) y (this option has no
        effect there).
    discretization : "explicit" or "semi_implicit"
        How the law is evaluated at a sample: "explicit" (the paper's Eq. 30,
        the default) or "semi_implicit" (:class:`SemiImplicit`: K y replaced by
        K (I - (h/V) F)^-1 y, and V inside D_r floored at h/c, the bound of the
        frozen-V analysis, so the law stays stable and continuous at the
        origin under a zero-order hold of period h).
    sample_time : float, optional
        The nominal hold period h (s). Required by "semi_implicit" (the
        command is computed before a feedthrough host knows the step's
        length); each step is then checked against it.
    allow_uncertified : bool
        The design's certificate is re-checked in numpy first, unless ``design`` is a
        :class:`~fmu_qpid.artifacts.certificate.CheckedDesign` (already checked)
        (:func:`fmu_qpid.artifacts.certificate.require_certificate`) and a design whose
        certificate does not hold is refused with
        :class:`~fmu_qpid.artifacts.certificate.CertificateError` naming the blocks;
        True flies it anyway, and :attr:`certified` says False.
    kernel : path, optional
        A kernel library built for this design (``qpid build-kernel``,
        :func:`toolbox.compiled.codegen.kernel_path`): :meth:`step` then runs the
        generated C of the whole step through ctypes
        (:class:`fmu_qpid.kernel.CompiledKernel`; V is solved cold, with the
        fixed iteration count of the generated Newton), explicit or
        semi-implicit; :meth:`law`, :meth:`zeta` and everything else stay
        numpy, the reference. A library made for another design, airframe or
        ``ki_denominator`` is refused (:class:`fmu_qpid.kernel.KernelError`).
        The configuration (integral, saturation, V floor, discretization and
        sample time) is the one given here.

    Attributes
    ----------
    certified : bool
        Whether the design's certificate holds (always True unless
        ``allow_uncertified``).
    """

    def __init__(self, design: Design | CheckedDesign | str, *, integral: bool | None = None,
                 saturation: Sequence[float] | None | str = "design",
                 V_floor: float | None = None, params: QuadrotorParams | None = None,
                 ki_denominator: str = "saturated", allow_uncertified: bool = False,
                 discretization: str = "explicit", sample_time: float | None = None,
                 kernel: str | os.PathLike | None = None) -> None:
        w = "ImplicitPID"
        checked = (design if isinstance(design, CheckedDesign)   # (checked: not again)
                   else check_certificate(load_design(design)))
        if not val.boolean(allow_uncertified, "allow_uncertified", w):
            require_certificate(checked)
        #: what the checks of the design found (:class:`CheckedDesign`); the sampled
        #: simulators replace it with the one whose sample-time tables they confirmed
        self.checked = checked
        self.design = d = checked.intact()
        self.certified = checked.certified
        self.integral = d.integral if integral is None else val.boolean(integral, "integral", w)
        sat = d.saturation if isinstance(saturation, str) and saturation == "design" else saturation
        if sat is not None:
            sat = val.vector(sat, "saturation", w, 2, lo=0.0, lo_open=True)
            if not sat[0] < sat[1]:
                raise val.fail(w, "saturation", saturation, "(V_a, V_b) with 0 < V_a < V_b, or None")
        self.saturation = sat
        self.V_floor = None if V_floor is None else val.positive(V_floor, "V_floor", w)
        self.ki_denominator = val.text(ki_denominator, "ki_denominator", w,
                                     choices=("saturated", "implicit"))
        if params is not None and not isinstance(params, QuadrotorParams):
            raise val.fail(w, "params", params, "a QuadrotorParams or None")
        self.params = params if params is not None else d.design_spec().params
        self.discretization = val.text(discretization, "discretization", w,
                                       choices=DISCRETIZATIONS)
        self.sample_time = None if sample_time is None else val.positive(sample_time,
                                                                         "sample_time", w)
        self._semi: SemiImplicit | None = None
        self._h = self.sample_time or 0.0
        if self.discretization == "semi_implicit":
            if self.sample_time is None:
                raise val.fail(w, "sample_time", None, 'the hold period h in s (the '
                               '"semi_implicit" law is built for it)')
            self._semi = SemiImplicit(d, self.sample_time)
            #: the longest gap the semi-implicit step takes: c V_hi (the FMUs' safe_dt)
            self._semi_longest = self._semi.c * self.V_range[1]
        self.lyapunov = lyap = ImplicitLyapunov(d.P, d.weights)
        # P_I^-1 by channel (q, q, q, q for P_I = q I: the same bits as 1/q)
        self._iq = tuple((1.0 / d.q_vec).tolist())
        self._state = ControllerState()
        r = d.weights
        # Fast path (integer weights, the paper's (4,4,3,3,2,...,1) among them):
        # two mat-vecs give the coefficients c_k = zeta^T W_k zeta of the V
        # polynomial and, per weight w, the parts K_w zeta_w and b P_w zeta_w of
        # K y and of B^T P y (rows 9..12 of P y scaled by B's diagonal b): y =
        # D_r(1/V) zeta enters through powers of 1/V only, after the solve.
        self._forms = None
        w_max = int(r.max())
        if lyap._poly is not None and np.all(r == np.round(r)) and w_max <= 16:
            M = np.vstack([d.K, d.input_scaling[:, None] * d.P[8:12]])  # (8, 12)
            lin = np.zeros((w_max, 8, 12))  # lin[w_max - w] = M_w (columns of weight w)
            for j, w in enumerate(r.astype(int)):
                lin[w_max - w, :, j] = M[:, j]
            self._n_c = lyap._Wk.shape[0]
            self._forms = _quadratic_forms(lyap._Wk, lin.reshape(-1, 12))
            self._dilate = _dilation_kernel(w_max, 8, self._n_c)
        # any weights (and zeta arrays other than float, shape (12,)): y = D_r(1/V) zeta,
        # then one mat-vec gives K y and P y
        self._KP = np.vstack([d.K, d.P])
        self._weights = r.tolist()
        self._w_arr = r.copy()
        self._bscale = d.input_scaling.tolist()
        self.kernel = None
        if kernel is not None:
            self.kernel = CompiledKernel(kernel, d, self.params, self.ki_denominator)
            if self.discretization not in self.kernel.discretizations:
                raise KernelError(f"kernel: {str(kernel)!r} computes the "
                                  f"{' and '.join(self.kernel.discretizations)} law(s), not "
                                  f"discretization = {self.discretization!r}; rebuild it "
                                  "(qpid build-kernel)")
            self.kernel.inputs[IN["parameters"]] = parameter_vector(
                self.integral, self.saturation, self.V_floor, self.discretization,
                self.sample_time)
            self._k_sigma = self.kernel.inputs_array[IN["sigma"]]
            self._k_h = IN["h"].start
            self._k_state = None        # the state object whose values are in the inputs
            self._k_setpoint = True     # (setpoint slots not known to be zero)
            self.step = self._step_compiled     # (an instance attribute: one call less)
            out = OUT
            self._k_out = (out["ubar"].start, out["u1"].start, out["tau"].start,
                           out["rotor_rpm"].start, out["V"].start, out["V_used"].start,
                           out["outside_certificate"].start, out["saturated"].start,
                           out["zeta_I_next"].start, out["zeta_I_dot_next"].start)

    # -- sample time -----------------------------------------------------------
    @property
    def V_range(self) -> tuple[float, float]:
        """The range of the V inside D_r: [V_a, V_b] saturated, [V_floor, 1] floored,
        [0, 1] otherwise (above 1 the gains only get smaller); the semi-implicit law
        raises the lower end to its floor h/c."""
        lo, hi = self.saturation if self.saturation is not None else (self.V_floor or 0.0, 1.0)
        if self._semi is not None:
            lo = max(lo, self._semi.V_min)
        return lo, hi

    @property
    def safe_dt(self) -> float:
        """The longest zero-order-hold period (s) this configuration accepts: from the
        design's sample-time table for the explicit law
        (:meth:`fmu_qpid.artifacts.design.Design.safe_dt_for`; 0.0 for the unsaturated law
        without a V floor); c V_hi for the semi-implicit law (its floor h/c then
        stays within the analysed range). A screen, not a guarantee: only the design's
        sampled test backs a period (docs/sample-time.md)."""
        return self.safe_dt_by(self.design)

    def safe_dt_by(self, design: Design) -> float:
        """:attr:`safe_dt` from another copy of the design's sample-time record (one
        recomputed for an uncertified design flown on purpose)."""
        lo, hi = self.V_range
        if self._semi is not None:
            c = design.semi_implicit_c
            return (self._semi.c if c is None else c) * hi
        return design.safe_dt_for(lo, max(lo, hi))

    # -- state ----------------------------------------------------------------
    def reset(self) -> None:
        """Forget the integral state, the time and the V warm start."""
        self._state = ControllerState()

    @property
    def state(self) -> ControllerState:
        """A copy of the controller's memory (:class:`ControllerState`: zeta_I, its pending
        rate, the time of the last step, the V warm start); assigning a ControllerState
        or its dict restores one, checked like a file's."""
        return ControllerState(**self._state.__dict__)

    @state.setter
    def state(self, value: ControllerState | Mapping[str, Any]) -> None:
        """Restore a state (a ControllerState or its dict), checked like a file's."""
        if isinstance(value, ControllerState):
            value = value.to_dict()
        self._state = ControllerState.from_dict(value)

    # -- the law --------------------------------------------------------------
    def zeta(self, sigma: Sequence[float], setpoint: Sequence[float] | None = None) -> list[float]:
        """zeta = T(psi) (sigma - sigma_ref) as a list; R(psi) uses the measured psi.

        sigma: 12 finite numbers (a float array, or a list of int/float; no
        strings or Booleans); setpoint: 4 finite numbers (x, y, z, psi) or None.
        """
        s = _measurement(sigma)
        psi = s[7]
        if setpoint is not None:
            sp = _setpoint(setpoint)
            for i, v in zip(SETPOINT_INDEX, sp):
                s[i] -= v
        sn, cs = math.sin(psi), math.cos(psi)
        x, y, vx, vy = s[0], s[1], s[2], s[3]
        s[0], s[1] = sn * x - cs * y, cs * x + sn * y      # R(psi)^T (x, y)
        s[2], s[3] = sn * vx - cs * vy, cs * vx + sn * vy
        return s

    def law(self, zeta: Sequence[float], zeta_I: Sequence[float],
            V0: float | None = None) -> LawOutput:
        """Evaluate Eq. (30)/(53) at zeta (list or array, shape (12,)); pure.

        Explicit: ubar = K y + zeta_I, y = D_r(1/V_used) zeta; semi-implicit: y
        replaced by its implicit-Euler prediction x = (I - (h/V_used) F)^-1 y
        (:class:`SemiImplicit`). The integral rate is K_I applied the same way:
        -P_I^-1 B^T P y (or x) / den, P_I = q I or diag(q).
        """
        za = zeta if type(zeta) is np.ndarray and zeta.dtype is _FLOAT else np.asarray(
            zeta, dtype=float)
        zI0, zI1, zI2, zI3 = zeta_I.tolist() if isinstance(zeta_I, np.ndarray) else zeta_I
        lyap = self.lyapunov
        fast = self._forms is not None and za.shape == (12,)
        if fast:
            # c_k0..c_k1 of y^T P y = sum_k c_k lam^k (Eq. 27), then the linear parts
            forms = self._forms(za)
            c = forms[:self._n_c]
            V, slope, _ = lyap._warm_halley(c, V0) or lyap.solve_coefficients(c, za, V0)
        else:
            V, slope = lyap.solve(za, V0)
        if V == 0.0:  # zeta = 0 exactly: no error, no integration (whatever the floor)
            return _tuple_new(LawOutput, ((zI0, zI1, zI2, zI3), (0.0, 0.0, 0.0, 0.0), 0.0, 0.0))
        sat = self.saturation
        if sat is not None:
            Vu = min(max(V, sat[0]), sat[1])
        elif self.V_floor is not None:
            Vu = max(V, self.V_floor)
        else:
            Vu = V
        # the V floor of an unsaturated law (and the semi-implicit law's h/c) is a
        # numerical device: it changes the gain only, K_I keeps Theorem 2's implicit V
        implicit_den = Vu == V or sat is None or self.ki_denominator == "implicit"
        si = self._semi
        if si is not None:
            Vu = max(Vu, si.V_min)
            # (V_used >= h/c > 0 keeps 1/V_used^r finite: no log-space dilation needed)
            k0, k1, k2, k3, p0, p1, p2, p3 = si.parts(za * np.power(1.0 / Vu, self._w_arr),
                                                      self._h / Vu)
            den = slope
        elif fast:
            # K y and b * (P y)[8:12] at y = D_r(lam) zeta
            lam = 1.0 / Vu
            k0, k1, k2, k3, p0, p1, p2, p3 = self._dilate(forms, lam)
            # y^T (PH + HP) y at y = D_r(lam) zeta: sum_k k c_k lam^k
            den = slope if implicit_den or not self.integral else lyap._slope_sum(c, lam)
            if not 0.0 < den < math.inf:  # under- or overflow at extreme scales
                fast = False
        if si is None and not fast:
            k0, k1, k2, k3, p0, p1, p2, p3, den = self._general_parts(za, Vu, slope, implicit_den)
        ub = (k0 + zI0, k1 + zI1, k2 + zI2, k3 + zI3)
        if not self.integral:
            return _tuple_new(LawOutput, (ub, (0.0, 0.0, 0.0, 0.0), V, Vu))
        i0, i1, i2, i3 = self._iq
        return _tuple_new(LawOutput, (ub, ((-i0 / den) * p0, (-i1 / den) * p1,
                                           (-i2 / den) * p2, (-i3 / den) * p3), V, Vu))

    def _dilated(self, za: np.ndarray, Vu: float) -> np.ndarray:
        """y = D_r(1/V_used) zeta in log space (lam^r under- or overflows at extreme scales)."""
        with np.errstate(divide="ignore"):
            return np.sign(za) * np.exp(np.log(np.abs(za)) + self._w_arr * -math.log(Vu))

    def _general_parts(self, za: np.ndarray, Vu: float, slope: float, implicit_den: bool
                       ) -> tuple[float, ...]:
        """(K y, b * (P y)[8:12], den) for any weights and any scale of zeta."""
        y = self._dilated(za, Vu)
        out = self._KP.dot(y).tolist()
        b = self._bscale
        if implicit_den:
            Py, den = out[4:], slope   # y^T (PH+HP) y from the Newton iteration, y^T P y = 1
        else:
            # B^T P y / y^T (PH + HP) y with y = s u, max |u_i| = 1: = B^T P u / (s u^T (PH+HP) u),
            # so neither the numerator (~ s) nor the denominator (~ s^2) underflows
            scale = float(np.abs(y).max())
            u = y / scale
            Py = self._KP[4:].dot(u).tolist()
            den = scale * 2.0 * math.fsum(p * r * ui for p, r, ui in
                                          zip(Py, self._weights, u.tolist()))
        return (*out[:4], b[0] * Py[8], b[1] * Py[9], b[2] * Py[10], b[3] * Py[11], den)

    def _not_finite(self, t: float, zeta: list[float], zI, h: float) -> ValueError:
        """Why a finite measurement gave a command that is not finite (nothing is changed):
        the error zeta = T(psi)(sigma - sigma_ref), the integral over the gap, or else the
        law or the airframe at this state."""
        big = max(abs(v) for v in zeta) if all(map(math.isfinite, zeta)) else math.inf
        tilt = math.cos(zeta[4]) * math.cos(zeta[5]) if big < math.inf else 1.0
        if not tilt > 0:
            return TurnedOverError(f"ImplicitPID.step: t = {t!r}: the quadrotor is turned over: "
                                   f"cos(phi) cos(theta) = {tilt:.3g} <= 0 (phi = {zeta[4]!r}, "
                                   f"theta = {zeta[5]!r}), no thrust gives the commanded "
                                   "vertical acceleration; the controller state is unchanged")
        if not all(map(math.isfinite, zI)) or max(map(abs, zI)) > 1e150:
            why = (f"the integral state reached {max(map(abs, zI)):.3g} over a gap of {h:.3g} s "
                   "since the previous step")
        elif big > 1e100:
            why = (f"the error zeta = T(psi)(sigma - sigma_ref) is too large to evaluate the law "
                   f"(max |zeta_i| = {big:.3g}: the state or the setpoint)")
        else:
            why = (f"the law overflows at this state (max |zeta_i| = {big:.3g}) with the "
                   "airframe and saturation in force")
        return InputError(f"ImplicitPID.step: t = {t!r}: the command is not finite: {why}; "
                          "the controller state is unchanged")

    def physical(self, ubar: Sequence[float], phi: float, theta: float
                 ) -> tuple[float, tuple[float, float, float], tuple[float, ...], bool]:
        """u1 of :func:`fmu_qpid.dynamics.thrust_from_ubar`, tau = (ubar_1, ubar_2, ubar_4),
        rotor speeds."""
        p = self.params
        u1 = thrust_from_ubar(ubar[2], phi, theta, p)
        tau = (ubar[0], ubar[1], ubar[3])
        rpm, sat = rotor_speeds_list(u1, tau[0], tau[1], tau[2], p)
        return u1, tau, tuple(rpm), sat

    def _elapsed(self, t: float) -> tuple[float, float]:
        """(t, h) of a step at time t, s: t as a float and the time since the previous
        step (0 at the first); InputError for a non-finite t, one before the previous
        step, or a gap longer than the semi-implicit law's hold."""
        if type(t) is not float:
            t = val.real(t, "t", "ImplicitPID.step")  # (also: numpy scalars make the arithmetic slower)
        elif not math.isfinite(t):
            raise InputError(f"ImplicitPID.step: t = {t!r}: expected a finite time")
        last = self._state.t
        if last is None:
            return t, 0.0
        h = t - last
        if h < 0:
            raise InputError(f"ImplicitPID.step: t = {t!r} is before the previous step's "
                             f"t = {last!r}; restore a saved state to roll back")
        if self._semi is not None:
            if h > self._h * (1 + 1e-9):
                raise InputError(f"ImplicitPID.step: t = {t!r} comes {h:.6g} s after the "
                                 f"previous step, but the semi-implicit law was built for a "
                                 f"hold of sample_time = {self._h:.6g} s")
            longest = self._semi_longest
            if h > longest * (1 + 1e-9):     # (a sample_time beyond c V_hi: the FMU's rule)
                raise InputError(f"ImplicitPID.step: t = {t!r} comes {h:.6g} s after the "
                                 f"previous step, but the semi-implicit law holds up to "
                                 f"c V_hi = {longest:.6g} s only (safe_dt)")
        return t, h

    def step(self, t: float, sigma: Sequence[float], setpoint: Sequence[float] | None = None
             ) -> Command:
        """One sample: advance the integral to t, evaluate the law, return the command.

        The integral state moves by explicit Euler over the elapsed time with
        the rate of the previous sample. A non-finite measurement raises
        ValueError and leaves the state untouched.
        """
        t, h = self._elapsed(t)
        zeta = self.zeta(sigma, setpoint)
        st = self._state
        zI = st.zeta_I
        if st.t is not None:
            zd = st.zeta_I_dot
            zI = (zI[0] + h * zd[0], zI[1] + h * zd[1], zI[2] + h * zd[2], zI[3] + h * zd[3])
        # st.warm_start(), inline
        V, Vp = st.V, st.V_prev
        V0 = V if V is None or Vp is None else min(max(2.0 * V - Vp, 0.5 * V), 2.0 * V)
        try:
            ub, zdot, V_law, V_used = self.law(zeta, zI, V0)
            # self.physical(ub, phi, theta), inline; zeta[4:6] = sigma[4:6] = (phi, theta)
            p = self.params
            u1 = thrust_from_ubar(ub[2], zeta[4], zeta[5], p)
            rpm, sat = rotor_speeds_list(u1, ub[0], ub[1], ub[3], p)
            finite = math.isfinite(u1 + ub[0] + ub[1] + ub[3] + sum(zdot) + sum(rpm) + V_law)
        except (OverflowError, FloatingPointError, ZeroDivisionError, ValueError):
            finite = False      # (ValueError: math domain errors, fsum of inf - inf)
        if not finite:
            raise self._not_finite(t, zeta, zI, h)
        # the new state (in place: self.state hands out copies only)
        st.zeta_I, st.zeta_I_dot, st.t = zI, zdot, t
        if V_law > 0:
            st.V, st.V_prev = V_law, V
        else:
            st.V_prev = V
        return _tuple_new(Command, (t, ub, u1, (ub[0], ub[1], ub[3]), tuple(rpm), V_law, V_used,
                                    V_law > 1.0, sat))

    # -- the controller protocol (fmu_qpid.protocol) ----------------------------------
    kind = "implicit"
    internal_names = IMPLICIT_INTERNAL_NAMES
    signal_names = IMPLICIT_SIGNAL_NAMES

    @property
    def name(self) -> str:
        """The design's name (:attr:`fmu_qpid.artifacts.design.Design.name`)."""
        return self.design.name

    def internal_initial(self) -> np.ndarray:
        """The internal state at t = 0: zeta_I = 0, shape (4,)."""
        return np.zeros(4)

    def internal_vector(self) -> np.ndarray:
        """The integral state zeta_I after the last step, shape (4,), units of ubar."""
        return np.array(self._state.zeta_I)

    def continuous(self, t: float, sigma: Sequence[float], x: Sequence[float],
                   setpoint: Sequence[float] | None = None, warm: list | None = None
                   ) -> ContinuousOutput:
        """Eq. (30)/(53) at (sigma, zeta_I = x): ubar, d zeta_I/dt and (V, V_used); pure.

        ``warm``: a one-element list holding the V warm start of the solve (updated
        with the root found; the root does not depend on it).
        """
        law = self.law(self.zeta(sigma, setpoint), x, None if warm is None else warm[0])
        if warm is not None and law.V > 0:
            warm[0] = law.V
        return ContinuousOutput(law.ubar, law.zeta_I_dot, (law.V, law.V_used))

    def _step_compiled(self, t: float, sigma: Sequence[float],
                       setpoint: Sequence[float] | None = None) -> Command:
        """:meth:`step` through the kernel library: the same checks, state and Command.

        The kernel's input vector keeps the controller state of the object
        ``self._state`` it was last written from (the C function moves the new
        state in after each successful step); any other state object (after
        :meth:`reset` or a ``state`` assignment) is written in first.
        """
        t, h = self._elapsed(t)
        k = self.kernel
        kin = k.inputs
        if type(sigma) is np.ndarray and sigma.dtype is _FLOAT and sigma.shape == (12,):
            self._k_sigma[:] = sigma            # (NaN or inf: refused by the C function)
        else:
            kin[0:12] = _measurement(sigma)
        st = self._state
        kin[self._k_h] = h
        if setpoint is not None:
            kin[12:16] = _setpoint(setpoint)
            self._k_setpoint = True
        elif self._k_setpoint:
            kin[12:16] = _ZERO4
            self._k_setpoint = False
        if st is not self._k_state:
            kin[16:24] = (*st.zeta_I, *st.zeta_I_dot)
            self._k_state = st
        status = k._advance(*k._args)
        if status:
            self._k_state = None                # (the input vector is rewritten next time)
            zI, zd = st.zeta_I, st.zeta_I_dot
            if status == 4:
                _measurement(sigma)             # names the entries that are not finite
                _setpoint(setpoint) if setpoint is not None else None
            if status in (2, 4):
                raise self._not_finite(t, sigma, [a + h * b for a, b in zip(zI, zd)], h)
            raise InputError(f"ImplicitPID.step: t = {t!r}: the compiled step failed: "
                             f"{KERNEL_STATUS.get(status, status)}; the controller state is "
                             "unchanged")
        o = k.outputs_array.tolist()
        iu, i1, it, ir, iv, ivu, ioc, isat, izi, izd = self._k_out
        V = o[iv]
        st.zeta_I = tuple(o[izi:izi + 4])
        st.zeta_I_dot = tuple(o[izd:izd + 4])
        st.t = t
        if V > 0:
            st.V, st.V_prev = V, st.V
        else:
            st.V_prev = st.V
        return _tuple_new(Command, (t, tuple(o[iu:iu + 4]), o[i1], tuple(o[it:it + 3]),
                                    tuple(o[ir:ir + 4]), V, o[ivu], o[ioc] != 0.0,
                                    o[isat] != 0.0))


_ZERO4 = [0.0, 0.0, 0.0, 0.0]
