"""Time of tuning the four baselines by the rule for a user's design (what ``qpid compare
--design`` does the first time for any design but ``paper-pid``).

    python benchmarks/bench_tuning.py [--stop-off]

The design is examples/specs/paper.toml with a 1.2 kg airframe (arms 0.25 m), as in
tests/test_compare.py. Prints, per baseline, the tuning's wall time, its grid points
and how many probes stopped at an attitude bound (``toolbox.design.classical.tuning_run``),
and the scalar chosen; ``--stop-off`` flies every probe to the end instead (the rule
before the stop; the same scalars), for the ratio in one run of both. Markdown for
docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from unittest import mock

SPEC = Path(__file__).resolve().parents[1] / "examples" / "specs" / "paper.toml"
AIRFRAME = {"mass": 1.2, "Ixx": 9.0e-3, "Iyy": 9.4e-3, "Izz": 1.7e-2, "L_roll": 0.25,
            "L_pitch": 0.25}


def user_design():
    """The 1.2 kg design: paper.toml with the airframe replaced, synthesised."""
    import tempfile

    from toolbox.cli.design import _synthesised_design
    from toolbox.design.lmi.synthesis import synthesize
    from toolbox.design.spec import load_spec

    lines = []
    for ln in SPEC.read_text().splitlines():
        key = ln.split("=")[0].strip()
        lines.append(f"{key} = {AIRFRAME[key]!r}" if key in AIRFRAME else ln)
        if ln.strip() == "[params]":
            lines += [f"{k} = {AIRFRAME[k]!r}" for k in ("L_roll", "L_pitch")]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "user.toml"
        path.write_text("\n".join(lines) + "\n")
        spec = load_spec(path)
    assert spec.params.mass == AIRFRAME["mass"] and spec.params.L_roll == AIRFRAME["L_roll"]
    return _synthesised_design(spec, synthesize(spec), "user-1.2kg")


def tune_all(design, stop: bool) -> tuple[dict, float]:
    """build_all for ``design``; with ``stop`` False the probes fly to the end."""
    from toolbox.design import classical as C
    from toolbox.sim import simulate as S

    real = S.simulate_continuous

    def unstopped(*a, **k):
        k.pop("stop_beyond", None)
        return real(*a, **k)

    t0 = time.perf_counter()
    if stop:
        out = C.build_all(None, design=design)
    else:
        with mock.patch.object(C, "simulate_continuous", unstopped):
            out = C.build_all(None, design=design)
    return out, time.perf_counter() - t0


def main(stop_off: bool = False) -> None:
    d = user_design()
    runs = [("stop at a bound", True)] + ([("every probe to 30 s", False)] if stop_off else [])
    print("| rule | baseline | wall (s) | probes | stopped | chosen |")
    print("|---|---|---|---|---|---|")
    for label, stop in runs:
        out, total = tune_all(d, stop)
        for name, b in out.items():
            t = b.tuning
            probes = t.get("probes", [])
            stopped = sum("(the run stops there)" in (p.get("why") or "") for p in probes)
            grid = t.get("grid")
            chosen = f"{grid} = {t[grid]:.4g}" if grid else f"rho = {t.get('rho', float('nan')):.4g}"
            print(f"| {label} | {name} | {t['wall_time_s']:.1f} | {len(probes)} | {stopped} "
                  f"| {chosen} |")
        print(f"| {label} | all four | {total:.1f} | | | |")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stop-off", action="store_true",
                    help="also tune with every probe flown to the end (about 9 minutes)")
    main(ap.parse_args().stop_off)
