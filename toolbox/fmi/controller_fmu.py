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

import json
import shutil
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import fmu_qpid
from fmu_qpid.controller import ImplicitPID
from fmu_qpid.design import Design, load_design
from fmu_qpid.slave import variables
from fmu_qpid.validate import output_path

from ..sampling import flyable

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


def _complete_model_description(xml_text: bytes, design: Design | None, certified: bool,
                                variable_list=None, safe_dt: float | None = None) -> bytes:
    root = ET.fromstring(xml_text)
    spec = {v.name: v for v in (variable_list or variables())}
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
        if v.variability == "constant":          # the certified output: its value is known
            sv.set("variability", "constant")
            sv.set("initial", "exact")
            sv[0].set("start", "true" if certified else "false")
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

    safe = design.safe_dt if design is not None else safe_dt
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
        if v.causality in ("output", "calculatedParameter") and v.variability != "constant":
            ET.SubElement(initial, "Unknown", index=str(i))
    for el in root.iter():
        el.text = el.text if el.text and el.text.strip() else None
        el.tail = None
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, "UTF-8")


def build_controller_fmu(design: Design | str | Path, out: str | Path, *,
                         allow_uncertified: bool = False) -> Path:
    """Build the controller FMU for ``design`` at ``out`` and validate it with fmpy.

    The design's certificate is re-checked (numpy, P-form) and its sample-time
    table recomputed (scipy) before anything is built; a design that fails
    either is refused, unless ``allow_uncertified`` (the certificate only: the
    FMU then reports ``certified = false``). The FMU is assembled in a
    temporary folder and moved to ``out`` only once fmpy validates it.

    Parameters
    ----------
    design : Design, built-in name (``paper-pid``, ``paper-sat``) or design JSON
    out : path of the ``.fmu`` to write (its folder must exist)
    allow_uncertified : bool
        Build a design whose certificate does not hold.

    Returns
    -------
    The path written. Raises InputError (bad output path), CertificateError,
    SampleTimeError, or RuntimeError when fmpy's validation finds problems.
    """
    try:
        from pythonfmu.builder import FmuBuilder
    except ImportError as exc:  # pragma: no cover - the fmi extra is missing
        raise RuntimeError("building the controller FMU needs pythonfmu "
                           "(pip install 'fmu-qpid[fmi]')") from exc
    from fmpy.validation import validate_fmu

    out = output_path(out, "--out", suffix=".fmu")
    from fmu_qpid.baselines import Baseline, artifact_schema, implicit_design, load_baseline
    if isinstance(design, Baseline) or (not isinstance(design, Design)
                                         and artifact_schema(design) == "qpid.baseline/1"):
        b = load_baseline(design)
        if b.kind != "implicit":
            return _build_baseline_fmu(b, out)
        design = implicit_design(b)
    d = load_design(design)
    certified = ImplicitPID(d, allow_uncertified=allow_uncertified).certified
    d = flyable(d, recompute=not certified)
    runtime = Path(fmu_qpid.__file__).parent
    with tempfile.TemporaryDirectory(prefix="qpid_fmu_") as tmp:
        tmp = Path(tmp)
        script = tmp / f"{MODEL_IDENTIFIER}.py"
        shutil.copy2(runtime / "pythonfmu_slave.py", script)
        (tmp / "design.json").write_text(d.to_json())
        (tmp / "fmu.json").write_text(json.dumps({"allow_uncertified": bool(allow_uncertified)}))
        pkg = tmp / "fmu_qpid"
        shutil.copytree(runtime, pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        built = FmuBuilder.build_FMU(
            script, dest=tmp / "build" / f"{MODEL_IDENTIFIER}.fmu",
            project_files=[tmp / "design.json", tmp / "fmu.json", pkg],
            canGetAndSetFMUstate=True, canSerializeFMUstate=True,
            canHandleVariableCommunicationStepSize=True,
            canBeInstantiatedOnlyOncePerProcess=False, needsExecutionTool=False)
        staged = tmp / "staged.fmu"
        with zipfile.ZipFile(built) as src, zipfile.ZipFile(staged, "w", zipfile.ZIP_DEFLATED) as dst:
            for item in src.infolist():
                data = src.read(item.filename)
                if item.filename == "modelDescription.xml":
                    data = _complete_model_description(data, d, certified)
                dst.writestr(item, data)
        problems = validate_fmu(str(staged))
        if problems:
            raise RuntimeError(f"the controller FMU for {d.name!r} fails fmpy's validation "
                               "(nothing written):\n  " + "\n  ".join(problems))
        shutil.move(str(staged), out)
    return out


def _build_baseline_fmu(b, out: Path) -> Path:
    """The FMU of an LTI or cascade baseline: ``resources/baseline.json`` instead of
    ``design.json``; the interface of :mod:`fmu_qpid.baseline_slave` (no certificate
    outputs)."""
    from pythonfmu.builder import FmuBuilder
    from fmpy.validation import validate_fmu

    from fmu_qpid.baseline_slave import BASELINE_VARIABLES, BaselineAdapter

    adapter = BaselineAdapter(b)        # (refuses an artifact that does not load)
    runtime = Path(fmu_qpid.__file__).parent
    with tempfile.TemporaryDirectory(prefix="qpid_fmu_") as tmp:
        tmp = Path(tmp)
        script = tmp / f"{MODEL_IDENTIFIER}.py"
        shutil.copy2(runtime / "pythonfmu_slave.py", script)
        (tmp / "baseline.json").write_text(b.to_json())
        pkg = tmp / "fmu_qpid"
        shutil.copytree(runtime, pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        built = FmuBuilder.build_FMU(
            script, dest=tmp / "build" / f"{MODEL_IDENTIFIER}.fmu",
            project_files=[tmp / "baseline.json", pkg],
            canGetAndSetFMUstate=True, canSerializeFMUstate=True,
            canHandleVariableCommunicationStepSize=True,
            canBeInstantiatedOnlyOncePerProcess=False, needsExecutionTool=False)
        staged = tmp / "staged.fmu"
        with zipfile.ZipFile(built) as src, zipfile.ZipFile(staged, "w", zipfile.ZIP_DEFLATED) as dst:
            for item in src.infolist():
                data = src.read(item.filename)
                if item.filename == "modelDescription.xml":
                    data = _complete_model_description(data, None, False, BASELINE_VARIABLES,
                                                       adapter.safe_dt)
                dst.writestr(item, data)
        problems = validate_fmu(str(staged))
        if problems:
            raise RuntimeError(f"the controller FMU for baseline {b.name!r} fails fmpy's "
                               "validation (nothing written):\n  " + "\n  ".join(problems))
        shutil.move(str(staged), out)
    return out
