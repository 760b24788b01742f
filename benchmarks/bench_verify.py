"""Speed of ``qpid verify`` (issue 12: at most 30 s per design) for ``paper-pid`` and
for the design synthesised from examples/specs/paper.toml.

    python benchmarks/bench_verify.py [--repeat N]

In-process: the minimum over N runs of :func:`toolbox.verify.check.verify` (wall and
CPU time: the machines are shared, and the load moves the wall time), with its
parts (closed-loop trajectory, the graph against the runtime, the IPOPT
searches on the vertex models, Eq. 17, the rigid body, bounds/thrust/initial
set). End to end: one ``qpid verify --design ... --json`` in a fresh process
(imports, casadi and the Modelica translation included). Prints a markdown
table for docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SPEC = Path(__file__).resolve().parents[1] / "examples" / "specs" / "paper.toml"


def main(repeat: int = 3) -> None:
    from toolbox.cli.design import _synthesised_design
    from toolbox.design.spec import load_spec
    from toolbox.design.lmi.synthesis import synthesize
    from toolbox.verify.check import verify

    spec = load_spec(SPEC)
    synth = _synthesised_design(spec, synthesize(spec), "paper-toml")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "paper-toml.json"
        synth.to_json(path)
        for label, arg in (("paper-pid", "paper-pid"), ("design of paper.toml", str(path))):
            best, rep, cpu = float("inf"), None, float("inf")
            for _ in range(repeat):
                c0 = time.process_time()
                r = verify(arg)
                cpu = min(cpu, time.process_time() - c0)
                if r.wall_time_s < best:
                    best, rep = r.wall_time_s, r
            parts = ", ".join(f"{k} {v:.2f}" for k, v in rep.timings.items())
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, "-m", "toolbox.cli", "verify", "--design", arg,
                                   "--json"], capture_output=True, text=True)
            cli = time.perf_counter() - t0
            ok = json.loads(proc.stdout)["ok"] if proc.stdout else None
            rows.append((label, best, cpu, parts, cli, proc.returncode, ok, len(rep.checks)))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"load average at the end: {load:.1f} ({os.cpu_count()} CPUs)")
    print("| design | verify() in-process, wall (CPU) | parts, wall (s) | "
          "`qpid verify --json`, fresh process | exit | checks |")
    print("|---|---|---|---|---|---|")
    for label, best, cpu, parts, cli, code, ok, n in rows:
        print(f"| {label} | {best:.2f} s ({cpu:.2f} s) | {parts} | {cli:.2f} s | "
              f"{code} (ok: {ok}) | {n} |")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    main(ap.parse_args().repeat)
