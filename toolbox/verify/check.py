"""``qpid verify``: an independent route from the equations to each claim of a design.

Two parts, both on the casadi graph of :mod:`toolbox.compiled.symbolic`: the graph
against the runtime (:func:`symbolic_checks`: V of Eq. (27), dQ/dV, dV/dzeta, the
homogeneity identities of Section 5, the controller step), and each claim of
:mod:`toolbox.design.claims` by optimisation over the certified set with IPOPT from
seeded starts (:func:`claim_checks`; decrease (a) on the vertex models and, as findings,
on Eq. (17) and the rigid body (a claim for a design that asks for it); state bounds
(c)/(d); thrust, rotors and torques (e); the initial set (f)), each beside its exact
reference and judged by counterexamples only (:func:`judge`). The parametrisation of the
set and each search: docs/verify.md.
"""

from __future__ import annotations

import json
import math
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg

from fmu_qpid.controller import ImplicitPID
from fmu_qpid.coordinates import sigma_to_zeta
from fmu_qpid.artifacts.design import Design
from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid.artifacts.validate import jsonable
from fmu_qpid.homogeneous import solve_V
from fmu_qpid.params import SECTION7_SIGMA0, STATE_NAMES, TORQUE_INDICES, TORQUE_NAMES, DesignSpec

from toolbox.compiled import symbolic as sym
from toolbox.design.claims import Claim, design_claims
from fmu_qpid.embedding import S, vertex_pairs, vertices

#: Tolerances of part 1 (the issue's): V nodes against solve_V, relative;
#: dV/dzeta against finite differences, relative; the step graph, relative;
#: dQ/dV by AD against its closed form, relative.
TOL_V = 1e-10
TOL_DV_FD = 1e-6
TOL_STEP = 1e-10
TOL_QV = 1e-12
#: Homogeneity identities: ulps allowed (exact ones are 0 ulps in practice).
TOL_ULPS = 4
#: The rule every claim of part 2 is judged by (:func:`judge`): a claim fails only on a
#: counterexample, a value above its bound (found by the search, or exact) by more than
#: the round-off of computing it. A search that stops short of an exact reference is a
#: note about the search; one that exceeds it beyond both round-offs contradicts the
#: reference (or the search): the report names it apart from a failed claim.
#: ROUNDOFF: p(n) eps with p(n) = n = 12, the backward error of a 12-term dot product
#: and of LAPACK's Cholesky-based symmetric (pencil) solvers, relative to the scale of
#: the quantity (the sum of the magnitudes of its terms, or its condition number).
ROUNDOFF = 12 * np.finfo(float).eps
#: IPOPT's convergence tolerance (``ipopt.tol``): a search that converged is within
#: about this, relative to the scale of its objective, of a local maximum; a search
#: further below an exact maximum than that (plus the round-offs) gets a note.
IPOPT_TOL = 1e-10
#: Smallest V searched on the nonlinear plants (V = 0 is zeta = 0).
V_MIN = 1e-4
#: Default multistart: random starts per search, base seed. The searches on the
#: nonlinear plants are not concave and get NONLINEAR_FACTOR times as many (with 6,
#: paper-pid's rigid-body worst moved by 3 % with the seed and one search missed it;
#: with 24 four seeds agree to 1e-7, and to 2e-3 for the paper.toml design). Their
#: values are lower bounds on the true worst; the vertex, bound and thrust searches
#: meet their exact values.
STARTS = 6
NONLINEAR_FACTOR = 4
SEED = 0

IPOPT_OPTIONS = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False,
                 "ipopt.tol": IPOPT_TOL, "ipopt.max_iter": 400}


# -- loading ---------------------------------------------------------------------
def load_for_verify(design: Design, spec: DesignSpec | None = None) -> Design:
    """The design to judge: ``design`` with ``spec`` replacing its own spec (the claims
    are then judged against it), as given otherwise.

    Judging a design is the verifier's job, so a design whose certificate does not
    hold must still be read: the caller at the edge (:func:`verify`, ``qpid verify``)
    resolves a name or path with :func:`fmu_qpid.artifacts.resolve.load_design`, which
    has no load-time certificate gate.
    """
    return design if spec is None else replace(design, spec=spec.to_dict())


def preflight(design: Design) -> tuple[Claim, ...]:
    """The design's claims, or ValueError if it cannot be verified (bad input).

    Raises when a certificate block does not fit the spec (:func:`design_claims`)
    or the spec has no Delta (Lemma 1's vertices need it).
    """
    claims = design_claims(design)
    if design.design_spec().Delta is None:
        raise ValueError(f"{design.label}: its spec has no Delta, and Lemma 1's "
                         "vertices (and the thrust range) need one; give --spec")
    return claims


# -- results ---------------------------------------------------------------------
@dataclass(frozen=True)
class Verdict:
    """What :func:`judge` decides for one claim ``quantity <= bound``.

    ``held``: no counterexample (neither the search nor the exact value above the
    bound beyond its round-off). ``reference_ok``: the search did not exceed the
    exact reference beyond the round-off of both (True where there is no reference).
    ``note``: why the search is worth a word (it stopped short of the reference, or
    found no finite value), or None; a note never decides the exit code.
    """

    held: bool
    reference_ok: bool
    note: str | None = None


def judge(found: float | None, exact: float | None, bound: float, *, tol_found: float,
          tol_exact: float = 0.0, tol_meet: float = 0.0) -> Verdict:
    """Judge the claim ``quantity <= bound`` by counterexamples only.

    Parameters
    ----------
    found : float or None
        The largest value the search found at a point of the set (the point is
        feasible: the searches project onto the set before evaluating), or None
        (or non-finite) where no start gave a finite value.
    exact : float or None
        The exact maximum (or supremum) of the quantity over the set, computed
        another way, or None where there is none.
    bound : float
        What the claim promises, in the quantity's units.
    tol_found, tol_exact : float
        The round-off of ``found`` (evaluating the objective at its point) and of
        ``exact`` (its computation), in the quantity's units.
    tol_meet : float
        How far below ``exact`` a converged search may stop (IPOPT's tolerance on
        the scale of the objective) before it gets a note.

    Returns
    -------
    Verdict
        ``held``, ``reference_ok`` and ``note``, as the class says.

    Notes
    -----
    A claim fails on ``found > bound + tol_found`` or ``exact > bound + tol_exact``;
    ``found > exact + tol_found + tol_exact`` contradicts the reference (no point of
    the set can exceed its maximum); ``found < exact - tol_meet - tol_found - tol_exact``
    is a note about the search. For a lower bound, judge the negated numbers.
    """
    if found is not None and not math.isfinite(found):
        found = None
    held = not ((found is not None and found > bound + tol_found)
                or (exact is not None and exact > bound + tol_exact))
    ok = exact is None or found is None or found <= exact + tol_found + tol_exact
    note = None
    if found is None:
        note = "the search found no finite value" + (
            "; the exact value decides" if exact is not None else "")
    elif exact is not None and found < exact - (tol_meet + tol_found + tol_exact):
        note = (f"the search stopped {exact - found:.3g} short of the exact value "
                f"{exact:.6g} (a note about the search; the exact value decides)")
    return Verdict(bool(held), bool(ok), note)


def _judged(found, exact, bound, tol_found, tol_exact, tol_meet, lower: bool = False
            ) -> Verdict:
    """:func:`judge` for ``quantity <= bound``, or ``quantity >= bound`` (``lower``)."""
    if not lower:
        return judge(found, exact, bound, tol_found=tol_found, tol_exact=tol_exact,
                     tol_meet=tol_meet)
    def neg(v):
        return None if v is None else -v
    return judge(neg(found), neg(exact), -bound, tol_found=tol_found, tol_exact=tol_exact,
                 tol_meet=tol_meet)


def _both(*verdicts: Verdict) -> Verdict:
    """The verdicts of the sides of one check (a range) as one."""
    notes = [v.note for v in verdicts if v.note]
    return Verdict(all(v.held for v in verdicts), all(v.reference_ok for v in verdicts),
                   "; ".join(notes) or None)


@dataclass
class Check:
    """One line of the report.

    ``claim``: True if a claim of the design (or an agreement of the graph)
    rests on it, so that it decides the exit code; False for findings.
    ``held``: for a claim of part 2, that no counterexample was found (:func:`judge`);
    otherwise whether ``value`` is within ``bound`` (+ ``tol``).
    ``reference_ok``: False where the search exceeded the exact reference (the
    reference or the search is wrong; decides the exit code like a failed claim).
    ``note``: a remark about the search that does not decide anything, or None.
    ``state``: where the worst value occurs (sigma by name, and V, zeta_I + d, d
    where they are variables), or None.
    """

    name: str
    kind: str
    value: Any
    bound: Any
    held: bool
    tol: float
    claim: bool
    block: str | None = None
    state: dict | None = None
    detail: dict = field(default_factory=dict)
    reference_ok: bool = True
    note: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """The check as a JSON-ready dict: name, kind, block, claim, held, reference_ok,
        note, value, bound, tol, state, and detail where there is one (a non-finite
        float becomes null, or +-1e308 for an infinity; a null value comes with its
        reason in ``value_null_reason``)."""
        doc = {"name": self.name, "kind": self.kind, "block": self.block,
               "claim": self.claim, "held": self.held, "reference_ok": self.reference_ok,
               "note": self.note, "value": self.value, "bound": self.bound,
               "tol": self.tol, "state": self.state,
               **({"detail": self.detail} if self.detail else {})}
        if self.value is None or (isinstance(self.value, float)
                                  and not math.isfinite(self.value)):
            doc["value"] = None
            doc["value_null_reason"] = (self.detail.get("skipped") or self.note
                                        or "not computed")
        return jsonable(doc, nonfinite="clip")


@dataclass
class Report:
    """Everything ``qpid verify`` found for one design."""

    design: str
    checks: list[Check]
    claims: tuple[Claim, ...]
    seed: int
    starts: int
    wall_time_s: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)

    def check(self, name: str) -> Check:
        """The check named ``name``; KeyError listing the names if there is none."""
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(f"no check {name!r}; have {[c.name for c in self.checks]}")

    def failed(self) -> list[Check]:
        """The checks that decide the exit code and did not hold (for a claim of part
        2: a counterexample)."""
        return [c for c in self.checks if c.claim and not c.held]

    def contradicted(self) -> list[Check]:
        """The checks whose search exceeded their exact reference (the reference, or
        the search, is wrong): they decide the exit code too, apart from a failed claim."""
        return [c for c in self.checks if c.claim and not c.reference_ok]

    def notes(self) -> list[Check]:
        """The checks with a note about their search (deciding nothing)."""
        return [c for c in self.checks if c.note]

    @property
    def ok(self) -> bool:
        """Whether every check that decides the exit code held and no exact reference
        was contradicted (:meth:`failed` and :meth:`contradicted` are empty)."""
        return not self.failed() and not self.contradicted()

    def _value(self, name: str):
        try:
            return self.check(name).value
        except KeyError:
            return None

    def to_dict(self) -> dict[str, Any]:
        """The report as a JSON-ready dict (what ``qpid verify --json`` prints): ``ok``, the
        failed checks, the headline agreements of part 1 and the worst values of
        dV/dt + rate (dVbar/dt + rate with the integral) of part 2 on each model, 1/s
        (None where not checked), the claims, every check by name
        (:meth:`Check.to_dict`), ``seed``, ``starts`` and the timings (s)."""
        def worst(prefix: str):
            vals = [c.value for c in self.checks if c.name.startswith(prefix)
                    and isinstance(c.value, float) and math.isfinite(c.value)]
            return max(vals) if vals else None
        return jsonable({
            "design": self.design,
            "ok": self.ok,
            "failed": [{"name": c.name, "block": c.block} for c in self.failed()],
            "contradicted": [{"name": c.name, "block": c.block} for c in self.contradicted()],
            "notes": [{"name": c.name, "block": c.block, "note": c.note} for c in self.notes()],
            "V_rootfinder_agreement": self._value("V_rootfinder"),
            "V_newton_agreement": self._value("V_newton"),
            "Q_partials_agreement": self._value("dQ/dV"),
            "dVdzeta_fd_agreement": self._value("dV/dzeta"),
            "homogeneity_ok": self._value("homogeneity") is not None
                              and self.check("homogeneity").held,
            "step_graph_agreement": self._value("step_graph"),
            "step_graph_zeta_I_dot_agreement": self._value("step_graph:zeta_I_dot"),
            "worst_Vdot_plus_gamma_linear": worst("decrease:a"),
            "worst_Vdot_plus_gamma_nonlinear": self._value("decrease:paper"),
            "worst_Vdot_plus_gamma_rigid_body": self._value("decrease:rigid_body"),
            "worst_Vbardot_plus_gamma_linear": worst("decrease_integral:a"),
            "worst_Vbardot_plus_gamma_nonlinear": self._value("decrease_integral:paper"),
            "worst_Vbardot_plus_gamma_rigid_body": self._value("decrease_integral:rigid_body"),
            "claims": [c.__dict__ for c in self.claims],
            "checks": {c.name: c.to_dict() for c in self.checks},
            "seed": self.seed,
            "starts": self.starts,
            "timings_s": self.timings,
            "wall_time_s": self.wall_time_s,
        }, nonfinite="clip")

    def to_json(self) -> str:
        """:meth:`to_dict` as JSON text, on one line."""
        return json.dumps(self.to_dict())


def _state(zeta: np.ndarray, **extra) -> dict:
    """sigma (by name) from zeta = T(psi) sigma, plus extra named values."""
    from fmu_qpid.coordinates import zeta_to_sigma
    sigma = zeta_to_sigma(np.asarray(zeta, dtype=float))
    out: dict[str, Any] = {n: float(v) for n, v in zip(STATE_NAMES, sigma)}
    for k, v in extra.items():
        out[k] = jsonable(np.asarray(v).tolist() if np.ndim(v) else float(v), nonfinite="clip")
    return out


# -- the closed loop the agreements run along ---------------------------------------
def _controller(design: Design) -> ImplicitPID:
    """The design's law for the trajectory: its saturation, else the documented V floor."""
    # (judging a design is the point: its certificate may not hold)
    return ImplicitPID(design, V_floor=design.V_floor,
                       allow_uncertified=True)


def trajectory(design: Design, spec: DesignSpec, t_end: float = 3.0, dt: float = 0.01
               ) -> tuple[np.ndarray, np.ndarray, str]:
    """(t, sigma) along the runtime's continuous closed loop from sigma_0 under d, and a note.

    Falls back to states of {V <= 1} (seeded) when the loop cannot be
    integrated (a broken design); the note says which.
    """
    from toolbox.sim.simulate import simulate_continuous
    sigma0 = spec.sigma0 if spec.sigma0 is not None else SECTION7_SIGMA0
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            res = simulate_continuous(_controller(design), sigma0, t_end,
                                      d=spec.disturbance, output_dt=dt)
        return res.t, res.states(), f"closed loop from sigma_0 under d, {t_end:g} s every {dt:g} s"
    except (RuntimeError, ValueError, FloatingPointError) as exc:
        rng = np.random.default_rng(12345)
        n = int(round(t_end / dt)) + 1
        L = np.linalg.cholesky(design.P)
        Y = scipy.linalg.solve_triangular(L.T, rng.normal(size=(12, n)), lower=False)
        Y /= np.sqrt(np.einsum("in,ij,jn->n", Y, design.P, Y))
        V = rng.uniform(0.05, 1.0, size=n)
        Z = (V[None, :] ** design.weights[:, None]) * Y
        from fmu_qpid.coordinates import zeta_to_sigma
        return (np.arange(n) * dt, zeta_to_sigma(Z.T),
                f"random states of {{V <= 1}} (the closed loop failed: {exc})")


# -- part 1: the graph against the runtime -----------------------------------------------
def _rel(a, b) -> float:
    """max |a - b| / max |b| (normwise, inf-norm); |a| where b = 0."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    nb = np.abs(b).max() if b.size else 0.0
    err = np.abs(a - b).max() if b.size else 0.0
    return float(err / nb) if nb > 0 else float(err)


def _wide_states(rng, n: int) -> np.ndarray:
    """n states with |zeta| log-uniform in [1e-8, 1e6]: half along random directions,
    half with entries of mixed magnitudes (spread over 3 decades within a row)."""
    a = rng.normal(size=(n // 2, 12))
    b = rng.choice([-1.0, 1.0], size=(n - n // 2, 12)) * 10.0 ** rng.uniform(-3, 0, size=(n - n // 2, 12))
    Z = np.vstack([a, b])
    Z *= 10.0 ** rng.uniform(-8, 6, size=(n, 1)) / np.linalg.norm(Z, axis=1, keepdims=True)
    return Z


def _runtime_V(Z: np.ndarray, P: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, list]:
    """solve_V state by state (the controller's path); NaN and a note where it raises."""
    V = np.full(len(Z), np.nan)
    failures = []
    for i, z in enumerate(Z):
        try:
            V[i] = float(solve_V(z, P, r))
        except (RuntimeError, FloatingPointError, ValueError) as exc:
            failures.append({"zeta": z.tolist(), "error": f"{type(exc).__name__}: {exc}"})
    return V, failures


def symbolic_checks(design: Design, spec: DesignSpec, seed: int = SEED,
                    traj: tuple | None = None) -> list[Check]:
    """Part 1 of the module docstring: the graph against the runtime, one Check each."""
    rng = np.random.default_rng([seed, 1])
    P, r = design.P, design.weights
    H = np.diag(r)
    PH = P @ H + H @ P
    lyap = sym.Lyapunov(P, r)
    out: list[Check] = []

    # both V nodes against solve_V, state by state as the controller calls it
    Z = _wide_states(rng, 400)
    V_np, failures = _runtime_V(Z, P, r)
    ok = np.isfinite(V_np)
    V_rf, inside = (np.array(v).ravel() for v in lyap.rootfinder_function().map(len(Z))(Z.T))
    V_nw = np.array(lyap.newton_function().map(len(Z))(Z.T)[0]).ravel()
    norms = np.linalg.norm(Z, axis=1)
    for name, V in (("V_rootfinder", V_rf), ("V_newton", V_nw)):
        rel = np.where(ok, np.abs(V / np.where(ok, V_np, 1.0) - 1.0), 0.0)
        rel[~np.isfinite(V)] = np.inf
        k = int(np.argmax(rel))
        det = {"states": len(Z), "compared": int(ok.sum()),
               "norm_range": [float(norms.min()), float(norms.max())],
               "V_range": [float(np.nanmin(V_np)), float(np.nanmax(V_np))]}
        if name == "V_rootfinder":
            det["all_in_bracket"] = bool(np.all(inside > 0.5))
        out.append(Check(name, "agreement", float(rel.max()), TOL_V,
                         bool(rel.max() <= TOL_V and det.get("all_in_bracket", True)), TOL_V,
                         True, state={"zeta_norm": float(norms[k]), "V": float(V_nw[k])},
                         detail=det))
    # the runtime's batched path on the same states (a finding, not a claim)
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            V_b = solve_V(Z, P, r)
        batch = "ok" if np.allclose(V_b[ok], V_np[ok], rtol=1e-10, atol=0) else "disagrees"
    except (RuntimeError, FloatingPointError, ValueError) as exc:
        batch = f"{type(exc).__name__}: {exc}"
    out.append(Check("solve_V_robustness", "finding", len(failures), 0,
                     bool(not failures and batch == "ok"), 0, False,
                     detail={"states": len(Z), "scalar_failures": failures[:5],
                             "batch": batch}))

    # dQ/dV by AD against the closed form, and Q itself
    part = lyap.partials()
    worst_q = worst_qv = 0.0
    for _ in range(50):
        zeta = rng.normal(size=12) * 10.0 ** rng.uniform(-3, 3)
        V = 10.0 ** rng.uniform(-2, 2)
        y = zeta * V ** -r
        Q, QV, _ = part(V, zeta)
        worst_q = max(worst_q, abs(float(Q) - (y @ P @ y - 1.0)) / (1.0 + abs(y @ P @ y)))
        ref = -(y @ PH @ y) / V
        worst_qv = max(worst_qv, abs(float(QV) - ref) / abs(ref))
    out.append(Check("dQ/dV", "agreement", worst_qv, TOL_QV,
                     bool(worst_qv <= TOL_QV and worst_q <= TOL_QV), TOL_QV, True,
                     detail={"points": 50, "Q_vs_numpy": worst_q,
                             "closed_form": "-V^-1 y^T (PH + HP) y, y = D_r(1/V) zeta"}))

    # dV/dzeta = -(dQ/dV)^-1 dQ/dzeta against central differences of solve_V
    t, X, note = traj if traj is not None else trajectory(design, spec)
    idx = np.unique(np.linspace(0, len(X) - 1, 30).astype(int))
    worst, where = 0.0, None
    for k in idx:
        zeta = sigma_to_zeta(X[k])
        V = float(solve_V(zeta, P, r))
        if V == 0.0:
            continue
        _, QV, Qz = part(V, zeta)
        g = -np.array(Qz).ravel() / float(QV)
        h = 1e-5 * V ** r                 # the natural scale of zeta_i is V^r_i
        fd = np.empty(12)
        for i in range(12):
            e = np.zeros(12)
            e[i] = h[i]
            fd[i] = (float(solve_V(zeta + e, P, r)) - float(solve_V(zeta - e, P, r))) / (2 * h[i])
        # compare the directional derivatives along the natural scales (dimensionless)
        err = _rel(fd * V ** r, g * V ** r)
        if err > worst:
            worst, where = err, (zeta, V)
    out.append(Check("dV/dzeta", "agreement", worst, TOL_DV_FD, bool(worst <= TOL_DV_FD),
                     TOL_DV_FD, True,
                     state=None if where is None else _state(where[0], V=where[1]),
                     detail={"points": int(len(idx)), "trajectory": note,
                             "finite_differences": "central, step 1e-5 V^r_i on zeta_i",
                             "norm": "max_i |(g_fd - g)_i V^r_i| / max_i |g_i V^r_i|"}))

    out.append(_homogeneity(design, spec, lyap, rng))
    out.extend(_step_checks(design, (t, X, note)))
    return out


def _ulps(err: float, scale: float) -> float:
    return float(err / (np.finfo(float).eps * scale)) if scale > 0 else float(err > 0) * math.inf


def _homogeneity(design: Design, spec: DesignSpec, lyap: sym.Lyapunov, rng) -> Check:
    """The identities of Section 5 in ulps, with lambda and s powers of two."""
    r = design.weights
    lam = ca.SX.sym("lam")
    Dl = sym.dilation(lam, r)
    Dli = sym.dilation(1.0 / lam, r)
    Msym = ca.SX.sym("M", 12, 12)
    conj = ca.Function("D_M_Dinv", [lam, Msym], [ca.mtimes([Dl, Msym, Dli])])
    Bsym = ca.SX.sym("B", 12, 4)
    DB = ca.Function("D_B", [lam, Bsym], [ca.mtimes(Dl, Bsym)])
    lams = [2.0 ** k for k in range(-20, 21, 3)]
    B = sym.input_matrix(design.input_scaling)
    # Lemma 1 from its formulas (a second implementation of the embedding's corners)
    g, D = spec.params.g, spec.Delta
    e5, e6, e12 = spec.constraints.eps_phi, spec.constraints.eps_theta, spec.constraints.eps_psi_dot
    hi, lo = g * (1 + D), g * (1 - D)
    if spec.uncertainty is not None:
        # the box every plant's specific thrust (g + rho a)/(cos phi cos theta) spans,
        # |a| <= tau, rho <= rho_hi (docs/theory/uncertainty.md)
        cc = math.cos(e5) * math.cos(e6)
        tau = g * ((1 + D) * cc - 1)
        rho = spec.input_factor_intervals()[2][1]
        hi, lo = max(hi, (g + rho * tau) / cc), min(lo, g - rho * tau)
    lo1 = lo * math.sin(e5) / e5
    lo2 = lo * math.sin(e6) * math.cos(e5) / e6
    E_corners = [np.diag(v) for v in ((hi, hi), (hi, lo2), (lo1, hi), (lo1, lo2))]
    G = e12 * S
    detail: dict[str, float] = {}
    worst = 0.0
    A_mine = [sym.system_matrix(E, s * G) for E in E_corners for s in (1.0, -1.0)]
    detail["vertices_match_embedding"] = float(max(np.abs(a - b).max() for a, b in
                                                   zip(A_mine, vertices(spec))))
    for name, M, degree in ([(f"A(E_{2 * i + 1})", sym.system_matrix(E), 1)
                             for i, E in enumerate(E_corners)]
                            + [("+G", sym.system_matrix(G=G), 0),
                               ("-G", sym.system_matrix(G=-G), 0)]):
        e = max(_ulps(np.abs(np.array(conj(lam, M)) - lam ** degree * M).max(),
                      lam ** degree * np.abs(M).max()) for lam in lams)
        detail[f"D A D^-1 = lam^{degree} A, {name}"] = e
        worst = max(worst, e)
    e = max(_ulps(np.abs(np.array(DB(lam, B)) - lam * B).max(), lam * np.abs(B).max())
            for lam in lams)
    detail["D B = lam B"] = e
    worst = max(worst, e)
    # V(D_r(s) zeta) = s V(zeta) on both nodes, and K D_r(1/V) zeta unchanged
    Z = rng.normal(size=(40, 12)) * 10.0 ** rng.uniform(-3, 2, size=(40, 1))
    ss = [2.0 ** k for k in (-12, -5, -1, 1, 3, 9)]
    Vn = lyap.newton_function()
    Vr = lyap.rootfinder_function()
    step = sym.step_function(design)
    T0 = np.array(ca.evalf(sym.transform(ca.SX(0.0))))

    def u_P(zeta):
        """K D_r(1/V) zeta from the step graph: psi measured 0, the psi error in the setpoint."""
        sigma = np.linalg.solve(T0, np.asarray(zeta, dtype=float))
        sigma[7] = 0.0
        sp = np.array([0.0, 0.0, 0.0, -zeta[7]])
        return np.array(step(sigma, sp, np.zeros(4), np.zeros(4), 0.0, 0, 0, 1, 1, 0)[0]).ravel()

    eV = {"newton": 0.0, "rootfinder": 0.0}
    eu = 0.0
    for zeta in Z:
        V0n = float(Vn(zeta)[0])
        V0r = float(Vr(zeta)[0])
        u0 = u_P(zeta)
        scale_u = np.abs(design.K) @ np.abs(zeta * V0n ** -r)
        for s in ss:
            zs = zeta * s ** r
            eV["newton"] = max(eV["newton"], _ulps(abs(float(Vn(zs)[0]) - s * V0n), s * V0n))
            eV["rootfinder"] = max(eV["rootfinder"], _ulps(abs(float(Vr(zs)[0]) - s * V0r), s * V0r))
            eu = max(eu, _ulps(np.abs(u_P(zs) - u0).max(), scale_u.max()))
    detail["V(D_r(s) zeta) = s V(zeta), newton"] = eV["newton"]
    detail["V(D_r(s) zeta) = s V(zeta), rootfinder"] = eV["rootfinder"]
    detail["K D_r(1/V) zeta under zeta -> D_r(s) zeta"] = eu
    worst = max(worst, eV["newton"], eV["rootfinder"], eu)
    held = worst <= TOL_ULPS and detail["vertices_match_embedding"] == 0.0
    return Check("homogeneity", "agreement", worst, TOL_ULPS, bool(held), TOL_ULPS, True,
                 detail={"ulps": detail, "lambda": "2^k, k = -20..20 step 3",
                         "s": ss, "states": len(Z)})


def _step_checks(design: Design, traj) -> list[Check]:
    """The step graph against ImplicitPID.step along the trajectory.

    At every sample the graph gets the runtime's controller state from the
    sample before (zeta_I, zeta_I_dot, h), so both see the same inputs; the
    drift of the graph run on its own state is reported beside it.
    """
    t, X, note = traj
    ctrl = _controller(design)
    ctrl.reset()
    F = sym.step_function(design, ctrl.params)
    sat = ctrl.saturation
    pars = (1, 1 if sat else 0, sat[0] if sat else 0.0, sat[1] if sat else 0.0,
            ctrl.V_floor or 0.0)
    H = np.diag(design.weights)
    PH = design.P @ H + H @ design.P
    BtP = design.B.T @ design.P
    zI, zd = np.zeros(4), np.zeros(4)            # the runtime's state before the sample
    own_zI, own_zd = np.zeros(4), np.zeros(4)    # the graph's own, chained
    t_prev = None
    names = ("ubar", "u1", "tau", "rotor_rpm", "V", "V_used", "zeta_I")
    worst = dict.fromkeys(names, 0.0)
    worst_kd = worst_exact = drift = 0.0
    where = None
    for tk, s in zip(t.tolist(), X):
        h = 0.0 if t_prev is None else tk - t_prev
        res = [np.array(o, dtype=float).ravel() for o in F(s, np.zeros(4), zI, zd, h, *pars)]
        own = F(s, np.zeros(4), own_zI, own_zd, h, *pars)
        own_zI, own_zd = (np.array(o, dtype=float).ravel() for o in own[6:8])
        cmd = ctrl.step(tk, s)
        st = ctrl.state
        ub, u1, tau, rpm, V, Vu, zI_g, zd_g = res[:8]
        refs = {"ubar": cmd.ubar, "u1": [cmd.u1], "tau": cmd.tau, "rotor_rpm": cmd.rotor_rpm,
                "V": [cmd.V], "V_used": [cmd.V_used], "zeta_I": st.zeta_I}
        got = {"ubar": ub, "u1": u1, "tau": tau, "rotor_rpm": rpm, "V": V, "V_used": Vu,
               "zeta_I": zI_g}
        for n in names:
            e = _rel(got[n], refs[n])
            if e > worst[n]:
                if e > max(worst.values()):
                    where = (s, n)
                worst[n] = e
        worst_kd = max(worst_kd, _rel(zd_g, st.zeta_I_dot))
        drift = max(drift, _rel(own_zI, st.zeta_I))
        # Eq. (31) exactly, at the runtime's own V (numpy, dense)
        if cmd.V > 0:
            zeta = np.array(ctrl.zeta(s))
            Vden = cmd.V_used if (sat and cmd.V_used != cmd.V) else cmd.V
            y = zeta * cmd.V_used ** -design.weights
            yd = zeta * Vden ** -design.weights
            exact = -BtP @ y / (design.q_vec * (yd @ PH @ yd))
            worst_exact = max(worst_exact, _rel(zd_g, exact))
        zI, zd = np.array(st.zeta_I), np.array(st.zeta_I_dot)
        t_prev = tk
    w = max(worst.values())
    law = (f"saturation {sat}" if sat else f"V floor {ctrl.V_floor}") + ", integral on"
    return [
        Check("step_graph", "agreement", w, TOL_STEP, bool(w <= TOL_STEP), TOL_STEP, True,
              state=None if where is None else {**{n: float(v) for n, v in
                                                   zip(STATE_NAMES, where[0])},
                                                "output": where[1]},
              detail={"per_output": worst, "samples": len(t), "trajectory": note, "law": law,
                      "norm": "max |graph - runtime| / max |runtime| per output vector",
                      "own_state_zeta_I_drift": drift}),
        Check("step_graph:zeta_I_dot", "agreement", worst_kd, TOL_STEP,
              bool(worst_kd <= TOL_STEP and worst_exact <= TOL_STEP), TOL_STEP, True,
              detail={"against_exact_eq31": worst_exact, "exact_tol": TOL_STEP,
                      "why": "the runtime's y^T (PH + HP) y is a first-order-corrected Halley "
                             "slope, O(step^2) with step < 2e-5"}),
    ]


# -- part 2: the claims by optimisation ------------------------------------------------------
def _ellipsoid_starts(rng, P: np.ndarray, n: int) -> np.ndarray:
    """n points y with y^T P y = 1, uniformly distributed directions in P's metric; (n, 12)."""
    L = np.linalg.cholesky(P)
    U = rng.normal(size=(P.shape[0], n))
    U /= np.linalg.norm(U, axis=0)
    return scipy.linalg.solve_triangular(L.T, U, lower=False).T


class _Search:
    """One NLP, maximise ``objective`` subject to ``g`` in [lbg, ubg] and x in [lbx, ubx],
    from several starts; ``evaluate`` maps a (projected) x to the reported value."""

    def __init__(self, x, p, objective, g, lbg, ubg, name: str):
        nlp = {"x": x, "p": p, "f": -objective, "g": g}
        self.solver = ca.nlpsol(name, "ipopt", nlp, IPOPT_OPTIONS)
        self.value = ca.Function(name + "_value", [x, p], [objective])
        self.lbg, self.ubg = lbg, ubg

    def run(self, starts: Sequence[np.ndarray], p, lbx, ubx,
            project: Callable[[np.ndarray], np.ndarray]) -> tuple[float, np.ndarray, int]:
        """(best value, its x, number of starts IPOPT reported as solved)."""
        best, best_x, solved = -math.inf, None, 0
        for x0 in starts:
            sol = self.solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=self.lbg, ubg=self.ubg)
            solved += bool(self.solver.stats()["success"])
            x = project(np.array(sol["x"]).ravel())
            v = float(self.value(x, p))
            if math.isfinite(v) and v > best:
                best, best_x = v, x
        return best, best_x, solved


def _scaled_cond(A: np.ndarray) -> float:
    """2-norm condition number of D A D, D = diag(A_ii)^-1/2 (A symmetric positive definite)."""
    dn = np.diag(A) ** -0.5
    ev = np.linalg.eigvalsh(dn[:, None] * A * dn[None, :])
    return float(ev[-1] / ev[0])


def _pencil_max(M: np.ndarray, N: np.ndarray, M_terms: np.ndarray | None = None
                ) -> tuple[float, float]:
    """(lam, tol): the largest generalised eigenvalue of (M, N), N positive definite
    (scipy), the exact max of y^T M y / y^T N y that the vertex decrease searches are
    judged against, and a bound on its error.

    ``tol`` is a posteriori: for the computed pair (lam, y) with r = M y - lam N y, a
    true eigenvalue lies within ||L^-1 r|| / ||L^T y|| of lam (N = L L^T, the residual
    bound of a definite pencil); the rounding of r adds ROUNDOFF || |L^-1| (|M| |y| +
    |lam| |N| |y|) || / ||L^T y||, and that of forming M from its products (``M_terms``,
    the magnitudes of the products summed into M, default |M|) ROUNDOFF
    |y|^T M_terms |y| / y^T N y.
    """
    w, Y = scipy.linalg.eigh(M, N)
    lam, y = float(w[-1]), Y[:, -1]
    L = np.linalg.cholesky(N)
    r = M @ y - lam * (N @ y)
    Ly = np.linalg.norm(L.T @ y)
    resid = np.linalg.norm(scipy.linalg.solve_triangular(L, r, lower=True)) / Ly
    a = np.abs(y)
    Linv = np.abs(scipy.linalg.solve_triangular(L, np.eye(len(y)), lower=True))
    rounding_r = np.linalg.norm(Linv @ (np.abs(M) @ a + abs(lam) * (np.abs(N) @ a))) / Ly
    terms = np.abs(M) if M_terms is None else M_terms
    forming = (a @ terms @ a) / (y @ N @ y)
    return lam, float(resid + ROUNDOFF * (rounding_r + forming))


def _dilate(V, y, r):
    return ca.vertcat(*[V ** float(ri) * y[i] for i, ri in enumerate(r)])


class ClaimSearch:
    """The casadi pieces shared by every search of part 2 for one design."""

    def __init__(self, design: Design, spec: DesignSpec, seed: int = SEED) -> None:
        self.design, self.spec, self.seed = design, spec, seed
        self.P, self.r = design.P, design.weights
        self.B = sym.input_matrix(design.input_scaling)
        H = np.diag(self.r)
        self.PH = self.P @ H + H @ self.P
        self.X = np.linalg.inv(self.P)
        self.lyap = sym.Lyapunov(self.P, self.r)
        self.partials = self.lyap.partials()
        s = ca.SX.sym("s", 12)
        sd = ca.SX.sym("sd", 12)
        self.zeta_dot = ca.Function("zeta_dot", [s, sd], [ca.jtimes(sym.zeta_of_sigma(s), s, sd)])
        zz = ca.SX.sym("z", 12)
        psi = zz[7]
        self.sigma_of_zeta = ca.Function("sigma_of_zeta", [zz],
                                         [ca.mtimes(sym.transform(psi).T, zz)])
        # X = P^-1 carries kappa(P) relative round-off (P diagonally scaled, as the
        # Cholesky-based inverse sees it)
        self.kappa_P = _scaled_cond(self.P)
        cons = spec.constraints
        # the integral's ball and the disturbance box every plant of [uncertainty] lies in,
        # as blocks (e) take them (docs/theory/uncertainty.md): beta_lo and d_eff
        self.ball_beta = (None if spec.uncertainty is None
                          else spec.ball_q(design.q) / design.q_vec)
        self.dbar = np.asarray(spec.effective_disturbance(), dtype=float)
        self.single = [(STATE_NAMES.index(n), float(e)) for n, e in cons.bounds.items()]
        self.pairs = [(j, float(e)) for e, j in ((cons.xy, 0), (cons.vxy, 2)) if e is not None]

    # -- tolerances (the module's ROUNDOFF and IPOPT_TOL on each quantity's scale) ------
    def decrease_scale(self, A: np.ndarray, y: np.ndarray, rate: float,
                       w: np.ndarray | None = None, B: np.ndarray | None = None) -> float:
        """Sum of the magnitudes of the terms of dV/dt + rate (dVbar/dt + rate with w) at
        y, 1/s: (2 |y|^T |P| (|A| + |B| |K|) |y| + 4 |y|^T |PB| |w|) / y^T (PH + HP) y + |rate|
        (B the design's unless given: a plant's B_j of [uncertainty])."""
        B = self.B if B is None else B
        a = np.abs(y)
        absP = np.abs(self.P)
        num = 2 * a @ absP @ (np.abs(A) + np.abs(B) @ np.abs(self.design.K)) @ a
        if w is not None:
            num += 4 * a @ np.abs(self.P @ B) @ np.abs(w)
        return float(num / (y @ self.PH @ y)) + abs(rate)

    # -- shared expressions -----------------------------------------------------------
    def Vdot(self, V, zeta, zeta_dot):
        """dV/dt = -(dQ/dV)^-1 dQ/dzeta zeta_dot, by AD of Eq. (27) at (V, zeta)."""
        _, QV, Qz = self.partials(V, zeta)
        return -ca.mtimes(Qz, zeta_dot) / QV

    def zeta_I_dot(self, y):
        """K_I D_r(1/V) zeta of Theorem 2 at y = D_r(1/V) zeta (Eq. 30-31)."""
        den = ca.mtimes([y.T, ca.DM(self.PH), y])
        return -ca.mtimes(ca.DM(self.B.T @ self.P), y) / (self._q_of(4) * den)

    def _q_of(self, nw: int):
        """P_I's weights of w = zeta_I + d with ``nw`` entries: all four, or a_z's alone
        (nw = 1, the thrust search); the scalar q itself for P_I = q I."""
        q = self.design.q
        if isinstance(q, float):
            return q
        return ca.DM(self.design.q_vec if nw == 4 else self.design.q_vec[2:3])

    def _weights(self, beta, nw: int = 4):
        """The diagonal of the integral's energy: P_I's (q, or q_j), times a plant's beta
        (docs/theory/uncertainty.md: Vbar = V + w^T P_I diag(beta) w) where given."""
        qw = self._q_of(nw)
        return qw if beta is None else qw * beta

    def wQw_sx(self, w, beta=None):
        """w^T P_I w (times diag(beta) for a plant of [uncertainty]) as a casadi expression
        (w: zeta_I + d, 4 entries or a_z's alone; beta: numbers or a casadi symbol)."""
        q = self.design.q
        if isinstance(q, float) and beta is None:
            return q * ca.sumsqr(w)
        return ca.dot(w, self._weights(beta, w.numel()) * w)

    def cross_sx(self, w, zeta_I_dot, beta=None):
        """2 w^T P_I (diag(beta)) zeta_I_dot, Vbar's integral term (w = zeta_I + d, 4 entries)."""
        q = self.design.q
        if isinstance(q, float) and beta is None:
            return 2 * q * ca.mtimes(w.T, zeta_I_dot)
        return 2 * ca.mtimes((self._weights(beta) * w).T, zeta_I_dot)

    def wQw(self, w: np.ndarray, beta: np.ndarray | None = None) -> float:
        """w^T P_I (diag(beta)) w in numpy (w of 4 entries, or 1: a_z's)."""
        q = self.design.q
        if isinstance(q, float) and beta is None:
            return q * float(w @ w)
        qv = self.design.q_vec if len(w) == 4 else self.design.q_vec[2:3]
        if beta is not None:
            qv = qv * np.asarray(beta, dtype=float)
        return float(np.sum(qv * w * w))

    def w_in_ball(self, w: np.ndarray, room: float, beta: np.ndarray | None = None
                  ) -> np.ndarray:
        """w scaled into {w^T P_I (diag(beta)) w <= room} (unchanged if inside)."""
        if isinstance(self.design.q, float) and beta is None:
            room, n2 = room / self.design.q, float(w @ w)
        else:
            n2 = self.wQw(w, beta)
        return w * math.sqrt(room / n2) if n2 > room else w

    def random_w(self, rng, nw: int, V: float, level: float = 1.0,
                 beta: np.ndarray | None = None) -> np.ndarray:
        """A w of random direction (normal draw) with w^T P_I (diag(beta)) w =
        (u sqrt(level - V))^2, u uniform in [0, 1) drawn next."""
        w = rng.normal(size=nw)
        fraction = rng.uniform(0, 1)
        if isinstance(self.design.q, float) and beta is None:
            return w * (fraction * math.sqrt((level - V) / self.design.q) / np.linalg.norm(w))
        return w * (fraction * math.sqrt(level - V) / math.sqrt(self.wQw(w, beta)))

    def ellipsoid(self, y):
        """y^T P y as a casadi expression (1 on the level set {V = 1} in y = D_r(1/V) zeta)."""
        return ca.mtimes([y.T, ca.DM(self.P), y])

    def project(self, y: np.ndarray) -> np.ndarray:
        """y scaled onto the ellipsoid y^T P y = 1, shape (12,)."""
        return y / math.sqrt(float(y @ self.P @ y))

    def _ball(self, nw: int):
        """beta of the ball every plant's {Vbar <= 1} lies in, for w of ``nw`` entries
        (None without [uncertainty]: the nominal P_I)."""
        b = self.ball_beta
        return None if b is None else (b if nw == 4 else b[2:3])

    def vbar_constraints(self, V, y, w, zeta):
        """Theorem 2's {Vbar <= 1} in x = (V, y, w = zeta_I + d, ...) with |phi| <= eps_5,
        |theta| <= eps_6 at zeta = D_r(V) y: (g, lbg, ubg); with [uncertainty] the ball
        of every plant's w (weights q beta_lo), which holds each plant's set."""
        cons = self.spec.constraints
        beta = self._ball(w.numel())
        g = ca.vertcat(self.ellipsoid(y), V + self.wQw_sx(w, None if beta is None
                                                            else ca.DM(beta)),
                       zeta[4], zeta[5])
        return (g, [1.0, -ca.inf, -cons.eps_phi, -cons.eps_theta],
                [1.0, 1.0, cons.eps_phi, cons.eps_theta])

    def project_vbar(self, xv: np.ndarray, nw: int) -> np.ndarray:
        """x = (V, y, w (nw entries), ...) moved into {Vbar <= 1}: V into [0, 1], y onto the
        ellipsoid, w into the ellipsoid w^T P_I w <= 1 - V (the ranged ball with
        [uncertainty], :meth:`vbar_constraints`)."""
        xv = xv.copy()
        xv[0] = min(max(xv[0], 0.0), 1.0)
        xv[1:13] = self.project(xv[1:13])
        xv[13:13 + nw] = self.w_in_ball(xv[13:13 + nw], max(1.0 - xv[0], 0.0), self._ball(nw))
        return xv

    def vbar_starts(self, rng, starts: int, nw: int, rest: Callable) -> list[np.ndarray]:
        """Up to ``starts`` random points (V, y, w, *rest(rng)) of {Vbar <= 1} with
        |phi| <= eps_5, |theta| <= eps_6: y uniform in direction on the ellipsoid, V
        uniform, w of random direction and a uniform fraction of its radius."""
        cons, r = self.spec.constraints, self.r
        out = []
        for yy in _ellipsoid_starts(rng, self.P, starts * 4):
            Vv = rng.uniform(0.0, 1.0)
            z = yy * Vv ** r
            if abs(z[4]) > cons.eps_phi or abs(z[5]) > cons.eps_theta:
                continue
            w = self.random_w(rng, nw, Vv, beta=self._ball(nw))
            out.append(np.r_[Vv, yy, w, rest(rng)])
            if len(out) == starts:
                break
        return out

    def state_bound_constraints(self, zeta):
        """|sigma_j| <= eps_j and the pair radii of the spec, as (g, lbg, ubg) pieces."""
        g, lb, ub = [], [], []
        for j, e in self.single:
            g.append(zeta[j]); lb.append(-e); ub.append(e)
        for j, e in self.pairs:
            g.append(zeta[j] ** 2 + zeta[j + 1] ** 2); lb.append(-ca.inf); ub.append(e * e)
        return g, lb, ub

    # -- plants --------------------------------------------------------------------------
    def plant(self, model: str, params=None) -> Callable:
        """(sigma, u, d) -> sigma_dot as casadi, for "paper" (Eq. 17) or "rigid_body";
        ``params`` a plant of the spec's ``[uncertainty]`` (Eq. 17 only): its own mass and
        inertias, its rotors turning the nominal mixer's speeds into u scaled by
        (k_r, k_r, k_r, c_r)."""
        p = self.spec.params
        if params is not None:
            if model != "paper":
                raise ValueError("plant parameters are drawn for the paper plant only")
            gain = ca.DM([params.k_thrust / p.k_thrust] * 3 + [params.c_drag / p.c_drag])
            return lambda s, u, d: sym.paper_rhs(s, gain * u, d, params)
        if model == "paper":
            return lambda s, u, d: sym.paper_rhs(s, u, d, p)
        from toolbox.fmi.plant_fmu import PLANT_MODELS, translate_modelica
        m = translate_modelica(PLANT_MODELS[model])
        to_model = [STATE_NAMES.index(n) for n in m.states]      # model state i = sigma[...]
        to_sigma = [m.states.index(n) for n in STATE_NAMES]
        values = p.to_dict()                                      # the *_start values stay 0
        pv = ca.DM([values.get(v.name, 0.0) for v in m.parameters])
        names = [v.name for v in m.inputs]
        if names != ["u1", "tau_phi", "tau_theta", "tau_psi",
                     "d_tau_phi", "d_tau_theta", "d_a_z", "d_tau_psi"]:
            raise RuntimeError(f"{m.class_name}: unexpected inputs {names}")

        def rhs(s, u, d):
            dx = m.rhs(ca.vertcat(*[s[j] for j in to_model]), ca.vertcat(u, d), pv)
            return ca.vertcat(*[dx[i] for i in to_sigma])
        return rhs

    def physical_input(self, ubar, sigma):
        """(u1, tau_phi, tau_theta, tau_psi) as casadi: u1 = m (ubar_3 + g)/(cos phi
        cos theta) in N with the spec's airframe, the torques ubar_1, ubar_2, ubar_4 in N m."""
        p = self.spec.params
        u1 = p.mass * (ubar[2] + p.g) / (ca.cos(sigma[4]) * ca.cos(sigma[5]))
        return ca.vertcat(u1, ubar[0], ubar[1], ubar[3])


def _products(absP: np.ndarray, A: np.ndarray, B: np.ndarray, K: np.ndarray) -> np.ndarray:
    """The magnitudes of the products summed into P A_cl + A_cl^T P, A_cl = A + B K."""
    T = absP @ (np.abs(A) + np.abs(B) @ np.abs(K))
    return T + T.T


def _decrease_vertices(cs: ClaimSearch, claims: dict[str, Claim], rng_for, starts: int
                       ) -> list[Check]:
    """(i): each vertex model over {V = 1} (PD part) and over {Vbar <= 1} (integral).

    With ``[uncertainty]`` the vertex models are the pairs (A_i, B_j) the certificate
    lists, and the integral's energy is the plant's, q w^T diag(beta_j) w
    (docs/theory/uncertainty.md): Vbar = V + q w^T diag(beta_j) w <= 1.
    """
    d, r = cs.design, cs.r
    A_list, B_list = vertex_pairs(cs.spec, None, cs.B)
    K = d.K
    b_nom = np.diag(cs.B[8:12])
    out = []
    # PD: x = y, p = (A, B, rate) (flattened, column-major as casadi reshapes)
    y = ca.SX.sym("y", 12)
    Ap = ca.SX.sym("A", 12, 12)
    Bp = ca.SX.sym("B", 12, 4)
    beta = ca.SX.sym("beta", 4)
    zdot = ca.mtimes(Ap, y) + ca.mtimes(ca.mtimes(Bp, ca.DM(K)), y)
    rate_p = ca.SX.sym("rate")
    obj = cs.Vdot(1.0, y, zdot) + rate_p
    pd = _Search(y, ca.vertcat(ca.vec(Ap), ca.vec(Bp), rate_p), obj, cs.ellipsoid(y), [1.0],
                 [1.0], "decrease_vertex")
    # integral: x = (V, y, w), w = zeta_I + d; Vbar = V + w^T P_I diag(beta) w <= 1
    V = ca.SX.sym("V")
    w = ca.SX.sym("w", 4)
    zeta = _dilate(V, y, r)
    zdot_i = ca.mtimes(Ap, zeta) + ca.mtimes(Bp, ca.mtimes(ca.DM(K), y) + w)
    obj_i = cs.Vdot(V, zeta, zdot_i) + cs.cross_sx(w, cs.zeta_I_dot(y), beta) + rate_p
    xi = ca.vertcat(V, y, w)
    gi = ca.vertcat(cs.ellipsoid(y), V + cs.wQw_sx(w, beta))
    integ = _Search(xi, ca.vertcat(ca.vec(Ap), ca.vec(Bp), beta, rate_p), obj_i, gi,
                    [1.0, -ca.inf], [1.0, 1.0], "decrease_vertex_integral")

    def proj_for(bj):
        def proj_i(x):
            Vv = min(max(x[0], V_MIN), 1.0)
            yy = cs.project(x[1:13])
            ww = cs.w_in_ball(x[13:17], max(1.0 - Vv, 0.0), bj)
            return np.concatenate([[Vv], yy, ww])
        return proj_i

    for i, (A, B) in enumerate(zip(A_list, B_list), 1):
        block = f"a{i}"
        claim = claims.get(f"decrease:{block}")
        rate = claim.bound if claim else float(d.gamma)
        bj = np.diag(B[8:12]) / b_nom
        proj_i = proj_for(bj)
        p = np.concatenate([A.ravel(order="F"), B.ravel(order="F"), [rate]])
        p_i = np.concatenate([A.ravel(order="F"), B.ravel(order="F"), bj, [rate]])
        rng = rng_for(f"decrease:{block}")
        best, x, solved = pd.run(list(_ellipsoid_starts(rng, cs.P, starts)), p,
                                 -np.inf, np.inf, cs.project)
        Acl = A + B @ K
        M = cs.P @ Acl + Acl.T @ cs.P
        absP = np.abs(cs.P)
        lam, tol_x = _pencil_max(M, cs.PH, _products(absP, A, B, K))
        exact = lam + rate
        scale = cs.decrease_scale(A, x, rate, B=B) if x is not None else abs(rate)
        tol_f = ROUNDOFF * scale
        v = judge(best, exact, 0.0, tol_found=tol_f, tol_exact=tol_x,
                  tol_meet=IPOPT_TOL * scale)
        out.append(Check(f"decrease:{block}", "decrease", best, 0.0, v.held, tol_f,
                         claim is not None, block=block,
                         state=None if x is None else _state(x, V=1.0),
                         reference_ok=v.reference_ok, note=v.note,
                         detail={"quantity": "max dV/dt + rate over {V = 1}, PD part, vertex "
                                             f"model A_{i}", "rate": rate,
                                 "exact_generalised_eigenvalue": exact, "exact_tol": tol_x,
                                 "meets_exact": v.note is None,
                                 "seed": [cs.seed, f"decrease:{block}"], "starts": starts,
                                 "solved": solved}))
        # with the integral (Theorem 2's Vbar); the cancellation of Eq. (37) makes it
        # the PD value where V G is at its vertex (V = 1), exact reference below
        rng = rng_for(f"decrease_integral:{block}")
        x0 = []
        for yy in _ellipsoid_starts(rng, cs.P, starts):
            Vv = rng.uniform(V_MIN, 1.0)
            ww = cs.random_w(rng, 4, Vv, beta=bj)
            x0.append(proj_i(np.concatenate([[Vv], yy, ww])))
        lbx = np.concatenate([[V_MIN], -np.inf * np.ones(16)])
        ubx = np.concatenate([[1.0], np.inf * np.ones(16)])
        best_i, xi_best, solved_i = integ.run(x0, p_i, lbx, ubx, proj_i)
        # dVbar/dt + rate is the largest generalised eigenvalue for A(E_i) + V G_i + BK,
        # convex in V: its sup over 0 < V <= 1 is at V = 1 or as V -> 0 (A0, below the
        # search's V >= V_MIN: a search may stop short of it there)
        A0 = sym.system_matrix(E=A[2:4, 4:6])          # A(E_i) without the psi_dot coupling
        M0 = cs.P @ (A0 + B @ K) + (A0 + B @ K).T @ cs.P
        lam0, tol_x0 = _pencil_max(M0, cs.PH, _products(absP, A0, B, K))
        exact_i = max(exact, lam0 + rate)
        tol_xi = max(tol_x, tol_x0)
        if xi_best is None:
            scale_i, state_i = abs(rate), None
        else:
            scale_i = cs.decrease_scale(A, xi_best[1:13], rate, xi_best[13:17], B=B)
            state_i = _state(xi_best[1:13] * xi_best[0] ** r, V=xi_best[0],
                             zeta_I_plus_d=xi_best[13:17])
        tol_fi = ROUNDOFF * scale_i
        vi = judge(best_i, exact_i, 0.0, tol_found=tol_fi, tol_exact=tol_xi,
                   tol_meet=IPOPT_TOL * scale_i)
        note_i = vi.note
        if note_i and lam0 + rate > exact and "short" in note_i:
            note_i += (f"; the supremum is approached as V -> 0, the search stops at "
                       f"V_min = {V_MIN:g}")
        out.append(Check(f"decrease_integral:{block}", "decrease", best_i, 0.0, vi.held,
                         tol_fi, claim is not None, block=block, state=state_i,
                         reference_ok=vi.reference_ok, note=note_i,
                         detail={"quantity": "max dVbar/dt + rate over {Vbar <= 1}, "
                                             f"vertex model A_{i}", "rate": rate,
                                 "exact": exact_i, "exact_tol": tol_xi,
                                 "exact_at": "V = 1" if exact >= lam0 + rate else "V -> 0",
                                 "meets_exact": vi.note is None,
                                 "seed": [cs.seed, f"decrease_integral:{block}"],
                                 "starts": starts, "solved": solved_i}))
    return out


def _decrease_nonlinear(cs: ClaimSearch, model: str, rate: float, rng_for, starts: int,
                        claim: Claim | None = None, plant=None, label: str = "") -> list[Check]:
    """(ii)/(iii): Eq. (17) or the rigid body, PD part (d = 0) and with the integral.

    With ``claim`` (the rigid_body claim of a design that asks for the rigid body) the
    two searches are that claim, on {Vbar <= L} (L = ``design.rigid_body_level``) at
    its rate, judged by :func:`judge`; otherwise findings on {Vbar <= 1}.
    ``plant`` (QuadrotorParams of the spec's ``[uncertainty]``, Eq. 17 only): that plant
    under the nominal controller, with the integral only (its z offset makes d = 0 no
    equilibrium of the PD part), over its own {Vbar <= 1}: w = zeta_I + d_eff,
    Vbar = V + w^T P_I diag(beta) w (docs/theory/uncertainty.md); ``label`` tags it.
    """
    level = cs.spec.rigid_body_level if claim is not None else 1.0
    lnL = math.log(level)
    # the search's lower end of V: V_MIN, or two decades below a smaller level L
    lnV_lo = min(math.log(V_MIN), lnL - math.log(100.0))
    d, r = cs.design, cs.r
    rhs = cs.plant(model, plant)
    beta = np.ones(4)
    if plant is not None:
        p = cs.spec.params
        kr, cr = plant.k_thrust / p.k_thrust, plant.c_drag / p.c_drag
        rho = kr * p.mass / plant.mass
        beta = np.array([kr * p.Ixx / plant.Ixx, kr * p.Iyy / plant.Iyy, rho,
                         cr * p.Izz / plant.Izz])
        scale_d = np.array([1 / kr, 1 / kr, 1 / rho, 1 / cr])
        offset = np.array([0.0, 0.0, p.g * (1 - 1 / rho), 0.0])
    beta_w = None if plant is None else beta      # (the nominal plant: P_I's energy alone)
    beta_sx = None if beta_w is None else ca.DM(beta_w)
    K = ca.DM(d.K)
    lnV = ca.SX.sym("s")          # s = ln V
    y = ca.SX.sym("y", 12)
    V = ca.exp(lnV)
    zeta = _dilate(V, y, r)
    sigma = cs.sigma_of_zeta(zeta)
    gb, lbb, ubb = cs.state_bound_constraints(zeta)
    dnorm = float(np.linalg.norm(cs.spec.disturbance))
    checks = []
    variants = [(False, False), (True, False)] + ([(False, True)] if model == "paper" else [])
    if plant is not None:
        variants = [(True, False)]
    mg = cs.spec.params.mass * cs.spec.params.g
    Delta = cs.spec.Delta
    for integral, lemma1 in variants:
        if lemma1 and Delta is None:
            continue
        if integral:
            w = ca.SX.sym("w", 4)          # zeta_I + d (the plant's d_eff with a plant)
            dd = ca.SX.sym("d", 4)
            d_eff = dd if plant is None else ca.DM(scale_d) * dd + ca.DM(offset)
            ubar = ca.mtimes(K, y) + (w - d_eff)
            x = ca.vertcat(lnV, y, w, dd)
            extra_g = [V + cs.wQw_sx(w, beta_sx), ca.sumsqr(dd)]
            extra_lb, extra_ub = [-ca.inf, -ca.inf], [level, dnorm ** 2]
            dist = dd
        else:
            ubar = ca.mtimes(K, y)
            x = ca.vertcat(lnV, y)
            extra_g, extra_lb, extra_ub = [], [], []
            dist = ca.DM.zeros(4)
        u = cs.physical_input(ubar, sigma)
        if lemma1:       # all of Lemma 1's hypotheses: the thrust range too
            extra_g.append(u[0])
            extra_lb.append((1 - Delta) * mg)
            extra_ub.append((1 + Delta) * mg)
        sdot = rhs(sigma, u, dist)
        zdot = cs.zeta_dot(sigma, sdot)
        obj = cs.Vdot(V, zeta, zdot) + rate
        if integral:
            obj = obj + cs.cross_sx(w, cs.zeta_I_dot(y), beta_sx)
        g = ca.vertcat(cs.ellipsoid(y), *gb, *extra_g)
        lbg = [1.0, *lbb, *extra_lb]
        ubg = [1.0, *ubb, *extra_ub]
        tag = ("decrease_integral:" if integral else "decrease:") + model + (
            "+lemma1" if lemma1 else "") + label
        search = _Search(x, ca.SX.sym("p", 0), obj, g, lbg, ubg,
                         tag.replace(":", "_").replace("+", "_").replace("@", "_"))
        rng = rng_for(tag)
        n = x.numel()
        lbx = -np.inf * np.ones(n)
        ubx = np.inf * np.ones(n)
        lbx[0], ubx[0] = lnV_lo, lnL

        def proj(xv, integral=integral):
            xv = xv.copy()
            xv[0] = min(max(xv[0], lnV_lo), lnL)
            xv[1:13] = cs.project(xv[1:13])
            if integral:
                xv[13:17] = cs.w_in_ball(xv[13:17], max(level - math.exp(xv[0]), 0.0), beta_w)
                dv = xv[17:21]
                if dv @ dv > dnorm ** 2:
                    xv[17:21] = dv * dnorm / math.sqrt(dv @ dv)
            return xv

        x0 = []
        for yy in _ellipsoid_starts(rng, cs.P, starts * 4):
            Vv = math.exp(rng.uniform(lnV_lo, lnL)) if rng.uniform() < 0.7 else level
            z = yy * Vv ** r
            if not _within(z, cs):     # starts inside the spec's state bounds only
                continue
            row = [math.log(Vv), *yy]
            if integral:
                ww = cs.random_w(rng, 4, Vv, level, beta_w)
                dv = rng.normal(size=4)
                dv *= rng.uniform(0, 1) * dnorm / np.linalg.norm(dv)
                row += [*ww, *dv]
            x0.append(np.array(row) if plant is None else proj(np.array(row)))
            if len(x0) == starts:
                break
        if not x0:      # the bounds cut {V <= 1} to small V only
            x0 = [np.array([lnV_lo, *yy] + ([0.0] * 8 if integral else []))
                  for yy in _ellipsoid_starts(rng, cs.P, starts)]
        best, xb, solved = search.run(x0, [], lbx, ubx, proj)
        if xb is None:
            checks.append(Check(tag, "decrease", None, 0.0, True, 0.0, claim is not None,
                                block=None if claim is None else claim.block,
                                note="the search found no finite value",
                                detail={"rate": rate, "seed": [cs.seed, tag],
                                        "starts": len(x0), "solved": solved}))
            continue
        Vb = math.exp(xb[0])
        zb = xb[1:13] * Vb ** r
        extra = {"zeta_I_plus_d": xb[13:17], "d": xb[17:21]} if integral else {}
        ok_bounds = _within(zb, cs, tol=1e-6)
        tol_f = ROUNDOFF * (abs(rate) + abs(best))     # on the value's own scale
        verdict = judge(best, None, 0.0, tol_found=tol_f)
        checks.append(Check(
            tag, "decrease", best, 0.0, verdict.held, tol_f, claim is not None,
            block=None if claim is None else claim.block, note=verdict.note,
            state=_state(zb, V=Vb, **extra),
            detail={"quantity": (f"max dVbar/dt + rate over {{Vbar <= {level:g}}}" if integral
                                 else f"max dV/dt + rate over 0 < V <= {level:g}, PD part, "
                                      "d = 0")
                    + (", Eq. (17)" if model == "paper" else ", rigid-body model (Modelica)")
                    + ", within the spec's state bounds"
                    + ("" if plant is None else
                       f", plant {_plant_words(cs.spec, plant)} of [uncertainty]")
                    + (" and u1 in m g [1 - Delta, 1 + Delta] (all of Lemma 1's hypotheses: "
                       "at most the vertex maximum)" if lemma1 else ""), "rate": rate,
                    "V_min": math.exp(lnV_lo), "seed": [cs.seed, tag], "starts": len(x0),
                    "solved": solved, "worst_state_within_bounds": bool(ok_bounds),
                    "thrust_at_worst": _thrust_at(cs, xb, integral)}))
    return checks


#: Random plants of the range verify flies besides its two extreme corners.
RANGE_RANDOM_PLANTS = 2


def range_plants(spec: DesignSpec, seed: int = SEED) -> list:
    """The plants of ``[uncertainty]`` verify evaluates Eq. (17) on: every parameter at its
    lower end, every one at its upper end, and :data:`RANGE_RANDOM_PLANTS` uniform draws
    (from ``seed``)."""
    from fmu_qpid.params import QuadrotorParams

    r = spec.uncertainty.ranges
    base = spec.params.to_dict()
    rng = np.random.default_rng([seed, *b"plants"])
    picks = [{k: v[0] for k, v in r.items()}, {k: v[1] for k, v in r.items()}]
    picks += [{k: float(rng.uniform(*v)) for k, v in r.items()}
              for _ in range(RANGE_RANDOM_PLANTS)]
    return [QuadrotorParams(**{**base, **pick}) for pick in picks]


def _plant_words(spec: DesignSpec, plant) -> str:
    return "(" + ", ".join(f"{k} = {getattr(plant, k):.6g}" for k in spec.uncertainty.ranges) + ")"


def _within(zeta: np.ndarray, cs: ClaimSearch, tol: float = 0.0) -> bool:
    for j, e in cs.single:
        if abs(zeta[j]) > e * (1 + tol):
            return False
    for j, e in cs.pairs:
        if zeta[j] ** 2 + zeta[j + 1] ** 2 > (e * (1 + tol)) ** 2:
            return False
    return True


def _thrust_at(cs: ClaimSearch, x: np.ndarray, integral: bool) -> float:
    """The thrust u1 (N) the plant receives at a point of a nonlinear search."""
    p = cs.spec.params
    V = math.exp(x[0])
    y = x[1:13]
    z = y * V ** cs.r
    ub3 = float(cs.design.K[2] @ y) + (float(x[15] - x[19]) if integral else 0.0)
    return p.mass * (ub3 + p.g) / (math.cos(z[4]) * math.cos(z[5]))


def _bound_checks(cs: ClaimSearch, claims: Sequence[Claim], rng_for, starts: int) -> list[Check]:
    """(c)/(d): max |sigma_j| (pair radius) over {V <= 1} against eps, exact sqrt(X_jj)."""
    r = cs.r
    V = ca.SX.sym("V")
    y = ca.SX.sym("y", 12)
    c = ca.SX.sym("c", 12)
    zeta = _dilate(V, y, r)
    obj = ca.mtimes(c.T, zeta ** 2)
    search = _Search(ca.vertcat(V, y), c, obj, cs.ellipsoid(y), [1.0], [1.0], "state_bound")
    out = []
    for cl in claims:
        if cl.kind not in ("state_bound", "pair_bound"):
            continue
        names = cl.block[2:].split(",")
        idx = [STATE_NAMES.index(n) for n in names]
        cvec = np.zeros(12)
        cvec[idx] = 1.0
        exact = math.sqrt(float(np.linalg.eigvalsh(cs.X[np.ix_(idx, idx)])[-1]))
        rng = rng_for(cl.name)
        x0 = [np.concatenate([[rng.uniform(0.0, 1.0)], yy])
              for yy in _ellipsoid_starts(rng, cs.P, starts)]

        def proj(x):
            return np.concatenate([[min(max(x[0], 0.0), 1.0)], cs.project(x[1:])])
        best, xb, solved = search.run(x0, cvec, np.r_[0.0, -np.inf * np.ones(12)],
                                      np.r_[1.0, np.inf * np.ones(12)], proj)
        value = math.sqrt(max(best, 0.0)) if math.isfinite(best) else None
        # the radius at a point: a few ulps; sqrt of X's block: X = P^-1 carries
        # kappa(P) (diagonally scaled) relative round-off, halved by the sqrt
        tol_f = ROUNDOFF * exact
        tol_x = 0.5 * ROUNDOFF * cs.kappa_P * exact
        v = judge(value, exact, cl.bound, tol_found=tol_f, tol_exact=tol_x,
                  tol_meet=IPOPT_TOL * exact)
        out.append(Check(cl.name, cl.kind, value, cl.bound, v.held, tol_f, True,
                         block=cl.block,
                         state=None if xb is None else _state(xb[1:] * xb[0] ** r, V=xb[0]),
                         reference_ok=v.reference_ok, note=v.note,
                         detail={"quantity": f"max |({', '.join(names)})| over {{V <= 1}}",
                                 "exact_sqrt_X": exact, "exact_tol": tol_x,
                                 "meets_exact": v.note is None,
                                 "seed": [cs.seed, cl.name], "starts": starts,
                                 "solved": solved}))
    return out


def _thrust_checks(cs: ClaimSearch, claim: Claim, rng_for, starts: int) -> list[Check]:
    """(e): the acting ubar_3 + d_3 and u1 over {Vbar <= 1}; the plant's u1 beside them."""
    d, r, spec = cs.design, cs.r, cs.spec
    p = spec.params
    V = ca.SX.sym("V")
    y = ca.SX.sym("y", 12)
    w3 = ca.SX.sym("w3")            # (zeta_I + d)_3; the other components only shrink the set
    d3 = ca.SX.sym("d3")
    coef = ca.SX.sym("coef", 3)
    zeta = _dilate(V, y, r)
    a3 = ca.mtimes(ca.DM(d.K[2:3]), y) + w3
    cc = ca.cos(zeta[4]) * ca.cos(zeta[5])
    u1_acting = p.mass * (a3 + p.g) / cc
    u1_plant = p.mass * (a3 - d3 + p.g) / cc
    obj = coef[0] * a3 + coef[1] * u1_acting + coef[2] * u1_plant
    x = ca.vertcat(V, y, w3, d3)
    g, lbg, ubg = cs.vbar_constraints(V, y, w3, zeta)
    search = _Search(x, coef, obj, g, lbg, ubg, "thrust")
    dnorm = float(np.linalg.norm(cs.dbar))
    lbx = np.r_[0.0, -np.inf * np.ones(13), -dnorm]
    ubx = np.r_[1.0, np.inf * np.ones(13), dnorm]

    def proj(xv):
        xv = cs.project_vbar(xv, 1)
        xv[14] = min(max(xv[14], -dnorm), dnorm)
        return xv

    results = {}
    for key, coefv in (("a3_max", (1, 0, 0)), ("a3_min", (-1, 0, 0)),
                       ("u1_max", (0, 1, 0)), ("u1_min", (0, -1, 0)),
                       ("u1_plant_max", (0, 0, 1)), ("u1_plant_min", (0, 0, -1))):
        x0 = cs.vbar_starts(rng_for(f"thrust:{key}"), starts, 1,
                            lambda rng: [rng.uniform(-dnorm, dnorm)])
        best, xb, solved = search.run(x0, np.array(coefv, dtype=float), lbx, ubx, proj)
        results[key] = (math.copysign(1, sum(coefv)) * best, xb, solved, len(x0))
    # |zeta_I,3 + d_3| <= q_3^-1/2 on {Vbar <= 1} (every plant's ball with [uncertainty])
    q3 = float(d.q_vec[2]) * (1.0 if cs.ball_beta is None else float(cs.ball_beta[2]))
    a_sup = math.sqrt(float(d.K[2] @ cs.X @ d.K[2])) + 1.0 / math.sqrt(q3)
    tau = spec.thrust_tau
    lo, hi = claim.bound

    def st(key):
        xb = results[key][1]
        if xb is None:
            return None
        return _state(xb[1:13] * xb[0] ** r, V=xb[0], zeta_I_plus_d_3=xb[13], d_3=xb[14])

    def val(key):
        v = results[key][0]
        return v if math.isfinite(v) else None

    # round-off: the acting a3 = K_3 y + w3 at a point is a 13-term sum on the scale of
    # its sup; the sup's sqrt(K_3 X K_3^T) carries X = P^-1's kappa(P) (scaled)
    a_scale = math.sqrt(float(np.abs(d.K[2]) @ np.abs(cs.X) @ np.abs(d.K[2]))) + 1 / math.sqrt(q3)
    tol_af = ROUNDOFF * a_scale
    tol_ax = ROUNDOFF * (0.5 * cs.kappa_P * a_scale)
    a_max, a_min = val("a3_max"), val("a3_min")
    va = _both(_judged(a_max, a_sup, tau, tol_af, tol_ax, IPOPT_TOL * a_scale),
               _judged(a_min, -a_sup, -tau, tol_af, tol_ax, IPOPT_TOL * a_scale, lower=True))
    acting = Check("thrust:acting", "thrust", [a_min, a_max], [-tau, tau], va.held,
                   tol_af, True, block=claim.block, state=st("a3_max"),
                   reference_ok=va.reference_ok, note=va.note,
                   detail={"quantity": "range of ubar_3 + d_3 = K_3 y + (zeta_I + d)_3 over "
                                       "{Vbar <= 1}, m/s^2",
                           "exact_sup": a_sup, "exact_tol": tol_ax,
                           "meets_exact": va.note is None,
                           "exact": "sqrt(K_3 X K_3^T) + q_3^-1/2, approached as V -> 0",
                           "seed": [cs.seed, "thrust:a3_*"], "starts": starts})
    u_max, u_min = val("u1_max"), val("u1_min")
    # u1 = m (a3 + g)/(cos cos) at a point: round-off on the scale of the upper bound
    tol_u = ROUNDOFF * hi
    vu = _both(_judged(u_max, None, hi, tol_u, 0.0, 0.0),
               _judged(u_min, None, lo, tol_u, 0.0, 0.0, lower=True))
    nearer_max = u_max is not None and (u_min is None or hi - u_max < u_min - lo)
    u1 = Check("thrust", "thrust", [u_min, u_max], [lo, hi], vu.held, tol_u, True,
               block=claim.block, state=st("u1_max" if nearer_max else "u1_min"),
               reference_ok=vu.reference_ok, note=vu.note,
               detail={"quantity": "range of m (ubar_3 + d_3 + g)/(cos phi cos theta) over "
                                   "{Vbar <= 1} with |phi| <= eps_5, |theta| <= eps_6, N",
                       "state_at_min": st("u1_min"), "state_at_max": st("u1_max"),
                       "seed": [cs.seed, "thrust:u1_*"], "starts": starts})
    pu_max, pu_min = val("u1_plant_max"), val("u1_plant_min")
    vp = _both(_judged(pu_max, None, hi, tol_u, 0.0, 0.0),
               _judged(pu_min, None, lo, tol_u, 0.0, 0.0, lower=True))
    nearer_max = pu_max is not None and (pu_min is None or hi - pu_max < pu_min - lo)
    plant = Check("thrust:plant", "thrust", [pu_min, pu_max], [lo, hi], vp.held,
                  tol_u, False, block=claim.block, note=vp.note,
                  state=st("u1_plant_max" if nearer_max else "u1_plant_min"),
                  detail={"quantity": "range of the thrust the plant receives, "
                                      "m (ubar_3 + g)/(cos phi cos theta), |d_3| <= ||d||, "
                                      "over {Vbar <= 1}, N (a finding: Theorem 2 bounds "
                                      "ubar + d, not ubar)",
                          "seed": [cs.seed, "thrust:u1_plant_*"], "starts": starts})
    return [acting, u1, plant]


def _authority_checks(cs: ClaimSearch, claims: Sequence[Claim], rng_for, starts: int
                      ) -> list[Check]:
    """The rotor and torque claims: the extremes over {Vbar <= 1} (|phi| <= eps_5,
    |theta| <= eps_6, |d_j| <= dbar_j) of each commanded rotor speed squared and torque,
    with u1 = m (ubar_3 + g)/(cos phi cos theta) at the point (not the blocks' vertex
    argument), against the rotor limits and torque bounds; the exact reference is the
    blocks' closed form (:func:`fmu_qpid.artifacts.certificate.input_blocks`)."""
    from fmu_qpid.artifacts.certificate import input_blocks, rotor_rows
    from fmu_qpid.dynamics import mixing_matrix

    wanted = [c for c in claims if c.kind in ("rotor", "torque")]
    if not wanted:
        return []
    d, r, spec = cs.design, cs.r, cs.spec
    p = spec.params
    dbar = cs.dbar                   # d_eff's box with [uncertainty]
    Minv = np.linalg.inv(mixing_matrix(p))
    rpm2 = p.rpm_max ** 2
    V = ca.SX.sym("V")
    y = ca.SX.sym("y", 12)
    w = ca.SX.sym("w", 4)            # zeta_I + d
    dd = ca.SX.sym("d", 4)
    coef = ca.SX.sym("coef", 7)      # picks omega_1..4^2 / rpm_max^2 or a torque, with a sign
    zeta = _dilate(V, y, r)
    ubar = ca.mtimes(ca.DM(d.K), y) + w - dd
    u1 = p.mass * (ubar[2] + p.g) / (ca.cos(zeta[4]) * ca.cos(zeta[5]))
    u = ca.vertcat(u1, ubar[0], ubar[1], ubar[3])
    quantities = ca.vertcat(ca.mtimes(ca.DM(Minv), u) / rpm2, ubar[0], ubar[1], ubar[3])
    obj = ca.dot(coef, quantities)
    x = ca.vertcat(V, y, w, dd)
    g, lbg, ubg = cs.vbar_constraints(V, y, w, zeta)
    search = _Search(x, coef, obj, g, lbg, ubg, "authority")
    lbx = np.r_[0.0, -np.inf * np.ones(16), -dbar]
    ubx = np.r_[1.0, np.inf * np.ones(16), dbar]

    def proj(xv):
        xv = cs.project_vbar(xv, 4)
        xv[17:21] = np.clip(xv[17:21], -dbar, dbar)
        return xv

    def extreme(k: int, sign: float, tag: str):
        x0 = cs.vbar_starts(rng_for(f"authority:{tag}"), starts, 4,
                            lambda rng: rng.uniform(-1, 1, 4) * dbar)
        cv = np.zeros(7); cv[k] = sign
        best, xb, solved = search.run(x0, cv, lbx, ubx, proj)
        state = None if xb is None else _state(xb[1:13] * xb[0] ** r, V=xb[0],
                                               zeta_I_plus_d=xb[13:17].tolist(),
                                               d=xb[17:21].tolist())
        return (sign * best if math.isfinite(best) else None), state, solved, len(x0)

    X = cs.X
    out: list[Check] = []
    rows = {name: (c, h0) for name, c, h0, _ in rotor_rows(spec)}
    # the integral's ball and the disturbance's share of each block, as the blocks take them
    budget = {e.name: e for e in input_blocks(spec, d.q)}
    for cl in wanted:
        if cl.kind == "rotor":
            i = int(cl.name[len("rotor"):]) - 1
            sups, infs, scales = [], [], []
            for label in ("level", "tilt"):
                c, h0 = rows[f"rotor{i + 1}_{label}"]
                e = budget[f"rotor{i + 1}_{label}"]
                reach = (math.sqrt(max(float(c @ d.K @ X @ d.K.T @ c), 0.0))
                         + e.ball + e.disturbance)
                sups.append((h0 + reach) / rpm2)
                infs.append((h0 - reach) / rpm2)
                scales.append((abs(h0) + float(np.abs(c) @ (np.abs(d.K) @ np.abs(X)
                               @ np.abs(d.K).T) @ np.abs(c)) ** 0.5 + reach) / rpm2)
            hi, lo = 1.0, p.rpm_min ** 2 / rpm2
            found_hi, st_hi, n_hi, m_hi = extreme(i, 1.0, f"rotor{i + 1}_max")
            found_lo, st_lo, n_lo, m_lo = extreme(i, -1.0, f"rotor{i + 1}_min")
            scale = max(scales)
            tol_f, tol_x = ROUNDOFF * 100 * scale, ROUNDOFF * (0.5 * cs.kappa_P * scale)
            v = _both(_judged(found_hi, max(sups), hi, tol_f, tol_x, IPOPT_TOL * scale),
                      _judged(found_lo, min(infs), lo, tol_f, tol_x, IPOPT_TOL * scale,
                              lower=True))
            near_hi = found_hi is not None and (found_lo is None or hi - found_hi < found_lo - lo)
            out.append(Check(
                cl.name, "rotor", [found_lo, found_hi], [lo, hi], v.held, tol_f, True,
                block=cl.block, state=st_hi if near_hi else st_lo,
                reference_ok=v.reference_ok, note=v.note,
                detail={"quantity": f"range of omega_{i + 1}^2 / rpm_max^2 commanded over "
                                    "{Vbar <= 1} with |phi| <= eps_5, |theta| <= eps_6, "
                                    "|d_j| <= dbar_j (u1 at the point's attitude)",
                        "exact": "h0 +- (sqrt(c^T K X K^T c) + sqrt(c^T P_I^-1 c) + sum |c_j| dbar_j) "
                                 "at the two attitude vertices (the blocks' bound)",
                        "exact_range": [min(infs), max(sups)], "exact_tol": tol_x,
                        "solved": [n_lo, n_hi], "starts": [m_lo, m_hi],
                        "seed": [cs.seed, f"authority:rotor{i + 1}_*"]}))
        else:
            name = cl.name.split(":", 1)[1]
            j = TORQUE_INDICES[TORQUE_NAMES.index(name)]
            k = 4 + TORQUE_NAMES.index(name)
            e = budget[name]
            sup = math.sqrt(max(float(d.K[j] @ X @ d.K[j]), 0.0)) + e.ball + e.disturbance
            scale = sup
            tol_f, tol_x = ROUNDOFF * 100 * scale, ROUNDOFF * (0.5 * cs.kappa_P * scale)
            found_hi, st_hi, n_hi, m_hi = extreme(k, 1.0, f"{name}_max")
            found_lo, st_lo, n_lo, m_lo = extreme(k, -1.0, f"{name}_min")
            b = float(cl.bound)
            v = _both(_judged(found_hi, sup, b, tol_f, tol_x, IPOPT_TOL * scale),
                      _judged(found_lo, -sup, -b, tol_f, tol_x, IPOPT_TOL * scale, lower=True))
            out.append(Check(
                cl.name, "torque", [found_lo, found_hi], [-b, b], v.held, tol_f, True,
                block=cl.block, state=st_hi, reference_ok=v.reference_ok, note=v.note,
                detail={"quantity": f"range of the commanded {name} over {{Vbar <= 1}}, N m",
                        "exact": "+-(sqrt(K_j X K_j^T) + q_j^-1/2 + dbar_j)",
                        "exact_sup": sup, "exact_tol": tol_x,
                        "solved": [n_lo, n_hi], "starts": [m_lo, m_hi],
                        "seed": [cs.seed, f"authority:{name}_*"]}))
    return out


def _initial_checks(cs: ClaimSearch, claim: Claim | None) -> list[Check]:
    spec, d = cs.spec, cs.design
    if spec.sigma0 is None:
        return []
    zeta0 = sigma_to_zeta(np.array(spec.sigma0))
    V_rf = float(cs.lyap.rootfinder_function()(zeta0)[0])
    V_nw = float(cs.lyap.newton_function()(zeta0)[0])
    V_np = float(solve_V(zeta0, d.P, d.weights))
    level = spec.initial_level
    qd = spec.delta_d
    # three computations of one number: each is a counterexample if above the level
    # beyond V's accuracy (TOL_V, relative); their disagreement says one is wrong
    agree = abs(V_rf / V_np - 1) <= TOL_V and abs(V_nw / V_np - 1) <= TOL_V
    tol = TOL_V * max(V_rf, V_np)
    held = max(V_rf, V_nw, V_np) <= level + tol
    out = [Check("initial_set", "initial_set", V_rf, level, bool(held), tol,
                 claim is not None, block="f:initial", state=_state(zeta0, V=V_rf),
                 reference_ok=bool(agree),
                 detail={"V_newton": V_nw, "V_runtime": V_np, "initial_condition":
                         spec.initial_condition, "sigma0_P_sigma0": float(zeta0 @ d.P @ zeta0)}),
           Check("initial_set:Vbar0", "initial_set", V_rf + qd, 1.0,
                 bool(max(V_rf, V_nw, V_np) + qd <= 1 + tol), tol,
                 claim is not None and spec.initial_condition == "theorem2", block="f:initial",
                 detail={"quantity": "Vbar(0) = V(sigma_0) + d^T P_I d (Eq. 36)",
                         "q_d2": qd})]
    return out


def claim_checks(design: Design, spec: DesignSpec, claims: Sequence[Claim], *,
                 seed: int = SEED, starts: int = STARTS, models=("paper", "rigid_body"),
                 timings: dict | None = None, sampled_flight: Callable | None = None
                 ) -> list[Check]:
    """Part 2 of the module docstring, one Check per search (``sampled_flight``: see
    :func:`verify`)."""
    by_name = {c.name: c for c in claims}

    def rng_for(tag: str):
        return np.random.default_rng([seed, *tag.encode()])

    timings = {} if timings is None else timings
    cs = ClaimSearch(design, spec, seed)
    out: list[Check] = []
    t0 = time.perf_counter()
    out.extend(_decrease_vertices(cs, by_name, rng_for, starts))
    timings["decrease_vertices"] = time.perf_counter() - t0
    rates = [c.bound for c in claims if c.kind == "decrease"]
    rate = rates[0] if rates else float(design.gamma)
    rigid = by_name.get("rigid_body")
    for model in models:
        t0 = time.perf_counter()
        claim = rigid if model == "rigid_body" else None
        try:
            out.extend(_decrease_nonlinear(cs, model, rate if claim is None else claim.bound,
                                           rng_for, NONLINEAR_FACTOR * starts, claim))
        except ImportError as exc:          # pymoca missing: no rigid-body model
            # (a claim that cannot be judged does not pass)
            out.append(Check(f"decrease:{model}", "decrease", None, 0.0, claim is None, 0.0,
                             claim is not None, detail={"skipped": str(exc)}))
        timings[f"decrease_{model}"] = time.perf_counter() - t0
    if spec.uncertainty is not None and "paper" in models:
        t0 = time.perf_counter()
        for k, pp in enumerate(range_plants(spec, seed)):
            out.extend(_decrease_nonlinear(cs, "paper", rate, rng_for,
                                           NONLINEAR_FACTOR * starts, plant=pp,
                                           label=f"@plant{k}"))
        timings["decrease_paper_plants"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    out.extend(_bound_checks(cs, claims, rng_for, starts))
    thrust = by_name.get("thrust")
    if thrust is not None:
        out.extend(_thrust_checks(cs, thrust, rng_for, starts))
    out.extend(_authority_checks(cs, claims, rng_for, starts))
    out.extend(_initial_checks(cs, by_name.get("initial_set")))
    timings["bounds_thrust_initial"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    out.extend(_noise_checks(design, claims, rng_for, starts))
    timings["noise"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    out.extend(_sampled_checks(design, claims, rng_for, starts, models, sampled_flight))
    timings["sampled"] = time.perf_counter() - t0
    return out


#: Fresh boundary starts per start of part 2 that the sampled re-flight draws.
SAMPLED_RUNS_PER_START = 2


def _sampled_checks(design: Design, claims: Sequence[Claim], rng_for, starts: int,
                    models, flight: Callable | None) -> list[Check]:
    """The claim of a passed sampled test, flown again from starts the test did not fly.

    ``flight(design, runs, seed, model)`` (the CLI passes
    :func:`toolbox.studies.sampled_check.reflight`, a layer above this one) flies
    ``SAMPLED_RUNS_PER_START * starts`` random points of {Vbar(0) = 1} drawn with a seed
    from verify's own (never the test's), each with a corner of the d box (and of the
    parameter box), at the tested period and law with the integral for the test's horizon,
    on Eq. (17) and, if the test flew it and ``models`` has it, on the rigid body. A run
    that diverges, breaks a state, thrust or rotor claim, or ends above the test's V level
    is a counterexample (the test's own judge); so is a period the runtime refuses. Without
    ``flight`` the claim is not judged, and a claim not judged does not pass. A
    ``noise:level`` claim (a passed noisy flight of the test) is judged on the flight's
    ``noise`` entry, the same starts with noise uniform in [design] noise, against V_claim
    (``sampled:noise:<model>``), and where the test flew a bias too, on its ``bias`` entry
    (``sampled:bias:<model>``). For the semi-implicit law the loop's rest points are judged
    as well (:func:`_rest_point_check`).
    """
    from fmu_qpid.artifacts.design import SampleTimeError
    from toolbox.sim import batch

    claim = next((c for c in claims if c.kind == "sampled"), None)
    if claim is None:
        return []
    level = next((c for c in claims if c.kind == "noise_level"), None)
    rec = design.sampled_test
    runs = SAMPLED_RUNS_PER_START * starts
    seed = int(rng_for("sampled").integers(1, 2 ** 31))
    if seed == int(rec["seed"]):
        seed += 1
    h, law, horizon = float(rec["h"]), str(rec["law"]), float(rec["horizon"])
    out = [_rest_point_check(design, claim, rec)] if law == "semi_implicit" else []
    flown_models = ["paper"] + (["rigid_body"] if rec.get("rigid_body") and "rigid_body" in models
                                else [])
    # (noise:level is the noisy flights' claim: flown again on the models the test flew)
    noisy_models = set() if level is None else set(rec["noise"]["flights"])
    bias_models = set() if level is None else set(
        (rec["noise"].get("bias") or {}).get("flights") or ())
    for model in flown_models:
        detail = {"runs": runs, "seed": seed, "h": h, "law": law, "horizon": horizon,
                  "model": model}
        judged = [(f"sampled:{model}", claim, None)] + (
            [(f"sampled:noise:{model}", level, "noise")] if model in noisy_models else []) + (
            [(f"sampled:bias:{model}", level, "bias")] if model in bias_models else [])

        def unjudged(name: str, cl: Claim, why: str) -> Check:
            # (a claim not judged does not pass)
            return Check(name, cl.kind, None, float(cl.bound), False, 0.0, True,
                         block=cl.block, detail={**detail, "skipped": why})

        if flight is None:
            out.extend(unjudged(name, cl, "not flown: verify() was called without "
                                "sampled_flight (qpid verify passes "
                                "toolbox.studies.sampled_check.reflight)")
                       for name, cl, _ in judged)
            continue
        try:
            flown = dict(flight(design, runs, seed, model))
        except SampleTimeError as exc:
            out.extend(unjudged(name, cl, f"the runtime refuses it: {exc}")
                       for name, cl, _ in judged)
            continue
        labels, sigma0 = flown.pop("labels"), flown.pop("sigma0")
        for name, cl, key in judged:
            f = dict(flown if key is None else flown.get(key) or {})
            if not f:
                out.append(unjudged(name, cl, "the flight returned no noisy runs"))
                continue
            f.pop("noise", None)
            f.pop("bias", None)
            fails = sorted(f.pop("fails"))
            value = f["V_max_settled_max"] if key else f["V_end_max"]
            out.append(Check(
                name, cl.kind, value, float(cl.bound), not fails, 0.0, True, block=cl.block,
                state=_state(sigma_to_zeta(sigma0[fails[0][1]])) if fails else None,
                detail={**detail, **({"noise": batch.BOX_SIGNALS[
                    "uniform" if key == "noise" else key]} if key else {}),
                        **f, "counterexamples": [
                            f"{labels[i]}: {what}" + ("" if math.isinf(t) else f" (t = {t:.4g} s)")
                            for t, i, what in fails[:3]]}))
    return out


def _rest_point_check(design: Design, claim: Claim, rec: Mapping[str, Any]) -> Check:
    """The sampled claim against the semi-implicit loop's rest points at the tested period
    (:func:`toolbox.sim.rest.trapping`, no flight): one above the test's V level that lies
    inside Theorem 2's set (a start, zeta_I(0) = 0 and d = its balance, from which the loop
    never gets below that level) or attracts (flights near it end there) is a
    counterexample whatever the flights show. The value is the largest V of such a rest
    point or of one inside the set (0, the origin, if none is found; a root of det N of
    even multiplicity is not found, docs/sample-time.md)."""
    from toolbox.sim.rest import rest_points, scan_range, trapping

    h, level = float(rec["h"]), float(rec["V_end_level"])
    found = rest_points(design, h)
    bad = trapping(found, level)
    worst = max(trapping(found, 0.0), key=lambda r: r.V, default=None)   # (any V: the value)
    return Check(
        "sampled:rest_points", claim.kind, 0.0 if worst is None else worst.V, level,
        not bad, 0.0, True, block=claim.block,
        state=None if worst is None else _state(sigma_to_zeta(worst.sigma)),
        detail={"h": h, "law": "semi_implicit", "V_range": list(scan_range(design, h)),
                "rest_points": [r.to_dict() for r in found],
                "counterexamples": [
                    f"the loop rests at V = {r.V:.4g} (Vbar {r.Vbar:.3g}) with zeta_I + d = "
                    f"{np.round(r.balance, 6).tolist()}" for r in bad[-3:]]})


#: Pairs (zeta, zeta + Delta) per start that the noise search draws.
NOISE_PAIRS = 100


def _noise_checks(design: Design, claims: Sequence[Claim], rng_for, starts: int) -> list[Check]:
    """The Lipschitz claims of a noise record (docs/theory/noise.md) against a random search:
    ``starts * NOISE_PAIRS`` pairs with zeta on {V = v}, v log-uniform in [V_floor, 1] (in
    [V_1, 1] for the integral rate, whose claim covers that range only), and
    Delta at a vertex or inside the error box; the largest |Delta ubar| and |Delta zeta_I'|
    of the runtime's floored law are counterexamples if above L_u, L_rho (by more than the
    round-off of the two evaluations)."""
    from fmu_qpid.noise import zeta_noise

    wanted = {c.name: c for c in claims if c.kind == "noise"}
    if not wanted:
        return []
    rec = design.certificate["noise"]
    Vf, V1 = float(rec["V_floor"]), float(rec["V_1"])
    nz = zeta_noise(design.design_spec().noise, design.P)
    ctrl = ImplicitPID(design, V_floor=Vf, allow_uncertified=True)
    C = np.linalg.cholesky(np.linalg.inv(design.P))
    rng = rng_for("noise")
    zI = (0.0, 0.0, 0.0, 0.0)
    worst = {"noise:command": (0.0, None), "noise:integral_rate": (0.0, None)}
    scale = {"noise:command": 0.0, "noise:integral_rate": 0.0}
    for k in range(starts * NOISE_PAIRS):
        u = rng.standard_normal(12)
        lo = Vf if k % 4 < 2 or V1 > 1 else V1     # (half the pairs from [V_1, 1])
        v = float(np.exp(rng.uniform(np.log(lo), 0.0)))
        z = (C @ (u / np.linalg.norm(u))) * v ** design.weights        # V(z) = v
        delta = nz * (np.sign(rng.standard_normal(12)) if k % 2 else rng.uniform(-1, 1, 12))
        a, b = ctrl.law(z, zI), ctrl.law(z + delta, zI)
        pairs = [("noise:command", a.ubar, b.ubar)]
        if v >= V1:
            pairs.append(("noise:integral_rate", a.zeta_I_dot, b.zeta_I_dot))
        for name, x, y in pairs:
            val = float(np.linalg.norm(np.subtract(x, y)))
            scale[name] = max(scale[name], float(np.abs(x).max() + np.abs(y).max()))
            if val > worst[name][0]:
                worst[name] = (val, z + 0.0)
    out = []
    for name, c in wanted.items():
        val, z = worst[name]
        tol = ROUNDOFF * scale[name]
        v = judge(val, None, float(c.bound), tol_found=tol)
        out.append(Check(name, "noise", val, float(c.bound), v.held, tol, True, block=c.block,
                         state=None if z is None else _state(z), reference_ok=v.reference_ok,
                         note=v.note, detail={"pairs": starts * NOISE_PAIRS, "V_floor": Vf,
                                              "ratio_to_bound": val / float(c.bound)}))
    return out


def record_checks(design: Design) -> list[Check]:
    """What every loader checks before it flies the design, judged here too (the
    verifier reads the design without that gate, :func:`load_for_verify`).

    ``certificate``: the certificate in P-form
    (:func:`fmu_qpid.artifacts.certificate.certificate_problem`: every block the spec needs is
    listed and holds with its room), which the claims of part 2 take as given;
    ``sample_time_table``: the stored h*(V) tables against K
    (:func:`toolbox.sim.hold.verify_sample_time`, scipy), which the safe sample times
    flown come from. Both decide the exit code.
    """
    from fmu_qpid.artifacts.certificate import certificate_problem
    from fmu_qpid.artifacts.design import SampleTimeError

    from toolbox.sim.hold import verify_sample_time

    problem = certificate_problem(design)
    try:
        verify_sample_time(design)
        stale = None
    except (SampleTimeError, ValueError) as exc:
        stale = str(exc)
    return [Check(name, "record", why is None, True, why is None, 0.0, True,
                  detail={} if why is None else {"reason": why})
            for name, why in (("certificate", problem), ("sample_time_table", stale))]


def verify(design: Design | str, spec: DesignSpec | None = None, *, seed: int = SEED,
           starts: int = STARTS, models=("paper", "rigid_body"),
           progress: Callable[[str], None] | None = None,
           sampled_flight: Callable | None = None) -> Report:
    """Run every check of the module docstring on ``design``; the :class:`Report`.

    Parameters
    ----------
    design : Design, built-in name or JSON path (a name or path is read here, once, by
        :func:`fmu_qpid.artifacts.resolve.load_design`: no certificate gate).
    spec : replaces the design's spec when given.
    seed, starts : the multistart of part 2 (every search draws its starts from
        ``numpy.random.default_rng([seed, *name])``).
    models : nonlinear plants of part 2 ("paper": Eq. 17, "rigid_body").
    sampled_flight : ``f(design, runs, seed, model) -> dict`` that flies a passed sampled
        test again from fresh starts (:func:`toolbox.studies.sampled_check.reflight`,
        which ``qpid verify`` passes; it lives a layer above), with its noisy flight under
        ``"noise"`` where the test flew one, or None: then the ``sampled`` (and
        ``noise:level``) claim of a tested design is not judged and does not pass.
    """
    wall = time.perf_counter()
    overridden = spec is not None      # (the records are the design's own spec's)
    d = load_for_verify(design if isinstance(design, Design) else load_design(design), spec)
    spec = d.design_spec()
    claims = preflight(d)
    timings: dict[str, float] = {}
    say = progress or (lambda s: None)
    say("simulating the closed loop for the agreements")
    t0 = time.perf_counter()
    traj = trajectory(d, spec)
    timings["trajectory"] = time.perf_counter() - t0
    say("the casadi graph against the runtime")
    t0 = time.perf_counter()
    checks = symbolic_checks(d, spec, seed, traj)
    timings["symbolic"] = time.perf_counter() - t0
    if not overridden:
        checks = record_checks(d) + checks
    say("the claims by optimisation (IPOPT)")
    checks += claim_checks(d, spec, claims, seed=seed, starts=starts, models=models,
                           timings=timings, sampled_flight=sampled_flight)
    return Report(d.name, checks, claims, seed, starts, time.perf_counter() - wall, timings)


def format_report(rep: Report) -> list[str]:
    """One line per check: held or not, the number, the bound and the tolerance."""
    def num(v):
        if v is None:
            return "-"
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(num(x) for x in v) + "]"
        if isinstance(v, bool):
            return str(v)
        return f"{v:.6g}"
    lines = []
    for c in rep.checks:
        if c.kind == "record":
            mark = "ok  " if c.held else "FAIL"
            lines.append(f"  {mark}  {c.name}: {'holds' if c.held else c.detail['reason']}")
            continue
        if c.detail.get("skipped"):
            lines.append(f"  skip  {c.name}: {c.detail['skipped']}")
            continue
        if c.claim:
            mark = "FAIL" if not c.held else ("REF!" if not c.reference_ok else "ok  ")
        else:
            mark = "    " if c.held else "note"
        extra = ""
        if "exact_generalised_eigenvalue" in c.detail:
            extra = f"  exact {c.detail['exact_generalised_eigenvalue']:.6g}"
        elif "exact_sqrt_X" in c.detail:
            extra = f"  exact {c.detail['exact_sqrt_X']:.6g}"
        elif "exact_sup" in c.detail:
            extra = f"  exact sup {c.detail['exact_sup']:.6g}"
        elif "exact" in c.detail and isinstance(c.detail["exact"], float):
            extra = f"  exact {c.detail['exact']:.6g}"
        elif "reason" in c.detail:
            extra = f"  {c.detail['reason']}"
        where = ""
        if c.kind == "decrease" and not c.claim and c.state is not None:
            s = c.state
            where = ("  at V = {:.3g}, phi = {:.3g}, theta = {:.3g}, psi_dot = {:.3g}"
                     .format(s["V"], s["phi"], s["theta"], s["psi_dot"]))
        blk = f" [{c.block}]" if c.block else ""
        lines.append(f"  {mark}  {c.name}{blk}: {num(c.value)} (bound {num(c.bound)}, "
                     f"tol {c.tol:.0e}){extra}{where}")
        if not c.reference_ok:
            lines.append("        the search exceeds the exact reference: the reference (or "
                         "the search) is wrong")
        if c.note:
            lines.append(f"        note: {c.note}")
    return lines


def verdict_lines(rep: Report) -> list[str]:
    """What decides ``qpid verify``'s exit code, one sentence each (empty when it is 0):
    the claims with a counterexample, then the exact references a search contradicted."""
    def names(checks):
        return ", ".join(f"{c.name} [block {c.block}]" if c.block else c.name for c in checks)
    out = []
    if rep.failed():
        out.append("claim(s) that do not hold (a counterexample, found or exact, above "
                   "the bound): " + names(rep.failed()))
    if rep.contradicted():
        out.append("exact reference(s) contradicted (the search found a value above the "
                   "exact maximum: the reference or the search is wrong, not the claim): "
                   + names(rep.contradicted()))
    return out
