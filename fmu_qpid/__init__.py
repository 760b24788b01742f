"""fmu_qpid: the runtime of the implicit PID quadrotor controller.

Wang, Polyakov, Zheng, "Quadrotor stabilization under time and space
constraints using implicit PID controller", J. Franklin Inst. 359 (2022).
numpy only: this package never imports toolbox, cvxpy, casadi or control.
The one exception is ``pythonfmu_slave.py``, the PythonFMU entry point that
runs inside the controller FMU (it imports PythonFMU's base class, which the
FMU carries in its resources); nothing else imports it.

The names a user imports are here (``from fmu_qpid import load_design,
ImplicitPID``); each lives in its module, which the API reference documents.
``load`` turns any name or file (a built-in design or baseline, a JSON artifact) into
its object, reading a file once (:func:`fmu_qpid.artifacts.resolve.resolve`).
"""

from fmu_qpid.artifacts.certificate import CertificateError
from fmu_qpid.artifacts.baseline import Baseline
from fmu_qpid.artifacts.design import Design, SampleTimeError
from fmu_qpid.artifacts.resolve import load_baseline, load_design
from fmu_qpid.artifacts.resolve import resolve as load
from fmu_qpid.artifacts.validate import InputError
from fmu_qpid.atomic import OutputBusy, WriteError
from fmu_qpid.controller import Command, ImplicitPID
from fmu_qpid.dynamics import TurnedOverError
from fmu_qpid.errors import QpidError
from fmu_qpid.kernel import KernelError
from fmu_qpid.params import (INPUT_NAMES, SECTION7_BOUNDS, SECTION7_DISTURBANCE, SECTION7_SIGMA0,
                             STATE_NAMES, Constraints, DesignSpec, QuadrotorParams)

__version__ = "0.1.0"

__all__ = [
    # designs and controllers
    "load", "load_design", "Design", "ImplicitPID", "Command", "load_baseline", "Baseline",
    # parameters: the airframe, the spec, Section 7's setting
    "QuadrotorParams", "Constraints", "DesignSpec", "STATE_NAMES", "INPUT_NAMES",
    "SECTION7_SIGMA0", "SECTION7_DISTURBANCE", "SECTION7_BOUNDS",
    # errors (docs/errors.md)
    "QpidError", "InputError", "SampleTimeError", "CertificateError", "TurnedOverError",
    "KernelError", "WriteError", "OutputBusy",
]
