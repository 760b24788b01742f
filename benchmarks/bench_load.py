"""First-contact times: loading and checking a design, build-fmu, design, --help, each in a
fresh Python process, with two busy-loop processes keeping both cores of a 2-core machine
busy for the whole run (``--no-busy`` to leave them out). Prints a markdown table.

    python benchmarks/bench_load.py [--repeat 5] [--no-busy] [--demo]

Each figure is the median (with the range) of ``--repeat`` wall times of a whole child
process, from its start to its exit, and the median of its CPU time (user + system: less
sensitive to other work on the machine; the load average is printed), in the
environment of this process less the thread-count variables (OPENBLAS_NUM_THREADS,
OMP_NUM_THREADS, MKL_NUM_THREADS): the default a new user has. The qpid commands run
as ``python -m toolbox.cli``. Rows:

- load and check paper-pid: ``ImplicitPID("paper-pid")`` (the certificate, numpy) and
  ``toolbox.sim.hold.flyable`` on its design (the sample-time tables confirmed, scipy);
- the same check with the BLAS left at its default thread count (the check's
  single-thread context removed in that child): the effect of threadpoolctl;
- the search the check replaces (``safe_sample_time`` of paper-pid: every row of both
  tables searched again, one BLAS thread);
- ``qpid --help``, ``qpid build-fmu --design paper-pid`` (Python backend) and
  ``qpid design --spec examples/specs/paper.toml``.

``--demo`` also runs ``qpid demo`` once (minutes) and prints its stages' times from its
output.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

LOAD = ("from fmu_qpid.controller import ImplicitPID; from toolbox.sim.hold import flyable; "
        "flyable(ImplicitPID('paper-pid').checked)")
LOAD_THREADED = ("import contextlib; from toolbox.sim import hold; "
                 "hold.single_threaded = contextlib.nullcontext; " + LOAD)
SEARCH = ("from fmu_qpid.artifacts.resolve import load_design; from toolbox.sim.hold import "
          "safe_sample_time; from toolbox.threads import single_threaded; "
          "d = load_design('paper-pid')\nwith single_threaded(): "
          "safe_sample_time(d, d.sample_time['V_range'])")


def child_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARIABLES}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env.setdefault("MPLBACKEND", "Agg")
    return env


def cpu_of_children() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def wall(args: list[str], cwd: Path) -> tuple[float, float]:
    """Wall and CPU time (s, user + system, with the child's own children) of one child
    process; raises if it fails."""
    t0, c0 = time.perf_counter(), cpu_of_children()
    r = subprocess.run(args, cwd=cwd, env=child_env(), capture_output=True, text=True)
    dt, dc = time.perf_counter() - t0, cpu_of_children() - c0
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} exited {r.returncode}:\n{r.stdout}\n{r.stderr}")
    return dt, dc


def busy(n: int) -> list[subprocess.Popen]:
    """n processes that spin until terminated."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--no-busy", action="store_true")
    ap.add_argument("--demo", action="store_true")
    a = ap.parse_args()
    py, cli = sys.executable, [sys.executable, "-m", "toolbox.cli"]
    n_busy = 0 if a.no_busy else 2
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))     # (the spinners are stopped)
    spinners = busy(n_busy)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            cases = [
                ("load and check paper-pid", [py, "-c", LOAD], "≤ 1 s"),
                ("the same, BLAS threads at their default", [py, "-c", LOAD_THREADED], ""),
                ("the search it replaces (both tables of paper-pid, 1 thread)",
                 [py, "-c", SEARCH], ""),
                ("`qpid --help`", [*cli, "--help"], ""),
                ("`qpid build-fmu --design paper-pid`",
                 [*cli, "build-fmu", "--design", "paper-pid", "--out", str(tmp / "Q.fmu")],
                 "≤ 3 s"),
                ("`qpid design --spec examples/specs/paper.toml`",
                 [*cli, "design", "--spec", str(ROOT / "examples/specs/paper.toml"), "--out",
                  str(tmp / "d.json")], ""),
            ]
            print(f"{platform.machine()}, {os.cpu_count()} cores, Python "
                  f"{platform.python_version()}; {n_busy} busy-loop processes running; "
                  f"load average at the start {os.getloadavg()[0]:.1f}; median of "
                  f"{a.repeat} fresh processes (range)\n")
            print("| what | wall time | range | CPU time | goal |\n|---|---|---|---|---|")
            for name, args, goal in cases:
                times, cpus = zip(*(wall(args, tmp) for _ in range(a.repeat)))
                print(f"| {name} | {statistics.median(times):.2f} s | "
                      f"{min(times):.2f}–{max(times):.2f} s | {statistics.median(cpus):.2f} s "
                      f"| {goal} |", flush=True)
            print(f"\nload average at the end {os.getloadavg()[0]:.1f}")
            if a.demo:
                t0 = time.perf_counter()
                r = subprocess.run([*cli, "demo", "--out", str(tmp / "demo")], cwd=tmp,
                                   env=child_env(), capture_output=True, text=True)
                print(f"\n`qpid demo`: exit {r.returncode}, {time.perf_counter() - t0:.0f} s "
                      "wall; its output:\n")
                print(r.stdout[-6000:])
    finally:
        for p in spinners:
            p.terminate()
            p.wait()


if __name__ == "__main__":
    main()
