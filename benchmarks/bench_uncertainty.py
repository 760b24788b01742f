"""Synthesis with parameter ranges against the nominal spec, in one run:
examples/specs/paper.toml, the same with [uncertainty] mass -5..+5 % and the three
inertias +-20 % (16 input vertices, 128 pairs (A_i, B_j) in block (a)) with a full and
with a decoupled X, and examples/specs/robust.toml (128 pairs, the rotor blocks, the rigid
body's rounds; decoupled as shipped, and full) - the synthesis only: `qpid design` adds
the sampled test. A decoupled X splits each cone (a) into blocks, most of them shared by
many pairs (toolbox.design.lmi.direct.split_cones).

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


def specs() -> dict[str, DesignSpec]:
    """The specs by label, in the table's order."""
    data = tomllib.loads(SPEC.read_text())
    nominal = DesignSpec.from_dict(data)
    p = data["params"]
    data["uncertainty"] = {"mass": [0.95 * p["mass"], 1.05 * p["mass"]],
                           **{k: [0.8 * p[k], 1.2 * p[k]] for k in ("Ixx", "Iyy", "Izz")}}
    robust = tomllib.loads(ROBUST.read_text())
    out = {"paper.toml": nominal,
           "paper.toml, mass +-5 %, inertias +-20 %, full X": DesignSpec.from_dict(data)}
    data["design"]["structure"] = "decoupled"
    out["the same, decoupled X"] = DesignSpec.from_dict(data)
    out["robust.toml (rotors, rigid body, mass and inertias +-20 %), decoupled X"] = (
        DesignSpec.from_dict(robust))
    robust["design"]["structure"] = "full"
    out["robust.toml with a full X"] = DesignSpec.from_dict(robust)
    return out


def main(repeat: int = 1) -> None:
    rows = []
    for label, spec in specs().items():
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
    print(f"| ratio ranges (full X) / nominal | {rows[1][1] / rows[0][1]:.0f} | | "
          f"{rows[1][3] / rows[0][3]:.1f} |")
    print(f"| ratio full / decoupled, ranges | | | {rows[1][3] / rows[2][3]:.1f} |")
    print(f"| ratio full / decoupled, robust.toml | | | {rows[4][3] / rows[3][3]:.1f} |")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=1)
    main(repeat=ap.parse_args().repeat)
