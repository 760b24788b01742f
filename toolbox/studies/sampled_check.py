"""The sampled-loop test of a design: fly the loop the runtime flies at the spec's period.

A spec with ``[design] sample_time`` (and ``law``) asks that the design be flown, after
synthesis, as the runtime and the FMUs fly it: that law at that zero-order-hold period,
the integral on, the design's V floor, on the design's own model (Eq. 17), under a
constant disturbance at a corner of the spec's d box, from states of the certified set
(the spec's sigma0, the extreme points of the set along each coordinate and seeded random
points of its boundary). :func:`sampled_test` returns the record a design keeps as
``sample_time["tested"]``; :func:`require_sampled` raises :class:`SampledLoopError`
(exit 1) naming the period, the law, the failing start, the time and what failed.

It is a numerical test of so many runs, not a proof: docs/sample-time.md ("The tested
sample time") gives the argument as it stands and what the record means.
"""

from __future__ import annotations

import math
import time
import warnings
from typing import Any

import numpy as np

from fmu_qpid.artifacts.design import (SampleTimeError, gains_fingerprint, sampled_end_level,
                                       tested_words)
from fmu_qpid.coordinates import dilation, zeta_to_sigma
from fmu_qpid.errors import QpidError
from fmu_qpid.params import STATE_NAMES, q_norm2

#: The test's horizon in settling bounds 1/gamma.
HORIZON_FACTOR = 2.0
#: The noise signal of the noisy flights, as the record names it.
NOISE_SIGNAL = ("uniform in the box of [design] noise, independent per sample, state and "
                "run (toolbox.sim.batch.UniformNoise)")
#: The second noise signal of the noisy flights (``["noise"]["bias"]``), as the record names it.
BIAS_SIGNAL = ("a constant bias at a corner of the box of [design] noise, the signs drawn per "
               "run (toolbox.sim.batch.BiasNoise)")
#: The claims a sampled run is judged on (those a trajectory measures; the decrease and
#: the settling time are the continuous loop's, the end level stands for them:
#: fmu_qpid.artifacts.design.sampled_end_level).
JUDGED_KINDS = ("state_bound", "pair_bound", "thrust", "rotor", "torque")
#: The model the runs fly, as the record names it.
MODEL = "paper"
#: The second model a spec with ``[design] rigid_body = true`` is flown on
#: (``sample_time["tested"]["rigid_body"]``).
RIGID_BODY = "rigid_body"


class SampledLoopError(QpidError, RuntimeError):
    """The sampled loop failed its test at the spec's period (the design is not written)."""


def _corner(signs: int, dbar: np.ndarray) -> np.ndarray:
    return np.array([dbar[i] if (signs >> i) & 1 else -dbar[i] for i in range(4)])


def starts(design, runs: int, seed: int) -> dict[str, Any]:
    """The start states and disturbances of the test.

    Parameters
    ----------
    design : Design
    runs : int
        Random points on the boundary of the certified set.
    seed : int

    Returns
    -------
    dict
        ``sigma0`` (N, 12), ``d`` (N, 4) and ``label`` (N,) str: the spec's sigma0 with
        d = +dbar and -dbar, then for each zeta coordinate j the points of
        {V(zeta) <= 1 - dbar^T P_I dbar} with the largest and smallest zeta_j (a corner of
        the d box each, cycling through the sign patterns), then ``runs`` points drawn
        uniformly in direction on that level set, each with a random corner; and
        ``plants`` (N, 6), the factors true/nominal of each run's plant
        (:data:`toolbox.studies.campaign.PLANT_FACTORS`): all 1 without ``[uncertainty]``,
        else the corners of its box in turn (the level is then every plant's, 1 - delta).
    """
    from toolbox.studies.campaign import PLANT_FACTORS

    spec = design.design_spec()
    dbar = np.abs(np.asarray(spec.disturbance, dtype=float))
    # Vbar(0) = 1 with zeta_I(0) = 0 (for every plant of a range: its worst share delta)
    level = 1.0 - (spec.integral_share(design.q) if spec.uncertainty is not None
                   else float(q_norm2(design.q, dbar)))
    Pi = np.linalg.inv(design.P)
    D = dilation(level, design.weights)               # {V <= 1} -> {V <= level}
    S, Dd, lab = [], [], []
    if spec.sigma0 is not None:
        for sgn in (1.0, -1.0):
            S.append(np.asarray(spec.sigma0, dtype=float))
            Dd.append(sgn * dbar)
            lab.append(f"sigma0 with d = {'+' if sgn > 0 else '-'}dbar")
    k = 0
    for j in range(12):
        z = D @ (Pi[:, j] / math.sqrt(Pi[j, j]))     # argmax zeta_j on zeta^T P zeta <= 1
        for sgn in (1.0, -1.0):
            S.append(zeta_to_sigma(sgn * z))
            Dd.append(_corner(k % 16, dbar))
            lab.append(f"extreme point {'+' if sgn > 0 else '-'}{STATE_NAMES[j]}")
            k += 1
    rng = np.random.default_rng(np.random.SeedSequence(int(seed)))
    L = np.linalg.cholesky(design.P)                  # P = L L^T
    u = rng.standard_normal((runs, 12))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    Z = np.linalg.solve(L.T, u.T).T @ D.T             # zeta^T P zeta = 1, then dilated
    corners = rng.integers(0, 16, runs)
    for i in range(runs):
        S.append(zeta_to_sigma(Z[i]))
        Dd.append(_corner(int(corners[i]), dbar))
        lab.append(f"boundary point {i} (seed {seed})")
    plants = np.ones((len(S), len(PLANT_FACTORS)))
    if spec.uncertainty is not None:
        ranged = [j for j, nm in enumerate(PLANT_FACTORS) if nm in spec.uncertainty.ranges]
        for i in range(len(S)):
            for b, j in enumerate(ranged):        # corner i mod 2^k of the box, in turn
                lo, hi = spec.uncertainty.ranges[PLANT_FACTORS[j]]
                plants[i, j] = (hi if (i >> b) & 1 else lo) / getattr(spec.params,
                                                                      PLANT_FACTORS[j])
            lab[i] += f", plant corner {i % (1 << len(ranged))}"
    return {"sigma0": np.array(S), "d": np.array(Dd), "label": np.array(lab), "plants": plants}


def fresh_starts(design, runs: int, seed: int) -> dict[str, Any]:
    """The ``runs`` random boundary starts of :func:`starts` alone (no sigma0, no extreme
    points), with their d corners and plants: another sample of {Vbar(0) = 1} for a flight
    with a seed other than the test's (``qpid verify``)."""
    if runs < 1:
        raise ValueError(f"fresh_starts: runs = {runs!r}; expected an integer >= 1")
    st = starts(design, runs, seed)
    return {k: v[-runs:] for k, v in st.items()}


def reflight(design, runs: int, seed: int, model: str) -> dict[str, Any]:
    """The design's passed sampled test flown again from :func:`fresh_starts` (``runs``
    starts drawn with ``seed``) on ``model`` ("paper" or "rigid_body"), at the test's
    period, law and horizon, judged by :func:`fly`: its dict, with ``labels`` (runs,) and
    ``sigma0`` (runs, 12) of the starts, and, where the test flew the noise on ``model``,
    ``noise``: the same starts with noise uniform in [design] noise (streams seeded by
    ``seed``), and ``bias`` where it flew a bias too (corners seeded by ``seed``), judged
    against V_claim (:func:`fly_both`, in the same batch). ``qpid
    verify`` judges the ``sampled`` and ``noise:level`` claims with it
    (``toolbox.verify.check.verify``'s ``sampled_flight``).

    Raises
    ------
    SampleTimeError
        If the runtime refuses the tested period.
    """
    rec = design.sampled_test
    if rec is None:
        raise ValueError(f"reflight: {design.label} has no passed sampled test")
    noise = rec.get("noise") or {}
    noisy = model in (noise.get("flights") or {})
    bias = noisy and model in ((noise.get("bias") or {}).get("flights") or {})
    st = fresh_starts(design, runs, seed)
    flown = fly_both(design, float(rec["h"]), str(rec["law"]), st, float(rec["horizon"]),
                     model, seed if noisy else None, bias=bias)
    out = {**flown[0], "labels": st["label"].tolist(), "sigma0": st["sigma0"]}
    if noisy:
        out["noise"] = flown[1]
    if bias:
        out["bias"] = flown[2]
    return out


def controller(design, h: float, law: str):
    """The controller the runtime and the FMUs fly at period ``h`` with ``law``: the
    design's saturation, its V floor if unsaturated, the integral on."""
    from fmu_qpid.controller import ImplicitPID
    from toolbox.sim.hold import flyable

    return ImplicitPID(flyable(design), integral=True, V_floor=design.V_floor,
                       discretization=law, sample_time=h if law == "semi_implicit" else None)


def sampled_test(design, h: float, law: str, runs: int, seed: int = 0) -> dict[str, Any]:
    """Fly the sampled loop of ``design`` and return its record (``passed`` true or false).

    Parameters
    ----------
    design : Design
        With its sample-time tables (the runtime refuses a period beyond what they allow:
        that is a failed test, ``failure`` says so).
    h : float
        The zero-order-hold period, s.
    law : "semi_implicit" or "explicit"
    runs : int
        Random boundary starts (:func:`starts` adds 2 + 24 fixed ones).
    seed : int

    Returns
    -------
    dict
        The record of ``sample_time["tested"]``: h, law, runs (all of them), horizon (s),
        seed, integral, model, disturbance, the worst values (``max_abs`` of phi, theta,
        psi_dot, rad and rad/s; ``V_end_max``; ``command_ratio``, the largest command over
        its authority, <= 1 within it, None without such claims), ``V_end_level``,
        ``passed``, ``fingerprint`` (of the gains it flew) and, if it failed, ``failure``;
        for a spec with ``rigid_body = true`` whose Eq. (17) runs passed, ``rigid_body``:
        the same starts flown on the rigid body (Eq. 5-14), its worst values, ``model``
        and ``passed`` (the record passes only if both do); for a spec with ``[design]
        noise``, ``noise``: the same starts with noise uniform in the box (``flights`` per
        model) and, under ``bias``, with a constant bias at a corner of it, each judged
        against V_claim (the record passes only if they do too).
    """
    st = starts(design, runs, seed)
    spec = design.design_spec()
    ranged = spec.uncertainty is not None
    N = st["sigma0"].shape[0]
    n = max(1, math.ceil(HORIZON_FACTOR / design.gamma / h - 1e-9))
    horizon = n * h
    rec: dict[str, Any] = {
        "h": float(h), "law": law, "runs": int(N), "random_runs": int(runs), "seed": int(seed),
        "horizon": horizon, "integral": True, "model": MODEL,
        "disturbance": "constant, a corner of the spec's d box",
        "start_set": "sigma0, extreme points and random points of Vbar(0) = 1",
        "plants": ("the corners of [uncertainty] in turn" if ranged else "the nominal plant"),
        "V_end_level": sampled_end_level(design), "fingerprint": gains_fingerprint(design)}
    t0 = time.perf_counter()
    # a rest point in the set above the end level fails the test whatever the flights do
    trapped = _trapping_rest_point(design, h, law, rec["V_end_level"])
    # a spec that bounds the noise: every start flown again with noise in its box, in the
    # same batch, on each model, judged against V_claim (docs/theory/noise.md)
    noise_seed = int(seed) if spec.noise is not None else None
    try:
        clean, *noisy = fly_both(design, h, law, st, horizon, MODEL, noise_seed, bias=True)
    except SampleTimeError as exc:
        rec.update({"passed": False, "wall_time_s": time.perf_counter() - t0,
                    "failure": {"start": None, "t": 0.0, "what": f"the runtime refuses it: {exc}"},
                    "max_abs": None, "V_end_max": None, "command_ratio": None})
        return rec
    fails = clean.pop("fails")
    rec.update(clean)
    noisy_flights: dict[str, Any] = {}
    bias_flights: dict[str, Any] = {}
    noisy_fails: list[tuple[float, int, str]] = []

    def take_noisy(model: str, uniform: dict[str, Any], bias: dict[str, Any]) -> None:
        on = "on the rigid body " if model == RIGID_BODY else ""
        for flights, flight, words in ((noisy_flights, uniform, "with noise in [design] noise"),
                                       (bias_flights, bias, "with a constant bias at a corner "
                                        "of [design] noise")):
            f_model = flight.pop("fails")
            flights[model] = {**flight, "passed": not f_model}
            noisy_fails.extend((t, i, f"{on}{words}: {what}") for t, i, what in f_model)

    if noisy:
        take_noisy(MODEL, *noisy)
    if spec.rigid_body and not fails and not noisy_fails:
        # a spec that asks for the rigid body: the same starts on it (docs/sample-time.md)
        rb, *rb_noisy = fly_both(design, h, law, st, horizon, RIGID_BODY, noise_seed, bias=True)
        rb_fails = rb.pop("fails")
        rec["rigid_body"] = {**rb, "model": RIGID_BODY, "passed": not rb_fails}
        fails = [(t, i, f"on the rigid body: {what}") for t, i, what in rb_fails]
        if rb_noisy:
            take_noisy(RIGID_BODY, *rb_noisy)
    if noise_seed is not None:
        bias_passed = all(f["passed"] for f in bias_flights.values())
        rec["noise"] = {"bound": list(spec.noise), "signal": NOISE_SIGNAL, "seed": noise_seed,
                        "V_claim": float(design.certificate["noise"]["V_claim"]),
                        "flights": noisy_flights, "passed": not noisy_fails,
                        "bias": {"signal": BIAS_SIGNAL, "flights": bias_flights,
                                 "passed": bias_passed}}
    noise_failed = not fails and bool(noisy_fails)
    fails = fails or noisy_fails           # (a failure without noise is named first)
    rec.update({"passed": not fails and trapped is None,
                "wall_time_s": time.perf_counter() - t0})
    if fails:
        t, i, what = min(fails)
        rec["failure"] = {"start": st["label"][i], "sigma0": st["sigma0"][i].tolist(),
                          "d": st["d"][i].tolist(), "t": None if math.isinf(t) else t,
                          "what": what, "runs_failed": len({f[1] for f in fails}),
                          "noise": noise_failed}
        if trapped is not None:
            rec["failure"]["rest_point"] = f"{trapped['start']}: {trapped['what']}"
    elif trapped is not None:
        rec["failure"] = trapped
    return rec


#: How a failure names a rest point of the loop (:func:`_trapping_rest_point`).
REST_START = "the rest point at"


def _trapping_rest_point(design, h: float, law: str, level: float) -> dict[str, Any] | None:
    """The failure of a semi-implicit loop that has a rest point in Theorem 2's set
    ({Vbar <= 1}) above ``level`` (:func:`toolbox.sim.rest.trapping`): from that state it
    stays at rest, away from the origin, under every d of the box (zeta_I = balance - d),
    whatever the flights do; None if there is none (or the law is explicit: its rate takes y)."""
    if law != "semi_implicit" or design.semi_implicit_c is None:
        return None
    from toolbox.sim.rest import rest_points, trapping

    found = trapping(rest_points(design, h), level)
    if not found:
        return None
    r = found[-1]
    why = (f"Vbar = {r.Vbar:.3g} <= 1 puts it in the certified set" if r.Vbar <= 1.0 else
           f"it attracts (the sampled map's spectral radius there is {r.rho:.6g} < 1), so "
           f"flights from the set that come near it end there although Vbar = {r.Vbar:.3g} "
           "> 1")
    return {"start": (f"{REST_START} V = {r.V:.4g} with zeta_I + d = "
                      f"{np.round(r.balance, 6).tolist()}"),
            "sigma0": r.sigma.tolist(), "d": [0.0] * 4, "t": None, "runs_failed": None,
            "noise": False,
            "what": (f"the sampled loop stays at rest there (with zeta_I = that balance - d, "
                     f"for any d), at V above the end level {level:g}, and {why}: the "
                     f"semi-implicit integral stands still where B^T P (I - sF)^-1 y = 0, and "
                     f"at s = h/V = {h / r.V:.4g} that has a solution with the position error "
                     f"!= 0 (exact, toolbox.sim.rest, not a flight; docs/sample-time.md); V at "
                     f"rest scales with h, so this rest point lies below the end level for "
                     f"h < {h * level / r.V:.3g} s")}


def fly(design, h: float, law: str, st: dict[str, Any], horizon: float, model: str,
        noise_seed: int | None = None) -> dict[str, Any]:
    """Fly the starts ``st`` (:func:`starts`) on ``model`` at period ``h`` (s) with
    ``law`` for ``horizon`` (s), and judge them as the test does: the record's worst values
    and ``fails``, a list of (time or inf, run, what).

    Without ``noise_seed`` the controller measures the true state and V must end below
    :func:`fmu_qpid.artifacts.design.sampled_end_level`; with it, it measures the state
    plus noise uniform in the spec's ``[design] noise`` box (run i's stream from
    ``noise_seed`` and i), and V of the true state must stay below the noise record's
    V_claim from the settling bound Vbar(0)/gamma to the end (``V_max_settled_max``;
    ``saturated_fraction`` is the share of samples with a rotor clipped by the mixer).

    Raises
    ------
    SampleTimeError
        If the runtime refuses ``h`` for ``law``.
    """
    return fly_both(design, h, law, st, horizon, model, noise_seed, clean=noise_seed is None)[0]


class _SegmentNoise:
    """The noise of a batch of len(signals) N runs: segment k (runs k N to (k + 1) N - 1)
    measures without noise (None), with noise uniform in ``bound`` ("uniform", run k N + i
    takes run i's stream of :class:`toolbox.sim.batch.UniformNoise`) or with a constant
    bias at a corner of it ("bias", run i's corner of :class:`toolbox.sim.batch.BiasNoise`)."""

    def __init__(self, bound, seed: int, N: int, signals) -> None:
        from toolbox.sim.batch import box_noise

        self._parts = [None if sig is None else box_noise(sig, bound, seed, range(N))
                       for sig in signals]
        self._N = N

    def block(self, n: int) -> np.ndarray:
        return np.concatenate([np.zeros((n, 12, self._N)) if p is None else p.block(n)
                               for p in self._parts], axis=2)


def fly_both(design, h: float, law: str, st: dict[str, Any], horizon: float, model: str,
             noise_seed: int | None, clean: bool = True, bias: bool = False
             ) -> list[dict[str, Any]]:
    """:func:`fly` without noise (if ``clean``), with the noise of ``noise_seed`` (if not
    None) and, if also ``bias``, with a constant sensor bias at a corner of the noise box
    (each run's corner seeded by ``noise_seed``), in one batch: a batch's cost is mostly per
    step, not per run (a batch of 84 runs costs 1.1-1.2 times one of 42), so the flights
    cost little more than one. Returns their dicts in that order."""
    from toolbox.design.claims import design_claims
    from toolbox.sim.batch import simulate_batch
    from toolbox.studies.campaign import CampaignConfig, plant_scale_of

    spec = design.design_spec()
    ranged = spec.uncertainty is not None
    N = st["sigma0"].shape[0]
    signals = ([None] if clean else []) + (
        ["uniform"] + (["bias"] if bias else []) if noise_seed is not None else [])
    if not signals:
        raise ValueError("fly_both: nothing to fly (clean = False and no noise_seed)")
    reps = len(signals)
    noise = None if signals == [None] else _SegmentNoise(spec.noise, int(noise_seed), N, signals)
    ctrl = controller(design, h, law)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = simulate_batch(ctrl, np.tile(st["sigma0"], (reps, 1)), horizon, h,
                             d=np.tile(st["d"], (reps, 1)), model=model,
                             plant_scale=plant_scale_of(np.tile(st["plants"], (reps, 1)))
                             if ranged else None, noise=noise)
    claims = [c for c in design_claims(design) if c.kind in JUDGED_KINDS]
    # (the campaign's judge of the claims; its config only gives gamma and the horizon here)
    cfg = CampaignConfig(design=design.to_dict(), n=N, dt=h, t_end=horizon, discretization=law)
    out = []
    for k, signal in enumerate(signals):
        part = slice(k * N, (k + 1) * N)
        R = {key: (v[part] if isinstance(v, np.ndarray) and v.shape[:1] == (reps * N,) else v)
             for key, v in res.stats.items()}
        R["run"] = np.arange(N)
        out.append(_judge(design, cfg, claims, R, horizon, noisy=signal is not None,
                          n_samples=res.meta["n_samples"]))
    return out


def _judge(design, cfg, claims, R, horizon: float, noisy: bool, n_samples: int
           ) -> dict[str, Any]:
    """The record's worst values and ``fails`` of one flight's stats ``R`` (:func:`fly`)."""
    from toolbox.studies.campaign import evaluate_claims

    N = len(R["run"])
    ev = evaluate_claims(cfg, claims, R)
    fails: list[tuple[float, int, str]] = []
    for i in np.flatnonzero(R["diverged"]):
        fails.append((float(R["t_diverged"][i]), int(i),
                      "diverged (|phi| or |theta| reached pi/2, or the state left the floats)"))
    for e in ev.values():
        for i in np.flatnonzero(e["violated"]):
            if not R["diverged"][i]:
                fails.append((math.inf, int(i), f"{e['what']} beyond its bound "
                              f"(margin {float(np.max(e['margin'][i])):.3g})"))
    # the level judged: the end level without noise, V_claim from 1/gamma on with it
    V, level, words = ((R["V_max_settled"], float(design.certificate["noise"]["V_claim"]),
                        "after the settling bound 1/gamma, above V_claim =") if noisy else
                       (R["V_final"], sampled_end_level(design), "at the end, above"))
    for i in np.flatnonzero(~(V <= level)):
        if not R["diverged"][i]:
            fails.append((horizon, int(i), f"V = {V[i]:.3g} {words} {level:g}"))
    ratios = [float(np.max(e["margin"])) + 1 for e in ev.values()
              if e["kind"] in ("rotor", "torque", "thrust")]
    ma = R["max_abs"]
    out = {"max_abs": {nm: float(np.max(ma[:, STATE_NAMES.index(nm)]))
                       for nm in ("phi", "theta", "psi_dot")},
           "V_end_max": float(np.max(R["V_final"])),
           "command_ratio": max(ratios) if ratios else None,
           "diverged": int(np.sum(R["diverged"])), "fails": fails}
    if noisy:
        Vs = R["V_max_settled"]             # (NaN: a horizon before 1/gamma, a failed run)
        out["V_max_settled_max"] = float(np.nanmax(Vs)) if np.any(~np.isnan(Vs)) else math.nan
        out["saturated_fraction"] = float(np.sum(R["rotor_saturated_samples"])
                                          / (n_samples * N))
    return out


#: Boundary points :func:`integral_sweep_times` searches.
SWEEP_POINTS = 20_000
#: A channel whose sweep time is below this many periods is named in a failed test's message
#: (every failure measured had one below 2.5 h, every pass all above 5.1 h: docs/sample-time.md).
SWEEP_PERIODS = 5.0


def integral_sweep_times(design, points: int = SWEEP_POINTS, seed: int = 0,
                         Y: np.ndarray | None = None) -> np.ndarray:
    """The time the integral takes to cover the PD part's whole command range, per channel.

    T_j = A_j / R_j, s, shape (4,): A_j = max |k_j^T y| over y^T P y = 1, exact
    (sqrt(k_j^T P^-1 k_j)), the largest command of the PD part K y anywhere in the certified
    set (y = D_r(1/V) zeta lies on that ellipsoid at every V); R_j = the largest
    |zeta_I_dot_j| = |(B^T P y)_j| / (q_j y^T (PH + HP) y) of the explicit law (Theorem 2's
    rate, of degree 0: the same on every level set) over ``points`` random points of the
    ellipsoid (or the rows of ``Y``, shape (N, 12), points with y^T P y = 1), so R_j is a
    lower bound of the maximum and T_j an upper bound. Under a hold
    of h the integral moves by up to h R_j per sample, h / T_j of that whole range: a
    diagnosis of why a sampled test failed, not a bound (docs/sample-time.md).
    """
    P, K = np.asarray(design.P), np.asarray(design.K)
    H = np.diag(design.weights)
    A = np.sqrt(np.einsum("ij,jk,ik->i", K, np.linalg.inv(P), K))
    if Y is None:
        u = np.random.default_rng(np.random.SeedSequence(int(seed))).standard_normal((points, 12))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        Y = np.linalg.solve(np.linalg.cholesky(P).T, u.T).T      # y^T P y = 1
    den = np.einsum("ij,jk,ik->i", Y, P @ H + H @ P, Y)
    R = np.max(np.abs(Y @ P @ design.B) / design.q_vec / den[:, None], axis=0)
    return A / R


def _sweep_hint(design, h: float) -> str:
    """The channels whose integral sweeps the PD range within SWEEP_PERIODS samples."""
    from fmu_qpid.params import INPUT_NAMES

    T = integral_sweep_times(design)
    fast = [j for j in range(4) if T[j] < SWEEP_PERIODS * h]
    if not fast:
        return ""
    words = ", ".join(f"{INPUT_NAMES[j]} {T[j]:.3g} s = {T[j] / h:.3g} h" for j in fast)
    return (f"; the integral covers the PD part's whole command range within "
            f"{SWEEP_PERIODS:g} periods in {words} (max |K_j y| / max |zeta_I_dot_j| on "
            f"the set): a larger q there slows it at the same P (the new synthesis "
            f"changes P: its design prints the sweep time)")


def describe(rec: dict[str, Any]) -> str:
    """The record in words (:func:`fmu_qpid.artifacts.design.tested_words`)."""
    return tested_words(rec)


def require_sampled(rec: dict[str, Any], design=None) -> None:
    """Raise :class:`SampledLoopError` for a record that did not pass: the period, the law,
    the failing start, the time, what failed and what to try (the other law only where the
    runtime would accept ``h`` for it, which needs ``design``)."""
    if rec["passed"]:
        return
    f = rec["failure"]
    other = "explicit" if rec["law"] == "semi_implicit" else "semi_implicit"
    try_other = f" or law = {other!r}"
    if design is not None:
        limit = (design.safe_dt_for(design.V_floor or design.V_range[0], 1.0)
                 if other == "explicit" else (design.semi_implicit_c or 0.0) * 1.0)
        if rec["h"] > limit:
            try_other = (f" (law = {other!r} is refused at this period by the runtime: "
                         f"its bound is {limit:.3g} s)")
    at = "" if f["t"] is None else f" at t = {f['t']:.4g} s"
    start = "" if f["start"] is None else (
        f" from {f['start']} (sigma0 = {np.round(f['sigma0'], 6).tolist()}, "
        f"d = {np.round(f['d'], 6).tolist()})")
    n_failed = f.get("runs_failed")
    of = "" if n_failed is None else f" ({n_failed} of {rec['runs']} runs failed)"
    hint = "" if design is None else _sweep_hint(design, float(rec["h"]))
    if f.get("noise"):
        try_other += (" or a smaller [design] noise (the runs without noise passed; "
                      "docs/theory/noise.md)")
    if f.get("rest_point"):
        of += f"; and the loop has {f['rest_point']}"
    if f["start"] is not None and f["start"].startswith(REST_START):
        of += f" (its {rec['runs']} flights passed)"
    raise SampledLoopError(
        f"the sampled loop fails at sample_time = {rec['h']:g} s with law = {rec['law']!r} "
        f"(integral on, Eq. 17, d at its bound){start}{at}: {f['what']}{of}; try a shorter "
        f"[design] sample_time{try_other}{hint}")


def with_sampled_test(design, progress=None):
    """``design`` with ``sample_time["tested"]``, if its spec asks for a sampled test
    (``[design] sample_time``); unchanged otherwise.

    Raises
    ------
    SampledLoopError
        If the test fails (:func:`require_sampled`): the design must not be written.
    """
    from fmu_qpid.artifacts.design import Design

    spec = design.design_spec()
    if spec.sample_time is None:
        return design
    if progress is not None:
        progress(f"sampled test: {spec.law} at {spec.sample_time:g} s, "
                 f"{spec.sample_runs + 26} runs")
    rec = sampled_test(design, spec.sample_time, spec.law, spec.sample_runs, spec.sample_seed)
    require_sampled(rec, design)
    return Design(**{**design.__dict__, "sample_time": {**design.sample_time, "tested": rec}})
