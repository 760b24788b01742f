"""The two built-in designs of Section 7, certified here and shipped as JSON.

``paper-pid``: the first printed K (state constraints |phi|, |theta| <= pi/6,
|psi_dot| <= 0.9), gamma = 0.21, integral on, no saturation.
``paper-sat``: the second printed K (state constraints dropped, Lemma 1's
embedding kept), gamma = 0.1, saturation V_a = 0.2, V_b = 1.

Regenerate with ``python -m toolbox.design.builtin`` (``--fresh`` to solve again).
The tests check the shipped files against a fresh certification on the
invariants (gamma, every block's room, the safe sample time); the P of a
fresh run need not be the shipped one, since a certificate is not unique,
and REPRODUCTION.md's numbers are for the shipped P.
"""

from __future__ import annotations

import contextlib
import json

import numpy as np

from fmu_qpid.artifacts.design import Design, builtin_path
from fmu_qpid.params import SECTION7_SIGMA0, Constraints, DesignSpec

from toolbox.design.lmi import InfeasibleError, certificate_of, certify
from toolbox.sim.hold import safe_sample_time


def _K(rows: dict[int, dict[int, float]]) -> np.ndarray:
    K = np.zeros((4, 12))
    for i, row in rows.items():
        for j, v in row.items():
            K[i, j - 1] = v          # the paper's 1-based sigma columns
    return K


#: Section 7, first gain (gamma = 0.21).
PAPER_K1 = _K({0: {1: -65.00, 3: -76.84, 5: -199.95, 9: -1.24},
               1: {2: -110.09, 4: -134.17, 6: -332.58, 10: -1.91},
               2: {7: -0.30, 11: -0.83},
               3: {8: -20.56, 12: -35.96}})
#: Section 7, second gain (gamma = 0.1, state constraints dropped).
PAPER_K2 = _K({0: {1: -0.19, 3: -0.23, 5: -0.82, 9: -0.087},
               1: {2: -0.20, 4: -0.25, 6: -0.82, 10: -0.085},
               2: {7: -4.54, 11: -2.86},
               3: {8: -0.05, 12: -0.03}})

#: The lower bound on V inside D_r that simulations of the unsaturated
#: paper-pid use past the settling instant (NOTES.md, "Pitfalls"); it also
#: fixes the V range of its safe sample time.
PAPER_PID_V_FLOOR = 0.05

#: Section 7's setting for synthesis (``qpid design`` without ``--spec``, and
#: ``examples/specs/paper.toml``, which a test checks against it): the paper's
#: airframe, bounds, d and sigma0; Delta = 0.7, q = 0.25 (Delta and q are not
#: printed; REPRODUCTION.md), Theorem 2's initial block (f) as Eq. (32).
SYNTHESIS_SPEC = DesignSpec(Delta=0.7, q=0.25, sigma0=SECTION7_SIGMA0,
                            initial_condition="theorem2")

BUILTINS = {
    "paper-pid": dict(K=PAPER_K1, gamma=0.21, saturation=None,
                      spec=DesignSpec(sigma0=SECTION7_SIGMA0, initial_condition="inside"),
                      V_range=(PAPER_PID_V_FLOOR, 1.0)),
    "paper-sat": dict(K=PAPER_K2, gamma=0.1, saturation=(0.2, 1.0),
                      spec=DesignSpec(constraints=Constraints(embedding_only=True),
                                      sigma0=SECTION7_SIGMA0, initial_condition="inside",
                                      thrust=False),
                      V_range=(0.2, 1.0)),
}


def build(name: str, progress=None, P: np.ndarray | None = None) -> Design:
    """Certify a built-in K and return the design (with P and the safe sample time).

    ``P`` given: keep that certificate (checked in P-form, no solve), as
    ``main`` does for the shipped files while their P still holds with room.
    """
    b = BUILTINS[name]
    if P is None:
        cert = certify(b["K"], b["gamma"], b["spec"], progress=progress)
    else:
        cert = certificate_of(b["K"], P, b["gamma"], b["spec"])
    design = Design(name=name, K=b["K"], P=cert.P, q=b["spec"].q, gamma=b["gamma"],
                    input_scaling=b["spec"].params.input_scaling(), saturation=b["saturation"],
                    integral=True, spec=b["spec"].to_dict(), certificate=cert.summary())
    st = safe_sample_time(design, b["V_range"])
    return Design(**{**design.__dict__, "sample_time": st})


def main(argv: list[str] | None = None) -> None:
    """Rewrite the shipped designs: their P is kept while it still certifies K with the
    stated room (a certificate is not unique, and REPRODUCTION.md's numbers are for
    the shipped P); ``--fresh`` solves again."""
    import sys
    fresh = "--fresh" in (sys.argv[1:] if argv is None else argv)
    for name in BUILTINS:
        P = None
        if not fresh:
            with contextlib.suppress(ValueError, OSError):
                P = Design.from_dict(json.loads(builtin_path(name).read_text())).P
        try:
            d = build(name, P=P)
        except InfeasibleError:
            d = build(name)
        d.to_json(builtin_path(name))
        print(f"{name}: certified gamma = {d.gamma} ({d.certificate['solver']}), min margin "
              f"{d.certificate['min_margin']:.3g}, safe dt = {d.safe_dt:.3g} s")


if __name__ == "__main__":
    main()
