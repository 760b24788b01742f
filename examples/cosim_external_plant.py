"""Couple the implicit PID controller FMU to a plant FMU that is not ours.

    python examples/cosim_external_plant.py [--out DIR] [--t-end 5]

What an engineer does with their own plant FMU, step by step:

1. build the controller FMU for a design (``qpid build-fmu``);
2. get a plant FMU — here we build one from ``modelica/`` whose interface
   differs from the controller's on purpose (rotor speeds as inputs, angles
   and rates in degrees, other names: ``QuadrotorQPID.RotorInputPlant``);
   with your own plant, skip this and use your FMU;
3. write a map file connecting names with scale, offset and sign
   (``examples/maps/rotor_input_plant.toml``);
4. co-simulate with fmpy underneath (``qpid cosim``) and check the result.

The same run from the shell::

    qpid build-fmu --design paper-sat --out QPID.fmu
    qpid build-plant --model rotor_input --out RotorInputPlant.fmu
    qpid cosim --controller QPID.fmu --plant RotorInputPlant.fmu \\
               --map examples/maps/rotor_input_plant.toml --t-end 5 --dt 0.001 --out result.csv
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from toolbox.fmi.controller_fmu import build_controller_fmu
from toolbox.fmi.cosim import cosimulate
from toolbox.fmi.plant_fmu import build_plant_fmu

HERE = Path(__file__).resolve().parent


def main(out: str | Path = "results/cosim", t_end: float = 5.0, dt: float = 1e-3) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    controller = build_controller_fmu("paper-sat", out / "QPID.fmu")
    plant = build_plant_fmu(out / "RotorInputPlant.fmu", model="rotor_input")
    res = cosimulate(controller, plant, t_end=t_end, dt=dt,
                     cosim_map=HERE / "maps" / "rotor_input_plant.toml")
    res.to_csv(out / "result.csv")

    bounds = {"phi": math.pi / 6, "theta": math.pi / 6, "psi_dot": 0.9}
    peak = {k: float(np.abs(res[k]).max()) for k in bounds}
    summary = {
        "V_start": float(res["V"][0]), "V_end": float(res["V"][-1]),
        "peak": peak, "constraints_hold": all(peak[k] <= b for k, b in bounds.items()),
        "final_position": {k: float(res[k][-1]) for k in ("x", "y", "z")},
        "rotor_clipped": bool(res["saturated"].any()),
        "wall_time_s": res.meta["wall_time_s"], "csv": str(out / "result.csv"),
    }
    print(f"controller {controller.name} + plant {plant.name} through "
          f"{Path(res.meta['map']).name}, dt = {dt * 1e3:g} ms, {t_end:g} s "
          f"in {summary['wall_time_s']:.2f} s")
    print(f"  V: {summary['V_start']:.3f} -> {summary['V_end']:.3f} (certified set V <= 1)")
    print("  peaks: " + ", ".join(f"|{k}| = {v:.3f} (bound {bounds[k]:.3f})"
                                  for k, v in peak.items()))
    print("  final position: " + ", ".join(f"{k} = {v:+.4f} m"
                                          for k, v in summary["final_position"].items()))
    print(f"  wrote {summary['csv']} (opens with fmpy.util.read_csv and pandas.read_csv)")
    return summary


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/cosim")
    ap.add_argument("--t-end", type=float, default=5.0)
    a = ap.parse_args()
    main(a.out, a.t_end)
