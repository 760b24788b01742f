"""The errors of the co-simulation: :class:`CosimError` (a component failed: exit 1) and
:class:`CosimSetupError` (the co-simulation cannot start: exit 2)."""

from __future__ import annotations

from fmu_qpid.errors import QpidError


class CosimError(QpidError, RuntimeError):
    """A component failed during the co-simulation (a result that does not hold: exit 1)."""


class CosimSetupError(CosimError, ValueError):
    """The co-simulation cannot start: a component cannot be opened, or the map does not
    fit the components (bad input: exit 2)."""
