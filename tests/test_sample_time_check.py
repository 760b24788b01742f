"""The check of a design's stored sample-time tables (toolbox.sim.hold.verify_sample_time):
each row [V, h] is confirmed at its own V and h (stable there on every vertex, unstable
AGREEMENT beyond on some), against spectral radii computed here by a second route
(scipy.signal.cont2discrete for the hold), and a row or K changed is refused by name."""

from __future__ import annotations

import re

import numpy as np
import pytest
from scipy.signal import cont2discrete

from fmu_qpid.artifacts.certificate import CertificateError, certificate_problem
from fmu_qpid.controller import ImplicitPID
from fmu_qpid.coordinates import dilation
from fmu_qpid.artifacts.design import SampleTimeError
from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid.embedding import hover_matrix, vertices
from toolbox.sim.hold import AGREEMENT, flyable, frozen_safe_dt, verify_sample_time

#: the message prints radii to 6 significant digits (:.6g)
PRINTED = 5e-6


def radii(design, V: float, h: float, semi: bool = False) -> np.ndarray:
    """The held loop's spectral radius on each vertex, the hold by cont2discrete (ZOH)."""
    spec = design.design_spec()
    A0, B = hover_matrix(spec), design.B
    KV = design.K @ dilation(1.0 / V, design.weights)
    n = B.shape[0]
    out = []
    for A in vertices(spec):
        Phi, Gam, *_ = cont2discrete((A, B, np.eye(n), np.zeros((n, B.shape[1]))), h, "zoh")
        law = KV @ np.linalg.inv(np.eye(n) - h * (A0 + B @ KV)) if semi else KV
        out.append(np.abs(np.linalg.eigvals(Phi + Gam @ law)).max())
    return np.array(out)


def _rows(design, semi: bool):
    st = design.sample_time
    return st["semi_implicit"]["table"] if semi else st["table"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-pid", "paper-sat"])
def test_the_shipped_tables_are_confirmed_and_hold_by_a_second_route(name):
    """Both shipped designs pass; and what the check relies on holds here independently:
    at three rows of each table the loop is stable at h and unstable at h (1 + AGREEMENT)."""
    d = load_design(name)
    verify_sample_time(d)
    checked = flyable(d)
    assert checked.design is d and checked.sample_time == "stored"    # (not recomputed)
    assert flyable(checked) is checked             # (confirmed: a value, not checked again)
    for semi in (False, True):
        rows = _rows(d, semi)
        for V, h in (rows[0], rows[len(rows) // 2], rows[-1]):
            assert radii(d, V, h, semi).max() < 1, (semi, V, h)
            assert radii(d, V, h * (1 + AGREEMENT), semi).max() >= 1, (semi, V, h)


def _raised(tamper, semi: bool, k: int, factor: float):
    """paper-sat with row k (0-based) of a table scaled by factor (safe_dt and c kept:
    the rows changed are not the binding ones)."""
    def change(st):
        st = {**st, "semi_implicit": dict(st["semi_implicit"])}
        key = st["semi_implicit"] if semi else st
        key["table"] = [[V, h * factor if i == k else h] for i, (V, h) in enumerate(key["table"])]
        return st
    return load_design(tamper("paper-sat", sample_time=change))


@pytest.mark.parametrize("semi, k", [(False, 12), (True, 0)])
def test_a_row_raised_beyond_its_stable_period_is_refused_naming_it(tamper, semi, k):
    """h x 1.5 on one row: the loop is unstable there on some vertex (computed here); the
    check names the table, the row, its V and h, and the radius it found (that radius)."""
    d = _raised(tamper, semi, k, 1.5)
    V, h = _rows(d, semi)[k]
    independent = radii(d, V, h, semi)
    assert independent.max() >= 1
    table = "semi-implicit table" if semi else "sample-time table"
    with pytest.raises(SampleTimeError) as exc:
        flyable(d)
    msg = str(exc.value)
    assert (f"its {table} gives h*({V:.4g}) = {h:.6g} s (row {k + 1} of "
            f"{len(_rows(d, semi))})") in msg, msg
    found = float(re.search(r"finds spectral radius (\S+) >= 1", msg).group(1))
    assert found == pytest.approx(independent.max(), rel=PRINTED)
    vertex = int(re.search(r"on vertex (\d+)", msg).group(1))
    assert independent[vertex - 1] == pytest.approx(independent.max(), rel=PRINTED)


def test_a_stale_row_below_the_largest_period_is_refused(tamper):
    """h x 0.5 on a row: still stable (safe), but no longer the analysis of the K in force
    (the search would give twice it): refused, naming the row and the longer stable h."""
    d = _raised(tamper, False, 0, 0.5)
    V, h = d.sample_time["table"][0]
    assert radii(d, V, h * (1 + AGREEMENT)).max() < 1
    with pytest.raises(SampleTimeError, match=re.escape(
            f"h*({V:.4g}) = {h:.6g} s (row 1 of 14), but the zero-order-hold analysis of its K "
            f"is still stable at {h * (1 + AGREEMENT):.6g} s")):
        verify_sample_time(d)


@pytest.mark.parametrize("scale", [1.5, 0.9])
def test_a_changed_K_is_refused_at_load(tamper, scale):
    """paper-pid's K scaled, the rest of the file kept: the sample-time check refuses it
    (x 1.5 the rows are unstable; x 0.9 they are stable but 2 % short of the new K's
    h*), whether or not the certificate (against P) still holds."""
    p = tamper(K=lambda K: (scale * np.array(K)).tolist())
    d = load_design(p)
    V, h = d.sample_time["table"][0]
    if scale > 1:
        assert radii(d, V, h).max() >= 1
        with pytest.raises(CertificateError, match="e:thrust"):
            ImplicitPID(str(p))
    else:
        assert radii(d, V, h * (1 + AGREEMENT)).max() < 1
    with pytest.raises(SampleTimeError, match=r"\(row 1 of 14\).*the table or K was changed"):
        flyable(ImplicitPID(str(p), allow_uncertified=True).design, recompute=False)


@pytest.mark.slow
def test_a_K_within_the_tables_agreement_that_keeps_its_certificate_is_accepted():
    """K x 0.99 keeps paper-pid's certificate against P and moves h* by less than
    AGREEMENT: a certified K whose table holds for it, so accepted; what the table then
    claims is true of it (a fresh search at V = 1 gives h* >= the stored h, within
    AGREEMENT)."""
    from dataclasses import replace

    d = load_design("paper-pid")
    d99 = replace(d, K=0.99 * d.K)
    assert certificate_problem(d99) is None
    verify_sample_time(d99)
    V, h = d.sample_time["table"][-1]
    fresh = frozen_safe_dt(d99, V)["safe_dt"]
    assert h <= fresh <= h * (1 + AGREEMENT)


@pytest.mark.slow
def test_a_refused_row_is_searched_afresh_when_recompute_is_asked(tamper):
    """flyable(recompute=True): the tables are searched again; the raised row comes back
    at the stable period (the original h within the search's tolerance), and the rest
    of the table is the stored one to AGREEMENT."""
    original = load_design("paper-sat")
    d = _raised(tamper, False, 12, 1.5)
    checked = flyable(d, recompute=True)
    assert checked.sample_time == "recomputed"
    fresh = checked.design
    assert "recomputed" in fresh.sample_time["method"]
    for (V, h), (V0, h0) in zip(fresh.sample_time["table"], original.sample_time["table"]):
        # (V: the grid of np.geomspace, which may differ by an ulp from the stored one)
        assert V == pytest.approx(V0, rel=1e-14) and h == pytest.approx(h0, rel=AGREEMENT)
    verify_sample_time(fresh)
