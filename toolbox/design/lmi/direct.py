"""The "direct" route of Eq. (29): the SDP assembled as conic data with numpy and
handed to Clarabel (or SCS) directly.

The solver works in congruent coordinates X = T X~ T^T, Y = Y~ T^T (a diagonal
balancing, then chol(X) of an earlier solution; :class:`LMIProblem`,
:func:`solve_with_rescaling`), and the SDP is assembled once as A0 + gamma A1, so a
gamma search re-solves by updating the solver's data. :class:`DirectRoute` is what the
drivers and :mod:`toolbox.design.lmi.gamma_search` use of it.

Scaling and the two routes: docs/theory/lmis.md ("Two routes to the solver").
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph

from fmu_qpid.embedding import vertices
from fmu_qpid.params import SOLVERS, DesignSpec

from toolbox.design.lmi.data import (
    CLARABEL_SETTINGS,
    SCS_OPTIONS,
    TIGHTEN,
    LMIData,
    coordinates,
    point_blocks,
    quadrotor_data,
    transform_of,
)
from toolbox.design.lmi.gamma_search import coordinates_at_small_gamma

SQRT2 = math.sqrt(2.0)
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


def split_cones(psd: Sequence[tuple]) -> list[tuple]:
    """The PSD cones F0 + F x (+ gamma F1 x) >= 0 as their decoupled diagonal blocks, each
    distinct block once.

    A symmetric matrix whose entries couple only within index groups (the connected
    components of its pattern over F0, F, F1) is PSD iff each group's block is, so the
    split leaves the feasible set as it is. With X, Y block-diagonal (``structure =
    "decoupled"``) block (a) of pair (A_i, B_j) falls apart into x-y (8 x 8, coupled by
    psi_dot's S), z and psi (2 x 2 each); the z and psi blocks of the 128 pairs of a plant
    range are 2 distinct ones each, the x-y blocks 32 (docs/benchmarks.md). A full X couples
    everything and leaves each cone whole.

    Parameters
    ----------
    psd : sequence of (F0, F, F1, name)
        F0 (k, k), F (nvar, k, k), F1 (nvar, k, k) or None, as :class:`LMIProblem` builds them.

    Returns
    -------
    list of (F0, F, F1, name)
        The blocks, in the order of their cones; a block split off cone ``name`` keeps
        that name, and a block equal to an earlier one is left out.
    """
    out, seen = [], set()
    for F0, F, F1, name in psd:
        pattern = (F0 != 0) | np.any(F != 0, axis=0)
        if F1 is not None:
            pattern |= np.any(F1 != 0, axis=0)
        count, label = scipy.sparse.csgraph.connected_components(
            scipy.sparse.csr_matrix(pattern | pattern.T | np.eye(len(F0), dtype=bool)),
            directed=False)
        for c in range(count):
            idx = np.flatnonzero(label == c)
            ix = np.ix_(idx, idx)
            block = (F0[ix], F[:, idx][:, :, idx], None if F1 is None else F1[:, idx][:, :, idx])
            key = (len(idx), block[0].tobytes(), block[1].tobytes(),
                   b"" if block[2] is None else block[2].tobytes())
            if key in seen:
                continue
            seen.add(key)
            out.append((*block, name))
    return out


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
        # 4. the solver's data A0 + gamma A1, b, c, each cone split into its
        #    decoupled blocks and each block given once
        self._assemble(lp, split_cones(psd))
        self._clarabel, self.error = None, None
        self.gamma = data.gamma + data.kappa
        self.last_X = self.margin = self.duals = self.x = None
        self.iterations = 0

    # -- step 1: coordinates -------------------------------------------------------
    def _transform(self, scale: np.ndarray | None) -> np.ndarray:
        """T of X = T X~ T^T (:func:`toolbox.design.lmi.data.coordinates`)."""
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
        BYs = {}
        out = []
        for i, (A, B) in enumerate(zip(data.A_list, data.vertex_inputs()), 1):
            if id(B) not in BYs:      # (the pairs (A_i, B_j) share each B_j)
                BYs[id(B)] = (Ti @ B) @ self.Yb
            BY = BYs[id(B)]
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
        binding = [n for n, d in zip(self.names, norms)
                   if top > 0 and d > rel * top and n not in ("t<=cap", "t>=floor", "mu")]
        return list(dict.fromkeys(binding))          # a split cone's blocks share its name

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


def rescaled(problem: LMIProblem) -> np.ndarray | None:
    """The transform T = chol(X) of the problem's last X (per channel), or None
    (:func:`toolbox.design.lmi.data.transform_of`).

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
    small gamma), to reuse at every gamma of a bisection; None if no solve gave X
    (:func:`toolbox.design.lmi.gamma_search.coordinates_at_small_gamma`).

    Starting each solve from the bare balancing scale let feasible gammas fail
    spuriously (the solver reported infeasible with no X to rescale from).
    """
    route = DirectRoute(lambda g: data, solver, solver_opts)
    return coordinates_at_small_gamma(route, data.gamma, passes, scale)


def solve_with_rescaling(data: LMIData, solver: str = "clarabel", scale=None, gain_bound=False,
                         solver_opts=None, passes: int = 3, good_margin: float = 1e-2,
                         **problem_opts):
    """Solve, then re-solve in the coordinates of the last X until the margin is good.

    Returns (status, X, Y, objective, problem) of the best pass (the largest
    margin among those with a usable X). ``problem_opts`` go to :class:`LMIProblem`.
    """
    best = None
    for _ in range(passes):
        prob = LMIProblem(data, solver, scale, gain_bound, solver_opts, **problem_opts)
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


def direct_feasibility(spec: DesignSpec, gamma: float, *, K: np.ndarray | None = None,
                       kappa: float = 0.0, solver: str = "clarabel", A_list=None, B=None,
                       channels=None, input_channels=None
                       ) -> Callable[[frozenset[str]], bool]:
    """``feasible(groups)`` for :func:`toolbox.design.lmi.diagnose.explain_infeasible` on the
    direct route: whether
    :func:`solve_with_rescaling` finds a point of (a), (b) and those groups at gamma."""
    A_list = tuple(vertices(spec) if A_list is None else A_list)
    B = spec.params.input_matrix() if B is None else B

    def feasible(groups: frozenset[str]) -> bool:
        data = quadrotor_data(spec, gamma, groups, K=K, kappa=kappa, A_list=A_list, B=B,
                              channels=channels, input_channels=input_channels)
        return solve_with_rescaling(data, solver, solver_opts=solver_options(solver))[1] is not None
    return feasible


def block_label(name: str, state_names, input_names) -> str:
    """A solver's block name in the names of :func:`fmu_qpid.artifacts.certificate.block_rooms`:
    c:4 -> c:phi, d:0 -> d:x,y, e:0 -> e:thrust; others unchanged."""
    kind, _, idx = name.partition(":")
    if kind in ("c", "d") and idx.isdigit() and state_names:
        j = int(idx)
        return f"c:{state_names[j]}" if kind == "c" else f"d:{state_names[j]},{state_names[j + 1]}"
    if kind == "e" and idx.isdigit() and input_names:
        return f"e:{input_names[int(idx)]}"
    return name


class DirectRoute:
    """The direct route for the search and the drivers
    (:class:`toolbox.design.lmi.gamma_search.Route`), on any LMIData factory.

    Parameters
    ----------
    make_data : callable gamma -> LMIData
        The blocks at gamma (a spec's :func:`toolbox.design.lmi.data.quadrotor_data`,
        or any system given by vertices).
    solver : {"clarabel", "scs"}
    solver_opts : mapping, optional
        Settings passed to the solver (:class:`LMIProblem`).
    state_names, input_names : sequence of str, optional
        Names in the blocks' keys.
    **problem_opts
        ``margin_floor``, ``tighten``, ``block_margin`` of :class:`LMIProblem`.
    """

    name = "direct"

    def __init__(self, make_data: Callable[[float], LMIData], solver: str = "clarabel",
                 solver_opts: Mapping[str, Any] | None = None,
                 state_names: Sequence[str] | None = None,
                 input_names: Sequence[str] | None = None, **problem_opts) -> None:
        self.make_data, self.solver, self.solver_opts = make_data, solver, solver_opts
        self.state_names, self.input_names = state_names, input_names
        self.problem_opts = problem_opts
        self.data = make_data(1.0)   # gamma enters the conic data as A0 + gamma A1

    def build(self, T: np.ndarray | None, *, effort_bound: bool = False,
              margin_floor: float | None = None) -> LMIProblem:
        """An :class:`LMIProblem` in the coordinates T (``effort_bound``: its ``gain_bound``)."""
        opts = dict(self.problem_opts)
        if margin_floor is not None:
            opts["margin_floor"] = margin_floor
        return LMIProblem(self.data, self.solver, T, gain_bound=effort_bound,
                          solver_opts=self.solver_opts, **opts)

    def transform(self, problem: LMIProblem) -> np.ndarray | None:
        """:func:`rescaled`."""
        return rescaled(problem)

    def solve_at(self, gamma: float, T: np.ndarray | None, passes: int = 3):
        """:func:`solve_with_rescaling` at gamma, its best point verified with numpy:
        (status, X, Y, blocks, problem), X and Y None unless verified."""
        data = self.make_data(gamma)
        status, X, Y, _, problem = solve_with_rescaling(data, self.solver, T,
                                                        solver_opts=self.solver_opts,
                                                        passes=passes, **self.problem_opts)
        if X is None:
            return status, None, None, {}, problem
        if data.K is not None:
            Y = data.K @ X          # certification: Y = K X, as Certificate.verify re-checks
        blocks = point_blocks(data, X, Y, self.state_names, self.input_names)
        if not all(b.held for b in blocks.values()):
            return status, None, None, blocks, problem
        return status, X, Y, blocks, problem

    def binding(self, problem: LMIProblem) -> list[str]:
        """The blocks (c)-(f) with non-negligible duals ((a), (b) always bind when the
        margin is maximised), in the names of the numpy check."""
        names = self.input_names if self.input_names is not None else problem.data.input_names
        return [block_label(a, self.state_names, names) for a in problem.active()
                if not a.startswith(("a", "b:"))]
