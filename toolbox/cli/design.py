"""``qpid certify``, ``qpid design`` and ``qpid verify``: the design commands."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import click
import numpy as np
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from fmu_qpid.artifacts import validate as val
from fmu_qpid.artifacts.design import Design
from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid.params import STATE_NAMES, DesignSpec
from toolbox.cli.common import _fail, _gamma, _load_K, _notice, _out_file, _route, _tol, err
from toolbox.progress import progress as _progress

_ROUTE_HELP = ('How Eq. (29) reaches the solver: "direct" (conic data built with numpy, fast) '
               'or "cvxpy" (the LMIs written in cvxpy, for reading and cross-checking); '
               "default: the spec's [design] route.")


@click.command()
@click.option("--K", "K_arg", required=True, help="Built-in design name or JSON with K.")
@click.option("--gamma", "gamma_arg", required=True, callback=_gamma, help='A number > 0 or "max".')
@click.option("--spec", "spec_path", type=click.Path(dir_okay=False), help="TOML spec file.")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), callback=_out_file(".json"),
              help="Write the design JSON (its folder must exist).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
@click.option("--solver", default="clarabel", show_default=True,
              type=click.Choice(["clarabel", "scs"]))
@click.option("--route", "route", callback=_route, help=_ROUTE_HELP)
def certify(K_arg, gamma_arg, spec_path, out_path, as_json, solver, route) -> None:
    """Certify a given K (Theorem 2 with Y = K X): find P, or the largest gamma."""
    from toolbox.design.builtin import BUILTINS, PAPER_PID_V_FLOOR
    from toolbox.design.lmi import InfeasibleError, certify as run_certify
    from toolbox.sim.hold import safe_sample_time
    from toolbox.design.spec import load_spec

    try:
        K, source = _load_K(K_arg)
        if spec_path:
            spec = load_spec(spec_path, notice=_notice)
        elif source is not None and source.spec:
            spec = source.design_spec()
        else:
            spec = BUILTINS["paper-pid"]["spec"]
            _notice("no --spec: Section 7's setting (Delta, q by the rule in fmu_qpid.params)")
        if route is not None:
            spec = replace(spec, route=route)
    except ValueError as exc:
        if as_json:
            click.echo(val.finite_json({"certified": False, "error": str(exc)}))
        raise
    gamma = gamma_arg
    try:
        with _progress(f"certify ({solver}, {spec.route} route)", console=err,
                       quiet=as_json) as update:
            cert = run_certify(K, gamma, spec, solver=solver,
                               progress=lambda s: update(description=f"certify: {s}"))
    except (InfeasibleError, ValueError) as exc:
        if as_json:
            click.echo(val.finite_json({"certified": False, "gamma": gamma_arg, "Delta": spec.Delta,
                                   "q": spec.q, "solver": solver, "route": spec.route,
                                   "error": str(exc)}))
        raise
    summary = cert.summary()
    if out_path:
        sat = source.saturation if source is not None else None
        design = Design(name=Path(out_path).stem, K=K, P=cert.P, q=spec.q, gamma=cert.gamma,
                        input_scaling=spec.params.input_scaling(), saturation=sat,
                        integral=True if source is None else source.integral,
                        spec=spec.to_dict(), certificate=summary)
        V_range = sat
        if sat is None:
            design, V_floor = _noise_floor(design, PAPER_PID_V_FLOOR)
            V_range = (V_floor, 1.0)
        design = Design(**{**design.__dict__, "sample_time": safe_sample_time(design, V_range)})
        if spec.sample_time is not None:
            from toolbox.studies.sampled_check import SampledLoopError, with_sampled_test

            if not design.integral:
                raise val.InputError(f"spec [design] sample_time = {spec.sample_time!r}: the "
                                     "sampled test flies the law with its integral, and "
                                     f"{K_arg!r} is an implicit PD (integral off)")
            try:
                with _progress("sampled test", console=err, quiet=as_json) as update:
                    design = with_sampled_test(design, lambda s: update(description=s))
            except SampledLoopError as exc:
                if as_json:
                    click.echo(val.finite_json({"certified": summary["certified"],
                                                "error": str(exc)}))
                raise
        design.to_json(out_path)
        summary["out"] = str(out_path)
        summary["safe_dt"] = design.safe_dt
    if as_json:
        click.echo(val.finite_json(summary, default=float))
        return
    t = Table(title=f"certificate for K = {K_arg}")
    t.add_column("block"); t.add_column("holds"); t.add_column("margin (min eig / norm)")
    for name, b in summary["blocks"].items():
        t.add_row(name, "yes" if b["held"] else "[red]NO[/red]", f"{b['margin']:.3g}")
    Console().print(t)
    init = summary["initial_state"]
    click.echo(f"certified: {summary['certified']}  gamma = {cert.gamma:.6g} (T <= 1/gamma = "
               f"{1 / cert.gamma:.3g} s)  Delta = {spec.Delta}  q = {spec.q}  solver = {solver}"
               f" ({cert.route} route, {cert.wall_time_s:.2f} s)")
    click.echo(f"min margin = {summary['min_margin']:.3g}; certified set extents: "
               + ", ".join(f"{k} {v:.3g}" for k, v in summary["certified_set"]["extent"].items()))
    if init:
        click.echo(f"sigma0: V = {init['V0']:.4g}, inside the certified level {init['bound']:.4g}: "
                   f"{init['inside']}")
    if out_path:
        click.echo(f"wrote {out_path} ({design.sample_time_label()})")


@click.command()
@click.option("--spec", "spec_path", type=click.Path(dir_okay=False),
              help="TOML spec file (default: Section 7's synthesis setting, "
                   "examples/specs/paper.toml).")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), callback=_out_file(".json"),
              help="Write the design JSON (its folder must exist).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
@click.option("--cross-check", is_flag=True, help="Solve with Clarabel and SCS, report both.")
@click.option("--tol", default=1e-3, show_default=True, type=float, callback=_tol,
              help="Relative tolerance of the gamma_max search.")
@click.option("--route", "route", callback=_route, help=_ROUTE_HELP)
def design(spec_path, out_path, as_json, cross_check, tol, route) -> None:
    """Synthesise K (Theorem 2): gamma fixed or maximised, with back-off."""
    import time

    from toolbox.design.builtin import SYNTHESIS_SPEC
    from toolbox.design.lmi import InfeasibleError
    from toolbox.design.spec import load_spec
    from toolbox.design.lmi.synthesis import synthesize

    def failed(exc: Exception, **extra) -> None:
        if as_json:
            click.echo(val.finite_json({"feasible": False, "error": str(exc), **extra}))
        raise exc

    try:
        if spec_path:
            spec = load_spec(spec_path, notice=_notice)
        else:
            spec = SYNTHESIS_SPEC
            _notice("no --spec: synthesising for Section 7's setting of "
                    "examples/specs/paper.toml (Delta = 0.7, q = 0.25, Theorem 2's initial "
                    "block (f) for Section 7's sigma0, gamma = max)")
        if cross_check and spec.gamma != "max":
            raise val.InputError("--cross-check compares gamma_max: use gamma = \"max\" in the spec")
        if route is not None:
            spec = replace(spec, route=route)
    except ValueError as exc:
        failed(exc)
    t0 = time.perf_counter()
    try:
        with _progress(f"gamma_max search ({spec.solver}, {spec.route} route)", console=err,
                       quiet=as_json) as update:
            def progress(g, ok, lo, hi):
                update(description=f"{spec.solver} ({spec.route}): gamma = {g:.5g} "
                                   f"{'feasible' if ok else 'infeasible'}")
            res = synthesize(spec, tol=tol, progress=progress)
    except (InfeasibleError, ValueError) as exc:
        failed(exc, solver=spec.solver, route=spec.route, wall_time_s=time.perf_counter() - t0)
    wall = time.perf_counter() - t0
    cross = None
    if cross_check:
        # Each solver's own gamma_max, verified with numpy (SCS is slow here:
        # it searches within +-5 % of the first one's).
        from toolbox.design.lmi.synthesis import gamma_max_by_status
        other = "scs" if spec.solver == "clarabel" else "clarabel"
        bracket = (0.95 * res.gamma_max, 1.05 * res.gamma_max)
        with _progress(f"cross-check: gamma_max by {other}", 2, console=err,
                       quiet=as_json) as update:
            t1 = time.perf_counter()
            g_other, _ = gamma_max_by_status(spec, other, bracket=bracket)
            t_other = time.perf_counter() - t1
            update(1, description=f"cross-check: gamma_max by {spec.solver}")
            t2 = time.perf_counter()
            g_same, _ = gamma_max_by_status(spec, spec.solver, bracket=bracket)
            t_same = time.perf_counter() - t2
        cross = {spec.solver: {"gamma_max": g_same, "wall_time_s": t_same},
                 other: {"gamma_max": g_other, "wall_time_s": t_other},
                 "relative_difference": (abs(g_same - g_other) / g_same
                                         if g_same and g_other else None),
                 "method": ("the largest gamma that numpy certifies at a point each solver "
                            "returns (interior margin 1e-4 on every block), searched within "
                            "+-5 % of gamma_max; the solver's status alone decides nothing")}
    from toolbox.studies.sampled_check import SampledLoopError

    try:
        with _progress("sample times of the design", console=err, quiet=as_json) as update:
            d = _synthesised_design(spec, res, Path(out_path).stem if out_path else "design",
                                    progress=lambda s: update(description=s))
    except SampledLoopError as exc:
        failed(exc, solver=spec.solver, route=spec.route, wall_time_s=time.perf_counter() - t0)
    from toolbox.studies.sampled_check import integral_sweep_times

    sweep = integral_sweep_times(d)
    summary = {**res.summary(), "wall_time_s": wall, "safe_dt": d.safe_dt,
               "sample_time": dict(d.sample_time),
               "integral_sweep_time_s": sweep.tolist()}
    rest = _rest_points(d)
    if rest is not None:
        summary["rest_points"] = rest
    if "noise" in d.certificate and not (d.sampled_test or {}).get("noise"):
        # (a design whose sampled test flew the noise reports those flights instead)
        with _progress("a flight with the noise bound", console=err, quiet=as_json):
            summary["noise"] = {**d.certificate["noise"], "flight": _noise_flight(d)}
    elif "noise" in d.certificate:
        summary["noise"] = {**d.certificate["noise"], "tested": d.sampled_test["noise"]}
    if cross is not None:
        summary["cross_check"] = cross
    if out_path:
        d.to_json(out_path)
        summary["out"] = str(out_path)
    if as_json:
        click.echo(val.finite_json(summary, default=float, reasons={
            "gamma_max": f"not searched: gamma is fixed at {res.gamma:g} by the spec "
                         "(gamma = \"max\" searches it)"}))
        return
    t = Table(title="implicit PID design")
    t.add_column("quantity"); t.add_column("value")
    gmax = "not searched (gamma fixed)" if res.gamma_max is None else f"{res.gamma_max:.5g}"
    rows = [("gamma (used)", f"{res.gamma:.5g}"), ("gamma_max", gmax),
            ("settling bound 1/gamma", f"{1 / res.gamma:.3g} s"), ("Delta", str(spec.Delta)),
            ("q", str(spec.q if isinstance(spec.q, float) else list(spec.q))),
            ("back-off beta", str(res.backoff)),
            ("binding blocks", ", ".join(res.binding())),
            ("max |K|", f"{summary['max_abs_K']:.4g}"),
            ("fastest mode at V = 1", f"{summary['fastest_mode_V1']:.4g} 1/s"),
            ("condition of P", f"{summary['P_condition']:.3g}"),
            ("sample time", d.sample_time_label()),
            ("integral sweep time", _sweep_words(sweep)),
            *([("rest points", _rest_words(rest))] if rest is not None else []),
            *_noise_rows(d, summary.get("noise", {}).get("flight")),
            ("min margin", f"{res.min_margin:.3g}"),
            *([("vertices of (a)", f"{summary['vertices']['pairs']} pairs (A_i, B_j): "
                  f"{summary['vertices']['lemma1']} of Lemma 1 x {summary['vertices']['plants']} "
                  "plants of [uncertainty]")] if "vertices" in summary else []),
            ("solver", f"{res.solver} ({res.route} route)"),
            ("time", f"{wall:.2f} s")]
    if spec.rigid_body:
        rb = res.blocks["rigid_body:kappa"]
        rows.insert(3, ("rigid body", f"kappa_rb {rb.bound:.4g} 1/s >= kappa_hat L^2 = "
                        f"{rb.value:.4g}: decrease claimed on {{Vbar <= "
                        f"{spec.rigid_body_level:g}}}"))
    if cross is not None:
        cc = cross
        diff = cc["relative_difference"]
        rows.append(("cross-check", f"Clarabel {cc['clarabel']['gamma_max']} / SCS "
                     f"{cc['scs']['gamma_max']} (diff {diff if diff is None else f'{diff:.2%}'})"))
    for k, v in rows:
        t.add_row(escape(k), escape(v))   # (values name [sections]: not markup)
    Console().print(t)
    if out_path:
        click.echo(f"wrote {out_path}")


def _noise_flight(d: Design) -> dict | None:
    """One flight of a design with a noise bound (docs/theory/noise.md, "Flown"): from its
    spec's sigma0 with the spec's d, noise uniform in the box (seed 0), V floored at
    V_floor, the semi-implicit law at 1 ms where its c V_hi allows, else the explicit law
    at the campaign's default period; horizon 1.25 max(1, Vbar(0))/gamma. None without
    sigma0 or a tested period. Returns ``law``, dt and t_end (s), ``saturated_fraction``
    (of the samples, the mixer clipped a rotor), ``V_max_settled`` (the true V after
    Vbar(0)/gamma) and ``diverged``."""
    import math

    from fmu_qpid.controller import ImplicitPID
    from fmu_qpid.coordinates import sigma_to_zeta
    from fmu_qpid.homogeneous import solve_V
    from toolbox.sim.batch import UniformNoise, simulate_batch
    from toolbox.studies.campaign import default_dt

    spec = d.design_spec()
    if spec.sigma0 is None:
        return None
    c = d.semi_implicit_c
    if c is not None and c * (d.V_range or (0.0, 1.0))[1] >= 2e-3:
        law, dt = "semi_implicit", 1e-3
        ctrl = ImplicitPID(d, V_floor=d.V_floor, discretization=law, sample_time=dt)
    else:
        law, ctrl = "explicit", ImplicitPID(d, V_floor=d.V_floor)
        if not ctrl.safe_dt > 0:
            return None
        dt = default_dt(ctrl.safe_dt)
    Vbar0 = float(solve_V(sigma_to_zeta(np.array(spec.sigma0)), d.P, d.weights)) + spec.delta_d
    t_end = math.ceil(1.25 * max(1.0, Vbar0) / d.gamma / dt - 1e-9) * dt
    res = simulate_batch(ctrl, np.array([spec.sigma0]), t_end, dt,
                         d=np.array([spec.disturbance]), noise=UniformNoise(spec.noise, 0, [0]),
                         allow_unsafe=True)
    st = res.stats
    V = float(st["V_max_settled"][0])
    return {"law": law, "dt": dt, "t_end": t_end, "runs": 1, "seed": 0,
            "saturated_fraction": float(st["rotor_saturated_samples"][0]) / res.meta["n_samples"],
            "V_max_settled": None if math.isnan(V) else V, "diverged": bool(st["diverged"][0])}


def _rest_points(d: Design) -> dict | None:
    """The rest points of a design's tested semi-implicit loop away from the origin
    (:func:`toolbox.sim.rest.rest_points`; the test refused any inside the set above its
    end level): ``h``, ``V_range`` scanned and ``found``, each with V, Vbar, d_ratio,
    sigma and balance. None without a tested semi-implicit period."""
    tested = d.sampled_test
    if not tested or tested["law"] != "semi_implicit":
        return None
    from toolbox.sim.rest import rest_points, scan_range

    h = float(tested["h"])
    found = rest_points(d, h)
    return {"h": h, "V_range": list(scan_range(d, h)),
            "found": [r.to_dict() for r in found]}


def _rest_words(rest: dict) -> str:
    """:func:`_rest_points` in words."""
    lo = rest["V_range"][0]
    if not rest["found"]:
        return (f"none found for V in [{lo:.3g}, 1] at h = {rest['h']:g} s (a scan of "
                "det B^T P (I - hF/V)^-1 E_pos: docs/sample-time.md)")
    where = ", ".join(f"V = {r['V']:.3g} (Vbar {r['Vbar']:.3g}"
                      f"{', outside the set' if r['Vbar'] > 1 else ''}, "
                      f"{'attracting' if r['attracting'] else 'repelling'}: rho {r['rho']:.6g})"
                      for r in rest["found"])
    return (f"{where} at h = {rest['h']:g} s: the loop can rest there with a position error "
            "(none above the end level inside the set or attracting: the test refuses those)")


def _sweep_words(sweep) -> str:
    """The shortest of :func:`toolbox.studies.sampled_check.integral_sweep_times`, in words."""
    from fmu_qpid.params import INPUT_NAMES

    j = int(sweep.argmin())
    return (f"{sweep[j]:.3g} s ({INPUT_NAMES[j]}): the integral covers the PD part's whole "
            "command range in this time; a hold of h moves it h / that per sample")


def _noise_rows(d: Design, flight: dict | None = None) -> list[tuple[str, str]]:
    """The summary rows of a design's noise record (docs/theory/noise.md), if it has one,
    and of its flight (:func:`_noise_flight`) if given."""
    rec = (d.certificate or {}).get("noise")
    if rec is None:
        return []
    claim = (f"sound: dVbar/dt <= -{rec['rate']:.3g} 1/s while V >= {rec['V_floor'] * 2:.3g}"
             if rec["decrease"] == "sound" else
             f"not claimed: the sound bound costs {rec['cost']:.3g} 1/s of gamma")
    from fmu_qpid.dynamics import MODEL_WORDS

    tested = (d.sampled_test or {}).get("noise")
    if tested:
        fl = tested["flights"]
        level = (f"{rec['V_claim']:.3g}, tested, not derived: the sampled test's "
                 f"{d.sampled_test['runs']} runs with the noise on "
                 + " and ".join(MODEL_WORDS[m] for m in fl) + ": max V after 1/gamma "
                 + ", ".join(f"{f['V_max_settled_max']:.3g}" for f in fl.values())
                 + "; a rotor clipped at "
                 + ", ".join(f"{f['saturated_fraction']:.2%}" for f in fl.values())
                 + " of samples")
        bias = (tested.get("bias") or {}).get("flights")
        if bias:
            level += ("; with a constant bias at a corner of the box: max V after 1/gamma "
                      + ", ".join(f"{f['V_max_settled_max']:.3g}" for f in bias.values())
                      + ", a rotor clipped at "
                      + ", ".join(f"{f['saturated_fraction']:.2%}" for f in bias.values()))
    else:
        level = (f"{rec['V_claim']:.3g}, not claimed: no sampled test flew the noise "
                 "([design] sample_time asks for one)")
    return [("noise: V floor", f"{rec['V_floor']:.4g} (noise box at V = {rec['V_noise']:.3g})"),
            ("noise: decrease", claim),
            ("noise: V_claim", level)
            ] + ([] if flight is None else [("noise: one flight", _flight_text(flight, rec))])


def _flight_text(flight: dict, rec: dict) -> str:
    V = flight["V_max_settled"]
    level = ("not reached by t_end" if V is None else f"{V:.3g}, "
             + ("within V_claim" if V <= rec["V_claim"] else "ABOVE V_claim"))
    return (f"rotor saturated at {flight['saturated_fraction']:.2%} of samples; max V after "
            f"Vbar(0)/gamma {level}{'; DIVERGED' if flight['diverged'] else ''} (sigma0, noise "
            f"uniform in the box, seed 0, {flight['law']} law at dt = {flight['dt']:g} s)")


def _noise_floor(d: Design, default: float) -> tuple[Design, float]:
    """The design with its noise record and the V floor it flies with: ``default``, or for
    a spec with ``[design] noise`` the floor of the rule (docs/theory/noise.md)."""
    if d.design_spec().noise is None:
        return d, default
    from fmu_qpid.noise import noise_record

    rec = noise_record(d, lower=default)
    return replace(d, certificate={**d.certificate, "noise": rec}), rec["V_floor"]


def _synthesised_design(spec: DesignSpec, res, name: str, progress=None) -> Design:
    """The design artifact of a synthesis result, with its sample-time tables and, if the
    spec asks for it (``[design] sample_time``), the record of its sampled test
    (:func:`toolbox.studies.sampled_check.with_sampled_test`; SampledLoopError if it fails), and
    its noise record where the spec has ``[design] noise``."""
    from toolbox.design.builtin import PAPER_PID_V_FLOOR
    from toolbox.sim.hold import safe_sample_time
    from toolbox.studies.sampled_check import with_sampled_test

    d = Design(name=name, K=res.K, P=res.P, q=spec.q, gamma=res.gamma,
               input_scaling=spec.params.input_scaling(), integral=True,
               spec=spec.to_dict(), certificate=res.summary())
    d, V_floor = _noise_floor(d, PAPER_PID_V_FLOOR)
    table = safe_sample_time(d, (V_floor, 1.0))
    unsafe = [V for V, h in table["table"] if not h > 0]
    if unsafe:
        s0 = spec.sigma0
        big = "" if s0 is None else (
            "; the spec's [design] sigma0 has its largest component "
            f"{STATE_NAMES[int(np.argmax(np.abs(s0)))]} = "
            f"{s0[int(np.argmax(np.abs(s0)))]:g}, which {{V <= 1}} must contain "
            f"(initial_condition = {spec.initial_condition!r}), which can leave the gains "
            "with no stable hold period; choose a sigma0 nearer "
            "the origin, or bound that state in [constraints]")
        raise val.InputError(f"the synthesised design has no tested sample time at V = "
                             f"{', '.join(f'{V:.3g}' for V in unsafe)} (every hold period "
                             f"there is unsafe){big}")
    return with_sampled_test(Design(**{**d.__dict__, "sample_time": table}), progress)


@click.command("verify")
@click.option("--design", "design_arg", required=True,
              help="Built-in design name (paper-pid, paper-sat) or design JSON.")
@click.option("--spec", "spec_path", type=click.Path(dir_okay=False),
              help="TOML spec replacing the design's own (the claims are judged against it).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(0, 2**32 - 1),
              help="Base seed of the multistart searches.")
@click.option("--starts", default=6, show_default=True, type=click.IntRange(1, 1000),
              help="Random starts per search (four times as many on the nonlinear plants).")
def verify_cmd(design_arg, spec_path, as_json, seed, starts) -> None:
    """Check V, the law and every claim of a design with casadi (exit 1 if a claim fails)."""
    def bad(msg: str) -> None:
        if as_json:
            click.echo(val.finite_json({"ok": False, "error": msg}))
        _fail(msg)

    try:
        from toolbox.verify.check import (format_report, load_for_verify, preflight, verdict_lines,
                                    verify)
        from toolbox.studies.sampled_check import reflight
    except ImportError as exc:
        bad(f"qpid verify needs casadi: {exc} (pip install 'fmu-qpid[symbolic]')")
    from toolbox.design.spec import load_spec

    try:
        spec = load_spec(spec_path, notice=_notice) if spec_path else None
        design = load_for_verify(load_design(design_arg), spec)   # (resolved once, here)
        preflight(design)                # a certificate that does not fit its spec is bad input
    except ValueError as exc:
        bad(str(exc))
    with _progress(f"qpid verify {design.name}", console=err, quiet=as_json) as update:
        rep = verify(design, seed=seed, starts=starts, sampled_flight=reflight,
                     progress=lambda s: update(description=f"verify {design.name}: {s}"))
    if as_json:
        click.echo(rep.to_json())
    else:
        click.echo(f"qpid verify {design.name}: {len(rep.claims)} claims, "
                   f"{sum(c.claim for c in rep.checks)} deciding checks "
                   f"(seed {seed}, {starts} starts per search)")
        for line in format_report(rep):
            click.echo(line)
        verdict = ("all claims hold" if rep.ok else
                   "CLAIMS FAIL" if rep.failed() else "EXACT REFERENCE CONTRADICTED")
        notes = f" ({len(rep.notes())} note(s) about the searches)" if rep.notes() else ""
        click.echo(f"{verdict}{notes}; {rep.wall_time_s:.1f} s")
    if not rep.ok:
        _fail("; ".join(verdict_lines(rep)), 1)
