"""Figures of Section 7 (Figs. 2-17) and controller comparisons.

Headless and thread-safe: every figure is a :class:`matplotlib.figure.Figure`
with its own Agg canvas (:class:`FigureCanvasAgg`); pyplot and its global
state are never used, so nothing here depends on the configured backend.

``FIGURES`` maps the paper's figure number to (scenario, kind, title);
:func:`plot_figure` draws one figure from a :class:`toolbox.sim.result.Result`,
:func:`save_figures` writes ``figNN.png`` for every figure whose scenario is
available, :func:`figure_caption` says in words what a figure shows, and
:func:`plot_comparison` overlays signals of several results (solid, then dashed,
so curves that coincide both show; with ``difference=True`` a panel of their
difference).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Mapping, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from fmu_qpid.atomic import replacing
from fmu_qpid.params import INPUT_NAMES, INPUT_UNITS, SECTION7_BOUNDS, STATE_NAMES, STATE_UNITS

if TYPE_CHECKING:  # pragma: no cover
    from toolbox.sim.result import Result

log = logging.getLogger(__name__)

#: |phi|, |theta| <= pi/6 (rad) and |psi_dot| <= 0.9 (rad/s): the state constraints of Section 7.
ANGLE_LIMIT = SECTION7_BOUNDS["phi"]
PSI_DOT_LIMIT = SECTION7_BOUNDS["psi_dot"]

#: v = (x, y, phi, theta, z, psi): the vector whose norm Fig. 5 shows.
LOG_NORM_SIGNALS = ("x", "y", "phi", "theta", "z", "psi")

_D = "implicit PID under d"
_DS = "implicit PID with d and time-delay"

#: Paper figure number -> (scenario name, kind, title), Section 7, Figs. 2-17.
FIGURES: dict[int, tuple[str, str, str]] = {
    2: ("pid_d", "position", f"Position: {_D}"),
    3: ("pid_d", "attitude", f"Attitude: {_D}"),
    4: ("pid_d", "psi_dot", f"psi_dot: {_D}"),
    5: ("pid_d", "log_norm", f"log(||v||): {_D}"),
    6: ("pd_d", "position", "Position: implicit PD under d"),
    7: ("pd_d", "attitude", "Attitude: implicit PD under d"),
    8: ("pid_d_f1", "position", "Position: implicit PID under d and f1"),
    9: ("pid_d_f1", "attitude", "Attitude: implicit PID under d and f1"),
    10: ("pid_d_f2", "position", "Position: implicit PID under d and f2"),
    11: ("pid_d_f2", "attitude", "Attitude: implicit PID under d and f2"),
    12: ("pid_delay", "V", "V: implicit PID with chattering"),
    13: ("pid_delay_sat", "position", f"Position: {_DS}"),
    14: ("pid_delay_sat", "attitude", f"Attitude: {_DS}"),
    15: ("pid_delay_sat", "V", f"V: {_DS}"),
    16: ("pid_delay_sat", "inputs", f"Inputs: {_DS}"),
    17: ("pid_delay_sat", "thrust", f"Thrust u1: {_DS}"),
}

#: Units of the Result signals (for the y labels of plot_comparison).
UNITS: dict[str, str] = {
    **dict(zip(STATE_NAMES, STATE_UNITS)),
    **{f"ubar_{n}": u for n, u in zip(INPUT_NAMES, INPUT_UNITS)},
    "V": "1", "V_used": "1", "u1": "N",
    "tau_phi": "N.m", "tau_theta": "N.m", "tau_psi": "N.m",
    "rotor_saturated": "1", "outside_certificate": "1",
    **{f"rotor_rpm_{i}": "rev/min" for i in range(1, 5)},
}


# ----------------------------------------------------------------------------- helpers

def _new_figure(nrows: int, height_per_row: float = 2.6) -> tuple[Figure, list]:
    fig = Figure(figsize=(7.5, 1.3 + height_per_row * nrows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, list(axes)


def _finish(ax, ylabel: str) -> None:
    ax.set_xlabel("t (s)")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.4)
    ax.legend(loc="best", fontsize="small")


def _limit_lines(ax, t: np.ndarray, limit: float, label: str) -> None:
    for sign, lab in ((1, label), (-1, None)):
        ax.plot(t[[0, -1]], [sign * limit, sign * limit], "k--", lw=1.0, label=lab)


def _subtitle(result: "Result", scenario: str) -> str:
    design = result.meta.get("design") if result.meta else None
    return f"scenario: {scenario}   design: {design if design is not None else 'n/a'}"


def log_norm(result: "Result") -> np.ndarray:
    """log10 ||v||, v = (x, y, phi, theta, z, psi) (Fig. 5); -inf where v = 0."""
    v = np.column_stack([np.asarray(result[n], dtype=float) for n in LOG_NORM_SIGNALS])
    with np.errstate(divide="ignore"):
        return np.log10(np.linalg.norm(v, axis=1))


# ----------------------------------------------------------------------------- kinds

def _two_panels(top: tuple[str, ...], top_label: str, bottom: str, bottom_label: str,
                limit: tuple[float, str] | None = None):
    """A kind drawing ``top`` signals in the first axes (with +-limit lines if
    given) and ``bottom`` in the second."""
    def draw(fig: Figure, r: "Result") -> None:
        ax1, ax2 = fig.axes
        for n in top:
            ax1.plot(r.t, r[n], label=n)
        if limit is not None:
            _limit_lines(ax1, r.t, *limit)
        _finish(ax1, top_label)
        ax2.plot(r.t, r[bottom], label=bottom, color="C3")
        _finish(ax2, bottom_label)
    return draw


_position = _two_panels(("x", "y", "z"), "position (m)", "psi", "psi (rad)")
_attitude = _two_panels(("phi", "theta"), "angle (rad)", "psi_dot", "psi_dot (rad/s)",
                        limit=(ANGLE_LIMIT, "+-pi/6"))


def _inputs(fig: Figure, r: "Result") -> None:
    # tau_theta's limit cycle (Fig. 16) covers the band where tau_phi and tau_psi both sit
    # near -d: tau_theta thin behind, tau_phi thick on top, tau_psi dotted with markers
    ax1, ax2 = fig.axes
    every = max(1, len(r.t) // 40)
    ax1.plot(r.t, r["tau_phi"], label="tau_phi", color="C0", lw=2.2, zorder=3)
    ax1.plot(r.t, r["tau_theta"], label="tau_theta", color="C1", lw=0.9, alpha=0.8, zorder=2)
    ax1.plot(r.t, r["tau_psi"], label="tau_psi", color="C2", lw=1.4, ls=":", marker="o",
             ms=3, markevery=every, zorder=4)
    _finish(ax1, "torque (N m)")
    ax2.plot(r.t, r["ubar_a_z"], label="ubar_a_z", color="C3")
    _finish(ax2, "ubar_a_z (m/s^2)")


def _psi_dot(fig: Figure, r: "Result") -> None:
    (ax,) = fig.axes
    ax.plot(r.t, r["psi_dot"], label="psi_dot")
    _limit_lines(ax, r.t, PSI_DOT_LIMIT, f"+-{PSI_DOT_LIMIT}")
    _finish(ax, "psi_dot (rad/s)")


def _log_norm(fig: Figure, r: "Result") -> None:
    (ax,) = fig.axes
    ax.plot(r.t, log_norm(r), label="log10 ||v||, v = (x, y, phi, theta, z, psi)")
    _finish(ax, "log10 ||v||")


def _V(fig: Figure, r: "Result") -> None:
    (ax,) = fig.axes
    V = np.asarray(r["V"], dtype=float)
    ax.plot(r.t, V, label="V")
    if "V_used" in r.signals:
        Vu = np.asarray(r["V_used"], dtype=float)
        if not np.array_equal(V, Vu, equal_nan=True):
            ax.plot(r.t, Vu, "--", label="V_used")
    _finish(ax, "V (-)")


def _thrust(fig: Figure, r: "Result") -> None:
    (ax,) = fig.axes
    ax.plot(r.t, r["u1"], label="u1")
    meta = r.meta or {}
    if "mass" in meta and "g" in meta:
        mg = float(meta["mass"]) * float(meta["g"])
        ax.plot(r.t[[0, -1]], [mg, mg], "k--", lw=1.0, label=f"m g = {mg:.3g} N")
    _finish(ax, "u1 (N)")


#: kind -> (number of axes, drawing function).
KINDS: dict[str, tuple[int, Callable[[Figure, "Result"], None]]] = {
    "position": (2, _position),
    "attitude": (2, _attitude),
    "psi_dot": (1, _psi_dot),
    "log_norm": (1, _log_norm),
    "V": (1, _V),
    "inputs": (2, _inputs),
    "thrust": (1, _thrust),
}


#: kind -> what its panels show (the second half of a caption).
KIND_CAPTIONS: dict[str, str] = {
    "position": "Top: the position x, y, z (m); bottom: the yaw angle psi (rad).",
    "attitude": "Top: roll phi and pitch theta (rad) against the bound +-pi/6 (dashed); "
                "bottom: the yaw rate psi_dot (rad/s).",
    "psi_dot": f"The yaw rate psi_dot (rad/s) against the bound +-{PSI_DOT_LIMIT} (dashed).",
    "log_norm": "log10 ||v||, v = (x, y, phi, theta, z, psi): convergence in finite time shows "
                "as a fall that steepens, not a straight line.",
    "V": "The implicit Lyapunov function V of Eq. (27) (and, dashed, V_used, the value the law "
         "uses inside D_r, where it differs: the saturation or the floor).",
    "inputs": "Top: the torques tau_phi (thick), tau_theta (thin), tau_psi (dotted, markers) "
              "in N m; bottom: the vertical input ubar_a_z (m/s^2).",
    "thrust": "The total thrust u1 (N) against the hover thrust m g (dashed).",
}


def figure_caption(num: int, design: str | None = None) -> str:
    """What the paper's Fig. ``num`` shows, in words: the scenario, the panels, the
    claim of the paper it bears on (``design``: the design flown, if not the
    scenario's own)."""
    from toolbox.sim.scenarios import SCENARIOS

    try:
        scenario, kind, title = FIGURES[num]
    except KeyError:
        raise ValueError(f"no figure {num!r}; expected one of {sorted(FIGURES)}") from None
    sc = SCENARIOS[scenario]
    return (f"Fig. {num}, {title} (scenario {scenario}, design {design or sc.design}, "
            f"{sc.t_end:g} s from Section 7's sigma0). {KIND_CAPTIONS[kind]} "
            f"The paper: {sc.claim}.")


# ----------------------------------------------------------------------------- API

def plot_figure(num: int, result: "Result") -> Figure:
    """Draw the paper's Fig. ``num`` (2-17) from ``result``; returns an Agg-backed Figure."""
    try:
        scenario, kind, title = FIGURES[num]
    except KeyError:
        raise ValueError(f"no figure {num!r}; expected one of {sorted(FIGURES)}") from None
    nrows, draw = KINDS[kind]
    fig, _ = _new_figure(nrows)
    draw(fig, result)
    fig.suptitle(f"Fig. {num}. {title}", fontsize="large")
    # The small subtitle sits above the first axes so constrained layout makes room for it.
    fig.axes[0].set_title(_subtitle(result, scenario), fontsize="small", loc="left", color="0.3")
    return fig


def save_figures(results: Mapping[str, "Result"], out_dir, dpi: int = 110, *,
                 strict: bool = False, figures: Sequence[int] | None = None) -> list[Path]:
    """Write ``out_dir/figNN.png`` for each figure whose scenario is in ``results``.

    Figures whose scenario is missing are skipped (logged at INFO level), or,
    with ``strict=True``, a ValueError naming the missing scenario(s) is raised
    before anything is written. ``figures`` restricts to some numbers.
    Returns the written paths in figure order.
    """
    nums = sorted(FIGURES) if figures is None else list(figures)
    unknown = [n for n in nums if n not in FIGURES]
    if unknown:
        raise ValueError(f"no figure(s) {unknown}; expected numbers in {sorted(FIGURES)}")
    missing = sorted({FIGURES[n][0] for n in nums} - set(results))
    if missing and strict:
        raise ValueError(f"missing scenario(s) {', '.join(missing)} for figures "
                         f"{[n for n in nums if FIGURES[n][0] in missing]}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for n in nums:
        scenario = FIGURES[n][0]
        if scenario not in results:
            log.info("skipping Fig. %d: scenario %r not in results", n, scenario)
            continue
        fig = plot_figure(n, results[scenario])
        path = out / f"fig{n:02d}.png"
        save_figure(fig, path, dpi=dpi)
        written.append(path)
    return written


def plot_comparison(results: Mapping[str, "Result"], signals: Sequence[str] | str, out_path=None,
                    *, title: str | None = None, dpi: int = 110,
                    difference: bool = False) -> Figure:
    """Overlay ``signals`` of several results: one axes per signal, legend by result key.

    The first result is drawn solid, the others dashed (and narrower), so curves that
    coincide both show. With ``difference=True`` (exactly two results on the same time
    grid) a last panel shows, per signal, the second minus the first.

    Writes the figure to ``out_path`` if given; returns the Figure either way.
    """
    if isinstance(signals, str):
        signals = [signals]
    signals = list(signals)
    if not signals:
        raise ValueError("no signals to compare")
    if not results:
        raise ValueError("no results to compare")
    runs = list(results.items())
    if difference and (len(runs) != 2 or not np.array_equal(runs[0][1].t, runs[1][1].t)):
        raise ValueError("difference=True needs exactly two results on the same time grid; "
                         f"got {len(runs)}")
    fig, axes = _new_figure(len(signals) + bool(difference), height_per_row=2.2)
    for ax, name in zip(axes, signals):
        for i, (key, r) in enumerate(runs):
            ax.plot(r.t, r[name], label=str(key), ls="-" if i == 0 else (0, (5, 3)),
                    lw=2.0 if i == 0 else 1.3, zorder=2 + i)
        unit = UNITS.get(name)
        _finish(ax, f"{name} ({unit})" if unit else name)
    if difference:
        (ka, a), (kb, b) = runs
        ax = axes[-1]
        for name in signals:
            ax.plot(a.t, np.asarray(b[name], float) - np.asarray(a[name], float), label=name)
        _finish(ax, f"{kb} - {ka} (signal units)")
    fig.suptitle(title or "Comparison: " + ", ".join(signals), fontsize="medium")
    if out_path is not None:
        out_path = Path(out_path)
        out_path.parent.mkdir(parents=True, exist_ok=True)
        save_figure(fig, out_path, dpi=dpi)
    return fig


def save_figure(fig: Figure, path, **kw) -> Path:
    """``fig.savefig(path, **kw)`` durably: into a temporary file beside ``path`` (same
    suffix, so the same format), renamed over it once complete
    (:func:`fmu_qpid.atomic.replacing`: a failed write keeps the earlier figure)."""
    with replacing(path, "figure") as tmp:
        fig.savefig(tmp, **kw)
    return Path(path)
