"""A fixed-step co-simulation master over fmpy's ``FMU2Slave``.

``qpid cosim --controller QPID.fmu|NAME|design.json --plant PLANT.fmu
[--map MAP.toml] --t-end T --dt DT --out result.csv`` runs :func:`cosimulate`.

Timing rule (``coupling="feedthrough"``, the default), at every
communication point t_k = t_0 + k dt:

1. read the plant's outputs at t_k;
2. set the controller's inputs from them (through the map);
3. read the controller's outputs: the command evaluated at t_k from the
   sample at t_k (the controller has direct feedthrough);
4. set the plant's inputs from them;
5. ``doStep(t_k, dt)`` on the controller, then on the plant: the command is
   held constant (zero-order hold) over [t_k, t_k + dt].

This is the sampled-data loop of :func:`toolbox.sim.simulate.simulate_sampled`:
no delay. With ``coupling="delayed"`` the plant holds over [t_k, t_k + dt]
the command computed from the sample at t_{k-1} (the first one at t_0): a
one-step delay, as a Jacobi-type exchange of outputs gives, which can
destabilise a loop that is stable without it.

The map file (TOML) connects variables by name, with ``value = sign * scale *
source + offset``::

    [to_controller]              # controller input = f(plant output)
    x   = "pos_north"            # a plain rename
    phi = { from = "roll_deg", scale = 0.017453292519943295 }
    [to_plant]                   # plant input = f(controller output)
    omega_1 = { from = "rotor_rpm_1", scale = 0.10471975511965977 }
    [plant.parameters]           # set before initialisation
    mass = 0.6
    [plant.start]                # start values (states, inputs, parameters)
    z = -1.0
    [plant.inputs]               # constant inputs (disturbances, ...)
    d_z = 0.0
    [controller.parameters]
    integral = true
    [setpoint]                   # constant references x_ref, y_ref, z_ref, psi_ref
    z_ref = 0.0

Whatever the map leaves out is connected by name: a controller input from
the plant output of the same name, a plant input from the controller output
of the same name. All 12 measured states of the controller must end up
connected; a plant input left unconnected keeps its start value and is
listed in the result's ``meta``.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from operator import itemgetter
from pathlib import Path
from typing import Any

import numpy as np

from fmu_qpid.artifacts import validate as val
from fmu_qpid.artifacts.baseline import Baseline, implicit_design
from fmu_qpid.artifacts.certificate import check_certificate, require_certificate
from fmu_qpid.artifacts.design import Design
from fmu_qpid.artifacts.resolve import builtin_names, resolve
from fmu_qpid.errors import QpidError
from fmu_qpid.params import INPUT_NAMES, SECTION7_DISTURBANCE, SECTION7_SIGMA0, STATE_NAMES
from fmu_qpid.fmu.slave import ControllerAdapter

from toolbox.sim.hold import flyable
from toolbox.sim.result import Result, sample_count
from toolbox.fmi.plant_fmu import MAX_STEP_NAME
from toolbox.design.spec import read_toml

COUPLINGS = ("feedthrough", "delayed")


class CosimError(QpidError, RuntimeError):
    """A component failed during the co-simulation (a result that does not hold: exit 1)."""


class CosimSetupError(CosimError, ValueError):
    """The co-simulation cannot start: a component cannot be opened, or the map does not
    fit the components (bad input: exit 2)."""


# -- the map file ---------------------------------------------------------------
@dataclass(frozen=True)
class Connection:
    """target = sign * scale * source + offset."""

    source: str
    target: str
    scale: float = 1.0
    offset: float = 0.0
    sign: float = 1.0

    @property
    def gain(self) -> float:
        """sign * scale, the factor on the source."""
        return self.sign * self.scale

    @property
    def identity(self) -> bool:
        """Whether the connection passes the source on unchanged (gain 1, offset 0)."""
        return self.gain == 1.0 and self.offset == 0.0


@dataclass(frozen=True)
class CosimMap:
    """What a map file says (module docstring): the connections controller input <- plant
    output (``to_controller``) and plant input <- controller output (``to_plant``), the
    plant's parameters, start values and constant inputs, the controller's parameters
    and the constant setpoint (x_ref, y_ref, z_ref in m, psi_ref in rad); ``source``
    names where it came from, for messages."""

    to_controller: tuple[Connection, ...] = ()
    to_plant: tuple[Connection, ...] = ()
    plant_parameters: Mapping[str, Any] = field(default_factory=dict)
    plant_start: Mapping[str, Any] = field(default_factory=dict)
    plant_inputs: Mapping[str, float] = field(default_factory=dict)
    controller_parameters: Mapping[str, Any] = field(default_factory=dict)
    setpoint: Mapping[str, float] = field(default_factory=dict)
    source: str = "default (same names)"

    @classmethod
    def from_toml(cls, path: str | Path) -> CosimMap:
        """A map file (TOML); InputError naming the file, the table, the key and the value."""
        return cls.from_dict(read_toml(path, "map file"), where=f"map file {str(path)!r}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "map") -> CosimMap:
        """A map from the tables of a map file (module docstring); InputError naming
        ``where``, the table, the key and the value for an unknown table or key or a
        value of the wrong type."""
        data = val.table(data, "map", where)
        val.known_keys(data, ("to_controller", "to_plant", "plant", "controller", "setpoint"),
                       where)
        plant = dict(val.table(data.get("plant", {}), "[plant]", where))
        val.known_keys(plant, ("parameters", "start", "inputs"), f"{where} [plant]")
        ctrl = dict(val.table(data.get("controller", {}), "[controller]", where))
        val.known_keys(ctrl, ("parameters",), f"{where} [controller]")
        return cls(
            to_controller=_connections(data.get("to_controller", {}), "to_controller", where),
            to_plant=_connections(data.get("to_plant", {}), "to_plant", where),
            plant_parameters=_scalars(plant.get("parameters", {}), "plant.parameters", where),
            plant_start=_scalars(plant.get("start", {}), "plant.start", where),
            plant_inputs=_scalars(plant.get("inputs", {}), "plant.inputs", where, real=True),
            controller_parameters=_scalars(ctrl.get("parameters", {}), "controller.parameters",
                                           where),
            setpoint=_scalars(data.get("setpoint", {}), "setpoint", where, real=True),
            source=where)


def _scalars(table: Any, name: str, where: str, real: bool = False) -> dict[str, Any]:
    """name = value pairs; ``real``: finite numbers only, else also Booleans and strings
    (each value is checked against the variable's FMI type before the first step)."""
    table = val.table(table, f"[{name}]", where)
    out = {}
    for k, v in table.items():
        if real or not isinstance(v, (bool, str)):
            v = val.real(v, f"{name}.{k}", where,
                         expected="a finite number" + ("" if real else ", a Boolean or a string"))
        out[k] = v
    return out


def _connections(table: Any, name: str, where: str) -> tuple[Connection, ...]:
    table = val.table(table, f"[{name}]", where)
    out = []
    for target, spec in table.items():
        if isinstance(spec, str):
            spec = {"from": spec}
        if not isinstance(spec, Mapping) or not isinstance(spec.get("from"), str):
            raise val.fail(where, f"{name}.{target}", spec, "a source name or { from = NAME, "
                           "scale = .., offset = .., sign = +1|-1 }")
        val.known_keys(spec, ("from", "scale", "offset", "sign"), f"{where} {name}.{target}")
        vals = {key: val.real(spec[key], f"{name}.{target}.{key}", where)
                for key in ("scale", "offset", "sign") if key in spec}
        if vals.get("sign", 1.0) not in (1.0, -1.0):
            raise val.fail(where, f"{name}.{target}.sign", spec["sign"], "+1 or -1")
        if vals.get("scale", 1.0) == 0.0:
            raise val.fail(where, f"{name}.{target}.scale", spec["scale"], "a scale != 0")
        out.append(Connection(spec["from"], str(target), **vals))
    return tuple(out)


# -- components -------------------------------------------------------------------
@dataclass(frozen=True)
class Var:
    """A variable of a component: FMI causality and type, unit and declared min/max."""

    name: str
    causality: str
    type: str
    unit: str | None = None
    min: float | None = None
    max: float | None = None
    choices: tuple[str, ...] | None = None    # the accepted values of a String, if known


#: the largest magnitude of a setpoint the map may give (m for x_ref, y_ref, z_ref; rad
#: for psi_ref: one turn either way): beyond it the reference is not a flight but a typo
SETPOINT_BOUNDS = {"x_ref": 1e4, "y_ref": 1e4, "z_ref": 1e4, "psi_ref": 2 * 3.141592653589793}


class Component:
    """A co-simulation component with variables addressed by name."""

    kind = "component"
    variables: dict[str, Var]

    def names(self, causality: str) -> list[str]:
        """The names of the variables of one causality ("input", "output", "parameter",
        ...), in the component's order."""
        return [n for n, v in self.variables.items() if v.causality == causality]

    def describe(self, causality: str) -> str:
        """Those names as one comma-separated string ("(none)" if there are none)."""
        names = self.names(causality)
        return ", ".join(names) if names else "(none)"


# fmpy's C logger proxy (which formats the variadic FMI log messages) keeps ONE
# Python logger per process, in a static variable: whoever calls addLoggerProxy
# last owns it, and if that ctypes callback is freed the next message from any
# FMU crashes the process. So this module installs one logger, kept for the
# life of the process, and routes messages by componentEnvironment.
_LOG_SINKS: dict[int, list[str]] = {}
_ERRORS: dict[int, int] = {}         # errors logged, by componentEnvironment
_LOGGER: Any = None
_NEXT_ENV = iter(range(1, 1 << 62))


def _dispatch_log(env, instance_name, status, category, message) -> None:
    sink = _LOG_SINKS.get(env or 0)
    if sink is None:  # an FMU instantiated with someone else's callbacks: fmpy's default
        from fmpy.fmi1 import printLogMessage
        printLogMessage(env, instance_name, status, category, message)
    else:
        sink.append(message.decode("utf-8", "replace") if message else "")
        if status is not None and status >= 3:          # fmi2Error, fmi2Fatal
            _ERRORS[env or 0] = _ERRORS.get(env or 0, 0) + 1


def _callbacks_for(sink: list[str]):
    """fmi2 callbacks whose log messages land in ``sink`` (formatted by fmpy's proxy)."""
    from ctypes import byref

    from fmpy.fmi2 import (
        calloc,
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackFunctions,
        fmi2CallbackLoggerTYPE,
        free,
    )
    global _LOGGER
    if _LOGGER is None:
        _LOGGER = fmi2CallbackLoggerTYPE(_dispatch_log)
    cb = fmi2CallbackFunctions()
    cb.logger = _LOGGER
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    env = next(_NEXT_ENV)
    cb.componentEnvironment = env
    _LOG_SINKS[env] = sink
    try:
        from fmpy.logging import addLoggerProxy
        addLoggerProxy(byref(cb))   # sets the proxy's one logger to _LOGGER (immortal)
    except (ImportError, OSError, AttributeError):  # no proxy: messages arrive unformatted
        pass
    return cb


class FMUComponent(Component):
    """An FMI 2.0 co-simulation FMU through fmpy's ``FMU2Slave``."""

    kind = "FMU"

    def __init__(self, path: str | Path, instance_name: str) -> None:
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        self.path = Path(path)
        if not self.path.is_file():
            raise CosimSetupError(f"{instance_name}: no FMU at {str(self.path)!r}")
        try:
            md = read_model_description(str(self.path))
        except Exception as exc:  # noqa: BLE001 - not a zip, no or broken modelDescription.xml
            raise CosimSetupError(f"{instance_name}: {str(self.path)!r} is not a readable FMU "
                                  f"({type(exc).__name__}: {exc})") from None
        if md.fmiVersion != "2.0" or md.coSimulation is None:
            raise CosimSetupError(
                f"{self.path.name}: expected an FMI 2.0 co-simulation FMU, found "
                f"FMI {md.fmiVersion} without co-simulation" if md.coSimulation is None else
                f"{self.path.name}: expected FMI 2.0, found FMI {md.fmiVersion}")
        self.md = md
        def bound(v, key):
            b = getattr(v, key, None)
            return None if b in (None, "") else float(b)
        self.variables = {v.name: Var(v.name, v.causality, v.type, v.unit or v.declaredType and
                                      getattr(v.declaredType, "unit", None),
                                      bound(v, "min"), bound(v, "max"))
                          for v in md.modelVariables}
        self._vr = {v.name: v.valueReference for v in md.modelVariables}
        self.messages: list[str] = []
        self.instance_name = instance_name
        self._alive = False
        # the extracted FMU is ours to remove (close(), or here if it cannot start)
        self._unzip = tempfile.mkdtemp(prefix=f"qpid_{instance_name}_")
        try:
            extract(str(self.path), unzipdir=self._unzip)
            self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=self._unzip,
                                 modelIdentifier=md.coSimulation.modelIdentifier,
                                 instanceName=instance_name)
            self._callbacks = _callbacks_for(self.messages)
            self.fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        except BaseException as exc:
            shutil.rmtree(self._unzip, ignore_errors=True)
            if isinstance(exc, Exception):
                logged = "; ".join(m for m in self.messages[-5:] if m)
                raise CosimSetupError(f"{instance_name} ({self.path.name}) cannot be "
                                      f"instantiated: {exc}" + (f" — {logged}" if logged else "")
                                      ) from None
            raise
        self._alive = True

    def _error(self, what: str, status: int | None) -> CosimError:
        """The error of an FMI call that returned ``status``, with the FMU's last messages."""
        label = {2: "discard", 3: "error", 4: "fatal"}.get(status, str(status))
        logged = "; ".join(m for m in self.messages[-5:] if m)
        return CosimError(f"{self.instance_name} ({self.path.name}): {what} returned {label}"
                          + (f" — {logged}" if logged else ""))

    def _call(self, what: str, fn, *args):
        try:
            return fn(*args)
        except Exception as exc:  # fmpy raises FMICallException on status > warning
            raise self._error(what, getattr(exc, "status", None)) from exc

    def setup(self, start_time: float, parameters: Mapping[str, Any],
              stop_time: float | None = None) -> None:
        """setupExperiment, the parameters and start values, initialisation. An error the
        FMU logs meanwhile (a PythonFMU can only log a refused value, its call returns OK)
        stops the co-simulation before the first step."""
        env = self._callbacks.componentEnvironment
        before, seen = _ERRORS.get(env, 0), len(self.messages)
        self._call("setupExperiment", lambda: self.fmu.setupExperiment(startTime=start_time,
                                                                         stopTime=stop_time))
        self.set_many(parameters)
        self._call("enterInitializationMode", self.fmu.enterInitializationMode)
        self._call("exitInitializationMode", self.fmu.exitInitializationMode)
        if _ERRORS.get(env, 0) > before:
            logged = "; ".join(m for m in self.messages[seen:] if m)
            raise CosimSetupError(f"{self.instance_name} ({self.path.name}) logged errors while "
                                  f"it was set up: {logged}")

    def set_many(self, values: Mapping[str, Any]) -> None:
        """Set variables by name: the Real, Boolean and Integer ones with one call per type,
        the String ones with setString; CosimError (with the FMU's last messages) if
        the FMU refuses."""
        names = [n for n in values if self.variables[n].type != "String"]
        if names:
            self.writer(names)([values[n] for n in names])
        strings = [n for n in values if self.variables[n].type == "String"]
        if strings:
            self._call("setString", self.fmu.setString, [self._vr[n] for n in strings],
                       [str(values[n]) for n in strings])   # (fmpy encodes them)

    def get_many(self, names: Iterable[str]) -> dict[str, float]:
        """The values of ``names`` as ``{name: float}`` (Booleans and Integers as floats)."""
        names = list(names)
        return dict(zip(names, self.reader(names)()))

    def do_step(self, t: float, h: float) -> None:
        """fmi2DoStep from t over h (s); CosimError if the FMU returns discard, error or
        fatal."""
        self.stepper()(t, h)

    # -- the hot path: raw FMI calls on arrays allocated once ------------------------
    def _fail(self, what: str, status: int) -> None:
        raise self._error(what, status)

    def _groups(self, names: list[str]):
        from ctypes import c_double, c_int, c_uint

        groups = []
        for kinds, ctype, fn in ((("Real",), c_double, "Real"), (("Boolean",), c_int, "Boolean"),
                                 (("Integer", "Enumeration"), c_int, "Integer")):
            pos = [i for i, n in enumerate(names) if self.variables[n].type in kinds]
            if pos:
                vrs = (c_uint * len(pos))(*(self._vr[names[i]] for i in pos))
                groups.append((fn, pos, vrs, (ctype * len(pos))()))
        return groups

    def reader(self, names: list[str]):
        """A function returning the values of ``names`` (floats, in that order)."""
        comp, dll, fail = self.fmu.component, self.fmu.dll, self._fail
        groups = [(getattr(dll, f"fmi2Get{fn}"), f"get{fn}", pos, vrs, buf)
                  for fn, pos, vrs, buf in self._groups(list(names))]
        if [i for g in groups for i in g[2]] == list(range(len(names))):
            # consecutive blocks by type (all reals, or real outputs then Boolean flags)
            calls = [(f, what, len(pos), vrs, buf, what != "getReal")
                     for f, what, pos, vrs, buf in groups]

            def read_blocks() -> list[float]:
                out: list[float] = []
                for f, what, n, vrs, buf, integral in calls:
                    status = f(comp, vrs, n, buf)
                    if status > 1:
                        fail(what, status)
                    out += [float(v) for v in buf] if integral else buf[:]
                return out
            return read_blocks

        size = len(names)

        def read() -> list[float]:
            out = [0.0] * size
            for f, what, pos, vrs, buf in groups:
                status = f(comp, vrs, len(pos), buf)
                if status > 1:
                    fail(what, status)
                for j, i in enumerate(pos):
                    out[i] = float(buf[j])
            return out
        return read

    def writer(self, names: list[str]):
        """A function setting ``names`` to a sequence of values (in that order)."""
        comp, dll, fail = self.fmu.component, self.fmu.dll, self._fail
        groups = [(getattr(dll, f"fmi2Set{fn}"), f"set{fn}", pos, vrs, buf, fn != "Real")
                  for fn, pos, vrs, buf in self._groups(list(names))]

        if len(groups) == 1 and not groups[0][5] and groups[0][2] == list(range(len(names))):
            f, what, _, vrs, buf, _ = groups[0]
            n = len(names)

            def write_reals(values) -> None:
                buf[:] = values
                status = f(comp, vrs, n, buf)
                if status > 1:
                    fail(what, status)
            return write_reals

        def write(values) -> None:
            for f, what, pos, vrs, buf, integral in groups:
                if integral:
                    buf[:] = [int(round(values[i])) for i in pos]
                else:
                    buf[:] = [values[i] for i in pos]
                status = f(comp, vrs, len(pos), buf)
                if status > 1:
                    fail(what, status)
        return write

    def stepper(self):
        """A function (t, h) doing fmi2DoStep (noSetFMUStatePriorToCurrentPoint true): the
        raw call of the hot path; CosimError on discard, error or fatal."""
        comp, f, fail = self.fmu.component, self.fmu.dll.fmi2DoStep, self._fail

        def step(t: float, h: float) -> None:
            status = f(comp, t, h, 1)
            if status > 1:
                fail(f"doStep at t = {t:.9g} s (step {h:.6g} s)", status)
        return step

    def close(self) -> None:
        """Terminate and free the instance, then remove the extracted FMU."""
        if self._alive:
            self._alive = False
            try:
                self.fmu.terminate()
            except Exception:  # noqa: BLE001 - a failed FMU may refuse to terminate
                pass
            self.fmu.freeInstance()     # (also unloads the shared library)
            _LOG_SINKS.pop(self._callbacks.componentEnvironment, None)
            _ERRORS.pop(self._callbacks.componentEnvironment, None)
            shutil.rmtree(self._unzip, ignore_errors=True)


class AdapterComponent(Component):
    """The controller in-process: the same adapter the FMU runs (:class:`ControllerAdapter`,
    with the baseline interface, :data:`~fmu_qpid.fmu.slave.BASELINE`, for a baseline)."""

    kind = "in-process"

    def __init__(self, design: Design | Baseline, instance_name: str = "controller", *,
                 allow_uncertified: bool = False, kernel: bool = False) -> None:
        from fmu_qpid.fmu.slave import open_adapter

        if isinstance(design, Baseline) and design.kind == "implicit":
            design = implicit_design(design)
        if isinstance(design, Design):      # its certificate and sample-time tables, checked
            checked = check_certificate(design)
            if not allow_uncertified:
                require_certificate(checked)
            checked = flyable(checked)      # (once, scipy being at hand here)
            path = None
            if kernel:     # the compiled step of the design as flown (built on first use)
                from toolbox.compiled.codegen import kernel_path
                path = kernel_path(checked.design)
            a = ControllerAdapter(checked, allow_uncertified, kernel=path)
        else:
            a = open_adapter(design)
        if kernel and a.design is None:
            raise CosimSetupError(f"{instance_name}: --kernel compiles an implicit design; "
                                  f"baseline {a.baseline.name!r} runs in numpy")
        self.adapter = a
        self.instance_name = instance_name
        self.variables = {v.name: Var(v.name, v.causality, v.type, v.unit,
                                      choices=v.choices) for v in self.adapter.variables}

    def setup(self, start_time: float, parameters: Mapping[str, Any],
              stop_time: float | None = None) -> None:
        """setupExperiment at ``start_time`` (s), the parameters, then initialisation;
        CosimSetupError if the adapter refuses (``stop_time`` is not used)."""
        try:
            self.adapter.setup(start_time)
            self.set_many(parameters)
            self.adapter.enter_initialization()
            self.adapter.exit_initialization()
        except ValueError as exc:
            raise CosimSetupError(f"controller: {exc}") from None

    def set_many(self, values: Mapping[str, Any]) -> None:
        """Set inputs or parameters by name (:meth:`ControllerAdapter.set`)."""
        for n, v in values.items():
            self.adapter.set(n, v)

    def get_many(self, names: Iterable[str]) -> dict[str, float]:
        """The values of ``names`` as floats; CosimError with the adapter's messages if it
        logged any (e.g. an output that could not be evaluated)."""
        out = {n: float(self.adapter.get(n)) for n in names}
        if self.adapter.messages:
            self._raise_messages()
        return out

    def _raise_messages(self) -> None:
        raise CosimError("controller: " + "; ".join(m for _, m in self.adapter.drain_messages()))

    def reader(self, names: list[str]):
        """A function returning the values of ``names`` (floats, in that order; a fast path
        for the whole list of outputs); CosimError with the adapter's messages if it
        logged any."""
        a = self.adapter
        if list(names) == [v.name for v in a.variables if v.causality == "output"]:
            def read_outputs() -> list[float]:
                out = a.real_outputs() + [float(b) for b in a.boolean_outputs()]
                if a.messages:
                    self._raise_messages()
                return out
            return read_outputs
        return lambda: list(self.get_many(names).values())

    def writer(self, names: list[str]):
        """A function setting ``names`` to a sequence of values (in that order): inputs
        through the adapter's ``set_inputs``, anything else by name."""
        a = self.adapter
        vrs = [a.index[n] for n in names]
        if all(a.variables[vr].causality == "input" for vr in vrs):
            return lambda values: a.set_inputs(vrs, values)
        return lambda values: self.set_many(dict(zip(names, values)))

    def stepper(self):
        """:meth:`do_step` itself (in process there is no faster call)."""
        return self.do_step

    def do_step(self, t: float, h: float) -> None:
        """The adapter's doStep from t over h (s); CosimError with its messages if it
        refuses the step."""
        if not self.adapter.do_step(t, h):
            raise CosimError("controller: doStep at t = {:.9g} s refused — {}".format(
                t, "; ".join(m for _, m in self.adapter.drain_messages())))

    def close(self) -> None:
        """Nothing to release: the adapter lives in this process."""
        pass


class DescribedFMU(Component):
    """An FMU's variables from its model description alone (nothing is loaded): for
    checking a map and writing a host's configuration."""

    kind = "FMU"

    def __init__(self, path: str | Path, instance_name: str) -> None:
        from fmpy import read_model_description

        self.path = Path(path)
        try:
            self.md = read_model_description(str(self.path))
        except Exception as exc:  # noqa: BLE001 - not a zip, no or broken modelDescription.xml
            raise CosimSetupError(f"{instance_name}: {str(self.path)!r} is not a readable FMU "
                                  f"({type(exc).__name__}: {exc})") from None
        self.instance_name = instance_name
        self.variables = {v.name: Var(v.name, v.causality, v.type, v.unit)
                          for v in self.md.modelVariables}
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}


def write_host_config(controller: str | Path, plant: str | Path, folder: str | Path, *,
                      t_end: float, dt: float, cosim_map: CosimMap | str | Path | None = None,
                      t_start: float = 0.0,
                      controller_parameters: Mapping[str, Any] | None = None) -> Path:
    """Extract two FMI 2.0 co-simulation FMUs into ``folder`` and write ``folder/host.cfg``
    for the C host ``examples/c_host/cosim_host.c``: the same wiring (the map, completed by
    name, checked), start values, parameters (``controller_parameters`` over the map's, as
    :func:`cosimulate`), constant inputs, setpoint and steps as :func:`cosimulate`, so the
    host's CSV (time, the 12 states as the controller received them, the controller's
    outputs) is comparable with its result. Returns the path."""
    from fmpy import extract

    folder = Path(folder)
    n = int(round((t_end - t_start) / dt))
    ctrl, plnt = DescribedFMU(controller, "controller"), DescribedFMU(plant, "plant")
    if isinstance(cosim_map, (str, Path)):
        cosim_map = CosimMap.from_toml(cosim_map)
    m = default_map(plnt, ctrl, cosim_map)
    if controller_parameters:
        m = replace(m, controller_parameters={**m.controller_parameters,
                                              **controller_parameters})
    problems = check_wiring(m, plnt, ctrl)
    if problems:
        raise CosimSetupError("the co-simulation cannot start:\n  - " + "\n  - ".join(problems))
    lines = [f"# written by toolbox.fmi.cosim.write_host_config ({m.source})"]
    for role, comp in (("controller", ctrl), ("plant", plnt)):
        unzip = folder / role
        extract(str(comp.path), unzipdir=str(unzip))
        lib = unzip / "binaries" / "linux64" / f"{comp.md.coSimulation.modelIdentifier}.so"
        if any(c.isspace() for c in str(lib)):
            raise CosimSetupError(f"host configuration: {str(lib)!r} contains white space")
        lines.append(f"fmu {role} {lib} {comp.md.guid} {(unzip / 'resources').as_uri()}")
    lines.append(f"time {t_start!r} {dt!r} {n}")
    for comp, role, values in ((plnt, "plant", {**m.plant_start, **m.plant_parameters,
                                                **m.plant_inputs}),
                               (ctrl, "controller", {**m.controller_parameters, **m.setpoint})):
        for name, value in values.items():
            kind = comp.variables[name].type
            if kind == "String":
                text = str(value)
                if not text or len(text) > 63 or any(c.isspace() for c in text):
                    raise CosimSetupError(f"host configuration: {role} String {name!r} = "
                                          f"{text!r}; the C host sets one word of at most 63 "
                                          "characters")
                lines.append(f"set {role} string {comp.vr[name]} {text}")
                continue
            if kind not in ("Real", "Boolean"):
                raise CosimSetupError(f"host configuration: {role} variable {name!r} is "
                                      f"{kind}; the C host sets Real, Boolean and String "
                                      "variables")
            lines.append(f"set {role} {'bool' if kind == 'Boolean' else 'real'} "
                         f"{comp.vr[name]} {float(value)!r}")
    sources = list(dict.fromkeys(c.source for c in m.to_controller))
    lines += [f"read_plant {plnt.vr[name]}" for name in sources]
    outputs = ctrl.names("output")
    reals = [x for x in outputs if ctrl.variables[x].type == "Real"]
    lines += [f"read_controller real {ctrl.vr[x]} {x}" for x in reals]
    lines += [f"read_controller bool {ctrl.vr[x]} {x}" for x in outputs
              if ctrl.variables[x].type == "Boolean"]
    targets = []
    for c in m.to_controller:
        targets.append(c.target)
        lines.append(f"to_controller {ctrl.vr[c.target]} {sources.index(c.source)} "
                     f"{c.gain!r} {c.offset!r} {c.target}")
    for c in m.to_plant:
        if c.source not in reals:
            raise CosimSetupError(f"host configuration: plant input {c.target!r} is driven by "
                                  f"{c.source!r}; the C host drives plant inputs from Real "
                                  "controller outputs")
        lines.append(f"to_plant {plnt.vr[c.target]} {reals.index(c.source)} {c.gain!r} "
                     f"{c.offset!r}")
    lines += [f"record_input {targets.index(x)}" for x in STATE_NAMES]
    cfg = folder / "host.cfg"
    from fmu_qpid.atomic import write_text

    write_text(cfg, "\n".join(lines) + "\n", "host configuration")
    return cfg


def open_controller(spec: str | Path | Design | Baseline, allow_uncertified: bool = False,
                    kernel: bool = False) -> Component:
    """An FMU path (``*.fmu``), or in-process a design or baseline, a built-in name or a
    design or baseline JSON, resolved here once (``allow_uncertified`` flies a design whose
    certificate does not hold; ``kernel`` steps a design through its compiled kernel,
    :func:`toolbox.compiled.codegen.kernel_path`); CosimSetupError for anything else."""
    if isinstance(spec, (Design, Baseline)):
        return AdapterComponent(spec, allow_uncertified=allow_uncertified, kernel=kernel)
    s = str(spec)
    if s.endswith(".fmu"):
        if kernel:
            raise CosimSetupError(f"--controller {s!r}: --kernel applies to an in-process "
                                  "controller (a design name or JSON); an FMU brings its own code")
        return FMUComponent(s, "controller")
    if s in builtin_names() or s.endswith(".json"):
        if s.endswith(".json") and Path(s).exists():
            val.regular_file(s, "controller file")  # (a directory or a FIFO: says which)
        try:
            return AdapterComponent(resolve(s), allow_uncertified=allow_uncertified,
                                    kernel=kernel)
        except ValueError as exc:
            raise CosimSetupError(f"--controller {s!r}: {exc}") from None
    raise CosimSetupError(f"--controller {s!r}: expected a .fmu, a design or baseline .json or "
                          f"a built-in controller ({', '.join(builtin_names())})")


# -- checking the wiring ------------------------------------------------------------
def section7_map(dt: float, substeps: int = 4) -> CosimMap:
    """The map of Section 7's run on the project's plant FMU (names as the controller's):
    the plant starts at sigma_0, its inputs ``d_<input>`` hold the constant d (units of
    ubar), and its RK4 step is dt/substeps (s), as :func:`toolbox.sim.simulate.simulate_sampled`
    integrates; ``examples/maps/quadrotor.toml`` is this map at dt = 1 ms as a file."""
    dt = val.positive(dt, "dt", "section7_map")
    return CosimMap.from_dict({"plant": {
        "start": {f"{n}_start": v for n, v in zip(STATE_NAMES, SECTION7_SIGMA0) if v},
        "parameters": {MAX_STEP_NAME: dt / substeps},
        "inputs": {f"d_{n}": v for n, v in zip(INPUT_NAMES, SECTION7_DISTURBANCE)}}},
        where="section7_map")


def default_map(plant: Component, controller: Component,
                given: CosimMap | None = None) -> CosimMap:
    """Complete ``given`` (or an empty map) with same-named connections.

    A controller input that no connection targets is fed from the plant
    output of the same name, if there is one; a plant input that is neither
    targeted nor set constant is fed from the controller output of the same
    name, if there is one.
    """
    m = given if given is not None else CosimMap()
    p_out, c_out = set(plant.names("output")), set(controller.names("output"))
    have_c = {c.target for c in m.to_controller} | set(m.setpoint)
    have_p = {c.target for c in m.to_plant} | set(m.plant_inputs)
    to_c = m.to_controller + tuple(Connection(n, n) for n in controller.names("input")
                                   if n not in have_c and n in p_out)
    to_p = m.to_plant + tuple(Connection(n, n) for n in plant.names("input")
                              if n not in have_p and n in c_out)
    return replace(m, to_controller=to_c, to_plant=to_p)


def check_wiring(m: CosimMap, plant: Component, controller: Component) -> list[str]:
    """Every problem of the map against the two components (empty: ready to run)."""
    problems = []

    def need(comp: Component, name: str, causalities: tuple[str, ...], role: str, what: str):
        v = comp.variables.get(name)
        if v is None:
            problems.append(f"{role}: {what} {name!r} does not exist; the {role} has "
                            f"{'/'.join(causalities)}s: "
                            + "; ".join(comp.describe(c) for c in causalities))
        elif v.causality not in causalities:
            problems.append(f"{role}: {what} {name!r} has causality {v.causality!r}; expected "
                            f"{' or '.join(causalities)} (the {role} has "
                            f"{causalities[0]}s: {comp.describe(causalities[0])})")

    for c in m.to_controller:
        need(plant, c.source, ("output", "local"), "plant", "source")
        need(controller, c.target, ("input",), "controller", "target")
    for c in m.to_plant:
        need(controller, c.source, ("output",), "controller", "source")
        need(plant, c.target, ("input",), "plant", "target")
    for table, conns, src, dst in (("to_controller", m.to_controller, plant, controller),
                                   ("to_plant", m.to_plant, controller, plant)):
        for c in conns:
            a, b = src.variables.get(c.source), dst.variables.get(c.target)
            if a is None or b is None:
                continue                   # (reported above)
            numeric = ("Real", "Integer", "Enumeration")
            if not (a.type == b.type == "Boolean" and c.identity) and not (
                    a.type in numeric and b.type == "Real"):
                problems.append(
                    f"[{table}] {c.target} = {c.source!r}: the {a.type} {c.source!r} cannot "
                    f"drive the {b.type} input {c.target!r}"
                    + (" (a connection value = sign * scale * source + offset is Real; a "
                       "Boolean only drives a Boolean, unscaled)" if "Boolean" in (a.type, b.type)
                       or c.identity is False else ""))
    for targets, role in ((m.to_controller, "controller"), (m.to_plant, "plant")):
        seen = [c.target for c in targets]
        dup = sorted({t for t in seen if seen.count(t) > 1})
        if dup:
            problems.append(f"{role} input(s) {dup} are driven by more than one connection")
    for name in m.plant_parameters:
        need(plant, name, ("parameter",), "plant", "parameter")
    twice = sorted(set(m.plant_parameters) & set(m.plant_start))
    if twice:
        problems.append(f"plant variable(s) {twice} set in both [plant.parameters] and "
                        "[plant.start]; set each once")
    for name in m.plant_start:
        if name not in plant.variables:
            problems.append(f"plant: start value for {name!r}, which does not exist "
                            f"(plant variables: {', '.join(plant.variables)})")
    for name in m.plant_inputs:
        need(plant, name, ("input",), "plant", "constant input")
        if name in {c.target for c in m.to_plant}:
            problems.append(f"plant input {name!r} is both connected and set constant")
    for table, what, comp, role in (
            (m.plant_parameters, "plant.parameters", plant, "plant"),
            (m.plant_start, "plant.start", plant, "plant"),
            (m.plant_inputs, "plant.inputs", plant, "plant"),
            (m.controller_parameters, "controller.parameters", controller, "controller")):
        for name, value in table.items():
            v = comp.variables.get(name)
            if v is not None and not _fits(v.type, value):
                problems.append(f"{what}.{name} = {value!r} does not fit the {role}'s {v.type} "
                                f"variable {name!r}")
            elif v is not None and v.choices is not None and value not in v.choices:
                problems.append(f"{what}.{name} = {value!r}: expected one of "
                                f"{', '.join(map(repr, v.choices))}")
            elif v is not None and val.is_number(value) and not (
                    (v.min is None or value >= v.min) and (v.max is None or value <= v.max)):
                rng = (f"[{v.min:g}, {v.max:g}]" if v.min is not None and v.max is not None
                       else f">= {v.min:g}" if v.min is not None else f"<= {v.max:g}")
                problems.append(f"{what}.{name} = {value!r} lies outside the {role}'s declared "
                                f"range {rng} of {name!r}")
    for name in m.controller_parameters:
        need(controller, name, ("parameter",), "controller", "parameter")
    connected = {c.target: c.source for c in m.to_controller}
    for name, value in m.setpoint.items():
        if name not in SETPOINT_BOUNDS:
            problems.append(f"setpoint.{name}: expected one of {list(SETPOINT_BOUNDS)}")
            continue
        need(controller, name, ("input",), "controller", "setpoint")
        if name in connected:
            problems.append(f"setpoint.{name} = {value!r} and [to_controller] {name} = "
                            f"{connected[name]!r} both drive the controller input {name!r} (the "
                            "connection would overwrite the setpoint at every step); set it once")
        unit = "rad" if name == "psi_ref" else "m"
        bound = SETPOINT_BOUNDS[name]
        if not abs(value) <= bound:
            problems.append(f"setpoint.{name} = {value!r}: expected a reference within "
                            f"[-{bound:g}, {bound:g}] {unit}")
            continue
        for v, whose in ((controller.variables.get(name), f"controller input {name!r}"),
                         (plant.variables.get(name[:-4]), f"plant output {name[:-4]!r}")):
            if v is not None and not ((v.min is None or value >= v.min)
                                      and (v.max is None or value <= v.max)):
                problems.append(f"setpoint.{name} = {value!r} lies outside the declared range "
                                f"[{v.min if v.min is not None else '-inf'}, "
                                f"{v.max if v.max is not None else 'inf'}] of the {whose}")
    connected = {c.target for c in m.to_controller}
    missing = [n for n in STATE_NAMES if n not in connected]
    if missing:
        problems.append(
            f"controller inputs not connected: {', '.join(missing)} (all 12 measured states are "
            f"required); the plant has outputs: {plant.describe('output')} — add them to "
            "[to_controller] in a map file")
    if not m.to_plant:
        problems.append("nothing drives the plant: no controller output is connected to a plant "
                        f"input (controller outputs: {controller.describe('output')}; plant "
                        f"inputs: {plant.describe('input')}) — add [to_plant] to a map file")
    return problems


def _fits(kind: str, value: Any) -> bool:
    """Whether a map value can be set into an FMI variable of type ``kind`` as it is
    (no coercion: a Boolean needs true or false, a Real a number, a String a string)."""
    if kind == "String":
        return isinstance(value, str)
    if kind == "Boolean":
        return isinstance(value, bool)
    if kind in ("Integer", "Enumeration"):
        return val.is_number(value) and float(value).is_integer()
    return val.is_number(value)


# -- the master -----------------------------------------------------------------------
def cosimulate(controller: str | Path | Design | Baseline | Component, plant: str | Path | Component, *,
               t_end: float, dt: float, cosim_map: CosimMap | str | Path | None = None,
               t_start: float = 0.0, coupling: str = "feedthrough",
               allow_uncertified: bool = False,
               controller_parameters: Mapping[str, Any] | None = None,
               kernel: bool = False) -> Result:
    """Fixed-step co-simulation of a controller and a plant (timing in the module doc).

    ``allow_uncertified`` flies an in-process design whose certificate does not
    hold (an FMU decides that when it is built); ``meta["certified"]`` says
    which it was. ``controller_parameters`` are set over the map's
    ``[controller.parameters]`` (e.g. ``{"discretization": "semi_implicit",
    "sample_time": dt}``). ``kernel`` steps an in-process design through its
    compiled kernel (built on first use into the user's cache folder).

    Returns a :class:`toolbox.sim.result.Result` sampled at the communication
    points: the 12 states as the controller received them (canonical names),
    the controller's outputs, and the plant's outputs (``plant.NAME`` when the
    name is taken). Raises :class:`CosimError` before the first step when the
    wiring is wrong, and with the time and status when a component fails.
    """
    where = "cosimulate"
    val.text(coupling, "coupling", where, choices=COUPLINGS)
    dt = val.positive(dt, "dt", where)
    t_start = val.real(t_start, "t_start", where)
    t_end = val.real(t_end, "t_end", where, lo=t_start, lo_open=True,
                     expected=f"a finite time after t_start = {t_start:g}")
    n = sample_count(t_end, dt, where, t_start)
    owned = []
    try:
        ctrl = (controller if isinstance(controller, Component)
                else open_controller(controller, allow_uncertified, kernel))
        if ctrl is not controller:
            owned.append(ctrl)
        plnt = plant if isinstance(plant, Component) else FMUComponent(plant, "plant")
        if plnt is not plant:
            owned.append(plnt)
        if cosim_map is None or isinstance(cosim_map, CosimMap):
            m = default_map(plnt, ctrl, cosim_map)
        else:
            m = default_map(plnt, ctrl, CosimMap.from_toml(cosim_map))
        if controller_parameters:
            m = replace(m, controller_parameters={**m.controller_parameters,
                                                  **controller_parameters})
        problems = check_wiring(m, plnt, ctrl)
        if problems:
            raise CosimSetupError(f"the co-simulation cannot start ({m.source}):\n  - "
                                  + "\n  - ".join(problems))
        return _run(m, ctrl, plnt, t_start, dt, n, coupling)
    finally:
        for comp in owned:
            comp.close()


def _affine(connections: list[Connection], sources: list[str]):
    """values -> [gain * values[source] + offset, ...]; a plain gather for identities."""
    idx = [sources.index(c.source) for c in connections]
    if all(c.identity for c in connections):
        return itemgetter(*idx) if len(idx) > 1 else (lambda v, i=idx[0]: (v[i],))
    terms = [(c.gain, i, c.offset) for c, i in zip(connections, idx)]
    return lambda v: [g * v[i] + b for g, i, b in terms]


def _run(m: CosimMap, ctrl: Component, plant: Component, t0: float, dt: float, n: int,
         coupling: str) -> Result:
    wall = time.perf_counter()
    driven = {c.target for c in m.to_plant} | set(m.plant_inputs)
    unconnected = [p for p in plant.names("input") if p not in driven]
    for comp, values, tables in (
            (plant, {**m.plant_start, **m.plant_parameters, **m.plant_inputs},
             "[plant.start], [plant.parameters], [plant.inputs]"),
            (ctrl, dict(m.controller_parameters), "[controller.parameters]")):
        try:
            comp.setup(t0, values, t0 + n * dt)
        except CosimSetupError:
            raise
        except CosimError as exc:      # (a value the component refused: the map's)
            raise CosimSetupError(f"the co-simulation cannot start ({m.source}): {tables} "
                                  f"{sorted(values)}: {exc}") from None
    if "safe_dt" in ctrl.variables:     # the configuration's own, known after initialisation
        safe = ctrl.get_many(["safe_dt"])["safe_dt"]
        if safe <= 0:
            raise CosimSetupError(
                "the controller has no safe sample time for the parameters in force (the "
                "unsaturated law without a V floor: its gains grow like V^-r); set V_floor, "
                "the saturation, or discretization = \"semi_implicit\" with sample_time")
        if dt > safe * (1 + 1e-9):
            raise CosimSetupError(
                f"dt = {dt:.6g} s exceeds the controller's safe sample time {safe:.6g} s for "
                f"the parameters in force; the controller refuses it (choose dt <= {safe:.6g}"
                + (", or the semi-implicit law: --discretization semi_implicit, or "
                   "discretization = \"semi_implicit\" and sample_time in the map's "
                   "[controller.parameters]"
                   if m.controller_parameters.get("discretization", "explicit") == "explicit"
                   and "discretization" in ctrl.variables else "") + ")")
    if m.setpoint:
        ctrl.set_many(dict(m.setpoint))

    p_out = plant.names("output")
    c_out = ctrl.names("output")
    to_c, to_p = list(m.to_controller), list(m.to_plant)
    p_read = p_out + [x for x in dict.fromkeys(c.source for c in to_c) if x not in p_out]
    read_plant = plant.reader(p_read)
    write_ctrl = ctrl.writer([c.target for c in to_c])
    read_ctrl = ctrl.reader(c_out)
    write_plant = plant.writer([c.target for c in to_p])
    step_ctrl, step_plant = ctrl.stepper(), plant.stepper()
    # value = gain * source + offset, sources by position
    map_c = _affine(to_c, p_read)
    map_p = _affine(to_p, c_out)
    targets = [c.target for c in to_c]
    states_of = itemgetter(*(targets.index(x) for x in STATE_NAMES))

    same = {c.source for c in to_c if c.source == c.target and c.identity}
    p_rec = [i for i, x in enumerate(p_out) if x not in same]   # (no identical copies)
    names_c = list(STATE_NAMES) + list(c_out)
    names_p = [p_out[i] if p_out[i] not in names_c else f"plant.{p_out[i]}" for i in p_rec]
    recorded_of = (lambda y: ()) if not p_rec else (
        itemgetter(*p_rec) if len(p_rec) > 1 else (lambda y, i=p_rec[0]: (y[i],)))
    rows = []
    previous = None  # the command of sample k-1 (delayed coupling)
    for k in range(n + 1):
        t = t0 + k * dt
        y = read_plant()
        received = map_c(y)
        write_ctrl(received)
        u = read_ctrl()
        rows.append((*states_of(received), *u, *recorded_of(y)))
        if k == n:
            break
        held = previous if coupling == "delayed" and previous is not None else u
        previous = u
        write_plant(map_p(held))
        step_ctrl(t, dt)
        step_plant(t, dt)
    rows = np.array(rows, dtype=float)
    t = t0 + dt * np.arange(n + 1)
    signals = {name: rows[:, i] for i, name in enumerate(names_c + names_p)}
    certified = bool(signals["certified"][0]) if "certified" in signals else None
    meta = {"mode": "cosim", "dt": dt, "coupling": coupling, "certified": certified,
            "controller": getattr(ctrl, "path", None) and str(ctrl.path) or ctrl.kind,
            "plant": str(getattr(plant, "path", plant.kind)), "map": m.source,
            "unconnected_plant_inputs": unconnected,
            "wall_time_s": time.perf_counter() - wall}
    return Result(t, signals, meta)
