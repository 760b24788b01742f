"""The gamma_max search (toolbox.design.lmi.gamma_search.search_gamma_max) on margins whose
root is known: it finds gamma_max to its tolerance from below, and its probes stay within
the count its safeguards give, whatever Newton's slope gets wrong (CI's second pass once
spent minutes in a search creeping up by a tolerance a probe)."""

import math

import pytest

from toolbox.design.lmi.gamma_search import Probe, search_gamma_max


def linear_margin(gamma_max: float, slope_error: float):
    """A probe whose margin t*(g) = gamma_max - g, reported with the slope -slope_error:
    Newton's step undershoots (slope_error > 1) or overshoots (< 1) by that factor."""
    calls = []

    def probe(g: float) -> Probe:
        calls.append(g)
        m = gamma_max - g
        ok = m > 0
        return Probe(g, ok, g if ok else None, m, -slope_error, "optimal")
    return probe, calls


@pytest.mark.parametrize("gamma_max", [0.0007, 0.05, 0.21, 3.0, 40.0])
@pytest.mark.parametrize("slope_error", [1.0, 1e-2, 30.0, 1e4])
def test_the_search_finds_gamma_max_within_its_probe_budget(gamma_max, slope_error):
    tol, g0, grow = 1e-3, 0.05, 4.0
    probe, calls = linear_margin(gamma_max, slope_error)
    lo, history = search_gamma_max(probe, tol, g0=g0, grow=grow)
    assert gamma_max * (1 - 2 * tol) <= lo < gamma_max
    assert len(history) == len(calls)
    # the bracket is found growing or shrinking by 4, and then every bisection halves it
    # at most 4 probes after the one before (3 Newton steps that do not, then one that
    # does), from at most a factor 4 wide down to tol
    finding = math.ceil(abs(math.log(gamma_max / g0, grow))) + 2
    halving = 4 * math.ceil(math.log2((grow - 1) / tol)) + 4
    assert len(calls) <= finding + halving, (len(calls), finding, halving)


def test_an_exact_newton_step_closes_the_bracket_in_one_probe():
    """With the true slope, a verified probe's Newton step lands on gamma_max, and one
    probe just inside the bracket's end ends the search: 5 probes from the bracket
    (0.03, 0.16), where bisecting up from below took 12 (and, on robust.toml, bisecting
    down from a far hi 9 more than needed)."""
    probe, calls = linear_margin(0.0503, 1.0)
    lo, history = search_gamma_max(probe, 1e-3, bracket=(0.03, 0.16))
    assert 0.0503 * (1 - 1e-3) <= lo < 0.0503
    assert len(calls) <= 5, history
    probe, calls = linear_margin(0.0503, 1.0)
    lo, history = search_gamma_max(probe, 1e-3, bracket=(0.0502, 0.0504))
    assert len(calls) <= 4, history
