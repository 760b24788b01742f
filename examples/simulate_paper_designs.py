"""A student's first run: load the paper's designs, simulate, change a setting.

    python examples/simulate_paper_designs.py [--t-end 6]

Prints the settling time and the constraint margins of the paper's first K
under the constant disturbance d, with and without integral action, and the
saturated second K behind the delayed actuator of Eq. (51).
"""

import argparse
import math
import warnings

from fmu_qpid.controller import ImplicitPID
from fmu_qpid.params import SECTION7_DISTURBANCE, SECTION7_SIGMA0
from toolbox.sim.metrics import metrics
from toolbox.sim.simulate import Actuator, simulate_continuous


def main(t_end: float = 6.0) -> dict:
    runs = {
        "implicit PID, first K": (ImplicitPID("paper-pid", V_floor=0.05), None),
        "implicit PD, first K": (ImplicitPID("paper-pid", integral=False, V_floor=0.05), None),
        "saturated PID, second K, delayed actuator": (ImplicitPID("paper-sat"), Actuator()),
    }
    out = {}
    for label, (ctrl, act) in runs.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # leaving {V <= 1} is reported in the metrics
            res = simulate_continuous(ctrl, SECTION7_SIGMA0, t_end, d=SECTION7_DISTURBANCE,
                                      actuator=act)
        m = metrics(res)
        out[label] = m
        st = m["settling_time"]
        print(f"{label}:")
        print(f"  settling time {'not within the run' if st is None else f'{st:.2f} s'}"
              f" (1/gamma = {1 / ctrl.design.gamma:.2f} s)")
        print(f"  max |phi| = {m['max_abs']['phi']:.3f} rad (bound {math.pi / 6:.3f}), "
              f"max |psi_dot| = {m['max_abs']['psi_dot']:.3f} rad/s (bound 0.9)")
        e = m["final_error"]
        print(f"  final error x {e['x']:.2e} m, y {e['y']:.2e} m, z {e['z']:.2e} m")
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-end", type=float, default=6.0)
    main(ap.parse_args().t_end)
