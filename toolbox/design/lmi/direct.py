"""The LMIs of Theorem 2 (Eq. 29, reconstructed in NOTES.md) and certification.

Unknowns X = X^T (12x12), Y (4x12), gamma > 0; P = X^-1, K = Y X^-1.

(a) A_i X + X A_i^T + B Y + Y^T B^T + (gamma + kappa)(X H + H X) <= 0, i = 1..8
(b) X H + H X > 0,  X > 0
(c) [[eps_j^2 X, X e_j], [e_j^T X, 1]] >= 0       (|sigma_j| <= eps_j, j = 5..12)
(d) [[eps^2 X, X E_12], [E_12^T X, I_2]] >= 0     ((x, y) and (vx, vy) radii)
(e) [[X, Y^T e3], [e3^T Y, (tau^2 - q^-1/2 - q^-1)/(1 + q^-1/2)]] >= 0   (thrust)
(f) [[1, w^T], [w, X]] >= 0, w = D_r(1/(1 - q||d||^2)) zeta_0             (Eq. 32)

This module is the "direct" route: the raw LMIs are badly scaled (B K
reaches 1e5 against modes of 0.4 1/s), so the solver works in congruent
coordinates X = T X~ T^T, Y = Y~ T^T: first a diagonal balancing T, then
T = chol(X) of an earlier solution, so that X~ = I there (:class:`LMIProblem`).
Every block stays congruent to the original. The SDP is assembled once as
conic data A0 + gamma A1 and handed to Clarabel (or SCS) directly. The
"cvxpy" route (:mod:`toolbox.design.lmi.cvxpy_route`) writes the same blocks as cvxpy
matrix inequalities; :func:`certify` takes either (``route``, or the spec's).

Either way the result is re-checked block by block with numpy, in P-form on
the P = X^-1 and K = Y P a design stores (:func:`point_blocks`, the
load-time check of :mod:`fmu_qpid.artifacts.certificate`): a solver status alone is
never trusted, and every block must keep the relative room CERTIFY_MARGIN.

gamma_max (Theorem 2: settling before 1/gamma) is the largest gamma with a
verified point; :func:`search_gamma_max` finds it with Newton steps on the
solver's margin, each verified point certifying every gamma up to its own
generalised eigenvalue (:func:`gamma_of_point`). When no point exists,
:func:`explain_infeasible` names the block (or the pair of blocks) that fails.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg
import scipy.sparse

from fmu_qpid.artifacts import validate as V
from fmu_qpid.artifacts.certificate import CERTIFY_MARGIN, Block, block_rooms, initial_vector
from fmu_qpid.coordinates import WEIGHTS, sigma_to_zeta
from fmu_qpid.embedding import vertices
from fmu_qpid.errors import QpidError
from fmu_qpid.params import ROUTES, SOLVERS, STATE_NAMES, DesignSpec

#: The solver sees the bounds of (c)-(f) tightened by this fraction, so that a
#: point on a bound still keeps the room CERTIFY_MARGIN in the exact P-form check.
TIGHTEN = 2 * CERTIFY_MARGIN

#: The optional block groups of Eq. (29) and how messages name them.
GROUP_LABELS = {"bounds": "state bounds (c)/(d)", "thrust": "thrust block (e)",
                "initial": "initial condition (f)"}

#: The names of the input bounds in block names (e:thrust): block (e) bounds the thrust.
INPUT_BLOCKS = ["thrust"]


class InfeasibleError(QpidError, RuntimeError):
    """No certificate (or design) exists for the request; the message says which block."""


# -- what a request must give ------------------------------------------------------
def check_spec(spec: DesignSpec) -> None:
    """Refuse a spec Eq. (29) cannot be built for: Lemma 1's vertices need Delta.

    Raises
    ------
    fmu_qpid.artifacts.validate.InputError
        ``design.Delta`` is None.
    """
    if spec.Delta is None:
        lo, hi = spec.constraints.delta_range()
        raise V.fail("", "design.Delta", None,
                     f"a value in [{lo:.6g}, {hi:.6g}] (Theorem 2): Lemma 1's vertices need the "
                     "thrust range u1 in m g [1 - Delta, 1 + Delta], even without block (e)")


def check_gamma(gamma: Any, key: str = "gamma") -> float | str:
    """gamma as a request gives it: a finite number > 0 (returned as a float) or "max".

    Raises
    ------
    fmu_qpid.artifacts.validate.InputError
        Anything else, naming ``key`` and the value.
    """
    expected = 'a number > 0 or "max"'
    if isinstance(gamma, str):
        if gamma != "max":
            raise V.fail("", key, gamma, expected)
        return gamma
    return V.real(gamma, key, lo=0.0, lo_open=True, expected=expected)


def check_route(route: Any, key: str = "route") -> str:
    """One of :data:`fmu_qpid.params.ROUTES` ("direct", "cvxpy"), else InputError."""
    return V.text(route, key, choices=ROUTES)


def default_groups(spec: DesignSpec) -> frozenset[str]:
    """The optional blocks a spec asks for: "bounds" (c)/(d) unless ``embedding_only``,
    "thrust" (e) if ``thrust``, "initial" (f) if it has sigma0."""
    g = set()
    if not spec.constraints.embedding_only:
        g.add("bounds")
    if spec.thrust:
        g.add("thrust")
    if spec.sigma0 is not None:
        g.add("initial")
    return frozenset(g)


def point_blocks(data: LMIData, X: np.ndarray, Y: np.ndarray,
                 state_names: Sequence[str] | None = None,
                 input_names: Sequence[str] | None = None,
                 tol: float = CERTIFY_MARGIN) -> dict[str, Block]:
    """Every block of ``data`` at the solver's point (X, Y), re-measured in P-form.

    P = X^-1 and K = Y P are what a design stores, so this is the check the
    design will pass at load time (:func:`fmu_qpid.artifacts.certificate.block_rooms`),
    here with the design-time room ``tol``.

    Parameters
    ----------
    data : LMIData
    X : array, shape (n, n)
    Y : array, shape (m, n)
    state_names, input_names : sequence of str, optional
        Names in the blocks' keys (c:<state>, e:<input>).
    tol : float
        The relative room a block needs to count as held.
    """
    P = np.linalg.inv(X)
    P = 0.5 * (P + P.T)
    return block_rooms(data.A_list, data.B, data.weights, Y @ P, P, data.gamma,
                       kappa=data.kappa, state_bounds=data.state_bounds,
                       pair_bounds=data.pair_bounds, input_bounds=data.input_bounds, w=data.w,
                       state_names=state_names, input_names=input_names, tol=tol)


#: How the ``margin`` of each block in a certificate's summary is measured.
MARGIN_RULE = ("relative room re-measured in P-form with numpy: (a) (gamma_P - gamma)/gamma, "
               "gamma_P the largest gamma the same K and P certify; (b) lambda_min/lambda_max; "
               "(c)-(f) 1 - value/bound")


def blocks_summary(blocks: Mapping[str, Block]) -> dict[str, dict[str, Any]]:
    """{name: {held, margin, value, bound}}: the certificate's ``blocks`` in JSON."""
    return {k: b.to_dict() for k, b in blocks.items()}


def unverified_message(gamma: float, status: str, blocks: Mapping[str, Block]) -> str:
    """The refusal of a solver's point that numpy does not confirm (no gains are returned)."""
    failed = [k for k, b in blocks.items() if not b.held]
    return (f"no certificate at gamma = {gamma:.6g}: the solver returned {status!r} but numpy "
            f"finds block(s) {failed} without the room {CERTIFY_MARGIN:g} (rooms "
            f"{', '.join(format(blocks[k].room, '.3g') for k in failed)}; P-form re-check); "
            "no gains are returned")


def solver_failed_message(gamma: float, error: str | None) -> str | None:
    """The refusal when the solver raised (``error``, the exception it raised), or None.

    Eq. (29) was then not decided either way, so the diagnosis by elimination
    would blame a block for the solver's failure. A solver that ends without
    raising (Clarabel's numerical-error or insufficient-progress statuses are
    common on infeasible SDPs) leaves that to :func:`explain_infeasible`.
    """
    if not error:
        return None
    return (f"no point at gamma = {gamma:.6g}: the solver failed ({error}) and decided "
            "nothing about Eq. (29); no gains are returned - try the other solver or route")


# -- balancing -----------------------------------------------------------------
def balancing_scale(M: np.ndarray) -> np.ndarray:
    """Diagonal S (as a vector, shape (n,)) with S M S^-1 balanced (scipy's matrix_balance).

    Powers of two, so the similarity is exact in floating point.
    """
    _, (scale, _) = scipy.linalg.matrix_balance(M, permute=False, separate=True)
    return 1.0 / scale


def reference_scale(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A diagonal scaling for synthesis, shape (n,): balance A + B K_lqr (K_lqr: LQR
    with Q = I, R = I), or A + I if the Riccati equation has no solution."""
    try:
        Pc = scipy.linalg.solve_continuous_are(A, B, np.eye(A.shape[0]), np.eye(B.shape[1]))
        return balancing_scale(A - B @ (B.T @ Pc))
    except (np.linalg.LinAlgError, ValueError):
        return balancing_scale(A + np.eye(A.shape[0]))


# -- certification ---------------------------------------------------------------
@dataclass(frozen=True)
class Certificate:
    """The result of certifying a fixed K (Theorem 2 with Y = K X).

    ``blocks`` holds every block re-measured with numpy in P-form on the
    returned P (:func:`point_blocks`): its relative room, at least
    CERTIFY_MARGIN for every block of a returned certificate. A certificate
    exists only for a point every block of which held: :func:`certify`
    returns one when the solver reported an optimal (or an inaccurate-optimal
    that the numpy check confirms) point, :func:`certificate_of` for a given P;
    otherwise they raise :class:`InfeasibleError`.

    Attributes
    ----------
    gamma : float
        The certified settling rate, 1/s (Theorem 2: settling before 1/gamma).
    K : array, shape (4, 12)
    X, P : array, shape (12, 12)
        X = P^-1; {zeta : zeta^T P zeta <= 1} = {V <= 1} is the certified set.
    spec : DesignSpec
    solver : str
        "clarabel", "scs" or "given P" (:func:`certificate_of`).
    status : str
        The solver's status of the returned point ("checked" for a given P).
    blocks : mapping of str to Block
    kappa : float
        Corollary 1's margin, 1/s.
    wall_time_s : float
    gamma_history : tuple of (gamma, verified)
        The probes of the search (gamma = "max"), or the one gamma asked for.
    route : str
        "direct" or "cvxpy" (:data:`fmu_qpid.params.ROUTES`).
    """

    gamma: float
    K: np.ndarray
    X: np.ndarray
    P: np.ndarray
    spec: DesignSpec
    solver: str
    status: str
    blocks: Mapping[str, Block] = field(default_factory=dict)
    kappa: float = 0.0
    wall_time_s: float = 0.0
    gamma_history: tuple[tuple[float, bool], ...] = ()
    route: str = "direct"

    @property
    def min_margin(self) -> float:
        """The smallest relative room over the blocks."""
        return min((b.room for b in self.blocks.values()), default=float("nan"))

    def verify(self, tol: float = CERTIFY_MARGIN) -> bool:
        """Re-check every block with numpy in P-form, independently of the solver."""
        data = quadrotor_data(self.spec, self.gamma, default_groups(self.spec), K=self.K,
                              kappa=self.kappa)
        return all(b.held for b in point_blocks(data, self.X, self.K @ self.X, STATE_NAMES,
                                                INPUT_BLOCKS, tol).values())

    def certified_set(self) -> dict[str, Any]:
        """Size of {zeta : zeta^T P zeta <= 1} = {V <= 1}: per-state extents sqrt(X_jj)
        (units of each state) and the smallest and largest semi-axes."""
        ext = np.sqrt(np.diag(self.X))
        ev = np.linalg.eigvalsh(self.P)
        return {
            "extent": {n: float(v) for n, v in zip(STATE_NAMES, ext)},
            "semi_axis_min": float(1 / math.sqrt(ev[-1])),
            "semi_axis_max": float(1 / math.sqrt(ev[0])),
        }

    def initial_state(self) -> dict[str, Any] | None:
        """V(zeta_0) against the level the spec's initial condition asks for, or None
        without sigma0.

        ``bound`` is that level (1 - q||d||^2 for "theorem2", 1 for "inside"),
        ``theorem2_bound`` Eq. (36)'s 1 - q||d||^2 whichever the spec uses.
        """
        if self.spec.sigma0 is None:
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
        """The certificate as the design JSON and ``qpid certify --json`` record it.

        ``certified`` is always true: a request that fails raises instead of
        returning a Certificate (``qpid certify --json`` then prints false).
        """
        return {
            "certified": True,
            "gamma": self.gamma,
            "kappa": self.kappa,
            "Delta": self.spec.Delta,
            "q": self.spec.q,
            "solver": self.solver,
            "route": self.route,
            "status": self.status,
            "blocks": blocks_summary(self.blocks),
            "min_margin": self.min_margin,
            "margin_rule": MARGIN_RULE,
            "certified_set": self.certified_set(),
            "initial_state": self.initial_state(),
            "wall_time_s": self.wall_time_s,
        }


@dataclass(frozen=True)
class LMIData:
    """The numbers of one SDP of Eq. (29), for any system given by vertices.

    Attributes
    ----------
    A_list : tuple of arrays, shape (n, n)
        The vertex matrices A_i (Lemma 1 for the quadrotor).
    B : array, shape (n, m)
    weights : array, shape (n,)
        Dilation weights r, H = diag(r).
    gamma, kappa : float
        Block (a) at gamma + kappa (Corollary 1), 1/s.
    K : array, shape (m, n), or None
        Given: certification (Y = K X); None: synthesis (Y free).
    state_bounds : tuple of (j, eps)
        Block (c): e_j^T X e_j <= eps^2.
    pair_bounds : tuple of (j, eps)
        Block (d) on the pair (j, j+1): the largest eigenvalue of E^T X E <= eps^2.
    input_bounds : tuple of (c, b), c of length m
        Block (e): c^T Y X^-1 Y^T c <= b.
    w : array, shape (n,), or None
        The vector of block (f): w^T X^-1 w <= 1.
    channels, input_channels : tuple of index tuples, or None
        Index groups of a block-diagonal X (and a Y with matching rows), or None
        for full matrices.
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


SQRT2 = math.sqrt(2.0)

#: Clarabel settings for these SDPs (measured on Section 7's spec, BENCHMARKS.md):
#: one thread (the machines have 2 cores, shared), no chordal decomposition (it
#: splits one cone and slows every iteration), no presolve (keeps the data
#: updatable between gammas), explicit zeros kept (they steer the
#: fill-reducing ordering, see LMIProblem), iterative refinement to 1e-8
#: instead of 1e-13 (the same iterates, faster).
CLARABEL_SETTINGS = {"max_threads": 1, "chordal_decomposition_enable": False,
                     "presolve_enable": False, "input_sparse_dropzeros": False,
                     "iterative_refinement_reltol": 1e-8, "iterative_refinement_abstol": 1e-8}

#: SCS's defaults (1e-4) move gamma_max by several per cent on these LMIs.
SCS_OPTIONS = {"eps_abs": 1e-8, "eps_rel": 1e-8, "max_iters": 100000}

_CLARABEL_STATUS = {"Solved": "optimal", "AlmostSolved": "optimal_inaccurate",
                    "PrimalInfeasible": "infeasible", "AlmostPrimalInfeasible": "infeasible_inaccurate",
                    "DualInfeasible": "unbounded", "AlmostDualInfeasible": "unbounded_inaccurate",
                    "MaxIterations": "user_limit", "MaxTime": "user_limit",
                    "NumericalError": "solver_error", "InsufficientProgress": "solver_error"}
#: SCS's status_val (scs.h): 2 is also "reached max_iters with a usable point".
_SCS_STATUS = {1: "optimal", 2: "optimal_inaccurate", -2: "infeasible",
               -7: "infeasible_inaccurate", -1: "unbounded", -6: "unbounded_inaccurate"}


def _svec(k: int, solver: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, weights) of the vectorised k x k symmetric cone, off-diagonals times sqrt 2.

    Clarabel stores the upper triangle by columns, SCS the lower one by columns;
    for a symmetric matrix these are the lower (upper) triangle by rows.
    """
    r, c = np.tril_indices(k) if solver == "clarabel" else np.triu_indices(k)
    return r, c, np.where(r == c, 1.0, SQRT2)


def channel_transform(X: np.ndarray, channels) -> np.ndarray:
    """Lower-triangular T with T T^T = X, block by block over ``channels`` (all of X if None)."""
    n = X.shape[0]
    if channels is None:
        return np.linalg.cholesky(X)
    T = np.zeros((n, n))
    for ch in channels:
        ix = np.ix_(list(ch), list(ch))
        T[ix] = np.linalg.cholesky(X[ix])
    return T


def coordinates(data: LMIData, scale: np.ndarray | None = None) -> np.ndarray:
    """The transform T of X = T X~ T^T a solve starts from, shape (n, n).

    ``scale`` a matrix: T itself. A vector s (default: the balancing of
    A_1 + B K for certification, of the LQR loop of A_1 for synthesis):
    T = sqrt(alpha) diag(1/s) with alpha = |s * w|^2, so that w~ = T^-1 w of
    block (f) is a unit vector (alpha = 1 without w).
    """
    if scale is None:
        scale = (balancing_scale(data.A_list[0] + data.B @ data.K) if data.K is not None
                 else reference_scale(data.A_list[0], data.B))
    scale = np.asarray(scale, dtype=float)
    if scale.ndim != 1:
        return scale
    w = data.w
    alpha = float(np.dot(scale * w, scale * w)) if w is not None and np.any(w) else 1.0
    return math.sqrt(alpha) * np.diag(1.0 / scale)


class LMIProblem:
    """One SDP of Eq. (29) in congruent coordinates, as conic data built with numpy.

    Coordinates: X = T X~ T^T, Y = Y~ T^T. Each n x n block M of (a), (b) is
    seen as T^-1 M T^-T, so with A~ = T^-1 A T, B~ = T^-1 B, H~ = T^-1 H T

        (a) A~ X~ + X~ A~^T + B~ Y~ + Y~^T B~^T + (gamma + kappa)(H~ X~ + X~ H~^T) <= -t I
        (b) H~ X~ + X~ H~^T >= t I  (X > 0 follows: -H is Hurwitz, Lyapunov)
        (c) r_j^T X~ r_j <= eps_j^2 (r_j = T^T e_j);  (d) R^T X~ R <= eps^2 I_2
        (e) [[X~, Y~^T c], [c^T Y~, b]] >= 0;  (f) [[1, w~^T], [w~, X~]] >= 0, w~ = T^-1 w

    (Eq. 29 a-f; every block congruent to the original one, so feasibility is
    unchanged; the bounds of (c)-(f) are tightened by ``tighten`` and the
    blocks (e), (f) must exceed ``block_margin`` I, so that a point within the
    solver's accuracy of them still passes the exact numpy check.)
    Objective: maximise the common margin t <= ``margin_cap`` of (a), (b)
    (t >= ``margin_floor`` if given), or with ``gain_bound`` minimise mu with
    Y X^-1 Y^T <= mu I ([[mu I, Y~], [Y~^T, X~]] >= 0), the control effort
    over {V <= 1}, at t >= ``margin_floor``.

    T comes from a previous solution (:func:`rescaled`: X~ = I there), which
    keeps the blocks well conditioned, or from a diagonal ``scale`` s (X~ = S X S
    up to a factor making w~ a unit vector). gamma enters (a) affinely, so the
    data are A0 + gamma A1: a search re-solves by updating the solver's data,
    with no canonicalisation.

    The constructor goes in four steps: the coordinates T
    (:meth:`_transform`), the bases of the unknowns X~, Y~ (:meth:`_basis`),
    the blocks of Eq. (29) as linear rows and PSD cones (:meth:`_decrease`,
    :meth:`_bounds`, :meth:`_thrust`, :meth:`_initial`, :meth:`_objective`),
    and the solver's sparse layout of all of them (:meth:`_assemble`).

    Clarabel factors one sparse KKT matrix per iteration, each PSD cone a
    dense block, and its AMD ordering eliminates the variables early, which
    fills the factor almost densely. Explicit zeros that make the X~, Y~
    columns dense over the first rows make the variables look dense, so they
    are ordered last and each cone is eliminated on its own (BENCHMARKS.md).

    Parameters
    ----------
    data : LMIData
        The numbers of the blocks (vertices, B, weights, bounds, w, gamma, kappa).
    solver : {"clarabel", "scs"}
    scale : array, shape (n,) or (n, n), optional
        A diagonal scale s or a transform T; default: balancing of A_1 + B K
        (certification) or of the LQR loop of A_1 (synthesis).
    gain_bound : bool
        Minimise the effort bound mu instead of maximising the margin t.
    solver_opts : mapping, optional
        Settings passed to the solver (over :data:`CLARABEL_SETTINGS`).
    margin_floor, margin_cap : float
        Bounds on t (t <= cap fixes the scale of the cone (a), (b)).
    tighten : float
        Relative tightening of the bounds of (c)-(f).
    block_margin : float
        (e), (f) >= block_margin I.
    """

    def __init__(self, data: LMIData, solver: str = "clarabel", scale: np.ndarray | None = None,
                 gain_bound: bool = False, solver_opts: Mapping[str, Any] | None = None,
                 margin_floor: float | None = None, margin_cap: float = 1.0,
                 tighten: float = TIGHTEN, block_margin: float = 0.0) -> None:
        if solver not in SOLVERS:
            raise ValueError(f"solver = {solver!r}; expected one of "
                             + ", ".join(map(repr, SOLVERS)))
        self.data, self.solver, self.solver_opts = data, solver, dict(solver_opts or {})
        self.gain_bound = gain_bound
        self.tighten, self.block_margin = tighten, block_margin
        # 1. coordinates X = T X~ T^T
        self.scale = self.T = self._transform(scale)
        self.Ti = np.linalg.inv(self.T)
        # 2. unknowns: x = (entries of X~ and Y~, t[, mu])
        self.Xb, self.Yb = self._basis(self.T)
        nv = self.Xb.shape[0]
        self.it = nv                                   # index of t, then of mu
        self.nvar = nv + (2 if gain_bound else 1)
        # 3. the blocks: linear rows coef . x <= rhs, and PSD cones
        #    F0 + F x (+ gamma F1 x) >= 0, each with its name
        lp: list[tuple[np.ndarray, float, str]] = []
        psd: list[tuple[np.ndarray, np.ndarray, np.ndarray | None, str]] = []
        psd += self._decrease()
        rows, cones = self._bounds()
        lp += rows
        psd += cones
        psd += self._thrust()
        psd += self._initial()
        rows, cones = self._objective(margin_floor, margin_cap)
        lp += rows
        psd += cones
        # 4. the solver's data A0 + gamma A1, b, c
        self._assemble(lp, psd)
        self._clarabel, self.error = None, None
        self.gamma = data.gamma + data.kappa
        self.last_X = self.margin = self.duals = self.x = None
        self.iterations = 0

    # -- step 1: coordinates -------------------------------------------------------
    def _transform(self, scale: np.ndarray | None) -> np.ndarray:
        """T of X = T X~ T^T (:func:`coordinates`)."""
        return coordinates(self.data, scale)

    # -- step 2: unknowns ------------------------------------------------------------
    def _basis(self, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bases (nv, n, n) of X~ (symmetric, per channel) and (nv, m, n) of Y~ (free,
        per channel), or of Y~ = K T X~ for certification (Y = K X): X~ = sum_k x_k Xb[k]."""
        data = self.data
        n, m = data.B.shape
        channels = data.channels or (tuple(range(n)),)
        pairs = [(i, j) for ch in channels for a, i in enumerate(ch) for j in ch[a:]]
        Xb = np.zeros((len(pairs), n, n))
        for k, (i, j) in enumerate(pairs):
            Xb[k, i, j] = Xb[k, j, i] = 1.0
        if data.K is not None:
            return Xb, (data.K @ T) @ Xb
        if data.channels is None:
            entries = [(i, j) for i in range(m) for j in range(n)]
        else:
            entries = [(i, j) for ich, ch in zip(data.input_channels, data.channels)
                       for i in ich for j in ch]
        Yb = np.zeros((len(pairs) + len(entries), m, n))
        for k, (i, j) in enumerate(entries):
            Yb[len(pairs) + k, i, j] = 1.0
        Xb = np.concatenate([Xb, np.zeros((len(entries), n, n))])
        return Xb, Yb

    def _lift(self, F: np.ndarray, t: np.ndarray | None = None,
              mu: np.ndarray | None = None) -> np.ndarray:
        """Coefficients over all of x, shape (nvar, k, k): F on X~, Y~, then t's and mu's."""
        k = F.shape[-1]
        out = np.zeros((self.nvar, k, k))
        out[:self.Xb.shape[0]] = F
        if t is not None:
            out[self.it] = t
        if mu is not None:
            out[self.it + 1] = mu
        return out

    # -- step 3: the blocks of Eq. (29) -------------------------------------------------
    def _decrease(self) -> list:
        """(a) on every vertex, -(L_i + kappa G) - gamma G >= t I, and (b) G >= t I,
        with L_i = A~_i X~ + X~ A~_i^T + B~ Y~ + Y~^T B~^T and G = H~ X~ + X~ H~^T.

        X > 0 is implied (Lyapunov's inertia theorem: -H is Hurwitz and
        (-H) X + X (-H) < 0), so only H X + X H carries the margin; numpy
        still checks X > 0.
        """
        data, T, Ti, Xb = self.data, self.T, self.Ti, self.Xb
        n = data.B.shape[0]
        I = np.eye(n)
        Ht = Ti @ np.diag(data.weights) @ T
        G = Ht @ Xb + Xb @ Ht.T
        BY = (Ti @ data.B) @ self.Yb
        out = []
        for i, A in enumerate(data.A_list, 1):
            At = Ti @ A @ T
            L = At @ Xb + np.swapaxes(At @ Xb, 1, 2) + BY + np.swapaxes(BY, 1, 2)
            out.append((np.zeros((n, n)), self._lift(-(L + data.kappa * G), t=-I),
                        self._lift(-G), f"a{i}"))
        out.append((np.zeros((n, n)), self._lift(G, t=-I), None, "b:XH+HX"))
        return out

    def _bounds(self) -> tuple[list, list]:
        """(c) as linear rows r_j^T X~ r_j <= (1 - tighten) eps_j^2, (d) as 2 x 2 cones."""
        T, Xb, nv = self.T, self.Xb, self.Xb.shape[0]
        rows, cones = [], []
        for j, eps in self.data.state_bounds:
            r = T[j]
            coef = np.zeros(self.nvar)
            coef[:nv] = np.einsum("i,kij,j->k", r, Xb, r)
            rows.append((coef, (1 - self.tighten) * eps ** 2, f"c:{j}"))
        for j, eps in self.data.pair_bounds:
            R = T[j:j + 2].T
            cones.append(((1 - self.tighten) * eps ** 2 * np.eye(2), self._lift(-(R.T @ Xb @ R)),
                          None, f"d:{j}"))
        return rows, cones

    def _thrust(self) -> list:
        """(e) [[X~, Y~^T c], [c^T Y~, (1 - tighten) b]] >= block_margin I, per input bound."""
        n = self.data.B.shape[0]
        nv = self.Xb.shape[0]
        out = []
        for k, (c_row, b) in enumerate(self.data.input_bounds):
            v = np.einsum("i,kij->kj", np.asarray(c_row, dtype=float), self.Yb)
            F = np.zeros((nv, n + 1, n + 1))
            F[:, :n, :n], F[:, :n, n], F[:, n, :n] = self.Xb, v, v
            F0 = -self.block_margin * np.eye(n + 1)
            F0[n, n] += (1 - self.tighten) * b
            out.append((F0, self._lift(F), None, f"e:{k}"))
        return out

    def _initial(self) -> list:
        """(f) [[1 - tighten, w~^T], [w~, X~]] >= block_margin I, w~ = T^-1 w."""
        if self.data.w is None:
            return []
        n = self.data.B.shape[0]
        nv = self.Xb.shape[0]
        wt = self.Ti @ self.data.w
        F = np.zeros((nv, n + 1, n + 1))
        F[:, 1:, 1:] = self.Xb
        F0 = -self.block_margin * np.eye(n + 1)
        F0[0, 0] += 1 - self.tighten
        F0[0, 1:], F0[1:, 0] = wt, wt
        return [(F0, self._lift(F), None, "f:initial")]

    def _objective(self, margin_floor: float | None, margin_cap: float) -> tuple[list, list]:
        """The rows on t and, with ``gain_bound``, the cone [[mu I, Y~], [Y~^T, X~]] >= 0;
        sets the cost vector c (min -t, or min mu)."""
        n, m = self.data.B.shape
        nv = self.Xb.shape[0]
        cap = np.zeros(self.nvar)
        cap[self.it] = 1.0
        # (a), (b) are a cone: the cap on t fixes the scale of X~ when no other
        # block bounds it.
        rows = [(cap, margin_cap, "t<=cap")]
        if self.gain_bound and margin_floor is None:
            margin_floor = 1e-6
        if margin_floor is not None:
            rows.append((-cap, -margin_floor, "t>=floor"))
        cones = []
        if self.gain_bound:
            F = np.zeros((nv, m + n, m + n))
            F[:, m:, m:], F[:, :m, m:], F[:, m:, :m] = self.Xb, self.Yb, np.swapaxes(self.Yb, 1, 2)
            Fmu = np.zeros((m + n, m + n))
            Fmu[:m, :m] = np.eye(m)
            cones.append((np.zeros((m + n, m + n)), self._lift(F, mu=Fmu), None, "mu"))
        self.c = np.zeros(self.nvar)
        self.c[self.it + 1 if self.gain_bound else self.it] = 1.0 if self.gain_bound else -1.0
        return rows, cones

    # -- step 4: the solver's layout -----------------------------------------------------
    def _assemble(self, lp: list, psd: list) -> None:
        """A0, A1 (rows: the linear rows, then each cone's svec), b, the cone sizes and
        the CSC pattern Clarabel is given (with the ordering hint of the class docstring)."""
        nv = self.Xb.shape[0]
        self.names = [name for *_, name in lp] + [name for *_, name in psd]
        rows0 = [np.array([c for c, _, _ in lp])]
        rows1 = [np.zeros((len(lp), self.nvar))]
        b = [np.array([r for _, r, _ in lp])]
        self.cone_slices = [slice(i, i + 1) for i in range(len(lp))]
        self.psd_sizes: list[int] = []
        off = len(lp)
        for F0, F, F1, _ in psd:
            k = F0.shape[0]
            r, c, wgt = _svec(k, self.solver)
            rows0.append(-(F[:, r, c] * wgt).T)
            rows1.append(np.zeros_like(rows0[-1]) if F1 is None else -(F1[:, r, c] * wgt).T)
            b.append(F0[r, c] * wgt)
            self.cone_slices.append(slice(off, off + len(r)))
            self.psd_sizes.append(k)
            off += len(r)
        self.n_lp = len(lp)
        self.A0, self.A1, self.b = np.vstack(rows0), np.vstack(rows1), np.concatenate(b)
        pattern = (self.A0 != 0) | (self.A1 != 0)
        if self.solver == "clarabel":
            k = self.psd_sizes[0]                                   # the cones of (a)
            first = self.n_lp + 3 * k * (k + 1) // 4               # 1.5 cones' rows
            pattern[:first, :nv] = True                            # the ordering hint
        cols, rows = np.nonzero(pattern.T)                         # column-major = CSC order
        self._csc = (rows, np.searchsorted(cols, np.arange(self.nvar + 1)))
        self._a0, self._a1 = self.A0[rows, cols], self.A1[rows, cols]

    def active(self, rel: float = 1e-6) -> list[str]:
        """Blocks with a non-negligible dual after the last solve (the binding ones).

        Names: a<i>, b:..., c:<state index>, d:<index>, e:<input bound>, f:initial.
        """
        if self.duals is None:
            return []
        norms = [float(np.linalg.norm(self.duals[s])) for s in self.cone_slices]
        top = max(norms, default=0.0)
        return [n for n, d in zip(self.names, norms)
                if top > 0 and d > rel * top and n not in ("t<=cap", "t>=floor", "mu")]

    def margin_slope(self) -> float | None:
        """dt*/dgamma at the last solve: -z^T A1 x, the sensitivity of the optimal
        value of min -t to the data A0 + gamma A1 (envelope theorem); None
        without a solution or with ``gain_bound``."""
        if self.gain_bound or self.duals is None or self.x is None:
            return None
        return float(-(self.duals @ (self.A1 @ self.x)))

    def _solve_clarabel(self, gamma: float):
        import clarabel

        values = self._a0 + gamma * self._a1
        if self._clarabel is None:
            Asp = scipy.sparse.csc_matrix((values, *self._csc), shape=self.A0.shape)
            settings = clarabel.DefaultSettings()
            settings.verbose = False
            for k, v in {**CLARABEL_SETTINGS, **self.solver_opts}.items():
                setattr(settings, k, v)
            cones = [clarabel.NonnegativeConeT(self.n_lp)] + [
                clarabel.PSDTriangleConeT(k) for k in self.psd_sizes]
            P = scipy.sparse.csc_matrix((self.nvar, self.nvar))
            self._clarabel = clarabel.DefaultSolver(P, self.c, Asp, self.b, cones, settings)
        else:
            self._clarabel.update(A=values)
        sol = self._clarabel.solve()
        status = _CLARABEL_STATUS.get(str(sol.status), "solver_error")
        return status, np.asarray(sol.x), np.asarray(sol.z), sol.iterations

    def _solve_scs(self, gamma: float):
        import scs

        opts = {"verbose": False, **self.solver_opts}
        cone = {"l": self.n_lp, "s": list(self.psd_sizes)}
        A = scipy.sparse.csc_matrix(self.A0 + gamma * self.A1)
        solver = scs.SCS({"A": A, "b": self.b, "c": self.c}, cone, **opts)
        sol = solver.solve()
        status = _SCS_STATUS.get(sol["info"]["status_val"], "solver_error")
        return status, np.asarray(sol["x"]), np.asarray(sol["y"]), sol["info"]["iter"]

    def solve(self, gamma: float | None = None
              ) -> tuple[str, np.ndarray | None, np.ndarray | None, float | None]:
        """(status, X, Y, objective) in the original coordinates at gamma (default: the
        last one); X None without a usable point: a status other than optimal or
        optimal_inaccurate, a margin t <= 0, or a solver exception (``error``)."""
        if gamma is not None:
            self.gamma = gamma + self.data.kappa
        g = self.gamma - self.data.kappa
        self.last_X = self.margin = self.duals = self.x = self.error = None
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                if self.solver == "clarabel":
                    status, x, z, self.iterations = self._solve_clarabel(g)
                else:
                    status, x, z, self.iterations = self._solve_scs(g)
        except Exception as exc:  # noqa: BLE001 - a solver failure is an outcome here
            self.error = f"{type(exc).__name__}: {exc}"
            return "solver_error", None, None, None
        if not np.all(np.isfinite(x)):
            return status, None, None, None
        nv = self.Xb.shape[0]
        Xt = np.tensordot(x[:nv], self.Xb, axes=1)
        X = self.T @ Xt @ self.T.T
        self.last_X = 0.5 * (X + X.T)
        self.margin = float(x[self.it])
        self.duals, self.x = z, x
        if status not in ("optimal", "optimal_inaccurate"):
            return status, None, None, None
        if self.margin <= 0:
            return "infeasible", None, None, None
        Y = np.tensordot(x[:nv], self.Yb, axes=1) @ self.T.T
        obj = float(x[self.it + 1]) if self.gain_bound else self.margin
        return status, self.last_X, Y, obj


#: A solution X whose condition number exceeds this gives no coordinates: T =
#: chol(X) has cond(T)^2 = cond(X), the next solves' points (X~ near I) inherit
#: it and grow it further where nothing bounds X (the decoupled structure's
#: unbounded phi_dot, theta_dot entries), until P = X^-1 no longer counts as
#: definite (fmu_qpid.artifacts.certificate.DEFINITE_TOL).
MAX_TRANSFORM_COND = 1e8


def transform_of(X: np.ndarray | None, channels=None) -> np.ndarray | None:
    """The transform T = chol(X) (per channel) that makes X~ = I, or None when X is
    missing, not finite, not positive definite or worse conditioned than
    :data:`MAX_TRANSFORM_COND`."""
    if X is None or not np.all(np.isfinite(X)):
        return None
    try:
        if np.linalg.cond(X) > MAX_TRANSFORM_COND:
            return None
        return channel_transform(X, channels)
    except np.linalg.LinAlgError:
        return None


def rescaled(problem: LMIProblem) -> np.ndarray | None:
    """The transform T = chol(X) of the problem's last X (per channel), or None
    (:func:`transform_of`).

    In the coordinates of T the last solution is X~ = I: the margin t becomes
    relative to it, the blocks are well conditioned, and a barely-feasible
    solve (t ~ 1e-7) typically returns a margin of 0.1-1 once re-solved.
    """
    return transform_of(problem.last_X, problem.data.channels)


def solver_options(solver: str, solver_opts: Mapping[str, Any] | None = None) -> dict:
    """The options a solve uses: the given ones, else SCS_OPTIONS for SCS."""
    if solver_opts is not None:
        return dict(solver_opts)
    return dict(SCS_OPTIONS) if solver == "scs" else {}


def scale_from_small_gamma(data: LMIData, solver: str = "clarabel", scale=None,
                           solver_opts=None, passes: int = 3) -> np.ndarray | None:
    """A transform T = chol(X) from a well-posed solve of ``data`` (built at a
    small gamma), to reuse at every gamma of a bisection; None if no solve gave X.

    The first solve that returns an X decides: re-solving in its coordinates
    again and again lets the max-margin X drift towards the bounds (cond(X)
    grew from 1e4 to 1e7 in three passes) and the later solves slow down.
    Starting each solve from the bare balancing scale let feasible gammas fail
    spuriously (the solver reported infeasible with no X to rescale from).
    """
    for _ in range(passes):
        prob = LMIProblem(data, solver, scale, solver_opts=solver_opts)
        if prob.solve()[1] is not None:
            return rescaled(prob)
        scale = rescaled(prob)
        if scale is None:
            return None
    return None


def solve_with_rescaling(data: LMIData, solver: str = "clarabel", scale=None, gain_bound=False,
                         solver_opts=None, passes: int = 3, good_margin: float = 1e-2):
    """Solve, then re-solve in the coordinates of the last X until the margin is good.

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


def quadrotor_data(spec: DesignSpec, gamma: float, groups: frozenset[str], *,
                   K: np.ndarray | None = None, kappa: float = 0.0,
                   A_list=None, B=None, channels=None, input_channels=None) -> LMIData:
    """The blocks of Eq. (29) that ``groups`` selects, for the quadrotor spec.

    Parameters
    ----------
    spec : DesignSpec
    gamma, kappa : float
        Block (a) at gamma + kappa, 1/s.
    groups : frozenset of {"bounds", "thrust", "initial"}
        The optional blocks (c)/(d), (e), (f) (:func:`default_groups`).
    K : array, shape (4, 12), optional
        Certification (Y = K X); None: synthesis.
    A_list, B : optional
        Lemma 1's vertices and B, when the caller already has them.
    channels, input_channels : optional
        A block-diagonal structure of X and Y (:data:`toolbox.design.lmi.synthesis.CHANNELS`).

    Raises
    ------
    fmu_qpid.artifacts.validate.InputError
        The spec has no Delta (:func:`check_spec`).
    InfeasibleError
        The thrust block (e) has no room: tau^2 <= q^-1/2 + q^-1.
    """
    check_spec(spec)
    A_list = tuple(vertices(spec) if A_list is None else A_list)
    B = spec.params.input_matrix() if B is None else B
    c = spec.constraints
    sb, pb, ib = [], [], []
    if "bounds" in groups:
        sb = [(STATE_NAMES.index(name), eps) for name, eps in c.bounds.items()]
        pb = [(j, eps) for eps, j in ((c.xy, 0), (c.vxy, 2)) if eps is not None]
    if "thrust" in groups:
        tb = spec.thrust_bound()
        if tb <= 0:
            raise InfeasibleError(
                f"thrust margin: tau^2 = {spec.thrust_tau ** 2:.3g} <= q^-1/2 + q^-1 = "
                f"{spec.q ** -0.5 + 1 / spec.q:.3g} (block e) - raise Delta or q")
        ib = [(np.array([0.0, 0.0, 1.0, 0.0]), tb)]
    w = initial_vector(spec) if "initial" in groups else None
    return LMIData(A_list, B, WEIGHTS, gamma, kappa, K, tuple(sb), tuple(pb), tuple(ib), w,
                   channels, input_channels)


def gamma_of_point(data: LMIData, X: np.ndarray, Y: np.ndarray) -> float:
    """The largest gamma for which (a) holds at this (X, Y), -inf if X H + H X is not > 0.

    (a) reads -L_i >= (gamma + kappa) G with L_i = A_i X + X A_i^T + B Y + Y^T B^T
    and G = X H + H X > 0: a generalised eigenvalue problem (Boyd et al., LMIs in
    System and Control Theory, 1994, Sec. 2.2.3), so
    gamma(X, Y) = min_i lambda_min(C^-1 (-L_i) C^-T) - kappa with G = C C^T.
    (b)-(f) do not involve gamma: a verified point certifies every gamma up to it.
    """
    H = np.diag(data.weights)
    try:
        Ci = np.linalg.inv(np.linalg.cholesky(X @ H + H @ X))
    except np.linalg.LinAlgError:
        return -math.inf
    out = math.inf
    for A in data.A_list:
        L = A @ X + X @ A.T + data.B @ Y + Y.T @ data.B.T
        W = Ci @ (-L) @ Ci.T
        out = min(out, float(np.linalg.eigvalsh(0.5 * (W + W.T))[0]))
    return out - data.kappa


@dataclass(frozen=True)
class Probe:
    """One SDP of a gamma search.

    Attributes
    ----------
    gamma : float
        The gamma solved at, 1/s.
    feasible : bool
        Whether numpy verified the solver's point.
    gamma_verified : float or None
        For a verified point, the largest gamma (>= ``gamma``) it is claimed to
        certify (:func:`gamma_of_point`, a little inside); None otherwise.
    margin, slope : float or None
        The solver's margin t* and its slope dt*/dgamma (None when unknown).
    status : str
        The solver's status.
    """

    gamma: float
    feasible: bool
    gamma_verified: float | None = None
    margin: float | None = None
    slope: float | None = None
    status: str = ""


def probe_problem(problem, make_data: Callable[[float], LMIData], gamma: float,
                  state_names=None, input_names=None) -> tuple[Probe, tuple | None]:
    """Solve ``problem`` at gamma and verify its point with numpy.

    ``problem`` is an :class:`LMIProblem` or a :class:`toolbox.design.lmi.cvxpy_route.Eq29`:
    anything with ``solve(gamma) -> (status, X, Y, objective)``, ``margin``
    and ``margin_slope()``. Returns the Probe and, if verified,
    (gamma_verified, status, X, Y, blocks): the point is checked at the gamma
    it certifies (slightly inside), else at the probe's gamma; gains from an
    unverified solve are never returned.
    """
    status, X, Y, _ = problem.solve(gamma)
    margin, slope = problem.margin, problem.margin_slope()
    if X is None:
        return Probe(gamma, False, None, margin, slope, status), None
    # the point certifies every gamma up to g_hat; it is claimed a little below,
    # so that (a) keeps the room CERTIFY_MARGIN like every other block
    g = max(gamma, gamma_of_point(make_data(gamma), X, Y) / (1 + 2 * CERTIFY_MARGIN))
    blocks = point_blocks(make_data(g), X, Y, state_names, input_names)
    if all(b.held for b in blocks.values()):
        return Probe(gamma, True, g, margin, slope, status), (g, status, X, Y, blocks)
    return Probe(gamma, False, None, margin, slope, status), None


def certified_gamma_max(problem, make_data: Callable[[float], LMIData], tol: float,
                        progress: Callable[[str], None] | None = None
                        ) -> tuple[tuple | None, list[tuple[float, bool]]]:
    """The largest gamma a fixed K is certified for, on either route of Eq. (29).

    :func:`search_gamma_max` over :func:`probe_problem` of ``problem`` (an
    :class:`LMIProblem` or a :class:`toolbox.design.lmi.cvxpy_route.Eq29`), each probe told
    to ``progress`` as one line.

    Returns
    -------
    point : (gamma_verified, status, X, Y, blocks) or None
        The verified point of the largest gamma, None when no gamma was verified.
    history : list of (gamma, feasible)
        Every probe of the search.
    """
    found: dict[float, tuple] = {}

    def probe(g: float) -> Probe:
        p, point = probe_problem(problem, make_data, g, STATE_NAMES, INPUT_BLOCKS)
        if point is not None:
            found[point[0]] = point
        return p

    def report(g, ok, lo, hi):
        if progress:
            progress(f"gamma = {g:.6g}: {'feasible' if ok else 'infeasible'}"
                     + (f"  [{lo:.6g}, {hi:.6g}]" if hi is not None else ""))

    gbest, history = search_gamma_max(probe, tol, report)
    return (None if gbest is None else found[gbest]), history


def search_gamma_max(probe: Callable[[float], Probe], tol: float, progress=None,
                     g0: float = 0.05, bracket: tuple[float, float] | None = None,
                     grow: float = 4.0, lo0: float = 0.0
                     ) -> tuple[float | None, list[tuple[float, bool]]]:
    """Largest gamma with a verified point, to relative ``tol``: (gamma_max, history).

    Feasibility is monotone in gamma (X H + H X > 0), and the solver's best
    margin t*(gamma) of (a), (b) decreases through zero at gamma_max. The
    search keeps a bracket [lo, hi]: lo the largest *verified* gamma (every
    feasible point certifies up to its Probe.gamma_verified >= its gamma), hi
    the smallest gamma found infeasible. Inside it, it takes Newton steps on
    t*(gamma) whose derivative is the dual's sensitivity (``Probe.slope``),
    safeguarded by bisection as in rtsafe (Press et al., Numerical Recipes,
    Sec. 9.4): a step that leaves the bracket is replaced by the midpoint, and
    so is a fourth Newton step in a row if the three before did not halve it.
    A probe without a slope gets the midpoint. When ``probe`` solves in the
    coordinates of the last verified point, t* is nearly linear in gamma
    around gamma_max, so the Newton steps land close (BENCHMARKS.md).

    Parameters
    ----------
    probe : callable gamma -> Probe
    tol : float
        Relative width of the final bracket.
    progress : callable (gamma, feasible, lo, hi), optional
    g0 : float
        The first gamma tried, 1/s.
    bracket : (a, b), optional
        A guess (e.g. another solver's gamma_max); checked and widened when wrong.
    grow : float
        Factor by which gamma grows (or shrinks) until the bracket is found.
    lo0 : float
        A gamma already verified (> 0: the search starts from grow * lo0).

    Returns
    -------
    gamma_max : float or None
        None when no gamma down to 1e-6 had a verified point.
    history : list of (gamma, feasible)

    Raises
    ------
    InfeasibleError
        gamma grows past 1e4: nothing bounds it (give an initial state, block f).
    """
    history: list[tuple[float, bool]] = []
    lo, hi = lo0, None
    last: Probe | None = None

    def run(g: float) -> Probe:
        nonlocal lo, hi, last
        p = probe(g)
        history.append((g, p.feasible))
        if p.feasible:
            lo = max(lo, p.gamma_verified)
        elif hi is None or g < hi:
            hi = g
        last = p
        if progress:
            progress(g, p.feasible, lo, hi)
        return p

    def newton(p: Probe | None) -> float | None:
        if p is None or p.margin is None or not p.slope or p.slope >= 0:
            return None
        g = p.gamma - p.margin / p.slope
        return g if math.isfinite(g) else None

    g = grow * lo0 if lo0 > 0 else g0
    if bracket is not None:
        a, b = bracket
        if run(a).feasible:
            g = b if not run(b).feasible else grow * b
        else:
            g = a / grow
    while hi is None:                       # grow until infeasible
        run(g)
        if hi is None:
            if lo > 1e4:
                raise InfeasibleError("gamma is unbounded: give an initial state (block f)")
            g = max(grow * lo, newton(last) or 0.0)
    g = hi
    while lo == 0.0 and g > 1e-6:           # even the first guess failed: shrink
        g /= grow
        run(g)
    if lo == 0.0:
        return None, history
    newton_steps, width = 0, hi - lo        # Newton steps in a row, bracket before them
    while hi - lo > tol * hi:
        g = newton(last)
        if g is None or not (lo < g < hi) or (newton_steps >= 3 and hi - lo > 0.5 * width):
            g, newton_steps, width = 0.5 * (lo + hi), 0, hi - lo   # bisection
        else:
            newton_steps += 1
        # a probe closer than the tolerance to either end decides nothing; one
        # at lo (1 + 0.9 tol) that fails ends the search
        g = min(max(g, lo * (1 + 0.9 * tol)), hi * (1 - 0.5 * tol))
        run(g)
    return lo, history


# -- why there is no point ---------------------------------------------------------
def explain_infeasible(spec: DesignSpec, gamma: float, groups: frozenset[str],
                       feasible: Callable[[frozenset[str]], bool], *,
                       certifying: bool) -> str:
    """Why Eq. (29) has no point at gamma: the block, or the pair of block groups, that
    fails; the one diagnosis of certification and synthesis, on either route.

    First, without a solve, the initial state against the bounds: (c) with (f)
    needs |w_j| <= eps_j and (d) with (f) ||(w_j, w_j+1)|| <= eps (X >= w w^T
    and e_j^T X e_j <= eps_j^2), w the vector of block (f). Then by elimination,
    ``feasible(groups)`` solving (a), (b) with the optional groups given: (a),
    (b) alone; each group alone; each pair. (a), (b) are cones in (X, Y) and
    (c)-(e) bound X from above, (f) from below, so in exact arithmetic only
    (a), (b) or a pair with (f) can fail; whatever fails is reported as found.

    Parameters
    ----------
    spec : DesignSpec
    gamma : float
        The gamma that failed, 1/s.
    groups : frozenset of {"bounds", "thrust", "initial"}
        The optional groups of the request.
    feasible : callable frozenset -> bool
        Whether (a), (b) with those groups have a point (one route's solve).
    certifying : bool
        K is given (certification) rather than sought (synthesis).

    Returns
    -------
    str
        The message of the :class:`InfeasibleError` to raise.
    """
    what = "certificate" if certifying else "design"
    if "initial" in groups and "bounds" in groups:
        why = _initial_state_outside(spec)
        if why:
            return why
    if not feasible(frozenset()):
        hint = ("lower gamma: K cannot be certified for that settling rate" if certifying else
                "lower gamma, or reduce Delta or the psi_dot bound (they widen the vertices)")
        return (f"decrease LMI (a) with (b) is infeasible{' for this K' if certifying else ''} "
                f"at gamma = {gamma:.6g} on Lemma 1's vertices: {hint}")
    names = sorted(groups)
    alone = [g for g in names if not feasible(frozenset((g,)))]
    if alone:
        return (f"no {what} at gamma = {gamma:.6g}: (a)+(b) hold, but adding "
                f"{' or '.join(GROUP_LABELS[g] for g in alone)} alone makes it infeasible"
                + _group_hint(set(alone), spec))
    pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]
             if not feasible(frozenset((a, b)))]
    culprit = (" ; ".join(f"{GROUP_LABELS[a]} with {GROUP_LABELS[b]}" for a, b in pairs)
               if pairs else "all three groups together")
    involved = {g for pair in pairs for g in pair} or set(groups)
    return (f"no {what} at gamma = {gamma:.6g}: each block group holds with (a)+(b) alone, "
            f"but {culprit} conflict jointly" + _group_hint(involved, spec))


def _initial_state_outside(spec: DesignSpec) -> str | None:
    """The message when w of block (f) lies outside a bound of (c) or (d), else None."""
    w = initial_vector(spec)
    c = spec.constraints
    dilated = (" (|w| = {:.4g} after Eq. (32)'s dilation D_r(1/(1 - q||d||^2)))"
               if spec.initial_condition == "theorem2" else "")
    for name, eps in c.bounds.items():
        j = STATE_NAMES.index(name)
        if abs(w[j]) > eps:
            return (f"the initial state lies outside every admissible ellipsoid: "
                    f"sigma0[{name}] = {spec.sigma0[j]:.4g}{dilated.format(abs(w[j]))} exceeds "
                    f"its bound {eps:.4g} (blocks c and f) - shrink sigma0 or relax the bound "
                    f"on {name}")
    for eps, j in ((c.xy, 0), (c.vxy, 2)):
        if eps is not None and math.hypot(w[j], w[j + 1]) > eps:
            pair = f"{STATE_NAMES[j]},{STATE_NAMES[j + 1]}"
            return (f"the initial state lies outside every admissible ellipsoid: "
                    f"sigma0[{pair}] has radius {math.hypot(*spec.sigma0[j:j + 2]):.4g}"
                    f"{dilated.format(math.hypot(w[j], w[j + 1]))} beyond its bound {eps:.4g} "
                    f"(blocks d and f) - shrink sigma0 or relax the radius of ({pair})")
    return None


def _group_hint(groups: set[str], spec: DesignSpec) -> str:
    """What to change, for the block groups that fail."""
    if groups >= {"initial", "thrust"}:
        return (f" - (e) needs a large q, (f) a small q (q ||d||^2 = {spec.delta_d:.3g} "
                "shrinks the admissible set by 1 - q||d||^2): shrink sigma0, raise Delta, "
                "or move q")
    if "initial" in groups:
        return (f" - the initial state needs V(sigma0) <= {spec.initial_level:.3g}: shrink "
                "sigma0, relax the bounds, or lower q")
    if "bounds" in groups:
        return " - relax the state bounds"
    return " - raise Delta or q"


def direct_feasibility(spec: DesignSpec, gamma: float, *, K: np.ndarray | None = None,
                       kappa: float = 0.0, solver: str = "clarabel", A_list=None, B=None,
                       channels=None, input_channels=None
                       ) -> Callable[[frozenset[str]], bool]:
    """``feasible(groups)`` for :func:`explain_infeasible` on the direct route: whether
    :func:`solve_with_rescaling` finds a point of (a), (b) and those groups at gamma."""
    A_list = tuple(vertices(spec) if A_list is None else A_list)
    B = spec.params.input_matrix() if B is None else B

    def feasible(groups: frozenset[str]) -> bool:
        data = quadrotor_data(spec, gamma, groups, K=K, kappa=kappa, A_list=A_list, B=B,
                              channels=channels, input_channels=input_channels)
        return solve_with_rescaling(data, solver, solver_opts=solver_options(solver))[1] is not None
    return feasible


def certify(K: np.ndarray, gamma: float | str, spec: DesignSpec, *, kappa: float = 0.0,
            solver: str = "clarabel", route: str | None = None, tol: float = 1e-3,
            progress: Callable[[str], None] | None = None) -> Certificate:
    """Find P certifying a fixed K for gamma (or the largest gamma, ``"max"``).

    Parameters
    ----------
    K : array, shape (4, 12)
        The gain of Eq. (30).
    gamma : float or "max"
        The settling rate to certify, 1/s, or "max" for gamma_max (to relative ``tol``).
    spec : DesignSpec
    kappa : float
        Corollary 1's margin: (a) at gamma + kappa.
    solver : {"clarabel", "scs"}
    route : {"direct", "cvxpy"}, optional
        How Eq. (29) reaches the solver; default the spec's ``route``.
    tol : float
        Relative tolerance of the gamma_max search.
    progress : callable str -> None, optional
        Told each probe of the search.

    Returns
    -------
    Certificate
        Every block verified with numpy in P-form.

    Raises
    ------
    InfeasibleError
        When no certificate exists; the message names the blocks that fail
        (:func:`explain_infeasible`).
    fmu_qpid.artifacts.validate.InputError
        Bad K, gamma, solver, route or a spec without Delta.
    """
    K = np.asarray(K, dtype=float)
    if K.shape != (4, 12):
        raise ValueError(f"K has shape {K.shape}; expected (4, 12)")
    gamma = check_gamma(gamma)
    V.text(solver, "solver", choices=SOLVERS)
    route = check_route(spec.route if route is None else route)
    check_spec(spec)
    if route == "cvxpy":
        from toolbox.design.lmi.cvxpy_route import certify_cvxpy
        return certify_cvxpy(K, gamma, spec, kappa=kappa, solver=solver, tol=tol,
                             progress=progress)
    t0 = time.perf_counter()
    A_list = vertices(spec)
    B = spec.params.input_matrix()
    groups = default_groups(spec)

    def make(g: float) -> LMIData:
        return quadrotor_data(spec, g, groups, K=K, kappa=kappa, A_list=A_list, B=B)

    # one set of coordinates from a well-posed solve at a small gamma, for every gamma
    base_scale = scale_from_small_gamma(make(0.01), solver)
    history: list[tuple[float, bool]] = []
    if gamma == "max":
        problem = LMIProblem(make(1.0), solver, base_scale)
        point, history = certified_gamma_max(problem, make, tol, progress)
        if point is None:
            raise InfeasibleError(explain_infeasible(
                spec, 1e-6, groups, direct_feasibility(spec, 1e-6, K=K, kappa=kappa,
                                                       solver=solver, A_list=A_list, B=B),
                certifying=True))
        g, status, X, _, blocks = point
    else:
        g = gamma
        data = make(g)
        status, X, _, _, problem = solve_with_rescaling(data, solver, base_scale)
        if X is None and base_scale is not None:   # second chance from balancing
            status, X, _, _, problem = solve_with_rescaling(data, solver)
        blocks = {} if X is None else point_blocks(data, X, K @ X, STATE_NAMES, INPUT_BLOCKS)
        history.append((g, X is not None and all(b.held for b in blocks.values())))
        if not history[-1][1]:
            if X is not None:
                raise InfeasibleError(unverified_message(g, status, blocks))
            failed = solver_failed_message(g, problem.error)
            if failed:
                raise InfeasibleError(failed)
            raise InfeasibleError(explain_infeasible(
                spec, g, groups, direct_feasibility(spec, g, K=K, kappa=kappa, solver=solver,
                                                    A_list=A_list, B=B),
                certifying=True))
    P = np.linalg.inv(X)
    P = 0.5 * (P + P.T)
    return Certificate(g, K, X, P, spec, solver, status, blocks, kappa,
                       time.perf_counter() - t0, tuple(history), "direct")


def certificate_of(K: np.ndarray, P: np.ndarray, gamma: float, spec: DesignSpec, *,
                   kappa: float = 0.0) -> Certificate:
    """The certificate a given P makes for K at gamma, checked in P-form, no solve.

    For a P certified earlier (a shipped design): every block of the spec must
    keep the room CERTIFY_MARGIN, else InfeasibleError names the blocks.
    """
    t0 = time.perf_counter()
    X = np.linalg.inv(P)
    X = 0.5 * (X + X.T)
    data = quadrotor_data(spec, gamma, default_groups(spec), K=K, kappa=kappa)
    blocks = point_blocks(data, X, K @ X, STATE_NAMES, INPUT_BLOCKS)
    failed = [k for k, b in blocks.items() if not b.held]
    if failed:
        raise InfeasibleError(f"the given P does not certify K at gamma = {gamma:.6g}: block(s) "
                              f"{failed} without the room {CERTIFY_MARGIN:g}")
    return Certificate(gamma, np.asarray(K, dtype=float), X, np.asarray(P, dtype=float), spec,
                       "given P", "checked", blocks, kappa, time.perf_counter() - t0)
