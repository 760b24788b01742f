"""The base class of every error fmu-qpid raises on purpose.

Each error of the project, the runtime's and the toolbox's, derives from
:class:`QpidError` and keeps the builtin base that says what kind of failure it
is, which the ``qpid`` exit-code rule reads (a ValueError is bad input, a
RuntimeError a result that does not hold; docs/errors.md). So
``except QpidError`` catches every error of the project, and ``except ValueError``
still catches bad input. Each class lives in the module that raises it; the
package :mod:`fmu_qpid` exports the runtime's.
"""

from __future__ import annotations

__all__ = ["QpidError"]


class QpidError(Exception):
    """An error of fmu-qpid (never raised itself: a subclass says what failed).

    The message names the file, key or component and what was expected or what
    happened.
    """
