"""``qpid compare``: the implicit PID and the classical baselines on the same nonlinear plant.

Every controller of :mod:`fmu_qpid.protocol` flies every scenario of :data:`SCENARIOS`
through :mod:`toolbox.sim.simulate`; one row per (controller, scenario) goes to
``DIR/comparison.csv`` and ``.md``, with traces and figures. Which law an implicit row
flies (the ``law`` column; :data:`SAMPLED_IMPLICIT_LAW` for sampled scenarios), the
metrics and their floors, and baselines tuned for the compared design
(:func:`toolbox.design.classical.tuned_baselines`).

Scenarios, laws, metrics, floors and the one-run table: docs/compare.md.
"""

from __future__ import annotations

import csv
import math
import statistics
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fmu_qpid.artifacts import validate as val
from fmu_qpid.atomic import replacing, write_text
from fmu_qpid.baselines import BASELINE_NAMES, Baseline, implicit_design, load_controller
from fmu_qpid.controller import ImplicitPID
from fmu_qpid.artifacts.design import Design, SampleTimeError
from fmu_qpid.artifacts.resolve import builtin_names, load_design, resolve
from fmu_qpid.params import SECTION7_DISTURBANCE, SECTION7_SIGMA0, DesignSpec
from fmu_qpid.protocol import is_controller

from toolbox.sim.metrics import SETTLE_SIGNALS, settling_time
from toolbox.design.classical import NOISE_LEVELS, input_authority
from toolbox.sim.scenarios import SECTION7_SATURATION
from toolbox.sim.simulate import (Actuator, IntegratorError, Perturbation, simulate_continuous,
                                  simulate_sampled)

from toolbox.sim.result import Result
#: THE switch for the sampled-data rows of an implicit design (one place; the table says
#: which law flew). "semi-implicit" (the default): the design's own gains through the
#: semi-implicit discretisation (``ImplicitPID(design, discretization="semi_implicit",
#: sample_time=dt)``, V inside D_r floored at dt/c). "explicit": the paper's law as
#: written (Eq. 30) -- the design's saturated law (its own (V_a, V_b), else Section 7's
#: (0.2, 1)) when that is safe at the sample time, else Section 7's saturated second K
#: ``paper-sat`` (``paper-pid``'s explicit law is not safe at 1 ms even saturated at
#: (0.2, 1), so its explicit sampled rows fly ``paper-sat``).
SAMPLED_IMPLICIT_LAW = "semi-implicit"

#: The horizon of every scenario (s): long enough for the slowest baseline to settle.
T_END = 20.0
#: Seed of the noise scenario and of the initial-set draw.
SEED = 0
#: Runs of the initial-set scenario (states drawn from the design's certified set).
INITIAL_SET_RUNS = 4
#: Recorded sample spacing of continuous-time runs (s); sampled runs record every sample.
OUTPUT_DT = 5e-3
#: The signals a trace CSV keeps: what every metric is computed from.
TRACE_SIGNALS = ("x", "y", "z", "psi", "phi", "theta", "psi_dot", "u1", "ubar_tau_phi",
                 "ubar_tau_theta", "ubar_a_z", "ubar_tau_psi", "rotor_saturated")


@dataclass(frozen=True)
class Scenario:
    """One comparison scenario (all on the comparison's sigma_0 and d unless stated:
    Section 7's, or the design's with ``conditions="design"``)."""

    name: str
    description: str
    mode: str = "continuous"            # or "sampled"
    dt: float | None = None             # sample time of a sampled scenario, s
    perturbation: str | None = None     # "f1" / "f2" (Eq. 49-50)
    delay: bool = False                 # the delayed actuator of Eq. (51)
    model: str = "paper"                # "paper" (Eq. 17) or "rigid_body"
    mismatch: float = 0.0               # plant mass and inertia = (1 + mismatch) x design's
    rotor_limits: bool = False          # the rotor-speed limits applied in the plant
    noise: bool = False                 # measurement noise NOISE_LEVELS (sampled)
    initial_set: int = 0                # runs from the certified set (0: Section 7's sigma_0)
    t_end: float = T_END


SCENARIOS: dict[str, Scenario] = {s.name: s for s in (
    Scenario("d", "Section 7: constant d (Figs. 2-5)"),
    Scenario("f1", "Section 7: d and f1 = f sin t (Eq. 49, Figs. 8-9)", perturbation="f1"),
    Scenario("f2", "Section 7: d and f2 = f * zeta (Eq. 50, Figs. 10-11)", perturbation="f2"),
    Scenario("delay", "Section 7: d and the delayed actuator eps = 1e-3, tau = 0.01 s (Eq. 51)",
             delay=True),
    Scenario("noise", "sampled at 1 ms with white Gaussian measurement noise (levels in the "
                      "report, seed 0) and d", mode="sampled", dt=1e-3, noise=True),
    Scenario("mass+20", "plant mass and inertia +20 % of the design's, d", mismatch=0.2),
    Scenario("mass-20", "plant mass and inertia -20 % of the design's, d", mismatch=-0.2),
    Scenario("rigid_body", "the full rigid-body plant (Eq. 5-14) instead of Eq. (17), d",
             model="rigid_body"),
    Scenario("rotor_limits", "rotor-speed limits applied in the plant (the rotor-input "
                             "model: commanded speeds clipped to [rpm_min, rpm_max]), d",
             rotor_limits=True),
    Scenario("hold_1ms", "sample-and-hold at 1 ms, d", mode="sampled", dt=1e-3),
    Scenario("hold_10ms", "sample-and-hold at 10 ms, d", mode="sampled", dt=1e-2),
    Scenario("initial_set", f"{INITIAL_SET_RUNS} initial states and d drawn from the implicit "
                            "design's certified set (toolbox.sim.initial_sets, seed 0)",
             initial_set=INITIAL_SET_RUNS),
)}
DEFAULT_SCENARIOS = tuple(SCENARIOS)
DEFAULT_CONTROLLERS = ("implicit",) + BASELINE_NAMES

#: The metrics of a row, (column, definition): the one home of their definitions
#: (comparison.md's Definitions; docs/compare.md's table is checked against it).
METRICS = (
    ("settling_time_s", "`toolbox.sim.metrics.settling_time`, the project's one definition: "
                        "the first time after which |x|, |y|, |z| stay within 0.01 m and |ψ| "
                        "within 0.01 rad to the end; empty for a run still outside the band "
                        "at its end"),
    ("max_abs_*", "the largest |φ|, |θ|, |ψ̇|"),
    ("viol_*`, `violations", "recorded samples beyond each bound of the reference spec (|φ|, "
                             "|θ| > π/6, |ψ̇| > 0.9, u1 outside m g [1 − Δ, 1 + Δ]); "
                             "`violations` counts samples with any"),
    ("iae_position", "∫ |x| + |y| + |z| dt, m·s"),
    ("effort", "∫ Σᵢ (ūᵢ / ūᵢ,max)² dt, s, ū_max the rotors' authority at hover "
               "(`toolbox.design.classical.input_authority`)"),
    ("peak_thrust_N", "the largest u1, N"),
    ("rotor_saturated_fraction", "the fraction of samples with a rotor clipped"),
    ("chattering", "total variation of ūᵢ / ūᵢ,max summed over i, per second, over the last "
                   "second"),
    ("final_error", "max |x|, |y|, |z|, |ψ| at the end"),
    ("step_us`, `step_ratio_lqr", "median time of one `step` call, measured in the same run "
                                  "as the LQR's, interleaved; its ratio to the LQR's"),
)
#: The global error of a continuous run taken as this many local tolerances (module docstring).
FLOOR_FACTOR = 10.0
#: Scenarios inside the implicit design's own claims (continuous, nominal plant, d within
#: the spec's bound, from {V <= 1}): there its runs must finish within its constraints.
CLAIMED_SCENARIOS = ("d", "initial_set")

COLUMNS = ("controller", "scenario", "law", "tuned_for", "status", "runs", "settling_time_s",
           "max_abs_phi", "max_abs_theta", "max_abs_psi_dot", "viol_phi", "viol_theta",
           "viol_psi_dot", "viol_thrust", "violations", "iae_position", "effort",
           "peak_thrust_N", "rotor_saturated_fraction", "chattering", "final_error",
           "chattering_floor", "final_error_floor", "step_us", "step_ratio_lqr")


# -- which controller flies a row ----------------------------------------------------------
@dataclass
class Entry:
    """A controller of the comparison: its label and how to build it for a scenario."""

    label: str
    source: Any                       # a name, a path, a Design, a Baseline or an object
    design: Design | None = None      # for implicit designs
    obj: Any = None                   # a ready controller object (the Python API)


def build_for(entry: Entry, sc: Scenario, paper_sat: Design) -> tuple[Any, str]:
    """(controller, law text) for one row; raises ValueError/RuntimeError if it cannot be
    built for that scenario (the row then carries the reason). ``paper_sat`` is the
    built-in paper-sat (resolved once by the caller): Section 7's law for a delayed or
    sampled row that the design's own law cannot fly."""
    if entry.obj is not None:
        return entry.obj, getattr(entry.obj, "name", entry.label)
    d = entry.design
    if d is None:
        b = entry.source
        return load_controller(b), f"{b.name} ({b.kind})"
    sat = d.saturation
    if sc.mode == "sampled":
        return sampled_implicit(d, sc.dt, paper_sat)
    if sc.delay and sat is None:
        if d.name == "paper-pid":
            c = ImplicitPID(paper_sat)
            return c, ("paper-sat, Eq. (53) with V in [0.2, 1]: Section 7's delayed scenario "
                       "(the first K cannot tolerate the delay)")
        return (ImplicitPID(d, saturation=SECTION7_SATURATION),
                f"{d.name}, its saturated law V in [0.2, 1] (delayed actuator)")
    if sat is None:
        c = ImplicitPID(d, V_floor=d.V_floor)
        return c, f"{d.name}, Eq. (30) with V floor {c.V_floor}"
    return ImplicitPID(d), f"{d.name}, Eq. (53) with V in [{sat[0]:g}, {sat[1]:g}]"


def sampled_implicit(design: Design, dt: float, paper_sat: Design) -> tuple[ImplicitPID, str]:
    """The implicit law of a sampled row (:data:`SAMPLED_IMPLICIT_LAW`) and its description;
    ``paper_sat`` (the built-in paper-sat) where the design's explicit law is not safe."""
    if SAMPLED_IMPLICIT_LAW == "semi-implicit":
        c = ImplicitPID(design, discretization="semi_implicit", sample_time=dt)
        return c, (f"{design.name}, semi-implicit law at {dt:g} s (V inside D_r floored at "
                   f"dt/c = {c.V_range[0]:.3g})")
    if design.saturation is not None:
        candidates = [(design, design.saturation)]
    else:
        candidates = [(design, SECTION7_SATURATION)]
    for d, sat in candidates:
        c = ImplicitPID(d, saturation=sat)
        if dt <= c.safe_dt * (1 + 1e-9):
            return c, (f"{d.name}, Eq. (53) with V in [{sat[0]:g}, {sat[1]:g}] (explicit law; "
                       f"frozen-V bound {c.safe_dt:.3g} s)")
    c = ImplicitPID(paper_sat)
    return c, (f"paper-sat, Eq. (53) with V in [0.2, 1]: {design.name}'s explicit law is beyond "
               f"its frozen-V bound at {dt:g} s")


def make_entries(controllers: Sequence[Any], design: Design,
                 baselines: Mapping[str, Baseline] | None = None) -> list[Entry]:
    """The controllers to compare: names ("implicit" is ``design``), JSON paths, Designs,
    Baselines or controller objects, each name or path resolved once
    (:func:`fmu_qpid.artifacts.resolve.resolve`); ``baselines`` replaces the shipped
    baseline of a name (the ones tuned for ``design``). InputError for an unknown name."""
    out = []
    names = builtin_names()
    for c in controllers:
        if is_controller(c):
            out.append(Entry(getattr(c, "name", type(c).__name__), c, obj=c))
            continue
        if isinstance(c, str) and c == "implicit":
            out.append(Entry(design.name, design, design=design))
            continue
        if isinstance(c, (str, Path)) and str(c) in (baselines or {}):
            c = baselines[str(c)]
        elif isinstance(c, (str, Path)):
            s = str(c)
            if not (s in names or s.endswith(".json")):
                raise val.InputError(f"--controllers: {s!r} is not a controller; expected "
                                     f"'implicit', one of {', '.join(names)} or a JSON file")
            c = resolve(s)
        if isinstance(c, Design):
            out.append(Entry(c.name, c, design=c))
        elif isinstance(c, Baseline):
            out.append(Entry(c.name, c, design=implicit_design(c) if c.kind == "implicit"
                             else None))
        else:
            raise val.InputError(f"controllers: {c!r} is not a controller")
    labels = [e.label for e in out]
    dup = sorted({x for x in labels if labels.count(x) > 1})
    if dup:
        raise val.InputError(f"--controllers names {dup} more than once")
    return out


# -- one run --------------------------------------------------------------------------------
#: Where the rows start and which d they carry (``compare(conditions=...)``):
#: Section 7's sigma_0 and d (the paper's figures), or the compared design's own
#: sigma_0 (block f) and d at the corner +d_bar of its bound (inside its claims).
CONDITIONS = ("section7", "design")


def start_and_disturbance(design: Design, conditions: str = "section7"
                          ) -> tuple[np.ndarray, np.ndarray]:
    """(sigma_0, d) of every row but the initial-set one, shapes (12,) and (4,)
    (:data:`CONDITIONS`).

    Raises
    ------
    fmu_qpid.artifacts.validate.InputError
        ``conditions`` is not one of :data:`CONDITIONS`, or "design" for a design whose
        spec has no sigma0.
    """
    val.text(conditions, "conditions", "compare", choices=CONDITIONS)
    if conditions == "section7":
        return np.array(SECTION7_SIGMA0), np.array(SECTION7_DISTURBANCE)
    spec = design.design_spec()
    if spec.sigma0 is None:
        raise val.InputError(f"--conditions design: the design {design.name!r} has no "
                             "sigma0 in its spec (block f); expected a design with one, or "
                             "--conditions section7")
    return (np.array(spec.sigma0, dtype=float),
            np.abs(np.asarray(spec.disturbance, dtype=float)))


def start_outside_claims(design: Design, sigma0: np.ndarray, d: np.ndarray) -> str | None:
    """Why the start (sigma_0, d) lies outside the set ``design`` makes its claims from, or
    None inside it: Vbar(0) = V(zeta_0) + d^T P_I d <= 1 with zeta_I(0) = 0 and
    |d_i| <= dbar_i (Eq. 35-36, the set :func:`toolbox.sim.initial_sets.sample_initial_set`
    draws from; the nominal plant's P_I)."""
    from fmu_qpid.coordinates import sigma_to_zeta
    from fmu_qpid.homogeneous import implicit_lyapunov
    from fmu_qpid.params import q_norm2
    from toolbox.sim.initial_sets import disturbance_bound

    V0 = implicit_lyapunov(design.P, design.weights)(sigma_to_zeta(np.asarray(sigma0, float)))
    vbar = float(V0) + float(q_norm2(design.q, d))
    dbar = disturbance_bound(design)
    beyond = [i for i in range(4) if abs(float(d[i])) > dbar[i] * (1 + 1e-12)]
    why = []
    if not vbar <= 1.0:
        why.append(f"Vbar(0) = V(zeta_0) + d^T P_I d = {vbar:.4g} > 1")
    if beyond:
        why.append("|d| beyond the spec's bound dbar = " + _vec(dbar) + " in component"
                   + ("s " if len(beyond) > 1 else " ") + ", ".join(str(i + 1) for i in beyond))
    if not why:
        return None
    return (f"the start lies outside {design.name!r}'s claims (" + "; ".join(why)
            + "): its rows there are findings, not checks of the design")


def _outside_claims(ref: Design, conditions: str, start) -> str | None:
    """:func:`start_outside_claims` of the rows' start, pointing to ``--conditions design``
    where the design's own start lies within its claims."""
    why = start_outside_claims(ref, *start)
    if why is None or conditions == "design":
        return why
    try:
        own = start_and_disturbance(ref, "design")
    except val.InputError:            # no sigma0 in its spec
        return why
    if start_outside_claims(ref, *own) is None:
        why += ("; --conditions design flies every row from its own sigma0 with d = +dbar, "
                "inside them")
    return why


def _initial_conditions(sc: Scenario, design: Design, start: tuple[np.ndarray, np.ndarray]
                        ) -> list[tuple[np.ndarray, np.ndarray]]:
    if sc.initial_set:
        from toolbox.sim.initial_sets import sample_initial_set
        s = sample_initial_set(design, sc.initial_set, SEED)
        return [(s.sigma0[i], s.d[i]) for i in range(len(s))]
    return [(start[0].copy(), start[1].copy())]


def noise_samples(n: int, seed: int = SEED) -> np.ndarray:
    """The noise scenario's measurement noise, shape (n, 12): N(0, NOISE_LEVELS^2), one
    stream from ``numpy.random.default_rng(seed)``, the same for every controller."""
    return np.random.default_rng(seed).standard_normal((n, 12)) * np.asarray(NOISE_LEVELS)


def run_one(ctrl, sc: Scenario, sigma0, d) -> Result:
    """Fly one scenario (one initial condition); RuntimeError if the loop diverges."""
    pp = None
    if sc.mismatch:
        p = ctrl.params
        k = 1 + sc.mismatch
        from dataclasses import replace as _r
        pp = _r(p, mass=p.mass * k, Ixx=p.Ixx * k, Iyy=p.Iyy * k, Izz=p.Izz * k)
    pert = Perturbation(sc.perturbation) if sc.perturbation else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)    # (leaving {V <= 1} is a metric)
        if sc.mode == "sampled":
            n = int(round(sc.t_end / sc.dt))
            noise = noise_samples(n + 1) if sc.noise else None
            # (flown even beyond the controller's safe sample time: the law column says so)
            return simulate_sampled(ctrl, sigma0, sc.t_end, sc.dt, d=d, perturbation=pert,
                                    model=sc.model, noise=noise, plant_params=pp,
                                    rotor_limits=sc.rotor_limits, allow_unsafe=True)
        return simulate_continuous(ctrl, sigma0, sc.t_end, d=d, perturbation=pert,
                                   actuator=Actuator() if sc.delay else None, model=sc.model,
                                   output_dt=OUTPUT_DT, plant_params=pp,
                                   rotor_limits=sc.rotor_limits, max_rhs=1_000_000)


def bounds(spec: DesignSpec) -> dict[str, Any]:
    """The bounds the violation counts use: the reference spec's (no margin)."""
    c, p = spec.constraints, spec.params
    D = spec.Delta if spec.Delta is not None else 1.0
    return {"phi": c.eps_phi, "theta": c.eps_theta, "psi_dot": c.eps_psi_dot,
            "u1": (p.mass * p.g * (1 - D), p.mass * p.g * (1 + D))}


def run_metrics(res: Result, lim: Mapping[str, Any], ubar_max: np.ndarray) -> dict[str, Any]:
    """The metrics of one run (:data:`METRICS`)."""
    t = res.t
    out: dict[str, Any] = {"settling_time_s": settling_time(res)}
    viol_any = np.zeros(len(t), dtype=bool)
    for n in ("phi", "theta", "psi_dot"):
        a = np.abs(res[n])
        out[f"max_abs_{n}"] = float(a.max())
        v = a > lim[n]
        out[f"viol_{n}"] = int(v.sum())
        viol_any |= v
    u1 = res["u1"]
    v = (u1 < lim["u1"][0]) | (u1 > lim["u1"][1])
    out["viol_thrust"] = int(v.sum())
    out["violations"] = int((viol_any | v).sum())
    pos = np.abs(res["x"]) + np.abs(res["y"]) + np.abs(res["z"])
    out["iae_position"] = float(np.trapezoid(pos, t))
    U = np.column_stack([res[n] for n in ("ubar_tau_phi", "ubar_tau_theta", "ubar_a_z",
                                           "ubar_tau_psi")]) / ubar_max
    out["effort"] = float(np.trapezoid(np.sum(U * U, axis=1), t))
    out["peak_thrust_N"] = float(u1.max())
    out["rotor_saturated_fraction"] = float(np.mean(res["rotor_saturated"]))
    last = t >= t[-1] - 1.0 - 1e-12
    span = float(t[last][-1] - t[last][0]) or 1.0
    out["chattering"] = float(np.abs(np.diff(U[last], axis=0)).sum() / span)
    out["final_error"] = float(max(abs(res[n][-1]) for n in SETTLE_SIGNALS))
    return out


def resolution(res: Result, ctrl, ubar_max: np.ndarray) -> dict[str, float | None]:
    """``final_error_floor`` and ``chattering_floor`` of a continuous-time run (module
    docstring; None for a sampled run): from the run's rtol, atol and largest |X_j|
    (sigma and the controller's internal state) and the law's gain at the final state
    (central differences of ``ctrl.continuous``, steps eps_j)."""
    if res.meta.get("mode") != "continuous":
        return {"final_error_floor": None, "chattering_floor": None}
    from fmu_qpid.params import STATE_NAMES
    names = list(STATE_NAMES) + list(ctrl.internal_names)
    X = np.column_stack([res[n] for n in names])
    eps = FLOOR_FACTOR * (res.meta["rtol"] * np.abs(X).max(axis=0) + res.meta["atol"])
    pos = [names.index(n) for n in SETTLE_SIGNALS]
    x_end = X[-1]
    gain = 0.0
    for j in range(len(names)):
        e = np.zeros(len(names))
        e[j] = eps[j]
        up, um = (np.asarray(ctrl.continuous(float(res.t[-1]), (x_end + k * e)[:12],
                                             (x_end + k * e)[12:]).ubar) for k in (1, -1))
        gain += float(np.abs((up - um) / 2 / ubar_max).sum())
    return {"final_error_floor": float(eps[pos].max()), "chattering_floor": 2.0 * gain}


def aggregate(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Several runs of one row: the worst settling time (empty if any run is unsettled),
    peaks and final error; summed violation counts; mean integrals and fractions."""
    if len(runs) == 1:
        return dict(runs[0])
    out: dict[str, Any] = {}
    st = [r["settling_time_s"] for r in runs]
    out["settling_time_s"] = None if any(s is None for s in st) else max(st)
    for k in ("max_abs_phi", "max_abs_theta", "max_abs_psi_dot", "peak_thrust_N",
              "final_error"):
        out[k] = max(r[k] for r in runs)
    for k in ("final_error_floor", "chattering_floor"):
        v = [r.get(k) for r in runs]
        out[k] = None if None in v else max(v)
    for k in ("viol_phi", "viol_theta", "viol_psi_dot", "viol_thrust", "violations"):
        out[k] = sum(r[k] for r in runs)
    for k in ("iae_position", "effort", "rotor_saturated_fraction", "chattering"):
        out[k] = float(np.mean([r[k] for r in runs]))
    return out


# -- compute time --------------------------------------------------------------------------
def step_times(ctrls: Mapping[str, Any], design: Design, n: int = 400, rounds: int = 5
               ) -> dict[str, float]:
    """Median time (us) of one ``step`` per controller on the same n states drawn from the
    design's certified set, the controllers interleaved round by round (so that a change
    of load hits all of them); the best round counts."""
    from toolbox.sim.initial_sets import sample_initial_set
    states = sample_initial_set(design, n, SEED + 1).sigma0
    best: dict[str, float] = {k: math.inf for k in ctrls}
    for _ in range(rounds):
        for k, c in ctrls.items():
            c.reset()
            times = []
            tk = 0.0
            for s in states:
                t0 = time.perf_counter()
                try:
                    c.step(tk, s)
                except ValueError:
                    pass
                times.append(time.perf_counter() - t0)
                tk += 1e-3
            best[k] = min(best[k], statistics.median(times) * 1e6)
    return best


# -- the comparison ------------------------------------------------------------------------
@dataclass
class Comparison:
    """What :func:`compare` returns: the rows, the results by (scenario, controller), the
    paths written and the failures (rows with a reason)."""

    rows: list[dict[str, Any]]
    results: dict[tuple[str, str], list[Result]] = field(default_factory=dict)
    files: dict[str, Path] = field(default_factory=dict)
    command: str = ""
    baselines_origin: str = ""
    claims: list[str] = field(default_factory=list)
    entries: dict[str, Any] = field(default_factory=dict)
    #: :data:`CONDITIONS`, and the (sigma_0, d) of the rows (:func:`start_and_disturbance`).
    conditions: str = "section7"
    start: tuple[np.ndarray, np.ndarray] | None = None
    #: Why that start is outside the reference design's claims, None inside them
    #: (:func:`start_outside_claims`).
    outside_claims: str | None = None

    @property
    def failures(self) -> list[dict[str, Any]]:
        """The rows whose status is not "ok" (not built, diverged, or the integrator failed;
        the reason in ``status``)."""
        return [r for r in self.rows if r["status"] != "ok"]

    @property
    def integrator_failures(self) -> list[dict[str, Any]]:
        """The rows whose simulation stopped on a numerical failure (no result)."""
        return [r for r in self.rows if r["status"].startswith("integrator failed")]

    @property
    def broken_claims(self) -> list[str]:
        """The implicit design's own claims its rows broke (:data:`CLAIMED_SCENARIOS`): one
        sentence each, naming the row."""
        return list(self.claims)

    def table(self) -> list[dict[str, Any]]:
        """The rows, one dict per (scenario, controller) with the keys of :data:`COLUMNS`
        (the metrics of the module docstring; a row that failed has controller,
        scenario, law, status and runs only)."""
        return self.rows


def compare(out_dir: str | Path | None = None, *, controllers: Sequence[Any] = DEFAULT_CONTROLLERS,
            scenarios: Sequence[str] = DEFAULT_SCENARIOS, design: str | Design = "paper-pid",
            progress: Callable[[int, int, str], None] | None = None, command: str = "",
            figures: bool = True, timing: bool = True,
            scenario_overrides: Mapping[str, Scenario] | None = None,
            baselines: str = "tuned", log: Callable[[str], None] | None = None,
            conditions: str = "section7") -> Comparison:
    """Run every controller on every scenario and write the outputs (module docstring).

    Parameters
    ----------
    out_dir : folder for comparison.csv/.md, traces/ and figures/ (None: write nothing).
    controllers : names ("implicit" = ``design``; built-in designs, baselines), JSON paths,
        Designs, Baselines or controller objects.
    scenarios : names of :data:`SCENARIOS` (or of ``scenario_overrides``).
    design : the implicit design (name or JSON): the "implicit" row and the certified set of
        the initial-set scenario; its spec's bounds count the violations.
    progress : called as progress(done, total, label) after each row.
    baselines : "tuned" (the baselines named by name are tuned for ``design``:
        :func:`toolbox.design.classical.tuned_baselines`, cached) or "shipped" (the artifacts
        tuned for ``paper-pid``, whatever ``design`` is).
    log : called with each line of the tuning's progress, if it runs.
    conditions : "section7" (Section 7's sigma_0 and d) or "design" (``design``'s own
        sigma_0 and d = +d_bar of its spec; :func:`start_and_disturbance`): where every row
        but the initial-set one starts, and its d.
    """
    ref = load_design(design)           # (the edge: a name or path is resolved here, once)
    paper_sat = load_design("paper-sat")    # (the fallback law of build_for, once)
    table = dict(SCENARIOS)
    table.update(scenario_overrides or {})
    unknown = [s for s in scenarios if s not in table]
    if unknown:
        raise val.InputError(f"--scenarios: unknown {unknown}; expected some of {list(table)}")
    val.text(baselines, "baselines", "compare", choices=("tuned", "shipped"))
    start = start_and_disturbance(ref, conditions)
    tuned, origin = {}, "shipped"
    if baselines == "tuned" and any(str(c) in BASELINE_NAMES for c in controllers
                                    if isinstance(c, (str, Path))):
        from toolbox.design.classical import tuned_baselines
        try:
            tuned, origin = tuned_baselines(ref, log,
                                            start=None if conditions == "section7" else start)
        except RuntimeError as exc:
            raise RuntimeError(f"the baselines cannot be tuned by the rule for {ref.name!r}: "
                               f"{exc}; compare with --baselines shipped (tuned for "
                               "paper-pid's spec) or without the baselines in --controllers"
                               ) from None
    entries = make_entries(controllers, ref, tuned)
    out = None if out_dir is None else Path(out_dir)
    if out is not None:
        (out / "traces").mkdir(parents=True, exist_ok=True)
        if figures:
            (out / "figures").mkdir(parents=True, exist_ok=True)
    spec = ref.design_spec()
    lim = bounds(spec)
    umax = input_authority(spec.params)
    rows: list[dict[str, Any]] = []
    claims: list[str] = []
    results: dict[tuple[str, str], list[Result]] = {}
    timed: dict[str, Any] = {}
    total, done = len(entries) * len(scenarios), 0
    for sname in scenarios:
        sc = table[sname]
        ics = _initial_conditions(sc, ref, start)
        for e in entries:
            row: dict[str, Any] = {"controller": e.label, "scenario": sname, "law": "",
                                   "tuned_for": tuned_for_text(e), "status": "ok",
                                   "runs": len(ics)}
            try:
                ctrl, law = build_for(e, sc, paper_sat)
                if sc.mode == "sampled" and sc.dt > _safe_dt(ctrl) * (1 + 1e-9):
                    law += (f" [dt = {sc.dt:g} s beyond the longest hold its screen "
                            f"accepts, {_safe_dt(ctrl):.3g} s: untested]")
                row["law"] = law
                timed.setdefault(e.label, ctrl)
            except (ValueError, RuntimeError, SampleTimeError) as exc:
                row["status"] = f"not built: {exc}"
                ctrl = None
            if ctrl is not None:
                ms, rs = [], []
                try:
                    for k, (s0, dd) in enumerate(ics):
                        res = run_one(ctrl, sc, s0, dd)
                        res.meta.update({"scenario": sname, "controller": e.label, "law": law,
                                         "run": k})
                        rs.append(res)
                        ms.append({**run_metrics(res, lim, umax), **resolution(res, ctrl, umax)})
                        if out is not None:
                            suffix = f"__run{k}" if len(ics) > 1 else ""
                            write_trace(res, out / "traces" /
                                        f"{sname}__{_safe(e.label)}{suffix}.csv")
                except IntegratorError as exc:
                    row["status"] = f"integrator failed: {exc}"
                except (RuntimeError, ValueError, ArithmeticError) as exc:
                    row["status"] = f"diverged: {exc}"
                else:
                    row.update(aggregate(ms))
                    results[(sname, e.label)] = rs
                if e.design is ref and sname in CLAIMED_SCENARIOS:
                    claims += _claim_check(row, rs, sc, ics, spec)
            rows.append(row)
            done += 1
            if progress:
                progress(done, total, f"{sname}: {e.label}")
    if timing and timed:
        ctrls = dict(timed)
        if "lqr" not in ctrls:
            ctrls["lqr"] = load_controller("lqr")
        us = step_times(ctrls, ref)
        for r in rows:
            if r["controller"] in us and r["status"] == "ok":
                r["step_us"] = us[r["controller"]]
                r["step_ratio_lqr"] = us[r["controller"]] / us["lqr"]
    cmp_ = Comparison(rows, results, command=command, baselines_origin=origin, claims=claims,
                      entries={e.label: e.source for e in entries}, conditions=conditions,
                      start=start, outside_claims=_outside_claims(ref, conditions, start))
    if out is not None:
        cmp_.files["csv"] = write_csv(rows, out / "comparison.csv")
        cmp_.files["md"] = write_markdown(cmp_, out / "comparison.md", ref, scenarios, table)
        if figures:
            cmp_.files.update(write_figures(cmp_, out / "figures", scenarios))
    return cmp_


def tuned_for_text(e: Entry) -> str:
    """Which design's spec a row's controller was made for: an implicit design its own, a
    baseline the reference design of its tuning (``paper-pid`` for the shipped ones)."""
    b = e.source if isinstance(e.source, Baseline) else None
    if b is None:
        if e.design is not None:
            m = e.design.design_spec().params.mass
            return f"{e.design.name} (its own spec, m = {m:g} kg)"
        return ""
    tf = b.tuning.get("tuned_for") or {}
    ref = tf.get("design") or b.tuning.get("spec_of") or (b.provenance or {}).get(
        "reference_design", "paper-pid")
    where = " (its test from the design's own sigma0 and d)" if tf.get("start") else ""
    return f"{ref}'s spec, m = {b.params.mass:g} kg{where}"


def _claim_check(row, runs, sc: Scenario, ics, spec: DesignSpec) -> list[str]:
    """The implicit design's claims on one of its rows: from {V <= 1} with d inside the
    spec's bound, its run finishes without leaving its constraints."""
    bound = np.abs(np.asarray(spec.disturbance, dtype=float))
    where = f"{row['controller']}/{row['scenario']}"
    if any(np.any(np.abs(d) > bound * (1 + 1e-12)) for _, d in ics):
        return []
    if row["status"].startswith("diverged"):
        return [f"{where}: its loop diverged inside its certified set ({row['status']})"]
    if row["status"] != "ok":
        return []       # (an integrator failure is reported as such)
    if any(r["V"][0] > 1.0 for r in runs):
        return []       # (the run starts outside {V <= 1}: no claim)
    if row["violations"]:
        return [f"{where}: {row['violations']} recorded samples beyond its spec's bounds "
                f"(phi {row['viol_phi']}, theta {row['viol_theta']}, psi_dot "
                f"{row['viol_psi_dot']}, thrust {row['viol_thrust']}) from inside {{V <= 1}}"]
    return []


def _safe_dt(ctrl) -> float:
    try:
        return float(ctrl.safe_dt)
    except (ValueError, TypeError):
        return 0.0


def _safe(label: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_+." else "_" for ch in label)


def write_trace(res: Result, path: Path) -> Path:
    """The run's :data:`TRACE_SIGNALS` (and V where there is one) as CSV with a ``time``
    column, and its meta beside it (``.meta.json``), as :meth:`Result.to_csv` writes."""
    keep = [n for n in TRACE_SIGNALS + ("V",) if n in res.signals]
    Result(res.t, {n: res.signals[n] for n in keep}, res.meta).to_csv(path)
    return path


def write_csv(rows: list[dict[str, Any]], path: Path) -> Path:
    """Write the rows as CSV with the columns :data:`COLUMNS` (None and missing values as
    empty cells); returns ``path``."""
    with replacing(path, "comparison CSV") as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k, "")) for k in COLUMNS})
    return path


def read_csv(path: str | Path) -> list[dict[str, str]]:
    """The rows of a ``comparison.csv``, each a dict column name -> cell text."""
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None or v == "":
        return "–"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        return f"{v:.{digits}g}"
    return str(v)


MD_COLUMNS = (("controller", "controller"), ("scenario", "scenario"),
              ("settling_time_s", "settling (s)"), ("max_abs_phi", "max |φ|"),
              ("max_abs_theta", "max |θ|"), ("max_abs_psi_dot", "max |ψ̇|"),
              ("violations", "violations"), ("iae_position", "IAE pos (m·s)"),
              ("effort", "effort (s)"), ("peak_thrust_N", "peak u1 (N)"),
              ("rotor_saturated_fraction", "rotor sat."), ("chattering", "chattering (1/s)"),
              ("final_error", "final error"), ("step_us", "step (µs)"),
              ("step_ratio_lqr", "× LQR"))


def _cell(r: Mapping[str, Any], key: str) -> str:
    """A metric's cell: "< floor" where a continuous run cannot resolve it (module
    docstring), else 3 significant digits."""
    floor = {"final_error": "final_error_floor", "chattering": "chattering_floor"}.get(key)
    v = r.get(key)
    if floor and isinstance(v, float) and isinstance(r.get(floor), float) and v < r[floor]:
        return f"< {r[floor]:.1g}"
    return _fmt(v)


def metrics_table() -> list[str]:
    """:data:`METRICS` as the lines of a markdown table (comparison.md's Definitions and
    docs/compare.md's Metrics)."""
    return ["| metric | definition |", "|---|---|"] + [
        f"| `{k}` | {v.replace('|', chr(92) + '|')} |" for k, v in METRICS]


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """The rows as a markdown table with the columns of :data:`MD_COLUMNS` (a row that
    failed shows the kind of its status, "diverged", "integrator failed" or "not built",
    in place of the metrics; the whole reason is listed below the table)."""
    head = "| " + " | ".join(h.replace("|", "\\|") for _, h in MD_COLUMNS) + " |"
    sep = "|" + "---|" * len(MD_COLUMNS)
    lines = [head, sep]
    for r in rows:
        if r["status"] != "ok":
            cells = [r["controller"], r["scenario"],
                     f"**{r['status'].split(':')[0]}** (reason below)"] + [""] * (
                len(MD_COLUMNS) - 3)
        else:
            cells = [_cell(r, k) for k, _ in MD_COLUMNS]
        lines.append("| " + " | ".join(c.replace("|", "/") for c in cells) + " |")
    return "\n".join(lines)


def write_markdown(c: Comparison, path: Path, ref: Design, scenarios, table) -> Path:
    """Write ``comparison.md``: the table, the scenarios, which law flew in which rows, the
    metric definitions (the module docstring's), the noise levels, the baselines' tuning
    and the rows with a reason; returns ``path``.

    Parameters
    ----------
    c : Comparison
    path : Path
    ref : Design
        The reference design; its spec's bounds count the violations.
    scenarios : sequence of str
        The scenario names, in table order.
    table : mapping
        Scenario name -> :class:`Scenario` (for the descriptions).
    """
    lim = bounds(ref.design_spec())
    laws = sorted({(r["controller"], r["scenario"], r["law"]) for r in c.rows if r["law"]})
    by_ctrl: dict[str, dict[str, list[str]]] = {}
    for ctrl, sc, law in laws:
        by_ctrl.setdefault(ctrl, {}).setdefault(law, []).append(sc)
    text = ["# Controller comparison\n", f"Made by: `{c.command or 'toolbox.studies.compare.compare'}`\n",
            f"Reference design: `{ref.name}` (its spec's bounds count the violations: |φ|, |θ| "
            f"> {lim['phi']:.4g}, |ψ̇| > {lim['psi_dot']:.3g}, u1 outside "
            f"[{lim['u1'][0]:.4g}, {lim['u1'][1]:.4g}] N).\n", markdown_table(c.rows), "",
            "Machine-dependent columns: step (µs) and × LQR (CPU, BLAS, load). Final error "
            "and chattering of a continuous run below its resolution (the integrator's "
            f"tolerances times {FLOOR_FACTOR:g}, through the law's gain: Definitions) read "
            "\"< floor\": their digits are round-off and differ between machines.", ""]
    text += ["## Tuned for\n", f"Baselines: {c.baselines_origin}.", ""]
    for ctrl_, tf in dict.fromkeys((r["controller"], r["tuned_for"]) for r in c.rows):
        text.append(f"- `{ctrl_}`: {tf or 'as given'}")
    text += ["", f"Airframe and constraints of `{ref.name}`'s spec: "
                 + _spec_text(ref.design_spec()), "", "## Scenarios\n"]
    if c.start is not None:
        where = ("Section 7's" if c.conditions == "section7"
                 else f"`{ref.name}`'s own (its spec's sigma0, d = +d̄; `--conditions design`)")
        text += [f"Every row but `initial_set` starts at {where} σ₀ = "
                 f"{_vec(c.start[0])} with d = {_vec(c.start[1])}, where a description says "
                 "Section 7's." + (f" **Note:** {c.outside_claims}." if c.outside_claims else
                                   f" It lies within `{ref.name}`'s claims (V̄(0) ≤ 1, |d| ≤ d̄)."),
                 ""]
    text += [f"- `{s}`: {table[s].description}" for s in scenarios]
    text += ["", "## Which law flew\n"]
    for ctrl, laws_ in by_ctrl.items():
        for law, scs in laws_.items():
            text.append(f"- `{ctrl}` in {', '.join(scs)}: {law}")
    text += ["", f"Sampled rows of an implicit design: switch `SAMPLED_IMPLICIT_LAW = "
                 f"{SAMPLED_IMPLICIT_LAW!r}` in `toolbox/studies/compare.py`.", "",
             "## Definitions\n", "Per run; a scenario of several runs reports the worst or "
             "the mean, as named.", "", *metrics_table()]
    text += ["", f"Noise scenario: standard deviations per state (σ order, SI) "
                 f"{list(NOISE_LEVELS)}, numpy default_rng({SEED}).",
             "", "## Tuning of the baselines\n"]
    from toolbox.design.classical import TUNING_RULE
    text.append(f"Rule (`toolbox/design/classical.py`): {TUNING_RULE}.\n")
    flown = {r["controller"]: e for r in c.rows for e in [c.entries.get(r["controller"])]
             if isinstance(e, Baseline)}
    for name, b in flown.items():
        t = b.tuning
        keys = {k: t[k] for k in ("rho", "lambda", "gamma", "gamma_max", "V_sigma0")
                if k in t}
        text.append(f"- `{name}`: " + ", ".join(f"{k} = {_fmt(v, 4)}" for k, v in keys.items())
                    + (f"; hover-loop bound on the sample time {_fmt(b.safe_dt, 3)} s"
                       if b.safe_dt else ""))
    if c.claims:
        text += ["", f"## Claims of `{ref.name}` that do not hold\n"]
        text += [f"- {x}" for x in c.claims]
    fails = c.failures
    if fails:
        text += ["", "## Rows with a reason\n"]
        text += [f"- `{r['controller']}` / `{r['scenario']}`: {r['status']}" for r in fails]
    write_text(path, "\n".join(text) + "\n", "comparison table")
    return path


def _vec(v) -> str:
    return "(" + ", ".join(f"{x:.4g}" for x in np.asarray(v, dtype=float)) + ")"


def _spec_text(spec: DesignSpec) -> str:
    p, k = spec.params, spec.constraints
    return (f"mass {p.mass:g} kg, Ixx {p.Ixx:g}, Iyy {p.Iyy:g}, Izz {p.Izz:g} kg m², "
            f"L_roll {p.L_roll:g} m, L_pitch {p.L_pitch:g} m; |φ|, |θ| ≤ {k.eps_phi:.4g}, "
            f"|ψ̇| ≤ {k.eps_psi_dot:.3g}, Δ = {spec.Delta}.")


def write_figures(c: Comparison, folder: Path, scenarios) -> dict[str, Path]:
    """Write ``SCENARIO.png`` per scenario (x, y, z, psi, phi and u1 of every controller,
    first run) and ``summary.png`` (settling time and IAE of position per controller and
    scenario; a cross where a row failed or did not settle) into ``folder``; returns
    ``{"figure:NAME": path}``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from toolbox.studies.plots import plot_comparison, save_figure

    out = {}
    for s in scenarios:
        res = {ctrl: rs[0] for (sc, ctrl), rs in c.results.items() if sc == s}
        if not res:
            continue
        p = folder / f"{s}.png"
        fig = plot_comparison(res, ("x", "y", "z", "psi", "phi", "u1"), p,
                              title=f"scenario {s}")
        del fig
        out[f"figure:{s}"] = p
    ok = [r for r in c.rows if r["status"] == "ok"]
    ctrls = list(dict.fromkeys(r["controller"] for r in c.rows))
    fig = Figure(figsize=(11, 7))
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 1)
    width = 0.8 / max(1, len(ctrls))
    for ax, key, label in ((axes[0], "settling_time_s", "settling time (s; × = not settled)"),
                           (axes[1], "iae_position", "IAE of position (m s)")):
        for j, ctrl in enumerate(ctrls):
            xs, ys, miss = [], [], []
            for i, s in enumerate(scenarios):
                r = next((r for r in ok if r["controller"] == ctrl and r["scenario"] == s), None)
                if r is None or r.get(key) is None:
                    miss.append(i + j * width)
                    continue
                xs.append(i + j * width)
                ys.append(r[key])
            ax.bar(xs, ys, width, label=ctrl)
            ax.plot(miss, [0] * len(miss), "kx")
        ax.set_xticks([i + 0.4 - width / 2 for i in range(len(scenarios))])
        ax.set_xticklabels(scenarios, rotation=20, fontsize="small")
        ax.set_ylabel(label)
        ax.grid(True, axis="y", alpha=0.3)
    axes[1].set_yscale("log")        # (one diverging row would flatten the others)
    axes[0].legend(fontsize="small", ncol=len(ctrls))
    fig.suptitle("summary: every controller on every scenario")
    fig.tight_layout()
    p = folder / "summary.png"
    save_figure(fig, p, dpi=110)
    out["figure:summary"] = p
    return out
