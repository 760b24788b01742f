"""LMI design speed on Section 7's spec (examples/specs/paper.toml):
one SDP with Clarabel and with SCS (its tolerances tightened to 1e-8), the
full gamma-max design (search to 1e-3, back-off, effort bound) and the
cross-check of gamma_max by Clarabel and SCS.

    python benchmarks/bench_design.py [--no-scs] [--repeat N]

Every time is the minimum over N repetitions (the machines are shared).
Prints a markdown table for docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from toolbox.design.lmi.data import default_groups, quadrotor_data, reference_scale
from toolbox.design.lmi.direct import LMIProblem, scale_from_small_gamma, solver_options
from toolbox.design.spec import load_spec
from toolbox.design.lmi.synthesis import gamma_max_by_status, synthesize

SPEC = Path(__file__).resolve().parents[1] / "examples" / "specs" / "paper.toml"
ROTORS = SPEC.with_name("rotors.toml")


def _best(fn, repeat: int):
    """(minimum wall time, last result) of ``repeat`` calls."""
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(scs: bool = True, repeat: int = 3) -> None:
    spec = load_spec(SPEC)
    groups = default_groups(spec)
    d = quadrotor_data(spec, 0.2, groups)
    # the coordinates the design's search starts from: one solve at gamma = 0.01
    scale = scale_from_small_gamma(quadrotor_data(spec, 0.01, groups), "clarabel",
                                   reference_scale(d.A_list[0], d.B))
    rows = []
    for solver in ("clarabel", "scs") if scs else ("clarabel",):
        prob = LMIProblem(d, solver, scale, solver_opts=solver_options(solver))
        prob.solve(0.2)  # build the solver once; later solves update its data
        t, out = _best(lambda p=prob: p.solve(0.2), repeat)
        rows.append((f"one SDP at gamma = 0.2, {solver} ({prob.iterations} iterations)", t,
                     out[0]))
    counted = []
    orig = LMIProblem.solve

    def counting(self, gamma=None):
        counted.append(self.iterations)
        return orig(self, gamma)

    LMIProblem.solve = counting
    try:
        t, res = _best(lambda: synthesize(spec), repeat)
    finally:
        LMIProblem.solve = orig
    n_sdp = len(counted) // repeat
    label = (f"full gamma-max design, Clarabel ({n_sdp} SDPs: search to 1e-3, "
             "effort-bounded final solve)")
    rows.append((label, t, f"gamma_max = {res.gamma_max:.5f}, verified: {res.verify()}"))
    t, res = _best(lambda: synthesize(load_spec(ROTORS)), repeat)
    rows.append(("full gamma-max design of examples/specs/rotors.toml (8 rotor blocks (e))", t,
                 f"gamma_max = {res.gamma_max:.5f}, verified: {res.verify()}"))
    if scs:
        bracket = (0.95 * res.gamma_max, 1.05 * res.gamma_max)
        found = {}
        for solver in ("clarabel", "scs"):
            t0 = time.perf_counter()
            found[solver], hist = gamma_max_by_status(spec, solver, bracket=bracket)
            rows.append((f"cross-check gamma_max, {solver} ({len(hist)} probes)",
                         time.perf_counter() - t0, f"gamma_max = {found[solver]:.5f}"))
        diff = abs(found["clarabel"] - found["scs"]) / found["clarabel"]
        rows.append(("cross-check: relative difference", None, f"{diff:.2%}"))
    print("| what | time | result |")
    print("|---|---|---|")
    for label, t, out in rows:
        print(f"| {label} | {'' if t is None else f'{t:.3f} s'} | {out} |")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-scs", action="store_true")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    main(not args.no_scs, args.repeat)
