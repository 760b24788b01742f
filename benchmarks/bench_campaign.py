"""Campaign speed: the batch simulator against simulate_sampled, and 1 -> 2 dask workers.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_campaign.py [--part all|batch|kernel|dask] [--repeat 3]

Prints markdown rows for docs/benchmarks.md. Every figure is a median over the
repeats with the range beside it; ratios are taken within one repeat.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
import warnings

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid.controller import ImplicitPID  # noqa: E402
from fmu_qpid.params import SECTION7_DISTURBANCE, SECTION7_SIGMA0  # noqa: E402
from toolbox.sim.batch import simulate_batch  # noqa: E402
from toolbox.sim.initial_sets import sample_initial_set  # noqa: E402
from toolbox.sim.simulate import simulate_sampled  # noqa: E402


def _spread(xs):
    return f"{statistics.median(xs):,.0f} ({min(xs):,.0f}–{max(xs):,.0f})"


def bench_batch(repeat: int, N: int = 1000, t_end: float = 2.0, dt: float = 1e-3):
    """Simulated seconds per wall second: batch (N runs) and simulate_sampled (one run)."""
    c = ImplicitPID("paper-sat")
    s = sample_initial_set(c.design, N, seed=0)
    rows = {"batch exact_hold": [], "batch rk4": [], "batch rigid_body rk4": [],
            "simulate_sampled": [], "ratio": [], "ratio rk4": []}
    for _ in range(repeat):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t0 = time.perf_counter()
            simulate_sampled(c, SECTION7_SIGMA0, t_end, dt, d=SECTION7_DISTURBANCE)
            ref = t_end / (time.perf_counter() - t0)
            out = {}
            for label, kw in (("batch exact_hold", {}), ("batch rk4", {"integrator": "rk4"}),
                              ("batch rigid_body rk4", {"model": "rigid_body"})):
                t0 = time.perf_counter()
                simulate_batch(c, s.sigma0, t_end, dt, d=s.d, **kw)
                out[label] = N * t_end / (time.perf_counter() - t0)
        rows["simulate_sampled"].append(ref)
        for k, v in out.items():
            rows[k].append(v)
        rows["ratio"].append(out["batch exact_hold"] / ref)
        rows["ratio rk4"].append(out["batch rk4"] / ref)
    return rows


def bench_chunk(repeat: int, sizes=(16, 64, 250, 500, 1000), t_end: float = 0.5, dt: float = 1e-3):
    """Wall time per sample of the batch simulator against the batch size N (paper-sat)."""
    c = ImplicitPID("paper-sat")
    out = {}
    for N in sizes:
        s = sample_initial_set(c.design, N, seed=0)
        ts = []
        for _ in range(repeat):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                t0 = time.perf_counter()
                simulate_batch(c, s.sigma0, t_end, dt, d=s.d)
                ts.append((time.perf_counter() - t0) / round(t_end / dt) * 1e6)
        out[N] = ts
    return out


def bench_kernel_loop(repeat: int, N: int = 1000, steps: int = 200, dt: float = 1e-3):
    """The compiled kernel in a Python loop over N runs against the numpy batch: µs per
    run and sample. The kernel side steps the controller alone (N ImplicitPID objects
    through ctypes, each at its own sampled state; no plant), so it is a lower bound of
    a kernel-in-a-loop simulator; the batch side is the whole closed loop (law and
    plant), interleaved in the same repeat."""
    from toolbox.compiled.codegen import kernel_path

    c = ImplicitPID("paper-sat")
    s = sample_initial_set(c.design, N, seed=0)
    lib = kernel_path(c.design)
    ctrls = [ImplicitPID("paper-sat", kernel=lib) for _ in range(N)]
    states = [row.copy() for row in s.sigma0]
    kern, batch = [], []
    for _ in range(repeat):
        for ctrl in ctrls:
            ctrl.reset()
        t0 = time.perf_counter()
        for k in range(steps):
            t = k * dt
            for ctrl, x in zip(ctrls, states):
                ctrl.step(t, x)
        kern.append((time.perf_counter() - t0) / (steps * N) * 1e6)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t0 = time.perf_counter()
            simulate_batch(c, s.sigma0, steps * dt, dt, d=s.d)
            batch.append((time.perf_counter() - t0) / (steps * N) * 1e6)
    return kern, batch


def bench_dask(repeat: int, n: int = 4000, chunk: int = 250, t_end: float = 3.0):
    """Wall time of one campaign on a LocalCluster of 1 and of 2 workers."""
    from toolbox.studies.campaign import CampaignConfig, run_campaign

    cfg = CampaignConfig.make(load_design("paper-sat"), n, seed=0, t_end=t_end, chunk=chunk)
    res = {1: [], 2: []}
    tasks = {1: [], 2: []}
    chunk_s = {1: [], 2: []}
    load = []
    for _ in range(repeat):
        for w in (1, 2):
            with tempfile.TemporaryDirectory() as d:
                load.append(os.getloadavg()[0])
                t0 = time.perf_counter()
                rep = run_campaign(cfg, d, workers=w)
                res[w].append(time.perf_counter() - t0)
                tasks[w].append(rep["timing"]["tasks_s"])
                chunk_s[w].append(rep["compute_s"] / cfg.n_chunks)
    return cfg, res, tasks, chunk_s, load


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--part", choices=("all", "batch", "kernel", "dask"), default="all")
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}, load "
          f"{os.getloadavg()[0]:.2f}")
    if args.part == "dask":
        return _dask_table(args.repeat)
    if args.part == "kernel":
        return _kernel_table(args.repeat)
    rows = bench_batch(args.repeat)
    print("\n| what (paper-sat, h = 1 ms, 2 s, N = 1000 samples of Theorem 2's set; one core) "
          "| simulated s per wall s, median (range) |\n|---|---|")
    for k, v in rows.items():
        if not k.startswith("ratio"):
            print(f"| {k} | {_spread(v)} |")
    print(f"| ratio batch exact_hold / simulate_sampled (same repeat) | "
          f"{statistics.median(rows['ratio']):.0f} ({min(rows['ratio']):.0f}–{max(rows['ratio']):.0f}) |")
    print(f"| ratio batch rk4 / simulate_sampled (same repeat) | "
          f"{statistics.median(rows['ratio rk4']):.0f} ({min(rows['ratio rk4']):.0f}–"
          f"{max(rows['ratio rk4']):.0f}) |")
    chunks = bench_chunk(args.repeat)
    print("\n| batch size N (paper-sat, h = 1 ms) | µs per sample, median (range) | µs per run and sample |"
          "\n|---|---|---|")
    for N, ts in chunks.items():
        m = statistics.median(ts)
        print(f"| {N} | {m:,.0f} ({min(ts):,.0f}–{max(ts):,.0f}) | {m / N:.2f} |")
    if args.part == "batch":
        return
    _kernel_table(args.repeat)
    _dask_table(args.repeat)


def _kernel_table(repeat: int) -> None:
    kern, batch = bench_kernel_loop(repeat)
    ratio = [a / b for a, b in zip(kern, batch)]
    g = lambda xs: f"{statistics.median(xs):.2f} ({min(xs):.2f}–{max(xs):.2f})"  # noqa: E731
    print("\n| which simulator for a chunk (paper-sat, N = 1000, 200 samples at 1 ms) "
          "| µs per run and sample, median (range) |\n|---|---|")
    print(f"| compiled kernel in a loop, the controller alone (ctypes; no plant) | {g(kern)} |")
    print(f"| numpy batch, the whole closed loop (law and plant), same repeat | {g(batch)} |")
    print(f"| ratio kernel loop / batch | {g(ratio)} |")


def _dask_table(repeat: int) -> None:
    cfg, res, tasks, chunk_s, load = bench_dask(repeat)
    sp = [a / b for a, b in zip(res[1], res[2])]
    spt = [a / b for a, b in zip(tasks[1], tasks[2])]
    print(f"\n| campaign ({cfg.n} runs of paper-sat, {cfg.n_chunks} chunks of {cfg.chunk}, "
          f"{cfg.t_end:g} s at {cfg.dt:g} s), LocalCluster | 1 worker | 2 workers | speed-up |"
          "\n|---|---|---|---|")
    f = lambda xs: f"{statistics.median(xs):.1f} s ({min(xs):.1f}–{max(xs):.1f})"  # noqa: E731
    g = lambda xs: f"{statistics.median(xs):.2f} ({min(xs):.2f}–{max(xs):.2f})"  # noqa: E731
    print(f"| wall time of run_campaign (cluster start included) | {f(res[1])} | {f(res[2])} | {g(sp)} |")
    print(f"| from submitting the chunks to the last one written | {f(tasks[1])} | {f(tasks[2])} | "
          f"{g(spt)} |")
    print(f"| one chunk's own wall time on its worker (mean) | {f(chunk_s[1])} | {f(chunk_s[2])} | "
          "(equal when each worker has a core of its own) |")
    print(f"\nload average (1 min) before each campaign: {', '.join(f'{x:.2f}' for x in load)}")


if __name__ == "__main__":
    main()
