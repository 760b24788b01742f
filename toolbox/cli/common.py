"""What every ``qpid`` command shares: the error console, the exit codes, the notice and
error lines, the option checks and ``--K``'s reader."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click
import numpy as np
from rich.console import Console
from rich.markup import escape

from fmu_qpid import atomic
from fmu_qpid.artifacts import validate as val
from fmu_qpid.artifacts.design import BUILTIN, Design
from fmu_qpid.artifacts.resolve import artifact_from_dict, load_design

# soft_wrap: a message is one line for a pipe or a log (rich wrapped at 80 columns, splitting
# file names), and a terminal wraps it itself
err = Console(stderr=True, soft_wrap=True)

#: Exit codes of every qpid command (README, "Errors").
EXIT_DONE, EXIT_DOES_NOT_HOLD, EXIT_BAD_INPUT = 0, 1, 2


def _notice(msg: str) -> None:
    err.print(f"[yellow]notice:[/yellow] {escape(msg)}")


def _fail(msg: str, code: int = EXIT_BAD_INPUT) -> None:
    err.print(f"[red]error:[/red] {escape(msg)}")
    sys.exit(code)



# -- option checks (the strict layer of fmu_qpid.artifacts.validate) -------------------------
def _opt(param: click.Parameter) -> str:
    return "--" + param.name.replace("_", "-") if param.name else "option"


def _positive(ctx, param, value):
    return None if value is None else val.positive(value, _opt(param), "qpid")


def _gamma(ctx, param, value):
    if value is None or value == "max":
        return value
    try:
        g = float(value)
    except ValueError:
        g = value
    return val.real(g, "--gamma", "qpid", lo=0.0, lo_open=True, expected='a number > 0 or "max"')


def _tol(ctx, param, value):
    return val.real(value, "--tol", "qpid", lo=1e-9, hi=0.1,
                    expected="a relative tolerance in [1e-9, 0.1]")


def _route(ctx, param, value):
    from fmu_qpid.params import ROUTES
    return None if value is None else val.text(value, "--route", "qpid", choices=ROUTES)



def _out_file(suffix: str):
    """The check of an output file option (fmu_qpid.artifacts.validate.output_path, once): the path, and
    for a result CSV its metadata file beside it too, are claimed for this command
    (fmu_qpid.atomic.claim: another qpid writing one of them is refused by name now, and
    so is this one while another holds them; the lock is released at exit)."""
    def check(ctx, param, value):
        if value is None:
            return None
        from toolbox.sim.result import meta_path

        path = atomic.claim(value, _opt(param), suffix=suffix)   # (checked there, once)
        if suffix == ".csv":
            atomic.claim(meta_path(path), f"{_opt(param)} {str(path)!r}: its metadata")
        return path
    return check


def _out_dir(ctx, param, value):
    return None if value is None else val.output_path(value, _opt(param), directory=True)


def _load_K(name_or_json: str) -> tuple[np.ndarray, Design | None]:
    """K from a built-in design, a design JSON, or a JSON holding {"K": ...} or a 4x12 list."""
    if name_or_json in BUILTIN:
        d = load_design(name_or_json)
        return d.K, d
    path = Path(name_or_json)
    if path.suffix != ".json" or not path.exists():
        raise val.InputError(f"--K {name_or_json!r}: expected a built-in design "
                             f"({', '.join(BUILTIN)}) or an existing .json file")
    try:
        data = json.loads(val.read_text(path, "--K file"))
    except json.JSONDecodeError as exc:
        raise val.InputError(f"--K file {name_or_json!r} is not valid JSON: {exc}") from None
    if isinstance(data, dict) and "schema" in data:
        d = artifact_from_dict(data, name_or_json, "design")
        return d.K, d
    if isinstance(data, dict):
        if set(data) != {"K"}:
            raise val.InputError(
                f"--K file {name_or_json!r}: an object with the keys {sorted(data)} and no "
                "\"schema\": expected a design (\"schema\": \"qpid.design/1\"), {\"K\": [4 x 12]} "
                "or a 4 x 12 list")
        data = data["K"]
    return val.matrix(data, "K", f"--K file {name_or_json!r}", (4, 12)), None
