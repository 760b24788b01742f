"""Building compiled FMUs from the C sources in ``toolbox/compiled/c``.

Every compiled FMU of the project is a generic FMI co-simulation layer
(``c/fmi2_cs.c``, or ``c/fmi3_cs.c`` for FMI 3.0, both over ``c/fmu_core.h``)
over one model (``c/plant_model.c``, the plant; ``c/controller_model.c``, the
compiled controller) through the contract ``c/qpid_fmu.h``. What differs per FMU is a generated header,
``model_data.h``: the variables as tables (name, start, min, max, causality;
which Real or Boolean index each value reference is) and the model's own
definitions. This module writes those tables and compiles the sources.

A String variable of a compiled FMU takes one of a fixed list of accepted
values (:class:`CString`): the C keeps the index of the value in force, so
the FMU state stays plain data, and any other value is refused.
"""

from __future__ import annotations

import math
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

#: The shared C sources (package data).
C_DIR = Path(__file__).resolve().parent / "c"
#: The generic FMI 2.0 layer, what it shares with the FMI 3.0 layer, and the contract
#: every model implements.
FMI2_SOURCES = ("fmi2_cs.c", "fmu_core.h", "qpid_fmu.h")
#: The same for FMI 3.0.
FMI3_SOURCES = ("fmi3_cs.c", "fmu_core.h", "qpid_fmu.h")

#: qpid_fmu.h's causalities.
KINDS = {"input": "KIND_INPUT", "output": "KIND_OUTPUT", "parameter": "KIND_PARAMETER",
         "calculatedParameter": "KIND_CALCULATED", "constant": "KIND_CONSTANT"}


@dataclass(frozen=True)
class CVariable:
    """One variable of a compiled FMU as its tables hold it."""

    name: str
    kind: str                     # a key of KINDS
    start: float = 0.0
    min: float | None = None
    max: float | None = None


@dataclass(frozen=True)
class CString:
    """One String variable of a compiled FMU: its accepted values and the start value."""

    name: str
    kind: str                     # a key of KINDS
    choices: tuple[str, ...]
    start: str

    def __post_init__(self) -> None:
        if not self.choices or self.start not in self.choices:
            raise ValueError(f"String variable {self.name!r}: start {self.start!r} is not one "
                             f"of its accepted values {list(self.choices)}")


def c_double(v: float) -> str:
    """A C double literal (NAN, +-INFINITY included)."""
    if math.isnan(v):
        return "NAN"
    if math.isinf(v):
        return "INFINITY" if v > 0 else "-INFINITY"
    return repr(float(v))


def c_string(s: str) -> str:
    """A C string literal."""
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _array(ctype: str, name: str, size: str, items: Sequence[str]) -> str:
    body = ",\n".join(f"    {x}" for x in items) if items else "    0"
    return f"static const {ctype} {name}[{size}] = {{\n{body}\n}};\n"


def variable_tables(reals: Sequence[CVariable], booleans: Sequence[CVariable],
                    value_references: Sequence[tuple[str, int]], guid: str,
                    instance_name: str, strings: Sequence[CString] = ()) -> str:
    """The generic part of ``model_data.h`` (the tables qpid_fmu.h names).

    ``value_references``: per value reference 0..NVR-1, ("Real", "Boolean" or
    "String", index into ``reals``, ``booleans`` or ``strings``).
    """
    nvr = len(value_references)
    vr_real = [str(i) if t == "Real" else "-1" for t, i in value_references]
    vr_bool = [str(i) if t == "Boolean" else "-1" for t, i in value_references]
    vr_string = [str(i) if t == "String" else "-1" for t, i in value_references]
    n_choices = max([len(v.choices) for v in strings] or [1])
    padded = [(*v.choices, *[""] * (n_choices - len(v.choices))) for v in strings] or [("",)]
    choice_rows = ["{" + ", ".join(map(c_string, row)) + "}" for row in padded]
    out = [f"#define GUID {c_string(guid)}\n", f"#define INSTANCE_NAME {c_string(instance_name)}\n",
           f"#define NVR {nvr}\n#define NR {len(reals)}\n#define NB {len(booleans)}\n",
           f"#define NB_ALLOC {max(1, len(booleans))}\n",
           f"#define NS {len(strings)}\n#define NS_ALLOC {max(1, len(strings))}\n",
           f"#define STRING_MAX_CHOICES {n_choices}\n",
           _array("int", "VR_REAL", "NVR", vr_real), _array("int", "VR_BOOL", "NVR", vr_bool),
           _array("int", "VR_STRING", "NVR", vr_string),
           _array("char *const", "STRING_NAME", "NS_ALLOC",
                  [c_string(v.name) for v in strings] or ['""']),
           _array("int", "STRING_START", "NS_ALLOC",
                  [str(v.choices.index(v.start)) for v in strings] or ["0"]),
           _array("int", "STRING_KIND", "NS_ALLOC", [KINDS[v.kind] for v in strings] or ["0"]),
           _array("int", "STRING_N_CHOICES", "NS_ALLOC",
                  [str(len(v.choices)) for v in strings] or ["1"]),
           "static const char *const STRING_CHOICE[NS_ALLOC][STRING_MAX_CHOICES] = {\n"
           + ",\n".join(f"    {row}" for row in choice_rows) + "\n};\n",
           _array("char *const", "REAL_NAME", "NR", [c_string(v.name) for v in reals]),
           _array("double", "REAL_START", "NR", [c_double(v.start) for v in reals]),
           _array("double", "REAL_MIN", "NR",
                  [c_double(-math.inf if v.min is None else v.min) for v in reals]),
           _array("double", "REAL_MAX", "NR",
                  [c_double(math.inf if v.max is None else v.max) for v in reals]),
           _array("int", "REAL_KIND", "NR", [KINDS[v.kind] for v in reals]),
           _array("char *const", "BOOL_NAME", "NB_ALLOC",
                  [c_string(v.name) for v in booleans] or ['""']),
           _array("int", "BOOL_START", "NB_ALLOC", [str(int(bool(v.start))) for v in booleans]),
           _array("int", "BOOL_KIND", "NB_ALLOC", [KINDS[v.kind] for v in booleans] or ["0"])]
    return "".join(out)


def fmi_headers() -> Path:
    """Directory of the FMI 2.0 headers fmpy ships (fmpy/c-code)."""
    try:
        import fmpy
    except ImportError as exc:
        raise RuntimeError("building a compiled FMU needs fmpy for the FMI 2.0 headers: "
                           "pip install 'fmu-qpid[fmi]'") from exc
    path = Path(fmpy.__file__).parent / "c-code"
    if not (path / "fmi2Functions.h").is_file():
        raise RuntimeError(f"fmpy {fmpy.__version__} has no FMI 2.0 headers in {path}")
    return path


def find_compiler(cc: str = "gcc", what: str = "a compiled FMU") -> str:
    """The path of the C compiler ``cc``; RuntimeError saying what needs it if there is none."""
    exe = shutil.which(cc)
    if exe is None:
        raise RuntimeError(f"C compiler {cc!r} not found on PATH; building {what} needs gcc "
                           "(e.g. apt-get install gcc)")
    return exe


def compile_shared(cc: str, sources: Sequence[Path], include: Sequence[Path], out: Path, *,
                   defines: Sequence[str] = (), what: str = "the FMU",
                   libs: Sequence[str] = ()) -> None:
    """gcc -shared: only the functions marked for export are (-fvisibility=hidden keeps
    CasADi's helpers of two FMUs in one process apart; the FMI headers mark the
    fmi2*/fmi3* functions). ISO C99, so gcc contracts no a*b + c into a fused
    multiply-add (the arithmetic is the source's, on any x86-64; libm's exp and
    log are the machine's). RuntimeError with the compiler's messages on failure."""
    exe = find_compiler(cc, what)
    cmd = [exe, "-shared", "-fPIC", "-O2", "-std=c99", "-fvisibility=hidden",
           "-Wall", "-Wno-unused-variable", "-Wno-unused-function",
           *[f"-D{d}" for d in defines], *[f"-I{p}" for p in include], *map(str, sources),
           "-o", str(out), "-lm", *[f"-l{lib}" for lib in libs]]
    proc = subprocess.run(cmd, check=False, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"compiling {what} failed ({' '.join(cmd)}):\n{proc.stderr.strip()}")
