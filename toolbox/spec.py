"""The TOML spec file: ``[params]``, ``[constraints]``, ``[design]``.

Keys are the canonical names of :mod:`fmu_qpid.params`; unknown sections or
keys are an error, never ignored. Missing phi, theta, psi_dot bounds take
Section 7's values with a notice.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Callable

from fmu_qpid.params import DesignSpec

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def load_spec(path: str | Path, notice: Callable[[str], None] | None = None) -> DesignSpec:
    """Read a spec file; raise ValueError naming the file and the bad entry."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"spec file {str(path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"spec file {str(path)!r} is not valid TOML: {exc}") from None
    try:
        return DesignSpec.from_dict(data, notice=notice)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"spec file {str(path)!r}: {exc}") from None
