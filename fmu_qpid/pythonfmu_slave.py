"""The PythonFMU entry point of the controller FMU (``qpid build-fmu``).

This file is copied into the FMU's resources as ``QPID.py``; PythonFMU's
binary imports it and instantiates the class below, whose only job is to
expose :class:`fmu_qpid.slave.ControllerAdapter` through PythonFMU's
variables. The design is read from ``resources/design.json``; the
``fmu_qpid`` package travels in the resources too (numpy must be importable
in the host's Python).

Any Python exception inside an FMI call becomes fmi2Fatal in PythonFMU, so
every entry point here catches the adapter's errors, logs them and returns
an error status instead.
"""

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status

from fmu_qpid.slave import (
    BOOLEAN_OUTPUT_VR,
    N_INPUTS,
    REAL_OUTPUT_VR,
    ControllerAdapter,
)

_CAUSALITY = {"input": Fmi2Causality.input, "output": Fmi2Causality.output,
              "parameter": Fmi2Causality.parameter,
              "calculatedParameter": Fmi2Causality.calculatedParameter}
_VARIABILITY = {"continuous": Fmi2Variability.continuous, "discrete": Fmi2Variability.discrete,
                "fixed": Fmi2Variability.fixed}
_ALL_REAL_OUTPUTS = list(REAL_OUTPUT_VR)
_STATUS = {"warning": Fmi2Status.warning, "error": Fmi2Status.error}


class QPID(Fmi2Slave):

    author = "fmu-qpid"
    description = ("Finite-time implicit PID controller of a quadrotor "
                   "(Wang, Polyakov, Zheng 2022), Eq. (30)/(53)")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.adapter = ControllerAdapter.from_resources(self.resources)
        for v in self.adapter.variables:
            kind = Real if v.type == "Real" else Boolean
            var = kind(v.name, causality=_CAUSALITY[v.causality],
                       variability=_VARIABILITY[v.variability],
                       description=v.description or None,
                       getter=lambda n=v.name: self.adapter.get(n),
                       setter=(None if v.causality in ("output", "calculatedParameter")
                               else (lambda value, n=v.name: self.adapter.set(n, value))))
            self.register_variable(var, nested=False)

    def _flush(self) -> None:
        for status, text in self.adapter.drain_messages():
            self.log(text, _STATUS.get(status, Fmi2Status.error))

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self.adapter.setup(start_time)

    def exit_initialization_mode(self):
        try:
            self.adapter.exit_initialization()
        except ValueError as exc:
            # PythonFMU has no error return here; the next doStep refuses instead.
            self.adapter.fault = f"invalid parameters: {exc}"
            self.adapter.messages.append(("error", self.adapter.fault))
        self._flush()

    def do_step(self, current_time, step_size):
        try:
            ok = self.adapter.do_step(current_time, step_size)
        except Exception as exc:  # noqa: BLE001 - never let an exception kill the host
            self.adapter.messages.append(("error", f"doStep failed: {exc!r}"))
            ok = False
        if self.adapter.messages:
            self._flush()
        return ok

    # Hot paths: a master sets the 16 inputs and reads the outputs every step, so
    # these skip PythonFMU's per-variable lambdas (value reference = position in
    # ControllerAdapter.variables); anything else takes PythonFMU's general path.
    def set_real(self, vrs, values):
        if vrs and max(vrs) < N_INPUTS:
            self.adapter.set_inputs(vrs, values)
        else:
            super().set_real(vrs, values)

    def get_real(self, vrs):
        lo, hi = REAL_OUTPUT_VR.start, REAL_OUTPUT_VR.stop
        if vrs == _ALL_REAL_OUTPUTS:      # (what a master reads every step)
            values = self.adapter.real_outputs()
        elif vrs and min(vrs) >= lo and max(vrs) < hi:
            out = self.adapter.real_outputs()
            values = [out[vr - lo] for vr in vrs]
        else:
            values = super().get_real(vrs)
        if self.adapter.messages:
            self._flush()
        return values

    def get_boolean(self, vrs):
        lo, hi = BOOLEAN_OUTPUT_VR.start, BOOLEAN_OUTPUT_VR.stop
        if vrs and min(vrs) >= lo and max(vrs) < hi:
            flags = self.adapter.boolean_outputs()
            values = [bool(flags[vr - lo]) for vr in vrs]
        else:
            values = super().get_boolean(vrs)
        if self.adapter.messages:
            self._flush()
        return values

    def _get_fmu_state(self):
        return self.adapter.get_state()

    def _set_fmu_state(self, state):
        self.adapter.set_state(state)
