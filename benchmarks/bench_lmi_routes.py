"""The two routes of Eq. (29), "direct" (toolbox.design.lmi.direct) against "cvxpy"
(toolbox.design.lmi.cvxpy_route):
gamma_max and wall time of certify(K, "max") for the paper's two gains and of the
gamma-max synthesis of examples/specs/paper.toml.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_lmi_routes.py [--repeat N]

The routes run in interleaved pairs (direct, cvxpy, direct, cvxpy, ...), so both
see the same load of the shared machine; each time is the minimum over N pairs
and the ratio is that of the minima. Prints a markdown table for docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from toolbox.design.builtin import BUILTINS, PAPER_K1, PAPER_K2
from toolbox.design.lmi import certify
from toolbox.design.spec import load_spec
from toolbox.design.lmi.synthesis import synthesize

SPEC = Path(__file__).resolve().parents[1] / "examples" / "specs" / "paper.toml"
ROUTES = ("direct", "cvxpy")


def tasks():
    spec = load_spec(SPEC)
    return {
        'certify(paper-pid K, "max")':
            lambda r: certify(PAPER_K1, "max", BUILTINS["paper-pid"]["spec"], route=r).gamma,
        'certify(paper-sat K, "max")':
            lambda r: certify(PAPER_K2, "max", BUILTINS["paper-sat"]["spec"], route=r).gamma,
        "synthesize(paper.toml), gamma_max": lambda r: synthesize(spec, route=r).gamma_max,
    }


def main(repeat: int = 3) -> None:
    rows = []
    for label, run in tasks().items():
        best = {r: float("inf") for r in ROUTES}
        gamma = {}
        for _ in range(repeat):
            for r in ROUTES:
                t0 = time.perf_counter()
                gamma[r] = run(r)
                best[r] = min(best[r], time.perf_counter() - t0)
        rows.append((label, gamma, best))
    print("| what | gamma_max direct | gamma_max cvxpy | relative difference | "
          "time direct | time cvxpy | cvxpy / direct |")
    print("|---|---|---|---|---|---|---|")
    for label, g, t in rows:
        diff = abs(g["cvxpy"] - g["direct"]) / g["direct"]
        print(f"| {label} | {g['direct']:.6f} | {g['cvxpy']:.6f} | {diff:.1e} | "
              f"{t['direct']:.2f} s | {t['cvxpy']:.2f} s | {t['cvxpy'] / t['direct']:.1f} |")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    main(ap.parse_args().repeat)
