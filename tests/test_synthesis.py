"""Synthesis of the implicit PID gains (issue 3): ``qpid design`` and toolbox.synthesis.

The reference numbers are never taken from the synthesis itself: the vertices
of Lemma 1, B, the thrust bound and the vector w of block (f) are rebuilt here
from the formulas of NOTES.md ("The LMIs of Theorem 2"), gamma_max is
recomputed with a small SDP written in this file, and every design is
re-checked with numpy eigenvalues in P form.
"""

import json
import math
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "examples" / "specs" / "paper.toml"
BACKOFF = 0.05  # the spec's (and the default) back-off

#: Paper's decoupled gains: the sigma indices each row of K may use.
PAPER_SPARSITY = {0: (0, 2, 4, 8), 1: (1, 3, 5, 9), 2: (6, 10), 3: (7, 11)}


# -- helpers ----------------------------------------------------------------------
def _fmt(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)  # repr(nan) = "nan", repr(inf) = "inf": both TOML
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    raise TypeError(v)


def dump_toml(data: dict) -> str:
    out = []
    for section, body in data.items():
        out.append(f"[{section}]")
        out += [f"{k} = {_fmt(v)}" for k, v in body.items()]
        out.append("")
    return "\n".join(out)


def paper_dict() -> dict:
    return tomllib.loads(SPEC.read_text())


def write_spec(path: Path, data: dict) -> Path:
    path.write_text(dump_toml(data))
    return path


def run_design(*args, timeout=600):
    """``qpid design ARGS`` in a fresh interpreter."""
    return subprocess.run([sys.executable, "-m", "toolbox.cli", "design", *map(str, args)],
                          cwd=ROOT, capture_output=True, text=True, timeout=timeout)


# -- an independent model: NOTES.md's formulas, nothing from toolbox ---------------
R_WEIGHTS = np.array([4, 4, 3, 3, 2, 2, 2, 2, 1, 1, 1, 1], dtype=float)
IDX = {"phi": 4, "theta": 5, "psi_dot": 11}
S2 = np.array([[0.0, 1.0], [-1.0, 0.0]])


def model(spec: dict) -> dict:
    """Vertices A_1..A_8, B, H, the bounds of (c), (e) and w of (f) for a spec dict."""
    p, c, d = spec["params"], spec["constraints"], spec["design"]
    g = p.get("g", 9.8)
    Delta, q = d["Delta"], d["q"]
    e5, e6, e12 = c["phi"], c["theta"], c["psi_dot"]

    def A_of(E, G):
        A = np.zeros((12, 12))
        A[0:2, 2:4] = np.eye(2)
        A[2:4, 4:6] = E
        A[4:6, 8:10] = np.eye(2)
        A[6:8, 10:12] = np.eye(2)
        A[0:2, 0:2] += G
        A[2:4, 2:4] += G
        return A

    # Lemma 1: E_1 = E_2, E_3 = E_4 (sin(eps_0) read as sin(eps_6)), E_5 = E_6, E_7 = E_8;
    # G = +eps_12 S on odd, -eps_12 S on even vertices
    hi = g * (1 + Delta)
    lo5 = g * (1 - Delta) * math.sin(e5) / e5
    lo6 = g * (1 - Delta) * math.sin(e6) * math.cos(e5) / e6
    Es = [np.diag([hi, hi]), np.diag([hi, lo6]), np.diag([lo5, hi]), np.diag([lo5, lo6])]
    As = [A_of(E, sgn * e12 * S2) for E in Es for sgn in (1.0, -1.0)]
    b = np.array([1 / p["Ixx"], 1 / p["Iyy"], 1.0, 1 / p["Izz"]])
    B = np.zeros((12, 4))
    B[8:, :] = np.diag(b)
    tau = g * ((1 + Delta) * math.cos(e5) * math.cos(e6) - 1)
    thrust = (tau ** 2 - q ** -0.5 - 1 / q) / (1 + q ** -0.5)
    dist = np.array(d["disturbance"], dtype=float)
    delta = q * dist @ dist
    sigma0 = np.array(d["sigma0"], dtype=float)
    psi = sigma0[7]
    R = np.array([[math.sin(psi), math.cos(psi)], [-math.cos(psi), math.sin(psi)]])
    T = np.eye(12)
    T[0:2, 0:2] = T[2:4, 2:4] = np.linalg.inv(R)
    w = (1 / (1 - delta)) ** R_WEIGHTS * (T @ sigma0)
    bounds = [(IDX[k], c[k]) for k in ("phi", "theta", "psi_dot")]
    return {"A": As, "B": B, "b": b, "H": np.diag(R_WEIGHTS), "bounds": bounds,
            "thrust": thrust, "w": w}


def check_design_P_form(m: dict, K: np.ndarray, P: np.ndarray, gamma: float) -> dict:
    """Every block in P form with numpy; returns the worst values for messages."""
    H, B = m["H"], m["B"]
    P = 0.5 * (P + P.T)
    worst_a = max(np.linalg.eigvalsh(P @ (A + B @ K) + (A + B @ K).T @ P
                                     + gamma * (P @ H + H @ P)).max() for A in m["A"])
    assert worst_a < 0, f"(a) fails in P form: max eig {worst_a:.3g}"
    assert np.linalg.eigvalsh(P @ H + H @ P).min() > 0, "(b) P H + H P is not > 0"
    assert np.linalg.eigvalsh(P).min() > 0, "(b) P is not > 0"
    X = np.linalg.inv(P)
    for j, eps in m["bounds"]:
        assert X[j, j] <= eps ** 2 * (1 + 1e-9), f"(c) e_{j}^T P^-1 e_{j} = {X[j, j]} > {eps ** 2}"
    k3 = K[2]
    assert k3 @ X @ k3 <= m["thrust"] * (1 + 1e-9), f"(e) {k3 @ X @ k3} > {m['thrust']}"
    w = m["w"]
    assert w @ P @ w <= 1 + 1e-9, f"(f) w^T P w = {w @ P @ w}"
    return {"worst_a": float(worst_a), "wPw": float(w @ P @ w)}


class IndependentSDP:
    """Feasibility of NOTES.md's (a), (b), (c), (e), (f) at a given gamma: maximise a
    common margin t of (a), (b) (the others are hard constraints); feasible iff
    t > 0 and numpy confirms (a) and (b).

    Scaling: only the inputs, Y = diag(Ixx, Iyy, 1, Izz) Y~ (B diag(Ixx, Iyy, 1, Izz)
    has an identity block), which leaves X and every block unchanged.
    (c) is written as its Schur complement e_j^T X e_j <= eps_j^2.
    """

    def __init__(self, m: dict) -> None:
        import cvxpy as cp

        self.m = m
        n = 12
        H = m["H"]
        self.Tin = np.diag(1 / m["b"])
        Bt = m["B"] @ self.Tin
        self.X = X = cp.Variable((n, n), symmetric=True)
        self.Yt = Yt = cp.Variable((4, n))
        self.t = t = cp.Variable()
        self.gamma = cp.Parameter(nonneg=True)
        I = np.eye(n)
        cons = []
        for A in m["A"]:
            M = A @ X + X @ A.T + Bt @ Yt + (Bt @ Yt).T + self.gamma * (X @ H + H @ X)
            cons.append(0.5 * (M + M.T) << -t * I)
        cons += [X @ H + H @ X >> t * I, X >> t * I]
        cons += [X[j, j] <= eps ** 2 for j, eps in m["bounds"]]
        v = cp.reshape(Yt[2, :], (n, 1), order="C")  # e3^T Y = Yt[2] (Tin[2, 2] = 1)
        cons.append(cp.bmat([[X, v], [v.T, np.array([[m["thrust"]]])]]) >> 0)
        w = m["w"]
        cons.append(cp.bmat([[np.ones((1, 1)), w[None, :]], [w[:, None], X]]) >> 0)
        cons += [t <= 1, t >= -1]
        self.problem = cp.Problem(cp.Maximize(t), cons)
        self.calls = 0

    def margin(self, gamma: float) -> tuple[bool, float]:
        import cvxpy as cp

        self.calls += 1
        self.gamma.value = gamma
        try:
            self.problem.solve(solver="CLARABEL")
        except cp.error.SolverError:
            return False, -1e-9
        if self.problem.status not in ("optimal", "optimal_inaccurate") or self.t.value is None:
            return False, -1e-9
        t = float(self.t.value)
        X = 0.5 * (self.X.value + self.X.value.T)
        Y = self.Tin @ self.Yt.value
        H, B = self.m["H"], self.m["B"]
        ok = t > 0 and np.linalg.eigvalsh(X @ H + H @ X).min() > 0 and all(
            np.linalg.eigvalsh(A @ X + X @ A.T + B @ Y + Y.T @ B.T
                               + gamma * (X @ H + H @ X)).max() < 0 for A in self.m["A"])
        return ok, (t if ok else min(t, -1e-9))

    def gamma_max(self, lo: float = 0.15, hi: float = 0.30, steps: int = 6) -> tuple[float, float]:
        """A bracket [lo, hi] of gamma_max by bisection (feasibility is monotone in gamma).

        Only midpoints are solved: if lo were infeasible or hi feasible, the
        bracket would collapse onto that end, which the caller's checks catch.
        """
        for _ in range(steps):
            g = 0.5 * (lo + hi)
            ok, _ = self.margin(g)
            lo, hi = (g, hi) if ok else (lo, g)
        return lo, hi


# -- the paper's spec through the CLI, once ----------------------------------------
@pytest.fixture(scope="module")
def paper_design(tmp_path_factory):
    out = tmp_path_factory.mktemp("design") / "paper.json"
    p = run_design("--spec", SPEC, "--json", "--out", out)
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout)
    return summary, json.loads(out.read_text())


@pytest.mark.slow
def test_paper_gamma_max_independent(paper_design):
    summary, _ = paper_design
    assert summary["feasible"] is True
    gmax = summary["gamma_max"]
    assert abs(gmax - 0.214) < 0.01 * 0.214, gmax
    sdp = IndependentSDP(model(paper_dict()))
    lo, hi = sdp.gamma_max()  # 6 steps: width 0.15 / 64 = 0.0023
    assert 0.15 < lo < hi < 0.30, (lo, hi)
    assert 0.97 * lo <= gmax <= 1.03 * hi, (
        f"qpid design gamma_max = {gmax:.5g}; independent SDP brackets [{lo:.5g}, {hi:.5g}] "
        f"({sdp.calls} solves)")
    print(f"gamma_max: qpid design {gmax:.5g}, independent SDP in [{lo:.5g}, {hi:.5g}]; "
          f"Clarabel wall time {summary['wall_time_s']:.1f} s")


@pytest.mark.slow
def test_paper_summary(paper_design):
    summary, _ = paper_design
    for key in ("feasible", "gamma", "gamma_max", "min_margin", "solver", "wall_time_s"):
        assert key in summary, key
    assert summary["feasible"] is True
    assert summary["solver"] == "clarabel"
    assert summary["min_margin"] > 0
    assert summary["wall_time_s"] > 0
    assert summary["gamma"] == pytest.approx((1 - BACKOFF) * summary["gamma_max"], rel=1e-12)
    assert all(b["held"] for b in summary["blocks"].values())


@pytest.mark.slow
def test_paper_design_json_independent_check(paper_design):
    summary, design = paper_design
    assert design["schema"] == "qpid.design/1"
    K, P, gamma = np.array(design["K"]), np.array(design["P"]), design["gamma"]
    assert K.shape == (4, 12) and P.shape == (12, 12)
    assert gamma == pytest.approx(summary["gamma"], rel=1e-12)
    m = model(paper_dict())
    np.testing.assert_allclose(design["input_scaling"], m["b"], rtol=1e-12)
    check_design_P_form(m, K, P, gamma)


@pytest.mark.slow
def test_other_airframe(tmp_path, paper_design):
    """A heavier airframe designs, and its gains pass the check with ITS B.

    The inertias enter only B's torque rows, which Y absorbs (B Y is unchanged
    under Y -> diag(I_new / I_old) Y) and the mass enters no block: the
    feasible set in X, hence gamma_max, is the paper airframe's.
    """
    from toolbox.cli import main

    spec = paper_dict()
    spec["params"].update(mass=2.0, Ixx=0.02, Iyy=0.021, Izz=0.04)
    path = write_spec(tmp_path / "heavy.toml", spec)
    out = tmp_path / "heavy.json"
    tol = 0.02
    res = CliRunner().invoke(main, ["design", "--spec", str(path), "--json", "--out", str(out),
                                    "--tol", str(tol)])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["feasible"] is True and summary["gamma_max"] > 0
    design = json.loads(out.read_text())
    m = model(spec)
    np.testing.assert_allclose(m["b"], [50.0, 1 / 0.021, 1.0, 25.0])
    np.testing.assert_allclose(design["input_scaling"], m["b"], rtol=1e-12)
    assert design["spec"]["params"]["mass"] == 2.0
    check_design_P_form(m, np.array(design["K"]), np.array(design["P"]), design["gamma"])
    g_paper = paper_design[0]["gamma_max"]
    assert abs(summary["gamma_max"] - g_paper) <= 2 * (tol + 1e-3) * g_paper, (
        f"other airframe gamma_max = {summary['gamma_max']:.5g}, paper {g_paper:.5g}")
    print(f"other airframe: gamma_max = {summary['gamma_max']:.5g} (paper {g_paper:.5g})")


# -- infeasible specs: a non-zero exit naming the culprit ------------------------------
def _mutate(data, section, **kw):
    data = json.loads(json.dumps(data))
    data[section].update(kw)
    return data


INFEASIBLE = {
    "thrust": (lambda d: _mutate(d, "design", Delta=0.34), ["thrust"]),
    "q": (lambda d: _mutate(d, "design", q=3.0), ["q"]),
    "cos": (lambda d: _mutate(d, "constraints", phi=1.0, theta=1.0), ["1/2"]),
    "sigma0": (lambda d: _mutate(d, "design",
                                 sigma0=[0.23, -0.22, 0, 0, 0.8, 0, 0.4, 0.15, 0, 0, 0, 0]),
               ["sigma0", "initial"]),
}


@pytest.mark.parametrize("case", sorted(INFEASIBLE))
def test_infeasible_spec_names_culprit(case, tmp_path):
    make, words = INFEASIBLE[case]
    path = write_spec(tmp_path / f"{case}.toml", make(paper_dict()))
    out = tmp_path / "never.json"
    p = run_design("--spec", path, "--json", "--out", out)
    assert p.returncode != 0
    assert not out.exists()
    doc = json.loads(p.stdout)
    assert doc["feasible"] is False
    err = " ".join(p.stderr.split())  # rich wraps long lines
    for text in (doc["error"], err):
        assert any(wd in text for wd in words), f"{case}: {words} not in {text!r}"
    if case == "q":
        assert "design.q" in doc["error"] and "< 1" in doc["error"]


# -- fuzz: invalid values, one key at a time, in-process --------------------------------
def _pool(rng):
    big = lambda: rng.uniform(1.01, 5.0)  # noqa: E731
    return [
        ("design", "q", -rng.uniform(0.01, 5.0)),
        ("design", "q", 0.0),
        ("design", "q", rng.uniform(2.3, 10.0)),           # q ||d||^2 >= 1
        ("design", "Delta", big()),
        ("design", "Delta", rng.uniform(0.0, 0.33)),        # below 1/cos^2(pi/6) - 1
        ("design", "Delta", float("nan")),
        ("params", "mass", float("nan")),
        ("params", "mass", -rng.uniform(0.1, 3.0)),
        ("params", "Ixx", float("inf")),
        ("params", "Izz", 0.0),
        ("design", "gama", 0.2),                            # unknown key
        ("params", "masss", 1.0),
        ("constraints", "z_dot", 1.0),
        ("design", "sigma0", [0.1] * rng.choice([0, 1, 5, 11, 13, 24])),
        ("design", "sigma0", [0.1] * 11 + [float("nan")]),
        ("design", "disturbance", [0.1, 0.1, 0.65]),
        ("design", "structure", "weird"),
        ("design", "solver", "mosek"),
        ("design", "backoff", rng.choice([1.0, -0.1, 2.0])),
        ("design", "kappa", -rng.uniform(0.01, 1.0)),
        ("design", "gamma", rng.choice(["min", "maximum", -0.2, 0.0])),
        ("design", "thrust", "yes"),
        ("design", "initial_condition", "outside"),
        ("constraints", "phi", rng.uniform(1.6, 3.0)),      # > pi/2
        ("constraints", "psi_dot", 0.0),
        ("controller", "gain", 1.0),                        # unknown section
    ]


FUZZ = random.Random(20240603).sample(_pool(random.Random(7)), 15)


@pytest.mark.parametrize("section,key,value", FUZZ,
                         ids=[f"{s}.{k}={v!r}"[:40] for s, k, v in FUZZ])
def test_fuzz_invalid_spec(section, key, value, tmp_path):
    from toolbox.cli import main

    data = paper_dict()
    data.setdefault(section, {})[key] = value
    path = write_spec(tmp_path / "bad.toml", data)
    out = tmp_path / "never.json"
    res = CliRunner().invoke(main, ["design", "--spec", str(path), "--json", "--out", str(out)])
    assert res.exit_code != 0, res.output
    assert not isinstance(res.exception, (AttributeError, KeyError, IndexError)), res.exception
    assert '"feasible": true' not in res.output
    for line in res.stdout.splitlines():
        if line.startswith("{"):
            assert json.loads(line)["feasible"] is False
    assert not out.exists()


def test_fuzz_syntax_error(tmp_path):
    from toolbox.cli import main

    path = tmp_path / "bad.toml"
    path.write_text(SPEC.read_text() + "\nq = = 2\n")
    out = tmp_path / "never.json"
    res = CliRunner().invoke(main, ["design", "--spec", str(path), "--json", "--out", str(out)])
    assert res.exit_code != 0 and not out.exists()
    assert "TOML" in res.output


# -- decoupled structure, Corollary 1 ---------------------------------------------------
@pytest.fixture(scope="module")
def spec():
    from toolbox.spec import load_spec
    return load_spec(SPEC)


@pytest.mark.slow
def test_decoupled_structure(spec, paper_design):
    from toolbox.synthesis import CHANNELS, synthesize

    res = synthesize(spec, structure="decoupled")
    K = res.K
    assert tuple(tuple(c) for c in CHANNELS) == tuple(PAPER_SPARSITY.values())
    scale = np.abs(K).max()
    for row, cols in PAPER_SPARSITY.items():
        off = [j for j in range(12) if j not in cols]
        assert np.abs(K[row, off]).max() <= 1e-9 * scale, (row, K[row])
        assert np.abs(K[row, list(cols)]).min() > 1e-9 * scale, (row, K[row])
    check_design_P_form(model(paper_dict()), K, res.P, res.gamma)
    full = paper_design[0]["gamma_max"]
    assert res.gamma_max <= full * (1 + 1e-3), (
        f"decoupled gamma_max = {res.gamma_max:.5g} > full gamma_max = {full:.5g}")
    print(f"gamma_max: decoupled {res.gamma_max:.5g}, full {full:.5g}")


@pytest.mark.slow
def test_kappa_shifts_gamma_max(spec, paper_design):
    from toolbox.synthesis import synthesize

    tol = 2e-2
    res = synthesize(spec, kappa=0.05, tol=tol)
    g0 = paper_design[0]["gamma_max"]  # kappa = 0, bisection tolerance 1e-3
    expected = g0 - 0.05
    assert abs(res.gamma_max - expected) <= 2 * (tol * res.gamma_max + 1e-3 * g0), (
        f"gamma_max(kappa=0.05) = {res.gamma_max:.5g}; gamma_max(0) - 0.05 = {expected:.5g}")
    # the design holds for gamma + kappa in (a): Corollary 1
    check_design_P_form(model(paper_dict()), res.K, res.P, res.gamma + 0.05)
    print(f"gamma_max: kappa=0 {g0:.5g}, kappa=0.05 {res.gamma_max:.5g}")


@pytest.mark.slow
def test_clarabel_and_scs_agree_on_gamma_max(spec, paper_design):
    """Issue 3: the two solvers' gamma_max (each the largest gamma numpy certifies at a
    point that solver returns) agree within 2 % on the paper spec (~30 s for SCS)."""
    from toolbox.synthesis import gamma_max_by_status

    gmax = paper_design[0]["gamma_max"]
    bracket = (0.95 * gmax, 1.05 * gmax)
    g_clarabel, _ = gamma_max_by_status(spec, "clarabel", bracket=bracket)
    g_scs, _ = gamma_max_by_status(spec, "scs", bracket=bracket)
    assert g_clarabel and g_scs
    assert abs(g_clarabel - g_scs) <= 0.02 * g_clarabel, (g_clarabel, g_scs)
    assert g_scs <= gmax * (1 + 1e-3)            # nobody certifies beyond the design's search
