"""LMI synthesis of the implicit PID gains (Theorem 2, Corollary 1).

Find X, Y with the blocks of Eq. (29) (K = Y X^-1, P = X^-1), gamma fixed or the
largest certified (:mod:`toolbox.design.lmi.gamma_search`), backed off by default to
(1 - beta) gamma_max with a last solve that minimises the control effort
(:func:`backed_off`). :func:`synthesize_on` is the one synthesis of both routes,
:func:`synthesize` picks the spec's; :func:`synthesize_data` and
:func:`synthesize_generic` serve any system given as vertex matrices, an input matrix
and dilation weights.

The gamma search, the back-off and why: docs/theory/lmis.md ("Certification and synthesis").
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from fmu_qpid.artifacts.certificate import CERTIFY_MARGIN, Block
from fmu_qpid.artifacts.validate import InputError
from fmu_qpid.embedding import vertices
from fmu_qpid.params import STATE_NAMES, DesignSpec

from toolbox.design.lmi.data import (
    CHANNELS,
    INPUT_CHANNELS,
    MARGIN_RULE,
    STRUCTURES,
    InfeasibleError,
    LMIData,
    blocks_summary,
    check_gamma,
    check_route,
    check_spec,
    default_groups,
    point_blocks,
    quadrotor_data,
    reference_scale,
    scale_free_inputs,
    solver_failed_message,
    unverified_message,
)
from toolbox.design.lmi.diagnose import explain_infeasible
from toolbox.design.lmi.direct import (
    DirectRoute,
    direct_feasibility,
    scale_from_small_gamma,
    solver_options,
)
from toolbox.design.lmi.gamma_search import CoordinateSearch, Route

#: The fraction of the back-off kept as room in (a) by the effort-bounded solve.
BACKOFF_ROOM = 0.2
#: Solves of the effort-bounded problem, each in the coordinates of the last one's X.
EFFORT_PASSES = 2


def backed_off(gamma_max: float, backoff: float) -> tuple[float, float]:
    """(gamma, gamma_room): the design's gamma = (1 - beta) gamma_max and the gamma at
    which the effort-bounded solve holds (a), (1 - (1 - BACKOFF_ROOM) beta) gamma_max.

    Its point certifies gamma_room > gamma, so the design keeps that room in (a)
    rather than sitting on its edge; the rest of the back-off buys small gains.
    """
    return (1 - backoff) * gamma_max, (1 - (1 - BACKOFF_ROOM) * backoff) * gamma_max


def require_initial_block(gamma: float | str, has_w: bool) -> None:
    """gamma = "max" needs block (f): without it the LMIs are scale-free."""
    if gamma == "max" and not has_w:
        raise InputError('gamma = "max" needs the initial-condition block (f) (an initial '
                         "state sigma0 / x0): without it the LMIs are scale-free and gamma "
                         "is unbounded; give sigma0, or a number for gamma")


@dataclass(frozen=True)
class Synthesis:
    """A synthesised design: gains, certificate, margins re-measured with numpy.

    A Synthesis exists only for a design every block of which numpy verified
    (a failed synthesis raises :class:`toolbox.design.lmi.data.InfeasibleError`), so its
    summary's ``feasible`` is always true.

    Attributes
    ----------
    gamma : float
        The design's settling rate, 1/s (backed off from ``gamma_max``).
    gamma_max : float or None
        The largest verified gamma of the search, 1/s (None for a fixed gamma: not searched).
    K : array, shape (m, n)
    P, X : array, shape (n, n)
        P = X^-1.
    Y : array, shape (m, n)
        Y = K X.
    blocks : mapping of str to Block
        Every block in P-form at ``gamma`` (:func:`toolbox.design.lmi.data.point_blocks`).
    solver, status : str
    backoff : float
        beta of gamma = (1 - beta) gamma_max (0 for a fixed gamma).
    history : tuple of (gamma, verified)
        The probes of the search.
    wall_time_s : float
    data : LMIData
        The blocks at ``gamma``, for :meth:`verify` and :meth:`closed_loop`.
    route : str
        "direct" or "cvxpy".
    extra : mapping
        ``effort_bound_mu``, ``binding`` and, from :func:`synthesize`, the spec's options.
    """

    gamma: float
    gamma_max: float | None
    K: np.ndarray
    P: np.ndarray
    X: np.ndarray
    Y: np.ndarray
    blocks: Mapping[str, Block]
    solver: str
    status: str
    backoff: float
    history: tuple[tuple[float, bool], ...] = ()
    wall_time_s: float = 0.0
    data: LMIData | None = None
    route: str = "direct"
    extra: Mapping[str, Any] = field(default_factory=dict)

    @property
    def min_margin(self) -> float:
        """The smallest relative room over the blocks (P-form,
        :func:`toolbox.design.lmi.data.point_blocks`)."""
        return min(b.room for b in self.blocks.values())

    def binding(self) -> list[str]:
        """The binding blocks (c)-(f) at the returned gamma: non-negligible duals of the SDP."""
        return list(self.extra.get("binding", []))

    def verify(self) -> bool:
        """Re-check every block with numpy, independently of the solver."""
        return all(b.held for b in point_blocks(self.data, self.X, self.Y).values())

    def closed_loop(self) -> dict[str, float]:
        """max |K|, the fastest frozen closed-loop mode at V = 1 over the vertices,
        max_i max |eig(A_i + B K)| (1/s), and the condition number of P,
        lambda_max/lambda_min (how elongated the certified set {V <= 1} is)."""
        fast = max(float(np.abs(np.linalg.eigvals(A + B @ self.K)).max())
                   for A, B in zip(self.data.A_list, self.data.vertex_inputs()))
        ev = np.linalg.eigvalsh(self.P)
        return {"max_abs_K": float(np.abs(self.K).max()), "fastest_mode_V1": fast,
                "P_condition": float(ev[-1] / ev[0])}

    def summary(self) -> dict[str, Any]:
        """The design's record, as the design JSON's certificate and ``qpid design --json``."""
        return {"feasible": True, "gamma": self.gamma, "gamma_max": self.gamma_max,
                "backoff": self.backoff, "min_margin": self.min_margin, "solver": self.solver,
                "route": self.route, "status": self.status,
                "blocks": blocks_summary(self.blocks), "margin_rule": MARGIN_RULE,
                **self.closed_loop(), "wall_time_s": self.wall_time_s, **self.extra}


def synthesize_data(make_data: Callable[[float], LMIData], *, gamma: float | str = "max",
                    solver: str = "clarabel", backoff: float = 0.05, tol: float = 1e-3,
                    scale: np.ndarray | None = None, state_names=None, input_names=None,
                    progress=None, diagnose: Callable[[float], str] | None = None,
                    solver_opts: Mapping[str, Any] | None = None,
                    bracket: tuple[float, float] | None = None,
                    final_data: Callable[[float], LMIData] | None = None) -> Synthesis:
    """Synthesis on any LMIData factory gamma -> data (the generic core, direct route):
    :func:`synthesize_on` with :class:`toolbox.design.lmi.direct.DirectRoute`, starting
    from ``scale`` (default the balancing of the LQR loop of A_1); ``final_data`` (default
    ``make_data``) is the factory of the last solves (``synthesize_on``'s ``final``)."""
    t0 = time.perf_counter()
    gamma = check_gamma(gamma)
    solver_opts = solver_options(solver, solver_opts)
    route = DirectRoute(make_data, solver, solver_opts, state_names, input_names)
    d0 = route.data
    require_initial_block(gamma, d0.w is not None)
    if scale is None:
        scale = reference_scale(d0.A_list[0], d0.B)
    final = (None if final_data is None
             else DirectRoute(final_data, solver, solver_opts, state_names, input_names))
    return synthesize_on(route, gamma=gamma, backoff=backoff, tol=tol, T=scale,
                         progress=progress, diagnose=diagnose, bracket=bracket, t0=t0,
                         final=final)


def synthesize_on(route: Route, *, gamma: float | str, backoff: float, tol: float,
                  T: np.ndarray | None = None, progress=None,
                  diagnose: Callable[[float], str] | None = None,
                  bracket: tuple[float, float] | None = None,
                  t0: float | None = None, final: Route | None = None) -> Synthesis:
    """Synthesis on either route (gamma already checked, block (f) present for "max").

    ``final`` (default ``route``) is the route of the last solves (the effort-bounded
    one and the fallback), so that the search may run in other inputs than the
    design's (:func:`toolbox.design.lmi.data.scale_free_inputs`): both routes see the
    same X, and only X's coordinates pass from the search to the last solves.

    SDPs: one at gamma = 0.01 (its X gives the coordinates, its verified gamma the
    search's first lower bound), the probes of the gamma search, each in the
    coordinates of the last verified point
    (:class:`toolbox.design.lmi.gamma_search.CoordinateSearch`), and, with a
    back-off, one effort-bounded solve (:func:`backed_off`); for a fixed gamma, or
    when the effort-bounded point is not verified, max-margin solves at the gamma
    (``route.solve_at``, two passes). The returned design is re-checked block by
    block with numpy; InfeasibleError otherwise, with ``diagnose(gamma)`` as its
    message when given.

    Parameters
    ----------
    route : Route
    gamma : float or "max"
        1/s.
    backoff : float
        beta of gamma = (1 - beta) gamma_max.
    tol : float
        Relative tolerance of the gamma_max search.
    T : array, shape (n,) or (n, n), optional
        The coordinates of the first solve (None: the route's default balancing).
    progress : callable (gamma, feasible, lo, hi), optional
    diagnose : callable gamma -> str, optional
    bracket : (a, b), optional
    t0 : float, optional
        ``time.perf_counter()`` at the start of the request, for its wall time.
    """
    t0 = time.perf_counter() if t0 is None else t0
    names = route.state_names, route.input_names
    search = CoordinateSearch(route, T, *names)
    first = search.start(0.01)
    if gamma == "max":
        lo0 = first.gamma_verified if first.feasible else 0.0
        gmax, history = search.gamma_max(tol, progress, bracket=bracket, lo0=lo0)
        if gmax is None:
            raise InfeasibleError(diagnose(1e-6) if diagnose else "infeasible for every gamma > 0")
        g, g_room = backed_off(gmax, backoff)
    else:
        g, g_room = float(gamma), float(gamma)
        gmax, history = None, ()        # (not searched: a fixed gamma)
        backoff = 0.0
    route = route if final is None else final
    names = route.state_names, route.input_names
    data = route.make_data(g)

    status, X, Y, mu, binding = "", None, None, None, []
    if backoff > 0:
        # Bound the control effort (min mu, Y X^-1 Y^T <= mu I) with (a) held at
        # g_room; the blocks (c)-(f) with non-negligible duals are the binding ones.
        # Two passes: the second in the coordinates of the first's X (the first starts
        # from the search's, where the solver can stop at a point of visibly larger
        # effort and faster modes: Table 1's mu 10.2 -> 9.18, fastest mode 713 -> 61 1/s).
        T = search.coordinates_below(g_room)
        for _ in range(EFFORT_PASSES):
            effort = route.build(T, effort_bound=True, margin_floor=1e-4)
            out = effort.solve(g_room)
            if out[1] is not None and all(
                    b.held for b in point_blocks(data, out[1], out[2]).values()):
                # the effort bound as numpy measures it at the returned point, not the
                # solver's mu (within its tolerance of it, on either side)
                m = float(np.linalg.eigvalsh(out[2] @ np.linalg.solve(out[1], out[2].T))[-1])
                if mu is None or m < mu:
                    status, X, Y, _ = out
                    mu, binding = m, route.binding(effort)
            T = route.transform(effort)
            if T is None:
                break
    if X is None:
        # The plain (max-margin) problem at the chosen gamma (also the fallback
        # when the effort-bounded solve is not verified); its duals name the
        # binding blocks.
        status, X, Y, blocks, plain = route.solve_at(g, search.coordinates_below(g), passes=2)
        if X is None:
            raise InfeasibleError(unverified_message(g, status, blocks) if blocks else
                                  solver_failed_message(g, plain.error) or (
                                      diagnose(g) if diagnose else f"infeasible at gamma = {g:.6g}"))
        binding = route.binding(plain)
    blocks = point_blocks(data, X, Y, *names)
    if not all(b.held for b in blocks.values()):
        raise InfeasibleError(unverified_message(g, status, blocks))
    P = np.linalg.inv(X)
    P = 0.5 * (P + P.T)
    return Synthesis(gamma=g, gamma_max=gmax, K=Y @ P, P=P, X=X, Y=Y, blocks=blocks,
                     solver=route.solver, status=status, backoff=backoff,
                     history=tuple(history), wall_time_s=time.perf_counter() - t0, data=data,
                     route=route.name, extra={"effort_bound_mu": mu, "binding": binding})


def synthesize_generic(A_list: Sequence[np.ndarray], B: np.ndarray, weights: Sequence[float], *,
                       gamma: float | str = "max", kappa: float = 0.0,
                       state_bounds: Sequence[tuple[int, float]] = (),
                       input_bounds: Sequence[tuple[Sequence[float], float]] = (),
                       x0: Sequence[float] | None = None, **kw) -> Synthesis:
    """Synthesis for any homogeneous system given by vertices (a course's own plant).

    Requires D_r(l) A_i D_r(l)^-1 = l A_i and D_r(l) B = l B for the weights r
    (checked). ``x0`` adds block (f) with w = x0 (V(x0) <= 1); ``state_bounds``
    (j, eps) and ``input_bounds`` (row c, b) add blocks (c) and (e). Other
    keywords go to :func:`synthesize_data`.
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


#: The strict interior margin of :func:`gamma_max_by_status`: the solver's point
#: must keep every block this far inside (t >= CROSS_CHECK_MARGIN for (a), (b)),
#: well above a first-order solver's accuracy, so that its inexact points
#: still pass the exact numpy check.
CROSS_CHECK_MARGIN = 1e-4
#: SCS for the cross-check: eps 1e-6 and at most 20 000 iterations per solve
#: (its point is verified with numpy anyway; at eps 1e-8 it runs into its cap of
#: 100 000 iterations near gamma_max and still ends inaccurate).
CROSS_CHECK_SCS_OPTIONS = {"eps_abs": 1e-6, "eps_rel": 1e-6, "max_iters": 20000}


def gamma_max_by_status(spec: DesignSpec, solver: str, *, tol: float = 5e-3,
                        bracket: tuple[float, float] | None = None, progress=None,
                        solver_opts: Mapping[str, Any] | None = None,
                        margin: float = CROSS_CHECK_MARGIN) -> tuple[float, list]:
    """gamma_max as one solver finds it, for cross-checking solvers (no gains).

    The largest gamma certified (:func:`toolbox.design.lmi.data.gamma_of_point`, verified
    with numpy) by a point the solver returns, whatever its status, from the
    same search as the design (:func:`toolbox.design.lmi.gamma_search.search_gamma_max`) started
    in the coordinates of one Clarabel solve at gamma = 0.01, for the spec's
    kappa and full gains. The solver sees the problem with a strict interior
    margin (t >= ``margin``, the bounds of (c)-(f) tightened by ``margin``,
    (e), (f) >= ``margin`` I in those coordinates), which makes an inexact
    point of a first-order solver such as SCS exactly feasible; a status
    alone decides nothing near gamma_max (SCS ends "inaccurate" at its
    iteration cap there, its points failing the check).
    """
    check_spec(spec)
    groups = default_groups(spec)
    A_list = tuple(vertices(spec))
    B = spec.params.input_matrix()

    def make(g):
        return quadrotor_data(spec, g, groups, kappa=spec.kappa, A_list=A_list, B=B)

    if solver_opts is None and solver == "scs":
        solver_opts = CROSS_CHECK_SCS_OPTIONS
    opts = solver_options(solver, solver_opts)

    route = DirectRoute(make, solver, opts, margin_floor=margin, tighten=margin,
                        block_margin=margin)
    # as in the design: each verified point's coordinates for the next solves
    search = CoordinateSearch(route, scale_from_small_gamma(make(0.01), "clarabel"))
    return search.gamma_max(tol, progress, bracket=bracket)


def synthesize(spec: DesignSpec, *, gamma: float | str | None = None, kappa: float | None = None,
               structure: str | None = None, solver: str | None = None,
               route: str | None = None, backoff: float | None = None, tol: float = 1e-3,
               progress=None, solver_opts: Mapping[str, Any] | None = None,
               bracket: tuple[float, float] | None = None) -> Synthesis:
    """Synthesise K for a quadrotor spec (Eq. 29 in full); options default to the spec's.

    Parameters
    ----------
    spec : DesignSpec
    gamma : float or "max", optional
        The settling rate, 1/s, or "max" (needs sigma0: block f).
    kappa : float, optional
        Corollary 1's margin, 1/s.
    structure : {"full", "decoupled"}, optional
        Full gains, or X, Y block-diagonal over :data:`CHANNELS` (the paper's sparsity).
    solver : {"clarabel", "scs"}, optional
    route : {"direct", "cvxpy"}, optional
        How Eq. (29) reaches the solver (:mod:`toolbox.design.lmi.cvxpy_route` for "cvxpy").
    backoff : float, optional
        beta in [0, 1): the design's gamma = (1 - beta) gamma_max.
    tol : float
        Relative tolerance of the gamma_max search.
    progress : callable (gamma, feasible, lo, hi), optional
    solver_opts : mapping, optional
        Solver settings (direct route).
    bracket : (a, b), optional
        A guess of gamma_max for the search.

    Returns
    -------
    Synthesis
        Gains and certificate, every block verified with numpy.

    Raises
    ------
    InfeasibleError
        No design; the message names the block or the pair of blocks that fail
        (:func:`toolbox.design.lmi.diagnose.explain_infeasible`).
    fmu_qpid.artifacts.validate.InputError
        A bad option, gamma = "max" without sigma0, or a spec without Delta.
    """
    if spec.rigid_body:
        return synthesize_rigid_body(spec, gamma=gamma, kappa=kappa, structure=structure,
                                     solver=solver, route=route, backoff=backoff, tol=tol,
                                     progress=progress, solver_opts=solver_opts,
                                     bracket=bracket)
    gamma = check_gamma(spec.gamma if gamma is None else gamma)
    kappa = spec.kappa if kappa is None else kappa
    structure = spec.structure if structure is None else structure
    solver = spec.solver if solver is None else solver
    route = check_route(spec.route if route is None else route)
    backoff = spec.backoff if backoff is None else backoff
    if structure not in STRUCTURES:
        raise InputError(f"structure = {structure!r}: expected one of "
                         + ", ".join(map(repr, STRUCTURES)))
    check_spec(spec)
    groups = default_groups(spec)
    A_list = tuple(vertices(spec))
    B = spec.params.input_matrix()
    ch, ich = (CHANNELS, INPUT_CHANNELS) if structure == "decoupled" else (None, None)

    # the search in the inputs of a unit airframe (scale-free gamma_max); the last
    # solves, whose effort bound K X K^T <= mu I is in the airframe's own units, in its
    S = scale_free_inputs(spec)

    def make(g, input_scale=S):
        return quadrotor_data(spec, g, groups, kappa=kappa, A_list=A_list, B=B, channels=ch,
                              input_channels=ich, input_scale=input_scale)

    make(1.0)  # raises the thrust-margin message before any solve
    if route == "cvxpy":                          # cvxpy is imported only when used
        from toolbox.design.lmi.cvxpy_route import CvxpyRoute, cvxpy_feasibility

        t0 = time.perf_counter()
        require_initial_block(gamma, spec.sigma0 is not None)

        def diagnose(g: float) -> str:
            return explain_infeasible(spec, g, groups, cvxpy_feasibility(
                spec, g, kappa=kappa, structure=structure, solver=solver), certifying=False)

        on = CvxpyRoute(spec, kappa=kappa, groups=groups, structure=structure, solver=solver,
                        input_scale=S)
        final = CvxpyRoute(spec, kappa=kappa, groups=groups, structure=structure, solver=solver)
        res = synthesize_on(on, gamma=gamma, backoff=backoff, tol=tol, progress=progress,
                            diagnose=diagnose, bracket=bracket, t0=t0, final=final)
    else:
        def diagnose(g: float) -> str:
            return explain_infeasible(spec, g, groups, direct_feasibility(
                spec, g, kappa=kappa, solver=solver, A_list=A_list, B=B, channels=ch,
                input_channels=ich), certifying=False)

        res = synthesize_data(make, gamma=gamma, solver=solver, backoff=backoff, tol=tol,
                              state_names=STATE_NAMES, input_names=None, progress=progress,
                              diagnose=diagnose, solver_opts=solver_opts, bracket=bracket,
                              final_data=lambda g: make(g, None))
    extra = {**res.extra, "structure": structure, "kappa": kappa, "Delta": spec.Delta,
             "q": spec.q}
    if spec.uncertainty is not None:    # (a)'s vertices: Lemma 1's times the plants'
        extra["vertices"] = {"lemma1": len(A_list),
                             "plants": len(spec.input_factor_vertices()),
                             "pairs": len(res.data.A_list)}
    return replace(res, extra=extra)



#: Rounds of :func:`synthesize_rigid_body` (kappa_rb from the last P, solve again).
RIGID_BODY_ROUNDS = 8
#: kappa_rb of the next round = (1 + RIGID_BODY_STEP) times the bound of the last P.
RIGID_BODY_STEP = 0.02


def synthesize_rigid_body(spec: DesignSpec, *, kappa: float | None = None, **kw) -> Synthesis:
    """:func:`synthesize` with the rigid body as a Corollary-1 perturbation (``rigid_body``).

    Solves with (a) at gamma + kappa + kappa_rb, computes the bound kappa(P, K) =
    kappa_hat L^2 of :func:`fmu_qpid.rigid.required_kappa` at the solution, and solves again with
    kappa_rb = (1 + :data:`RIGID_BODY_STEP`) kappa(P, K) until the solution's own bound
    is within kappa_rb (at most :data:`RIGID_BODY_ROUNDS` rounds). The design's
    certificate has kappa = kappa + kappa_rb, ``rigid_body_kappa`` = kappa_rb and the
    block ``rigid_body:kappa`` (value kappa(P, K), bound kappa_rb).

    Raises
    ------
    InfeasibleError
        A round has no design, or the bound does not settle; the message names the
        rigid body, the kappa_rb reached and each round's numbers.
    """
    from fmu_qpid.rigid import required_kappa

    t0 = time.perf_counter()
    base = spec.kappa if kappa is None else float(kappa)
    inner = replace(spec, rigid_body=False, rigid_body_level=1.0)
    k_rb, rounds = 0.0, []

    def fail(why: str) -> InfeasibleError:
        told = "; ".join(f"kappa_rb {a:.4g} -> gamma {g:.4g}, bound {b:.4g}"
                         for a, g, b, _ in rounds)
        if rounds and rounds[0][2] > 0:     # kappa_hat L^2 < gamma needs L < (gamma/kappa_hat)^1/2
            g0, k_hat = rounds[0][1], rounds[0][2] / spec.rigid_body_level ** 2
            told += (f"; the first P's kappa_hat = {k_hat:.4g} 1/s, so kappa_rb < gamma needs a "
                     f"level below (gamma/kappa_hat)^1/2 = {math.sqrt(g0 / k_hat):.3g}")
        return InfeasibleError(f"rigid body (design.rigid_body = true, rigid_body_level = "
                               f"{spec.rigid_body_level:g}): {why} after "
                               f"{len(rounds)} round(s), kappa_rb reached {k_rb:.6g} 1/s"
                               + (f" ({told})" if told else "")
                               + "; claim a smaller set (design.rigid_body_level), tighten "
                               "the attitude and rate bounds, bound the torques "
                               "(design.torque) or raise q (the integral's ball q^-1/2 is a "
                               "torque too)")

    tol = kw.get("tol", 1e-3)
    for _ in range(RIGID_BODY_ROUNDS):
        kw_round = kw
        if rounds and rounds[-1][3] is not None and kw.get("bracket") is None:
            # gamma and kappa enter (a) only as their sum, so gamma_max moves by the
            # change of kappa_rb: a bracket of the search's width about it (the search
            # widens a wrong one)
            g = rounds[-1][3] - (k_rb - rounds[-1][0])
            if g > 0:
                kw_round = {**kw, "bracket": (g * (1 - 0.4 * tol), g * (1 + 0.4 * tol))}
        try:
            res = synthesize(inner, kappa=base + k_rb, **kw_round)
        except InfeasibleError as exc:
            raise fail(f"no design with kappa = {base + k_rb:.6g} ({exc})") from None
        need = required_kappa(spec, res.K, res.P, res.extra.get("q", spec.q))
        rounds.append((k_rb, res.gamma, need, res.gamma_max))
        if need <= k_rb:
            break
        if not math.isfinite(need):
            raise fail("the certified set reaches |phi| or |theta| >= pi/2 (no finite bound)")
        k_rb = need * (1 + RIGID_BODY_STEP)
    else:
        raise fail("the bound of the last P is still above kappa_rb")
    block = Block("rigid_body:kappa", 1.0 - need / k_rb, need, k_rb,
                  1.0 - need / k_rb >= CERTIFY_MARGIN)
    if not block.held:
        raise fail(f"the bound {need:.6g} leaves no room to kappa_rb {k_rb:.6g}")
    return replace(res, blocks={**res.blocks, block.name: block},
                   wall_time_s=time.perf_counter() - t0,
                   extra={**res.extra, "kappa": base + k_rb, "rigid_body_kappa": k_rb,
                          "rigid_body_rounds": [list(r[:3]) for r in rounds]})
