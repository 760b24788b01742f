"""The largest safe zero-order-hold period of a design, as a function of V.

h*(V) is the largest hold period under which the frozen-V closed loop
A_i + B K D_r(1/V) stays stable (spectral radius < 1) on every vertex of Lemma 1;
a design stores it on a grid of V (``sample_time["table"]``, computed here with scipy)
so that the runtime finds the safe period of any configuration without scipy
(:meth:`fmu_qpid.artifacts.design.Design.safe_dt_for`), and :func:`verify_sample_time`
confirms each stored row for the K in force. A frozen-V analysis, not a proof.

Derivation and limits: docs/sample-time.md ("The safe sample time of a design").
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import scipy.linalg

from fmu_qpid.coordinates import dilation
from fmu_qpid.artifacts.certificate import CheckedDesign, check_certificate
from fmu_qpid.artifacts.design import Design, SampleTimeError, table_safe_dt
from fmu_qpid.embedding import hover_matrix, vertices

from toolbox.threads import single_threaded

#: The V grid of the stored table (4 points a decade), joined with the ends of
#: the design's own V range.
TABLE_GRID = tuple(float(v) for v in np.geomspace(1e-3, 1.0, 13))
#: Relative accuracy of each h*(V) (bisection).
REL_TOL = 1e-3
#: A stored h*(V) is the largest stable period to this: stable at h, not at h (1 + AGREEMENT)
#: on some vertex (20 bisection tolerances).
AGREEMENT = 2e-2
METHOD = ("ZOH of A_i + B K D_r(1/V) on Lemma 1's vertices, spectral radius < 1; "
          "h*(V) tabulated over V, the integral state left out")


def _zoh(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = scipy.linalg.expm(M * h)
    return E[:n, :n], E[:n, n:]


def spectral_radius(A: np.ndarray, B: np.ndarray, KV: np.ndarray, h: float) -> float:
    """Spectral radius of Phi(h) + Gamma(h) KV, the held loop over one period h (s)."""
    Phi, Gam = _zoh(A, B, h)
    return float(np.abs(np.linalg.eigvals(Phi + Gam @ KV)).max())


#: Below this hold period (s) a loop that is unstable under every longer hold counts as
#: having no safe one (a loop that is not asymptotically stable, e.g. K = 0).
H_MIN = 1e-9


def _start_h(rate: float) -> float:
    """The first h (s) to try: a hundredth of the fastest mode's time constant (1 s when
    the loop has no mode at all, e.g. K = 0 on the chains of integrators)."""
    return 0.01 / rate if rate > 0 else 1.0


def _largest_stable_h(radius, h0: float, rel_tol: float) -> float:
    """The largest h (s) with radius(h) < 1: scan up by 1.5 from h0, then bisect.

    h0 is lowered tenfold until it is stable; 0.0 when no h >= H_MIN is (no hold is
    safe: the loop is not asymptotically stable, or only at absurdly short periods)."""
    lo = h0
    while radius(lo) >= 1:
        lo *= 0.1
        if lo < H_MIN:
            return 0.0
    hi = lo
    while radius(hi) < 1:
        lo, hi = hi, hi * 1.5
        if hi > 100:
            return lo
    while hi - lo > rel_tol * lo:
        mid = 0.5 * (lo + hi)
        if radius(mid) < 1:
            lo = mid
        else:
            hi = mid
    return lo


def frozen_safe_dt(design: Design, V: float, rel_tol: float = REL_TOL) -> dict:
    """h*(V): the safe hold period at a frozen V, over the vertices (explicit law).

    Returns ``{"V", "safe_dt" (s), "vertex" (binding, 1-based), "fastest_mode" (1/s)}``.
    """
    A_list = vertices(design.design_spec())
    B = design.B
    KV = design.K @ dilation(1.0 / V, design.weights)
    best, binding, fastest = math.inf, None, 0.0
    for i, A in enumerate(A_list, 1):
        rate = float(np.abs(np.linalg.eigvals(A + B @ KV)).max())
        fastest = max(fastest, rate)
        h = _largest_stable_h(lambda h: spectral_radius(A, B, KV, h), _start_h(rate), rel_tol)
        if h < best:
            best, binding = h, i
    return {"V": float(V), "safe_dt": float(best), "vertex": binding, "fastest_mode": fastest}


def semi_implicit_radius(A: np.ndarray, B: np.ndarray, KV: np.ndarray, A0: np.ndarray,
                         h: float) -> float:
    """Spectral radius of the held loop of the semi-implicit law over one period h (s):
    zeta_{k+1} = (Phi(h) + Gamma(h) K_h (I - h (A_0 + B K_h))^-1) zeta_k, K_h = KV, the
    plant A (a vertex), the law built on the hover model A_0."""
    Phi, Gam = _zoh(A, B, h)
    n = A.shape[0]
    M = np.linalg.solve(np.eye(n) - h * (A0 + B @ KV), np.eye(n))
    return float(np.abs(np.linalg.eigvals(Phi + Gam @ KV @ M)).max())


def semi_implicit_safe_dt(design: Design, V: float, rel_tol: float = REL_TOL) -> dict:
    """h*(V) of the semi-implicit law at a frozen V: over the vertices, and for the hover
    plant alone (which depends on h/V only, by homogeneity).

    Returns ``{"V", "safe_dt" (s, vertices), "vertex" (binding), "hover_safe_dt" (s)}``.
    """
    spec = design.design_spec()
    A0 = hover_matrix(spec)
    B = design.B
    KV = design.K @ dilation(1.0 / V, design.weights)
    rate = float(np.abs(np.linalg.eigvals(A0 + B @ KV)).max())
    best, binding = math.inf, None
    for i, A in enumerate(vertices(spec), 1):
        h = _largest_stable_h(lambda h: semi_implicit_radius(A, B, KV, A0, h), _start_h(rate),
                              rel_tol)
        if h < best:
            best, binding = h, i
    hover = _largest_stable_h(lambda h: semi_implicit_radius(A0, B, KV, A0, h),
                              _start_h(rate), rel_tol)
    return {"V": float(V), "safe_dt": float(best), "vertex": binding,
            "hover_safe_dt": float(hover)}


SEMI_METHOD = ("ZOH of the semi-implicit law K_h (I - h (A_0 + B K_h))^-1, K_h = K D_r(1/V), "
               "built on the hover model A_0, on Lemma 1's vertices; spectral radius < 1; "
               "c = min over V of h*(V)/V; the integral state left out")


def semi_implicit_record(design: Design, grid: tuple[float, ...]) -> dict:
    """The ``sample_time["semi_implicit"]`` record: h*(V) tabulated over ``grid``, the
    constant c of h <= c V (the smallest h*(V)/V, vertices) and c of the hover plant."""
    rows = [semi_implicit_safe_dt(design, V) for V in grid]
    ratio = [r["safe_dt"] / r["V"] for r in rows]
    k = int(np.argmin(ratio))
    return {"c": float(ratio[k]),
            "c_hover": float(min(r["hover_safe_dt"] / r["V"] for r in rows)),
            "binding": {"vertex": rows[k]["vertex"], "V": rows[k]["V"]},
            "table": [[r["V"], r["safe_dt"]] for r in rows], "method": SEMI_METHOD}


def safe_sample_time(design: Design, V_range: tuple[float, float],
                     grid: tuple[float, ...] = TABLE_GRID, rel_tol: float = REL_TOL) -> dict:
    """The ``sample_time`` record of a design: h*(V) tabulated, and the safe period
    of the design's own V range (``[V_a, V_b]`` saturated, ``[V_floor, 1]`` otherwise).

    Returns a dict for ``Design.sample_time``: ``safe_dt`` (s, the table's
    value for ``V_range``), ``V_range``, ``table`` (rows [V, h*(V)] by
    increasing V), ``binding`` (vertex, V), ``fastest_mode`` (1/s, at the
    smallest V of the range) and ``method``.
    """
    lo, hi = float(V_range[0]), float(V_range[1])
    if not (0 < lo <= hi and math.isfinite(hi)):
        raise ValueError(f"V_range = {V_range!r}; expected 0 < V_lo <= V_hi")
    Vs = sorted(set(grid) | {lo, hi})
    with single_threaded():
        rows = [frozen_safe_dt(design, V, rel_tol) for V in Vs]
        semi = semi_implicit_record(design, tuple(Vs))
    table = [[r["V"], r["safe_dt"]] for r in rows]
    record = {"table": table, "V_range": [lo, hi], "method": METHOD}
    safe = table_safe_dt(table, lo, hi)
    inside = [r for r in rows if lo <= r["V"] <= hi]
    bind = min(inside, key=lambda r: r["safe_dt"])
    return {"safe_dt": safe, **record, "binding": {"vertex": bind["vertex"], "V": bind["V"]},
            "fastest_mode": max(r["fastest_mode"] for r in inside),
            "semi_implicit": semi}


def _row_radius(design: Design, semi: bool) -> Callable[[np.ndarray, float, float], float]:
    """radius(A, V, h): the spectral radius of the held loop over one period h (s) at the
    frozen V on the plant A, explicit (:func:`spectral_radius`) or semi-implicit
    (:func:`semi_implicit_radius`, built on the hover model) law of the K in force."""
    A0 = hover_matrix(design.design_spec())

    def radius(A: np.ndarray, V: float, h: float) -> float:
        KV = design.K @ dilation(1.0 / V, design.weights)
        if semi:
            return semi_implicit_radius(A, design.B, KV, A0, h)
        return spectral_radius(A, design.B, KV, h)
    return radius


def _check_rows(design: Design, rows, semi: bool, table: str, analysis: str) -> None:
    """Confirm each stored row [V, h] of ``table`` for the K in force: stable at h on
    every vertex, and unstable at h (1 + AGREEMENT) on some vertex (the row is h*(V) to
    AGREEMENT, not merely some stable period); SampleTimeError naming the first row that
    is not, with its V, h and the radius found."""
    radius = _row_radius(design, semi)
    A_list = vertices(design.design_spec())
    for k, (V, h) in enumerate(rows, 1):
        at = f"its {table} gives h*({V:.4g}) = {h:.6g} s (row {k} of {len(rows)})"
        radii = [radius(A, V, h) for A in A_list]
        worst = int(np.argmax(radii))
        if not radii[worst] < 1:       # (not '>= 1': a NaN radius is no confirmation)
            raise SampleTimeError(
                f"{design.label}: {at}, but the {analysis} of its K finds spectral radius "
                f"{radii[worst]:.6g} >= 1 at that V and h on vertex {worst + 1}: the held loop "
                "is unstable there - the table or K was changed after it was computed")
        longer = h * (1 + AGREEMENT)
        beyond = []
        for i in np.argsort(radii)[::-1]:          # the closest to 1 crosses first, as a rule
            beyond.append(radius(A_list[i], V, longer))
            if beyond[-1] >= 1:
                break
        else:
            raise SampleTimeError(
                f"{design.label}: {at}, but the {analysis} of its K is still stable at "
                f"{longer:.6g} s (h + {AGREEMENT:.0%}; largest spectral radius over the vertices "
                f"{np.max(beyond):.6g} < 1): the row is not the largest stable period of this K "
                "- the table or K was changed after it was computed")


def verify_sample_time(design: Design) -> None:
    """Confirm the design's stored h*(V) tables for its K (scipy); raise SampleTimeError
    if a row does not hold, the table is missing, or the stored ``safe_dt`` (``c``) is
    not the table's value for the stored ``V_range`` (smallest h/V).

    Each row [V, h] asserts that h is the largest safe hold period at that frozen V; it
    is confirmed at its own V and h, two spectral radii per vertex, without a search:

    - *stable at h* (the soundness of what is flown): the held loop's spectral radius
      is < 1 on every vertex of Lemma 1 (:func:`spectral_radius`, or
      :func:`semi_implicit_radius` for ``sample_time["semi_implicit"]``);
    - *the largest, to* :data:`AGREEMENT`: at h (1 + AGREEMENT) the radius is >= 1 on
      some vertex. A table whose h lie below the truth is safe but stale, and is refused
      too: it is no longer the analysis of the K in force (the semi-implicit c also sets
      that law's V floor h/c, so a stale c changes the law flown), and it is what a K
      changed after the table was computed looks like when the change lengthens h*
      (a K x 0.5). A changed K whose h* moves by less than AGREEMENT either way is not
      caught here; its certificate is, against P
      (:func:`fmu_qpid.artifacts.certificate.certificate_problem`), and a K that still passes both
      is a certified K whose table holds for it.

    Stored h* were found by a search whose bisected end is stable with a radius below
    1 by ~1e-4 (the shipped designs: 1 - radius >= 4e-6), far above the round-off of
    one 16 x 16 expm and a 12 x 12 eigenvalue problem (~1e-13); the step to
    h (1 + AGREEMENT) is ~20 bisection tolerances, so neither test depends on the
    machine. Like the search, the check is at the row's h: stability at every shorter
    period is not proved (the search did not prove it either). Where a row is refused,
    :func:`flyable` with ``recompute`` searches the table afresh.
    """
    st = design.sample_time or {}
    if not st.get("table"):
        raise SampleTimeError(f"{design.label} has no sample-time table "
                              "(sample_time.table); re-certify it with qpid certify --out")
    design.safe_dt_for(*st["V_range"])    # (stored safe_dt against the table: the design checks)
    semi = st.get("semi_implicit")
    with single_threaded():
        _check_rows(design, st["table"], False, "sample-time table", "zero-order-hold analysis")
        if semi is not None:
            _check_rows(design, semi["table"], True, "semi-implicit table", "analysis")
    if semi is not None:
        c = min(h / V for V, h in semi["table"])
        if abs(c - semi["c"]) > 1e-9 * c:
            raise SampleTimeError(f"{design.label}: sample_time.semi_implicit.c = "
                                  f"{semi['c']!r} is not its table's smallest h*(V)/V = {c!r}")


def flyable(design: Design | CheckedDesign, *, recompute: bool | None = None) -> CheckedDesign:
    """The design checked, with sample-time tables that hold for its K: the stored ones,
    verified (:func:`verify_sample_time`); or, with ``recompute`` (a design flown
    uncertified on purpose, whose K and tables may no longer match), tables computed
    here, the stored ``V_range`` kept.

    Parameters
    ----------
    design : CheckedDesign or Design
        A Design has its certificate checked first
        (:func:`fmu_qpid.artifacts.certificate.check_certificate`); a CheckedDesign whose
        tables were confirmed is returned as it is (no check again).
    recompute : bool, optional
        Default: recompute for a design whose certificate does not hold.

    Returns
    -------
    CheckedDesign
        ``sample_time`` "stored" or "recomputed".
    """
    checked = design if isinstance(design, CheckedDesign) else check_certificate(design)
    design = checked.intact()
    if checked.sample_time is not None:
        return checked
    recompute = not checked.certified if recompute is None else recompute
    try:
        verify_sample_time(design)
        return checked._with_sample_time(design, "stored")
    except SampleTimeError:
        if not recompute:
            raise
    V_range = design.V_range or (design.saturation or (TABLE_GRID[0], 1.0))
    st = safe_sample_time(design, V_range)
    unstable = sorted({V for V, h in st["table"] + st["semi_implicit"]["table"] if h <= 0})
    if unstable:
        flown = [V for V in unstable if V_range[0] <= V <= V_range[1]]
        where = (f"V = {flown[0]:.4g} of its V range {list(V_range)}" if flown else
                 f"V = {unstable[0]:.4g} of its sample-time table (rows from V = "
                 f"{st['table'][0][0]:g}; every row must hold)")
        raise SampleTimeError(
            f"{design.label}: no hold period is stable for its K at {where} (the zero-order-hold "
            f"analysis finds the loop unstable for every h >= {H_MIN:g} s on some vertex): it "
            "cannot be flown sampled, certified or not")
    return checked._with_sample_time(replace(design, sample_time={
        **st, "method": st["method"] + "; recomputed for an uncertified design"}), "recomputed")
