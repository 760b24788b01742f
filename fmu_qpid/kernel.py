"""The compiled controller step: its argument layout, its identity, and its loader.

The runtime's side of ``qpid build-kernel`` (:mod:`toolbox.compiled.codegen`), numpy and
ctypes only: the layout of the step's input and output vectors and its named run-time
parameters (:data:`KERNEL_INPUTS`, :data:`KERNEL_OUTPUTS`, :data:`KERNEL_PARAMETERS`,
:data:`DISCRETIZATION_CODES`), which the generator, the C sources and the FMU take from
here; :func:`kernel_key`, the hash that ties a library to its design, airframe and K_I
denominator; :class:`CompiledKernel`, the ctypes loader that ``ImplicitPID(design,
kernel=PATH)`` steps with and that refuses a library made for anything else.

What is generated and how it agrees with the numpy step: docs/compiled.md.
"""

from __future__ import annotations

import ctypes
import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fmu_qpid.errors import QpidError

if TYPE_CHECKING:
    from fmu_qpid.artifacts.design import Design
    from fmu_qpid.params import QuadrotorParams

__all__ = [
    "DISCRETIZATION_CODES",
    "KERNEL_ABI",
    "KERNEL_INPUTS",
    "KERNEL_OUTPUTS",
    "KERNEL_PARAMETERS",
    "KERNEL_STATUS",
    "V_ERROR_LIMIT",
    "CompiledKernel",
    "KernelError",
    "cache_dir",
    "kernel_key",
    "offsets",
    "parameter_vector",
]

#: Version of the layout below and of the C entry points; a library of another
#: version is refused.
KERNEL_ABI = 2

#: The run-time parameters, in their slots of the ``parameters`` input: the
#: FMU parameters of the same names (Booleans as 1.0 / 0.0; V_floor = 0: none;
#: discretization by :data:`DISCRETIZATION_CODES`; sample_time the hold period
#: h in s of the semi-implicit law, 0 for none).
KERNEL_PARAMETERS = ("integral", "saturation", "V_a", "V_b", "V_floor", "discretization",
                     "sample_time")

#: How the law is evaluated at a sample (:class:`fmu_qpid.controller.ImplicitPID`'s
#: ``discretization``), and the value of each in the ``discretization`` slot.
DISCRETIZATION_CODES = {"explicit": 0.0, "semi_implicit": 1.0}

#: The input vector: (name, length), in order. ``sigma`` the measured state
#: (sigma order, SI); ``setpoint`` x, y, z (m), psi (rad); ``zeta_I`` the
#: integral state after the previous sample and ``zeta_I_dot`` its rate there
#: (units of ubar, per s); ``h`` the time since the previous sample (s, 0 at
#: the first).
KERNEL_INPUTS = (("sigma", 12), ("setpoint", 4), ("zeta_I", 4), ("zeta_I_dot", 4), ("h", 1),
                 ("parameters", len(KERNEL_PARAMETERS)))

#: The output vector: (name, length), in order. The first fourteen are the
#: controller FMU's real outputs in value-reference order (u1 N; tau N m;
#: rotor speeds rev/min; rotor thrusts N; V; V_used); then its two Boolean
#: outputs (1.0 / 0.0), the new controller state, ubar (N m, N m, m/s^2, N m)
#: and ``V_error``, the relative error of V to first order (the next Newton
#: step of the V solve).
KERNEL_OUTPUTS = (("u1", 1), ("tau", 3), ("rotor_rpm", 4), ("rotor_thrust", 4), ("V", 1),
                  ("V_used", 1), ("outside_certificate", 1), ("saturated", 1),
                  ("zeta_I_next", 4), ("zeta_I_dot_next", 4), ("ubar", 4), ("V_error", 1))

#: A step whose V solve ends with a larger relative error estimate is refused
#: (the fixed iteration count is sized to reach ~1e-15; this never binds on
#: the states tried, see tests/test_compiled.py).
V_ERROR_LIMIT = 1e-10

#: Return codes of the C entry point ``qpid_kernel_step``.
KERNEL_STATUS = {0: "ok", 1: "the generated function failed", 2: "an output is not finite",
                 3: "the V solve did not converge", 4: "an input is not finite",
                 5: "the parameters ask for a law the library does not compute (the "
                    "semi-implicit law needs sample_time > 0 and a design analysed for it)"}


def offsets(layout: tuple[tuple[str, int], ...]) -> dict[str, slice]:
    """name -> slice of each part of :data:`KERNEL_INPUTS` or :data:`KERNEL_OUTPUTS`."""
    out, k = {}, 0
    for name, n in layout:
        out[name] = slice(k, k + n)
        k += n
    return out


IN = offsets(KERNEL_INPUTS)
OUT = offsets(KERNEL_OUTPUTS)
N_IN = IN["parameters"].stop
N_OUT = OUT["V_error"].stop


class KernelError(QpidError, ValueError):
    """A kernel library that cannot be used (missing, of another design or version)."""


def kernel_key(design: Design, params: QuadrotorParams | None = None,
               ki_denominator: str = "saturated") -> str:
    """The identity of a kernel: sha256 (hex) of the design's JSON, the airframe and the
    K_I denominator it bakes in, and :data:`KERNEL_ABI`."""
    p = design.design_spec().params if params is None else params
    text = json.dumps({"abi": KERNEL_ABI, "design": design.to_dict(),
                       "params": dataclasses.asdict(p), "ki_denominator": ki_denominator},
                      sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def cache_dir() -> Path:
    """Where built kernels are kept: ``$QPID_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/fmu-qpid/kernels``, else ``~/.cache/fmu-qpid/kernels``."""
    if os.environ.get("QPID_CACHE_DIR"):
        return Path(os.environ["QPID_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "fmu-qpid" / "kernels"


class CompiledKernel:
    """A kernel library (``qpid build-kernel``) loaded through ctypes.

    Parameters
    ----------
    path : path of the shared library
    design, params, ki_denominator
        What the caller will fly; the library must have been generated for
        exactly these (:func:`kernel_key`), else :class:`KernelError`.

    Attributes
    ----------
    info : dict
        What the library says about itself: ``abi``, ``key``, ``design``
        (name), ``iterations`` and ``polish`` of its V solve, the layout.
    """

    def __init__(self, path: str | os.PathLike, design: Design,
                 params: QuadrotorParams | None = None,
                 ki_denominator: str = "saturated") -> None:
        self.path = Path(path)
        hint = ("build it with `qpid build-kernel --design NAME_OR_JSON --out PATH` "
                "(or toolbox.compiled.codegen.kernel_path(design))")
        if not self.path.is_file():
            raise KernelError(f"kernel: no shared library at {str(self.path)!r}; {hint}")
        try:
            lib = ctypes.CDLL(str(self.path.resolve()))
            info_fn = lib.qpid_kernel_info
            step = lib.qpid_kernel_step
        except (OSError, AttributeError) as exc:
            raise KernelError(f"kernel: {str(self.path)!r} is not a kernel library of this "
                              f"project ({exc}); {hint}") from None
        info_fn.restype = ctypes.c_char_p
        info_fn.argtypes = ()
        try:
            info = json.loads(info_fn().decode())
        except (ValueError, UnicodeDecodeError) as exc:
            raise KernelError(f"kernel: {str(self.path)!r} describes itself badly ({exc})") from None
        if info.get("abi") != KERNEL_ABI or info.get("inputs") != [list(x) for x in KERNEL_INPUTS] \
                or info.get("outputs") != [list(x) for x in KERNEL_OUTPUTS] \
                or info.get("parameters") != list(KERNEL_PARAMETERS):
            raise KernelError(f"kernel: {str(self.path)!r} has layout version {info.get('abi')!r}, "
                              f"this runtime expects {KERNEL_ABI} with its own layout; rebuild "
                              f"it: {hint}")
        key = kernel_key(design, params, ki_denominator)
        if info.get("key") != key:
            raise KernelError(
                f"kernel: {str(self.path)!r} was generated for design {info.get('design')!r} "
                f"(key {str(info.get('key'))[:12]}...), not for design {design.name!r} with this "
                f"airframe and ki_denominator = {ki_denominator!r} (key {key[:12]}...); {hint}")
        self.info: Mapping = info
        #: the laws the library computes (:data:`DISCRETIZATION_CODES`' names)
        self.discretizations: tuple[str, ...] = tuple(info.get("discretizations", ()))
        advance = lib.qpid_kernel_advance
        for fn in (step, advance):
            fn.argtypes = (ctypes.c_void_p, ctypes.c_void_p)
            fn.restype = ctypes.c_int
        self._lib = lib
        self._step, self._advance = step, advance
        #: the input and output vectors the C functions read and write (ctypes
        #: arrays, and numpy views of the same memory)
        self.inputs = (ctypes.c_double * N_IN)()
        self.outputs = (ctypes.c_double * N_OUT)()
        self.inputs_array = np.frombuffer(self.inputs, dtype=float)
        self.outputs_array = np.frombuffer(self.outputs, dtype=float)
        self._args = (ctypes.addressof(self.inputs), ctypes.addressof(self.outputs))

    def evaluate(self, values) -> list[float]:
        """The output vector for one input vector (sequences of floats, the layouts above);
        pure (``qpid_kernel_step``).

        Raises ValueError with :data:`KERNEL_STATUS`'s reason when the step fails.
        """
        self.inputs[:] = values
        status = self._step(*self._args)
        if status:
            raise ValueError(f"kernel: {KERNEL_STATUS.get(status, status)}")
        return self.outputs[:]

    def __repr__(self) -> str:
        return f"CompiledKernel({str(self.path)!r}, design={self.info.get('design')!r})"


def parameter_vector(integral: bool, saturation: tuple[float, float] | None,
                     V_floor: float | None, discretization: str = "explicit",
                     sample_time: float | None = None) -> list[float]:
    """The ``parameters`` input for a configuration of :class:`ImplicitPID`."""
    values = {"integral": 1.0 if integral else 0.0,
              "saturation": 1.0 if saturation is not None else 0.0,
              "V_a": float(saturation[0]) if saturation is not None else 0.0,
              "V_b": float(saturation[1]) if saturation is not None else 0.0,
              "V_floor": float(V_floor) if V_floor else 0.0,
              "discretization": DISCRETIZATION_CODES[discretization],
              "sample_time": float(sample_time) if sample_time else 0.0}
    out = [values[name] for name in KERNEL_PARAMETERS]
    assert all(math.isfinite(v) for v in out)
    return out
