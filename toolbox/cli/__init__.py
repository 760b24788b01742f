"""The ``qpid`` command line."""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

import click
import numpy as np
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from fmu_qpid.artifacts.design import BUILTIN, Design
from fmu_qpid.artifacts.resolve import artifact_from_dict, load_design
from fmu_qpid import atomic
from fmu_qpid.artifacts import validate as val
from fmu_qpid.params import SECTION7_BOUNDS, STATE_NAMES, DesignSpec
from toolbox.progress import progress as _progress

# soft_wrap: a message is one line for a pipe or a log (rich wrapped at 80 columns, splitting
# file names), and a terminal wraps it itself
err = Console(stderr=True, soft_wrap=True)

#: Exit codes of every qpid command (README, "Errors").
EXIT_DONE, EXIT_DOES_NOT_HOLD, EXIT_BAD_INPUT = 0, 1, 2


def _notice(msg: str) -> None:
    err.print(f"[yellow]notice:[/yellow] {escape(msg)}")


def _fail(msg: str, code: int = EXIT_BAD_INPUT) -> None:
    err.print(f"[red]error:[/red] {escape(msg)}")
    sys.exit(code)


def exit_code(exc: BaseException) -> int | None:
    """The exit code of an exception a command lets through: 1 for a result that
    does not hold (infeasible, a failed check, a run that failed: InfeasibleError,
    RuntimeError), 2 for bad input (every ValueError: the strict layer's InputError, a
    refused certificate or sample time; an OSError such as a file that cannot be read;
    a TypeError or KeyError), None for a bug. A file that could not be written
    (fmu_qpid.atomic.WriteError: a full disk, a file size limit) is 1: the input was
    fine, the result could not be delivered (the earlier file is kept)."""
    from fmu_qpid.atomic import WriteError
    from toolbox.design.lmi import InfeasibleError

    if isinstance(exc, WriteError):
        return EXIT_DOES_NOT_HOLD
    if isinstance(exc, ValueError) or isinstance(exc, (OSError, TypeError, KeyError)):
        return EXIT_BAD_INPUT
    if isinstance(exc, (InfeasibleError, RuntimeError)):
        return EXIT_DOES_NOT_HOLD
    return None


class _Qpid(click.Group):
    """The command group: no traceback ever reaches the user (exit-code rule above)."""

    def invoke(self, ctx: click.Context):
        """click's invoke: an exception that is not click's own ends the command with one
        message and the exit code of :func:`exit_code` (a bug: exit 1 and a request to
        report it)."""
        try:
            return super().invoke(ctx)
        except (click.exceptions.Exit, click.ClickException, click.Abort):
            raise
        except Exception as exc:  # noqa: BLE001 - every failure becomes one message
            code = exit_code(exc)
            msg = str(exc) or type(exc).__name__
            if code is None:
                msg = (f"internal error ({type(exc).__name__}): {msg} - this is a bug in "
                       "fmu-qpid; please report it with the command that made it")
                code = EXIT_DOES_NOT_HOLD
            _fail(msg, code)
        finally:
            atomic.release_all()        # (the outputs the command claimed)


# -- option checks (the strict layer of fmu_qpid.artifacts.validate) -------------------------
def _opt(param: click.Parameter) -> str:
    return "--" + param.name.replace("_", "-") if param.name else "option"


def _positive(ctx, param, value):
    return None if value is None else val.positive(value, _opt(param), "qpid")


def _gamma(ctx, param, value):
    if value is None or value == "max":
        return value
    try:
        g = float(value)
    except ValueError:
        g = value
    return val.real(g, "--gamma", "qpid", lo=0.0, lo_open=True, expected='a number > 0 or "max"')


def _tol(ctx, param, value):
    return val.real(value, "--tol", "qpid", lo=1e-9, hi=0.1,
                    expected="a relative tolerance in [1e-9, 0.1]")


def _route(ctx, param, value):
    from fmu_qpid.params import ROUTES
    return None if value is None else val.text(value, "--route", "qpid", choices=ROUTES)


_ROUTE_HELP = ('How Eq. (29) reaches the solver: "direct" (conic data built with numpy, fast) '
               'or "cvxpy" (the LMIs written in cvxpy, for reading and cross-checking); '
               "default: the spec's [design] route.")


def _out_file(suffix: str):
    """The check of an output file option: the path (fmu_qpid.artifacts.validate.output_path), and
    for a result CSV its metadata file beside it too, are claimed for this command
    (fmu_qpid.atomic.claim: another qpid writing one of them is refused by name now, and
    so is this one while another holds them; the lock is released at exit)."""
    def check(ctx, param, value):
        if value is None:
            return None
        from toolbox.sim.result import meta_path

        path = val.output_path(value, _opt(param), suffix=suffix)
        if suffix == ".csv":
            atomic.check_target(meta_path(path), f"{_opt(param)} {str(path)!r}: its metadata")
        atomic.claim(path, _opt(param))
        if suffix == ".csv":
            atomic.claim(meta_path(path), f"{_opt(param)} {str(path)!r}: its metadata")
        return path
    return check


def _out_dir(ctx, param, value):
    return None if value is None else val.output_path(value, _opt(param), directory=True)


def _load_K(name_or_json: str) -> tuple[np.ndarray, Design | None]:
    """K from a built-in design, a design JSON, or a JSON holding {"K": ...} or a 4x12 list."""
    if name_or_json in BUILTIN:
        d = load_design(name_or_json)
        return d.K, d
    path = Path(name_or_json)
    if path.suffix != ".json" or not path.exists():
        raise val.InputError(f"--K {name_or_json!r}: expected a built-in design "
                             f"({', '.join(BUILTIN)}) or an existing .json file")
    try:
        data = json.loads(val.read_text(path, "--K file"))
    except json.JSONDecodeError as exc:
        raise val.InputError(f"--K file {name_or_json!r} is not valid JSON: {exc}") from None
    if isinstance(data, dict) and "schema" in data:
        d = artifact_from_dict(data, name_or_json, "design")
        return d.K, d
    if isinstance(data, dict):
        if set(data) != {"K"}:
            raise val.InputError(
                f"--K file {name_or_json!r}: an object with the keys {sorted(data)} and no "
                "\"schema\": expected a design (\"schema\": \"qpid.design/1\"), {\"K\": [4 x 12]} "
                "or a 4 x 12 list")
        data = data["K"]
    return val.matrix(data, "K", f"--K file {name_or_json!r}", (4, 12)), None


@click.group(cls=_Qpid, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="fmu-qpid")
def main() -> None:
    """fmu-qpid: finite-time implicit PID control of quadrotors (Wang, Polyakov, Zheng 2022).

    Exit codes: 0 done, 1 a result that does not hold (not certified,
    infeasible, a failed check or run), 2 bad input.
    """
    from toolbox.threads import one_thread_by_default
    one_thread_by_default()     # (small dense algebra: BLAS threads only cost; OPENBLAS_NUM_THREADS wins)


@main.command()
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
        V_range = sat if sat is not None else (PAPER_PID_V_FLOOR, 1.0)
        design = Design(**{**design.__dict__, "sample_time": safe_sample_time(design, V_range)})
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
        click.echo(f"wrote {out_path} (safe sample time {summary['safe_dt']:.3g} s)")


@main.command()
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
    with _progress("safe sample times of the design", console=err, quiet=as_json):
        d = _synthesised_design(spec, res, Path(out_path).stem if out_path else "design")
    summary = {**res.summary(), "wall_time_s": wall, "safe_dt": d.safe_dt,
               "sample_time": dict(d.sample_time)}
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
    rows = [("gamma (used)", f"{res.gamma:.5g}"), ("gamma_max", f"{res.gamma_max:.5g}"),
            ("settling bound 1/gamma", f"{1 / res.gamma:.3g} s"), ("Delta", str(spec.Delta)),
            ("q", str(spec.q)), ("back-off beta", str(res.backoff)),
            ("binding blocks", ", ".join(res.binding())),
            ("max |K|", f"{summary['max_abs_K']:.4g}"),
            ("fastest mode at V = 1", f"{summary['fastest_mode_V1']:.4g} 1/s"),
            ("safe sample time", f"{d.safe_dt:.3g} s over V in {d.sample_time['V_range']}"),
            ("min margin", f"{res.min_margin:.3g}"),
            ("solver", f"{res.solver} ({res.route} route)"),
            ("time", f"{wall:.2f} s")]
    if cross is not None:
        cc = cross
        diff = cc["relative_difference"]
        rows.append(("cross-check", f"Clarabel {cc['clarabel']['gamma_max']} / SCS "
                     f"{cc['scs']['gamma_max']} (diff {diff if diff is None else f'{diff:.2%}'})"))
    for k, v in rows:
        t.add_row(k, v)
    Console().print(t)
    if out_path:
        click.echo(f"wrote {out_path}")


def _synthesised_design(spec: DesignSpec, res, name: str) -> Design:
    """The design artifact of a synthesis result, with its safe sample time."""
    from toolbox.design.builtin import PAPER_PID_V_FLOOR
    from toolbox.sim.hold import safe_sample_time

    d = Design(name=name, K=res.K, P=res.P, q=spec.q, gamma=res.gamma,
               input_scaling=spec.params.input_scaling(), integral=True,
               spec=spec.to_dict(), certificate=res.summary())
    table = safe_sample_time(d, (PAPER_PID_V_FLOOR, 1.0))
    unsafe = [V for V, h in table["table"] if not h > 0]
    if unsafe:
        s0 = spec.sigma0
        big = "" if s0 is None else (
            "; the spec's [design] sigma0 has its largest component "
            f"{STATE_NAMES[int(np.argmax(np.abs(s0)))]} = "
            f"{s0[int(np.argmax(np.abs(s0)))]:g}, which {{V <= 1}} must contain "
            f"(initial_condition = {spec.initial_condition!r}), which can leave the gains "
            "with no safe hold period; choose a sigma0 nearer "
            "the origin, or bound that state in [constraints]")
        raise val.InputError(f"the synthesised design has no safe sample time at V = "
                             f"{', '.join(f'{V:.3g}' for V in unsafe)} (every hold period "
                             f"there is unsafe){big}")
    return Design(**{**d.__dict__, "sample_time": table})


@main.command("verify")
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
    except ImportError as exc:
        bad(f"qpid verify needs casadi: {exc} (pip install 'fmu-qpid[symbolic]')")
    from toolbox.design.spec import load_spec

    try:
        spec = load_spec(spec_path, notice=_notice) if spec_path else None
        design = load_for_verify(design_arg, spec)
        preflight(design)                # a certificate that does not fit its spec is bad input
    except ValueError as exc:
        bad(str(exc))
    with _progress(f"qpid verify {design.name}", console=err, quiet=as_json) as update:
        rep = verify(design, seed=seed, starts=starts,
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


@main.command(short_help="Reproduce Section 7 (Figs. 2-17, metrics.json), or the "
                          "sampled-data study.")
@click.option("--out", "out_dir", default="results", show_default=True,
              type=click.Path(file_okay=False), callback=_out_dir)
@click.option("--design", "design_arg", default=None,
              help="A design JSON replacing both built-in designs.")
@click.option("--jobs", default=2, show_default=True, type=click.IntRange(1, 64),
              help="Parallel processes.")
@click.option("--no-q-sweep", is_flag=True, help="Skip the sensitivity runs over q.")
@click.option("--scenario", "scenarios", multiple=True,
              help="Run only this scenario (repeatable; default: all of Section 7).")
@click.option("--digital", is_flag=True,
              help="Instead: the law under a zero-order hold, explicit against semi-implicit, "
                   "at 0.5-20 ms (into --out/digital).")
def reproduce(out_dir, design_arg, jobs, no_q_sweep, scenarios, digital) -> None:
    """Reproduce Section 7: figNN.png for Figs. 2-17 and metrics.json (or, with --digital,
    the sampled-data study of the explicit and semi-implicit laws)."""
    if digital:
        if design_arg or scenarios:
            raise val.InputError("--digital runs the built-in designs' study; it takes no "
                                 "--design or --scenario")
        _digital(Path(out_dir) / "digital", jobs)
        return
    _reproduce(out_dir, design_arg, jobs, not no_q_sweep, scenarios or None)


def _digital(out: Path, jobs: int) -> dict:
    from toolbox.studies.digital import digital, runs

    with _progress("explicit vs semi-implicit under a hold", len(runs()), console=err) as update:
        doc = digital(out, workers=jobs, progress=lambda s: update(1, description=s))
    ok = [r for r in doc["rows"] if r["design"] == "paper-pid" and r["law"] == "semi_implicit"
          and r["setting"] == "d" and r["h"] in (1e-3, 10e-3)]
    for r in ok:
        click.echo(f"paper-pid semi-implicit, h = {r['h'] * 1e3:g} ms, d: settles at "
                   f"{r['settling_time']} s, chattering {r['chattering_max']:.3g}, within "
                   f"bounds: {r['within_bounds']}")
    click.echo(f"wrote {out}/digital.json, digital.md and {len(doc['figures'])} figures in "
               f"{doc['wall_time_s']:.1f} s")
    return doc


def _reproduce(out_dir, design_arg, jobs, q_sweep, names=None) -> None:
    from fmu_qpid.artifacts.certificate import require_certificate
    from toolbox.studies.reproduce import Q_SWEEP, Q_SWEEP_SCENARIOS, reproduce as run
    from toolbox.sim.scenarios import SCENARIOS

    unknown = [n for n in names or () if n not in SCENARIOS]
    if unknown:
        raise val.InputError(f"--scenario {', '.join(unknown)}: expected one of "
                             f"{', '.join(SCENARIOS)}")
    design = None
    if design_arg:
        design = load_design(design_arg)
        require_certificate(design)     # (before the worker processes start)
    chosen = list(names or SCENARIOS)
    swept = [n for n in Q_SWEEP_SCENARIOS if n in chosen] if q_sweep else []
    total = len(chosen) + len(Q_SWEEP) * len(swept)
    with _progress("simulating Section 7", total, console=err) as update:
        doc = run(out_dir, design=design, workers=jobs, q_sweep=q_sweep, names=names,
                  progress=lambda name: update(1, description=f"Section 7: {name} done"))
    t = Table(title="Section 7 claims")
    t.add_column("claim"); t.add_column("paper"); t.add_column("measured"); t.add_column("holds")
    for name, c in doc["claims"].items():
        meas = c["measured"]
        if isinstance(meas, float):
            meas = f"{meas:.4g}"
        elif isinstance(meas, dict):
            meas = ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
                             for k, v in meas.items())
        t.add_row(name, c["paper"], str(meas), "yes" if c["holds"] else "[red]no[/red]")
    Console().print(t)
    nos = [(name, c["why"]) for name, c in doc["claims"].items() if not c["holds"]]
    if nos:
        click.echo("why the claims marked no do not hold (REPRODUCTION.md has the evidence):")
        for name, why in nos:
            click.echo(f"  {name}: {why}")
    click.echo(f"wrote {len(doc.get('figures', []))} figures and metrics.json to {out_dir} "
               f"in {doc['wall_time_s']:.1f} s")


@main.command()
@click.option("--out", "out_dir", default="results", show_default=True,
              type=click.Path(file_okay=False), callback=_out_dir)
@click.option("--jobs", default=2, show_default=True, type=click.IntRange(1, 64))
def demo(out_dir, jobs) -> None:
    """The main job: certify the paper's gains, synthesise the design of
    examples/specs/paper.toml, verify both with casadi (into --out/verify), reproduce
    Section 7 into --out, co-simulate the controller FMU with the plant FMU (into
    --out/cosim), run a small campaign on the synthesised design (into --out/campaign),
    and gather all of it in --out/report.html."""
    import time

    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with _progress("qpid demo", 7, console=err) as stage:
        _demo(out, jobs, t0, stage)


def _demo(out: Path, jobs: int, t0: float, stage) -> None:
    """The stages of ``qpid demo``; ``stage`` is its progress line (7 stages)."""
    import time

    from toolbox.design.builtin import SYNTHESIS_SPEC
    from toolbox.design.lmi import certify as run_certify
    from toolbox.design.lmi.synthesis import synthesize

    stage(description="qpid demo: certifying paper-pid")
    d = load_design("paper-pid")
    cert = run_certify(d.K, d.gamma, d.design_spec())
    click.echo(f"paper-pid: certified for gamma = {cert.gamma} (min margin {cert.min_margin:.3g}); "
               f"safe sample time {d.safe_dt:.3g} s over V in {d.sample_time['V_range']}")
    certificate = {"design": "paper-pid", **cert.summary(), "safe_dt": d.safe_dt,
                   "sample_time": dict(d.sample_time)}
    atomic.write_text(out / "certificate.json",
                      val.finite_json(certificate, indent=1, default=float) + "\n", "certificate")
    stage(1, description="qpid demo: synthesising examples/specs/paper.toml")
    res = synthesize(SYNTHESIS_SPEC)
    synthesised = _synthesised_design(SYNTHESIS_SPEC, res, "paper_toml_design")
    click.echo(f"examples/specs/paper.toml: synthesised gamma = {synthesised.gamma:.5g}, "
               f"safe sample time {synthesised.safe_dt:.3g} s")
    st = synthesised.sample_time
    synthesis = {"design": synthesised.name, "spec_file": "examples/specs/paper.toml",
                 "file": "campaign/paper_toml_design.json", "gamma": synthesised.gamma,
                 "gamma_max": res.gamma_max, "backoff": res.backoff, "binding": res.binding(),
                 "min_margin": res.min_margin, "safe_dt": synthesised.safe_dt,
                 "V_range": st["V_range"],
                 "semi_implicit_c": (st.get("semi_implicit") or {}).get("c"),
                 "spec": synthesised.spec}
    atomic.write_text(out / "synthesis.json",
                      val.finite_json(synthesis, indent=1, default=float) + "\n",
                      "synthesis record")
    stage(1, description="qpid demo: qpid verify on both designs")
    verify = _demo_verify(out / "verify", synthesised)
    stage(1, description="qpid demo: reproducing Section 7")
    _reproduce(str(out), None, jobs, True)
    stage(1, description="qpid demo: building the FMUs and co-simulating them")
    cosim = _demo_cosim(out / "cosim")
    stage(1, description="qpid demo: a campaign of the synthesised design")
    campaign_dir = _demo_campaign(out / "campaign", jobs, synthesised)
    stage(1, description="qpid demo: writing report.html")
    from toolbox.studies.report import demo_report

    path = demo_report(out, certificate=certificate, cosim=cosim, campaign_dir=campaign_dir,
                       verify=verify, synthesis=synthesis, wall_time_s=time.perf_counter() - t0)
    stage(1)
    click.echo(f"wrote {path} (self-contained, figures inline) after "
               f"{time.perf_counter() - t0:.0f} s")


def _demo_verify(out: Path, synthesised: Design) -> list[dict] | None:
    """qpid verify for paper-pid and for the design of examples/specs/paper.toml; the
    reports (JSON) as a list, None without casadi."""
    try:
        from toolbox.verify.check import verify
    except ImportError as exc:  # pragma: no cover - casadi is missing
        _notice(f"qpid verify skipped: {exc} (pip install 'fmu-qpid[symbolic]')")
        return None
    out.mkdir(parents=True, exist_ok=True)
    docs = []
    for label, design in (("paper-pid", "paper-pid"), ("paper.toml", synthesised)):
        with _progress(f"verify {label}", console=err) as update:
            rep = verify(design, progress=lambda s: update(description=f"verify {label}: {s}"))
        doc = rep.to_dict()
        docs.append(doc)
        atomic.write_text(out / f"{doc['design']}.json", val.finite_json(doc, indent=1) + "\n",
                          "verify report")
        fails = ", ".join([f"{c.name} [{c.block}]" for c in rep.failed()]
                          + [f"{c.name} [{c.block}] (exact reference contradicted)"
                             for c in rep.contradicted()]) or "none"
        click.echo(f"verify {label}: claims {'hold' if rep.ok else 'FAIL'} (failed: {fails}); "
                   f"worst dV/dt + gamma: vertex models {doc['worst_Vdot_plus_gamma_linear']:.3g}, "
                   f"Eq. (17) {_fmt(doc['worst_Vdot_plus_gamma_nonlinear'])}, rigid body "
                   f"{_fmt(doc['worst_Vdot_plus_gamma_rigid_body'])}; {rep.wall_time_s:.1f} s")
    click.echo(f"wrote the verify reports to {out}")
    return docs


def _fmt(v) -> str:
    return "skipped" if v is None else f"{v:.3g}"


def _demo_campaign(out: Path, workers: int, design: Design) -> Path | None:
    """A small covered campaign: 64 runs of the design examples/specs/paper.toml makes."""
    import shutil

    from toolbox.studies import campaign as camp
    from toolbox.studies.report import write_campaign_report

    shutil.rmtree(out, ignore_errors=True)   # the demo reports this run's numbers, not a resumed one
    out.mkdir(parents=True, exist_ok=True)
    design_path = out / "paper_toml_design.json"
    design.to_json(design_path)
    cfg = camp.CampaignConfig.make(str(design_path), 64, seed=0, chunk=16)
    with _progress("campaign runs", cfg.n, console=err) as update:
        rep = camp.run_campaign(cfg, out / "runs", workers=workers,
                                progress=_campaign_progress(update))
    R = camp.load_results(out / "runs", cfg)
    write_campaign_report(cfg, R, rep, out / "runs")
    settle = rep["claims"].get("settling", {}).get("ratio_to_bound", {}).get("max")
    ratio = "-" if settle is None else f"{settle:.3g}"
    click.echo(f"campaign: {rep['n']} runs of {design_path.name} at dt = {cfg.dt:g} s "
               f"(safe {cfg.controller_obj().safe_dt:.3g} s), {rep['violations_covered']} covered runs "
               f"with a violation, settling time / bound at most {ratio}; "
               f"{rep['wall_time_s']:.1f} s")
    return out / "runs"


def _demo_cosim(out: Path) -> dict | None:
    """Build both FMUs, co-simulate them, and compare with the in-process sampled loop."""
    try:
        from toolbox.fmi.controller_fmu import build_controller_fmu
        from toolbox.fmi.cosim import cosimulate, section7_map
        from toolbox.fmi.plant_fmu import build_plant_fmu
    except ImportError as exc:  # pragma: no cover - the fmi extra is missing
        _notice(f"co-simulation skipped: {exc} (pip install 'fmu-qpid[fmi]')")
        return None
    from fmu_qpid.controller import ImplicitPID
    from fmu_qpid.params import SECTION7_DISTURBANCE, SECTION7_SIGMA0
    from toolbox.studies.plots import plot_comparison
    from toolbox.sim.simulate import simulate_sampled

    out.mkdir(parents=True, exist_ok=True)
    with _progress("controller FMU (paper-sat)", console=err) as update:
        ctrl = build_controller_fmu("paper-sat", out / "QPID.fmu")
        update(description="plant FMU (Eq. 17)")
        plant = build_plant_fmu(out / "Quadrotor.fmu", model="paper",
                                progress=lambda s: update(description=f"plant FMU: {s}"))
        update(description="co-simulation, 5 s at 1 ms")
        res = cosimulate(ctrl, plant, t_end=5.0, dt=1e-3, cosim_map=section7_map(1e-3))
        res.to_csv(out / "cosim.csv")
        update(description="the in-process loop, 5 s at 1 ms")
        ref = simulate_sampled(ImplicitPID("paper-sat"), SECTION7_SIGMA0, 5.0, 1e-3,
                               d=SECTION7_DISTURBANCE, substeps=4)
    diff = float(np.abs(res.states() - ref.states()).max())
    plot_comparison({"FMUs (fmpy)": res, "in-process": ref}, ("x", "y", "z", "psi", "V"),
                    out / "cosim.png", title="co-simulation against the in-process loop",
                    difference=True)
    click.echo(f"co-simulation QPID.fmu + Quadrotor.fmu (paper-sat, 1 ms, 5 s, fmpy): "
               f"V {res['V'][0]:.3f} -> {res['V'][-1]:.3f}, max |state - in-process| = "
               f"{diff:.1e}; wrote {out}/cosim.csv in {res.meta['wall_time_s']:.2f} s")
    return {"controller": "QPID.fmu (paper-sat)", "plant": "Quadrotor.fmu (Eq. 17)",
            "dt": 1e-3, "t_end": 5.0, "V_start": float(res["V"][0]), "V_end": float(res["V"][-1]),
            "max_state_difference": diff, "wall_time_s": float(res.meta["wall_time_s"]),
            "csv": "cosim/cosim.csv", "figure": str(out / "cosim.png")}


@main.command()
@click.option("--design", "design_arg", help="Built-in design name or design JSON.")
@click.option("--n", "n_runs", type=click.IntRange(1, None), help="Number of runs.")
@click.option("--controller", default="design", show_default=True,
              type=click.Choice(["design", "pid", "pid-sat", "pd"]),
              help="design: the design's own law; pid: unsaturated Eq. (30) with the V floor; "
                   "pid-sat: the saturated law Eq. (53); pd: no integral.")
@click.option("--discretization", default="explicit", show_default=True,
              type=click.Choice(["explicit", "semi_implicit"]),
              help="How the law is sampled: as Eq. (30)/(53) states it, or semi-implicitly "
                   "with sample_time = dt (README 'Digital implementation'; its runs are "
                   "findings, not covered by the certificate).")
@click.option("--plant", default="paper", show_default=True, type=click.Choice(["paper", "rigid_body"]))
@click.option("--mismatch", default=0.0, show_default=True, type=float,
              help="Plant mass and inertia factors 1 + e, e uniform in [-F, F] per run.")
@click.option("--noise", default=0.0, show_default=True, type=float,
              help="Standard deviation of white measurement noise on every state (SI units).")
@click.option("--dt", type=float, help="Sample time, s (default: the largest of 1, 0.5, 0.4, "
                                        "0.25, 0.2, 0.1 ms ... at most half the safe one of "
                                        "the law flown).")
@click.option("--t-end", type=float, help="Horizon, s (default 1.25/gamma).")
@click.option("--scheduler", help="Address of a running dask scheduler (default: a LocalCluster).")
@click.option("--workers", type=click.IntRange(1, 64),
              help="LocalCluster worker processes (default: the cores).")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(0, 2**32 - 1))
@click.option("--chunk-size", type=click.IntRange(1, None),
              help="Runs per chunk (default ceil(n/8) within [16, 500]).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), callback=_out_dir,
              help="Campaign directory.")
@click.option("--replay", "replay_dir", type=click.Path(file_okay=False),
              help="Re-run one run of the campaign in this directory (with --run).")
@click.option("--run", "run_index", type=click.IntRange(0, None), help="The run to replay.")
@click.option("--strict", is_flag=True,
              help="Refuse (exit 2) a chunk on disk that does not match its checksum in "
                   "campaign.json instead of recomputing it.")
def campaign(design_arg, n_runs, controller, discretization, plant, mismatch, noise, dt, t_end,
             scheduler, workers, seed, chunk_size, out_dir, replay_dir, run_index,
             strict) -> None:
    """Monte Carlo campaign of a design's claims on dask (resumable), or --replay one run.

    Exit status: 0 done with no violation among covered runs, 1 a covered run
    violates a claim, 2 bad input, 130 interrupted (rerun the same command to resume).
    """
    from toolbox.studies import campaign as camp

    if replay_dir is not None:
        if run_index is None:
            _fail("--replay needs --run K")
        try:
            r = camp.replay(replay_dir, run_index)
        except ValueError as exc:
            _fail(str(exc))
        click.echo(f"run {r['run']} (chunk {r['chunk']}): sigma0 = "
                   f"{np.round(r['sigma0'], 4).tolist()}, d = {np.round(r['d'], 4).tolist()}")
        click.echo("stored:   " + ", ".join(f"{k} {v}" for k, v in r["stored"].items()))
        click.echo("replayed: " + ", ".join(f"{k} {v}" for k, v in r["replayed"].items())
                   + f"  (max difference {r['max_difference']:.2g})")
        click.echo(f"wrote {r['csv']} and {len(r['figures'])} figures")
        return
    if design_arg is None or n_runs is None or out_dir is None:
        _fail("qpid campaign needs --design, --n and --out (or --replay DIR --run K)")
    try:
        cfg = camp.CampaignConfig.make(design_arg, n_runs, seed=seed, controller=controller,
                                       discretization=discretization, plant=plant,
                                       mismatch=mismatch, noise=noise, dt=dt, t_end=t_end,
                                       chunk=chunk_size)
    except ValueError as exc:
        _fail(str(exc))
    safe = cfg.controller_obj().safe_dt
    _notice(f"{cfg.n} runs in {cfg.n_chunks} chunks of {cfg.chunk}, dt = {cfg.dt:g} s (safe "
            f"{'unknown' if safe is None else f'{safe:.3g} s'}), horizon {cfg.t_end:g} s, "
            + ("covered by the certificate" if cfg.covered()
               else "NOT covered: " + "; ".join(cfg.uncovered_because())))
    try:
        with _progress("campaign runs", cfg.n, console=err) as update:
            rep = camp.run_campaign(cfg, out_dir, scheduler=scheduler, workers=workers,
                                    progress=_campaign_progress(update), strict=strict,
                                    notice=_notice)
    except camp.CampaignInterrupted as exc:
        err.print(f"[yellow]{escape(str(exc))}[/yellow]")
        sys.exit(130)
    except ValueError as exc:
        _fail(str(exc))
    from toolbox.studies.report import write_campaign_report

    R = camp.load_results(out_dir, cfg)
    write_campaign_report(cfg, R, rep, out_dir)
    _print_campaign(rep)
    damaged = (f"; {len(rep['chunks_recomputed'])} damaged or unverified, recomputed"
               if rep["chunks_recomputed"] else "")
    click.echo(f"wrote {out_dir}/report.json and figures/ ({rep['chunks_resumed']} of "
               f"{rep['n_chunks']} chunks were on disk already{damaged}) in "
               f"{rep['wall_time_s']:.1f} s")
    if rep["violations_covered"]:
        sys.exit(1)


def _campaign_progress(update):
    """run_campaign's progress callback drawing on a :func:`toolbox.progress.progress` line."""
    def progress(p) -> None:
        update(completed=p.runs_done, description=f"campaign runs ({p.chunks_done}/"
                                                  f"{p.chunks_total} chunks, violations "
                                                  f"{p.violations})")
    return progress


def _print_campaign(rep) -> None:
    t = Table(title=f"claims of {rep['design']} on {rep['n']} runs "
                    f"({'covered' if rep['covered'] else 'not covered: findings'})")
    for col in ("claim", "block", "violations covered", "uncovered", "largest margin", "notes"):
        t.add_column(col)
    for name, c in rep["claims"].items():
        note = ""
        if c["kind"] == "settling":
            r = c["ratio_to_bound"]
            note = (f"T/bound max {r['max']:.3g}, median {r['median']:.3g}" if r["max"] is not None
                    else "none settled") + (f"; {c['undecided']} undecided" if c.get("undecided") else "")
        mm = c["max_margin"]
        t.add_row(name, c["block"], str(c["violations_covered"]), str(c["violations_uncovered"]),
                  "-" if mm is None else f"{mm:.3g}", note)
    Console().print(t)
    click.echo(f"left the certified set: {rep['left_certified_set']['runs']} runs; rotor speeds "
               f"clipped: {rep['rotor_saturated']['runs']} runs; diverged: {rep['diverged']}")


@main.command("compare")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False),
              callback=_out_dir, help="Folder for comparison.csv/.md, traces/ and figures/.")
@click.option("--controllers", "controllers_arg", default=None,
              help="Comma-separated controllers: implicit (the --design), built-in designs, "
                   "baselines (lqr, hinf, cascade-pid, hlqr) or JSON files "
                   "(default: implicit,lqr,hinf,cascade-pid,hlqr).")
@click.option("--scenarios", "scenarios_arg", default=None,
              help="Comma-separated scenarios (default: all; see toolbox/studies/compare.py).")
@click.option("--design", "design_arg", default="paper-pid", show_default=True,
              help="The implicit design (built-in name or design JSON).")
@click.option("--baselines", "baselines_arg", default="tuned", show_default=True,
              type=click.Choice(["tuned", "shipped"]),
              help="tuned: lqr, hinf, cascade-pid, hlqr tuned by the rule for the design's "
                   "own spec (cached in the user's cache folder; minutes the first time); "
                   "shipped: the artifacts tuned for paper-pid.")
@click.option("--fail-on-diverged", is_flag=True,
              help="Exit 1 when a row diverged or could not be built (default: such a row "
                   "is a result, exit 0).")
def compare_cmd(out_dir, controllers_arg, scenarios_arg, design_arg, baselines_arg,
                fail_on_diverged) -> None:
    """Every controller on every scenario of the nonlinear plant: comparison.csv/.md, figures.

    Exit status: 0 the study ran (a row that diverged or could not be built is a result,
    its reason in comparison.md); 1 the implicit design broke one of its own claims, a
    simulation failed numerically (the integrator), or with --fail-on-diverged a row
    diverged or was not built; 2 bad input.
    """
    from toolbox.studies.compare import DEFAULT_CONTROLLERS, DEFAULT_SCENARIOS, compare

    def split(arg, default, what):
        if arg is None:
            return list(default)
        items = [x.strip() for x in arg.split(",")]
        if not all(items):
            raise val.InputError(f"--{what} {arg!r}: expected comma-separated names")
        return items

    controllers = split(controllers_arg, DEFAULT_CONTROLLERS, "controllers")
    scenarios = split(scenarios_arg, DEFAULT_SCENARIOS, "scenarios")
    design = load_design(design_arg)    # (once: compare takes the Design)
    command = " ".join(["qpid compare", f"--out {out_dir}"]
                       + ([f"--controllers {controllers_arg}"] if controllers_arg else [])
                       + ([f"--scenarios {scenarios_arg}"] if scenarios_arg else [])
                       + ([f"--design {design_arg}"] if design_arg != "paper-pid" else [])
                       + ([f"--baselines {baselines_arg}"] if baselines_arg != "tuned" else []))
    with _progress("compare", len(controllers) * len(scenarios), console=err) as update:
        def progress(done, total, label):
            update(completed=done, description=f"compare {label}")

        def log(line):
            update(description=f"tuning the baselines for the design: {line[:50]}")
        res = compare(out_dir, controllers=controllers, scenarios=scenarios, design=design,
                      progress=progress, command=command, baselines=baselines_arg, log=log)
    Console(width=min(Console().width, 100)).print(compare_summary(res.rows, scenarios))
    click.echo(f"baselines: {res.baselines_origin}")
    click.echo(f"wrote {res.files['csv']}, {res.files['md']} (every metric and every reason "
               f"in full), {out_dir}/traces/ and {out_dir}/figures/")
    why = [f"the implicit design broke its own claim: {x}" for x in res.broken_claims]
    why += [f"{r['controller']}/{r['scenario']}: {r['status']}" for r in res.integrator_failures]
    if fail_on_diverged:
        why += [f"{r['controller']}/{r['scenario']}: {r['status']}" for r in res.failures
                if not r["status"].startswith("integrator failed")]
    if why:
        _fail(f"{len(why)} finding(s): " + "; ".join(why), EXIT_DOES_NOT_HOLD)


#: The console summary's cell per row status (comparison.md has the reasons).
_STATUS_MARK = {"diverged": "div", "integrator failed": "int!", "not built": "n/b"}


def compare_summary(rows, scenarios) -> Table:
    """The console summary of a comparison: settling time (s) per scenario (rows) and
    controller (columns), "-" for a run still outside the band at its end, "div" diverged,
    "int!" the integrator failed, "n/b" not built; sized for a 100-column terminal."""
    ctrls = list(dict.fromkeys(r["controller"] for r in rows))
    t = Table(title="settling time (s): - not settled, div diverged, int! integrator "
                    "failed, n/b not built", title_justify="left", pad_edge=False)
    t.add_column("scenario", no_wrap=True, overflow="ellipsis", max_width=12)
    for c in ctrls:
        t.add_column(c, no_wrap=True, overflow="ellipsis", max_width=11, justify="right")
    cell = {(r["scenario"], r["controller"]): r for r in rows}
    for s in scenarios:
        out = []
        for c in ctrls:
            r = cell.get((s, c))
            if r is None:
                out.append("")
            elif r["status"] != "ok":
                out.append(_STATUS_MARK.get(r["status"].split(":")[0], "?"))
            else:
                v = r.get("settling_time_s")
                out.append("-" if v is None else f"{v:.3g}")
        t.add_row(s, *out)
    return t


@main.command("build-fmu")
@click.option("--design", "design_arg", required=True,
              help="Built-in design (paper-pid, paper-sat), baseline (lqr, hinf, cascade-pid, "
                   "hlqr) or a design/baseline JSON.")
@click.option("--backend", default="python", show_default=True, type=click.Choice(["python", "c"]),
              help="python: PythonFMU around the numpy runtime (the host needs libpython and "
                   "numpy); c: the step generated as C by casadi, compiled with gcc (no Python).")
@click.option("--fmi", "fmi_version", default="2", show_default=True, type=click.Choice(["2", "3"]),
              help="FMI version of the co-simulation FMU (3 needs --backend c).")
@click.option("--out", "out_path", default="QPID.fmu", show_default=True,
              type=click.Path(dir_okay=False), callback=_out_file(".fmu"))
@click.option("--allow-uncertified", is_flag=True,
              help="Build a design whose certificate does not hold (the FMU's certified "
                   "output then says false).")
def build_fmu(design_arg, backend, fmi_version, out_path, allow_uncertified) -> None:
    """Build the controller as a co-simulation FMU (FMI 2.0 PythonFMU, or compiled C)."""
    from fmu_qpid.artifacts.baseline import Baseline, implicit_design
    from fmu_qpid.artifacts.resolve import resolve
    from toolbox.fmi.controller_fmu import build_controller_fmu

    from fmu_qpid.artifacts.certificate import check_certificate, require_certificate
    from toolbox.sim.hold import flyable

    d = resolve(design_arg)
    if isinstance(d, Baseline) and d.kind != "implicit":
        path = build_controller_fmu(d, out_path, backend=backend, fmi_version=fmi_version)
        click.echo(f"wrote {path} (baseline {d.name!r}, {d.kind}, safe sample time "
                   f"{d.safe_dt:.4g} s; no certificate outputs); passes fmpy's validation")
        return
    if isinstance(d, Baseline):
        d = implicit_design(d)
    with _progress(f"controller FMU of {d.name} ({backend} backend)", console=err):
        # checked once here: its certificate and (an uncertified K's recomputed) tables
        checked = check_certificate(d)
        if not allow_uncertified:
            require_certificate(checked)
        checked = flyable(checked)
        path = build_controller_fmu(checked, out_path, backend=backend,
                                    fmi_version=fmi_version, allow_uncertified=allow_uncertified)
    label = "; UNCERTIFIED (--allow-uncertified)" if not checked.certified else ""
    kind = "PythonFMU" if backend == "python" else "compiled C"
    safe = checked.design.safe_dt       # (the table the FMU carries)
    click.echo(f"wrote {path} (FMI {fmi_version}.0, {kind}, design {d.name!r}, safe sample time "
               f"{safe:.4g} s{label}); passes fmpy's validation")


@main.command("build-kernel")
@click.option("--design", "design_arg", required=True,
              help="Built-in design name (paper-pid, paper-sat) or design JSON.")
@click.option("--out", "out_path", default=None, type=click.Path(dir_okay=False),
              callback=_out_file(".so"),
              help="Shared library to write [default: the user's cache folder, keyed by the "
                   "design's content].")
@click.option("--ki-denominator", default="saturated", show_default=True,
              type=click.Choice(["saturated", "implicit"]),
              help="As ImplicitPID's ki_denominator (baked into the kernel).")
def build_kernel_cmd(design_arg, out_path, ki_denominator) -> None:
    """Compile the generated controller step into a shared library for
    ImplicitPID(design, kernel=PATH)."""
    from toolbox.compiled.codegen import build_kernel, kernel_path

    d = load_design(design_arg)
    path = (build_kernel(d, out_path, ki_denominator=ki_denominator) if out_path else
            kernel_path(d, ki_denominator=ki_denominator))
    click.echo(f"{path}")
    _notice(f"kernel of design {d.name!r} (ki_denominator = {ki_denominator}); use it with "
            f"ImplicitPID(design, kernel={str(path)!r})")


@main.command("build-plant")
@click.option("--out", "out_path", default="Quadrotor.fmu", show_default=True,
              type=click.Path(dir_okay=False), callback=_out_file(".fmu"))
@click.option("--model", default="paper", show_default=True,
              type=click.Choice(["paper", "rigid_body", "rotor_input"]),
              help="paper: Eq. (17) as the paper simulates it; rigid_body: the full "
                   "Euler-Lagrange model; rotor_input: Eq. (17) behind the rotor mixer with "
                   "other names and units (rev/min in, degrees out).")
def build_plant(out_path, model) -> None:
    """Build the quadrotor plant FMU from modelica/ (pymoca -> CasADi C -> gcc)."""
    from toolbox.fmi.plant_fmu import build_plant_fmu

    with _progress(f"plant FMU ({model} model)", console=err) as update:
        path = build_plant_fmu(out_path, model=model,
                               progress=lambda s: update(description=f"plant FMU: {s}"))
    click.echo(f"wrote {path} ({model} model); passes fmpy's validation")


@main.command()
@click.option("--controller", "controller_arg", required=True,
              help="Controller FMU (.fmu), built-in design or baseline name, or a design/baseline "
                   "JSON (in-process).")
@click.option("--plant", "plant_path", required=True, type=click.Path(dir_okay=False),
              help="Plant FMU (FMI 2.0 co-simulation).")
@click.option("--map", "map_path", type=click.Path(dir_okay=False),
              help="TOML map file (see README); default: connect same-named variables.")
@click.option("--t-end", required=True, type=float, callback=_positive, help="Stop time (s).")
@click.option("--dt", required=True, type=float, callback=_positive,
              help="Communication step (s).")
@click.option("--coupling", default="feedthrough", show_default=True,
              type=click.Choice(["feedthrough", "delayed"]),
              help="feedthrough: no delay; delayed: the plant holds the previous sample's command.")
@click.option("--out", "out_path", default="result.csv", show_default=True,
              type=click.Path(dir_okay=False), callback=_out_file(".csv"))
@click.option("--allow-uncertified", is_flag=True,
              help="Fly an in-process design whose certificate does not hold (labelled "
                   "uncertified in the result).")
@click.option("--discretization", type=click.Choice(["explicit", "semi_implicit"]),
              help="How the controller evaluates its law (sets its parameters discretization "
                   "and sample_time = --dt over the map's).")
@click.option("--kernel", is_flag=True,
              help="Step an in-process design through its compiled kernel (qpid build-kernel; "
                   "built on first use into the user's cache folder).")
def cosim(controller_arg, plant_path, map_path, t_end, dt, coupling, out_path,
          allow_uncertified, discretization, kernel) -> None:
    """Fixed-step co-simulation of the controller with a plant FMU (fmpy)."""
    from toolbox.fmi.cosim import cosimulate

    params = None if discretization is None else {
        "discretization": discretization,
        "sample_time": dt if discretization == "semi_implicit" else 0.0}
    with _progress(f"co-simulation to t = {t_end:g} s", console=err):
        res = cosimulate(controller_arg, plant_path, t_end=t_end, dt=dt, cosim_map=map_path,
                         coupling=coupling, allow_uncertified=allow_uncertified,
                         controller_parameters=params, kernel=kernel)
    res.to_csv(out_path)
    if res.meta["unconnected_plant_inputs"]:
        _notice("plant inputs left at their start values: "
                + ", ".join(res.meta["unconnected_plant_inputs"]))
    V = res["V"] if "V" in res.signals else None
    tail = f"; V from {V[0]:.3g} to {V[-1]:.3g}" if V is not None else ""
    click.echo(f"wrote {out_path}: {len(res.t)} samples of {len(res.signals)} signals, "
               f"{res.meta['wall_time_s']:.2f} s wall{tail}")
    peaks = {k: float(np.abs(res[k]).max()) for k in SECTION7_BOUNDS}
    flags = [f"{k} at {int(res[k].sum())} samples" for k in ("outside_certificate", "saturated")
             if k in res.signals and res[k].any()]
    click.echo("peaks: " + ", ".join(f"|{k}| = {v:.3f} (bound {SECTION7_BOUNDS[k]:.3f})"
                                     for k, v in peaks.items())
               + (f"; flags: {', '.join(flags)}" if flags else "; no flags raised")
               + ("" if res.meta.get("certified") is not False else
                  "; the controller flew UNCERTIFIED (its design's certificate does not hold)"))


if __name__ == "__main__":  # pragma: no cover
    main()
