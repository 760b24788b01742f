"""The LMIs of Eq. (29): certification and synthesis on two routes.

``data`` holds what both routes share (the checks, the blocks' numbers, the numpy
re-check in P-form, the certificate), ``gamma_search`` the gamma_max search below
both routes, ``direct`` and ``cvxpy_route`` the two routes (conic data handed to
Clarabel or SCS directly, and cvxpy), ``diagnose`` why a request has no point, and
``certification`` and ``synthesis`` one driver each. The entry points are re-exported
here: ``from toolbox.design.lmi import certify, synthesize``.
"""

from toolbox.design.lmi.certification import certificate_of, certify
from toolbox.design.lmi.data import Certificate, InfeasibleError
from toolbox.design.lmi.diagnose import explain_infeasible
from toolbox.design.lmi.synthesis import (
    Synthesis,
    gamma_max_by_status,
    synthesize,
    synthesize_generic,
)

__all__ = ["Certificate", "InfeasibleError", "Synthesis", "certificate_of", "certify",
           "explain_infeasible", "gamma_max_by_status", "synthesize", "synthesize_generic"]
