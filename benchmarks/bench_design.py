"""LMI design speed on Section 7's spec (examples/specs/paper.toml):
one SDP with Clarabel and with SCS (its tolerances tightened to 1e-8), and
the full gamma-max design (bisection to 1e-3, back-off, effort bound).

    python benchmarks/bench_design.py [--no-scs]

Prints a markdown table for BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from toolbox.lmi import (LMIProblem, default_groups, quadrotor_data, scale_from_small_gamma,
                         solver_options)
from toolbox.spec import load_spec
from toolbox.synthesis import synthesize

SPEC = Path(__file__).resolve().parents[1] / "examples" / "specs" / "paper.toml"


def main(scs: bool = True) -> None:
    spec = load_spec(SPEC)
    groups = default_groups(spec)
    scale = scale_from_small_gamma(quadrotor_data(spec, 0.01, groups), "clarabel")
    rows = []
    for solver in ("clarabel", "scs") if scs else ("clarabel",):
        prob = LMIProblem(quadrotor_data(spec, 0.2, groups), solver, scale,
                          solver_opts=solver_options(solver))
        prob.solve(0.2)  # compile
        t0 = time.perf_counter()
        status = prob.solve(0.2)[0]
        rows.append((f"one SDP at gamma = 0.2, {solver}", time.perf_counter() - t0, status))
    t0 = time.perf_counter()
    res = synthesize(spec)
    rows.append(("full gamma-max design, Clarabel (bisection 1e-3, back-off, effort bound)",
                 time.perf_counter() - t0, f"gamma_max = {res.gamma_max:.5f}"))
    print("| what | time | result |")
    print("|---|---|---|")
    for label, t, out in rows:
        print(f"| {label} | {t:.2f} s | {out} |")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-scs", action="store_true")
    main(not ap.parse_args().no_scs)
