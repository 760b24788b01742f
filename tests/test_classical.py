"""Classical baselines (issue 11): the LQR against python-control and an independent
Riccati solve, the Tustin runtime against scipy's bilinear discretisation, the protocol
in the simulators, the shipped artifacts against their rule, the H-infinity child process,
the cascade's structure, the homogenised LQR's certificate, and a baseline FMU."""

import json
import math

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from fmu_qpid.baselines import (
    BASELINE_NAMES,
    Baseline,
    CascadePID,
    LinearController,
    builtin_names,
    load_baseline,
    load_controller,
)
from fmu_qpid.controller import ImplicitPID
from fmu_qpid.coordinates import zeta_to_sigma
from fmu_qpid.params import SECTION7_DISTURBANCE, SECTION7_SIGMA0
from fmu_qpid.protocol import is_controller
from fmu_qpid.artifacts.validate import InputError
from toolbox.design import classical as C
from toolbox.sim.simulate import simulate_continuous, simulate_sampled

control = pytest.importorskip("control")


def _lqr_closed_loop(b: Baseline) -> np.ndarray:
    """The augmented hover loop [zeta; int C_y zeta] of the stored LTI controller."""
    A0, B = C.hover_model()
    c = b.controller
    Ac, Bc, Cc, Dc = (np.array(c[k]) for k in ("A", "B", "C", "D"))
    return np.block([[A0 + B @ Dc, B @ Cc], [Bc, Ac]])


def test_lqr_closed_loop_eigenvalues_equal_python_controls():
    """The shipped LQR's augmented closed loop A0 - B K has python-control's eigenvalues E
    (control.lqr at the stored rho), and K equals an independent scipy Riccati solve."""
    b = load_baseline("lqr")
    rho = b.tuning["rho"]
    g = C.lqr_gains(rho)
    ours = np.sort_complex(np.linalg.eigvals(_lqr_closed_loop(b)))
    theirs = np.sort_complex(np.asarray(g["E"]))
    np.testing.assert_allclose(ours, theirs, rtol=1e-6, atol=1e-9)
    # independent: scipy's CARE on the augmented pair
    A0, B = C.hover_model()
    Cy = C.integral_selector()
    Aa = np.block([[A0, np.zeros((12, 4))], [Cy, np.zeros((4, 4))]])
    Ba = np.vstack([B, np.zeros((4, 4))])
    S = scipy.linalg.solve_continuous_are(Aa, Ba, g["Q"], g["R"])
    K = np.linalg.solve(g["R"], Ba.T @ S)
    np.testing.assert_allclose(np.hstack([g["K_x"], g["K_I"]]), K, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(np.array(b.controller["D"]), -K[:, :12], rtol=1e-6, atol=1e-9)
    assert ours.real.max() < 0


def test_runtime_linearisation_has_the_lqr_eigenvalues():
    """End to end: the runtime law on the nonlinear plant of Eq. (17), linearised at hover by
    finite differences, has python-control's closed-loop eigenvalues (signs, coordinates,
    B's scaling and the thrust conversion all agree)."""
    b = load_baseline("lqr")
    ctrl = LinearController(b)
    from toolbox.sim.simulate import make_plant
    plant = make_plant(ctrl.params, "paper", np.zeros(4), None)
    n = 16
    X0 = np.zeros(n)

    def f(X):
        s = zeta_to_sigma(X[:12])
        out = ctrl.continuous(0.0, s, X[12:])
        ds = plant(0.0, s, np.asarray(out.ubar))
        return np.concatenate([_dzeta(s, ds), np.asarray(out.x_dot)])

    J = np.zeros((n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = 1e-6
        J[:, j] = (f(X0 + e) - f(X0 - e)) / 2e-6
    E = np.sort_complex(np.asarray(C.lqr_gains(b.tuning["rho"])["E"]))
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(J)), E, rtol=1e-4, atol=1e-5)


def _dzeta(s, ds):
    """d zeta/dt from sigma, d sigma/dt at psi_dot = 0 (zeta = T(psi) sigma)."""
    from fmu_qpid.coordinates import transform
    return transform(float(s[7])) @ ds


def test_tustin_step_is_scipys_bilinear_discretisation():
    """LinearController.step is the bilinear (Tustin) discretisation at the sample time:
    its input -> output map equals scipy.signal.cont2discrete(method='bilinear')."""
    b = load_baseline("hinf")
    ctrl = LinearController(b)
    h = 2e-3
    Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete((ctrl.A, ctrl.B, ctrl.C, ctrl.D), h,
                                                   method="bilinear")
    rng = np.random.default_rng(1)
    zetas = 0.01 * rng.standard_normal((50, 12))
    zetas[0] = 0.0     # (both start from rest: the first step has no elapsed time)
    xd = np.zeros(ctrl.A.shape[0])
    ctrl.reset()
    for k, z in enumerate(zetas):
        cmd = ctrl.step(k * h, zeta_to_sigma(z))
        u_ref = Cd @ xd + Dd @ z
        xd = Ad @ xd + Bd @ z
        np.testing.assert_allclose(cmd.ubar, u_ref, rtol=1e-7, atol=1e-10)


def test_every_baseline_is_a_protocol_controller_without_certificate_outputs():
    for name in BASELINE_NAMES:
        c = load_controller(name)
        assert is_controller(c), name
        cmd = c.step(0.0, SECTION7_SIGMA0)
        if c.kind == "implicit":
            assert name == "hlqr" and isinstance(c, ImplicitPID) and cmd.V > 0
        else:
            assert cmd.V is None and cmd.V_used is None and cmd.outside_certificate is None
            assert c.certified is None and c.signal_names == ()
    assert is_controller(ImplicitPID("paper-sat"))


def test_state_round_trips_and_a_bad_state_is_refused():
    for name in ("lqr", "cascade-pid"):
        c = load_controller(name)
        for k in range(3):
            c.step(k * 1e-3, SECTION7_SIGMA0)
        saved = json.loads(json.dumps(c.state.to_dict()))
        a = c.step(3e-3, SECTION7_SIGMA0)
        c.state = saved
        b = c.step(3e-3, SECTION7_SIGMA0)
        assert a == b
        with pytest.raises(InputError, match="missing key"):
            c.state = {"x": saved["x"]}
        with pytest.raises(InputError, match="finite"):
            c.step(4e-3, [math.nan] + list(SECTION7_SIGMA0[1:]))


def test_name_clash_between_designs_and_baselines_is_an_error(monkeypatch):
    assert set(BASELINE_NAMES) <= set(builtin_names())
    import fmu_qpid.artifacts.resolve as fr
    monkeypatch.setattr(fr, "BASELINE_NAMES", ("lqr", "paper-sat"))
    with pytest.raises(InputError, match="name clash.*paper-sat"):
        fr.builtin_names()


@pytest.mark.slow
def test_simulators_carry_a_baselines_own_internal_state():
    """simulate_continuous integrates the LQR's 4 integral states (and the cascade's 12);
    simulate_sampled at 1 ms agrees with it (Tustin at 1 ms of a loop ~0.2-40 1/s)."""
    c = load_controller("lqr")
    cont = simulate_continuous(c, SECTION7_SIGMA0, 3.0, d=SECTION7_DISTURBANCE)
    samp = simulate_sampled(c, SECTION7_SIGMA0, 3.0, 1e-3, d=SECTION7_DISTURBANCE)
    assert "lqr_int_x" in cont.signals and "V" not in cont.signals
    for n in ("x", "y", "z", "psi", "phi", "theta"):    # (rates differ more: modes ~43 1/s)
        assert np.abs(cont[n] - samp[n]).max() < 1e-3, n
    assert abs(cont["lqr_int_z"][-1] - samp["lqr_int_z"][-1]) < 2e-3
    cas = simulate_continuous(load_controller("cascade-pid"), SECTION7_SIGMA0, 1.0,
                              d=SECTION7_DISTURBANCE)
    assert "rate_int_r" in cas.signals and np.isfinite(cas.states()).all()


def test_a_baseline_refuses_a_sample_time_beyond_its_analysis():
    c = load_controller("cascade-pid")
    from fmu_qpid.artifacts.design import SampleTimeError
    with pytest.raises(SampleTimeError, match="baseline 'cascade-pid'"):
        simulate_sampled(c, SECTION7_SIGMA0, 0.1, 0.01)


def test_shipped_baselines_follow_the_rule():
    """The stored scalar passes the rule's test and is the shortest admissible settling on
    its grid (from the probes it recorded); the LQR is re-tuned at its grid neighbours."""
    spec = C.reference_design().design_spec()
    for name in ("lqr", "hinf", "cascade-pid"):
        t = load_baseline(name).tuning
        label = t["grid"]
        ok = [p for p in t["probes"] if p["admissible"] and p["settling_time"] is not None]
        assert ok, name
        assert min(ok, key=lambda p: (p["settling_time"], p[label]))[label] == t[label]
    rho = load_baseline("lqr").tuning["rho"]
    here = C.tuning_run(load_controller("lqr"), spec)
    above = C.tuning_run(LinearController(C.lqr_baseline(rho * 10 ** 0.25)), spec)
    assert here["admissible"] and not above["admissible"]


@pytest.mark.slow
def test_hinfsyn_runs_isolated_and_its_time_limit_is_enforced():
    """The child process gives the shipped H-infinity controller again, and a time limit
    that cannot be met raises RuntimeError instead of hanging."""
    b = load_baseline("hinf")
    k = C.hinfsyn_isolated([C.hinf_plant(b.tuning["rho"])])[0]
    assert abs(k["gamma"] - b.tuning["gamma"]) < 1e-6 * b.tuning["gamma"]
    assert k["cl_poles_max_re"] < 0
    # the integrators sit at -eps: the loop's slowest poles
    assert abs(k["cl_poles_max_re"] + C.EPS_INTEGRATOR) < 1e-6
    with pytest.raises(RuntimeError, match="did not finish within"):
        C.hinfsyn_isolated([C.hinf_plant(1.0)] * 50, timeout=0.05)


def test_cascade_structure_limits_and_scaling():
    """PX4's defaults times the tuned lambda, the airframe scaling of the rate loop, the
    tilt limit honoured by the thrust direction, and ubar giving the commanded thrust."""
    b = load_baseline("cascade-pid")
    lam = b.tuning["lambda"]
    g = b.controller
    assert g["pos_p"][0] == pytest.approx(C.PX4_DEFAULTS["MPC_XY_P"] * lam)
    assert g["vel_i"][2] == pytest.approx(C.PX4_DEFAULTS["MPC_Z_VEL_I_ACC"] * lam ** 2)
    auth = C.input_authority(b.params)
    assert g["torque_scale"] == pytest.approx([auth[0], auth[1], auth[3]])
    c = CascadePID(b)
    far = list(SECTION7_SIGMA0)
    far[0] = 50.0                      # a huge position error: the tilt limit must hold
    out = c.continuous(0.0, far, np.zeros(12))
    u1 = b.params.mass * (out.ubar[2] + b.params.g)
    assert g["thrust_min"] - 1e-9 <= u1 <= g["thrust_max"] + 1e-9
    # flown from there, the body tilts (arccos(cos phi cos theta)) up to tilt_max and no
    # further, and the thrust stays in its clamp (both limits are reached: they bind)
    res = simulate_sampled(load_controller("cascade-pid"), far, 3.0, 1e-3)
    tilt = np.arccos(np.cos(res["phi"]) * np.cos(res["theta"]))
    assert g["tilt_max"] * 0.99 <= tilt.max() <= g["tilt_max"] + 1e-5
    assert g["thrust_min"] - 1e-9 <= res["u1"].min() and res["u1"].max() <= g["thrust_max"] + 1e-9
    assert res["u1"].min() == pytest.approx(g["thrust_min"], rel=1e-5)


def test_homogenised_lqr_is_certified_and_equals_the_lqr_on_the_unit_level():
    """hlqr's K is the plain LQR gain at its rho, its certificate holds (ImplicitPID
    re-checks it), gamma = 0.95 gamma_max, and on {V = 1} the law is K zeta + zeta_I."""
    b = load_baseline("hlqr")
    t = b.tuning
    c = load_controller("hlqr")
    assert c.certified
    # normwise: K's structural zeros come out of the Riccati solve as round-off (~1e-34),
    # and its forward error is ~1e-11 of |K| on other OpenBLAS kernels (Sandybridge)
    K = C.plain_lqr_gain(t["rho"])
    assert np.abs(c.design.K - K).max() <= 1e-9 * np.abs(K).max()
    assert t["gamma"] == pytest.approx((1 - C.HLQR_BACKOFF) * t["gamma_max"])
    assert 0 < t["V_sigma0"] <= 1
    assert t["attempts"][-1]["certified"] and all(not a["certified"] for a in t["attempts"][:-1])
    # a state on {V = 1}: zeta^T P zeta = 1
    rng = np.random.default_rng(3)
    z = rng.standard_normal(12)
    z /= math.sqrt(z @ c.design.P @ z)
    law = c.law(z, (0.0, 0.0, 0.0, 0.0))
    assert law.V == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(law.ubar, c.design.K @ z, rtol=1e-8, atol=1e-10)


@pytest.mark.fmu
def test_a_baseline_fmu_validates_and_flies_cosim_against_the_plant_fmu(tmp_path, plant_fmu):
    """qpid build-fmu --design lqr: fmpy validates it, it has no certificate outputs, and
    the co-simulation with the plant FMU equals the in-process sampled loop."""
    pytest.importorskip("pythonfmu")
    from fmpy import read_model_description

    from toolbox.fmi.controller_fmu import build_controller_fmu
    from toolbox.fmi.cosim import CosimMap, cosimulate

    fmu = build_controller_fmu("lqr", tmp_path / "LQR.fmu")
    names = {v.name for v in read_model_description(str(fmu)).modelVariables}
    assert {"u1", "tau_phi", "rotor_rpm_1", "rotor_thrust_4", "saturated"} <= names
    assert not names & {"V", "V_used", "outside_certificate", "certified", "integral"}
    states = [n for n in ("x", "y", "vx", "vy", "phi", "theta", "z", "psi", "phi_dot",
                          "theta_dot", "vz", "psi_dot")]
    start = {f"{n}_start": v for n, v in zip(states, SECTION7_SIGMA0)}
    m = CosimMap.from_dict({"plant": {"start": start, "parameters": {"rk4_max_step": 2.5e-4}}})
    res = cosimulate(fmu, plant_fmu, t_end=2.0, dt=1e-3, cosim_map=m)
    ref = simulate_sampled(load_controller("lqr"), SECTION7_SIGMA0, 2.0, 1e-3, substeps=4)
    assert np.abs(res.states() - ref.states()).max() < 1e-6
    assert "V" not in res.signals


def test_baseline_adapter_state_holds_the_controllers_internal_state():
    """The FMU state of a baseline (here the 16-state H-infinity) holds its internal state
    and the last zeta: a rollback replays the same command; parameters do not exist."""
    from fmu_qpid.fmu.slave import BASELINE, BASELINE_VARIABLES, ControllerAdapter, open_adapter

    a = open_adapter("hinf")
    assert a.interface is BASELINE
    assert not {v.name for v in BASELINE_VARIABLES} & {"V", "V_used", "outside_certificate",
                                                        "certified"}
    a.setup(0.0)
    a.enter_initialization()
    a.exit_initialization()
    for n, v in zip(("x", "y", "z", "psi"), (0.23, -0.22, 0.4, 0.15)):
        a.set(n, v)
    for k in range(5):
        assert a.do_step(k * 1e-3, 1e-3)
    saved = json.loads(json.dumps(a.get_state()))
    assert len(saved["controller"]["x"]) == 16 and len(saved["controller"]["memory"]) == 12
    u = a.real_outputs()[:4]
    a.do_step(5e-3, 1e-3)
    a.set_state(saved)
    assert a.real_outputs()[:4] == u
    assert not a.do_step(5e-3, 0.05)               # beyond its safe sample time: refused
    assert "tested sample time" in a.drain_messages()[-1][1]
    with pytest.raises(KeyError, match="no variable 'integral'"):
        a.set("integral", True)
    assert isinstance(open_adapter("hlqr").controller, ImplicitPID)
    with pytest.raises(InputError, match="'hlqr' is an implicit design"):
        ControllerAdapter(load_baseline("hlqr"), interface=BASELINE)
    with pytest.raises(InputError, match="a kernel compiles an implicit design"):
        ControllerAdapter(load_baseline("hinf"), kernel="any.so", interface=BASELINE)


@pytest.mark.fmu
def test_qpid_cosim_flies_a_baseline_in_process(qpid, plant_fmu, tmp_path):
    code, out = qpid("cosim", "--controller", "cascade-pid", "--plant", plant_fmu,
                     "--t-end", "0.5", "--dt", "0.001", "--out", tmp_path / "r.csv")
    assert code == 0, out
    assert "UNCERTIFIED" not in out and "peaks:" in out


def test_a_grid_point_within_the_bounds_that_never_settles_says_so():
    """The tuning's refusal names why every point failed, also one that keeps the bounds
    but does not settle (the implicit PD with Section 7's d keeps an offset): it read
    '0.316: ;' for the robust design's spec."""
    import warnings
    from fmu_qpid.artifacts.resolve import load_design
    d = load_design("paper-pid")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with pytest.raises(RuntimeError) as err:
            C.tune(lambda s: ImplicitPID(d, integral=False), [1.0], d.design_spec())
    assert f"1: within the bounds but not settled in {C.TUNING_T_END:g} s" in str(err.value)
