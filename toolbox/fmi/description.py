"""The controller FMU's model description, one generator for every backend and FMI version.

The interface is :data:`fmu_qpid.fmu.slave.VARIABLES` (names, causalities, types,
units, descriptions, value reference = position); the start values of the
parameters come from :func:`fmu_qpid.fmu.slave.default_parameters`. The Python
FMU (PythonFMU's binary, which reads the variables from the Python class, not
from this file) and the compiled FMUs (FMI 2.0 and 3.0) get the same
description from :func:`controller_model_description`, so they have the same
variables, value references, units, feedthrough and default experiment.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any
from xml.sax.saxutils import quoteattr

from fmu_qpid.artifacts.design import Design
from fmu_qpid.fmu.slave import VARIABLES, Variable, default_parameters

from toolbox.fmi.units import unit_definitions_xml

__all__ = ["MODEL_IDENTIFIER", "controller_model_description", "default_step"]

MODEL_IDENTIFIER = "QPID"

#: Log categories (the compiled layers log logStatusError and logAll; PythonFMU all five).
LOG_CATEGORIES = (("logStatusWarning", "Log messages with warning status."),
                  ("logStatusDiscard", "Log messages with discard status."),
                  ("logStatusError", "Log messages with error status: refused calls, "
                                     "non-finite values, steps beyond the tested sample time."),
                  ("logStatusFatal", "Log messages with fatal status."),
                  ("logAll", "Log all messages."))


DESCRIPTION = ("Finite-time implicit PID controller of a quadrotor (Wang, Polyakov, Zheng 2022), "
               "Eq. (30)/(53)")


def default_step(safe_dt: float | None) -> float:
    """The default experiment's step (s): 1 ms, or the safe sample time if shorter."""
    return 1e-3 if safe_dt is None or safe_dt >= 1e-3 else safe_dt


#: FMI 3.0's element for each FMI 2.0 type of the interface.
FMI3_TYPES = {"Real": "Float64", "Boolean": "Boolean", "String": "String", "Integer": "Int32"}


def _start(v, defaults, certified: bool) -> str | None:
    if v.causality == "input":
        return "0.0"
    if v.causality == "parameter":
        value = defaults[v.name]
        if v.type == "Boolean":
            return "true" if value else "false"
        return str(value) if v.type == "String" else repr(float(value))
    if v.variability == "constant":
        return "true" if certified else "false"
    return None


def controller_model_description(design: Design | None, *, certified: bool, guid: str,
                                 fmi_version: str = "2.0",
                                 model_identifier: str = MODEL_IDENTIFIER,
                                 generation_tool: str = "fmu-qpid",
                                 source_files: Sequence[str] = (),
                                 needs_execution_tool: bool = False,
                                 variables: Sequence[Variable] = VARIABLES,
                                 defaults: Mapping[str, Any] | None = None,
                                 safe_dt: float | None = None,
                                 label: str | None = None,
                                 description: str | None = None) -> str:
    """modelDescription.xml of the controller FMU for ``design``.

    Parameters
    ----------
    design : the design flown (its name, default parameters, safe sample time), or
        None for a controller without one (a baseline: give ``variables``,
        ``defaults``, ``safe_dt`` and ``label``)
    certified : the start value of the constant ``certified`` output (if any)
    guid : the GUID (FMI 2.0) or instantiation token (FMI 3.0)
    fmi_version : "2.0" or "3.0"
    source_files : C files listed under CoSimulation/SourceFiles (FMI 2.0) or in
        the description only (FMI 3.0 lists them in sources/buildDescription.xml)
    variables : the interface, value reference = position (default: an implicit
        design's, :data:`fmu_qpid.fmu.slave.VARIABLES`)
    defaults : the parameters' start values (default: :func:`default_parameters`)
    safe_dt : the longest accepted step, s, for the default experiment (default: the
        design's frozen-V bound; a design with a passed sampled test has its period instead)
    label : what the description names (default: ``design 'NAME'``)
    description : the whole description attribute instead (default: the implicit PID's
        with ``label``)
    """
    if fmi_version not in ("2.0", "3.0"):
        raise ValueError(f"fmi_version = {fmi_version!r}; expected '2.0' or '3.0'")
    fmi3 = fmi_version == "3.0"
    defaults = default_parameters(design) if defaults is None else defaults
    tested = design.sampled_test if design is not None else None
    # (a design's passed sampled test: its period, which the default parameters' law
    # accepts: the test flew the runtime that refuses a longer step)
    step = float(tested["h"]) if tested is not None else default_step(
        design.safe_dt if safe_dt is None and design is not None else safe_dt)
    label = f"design {design.name!r}" if label is None and design is not None else label
    head = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="{fmi_version}" modelName={quoteattr(MODEL_IDENTIFIER)}',
        f'  {"instantiationToken" if fmi3 else "guid"}={quoteattr(guid)}',
        f"  description={quoteattr(description or DESCRIPTION + ', ' + label)}",
        f'  author="fmu-qpid" generationTool={quoteattr(generation_tool)}',
        '  variableNamingConvention="flat"' + ("" if fmi3 else ' numberOfEventIndicators="0"')
        + ">",
    ]
    if fmi3:
        cs = [f'  <CoSimulation modelIdentifier={quoteattr(model_identifier)}'
              ' canHandleVariableCommunicationStepSize="true" canGetAndSetFMUState="true"'
              ' canSerializeFMUState="true" providesDirectionalDerivatives="false"'
              ' providesAdjointDerivatives="false" providesIntermediateUpdate="false"'
              ' canReturnEarlyAfterIntermediateUpdate="false" hasEventMode="false"'
              ' needsExecutionTool="false" canBeInstantiatedOnlyOncePerProcess="false"/>']
    else:
        attrs = (f'  <CoSimulation modelIdentifier={quoteattr(model_identifier)}'
                 f' needsExecutionTool="{str(needs_execution_tool).lower()}"'
                 ' canHandleVariableCommunicationStepSize="true" canInterpolateInputs="false"'
                 ' maxOutputDerivativeOrder="0" canRunAsynchronuously="false"'
                 ' canBeInstantiatedOnlyOncePerProcess="false"'
                 ' canNotUseMemoryManagementFunctions="true" canGetAndSetFMUstate="true"'
                 ' canSerializeFMUstate="true" providesDirectionalDerivative="false"')
        if source_files:
            cs = [attrs + ">", "    <SourceFiles>",
                  *[f"      <File name={quoteattr(f)}/>" for f in source_files],
                  "    </SourceFiles>", "  </CoSimulation>"]
        else:
            cs = [attrs + "/>"]
    lines = head + cs + [unit_definitions_xml(sorted({v.unit for v in variables if v.unit}))]
    lines.append("  <LogCategories>")
    lines += [f"    <Category name={quoteattr(n)} description={quoteattr(d)}/>"
              for n, d in LOG_CATEGORIES]
    lines.append("  </LogCategories>")
    lines.append(f'  <DefaultExperiment startTime="0.0" stopTime="5.0" stepSize={quoteattr(repr(step))}/>')
    lines.append("  <ModelVariables>")
    if fmi3:      # (FMI 3.0 needs the independent variable; its value reference follows the rest)
        lines.append(f'    <Float64 name="time" valueReference="{len(variables)}" '
                     'causality="independent" '
                     'variability="continuous" description="simulation time" unit="s"/>')
    for vr, v in enumerate(variables):
        start = _start(v, defaults, certified)
        attrs = (f"name={quoteattr(v.name)} valueReference=\"{vr}\""
                 + (f" description={quoteattr(v.description)}" if v.description else "")
                 + f' causality="{v.causality}" variability="{v.variability}"')
        if v.causality == "calculatedParameter":
            attrs += ' initial="calculated"'
        elif v.variability == "constant" or v.causality == "parameter":
            attrs += ' initial="exact"'
        # (FMI 3.0 gives a String's start as a <Start value=.../> element: strings are arrays)
        child = fmi3 and v.type == "String" and start is not None
        typed = (f" unit={quoteattr(v.unit)}" if v.unit else "") + (
            f' min="{v.min!r}"' if v.min is not None else "") + (
            f" start={quoteattr(start)}" if start is not None and not child else "")
        if child:
            lines += [f"    <{FMI3_TYPES[v.type]} {attrs}{typed}>",
                      f"      <Start value={quoteattr(start)}/>", f"    </{FMI3_TYPES[v.type]}>"]
        elif fmi3:
            lines.append(f"    <{FMI3_TYPES[v.type]} {attrs}{typed}/>")
        else:
            lines.append(f"    <!-- index {vr + 1} -->")
            lines.append(f"    <ScalarVariable {attrs}>")
            lines.append(f"      <{v.type}{typed}/>")
            lines.append("    </ScalarVariable>")
    lines.append("  </ModelVariables>")
    lines += _structure(fmi3, variables)
    lines.append("</fmiModelDescription>")
    return "\n".join(lines) + "\n"


def _structure(fmi3: bool, variables: Sequence[Variable]) -> list[str]:
    """ModelStructure: every output depends on the 16 inputs (direct feedthrough); at
    initialisation on them and on the parameters; safe_dt on the parameters that set the
    V range and the law (its discretisation and declared sample time)."""
    ref = (lambda vr: f'valueReference="{vr}"') if fmi3 else (lambda vr: f'index="{vr + 1}"')
    num = (lambda vr: str(vr)) if fmi3 else (lambda vr: str(vr + 1))
    inputs = [vr for vr, v in enumerate(variables) if v.causality == "input"]
    params = [vr for vr, v in enumerate(variables) if v.causality == "parameter"]
    v_range = [vr for vr, v in enumerate(variables) if v.name in ("saturation", "V_a", "V_b",
                                                                   "V_floor", "discretization",
                                                                   "sample_time")]
    outputs = [vr for vr, v in enumerate(variables) if v.causality == "output"]
    lines = ["  <ModelStructure>"]
    out_tag, init_tag = ("Output", "InitialUnknown") if fmi3 else ("Unknown", "Unknown")
    dep_out = " ".join(num(i) for i in inputs)
    dep_init = " ".join(num(i) for i in inputs + params)
    if not fmi3:
        lines.append("    <Outputs>")
    for vr in outputs:
        deps = "" if variables[vr].variability == "constant" else dep_out
        lines.append(f'    {"  " if not fmi3 else ""}<{out_tag} {ref(vr)} dependencies="{deps}"/>')
    if not fmi3:
        lines.append("    </Outputs>")
        lines.append("    <InitialUnknowns>")
    unknowns = [(vr, dep_init) for vr in outputs if variables[vr].variability != "constant"]
    unknowns += [(vr, " ".join(num(i) for i in v_range)) for vr, v in enumerate(variables)
                 if v.causality == "calculatedParameter"]
    for vr, deps in sorted(unknowns):
        lines.append(f'    {"  " if not fmi3 else ""}<{init_tag} {ref(vr)} dependencies="{deps}"/>')
    if not fmi3:
        lines.append("    </InitialUnknowns>")
    lines.append("  </ModelStructure>")
    return lines
