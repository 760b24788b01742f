"""The PythonFMU entry point of the controller FMU (``qpid build-fmu``).

Copied into the FMU's resources as ``QPID.py``; its class exposes
:class:`fmu_qpid.fmu.slave.ControllerAdapter` through PythonFMU's variables (implicit or
baseline interface), the controller read from ``resources/design.json`` (with
``resources/fmu.json``) or ``resources/baseline.json``. No exception leaves an FMI call:
a misuse is logged at error level and changes nothing, and the FMU's status layer
(``toolbox/compiled/c/pythonfmu_status.c``) answers such a call with fmi2Error.

What a host needs and how each misuse is answered: docs/cosim.md ("The controller FMU").
"""

import math

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real, String
from pythonfmu.enums import Fmi2Status

from fmu_qpid.fmu.slave import N_INPUTS, open_adapter

_CAUSALITY = {"input": Fmi2Causality.input, "output": Fmi2Causality.output,
              "parameter": Fmi2Causality.parameter,
              "calculatedParameter": Fmi2Causality.calculatedParameter}
_VARIABILITY = {"continuous": Fmi2Variability.continuous, "discrete": Fmi2Variability.discrete,
                "fixed": Fmi2Variability.fixed, "constant": Fmi2Variability.constant}
_STATUS = {"warning": Fmi2Status.warning, "error": Fmi2Status.error}


class QPID(Fmi2Slave):
    """The controller FMU's slave: the adapter :func:`fmu_qpid.fmu.slave.open_adapter`
    opens on the FMU's resources (the implicit interface for ``design.json``, the
    baseline's for ``baseline.json``), each of its variables registered with
    PythonFMU, and every FMI call guarded (module docstring)."""

    author = "fmu-qpid"
    description = ("Finite-time implicit PID controller of a quadrotor "
                   "(Wang, Polyakov, Zheng 2022), Eq. (30)/(53)")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # design.json (an implicit design) or baseline.json (a classical baseline)
        self.adapter = open_adapter(self.resources)
        self._all_real_outputs = list(self.adapter.real_output_vr)
        for v in self.adapter.variables:
            kind = {"Real": Real, "Boolean": Boolean, "String": String}[v.type]
            var = kind(v.name, causality=_CAUSALITY[v.causality],
                       variability=_VARIABILITY[v.variability],
                       description=v.description or None,
                       getter=lambda n=v.name: self.adapter.get(n),
                       setter=(None if v.causality in ("output", "calculatedParameter")
                               else (lambda value, n=v.name: self.adapter.set(n, value))))
            self.register_variable(var, nested=False)
        self._types = {i: v.type for i, v in enumerate(self.adapter.variables)}

    # -- messages and guarded calls ------------------------------------------------
    def _flush(self) -> None:
        for status, text in self.adapter.drain_messages():
            self.log(text, _STATUS.get(status, Fmi2Status.error))

    def _guard(self, call: str, fn, *args):
        """Run an FMI call; any exception is logged as an error (never raised). Returns
        (ok, result)."""
        try:
            out = fn(*args)
        except Exception as exc:  # noqa: BLE001 - an exception here would make the call fatal
            self.adapter.messages.append(("error", f"{call}: {exc}"))
            self._flush()
            return False, None
        if self.adapter.messages:
            self._flush()
        return True, out

    def _check_vrs(self, call: str, vrs, kind: str) -> bool:
        bad = [vr for vr in vrs if self._types.get(vr) != kind]
        if bad:
            self.adapter.messages.append((
                "error", f"{call}: value reference(s) {bad} are not {kind} variables of this "
                         f"FMU (it has {len(self._types)}: 0..{len(self._types) - 1})"))
            self._flush()
        return not bad

    # -- lifecycle -------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        """fmi2SetupExperiment: the start time (s) goes to the adapter; ``stop_time`` and
        ``tolerance`` are not used. A refused call is logged."""
        self._guard("setupExperiment", self.adapter.setup, start_time)

    def enter_initialization_mode(self):
        """fmi2EnterInitializationMode; a refused call is logged."""
        self._guard("enterInitializationMode", self.adapter.enter_initialization)

    def exit_initialization_mode(self):
        """fmi2ExitInitializationMode: the adapter builds the controller with the
        parameters as set and looks up that configuration's safe sample time."""
        # PythonFMU has no error return here; a fault makes every doStep refuse instead
        self._guard("exitInitializationMode", self.adapter.exit_initialization)

    def do_step(self, current_time, step_size):
        """fmi2DoStep: commit the sample at ``current_time`` (s) and advance by
        ``step_size`` (s). True if the adapter took the step; False (fmi2Discard, the
        reason logged) for a step longer than the safe sample time, a time that does not
        match the adapter's, non-finite inputs or a call out of order."""
        ok, out = self._guard("doStep", self.adapter.do_step, current_time, step_size)
        return bool(ok and out)

    def terminate(self):
        """fmi2Terminate: no more steps; a refused call is logged."""
        self._guard("terminate", self.adapter.terminate)

    # -- variables: the hot paths skip PythonFMU's per-variable lambdas (value
    # reference = position in ControllerAdapter.variables) -----------------------------
    def _check_settable(self, call: str, vrs) -> bool:
        fixed = [self.adapter.variables[vr].name for vr in vrs
                 if self.adapter.variables[vr].causality in ("output", "calculatedParameter")]
        if fixed:
            self.adapter.messages.append(("error", f"{call}: {fixed} cannot be set (outputs and "
                                                   "calculated parameters are computed)"))
            self._flush()
        return not fixed

    def set_real(self, vrs, values):
        """fmi2SetReal: inputs (value references 0..15: the 12 states and the setpoint,
        SI units) straight to the adapter, other Real variables (the parameters) through
        PythonFMU's setters; a reference that is not a settable Real is logged and
        nothing is set."""
        if vrs and max(vrs) < N_INPUTS and min(vrs) >= 0:
            ok, _ = self._guard("setReal", self.adapter.set_inputs, vrs, values)
            if ok and not math.isfinite(sum(values)):   # (stored: no step runs on a stale value)
                self._check_finite("setReal", vrs, values)
        elif self._check_vrs("setReal", vrs, "Real") and self._check_settable("setReal", vrs):
            self._guard("setReal", super().set_real, vrs, values)

    def _check_finite(self, call: str, vrs, values) -> None:
        bad = [f"{self.adapter.variables[vr].name} = {v!r}" for vr, v in zip(vrs, values)
               if not math.isfinite(v)]
        if bad:      # (else a finite sum overflowed)
            self.adapter.messages.append(("error", f"{call}: {', '.join(bad)} is not finite; "
                                                   "doStep fails until it is"))
            self._flush()

    def set_boolean(self, vrs, values):
        """fmi2SetBoolean: the Boolean parameters (``integral``, ``saturation`` of an
        implicit design); a reference that is not a settable Boolean is logged and
        nothing is set."""
        if self._check_vrs("setBoolean", vrs, "Boolean") and self._check_settable("setBoolean",
                                                                                   vrs):
            self._guard("setBoolean", super().set_boolean, vrs, values)

    def set_integer(self, vrs, values):
        """fmi2SetInteger: the FMU has no Integer variables; any reference is logged as an
        error and nothing is set."""
        self._check_vrs("setInteger", vrs, "Integer")

    def set_string(self, vrs, values):
        """fmi2SetString: the String parameter ``discretization`` ("explicit" or
        "semi_implicit"); a reference that is not a String is logged."""
        if self._check_vrs("setString", vrs, "String"):
            self._guard("setString", super().set_string, vrs, values)

    def get_real(self, vrs):
        """fmi2GetReal: the Real outputs (the command for the current inputs), inputs and
        parameters by value reference; one float per reference, never NaN (a failed
        call gives 0.0 everywhere, a non-finite input read back 0.0, both logged)."""
        lo, hi = self.adapter.real_output_vr.start, self.adapter.real_output_vr.stop
        if vrs == self._all_real_outputs:      # (what a master reads every step)
            ok, values = self._guard("getReal", self.adapter.real_outputs)
        elif vrs and min(vrs) >= lo and max(vrs) < hi:
            ok, out = self._guard("getReal", self.adapter.real_outputs)
            values = [out[vr - lo] for vr in vrs] if ok else None
        elif self._check_vrs("getReal", vrs, "Real"):
            ok, values = self._guard("getReal", super().get_real, vrs)
        else:
            ok = False
        if not ok or values is None or len(values) != len(vrs):
            return [0.0] * len(vrs)   # (logged above: one value per reference, never NaN)
        bad = [self.adapter.variables[vr].name for vr, v in zip(vrs, values)
               if not math.isfinite(v)]
        if bad:                       # (only an input read back can be: as it was set)
            self.adapter.messages.append(("error", f"getReal: {bad} hold a non-finite value as "
                                                   "set; 0.0 is returned in its place"))
            self._flush()
        return [v if math.isfinite(v) else 0.0 for v in values]

    def get_boolean(self, vrs):
        """fmi2GetBoolean: the Boolean outputs (``outside_certificate``, ``saturated``,
        ``certified``; a baseline: ``saturated``) and parameters; one value per
        reference (False everywhere if the call fails, logged)."""
        lo, hi = self.adapter.boolean_output_vr.start, self.adapter.boolean_output_vr.stop
        if vrs and min(vrs) >= lo and max(vrs) < hi:
            ok, flags = self._guard("getBoolean", self.adapter.boolean_outputs)
            values = [bool(flags[vr - lo]) for vr in vrs] if ok else None
        elif self._check_vrs("getBoolean", vrs, "Boolean"):
            ok, values = self._guard("getBoolean", super().get_boolean, vrs)
        else:
            ok = False
        return list(values) if ok and values is not None else [False] * len(vrs)

    def get_integer(self, vrs):
        """fmi2GetInteger: no Integer variables; 0 per reference, each logged as an error."""
        self._check_vrs("getInteger", vrs, "Integer")
        return [0] * len(vrs)

    def get_string(self, vrs):
        """fmi2GetString: the ``discretization`` parameter; "" per reference if the call
        fails (logged)."""
        if self._check_vrs("getString", vrs, "String"):
            ok, values = self._guard("getString", super().get_string, vrs)
            if ok and values is not None:
                return list(values)
        return [""] * len(vrs)

    # -- FMU state ---------------------------------------------------------------------
    def _get_fmu_state(self):
        ok, state = self._guard("getFMUstate", self.adapter.get_state)
        return state if ok else {"invalid": "getFMUstate failed"}

    def _set_fmu_state(self, state):
        if isinstance(state, dict) and set(state) == {"invalid"}:
            self.adapter.messages.append(("error", f"setFMUstate: {state['invalid']}; the "
                                                   "state is unchanged"))
            self._flush()
            return
        self._guard("setFMUstate", self.adapter.set_state, state)

    @staticmethod
    def _fmu_state_from_bytes(state):
        try:
            return Fmi2Slave._fmu_state_from_bytes(state)
        except Exception as exc:  # noqa: BLE001 - garbage bytes: set_state then refuses it
            return {"invalid": f"the serialized FMU state cannot be read ({exc})"}
