"""fmu_qpid.artifacts.certificate, block (d) of Eq. (29): the pair bounds x^2 + y^2 <= eps_xy^2 and
vx^2 + vy^2 <= eps_vxy^2 on the certified set {V <= 1} = {zeta^T P zeta <= 1}.

The reference is the X-form of NOTES.md, [[eps^2 X, X E], [E^T X, I_2]] >= 0 with X = P^-1
and E = [e_j e_j+1], decided by numpy eigenvalues and bisected on eps (the certificate
module uses the P-form lambda_max(E^T P^-1 E) instead); random points of {V <= 1} and a
closed loop of Theorem 2 check the radius from the other side.
"""

from __future__ import annotations

import json
import math
import re
import warnings

import numpy as np
import pytest

from fmu_qpid.artifacts.certificate import CertificateError, check_design
from fmu_qpid.controller import ImplicitPID
from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid.homogeneous import solve_V
from fmu_qpid.params import SECTION7_SIGMA0

PAIRS = {"xy": (0, "d:x,y"), "vxy": (2, "d:vx,vy")}


def x_form_holds(P: np.ndarray, j: int, eps: float) -> bool:
    """[[eps^2 X, X E], [E^T X, I_2]] >= 0 (NOTES.md, block d), X = P^-1."""
    X = np.linalg.inv(P)
    X = 0.5 * (X + X.T)
    E = np.zeros((12, 2))
    E[j, 0] = E[j + 1, 1] = 1.0
    M = np.block([[eps ** 2 * X, X @ E], [E.T @ X, np.eye(2)]])
    ev = np.linalg.eigvalsh(0.5 * (M + M.T))
    return bool(ev[0] >= 0.0)


def pair_radius(P: np.ndarray, j: int) -> float:
    """The smallest eps for which the X-form of (d) holds: a bisection, 1e-12 relative."""
    lo, hi = 0.0, 1.0
    while not x_form_holds(P, j, hi):
        hi *= 2
    while hi - lo > 1e-12 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if x_form_holds(P, j, mid) else (mid, hi)
    return hi


def with_pair_bound(tamper, name: str, eps: float):
    """paper-pid's file, its spec asking for the pair bound ``name`` = eps and its
    certificate listing the block (a user who adds the constraint by hand)."""
    _, block = PAIRS[name]

    def spec(s):
        return {**s, "constraints": {**s["constraints"], name: eps}}

    def cert(c):
        return {**c, "blocks": {**c["blocks"], block: {"held": True}}}
    return tamper("paper-pid", spec=spec, certificate=cert)


@pytest.mark.parametrize("name", sorted(PAIRS))
def test_block_d_holds_above_the_radius_and_fails_below(name, tamper):
    """The measured value of (d) is the squared radius of the pair on {V <= 1} that the
    X-form gives; a bound 1 % above it holds, 1 % below it fails, and the controller
    refuses the design naming the block."""
    j, block = PAIRS[name]
    P = load_design("paper-pid").P
    rho = pair_radius(P, j)
    above = load_design(str(with_pair_bound(tamper, name, 1.01 * rho)))
    rooms = check_design(above)
    assert rooms[block].held
    assert rooms[block].value == pytest.approx(rho ** 2, rel=1e-9)
    assert rooms[block].bound == pytest.approx((1.01 * rho) ** 2, rel=1e-15)
    assert ImplicitPID(above).certified
    below = with_pair_bound(tamper, name, 0.99 * rho)
    rooms = check_design(load_design(str(below)))
    assert not rooms[block].held
    assert all(b.held for n, b in rooms.items() if n != block)     # (d) alone fails
    with pytest.raises(CertificateError, match=rf"block {re.escape(block)}: "):
        ImplicitPID(str(below))


def test_pair_radius_against_points_of_the_certified_set():
    """No point of {zeta^T P zeta <= 1} has a pair beyond the radius, and the point of the
    boundary along P^-1 E v (v the top eigenvector of E^T P^-1 E) reaches it."""
    P = load_design("paper-pid").P
    rng = np.random.default_rng(5)
    L = np.linalg.cholesky(P)
    U = rng.normal(size=(12, 20000))
    Z = np.linalg.solve(L.T, U / np.linalg.norm(U, axis=0)).T       # zeta^T P zeta = 1
    X = np.linalg.inv(P)
    for j in (0, 2):
        rho = pair_radius(P, j)
        assert np.hypot(Z[:, j], Z[:, j + 1]).max() <= rho * (1 + 1e-9)
        E = np.zeros((12, 2))
        E[j, 0] = E[j + 1, 1] = 1.0
        v = np.linalg.eigh(E.T @ X @ E)[1][:, -1]
        z = X @ E @ v
        z /= math.sqrt(z @ P @ z)
        assert np.hypot(z[j], z[j + 1]) == pytest.approx(rho, rel=1e-9)


def test_the_closed_loop_keeps_the_pairs_within_the_dilated_radius():
    """Theorem 2 with d = 0: V(t) <= V(0), so zeta(t) stays in D_r(V(0)) {V <= 1} and the
    pairs, of weights 4 and 3, within V(0)^4 rho_xy and V(0)^3 rho_vxy (the radius of
    (x, y) is that of (zeta_1, zeta_2): T(psi) rotates the pair)."""
    from toolbox.sim.simulate import simulate_continuous

    c = ImplicitPID("paper-pid", V_floor=0.05)
    P = c.design.P
    sigma0 = np.array(SECTION7_SIGMA0)
    V0 = float(solve_V(c.zeta(sigma0), P))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = simulate_continuous(c, sigma0, 3.0, method="LSODA")
    assert res["V"].max() <= V0 + 1e-9
    r_xy = np.hypot(res["x"], res["y"]).max()
    r_v = np.hypot(res["vx"], res["vy"]).max()
    assert r_xy <= V0 ** 4 * pair_radius(P, 0)
    assert r_v <= V0 ** 3 * pair_radius(P, 2)
    assert r_xy == pytest.approx(math.hypot(*SECTION7_SIGMA0[:2]))   # (at t = 0)
    assert r_v > 0.1 * V0 ** 3 * pair_radius(P, 2)                    # a real motion


def test_the_built_in_designs_list_no_pair_block():
    """Section 7 bounds no pair: (d) is in neither built-in certificate, so the radius above
    is a consequence of the design, not one of its claims."""
    for name in ("paper-pid", "paper-sat"):
        d = load_design(name)
        assert not [b for b in d.certificate["blocks"] if b.startswith("d:")]
        assert "xy" not in json.loads(d.to_json())["spec"]["constraints"]


# -- a checked design is a value ---------------------------------------------------------------
def test_a_checked_design_is_made_only_by_the_check():
    """check_certificate's verdict cannot be made by hand, nor changed once made."""
    from fmu_qpid.artifacts.certificate import CheckedDesign, check_certificate

    d = load_design("paper-sat")
    with pytest.raises(TypeError, match="made by check_certificate"):
        CheckedDesign(d, None, "stored")
    with pytest.raises(TypeError, match="made by check_certificate"):
        CheckedDesign._make(d, None, "stored", object())
    import pickle

    c = check_certificate(d)
    assert c.certified and c.design is d and c.sample_time is None
    back = pickle.loads(pickle.dumps(c))                    # (to a worker process and back)
    assert back.certified and back.design.to_dict() == d.to_dict()
    with pytest.raises(AttributeError, match="is a value"):
        c.problem = "forged"
    with pytest.raises(AttributeError, match="is a value"):
        c.design = load_design("paper-pid")


@pytest.mark.parametrize("edit", ["certificate", "K"])
def test_a_design_changed_after_its_check_cannot_pass_as_checked(edit):
    """The verdict is sealed with the design's content: a certificate (or K) edited in place
    after the check is refused by everything that takes a checked design - before a
    second check, the edit flown under the first verdict would go unnoticed."""
    import pickle

    from fmu_qpid.artifacts.certificate import check_certificate
    from fmu_qpid.fmu.slave import ControllerAdapter
    from toolbox.sim.hold import flyable

    d = load_design("paper-sat")
    c = check_certificate(d)
    ImplicitPID(c)                                          # (intact: accepted)
    if edit == "certificate":
        d.certificate["blocks"] = ["a:gamma"]               # a certificate that drops blocks
    else:
        d.K[0, 0] *= 3.0
    for take in (ImplicitPID, ControllerAdapter, flyable, type(c).intact,
                 lambda c: pickle.loads(pickle.dumps(c))):     # (a worker process's copy)
        with pytest.raises(CertificateError, match="changed after it was checked"):
            take(c)
    assert check_certificate(d).problem is not None       # (checked again: it fails)


def test_a_failed_check_is_a_verdict_the_controller_honours(tamper):
    """An uncertified checked design: refused unless flown uncertified on purpose, and
    then not checked again (the verdict travels with the value)."""
    from fmu_qpid.artifacts.certificate import check_certificate

    d = load_design(str(tamper("paper-sat", gamma=lambda g: 1.5 * g)))
    c = check_certificate(d)
    assert not c.certified and "does not hold" in c.problem
    with pytest.raises(CertificateError, match="does not hold"):
        ImplicitPID(c)
    ctrl = ImplicitPID(c, allow_uncertified=True)
    assert ctrl.checked is c and ctrl.certified is False
