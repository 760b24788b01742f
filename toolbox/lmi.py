"""The LMIs of Theorem 2 (Eq. 29, reconstructed in NOTES.md) and certification.

Unknowns X = X^T (12x12), Y (4x12), gamma > 0; P = X^-1, K = Y X^-1.

(a) A_i X + X A_i^T + B Y + Y^T B^T + (gamma + kappa)(X H + H X) <= 0, i = 1..8
(b) X H + H X > 0,  X > 0
(c) [[eps_j^2 X, X e_j], [e_j^T X, 1]] >= 0       (|sigma_j| <= eps_j, j = 5..12)
(d) [[eps^2 X, X E_12], [E_12^T X, I_2]] >= 0     ((x, y) and (vx, vy) radii)
(e) [[X, Y^T e3], [e3^T Y, (tau^2 - q^-1/2 - q^-1)/(1 + q^-1/2)]] >= 0   (thrust)
(f) [[1, w^T], [w, X]] >= 0, w = D_r(1/(1 - q||d||^2)) zeta_0             (Eq. 32)

The raw LMIs are badly scaled (B K reaches 1e5 against modes of 0.4 1/s), so
the solver works on a diagonally balanced copy, X~ = S X S, A~ = S A S^-1,
B~ = S B, Y~ = Y S, which leaves every block congruent to the original. The
result is then re-checked block by block with numpy in the original
coordinates (:func:`check_blocks`): a solver status alone is never trusted.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import scipy.linalg

from fmu_qpid.coordinates import WEIGHTS, dilation, sigma_to_zeta
from fmu_qpid.params import STATE_NAMES, DesignSpec

from .embedding import input_matrix, vertices

#: Relative margin that a block must show, min eig / norm, to count as held.
HOLD_TOL = 0.0
#: The solver sees the bounds of (c)-(f) tightened by this fraction, so that
#: a solution on the boundary still passes the exact numpy check.
TIGHTEN = 1e-6


class InfeasibleError(RuntimeError):
    """No certificate (or design) exists for the request; the message says which block."""


# -- the blocks, numerically ----------------------------------------------------
def thrust_bound(spec: DesignSpec) -> float | None:
    """(tau^2 - q^-1/2 - q^-1)/(1 + q^-1/2) of block (e), or None without Delta."""
    tau = spec.thrust_tau
    if tau is None:
        return None
    q = spec.q
    return (tau * tau - q ** -0.5 - 1.0 / q) / (1.0 + q ** -0.5)


def initial_vector(spec: DesignSpec, weights: np.ndarray = WEIGHTS) -> np.ndarray | None:
    """w = D_r(1/level) T(psi_0) sigma_0 of block (f), or None.

    level = 1 - q||d||^2 (Eq. 32) or 1 for ``initial_condition = "inside"``.
    """
    if spec.sigma0 is None:
        return None
    zeta0 = sigma_to_zeta(np.array(spec.sigma0))
    return dilation(1.0 / spec.initial_level, weights) @ zeta0


#: Optional block groups: state bounds (c)+(d), thrust (e), initial condition (f).
ALL_GROUPS = frozenset({"bounds", "thrust", "initial"})


def default_groups(spec: DesignSpec) -> frozenset[str]:
    """The optional blocks a spec asks for."""
    g = set()
    if not spec.constraints.embedding_only:
        g.add("bounds")
    if spec.Delta is not None and spec.thrust:
        g.add("thrust")
    if spec.sigma0 is not None:
        g.add("initial")
    return frozenset(g)


def block_matrices(X: np.ndarray, Y: np.ndarray, gamma: float, spec: DesignSpec,
                   kappa: float = 0.0, A_list: list[np.ndarray] | None = None,
                   B: np.ndarray | None = None, groups: frozenset[str] | None = None
                   ) -> dict[str, np.ndarray]:
    """Every block of Eq. (29) that the spec asks for, each written as "M >= 0"."""
    groups = default_groups(spec) if groups is None else groups
    data = quadrotor_data(spec, gamma, groups, kappa=kappa, A_list=A_list, B=B)
    return lmi_blocks(data, X, Y, STATE_NAMES, ["thrust"])


def lmi_blocks(data: LMIData, X: np.ndarray, Y: np.ndarray,
               state_names: Sequence[str] | None = None,
               input_names: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """Every block of ``data`` at (X, Y), each written as "M >= 0" (numpy only)."""
    n = X.shape[0]
    H = np.diag(data.weights)
    XH = X @ H + H @ X
    g = data.gamma + data.kappa
    names = list(state_names) if state_names is not None else [f"s{j}" for j in range(n)]
    out: dict[str, np.ndarray] = {}
    for i, A in enumerate(data.A_list, 1):
        out[f"a{i}"] = -(A @ X + X @ A.T + data.B @ Y + Y.T @ data.B.T + g * XH)
    out["b:XH+HX"] = XH
    out["b:X"] = X
    for j, eps in data.state_bounds:
        e = np.zeros((n, 1)); e[j] = 1
        out[f"c:{names[j]}"] = np.block([[eps ** 2 * X, X @ e], [e.T @ X, np.ones((1, 1))]])
    for j, eps in data.pair_bounds:
        E = np.zeros((n, 2)); E[j, 0] = E[j + 1, 1] = 1
        out[f"d:{names[j]},{names[j + 1]}"] = np.block([[eps ** 2 * X, X @ E], [E.T @ X, np.eye(2)]])
    for k, (c_row, b) in enumerate(data.input_bounds):
        v = (np.asarray(c_row) @ Y)[:, None]
        label = input_names[k] if input_names else f"input{k}"
        out[f"e:{label}"] = np.block([[X, v], [v.T, np.array([[b]])]])
    if data.w is not None:
        w = data.w
        out["f:initial"] = np.block([[np.ones((1, 1)), w[None, :]], [w[:, None], X]])
    return out


def relative_margin(M: np.ndarray) -> float:
    """min eig(M) / ||M||_2 of a symmetric block (positive: the block holds strictly)."""
    Ms = 0.5 * (M + M.T)
    ev = np.linalg.eigvalsh(Ms)
    norm = max(abs(ev[0]), abs(ev[-1]))
    return float(ev[0] / norm) if norm > 0 else 0.0


def check_blocks(blocks: Mapping[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    """Re-measure every block with numpy: {name: {"held": bool, "margin": float}}."""
    res = {}
    for name, M in blocks.items():
        m = relative_margin(M)
        res[name] = {"held": bool(m > HOLD_TOL), "margin": m}
    return res


# -- balancing -----------------------------------------------------------------
def balancing_scale(M: np.ndarray) -> np.ndarray:
    """Diagonal S (as a vector) with S M S^-1 balanced (scipy's matrix_balance).

    Powers of two, so the similarity is exact in floating point.
    """
    _, (scale, _) = scipy.linalg.matrix_balance(M, permute=False, separate=True)
    return 1.0 / scale


# -- certification ---------------------------------------------------------------
@dataclass(frozen=True)
class Certificate:
    """The result of certifying a fixed K (Theorem 2 with Y = K X).

    ``blocks`` holds, for every block, whether it held and its relative margin
    (min eig / norm) re-measured with numpy in the original coordinates;
    ``certified`` is True only if every block held and the solver reported
    an optimal (or an inaccurate-optimal that the numpy check confirms) point.
    """

    certified: bool
    gamma: float
    K: np.ndarray
    X: np.ndarray | None
    P: np.ndarray | None
    spec: DesignSpec
    solver: str
    status: str
    blocks: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    kappa: float = 0.0
    wall_time_s: float = 0.0
    gamma_history: tuple[tuple[float, bool], ...] = ()

    @property
    def min_margin(self) -> float:
        return min((b["margin"] for b in self.blocks.values()), default=float("nan"))

    def verify(self) -> bool:
        """Re-check every block with numpy, independently of the solver."""
        if self.X is None:
            return False
        blocks = block_matrices(self.X, self.K @ self.X, self.gamma, self.spec, self.kappa)
        return all(b["held"] for b in check_blocks(blocks).values())

    def certified_set(self) -> dict[str, Any]:
        """Size of {zeta : zeta^T P zeta <= 1} = {V <= 1}: per-state extents and axes."""
        if self.X is None:
            return {}
        ext = np.sqrt(np.diag(self.X))
        ev = np.linalg.eigvalsh(self.P)
        return {
            "extent": {n: float(v) for n, v in zip(STATE_NAMES, ext)},
            "semi_axis_min": float(1 / math.sqrt(ev[-1])),
            "semi_axis_max": float(1 / math.sqrt(ev[0])),
        }

    def initial_state(self) -> dict[str, Any] | None:
        """V(zeta_0) and Eq. (36)'s requirement V(0) <= 1 - q||d||^2."""
        if self.spec.sigma0 is None or self.P is None:
            return None
        from fmu_qpid.homogeneous import solve_V
        zeta0 = sigma_to_zeta(np.array(self.spec.sigma0))
        V0 = float(solve_V(zeta0, self.P))
        bound = self.spec.initial_level
        return {"V0": V0, "bound": bound, "inside": bool(V0 <= bound),
                "initial_condition": self.spec.initial_condition,
                "theorem2_bound": 1.0 - self.spec.delta_d,
                "sigma0_P_sigma0": float(zeta0 @ self.P @ zeta0)}

    def summary(self) -> dict[str, Any]:
        return {
            "certified": self.certified,
            "gamma": self.gamma,
            "kappa": self.kappa,
            "Delta": self.spec.Delta,
            "q": self.spec.q,
            "solver": self.solver,
            "status": self.status,
            "blocks": {k: dict(v) for k, v in self.blocks.items()},
            "min_margin": self.min_margin,
            "certified_set": self.certified_set(),
            "initial_state": self.initial_state(),
            "wall_time_s": self.wall_time_s,
        }


@dataclass(frozen=True)
class LMIData:
    """The numbers of one SDP of Eq. (29), for any system given by vertices.

    ``K`` given: certification (Y = K X); ``K`` None: synthesis (Y free).
    ``state_bounds``: (index j, eps) for e_j^T X e_j <= eps^2 (block c);
    ``pair_bounds``: (index j, eps) for the pair (j, j+1) (block d);
    ``input_bounds``: (row vector c of length m, b) for c^T Y X^-1 Y^T c <= b
    (block e); ``w``: the vector of block (f); ``channels``: index groups of a
    block-diagonal X (and a Y with matching rows), or None for full matrices.
    """

    A_list: tuple
    B: np.ndarray
    weights: np.ndarray
    gamma: float
    kappa: float = 0.0
    K: np.ndarray | None = None
    state_bounds: tuple = ()
    pair_bounds: tuple = ()
    input_bounds: tuple = ()
    w: np.ndarray | None = None
    channels: tuple | None = None
    input_channels: tuple | None = None


class LMIProblem:
    """One SDP of Eq. (29) in balanced coordinates, compiled once; gamma is a
    cvxpy Parameter, so a bisection re-solves without re-canonicalising.

    Objective: maximise a common margin t of (a) and (b) (capped at 1), or with
    ``gain_bound`` minimise mu with K~ X~ K~^T <= mu I, i.e. bound the control
    effort over the certified set, at margin t >= ``margin_floor``.
    """

    def __init__(self, data: LMIData, solver: str = "clarabel", scale: np.ndarray | None = None,
                 gain_bound: bool = False, solver_opts: Mapping[str, Any] | None = None,
                 margin_floor: float = 1e-6) -> None:
        import cvxpy as cp

        self.data, self.solver, self.solver_opts = data, solver, dict(solver_opts or {})
        n, m = data.B.shape
        H = np.diag(data.weights)
        if scale is None:
            ref = data.A_list[0] + (data.B @ data.K if data.K is not None else 0)
            scale = balancing_scale(ref)
        s = self.scale = np.asarray(scale, dtype=float)
        w = data.w
        self.alpha = alpha = float(np.dot(s * w, s * w)) if w is not None and np.any(w) else 1.0
        Sm, self.Si = np.diag(s), np.diag(1 / s)
        Bt = Sm @ data.B
        if data.channels is None:
            Xt = cp.Variable((n, n), symmetric=True)
        else:
            blocks = [cp.Variable((len(ch), len(ch)), symmetric=True) for ch in data.channels]
            Xt = _assemble(blocks, data.channels, n)
        if data.K is not None:
            Yt = (data.K @ self.Si) @ Xt
        elif data.channels is None:
            Yt = cp.Variable((m, n))
        else:
            Yv = [cp.Variable((len(ich), len(ch)))
                  for ich, ch in zip(data.input_channels, data.channels)]
            Yt = _assemble_rect(Yv, data.input_channels, data.channels, m, n)
        self.gamma = cp.Parameter(nonneg=True, value=data.gamma + data.kappa)
        t = cp.Variable()
        I = np.eye(n)
        cons, names = [], []
        for i, A in enumerate(data.A_list, 1):
            At = Sm @ A @ self.Si
            M = At @ Xt + Xt @ At.T + Bt @ Yt + (Bt @ Yt).T + self.gamma * (Xt @ H + H @ Xt)
            cons.append(0.5 * (M + M.T) << -t * I); names.append(f"a{i}")
        cons += [Xt @ H + H @ Xt >> t * I, Xt >> t * I]; names += ["b:XH+HX", "b:X"]
        for j, eps in data.state_bounds:
            cons.append(Xt[j, j] <= (1 - TIGHTEN) * (eps * s[j]) ** 2 / alpha)
            names.append(f"c:{j}")
        for j, eps in data.pair_bounds:
            blk = Xt[j:j + 2, j:j + 2] / np.outer(s[j:j + 2], s[j:j + 2])
            cons.append(0.5 * (blk + blk.T) << (1 - TIGHTEN) * (eps ** 2 / alpha) * np.eye(2))
            names.append(f"d:{j}")
        for k, (c_row, b) in enumerate(data.input_bounds):
            v = cp.reshape(np.asarray(c_row) @ Yt, (1, n), order="C")
            cons.append(cp.bmat([[Xt, v.T], [v, np.array([[(1 - TIGHTEN) * b / alpha]])]]) >> 0)
            names.append(f"e:{k}")
        if w is not None:
            wt = s * w / math.sqrt(alpha)
            cons.append(cp.bmat([[np.full((1, 1), 1 - TIGHTEN), wt[None, :]],
                                 [wt[:, None], Xt]]) >> 0)
            names.append("f:initial")
        self.constraints, self.names = list(cons), names
        if gain_bound:
            mu = cp.Variable()
            cons += [t >= margin_floor, t <= 1.0, cp.bmat([[mu * np.eye(m), Yt], [Yt.T, Xt]]) >> 0]
            self.problem = cp.Problem(cp.Minimize(mu), cons)
        else:
            # (a), (b) are a cone: the cap on the margin t fixes the scale of X~
            # when no other block bounds it.
            cons.append(t <= 1.0)
            self.problem = cp.Problem(cp.Maximize(t), cons)
        self.Xt, self.Yt, self.t = Xt, Yt, t

    def active(self, rel: float = 1e-6) -> list[str]:
        """Blocks with a non-negligible dual after the last solve (the binding ones).

        Names: a<i>, b:..., c:<state index>, d:<index>, e:<input bound>, f:initial.
        """
        duals = []
        for c in self.constraints:
            dv = c.dual_value
            duals.append(0.0 if dv is None else float(np.linalg.norm(np.atleast_1d(dv))))
        top = max(duals, default=0.0)
        return [n for n, d in zip(self.names, duals) if top > 0 and d > rel * top]

    def solve(self, gamma: float | None = None
              ) -> tuple[str, np.ndarray | None, np.ndarray | None, float | None]:
        """(status, X, Y, objective) in the original coordinates; X None if infeasible."""
        import cvxpy as cp

        if gamma is not None:
            self.gamma.value = gamma + self.data.kappa
        self.last_X, self.margin = None, None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                self.problem.solve(solver=self.solver.upper(), **self.solver_opts)
            except cp.error.SolverError:
                return "solver_error", None, None, None
        prob = self.problem
        Xv = self.Xt.value
        self.last_X = None if Xv is None else self.alpha * (self.Si @ Xv @ self.Si)
        self.margin = None if self.t.value is None else float(self.t.value)
        if Xv is None or self.t.value is None or prob.status not in ("optimal", "optimal_inaccurate"):
            return prob.status, None, None, None
        if self.t.value <= 0:
            return "infeasible", None, None, None
        X = 0.5 * (self.last_X + self.last_X.T)
        Y = None if self.data.K is not None else self.alpha * (np.asarray(self.Yt.value) @ self.Si)
        return prob.status, X, Y, float(prob.value)


def rescaled(problem: LMIProblem) -> np.ndarray | None:
    """A diagonal scale S with S X S of unit diagonal, from the problem's last X.

    The margin t is absolute in the solver's coordinates; with X~ of unit
    diagonal it becomes a relative margin, and a barely-feasible solve
    (t ~ 1e-7) typically returns t ~ 0.5 after one or two such passes.
    """
    X = problem.last_X
    if X is None:
        return None
    d = np.abs(np.diag(X))
    if not np.all(np.isfinite(d)) or np.any(d <= 0):
        return None
    return 1.0 / np.sqrt(d)


#: SCS's defaults (1e-4) move gamma_max by several per cent on these LMIs.
SCS_OPTIONS = {"eps_abs": 1e-8, "eps_rel": 1e-8, "max_iters": 100000}


def solver_options(solver: str, solver_opts: Mapping[str, Any] | None = None) -> dict:
    """The options a solve uses: the given ones, else SCS_OPTIONS for SCS."""
    if solver_opts is not None:
        return dict(solver_opts)
    return dict(SCS_OPTIONS) if solver == "scs" else {}


def scale_from_small_gamma(data: LMIData, solver: str = "clarabel", scale=None,
                           solver_opts=None) -> np.ndarray | None:
    """A diagonal scale from a well-posed solve of ``data`` (built at a small
    gamma), to reuse at every gamma of a bisection; None if that solve gave no X.

    Starting each solve from the bare balancing scale let feasible gammas fail
    spuriously (the solver reported infeasible with no X to rescale from).
    """
    *_, first = solve_with_rescaling(data, solver, scale, solver_opts=solver_opts)
    return rescaled(first) if first.last_X is not None else None


def solve_with_rescaling(data: LMIData, solver: str = "clarabel", scale=None, gain_bound=False,
                         solver_opts=None, passes: int = 3, good_margin: float = 1e-2):
    """Solve, then re-solve with the scale of the last X until the margin is good.

    Returns (status, X, Y, objective, problem) of the best pass.
    """
    best = None
    for _ in range(passes):
        prob = LMIProblem(data, solver, scale, gain_bound, solver_opts)
        out = prob.solve()
        if out[1] is not None and (best is None or (prob.margin or 0) > (best[4].margin or 0)):
            best = (*out, prob)
        if out[1] is not None and (prob.margin or 0) >= good_margin:
            break
        scale = rescaled(prob)
        if scale is None:
            break
    if best is None:
        return (*out, prob)
    return best


def _assemble(blocks, channels, n):
    X = 0
    for blk, ch in zip(blocks, channels):
        E = np.zeros((n, len(ch)))
        E[list(ch), range(len(ch))] = 1
        X = X + E @ blk @ E.T
    return X


def _assemble_rect(blocks, row_channels, col_channels, m, n):
    Y = 0
    for blk, rch, cch in zip(blocks, row_channels, col_channels):
        L = np.zeros((m, len(rch)))
        L[list(rch), range(len(rch))] = 1
        R = np.zeros((n, len(cch)))
        R[list(cch), range(len(cch))] = 1
        Y = Y + L @ blk @ R.T
    return Y


def quadrotor_data(spec: DesignSpec, gamma: float, groups: frozenset[str], *,
                   K: np.ndarray | None = None, kappa: float = 0.0,
                   A_list=None, B=None, channels=None, input_channels=None) -> LMIData:
    """The blocks of Eq. (29) that ``groups`` selects, for the quadrotor spec."""
    A_list = tuple(vertices(spec) if A_list is None else A_list)
    B = input_matrix(spec) if B is None else B
    c = spec.constraints
    sb, pb, ib = [], [], []
    if "bounds" in groups:
        sb = [(STATE_NAMES.index(name), eps) for name, eps in c.bounds.items()]
        pb = [(j, eps) for eps, j in ((c.xy, 0), (c.vxy, 2)) if eps is not None]
    tb = thrust_bound(spec)
    if tb is not None and "thrust" in groups:
        if tb <= 0:
            raise InfeasibleError(
                f"thrust margin: tau^2 = {spec.thrust_tau ** 2:.3g} <= q^-1/2 + q^-1 = "
                f"{spec.q ** -0.5 + 1 / spec.q:.3g} (block e) - raise Delta or q")
        ib = [(np.array([0.0, 0.0, 1.0, 0.0]), tb)]
    w = initial_vector(spec) if "initial" in groups else None
    return LMIData(A_list, B, WEIGHTS, gamma, kappa, K, tuple(sb), tuple(pb), tuple(ib), w,
                   channels, input_channels)


def _solve_certificate(K: np.ndarray, gamma: float, spec: DesignSpec, kappa: float,
                       solver: str, A_list, B, groups: frozenset[str]
                       ) -> tuple[str, np.ndarray | None]:
    """One SDP: maximise a common margin t of the blocks of Eq. (29) with Y = K X."""
    data = quadrotor_data(spec, gamma, groups, K=K, kappa=kappa, A_list=A_list, B=B)
    status, X, _, _, _ = solve_with_rescaling(data, solver)
    return status, X


def bisect_gamma(attempt: Callable[[float], bool], tol: float, progress, g0: float = 0.05,
            bracket: tuple[float, float] | None = None):
    """Largest gamma with attempt(gamma) True, to relative tol; returns (gamma, history).

    ``bracket`` (lo, hi) starts from a guess (e.g. another solver's gamma_max);
    it is checked and widened when wrong.
    """
    history = []
    lo, hi = 0.0, None

    def probe(g: float) -> bool:
        ok = attempt(g)
        history.append((g, ok))
        if progress:
            progress(g, ok, lo, hi)
        return ok

    g = g0
    if bracket is not None:
        a, b = bracket
        if probe(a):
            lo = a
            if probe(b):
                lo, g = b, 2 * b
            else:
                hi = b
        else:
            g = a / 2
    while hi is None:              # grow until infeasible
        if probe(g):
            lo = g
            g *= 2
            if g > 1e4:
                raise InfeasibleError("gamma is unbounded: give an initial state (block f)")
        else:
            hi = g
    g = hi
    while lo == 0.0 and g > 1e-6:  # even the first guess failed: shrink
        g /= 4
        if probe(g):
            lo = g
        else:
            hi = g
    if lo == 0.0:
        return None, history
    while hi - lo > tol * hi:      # bisect
        g = 0.5 * (lo + hi)
        if probe(g):
            lo = g
        else:
            hi = g
    return lo, history


def certify(K: np.ndarray, gamma: float | str, spec: DesignSpec, *, kappa: float = 0.0,
            solver: str = "clarabel", tol: float = 1e-3,
            progress: Callable[[str], None] | None = None) -> Certificate:
    """Find P certifying a fixed K for gamma (or the largest gamma, ``"max"``).

    Raises
    ------
    InfeasibleError
        When no certificate exists; the message names the blocks that fail.
    """
    t0 = time.perf_counter()
    K = np.asarray(K, dtype=float)
    if K.shape != (4, 12):
        raise ValueError(f"K has shape {K.shape}; expected (4, 12)")
    A_list = vertices(spec)
    B = input_matrix(spec)
    groups = default_groups(spec)
    base_scale = scale_from_small_gamma(
        quadrotor_data(spec, 0.01, groups, K=K, kappa=kappa, A_list=A_list, B=B), solver)

    def attempt(g: float):
        data = quadrotor_data(spec, g, groups, K=K, kappa=kappa, A_list=A_list, B=B)
        status, X, _, _, _ = solve_with_rescaling(data, solver, base_scale)
        if X is None and base_scale is not None:   # second chance from balancing
            status, X, _, _, _ = solve_with_rescaling(data, solver)
        if X is None:
            return False, status, None, {}
        blocks = check_blocks(lmi_blocks(data, X, K @ X, STATE_NAMES, ["thrust"]))
        ok = status in ("optimal", "optimal_inaccurate") and all(b["held"] for b in blocks.values())
        return ok, status, X, blocks

    history: list[tuple[float, bool]] = []
    if gamma == "max":
        found: dict[float, tuple] = {}

        def feasible(g: float) -> bool:
            ok, status, X, blocks = attempt(g)
            if ok:
                found[g] = (g, status, X, blocks)
            return ok

        def report(g, ok, lo, hi):
            if progress:
                progress(f"gamma = {g:.6g}: {'feasible' if ok else 'infeasible'}"
                         + (f"  [{lo:.6g}, {hi:.6g}]" if hi is not None else ""))

        gbest, history = bisect_gamma(feasible, tol, report)
        if gbest is None:
            _raise_infeasible(K, 1e-6, spec, kappa, solver, A_list, B, groups)
        g, status, X, blocks = found[gbest]
    else:
        g = float(gamma)
        if not (math.isfinite(g) and g > 0):
            raise ValueError(f"gamma = {gamma!r}; expected a number > 0 or 'max'")
        ok, status, X, blocks = attempt(g)
        history.append((g, ok))
        if not ok:
            _raise_infeasible(K, g, spec, kappa, solver, A_list, B, groups, status, blocks)
    P = np.linalg.inv(X)
    P = 0.5 * (P + P.T)
    return Certificate(True, g, K, X, P, spec, solver, status, blocks, kappa,
                       time.perf_counter() - t0, tuple(history))


def _raise_infeasible(K, gamma, spec, kappa, solver, A_list, B, groups, status=None, blocks=None):
    """Find the culprit by relaxing the optional block groups (elimination)."""
    if blocks:
        failed = [k for k, b in blocks.items() if not b["held"]]
        if failed:
            raise InfeasibleError(
                f"no certificate for gamma = {gamma:.6g}: the solver returned {status!r} "
                f"but numpy finds block(s) {failed} violated "
                f"(margins {', '.join(format(blocks[k]['margin'], '.3g') for k in failed)})")
    labels = {"bounds": "state bounds (c)/(d)", "thrust": "thrust block (e)",
              "initial": "initial condition (f)"}

    def feasible(gs):
        return _solve_certificate(K, gamma, spec, kappa, solver, A_list, B, frozenset(gs))[1] is not None

    if not feasible(()):
        raise InfeasibleError(
            f"decrease LMI (a) with (b) is infeasible for this K at gamma = {gamma:.6g}: "
            "K is not certifiable for that settling rate on Lemma 1's vertices; lower gamma")
    alone = [g for g in sorted(groups) if not feasible((g,))]
    if alone:
        raise InfeasibleError(
            f"no certificate for gamma = {gamma:.6g}: (a)+(b) hold, but adding "
            f"{' or '.join(labels[g] for g in alone)} alone makes it infeasible")
    pairs = [(a, b) for i, a in enumerate(sorted(groups)) for b in sorted(groups)[i + 1:]
             if not feasible((a, b))]
    culprit = (" ; ".join(f"{labels[a]} with {labels[b]}" for a, b in pairs)
               if pairs else "all three groups together")
    raise InfeasibleError(
        f"no certificate for gamma = {gamma:.6g}: each block group holds with (a)+(b) alone, "
        f"but {culprit} conflict jointly: shrink sigma0, relax the bounds, or raise Delta or q")
