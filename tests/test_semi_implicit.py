"""The semi-implicit law (fmu_qpid.controller.SemiImplicit, HCS Toolbox si_hpc) and its
sample-time analysis (toolbox.sim.hold): the formula against a dense linear solve, its
limits (h -> 0: the explicit law; zeta -> 0: a command that goes to zero smoothly), the
frozen-loop constant c against the spectral radius itself, and the closed loop the issue
asks for: paper-pid under Section 7's d, sampled at 1 ms and 10 ms over 8 s, settles within
the constraints without chattering, where the explicit law is refused."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from fmu_qpid.controller import ImplicitPID
from fmu_qpid.coordinates import dilation
from fmu_qpid.artifacts.design import SampleTimeError
from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid.embedding import hover_matrix, vertices
from fmu_qpid.homogeneous import solve_V
from fmu_qpid.params import SECTION7_BOUNDS, SECTION7_DISTURBANCE, SECTION7_SIGMA0
from fmu_qpid.artifacts.validate import InputError
from toolbox.sim.metrics import chattering, settling_time
from toolbox.sim.hold import semi_implicit_radius, semi_implicit_safe_dt
from toolbox.sim.simulate import simulate_sampled

SIGMA0 = np.array(SECTION7_SIGMA0)


def dense_semi_implicit(design, zeta, zeta_I, h, V_floor=0.0):
    """ubar = K_h (I - h (A_0 + B K_h))^-1 zeta + zeta_I with K_h = K D_r(1/V_used), the
    rate -q^-1 B^T P D_r(1/V_used) x / y^T (PH + HP) y at the implicit V, written out."""
    V = float(solve_V(zeta, design.P))
    c = design.semi_implicit_c
    Vu = max(V, V_floor, h / c)
    Kh = design.K @ dilation(1.0 / Vu, design.weights)
    A0 = hover_matrix(design.design_spec())
    x = np.linalg.solve(np.eye(12) - h * (A0 + design.B @ Kh), zeta)   # predicted zeta
    ub = Kh @ x + zeta_I
    H = np.diag(design.weights)
    y = zeta / V ** design.weights
    den = y @ (design.P @ H + H @ design.P) @ y
    rate = -(design.B.T @ design.P @ dilation(1.0 / Vu, design.weights) @ x) / (design.q * den)
    return V, Vu, ub, rate


@pytest.mark.parametrize("name", ["paper-pid", "paper-sat"])
def test_the_law_is_the_gain_on_the_implicit_euler_prediction(name):
    """The law's eigenbasis evaluation against the dense 12x12 solve, to the rounding both
    can give: n eps (cond(I - (h/V) F) + cond(W)) of each vector's largest component (the
    components differ by orders of magnitude; a per-component rtol asks more than the
    solve's conditioning allows). V: two solves, each to solve_V's stated 1e-12."""
    d = load_design(name)
    rng = np.random.default_rng(3)
    F = hover_matrix(d.design_spec()) + d.B @ d.K
    cond_W = np.linalg.cond(np.linalg.eig(F)[1])
    for h in (1e-3, 1e-2):
        c = ImplicitPID(d, discretization="semi_implicit", sample_time=h,
                        saturation=None)
        for scale in (1e-4, 0.01, 0.3, 1.0, 20.0):
            zeta = SIGMA0 * scale * rng.uniform(-1.5, 1.5, 12)
            zI = rng.normal(scale=0.1, size=4)
            V, Vu, ub, rate = dense_semi_implicit(d, zeta, zI, h)
            law = c.law(zeta, zI)
            assert law.V == pytest.approx(V, rel=2e-12) and law.V_used == pytest.approx(Vu)
            tol = 12 * np.finfo(float).eps * (np.linalg.cond(np.eye(12) - h / Vu * F) + cond_W)
            assert tol < 1e-9                   # the check still means something
            gain = np.abs(ub - zI).max()        # K x, before the integral state is added
            assert np.abs(np.subtract(law.ubar, ub)).max() <= tol * max(gain, np.abs(ub).max())
            assert np.abs(np.subtract(law.zeta_I_dot, rate)).max() <= tol * np.abs(rate).max()


def test_limits_explicit_as_h_goes_to_zero_and_continuous_at_the_origin():
    """h -> 0: the semi-implicit command tends to the explicit K y + zeta_I (O(h)); zeta ->
    0 at fixed h: ubar - zeta_I ~ |zeta| (the floor makes the law linear there), where the
    explicit law's K y keeps its size (degree 0, discontinuous at the origin)."""
    d = load_design("paper-pid")
    zeta = SIGMA0 * 0.3
    zI = np.array([0.01, -0.02, 0.3, 0.05])
    explicit = np.array(ImplicitPID(d).law(zeta, zI).ubar)
    gaps = []
    for h in (1e-5, 1e-6, 1e-7):
        semi = ImplicitPID(d, discretization="semi_implicit", sample_time=h).law(zeta, zI)
        gaps.append(np.abs(np.array(semi.ubar) - explicit).max())
    assert gaps[1] < 0.2 * gaps[0] and gaps[2] < 0.2 * gaps[1]          # first order in h
    c = ImplicitPID(d, discretization="semi_implicit", sample_time=1e-3)
    e = ImplicitPID(d)
    scales = (1e-12, 1e-15)             # V below the floor h/c at both
    assert all(c.law(SIGMA0 * s, zI).V < c.V_range[0] for s in scales)
    size = [np.abs(np.subtract(c.law(SIGMA0 * s, zI).ubar, zI)).max() for s in scales]
    assert size[1] == pytest.approx(1e-3 * size[0], rel=1e-9)          # linear in zeta
    ey = [np.abs(np.subtract(e.law(SIGMA0 * s, zI).ubar, zI)).max() for s in scales]
    assert ey[1] > 0.1 * ey[0]                                           # degree 0: no decay
    assert c.law(np.zeros(12), zI).ubar == tuple(zI)


def test_the_constant_c_bounds_the_frozen_loop():
    """c = min_V h*(V)/V over the vertices: just below c V the frozen semi-implicit loop is
    stable on every vertex, just above it not on the binding one; the hover plant alone
    depends on h/V only (homogeneity), so its h*(V)/V is the same at every V."""
    d = load_design("paper-pid")
    rec = d.sample_time["semi_implicit"]
    c, V = rec["c"], rec["binding"]["V"]
    KV = d.K @ dilation(1.0 / V, d.weights)
    A0 = hover_matrix(d.design_spec())
    A_bind = vertices(d.design_spec())[rec["binding"]["vertex"] - 1]
    assert max(semi_implicit_radius(A, d.B, KV, A0, 0.99 * c * V)
               for A in vertices(d.design_spec())) < 1
    assert semi_implicit_radius(A_bind, d.B, KV, A0, 1.01 * c * V) > 1
    hover = [semi_implicit_safe_dt(d, V)["hover_safe_dt"] / V for V in (1.0, 0.1, 0.01)]
    np.testing.assert_allclose(hover, hover[0], rtol=2e-3)
    assert rec["c"] < rec["c_hover"]        # what the vertices (E, the psi_dot coupling) cost


@pytest.mark.slow
@pytest.mark.parametrize("h", [1e-3, 10e-3])
def test_paper_pid_settles_at_real_sample_rates_without_chattering(h):
    """The issue's check: paper-pid semi-implicit, Section 7's d, 8 s sampled at h: x, y, z
    within 1 cm and psi within 0.01 rad, |phi|, |theta| <= pi/6, |psi_dot| <= 0.9, the total
    variation of each ubar component over the last second below 1; the integral absorbs d
    (zeta_I -> -d); the explicit law at the same h is refused, naming the semi-implicit law."""
    c = ImplicitPID("paper-pid", discretization="semi_implicit", sample_time=h)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)      # V(0) + q|d|^2 > 1 leaves {V <= 1}
        res = simulate_sampled(c, SIGMA0, 8.0, h, d=SECTION7_DISTURBANCE)
    assert settling_time(res) is not None and settling_time(res) < 8.0
    for k, bound in SECTION7_BOUNDS.items():
        assert np.abs(res[k]).max() <= bound
    assert max(chattering(res).values()) < 1.0
    # d is rejected: the command balances it at rest (ubar + d -> 0)
    ub = [res[n][-1] for n in ("ubar_tau_phi", "ubar_tau_theta", "ubar_a_z", "ubar_tau_psi")]
    np.testing.assert_allclose(ub, -np.array(SECTION7_DISTURBANCE), atol=0.01 * 0.65)
    with pytest.raises(SampleTimeError, match="discretization='semi_implicit'"):
        simulate_sampled(ImplicitPID("paper-pid", V_floor=0.05), SIGMA0, 0.1, h)


def test_declared_sample_time_is_required_and_checked():
    with pytest.raises(InputError, match="sample_time = None: expected the hold period"):
        ImplicitPID("paper-pid", discretization="semi_implicit")
    with pytest.raises(InputError, match="discretization = 'implicit': expected one of"):
        ImplicitPID("paper-pid", discretization="implicit", sample_time=1e-3)
    c = ImplicitPID("paper-pid", discretization="semi_implicit", sample_time=1e-3)
    c.step(0.0, SIGMA0)
    with pytest.raises(InputError, match="built for a hold of sample_time = 0.001 s"):
        c.step(0.01, SIGMA0)
    with pytest.raises(SampleTimeError, match="longer than the controller's declared"):
        simulate_sampled(c, SIGMA0, 0.1, 2e-3)
    # the floor h/c and the safe sample time c V_hi of the configuration
    assert c.V_range[0] == pytest.approx(1e-3 / c.design.semi_implicit_c)
    assert c.safe_dt == pytest.approx(c.design.semi_implicit_c)


def test_a_design_without_the_analysis_is_refused():
    from dataclasses import replace
    d = load_design("paper-pid")
    st = {k: v for k, v in d.sample_time.items() if k != "semi_implicit"}
    with pytest.raises(InputError, match="no semi-implicit sample-time analysis"):
        ImplicitPID(replace(d, sample_time=st), discretization="semi_implicit", sample_time=1e-3)
    edited = {**d.sample_time, "semi_implicit": {**d.sample_time["semi_implicit"], "c": 1.0}}
    with pytest.raises(InputError, match=r"semi_implicit.c = 1.0 is not its table's smallest"):
        replace(d, sample_time=edited)


@pytest.mark.fmu
def test_the_fmu_and_the_master_fly_the_semi_implicit_law(tmp_path, plant_fmu, pid_fmu, qpid):
    """qpid cosim --discretization semi_implicit flies paper-pid at 1 ms, in-process and as
    an FMU (the parameters discretization and sample_time), like simulate_sampled; the
    explicit law is refused at the same step with a message naming the option."""
    from pathlib import Path

    from toolbox.sim.result import Result
    maps = Path(__file__).resolve().parents[1] / "examples" / "maps" / "quadrotor.toml"
    fmu = pid_fmu
    ref = simulate_sampled(ImplicitPID("paper-pid", discretization="semi_implicit",
                                       sample_time=1e-3), SIGMA0, 1.0, 1e-3,
                           d=SECTION7_DISTURBANCE)
    for ctrl in ("paper-pid", fmu):
        out = tmp_path / f"r{len(list(tmp_path.iterdir()))}.csv"
        code, text = qpid("cosim", "--controller", ctrl, "--plant", plant_fmu, "--map", maps,
                          "--t-end", "1", "--dt", "0.001", "--discretization", "semi_implicit",
                          "--out", out)
        assert code == 0, text
        res = Result.from_csv(out)
        assert np.abs(res.states() - ref.states()).max() < 1e-6
    code, text = qpid("cosim", "--controller", fmu, "--plant", plant_fmu, "--map", maps,
                      "--t-end", "0.01", "--dt", "0.001", "--out", tmp_path / "no.csv")
    assert code == 2 and "--discretization semi_implicit" in " ".join(text.split())
    assert math.isfinite(res["u1"][-1])


def test_a_hold_beyond_c_V_hi_is_refused_by_the_step_too():
    """sample_time = 0.5 s on paper-sat puts the floor h/c above V_b: the step refuses the
    0.5 s gap as the FMUs do (safe_dt = c V_hi = 0.139 s), leaving the state as it was, and
    takes a gap within c V_hi."""
    c = ImplicitPID("paper-sat", discretization="semi_implicit", sample_time=0.5)
    assert c.safe_dt == pytest.approx(c.design.semi_implicit_c * 1.0)
    c.step(0.0, SIGMA0)
    before = c.state
    with pytest.raises(InputError, match=r"holds up to c V_hi = 0.139\d* s only"):
        c.step(0.5, SIGMA0)
    assert c.state == before
    c.step(0.1, SIGMA0)
