"""``qpid reproduce``, ``qpid demo``, ``qpid compare`` and ``qpid campaign``: the studies."""

from __future__ import annotations

import sys
from pathlib import Path

import click
import numpy as np
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from fmu_qpid import atomic
from fmu_qpid.artifacts import validate as val
from fmu_qpid.artifacts.design import Design
from fmu_qpid.artifacts.resolve import load_design
from toolbox.cli.common import EXIT_DOES_NOT_HOLD, _fail, _notice, _out_dir, err
from toolbox.cli.design import _synthesised_design
from toolbox.progress import progress as _progress


@click.command(short_help="Reproduce Section 7 (Figs. 2-17, metrics.json), or the "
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


@click.command()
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
               f"{d.sample_time_label()}")
    certificate = {"design": "paper-pid", **cert.summary(), "safe_dt": d.safe_dt,
                   "sample_time": dict(d.sample_time)}
    atomic.write_text(out / "certificate.json",
                      val.finite_json(certificate, indent=1, default=float) + "\n", "certificate")
    stage(1, description="qpid demo: synthesising examples/specs/paper.toml")
    res = synthesize(SYNTHESIS_SPEC)
    synthesised = _synthesised_design(SYNTHESIS_SPEC, res, "paper_toml_design")
    click.echo(f"examples/specs/paper.toml: synthesised gamma = {synthesised.gamma:.5g}, "
               f"{synthesised.sample_time_label()}")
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
        from toolbox.studies.sampled_check import reflight
    except ImportError as exc:  # pragma: no cover - casadi is missing
        _notice(f"qpid verify skipped: {exc} (pip install 'fmu-qpid[symbolic]')")
        return None
    out.mkdir(parents=True, exist_ok=True)
    docs = []
    for label, design in (("paper-pid", "paper-pid"), ("paper.toml", synthesised)):
        with _progress(f"verify {label}", console=err) as update:
            rep = verify(design, sampled_flight=reflight,
                         progress=lambda s: update(description=f"verify {label}: {s}"))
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
    """A small campaign: 64 runs of the design examples/specs/paper.toml makes (findings:
    the spec asks for no sampled test)."""
    import shutil

    from toolbox.studies import campaign as camp
    from toolbox.studies.report import write_campaign_report

    shutil.rmtree(out, ignore_errors=True)   # the demo reports this run's numbers, not a resumed one
    out.mkdir(parents=True, exist_ok=True)
    design_path = out / "paper_toml_design.json"
    design.to_json(design_path)
    cfg = camp.CampaignConfig.make(load_design(design_path), 64, seed=0, chunk=16)
    with _progress("campaign runs", cfg.n, console=err) as update:
        rep = camp.run_campaign(cfg, out / "runs", workers=workers,
                                progress=_campaign_progress(update))
    R = camp.load_results(out / "runs", cfg)
    write_campaign_report(cfg, R, rep, out / "runs")
    settle = rep["claims"].get("settling", {}).get("ratio_to_bound", {}).get("max")
    ratio = "-" if settle is None else f"{settle:.3g}"
    judged = (f"{rep['violations_covered']} covered runs with a violation" if rep["covered"]
              else f"findings (no sampled test backs this period): "
                   f"{rep['runs_with_violations']} runs with a violation")
    click.echo(f"campaign: {rep['n']} runs of {design_path.name} at dt = {cfg.dt:g} s "
               f"(frozen-V bound of the law {cfg.controller_obj().safe_dt:.3g} s), {judged}, "
               f"{rep['left_certified_set']['runs']} left the certified set, settling time / "
               f"bound at most {ratio}; {rep['wall_time_s']:.1f} s")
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


@click.command()
@click.option("--design", "design_arg", help="Built-in design name or design JSON.")
@click.option("--n", "n_runs", type=click.IntRange(1, None), help="Number of runs.")
@click.option("--controller", default="design", show_default=True,
              type=click.Choice(["design", "pid", "pid-sat", "pd"]),
              help="design: the design's own law; pid: unsaturated Eq. (30) with the V floor; "
                   "pid-sat: the saturated law Eq. (53); pd: no integral.")
@click.option("--discretization", type=click.Choice(["explicit", "semi_implicit"]),
              help="How the law is sampled: as Eq. (30)/(53) states it, or semi-implicitly "
                   "with sample_time = dt (default, with --dt: explicit; without: the law "
                   "of the design's sampled test, else explicit). Runs are covered only at "
                   "the law and period of a passed sampled test (docs/campaigns.md).")
@click.option("--plant", default="paper", show_default=True, type=click.Choice(["paper", "rigid_body"]))
@click.option("--mismatch", default=0.0, show_default=True, type=float,
              help="Plant mass and inertia factors 1 + e, e uniform in [-F, F] per run.")
@click.option("--plant-ranges", is_flag=True,
              help="Draw each run's plant uniformly over the design spec's [uncertainty].")
@click.option("--noise", "noise_arg", default="0", show_default=True,
              help="Standard deviation of white measurement noise on every state (SI units), "
                   "12 comma-separated ones (sigma order), or 'compare': qpid compare's "
                   "noise levels.")
@click.option("--noise-box", is_flag=True,
              help="Bounded measurement noise, uniform in the design's [design] noise box "
                   "(seeded per run), and the noise level claim counted "
                   "(docs/theory/noise.md).")
@click.option("--noise-bias", is_flag=True,
              help="As --noise-box, with a constant bias at a corner of the box instead "
                   "(the corner seeded per run).")
@click.option("--dt", type=float, help="Sample time, s (default: the period of the design's "
                                        "sampled test, else the largest of 1, 0.5, 0.4, "
                                        "0.25, 0.2, 0.1 ms ... at most half the frozen-V "
                                        "bound of the law flown).")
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
def campaign(design_arg, n_runs, controller, discretization, plant, mismatch, plant_ranges,
             noise_arg, noise_box, noise_bias, dt, t_end, scheduler, workers, seed, chunk_size, out_dir,
             replay_dir, run_index, strict) -> None:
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
    noise = _noise_levels(noise_arg)
    if noise_box and noise_bias:
        _fail("--noise-box and --noise-bias: choose one signal of the [design] noise box")
    try:
        cfg = camp.CampaignConfig.make(load_design(design_arg), n_runs, seed=seed, controller=controller,
                                       discretization=discretization, plant=plant,
                                       mismatch=mismatch, noise=noise,
                                       noise_box=noise_box or noise_bias,
                                       noise_signal="bias" if noise_bias else "uniform",
                                       dt=dt, t_end=t_end,
                                       chunk=chunk_size, plant_ranges=plant_ranges)
    except ValueError as exc:
        _fail(str(exc))
    safe = cfg.controller_obj().safe_dt
    _notice(f"{cfg.n} runs in {cfg.n_chunks} chunks of {cfg.chunk}, dt = {cfg.dt:g} s "
            f"(frozen-V bound of the law {'unknown' if safe is None else f'{safe:.3g} s'}), "
            f"horizon {cfg.t_end:g} s, "
            + ("covered by the design's sampled test" if cfg.covered()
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
               f"clipped: {rep['rotor_saturated']['runs']} runs (at "
               f"{rep['rotor_saturated']['sample_fraction']:.3%} of all samples); diverged: "
               f"{rep['diverged']}")


def _noise_levels(text: str) -> float | tuple[float, ...]:
    """``--noise``: one standard deviation, 12 comma-separated ones, or "compare"
    (:data:`toolbox.design.classical.NOISE_LEVELS`); exit 2 otherwise."""
    if text.strip() == "compare":
        from toolbox.design.classical import NOISE_LEVELS
        return tuple(NOISE_LEVELS)
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) not in (1, 12):
        _fail(f"--noise {text!r}: expected a standard deviation, 12 comma-separated ones "
              "(sigma order, SI units) or 'compare'")
    return values[0] if len(values) == 1 else tuple(values)


@click.command("compare")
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
@click.option("--conditions", "conditions_arg", default="section7", show_default=True,
              type=click.Choice(["section7", "design"]),
              help="Where the rows start and their d: Section 7's sigma_0 and d, or the "
                   "design's own sigma_0 (block f) and d = +d_bar of its spec (inside its "
                   "claims).")
@click.option("--fail-on-diverged", is_flag=True,
              help="Exit 1 when a row diverged or could not be built (default: such a row "
                   "is a result, exit 0).")
def compare_cmd(out_dir, controllers_arg, scenarios_arg, design_arg, baselines_arg,
                conditions_arg, fail_on_diverged) -> None:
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
                       + ([f"--baselines {baselines_arg}"] if baselines_arg != "tuned" else [])
                       + ([f"--conditions {conditions_arg}"] if conditions_arg != "section7"
                          else []))
    with _progress("compare", len(controllers) * len(scenarios), console=err) as update:
        def progress(done, total, label):
            update(completed=done, description=f"compare {label}")

        def log(line):
            update(description=f"tuning the baselines for the design: {line[:50]}")
        res = compare(out_dir, controllers=controllers, scenarios=scenarios, design=design,
                      progress=progress, command=command, baselines=baselines_arg, log=log,
                      conditions=conditions_arg)
    Console(width=min(Console().width, 100)).print(compare_summary(res.rows, scenarios))
    click.echo(f"baselines: {res.baselines_origin}")
    if res.outside_claims:
        _notice(res.outside_claims)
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
