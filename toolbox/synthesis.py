"""LMI synthesis of the implicit PID gains (Theorem 2, Corollary 1).

Find X, Y with the blocks of Eq. (29) (K = Y X^-1, P = X^-1), gamma fixed or
maximised by bisection. gamma X is bilinear, so gamma_max comes from a
bisection on feasibility, which is monotone in gamma (X H + H X > 0).

Close to gamma_max the gains blow up, so by default the result backs off to
gamma = (1 - beta) gamma_max and a second solve minimises mu with
K X K^T <= mu I: the largest control effort over the certified set {V <= 1}.

The same machinery serves any system given as vertex matrices A_i, an input
matrix B and dilation weights r (:func:`synthesize_generic`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import scipy.linalg

from fmu_qpid.params import STATE_NAMES, DesignSpec

from .embedding import input_matrix, vertices
from .lmi import (InfeasibleError, LMIData, LMIProblem, balancing_scale, check_blocks,
                  bisect_gamma, default_groups, lmi_blocks, quadrotor_data,
                  scale_from_small_gamma, solve_with_rescaling, solver_options)

#: Channels of the "decoupled" structure (sigma indices): x-chain, y-chain, z, psi.
CHANNELS = ((0, 2, 4, 8), (1, 3, 5, 9), (6, 10), (7, 11))
INPUT_CHANNELS = ((0,), (1,), (2,), (3,))


@dataclass(frozen=True)
class Synthesis:
    """A synthesised design: gains, certificate, margins re-measured with numpy."""

    feasible: bool
    gamma: float
    gamma_max: float
    K: np.ndarray
    P: np.ndarray
    X: np.ndarray
    Y: np.ndarray
    blocks: Mapping[str, Mapping[str, Any]]
    solver: str
    status: str
    backoff: float
    history: tuple[tuple[float, bool], ...] = ()
    wall_time_s: float = 0.0
    data: LMIData | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def min_margin(self) -> float:
        return min(b["margin"] for b in self.blocks.values())

    def binding(self) -> list[str]:
        """The binding blocks at the returned gamma: non-negligible duals of the SDP."""
        return list(self.extra.get("binding", []))

    def verify(self) -> bool:
        """Re-check every block with numpy, independently of the solver."""
        return all(b["held"] for b in check_blocks(lmi_blocks(self.data, self.X, self.Y)).values())

    def closed_loop(self) -> dict[str, float]:
        """max |K|, the fastest frozen closed-loop mode at V = 1 over the vertices (1/s)."""
        fast = max(float(np.abs(np.linalg.eigvals(A + self.data.B @ self.K)).max())
                   for A in self.data.A_list)
        return {"max_abs_K": float(np.abs(self.K).max()), "fastest_mode_V1": fast}

    def summary(self) -> dict[str, Any]:
        return {"feasible": self.feasible, "gamma": self.gamma, "gamma_max": self.gamma_max,
                "backoff": self.backoff, "min_margin": self.min_margin, "solver": self.solver,
                "status": self.status,
                "blocks": {k: dict(v) for k, v in self.blocks.items()},
                **self.closed_loop(), "wall_time_s": self.wall_time_s, **self.extra}


def reference_scale(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A diagonal scaling for synthesis: balance A + B K_lqr (K_lqr: LQR with Q = I, R = I)."""
    try:
        Pc = scipy.linalg.solve_continuous_are(A, B, np.eye(A.shape[0]), np.eye(B.shape[1]))
        return balancing_scale(A - B @ (B.T @ Pc))
    except (np.linalg.LinAlgError, ValueError):
        return balancing_scale(A + np.eye(A.shape[0]))


def synthesize_data(make_data: Callable[[float], LMIData], *, gamma: float | str = "max",
                    solver: str = "clarabel", backoff: float = 0.05, tol: float = 1e-3,
                    scale: np.ndarray | None = None, state_names=None, input_names=None,
                    progress=None, diagnose: Callable[[float], str] | None = None,
                    solver_opts: Mapping[str, Any] | None = None,
                    bracket: tuple[float, float] | None = None) -> Synthesis:
    """Synthesis on any LMIData factory gamma -> data (the generic core)."""
    t0 = time.perf_counter()
    solver_opts = solver_options(solver, solver_opts)
    d0 = make_data(1.0)
    if scale is None:
        scale = reference_scale(d0.A_list[0], d0.B)

    # A scale from a well-posed solve at a small gamma, then one compiled problem
    # (gamma a parameter) for the whole bisection.
    small = scale_from_small_gamma(make_data(0.01), solver, scale, solver_opts)
    scale = scale if small is None else small
    problem = LMIProblem(d0, solver, scale, solver_opts=solver_opts)

    def feasible(g: float) -> bool:
        status, X, Y, _ = problem.solve(g)
        if X is None:
            return False
        return all(b["held"] for b in check_blocks(lmi_blocks(make_data(g), X, Y)).values())

    if gamma == "max":
        gmax, history = bisect_gamma(feasible, tol, progress, bracket=bracket)
        if gmax is None:
            raise InfeasibleError(diagnose(1e-6) if diagnose else "infeasible for every gamma > 0")
        g = (1 - backoff) * gmax
    else:
        g = float(gamma)
        if not (math.isfinite(g) and g > 0):
            raise ValueError(f"gamma = {gamma!r}; expected a number > 0 or 'max'")
        gmax, history = math.nan, ()
        backoff = 0.0
    data = make_data(g)
    # The plain (max-margin) problem at the chosen gamma, rescaled until its
    # margin t means something; its duals name the binding blocks ((a), (b)
    # always bind when the margin is maximised, so only (c)-(f) are reported).
    status, X, Y, _, plain = solve_with_rescaling(data, solver, scale, solver_opts=solver_opts)
    mu = None
    active = [a for a in plain.active() if not a.startswith(("a", "b:"))] if X is not None else []
    if X is not None and backoff > 0:
        # Bound the control effort, keeping half of the plain margin so that the
        # backed-off design keeps room in (a) rather than sitting on its edge.
        gb = LMIProblem(data, solver, plain.scale, gain_bound=True, solver_opts=solver_opts,
                        margin_floor=0.5 * plain.margin)
        out = gb.solve()
        if out[1] is not None:
            status, X, Y, mu = out
    if X is None:
        raise InfeasibleError(diagnose(g) if diagnose else f"infeasible at gamma = {g:.6g}")
    blocks = check_blocks(lmi_blocks(data, X, Y, state_names, input_names))
    failed = [k for k, b in blocks.items() if not b["held"]]
    if failed:
        raise InfeasibleError(f"the solver returned {status!r} at gamma = {g:.6g} but numpy finds "
                              f"block(s) {failed} violated; no gains are returned")
    P = np.linalg.inv(X)
    P = 0.5 * (P + P.T)
    K = Y @ P
    names = list(state_names) if state_names is not None else None
    binding = [_block_label(a, names, input_names) for a in active]
    return Synthesis(True, g, gmax, K, P, X, Y, blocks, solver, status, backoff,
                     tuple(history), time.perf_counter() - t0, data,
                     {"effort_bound_mu": mu, "binding": binding})


def _block_label(name: str, state_names, input_names) -> str:
    """a3, c:4 -> c:phi, e:0 -> e:thrust (the labels of lmi_blocks)."""
    kind, _, idx = name.partition(":")
    if kind in ("c", "d") and idx.isdigit() and state_names:
        j = int(idx)
        return f"c:{state_names[j]}" if kind == "c" else f"d:{state_names[j]},{state_names[j + 1]}"
    if kind == "e" and idx.isdigit() and input_names:
        return f"e:{input_names[int(idx)]}"
    return name


def synthesize_generic(A_list: Sequence[np.ndarray], B: np.ndarray, weights: Sequence[float], *,
                       gamma: float | str = "max", kappa: float = 0.0,
                       state_bounds: Sequence[tuple[int, float]] = (),
                       input_bounds: Sequence[tuple[Sequence[float], float]] = (),
                       x0: Sequence[float] | None = None, **kw) -> Synthesis:
    """Synthesis for any homogeneous system given by vertices (a course's own plant).

    Requires D_r(l) A_i D_r(l)^-1 = l A_i and D_r(l) B = l B for the weights r
    (checked). ``x0`` adds block (f) with w = x0 (V(x0) <= 1); ``state_bounds``
    (j, eps) and ``input_bounds`` (row c, b) add blocks (c) and (e).
    """
    A_list = tuple(np.asarray(A, dtype=float) for A in A_list)
    B = np.asarray(B, dtype=float)
    r = np.asarray(weights, dtype=float)
    n = r.size
    if B.ndim != 2 or B.shape[0] != n:
        raise ValueError(f"B has shape {B.shape}; expected ({n}, m) for {n} weights")
    lam = 1.7
    D = np.diag(lam ** r)
    for i, A in enumerate(A_list, 1):
        if A.shape != (n, n):
            raise ValueError(f"A_{i} has shape {A.shape}; expected ({n}, {n})")
        if not np.allclose(D @ A @ np.linalg.inv(D), lam * A, rtol=1e-9, atol=1e-12):
            raise ValueError(f"A_{i} is not homogeneous of degree -1 for weights {r.tolist()}: "
                             "D_r(l) A D_r(l)^-1 = l A fails")
    if not np.allclose(D @ B, lam * B, rtol=1e-9, atol=1e-12):
        raise ValueError(f"B is not homogeneous for weights {r.tolist()}: rows with B != 0 need r = 1")
    w = None if x0 is None else np.asarray(x0, dtype=float)

    def make(g):
        return LMIData(A_list, B, r, g, kappa, None, tuple(state_bounds), (),
                       tuple((np.asarray(c, dtype=float), b) for c, b in input_bounds), w)

    return synthesize_data(make, gamma=gamma, **kw)


def _quad_diagnose(spec: DesignSpec, groups, kappa, A_list, B, channels, input_channels, solver):
    """Name the block (group) that makes a quadrotor spec infeasible, by elimination."""
    labels = {"bounds": "state bounds (c)/(d)", "thrust": "thrust block (e)",
              "initial": "initial condition (f)"}
    scale = reference_scale(A_list[0], B)

    def feasible(g, gs):
        data = quadrotor_data(spec, g, frozenset(gs), kappa=kappa, A_list=A_list, B=B,
                              channels=channels, input_channels=input_channels)
        return solve_with_rescaling(data, solver, scale, passes=2)[1] is not None

    def diagnose(g):
        if spec.sigma0 is not None and "bounds" in groups:
            for name, eps in spec.constraints.bounds.items():
                v = spec.sigma0[STATE_NAMES.index(name)]
                if abs(v) > eps:
                    return (f"initial state lies outside every admissible ellipsoid: "
                            f"sigma0[{name}] = {v:.4g} exceeds its bound {eps:.4g} - "
                            f"shrink sigma0 or relax the bound on {name}")
        if not feasible(g, ()):
            return (f"decrease LMI (a) with (b) is infeasible at gamma = {g:.3g} on Lemma 1's "
                    "vertices: lower gamma, or reduce Delta / the psi_dot bound")
        alone = [x for x in sorted(groups) if not feasible(g, (x,))]
        if alone:
            return (f"infeasible at gamma = {g:.3g}: {' and '.join(labels[x] for x in alone)} "
                    "alone conflicts with (a)+(b)" + _hint(alone, spec))
        pairs = [(a, b) for i, a in enumerate(sorted(groups)) for b in sorted(groups)[i + 1:]
                 if not feasible(g, (a, b))]
        which = "; ".join(f"{labels[a]} with {labels[b]}" for a, b in pairs) or "all blocks together"
        hint = (" (e) needs a large q, (f) a small q: q ||d||^2 = "
                f"{spec.delta_d:.3g} shrinks the admissible set by 1 - q||d||^2")
        return f"infeasible at gamma = {g:.3g}: {which} conflict jointly -{hint}"
    return diagnose


def _hint(groups, spec):
    if "initial" in groups:
        return (f" - the initial state needs V(sigma0) <= {spec.initial_level:.3g}: shrink sigma0, "
                "relax the bounds, or lower q")
    if "bounds" in groups:
        return " - relax the state bounds"
    return " - raise Delta or q"


def gamma_max_by_status(spec: DesignSpec, solver: str, *, tol: float = 5e-3,
                        bracket: tuple[float, float] | None = None, progress=None,
                        solver_opts: Mapping[str, Any] | None = None) -> tuple[float, list]:
    """gamma_max as one solver sees it: feasible = status optimal(_inaccurate)
    with margin t > 0, no numpy check (for cross-checking solvers; no gains)."""
    groups = default_groups(spec)
    A_list = tuple(vertices(spec))
    B = input_matrix(spec)
    def make(g):
        return quadrotor_data(spec, g, groups, A_list=A_list, B=B)

    problem = LMIProblem(make(1.0), solver, scale_from_small_gamma(make(0.01), "clarabel"),
                         solver_opts=solver_options(solver, solver_opts))
    gmax, history = bisect_gamma(lambda g: problem.solve(g)[1] is not None, tol, progress,
                                 bracket=bracket)
    return gmax, history


def synthesize(spec: DesignSpec, *, gamma: float | str | None = None, kappa: float | None = None,
               structure: str | None = None, solver: str | None = None,
               backoff: float | None = None, tol: float = 1e-3, progress=None,
               params=None, solver_opts: Mapping[str, Any] | None = None,
               bracket: tuple[float, float] | None = None) -> Synthesis:
    """Synthesise K for a quadrotor spec (Eq. 29 in full); options default to the spec's."""
    gamma = spec.gamma if gamma is None else gamma
    kappa = spec.kappa if kappa is None else kappa
    structure = spec.structure if structure is None else structure
    solver = spec.solver if solver is None else solver
    backoff = spec.backoff if backoff is None else backoff
    if structure not in ("full", "decoupled"):
        raise ValueError(f"structure = {structure!r}; expected 'full' or 'decoupled'")
    groups = default_groups(spec)
    A_list = tuple(vertices(spec))
    B = input_matrix(spec)
    ch, ich = (CHANNELS, INPUT_CHANNELS) if structure == "decoupled" else (None, None)

    def make(g):
        return quadrotor_data(spec, g, groups, kappa=kappa, A_list=A_list, B=B, channels=ch,
                              input_channels=ich)

    make(1.0)  # raises the thrust-margin message early
    res = synthesize_data(make, gamma=gamma, solver=solver, backoff=backoff, tol=tol,
                          state_names=STATE_NAMES, input_names=["thrust"], progress=progress,
                          diagnose=_quad_diagnose(spec, groups, kappa, A_list, B, ch, ich, solver),
                          solver_opts=solver_opts, bracket=bracket)
    return replace(res, extra={**res.extra, "structure": structure, "kappa": kappa,
                               "Delta": spec.Delta, "q": spec.q})
