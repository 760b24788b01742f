"""Build the controller FMU (FMI 2.0 co-simulation, PythonFMU) for a design.

``qpid build-fmu --design NAME_OR_JSON --out QPID.fmu`` calls
:func:`build_controller_fmu`. The FMU holds:

- ``resources/QPID.py``: :mod:`fmu_qpid.pythonfmu_slave`, the thin PythonFMU class;
- ``resources/fmu_qpid/``: the runtime package (numpy only), the same code
  the in-process simulation runs;
- ``resources/design.json``: the design (K, P, q, saturation, safe sample time);
- PythonFMU's binary, which runs the class in the host's Python interpreter.

PythonFMU's model description is completed here: units and their
definitions, ``InitialUnknowns`` (empty as PythonFMU writes it, which fmpy's
validation rejects), a default experiment at a safe step.
"""

from __future__ import annotations

import shutil
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import fmu_qpid
from fmu_qpid.design import Design, load_design
from fmu_qpid.slave import variables

MODEL_IDENTIFIER = "QPID"

#: FMI 2.0 unit definitions: exponents of SI base units (rad counts as a base unit).
UNITS = {
    "m": {"m": "1"},
    "m/s": {"m": "1", "s": "-1"},
    "rad": {"rad": "1"},
    "rad/s": {"rad": "1", "s": "-1"},
    "N": {"kg": "1", "m": "1", "s": "-2"},
    "N.m": {"kg": "1", "m": "2", "s": "-2"},
    "rev/min": {"rad": "1", "s": "-1", "factor": repr(2 * 3.141592653589793 / 60)},
    "s": {"s": "1"},
    "1": {},
}


def _complete_model_description(xml_text: bytes, design: Design) -> bytes:
    root = ET.fromstring(xml_text)
    spec = {v.name: v for v in variables(design)}
    model_vars = root.find("ModelVariables")
    names = []
    for sv in model_vars.findall("ScalarVariable"):
        name = sv.get("name")
        names.append(name)
        v = spec[name]
        real = sv.find("Real")
        if real is not None and v.unit:
            real.set("unit", v.unit)
        if v.causality == "calculatedParameter":
            sv.set("initial", "calculated")
            for child in sv:
                child.attrib.pop("start", None)
    used = sorted({v.unit for v in spec.values() if v.unit})
    units = ET.Element("UnitDefinitions")
    for u in used:
        el = ET.SubElement(units, "Unit", name=u)
        base = dict(UNITS[u])
        factor = base.pop("factor", None)
        bu = ET.SubElement(el, "BaseUnit", **base)
        if factor:
            bu.set("factor", factor)
    # FMI 2.0 element order: CoSimulation, UnitDefinitions, TypeDefinitions,
    # LogCategories, DefaultExperiment, VendorAnnotations, ModelVariables, ...
    children = list(root)
    root.insert(children.index(root.find("CoSimulation")) + 1, units)

    safe = design.safe_dt
    step = 1e-3 if safe is None or safe >= 1e-3 else safe
    for old in root.findall("DefaultExperiment"):
        root.remove(old)
    exp = ET.Element("DefaultExperiment", startTime="0", stopTime="5", stepSize=repr(step))
    root.insert(list(root).index(model_vars), exp)

    structure = root.find("ModelStructure")
    for old in list(structure):
        structure.remove(old)
    outputs = ET.SubElement(structure, "Outputs")
    initial = ET.SubElement(structure, "InitialUnknowns")
    for i, name in enumerate(names, start=1):
        v = spec[name]
        if v.causality == "output":
            ET.SubElement(outputs, "Unknown", index=str(i))
        if v.causality in ("output", "calculatedParameter"):
            ET.SubElement(initial, "Unknown", index=str(i))
    for el in root.iter():
        el.text = el.text if el.text and el.text.strip() else None
        el.tail = None
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, "UTF-8")


def build_controller_fmu(design: Design | str | Path, out: str | Path) -> Path:
    """Build the controller FMU for ``design`` at ``out`` and validate it with fmpy.

    Parameters
    ----------
    design : Design, built-in name (``paper-pid``, ``paper-sat``) or design JSON
    out : path of the ``.fmu`` to write

    Returns
    -------
    The path written. Raises RuntimeError when fmpy's validation finds problems.
    """
    try:
        from pythonfmu.builder import FmuBuilder
    except ImportError as exc:  # pragma: no cover - the fmi extra is missing
        raise RuntimeError("building the controller FMU needs pythonfmu "
                           "(pip install 'fmu-qpid[fmi]')") from exc
    from fmpy.validation import validate_fmu

    d = load_design(design)
    out = Path(out)
    if out.suffix != ".fmu":
        raise ValueError(f"--out {str(out)!r}: expected a file name ending in .fmu")
    out.parent.mkdir(parents=True, exist_ok=True)
    runtime = Path(fmu_qpid.__file__).parent
    with tempfile.TemporaryDirectory(prefix="qpid_fmu_") as tmp:
        tmp = Path(tmp)
        script = tmp / f"{MODEL_IDENTIFIER}.py"
        shutil.copy2(runtime / "pythonfmu_slave.py", script)
        (tmp / "design.json").write_text(d.to_json())
        pkg = tmp / "fmu_qpid"
        shutil.copytree(runtime, pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        built = FmuBuilder.build_FMU(
            script, dest=tmp / "build" / f"{MODEL_IDENTIFIER}.fmu",
            project_files=[tmp / "design.json", pkg],
            canGetAndSetFMUstate=True, canSerializeFMUstate=True,
            canHandleVariableCommunicationStepSize=True,
            canBeInstantiatedOnlyOncePerProcess=False, needsExecutionTool=False)
        with zipfile.ZipFile(built) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
            for item in src.infolist():
                data = src.read(item.filename)
                if item.filename == "modelDescription.xml":
                    data = _complete_model_description(data, d)
                dst.writestr(item, data)
    problems = validate_fmu(str(out))
    if problems:
        raise RuntimeError(f"the controller FMU {out} fails fmpy's validation:\n  "
                           + "\n  ".join(problems))
    return out
