"""``qpid reproduce``: every simulation of Section 7, its figures and metrics.

Runs the scenarios of :mod:`toolbox.sim.scenarios` (in parallel processes),
writes ``figNN.png`` for Figs. 2-17 and ``metrics.json`` with, per scenario,
the measured quantities and, per claim of the paper, the measured value and
whether it holds. A sweep over q records how each claim depends on it (q sets
the integral gain K_I = -q^-1 B^T P / (...), hence how fast d is rejected).
"""

from __future__ import annotations

import math
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable, Iterable

from fmu_qpid.artifacts.validate import finite_json
from fmu_qpid.artifacts.design import Design
from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid.params import SECTION7_BOUNDS

from toolbox.sim.metrics import metrics
from toolbox.sim.scenarios import SCENARIOS, Scenario
from toolbox.sim.result import Result

Q_SWEEP = (0.25, 0.5, 1.0, 2.0)
Q_SWEEP_SCENARIOS = ("pid_d", "pid_delay_sat")

#: Why a claim of Section 7 does not hold under this reconstruction, one line each (the
#: evidence is in REPRODUCTION.md, "Claims"): ``evaluate_claims`` attaches it as ``why``
#: to a claim that does not hold, and the demo's table and report.html print it.
WHY_NOT: dict[str, str] = {
    "pid_d_settles_before_1_over_gamma":
        "the z channel is slow: Vbar(0) = V(sigma0) + q||d||^2 > 1 is outside Theorem 2's "
        "hypothesis with d, and K_I ~ 1/q builds up slowly at q = 2 (it holds for q <= 1, "
        "where block (e) is infeasible)",
    "pid_d_f1_band":
        "the same slow z channel as pid_d: the loop has not converged at 3 s; x, y come "
        "close to +-0.0215 only over the last second",
    "pid_d_f2_settles_before_3_5s":
        "f2 vanishes with zeta, so the settling is pid_d's (the slow z channel at q = 2)",
    "pid_delay_sat_settles_by_2s":
        "psi is the slowest state: K2's yaw gains (-0.05, -0.03) against d4 / Izz = 7.75 "
        "rad/s^2; no faithful reading settles by 2 s (q and P, not printed, move it)",
    "pid_delay_sat_no_chattering":
        "with the saturated V in K_I's denominator (NOTES.md) the integral acts like a relay "
        "below V_a and keeps a small limit cycle; the implicit V removes it but psi never "
        "settles",
}


def _run(job: tuple[Scenario, Design]) -> Result:
    scenario, design = job
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = scenario.run(design)
    res.meta["warnings"] = sorted({str(w.message) for w in caught})
    return res


def run_jobs(jobs: list[tuple[Scenario, Design]], workers: int = 2,
             progress: Callable[[str], None] | None = None) -> list[Result]:
    """Run the (scenario, design) jobs in ``workers``
    processes (1: in this one) and return their results in job order; ``progress`` gets
    each scenario's name as its result is collected. Every result's ``meta["warnings"]``
    lists the warnings its run raised."""
    if workers <= 1:
        out = []
        for job in jobs:
            out.append(_run(job))
            if progress:
                progress(job[0].name)
        return out
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(_run, job) for job in jobs]
        out = []
        for job, fut in zip(jobs, futures):
            out.append(fut.result())
            if progress:
                progress(job[0].name)
    return out


def evaluate_claims(m: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The paper's claims of Section 7 against the measured metrics; a claim that does
    not hold carries ``why`` (:data:`WHY_NOT`)."""
    c: dict[str, dict[str, Any]] = {}
    if "pid_d" in m:
        s = m["pid_d"]
        bound = 1.0 / s["gamma"]
        ok_t = s["settling_time"] is not None and s["settling_time"] <= bound
        ok_c = all(s["max_abs"][n] <= eps for n, eps in SECTION7_BOUNDS.items())
        c["pid_d_settles_before_1_over_gamma"] = {
            "paper": f"settles before 1/gamma = {bound:.3g} s", "measured": s["settling_time"],
            "holds": bool(ok_t)}
        c["pid_d_constraints"] = {"paper": "|phi|, |theta| <= pi/6, |psi_dot| <= 0.9",
                                  "measured": s["max_abs"], "holds": bool(ok_c)}
    if "pd_d" in m and "pid_d" in m:
        def offset(s):
            e = s["final_error"]
            return math.sqrt(e["x"] ** 2 + e["y"] ** 2 + e["z"] ** 2)
        pd, pid = offset(m["pd_d"]), offset(m["pid_d"])
        c["pd_d_keeps_offset"] = {"paper": "the PD position keeps an offset (Fig. 6)",
                                  "measured": {"pd_offset_m": pd, "pid_offset_m": pid},
                                  "holds": bool(pd > 10 * max(pid, 1e-12) and pd > 1e-3)}
    if "pid_d_f1" in m:
        b = m["pid_d_f1"]["band_xy_after_3s"]
        c["pid_d_f1_band"] = {"paper": "x, y within +-0.0215 after about 3 s", "measured": b,
                              "holds": bool(b is not None and b <= 0.0215 * 1.1),
                              "band_xy_last_second": m["pid_d_f1"]["band_xy_last_second"]}
    if "pid_d_f2" in m:
        s = m["pid_d_f2"]["settling_time"]
        c["pid_d_f2_settles_before_3_5s"] = {"paper": "converges before t = 3.5 s", "measured": s,
                                             "holds": bool(s is not None and s <= 3.5)}
    if "pid_delay" in m:
        s = m["pid_delay"]
        osc = s["V_oscillation_last_second"]
        c["pid_delay_chatters"] = {"paper": "V chatters in (0.170, 0.370)",
                                   "measured": {"V_last_second": s["V_last_second"], **osc},
                                   "holds": bool(osc["turns"] >= 4 and osc["amplitude"] >= 0.05)}
    if "pid_delay_sat" in m:
        s = m["pid_delay_sat"]
        osc = s["V_oscillation_last_second"]
        st = s["settling_time"]
        c["pid_delay_sat_settles_by_2s"] = {"paper": "settles by t = 2 s", "measured": st,
                                            "holds": bool(st is not None and st <= 2.0)}
        # "no chattering": V's peak-to-peak swing over the last second stays
        # below 0.01 (the unsaturated law swings by ~0.14 there)
        c["pid_delay_sat_no_chattering"] = {
            "paper": "no chattering (V peak-to-peak < 0.01 over the last second)",
            "measured": osc, "holds": bool(osc["amplitude"] < 0.01 or osc["turns"] < 4)}
    for name, claim in c.items():
        if not claim["holds"]:
            claim["why"] = WHY_NOT.get(name, "not expected (REPRODUCTION.md lists no reason): "
                                             "a change of the code or the designs")
    return c


def reproduce(out_dir: str | Path, *, design: Design | None = None, workers: int = 2,
              q_sweep: bool = True, figures: bool = True,
              names: Iterable[str] | None = None,
              progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run Section 7 into ``out_dir``; returns what ``metrics.json`` holds.

    ``design`` replaces both built-in designs (``qpid reproduce --design``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    chosen = [SCENARIOS[n] for n in (names or SCENARIOS)]
    # (the edge: each scenario's built-in design resolved once, unless ``design`` replaces it)
    own = {} if design is not None else {n: load_design(n) for n in {s.design for s in chosen}}
    jobs: list[tuple[Scenario, Design]] = [(s, design or own[s.design]) for s in chosen]
    sweep_keys = []
    if q_sweep:
        for name in Q_SWEEP_SCENARIOS:
            if name not in {s.name for s in chosen}:
                continue
            for q in Q_SWEEP:
                # the design's P with another q: (e) and (f) may no longer hold
                s = replace(SCENARIOS[name], overrides={"q": q}, allow_uncertified=True)
                jobs.append((s, design or own[s.design]))
                sweep_keys.append((name, q))
    results = run_jobs(jobs, workers, progress)
    main = {s.name: r for s, r in zip(chosen, results[:len(chosen)])}
    m = {name: {**metrics(r), "warnings": r.meta.get("warnings", []),
                "figures": list(SCENARIOS[name].figures), "claim": SCENARIOS[name].claim}
         for name, r in main.items()}
    doc: dict[str, Any] = {"scenarios": m, "claims": evaluate_claims(m)}
    if sweep_keys:
        sens: dict[str, dict[str, Any]] = {}
        for (name, q), r in zip(sweep_keys, results[len(chosen):]):
            mm = metrics(r)
            sens.setdefault(name, {})[str(q)] = {
                "settling_time": mm["settling_time"], "final_error": mm["final_error"],
                "V_max": mm["V_max"], "max_abs": mm["max_abs"],
                "certified": r.meta["certified"]}
        doc["q_sensitivity"] = sens
    doc["choices"] = {
        "Delta_q_rule": "see fmu_qpid.params (SECTION7_DELTA, SECTION7_Q) and REPRODUCTION.md",
        "V_floor_unsaturated": {n: m[n]["V_floor"] for n in m if not m[n]["saturation"]},
        "delayed_scenarios_use": "paper-sat (second K): the first K cannot tolerate the 10 ms delay",
        "ki_denominator": "saturated V for the saturated law (NOTES.md); implicit V below a V floor",
    }
    if figures:
        from toolbox.studies.plots import save_figures
        doc["figures"] = [p.name for p in save_figures(main, out)]
    doc["wall_time_s"] = time.perf_counter() - t0
    from fmu_qpid.atomic import write_text

    write_text(out / "metrics.json", finite_json(doc, indent=1, default=float) + "\n", "metrics")
    for name, r in main.items():
        r.to_csv(out / f"{name}.csv")
    return doc
