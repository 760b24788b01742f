"""``qpid verify``: every claim of a design re-derived with casadi and IPOPT.

``from toolbox.verify import verify``: the entry point (:func:`toolbox.verify.check.verify`).
"""

from toolbox.verify.check import Report, verify

__all__ = ["verify", "Report"]
