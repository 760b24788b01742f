"""The components of the co-simulation: :class:`Component` (variables addressed by name),
an FMI 2.0 co-simulation FMU through fmpy (:class:`FMUComponent`), the controller in-process
(:class:`AdapterComponent`), an FMU's variables from its model description alone
(:class:`DescribedFMU`) and :func:`open_controller`, which picks one for a controller."""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fmu_qpid.artifacts import validate as val
from fmu_qpid.artifacts.baseline import Baseline, implicit_design
from fmu_qpid.artifacts.certificate import check_certificate, require_certificate
from fmu_qpid.artifacts.design import Design
from fmu_qpid.artifacts.resolve import builtin_names, resolve
from fmu_qpid.fmu.slave import ControllerAdapter

from toolbox.sim.hold import flyable
from toolbox.fmi.cosim.errors import CosimError, CosimSetupError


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
        sink(status, message.decode("utf-8", "replace") if message else "")
        if status is not None and status >= 3:          # fmi2Error, fmi2Fatal
            _ERRORS[env or 0] = _ERRORS.get(env or 0, 0) + 1


def fmi2_callbacks(sink: Callable[[int, str], None]):
    """fmi2 callbacks (fmpy's ``fmi2CallbackFunctions``) whose log messages, formatted by
    fmpy's proxy, reach ``sink(status, text)``: for any in-process FMI 2 host of the
    project. Use it instead of a callback of one's own with ``addLoggerProxy``, whose one
    logger per process would be freed with it (the comment above); the sink stays
    registered under ``componentEnvironment`` until :func:`release_callbacks`."""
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


def release_callbacks(cb) -> None:
    """Forget the sink of callbacks made by :func:`fmi2_callbacks` (after freeInstance)."""
    _LOG_SINKS.pop(cb.componentEnvironment, None)
    _ERRORS.pop(cb.componentEnvironment, None)


def _callbacks_for(sink: list[str]):
    """fmi2 callbacks whose log messages land in ``sink`` (:func:`fmi2_callbacks`)."""
    return fmi2_callbacks(lambda status, text: sink.append(text))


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
            release_callbacks(self._callbacks)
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

