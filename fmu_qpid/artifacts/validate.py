"""Strict checks of values a user writes: spec and map TOML, design JSON, CLI
options, runtime arguments and FMU variables.

No coercion: a string, a Boolean or a list where a number belongs is an
error, and so are NaN, inf and values out of range; a Boolean must be true
or false, never a string or a number. Every error is one
:class:`InputError` that names where the value came from (a file and a
table, an argument), the key, the value found and what was expected.

This is the runtime's own layer (numpy only, so the FMU can carry it); the
toolbox reuses it for maps and options rather than checking at call sites.
"""

from __future__ import annotations

import math
import os
import stat
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fmu_qpid.errors import QpidError


class InputError(QpidError, ValueError):
    """Bad input: the message names where, the key, the value and what was expected."""


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def fail(where: str, key: str, value: Any, expected: str) -> InputError:
    """The one error format: ``where: key = value: expected ...``."""
    prefix = f"{where}: " if where else ""
    return InputError(f"{prefix}{key} = {_show(value)}: expected {expected}")


def is_number(value: Any) -> bool:
    """A real number: int or float (numpy's too), never a bool."""
    return (isinstance(value, (int, float, np.integer, np.floating))
            and not isinstance(value, (bool, np.bool_)))


def real(value: Any, key: str, where: str = "", *, lo: float | None = None,
         hi: float | None = None, lo_open: bool = False, hi_open: bool = False,
         expected: str | None = None) -> float:
    """A finite real number within [lo, hi] (open ends where asked), as a float."""
    def what() -> str:
        if expected:
            return expected
        if lo is None and hi is None:
            return "a finite number"
        if hi is None:
            return f"a finite number {'>' if lo_open else '>='} {lo:g}"
        if lo is None:
            return f"a finite number {'<' if hi_open else '<='} {hi:g}"
        return (f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}")

    if not is_number(value):
        raise fail(where, key, value, what())
    v = float(value)
    if not math.isfinite(v):
        raise fail(where, key, value, what())
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise fail(where, key, value, what())
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise fail(where, key, value, what())
    return v


def positive(value: Any, key: str, where: str = "") -> float:
    """A finite number > 0."""
    return real(value, key, where, lo=0.0, lo_open=True)


def boolean(value: Any, key: str, where: str = "") -> bool:
    """true or false (a Python or numpy Boolean); never a string or a number."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise fail(where, key, value, "true or false")


def integer(value: Any, key: str, where: str = "", *, lo: int | None = None,
            hi: int | None = None) -> int:
    """A whole number (not a bool) within [lo, hi]."""
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    v = int(value) if ok else None
    if not ok or (lo is not None and v < lo) or (hi is not None and v > hi):
        bounds = (f" >= {lo}" if hi is None else f" in [{lo}, {hi}]") if lo is not None else (
            f" <= {hi}" if hi is not None else "")
        raise fail(where, key, value, f"a whole number{bounds}")
    return v


def text(value: Any, key: str, where: str = "", *, choices: Iterable[str] | None = None) -> str:
    """A string, one of ``choices`` if given."""
    options = None if choices is None else list(choices)
    if not isinstance(value, str) or (options is not None and value not in options):
        raise fail(where, key, value, "a string" if options is None else
                   "one of " + ", ".join(repr(c) for c in options))
    return value


def vector(value: Any, key: str, where: str = "", n: int | None = None, *,
           names: Sequence[str] | None = None, lo: float | None = None,
           lo_open: bool = False) -> tuple[float, ...]:
    """A list (or 1-D array) of ``n`` finite numbers, as a tuple of floats."""
    what = (f"{n} finite numbers" if n is not None else "a list of finite numbers") + (
        f" ({', '.join(names)})" if names else "") + (
        "" if lo is None else f", each {'>' if lo_open else '>='} {lo:g}")
    if isinstance(value, np.ndarray):
        if value.ndim != 1:
            raise fail(where, key, value, what)
        value = value.tolist()
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, (list, tuple)):
        raise fail(where, key, value, what)
    if n is not None and len(value) != n:
        raise fail(where, key, value, what)
    out = []
    for v in value:
        if not is_number(v) or not math.isfinite(float(v)):
            raise fail(where, key, value, what)
        v = float(v)
        if lo is not None and (v < lo or (lo_open and v == lo)):
            raise fail(where, key, value, what)
        out.append(v)
    return tuple(out)


def matrix(value: Any, key: str, where: str = "", shape: tuple[int, int] | None = None
           ) -> np.ndarray:
    """Nested lists (or an array) of finite numbers of the given shape, as a float array."""
    what = (f"a {shape[0]} x {shape[1]} matrix" if shape else "a matrix") + " of finite numbers"
    if isinstance(value, np.ndarray):
        ok = value.dtype.kind in "iuf"
        rows = value.tolist() if ok else None
    else:
        rows = value
        ok = isinstance(rows, (list, tuple)) and all(
            isinstance(r, (list, tuple)) and all(is_number(v) for v in r) for r in rows)
    if not ok:
        raise fail(where, key, value, what)
    try:
        M = np.array(rows, dtype=float)
    except ValueError:   # ragged
        raise fail(where, key, value, what) from None
    if M.ndim != 2 or (shape is not None and M.shape != shape) or not np.all(np.isfinite(M)):
        raise fail(where, key, value, what + ("" if M.ndim != 2 else f" (found {M.shape[0]} x "
                                              f"{M.shape[1]})"))
    return M


def table(value: Any, key: str, where: str = "") -> Mapping[str, Any]:
    """A table (mapping) of name = value."""
    if not isinstance(value, Mapping):
        raise fail(where, key, value, "a table of name = value")
    return value


def known_keys(data: Mapping[str, Any], allowed: Iterable[str], where: str) -> None:
    """Refuse keys outside ``allowed``, naming them and what exists."""
    allowed = list(allowed)
    unknown = [k for k in data if k not in allowed]
    if unknown:
        raise InputError(f"{where}: unknown key(s) {unknown}; expected some of {allowed}")


def regular_file(path: str | os.PathLike, what: str) -> Path:
    """``path`` as a Path if it is an existing regular file; InputError naming the file
    (and saying what it is: missing, a directory, a FIFO or device) otherwise."""
    p = Path(path)
    label = f"{what} {str(p)!r}"
    try:
        st = p.stat()
    except FileNotFoundError:
        raise InputError(f"{label} does not exist") from None
    except OSError as exc:
        raise InputError(f"{label} cannot be read: {exc.strerror or exc}") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{label} is a directory; expected a file")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{label} is not a regular file")
    return p


def read_text(path: str | os.PathLike, what: str) -> str:
    """The UTF-8 text of a regular file; InputError naming the file otherwise.

    ``what`` says which file it is (e.g. "spec file"). A FIFO or device is
    refused before it is opened (reading one would block).
    """
    p = regular_file(path, what)
    label = f"{what} {str(p)!r}"
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise InputError(f"{label} cannot be read: {exc.strerror or exc}") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{label} is not UTF-8 text (byte {exc.start}: "
                         f"{data[exc.start:exc.start + 1]!r})") from None


def output_path(path: str | os.PathLike, what: str, *, suffix: str | None = None,
                directory: bool = False) -> Path:
    """Check an output path before the work starts: its folder exists and is
    writable, it is not a directory, FIFO, socket or device (or, with ``directory``,
    it is not a file) and it ends in ``suffix`` if given.

    The one check of every output: :func:`fmu_qpid.atomic.check_target` (and so every
    durable write and :func:`fmu_qpid.atomic.claim`) is this one for a file. A symbolic
    link is followed: the folder checked is the one the file is written into.
    Returns the path as given (a Path); InputError naming it otherwise.
    """
    p = Path(path)
    label = f"{what} {str(p)!r}"
    if suffix is not None and p.suffix != suffix:
        raise InputError(f"{label}: expected a file name ending in {suffix}")
    try:
        st = os.stat(p)
    except (FileNotFoundError, NotADirectoryError):
        st = None
    except OSError as exc:
        raise InputError(f"{label} cannot be checked: {exc.strerror or exc}") from None
    if directory:
        if st is not None and not stat.S_ISDIR(st.st_mode):
            raise InputError(f"{label} exists and is not a directory")
        parent = p
        while not parent.exists() and parent != parent.parent:   # (created with its parents)
            parent = parent.parent
        if not parent.is_dir():
            raise InputError(f"{label}: {str(parent)!r} is not a directory")
    else:
        if st is not None and stat.S_ISDIR(st.st_mode):
            raise InputError(f"{label} is a directory; expected a file name")
        if st is not None and not stat.S_ISREG(st.st_mode):   # (a FIFO would block, a device
            kind = ("a FIFO" if stat.S_ISFIFO(st.st_mode) else "a socket"  # be overwritten)
                    if stat.S_ISSOCK(st.st_mode) else "a device")
            raise InputError(f"{label} exists and is not a regular file ({kind}); expected a "
                             "file name (results are written to a file and renamed into place)")
        given = p.parent if str(p.parent) else Path(".")
        real = Path(os.path.realpath(p)).parent
        parent = given if real == Path(os.path.realpath(given)) else real   # (a link's target)
    parent = parent if str(parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{label}: the folder {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{label}: the folder {str(parent)!r} is not writable")
    return p


def jsonable(obj: Any, *, nonfinite: str = "keep", nulls: dict[str, str] | None = None,
             reasons: Mapping[str, str] | None = None, _path: str = "") -> Any:
    """``obj`` as plain JSON values: numpy arrays become lists, numpy scalars Python
    numbers, tuples lists, mapping keys strings; the one walker of every JSON the
    project writes (:func:`finite_json`, baseline artifacts, ``qpid verify``'s report).

    Parameters
    ----------
    nonfinite : {"keep", "null", "clip"}
        What becomes of NaN and +-inf. "keep": left as floats, for a writer that
        refuses them itself (a baseline's tables are checked finite when it is made and
        its JSON is written with ``allow_nan=False``). "null": None, the reason recorded
        in ``nulls`` (:func:`finite_json`). "clip": NaN is None, +-inf is +-1e308 -
        ``qpid verify``'s report, where an infinite value (a blown-up trajectory) must
        still compare above its bound with its sign kept, which a null (read as "not
        computed") would lose.
    nulls : dict, optional
        With "null": filled with {dotted key: why it is null}, from ``reasons`` by key,
        else the value replaced.
    """
    def down(x: Any, key: str) -> Any:
        return jsonable(x, nonfinite=nonfinite, nulls=nulls, reasons=reasons, _path=key)

    if isinstance(obj, Mapping):
        return {str(k): down(v, f"{_path}.{k}" if _path else str(k)) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [down(v, f"{_path}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, np.ndarray):
        return down(obj.tolist(), _path)
    if isinstance(obj, (np.floating, np.integer)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj) and nonfinite != "keep":
        if nonfinite == "clip" and not math.isnan(obj):
            return math.copysign(1e308, obj)
        if nulls is not None:
            nulls[_path] = (reasons or {}).get(_path, f"not a finite number ({obj!r})")
        return None
    return obj


def finite_json(obj: Any, reasons: Mapping[str, str] | None = None, **kw: Any) -> str:
    """``json.dumps(obj, **kw)`` that is JSON: every NaN or infinity becomes null, and a
    top-level mapping gains ``"null_reasons"``, {dotted key: why it is null} (from
    ``reasons`` by key, else the value it replaced). Never writes NaN (allow_nan=False)."""
    import json

    nulls: dict[str, str] = {}
    out = jsonable(obj, nonfinite="null", nulls=nulls, reasons=reasons)
    if nulls and isinstance(out, dict):
        out["null_reasons"] = {**out.get("null_reasons", {}), **nulls}
    return json.dumps(out, allow_nan=False, **kw)
