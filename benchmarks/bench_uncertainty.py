"""Synthesis with parameter ranges against the nominal spec, in one run:
examples/specs/paper.toml, the same with [uncertainty] mass -5..+5 % and the three
inertias +-20 % (16 input vertices, 128 pairs (A_i, B_j) in block (a)), and
examples/specs/robust.toml (128 pairs, the rotor blocks, the rigid body's rounds; the
synthesis only: `qpid design` adds the sampled test).

    python benchmarks/bench_uncertainty.py [--repeat N]

Each time is the minimum over N repetitions (the machines are shared); the ratio is
of the two minima. Prints a markdown table for docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import time
import tomllib
from pathlib import Path

from fmu_qpid.params import DesignSpec
from toolbox.design.lmi.synthesis import synthesize

SPEC = Path(__file__).resolve().parents[1] / "examples" / "specs" / "paper.toml"


ROBUST = SPEC.with_name("robust.toml")


def specs() -> tuple[DesignSpec, DesignSpec, DesignSpec]:
    data = tomllib.loads(SPEC.read_text())
    nominal = DesignSpec.from_dict(data)
    p = data["params"]
    data["uncertainty"] = {"mass": [0.95 * p["mass"], 1.05 * p["mass"]],
                           **{k: [0.8 * p[k], 1.2 * p[k]] for k in ("Ixx", "Iyy", "Izz")}}
    return (nominal, DesignSpec.from_dict(data),
            DesignSpec.from_dict(tomllib.loads(ROBUST.read_text())))


def main(repeat: int = 1) -> None:
    rows = []
    labels = ("paper.toml", "paper.toml, mass +-5 %, inertias +-20 %",
              "robust.toml (rotors, rigid body, mass and inertias +-20 %)")
    for label, spec in zip(labels, specs()):
        best, res = float("inf"), None
        for _ in range(repeat):
            t0 = time.perf_counter()
            res = synthesize(spec)
            best = min(best, time.perf_counter() - t0)
        pairs = len(res.data.A_list)
        rows.append((label, pairs, res.gamma_max, best))
    print("| spec | pairs in (a) | gamma_max | synthesis time |")
    print("|---|---|---|---|")
    for label, pairs, gmax, t in rows:
        print(f"| {label} | {pairs} | {gmax:.4f} | {t:.1f} s |")
    print(f"| ratio ranges / nominal | {rows[1][1] / rows[0][1]:.0f} | | {rows[1][3] / rows[0][3]:.1f} |")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=1)
    main(repeat=ap.parse_args().repeat)
