"""Certification (Theorem 2 with Y = K X): the blocks of Eq. (29) as NOTES.md
reconstructs them, checked independently with numpy."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from fmu_qpid.coordinates import H, sigma_to_zeta
from fmu_qpid.design import load_design
from fmu_qpid.params import SECTION7_SIGMA0, Constraints, DesignSpec
from toolbox.builtin import PAPER_K1, PAPER_K2
from fmu_qpid.embedding import e_corners, system_matrix, vertices
from toolbox.lmi import InfeasibleError, certify
from fmu_qpid.certificate import CERTIFY_MARGIN


def independent_vertices(spec):
    """Lemma 1 rebuilt from the formulas, not from toolbox.embedding."""
    g, D = spec.params.g, spec.Delta
    e5, e6, e12 = math.pi / 6, math.pi / 6, 0.9
    hi = g * (1 + D)
    lo1 = g * (1 - D) * math.sin(e5) / e5
    lo2 = g * (1 - D) * math.sin(e6) * math.cos(e5) / e6
    S = np.array([[0, 1], [-1, 0]])
    out = []
    for E in ([hi, hi], [hi, lo2], [lo1, hi], [lo1, lo2]):
        for sg in (1, -1):
            A = np.zeros((12, 12))
            A[0:2, 2:4] = np.eye(2); A[2:4, 4:6] = np.diag(E)
            A[4:6, 8:10] = np.eye(2); A[6:8, 10:12] = np.eye(2)
            A[0:2, 0:2] = A[2:4, 2:4] = sg * e12 * S
            out.append(A)
    return out


def test_vertices_match_lemma1():
    spec = DesignSpec()
    for A, B in zip(vertices(spec), independent_vertices(spec)):
        np.testing.assert_array_equal(A, B)


def test_vertices_contain_the_true_E():
    """Lemma 1: E(u1, phi, theta) lies in the box of the corners for admissible states."""
    spec = DesignSpec()
    corners = e_corners(spec)
    lo = np.minimum.reduce([np.diag(c) for c in corners])
    hi = np.maximum.reduce([np.diag(c) for c in corners])
    rng = np.random.default_rng(1)
    for _ in range(200):
        phi, theta = rng.uniform(-math.pi / 6, math.pi / 6, 2)
        u1m = spec.params.g * rng.uniform(1 - spec.Delta, 1 + spec.Delta)
        E = u1m * np.array([math.sin(phi) / phi, math.cos(phi) * math.sin(theta) / theta])
        assert np.all(E >= lo - 1e-12) and np.all(E <= hi + 1e-12)


def test_inertia_scaled_B_makes_K1_stabilising():
    """NOTES.md: with B = [0; I4] the first K is not stabilising; with the inertia-scaled B it is."""
    spec = DesignSpec()
    B = spec.params.input_matrix()
    B_identity = np.zeros((12, 4)); B_identity[8:] = np.eye(4)
    A = system_matrix(np.diag(e_corners(spec)[0].diagonal()))
    assert np.linalg.eigvals(A + B @ PAPER_K1).real.max() < 0
    assert np.linalg.eigvals(A + B_identity @ PAPER_K1).real.max() > 1.0


@pytest.fixture(scope="module")
def k1_cert():
    return certify(PAPER_K1, 0.21, load_design("paper-pid").design_spec())


def test_k1_certified_at_paper_gamma_independent_check(k1_cert):
    """Eq. (29a) in P form on all eight vertices, with numpy only:
    P(A_i + BK) + (A_i + BK)^T P + gamma (PH + HP) <= 0."""
    spec = k1_cert.spec
    P = k1_cert.P
    B = spec.params.input_matrix()
    for A in independent_vertices(spec):
        Acl = A + B @ PAPER_K1
        M = P @ Acl + Acl.T @ P + 0.21 * (P @ H + H @ P)
        ev = np.linalg.eigvalsh(0.5 * (M + M.T))
        assert ev[-1] < 0, ev[-1]
    assert np.linalg.eigvalsh(P @ H + H @ P)[0] > 0
    # (c): |phi|, |theta| <= pi/6, |psi_dot| <= 0.9 on {zeta^T P zeta <= 1}: e_j^T P^-1 e_j <= eps^2
    X = np.linalg.inv(P)
    for j, eps in ((4, math.pi / 6), (5, math.pi / 6), (11, 0.9)):
        assert X[j, j] <= eps ** 2
    # (e): thrust row, k3 X k3 <= (tau^2 - q^-1/2 - q^-1)/(1 + q^-1/2)
    tau = spec.params.g * ((1 + spec.Delta) * math.cos(math.pi / 6) ** 2 - 1)
    q = spec.q
    assert PAPER_K1[2] @ X @ PAPER_K1[2] <= (tau ** 2 - q ** -0.5 - 1 / q) / (1 + q ** -0.5)
    # sigma_0 inside {V <= 1}, as Section 7 prints (sigma_0^T P sigma_0 < 1)
    z0 = sigma_to_zeta(np.array(SECTION7_SIGMA0))
    assert z0 @ P @ z0 <= 1


def test_min_margin_is_the_smallest_block_margin(k1_cert):
    """Every block keeps the stated room, binding ones included (the thrust block binds)."""
    s = k1_cert.summary()
    rooms = {k: b["margin"] for k, b in s["blocks"].items()}
    assert s["min_margin"] == min(rooms.values())
    assert min(v for k, v in rooms.items() if not k.startswith("b:")) >= CERTIFY_MARGIN
    assert rooms["e:thrust"] < 1e-4          # binding: on its (tightened) bound
    assert k1_cert.verify()


def test_gamma_too_large_is_refused_naming_block_a():
    spec = load_design("paper-pid").design_spec()
    with pytest.raises(InfeasibleError, match=r"\(a\)"):
        certify(PAPER_K1, 0.4, spec)


def test_gamma_max_brackets_the_vertex_eigenvalue_bound():
    """gamma_max of K alone can't exceed the gamma at which some A_i + BK + gamma H
    turns unstable (a necessary condition of (a)); it should come close to it."""
    spec = DesignSpec(constraints=Constraints(embedding_only=True), thrust=False)
    B = spec.params.input_matrix()
    cert = certify(PAPER_K2, "max", spec, tol=1e-3)
    from scipy.optimize import brentq
    f = lambda g: max(np.linalg.eigvals(A + B @ PAPER_K2 + g * H).real.max() for A in vertices(spec))
    bound = brentq(f, 0, 1)
    assert 0.5 * bound < cert.gamma <= bound
    assert cert.verify()


def test_cli_certify_json_and_out(tmp_path):
    out = tmp_path / "k1.json"
    p = subprocess.run([sys.executable, "-m", "toolbox.cli", "certify", "--K", "paper-pid",
                        "--gamma", "0.21", "--out", str(out), "--json"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["certified"] is True and doc["gamma"] == 0.21
    assert doc["min_margin"] > 0 and all(b["held"] for b in doc["blocks"].values())
    assert {"Delta", "q", "solver", "blocks"} <= set(doc)
    design = load_design(out)
    B = design.B
    for A in independent_vertices(design.design_spec()):
        Acl = A + B @ design.K
        M = design.P @ Acl + Acl.T @ design.P + 0.21 * (design.P @ H + H @ design.P)
        assert np.linalg.eigvalsh(0.5 * (M + M.T))[-1] < 0


def test_cli_certify_infeasible_exits_nonzero():
    p = subprocess.run([sys.executable, "-m", "toolbox.cli", "certify", "--K", "paper-pid",
                        "--gamma", "0.5", "--json"], capture_output=True, text=True, timeout=300)
    assert p.returncode != 0
    doc = json.loads(p.stdout)
    assert doc["certified"] is False and "(a)" in doc["error"]


def test_builtin_designs_are_reproducible():
    """The shipped P certifies its K; a fresh certification agrees on the invariants."""
    from toolbox.builtin import build
    for name in ("paper-pid", "paper-sat"):
        shipped = load_design(name)
        fresh = build(name)
        assert shipped.certificate["certified"] and fresh.certificate["certified"]
        np.testing.assert_array_equal(shipped.K, fresh.K)
        assert shipped.gamma == fresh.gamma
        assert shipped.safe_dt == pytest.approx(fresh.safe_dt, rel=1e-2)


def test_certification_is_monotone_in_gamma():
    """Feasibility of (a) is monotone in gamma (X H + H X > 0): every gamma below
    the paper's 0.21 certifies too, and gamma = 'max' lands above 0.21."""
    spec = load_design("paper-pid").design_spec()
    for g in (0.1, 0.15, 0.2):
        cert = certify(PAPER_K1, g, spec)
        assert cert.gamma == g and cert.verify()
    assert 0.21 < certify(PAPER_K1, "max", spec, tol=1e-2).gamma < 0.25
