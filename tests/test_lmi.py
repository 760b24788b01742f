"""Certification (Theorem 2 with Y = K X): the blocks of Eq. (29) as NOTES.md
reconstructs them, checked independently with numpy."""

import json
import math
import subprocess
import sys
import warnings

import numpy as np
import pytest

from fmu_qpid.coordinates import H, sigma_to_zeta
from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid.params import SECTION7_SIGMA0, Constraints, DesignSpec
from toolbox.design.builtin import PAPER_K1, PAPER_K2
from fmu_qpid.embedding import e_corners, system_matrix, vertices
from toolbox.design.lmi import InfeasibleError, certify
from fmu_qpid.artifacts.certificate import CERTIFY_MARGIN
from source_tree import ROOT

ROBUST_SPEC = ROOT / "examples" / "specs" / "robust.toml"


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


def independent_rooms(spec, K, P, gamma):
    """The relative room of each block of the paper-pid spec at (K, P, gamma), with numpy
    from the formulas of NOTES.md (not fmu_qpid.artifacts.certificate): (a) the largest gamma the
    vertex LMI allows at this P (a generalised eigenvalue), (c), (e), (f) 1 - value/bound."""
    import scipy.linalg
    B = spec.params.input_matrix()
    G = P @ H + H @ P
    rooms = {}
    for i, A in enumerate(independent_vertices(spec), 1):
        Acl = A + B @ K
        gP = scipy.linalg.eigh(-(Acl.T @ P + P @ Acl), G, eigvals_only=True)[0]
        rooms[f"a{i}"] = (gP - gamma) / gamma
    X = np.linalg.inv(P)
    for name, j in (("phi", 4), ("theta", 5), ("psi_dot", 11)):
        eps = {"phi": math.pi / 6, "theta": math.pi / 6, "psi_dot": 0.9}[name]
        rooms[f"c:{name}"] = 1 - X[j, j] / eps ** 2
    tau = spec.params.g * ((1 + spec.Delta) * math.cos(math.pi / 6) ** 2 - 1)
    q = spec.q
    rooms["e:thrust"] = 1 - K[2] @ X @ K[2] / ((tau ** 2 - q ** -0.5 - 1 / q) / (1 + q ** -0.5))
    z0 = sigma_to_zeta(np.array(SECTION7_SIGMA0))        # initial_condition = "inside"
    rooms["f:initial"] = 1 - z0 @ P @ z0
    return rooms


def test_block_margins_are_the_rooms_numpy_measures(k1_cert):
    """Every reported margin of (a), (c), (e), (f) is the room recomputed here from the
    returned P; each keeps CERTIFY_MARGIN, binding ones included (the thrust block and
    one vertex of (a) bind: the solver keeps them on their tightened bounds)."""
    s = k1_cert.summary()
    rooms = independent_rooms(k1_cert.spec, PAPER_K1, k1_cert.P, 0.21)
    for k, room in rooms.items():
        # relative agreement of two eigen-solvers on the same matrices, and of
        # 1 - value/bound computed from P^-1 against the Cholesky solves
        assert s["blocks"][k]["margin"] == pytest.approx(room, rel=1e-6, abs=1e-9), k
        assert room >= CERTIFY_MARGIN * (1 - 1e-3), k
    assert set(s["blocks"]) == set(rooms) | {"b:XH+HX", "b:X"}
    assert rooms["e:thrust"] < 1e-4          # binding: on its (tightened) bound
    assert k1_cert.verify()


def test_gamma_too_large_is_refused_naming_block_a():
    spec = load_design("paper-pid").design_spec()
    with pytest.raises(InfeasibleError, match=r"\(a\)"):
        certify(PAPER_K1, 0.4, spec)


def p_form_decrease_holds(spec, K, gamma) -> bool:
    """Whether some P satisfies (a), (b) for K at gamma: the P-form LMI
    (A_i + BK)^T P + P (A_i + BK) + gamma (HP + PH) <= -t I, HP + PH >= t I, max t <= 1,
    in cvxpy on the independently rebuilt vertices, the point checked with numpy
    (no coordinates, no X = P^-1: nothing shared with toolbox.design.lmi)."""
    import cvxpy as cp
    B = spec.params.input_matrix()
    Acl = [A + B @ K for A in independent_vertices(spec)]
    P, t = cp.Variable((12, 12), symmetric=True), cp.Variable()
    cons = [P @ A + A.T @ P + gamma * (P @ H + H @ P) << -t * np.eye(12) for A in Acl]
    cons += [P @ H + H @ P >> t * np.eye(12), t <= 1]
    prob = cp.Problem(cp.Maximize(t), cons)
    with warnings.catch_warnings():          # "inaccurate" near gamma_max: numpy decides
        warnings.simplefilter("ignore")
        prob.solve(solver="CLARABEL")
    if prob.status not in ("optimal", "optimal_inaccurate") or not t.value > 0:
        return False
    Pv = 0.5 * (P.value + P.value.T)
    return all(np.linalg.eigvalsh(Pv @ A + A.T @ Pv + gamma * (Pv @ H + H @ Pv)).max() < 0
               for A in Acl)


@pytest.mark.slow
def test_gamma_max_of_K2_against_an_independent_sdp_and_the_vertex_bound():
    """gamma_max of paper-sat's K alone (blocks (a), (b)): an independent P-form SDP
    agrees that it lies within [1 - 1e-3, 1 + 2e-3] of certify's (the search stops
    within 1e-3 below gamma_max; the other 1e-3 is the independent solve's accuracy),
    and it stays below the gamma at which some A_i + BK + gamma H turns unstable (a
    necessary condition of (a)). A common P over the eight vertices costs 11.6 %
    against that bound here (ratio 0.884 measured): asserted > 0.87."""
    spec = DesignSpec(constraints=Constraints(embedding_only=True), thrust=False)
    B = spec.params.input_matrix()
    cert = certify(PAPER_K2, "max", spec, tol=1e-3)
    assert p_form_decrease_holds(spec, PAPER_K2, cert.gamma * (1 - 1e-3))
    assert not p_form_decrease_holds(spec, PAPER_K2, cert.gamma * (1 + 2e-3))
    from scipy.optimize import brentq
    f = lambda g: max(np.linalg.eigvals(A + B @ PAPER_K2 + g * H).real.max() for A in vertices(spec))
    bound = brentq(f, 0, 1)
    assert 0.87 * bound < cert.gamma <= bound
    assert cert.verify()


@pytest.mark.slow
def test_cli_certify_json_and_out(tmp_path):
    out = tmp_path / "k1.json"
    p = subprocess.run([sys.executable, "-m", "toolbox.cli", "certify", "--K", "paper-pid",
                        "--gamma", "0.21", "--out", str(out), "--json"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["gamma"] == 0.21 and doc["route"] == "direct"
    assert (doc["Delta"], doc["q"], doc["solver"]) == (0.5, 2.0, "clarabel")
    design = load_design(out)
    assert design.certificate["blocks"] == doc["blocks"]
    B = design.B
    for A in independent_vertices(design.design_spec()):
        Acl = A + B @ design.K
        M = design.P @ Acl + Acl.T @ design.P + 0.21 * (design.P @ H + H @ design.P)
        assert np.linalg.eigvalsh(0.5 * (M + M.T))[-1] < 0
    # the printed margins are those of the P the file holds, recomputed here
    rooms = independent_rooms(design.design_spec(), design.K, design.P, 0.21)
    for k, room in rooms.items():
        assert doc["blocks"][k]["margin"] == pytest.approx(room, rel=1e-6, abs=1e-9), k
    definite = [doc["blocks"][k]["margin"] for k in ("b:XH+HX", "b:X")]
    assert doc["min_margin"] == pytest.approx(min(min(rooms.values()), *definite), rel=1e-6)


@pytest.mark.slow
def test_cli_certify_infeasible_exits_nonzero():
    p = subprocess.run([sys.executable, "-m", "toolbox.cli", "certify", "--K", "paper-pid",
                        "--gamma", "0.5", "--json"], capture_output=True, text=True, timeout=300)
    assert p.returncode != 0
    doc = json.loads(p.stdout)
    assert doc["certified"] is False and "(a)" in doc["error"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-pid", "paper-sat"])
def test_builtin_designs_are_reproducible(name):
    """The shipped design against a fresh certification of its K (a new solve; a
    certificate is not unique, so the invariants are compared, not P):

    - the fresh solve certifies the shipped gamma with the same list of blocks;
    - both P satisfy (a), (b) in P-form on the independently rebuilt vertices;
    - the shipped (a) rooms are those of its P (recomputed), and neither P claims
      more room in (a) than a fresh gamma_max leaves (gamma_P <= gamma_max);
    - the safe sample time, a function of K alone, is reproduced to the relative
      1e-3 of its bisection (toolbox.sim.hold.REL_TOL).
    """
    import scipy.linalg

    from toolbox.design.builtin import BUILTINS, build
    from toolbox.sim.hold import REL_TOL

    shipped = load_design(name)
    spec = shipped.design_spec()
    np.testing.assert_array_equal(shipped.K, BUILTINS[name]["K"])
    fresh = build(name)                      # certify(K, gamma, spec): a new solve
    assert fresh.gamma == shipped.gamma
    assert list(fresh.certificate["blocks"]) == list(shipped.certificate["blocks"])
    gmax = certify(shipped.K, "max", spec, tol=1e-3).gamma
    B = spec.params.input_matrix()
    for design in (shipped, fresh):
        P = design.P
        G = P @ H + H @ P
        assert np.linalg.eigvalsh(G)[0] > 0 and np.linalg.eigvalsh(P)[0] > 0
        gammas_P = []
        for i, A in enumerate(independent_vertices(spec), 1):
            Acl = A + B @ shipped.K
            gP = scipy.linalg.eigh(-(Acl.T @ P + P @ Acl), G, eigvals_only=True)[0]
            assert design.certificate["blocks"][f"a{i}"]["value"] == pytest.approx(gP, rel=1e-6)
            gammas_P.append(gP)
        # P certifies every gamma up to min_i gamma_P; the search stops within 1e-3 of
        # the largest such gamma over all P
        assert shipped.gamma < min(gammas_P) <= gmax / (1 - 1e-3)
    assert fresh.safe_dt == pytest.approx(shipped.safe_dt, rel=2 * REL_TOL)


@pytest.mark.slow
def test_certification_is_monotone_in_gamma():
    """Feasibility of (a) is monotone in gamma (X H + H X > 0): every gamma below
    the paper's 0.21 certifies too (each P checked in P-form here), and gamma = 'max'
    lands above 0.21 and below the 0.2285 that Delta = 0.5 is chosen by
    (fmu_qpid.params), within its search tolerance of 1e-2."""
    spec = load_design("paper-pid").design_spec()
    B = spec.params.input_matrix()
    for g in (0.1, 0.15, 0.2):
        P = certify(PAPER_K1, g, spec).P
        for A in independent_vertices(spec):
            Acl = A + B @ PAPER_K1
            M = P @ Acl + Acl.T @ P + g * (P @ H + H @ P)
            assert np.linalg.eigvalsh(0.5 * (M + M.T))[-1] < 0, g
    gmax = certify(PAPER_K1, "max", spec, tol=1e-2).gamma
    assert 0.21 < gmax and 0.2285 * (1 - 1e-2) <= gmax <= 0.2286


def lmi_import_graph() -> dict[str, set[str]]:
    """{module: modules of toolbox.design.lmi it imports}, read from the source's AST
    (imports at module level and inside functions alike)."""
    import ast
    from pathlib import Path

    import toolbox.design.lmi as pkg

    root = Path(pkg.__file__).parent
    mods = {("toolbox.design.lmi" if p.stem == "__init__" else f"toolbox.design.lmi.{p.stem}"): p
            for p in root.glob("*.py")}
    graph = {m: set() for m in mods}
    for m, path in mods.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            graph[m] |= {n for n in names if n in mods and n != m}
    return graph


def test_the_lmi_modules_import_each_other_without_a_cycle():
    """The layer's modules form a DAG (no cycle closed by an import inside a function),
    with the shared data at the bottom and the two routes apart from each other."""
    graph = lmi_import_graph()
    order, state = [], {}

    def visit(m, path):
        assert state.get(m) != "open", " -> ".join(path + [m])
        if state.get(m) is None:
            state[m] = "open"
            for n in sorted(graph[m]):
                visit(n, path + [m])
            state[m] = "done"
            order.append(m)

    for m in sorted(graph):
        visit(m, [])
    lmi = "toolbox.design.lmi."
    assert graph[lmi + "data"] == set()
    assert lmi + "cvxpy_route" not in graph[lmi + "direct"]
    assert lmi + "direct" not in graph[lmi + "cvxpy_route"]


# -- the solver's cones: decoupled blocks, each once ------------------------------------
def _min_eig(cones, x):
    return min(float(np.linalg.eigvalsh(F0 + np.tensordot(x, F, axes=1))[0])
               for F0, F, _, _ in cones)


def test_split_cones_keeps_every_cones_least_eigenvalue():
    """A cone with hidden blocks (under a permutation) falls apart into them, a cone equal
    to an earlier one is dropped, a coupled cone stays whole; the least eigenvalue over
    the blocks is that over the cones at every point, so the feasible set is the same."""
    from toolbox.design.lmi.direct import split_cones

    rng = np.random.default_rng(7)
    nvar, sizes = 5, (3, 2, 4)
    k = sum(sizes)

    def blocky(coupled=False):
        F = np.zeros((nvar + 1, k, k))
        off = 0
        for s in sizes:
            M = rng.normal(size=(nvar + 1, s, s))
            F[:, off:off + s, off:off + s] = M + np.swapaxes(M, 1, 2)
            off += s
        if coupled:                                   # one entry joins the blocks of 3 and 4
            F[2, 0, k - 1] = F[2, k - 1, 0] = 0.3
        perm = rng.permutation(k)
        F = F[:, perm][:, :, perm]
        return F[0] + 6 * np.eye(k), F[1:]

    a, b = blocky(), blocky(coupled=True)
    cones = [(*a, None, "a"), (*b, None, "b"), (a[0].copy(), a[1].copy(), None, "a again")]
    blocks = split_cones(cones)
    assert sorted(len(F0) for F0, *_, name in blocks if name == "a") == sorted(sizes)
    assert sorted(len(F0) for F0, *_, name in blocks if name == "b") == [2, 7]   # 3 + 4 joined
    assert not [n for *_, n in blocks if n == "a again"]
    for _ in range(50):
        x = rng.normal(size=nvar)
        full, split = _min_eig(cones, x), _min_eig(blocks, x)
        assert abs(full - split) <= 1e-12 * (1 + abs(full)), (full, split)


def test_decoupled_pairs_of_a_range_are_36_blocks_and_full_ones_128_cones():
    """With X, Y over CHANNELS the 128 cones (a) of mass and inertia ranges are x-y blocks,
    one per E corner, sign of psi_dot and (beta_phi, beta_theta): 4 x 2 x 4 = 32, and the
    z and psi blocks, one per beta_z and per beta_psi: 2 + 2. A full X keeps 128."""
    from toolbox.design.lmi.data import CHANNELS, INPUT_CHANNELS, default_groups, quadrotor_data
    from toolbox.design.lmi.direct import LMIProblem
    from toolbox.design.spec import load_spec

    spec = load_spec(ROBUST_SPEC)        # mass and the three inertias +-20 %
    sizes = {}
    for structure, ch, ich in (("decoupled", CHANNELS, INPUT_CHANNELS), ("full", None, None)):
        data = quadrotor_data(spec, 0.1, default_groups(spec), channels=ch, input_channels=ich)
        assert len(data.A_list) == 128
        prob = LMIProblem(data)
        sizes[structure] = sorted(k for k, name in zip(prob.psd_sizes, prob.names[prob.n_lp:])
                                  if name.startswith("a"))
    assert sizes["decoupled"] == [2] * 4 + [8] * 32
    assert sizes["full"] == [12] * 128
