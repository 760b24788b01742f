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

import json
import math
from collections.abc import Mapping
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
                ("V", "1", "implicit Lyapunov function, Eq. (27)"),
                ("V_used", "1", "V inside D_r (saturated or floored)"))
BOOLEAN_OUTPUTS = (("outside_certificate", "V > 1: outside the certified set {V <= 1}"),
                   ("saturated", "a rotor speed was clipped to its limits"))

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
        self.inputs = {n: 0.0 for n, _ in STATE_INPUTS + SETPOINT_INPUTS}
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
        self._committed = self.controller.state
        self._command: Command | None = None
        self._dirty = True
        self._reported: tuple | None = None
        self.fault: str | None = None   # set by a host that could not initialise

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

    def set(self, name: str, value: Any) -> None:
        """Set an input or a parameter (inputs may be non-finite: checked at evaluation)."""
        v = self._variable(name)
        if v.causality == "input":
            self.inputs[name] = float(value)
            self._dirty = True
        elif v.causality == "parameter":
            self.parameters[name] = bool(value) if v.type == "Boolean" else float(value)
        else:
            raise ValueError(f"{name!r} is a {v.causality}; only inputs and parameters can be set")

    def get(self, name: str) -> Any:
        v = self._variable(name)
        if v.causality == "input":
            return self.inputs[name]
        if v.causality == "parameter":
            return self.parameters[name]
        if name == "safe_dt":
            return self.safe_dt if self.safe_dt is not None else 0.0
        cmd = self.command()
        if cmd is None:  # no valid evaluation yet (non-finite inputs): hold zeros
            return False if v.type == "Boolean" else 0.0
        return _output(cmd, name)

    def sigma(self) -> list[float]:
        return [self.inputs[n] for n, _ in STATE_INPUTS]

    def setpoint(self) -> list[float]:
        return [self.inputs[n] for n, _ in SETPOINT_INPUTS]

    def command(self) -> Command | None:
        """The command for the current inputs at the current time (evaluated once)."""
        if self._dirty:
            try:
                self._evaluate()
            except ValueError as exc:
                seen = (self.t, tuple(map(repr, self.inputs.values())))
                if seen != self._reported:  # once per bad input set, not once per output read
                    self._reported = seen
                    self.messages.append(("error", f"t = {self.t:.9g} s: {exc}; outputs keep "
                                                   "their last values"))
        return self._command

    def _evaluate(self) -> None:
        sigma = self.sigma()
        ref = self.setpoint()
        bad = [n for n, v in zip((n for n, _ in STATE_INPUTS + SETPOINT_INPUTS), sigma + ref)
               if not math.isfinite(v)]
        if bad:
            raise ValueError("non-finite input " + ", ".join(
                f"{n} = {self.inputs[n]!r}" for n in bad))
        self.controller.state = self._committed
        self._command = self.controller.step(self.t, sigma, ref)
        self._dirty = False

    # -- stepping ---------------------------------------------------------------
    def do_step(self, current_time: float, step_size: float) -> bool:
        """Commit the sample at ``current_time`` and advance to ``current_time + step_size``.

        Returns False (with a message in :attr:`messages`) and changes nothing
        when the step is longer than the safe sample time, the time does not
        match, or the inputs are not finite.
        """
        if self.fault is not None:
            self.messages.append(("error", f"the controller is not usable: {self.fault}"))
            return False
        h = float(step_size)
        if not (math.isfinite(h) and h > 0):
            self.messages.append(("error", f"communication step {step_size!r}; expected > 0"))
            return False
        if self.safe_dt is not None and h > self.safe_dt * (1 + _DT_SLACK):
            self.messages.append((
                "error",
                f"communication step {h:.6g} s exceeds the design {self.design.name!r}'s safe "
                f"sample time {self.safe_dt:.6g} s (zero-order hold over V in "
                f"{self.design.sample_time.get('V_range')}); the step is refused"))
            return False
        if abs(float(current_time) - self.t) > 1e-9 * max(1.0, abs(self.t)):
            self.messages.append(("error", f"doStep at t = {current_time!r} but the controller "
                                           f"is at t = {self.t!r}"))
            return False
        try:
            if self._dirty:
                self._evaluate()
        except ValueError as exc:
            self.messages.append(("error", f"t = {self.t:.9g} s: {exc}; the step is refused and "
                                           "the controller state is unchanged"))
            return False
        self._committed = self.controller.state
        self.t = float(current_time) + h
        self._dirty = True
        return True

    def drain_messages(self) -> list[tuple[str, str]]:
        out, self.messages = self.messages, []
        return out

    # -- FMU state (get/set FMU state, rollback) ----------------------------------
    def get_state(self) -> dict[str, Any]:
        """Everything a rollback needs, JSON-serialisable."""
        return {"t": self.t, "inputs": dict(self.inputs), "parameters": dict(self.parameters),
                "controller": self._committed.to_dict(),
                "command": None if self._command is None else list(self._command_tuple()),
                "dirty": self._dirty}

    def set_state(self, state: Mapping[str, Any]) -> None:
        self.t = float(state["t"])
        self.inputs.update({k: float(v) for k, v in state["inputs"].items()})
        params = dict(state["parameters"])
        if params != self.parameters:
            self.parameters.update(params)
            self.controller = self._make_controller()
        self._committed = ControllerState.from_dict(state["controller"])
        self.controller.state = self._committed
        cmd = state.get("command")
        self._command = None if cmd is None else _command_from_list(cmd)
        self._dirty = bool(state["dirty"])

    def _command_tuple(self) -> tuple:
        c = self._command
        return (c.t, list(c.ubar), c.u1, list(c.tau), list(c.rotor_rpm), c.V, c.V_used,
                c.outside_certificate, c.saturated)

    def state_json(self) -> str:
        return json.dumps(self.get_state())


def _command_from_list(c: list) -> Command:
    return Command(float(c[0]), tuple(c[1]), float(c[2]), tuple(c[3]), tuple(c[4]),
                   float(c[5]), float(c[6]), bool(c[7]), bool(c[8]))


def _output(cmd: Command, name: str) -> Any:
    if name == "u1":
        return cmd.u1
    if name.startswith("tau_"):
        return cmd.tau[("tau_phi", "tau_theta", "tau_psi").index(name)]
    if name.startswith("rotor_rpm_"):
        return cmd.rotor_rpm[int(name[-1]) - 1]
    if name == "outside_certificate":
        return bool(cmd.outside_certificate)
    if name == "saturated":
        return bool(cmd.saturated)
    return getattr(cmd, name)
