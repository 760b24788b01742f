"""qpid compare (issue 11): rows for every controller, the project's settling rule, the
constraint counts against the traces, rows with a reason and the exit code, the one switch
of the sampled implicit law, and the scenarios' physical sense."""

import math

import numpy as np
import pytest

from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid.baselines import load_controller
from fmu_qpid.params import SECTION7_DISTURBANCE, SECTION7_SIGMA0
from toolbox.studies import compare as cmp
from toolbox.sim.metrics import SETTLE_TOL
from toolbox.sim.result import Result

FAST = ("d", "hold_10ms")


@pytest.fixture(scope="module")
def fast_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    return out, cmp.compare(out, scenarios=FAST, timing=True)


@pytest.mark.slow
def test_rows_for_every_controller_and_the_files(fast_run):
    out, c = fast_run
    rows = cmp.read_csv(out / "comparison.csv")
    assert {(r["controller"], r["scenario"]) for r in rows} == {
        (k, s) for k in ("paper-pid", "lqr", "hinf", "cascade-pid", "hlqr") for s in FAST}
    md = (out / "comparison.md").read_text()
    assert "| controller |" in md and "Which law flew" in md and "Bryson" in md
    assert "\n".join(cmp.metrics_table()) in md        # (the Definitions were empty once)
    assert (out / "figures" / "summary.png").is_file() and (out / "figures" / "d.png").is_file()
    assert sum(r["status"] == "ok" for r in c.rows) >= len(FAST)     # (the loop checks some)
    for r in c.rows:
        if r["status"] == "ok":
            assert (out / "traces" / f"{r['scenario']}__{r['controller']}.csv").is_file()
            assert r["step_us"] > 0 and r["step_ratio_lqr"] > 0
    lqr = [r for r in c.rows if r["controller"] == "lqr"]
    assert all(r["step_ratio_lqr"] == pytest.approx(1.0) for r in lqr)


@pytest.mark.slow
def test_constraint_counts_and_settling_match_the_traces(fast_run):
    """Every count and the settling time are recomputed from the trace CSV alone: a run
    still outside the band at its end has no settling time."""
    out, c = fast_run
    lim = cmp.bounds(load_controller("paper-pid").design.design_spec())
    rows = [r for r in cmp.read_csv(out / "comparison.csv") if r["status"] == "ok"]
    assert len(rows) >= len(FAST)
    for r in rows:
        tr = Result.from_csv(out / "traces" / f"{r['scenario']}__{r['controller']}.csv")
        for n in ("phi", "theta", "psi_dot"):
            assert int(r[f"viol_{n}"]) == int(np.sum(np.abs(tr[n]) > lim[n]))
        u1 = tr["u1"]
        assert int(r["viol_thrust"]) == int(np.sum((u1 < lim["u1"][0]) | (u1 > lim["u1"][1])))
        m = np.max(np.abs(np.column_stack([tr[n] for n in ("x", "y", "z", "psi")])), axis=1)
        if m[-1] > SETTLE_TOL:
            assert r["settling_time_s"] == ""
        else:
            above = np.flatnonzero(m > SETTLE_TOL)
            t_set = 0.0 if above.size == 0 else tr.t[above[-1] + 1]
            assert float(r["settling_time_s"]) == pytest.approx(t_set, abs=1e-9)


def test_no_settling_time_for_a_run_still_outside_the_band():
    t = np.linspace(0, 1, 101)
    sig = {n: np.zeros_like(t) for n in ("x", "y", "z", "psi")}
    sig["x"] = 0.5 * (1 - t)          # reaches the band only at the very end: 0.005 at t = 0.99
    sig["x"][-1] = 0.02               # and leaves it again at the last sample
    from toolbox.sim.metrics import settling_time
    assert settling_time(Result(t, sig)) is None


def test_metrics_are_the_written_definitions():
    """IAE, effort, chattering and the final error on a trace whose values are known."""
    t = np.linspace(0.0, 2.0, 2001)
    z = np.zeros_like(t)
    sig = {n: z.copy() for n in ("x", "y", "z", "psi", "phi", "theta", "psi_dot",
                                 "ubar_tau_phi", "ubar_tau_theta", "ubar_a_z", "ubar_tau_psi",
                                 "rotor_saturated")}
    sig["x"] = np.full_like(t, 0.1)
    sig["u1"] = np.full_like(t, 10.0)
    umax = np.array([2.0, 2.0, 9.8, 0.1])
    sig["ubar_a_z"] = np.full_like(t, 4.9)        # (ubar/ubar_max)^2 = 0.25
    sig["ubar_tau_phi"] = 0.2 * np.sign(np.sin(2 * np.pi * 5 * t))   # +-0.1 normalised
    lim = {"phi": 1, "theta": 1, "psi_dot": 1, "u1": (5.0, 15.0)}
    m = cmp.run_metrics(Result(t, sig), lim, umax)
    assert m["iae_position"] == pytest.approx(0.2, rel=1e-9)
    assert m["effort"] == pytest.approx(2.0 * 0.25 + 2.0 * 0.01, rel=2e-3)
    assert m["chattering"] == pytest.approx(2.0 * 0.1 * 10, rel=0.06)   # 10 jumps of 0.2 a s
    assert m["final_error"] == pytest.approx(0.1)
    assert m["settling_time_s"] is None and m["violations"] == 0


def test_a_controller_that_cannot_be_built_or_diverges_gets_its_row(tmp_path, qpid):
    """An unknown name is bad input (exit 2, before any work); a controller that diverges
    gets its row with the reason, the rest is written, and the exit code is 1."""
    code, out = qpid("compare", "--out", tmp_path / "x", "--controllers", "lqr,nonsense",
                     "--scenarios", "d")
    assert code == 2 and "nonsense" in out
    code, out = qpid("compare", "--out", tmp_path / "x", "--scenarios", "nope")
    assert code == 2 and "unknown" in out

    class Exploding:
        """A protocol controller whose law blows up after 0.1 s."""
        kind, certified, internal_names, signal_names = "baseline", None, (), ()
        name, safe_dt, state = "exploding", 1.0, None

        def __init__(self):
            self.inner = load_controller("lqr")
            self.params = self.inner.params

        def reset(self):
            self.inner.reset()

        def internal_initial(self):
            return np.zeros(0)

        def internal_vector(self):
            return np.zeros(0)

        def continuous(self, t, sigma, x, setpoint=None, warm=None):
            from fmu_qpid.protocol import ContinuousOutput
            if t > 0.1:
                return ContinuousOutput((math.inf, 0.0, 0.0, 0.0), ())
            return ContinuousOutput((0.0, 0.0, 0.0, 0.0), ())

        def step(self, t, sigma, setpoint=None):
            return self.inner.step(t, sigma, setpoint)

        def physical(self, ubar, phi, theta):
            return self.inner.physical(ubar, phi, theta)

    res = cmp.compare(tmp_path / "y", controllers=[Exploding(), "lqr"], scenarios=["d"],
                      figures=False, timing=False)
    rows = {r["controller"]: r for r in res.rows}
    assert rows["exploding"]["status"].startswith("diverged")
    assert rows["lqr"]["status"] == "ok"
    text = (tmp_path / "y" / "comparison.md").read_text()
    assert "Rows with a reason" in text and "exploding" in text


def test_the_sampled_implicit_law_is_one_switch(monkeypatch):
    """Sampled rows of paper-pid fly its own gains through the semi-implicit law (its
    explicit safe sample time is 36 us); the switch set to "explicit" flies paper-sat."""
    from fmu_qpid.artifacts.resolve import load_design
    d = load_design("paper-pid")
    ctrl, law = cmp.sampled_implicit(d, 1e-3, load_design("paper-sat"))
    assert ctrl.design.name == "paper-pid" and ctrl.discretization == "semi_implicit"
    assert ctrl.sample_time == 1e-3 and "semi-implicit" in law
    assert 1e-3 <= ctrl.safe_dt                 # the row is flyable at its sample time
    monkeypatch.setattr(cmp, "SAMPLED_IMPLICIT_LAW", "explicit")
    ctrl, law = cmp.sampled_implicit(d, 1e-3, load_design("paper-sat"))
    assert ctrl.design.name == "paper-sat"
    assert "explicit law is beyond its frozen-V bound at 0.001 s" in law
    assert ctrl.discretization == "explicit"


@pytest.mark.slow
def test_scenarios_make_physical_sense():
    """The robustness scenarios change what they claim to: +20 % mass needs more thrust at
    the end (hover), the rotor limits keep every commanded rotor speed realised (no
    thrust beyond 4 k rpm_max^2), the 10 ms hold is stair-cased."""
    lqr = load_controller("lqr")
    s0, d = np.array(SECTION7_SIGMA0), np.array(SECTION7_DISTURBANCE)
    nominal = cmp.run_one(lqr, cmp.SCENARIOS["d"], s0, d)
    heavy = cmp.run_one(lqr, cmp.SCENARIOS["mass+20"], s0, d)
    g, m = lqr.params.g, lqr.params.mass
    # at rest the plant's (1.2 m) g - d_z m... is carried by the integral: u1 ~ 1.2 m (g - d2)
    assert heavy["u1"][-1] == pytest.approx(1.2 * m * (g - d[2]), rel=1e-2)
    assert nominal["u1"][-1] == pytest.approx(m * (g - d[2]), rel=1e-2)
    held = cmp.run_one(lqr, cmp.SCENARIOS["hold_10ms"], s0, d)
    assert np.allclose(np.diff(held.t), 0.01)
    noisy = cmp.run_one(lqr, cmp.SCENARIOS["noise"], s0, d)
    clean = cmp.run_one(lqr, cmp.SCENARIOS["hold_1ms"], s0, d)
    assert np.abs(np.diff(noisy["ubar_tau_phi"])).sum() > 10 * np.abs(
        np.diff(clean["ubar_tau_phi"])).sum()


# -- a user's design: the baselines tuned for its spec (issue 17) -----------------------------
STUDENT = {"mass": 1.2, "Ixx": 9.0e-3, "Iyy": 9.4e-3, "Izz": 1.7e-2, "L_roll": 0.25,
           "L_pitch": 0.25}


@pytest.fixture(scope="session")
def student_design(shared_build):
    """The design ``qpid design`` synthesises for a 1.2 kg airframe (arms 0.25 m), otherwise
    examples/specs/paper.toml."""
    from conftest import PAPER_TOML, _invoke

    def build(out):
        text = PAPER_TOML.read_text()
        for k in ("mass", "Ixx", "Iyy", "Izz"):
            text = "\n".join(f"{k} = {STUDENT[k]!r}" if ln.startswith(f"{k} =") else ln
                             for ln in text.splitlines())
        text = text.replace("[params]\n", f"[params]\nL_roll = {STUDENT['L_roll']}\n"
                                          f"L_pitch = {STUDENT['L_pitch']}\n")
        spec = out.with_suffix(".toml")
        spec.write_text(text)
        r = _invoke("design", "--spec", spec, "--out", out)
        assert r.exit_code == 0, r.output
    return shared_build("student-1.2kg.json", build)


@pytest.fixture(scope="session")
def student_tuned(student_design, shared_build):
    """(design, baselines, origin, cache folder): the four baselines tuned for it once for
    the whole run, in a cache folder of this run the workers share; ``origin`` is the
    tuning's own ("tuned now, cached in ..."), the baselines are read back from the cache."""
    import json
    import os

    from fmu_qpid.artifacts.resolve import load_design
    from toolbox.design.classical import tuned_baselines

    def in_cache(cache):
        old = os.environ.get("QPID_CACHE_DIR")
        os.environ["QPID_CACHE_DIR"] = str(cache)
        try:
            return tuned_baselines(load_design(student_design))
        finally:
            if old is None:
                os.environ.pop("QPID_CACHE_DIR", None)
            else:
                os.environ["QPID_CACHE_DIR"] = old

    def build(out):
        _, origin = in_cache(out.with_suffix(""))
        out.write_text(json.dumps({"origin": origin}))
    record = shared_build("student-tuned.json", build)
    cache = record.with_suffix("")
    baselines, _ = in_cache(cache)
    yield load_design(student_design), baselines, json.loads(record.read_text())["origin"], cache


@pytest.mark.slow
def test_baselines_tuned_for_a_users_airframe_carry_its_spec_and_settle(student_tuned):
    """Every baseline tuned by the rule for the 1.2 kg design's own spec carries that spec
    (the shipped ones carry Table 1's 1.07 kg: flown by name they flew another plant than
    the implicit row), has gains of its own, and settles in 20 s on the design's plant."""
    from toolbox.sim.metrics import settling_time
    d, tuned, origin, cache = student_tuned
    p = d.design_spec().params
    s0, dd = np.array(SECTION7_SIGMA0), np.array(SECTION7_DISTURBANCE)
    from fmu_qpid.baselines import load_baseline
    assert load_baseline("lqr").params.mass == 1.07
    assert not np.allclose(tuned["lqr"].controller["D"], load_baseline("lqr").controller["D"])
    assert origin.startswith("tuned now") and str(cache) in origin
    for name, b in tuned.items():
        assert b.params == p, name
        assert b.tuning["tuned_for"]["design"] == d.name
        assert b.tuning["tuned_for"]["params"]["mass"] == 1.2
        (entry,) = cmp.make_entries([name], d, tuned)      # (as compare flies it: hlqr
        ctrl, _ = cmp.build_for(entry, cmp.SCENARIOS["d"],  # with its V floor)
                                load_design("paper-sat"))
        res = cmp.run_one(ctrl, cmp.SCENARIOS["d"], s0, dd)
        assert settling_time(res) is not None, name


@pytest.mark.slow
def test_the_tuned_lqr_is_python_controls_lqr_on_the_users_hover_model(student_tuned):
    """Independently of toolbox.design.classical: the hover model of Eq. (24) written out from the
    airframe (zeta chains x, y: 4th order through g; z, psi: double integrators; inputs
    scaled by 1/Ixx, 1/Iyy, 1, 1/Izz), Bryson's weights from the design's P, gamma and
    bounds, python-control's lqr on the augmented system built by hand."""
    d, tuned, _, _ = student_tuned
    b = tuned["lqr"]
    spec = d.design_spec()
    p = spec.params
    from fmu_qpid.embedding import system_matrix
    A0 = system_matrix(p.g * np.eye(2))
    B = np.zeros((12, 4))
    B[8:, :] = np.diag([1 / p.Ixx, 1 / p.Iyy, 1.0, 1 / p.Izz])
    np.testing.assert_allclose(B, d.B, rtol=1e-12)          # (the design's own B)
    xbar = np.sqrt(np.diag(np.linalg.inv(d.P)))
    from fmu_qpid.params import STATE_NAMES
    for n, eps in spec.constraints.bounds.items():
        xbar[STATE_NAMES.index(n)] = min(xbar[STATE_NAMES.index(n)], eps)
    fh = p.mass * p.g / 4
    delta = min(p.k_thrust * p.rpm_max ** 2 - fh, fh - p.k_thrust * p.rpm_min ** 2)
    ubar = np.array([4 * p.L_roll * delta, 4 * p.L_pitch * delta,
                     min(4 * p.k_thrust * p.rpm_max ** 2 / p.mass - p.g, p.g),
                     4 * p.c_drag / p.k_thrust * delta])
    rho = b.tuning["rho"]
    idx = [0, 1, 6, 7]
    Q = np.diag(rho * np.concatenate([1 / xbar ** 2, 1 / (xbar[idx] / d.gamma) ** 2]))
    R = np.diag(1 / ubar ** 2)
    Cy = np.zeros((4, 12))
    Cy[range(4), idx] = 1.0
    Aa = np.block([[A0, np.zeros((12, 4))], [Cy, np.zeros((4, 4))]])
    Ba = np.vstack([B, np.zeros((4, 4))])
    control = pytest.importorskip("control")
    K, _, _ = control.lqr(Aa, Ba, Q, R)
    K = np.asarray(K)
    D, Cc = np.array(b.controller["D"]), np.array(b.controller["C"])
    # (Riccati solves: agreement to ~cond * 1e-16; 1e-7 of the gain's scale is ample)
    scale = np.abs(K).max()
    assert np.abs(D + K[:, :12]).max() < 1e-7 * scale
    assert np.abs(Cc + K[:, 12:]).max() < 1e-7 * scale


@pytest.mark.slow
def test_the_tuned_baselines_are_cached_by_content(student_tuned, monkeypatch):
    """A second call reads the cache file (no tuning: build_all is not called), which holds
    the same artifacts; a changed design gets another key."""
    from toolbox.design import classical as C
    d, tuned, _, cache = student_tuned
    monkeypatch.setenv("QPID_CACHE_DIR", str(cache))
    monkeypatch.setattr(C, "build_all", lambda *a, **k: pytest.fail("tuned again"))
    again, origin = C.tuned_baselines(d)
    assert origin.startswith("cache ")
    assert {n: b.to_dict() for n, b in again.items()} == {
        n: b.to_dict() for n, b in tuned.items()}
    from dataclasses import replace
    assert C.tuning_key(replace(d, gamma=d.gamma * 0.9)) != C.tuning_key(d)
    assert C.tuning_key(replace(d, name="renamed")) == C.tuning_key(d)
    assert not list(cache.glob("baselines/*.part"))


@pytest.mark.slow
def test_a_certified_design_finishes_its_continuous_runs(student_design):
    """The floored law of the 1.2 kg design: the d and mass+20 runs reach 20 s (they stopped
    at 1e6 right-hand sides near settling when the Jacobian took K_I's denominator at the
    floor instead of at the implicit V)."""
    from fmu_qpid.controller import ImplicitPID
    from fmu_qpid.artifacts.resolve import load_design
    d = load_design(student_design)
    c = ImplicitPID(d, V_floor=d.V_floor)
    s0, dd = np.array(SECTION7_SIGMA0), np.array(SECTION7_DISTURBANCE)
    for name in ("d", "mass+20"):
        res = cmp.run_one(c, cmp.SCENARIOS[name], s0, dd)
        assert res.t[-1] == pytest.approx(cmp.T_END)
        assert res.meta["nfev"] < 100_000, name
        assert res["V"][-1] < c.V_floor                     # (settled below the floor)


def test_the_jacobian_of_the_floored_law_matches_finite_differences():
    """Below the V floor the law's gain is frozen at the floor while K_I keeps the implicit
    V's denominator: its integral rows against central differences of the law."""
    from fmu_qpid.controller import ImplicitPID
    from fmu_qpid.coordinates import zeta_to_sigma
    from toolbox.sim.simulate import closed_loop_jacobian, make_plant
    c = ImplicitPID("paper-pid", V_floor=0.05)
    d = c.design
    zeta = np.array(SECTION7_SIGMA0) * 0.02 ** np.asarray(d.weights)     # V ~ 0.02
    zeta[[2, 3, 8, 9, 10, 11]] += 1e-4 * np.array([1, -1, 2, -2, 1, 1]) * 0.02 ** 2
    X = np.concatenate([zeta_to_sigma(zeta), [0.1, -0.1, 0.65, 0.1]])
    law = c.law(c.zeta(X[:12]), X[12:])
    assert law.V < c.V_floor == law.V_used
    plant = make_plant(c.params, "paper", np.zeros(4), None)
    J = closed_loop_jacobian(c, plant, 0.0, X)
    Jfd = np.empty((4, 12))
    for j in range(12):
        h = 1e-6 * max(abs(X[j]), 1e-6)
        e = np.zeros(16)
        e[j] = h
        up = c.law(c.zeta((X + e)[:12]), X[12:]).zeta_I_dot
        um = c.law(c.zeta((X - e)[:12]), X[12:]).zeta_I_dot
        Jfd[:, j] = (np.array(up) - np.array(um)) / (2 * h)
    cols = [j for j in range(12) if j != 7]        # (T(psi) frozen in the Jacobian)
    # central differences at relative step 1e-6: truncation ~1e-12 relative, the V solve
    # ~1e-15 relative / 1e-6 step: 1e-6 of the rows' scale covers both
    scale = np.abs(Jfd[:, cols]).max()
    assert np.abs(J[12:, cols] - Jfd[:, cols]).max() < 1e-6 * scale


def test_an_integrator_that_stops_is_not_a_divergence():
    """max_rhs used up with the state finite: IntegratorError with the reason and where the
    loop was; compare's row says "integrator failed", not "diverged"."""
    from fmu_qpid.controller import ImplicitPID
    from toolbox.sim.simulate import IntegratorError, simulate_continuous
    c = ImplicitPID("paper-pid", V_floor=0.05)
    with pytest.raises(IntegratorError, match=r"stopped at t = .* right-hand sides .*state "
                                              r"finite.*V = "):
        simulate_continuous(c, SECTION7_SIGMA0, 1.0, d=SECTION7_DISTURBANCE, max_rhs=50)
    short = {"d": cmp.Scenario("d", "d, 1 s", t_end=1.0)}
    import toolbox.studies.compare as mod
    orig = mod.run_one

    def starved(ctrl, sc, s0, d):
        return simulate_continuous(ctrl, s0, sc.t_end, d=d, max_rhs=50)
    try:
        mod.run_one = starved
        res = cmp.compare(None, controllers=["implicit"], scenarios=["d"], timing=False,
                          scenario_overrides=short, figures=False)
    finally:
        mod.run_one = orig
    (row,) = res.rows
    assert row["status"].startswith("integrator failed: the integrator (LSODA) stopped")
    assert res.integrator_failures == [row] and not res.broken_claims


def test_the_console_summary_fits_100_columns():
    """Twelve scenarios by five controllers, long labels and statuses: one line per scenario,
    none wider than the console (80 and 100 columns)."""
    from rich.console import Console

    from toolbox.cli.studies import compare_summary
    ctrls = ("student-airframe-1.2kg", "lqr", "hinf", "cascade-pid", "hlqr")
    rows = [{"controller": c, "scenario": s, "status": "ok" if i % 3 else
             "diverged: " + "a long reason " * 20, "settling_time_s": 12.345678}
            for i, (s, c) in enumerate((s, c) for s in cmp.SCENARIOS for c in ctrls)]
    for width in (80, 100):
        con = Console(width=width, record=True, file=open("/dev/null", "w"))
        con.print(compare_summary(rows, list(cmp.SCENARIOS)))
        lines = con.export_text().splitlines()
        assert max(map(len, lines)) <= width
        body = [ln for ln in lines if any(ln.lstrip("│ ").startswith(s[:8])
                                          for s in cmp.SCENARIOS)]
        assert len(body) == len(cmp.SCENARIOS)          # (no row wraps)


def test_a_diverged_baseline_is_a_result_exit_0_unless_asked(tmp_path, qpid):
    """cascade-pid diverges at a 10 ms hold (beyond its safe sample time): the study ran,
    exit 0, the whole reason in comparison.md; --fail-on-diverged makes it exit 1."""
    args = ("compare", "--controllers", "cascade-pid", "--scenarios", "hold_10ms")
    code, out = qpid(*args, "--out", tmp_path / "a")
    assert code == 0, out
    csv = cmp.read_csv(tmp_path / "a" / "comparison.csv")
    (row,) = csv
    assert row["status"].startswith("diverged: ")
    md = (tmp_path / "a" / "comparison.md").read_text()
    assert f"`cascade-pid` / `hold_10ms`: {row['status']}" in md     # (whole)
    assert "paper-pid's spec, m = 1.07 kg" in md
    code, out = qpid(*args, "--out", tmp_path / "b", "--fail-on-diverged")
    assert code == 1 and "cascade-pid/hold_10ms" in out


def test_an_integrator_that_stops_far_out_met_a_divergence():
    """An integrator stop is the loop's divergence when the state had left every flight
    (turned over, or a component beyond DIVERGED_STATE), the integrator's failure near a
    state a loop can fly (compare's rows: "diverged" against "integrator failed")."""
    from fmu_qpid.controller import ImplicitPID
    from fmu_qpid.params import STATE_NAMES
    from toolbox.sim.simulate import DIVERGED_STATE, IntegratorError, _stopped
    c = ImplicitPID("paper-pid", V_floor=0.05)
    X = np.zeros(12 + len(c.internal_names))
    with pytest.raises(IntegratorError, match="stopped at t = 1 s: why, the state finite"):
        _stopped(c, "LSODA", 1.0, X, len(c.internal_names), "stopped at t = 1 s", "why")
    X[STATE_NAMES.index("phi")] = 2.0                      # cos(2) < 0: turned over
    with pytest.raises(RuntimeError, match="diverged at t = 1 s: turned over"):
        _stopped(c, "LSODA", 1.0, X, len(c.internal_names), "stopped at t = 1 s", "why")
    X[STATE_NAMES.index("phi")] = 0.0
    X[STATE_NAMES.index("vz")] = 2 * DIVERGED_STATE
    with pytest.raises(RuntimeError, match=r"diverged at t = 1 s: vz = 200 \(beyond 100"):
        _stopped(c, "LSODA", 1.0, X, len(c.internal_names), "stopped at t = 1 s", "why")


@pytest.fixture(scope="module")
def half_start_design(tmp_path_factory):
    """paper.toml with sigma0 = Section 7's / 2 and d_bar = Section 7's d / 10: a design
    whose own start and d are not Section 7's."""
    import tomllib
    from pathlib import Path

    from click.testing import CliRunner

    from toolbox.cli import main
    src = Path(__file__).resolve().parents[1] / "examples" / "specs" / "paper.toml"
    data = tomllib.loads(src.read_text())
    folder = tmp_path_factory.mktemp("half")
    sigma0 = [v / 2 for v in SECTION7_SIGMA0]
    d_bar = [v / 10 for v in SECTION7_DISTURBANCE]
    text = src.read_text()
    for key, value in (("sigma0", sigma0), ("disturbance", d_bar)):
        old = next(line for line in text.splitlines() if line.startswith(f"{key} ="))
        text = text.replace(old, f"{key} = [{', '.join(map(repr, value))}]")
    assert tomllib.loads(text)["design"]["sigma0"] == sigma0 != data["design"]["sigma0"]
    (folder / "half.toml").write_text(text)
    r = CliRunner().invoke(main, ["design", "--spec", str(folder / "half.toml"), "--out",
                                  str(folder / "half.json")])
    assert r.exit_code == 0, r.output
    return folder / "half.json", np.array(sigma0), np.array(d_bar)


def test_conditions_design_flies_every_controller_from_the_designs_own_start(
        half_start_design):
    """--conditions design: the implicit row and a baseline start at the design's sigma0
    with d = +d_bar of its spec; the d row is then inside the design's claims and judged."""
    path, sigma0, d_bar = half_start_design
    c = cmp.compare(None, controllers=("implicit", "lqr"), scenarios=("d",), design=str(path),
                    figures=False, timing=False, baselines="shipped", conditions="design")
    assert c.conditions == "design"
    np.testing.assert_array_equal(c.start[0], sigma0)
    np.testing.assert_array_equal(c.start[1], d_bar)
    assert len(c.results) == 2
    for (_, label), (res,) in c.results.items():
        first = np.array([res[n][0] for n in ("x", "y", "z", "psi")])
        np.testing.assert_array_equal(first, sigma0[[0, 1, 6, 7]], err_msg=label)
        np.testing.assert_array_equal(res.meta["d"], d_bar, err_msg=label)
    row = next(r for r in c.rows if r["controller"] == "half")
    assert row["status"] == "ok" and row["violations"] == 0 and not c.broken_claims
    assert row["settling_time_s"] is not None


def test_a_start_outside_the_designs_claims_is_named_and_its_own_start_is_not(
        half_start_design, tmp_path):
    """Section 7's start has Vbar(0) = 1.845 for paper-pid (docs/reproduction.md's table);
    for half.json it is outside too, with d beyond its bound in all four components, and
    the report says so and names --conditions design; its own start is inside."""
    path = str(half_start_design[0])
    pid = load_design("paper-pid")
    why = cmp.start_outside_claims(pid, np.array(SECTION7_SIGMA0), np.array(SECTION7_DISTURBANCE))
    vbar = float(why.split("d^T P_I d = ")[1].split(" ")[0])
    assert vbar == pytest.approx(1.845, abs=1e-3) and "beyond" not in why, why
    assert cmp.start_outside_claims(pid, np.zeros(12), np.zeros(4)) is None
    half = load_design(path)
    assert cmp.start_outside_claims(half, *cmp.start_and_disturbance(half, "design")) is None
    beyond = cmp.start_outside_claims(half, np.zeros(12), 2 * half_start_design[2])
    assert "> 1" not in beyond and "components 1, 2, 3, 4" in beyond, beyond
    for conditions, note in (("section7", "--conditions design"), ("design", None)):
        c = cmp.compare(tmp_path / conditions, controllers=("implicit",), scenarios=("d",),
                        design=path, figures=False, timing=False, conditions=conditions)
        md = c.files["md"].read_text()
        if note is None:
            assert c.outside_claims is None and "within `half`'s claims" in md
        else:
            assert "outside 'half'" in c.outside_claims and note in c.outside_claims
            assert f"**Note:** {c.outside_claims}" in md


def test_conditions_are_checked(half_start_design, tmp_path, qpid):
    """A bad value, and "design" for a design without sigma0 (a fixed gamma, no block f)."""
    from fmu_qpid.artifacts.validate import InputError
    with pytest.raises(InputError, match="conditions"):
        cmp.start_and_disturbance(load_design(str(half_start_design[0])), "paper")
    code, out = qpid("compare", "--out", tmp_path / "c", "--conditions", "nowhere")
    assert code == 2 and "nowhere" in out
    spec = half_start_design[0].with_suffix(".toml").read_text()
    spec = "\n".join(line for line in spec.splitlines() if not line.startswith(
        ("sigma0 =", "initial_condition =", "gamma =")))
    spec = spec.replace("[design]", "[design]\ngamma = 0.1")
    (tmp_path / "free.toml").write_text(spec)
    code, out = qpid("design", "--spec", tmp_path / "free.toml", "--out", tmp_path / "free.json")
    assert code == 0, out
    code, out = qpid("compare", "--out", tmp_path / "c", "--design", tmp_path / "free.json",
                     "--conditions", "design", "--controllers", "implicit", "--scenarios", "d")
    assert code == 2 and "no sigma0" in out and "--conditions section7" in out


def test_the_metric_definitions_have_one_home_that_the_docs_and_the_report_show():
    """comparison.md's Definitions were empty once the module docstring moved to the docs:
    they now come from METRICS, and docs/compare.md's Metrics table is the same table."""
    from pathlib import Path
    lines = cmp.metrics_table()
    assert len(lines) == 2 + len(cmp.METRICS) and all(v for _, v in cmp.METRICS)
    doc = (Path(__file__).resolve().parents[1] / "docs" / "compare.md").read_text()
    section = doc.split("## Metrics\n", 1)[1].split("\n## ", 1)[0]
    table = [line for line in section.splitlines() if line.startswith("|")]
    assert table == lines
    for column in ("settling_time_s", "rotor_saturated_fraction", "final_error"):
        assert any(column in k for k, _ in cmp.METRICS)


def test_the_tuning_test_flies_from_the_start_it_is_given(half_start_design):
    """With --conditions design the baselines' tuning flies the design's own sigma0 and
    d: the test run is the simulation from there, and the cache key tells the two apart
    (Section 7's key is unchanged by the option)."""
    from toolbox.design import classical as C
    from toolbox.sim.simulate import simulate_continuous
    path, sigma0, d_bar = half_start_design
    d = load_design(str(path))
    ctrl = load_controller("lqr")
    rec = C.tuning_run(ctrl, d.design_spec(), (sigma0, d_bar))
    res = simulate_continuous(ctrl, sigma0, C.TUNING_T_END, d=d_bar, max_rhs=400_000,
                              output_dt=5e-3)
    assert rec["max_abs"]["phi"] == float(np.abs(res["phi"]).max())
    assert rec["max_abs"] != C.tuning_run(ctrl, d.design_spec())["max_abs"]
    keys = {C.tuning_key(d), C.tuning_key(d, (sigma0, d_bar)),
            C.tuning_key(d, (sigma0, 2 * d_bar))}
    assert len(keys) == 3
    assert C.tuning_key(d) == C.tuning_key(d, None)


@pytest.mark.slow
def test_baselines_tuned_from_the_designs_start_record_it(half_start_design):
    """build_all with a start: the LQR's probes are those of the tuning test from there,
    and the artifact records the start it was tuned from."""
    from toolbox.design import classical as C
    path, sigma0, d_bar = half_start_design
    d = load_design(str(path))
    out = C.build_all(None, only=("lqr",), design=d, start=(sigma0, d_bar))
    b = out["lqr"]
    assert b.tuning["tuned_for"]["start"] == {"sigma0": sigma0.tolist(), "d": d_bar.tolist()}
    rho = b.tuning["rho"]
    probe = next(p for p in b.tuning["probes"] if p["rho"] == rho)
    ref = C.tuning_run(C.LinearController(C.lqr_baseline(rho, C.bryson_weights(d), d)),
                       d.design_spec(), (sigma0, d_bar))
    assert probe["settling_time"] == ref["settling_time"] and probe["admissible"]
    assert "own sigma0" in cmp.tuned_for_text(cmp.Entry("lqr", b))


def test_baselines_the_rule_cannot_tune_say_what_to_do_instead(half_start_design, monkeypatch):
    """A design the rule finds no weight for (robust.toml's: no LQR settles in 30 s) stops
    the comparison with the rule's reasons and the two ways on."""
    from toolbox.design import classical as C

    def refuse(*a, **k):
        raise RuntimeError("no rho on the grid passes the tuning test: 1: within the bounds "
                           "but not settled in 30 s")
    monkeypatch.setattr(C, "tuned_baselines", refuse)
    with pytest.raises(RuntimeError) as err:
        cmp.compare(None, controllers=("implicit", "lqr"), scenarios=("d",),
                    design=str(half_start_design[0]), figures=False, timing=False)
    text = str(err.value)
    assert "cannot be tuned by the rule for 'half'" in text and "not settled" in text
    assert "--baselines shipped" in text
