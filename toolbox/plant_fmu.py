"""Plant FMU builder: Modelica -> pymoca -> CasADi -> C -> FMI 2.0 co-simulation FMU.

The quadrotor plant lives as plain Modelica in ``modelica/QuadrotorQPID/``
at the root of the repository (it is not package data: the builder finds it
relative to this file, which works for an editable install and a clean
clone; pass ``source=`` for anything else). The pipeline:

1. pymoca 0.12 parses the package and flattens one model into a CasADi DAE
   (``pymoca_division_shim`` makes its ``/`` work with CasADi >= 3.8).
2. :func:`translate_modelica` sorts the equations into explicit form (each
   equation solved for the one unknown it still contains, which must enter
   affinely; algebraic loops are refused) and returns three CasADi
   functions: ``rhs(x, u, p) -> dx/dt``, ``out(x, u, p) -> y`` and
   ``init(p) -> x0`` (the start values).
3. :func:`build_plant_fmu` generates C for them with CasADi, adds a
   hand-written FMI 2.0 co-simulation wrapper (fixed-step RK4 inside
   ``fmi2DoStep``, each communication step split into equal steps no longer
   than the parameter ``rk4_max_step``), compiles both with gcc against the
   FMI headers fmpy ships, and zips the shared library, the sources and a
   ``modelDescription.xml`` into an ``.fmu``.

The FMU's variables are the model's public parameters (causality
"parameter", variability "fixed": settable until
``fmi2ExitInitializationMode``, the initial state included as ``*_start``
parameters), its inputs and its outputs, plus ``rk4_max_step``. Value
references are the positions in the order inputs, outputs, parameters,
``rk4_max_step``. A non-finite input or parameter makes ``fmi2SetReal``
return ``fmi2Error`` with a logged message, and so does every later
``fmi2DoStep`` (input) or ``fmi2ExitInitializationMode`` (parameter) until a
finite value is set; the state is left untouched.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
import shutil
import subprocess
import tempfile
import time
import uuid
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING
from xml.sax.saxutils import quoteattr

if TYPE_CHECKING:
    import casadi

__all__ = [
    "MAX_STEP_NAME",
    "PLANT_MODELS",
    "PlantModel",
    "PlantVariable",
    "build_plant_fmu",
    "modelica_path",
    "pymoca_division_shim",
    "translate_modelica",
]

#: Short model names accepted by :func:`build_plant_fmu` -> Modelica classes.
PLANT_MODELS: Mapping[str, str] = {
    "paper": "QuadrotorQPID.PaperPlant",              # Eq. (17), fmu_qpid.dynamics.rhs_paper
    "rigid_body": "QuadrotorQPID.RigidBodyPlant",     # Eq. (5)-(14), rhs_rigid_body
    "rotor_input": "QuadrotorQPID.RotorInputPlant",   # rev/min in, degrees out, other names
}

#: Name of the FMU parameter bounding the internal RK4 step, s.
MAX_STEP_NAME = "rk4_max_step"
#: Its smallest admissible value (s), and the most RK4 steps one fmi2DoStep may take:
#: beyond them a step is refused rather than run for hours (or miscounted).
MIN_MAX_STEP = 1e-9
MAX_SUBSTEPS = 1e7

_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


# ---------------------------------------------------------------------------
# pymoca
# ---------------------------------------------------------------------------

def pymoca_division_shim() -> bool:
    """Make pymoca's CasADi backend translate Modelica ``/`` on CasADi >= 3.8.

    pymoca 0.12 maps the binary operator ``/`` to the method ``MX.__div__``
    (a Python 2 name) in ``pymoca.backends.casadi.generator.OP_MAP``;
    CasADi 3.8 dropped that alias, so translating even ``u1/m`` raises
    ``AttributeError``. This remaps ``/`` to ``__truediv__``, which every
    CasADi version has. It is the only patch of pymoca in this project,
    idempotent, and a no-op where ``__div__`` still exists.

    Returns
    -------
    bool
        True if the table was changed by this call.
    """
    import casadi as ca
    from pymoca.backends.casadi import generator

    if not hasattr(ca.MX, generator.OP_MAP.get("/", "__truediv__")):
        generator.OP_MAP["/"] = "__truediv__"
        return True
    return False


def modelica_path() -> Path:
    """Directory of the Modelica package ``QuadrotorQPID`` in the repository.

    Raises
    ------
    FileNotFoundError
        If the package is not next to this module's parent (e.g. a
        non-editable install); pass ``source=`` to the builder then.
    """
    path = Path(__file__).resolve().parents[1] / "modelica" / "QuadrotorQPID"
    if not (path / "package.mo").is_file():
        raise FileNotFoundError(
            f"Modelica package QuadrotorQPID not found at {path}: the plant sources live in "
            "modelica/QuadrotorQPID of the fmu-qpid repository (use an editable install or "
            "pass source=<path to the package directory>)")
    return path


@dataclass(frozen=True)
class PlantVariable:
    """A model variable: Modelica name, unit, description (comment), start value and the
    Modelica min/max bounds (None where not declared)."""

    name: str
    unit: str | None = None
    description: str = ""
    start: float | None = None
    min: float | None = None
    max: float | None = None


@dataclass
class PlantModel:
    """A Modelica model in explicit form, as CasADi functions.

    ``rhs(x, u, p)`` gives dx/dt, ``out(x, u, p)`` the outputs and
    ``init(p)`` the initial state, with ``x`` in the order of ``states``,
    ``u`` of ``inputs``, ``p`` of ``parameters``. All three are SX functions
    with dense inputs and outputs.
    """

    class_name: str
    states: list[str]
    inputs: list[PlantVariable]
    outputs: list[PlantVariable]
    parameters: list[PlantVariable]
    rhs: casadi.Function
    out: casadi.Function
    init: casadi.Function
    translate_seconds: float = 0.0


def _parse_package(source: Path):
    from pymoca import parser

    files = sorted(source.rglob("*.mo"))
    if not files:
        raise FileNotFoundError(f"no .mo files under {source}")
    tree = None
    for f in files:
        try:
            parsed = parser.parse(f.read_text(encoding="utf-8"))
        except Exception as exc:  # pymoca raises bare Exceptions on syntax errors
            raise ValueError(f"pymoca cannot parse {f.name}: {exc}") from exc
        if tree is None:
            tree = parsed
        else:
            tree.extend(parsed)
    return tree


def _float(value) -> float | None:
    """A pymoca attribute as a float, or None if it is symbolic."""
    import casadi as ca

    if isinstance(value, ca.MX):
        return float(ca.evalf(value)) if value.is_constant() else None
    return float(value)


def _resolve(exprs: list, symbols: list, values: list, what: str) -> list:
    """Substitute ``symbols`` by ``values`` (which may refer to each other) until none is left."""
    import casadi as ca

    if not symbols:
        return exprs
    for _ in range(len(symbols) + 1):
        exprs = ca.substitute(exprs, symbols, values)
        values = ca.substitute(values, symbols, values)
        if not any(ca.depends_on(e, ca.vertcat(*symbols)) for e in exprs if e.numel()):
            return exprs
    raise ValueError(f"cyclic bindings among {what}: {[s.name() for s in symbols]}")


def _solve_explicit(equations: list, unknowns: list, names: list[str]) -> list:
    """Solve ``equations == 0`` for ``unknowns`` one equation and one unknown at a time.

    Each step takes an equation with exactly one unknown left (after
    substituting those already solved); it must be affine in it. This covers
    ``der(x) = f(...)``, ``y = g(...)`` and ``m*der(v) = F`` chains; an
    algebraic loop or a nonlinear implicit equation raises ValueError.
    """
    import casadi as ca

    Z = ca.vertcat(*unknowns)
    incidence = ca.jacobian(ca.vertcat(*equations), Z).sparsity()
    rows = [set() for _ in equations]
    for r, c in zip(*incidence.get_triplet()):
        rows[r].add(c)
    solved: dict[int, object] = {}
    todo = set(range(len(equations)))
    while todo:
        progress = False
        for k in sorted(todo):
            left = rows[k] - solved.keys()
            if not left:
                raise ValueError(f"equation {equations[k]} contains no unknown left to solve "
                                 "for (overdetermined or redundant)")
            if len(left) > 1:
                continue
            i = left.pop()
            known = sorted(rows[k] & solved.keys())
            r = equations[k]
            if known:
                r = ca.substitute(r, ca.vertcat(*[unknowns[j] for j in known]),
                                  ca.vertcat(*[solved[j] for j in known]))
            a = ca.jacobian(r, unknowns[i])
            if ca.depends_on(a, unknowns[i]):
                raise ValueError(f"equation {equations[k]} is nonlinear in {names[i]}; only "
                                 "equations affine in the unknown they define are supported")
            solved[i] = -ca.substitute(r, unknowns[i], ca.MX(0)) / a
            todo.discard(k)
            progress = True
        if not progress:
            stuck = sorted({names[i] for k in todo for i in rows[k] - solved.keys()})
            raise ValueError(f"algebraic loop: the equations left cannot be solved one unknown "
                             f"at a time for {stuck}")
    return [solved[i] for i in range(len(unknowns))]


def translate_modelica(class_name: str, source: str | os.PathLike | None = None) -> PlantModel:
    """Translate a Modelica model into explicit-form CasADi functions.

    Parameters
    ----------
    class_name : str
        Full Modelica class name, e.g. ``"QuadrotorQPID.PaperPlant"``.
    source : path-like, optional
        Directory with the Modelica package (all ``*.mo`` files below it are
        read); default :func:`modelica_path`.

    Returns
    -------
    PlantModel

    Raises
    ------
    ValueError
        If the model cannot be parsed or brought into explicit ODE form
        (algebraic loop, nonlinear implicit equation, initial equations,
        delays, explicit time dependence, a parameter without a value).
    """
    import casadi as ca
    from pymoca import ast
    from pymoca.backends.casadi.generator import generate
    from pymoca.tree import flatten

    t0 = time.perf_counter()
    pymoca_division_shim()
    src = Path(source) if source is not None else modelica_path()
    tree = _parse_package(src)
    try:
        model = generate(tree, class_name, {})
        model.check_balanced()
        # the same flattening again, for what the CasADi model drops (units, comments)
        flat = flatten(tree, ast.ComponentRef.from_string(class_name))
    except Exception as exc:
        raise ValueError(f"pymoca cannot translate {class_name} from {src}: "
                         f"{type(exc).__name__}: {exc}") from exc
    symbols = next(iter(flat.classes.values())).symbols
    # the FMU lists variables in declaration order (pymoca puts states first)
    order = {name: k for k, name in enumerate(symbols)}

    def declared(v) -> int:
        return order.get(v if isinstance(v, str) else v.symbol.name(), len(order))

    if model.initial_equations:
        raise ValueError(f"{class_name}: initial equations are not supported (use start values)")
    if model.delay_states or model.delay_arguments:
        raise ValueError(f"{class_name}: delay() is not supported")

    def meta(name: str, start: float | None = None) -> PlantVariable:
        s = symbols.get(name)
        unit = getattr(getattr(s, "unit", None), "value", None)
        comment = (getattr(s, "comment", "") or "").strip()
        bounds = [getattr(getattr(s, key, None), "value", None) for key in ("min", "max")]
        lo, hi = (None if b is None or isinstance(b, str) else _float(b) for b in bounds)
        lo = None if lo is None or math.isinf(lo) else lo
        hi = None if hi is None or math.isinf(hi) else hi
        if start is not None and not ((lo is None or start >= lo) and (hi is None or start <= hi)):
            raise ValueError(f"{class_name}: {name} = {start!r} lies outside its min/max "
                             f"[{lo}, {hi}]")
        return PlantVariable(name, unit or None, comment, start, lo, hi)

    def public(name: str) -> bool:
        s = symbols.get(name)
        return s is None or str(getattr(s, "visibility", "public")).lower().endswith("public")

    # constants and parameters: free ones become FMU parameters, the rest is inlined
    inline_sym, inline_val = [], []
    for c in model.constants:
        inline_sym.append(c.symbol)
        inline_val.append(ca.MX(c.value))
    free = []
    for p in sorted(model.parameters, key=declared):
        v = p.value
        num = None if v is None else _float(v)
        if num is not None and math.isnan(num):
            raise ValueError(f"{class_name}: parameter {p.symbol.name()} has no value")
        if num is not None and public(p.symbol.name()):
            free.append((p, num))
        else:
            inline_sym.append(p.symbol)
            inline_val.append(ca.MX(v))
    P = [p.symbol for p, _ in free]
    X = [s.symbol for s in model.states]
    model_inputs = sorted(model.inputs, key=declared)
    U = [s.symbol for s in model_inputs]
    if not X:
        raise ValueError(f"{class_name} has no states; a plant FMU needs at least one")

    unknowns = [s.symbol for s in model.der_states] + [s.symbol for s in model.alg_states]
    unames = ([f"der({s.symbol.name()})" for s in model.states]
              + [s.symbol.name() for s in model.alg_states])
    equations = list(model.equations)
    equations = _resolve(equations, inline_sym, inline_val, f"{class_name}'s parameters")
    if any(ca.depends_on(e, model.time) for e in equations):
        raise ValueError(f"{class_name}: equations depending on time explicitly are not supported")
    sol = _solve_explicit(equations, unknowns, unames)
    nx = len(X)
    by_name = {s.symbol.name(): sol[nx + i] for i, s in enumerate(model.alg_states)}
    by_name.update({s.symbol.name(): s.symbol for s in model.states})

    out_exprs, outputs = [], []
    for name in sorted(model.outputs, key=declared):
        if name not in by_name:
            raise ValueError(f"{class_name}: output {name} is neither a state nor an algebraic variable")
        out_exprs.append(by_name[name])
        outputs.append(meta(name))

    starts = []
    for s in model.states:
        st = s.start
        starts.append(ca.MX(float(st)) if not isinstance(st, ca.MX) else st)
    starts = _resolve(starts, inline_sym, inline_val, f"{class_name}'s start values")

    inputs = []
    for s in model_inputs:
        st = _float(s.start)
        if st is None:
            raise ValueError(f"{class_name}: input {s.symbol.name()} needs a numeric start value")
        inputs.append(meta(s.symbol.name(), st))
    parameters = [meta(p.symbol.name(), num) for p, num in free]

    def stack(v: list):
        return ca.vertcat(*v) if v else ca.MX(0, 1)

    args, names_in = [stack(X), stack(U), stack(P)], ["x", "u", "p"]
    dense = [ca.densify(stack(e)) for e in (sol[:nx], out_exprs, starts)]
    try:
        rhs = ca.Function("rhs", args, [dense[0]], names_in, ["dx"]).expand()
        out = ca.Function("out", args, [dense[1]], names_in, ["y"]).expand()
        init = ca.Function("init", [args[2]], [dense[2]], ["p"], ["x0"]).expand()
    except RuntimeError as exc:     # CasADi refuses free symbols, e.g. a start value using a state
        raise ValueError(f"{class_name}: the explicit form refers to symbols that are not states, "
                         f"inputs or parameters: {exc}") from exc
    return PlantModel(class_name, [s.symbol.name() for s in model.states], inputs, outputs,
                      parameters, rhs, out, init, time.perf_counter() - t0)


# ---------------------------------------------------------------------------
# modelDescription.xml
# ---------------------------------------------------------------------------

#: Modelica unit symbols -> (factor, SI base-unit exponents), for UnitDefinitions.
_UNIT_SYMBOLS: Mapping[str, tuple[float, Mapping[str, int]]] = {
    "m": (1.0, {"m": 1}),
    "s": (1.0, {"s": 1}),
    "kg": (1.0, {"kg": 1}),
    "g": (1e-3, {"kg": 1}),
    "N": (1.0, {"kg": 1, "m": 1, "s": -2}),
    "W": (1.0, {"kg": 1, "m": 2, "s": -3}),
    "J": (1.0, {"kg": 1, "m": 2, "s": -2}),
    "rad": (1.0, {"rad": 1}),
    "deg": (math.pi / 180.0, {"rad": 1}),
    "rev": (2.0 * math.pi, {"rad": 1}),
    "min": (60.0, {"s": 1}),
    "h": (3600.0, {"s": 1}),
    "1": (1.0, {}),
}
_BASE_ORDER = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
_FACTOR = re.compile(r"([A-Za-z]+|1)(-?\d+)?\Z")


def _unit_definition(unit: str) -> tuple[float, dict[str, int]] | None:
    """(factor, base exponents) of a Modelica unit string such as ``"N.m"``, ``"m/s2"``,
    ``"rev/min"``, ``"N.min2/rev2"``; None if a symbol is unknown (the unit is then
    declared without a BaseUnit)."""

    def product(text: str, sign: int, acc: list) -> bool:
        for part in text.split("."):
            m = _FACTOR.match(part)
            if not m or m.group(1) not in _UNIT_SYMBOLS:
                return False
            k = sign * int(m.group(2) or 1)
            factor, base = _UNIT_SYMBOLS[m.group(1)]
            acc[0] *= factor ** k
            for b, e in base.items():
                acc[1][b] = acc[1].get(b, 0) + e * k
        return True

    num, _, den = unit.partition("/")
    den = den[1:-1] if den.startswith("(") and den.endswith(")") else den
    acc: list = [1.0, {}]
    if not product(num, 1, acc) or (den and not product(den, -1, acc)):
        return None
    return acc[0], {b: e for b, e in acc[1].items() if e}


def _unit_definitions_xml(units: Sequence[str]) -> str:
    lines = ["  <UnitDefinitions>"]
    for unit in units:
        d = _unit_definition(unit)
        if d is None:
            lines.append(f"    <Unit name={quoteattr(unit)}/>")
            continue
        factor, base = d
        attrs = "".join(f' {b}="{base[b]}"' for b in _BASE_ORDER if b in base)
        if factor != 1.0:
            attrs += f' factor="{factor!r}"'
        lines.append(f"    <Unit name={quoteattr(unit)}><BaseUnit{attrs}/></Unit>")
    lines.append("  </UnitDefinitions>")
    return "\n".join(lines)


@dataclass(frozen=True)
class _FmuVar:
    """A variable of the FMU: value reference = position in the FMU's real array."""

    name: str          # FMU name (after renaming)
    source: str        # Modelica name
    causality: str     # "input", "output" or "parameter"
    unit: str | None
    description: str
    start: float | None
    min: float | None = None
    max: float | None = None


def _model_description(model: PlantModel, fmu_vars: list[_FmuVar], identifier: str, guid: str,
                       sources: Sequence[str], output_deps: list[list[int]],
                       initial_deps: list[list[int]]) -> str:
    import casadi as ca
    import pymoca

    units = sorted({v.unit for v in fmu_vars if v.unit})
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="2.0" modelName={quoteattr(model.class_name)}',
        f'  guid="{guid}"',
        f"  description={quoteattr('Quadrotor plant ' + model.class_name + ' (fmu-qpid), fixed-step RK4')}",
        f'  generationTool="fmu-qpid toolbox.plant_fmu (pymoca {pymoca.__version__}, CasADi {ca.__version__})"',
        '  variableNamingConvention="flat" numberOfEventIndicators="0">',
        f'  <CoSimulation modelIdentifier="{identifier}" canHandleVariableCommunicationStepSize="true"',
        '    canInterpolateInputs="false" maxOutputDerivativeOrder="0" canRunAsynchronuously="false"',
        '    canBeInstantiatedOnlyOncePerProcess="false" canNotUseMemoryManagementFunctions="true"',
        '    canGetAndSetFMUstate="true" canSerializeFMUstate="true" providesDirectionalDerivative="false">',
        "    <SourceFiles>",
        *[f'      <File name="{s}"/>' for s in sources],
        "    </SourceFiles>",
        "  </CoSimulation>",
    ]
    if units:
        lines.append(_unit_definitions_xml(units))
    lines += [
        "  <LogCategories>",
        '    <Category name="logStatusError" description="Errors: rejected calls, non-finite values"/>',
        '    <Category name="logAll" description="Everything else (with debug logging on)"/>',
        "  </LogCategories>",
        '  <DefaultExperiment startTime="0.0" stepSize="0.01"/>',
        "  <ModelVariables>",
    ]
    for vr, v in enumerate(fmu_vars):
        lines.append(f"    <!-- index {vr + 1} -->")
        head = (f"    <ScalarVariable name={quoteattr(v.name)} valueReference=\"{vr}\""
                + (f" description={quoteattr(v.description)}" if v.description else ""))
        unit = f" unit={quoteattr(v.unit)}" if v.unit else ""
        unit += (f' min="{v.min!r}"' if v.min is not None else "") + (
            f' max="{v.max!r}"' if v.max is not None else "")
        if v.causality == "input":
            lines.append(head + ' causality="input" variability="continuous">')
            lines.append(f'      <Real{unit} start="{v.start!r}"/>')
        elif v.causality == "output":
            lines.append(head + ' causality="output" variability="continuous" initial="calculated">')
            lines.append(f"      <Real{unit}/>")
        else:
            lines.append(head + ' causality="parameter" variability="fixed" initial="exact">')
            lines.append(f'      <Real{unit} start="{v.start!r}"/>')
        lines.append("    </ScalarVariable>")
    lines.append("  </ModelVariables>")
    lines.append("  <ModelStructure>")
    outs = [i for i, v in enumerate(fmu_vars) if v.causality == "output"]
    lines.append("    <Outputs>")
    for k, i in enumerate(outs):
        lines.append(f'      <Unknown index="{i + 1}" dependencies="{" ".join(str(d + 1) for d in output_deps[k])}"/>')
    lines.append("    </Outputs>")
    lines.append("    <InitialUnknowns>")
    for k, i in enumerate(outs):
        lines.append(f'      <Unknown index="{i + 1}" dependencies="{" ".join(str(d + 1) for d in initial_deps[k])}"/>')
    lines.append("    </InitialUnknowns>")
    lines.append("  </ModelStructure>")
    lines.append("</fmiModelDescription>")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------
# The FMI 2.0 co-simulation wrapper (C)
# ---------------------------------------------------------------------------
#
# string.Template placeholders ($name); C itself uses no '$'. The CasADi
# functions have the signature int f(const double **arg, double **res,
# long long *iw, double *w, int mem); SX functions keep no memory (mem = 0).

_WRAPPER_C = r"""/* FMI 2.0 co-simulation wrapper of $class_name, generated by toolbox.plant_fmu
 * (fmu-qpid). The model equations are in $casadi_c (CasADi code generation).
 * Fixed-step RK4: each fmi2DoStep is split into ceil(h / rk4_max_step) equal steps. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "$casadi_h"

#define GUID "$guid"
#define NX $nx
#define NU $nu
#define NY $ny
#define NP $np
#define VR_U 0
#define VR_Y (VR_U + NU)
#define VR_P (VR_Y + NY)
#define VR_STEP (VR_P + NP)
#define NR (VR_STEP + 1)
#define SZ_ARG $sz_arg
#define SZ_RES $sz_res
#define SZ_IW $sz_iw
#define SZ_W $sz_w
#define STATE_MAGIC 0x51504944u /* "QPID" */

static const char *const VAR_NAME[NR] = {
$var_names
};

static const double VAR_START[NR] = {
$var_starts
};

/* Modelica min/max (+-INFINITY where none is declared): checked by fmi2SetReal */
static const double VAR_MIN[NR] = {
$var_mins
};

static const double VAR_MAX[NR] = {
$var_maxs
};

#define MAX_SUBSTEPS $max_substeps

enum { MODE_INSTANTIATED, MODE_INIT, MODE_STEP, MODE_TERMINATED };

/* everything fmi2GetFMUstate saves: plain data, serialized by memcpy */
typedef struct {
    double r[NR];     /* inputs, outputs, parameters, rk4_max_step (by value reference) */
    double x[NX];     /* continuous state */
    double time;
    int mode;
    int outputs_valid;
} PlantState;

typedef struct {
    PlantState s;
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment env;
    char *name;
    int logging_on;
    const casadi_real *arg[SZ_ARG];
    casadi_real *res[SZ_RES];
    casadi_int iw[SZ_IW];
    casadi_real w[SZ_W];
} Plant;

static void log_message(fmi2CallbackLogger logger, fmi2ComponentEnvironment env, const char *name,
                        int logging_on, fmi2Status status, const char *fmt, ...) {
    char msg[512], esc[1024];
    size_t i, j = 0;
    va_list ap;
    if (!logger || (status < fmi2Error && !logging_on)) return;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    /* the logger's message is a printf format: escape '%' */
    for (i = 0; msg[i] && j + 2 < sizeof esc; i++) {
        if (msg[i] == '%') esc[j++] = '%';
        esc[j++] = msg[i];
    }
    esc[j] = '\0';
    logger(env, name ? name : "plant", status, status >= fmi2Error ? "logStatusError" : "logAll", esc);
}

#define LOG(p, status, ...) log_message((p)->logger, (p)->env, (p)->name, (p)->logging_on, status, __VA_ARGS__)

static int eval_rhs(Plant *p, const double *x, double *dx) {
    p->arg[0] = x; p->arg[1] = p->s.r + VR_U; p->arg[2] = p->s.r + VR_P;
    p->res[0] = dx;
    return $fn_rhs(p->arg, p->res, p->iw, p->w, 0);
}

static int eval_out(Plant *p, const double *x, double *y) {
    p->arg[0] = x; p->arg[1] = p->s.r + VR_U; p->arg[2] = p->s.r + VR_P;
    p->res[0] = y;
    return $fn_out(p->arg, p->res, p->iw, p->w, 0);
}

static int eval_init(Plant *p, double *x0) {
    p->arg[0] = p->s.r + VR_P;
    p->res[0] = x0;
    return $fn_init(p->arg, p->res, p->iw, p->w, 0);
}

static void reset_state(Plant *p) {
    memset(&p->s, 0, sizeof p->s);
    memcpy(p->s.r, VAR_START, sizeof p->s.r);
    p->s.mode = MODE_INSTANTIATED;
}

/* first non-finite entry of r[from, to), or -1 */
static int first_nonfinite(const Plant *p, int from, int to) {
    int i;
    for (i = from; i < to; i++) if (!isfinite(p->s.r[i])) return i;
    return -1;
}

static int in_range(int i, double v) { return v >= VAR_MIN[i] && v <= VAR_MAX[i]; }

static fmi2Status check_parameters(Plant *p, const char *where) {
    int i = first_nonfinite(p, VR_P, NR);
    if (i >= 0) {
        LOG(p, fmi2Error, "%s: parameter %s = %g is not finite", where, VAR_NAME[i], p->s.r[i]);
        return fmi2Error;
    }
    for (i = VR_P; i < NR; i++) {
        if (!in_range(i, p->s.r[i])) {
            LOG(p, fmi2Error, "%s: parameter %s = %g; expected a value in [%g, %g]", where,
                VAR_NAME[i], p->s.r[i], VAR_MIN[i], VAR_MAX[i]);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

static void update_outputs(Plant *p) {
    double x0[NX + 1];
    const double *x = p->s.x;
    if (p->s.outputs_valid) return;
    if (p->s.mode == MODE_INSTANTIATED || p->s.mode == MODE_INIT) {
        eval_init(p, x0);  /* before initialization ends the state is the start value */
        x = x0;
    }
    eval_out(p, x, p->s.r + VR_Y);
    p->s.outputs_valid = 1;
}

static void rk4(Plant *p, double dt) {
    double k1[NX], k2[NX], k3[NX], k4[NX], xt[NX];
    double *x = p->s.x;
    int i;
    eval_rhs(p, x, k1);
    for (i = 0; i < NX; i++) xt[i] = x[i] + 0.5 * dt * k1[i];
    eval_rhs(p, xt, k2);
    for (i = 0; i < NX; i++) xt[i] = x[i] + 0.5 * dt * k2[i];
    eval_rhs(p, xt, k3);
    for (i = 0; i < NX; i++) xt[i] = x[i] + dt * k3[i];
    eval_rhs(p, xt, k4);
    for (i = 0; i < NX; i++) x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

#define CHECK_INSTANCE(c, fname) \
    if (!(c)) return fmi2Error; \
    Plant *p = (Plant *)(c);

/* ------------------------------------------------------------------ common */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    CHECK_INSTANCE(c, "fmi2SetDebugLogging")
    (void)nCategories; (void)categories;
    p->logging_on = loggingOn ? 1 : 0;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    fmi2CallbackLogger logger = functions ? functions->logger : NULL;
    fmi2ComponentEnvironment env = functions ? functions->componentEnvironment : NULL;
    Plant *p;
    (void)fmuResourceLocation; (void)visible;
    if (fmuType != fmi2CoSimulation) {
        log_message(logger, env, instanceName, 1, fmi2Error,
                    "fmi2Instantiate: this FMU supports co-simulation only");
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, GUID) != 0) {
        log_message(logger, env, instanceName, 1, fmi2Error,
                    "fmi2Instantiate: GUID %s does not match this binary's %s",
                    fmuGUID ? fmuGUID : "(null)", GUID);
        return NULL;
    }
    p = (Plant *)calloc(1, sizeof(Plant));
    if (!p) return NULL;
    p->logger = logger;
    p->env = env;
    p->logging_on = loggingOn ? 1 : 0;
    instanceName = (instanceName && *instanceName) ? instanceName : "$identifier";
    p->name = (char *)malloc(strlen(instanceName) + 1);
    if (!p->name) { free(p); return NULL; }
    strcpy(p->name, instanceName);
    reset_state(p);
    return (fmi2Component)p;
}

void fmi2FreeInstance(fmi2Component c) {
    Plant *p = (Plant *)c;
    if (!p) return;
    free(p->name);
    free(p);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    CHECK_INSTANCE(c, "fmi2SetupExperiment")
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (p->s.mode != MODE_INSTANTIATED) {
        LOG(p, fmi2Error, "fmi2SetupExperiment: only allowed right after fmi2Instantiate or fmi2Reset");
        return fmi2Error;
    }
    if (!isfinite(startTime)) {
        LOG(p, fmi2Error, "fmi2SetupExperiment: startTime = %g is not finite", startTime);
        return fmi2Error;
    }
    p->s.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    CHECK_INSTANCE(c, "fmi2EnterInitializationMode")
    if (p->s.mode != MODE_INSTANTIATED) {
        LOG(p, fmi2Error, "fmi2EnterInitializationMode: not in the instantiated state");
        return fmi2Error;
    }
    p->s.mode = MODE_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    int i;
    CHECK_INSTANCE(c, "fmi2ExitInitializationMode")
    if (p->s.mode != MODE_INIT) {
        LOG(p, fmi2Error, "fmi2ExitInitializationMode: not in initialization mode");
        return fmi2Error;
    }
    if (check_parameters(p, "fmi2ExitInitializationMode") != fmi2OK) return fmi2Error;
    eval_init(p, p->s.x);
    for (i = 0; i < NX; i++) {
        if (!isfinite(p->s.x[i])) {
            LOG(p, fmi2Error, "fmi2ExitInitializationMode: initial state %d is not finite", i);
            return fmi2Error;
        }
    }
    p->s.mode = MODE_STEP;
    p->s.outputs_valid = 0;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    CHECK_INSTANCE(c, "fmi2Terminate")
    p->s.mode = MODE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    CHECK_INSTANCE(c, "fmi2Reset")
    reset_state(p);
    return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    size_t i;
    CHECK_INSTANCE(c, "fmi2GetReal")
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (vr[i] >= NR) {
            LOG(p, fmi2Error, "fmi2GetReal: unknown value reference %u", (unsigned)vr[i]);
            return fmi2Error;
        }
        if (vr[i] >= VR_Y && vr[i] < VR_P) update_outputs(p);
        value[i] = p->s.r[vr[i]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    size_t i;
    fmi2Status status = fmi2OK;
    CHECK_INSTANCE(c, "fmi2SetReal")
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        fmi2ValueReference r = vr[i];
        if (r >= NR) {
            LOG(p, fmi2Error, "fmi2SetReal: unknown value reference %u", (unsigned)r);
            return fmi2Error;
        }
        if (r >= VR_Y && r < VR_P) {
            LOG(p, fmi2Error, "fmi2SetReal: %s is an output and cannot be set", VAR_NAME[r]);
            return fmi2Error;
        }
        if (r >= VR_P && p->s.mode != MODE_INSTANTIATED && p->s.mode != MODE_INIT) {
            LOG(p, fmi2Error, "fmi2SetReal: parameter %s is fixed; set it before "
                "fmi2ExitInitializationMode (or after fmi2Reset)", VAR_NAME[r]);
            return fmi2Error;
        }
        if (isfinite(value[i]) && !in_range((int)r, value[i])) {
            LOG(p, fmi2Error, "fmi2SetReal: %s = %g; expected a value in [%g, %g] (the value in "
                "force stays %g)", VAR_NAME[r], value[i], VAR_MIN[r], VAR_MAX[r], p->s.r[r]);
            status = fmi2Error;
            continue;
        }
        /* stored even if non-finite, so that no later step runs on a stale value */
        p->s.r[r] = value[i];
        p->s.outputs_valid = 0;
        if (!isfinite(value[i])) {
            LOG(p, fmi2Error, "fmi2SetReal: %s = %g is not finite; fmi2DoStep fails until it is",
                VAR_NAME[r], value[i]);
            status = fmi2Error;
        }
    }
    return status;
}

#define NO_VARIABLES(fname, type, qual)                                                       \
    fmi2Status fname(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, qual type value[]) { \
        CHECK_INSTANCE(c, #fname)                                                             \
        (void)vr; (void)value;                                                                \
        if (nvr == 0) return fmi2OK;                                                          \
        LOG(p, fmi2Error, #fname ": this FMU has no variables of this type");                 \
        return fmi2Error;                                                                     \
    }

NO_VARIABLES(fmi2GetInteger, fmi2Integer, )
NO_VARIABLES(fmi2GetBoolean, fmi2Boolean, )
NO_VARIABLES(fmi2GetString, fmi2String, )
NO_VARIABLES(fmi2SetInteger, fmi2Integer, const)
NO_VARIABLES(fmi2SetBoolean, fmi2Boolean, const)
NO_VARIABLES(fmi2SetString, fmi2String, const)

/* ------------------------------------------------------------------ FMU state */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK_INSTANCE(c, "fmi2GetFMUstate")
    if (!FMUstate) return fmi2Error;
    if (!*FMUstate) {
        *FMUstate = calloc(1, sizeof(PlantState));
        if (!*FMUstate) {
            LOG(p, fmi2Error, "fmi2GetFMUstate: out of memory");
            return fmi2Error;
        }
    }
    memcpy(*FMUstate, &p->s, sizeof(PlantState));
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    CHECK_INSTANCE(c, "fmi2SetFMUstate")
    if (!FMUstate) {
        LOG(p, fmi2Error, "fmi2SetFMUstate: state is NULL");
        return fmi2Error;
    }
    memcpy(&p->s, FMUstate, sizeof(PlantState));
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK_INSTANCE(c, "fmi2FreeFMUstate")
    (void)p;
    if (FMUstate) { free(*FMUstate); *FMUstate = NULL; }
    return fmi2OK;
}

#define SERIALIZED_SIZE (3 * sizeof(unsigned) + sizeof(PlantState))

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    CHECK_INSTANCE(c, "fmi2SerializedFMUstateSize")
    (void)p; (void)FMUstate;
    if (!size) return fmi2Error;
    *size = SERIALIZED_SIZE;
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    unsigned head[3] = {STATE_MAGIC, NR, NX};
    CHECK_INSTANCE(c, "fmi2SerializeFMUstate")
    if (!FMUstate || !serializedState || size < SERIALIZED_SIZE) {
        LOG(p, fmi2Error, "fmi2SerializeFMUstate: need a state and %u bytes", (unsigned)SERIALIZED_SIZE);
        return fmi2Error;
    }
    memcpy(serializedState, head, sizeof head);
    memcpy(serializedState + sizeof head, FMUstate, sizeof(PlantState));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    unsigned head[3];
    CHECK_INSTANCE(c, "fmi2DeSerializeFMUstate")
    if (!serializedState || !FMUstate || size != SERIALIZED_SIZE) {
        LOG(p, fmi2Error, "fmi2DeSerializeFMUstate: expected %u bytes", (unsigned)SERIALIZED_SIZE);
        return fmi2Error;
    }
    memcpy(head, serializedState, sizeof head);
    if (head[0] != STATE_MAGIC || head[1] != NR || head[2] != NX) {
        LOG(p, fmi2Error, "fmi2DeSerializeFMUstate: the bytes are not a state of this FMU");
        return fmi2Error;
    }
    {
        PlantState st;
        int i, ok;
        memcpy(&st, serializedState + sizeof head, sizeof st);
        ok = st.mode >= MODE_INSTANTIATED && st.mode <= MODE_TERMINATED && isfinite(st.time)
             && (st.outputs_valid == 0 || st.outputs_valid == 1);
        for (i = 0; ok && i < NX; i++) ok = isfinite(st.x[i]);
        for (i = VR_P; ok && i < NR; i++) ok = isfinite(st.r[i]) && in_range(i, st.r[i]);
        if (!ok) {
            LOG(p, fmi2Error, "fmi2DeSerializeFMUstate: the bytes hold no valid state of this FMU "
                "(a mode, time, state or parameter out of range)");
            return fmi2Error;
        }
        if (!*FMUstate) {
            *FMUstate = calloc(1, sizeof(PlantState));
            if (!*FMUstate) return fmi2Error;
        }
        memcpy(*FMUstate, &st, sizeof st);
    }
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    CHECK_INSTANCE(c, "fmi2GetDirectionalDerivative")
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    LOG(p, fmi2Error, "fmi2GetDirectionalDerivative is not provided");
    return fmi2Error;
}

/* ------------------------------------------------------------------ co-simulation */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    CHECK_INSTANCE(c, "fmi2SetRealInputDerivatives")
    (void)vr; (void)order; (void)value;
    if (nvr == 0) return fmi2OK;
    LOG(p, fmi2Error, "fmi2SetRealInputDerivatives: inputs are held constant (canInterpolateInputs=false)");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    CHECK_INSTANCE(c, "fmi2GetRealOutputDerivatives")
    (void)vr; (void)order; (void)value;
    if (nvr == 0) return fmi2OK;
    LOG(p, fmi2Error, "fmi2GetRealOutputDerivatives: not provided (maxOutputDerivativeOrder=0)");
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    double h = communicationStepSize, dt, nd, x_before[NX];
    long long n, k;
    int i;
    CHECK_INSTANCE(c, "fmi2DoStep")
    (void)noSetFMUStatePriorToCurrentPoint;
    if (p->s.mode != MODE_STEP) {
        LOG(p, fmi2Error, "fmi2DoStep: call fmi2ExitInitializationMode first");
        return fmi2Error;
    }
    if (!(h >= 0) || !isfinite(h) || !isfinite(currentCommunicationPoint)) {
        LOG(p, fmi2Error, "fmi2DoStep: step size %g at t = %g; expected a finite h >= 0",
            h, currentCommunicationPoint);
        return fmi2Error;
    }
    i = first_nonfinite(p, VR_U, VR_Y);
    if (i >= 0) {
        LOG(p, fmi2Error, "fmi2DoStep at t = %g: input %s = %g is not finite; the step is not taken",
            currentCommunicationPoint, VAR_NAME[i], p->s.r[i]);
        return fmi2Error;
    }
    if (check_parameters(p, "fmi2DoStep") != fmi2OK) return fmi2Error;
    if (fabs(currentCommunicationPoint - p->s.time) > 1e-9 * fmax(1.0, fabs(p->s.time))) {
        LOG(p, fmi2Error, "fmi2DoStep at t = %.17g, but the plant is at t = %.17g; the step is "
            "not taken (restore a saved FMU state to go back)", currentCommunicationPoint, p->s.time);
        return fmi2Error;
    }
    /* the 1e-12 keeps h = 10 * rk4_max_step from rounding up to 11 steps */
    nd = ceil(h / p->s.r[VR_STEP] * (1.0 - 1e-12));
    if (!(nd <= MAX_SUBSTEPS)) {
        LOG(p, fmi2Error, "fmi2DoStep at t = %g: the step %g s needs %g RK4 steps of at most "
            "rk4_max_step = %g s; at most %g are taken in one call - raise rk4_max_step or shorten "
            "the step", currentCommunicationPoint, h, nd, p->s.r[VR_STEP], MAX_SUBSTEPS);
        return fmi2Error;
    }
    n = nd < 1.0 ? 1 : (long long)nd;
    dt = h / (double)n;
    memcpy(x_before, p->s.x, sizeof x_before);
    if (h > 0) {
        for (k = 0; k < n; k++) rk4(p, dt);
    }
    for (i = 0; i < NX; i++) {
        if (!isfinite(p->s.x[i])) {
            memcpy(p->s.x, x_before, sizeof x_before);
            LOG(p, fmi2Error, "fmi2DoStep: state %d became non-finite in [%g, %g]; the step is not taken",
                i, currentCommunicationPoint, currentCommunicationPoint + h);
            return fmi2Error;
        }
    }
    p->s.time = currentCommunicationPoint + h;
    p->s.outputs_valid = 0;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    CHECK_INSTANCE(c, "fmi2CancelStep")
    LOG(p, fmi2Error, "fmi2CancelStep: fmi2DoStep is synchronous");
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    CHECK_INSTANCE(c, "fmi2GetStatus")
    (void)p; (void)s; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    CHECK_INSTANCE(c, "fmi2GetRealStatus")
    if (s == fmi2LastSuccessfulTime && value) {
        *value = p->s.time;
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    CHECK_INSTANCE(c, "fmi2GetIntegerStatus")
    (void)p; (void)s; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    CHECK_INSTANCE(c, "fmi2GetBooleanStatus")
    (void)p;
    if (s == fmi2Terminated && value) {
        *value = fmi2False;
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    CHECK_INSTANCE(c, "fmi2GetStringStatus")
    (void)p; (void)s; (void)value;
    return fmi2Discard;
}
"""


# ---------------------------------------------------------------------------
# build
# ---------------------------------------------------------------------------

def _fmi_headers() -> Path:
    """Directory of the FMI 2.0 headers fmpy ships (fmpy/c-code)."""
    try:
        import fmpy
    except ImportError as exc:
        raise RuntimeError("building a plant FMU needs fmpy for the FMI 2.0 headers: "
                           "pip install 'fmu-qpid[fmi]'") from exc
    path = Path(fmpy.__file__).parent / "c-code"
    if not (path / "fmi2Functions.h").is_file():
        raise RuntimeError(f"fmpy {fmpy.__version__} has no FMI 2.0 headers in {path}")
    return path


def _c_double(v: float) -> str:
    if math.isnan(v):
        return "NAN"
    if math.isinf(v):
        return "INFINITY" if v > 0 else "-INFINITY"
    return repr(float(v))


def _c_string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _compile(cc: str, sources: list[Path], include: list[Path], out: Path) -> None:
    exe = shutil.which(cc)
    if exe is None:
        raise RuntimeError(f"C compiler {cc!r} not found on PATH; building a plant FMU needs gcc "
                           "(e.g. apt-get install gcc)")
    # -fvisibility=hidden: only the fmi2* functions (FMI2_Export) are exported,
    # not CasADi's helpers, so two different plant FMUs cannot clash
    cmd = [exe, "-shared", "-fPIC", "-O2", "-std=c99", "-fvisibility=hidden",
           *[f"-I{p}" for p in include], *map(str, sources), "-o", str(out), "-lm"]
    proc = subprocess.run(cmd, check=False, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"compiling the plant FMU failed ({' '.join(cmd)}):\n{proc.stderr.strip()}")


def build_plant_fmu(out_path: str | os.PathLike, model: str = "paper", *,
                    model_identifier: str | None = None,
                    rename: Mapping[str, str] | None = None,
                    parameters: Mapping[str, float] | None = None,
                    max_step: float = 1e-3,
                    source: str | os.PathLike | None = None,
                    cc: str = "gcc") -> Path:
    """Build an FMI 2.0 co-simulation FMU of a plant model of ``modelica/QuadrotorQPID``.

    Parameters
    ----------
    out_path : path-like
        The ``.fmu`` file to write (parent directories are created); an
        existing directory means ``<dir>/<model_identifier>.fmu``.
    model : str
        ``"paper"`` (Eq. 17, ``fmu_qpid.dynamics.rhs_paper``),
        ``"rigid_body"`` (Eq. 5-14, ``rhs_rigid_body``), ``"rotor_input"``
        (the paper model with rotor speeds in rev/min as inputs and angles in
        degrees as outputs, under other names) -- see :data:`PLANT_MODELS` --
        or a full Modelica class name found under ``source``.
    model_identifier : str, optional
        The FMU's model identifier (a C identifier; the shared library is
        ``binaries/linux64/<model_identifier>.so``). Default: the class name
        with ``.`` replaced by ``_``, e.g. ``QuadrotorQPID_PaperPlant``.
    rename : mapping, optional
        Modelica variable name -> FMU variable name, for any input, output or
        parameter (``rk4_max_step`` included). Names must stay unique.
    parameters : mapping, optional
        New start values of parameters (Modelica names), e.g.
        ``{"mass": 1.2, "phi_start": 0.1}``; they remain settable in the FMU.
    max_step : float
        Default of the FMU parameter ``rk4_max_step`` (s): the longest
        internal RK4 step. Each ``fmi2DoStep`` of length h takes
        ``ceil(h / rk4_max_step)`` equal steps.
    source : path-like, optional
        Directory of the Modelica package; default :func:`modelica_path`.
    cc : str
        C compiler (gcc or compatible).

    Returns
    -------
    pathlib.Path
        The FMU written.

    Raises
    ------
    ValueError
        Unknown model, bad identifier, rename or parameter names, a model
        pymoca cannot translate into explicit form.
    RuntimeError
        No C compiler, a compile error (with the compiler's messages), fmpy
        missing (it provides the FMI headers), or a platform other than
        Linux x86-64.
    """
    import platform

    import casadi as ca

    if not (platform.system() == "Linux" and platform.machine() in ("x86_64", "AMD64")):
        raise RuntimeError(f"build_plant_fmu builds binaries/linux64 only; this is "
                           f"{platform.system()} {platform.machine()}")
    if not (isinstance(max_step, (int, float)) and math.isfinite(max_step) and max_step > 0):
        raise ValueError(f"max_step = {max_step!r}; expected a finite number of seconds > 0")
    class_name = PLANT_MODELS.get(model, model)
    if "." not in class_name:
        raise ValueError(f"model = {model!r} is unknown; expected one of {list(PLANT_MODELS)} "
                         "or a full Modelica class name")
    identifier = model_identifier or class_name.replace(".", "_")
    if not _IDENTIFIER.match(identifier):
        raise ValueError(f"model_identifier = {identifier!r} is not a C identifier "
                         "([A-Za-z_][A-Za-z0-9_]*)")
    headers = _fmi_headers()
    plant = translate_modelica(class_name, source)

    # the FMU's variables, in value-reference order
    fmu_vars = ([_FmuVar(v.name, v.name, "input", v.unit, v.description, v.start, v.min, v.max)
                 for v in plant.inputs]
                + [_FmuVar(v.name, v.name, "output", v.unit, v.description, None) for v in plant.outputs]
                + [_FmuVar(v.name, v.name, "parameter", v.unit, v.description, v.start, v.min,
                           v.max) for v in plant.parameters]
                + [_FmuVar(MAX_STEP_NAME, MAX_STEP_NAME, "parameter", "s",
                           "Longest internal RK4 step; each communication step of length h is "
                           f"split into ceil(h/rk4_max_step) equal steps (at most "
                           f"{MAX_SUBSTEPS:.0e})", float(max_step), MIN_MAX_STEP)])
    names = [v.source for v in fmu_vars]
    if len(set(names)) != len(names):
        raise ValueError(f"{class_name} already has a variable named {MAX_STEP_NAME!r}")
    parameters = dict(parameters or {})
    bad = sorted(set(parameters) - {v.source for v in fmu_vars if v.causality == "parameter"})
    if bad:
        raise ValueError(f"parameters {bad} are not parameters of {class_name}; expected some of "
                         f"{[v.source for v in fmu_vars if v.causality == 'parameter']}")
    for k, v in parameters.items():
        if not (isinstance(v, (int, float)) and math.isfinite(v)):
            raise ValueError(f"parameters[{k!r}] = {v!r}; expected a finite number")
    rename = dict(rename or {})
    bad = sorted(set(rename) - set(names))
    if bad:
        raise ValueError(f"rename: {bad} are not variables of {class_name}; expected some of {names}")
    fmu_vars = [_FmuVar(rename.get(v.source, v.source), v.source, v.causality, v.unit, v.description,
                        float(parameters.get(v.source, v.start)) if v.start is not None else None,
                        v.min, v.max)
                for v in fmu_vars]
    for v in fmu_vars:
        if v.start is not None and not ((v.min is None or v.start >= v.min)
                                        and (v.max is None or v.start <= v.max)):
            raise ValueError(f"parameters[{v.source!r}] = {v.start!r} lies outside its "
                             f"min/max [{v.min}, {v.max}]")
    new_names = [v.name for v in fmu_vars]
    dup = sorted({n for n in new_names if new_names.count(n) > 1})
    if dup or any(not n or not n.isprintable() for n in new_names):
        raise ValueError(f"rename gives duplicate or empty FMU variable names {dup}")
    if MAX_STEP_NAME in parameters and not parameters[MAX_STEP_NAME] > 0:
        raise ValueError(f"parameters[{MAX_STEP_NAME!r}] must be > 0")

    # ModelStructure: which inputs an output depends on, and at initialization
    # which inputs and parameters (x0 = init(p))
    nu, ny, npar = len(plant.inputs), len(plant.outputs), len(plant.parameters)
    xs, us, ps = ca.SX.sym("x", len(plant.states)), ca.SX.sym("u", nu), ca.SX.sym("p", npar)
    y = plant.out(xs, us, ps)
    y0 = plant.out(plant.init(ps), us, ps)
    out_deps: list[list[int]] = [[] for _ in range(ny)]
    init_deps: list[list[int]] = [[] for _ in range(ny)]
    for r, c in zip(*ca.jacobian(y, us).sparsity().get_triplet()):
        out_deps[r].append(c)                       # inputs have VR 0 .. nu-1
    for r, c in zip(*ca.jacobian(y0, ca.vertcat(us, ps)).sparsity().get_triplet()):
        init_deps[r].append(c if c < nu else c + ny)   # parameters follow the outputs
    out_deps = [sorted(d) for d in out_deps]
    init_deps = [sorted(d) for d in init_deps]

    out_path = Path(out_path)
    if out_path.is_dir():
        out_path = out_path / f"{identifier}.fmu"
    out_path.parent.mkdir(parents=True, exist_ok=True)
    wrapper_name, casadi_name = f"{identifier}_fmi2.c", f"{identifier}_casadi"
    with tempfile.TemporaryDirectory(prefix="plant_fmu_") as tmp:
        tmp = Path(tmp)
        fns = [plant.rhs, plant.out, plant.init]
        cfuns = [ca.Function(f"{identifier}_{f.name()}", f.sx_in(), f.call(f.sx_in()),
                             f.name_in(), f.name_out()) for f in fns]
        gen = ca.CodeGenerator(f"{casadi_name}.c", {"with_header": True})
        for f in cfuns:
            gen.add(f)
        gen.generate(str(tmp) + os.sep)
        sizes = {k: max([1] + [getattr(f, f"sz_{k}")() for f in cfuns]) for k in ("arg", "res", "iw", "w")}

        def subst(guid: str) -> str:
            from string import Template

            return Template(_WRAPPER_C).substitute(
                class_name=class_name, casadi_c=f"{casadi_name}.c", casadi_h=f"{casadi_name}.h",
                guid=guid, identifier=identifier, nx=len(plant.states), nu=nu, ny=ny, np=npar,
                sz_arg=sizes["arg"], sz_res=sizes["res"], sz_iw=sizes["iw"], sz_w=sizes["w"],
                fn_rhs=cfuns[0].name(), fn_out=cfuns[1].name(), fn_init=cfuns[2].name(),
                var_names=",\n".join(f"    {_c_string(v.name)}" for v in fmu_vars),
                var_mins=",\n".join(f"    {_c_double(v.min if v.min is not None else -math.inf)}"
                                    for v in fmu_vars),
                var_maxs=",\n".join(f"    {_c_double(v.max if v.max is not None else math.inf)}"
                                    for v in fmu_vars),
                max_substeps=_c_double(MAX_SUBSTEPS),
                var_starts=",\n".join(f"    {_c_double(v.start if v.start is not None else 0.0)}"
                                      for v in fmu_vars))

        sources = [wrapper_name, f"{casadi_name}.c", f"{casadi_name}.h"]
        # GUID: a hash of everything the FMU is made of, so identical builds agree
        placeholder = "{00000000-0000-0000-0000-000000000000}"
        digest = hashlib.sha256()
        digest.update(subst(placeholder).encode())
        digest.update((tmp / f"{casadi_name}.c").read_bytes())
        digest.update(_model_description(plant, fmu_vars, identifier, placeholder,
                                         sources[:2], out_deps, init_deps).encode())
        guid = "{" + str(uuid.UUID(bytes=digest.digest()[:16], version=5)) + "}"
        (tmp / wrapper_name).write_text(subst(guid))
        xml = _model_description(plant, fmu_vars, identifier, guid, sources[:2], out_deps, init_deps)
        so = tmp / f"{identifier}.so"
        _compile(cc, [tmp / wrapper_name, tmp / f"{casadi_name}.c"], [headers, tmp], so)

        partial = out_path.with_name(out_path.name + ".part")
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("modelDescription.xml", xml)
            z.write(so, f"binaries/linux64/{identifier}.so")
            for s in sources:
                z.write(tmp / s, f"sources/{s}")
        os.replace(partial, out_path)   # no half-written .fmu if anything above fails
    return out_path
