"""The noisy sampled test: its noise-free and noisy runs in one batch against two batches.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_sampled.py [--spec SPEC.toml] [--repeat 3]

The design is examples/specs/rotors.toml with compare's noise levels as its [design]
noise bound, the rigid body and a 5 ms semi-implicit sampled test (the spec of
tests/test_noise.py's fixture), or ``--spec``'s design (which must have ``sample_time``
and ``noise``). It is designed once; then the test's starts are flown for its horizon
on each model, as ``toolbox.studies.sampled_check.fly`` twice (without and with the
noise) and as ``fly_both`` (one batch of both), ``--repeat`` times. Prints markdown rows
for docs/benchmarks.md: medians with the range, the ratio taken within each repeat.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
NOISE = [0.005, 0.005, 0.01, 0.01, 0.005, 0.005, 0.005, 0.005, 0.02, 0.02, 0.01, 0.02]


def tested_design(spec_path: Path | None):
    """The design of ``spec_path`` (or of rotors.toml with noise, rigid body, 5 ms)."""
    from fmu_qpid.params import DesignSpec
    from toolbox.cli.design import _synthesised_design
    from toolbox.design.lmi.synthesis import synthesize
    from toolbox.design.spec import load_spec

    if spec_path is None:
        data = load_spec(ROOT / "examples" / "specs" / "rotors.toml").to_dict()
        data["design"].update(sample_time=5e-3, law="semi_implicit", sample_runs=2,
                              noise=NOISE, rigid_body=True, rigid_body_level=1e-5)
        spec = DesignSpec.from_dict(data, where="bench")
    else:
        spec = load_spec(spec_path)
    if spec.sample_time is None or spec.noise is None:
        raise SystemExit(f"{spec_path}: the spec needs [design] sample_time and noise")
    return _synthesised_design(spec, synthesize(spec), "bench")


def _spread(xs, fmt="{:.2f}"):
    return f"{fmt.format(statistics.median(xs))} ({fmt.format(min(xs))}–{fmt.format(max(xs))})"


def main() -> None:
    from toolbox.studies.sampled_check import fly, fly_both, starts

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", type=Path)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    d = tested_design(args.spec)
    rec = d.sampled_test
    st = starts(d, rec["random_runs"], rec["seed"])
    h, law, T = rec["h"], rec["law"], rec["horizon"]
    models = ["paper"] + (["rigid_body"] if "rigid_body" in rec else [])
    print(f"| model ({st['sigma0'].shape[0]} starts, h = {h:g} s, {T:.3g} s) | two batches, s "
          "| one batch, s | ratio |")
    print("|---|---|---|---|")
    for model in models:
        two, one, ratio = [], [], []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            fly(d, h, law, st, T, model)
            fly(d, h, law, st, T, model, noise_seed=rec["seed"])
            t1 = time.perf_counter()
            fly_both(d, h, law, st, T, model, rec["seed"])
            t2 = time.perf_counter()
            two.append(t1 - t0)
            one.append(t2 - t1)
            ratio.append((t1 - t0) / (t2 - t1))
        print(f"| {model} | {_spread(two)} | {_spread(one)} | {_spread(ratio)} |")


if __name__ == "__main__":
    main()
