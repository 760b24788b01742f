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

It flies two controllers: ``paper-sat`` (the saturated law, explicit, safe up
to 32 ms) and ``paper-pid`` (the paper's main gain, whose explicit law is safe
only up to 36 us) with the semi-implicit law at 1 ms, selected through the
controller FMU's parameters ``discretization`` and ``sample_time``.

The same runs from the shell::

    qpid build-fmu --design paper-sat --out QPID.fmu
    qpid build-plant --model rotor_input --out RotorInputPlant.fmu
    qpid cosim --controller QPID.fmu --plant RotorInputPlant.fmu \\
               --map examples/maps/rotor_input_plant.toml --t-end 5 --dt 0.001 --out result.csv
    qpid build-fmu --design paper-pid --out PID.fmu
    qpid cosim --controller PID.fmu --plant RotorInputPlant.fmu --discretization semi_implicit \\
               --map examples/maps/rotor_input_plant.toml --t-end 5 --dt 0.001 --out pid.csv
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from fmu_qpid.params import SECTION7_BOUNDS
from toolbox.sim.metrics import settling_time
from toolbox.fmi.controller_fmu import build_controller_fmu
from toolbox.fmi.cosim import cosimulate
from toolbox.fmi.plant_fmu import build_plant_fmu

HERE = Path(__file__).resolve().parent


def fly(design: str, plant: Path, out: Path, t_end: float, dt: float,
        parameters: dict | None = None) -> dict:
    """Build the controller FMU of ``design``, co-simulate it with ``plant`` through the
    map, write ``<design>.csv`` and print a summary."""
    controller = build_controller_fmu(design, out / f"{design}.fmu")
    cosim_map = HERE / "maps" / "rotor_input_plant.toml"
    res = cosimulate(controller, plant, t_end=t_end, dt=dt, cosim_map=cosim_map,
                     controller_parameters=parameters)
    csv = out / f"{design}.csv"
    res.to_csv(csv)
    peak = {k: float(np.abs(res[k]).max()) for k in SECTION7_BOUNDS}
    summary = {
        "V_start": float(res["V"][0]), "V_end": float(res["V"][-1]),
        "peak": peak, "constraints_hold": all(peak[k] <= b for k, b in SECTION7_BOUNDS.items()),
        "settling_time": settling_time(res),
        "final_position": {k: float(res[k][-1]) for k in ("x", "y", "z")},
        "rotor_clipped_fraction": float(res["saturated"].mean()),
        "wall_time_s": res.meta["wall_time_s"], "csv": str(csv),
    }
    law = (parameters or {}).get("discretization", "explicit")
    print(f"{design} ({law}) FMU + plant {plant.name} through {cosim_map.name}, "
          f"dt = {dt * 1e3:g} ms, {t_end:g} s in {summary['wall_time_s']:.2f} s")
    print(f"  V: {summary['V_start']:.3f} -> {summary['V_end']:.3f} (certified set V <= 1); "
          f"settles at {summary['settling_time']} s")
    print("  peaks: " + ", ".join(f"|{k}| = {v:.3f} (bound {SECTION7_BOUNDS[k]:.3f})"
                                  for k, v in peak.items()))
    print("  final position: " + ", ".join(f"{k} = {v:+.4f} m"
                                          for k, v in summary["final_position"].items()))
    print(f"  rotor speed clipped in {summary['rotor_clipped_fraction']:.1%} of the samples; "
          f"wrote {csv}")
    return summary


def main(out: str | Path = "results/cosim", t_end: float = 5.0, dt: float = 1e-3) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plant = build_plant_fmu(out / "RotorInputPlant.fmu", model="rotor_input")
    return {"paper-sat": fly("paper-sat", plant, out, t_end, dt),
            "paper-pid": fly("paper-pid", plant, out, t_end, dt,
                             {"discretization": "semi_implicit", "sample_time": dt})}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/cosim")
    ap.add_argument("--t-end", type=float, default=5.0)
    a = ap.parse_args()
    main(a.out, a.t_end)
