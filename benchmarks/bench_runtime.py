"""Runtime speed: V solve, controller step (against an LQR-style step), and a
6 s continuous closed loop. Prints a markdown table for docs/benchmarks.md.

    python benchmarks/bench_runtime.py

Figures are medians of repeated timing runs in one process; comparisons are
ratios measured in the same run.
"""

from __future__ import annotations

import platform
import statistics
import time
import warnings

import numpy as np

from fmu_qpid.controller import ImplicitPID
from fmu_qpid.coordinates import sigma_to_zeta
from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid.homogeneous import ImplicitLyapunov
from fmu_qpid.params import SECTION7_SIGMA0


def per_call(fn, n=20000, repeat=7) -> float:
    """Median seconds per call."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        times.append((time.perf_counter() - t0) / n)
    return statistics.median(times)


def main() -> None:
    design = load_design("paper-sat")
    lyap = ImplicitLyapunov(design.P)
    sigma = np.array(SECTION7_SIGMA0) * 0.5
    zeta = sigma_to_zeta(sigma)
    V = lyap(zeta)
    rows = []
    cold = per_call(lambda: lyap(zeta))
    warm = per_call(lambda: lyap(zeta, V * 1.001))
    rows.append(("V solve, cold start", cold))
    rows.append(("V solve, warm start (previous V off by 0.1 %)", warm))

    ctrl = ImplicitPID(design)
    state = {"t": 0.0}

    def step():
        state["t"] += 1e-3
        ctrl.step(state["t"], sigma)

    ctrl.step(0.0, sigma)
    t_step = per_call(step)
    rows.append(("implicit PID step (paper-sat, 1 ms samples)", t_step))

    # the semi-implicit law of the same design at the same 1 ms samples, interleaved
    # with the explicit step so that the ratio comes from one stretch of machine time
    semi = ImplicitPID(design, discretization="semi_implicit", sample_time=1e-3)
    state_s = {"t": 0.0}

    def semi_step():
        state_s["t"] += 1e-3
        semi.step(state_s["t"], sigma)

    semi.step(0.0, sigma)
    pairs = [(per_call(step, n=5000, repeat=1), per_call(semi_step, n=5000, repeat=1))
             for _ in range(7)]
    t_semi = statistics.median(b for _, b in pairs)
    semi_ratio = statistics.median(b / a for a, b in pairs)
    rows.append(("semi-implicit step (paper-sat, h = 1 ms)", t_semi))

    # along a real closed-loop trajectory (1 ms samples): the warm start is the
    # extrapolation of the last two V, as in the FMU
    from toolbox.sim.simulate import simulate_sampled
    traj = simulate_sampled(ImplicitPID(design), SECTION7_SIGMA0, 2.0, 1e-3)
    S, T = traj.states(), traj.t
    along = []
    for _ in range(5):
        ctrl.reset()
        t0 = time.perf_counter()
        for k in range(len(T)):
            ctrl.step(T[k], S[k])
        along.append((time.perf_counter() - t0) / len(T))
    rows.append(("implicit PID step along a 2 s closed-loop trajectory (paper-sat, 1 ms)",
                 statistics.median(along)))

    K = design.K
    zI = np.zeros(4)

    def lqr_step():  # u = -K x + integral, the classical 4x12 mat-vec step
        return K.dot(sigma) + zI

    t_lqr = per_call(lqr_step)
    rows.append(("LQR-style step (4x12 mat-vec)", t_lqr))

    loops = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from toolbox.sim.scenarios import SCENARIOS
        for name in ("pid_d", "pid_delay_sat"):
            walls = []
            for _ in range(3):
                t0 = time.perf_counter()
                res = SCENARIOS[name].run()
                walls.append(time.perf_counter() - t0)
            loops.append((name, statistics.median(walls), res.meta["nfev"]))

    print(f"machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}, "
          f"numpy {np.__version__}")
    print()
    print("| what | time |")
    print("|---|---|")
    for label, t in rows:
        print(f"| {label} | {t * 1e6:.2f} µs |")
    print(f"| ratio implicit step / LQR step | {t_step / t_lqr:.1f} |")
    print(f"| ratio semi-implicit step / explicit step (interleaved pairs) | {semi_ratio:.2f} |")
    # (the number of right-hand sides moves by ~10 % with round-off: a relative
    # change of 1e-15 in ubar changes LSODA's steps; the trajectory stays within
    # the integration tolerance)
    for name, w, nfev in loops:
        print(f"| 6 s continuous closed loop, scenario {name} (rtol 1e-6; {nfev} right-hand sides) "
              f"| {w:.2f} s |")


if __name__ == "__main__":
    main()
