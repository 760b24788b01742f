"""The co-simulation face of a classical baseline (:mod:`fmu_qpid.baselines`).

:class:`BaselineAdapter` is :class:`fmu_qpid.fmu.slave.ControllerAdapter` (the same FMI
modes, strict setters, timing, FMU state and refusals) around an LTI or cascade
baseline. Its interface has the same inputs and command outputs as an implicit design's
(the 12 states, the setpoint; u1, the torques, the rotor speeds and thrusts,
``saturated``) and no certificate outputs at all: V, V_used, ``outside_certificate``
and ``certified`` belong to implicit designs only. It has no parameters; the calculated
parameter ``safe_dt`` is the baseline's safe sample time (its artifact's hover-loop
analysis), and a longer communication step is refused.

:func:`open_adapter` picks the adapter for an FMU's resources or a controller name. The
homogenised LQR is an implicit design: it gets the implicit adapter.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fmu_qpid.artifacts import validate as val
from fmu_qpid.artifacts.design import Design
from fmu_qpid.artifacts.resolve import load_baseline, resolve
from fmu_qpid.baselines import Baseline, BaselineState, implicit_design, load_controller
from fmu_qpid.controller import Command
from fmu_qpid.fmu.slave import (
    N_INPUTS,
    REAL_OUTPUTS,
    ControllerAdapter,
    Variable,
    input_variables,
)

#: The real outputs a baseline has (the implicit ones without V and V_used).
BASELINE_REAL_OUTPUTS = tuple(o for o in REAL_OUTPUTS if o[0] not in ("V", "V_used"))
BASELINE_BOOLEAN_OUTPUTS = (("saturated", "a rotor speed was clipped to its limits"),)


def baseline_variables() -> tuple[Variable, ...]:
    """A baseline's interface, in value-reference order."""
    out = input_variables("the controller's step")
    out += [Variable(n, "output", "Real", u, d) for n, u, d in BASELINE_REAL_OUTPUTS]
    out += [Variable(n, "output", "Boolean", None, d, "discrete")
            for n, d in BASELINE_BOOLEAN_OUTPUTS]
    out.append(Variable("safe_dt", "calculatedParameter", "Real", "s",
                        "the baseline's safe zero-order-hold period; longer steps are refused",
                        "fixed"))
    return tuple(out)


BASELINE_VARIABLES = baseline_variables()
_REAL_VR = range(N_INPUTS, N_INPUTS + len(BASELINE_REAL_OUTPUTS))
_BOOL_VR = range(_REAL_VR.stop, _REAL_VR.stop + len(BASELINE_BOOLEAN_OUTPUTS))


class BaselineAdapter(ControllerAdapter):
    """A baseline behind named variables, for co-simulation hosts (module docstring)."""

    def __init__(self, baseline: Baseline) -> None:     # noqa: D107
        if not isinstance(baseline, Baseline):
            raise val.fail("BaselineAdapter", "baseline", baseline,
                           "a Baseline (open_adapter resolves a name or path)")
        self.baseline = baseline
        if self.baseline.kind == "implicit":
            raise val.InputError(f"baseline {self.baseline.name!r} is an implicit design: "
                                 "use ControllerAdapter (open_adapter chooses)")
        self.design = None
        self.allow_uncertified = False
        self.variables = BASELINE_VARIABLES
        self.real_output_vr, self.boolean_output_vr = _REAL_VR, _BOOL_VR
        self.by_name = {v.name: v for v in self.variables}
        self.index = {v.name: i for i, v in enumerate(self.variables)}
        self._in = [0.0] * N_INPUTS
        self._out = [0.0] * len(BASELINE_REAL_OUTPUTS)
        self._flags = [False]
        self.parameters: dict[str, Any] = {}
        self.messages: list[tuple[str, str]] = []
        self.t = 0.0
        self.mode = "instantiated"
        self.controller = self._make_controller()
        self.certified = None
        self._k_thrust = self.controller.params.k_thrust
        self._committed = self.controller.state
        self._command: Command | None = None
        self._dirty = True
        self._reported = None
        self.fault = None
        self.safe_dt = self._safe_dt()
        self.fault = self._sample_time_fault

    @classmethod
    def from_resources(cls, resources: str | Path) -> BaselineAdapter:
        """The adapter of a controller FMU whose resources folder holds ``baseline.json``;
        FileNotFoundError if it does not."""
        path = Path(resources) / "baseline.json"
        if not path.is_file():
            raise FileNotFoundError(f"controller FMU resources have no baseline.json (looked in "
                                    f"{path})")
        return cls(load_baseline(path))

    def _make_controller(self):
        return load_controller(self.baseline)

    def _safe_dt(self) -> float:
        safe = self.controller.safe_dt
        self._sample_time_fault = None if safe > 0 else (
            f"baseline {self.baseline.name!r} has no safe sample time (its artifact's "
            "sample_time.safe_dt): every step is refused")
        return safe

    def _configuration(self) -> str:
        return f"baseline {self.baseline.name!r}"

    def _long_step_hint(self) -> str:
        return ""

    def _real_outputs(self, c: Command) -> list[float]:
        k = self._k_thrust
        w1, w2, w3, w4 = c.rotor_rpm
        return [c.u1, *c.tau, w1, w2, w3, w4, k * w1 * w1, k * w2 * w2, k * w3 * w3,
                k * w4 * w4]

    def _flags_of(self, c: Command) -> list[bool]:
        return [c.saturated]

    def _state_from_dict(self, d: Any, where: str) -> BaselineState:
        c = self.controller
        return BaselineState.from_dict(d, len(c.internal_names), c._n_memory, where=where)

    def _command_tuple(self) -> tuple:
        c = self._command
        return (c.t, list(c.ubar), c.u1, list(c.tau), list(c.rotor_rpm), c.saturated)

    def _command_from_list(self, c: Any, where: str) -> Command:
        if not (isinstance(c, (list, tuple)) and len(c) == 6):
            raise val.fail(where, "command", c, "the 6 fields of a baseline command")
        return Command(val.real(c[0], "t", where), val.vector(c[1], "ubar", where, 4),
                       val.real(c[2], "u1", where), val.vector(c[3], "tau", where, 3),
                       val.vector(c[4], "rotor_rpm", where, 4), None, None, None,
                       val.boolean(c[5], "saturated", where))


def open_adapter(source: str | Path | Design | Baseline, allow_uncertified: bool = False
                 ) -> ControllerAdapter:
    """The adapter for a controller: a built-in or baseline name, a JSON path (qpid.design/1
    or qpid.baseline/1), a Design or a Baseline, or an FMU's resources folder (which holds
    ``design.json`` or ``baseline.json``). A name or path is resolved here, once
    (:func:`fmu_qpid.artifacts.resolve.resolve`)."""
    if isinstance(source, (str, Path)) and Path(source).is_dir():
        if (Path(source) / "baseline.json").is_file():
            return BaselineAdapter.from_resources(source)
        return ControllerAdapter.from_resources(source)
    a = source if isinstance(source, (Design, Baseline)) else resolve(source)
    if isinstance(a, Baseline) and a.kind == "implicit":
        a = implicit_design(a)
    if isinstance(a, Design):
        return ControllerAdapter(a, allow_uncertified=allow_uncertified)
    return BaselineAdapter(a)


def resources_kind(resources: str | Path) -> str:
    """"baseline" or "implicit": which artifact an FMU's resources folder carries."""
    return "baseline" if (Path(resources) / "baseline.json").is_file() else "implicit"


__all__ = ["BaselineAdapter", "BASELINE_VARIABLES", "open_adapter", "baseline_variables",
           "resources_kind"]
