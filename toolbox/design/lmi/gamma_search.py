"""The gamma_max search below both routes of Eq. (29).

:func:`search_gamma_max` finds the largest gamma with a verified point (Theorem 2:
settling before 1/gamma) by Newton steps on the solver's margin, each verified point
certifying every gamma up to its own generalised eigenvalue; a :class:`Route`
(:class:`toolbox.design.lmi.direct.DirectRoute` or
:class:`toolbox.design.lmi.cvxpy_route.CvxpyRoute`) supplies the solves, and the search,
the numpy check of every probe (:func:`probe_problem`) and the coordinates are written
once, here. The search: docs/theory/lmis.md ("Certification and synthesis").
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fmu_qpid.artifacts.certificate import CERTIFY_MARGIN, Block
from fmu_qpid.params import STATE_NAMES

from toolbox.design.lmi.data import (
    InfeasibleError,
    LMIData,
    gamma_of_point,
    point_blocks,
)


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
        certify (:func:`toolbox.design.lmi.data.gamma_of_point`, a little inside); None otherwise.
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

    ``problem`` is a :class:`toolbox.design.lmi.direct.LMIProblem` or a
    :class:`toolbox.design.lmi.cvxpy_route.Eq29`:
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

    :func:`search_gamma_max` over :func:`probe_problem` of ``problem`` (a
    :class:`toolbox.design.lmi.direct.LMIProblem` or a
    :class:`toolbox.design.lmi.cvxpy_route.Eq29`) in fixed coordinates, each probe told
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
        p, point = probe_problem(problem, make_data, g, STATE_NAMES, None)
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
    best: Probe | None = None           # the verified probe of the largest gamma

    def run(g: float) -> Probe:
        nonlocal lo, hi, last, best
        p = probe(g)
        history.append((g, p.feasible))
        if p.feasible:
            if p.gamma_verified > lo:
                best = p
            lo = max(lo, p.gamma_verified)
        elif hi is None or g < hi:
            hi = g
        last = p
        if progress:
            progress(g, p.feasible, lo, hi)
        return p

    def secant(a: Probe, b: Probe) -> float | None:
        """The root of the line through the margins of a verified and a failed probe."""
        if a.margin is None or b.margin is None or not a.margin > 0 > b.margin:
            return None
        return a.gamma + a.margin * (b.gamma - a.gamma) / (a.margin - b.margin)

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
    closing = False                         # the last probe was one just inside an end
    while hi - lo > tol * hi:
        g = newton(last)
        # Newton from a verified point lands within the tolerance of an end: one probe
        # just inside that end closes the bracket (on robust.toml, bisecting down from a
        # far hi instead took 9 more probes). Once only: a closing probe that is verified
        # again means Newton undershoots there, and repeating it would creep by a
        # tolerance a probe.
        near_lo = g is not None and g <= lo * (1 + tol)
        near_hi = g is not None and g >= hi * (1 - tol)
        close = last.feasible and not closing and (near_lo or near_hi)
        if close:
            g = lo * (1 + 0.9 * tol) if near_lo else hi * (1 - 0.5 * tol)
        elif not last.feasible and (g is None or g <= lo) and best is not None:
            g = secant(best, last)      # a step from far above undershoots: regula falsi
        bisect = not close and (g is None or not (lo < g < hi)
                                or (newton_steps >= 3 and hi - lo > 0.5 * width))
        if bisect:
            g, newton_steps = 0.5 * (lo + hi), 0
        else:
            newton_steps += 1
        closing = close
        # a probe closer than the tolerance to either end decides nothing; one
        # at lo (1 + 0.9 tol) that fails ends the search
        g = min(max(g, lo * (1 + 0.9 * tol)), hi * (1 - 0.5 * tol))
        run(g)
        if bisect:
            # the bracket after the bisection: three Newton steps that do not halve it
            # give way to the next one (measured before it, the halving it made itself
            # counted, and Newton steps that crept from one end never did)
            width = hi - lo
    return lo, history


class Route(Protocol):
    """What the search and the drivers need of a route of Eq. (29)
    (:class:`toolbox.design.lmi.direct.DirectRoute`,
    :class:`toolbox.design.lmi.cvxpy_route.CvxpyRoute`).

    A problem a route builds has ``solve(gamma) -> (status, X, Y, objective)``
    (X None without a usable point), ``margin``, ``margin_slope()`` and ``error``
    (the solver's exception as text, or None).
    """

    #: "direct" or "cvxpy" (:data:`fmu_qpid.params.ROUTES`).
    name: str
    #: The solver, "clarabel" or "scs".
    solver: str
    #: Names in the blocks' keys (c:<state>, e:<input>), or None.
    state_names: Sequence[str] | None
    input_names: Sequence[str] | None

    def make_data(self, gamma: float) -> LMIData:
        """The blocks' numbers at gamma, for the numpy check."""

    def build(self, T: np.ndarray | None, *, effort_bound: bool = False,
              margin_floor: float | None = None):
        """One problem in the coordinates T (None: the default balancing); with
        ``effort_bound`` it minimises mu with K X K^T <= mu I at t >= ``margin_floor``."""

    def transform(self, problem) -> np.ndarray | None:
        """chol(X) of the problem's last X (X~ = I there), or None."""

    def solve_at(self, gamma: float, T: np.ndarray | None, passes: int = 3
                 ) -> tuple[str, np.ndarray | None, np.ndarray | None, Mapping[str, Block], object]:
        """(status, X, Y, blocks, problem) at gamma, re-solved in the coordinates of the
        last X while the margin is small: X, Y a point numpy verified, else None, with
        ``blocks`` those of a rejected point (empty when no solve gave one)."""

    def binding(self, problem) -> list[str]:
        """The blocks (c)-(f) with a non-negligible dual at the problem's last solve."""


def coordinates_at_small_gamma(route: Route, gamma: float = 0.01, passes: int = 3,
                               T: np.ndarray | None = None) -> np.ndarray | None:
    """The transform T = chol(X) of a well-posed solve at a small gamma, to reuse at
    every gamma of a search; None if no solve gave X.

    The first solve that returns an X decides: re-solving in its coordinates
    again and again lets the max-margin X drift towards the bounds (cond(X)
    grew from 1e4 to 1e7 in three passes) and the later solves slow down.
    Without an X, the next pass starts from the last solve's transform.
    """
    for _ in range(passes):
        problem = route.build(T)
        X = problem.solve(gamma)[1]
        T = route.transform(problem)
        if X is not None or T is None:
            return T
    return None


class CoordinateSearch:
    """The gamma_max search of synthesis, on either route: each verified point becomes
    the coordinates of the next solves.

    In the coordinates of a verified point (X~ = I there) the margin is nearly
    linear in gamma around gamma_max, so a Newton step from it lands close
    (:func:`search_gamma_max`); the coordinates of every verified point are kept
    (:meth:`coordinates_below`) for the solves after the search.

    Parameters
    ----------
    route : Route
    T : array, shape (n,) or (n, n), optional
        The coordinates of the first problem (None: the route's default balancing).
    state_names, input_names : sequence of str, optional
        Names in the blocks' keys of the verified points.
    """

    def __init__(self, route: Route, T: np.ndarray | None = None,
                 state_names=None, input_names=None) -> None:
        self.route, self.names = route, (state_names, input_names)
        self.start_T = T
        self.coords: list[tuple[float, np.ndarray | None]] = [(0.0, T)]
        self.problem = route.build(T)

    def start(self, gamma: float = 0.01) -> Probe:
        """Solve at a small gamma: its X (verified or not) gives the coordinates of the
        search, and its verified gamma, if any, is the search's first lower bound."""
        small = self.problem
        first, _ = probe_problem(small, self.route.make_data, gamma, *self.names)
        T = self.route.transform(small)
        self.coords = [(gamma, self.start_T if T is None else T)]
        self.problem = self.route.build(self.coords[0][1])
        return first

    def probe(self, gamma: float) -> Probe:
        """One probe; a verified point with a transform re-coordinates the next solves."""
        p, point = probe_problem(self.problem, self.route.make_data, gamma, *self.names)
        if point is not None and (T := self.route.transform(self.problem)) is not None:
            self.coords.append((gamma, T))
            self.problem = self.route.build(T)
        return p

    def gamma_max(self, tol: float, progress=None, bracket: tuple[float, float] | None = None,
                  lo0: float = 0.0) -> tuple[float | None, list[tuple[float, bool]]]:
        """:func:`search_gamma_max` over :meth:`probe`."""
        return search_gamma_max(self.probe, tol, progress, bracket=bracket, lo0=lo0)

    def coordinates_below(self, gamma: float) -> np.ndarray | None:
        """The coordinates of the verified point of the largest gamma <= gamma (those of a
        point near gamma_max make X~ = I extreme and the solve slow)."""
        return max((c for c in self.coords if c[0] <= gamma), key=lambda c: c[0],
                   default=self.coords[0])[1]
