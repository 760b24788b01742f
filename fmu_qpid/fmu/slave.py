"""The co-simulation face of a controller: named inputs, outputs and parameters.

:class:`ControllerAdapter` is the one thin layer, pure Python + numpy, between a
controller of :mod:`fmu_qpid.protocol` and any co-simulation host: the PythonFMU
controller FMU (:mod:`fmu_qpid.fmu.pythonfmu_slave`) and the in-process master of
:mod:`toolbox.fmi.cosim`. What differs between kinds of controller is data, an
:class:`Interface` (:data:`IMPLICIT`, :data:`BASELINE`); :func:`open_adapter` picks it.
Outputs have direct feedthrough; ``do_step`` commits the sample.

Variables and timing: docs/cosim.md ("The controller FMU").
"""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fmu_qpid.artifacts import validate as val
from fmu_qpid.artifacts.certificate import CheckedDesign, check_certificate
from fmu_qpid.artifacts.design import Design, SampleTimeError
from fmu_qpid.artifacts.resolve import load_baseline, load_design, resolve
from fmu_qpid.artifacts.validate import InputError
from fmu_qpid.baselines import Baseline, BaselineState, implicit_design, load_controller
from fmu_qpid.controller import DISCRETIZATIONS, Command, ControllerState, ImplicitPID, describe_V_range
from fmu_qpid.params import STATE_NAMES, STATE_UNITS

#: the 12 measured states in sigma order, with SI units (Section 2 of the paper).
STATE_INPUTS = tuple(zip(STATE_NAMES, STATE_UNITS))
SETPOINT_INPUTS = (("x_ref", "m"), ("y_ref", "m"), ("z_ref", "m"), ("psi_ref", "rad"))
#: the command's real outputs every controller has (computed from its Command)
COMMAND_OUTPUTS = (("u1", "N", "total thrust"),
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
                   ("rotor_thrust_4", "N", "rotor 4 thrust"))
#: an implicit design's real outputs: the command's, then the Command fields V and V_used
REAL_OUTPUTS = COMMAND_OUTPUTS + (("V", "1", "implicit Lyapunov function, Eq. (27)"),
                                  ("V_used", "1", "V inside D_r (saturated or floored)"))
#: an implicit design's Boolean outputs (Command fields, and the controller's ``certified``)
BOOLEAN_OUTPUTS = (("outside_certificate", "V > 1: outside the certified set {V <= 1}"),
                   ("saturated", "a rotor speed was clipped to its limits"),
                   ("certified", "the design's LMI certificate holds (false: flown uncertified "
                                 "on purpose, --allow-uncertified)"))
#: a baseline's: no certificate outputs (V, V_used, outside_certificate, certified)
BASELINE_BOOLEAN_OUTPUTS = (("saturated", "a rotor speed was clipped to its limits"),)

N_INPUTS = len(STATE_INPUTS) + len(SETPOINT_INPUTS)
_STATE_VRS = list(range(len(STATE_INPUTS)))

#: relative slack on the safe sample time (a master's float step of 1e-3 is 1e-3).
DT_SLACK = 1e-9


@dataclass(frozen=True)
class Variable:
    """One interface variable: FMI causality, type, unit and description."""

    name: str
    causality: str          # "input", "output", "parameter", "calculatedParameter"
    type: str               # "Real" or "Boolean"
    unit: str | None = None
    description: str = ""
    variability: str = "continuous"   # "fixed" for parameters
    min: float | None = None          # declared lower bound (Real parameters)
    choices: tuple[str, ...] | None = None   # the accepted values (String parameters)


def input_variables(step: str) -> list[Variable]:
    """The inputs of every controller FMU, value references 0..15: the measured states
    and the setpoint, which is passed to ``step`` (how the description names it)."""
    return ([Variable(n, "input", "Real", u, "measured state (canonical name, SI)")
             for n, u in STATE_INPUTS]
            + [Variable(n, "input", "Real", u, f"setpoint passed to {step}")
               for n, u in SETPOINT_INPUTS])


def _outputs(step: str, reals: tuple, booleans: tuple) -> list[Variable]:
    """The inputs, then the real and the Boolean outputs (value-reference order)."""
    return (input_variables(step)
            + [Variable(n, "output", "Real", u, d) for n, u, d in reals]
            + [Variable(n, "output", "Boolean", None, d, "discrete") for n, d in booleans])


def variables() -> tuple[Variable, ...]:
    """An implicit design's interface, in value-reference order (the same for every design)."""
    out = _outputs("ImplicitPID.step", REAL_OUTPUTS, BOOLEAN_OUTPUTS)
    # (certified is an output that never changes: "constant" in FMI terms)
    out[-1] = Variable(out[-1].name, "output", "Boolean", None, out[-1].description, "constant")
    out += [
        Variable("integral", "parameter", "Boolean", None,
                 "integral term of Eq. (30) on (false: implicit PD)", "fixed"),
        Variable("saturation", "parameter", "Boolean", None,
                 "saturated law of Eq. (53) on, with V_a and V_b", "fixed"),
        Variable("V_a", "parameter", "Real", "1", "lower saturation level of V, Eq. (52)", "fixed",
                 0.0),
        Variable("V_b", "parameter", "Real", "1", "upper saturation level of V, Eq. (52)", "fixed",
                 0.0),
        Variable("V_floor", "parameter", "Real", "1",
                 "unsaturated law only: lower bound on the V inside D_r (0: none)", "fixed", 0.0),
        Variable("discretization", "parameter", "String", None,
                 'how the law is evaluated at a sample: "explicit" (Eq. 30) or "semi_implicit" '
                 "(K (I - (h/V) F)^-1 y, V floored at h/c; needs sample_time)", "fixed",
                 choices=DISCRETIZATIONS),
        Variable("sample_time", "parameter", "Real", "s",
                 "the declared hold period h of the semi-implicit law (0: none declared); "
                 "longer communication steps are refused", "fixed", 0.0),
        Variable("safe_dt", "calculatedParameter", "Real", "s",
                 "the longest communication step of the configuration in force (the "
                 "design's until exitInitializationMode): c V_hi for the semi-implicit law, "
                 "capped by sample_time; the frozen-V screen's bound for the explicit law "
                 "(a screen, not a guarantee); longer steps are refused",
                 "fixed"),
    ]
    return tuple(out)


def baseline_variables() -> tuple[Variable, ...]:
    """A baseline's interface, in value-reference order."""
    out = _outputs("the controller's step", COMMAND_OUTPUTS, BASELINE_BOOLEAN_OUTPUTS)
    out.append(Variable("safe_dt", "calculatedParameter", "Real", "s",
                        "the baseline's hover-loop bound on the zero-order-hold period (its "
                        "linearisation at hover); longer steps are refused",
                        "fixed"))
    return tuple(out)


def default_parameters(design: Design) -> dict[str, Any]:
    """The parameters' start values for a design: its integral switch and saturation;
    for an unsaturated design, V_floor = the lower end of the V range over which its
    safe sample time was computed (below it the hold is not certified); the law and
    declared period of its passed sampled test (``Design.sampled_test``) if it has one,
    so that the FMU as built flies the loop the test flew, else the explicit law."""
    sat = design.saturation
    tested = design.sampled_test
    law = tested["law"] if tested else "explicit"
    return {
        "integral": bool(design.integral),
        "saturation": sat is not None,
        "V_a": float(sat[0]) if sat else 0.0,
        "V_b": float(sat[1]) if sat else 0.0,
        "V_floor": design.V_floor or 0.0,
        "discretization": law,
        "sample_time": float(tested["h"]) if tested and law == "semi_implicit" else 0.0,
    }


# -- the implicit design's interface: what is checked, how it is built ------------------
def _load_implicit(source: CheckedDesign | Design | str | Path) -> CheckedDesign:
    """The design and its certificate's verdict, once (a design checked already is taken
    as it is): every controller the adapter builds takes it."""
    return source if isinstance(source, CheckedDesign) else check_certificate(load_design(source))


def _implicit_controller(design: CheckedDesign, p: Mapping[str, Any], allow_uncertified: bool,
                         kernel: str | Path | None) -> ImplicitPID:
    """The controller of the parameters in force (ValueError for an invalid set)."""
    saturation = (p["V_a"], p["V_b"]) if p["saturation"] else None
    floor = p["V_floor"]
    return ImplicitPID(design, integral=p["integral"], saturation=saturation,
                       V_floor=floor if floor > 0 and saturation is None else None,
                       allow_uncertified=allow_uncertified, discretization=p["discretization"],
                       sample_time=p["sample_time"] or None, kernel=kernel)


def _implicit_real(name: str, value: Any, where: str, parameters: Mapping[str, Any]) -> float:
    """A Real parameter's value checked against its range."""
    if name in ("V_floor", "sample_time"):
        return val.real(value, name, where, lo=0.0, expected="a finite number >= 0 (0: none)")
    if name in ("V_a", "V_b") and value == 0.0 and not parameters["saturation"]:
        return 0.0                       # (the levels of a law without saturation)
    return val.positive(value, name, where)


def _implicit_unsafe(a: ControllerAdapter) -> str:
    """Why no hold period is safe: the unsaturated law without a V floor."""
    return (f"no hold period is safe for this configuration "
            f"({describe_V_range(*a.controller.V_range)}: the unsaturated law needs a V floor >= "
            f"{a.design.sample_time['table'][0][0]:g}, the lowest V of the design's "
            "sample-time table)")


def _implicit_configuration(a: ControllerAdapter) -> tuple[str, str]:
    """The configuration in force, and the law that holds longer steps."""
    c = a.controller
    hint = "" if c.discretization == "semi_implicit" else (
        "; the semi-implicit law (parameters discretization = \"semi_implicit\" and "
        "sample_time = the step) holds longer steps")
    return (f"{a.design.label} with {describe_V_range(*c.V_range)}, {c.discretization} law",
            hint)


# -- the baseline's interface ---------------------------------------------------------------
def _load_baseline(b: Baseline) -> Baseline:
    """An LTI or cascade baseline, resolved already (:func:`open_adapter` and
    :meth:`ControllerAdapter.from_resources` resolve a name or path; the homogenised LQR
    is an implicit design)."""
    if not isinstance(b, Baseline):
        raise val.fail("ControllerAdapter", "baseline", b,
                       "a Baseline (open_adapter resolves a name or path)")
    if b.kind == "implicit":
        raise InputError(f"baseline {b.name!r} is an implicit design: use the implicit "
                         "interface (open_adapter chooses)")
    return b


def _baseline_controller(b: Baseline, p: Mapping[str, Any], allow_uncertified: bool,
                         kernel: str | Path | None) -> Any:
    """The baseline's runtime class (it has no parameters, no certificate)."""
    if kernel is not None:
        raise InputError(f"a kernel compiles an implicit design; baseline {b.name!r} runs in numpy")
    return load_controller(b)


@dataclass(frozen=True)
class Interface:
    """A kind of controller as an FMU sees it: what :class:`ControllerAdapter` needs to know.

    Attributes
    ----------
    kind : str
        The protocol's ``kind``, "implicit" or "baseline".
    resource : str
        The artifact's file in an FMU's resources folder.
    variables : tuple of Variable
        Value-reference order: the inputs, the real outputs (:data:`COMMAND_OUTPUTS`, then
        Command fields), the Boolean outputs (Command fields, or the controller's
        ``certified``), the parameters, ``safe_dt``.
    load, defaults : callable
        The artifact from a name, a JSON path or the object (InputError for one of
        another kind); the parameters' start values for it (a dict).
    build : callable
        ``build(artifact, parameters, allow_uncertified, kernel)``: the controller
        (ValueError for parameters it refuses).
    state_from_dict : callable
        ``state_from_dict(controller, d, where)``: the state ``state.to_dict()`` wrote.
    unsafe, configuration : callable
        Of the adapter: why no hold period is safe; (the configuration in force, what
        to try instead) when a step longer than the safe sample time is refused.
    real_parameter : callable, optional
        ``real_parameter(name, value, where, parameters)``: a Real parameter, checked
        (Boolean and String parameters are checked by type and choices).
    """

    kind: str
    resource: str
    variables: tuple[Variable, ...]
    load: Callable[[Any], Any]
    defaults: Callable[[Any], dict[str, Any]]
    build: Callable[..., Any]
    state_from_dict: Callable[[Any, Any, str], Any]
    unsafe: Callable[[Any], str]
    configuration: Callable[[Any], tuple[str, str]]
    real_parameter: Callable[[str, Any, str, Mapping[str, Any]], float] | None = None

    def _vrs(self, kind: str) -> range:
        vrs = [i for i, v in enumerate(self.variables) if v.causality == "output" and v.type == kind]
        return range(vrs[0], vrs[-1] + 1)

    @property
    def real_output_vr(self) -> range:
        """The value references of the real outputs."""
        return self._vrs("Real")

    @property
    def boolean_output_vr(self) -> range:
        """The value references of the Boolean outputs."""
        return self._vrs("Boolean")

    @property
    def signals(self) -> tuple[str, ...]:
        """The Command fields among the real outputs (after :data:`COMMAND_OUTPUTS`)."""
        return tuple(self.variables[vr].name for vr in self.real_output_vr)[len(COMMAND_OUTPUTS):]

    @property
    def flags(self) -> tuple[str, ...]:
        """The names of the Boolean outputs."""
        return tuple(self.variables[vr].name for vr in self.boolean_output_vr)

    @property
    def command_fields(self) -> tuple[str, ...]:
        """The Command fields an FMU state holds (those of the outputs; the others are
        None, as a baseline's V)."""
        names = {v.name for v in self.variables}
        return tuple(f for f in Command._fields
                     if f in ("t", "ubar", "u1", "tau", "rotor_rpm") or f in names)


#: An implicit design (:class:`ImplicitPID`): the certificate outputs and the law's parameters.
IMPLICIT = Interface(
    kind="implicit", resource="design.json", variables=variables(), load=_load_implicit,
    defaults=default_parameters, build=_implicit_controller,
    state_from_dict=lambda c, d, where: ControllerState.from_dict(d, where=where),
    unsafe=_implicit_unsafe, configuration=_implicit_configuration, real_parameter=_implicit_real)
#: A classical LTI or cascade baseline: no certificate outputs, no parameters.
BASELINE = Interface(
    kind="baseline", resource="baseline.json", variables=baseline_variables(),
    load=_load_baseline, defaults=lambda b: {}, build=_baseline_controller,
    state_from_dict=lambda c, d, where: BaselineState.from_dict(
        d, len(c.internal_names), c._n_memory, where=where),
    unsafe=lambda a: (f"baseline {a.baseline.name!r} has no tested sample time (its artifact's "
                      "sample_time.safe_dt): every step is refused"),
    configuration=lambda a: (f"baseline {a.baseline.name!r}", ""))
#: The interfaces, in value-reference order (the same for every design, every baseline).
VARIABLES, BASELINE_VARIABLES = IMPLICIT.variables, BASELINE.variables


class ControllerAdapter:
    """A controller of the protocol behind named variables, for co-simulation hosts.

    Parameters
    ----------
    source : Design, Baseline, a built-in or baseline name, or a JSON path
        The controller's artifact, of the kind ``interface`` takes.
    allow_uncertified : bool
        Fly a design whose certificate does not hold (the ``certified``
        output then says false); otherwise such a design is refused here.
    kernel : path, optional
        A kernel library of the design (``qpid build-kernel``): the controller
        steps through it (``ImplicitPID(design, kernel=PATH)``).
    interface : Interface
        :data:`IMPLICIT` (the default) or :data:`BASELINE`; :func:`open_adapter`
        chooses it from the source.

    Notes
    -----
    An implicit design's parameters (``integral``, ``saturation``, ``V_a``, ``V_b``,
    ``V_floor``, ``discretization``, ``sample_time``) can be set until
    :meth:`exit_initialization`, where they take effect and the safe sample
    time of that configuration is looked up in the design's table (with
    ``sample_time`` set, no step may be longer than it); later a parameter is
    refused. K, P and q are not exposed.
    ``V_floor`` defaults, for an unsaturated design, to the lower end of the V
    range over which the safe sample time was computed: below it the hold is
    not certified and the gains grow like V^-r. A baseline has no parameters.

    Misuse (a call out of the FMI 2.0 order, a value of the wrong type, a
    state that cannot be restored) raises :class:`InputError` and changes
    nothing; the FMU wrapper turns it into a logged error.
    """

    def __init__(self, source: CheckedDesign | Design | Baseline | str | Path,
                 allow_uncertified: bool = False, *, kernel: str | Path | None = None,
                 interface: Interface = IMPLICIT) -> None:
        self.interface = f = interface
        loaded = f.load(source)
        #: an implicit design's checks' verdict, once: every controller built takes it
        self.checked: CheckedDesign | None = loaded if isinstance(loaded, CheckedDesign) else None
        self.artifact = self.checked.intact() if self.checked is not None else loaded
        #: the implicit design or the baseline flown (the other one None)
        self.design: Design | None = self.artifact if f.kind == "implicit" else None
        self.baseline: Baseline | None = self.artifact if f.kind == "baseline" else None
        self.allow_uncertified = val.boolean(allow_uncertified, "allow_uncertified",
                                             "ControllerAdapter")
        self.kernel = kernel
        self.variables = f.variables
        #: value references of the real and Boolean outputs (this layout)
        self.real_output_vr, self.boolean_output_vr = f.real_output_vr, f.boolean_output_vr
        self._signals, self._flag_names = f.signals, f.flags
        self.by_name = {v.name: v for v in self.variables}
        #: value reference (position in :attr:`variables`) of every name
        self.index = {v.name: i for i, v in enumerate(self.variables)}
        self._in = [0.0] * N_INPUTS                          # inputs by value reference 0..15
        self._out = [0.0] * len(self.real_output_vr)         # real outputs of the last evaluation
        self._flags = [False] * len(self.boolean_output_vr)
        self.parameters: dict[str, Any] = f.defaults(self.artifact)
        self.messages: list[tuple[str, str]] = []   # (status, text), drained by the host
        self.t = 0.0
        self.mode = "instantiated"
        self.controller = self._make_controller()
        self.certified = self.controller.certified
        self._k_thrust = self.controller.params.k_thrust
        self._committed = self.controller.state
        self._command: Command | None = None
        self._dirty = True
        self._reported: tuple | None = None
        self.fault = None   # (also sets _h_max, the longest step accepted)
        self.safe_dt = self._safe_dt()
        self.fault = self._sample_time_fault

    @property
    def fault(self) -> str | None:
        """Why the controller cannot step (invalid parameters, no safe sample time)."""
        return self._fault

    @fault.setter
    def fault(self, why: str | None) -> None:
        """Set the fault (None: none), and with it the longest step accepted: none while a
        fault stands or outside step mode, else the safe sample time (plus DT_SLACK)."""
        self._fault = why
        self._h_max = -1.0 if why is not None or self.mode != "step" else (
            self.safe_dt * (1 + DT_SLACK))

    def _safe_dt(self) -> float:
        """The configuration's safe sample time (s), the controller's; 0.0 if none is known
        (then every step is refused, and :attr:`_sample_time_fault` says why)."""
        try:
            safe = self.controller.safe_dt
        except SampleTimeError as exc:
            self._sample_time_fault = str(exc)
            return 0.0
        declared = getattr(self.controller, "sample_time", None)   # (ImplicitPID's declared h)
        if declared is not None:                                   # (no step longer than it)
            safe = min(safe, declared)
        self._sample_time_fault = None if safe > 0 else self.interface.unsafe(self)
        return safe

    @classmethod
    def from_resources(cls, resources: str | Path, interface: Interface | None = None
                       ) -> ControllerAdapter:
        """The adapter of an FMU whose resources folder holds the artifact of ``interface``
        (default: :data:`BASELINE` if it holds ``baseline.json``, else :data:`IMPLICIT`)
        and, for an implicit design, the build options ``fmu.json``."""
        folder = Path(resources)
        if interface is None:
            interface = BASELINE if resources_kind(folder) == "baseline" else IMPLICIT
        path = folder / interface.resource
        if not path.is_file():
            raise FileNotFoundError(f"controller FMU resources have no {interface.resource} "
                                    f"(looked in {path})")
        options = {}
        if (folder / "fmu.json").is_file():
            options = json.loads(val.read_text(folder / "fmu.json", "FMU options file"))
        artifact = load_baseline(path) if interface is BASELINE else path
        return cls(artifact, allow_uncertified=bool(options.get("allow_uncertified", False)),
                   interface=interface)

    # -- lifecycle ------------------------------------------------------------
    def _make_controller(self) -> Any:
        return self.interface.build(self.checked or self.artifact, self.parameters,
                                    self.allow_uncertified, self.kernel)

    def _require_mode(self, call: str, *modes: str) -> None:
        if self.mode not in modes:
            raise InputError(f"{call} in {self.mode} mode: FMI 2.0 allows it only in "
                             f"{' or '.join(modes)} mode")

    def setup(self, start_time: float) -> None:
        """setupExperiment: the start time (s), before initialisation."""
        self._require_mode("setupExperiment", "instantiated")
        self.t = val.real(start_time, "startTime", "setupExperiment")

    def enter_initialization(self) -> None:
        """enterInitializationMode."""
        self._require_mode("enterInitializationMode", "instantiated")
        self.mode = "initialization"

    def exit_initialization(self) -> None:
        """Build the controller with the parameters as set, look up the safe sample time
        of that configuration and enter step mode (raises InputError if a parameter is
        invalid; the adapter then refuses every step)."""
        self._require_mode("exitInitializationMode", "instantiated", "initialization")
        self.mode = "step"
        try:
            self.controller = self._make_controller()
        except ValueError as exc:
            self.fault = f"invalid parameters: {exc}"
            raise InputError(self.fault) from None
        self._committed = self.controller.state
        self._dirty = True
        self.safe_dt = self._safe_dt()
        self.fault = self._sample_time_fault

    def terminate(self) -> None:
        """terminate: no more steps."""
        self._require_mode("terminate", "step")
        self.mode = "terminated"
        self.fault = "the instance was terminated"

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
        """Set an input (any number; a non-finite one is refused at evaluation) or a
        parameter (before :meth:`exit_initialization` only, of its own type)."""
        v = self._variable(name)
        if v.causality == "input":
            self._require_mode(f"setting input {name!r}", "instantiated", "initialization", "step")
            if not val.is_number(value):
                raise val.fail("controller", name, value, "a number (Real input)")
            self._in[self.index[name]] = float(value)
            self._dirty = True
        elif v.causality == "parameter":
            if self.mode not in ("instantiated", "initialization"):
                raise InputError(f"parameter {name!r} = {value!r} set in {self.mode} mode: "
                                 "parameters are fixed after exitInitializationMode; the value "
                                 f"in force stays {self.parameters[name]!r}")
            self.parameters[name] = self._parameter_value(name, value, "controller parameter")
        else:
            raise InputError(f"{name!r} is a {v.causality}; only inputs and parameters can be set")

    def _parameter_value(self, name: str, value: Any, where: str) -> Any:
        """A parameter's value checked against its type and range."""
        v = self.by_name[name]
        if v.type == "Boolean":
            return val.boolean(value, name, where)
        if v.type == "String":
            return val.text(value, name, where, choices=v.choices)
        return self.interface.real_parameter(name, value, where, self.parameters)

    def set_inputs(self, vrs: Sequence[int], values: Sequence[float]) -> None:
        """Set inputs by value reference (the hot path of a host; vrs must be inputs)."""
        if self.mode == "terminated":
            raise InputError("setting inputs in terminated mode: FMI 2.0 allows it only "
                             "before fmi2Terminate")
        x = self._in
        if vrs == _STATE_VRS and all(type(v) is float for v in values):
            x[:12] = values            # (the usual call: the 12 measured states in order)
        else:
            values = list(values)
            if len(values) != len(vrs):
                raise InputError(f"set_inputs: {len(vrs)} value references but "
                                 f"{len(values)} values")
            checked = []                # (all checked before any is set)
            for vr, value in zip(vrs, values):
                if not (type(vr) is int and 0 <= vr < N_INPUTS):
                    raise InputError(f"set_inputs: value reference {vr!r} is not an input "
                                     f"(the inputs are 0..{N_INPUTS - 1})")
                if type(value) is not float:
                    if isinstance(value, bool) or not isinstance(value, numbers.Real):
                        raise InputError(f"set_inputs: input {self.variables[vr].name} = "
                                         f"{value!r}: expected a real number")
                    value = float(value)
                checked.append((vr, value))
            for vr, value in checked:
                x[vr] = value           # (NaN or inf: refused when the command is evaluated)
        self._dirty = True

    def get(self, name: str) -> Any:
        """The value of any variable by name (an output: the command at the current time)."""
        v = self._variable(name)
        if v.causality == "input":
            return self._in[self.index[name]]
        if v.causality == "parameter":
            return self.parameters[name]
        if name == "safe_dt":
            return self.safe_dt
        if name == "certified":
            return self.certified
        self.command()
        i = self.index[name]
        return (self._out[i - N_INPUTS] if v.type == "Real"
                else self._flags[i - self.boolean_output_vr.start])

    def real_outputs(self) -> list[float]:
        """u1, tau_phi, tau_theta, tau_psi, rotor_rpm_1..4, rotor_thrust_1..4, V, V_used."""
        self.command()
        return self._out

    def boolean_outputs(self) -> list[bool]:
        """outside_certificate, saturated, certified."""
        self.command()
        return self._flags

    def command(self) -> Command | None:
        """The command for the current inputs at the current time (evaluated once).

        Outputs are defined from initialisation on; read before it, they are
        evaluated all the same and an error is logged. Inputs that cannot be
        evaluated (non-finite, or a command that would not be finite) log an
        error and leave the outputs at the last valid command (all zero, the flags
        false, before any); the next doStep is refused.
        """
        if self._dirty:
            if self.mode == "instantiated":
                self._report("error", "outputs read before enterInitializationMode (FMI 2.0 "
                                      "defines them from initialisation on)")
            try:
                self._evaluate()
            except ValueError as exc:
                self._report("error", f"t = {self.t:.9g} s: {exc}; outputs keep their last "
                                      "valid values and the next doStep is refused")
        return self._command

    def _report(self, status: str, text: str) -> None:
        """Queue a message once per (time, inputs), not once per output read."""
        seen = (self.t, tuple(map(repr, self._in)), text[:40])
        if seen != self._reported:
            self._reported = seen
            self.messages.append((status, text))

    def _evaluate(self) -> None:
        x = self._in
        if not math.isfinite(sum(x)):  # (one test; the names only when it fails)
            bad = [f"{v.name} = {value!r}" for v, value in zip(self.variables, x)
                   if not math.isfinite(value)]
            if bad:  # (else a finite sum overflowed: the controller checks magnitudes)
                raise ValueError("non-finite input " + ", ".join(bad))
        self.controller.state = self._committed
        ref = x[12:16]
        c = self.controller.step(self.t, x[:12], ref if any(ref) else None)
        self._command = c
        self._out = self._real_outputs(c)
        self._flags = self._flags_of(c)
        self._dirty = False

    def _flags_of(self, c: Command) -> list[bool]:
        return [self.certified if n == "certified" else getattr(c, n) for n in self._flag_names]

    def _real_outputs(self, c: Command) -> list[float]:
        k = self._k_thrust
        w1, w2, w3, w4 = c.rotor_rpm
        return [c.u1, *c.tau, w1, w2, w3, w4, k * w1 * w1, k * w2 * w2, k * w3 * w3,
                k * w4 * w4, *[getattr(c, n) for n in self._signals]]

    # -- stepping ---------------------------------------------------------------
    def do_step(self, current_time: float, step_size: float) -> bool:
        """Commit the sample at ``current_time`` and advance to ``current_time + step_size``.

        Returns False (with a message in :attr:`messages`) and changes nothing
        when the step is longer than the safe sample time, the time does not
        match, or the inputs are not finite.
        """
        h, t = step_size, current_time
        if not (type(h) is float and type(t) is float):      # (floats on the hot path)
            if not (val.is_number(h) and val.is_number(t)):
                return self._refuse(t, h)
            h, t = float(h), float(t)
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

    def _refuse(self, t: Any, h: Any) -> bool:
        if self.mode != "step":
            msg = f"doStep in {self.mode} mode: FMI 2.0 allows it only in step mode"
        elif self.fault is not None:
            msg = f"the controller is not usable: {self.fault}"
        elif not (val.is_number(h) and math.isfinite(h) and h > 0):
            msg = f"communication step {h!r}; expected a finite step > 0"
        elif not (val.is_number(t) and math.isfinite(t)):
            msg = f"doStep at t = {t!r}; expected a finite time"
        elif h > self._h_max:
            configuration, hint = self.interface.configuration(self)
            msg = (f"communication step {h:.6g} s exceeds the tested sample time "
                   f"{self.safe_dt:.6g} s of {configuration} (zero-order hold); "
                   f"the step is refused{hint}")
        else:
            msg = f"doStep at t = {t!r} but the controller is at t = {self.t!r}"
        self.messages.append(("error", msg))
        return False

    def drain_messages(self) -> list[tuple[str, str]]:
        """The queued messages, oldest first, as (status, text) pairs (status "error" or
        "warning"), and an empty queue; a host logs them after each call."""
        out, self.messages = self.messages, []
        return out

    # -- FMU state (get/set FMU state, rollback) ----------------------------------
    def get_state(self) -> dict[str, Any]:
        """Everything a rollback needs, JSON-serialisable."""
        return {"t": self.t, "inputs": self.inputs, "parameters": dict(self.parameters),
                "controller": self._committed.to_dict(),
                "command": None if self._command is None else self._command_list(),
                "dirty": self._dirty}

    def set_state(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`get_state`; everything is checked before anything changes."""
        w = "FMU state"
        state = val.table(state, "state", w)
        val.known_keys(state, ("t", "inputs", "parameters", "controller", "command", "dirty"), w)
        missing = [k for k in ("t", "inputs", "parameters", "controller", "dirty") if k not in state]
        if missing:
            raise InputError(f"{w}: missing key(s) {missing}")
        t = val.real(state["t"], "t", w)
        inputs = val.table(state["inputs"], "inputs", w)
        val.known_keys(inputs, [v.name for v in self.variables[:N_INPUTS]], f"{w} inputs")
        new_in = list(self._in)
        for k, v in inputs.items():
            if not val.is_number(v):
                raise val.fail(f"{w} inputs", k, v, "a number")
            new_in[self.index[k]] = float(v)
        params = dict(val.table(state["parameters"], "parameters", w))
        val.known_keys(params, list(self.parameters), f"{w} parameters")
        for k, v in params.items():          # the rules of set(), before anything changes
            params[k] = self._parameter_value(k, v, f"{w} parameters")
        committed = self.interface.state_from_dict(self.controller, state["controller"],
                                                   f"{w} controller")
        cmd = state.get("command")
        command = None if cmd is None else self._command_from_list(cmd, f"{w} command")
        dirty = val.boolean(state["dirty"], "dirty", w)
        controller = self.controller
        if {**self.parameters, **params} != self.parameters:
            saved = dict(self.parameters)
            self.parameters.update(params)
            try:
                controller = self._make_controller()
            except ValueError:
                self.parameters = saved
                raise
        # all checked: commit
        self.t, self._in, self.controller = t, new_in, controller
        self._committed = committed
        self.controller.state = committed
        self._command = command
        if command is not None:
            self._out = self._real_outputs(command)
            self._flags = self._flags_of(command)
        self._dirty = dirty
        self.safe_dt = self._safe_dt()
        self.fault = self._sample_time_fault

    def _command_list(self) -> list:
        """The command as the FMU state holds it: the interface's Command fields."""
        c = self._command
        return [list(getattr(c, f)) if f in _COMMAND_VECTORS else getattr(c, f)
                for f in self.interface.command_fields]

    def _command_from_list(self, c: Any, where: str) -> Command:
        """A Command from :meth:`_command_list`'s list, checked (absent fields: None)."""
        fields = self.interface.command_fields
        if not (isinstance(c, (list, tuple)) and len(c) == len(fields)):
            raise val.fail(where, "command", c, f"the {len(fields)} fields of a command "
                                                f"({', '.join(fields)})")
        given = dict(zip(fields, c))
        return Command(*(_command_field(f, given[f], where) if f in given else None
                         for f in Command._fields))


#: the Command fields that are vectors, and their lengths
_COMMAND_VECTORS = {"ubar": 4, "tau": 3, "rotor_rpm": 4}


def _command_field(name: str, value: Any, where: str) -> Any:
    """A Command field read from an FMU state, checked."""
    if name in _COMMAND_VECTORS:
        return val.vector(value, name, where, _COMMAND_VECTORS[name])
    if name in ("outside_certificate", "saturated"):
        return val.boolean(value, name, where)
    return val.real(value, name, where, lo=0.0 if name in ("V", "V_used") else None)


# -- the factory -----------------------------------------------------------------------
def resources_kind(resources: str | Path) -> str:
    """"baseline" or "implicit": which artifact an FMU's resources folder carries."""
    return "baseline" if (Path(resources) / BASELINE.resource).is_file() else "implicit"


def open_adapter(source: str | Path | Design | Baseline, allow_uncertified: bool = False
                 ) -> ControllerAdapter:
    """The adapter for a controller: a built-in or baseline name, a JSON path (qpid.design/1
    or qpid.baseline/1), a Design or a Baseline, or an FMU's resources folder (which holds
    ``design.json`` or ``baseline.json``). A name or path is resolved here, once
    (:func:`fmu_qpid.artifacts.resolve.resolve`); the homogenised LQR, an implicit
    baseline, gets the implicit interface."""
    if isinstance(source, (str, Path)) and Path(source).is_dir():
        return ControllerAdapter.from_resources(source)
    a = source if isinstance(source, (Design, Baseline)) else resolve(source)
    if isinstance(a, Baseline) and a.kind == "implicit":
        a = implicit_design(a)
    if isinstance(a, Design):
        return ControllerAdapter(a, allow_uncertified=allow_uncertified)
    return ControllerAdapter(a, interface=BASELINE)
