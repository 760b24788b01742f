"""Plant FMU builder: Modelica -> pymoca -> CasADi -> C -> FMI 2.0 co-simulation FMU.

:func:`build_plant_fmu` turns a model of ``modelica/QuadrotorQPID/`` into an ``.fmu``:
pymoca flattens it, :func:`translate_modelica` makes it explicit (``rhs``, ``out``,
``init`` as CasADi functions), CasADi generates C, and the project's FMI 2.0 layer
(fixed-step RK4 inside ``fmi2DoStep``) is compiled with gcc. The pipeline, the variables
and their value references, and what a non-finite value does: docs/cosim.md
("The plant FMU").
"""

from __future__ import annotations

import hashlib
import math
import os
import re
import shutil
import tempfile
import time
import uuid
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable
from xml.sax.saxutils import quoteattr

from fmu_qpid.atomic import check_target, replacing

from toolbox.compiled.cbuild import C_DIR, FMI2_SOURCES, CVariable, c_double, compile_shared, fmi_headers, \
    variable_tables
from toolbox.fmi.units import unit_definitions_xml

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
    """Directory of the Modelica package ``QuadrotorQPID``: ``modelica/`` of the
    repository (an editable install, a clone), or the copy a wheel installs beside
    this module (``toolbox/fmi/modelica/``).

    Raises
    ------
    FileNotFoundError
        If neither exists; pass ``source=`` to the builder then.
    """
    here = Path(__file__).resolve().parent
    for path in (here / "modelica" / "QuadrotorQPID",
                 here.parents[1] / "modelica" / "QuadrotorQPID"):
        if (path / "package.mo").is_file():
            return path
    raise FileNotFoundError(
        "Modelica package QuadrotorQPID not found (neither in the installed package nor in "
        "modelica/ of the repository); pass source=<path to the package directory>")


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
        '  generationTool="fmu-qpid toolbox.fmi.plant_fmu '
        f'(pymoca {pymoca.__version__}, CasADi {ca.__version__})"',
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
        lines.append(unit_definitions_xml(units))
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
        deps = " ".join(str(d + 1) for d in output_deps[k])
        lines.append(f'      <Unknown index="{i + 1}" dependencies="{deps}"/>')
    lines.append("    </Outputs>")
    lines.append("    <InitialUnknowns>")
    for k, i in enumerate(outs):
        deps = " ".join(str(d + 1) for d in initial_deps[k])
        lines.append(f'      <Unknown index="{i + 1}" dependencies="{deps}"/>')
    lines.append("    </InitialUnknowns>")
    lines.append("  </ModelStructure>")
    lines.append("</fmiModelDescription>")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------
# The C of the FMU: the shared FMI 2.0 layer (c/fmi2_cs.c) over c/plant_model.c,
# with the plant's tables and CasADi functions in a generated model_data.h
# ---------------------------------------------------------------------------

def _model_data(identifier: str, guid: str, fmu_vars: list[_FmuVar], sizes: Mapping[str, int],
                casadi_header: str, fn_names: Sequence[str], nx: int, nu: int, ny: int,
                npar: int) -> str:
    """model_data.h of a plant FMU (the contract of c/qpid_fmu.h and c/plant_model.c)."""
    reals = [CVariable(v.name, v.causality, 0.0 if v.start is None else v.start, v.min, v.max)
             for v in fmu_vars]
    tables = variable_tables(reals, [], [("Real", i) for i in range(len(reals))], guid,
                             identifier)
    rhs, out, init = fn_names
    return (f"/* model_data.h of {identifier}, generated by toolbox.fmi.plant_fmu */\n"
            "#ifndef MODEL_DATA_H\n#define MODEL_DATA_H\n"
            f'#include "{casadi_header}"\n'
            f"#define NX {nx}\n#define NU {nu}\n#define NY {ny}\n#define NP {npar}\n"
            "#define VR_U 0\n#define VR_Y (VR_U + NU)\n#define VR_P (VR_Y + NY)\n"
            "#define VR_STEP (VR_P + NP)\n"
            f"#define MAX_SUBSTEPS {c_double(MAX_SUBSTEPS)}\n"
            f"#define FN_RHS {rhs}\n#define FN_OUT {out}\n#define FN_INIT {init}\n"
            + "".join(f"#define SZ_{k.upper()} {v}\n" for k, v in sizes.items())
            + tables
            + "typedef struct { double x[NX]; } ModelState;\n"
            "typedef struct {\n    const casadi_real *arg[SZ_ARG];\n    casadi_real *res[SZ_RES];\n"
            "    casadi_int iw[SZ_IW];\n    casadi_real w[SZ_W];\n} ModelWork;\n"
            "#endif\n")


def build_plant_fmu(out_path: str | os.PathLike, model: str = "paper", *,
                    model_identifier: str | None = None,
                    rename: Mapping[str, str] | None = None,
                    parameters: Mapping[str, float] | None = None,
                    max_step: float = 1e-3,
                    source: str | os.PathLike | None = None,
                    cc: str = "gcc",
                    progress: Callable[[str], None] | None = None) -> Path:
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
    progress : callable str -> None, optional
        Told each stage as it starts (translation, code generation, compilation).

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
    out_path = Path(out_path)
    if out_path.is_dir():
        out_path = out_path / f"{identifier}.fmu"
    elif out_path.suffix != ".fmu":
        raise ValueError(f"out_path = {str(out_path)!r}: expected a file name ending in .fmu")
    say = progress or (lambda s: None)
    headers = fmi_headers()
    say(f"pymoca: translating {class_name}")
    plant = translate_modelica(class_name, source)
    fmu_vars = _fmu_variables(plant, class_name, rename or {}, parameters or {}, max_step)
    out_deps, init_deps = _dependencies(plant)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    check_target(out_path, "plant FMU")       # (before the build: a FIFO, a folder not writable)
    with tempfile.TemporaryDirectory(prefix="plant_fmu_") as tmp:
        tmp = Path(tmp)
        say("casadi: generating C")
        casadi_name, fn_names, sizes = _generate_casadi(plant, identifier, tmp)
        sources = [*FMI2_SOURCES, "plant_model.c", "model_data.h", f"{casadi_name}.c",
                   f"{casadi_name}.h"]
        for name in (*FMI2_SOURCES, "plant_model.c"):
            shutil.copy2(C_DIR / name, tmp / name)

        def model_data(guid: str) -> str:
            return _model_data(identifier, guid, fmu_vars, sizes, f"{casadi_name}.h", fn_names,
                               len(plant.states), len(plant.inputs), len(plant.outputs),
                               len(plant.parameters))

        def description(guid: str) -> str:
            return _model_description(plant, fmu_vars, identifier, guid,
                                      [s for s in sources if s.endswith(".c")], out_deps,
                                      init_deps)

        # GUID: a hash of everything the FMU is made of, so identical builds agree
        placeholder = "{00000000-0000-0000-0000-000000000000}"
        digest = hashlib.sha256()
        for name in (*FMI2_SOURCES, "plant_model.c", f"{casadi_name}.c"):
            digest.update((tmp / name).read_bytes())
        digest.update(model_data(placeholder).encode())
        digest.update(description(placeholder).encode())
        guid = "{" + str(uuid.UUID(bytes=digest.digest()[:16], version=5)) + "}"
        (tmp / "model_data.h").write_text(model_data(guid))
        so = tmp / f"{identifier}.so"
        say(f"{cc}: compiling")
        compile_shared(cc, [tmp / "fmi2_cs.c", tmp / "plant_model.c", tmp / f"{casadi_name}.c"],
                       [headers, tmp], so)
        # no half-written .fmu if anything fails, the earlier one kept (fmu_qpid.atomic)
        with replacing(out_path, "plant FMU") as partial, \
                zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("modelDescription.xml", description(guid))
            z.write(so, f"binaries/linux64/{identifier}.so")
            for name in sources:
                z.write(tmp / name, f"sources/{name}")
    return out_path


def _fmu_variables(plant: PlantModel, class_name: str, rename: Mapping[str, str],
                   parameters: Mapping[str, float], max_step: float) -> list[_FmuVar]:
    """The FMU's variables in value-reference order (inputs, outputs, parameters,
    rk4_max_step), renamed and with the start values of ``parameters``, all checked."""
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
    params = [v.source for v in fmu_vars if v.causality == "parameter"]
    bad = sorted(set(parameters) - set(params))
    if bad:
        raise ValueError(f"parameters {bad} are not parameters of {class_name}; expected some of "
                         f"{params}")
    for k, v in parameters.items():
        if not (isinstance(v, (int, float)) and math.isfinite(v)):
            raise ValueError(f"parameters[{k!r}] = {v!r}; expected a finite number")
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
    return fmu_vars


def _dependencies(plant: PlantModel) -> tuple[list[list[int]], list[list[int]]]:
    """ModelStructure: the inputs each output depends on, and at initialisation the
    inputs and parameters (x0 = init(p)), as 0-based value references."""
    import casadi as ca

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
    return [sorted(d) for d in out_deps], [sorted(d) for d in init_deps]


def _generate_casadi(plant: PlantModel, identifier: str, folder: Path
                     ) -> tuple[str, tuple[str, str, str], dict[str, int]]:
    """CasADi's C of rhs, out and init into ``folder``: (file stem, the three function
    names, the work sizes arg/res/iw/w)."""
    import casadi as ca

    casadi_name = f"{identifier}_casadi"
    cfuns = [ca.Function(f"{identifier}_{f.name()}", f.sx_in(), f.call(f.sx_in()),
                         f.name_in(), f.name_out()) for f in (plant.rhs, plant.out, plant.init)]
    gen = ca.CodeGenerator(f"{casadi_name}.c", {"with_header": True})
    for f in cfuns:
        gen.add(f)
    gen.generate(str(folder) + os.sep)
    sizes = {k: max([1] + [getattr(f, f"sz_{k}")() for f in cfuns]) for k in ("arg", "res", "iw", "w")}
    return casadi_name, tuple(f.name() for f in cfuns), sizes
