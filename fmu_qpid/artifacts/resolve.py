"""From a name or a path to an artifact, once: :func:`resolve`.

A built-in design name (``paper-pid``, ``paper-sat``), a shipped baseline name
(``lqr``, ``hinf``, ``cascade-pid``, ``hlqr``) or a JSON file becomes its
:class:`~fmu_qpid.artifacts.design.Design` or
:class:`~fmu_qpid.artifacts.baseline.Baseline`; the file is read once and its
``schema`` says which. The CLI commands and the public entry points call it at
their top; everything below them takes the objects.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from fmu_qpid.artifacts import validate as val
from fmu_qpid.artifacts.baseline import BASELINE_NAMES, Baseline, baseline_path
from fmu_qpid.artifacts.baseline import SCHEMA as BASELINE_SCHEMA
from fmu_qpid.artifacts.design import BUILTIN, Design, builtin_path
from fmu_qpid.artifacts.design import SCHEMA as DESIGN_SCHEMA
from fmu_qpid.artifacts.validate import InputError

#: What each kind of artifact is: its class, its schema, its built-in names and their files.
KINDS = {"design": (Design, DESIGN_SCHEMA, BUILTIN, builtin_path),
         "baseline": (Baseline, BASELINE_SCHEMA, BASELINE_NAMES, baseline_path)}


def builtin_names() -> tuple[str, ...]:
    """Every built-in controller name: the implicit designs, then the baselines.

    Raises InputError if a baseline name is also a built-in design name (the
    two registries must not clash: a name has to say which controller it is).
    """
    clash = sorted(set(BUILTIN) & set(BASELINE_NAMES))
    if clash:
        raise InputError(f"controller name clash: {clash} are both built-in designs "
                         f"({', '.join(BUILTIN)}) and baselines ({', '.join(BASELINE_NAMES)})")
    return tuple(BUILTIN) + tuple(BASELINE_NAMES)


def resolve(source: Any, expect: str | None = None) -> Design | Baseline:
    """The artifact a name or a JSON path stands for (an artifact is returned as it is).

    Parameters
    ----------
    source : str, os.PathLike, Design or Baseline
        A built-in name (:func:`builtin_names`), a ``qpid.design/1`` or
        ``qpid.baseline/1`` JSON file, or an artifact already resolved.
    expect : {None, "design", "baseline"}
        None takes either kind (the file's ``schema`` decides); "design" or "baseline"
        takes only that kind: its built-in names, and files of its schema.

    Returns
    -------
    Design or Baseline

    Raises
    ------
    InputError
        Naming the name or file and what was expected: a name that is neither a
        built-in nor an existing file; a directory, FIFO or unreadable file; text that
        is not JSON; a schema other than the one(s) expected; any field the artifact's
        ``from_dict`` refuses.
    """
    kinds = tuple(KINDS) if expect is None else (
        val.text(expect, "expect", "resolve", choices=tuple(KINDS)),)
    what = "controller" if expect is None else expect
    if isinstance(source, (Design, Baseline)):
        kind = "design" if isinstance(source, Design) else "baseline"
        if kind not in kinds:
            raise InputError(f"{what} = {kind} {source.name!r}: expected a {expect}")
        return source
    names = {n: KINDS[k][3](n) for k in kinds for n in KINDS[k][2]}
    if expect is None:
        builtin_names()         # (the two registries must not clash)
    if not isinstance(source, (str, os.PathLike)):
        raise InputError(f"{what} = {source!r}: expected a built-in name "
                         f"({', '.join(names)}), a JSON path or a "
                         + " or a ".join(k.capitalize() for k in kinds))
    s = os.fspath(source)
    s = s if isinstance(s, str) else os.fsdecode(s)
    path = names.get(s, Path(s))
    if s not in names and not os.path.lexists(path):   # (a directory or FIFO: read_text says)
        builtin = "a built-in" if expect != "baseline" else "a shipped baseline"
        raise InputError(f"{what} {s!r} is neither {builtin} ({', '.join(names)}) "
                         "nor an existing JSON file")
    try:
        data = json.loads(val.read_text(path, f"{what} file"))
    except json.JSONDecodeError as exc:
        raise InputError(f"{what} file {s!r} is not valid JSON: {exc}") from None
    return artifact_from_dict(data, None if s in names else s, expect, name=s)


def artifact_from_dict(data: Any, source: str | None, expect: str | None = None, *,
                       name: str | None = None) -> Design | Baseline:
    """The artifact of a JSON object already read, by its ``schema`` (:func:`resolve`'s
    dispatch, for a caller that has read the file for its own reasons).

    Parameters
    ----------
    data : the parsed JSON.
    source : the file it came from (messages, :attr:`Design.source`), None if built in.
    expect : as in :func:`resolve`.
    name : how messages name it (default ``source``).
    """
    kinds = tuple(KINDS) if expect is None else (expect,)
    s = name if name is not None else source
    schema = data.get("schema") if isinstance(data, dict) else None
    kind = next((k for k in kinds if KINDS[k][1] == schema), kinds[0] if expect else None)
    if kind is None:
        raise InputError(f"controller file {s!r}: schema = {schema!r}: expected "
                         + " or ".join(repr(KINDS[k][1]) for k in kinds))
    where = f"{kind} file {s!r}"
    if kind == "design":         # (from_dict names a wrong schema, a field, a value)
        return Design.from_dict(data, where=where, source=source)
    return Baseline.from_dict(data, where=where)


def load_design(name_or_path: str | os.PathLike | Design) -> Design:
    """A built-in design (``paper-pid``, ``paper-sat``) or a ``qpid.design/1`` JSON file:
    :func:`resolve` with ``expect="design"``.

    The file is checked field by field (:meth:`Design.from_dict`); whether its
    certificate holds is checked by what flies it
    (:func:`fmu_qpid.artifacts.certificate.check_certificate`).
    """
    return resolve(name_or_path, "design")


def load_baseline(name_or_path: str | os.PathLike | Baseline) -> Baseline:
    """A shipped baseline (:data:`~fmu_qpid.artifacts.baseline.BASELINE_NAMES`) or a
    ``qpid.baseline/1`` JSON file: :func:`resolve` with ``expect="baseline"``."""
    return resolve(name_or_path, "baseline")


__all__ = ["resolve", "artifact_from_dict", "load_design", "load_baseline", "builtin_names", "KINDS"]
