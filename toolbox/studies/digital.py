"""``qpid reproduce --digital``: the law under a zero-order hold, explicit against
semi-implicit (:class:`fmu_qpid.controller.SemiImplicit`).

For ``paper-pid`` and ``paper-sat``, both discretisations at h = 0.5 ... 20 ms,
with Section 7's constant d, alone and with the delayed actuator of Fig. 12
(Eq. 51), 8 s from Section 7's sigma_0, sampled-data (``simulate_sampled``,
RK4 plant). An explicit run beyond its safe sample time is flown all the same
(``allow_unsafe``) and marked unsafe: that is the comparison. Per run: the
settling time (x, y, z within 1 cm, psi within 0.01 rad: ``analysis.SETTLE_TOL``),
the peaks of |phi|, |theta|, |psi_dot|, the final error, the chattering index
(total variation of each component of ubar over the last second,
``analysis.chattering``), V over the last second, and whether V stayed <= 1.
"""

from __future__ import annotations

import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from fmu_qpid.artifacts.validate import finite_json
from fmu_qpid.controller import ImplicitPID
from fmu_qpid.artifacts.design import Design
from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid.params import SECTION7_BOUNDS, SECTION7_DISTURBANCE, SECTION7_SIGMA0

from toolbox.sim.metrics import chattering, settling_time
from toolbox.sim.simulate import Actuator, simulate_sampled
from toolbox.sim.result import Result

SAMPLE_TIMES = (0.5e-3, 1e-3, 2e-3, 5e-3, 10e-3, 20e-3)
DESIGNS = ("paper-pid", "paper-sat")
LAWS = ("explicit", "semi_implicit")
SETTINGS = ("d", "d+delay")
T_END = 8.0
#: The figures: paper-pid, explicit beside semi-implicit, at these sample times.
FIGURE_SAMPLE_TIMES = (1e-3, 10e-3)


@dataclass(frozen=True)
class DigitalRun:
    """One run of the study."""

    design: str
    law: str
    h: float
    setting: str

    def controller(self, design: Design) -> ImplicitPID:
        """The law of ``design`` (the one :attr:`design` names, resolved by the caller):
        paper-pid: the unsaturated law (explicit: the design's V floor, 0.05; semi-implicit:
        its own floor h/c); paper-sat: its saturated law."""
        if self.law == "explicit":
            return ImplicitPID(design, V_floor=design.V_floor)
        return ImplicitPID(design, discretization="semi_implicit", sample_time=self.h)

    def run(self, design: Design) -> tuple[dict[str, Any], Result | None]:
        """Fly the run with ``design`` (the one :attr:`design` names) and return (row, result).

        :func:`toolbox.sim.simulate.simulate_sampled` for T_END s from Section 7's sigma_0
        with d (and the delayed actuator for the "d+delay" setting), beyond the safe
        sample time too. The row holds the run's fields, ``safe_dt`` (s) and
        ``within_safe_dt``, then the numbers of the module docstring; for a run that
        diverged, ``diverged`` holds the reason and the result is None.
        """
        ctrl = self.controller(design)
        safe = ctrl.safe_dt
        row: dict[str, Any] = {**asdict(self), "safe_dt": safe,
                               "within_safe_dt": bool(self.h <= safe * (1 + 1e-9))}
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                res = simulate_sampled(ctrl, SECTION7_SIGMA0, T_END, self.h,
                                       d=SECTION7_DISTURBANCE, allow_unsafe=True,
                                       actuator=Actuator() if "delay" in self.setting else None)
        except RuntimeError as exc:                 # diverged
            row.update(diverged=str(exc), wall_time_s=time.perf_counter() - t0)
            return row, None
        last = res.t >= res.t[-1] - 1.0 - 1e-12
        V = res["V"]
        tv = chattering(res)
        row.update(
            diverged=None,
            settling_time=settling_time(res),
            max_abs={k: float(np.abs(res[k]).max()) for k in SECTION7_BOUNDS},
            within_bounds=bool(all(np.abs(res[k]).max() <= b for k, b in SECTION7_BOUNDS.items())),
            final_error={k: float(res[k][-1]) for k in ("x", "y", "z", "psi")},
            chattering=tv, chattering_max=max(tv.values()),
            V_last_second=[float(V[last].min()), float(V[last].max())],
            stayed_in_certified_set=bool(V.max() <= 1.0), V_max=float(V.max()),
            V_used_min=float(res["V_used"].min()),
            wall_time_s=time.perf_counter() - t0)
        return row, res


def _job(job: tuple[DigitalRun, Design]) -> tuple[dict[str, Any], Result | None]:
    run, design = job
    row, res = run.run(design)
    keep = run.design == "paper-pid" and run.setting == "d" and run.h in FIGURE_SAMPLE_TIMES
    return row, res if keep else None


def runs() -> list[DigitalRun]:
    """Every run of the study."""
    return [DigitalRun(d, law, h, s) for d in DESIGNS for s in SETTINGS for h in SAMPLE_TIMES
            for law in LAWS]


def digital(out_dir: str | Path, *, workers: int = 2,
            progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run the study into ``out_dir``: ``digital.json`` (every row), ``digital.md`` (the
    table) and ``figD01.png``, ``figD02.png`` (paper-pid at 1 ms and 10 ms)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    todo = runs()
    designs = {n: load_design(n) for n in {r.design for r in todo}}   # (each once, here)
    jobs = [(r, designs[r.design]) for r in todo]
    rows, kept = [], {}
    if workers <= 1:
        results = map(_job, jobs)
    else:
        pool = ProcessPoolExecutor(max_workers=workers)
        results = pool.map(_job, jobs)
    for run, (row, res) in zip(todo, results):
        rows.append(row)
        if res is not None:
            kept[(run.h, run.law)] = res
        if progress:
            progress(f"{run.design} {run.law} h = {run.h * 1e3:g} ms {run.setting}")
    if workers > 1:
        pool.shutdown()
    figures = [_figure(kept, h, out / f"figD{i:02d}.png")
               for i, h in enumerate(FIGURE_SAMPLE_TIMES, 1)]
    doc = {"rows": rows, "figures": [p.name for p in figures if p is not None],
           "t_end": T_END, "sample_times": list(SAMPLE_TIMES),
           "wall_time_s": time.perf_counter() - t0}
    from fmu_qpid.atomic import write_text

    write_text(out / "digital.json", finite_json(doc, indent=1, default=float) + "\n", "study")
    write_text(out / "digital.md", table(rows) + "\n", "study table")
    return doc


def _fmt(v: Any, f: str = ".3g") -> str:
    return "-" if v is None else format(v, f)


def table(rows: list[dict[str, Any]]) -> str:
    """The study as a markdown table, one row per run."""
    head = ("| design | setting | h (ms) | law | h ≤ safe dt | settles (s) | max \\|φ\\|, \\|θ\\|, "
            "\\|ψ̇\\| | final \\|ψ\\| | chattering (max TV, last s) | V last s | V ≤ 1 |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        if r.get("diverged"):
            body = "diverged | | | | | "
        else:
            m = r["max_abs"]
            body = (f"{_fmt(r['settling_time'])} | {m['phi']:.3f}, {m['theta']:.3f}, "
                    f"{m['psi_dot']:.3f} | {abs(r['final_error']['psi']):.2g} | "
                    f"{r['chattering_max']:.3g} | {r['V_last_second'][0]:.3g}–"
                    f"{r['V_last_second'][1]:.3g} | {'yes' if r['stayed_in_certified_set'] else 'no'}")
        lines.append(f"| {r['design']} | {r['setting']} | {r['h'] * 1e3:g} | {r['law']} | "
                     f"{'yes' if r['within_safe_dt'] else 'no'} | {body} |")
    return "\n".join(lines)


def _figure(kept: dict, h: float, path: Path) -> Path | None:
    """paper-pid at sample time h: explicit (left) beside semi-implicit (right); the
    position and yaw above, the virtual inputs below."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 6.5))
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 2, sharex=True)
    for col, law in enumerate(LAWS):
        res = kept.get((h, law))
        top, bottom = axes[0][col], axes[1][col]
        top.set_title(f"paper-pid, {law.replace('_', '-')}, h = {h * 1e3:g} ms", fontsize="medium")
        if res is None:
            top.text(0.5, 0.5, "diverged", ha="center", transform=top.transAxes)
            continue
        for name in ("x", "y", "z", "psi"):
            top.plot(res.t, res[name], label=name)
        for name, label in (("ubar_tau_phi", "tau_phi (N m)"), ("ubar_tau_theta", "tau_theta (N m)"),
                            ("ubar_a_z", "a_z (m/s^2)"), ("ubar_tau_psi", "tau_psi (N m)")):
            bottom.plot(res.t, res[name], label=label, linewidth=0.8)
        top.set_ylabel("m, rad")
        bottom.set_ylabel("ubar")
        bottom.set_xlabel("t (s)")
        for ax in (top, bottom):
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize="x-small", loc="upper right")
    fig.tight_layout()
    from toolbox.studies.plots import save_figure

    save_figure(fig, path, dpi=100)
    return path


