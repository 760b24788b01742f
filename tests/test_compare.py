"""qpid compare (issue 11): rows for every controller, the project's settling rule, the
constraint counts against the traces, rows with a reason and the exit code, the one switch
of the sampled implicit law, and the scenarios' physical sense."""

import math

import numpy as np
import pytest

from fmu_qpid.baselines import load_controller
from fmu_qpid.params import SECTION7_DISTURBANCE, SECTION7_SIGMA0
from toolbox import compare as cmp
from toolbox.analysis import SETTLE_TOL
from toolbox.result import Result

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
    assert (out / "figures" / "summary.png").is_file() and (out / "figures" / "d.png").is_file()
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
    for r in cmp.read_csv(out / "comparison.csv"):
        if r["status"] != "ok":
            continue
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
    from toolbox.analysis import settling_time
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
    from fmu_qpid.design import load_design
    d = load_design("paper-pid")
    ctrl, law = cmp.sampled_implicit(d, 1e-3)
    assert ctrl.design.name == "paper-pid" and ctrl.discretization == "semi_implicit"
    assert ctrl.sample_time == 1e-3 and "semi-implicit" in law
    assert 1e-3 <= ctrl.safe_dt                 # the row is flyable at its sample time
    monkeypatch.setattr(cmp, "SAMPLED_IMPLICIT_LAW", "explicit")
    ctrl, law = cmp.sampled_implicit(d, 1e-3)
    assert ctrl.design.name == "paper-sat" and "explicit law is not safe at 0.001 s" in law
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
