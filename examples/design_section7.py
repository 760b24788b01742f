"""Design your own implicit PID gains for Section 7's spec and fly them.

    python examples/design_section7.py [--spec examples/specs/paper.toml] [--model rigid_body]

Synthesises K with gamma maximised (and backed off 5 %), then simulates the
closed loop on the nonlinear quadrotor from Section 7's sigma_0 under the
constant d, and checks the paper's constraints |phi|, |theta| <= pi/6,
|psi_dot| <= 0.9 and the thrust range m g [1 - Delta, 1 + Delta].
"""

import argparse
import math
import warnings
from pathlib import Path

from fmu_qpid.controller import ImplicitPID
from fmu_qpid.artifacts.design import Design
from toolbox.sim.metrics import metrics
from toolbox.sim.simulate import simulate_continuous
from toolbox.design.spec import load_spec
from toolbox.design.lmi.synthesis import synthesize

HERE = Path(__file__).resolve().parent


def main(spec_path=HERE / "specs" / "paper.toml", model="paper", t_end=8.0) -> dict:
    spec = load_spec(spec_path)
    res = synthesize(spec)
    design = Design(name="section7-synth", K=res.K, P=res.P, q=spec.q, gamma=res.gamma,
                    input_scaling=spec.params.input_scaling(), spec=spec.to_dict(),
                    certificate=res.summary())
    print(f"gamma_max = {res.gamma_max:.4f}, used gamma = {res.gamma:.4f} "
          f"(T <= {1 / res.gamma:.2f} s), max |K| = {abs(res.K).max():.3g}, "
          f"binding: {', '.join(res.binding()) or 'none'}")
    ctrl = ImplicitPID(design, V_floor=0.05)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = simulate_continuous(ctrl, spec.sigma0, t_end, d=spec.disturbance, model=model,
                                  method="LSODA")
    m = metrics(sim)
    p = spec.params
    lo, hi = p.mass * p.g * (1 - spec.Delta), p.mass * p.g * (1 + spec.Delta)
    m["thrust_within_Delta"] = bool(lo <= m["u1_range"][0] and m["u1_range"][1] <= hi)
    m["constraints_hold"] = bool(m["max_abs"]["phi"] <= math.pi / 6 and
                                 m["max_abs"]["theta"] <= math.pi / 6 and
                                 m["max_abs"]["psi_dot"] <= 0.9)
    print(f"{model} model: settling {m['settling_time']} s; max |phi| {m['max_abs']['phi']:.3f}, "
          f"|theta| {m['max_abs']['theta']:.3f}, |psi_dot| {m['max_abs']['psi_dot']:.3f}; "
          f"u1 in [{m['u1_range'][0]:.2f}, {m['u1_range'][1]:.2f}] N "
          f"(allowed [{lo:.2f}, {hi:.2f}]); constraints hold: {m['constraints_hold']}")
    return {"synthesis": res, "metrics": m, "design": design}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default=HERE / "specs" / "paper.toml")
    ap.add_argument("--model", default="paper", choices=["paper", "rigid_body"])
    args = ap.parse_args()
    main(args.spec, args.model)
