"""Co-simulation speed: steps per second of QPID.fmu + Quadrotor.fmu at dt = 1 ms,
against the in-process controller with the same plant FMU and the in-process
sampled-data loop without any FMU, all in one run. Prints a markdown table.

    python benchmarks/bench_cosim.py

Each figure is the best of several 5 s runs (5 000 steps; the loop only, the
FMU loading and initialisation excluded); the ratios compare runs of this
process.
"""

from __future__ import annotations

import platform
import tempfile
import time
from pathlib import Path

from fmu_qpid.controller import ImplicitPID
from fmu_qpid.params import SECTION7_DISTURBANCE, SECTION7_SIGMA0
from toolbox.fmi.controller_fmu import build_controller_fmu
from toolbox.fmi.cosim import CosimMap, cosimulate
from toolbox.fmi.plant_fmu import build_plant_fmu
from toolbox.sim.simulate import simulate_sampled

MAP = Path(__file__).resolve().parents[1] / "examples" / "maps" / "quadrotor.toml"
T_END, DT, REPEAT = 5.0, 1e-3, 5


def best_rate(run) -> float:
    return max(T_END / DT / run() for _ in range(REPEAT))


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        qpid = build_controller_fmu("paper-sat", Path(tmp) / "QPID.fmu")
        plant = build_plant_fmu(Path(tmp) / "Quadrotor.fmu", model="paper")
        m = CosimMap.from_toml(MAP)

        def cosim(ctrl):
            return lambda: cosimulate(ctrl, plant, t_end=T_END, dt=DT,
                                      cosim_map=m).meta["wall_time_s"]

        def in_process():
            t0 = time.perf_counter()
            simulate_sampled(ImplicitPID("paper-sat"), SECTION7_SIGMA0, T_END, DT,
                             d=SECTION7_DISTURBANCE, substeps=4)
            return time.perf_counter() - t0

        rates = {}
        for _ in range(2):   # interleaved, so that a noisy moment hits all three
            for name, run in (("fmu", cosim(qpid)), ("adapter", cosim("paper-sat")),
                              ("sampled", in_process)):
                rates[name] = max(rates.get(name, 0.0), best_rate(run))
    print(f"machine: {platform.machine()}, Python {platform.python_version()}\n")
    print("| what (paper-sat, dt = 1 ms, 5 s, Section 7's sigma0 and d) | steps/s |")
    print("|---|---|")
    print(f"| QPID.fmu + Quadrotor.fmu (fmpy FMU2Slave, both FMUs) | {rates['fmu']:,.0f} |")
    print(f"| in-process controller (same ControllerAdapter) + Quadrotor.fmu "
          f"| {rates['adapter']:,.0f} |")
    print(f"| simulate_sampled, no FMU (RK4 in numpy, 4 substeps) | {rates['sampled']:,.0f} |")
    print(f"| ratio FMU-wrapped / in-process controller | {rates['fmu'] / rates['adapter']:.2f} |")


if __name__ == "__main__":
    main()
