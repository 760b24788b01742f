"""The modules of the two packages, read from the source (for tests/test_api.py and
tests/test_layers.py): a helper, not a test file."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fmu_qpid", "toolbox")


@functools.cache
def modules() -> dict[str, Path]:
    """Every module of fmu_qpid and toolbox: dotted name -> file."""
    out = {}
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = f
    return out


@functools.cache
def tree(mod: str) -> ast.Module:
    """The parsed source of the module ``mod`` (dotted name)."""
    return ast.parse(modules()[mod].read_text(encoding="utf-8"))
