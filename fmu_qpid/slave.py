"""The co-simulation face of the controller: named inputs, outputs and parameters.

:class:`ControllerAdapter` is the thin layer between :class:`ImplicitPID` and
any co-simulation host. It is pure Python + numpy, so the same object runs
inside the PythonFMU controller FMU (``fmu_qpid/pythonfmu_slave.py``) and
in-process under the master of :mod:`toolbox.cosim`; there is one controller
implementation.

Timing (FMI 2.0 co-simulation, communication points t_k):

- the host sets the 12 measured states (and the setpoint) at t_k;
- reading an output evaluates the law at (t_k, inputs) — direct feedthrough,
  the output is the command to hold over [t_k, t_k + h];
- ``do_step(t_k, h)`` commits that sample (the integral state, its rate and
  the V warm start advance) and moves the adapter's clock to t_k + h.

Reading outputs several times, or setting inputs again before ``do_step``,
re-evaluates from the committed state, so a master may iterate at t_k.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .controller import Command, ControllerState, ImplicitPID
from .design import Design, load_design

#: the 12 measured states in sigma order, with SI units (Section 2 of the paper).
STATE_INPUTS = (("x", "m"), ("y", "m"), ("vx", "m/s"), ("vy", "m/s"),
                ("phi", "rad"), ("theta", "rad"), ("z", "m"), ("psi", "rad"),
                ("phi_dot", "rad/s"), ("theta_dot", "rad/s"), ("vz", "m/s"), ("psi_dot", "rad/s"))
SETPOINT_INPUTS = (("x_ref", "m"), ("y_ref", "m"), ("z_ref", "m"), ("psi_ref", "rad"))
REAL_OUTPUTS = (("u1", "N", "total thrust"),
                ("tau_phi", "N.m", "roll torque"),
                ("tau_theta", "N.m", "pitch torque"),
                ("tau_psi", "N.m", "yaw torque"),
                ("rotor_rpm_1", "rev/min", "rotor 1 speed (layout: fmu_qpid.dynamics)"),
                ("rotor_rpm_2", "rev/min", "rotor 2 speed"),
                ("rotor_rpm_3", "rev/min", "rotor 3 speed"),
                ("rotor_rpm_4", "rev/min", "rotor 4 speed"),
                ("rotor_thrust_1", "N", "rotor 1 thrust k_thrust * rotor_rpm_1^2"),
                ("rotor_thrust_2", "N", "rotor 2 thrust"),
                ("rotor_thrust_3", "N", "rotor 3 thrust"),
                ("rotor_thrust_4", "N", "rotor 4 thrust"),
                ("V", "1", "implicit Lyapunov function, Eq. (27)"),
                ("V_used", "1", "V inside D_r (saturated or floored)"))
BOOLEAN_OUTPUTS = (("outside_certificate", "V > 1: outside the certified set {V <= 1}"),
                   ("saturated", "a rotor speed was clipped to its limits"))

N_INPUTS = len(STATE_INPUTS) + len(SETPOINT_INPUTS)
_STATE_VRS = list(range(len(STATE_INPUTS)))
#: value references of the real and Boolean outputs
REAL_OUTPUT_VR = range(N_INPUTS, N_INPUTS + len(REAL_OUTPUTS))
BOOLEAN_OUTPUT_VR = range(REAL_OUTPUT_VR.stop, REAL_OUTPUT_VR.stop + len(BOOLEAN_OUTPUTS))

#: relative slack on the safe sample time (a master's float step of 1e-3 is 1e-3).
_DT_SLACK = 1e-9


@dataclass(frozen=True)
class Variable:
    """One interface variable: FMI causality, type, unit and description."""

    name: str
    causality: str          # "input", "output", "parameter", "calculatedParameter"
    type: str               # "Real" or "Boolean"
    unit: str | None = None
    description: str = ""
    variability: str = "continuous"   # "fixed" for parameters


def variables(design: Design) -> tuple[Variable, ...]:
    """The controller's interface, in value-reference order."""
    out = [Variable(n, "input", "Real", u, "measured state (canonical name, SI)")
           for n, u in STATE_INPUTS]
    out += [Variable(n, "input", "Real", u, "setpoint passed to ImplicitPID.step")
            for n, u in SETPOINT_INPUTS]
    out += [Variable(n, "output", "Real", u, d) for n, u, d in REAL_OUTPUTS]
    out += [Variable(n, "output", "Boolean", None, d, "discrete") for n, d in BOOLEAN_OUTPUTS]
    out += [
        Variable("integral", "parameter", "Boolean", None,
                 "integral term of Eq. (30) on (false: implicit PD)", "fixed"),
        Variable("saturation", "parameter", "Boolean", None,
                 "saturated law of Eq. (53) on, with V_a and V_b", "fixed"),
        Variable("V_a", "parameter", "Real", "1", "lower saturation level of V, Eq. (52)", "fixed"),
        Variable("V_b", "parameter", "Real", "1", "upper saturation level of V, Eq. (52)", "fixed"),
        Variable("V_floor", "parameter", "Real", "1",
                 "unsaturated law only: lower bound on the V inside D_r (0: none)", "fixed"),
        Variable("safe_dt", "calculatedParameter", "Real", "s",
                 "the design's largest safe zero-order-hold period; longer steps are refused",
                 "fixed"),
    ]
    return tuple(out)


class ControllerAdapter:
    """:class:`ImplicitPID` behind named variables, for co-simulation hosts.

    Parameters
    ----------
    design : Design, built-in name or JSON path

    Notes
    -----
    Parameters (``integral``, ``saturation``, ``V_a``, ``V_b``, ``V_floor``)
    take effect at :meth:`exit_initialization`; K, P and q are not exposed.
    ``V_floor`` defaults, for an unsaturated design, to the lower end of the V
    range over which the safe sample time was computed: below it the hold is
    not certified and the gains grow like V^-r.
    """

    def __init__(self, design: Design | str | Path) -> None:
        self.design = load_design(design)
        d = self.design
        self.variables = variables(d)
        self.by_name = {v.name: v for v in self.variables}
        #: value reference (position in :attr:`variables`) of every name
        self.index = {v.name: i for i, v in enumerate(self.variables)}
        self._in = [0.0] * N_INPUTS           # inputs by value reference 0..15
        self._out = [0.0] * len(REAL_OUTPUTS)  # real outputs of the last evaluation
        self._flags = [False] * len(BOOLEAN_OUTPUTS)
        sat = d.saturation
        v_range = d.sample_time.get("V_range") or [0.0, 1.0]
        self.parameters: dict[str, Any] = {
            "integral": bool(d.integral),
            "saturation": sat is not None,
            "V_a": float(sat[0]) if sat else 0.0,
            "V_b": float(sat[1]) if sat else 0.0,
            "V_floor": 0.0 if sat else float(v_range[0]),
        }
        self.safe_dt = d.safe_dt
        self.messages: list[tuple[str, str]] = []   # (status, text), drained by the host
        self.t = 0.0
        self.controller = self._make_controller()
        self._k_thrust = self.controller.params.k_thrust
        self._committed = self.controller.state
        self._command: Command | None = None
        self._dirty = True
        self._reported: tuple | None = None
        self.fault = None   # (also sets _h_max, the longest step accepted)

    @property
    def fault(self) -> str | None:
        """Why the controller cannot step (set by a host that could not initialise it)."""
        return self._fault

    @fault.setter
    def fault(self, why: str | None) -> None:
        self._fault = why
        self._h_max = -1.0 if why is not None else (
            math.inf if self.safe_dt is None else self.safe_dt * (1 + _DT_SLACK))

    @classmethod
    def from_resources(cls, resources: str | Path) -> ControllerAdapter:
        """The adapter of an FMU whose resources folder holds ``design.json``."""
        path = Path(resources) / "design.json"
        if not path.is_file():
            raise FileNotFoundError(f"controller FMU resources have no design.json (looked in {path})")
        return cls(path)

    # -- lifecycle ------------------------------------------------------------
    def _make_controller(self) -> ImplicitPID:
        p = self.parameters
        saturation = None
        if p["saturation"]:
            saturation = (float(p["V_a"]), float(p["V_b"]))
        floor = float(p["V_floor"])
        if not (math.isfinite(floor) and floor >= 0):
            raise ValueError(f"V_floor = {floor!r}; expected a number >= 0 (0: no floor)")
        return ImplicitPID(self.design, integral=bool(p["integral"]), saturation=saturation,
                           V_floor=floor if floor > 0 and saturation is None else None)

    def setup(self, start_time: float) -> None:
        self.t = float(start_time)

    def exit_initialization(self) -> None:
        """Build the controller with the parameters as set (raises ValueError if invalid)."""
        self.controller = self._make_controller()
        self._committed = self.controller.state
        self._dirty = True

    # -- variables --------------------------------------------------------------
    def _variable(self, name: str) -> Variable:
        try:
            return self.by_name[name]
        except KeyError:
            raise KeyError(f"the controller has no variable {name!r}; it has "
                           f"{', '.join(self.by_name)}") from None

    @property
    def inputs(self) -> dict[str, float]:
        """The current inputs by name (a copy)."""
        return {v.name: x for v, x in zip(self.variables, self._in)}

    def set(self, name: str, value: Any) -> None:
        """Set an input or a parameter (inputs may be non-finite: checked at evaluation)."""
        v = self._variable(name)
        if v.causality == "input":
            self._in[self.index[name]] = float(value)
            self._dirty = True
        elif v.causality == "parameter":
            self.parameters[name] = bool(value) if v.type == "Boolean" else float(value)
        else:
            raise ValueError(f"{name!r} is a {v.causality}; only inputs and parameters can be set")

    def set_inputs(self, vrs: Sequence[int], values: Sequence[float]) -> None:
        """Set inputs by value reference (the hot path of a host; vrs must be inputs)."""
        x = self._in
        if vrs == _STATE_VRS:          # (the usual call: the 12 measured states in order)
            x[:12] = values
        else:
            for vr, value in zip(vrs, values):
                x[vr] = value
        self._dirty = True

    def get(self, name: str) -> Any:
        v = self._variable(name)
        if v.causality == "input":
            return self._in[self.index[name]]
        if v.causality == "parameter":
            return self.parameters[name]
        if name == "safe_dt":
            return self.safe_dt if self.safe_dt is not None else 0.0
        self.command()  # (before any valid evaluation, outputs hold zeros)
        i = self.index[name]
        return (self._out[i - N_INPUTS] if v.type == "Real"
                else self._flags[i - BOOLEAN_OUTPUT_VR.start])

    def real_outputs(self) -> list[float]:
        """u1, tau_phi, tau_theta, tau_psi, rotor_rpm_1..4, rotor_thrust_1..4, V, V_used."""
        self.command()
        return self._out

    def boolean_outputs(self) -> list[bool]:
        """outside_certificate, saturated."""
        self.command()
        return self._flags

    def command(self) -> Command | None:
        """The command for the current inputs at the current time (evaluated once)."""
        if self._dirty:
            try:
                self._evaluate()
            except ValueError as exc:
                seen = (self.t, tuple(map(repr, self._in)))
                if seen != self._reported:  # once per bad input set, not once per output read
                    self._reported = seen
                    self.messages.append(("error", f"t = {self.t:.9g} s: {exc}; outputs keep "
                                                   "their last values"))
        return self._command

    def _evaluate(self) -> None:
        x = self._in
        if not math.isfinite(sum(x)):  # (one test; the names only when it fails)
            bad = [f"{v.name} = {value!r}" for v, value in zip(self.variables, x)
                   if not math.isfinite(value)]
            if bad:  # (else a finite sum overflowed: the controller checks magnitudes)
                raise ValueError("non-finite input " + ", ".join(bad))
        self.controller.state = self._committed
        ref = x[12:16]
        c = self._command = self.controller.step(self.t, x[:12], ref if any(ref) else None)
        self._out = self._real_outputs(c)
        self._flags = [c.outside_certificate, c.saturated]
        self._dirty = False

    def _real_outputs(self, c: Command) -> list[float]:
        k = self._k_thrust
        w1, w2, w3, w4 = c.rotor_rpm
        return [c.u1, *c.tau, w1, w2, w3, w4, k * w1 * w1, k * w2 * w2, k * w3 * w3,
                k * w4 * w4, c.V, c.V_used]

    # -- stepping ---------------------------------------------------------------
    def do_step(self, current_time: float, step_size: float) -> bool:
        """Commit the sample at ``current_time`` and advance to ``current_time + step_size``.

        Returns False (with a message in :attr:`messages`) and changes nothing
        when the step is longer than the safe sample time, the time does not
        match, or the inputs are not finite.
        """
        h = float(step_size)
        t = float(current_time)
        if not (0.0 < h <= self._h_max and abs(t - self.t) <= 1e-9 * max(1.0, abs(self.t))):
            return self._refuse(t, h)        # (one test on the hot path, the reasons below)
        try:
            if self._dirty:
                self._evaluate()
        except ValueError as exc:
            self.messages.append(("error", f"t = {self.t:.9g} s: {exc}; the step is refused and "
                                           "the controller state is unchanged"))
            return False
        # commit: the controller's own state object becomes the committed one; the next
        # evaluation hands the controller a copy of it (ImplicitPID.step mutates its state)
        self._committed = self.controller._state
        self.t = t + h
        self._dirty = True
        return True

    def _refuse(self, t: float, h: float) -> bool:
        if self.fault is not None:
            msg = f"the controller is not usable: {self.fault}"
        elif not (math.isfinite(h) and h > 0):
            msg = f"communication step {h!r}; expected a finite step > 0"
        elif h > self._h_max:
            msg = (f"communication step {h:.6g} s exceeds the design {self.design.name!r}'s safe "
                   f"sample time {self.safe_dt:.6g} s (zero-order hold over V in "
                   f"{self.design.sample_time.get('V_range')}); the step is refused")
        else:
            msg = f"doStep at t = {t!r} but the controller is at t = {self.t!r}"
        self.messages.append(("error", msg))
        return False

    def drain_messages(self) -> list[tuple[str, str]]:
        out, self.messages = self.messages, []
        return out

    # -- FMU state (get/set FMU state, rollback) ----------------------------------
    def get_state(self) -> dict[str, Any]:
        """Everything a rollback needs, JSON-serialisable."""
        return {"t": self.t, "inputs": self.inputs, "parameters": dict(self.parameters),
                "controller": self._committed.to_dict(),
                "command": None if self._command is None else list(self._command_tuple()),
                "dirty": self._dirty}

    def set_state(self, state: Mapping[str, Any]) -> None:
        self.t = float(state["t"])
        for k, v in state["inputs"].items():
            self._in[self.index[k]] = float(v)
        params = dict(state["parameters"])
        if params != self.parameters:
            self.parameters.update(params)
            self.controller = self._make_controller()
        self._committed = ControllerState.from_dict(state["controller"])
        self.controller.state = self._committed
        cmd = state.get("command")
        self._command = None if cmd is None else _command_from_list(cmd)
        if self._command is not None:
            c = self._command
            self._out = self._real_outputs(c)
            self._flags = [c.outside_certificate, c.saturated]
        self._dirty = bool(state["dirty"])

    def _command_tuple(self) -> tuple:
        c = self._command
        return (c.t, list(c.ubar), c.u1, list(c.tau), list(c.rotor_rpm), c.V, c.V_used,
                c.outside_certificate, c.saturated)


def _command_from_list(c: list) -> Command:
    return Command(float(c[0]), tuple(c[1]), float(c[2]), tuple(c[3]), tuple(c[4]),
                   float(c[5]), float(c[6]), bool(c[7]), bool(c[8]))
