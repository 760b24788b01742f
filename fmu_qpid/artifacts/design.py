"""The design artifact: gains, certificate and settings, as JSON ``qpid.design/1``.

A design is what the controller, the simulator and the FMU share: K and P of
Theorem 2 (K = Y X^-1, P = X^-1), q of P_I = q I, the gamma it was certified
or synthesised for, the dilation weights, the B scaling it assumes, the
saturation of Eq. (52)-(53) (or none), whether the integral is on, the spec it
was made for and a certificate summary.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from collections.abc import Sequence
from typing import Any, Mapping

import numpy as np

from fmu_qpid.coordinates import WEIGHTS
from fmu_qpid.artifacts import validate as V
from fmu_qpid.params import DesignSpec, QuadrotorParams, integral_weight, q_vector
from fmu_qpid.artifacts.validate import InputError
from fmu_qpid.errors import QpidError

SCHEMA = "qpid.design/1"
BUILTIN = ("paper-pid", "paper-sat")


class SampleTimeError(QpidError, ValueError):
    """A sample time beyond the safe one, or a design whose sample-time record is
    missing or inconsistent."""


def artifact_json(data: Mapping[str, Any], path: str | Path | None = None) -> str:
    """The JSON text of an artifact (a design's or a baseline's ``to_dict``), indented.

    Parameters
    ----------
    data : mapping
        The artifact's JSON object.
    path : str or Path, optional
        A file to write the text to (with a final newline), replacing an earlier one
        only once the text is complete on disk (:func:`fmu_qpid.atomic.write_text`: a
        failed write leaves it as it was); None writes nothing.

    Returns
    -------
    str
        The JSON text.
    """
    from fmu_qpid.atomic import write_text

    text = json.dumps(data, indent=1, allow_nan=False)   # a design is finite (validated)
    if path is not None:
        write_text(path, text + "\n", "artifact file")
    return text


@dataclass(frozen=True)
class Design:
    """A controller design (Theorem 2 / Eq. 53).

    Attributes
    ----------
    K : array (4, 12), gain on D_r(1/V) zeta; ubar in (N m, N m, m/s^2, N m).
    P : array (12, 12), the implicit Lyapunov matrix of Eq. (27).
    q : P_I = q I of Theorem 2 (sets the integral gain K_I), or 4 numbers, P_I = diag(q).
    gamma : the settling-time parameter, T <= 1/gamma.
    weights : dilation weights r, shape (12,).
    input_scaling : diagonal of B's lower block, (1/Ixx, 1/Iyy, 1, 1/Izz).
    saturation : (V_a, V_b) of Eq. (52), or None.
    integral : whether the integral term of Eq. (30) is on (False: implicit PD).
    spec : the :class:`DesignSpec` (as a dict) the design was made for.
    certificate : summary of the LMI certificate (solver, margins, blocks).
    sample_time : the largest safe zero-order-hold period and how it was found.
    source : the file the design was read from (None if built in or made in memory);
        not part of the design, only of its messages (:attr:`label`).
    """

    name: str
    K: np.ndarray
    P: np.ndarray
    q: float | tuple[float, ...]
    gamma: float
    weights: np.ndarray = field(default_factory=lambda: WEIGHTS.copy())
    input_scaling: np.ndarray = field(default_factory=lambda: QuadrotorParams().input_scaling())
    saturation: tuple[float, float] | None = None
    integral: bool = True
    spec: Mapping[str, Any] = field(default_factory=dict)
    certificate: Mapping[str, Any] = field(default_factory=dict)
    sample_time: Mapping[str, Any] = field(default_factory=dict)
    source: str | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        n, w = 12, "design"
        set_ = object.__setattr__
        set_(self, "name", V.text(self.name, "name", w))
        set_(self, "K", V.matrix(self.K, "K", w, (4, n)))
        set_(self, "P", V.matrix(self.P, "P", w, (n, n)))
        set_(self, "weights", np.array(V.vector(self.weights, "weights", w, n, lo=0.0,
                                                lo_open=True)))
        set_(self, "input_scaling", np.array(V.vector(self.input_scaling, "input_scaling", w, 4,
                                                      lo=0.0, lo_open=True)))
        P, r = self.P, self.weights
        if not np.allclose(P, P.T, rtol=1e-9, atol=0):
            raise InputError(f"{w} 'P' is not symmetric (max |P - P^T| = "
                             f"{np.abs(P - P.T).max():.3g})")
        for label, M in (("P", P), ("P H + H P", P @ np.diag(r) + np.diag(r) @ P)):
            ev = np.linalg.eigvalsh(0.5 * (M + M.T))
            if ev[0] <= 0:
                raise InputError(f"{w} 'P': {label} is not positive definite "
                                 f"(min eigenvalue {ev[0]:.3g})")
        set_(self, "q", integral_weight(self.q, "q", w))
        set_(self, "gamma", V.positive(self.gamma, "gamma", w))
        if self.saturation is not None:
            sat = V.vector(self.saturation, "saturation", w, 2, lo=0.0, lo_open=True)
            if not sat[0] < sat[1]:
                raise V.fail(w, "saturation", self.saturation,
                             "[V_a, V_b] with 0 < V_a < V_b, or null")
            set_(self, "saturation", sat)
        # (a JSON string such as "false" would otherwise switch the integral on)
        set_(self, "integral", V.boolean(self.integral, "integral", w))
        for key in ("spec", "certificate", "sample_time"):
            V.table(getattr(self, key), key, w)
        if self.spec:
            DesignSpec.from_dict(self.spec, where=f"{w} 'spec'")
        if self.sample_time:
            _check_sample_time(self)

    # -- derived --------------------------------------------------------------
    @property
    def q_vec(self) -> np.ndarray:
        """The diagonal of P_I, shape (4,): (q, q, q, q) for a scalar q."""
        return q_vector(self.q)

    @property
    def label(self) -> str:
        """How messages name the design: ``design 'NAME'``, with the file it came from."""
        return f"design {self.name!r}" + (f" (file {self.source!r})" if self.source else "")

    @property
    def B(self) -> np.ndarray:
        """Input matrix of Eq. (24), shape (12, 4)."""
        B = np.zeros((12, 4))
        B[8:, :] = np.diag(self.input_scaling)
        return B

    def design_spec(self) -> DesignSpec:
        """The :class:`DesignSpec` this design was made for (Section 7's if none)."""
        return DesignSpec.from_dict(self.spec) if self.spec else DesignSpec()

    @property
    def safe_dt(self) -> float | None:
        """The frozen-V screen's longest zero-order-hold period over the design's own V
        range, s, or None if not computed (a screen, not a guarantee: only a sampled
        test, :attr:`sampled_test`, backs a period; docs/sample-time.md)."""
        v = self.sample_time.get("safe_dt") if self.sample_time else None
        return None if v is None else float(v)

    @property
    def sampled_test(self) -> dict[str, Any] | None:
        """The record of the design's passed sampled test (``sample_time["tested"]``:
        period ``h`` in s, ``law``, the flights' worst values), or None without one; a
        design is written only with a test that passed, and the loader re-checks it."""
        return (self.sample_time or {}).get("tested")

    def sample_time_label(self, h: float | None = None) -> str:
        """What the stored sample time is, in words: ``"tested sample time <h> s
        (<what tested it>)"``; ``h`` defaults to the sampled test's period if the design
        has one (``sample_time["tested"]``), else :attr:`safe_dt`.

        With the sampled test's record, its period is named with the test's size, and
        another ``h`` is called untested.

        It is the zero-order-hold analysis of the frozen-V loop on Lemma 1's vertices at the
        table's values of V, with the integral state left out (docs/sample-time.md): a
        numerical test, not a guarantee for the sampled loop whose V moves and whose
        integral runs, so every message calls it tested and says how large the test was.
        """
        tested = self.sampled_test
        if tested is not None and (h is None or abs(h - tested["h"]) <= 1e-12 * tested["h"]):
            return f"tested sample time {tested['h']:.4g} s ({tested_words(tested)})"
        if tested is not None:
            screen = "" if self.safe_dt is None else (
                f"; the frozen-V screen's bound is {self.safe_dt:.4g} s")
            return (f"sample time {h:.4g} s: untested (the sampled test was at "
                    f"{tested['h']:.4g} s{screen})")
        return self._frozen_label(self.safe_dt if h is None else h)

    def _frozen_label(self, h: float | None) -> str:
        """The frozen-V screen's wording for the period ``h``, s."""
        if h is None:
            return "no sample time (no table)"
        rows = len((self.sample_time or {}).get("table") or [])
        lo_hi = self.V_range
        where = f" in [{lo_hi[0]:.3g}, {lo_hi[1]:.3g}]" if lo_hi else ""
        return (f"tested sample time {h:.4g} s (frozen-V hold at {rows} values of V{where} on "
                "Lemma 1's 8 vertices, the integral left out, no sampled run; not a guarantee "
                "and no claim: [design] sample_time tests one)")

    @property
    def V_range(self) -> tuple[float, float] | None:
        """The V range of :attr:`safe_dt`: [V_a, V_b] saturated, [V_floor, 1] otherwise."""
        r = self.sample_time.get("V_range") if self.sample_time else None
        return None if r is None else (float(r[0]), float(r[1]))

    @property
    def V_floor(self) -> float | None:
        """The V floor an unsaturated design is flown with: the lower end of the V range
        its safe sample time was computed for (below it no hold period is known to be
        safe; gains ~ V^-r; a spec's ``[design] noise`` sets it, docs/theory/noise.md);
        None for a saturated design or one without a table."""
        if self.saturation is not None or self.V_range is None:
            return None
        return self.V_range[0]

    @property
    def semi_implicit_c(self) -> float | None:
        """c of the semi-implicit law's rule h <= c V (1/1: s per unit V), or None if the
        design was not analysed for it (``sample_time["semi_implicit"]["c"]``)."""
        semi = (self.sample_time or {}).get("semi_implicit")
        return None if not semi else float(semi["c"])

    def safe_dt_for(self, V_lo: float, V_hi: float) -> float:
        """The safe zero-order-hold period (s) of a law whose V inside D_r stays in
        [V_lo, V_hi], from the stored table h*(V) (``sample_time["table"]``).

        The minimum of h*(V) over the rows from the last one at or below V_lo up
        to V_hi (h* grows with V, so the row below V_lo is the conservative
        one); 0.0 when V_lo lies below the table: no hold period is known to be
        safe there (the unsaturated law without a V floor, gains ~ V^-r).

        Raises
        ------
        SampleTimeError
            If the design has no table (it was not analysed).
        """
        table = (self.sample_time or {}).get("table")
        if not table:
            raise SampleTimeError(f"{self.label} has no sample-time table "
                                  "(sample_time.table): no hold period of it was screened; "
                                  "re-certify it with qpid certify --out or qpid design --out")
        return table_safe_dt(table, V_lo, V_hi)

    # -- JSON -----------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The design as its ``qpid.design/1`` JSON object: ``schema``, ``name``, ``K``
        (4 x 12) and ``P`` (12 x 12) as nested lists, ``q``, ``gamma``, ``weights`` (12),
        ``input_scaling`` (4), ``saturation`` ([V_a, V_b] or None), ``integral`` and the
        ``spec``, ``certificate`` and ``sample_time`` tables; ``source`` is not part of
        it. :meth:`from_dict` reads it back."""
        return {
            "schema": SCHEMA,
            "name": self.name,
            "K": self.K.tolist(),
            "P": self.P.tolist(),
            "q": self.q if isinstance(self.q, float) else list(self.q),
            "gamma": self.gamma,
            "weights": self.weights.tolist(),
            "input_scaling": self.input_scaling.tolist(),
            "saturation": None if self.saturation is None else list(self.saturation),
            "integral": self.integral,
            "spec": dict(self.spec),
            "certificate": dict(self.certificate),
            "sample_time": dict(self.sample_time),
        }

    def to_json(self, path: str | Path | None = None) -> str:
        """The design as JSON text (:meth:`to_dict`, :func:`fmu_qpid.artifacts.design.artifact_json`)."""
        return artifact_json(self.to_dict(), path)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "design",
                  source: str | None = None) -> "Design":
        """A design from its JSON object; InputError naming ``where`` (the file), the
        field and the value for anything missing, unknown or of the wrong type.
        ``source`` is the file's path, kept for messages (:attr:`label`)."""
        if not isinstance(data, Mapping):
            raise InputError(f"{where}: expected a JSON object, found {type(data).__name__}")
        schema = data.get("schema")
        if schema != SCHEMA:
            raise InputError(f"{where}: schema = {schema!r}: expected {SCHEMA!r}")
        missing = [k for k in ("K", "P", "q", "gamma") if k not in data]
        if missing:
            raise InputError(f"{where}: missing field(s) {missing}")
        known = ("schema", "name", "K", "P", "q", "gamma", "weights", "input_scaling",
                 "saturation", "integral", "spec", "certificate", "sample_time")
        V.known_keys(data, known, where)
        kw: dict[str, Any] = {k: data[k] for k in known[1:] if k in data}
        kw.setdefault("name", Path(source).stem if source else "design")
        kw["source"] = source
        try:
            return cls(**kw)
        except ValueError as exc:
            msg = str(exc)
            raise InputError(f"{where}: {msg[len('design: '):] if msg.startswith('design: ') else msg}"
                             ) from None


def table_safe_dt(table: Sequence[Sequence[float]], V_lo: float, V_hi: float) -> float:
    """The rule of :meth:`Design.safe_dt_for` on a table of rows [V, h*(V)] (V increasing)."""
    Vs = [row[0] for row in table]
    if V_lo < Vs[0]:
        return 0.0
    start = max(i for i, V in enumerate(Vs) if V <= V_lo)
    return min(h for V, h in table[start:] if V <= max(V_hi, Vs[start]))


def _check_sample_time(design: Design) -> None:
    """The sample-time record is well formed and its safe_dt is its table's value."""
    st = design.sample_time
    where = "design field 'sample_time'"
    table = st.get("table")
    if table is None:
        return          # not analysed: safe_dt_for refuses (a safe_dt alone is not trusted)
    ok = isinstance(table, (list, tuple)) and len(table) > 0 and all(
        isinstance(row, (list, tuple)) and len(row) == 2
        and all(_is_real(v) and math.isfinite(v) and v > 0 for v in row) for row in table)
    if not ok or any(a[0] >= b[0] for a, b in zip(table, table[1:])):
        raise InputError(f"{where}.table = {table!r}; expected rows [V, h] of finite numbers > 0 "
                         "by increasing V")
    rng = st.get("V_range")
    if not (isinstance(rng, (list, tuple)) and len(rng) == 2 and all(map(_is_real, rng))
            and 0 < rng[0] <= rng[1] < math.inf):
        raise InputError(f"{where}.V_range = {rng!r}; expected [V_lo, V_hi] with 0 < V_lo <= V_hi")
    semi = st.get("semi_implicit")
    if semi is not None:
        rows = semi.get("table") if isinstance(semi, Mapping) else None
        ok = isinstance(rows, (list, tuple)) and len(rows) > 0 and all(
            isinstance(row, (list, tuple)) and len(row) == 2
            and all(_is_real(v) and math.isfinite(v) and v > 0 for v in row) for row in rows)
        c = semi.get("c") if isinstance(semi, Mapping) else None
        if not ok or not (_is_real(c) and 0 < c < math.inf):
            raise InputError(f"{where}.semi_implicit = {semi!r}; expected a table of rows "
                             "[V, h] of finite numbers > 0 and c > 0")
        smallest = min(h / V for V, h in rows)
        if abs(smallest - c) > 1e-9 * smallest:
            raise InputError(f"{where}.semi_implicit.c = {c!r} is not its table's smallest "
                             f"h/V = {smallest!r}; the file was edited")
    safe = st.get("safe_dt")
    expected = design.safe_dt_for(*rng)
    if not (_is_real(safe) and abs(safe - expected) <= 1e-9 * expected):
        raise InputError(f"{where}.safe_dt = {safe!r} does not match its table, which gives "
                         f"{expected!r} s over V in {list(rng)}; the file was edited")
    if st.get("tested") is not None:
        _check_tested(design, st["tested"], f"{where}.tested")


#: The level V of the true state (not floored) a sampled run must end below
#: (toolbox.studies.sampled_check): the sampled loop converges practically, to a set that
#: shrinks with h, and no faster than to the V floor, below which the law is linear.
V_END_LEVEL = 0.05


def sampled_end_level(design: Design) -> float:
    """The level a sampled test of ``design`` judges V at the end against: V_END_LEVEL, or
    the design's V floor where that is higher (a floor from ``[design] noise``)."""
    return max(V_END_LEVEL, design.V_floor or 0.0)


#: Keys of ``sample_time["tested"]`` (toolbox.studies.sampled_check.sampled_test) a loader needs.
TESTED_KEYS = ("h", "law", "runs", "horizon", "seed", "integral", "model", "passed",
               "fingerprint", "max_abs", "V_end_max", "V_end_level")


def _check_tested(design: Design, rec: Any, where: str) -> None:
    """The sampled test's record is well formed, passed, is for the law and period the
    spec asks for, within what the runtime accepts, and for the gains the design has."""
    def bad(key: str, expected: str) -> InputError:
        value = rec.get(key) if isinstance(rec, Mapping) else rec
        return InputError(f"{where}{'.' + key if key else ''} = {value!r}; expected {expected}")

    if not isinstance(rec, Mapping):
        raise bad("", "a table (the record of the sampled test)")
    missing = [k for k in TESTED_KEYS if k not in rec]
    if missing:
        raise InputError(f"{where}: missing field(s) {missing}")
    h = rec["h"]
    if not (_is_real(h) and 0 < h < math.inf):
        raise bad("h", "a hold period > 0, s")
    if rec["law"] not in ("semi_implicit", "explicit"):
        raise bad("law", "'semi_implicit' or 'explicit'")
    for key in ("runs", "seed"):
        v = rec[key]
        if not (isinstance(v, int) and not isinstance(v, bool) and v >= (1 if key == "runs" else 0)):
            raise bad(key, "an integer >= 1" if key == "runs" else "an integer >= 0")
    for key in ("horizon", "V_end_max", "V_end_level"):
        if not (_is_real(rec[key]) and 0 <= rec[key] < math.inf):
            raise bad(key, "a finite number >= 0")
    if rec["integral"] is not True or rec["model"] != "paper":
        raise bad("integral" if rec["integral"] is not True else "model",
                  "the integral on (true) on model 'paper' (the runs the record speaks of)")
    ma = rec["max_abs"]
    if not (isinstance(ma, Mapping) and all(_is_real(v) and 0 <= v < math.inf
                                            for v in ma.values())):
        raise bad("max_abs", "a table of finite numbers >= 0")
    if rec["passed"] is not True or rec["V_end_max"] > rec["V_end_level"]:
        raise bad("passed", "true with V_end_max <= V_end_level (a design is written only "
                  "when its sampled test passed)")
    if rec["V_end_level"] > sampled_end_level(design) * (1 + 1e-12):
        raise bad("V_end_level", f"at most {sampled_end_level(design)!r} (the larger of "
                  f"{V_END_LEVEL:g} and the design's V floor); the file was edited")
    spec = design.spec.get("design", {}) if design.spec else {}
    rb = rec.get("rigid_body")
    if rb is not None:
        # the same starts on the rigid body, for a spec that asks for it (sampled_check)
        if not spec.get("rigid_body"):
            raise bad("rigid_body", "no such record: the spec does not ask for the rigid body")
        rb_ma = rb.get("max_abs") if isinstance(rb, Mapping) else None
        if not (isinstance(rb, Mapping) and rb.get("model") == "rigid_body"
                and rb.get("passed") is True and isinstance(rb_ma, Mapping)
                and all(_is_real(v) and 0 <= v < math.inf for v in rb_ma.values())
                and _is_real(rb.get("V_end_max"))
                and 0 <= rb["V_end_max"] <= rec["V_end_level"]):
            raise bad("rigid_body", "a passed flight on model 'rigid_body' (model, passed "
                      "true, max_abs of finite numbers, V_end_max <= V_end_level)")
    if rec.get("noise") is not None:
        _check_noisy(design, rec["noise"], spec, f"{where}.noise")
    if spec.get("sample_time") != h or spec.get("law") != rec["law"]:
        raise InputError(f"{where}: h = {h!r}, law = {rec['law']!r} are not the spec's "
                         f"[design] sample_time = {spec.get('sample_time')!r}, law = "
                         f"{spec.get('law')!r}; the file was edited")
    if rec["law"] == "explicit":
        limit = design.safe_dt_for(*design.V_range)       # (V_range checked above)
        if h > limit * (1 + 1e-9):
            raise InputError(f"{where}.h = {h!r} s is above the {limit!r} s the runtime "
                             "accepts for the explicit law; the file was edited")
    elif design.semi_implicit_c is None:
        raise InputError(f"{where}: law 'semi_implicit' without sample_time.semi_implicit")
    if rec["fingerprint"] != gains_fingerprint(design):
        raise InputError(f"{where}.fingerprint does not match the design's K, P, q, gamma, "
                         "weights, input scaling, saturation, integral and spec: they were "
                         "changed after the sampled test; run qpid design again")


def _check_noisy(design: Design, rec: Any, spec: Mapping[str, Any], where: str) -> None:
    """The noisy flights of a sampled test (``sample_time["tested"]["noise"]``): for a spec
    with ``[design] noise``, passed on Eq. (17) and, where the test flew it, the rigid body,
    each below the V_claim of the certificate's noise record (which the certificate check
    recomputes); and so are its bias flights (``["bias"]``, in records written from
    2026-12-24 on; older records have none and claim uniform noise only)."""
    claim = ((design.certificate or {}).get("noise") or {}).get("V_claim")
    if not spec.get("noise") or not _is_real(claim):
        raise InputError(f"{where}: no such record: the spec has no [design] noise bound or "
                         "the certificate no noise record with V_claim")
    want = ["paper"] + (["rigid_body"] if spec.get("rigid_body") else [])
    flights = rec.get("flights") if isinstance(rec, Mapping) else None
    if not (isinstance(flights, Mapping) and sorted(flights) == sorted(want)
            and rec.get("passed") is True and rec.get("V_claim") == claim):
        raise InputError(f"{where} = {rec!r}; expected a passed record with V_claim = "
                         f"{claim!r} (the certificate's) and flights {want}")
    _check_noisy_flights(flights, claim, where)
    if "bias" in rec:
        bias = rec["bias"]
        flights = bias.get("flights") if isinstance(bias, Mapping) else None
        if not (isinstance(flights, Mapping) and sorted(flights) == sorted(want)
                and bias.get("passed") is True):
            raise InputError(f"{where}.bias = {bias!r}; expected a passed record with "
                             f"flights {want}")
        _check_noisy_flights(flights, claim, f"{where}.bias")


def _check_noisy_flights(flights: Mapping[str, Any], claim: float, where: str) -> None:
    """Each noisy flight passed, with finite worst values and V below ``claim`` (V_claim)."""
    for model, f in flights.items():
        ma = f.get("max_abs") if isinstance(f, Mapping) else None
        vs = f.get("V_max_settled_max") if isinstance(f, Mapping) else None
        if not (isinstance(f, Mapping) and f.get("passed") is True and isinstance(ma, Mapping)
                and all(_is_real(v) and 0 <= v < math.inf for v in ma.values())
                and _is_real(vs) and 0 <= vs <= claim):
            raise InputError(f"{where}.flights.{model} = {f!r}; expected a passed flight "
                             f"(max_abs of finite numbers, 0 <= V_max_settled_max <= V_claim "
                             f"= {claim!r})")


def tested_words(rec: Mapping[str, Any]) -> str:
    """A sampled test's record (``sample_time["tested"]``) in words: law, integral, runs
    and their horizon, model, plants, disturbance, and that it is not a proof."""
    law = str(rec["law"]).replace("_", "-")
    plants = (" at the corners of [uncertainty]"
              if str(rec.get("plants", "")).startswith("the corners") else "")
    models = "Eq. (17) and the rigid body" if rec.get("rigid_body") else "Eq. (17)"
    noise = rec.get("noise") or {}
    noisy = ((", again with measurement noise uniform in [design] noise"
              + (" and again with a constant bias at a corner of it"
                 if (noise.get("bias") or {}).get("passed") else ""))
             if noise.get("passed") else "")
    return (f"{law}, integral {'on' if rec.get('integral', True) else 'off'}, {rec['runs']} "
            f"sampled runs of {rec['horizon']:.3g} s on {models}{plants} from the certified "
            f"set's boundary, d at its bound{noisy}; not a proof")


def gains_fingerprint(design: Design) -> str:
    """A hash of what a sampled run of ``design`` depends on: K, P, q, gamma, the weights,
    the input scaling, the saturation, the integral switch and the spec (not its name,
    certificate or sample-time record); ``sample_time["tested"]`` keeps it, so a record
    whose gains were changed after the test is refused."""
    import hashlib

    h = hashlib.sha256()
    for a in (design.K, design.P, design.weights, design.input_scaling):
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    h.update(json.dumps([design.q, design.gamma, design.saturation, design.integral,
                         design.spec], sort_keys=True, default=float).encode())
    return h.hexdigest()[:32]


def _is_real(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def builtin_path(name: str) -> Path:
    """The path of a built-in design's JSON file, ``fmu_qpid/designs/<name>.json`` (package
    data); whether it exists is not checked."""
    return Path(str(resources.files("fmu_qpid") / "designs" / f"{name}.json"))
