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

from fmu_qpid.artifacts.validate import finite_json
from fmu_qpid.atomic import write_text

from toolbox.studies.plots import save_figure

__all__ = ["campaign_figures", "write_campaign_report", "html_report", "figure_data_uri"]


def _fig(w: float = 6.5, h: float = 3.2) -> tuple[Figure, Any]:
    fig = Figure(figsize=(w, h), layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots()


def holding_side_bins(values: np.ndarray, bound: float, n: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """Counts and edges of a histogram of ``values`` against a claim ``value <= bound``:
    ``bound`` is an edge and every bin is closed on the right, (e_k, e_k+1], so a value
    equal to the bound counts in the bin just below it, on the side where the claim holds.

    Returns
    -------
    counts : ndarray (m,), int
    edges : ndarray (m + 1,), increasing, ``bound`` among them
    """
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    lo, hi = (min(float(v.min()), bound), max(float(v.max()), bound)) if v.size else (bound, bound)
    w = (hi - lo) / n if hi > lo else max(abs(bound), 1.0) * 1e-3
    k = np.ceil((v - bound) / w).astype(int) - 1        # v in (e_k, e_k+1], e_k = bound + k w
    k_min = min(int(k.min()) if v.size else -1, -1)
    k_max = max(int(k.max()) if v.size else 0, 0)
    edges = bound + w * np.arange(k_min, k_max + 2)
    idx = k - k_min
    return np.bincount(idx, minlength=len(edges) - 1), edges


def campaign_figures(cfg, R: Mapping[str, np.ndarray], out_dir: str | Path) -> list[Path]:
    """Histograms of every claim's measured value against its bound, and settling times.

    Writes ``hist-<claim>.png`` (value / bound, 1 = the bound) and
    ``settling.png`` (settling time against Vbar(0)/gamma, run by run).
    """
    from toolbox.studies.campaign import evaluate_claims
    from toolbox.design.claims import design_claims

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ev = evaluate_claims(cfg, design_claims(cfg.design_obj()), R)
    paths = []
    for name, e in ev.items():
        m = np.asarray(e["margin"], dtype=float)
        ok = np.isfinite(m)
        # a run the claim's own test lets hold (within its tolerance: 1 + 4e-16 of a bound
        # the sampling meets exactly) is drawn at the bound, not past it
        m = np.where(np.asarray(e["violated"], dtype=bool)[ok], m[ok], np.minimum(m[ok], 0.0))
        fig, ax = _fig()
        # bins closed on the right with an edge at the bound: a run exactly at it (the
        # decrease is 0 at t = 0 of every run) is drawn on the side where the claim holds
        if e["kind"] == "decrease":
            ax.stairs(*holding_side_bins(m, 0.0), fill=True, color="C0")
            ax.axvline(0.0, color="C3", ls="--", label="claimed: <= 0")
            ax.set_xlabel("max of Vbar(t) - (Vbar(0) - gamma t) over the run")
        else:
            ax.stairs(*holding_side_bins(m + 1.0, 1.0), fill=True, color="C0")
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
    write_text(out / "report.json", finite_json(doc, indent=1, default=_json) + "\n", "report")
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


def _figures_html(paths: Sequence[str | Path], captions: Sequence[str]) -> str:
    """The figures inline, each with its caption (what it shows) and its file name."""
    out = []
    for p, cap in zip(paths, captions, strict=True):
        p = Path(p)
        if not p.is_file():
            continue
        out.append(f"<figure><img alt='{html.escape(p.name)}' src='{figure_data_uri(p)}'>"
                   f"<figcaption>{html.escape(cap)} <code>{html.escape(p.name)}</code>"
                   f"</figcaption></figure>")
    return "".join(out)


def _campaign_caption(fname: str, rep: Mapping[str, Any]) -> str:
    """What a figure of :func:`campaign_figures` shows, from its file name."""
    n = rep.get("n")
    if Path(fname).name == "settling.png":
        return (f"Settling time of each of the {n} runs against Theorem 2's bound Vbar(0)/gamma "
                "(dashed: T = bound; below it the claim holds; crosses: not settled by the "
                "horizon).")
    for name, c in rep.get("claims", {}).items():
        if Path(fname).name == f"hist-{name.replace(':', '_').replace(',', '_')}.png":
            if c["kind"] == "decrease":
                return (f"Claim {name} (block {c['block']}): histogram over the {n} runs of the "
                        "largest excess of Vbar(t) over Theorem 2's line Vbar(0) - gamma t; "
                        "claimed <= 0 (dashed). Bins end at 0, so the bar of runs at exactly 0 "
                        "(every run starts there) is left of the line, where the claim holds; "
                        "a run within the claim's tolerance of 0 is drawn at 0.")
            return (f"Claim {name} (block {c['block']}): histogram over the {n} runs of "
                    f"{c['what']} divided by its bound; the claim is <= 1 (dashed), a run at "
                    "the bound (or within the claim's tolerance of it) is counted left of it.")
    return Path(fname).name


def campaign_section(campaign_dir: str | Path) -> str:
    """The HTML of a campaign's report.json and figures."""
    d = Path(campaign_dir)
    rep = json.loads((d / "report.json").read_text())
    head = [("design", rep["design"]), ("runs", rep["n"]), ("seed", rep["seed"]),
            ("controller", rep["controller"]), ("plant", rep["plant"]),
            ("dt (s)", rep["dt"]), ("frozen-V bound of the law (s)", rep["safe_dt"]),
            ("horizon (s)", rep["t_end"]),
            ("covered by the design's sampled test", rep["covered"]),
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
            + _figures_html(figs, [_campaign_caption(f, rep) for f in rep.get("figures", [])]))


def _synthesis_html(syn: Mapping[str, Any], verify: Sequence[Mapping[str, Any]] | None) -> str:
    """The synthesised design: its spec, gamma, safe sample times and verify's verdict."""
    spec = syn.get("spec") or {}
    rows = [(f"[{sec}] {k}", v) for sec in ("params", "constraints", "design")
            for k, v in (spec.get(sec) or {}).items()]
    doc = next((d for d in verify or () if d.get("design") == syn.get("design")), None)
    if doc is None:
        verdict = "not run"
    elif doc["ok"]:
        verdict = f"every claim holds ({len(doc.get('claims', []))} claims)"
    else:
        verdict = "claims that do not hold: " + ", ".join(str(f) for f in doc.get("failed", []))
    g = syn.get("gamma")
    head = [("design", syn.get("design")), ("file", syn.get("file")),
            ("gamma_max", syn.get("gamma_max")), ("back-off", syn.get("backoff")),
            ("gamma (used)", g), ("settling bound 1/gamma (s)", 1 / g if g else None),
            ("binding blocks", ", ".join(syn.get("binding") or []) or None),
            ("min margin", syn.get("min_margin")),
            ("frozen-V bound, explicit law (s)", syn.get("safe_dt")),
            ("over V in", syn.get("V_range")),
            ("semi-implicit law: c (s per unit V, h <= c V)", syn.get("semi_implicit_c")),
            ("qpid verify", verdict)]
    return (_table(head, ("quantity", "value"))
            + "<p>Its spec (the design's own record of it):</p>"
            + _table(rows, ("key", "value")))


def demo_report(out_dir: str | Path, *, certificate: Mapping[str, Any] | None = None,
                cosim: Mapping[str, Any] | None = None, campaign_dir: str | Path | None = None,
                verify: Sequence[Mapping[str, Any]] | None = None,
                synthesis: Mapping[str, Any] | None = None,
                wall_time_s: float | None = None) -> Path:
    """``out_dir/report.html``: what ``qpid demo`` ran, every number from this run.

    Sections: the certification of ``paper-pid``, the design the demo synthesises
    (``synthesis``: its spec, gamma, safe sample times and ``qpid verify``'s
    verdict on it), the casadi verification of the designs (``qpid verify``
    reports), the Section 7 claims (why each "no") and figures (``metrics.json``,
    ``figNN.png``), the co-simulation of the two FMUs against the in-process loop,
    and the campaign. Every figure has a caption saying what it shows. A part the
    demo did not produce is reported as missing, not left out silently.
    """
    from toolbox.studies.plots import figure_caption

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
                ("frozen-V bound (s)", c.get("safe_dt")),
                ("V(sigma_0), its bound", [init.get("V0"), init.get("bound")])]
        sections.append(("Certification of the paper's first gain (Eq. 29, numpy re-check)",
                         _table(head, ("quantity", "value"))
                         + _table(blocks, ("block", "holds", "margin"))))
    else:
        sections.append(("Certification", "<p class='bad'>not run</p>"))
    if synthesis:
        sections.append((f"The design synthesised from {synthesis.get('spec_file', 'its spec')} "
                         "(Theorem 2)", _synthesis_html(synthesis, verify)))
    else:
        sections.append(("Synthesis", "<p class='bad'>not run</p>"))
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
        rows = [(k, c["paper"], c["measured"], c["holds"], c.get("why", ""))
                for k, c in m.get("claims", {}).items()]
        figs = sorted(out.glob("fig[0-9][0-9].png"), key=lambda p: p.name)
        sens = m.get("q_sensitivity", {})
        srows = [(name, q, v.get("settling_time"), v.get("V_max"))
                 for name, qs in sens.items() for q, v in qs.items()]
        sections.append(("Section 7: the paper's claims (metrics.json)",
                         _table(rows, ("claim", "paper", "measured", "holds",
                                       "why not (REPRODUCTION.md has the evidence)"))
                         + (_table(srows, ("scenario", "q", "settling time (s)", "max V"))
                            if srows else "")
                         + _figures_html(figs, [figure_caption(int(p.stem[3:])) for p in figs])))
    else:
        sections.append(("Section 7", "<p class='bad'>metrics.json missing</p>"))
    if cosim:
        rows = [(k, v) for k, v in cosim.items() if k != "figure"]
        cap = (f"{cosim.get('controller')} with {cosim.get('plant')} over fmpy (solid) and the "
               "in-process sampled loop of the same controller and plant (dashed) at "
               f"dt = {_fmt(cosim.get('dt'))} s: x, y, z, psi and V, which coincide; the last "
               "panel is their difference (in-process minus co-simulation), largest "
               f"|state difference| {_fmt(cosim.get('max_state_difference'))}.")
        sections.append(("Co-simulation of the controller and plant FMUs (fmpy)",
                         _table(rows, ("quantity", "value"))
                         + (_figures_html([cosim["figure"]], [cap]) if cosim.get("figure")
                            else "")))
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
