"""Reports: a campaign's figures, and the self-contained ``report.html`` of ``qpid demo``.

Every figure is an Agg :class:`matplotlib.figure.Figure` (no pyplot); the
HTML embeds them as base64 PNG, so the page has no external reference and
opens from anywhere (a browser, an e-mail attachment, a CI artifact).
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from fmu_qpid.atomic import write_text

from .plots import save_figure

__all__ = ["campaign_figures", "write_campaign_report", "html_report", "figure_data_uri"]


def _fig(w: float = 6.5, h: float = 3.2) -> tuple[Figure, Any]:
    fig = Figure(figsize=(w, h), layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots()


def campaign_figures(cfg, R: Mapping[str, np.ndarray], out_dir: str | Path) -> list[Path]:
    """Histograms of every claim's measured value against its bound, and settling times.

    Writes ``hist-<claim>.png`` (value / bound, 1 = the bound) and
    ``settling.png`` (settling time against Vbar(0)/gamma, run by run).
    """
    from .campaign import evaluate_claims
    from .claims import design_claims

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ev = evaluate_claims(cfg, design_claims(cfg.design_obj()), R)
    paths = []
    for name, e in ev.items():
        m = np.asarray(e["margin"], dtype=float)
        m = m[np.isfinite(m)]
        fig, ax = _fig()
        if e["kind"] == "decrease":
            ax.hist(m, bins=40, color="C0")
            ax.axvline(0.0, color="C3", ls="--", label="claimed: <= 0")
            ax.set_xlabel("max of Vbar(t) - (Vbar(0) - gamma t) over the run")
        else:
            ax.hist(m + 1.0, bins=40, color="C0")
            ax.axvline(1.0, color="C3", ls="--", label="the bound")
            ax.set_xlabel(f"{e['what']} / bound")
        ax.set_ylabel("runs")
        ax.set_title(f"{name} ({e['block']}): {int(np.sum(e['violated']))} of "
                     f"{len(e['violated'])} runs violate", fontsize="medium")
        ax.legend(fontsize="small")
        p = out / f"hist-{name.replace(':', '_').replace(',', '_')}.png"
        save_figure(fig, p, dpi=90)
        paths.append(p)
    st, b = R["settling_time"], R["Vbar0"] / float(cfg.design["gamma"])
    fig, ax = _fig(6.5, 3.6)
    ok = ~np.isnan(st)
    ax.scatter(b[ok], st[ok], s=6, alpha=0.6, label=f"settled ({int(ok.sum())})")
    if (~ok).any():
        ax.scatter(b[~ok], np.full((~ok).sum(), cfg.t_end), s=10, marker="x", color="C3",
                   label=f"not settled by t_end = {cfg.t_end:g} s ({int((~ok).sum())})")
    top = float(max(np.nanmax(b), cfg.t_end))
    ax.plot([0, top], [0, top], color="0.4", ls="--", lw=1, label="T = Vbar(0)/gamma")
    ax.set_xlabel("bound Vbar(0)/gamma (s)")
    ax.set_ylabel("settling time (s)")
    ax.set_title("settling time against Theorem 2's bound, run by run", fontsize="medium")
    ax.legend(fontsize="small")
    p = out / "settling.png"
    save_figure(fig, p, dpi=90)
    paths.append(p)
    return paths


def write_campaign_report(cfg, R, report: Mapping[str, Any], out_dir: str | Path) -> dict[str, Any]:
    """``report.json`` and the figures (``figures/``) of a campaign in its directory."""
    out = Path(out_dir)
    figs = campaign_figures(cfg, R, out / "figures")
    doc = {**report, "figures": [str(p.relative_to(out)) for p in figs]}
    write_text(out / "report.json", json.dumps(doc, indent=1, default=_json) + "\n", "report")
    return doc


def _json(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)


def figure_data_uri(path: str | Path) -> str:
    """A PNG file as a ``data:image/png;base64,...`` URI."""
    return "data:image/png;base64," + base64.b64encode(Path(path).read_bytes()).decode("ascii")


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return "–" if math.isnan(v) else f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, dict):
        return ", ".join(f"{k} {_fmt(x)}" for k, x in v.items())
    return str(v)


def _table(rows: Sequence[Sequence[Any]], head: Sequence[str]) -> str:
    h = "".join(f"<th>{html.escape(str(c))}</th>" for c in head)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(c))}</td>" for c in r) + "</tr>"
                   for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


_CSS = """body{font-family:system-ui,sans-serif;max-width:70em;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.5em}td,th{border:1px solid #ccc;padding:.25em .6em;
text-align:left;font-size:.92em}th{background:#f3f3f3}img{max-width:100%;border:1px solid #eee;
margin:.3em 0}.bad{color:#b00}h2{border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:2em}
figure{display:inline-block;margin:.3em;max-width:48%}figcaption{font-size:.85em;color:#555}"""


def html_report(sections: Sequence[tuple[str, str]], title: str, path: str | Path) -> Path:
    """Write a self-contained HTML page of (heading, html body) sections."""
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
             f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>"]
    for head, body in sections:
        parts.append(f"<h2>{html.escape(head)}</h2>{body}")
    parts.append("</body></html>")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, "\n".join(parts), "report")
    return path


def _figures_html(paths: Sequence[str | Path], captions: Sequence[str] | None = None) -> str:
    out = []
    for i, p in enumerate(paths):
        p = Path(p)
        if not p.is_file():
            continue
        cap = captions[i] if captions else p.name
        out.append(f"<figure><img alt='{html.escape(p.name)}' src='{figure_data_uri(p)}'>"
                   f"<figcaption>{html.escape(cap)}</figcaption></figure>")
    return "".join(out)


def campaign_section(campaign_dir: str | Path) -> str:
    """The HTML of a campaign's report.json and figures."""
    d = Path(campaign_dir)
    rep = json.loads((d / "report.json").read_text())
    head = [("design", rep["design"]), ("runs", rep["n"]), ("seed", rep["seed"]),
            ("controller", rep["controller"]), ("plant", rep["plant"]),
            ("dt (s)", rep["dt"]), ("safe dt (s)", rep["safe_dt"]), ("horizon (s)", rep["t_end"]),
            ("covered by the certificate", rep["covered"]),
            ("why not", "; ".join(rep["why_not_covered"] or []) or None),
            ("runs with a violation", rep["runs_with_violations"]),
            ("violations among covered runs", rep["violations_covered"]),
            ("left the certified set", rep["left_certified_set"]),
            ("rotor speed clipped at some sample", rep["rotor_saturated"]),
            ("wall time (s)", rep.get("wall_time_s")), ("compute, sum over chunks (s)", rep.get("compute_s"))]
    rows = []
    for name, c in rep["claims"].items():
        extra = ""
        if c["kind"] == "settling":
            extra = (f"ratio to bound max {_fmt(c['ratio_to_bound']['max'])}, median "
                     f"{_fmt(c['ratio_to_bound']['median'])}; T max {_fmt(c['settling_time_s']['max'])} s"
                     f", bound max {_fmt(c['bound_s']['max'])} s; undecided {c.get('undecided', 0)}")
        rows.append((name, c["block"], c["what"], c["violations_covered"], c["violations_uncovered"],
                     c["max_margin"], extra))
    worst = []
    for name, c in rep["claims"].items():
        for w in c["worst"][:3]:
            worst.append((name, w["run"], w["value"], w["bound"], w["violated"], w["Vbar0"],
                          [round(x, 4) for x in w["sigma0"]], [round(x, 4) for x in w["d"]]))
    figs = [d / f for f in rep.get("figures", [])]
    return (_table(head, ("quantity", "value"))
            + _table(rows, ("claim", "block", "measured", "violations (covered)",
                            "violations (uncovered)", "largest margin", "notes"))
            + "<p>Worst cases (re-run one alone with <code>qpid campaign --replay DIR --run K</code>):</p>"
            + _table(worst, ("claim", "run", "value", "bound", "violated", "Vbar(0)", "sigma0", "d"))
            + _figures_html(figs))


def demo_report(out_dir: str | Path, *, certificate: Mapping[str, Any] | None = None,
                cosim: Mapping[str, Any] | None = None, campaign_dir: str | Path | None = None,
                verify: Sequence[Mapping[str, Any]] | None = None,
                wall_time_s: float | None = None) -> Path:
    """``out_dir/report.html``: what ``qpid demo`` ran, every number from this run.

    Sections: the certification of ``paper-pid``, the casadi verification of
    the designs (``qpid verify`` reports), the Section 7 claims and figures
    (``metrics.json``, ``figNN.png``), the co-simulation of the two FMUs
    against the in-process loop, and the campaign. A part the demo did not
    produce is reported as missing, not left out silently.
    """
    out = Path(out_dir)
    sections: list[tuple[str, str]] = []
    if certificate:
        c = certificate
        blocks = [(k, b.get("held"), b.get("margin")) for k, b in c.get("blocks", {}).items()]
        init = c.get("initial_state") or {}
        head = [("design", c.get("design")), ("certified", c.get("certified")),
                ("gamma", c.get("gamma")), ("settling bound 1/gamma (s)",
                                            1 / c["gamma"] if c.get("gamma") else None),
                ("Delta", c.get("Delta")), ("q", c.get("q")), ("solver", c.get("solver")),
                ("min margin (relative room, P-form)", c.get("min_margin")),
                ("safe sample time (s)", c.get("safe_dt")),
                ("V(sigma_0), its bound", [init.get("V0"), init.get("bound")])]
        sections.append(("Certification of the paper's first gain (Eq. 29, numpy re-check)",
                         _table(head, ("quantity", "value"))
                         + _table(blocks, ("block", "holds", "margin"))))
    else:
        sections.append(("Certification", "<p class='bad'>not run</p>"))
    if verify:
        rows = [(doc["design"], c["name"], c.get("block"), c["value"], c["bound"], c["held"])
                for doc in verify for c in doc["checks"].values() if c.get("claim")]
        heads = [(doc["design"], doc["ok"], doc["worst_Vdot_plus_gamma_linear"],
                  doc["worst_Vdot_plus_gamma_nonlinear"], doc["worst_Vdot_plus_gamma_rigid_body"],
                  doc["wall_time_s"]) for doc in verify]
        sections.append(("Verification with casadi (qpid verify: claims by IPOPT over the "
                         "certified set)",
                         _table(heads, ("design", "claims hold", "worst dV/dt+gamma, vertices",
                                        "Eq. (17)", "rigid body", "wall time (s)"))
                         + _table(rows, ("design", "check", "block", "value", "bound", "held"))))
    else:
        sections.append(("Verification", "<p class='bad'>not run (casadi missing?)</p>"))
    mpath = out / "metrics.json"
    if mpath.is_file():
        m = json.loads(mpath.read_text())
        rows = [(k, c["paper"], c["measured"], c["holds"]) for k, c in m.get("claims", {}).items()]
        figs = sorted(out.glob("fig*.png"), key=lambda p: p.name)
        sens = m.get("q_sensitivity", {})
        srows = [(name, q, v.get("settling_time"), v.get("V_max"))
                 for name, qs in sens.items() for q, v in qs.items()]
        sections.append(("Section 7: the paper's claims (metrics.json)",
                         _table(rows, ("claim", "paper", "measured", "holds"))
                         + (_table(srows, ("scenario", "q", "settling time (s)", "max V"))
                            if srows else "")
                         + _figures_html(figs)))
    else:
        sections.append(("Section 7", "<p class='bad'>metrics.json missing</p>"))
    if cosim:
        rows = [(k, v) for k, v in cosim.items() if k != "figure"]
        sections.append(("Co-simulation of the controller and plant FMUs (fmpy)",
                         _table(rows, ("quantity", "value"))
                         + _figures_html([cosim["figure"]] if cosim.get("figure") else [])))
    else:
        sections.append(("Co-simulation", "<p class='bad'>not run (the fmi extra is missing?)</p>"))
    if campaign_dir is not None and (Path(campaign_dir) / "report.json").is_file():
        sections.append(("Monte Carlo campaign of a synthesised design's claims (qpid campaign)",
                         campaign_section(campaign_dir)))
    else:
        sections.append(("Campaign", "<p class='bad'>not run</p>"))
    if wall_time_s is not None:
        sections.append(("Run", _table([("wall time of qpid demo up to this page (s)", wall_time_s)],
                                       ("quantity", "value"))))
    return html_report(sections, "fmu-qpid: what qpid demo ran", out / "report.html")
