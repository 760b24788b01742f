"""Speed of the compiled controller, each figure measured in the same run as its
reference. Prints a markdown table for docs/benchmarks.md.

    python benchmarks/bench_compiled.py [--part step|python|cosim|host|all] [--repeat N]

- ``step``: one controller step in C (the generated kernel, V solved cold) in a C
  loop over a recorded 2 s closed loop of paper-sat, with the explicit law and
  with the semi-implicit law (h = 1 ms), against a 4 x 12 mat-vec (an LQR-style
  step) over the same measurements (``bench_kernel.c``, the three interleaved);
- ``python``: ImplicitPID.step through the kernel (ctypes) against the numpy
  step, both along the same trajectory, for each law;
- ``cosim``: qpid cosim's master with the C controller FMU and the plant FMU
  against the Python FMU and the same plant (Section 7's map, 5 s at 1 ms), with
  each law;
- ``host``: the C host (examples/c_host/cosim_host.c) over the C FMU and the
  plant FMU against the master over the same two FMUs.

Every figure is the best of ``--repeat`` runs (the loop only: building,
loading and initialisation excluded); runs of a comparison are interleaved so
that a noisy moment of this shared machine hits both.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from fmu_qpid.controller import ImplicitPID
from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid.params import SECTION7_DISTURBANCE, SECTION7_SIGMA0

ROOT = Path(__file__).resolve().parents[1]
MAP = ROOT / "examples" / "maps" / "quadrotor.toml"
HOST = ROOT / "examples" / "c_host" / "cosim_host.c"
DESIGN = "paper-sat"
DT = 1e-3           # the samples of the recorded trajectory, and the semi-implicit law's h
rows: list[tuple[str, str, str]] = []


def trajectory():
    from toolbox.sim.simulate import simulate_sampled
    res = simulate_sampled(ImplicitPID(DESIGN), SECTION7_SIGMA0, 2.0, DT, d=SECTION7_DISTURBANCE)
    return res.t, np.ascontiguousarray(res.states())


def part_step(tmp: Path, repeat: int) -> None:
    from fmu_qpid.kernel import parameter_vector
    from toolbox.compiled.codegen import write_kernel_sources
    from toolbox.compiled.cbuild import c_double, find_compiler

    d = load_design(DESIGN)
    _, S = trajectory()
    src = tmp / "kernel"
    src.mkdir()
    names = write_kernel_sources(d, src)
    par = parameter_vector(d.integral, d.saturation, None)
    semi = parameter_vector(d.integral, d.saturation, None, "semi_implicit", DT)
    (src / "bench_data.h").write_text(
        "static const double BENCH_K[4][12] = {"
        + ",".join("{" + ",".join(c_double(v) for v in row) + "}" for row in d.K) + "};\n"
        + "static const double BENCH_PARAMETERS[] = {" + ",".join(map(c_double, par)) + "};\n"
        + "static const double BENCH_PARAMETERS_SEMI[] = {" + ",".join(map(c_double, semi))
        + "};\n")
    exe = tmp / "bench_kernel"
    cmd = [find_compiler("gcc", "the benchmark"), "-O2", "-std=c99", f"-I{src}",
           str(ROOT / "benchmarks" / "bench_kernel.c"),
           *[str(src / n) for n in names if n.endswith(".c")], "-o", str(exe), "-lm"]
    subprocess.run(cmd, check=True)
    S.tofile(tmp / "states.bin")
    out = subprocess.run([str(exe), str(tmp / "states.bin"), str(len(S)), str(20 * repeat),
                          repr(DT)], check=True, capture_output=True, text=True).stdout.split()
    kernel_ns, semi_ns, lqr_ns = float(out[1]), float(out[3]), float(out[5])
    rows.append(("one controller step in C (generated kernel, V cold: 3 + 4 Newton steps), "
                 f"along a 2 s closed loop of {DESIGN} ({len(S)} samples)",
                 f"{kernel_ns / 1e3:.3f} µs", "≤ 0.5 µs"))
    rows.append(("the same with the semi-implicit law (h = 1 ms), same states, same run",
                 f"{semi_ns / 1e3:.3f} µs", ""))
    rows.append(("ratio semi-implicit / explicit step, C", f"{semi_ns / kernel_ns:.2f}", ""))
    rows.append(("4×12 mat-vec in C over the same samples (an LQR-style step)",
                 f"{lqr_ns / 1e3:.3f} µs", ""))
    rows.append(("ratio generated step / mat-vec, C", f"{kernel_ns / lqr_ns:.1f}", ""))


def part_python(tmp: Path, repeat: int) -> None:
    from toolbox.compiled.codegen import build_kernel

    T, S = trajectory()
    lib = build_kernel(load_design(DESIGN), tmp / "kernel.so")
    si = {"discretization": "semi_implicit", "sample_time": DT}
    ctrls = {"numpy": ImplicitPID(DESIGN), "kernel": ImplicitPID(DESIGN, kernel=lib),
             "numpy_si": ImplicitPID(DESIGN, **si), "kernel_si": ImplicitPID(DESIGN, kernel=lib, **si)}
    best = {k: np.inf for k in ctrls}
    Tl = T.tolist()
    for _ in range(repeat):
        for name, c in ctrls.items():           # interleaved
            c.reset()
            step = c.step
            t0 = time.perf_counter()
            for k in range(len(Tl)):
                step(Tl[k], S[k])
            best[name] = min(best[name], (time.perf_counter() - t0) / len(Tl))
    rows.append(("ImplicitPID.step through the kernel (ctypes), along the same trajectory",
                 f"{best['kernel'] * 1e6:.2f} µs", "≤ 3 µs"))
    rows.append(("ImplicitPID.step in numpy (the reference), same trajectory",
                 f"{best['numpy'] * 1e6:.2f} µs", ""))
    rows.append(("ratio numpy / kernel step", f"{best['numpy'] / best['kernel']:.1f}", ""))
    rows.append(("ImplicitPID.step through the kernel, semi-implicit law (h = 1 ms), same "
                 "trajectory", f"{best['kernel_si'] * 1e6:.2f} µs", ""))
    rows.append(("ImplicitPID.step in numpy, semi-implicit law, same trajectory",
                 f"{best['numpy_si'] * 1e6:.2f} µs", ""))
    rows.append(("ratio numpy / kernel step, semi-implicit",
                 f"{best['numpy_si'] / best['kernel_si']:.1f}", ""))


def _fmus(tmp: Path):
    from toolbox.fmi.controller_fmu import build_controller_fmu
    from toolbox.fmi.plant_fmu import build_plant_fmu

    c = build_controller_fmu(DESIGN, tmp / "c.fmu", backend="c")
    py = build_controller_fmu(DESIGN, tmp / "py.fmu")
    plant = build_plant_fmu(tmp / "Quadrotor.fmu", model="paper")
    return c, py, plant


def _master_rate(controller, plant, m, **kw) -> float:
    from toolbox.fmi.cosim import cosimulate
    res = cosimulate(str(controller), plant, t_end=5.0, dt=1e-3, cosim_map=m, **kw)
    return 5000 / res.meta["wall_time_s"]


def part_cosim(tmp: Path, repeat: int, fmus=None) -> None:
    from toolbox.fmi.cosim import CosimMap

    c, py, plant = fmus or _fmus(tmp)
    m = CosimMap.from_toml(MAP)
    os.environ["QPID_CACHE_DIR"] = str(tmp / "cache")    # (the kernel, built once here)
    si = {"discretization": "semi_implicit", "sample_time": DT}
    best = {"c": 0.0, "py": 0.0, "numpy": 0.0, "kernel": 0.0, "c_si": 0.0, "py_si": 0.0}
    for _ in range(repeat):
        best["c"] = max(best["c"], _master_rate(c, plant, m))
        best["py"] = max(best["py"], _master_rate(py, plant, m))
        best["c_si"] = max(best["c_si"], _master_rate(c, plant, m, controller_parameters=si))
        best["py_si"] = max(best["py_si"], _master_rate(py, plant, m, controller_parameters=si))
        best["numpy"] = max(best["numpy"], _master_rate(DESIGN, plant, m))
        best["kernel"] = max(best["kernel"], _master_rate(DESIGN, plant, m, kernel=True))
    rows.append(("qpid cosim master: C controller FMU + plant FMU (paper-sat, 1 ms, 5 s, "
                 "Section 7's map)", f"{best['c']:,.0f} steps/s", "≥ 40 000"))
    rows.append(("qpid cosim master: Python controller FMU + plant FMU, same run",
                 f"{best['py']:,.0f} steps/s", ""))
    rows.append(("ratio C FMU / Python FMU", f"{best['c'] / best['py']:.1f}", ""))
    rows.append(("qpid cosim master: C controller FMU, semi-implicit law (parameters "
                 "discretization, sample_time = 1 ms) + plant FMU, same run",
                 f"{best['c_si']:,.0f} steps/s", ""))
    rows.append(("qpid cosim master: Python controller FMU, semi-implicit law + plant FMU, "
                 "same run", f"{best['py_si']:,.0f} steps/s", ""))
    rows.append(("ratio C FMU / Python FMU, semi-implicit", f"{best['c_si'] / best['py_si']:.1f}",
                 ""))
    rows.append(("qpid cosim master, in-process controller (numpy) + plant FMU",
                 f"{best['numpy']:,.0f} steps/s", ""))
    rows.append(("qpid cosim master, in-process controller through the kernel "
                 "(`--kernel`) + plant FMU", f"{best['kernel']:,.0f} steps/s", ""))


def part_host(tmp: Path, repeat: int, fmus=None) -> None:
    from toolbox.compiled.cbuild import fmi_headers, find_compiler
    from toolbox.fmi.cosim import CosimMap, write_host_config

    c, _, plant = fmus or _fmus(tmp)
    m = CosimMap.from_toml(MAP)
    exe = tmp / "cosim_host"
    subprocess.run([find_compiler("gcc", "the C host"), "-O2", "-std=c99", f"-I{fmi_headers()}",
                    str(HOST), "-o", str(exe), "-ldl"], check=True)
    cfg = write_host_config(c, plant, tmp / "host", t_end=5.0, dt=1e-3, cosim_map=m)
    best = {"host": 0.0, "master": 0.0}
    for _ in range(repeat):
        out = subprocess.run([str(exe), str(cfg), str(tmp / "host.csv")], check=True,
                             capture_output=True, text=True, env={}).stdout
        best["host"] = max(best["host"], float(out.split("steps_per_s")[1]))
        best["master"] = max(best["master"], _master_rate(c, plant, m))
    rows.append(("C host closed loop (dlopen of both FMUs, no Python), same FMUs and map",
                 f"{best['host']:,.0f} steps/s", "≥ 500 000"))
    rows.append(("the Python master over the same two FMUs, same run",
                 f"{best['master']:,.0f} steps/s", ""))
    rows.append(("ratio C host / Python master", f"{best['host'] / best['master']:.1f}", ""))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--part", default="all", choices=["step", "python", "cosim", "host", "all"])
    ap.add_argument("--repeat", type=int, default=7)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if a.part in ("step", "all"):
            part_step(tmp, a.repeat)
        if a.part in ("python", "all"):
            part_python(tmp, a.repeat)
        fmus = _fmus(tmp) if a.part in ("cosim", "host", "all") else None
        if a.part in ("cosim", "all"):
            part_cosim(tmp, a.repeat, fmus)
        if a.part in ("host", "all"):
            part_host(tmp, a.repeat, fmus)
    load = os.getloadavg()[0]
    print(f"machine: {platform.machine()}, Python {platform.python_version()}, numpy "
          f"{np.__version__}; load average {load:.2f} on {os.cpu_count()} cores\n")
    print("| what | figure | goal |")
    print("|---|---|---|")
    for what, fig, goal in rows:
        print(f"| {what} | {fig} | {goal} |")


if __name__ == "__main__":
    main()
