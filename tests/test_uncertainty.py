"""[uncertainty]: parameter ranges of the plant (issue 19, item 3).

The derivation the code follows is docs/theory/uncertainty.md; the checks below rebuild
each plant's input matrix, offset and E box from the plant model itself (rhs_paper with
the plant's parameters, the controller's nominal feed-forward), not from the code's
formulas.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from fmu_qpid.artifacts.certificate import check_certificate, check_design, input_blocks
from fmu_qpid.artifacts.design import Design
from fmu_qpid.artifacts.validate import InputError
from fmu_qpid.coordinates import WEIGHTS, dilation, zeta_to_sigma
from fmu_qpid.dynamics import rhs_paper, thrust_from_ubar
from fmu_qpid.embedding import e_corners, system_matrix, vertex_pairs, vertices, S
from fmu_qpid.params import STATE_NAMES, DesignSpec, QuadrotorParams
from toolbox.sim.simulate import rotor_map_gain

ROOT = Path(__file__).resolve().parents[1]
PAPER = tomllib.loads((ROOT / "examples/specs/paper.toml").read_text())
NOM = PAPER["params"]
#: mass -5 %..+5 %, inertias +-20 %: feasible with the scalar q of paper.toml
RANGES = {"mass": [0.95 * NOM["mass"], 1.05 * NOM["mass"]],
          **{k: [0.8 * NOM[k], 1.2 * NOM[k]] for k in ("Ixx", "Iyy", "Izz")}}


def spec_with(ranges=None, **design) -> DesignSpec:
    data = {k: dict(v) for k, v in PAPER.items()}
    data["design"].update(design)
    if ranges is not None:
        data["uncertainty"] = ranges
    return DesignSpec.from_dict(data, where="spec file 'r.toml'")


def plant(spec: DesignSpec, **values) -> QuadrotorParams:
    return QuadrotorParams(**{**spec.params.to_dict(), **values})


def corners(spec: DesignSpec):
    """Every corner of the spec's parameter box, as plant QuadrotorParams."""
    names = list(spec.uncertainty.ranges)
    for ends in itertools.product(*(spec.uncertainty.ranges[k] for k in names)):
        yield plant(spec, **dict(zip(names, ends)))


def identified(spec: DesignSpec, pp: QuadrotorParams, d=None):
    """beta and d_eff of plant ``pp`` under the nominal controller, read off the plant
    model: at level hover-attitude states the accelerations are affine in ubar, so
    slope and offset of each channel give B_true's diagonal and the constant the
    integral has to cancel, in units of ubar (z-offset included); d defaults to the
    spec's disturbance bound."""
    p = spec.params
    sigma = np.zeros(12)
    gain = rotor_map_gain(p, pp)

    def acc(ubar):
        u = np.array([thrust_from_ubar(ubar[2], 0.0, 0.0, p), ubar[0], ubar[1], ubar[3]])
        if gain is not None:
            u = u * gain
        s = rhs_paper(0.0, sigma, u, pp, disturbance=spec.disturbance if d is None else d)
        return np.array([s[8], s[9], s[10], s[11]])

    a0 = acc(np.zeros(4))
    slope = np.array([acc(np.eye(4)[j])[j] - a0[j] for j in range(4)])
    beta = slope / p.input_scaling()
    return beta, a0 / slope


# -- the spec -------------------------------------------------------------------------------
@pytest.mark.parametrize("ranges, words", [
    ({"mass": [1.2, 1.3]}, ["uncertainty.mass", "nominal params.mass = 1.07"]),
    ({"mass": [1.1, 1.0]}, ["uncertainty.mass", "lo < hi"]),
    ({"mass": 1.0}, ["uncertainty.mass", "2 finite numbers"]),
    ({"mass": [1.0, "x"]}, ["uncertainty.mass"]),
    ({"Ixx": [0.0, 1.0]}, ["uncertainty.Ixx", "1e-09 <= lo"]),
    ({"wingspan": [1.0, 2.0]}, ["uncertainty.wingspan", "unknown key", "'mass'"]),
    ({"mass": [0.7, 1.4]}, ["[uncertainty]", "uncertainty.mass = [0.7, 1.4]", "< 1"]),
])
def test_bad_ranges_are_refused_naming_file_key_and_value(ranges, words):
    with pytest.raises(InputError) as exc:
        spec_with(ranges)
    msg = str(exc.value)
    assert msg.startswith("spec file 'r.toml'"), msg
    for w in words:
        assert w in msg, msg


def test_without_ranges_every_block_is_todays():
    spec = spec_with()
    assert spec.uncertainty is None and "uncertainty" not in spec.to_dict()
    A, B = vertex_pairs(spec)
    assert len(A) == 8 and all(np.array_equal(a, b) for a, b in zip(A, vertices(spec)))
    assert all(np.array_equal(b, spec.params.input_matrix()) for b in B)
    assert spec.delta_d == spec.q * float(np.dot(spec.disturbance, spec.disturbance))
    assert spec.effective_disturbance() == spec.disturbance
    # an empty [uncertainty] is the nominal plant: the same blocks (e) and E box
    extra = {"rotors": True, "torque": [0.5, 0.5, 0.1]}
    empty, spec = spec_with({}, **extra), spec_with(**extra)

    def flat(s):
        return np.array([[*e.row, e.bound, e.ball, e.disturbance] for e in input_blocks(s)])

    assert flat(spec).shape == (1 + 8 + 3, 7)
    np.testing.assert_allclose(flat(empty), flat(spec), rtol=1e-14, atol=0)
    for a, b in zip(e_corners(empty), e_corners(spec)):
        np.testing.assert_allclose(a, b, rtol=1e-15)


def test_ranges_round_trip_through_the_spec_dict():
    spec = spec_with(RANGES)
    again = DesignSpec.from_dict(spec.to_dict())
    assert again == spec and again.to_dict()["uncertainty"] == spec.to_dict()["uncertainty"]


def test_input_vertices_and_disturbance_bound_cover_every_plant():
    spec = spec_with({**RANGES, "k_thrust": [0.95 * 1.93e-8, 1.05 * 1.93e-8],
                      "c_drag": [0.9 * 0.26e-9, 1.1 * 0.26e-9]})
    lo_hi = np.array(spec.input_factor_intervals())
    dbar = np.array(spec.effective_disturbance())
    rng = np.random.default_rng(0)
    names = list(spec.uncertainty.ranges)
    plants = list(corners(spec)) + [
        plant(spec, **{k: rng.uniform(*spec.uncertainty.ranges[k]) for k in names})
        for _ in range(100)]
    worst_share, worst_d = 0.0, np.zeros(4)
    signs = [np.array(s) for s in itertools.product((1.0, -1.0), repeat=4)]
    for pp, sign in itertools.product(plants, signs):
        beta, d_eff = identified(spec, pp, sign * np.array(spec.disturbance))
        # affine maps, so the identification is exact up to rounding of ~1e3 * eps
        assert np.all(beta >= lo_hi[:, 0] * (1 - 1e-12)) and np.all(beta <= lo_hi[:, 1] * (1 + 1e-12))
        assert np.all(np.abs(d_eff) <= dbar * (1 + 1e-9))
        worst_d = np.maximum(worst_d, np.abs(d_eff))
        worst_share = max(worst_share, spec.q * float(beta @ (d_eff * d_eff)))
    assert worst_share <= spec.delta_d * (1 + 1e-9)
    # the bounds are the plants' own, attained at corners (d_eff exactly; the share
    # takes each channel's worst corner apart, so it may exceed the worst plant's)
    np.testing.assert_allclose(worst_d, dbar, rtol=1e-9)
    assert spec.delta_d < 1.5 * worst_share
    # every corner of beta's box is an input vertex
    got = {tuple(np.round(np.diag(B[8:]) / spec.params.input_scaling(), 12))
           for B in vertex_pairs(spec)[1]}
    want = {tuple(np.round(v, 12)) for v in itertools.product(*lo_hi)}
    assert got == want and len(got) == 16


def test_e_box_contains_every_plants_specific_thrust():
    """E = (u1_true/m_true) diag(sin phi/phi, cos phi sin theta/theta) for the acting
    vertical input a in [-tau, tau] (the reading of block (e), d3 aside as in the
    nominal Lemma 1), on the attitude box, at every corner plant and random plants."""
    spec = spec_with({"mass": [0.9 * NOM["mass"], 1.1 * NOM["mass"]]})
    Es = np.array([np.diag(E) for E in e_corners(spec)])
    lo, hi = Es.min(axis=0), Es.max(axis=0)
    nominal = np.array([np.diag(E) for E in e_corners(spec_with())])
    assert np.all(hi > nominal.max(axis=0))          # a lighter plant widens the box
    tau, p = spec.thrust_tau, spec.params
    e5, e6 = spec.constraints.eps_phi, spec.constraints.eps_theta
    rng = np.random.default_rng(1)
    for pp in list(corners(spec)) + [plant(spec, mass=rng.uniform(0.9, 1.1) * NOM["mass"])
                                     for _ in range(20)]:
        rho = identified(spec, pp)[0][2]
        for a, phi, theta in itertools.product((-tau, 0.0, tau), (-e5, 1e-9, e5),
                                               (-e6, 1e-9, e6)):
            ubar3 = (p.g + rho * a) / rho - p.g      # rho (ubar3 + g) = g + rho a
            u1 = thrust_from_ubar(ubar3, phi, theta, p)
            E = u1 / pp.mass * np.array([math.sin(phi) / phi,
                                         math.cos(phi) * math.sin(theta) / theta])
            assert np.all(E <= hi * (1 + 1e-12)) and np.all(E >= lo * (1 - 1e-12)), (pp, a)


def test_explain_infeasible_names_the_widest_range():
    from toolbox.design.lmi.diagnose import explain_infeasible

    spec = spec_with(RANGES)
    msg = explain_infeasible(spec, 0.1, frozenset(), lambda groups: False, certifying=False)
    assert "[uncertainty]" in msg and "uncertainty.Ixx = " in msg and "16 input vertices" in msg


# -- a design for the range -----------------------------------------------------------------
@pytest.fixture(scope="module")
def robust_design() -> Design:
    from toolbox.design.lmi.synthesis import synthesize

    from toolbox.design.builtin import PAPER_PID_V_FLOOR
    from toolbox.sim.hold import safe_sample_time

    spec = spec_with(RANGES, gamma=0.1)
    res = synthesize(spec)
    d = Design(name="ranges", K=res.K, P=res.P, q=spec.q, gamma=res.gamma,
               input_scaling=spec.params.input_scaling(), integral=True,
               spec=spec.to_dict(), certificate=res.summary())
    # (the record qpid design writes, which verify judges like every loader)
    return Design(**{**d.__dict__,
                     "sample_time": safe_sample_time(d, (PAPER_PID_V_FLOOR, 1.0))})


def _decrease_max(K, P, gamma, A, B):
    H = np.diag(WEIGHTS)
    Acl = A + B @ K
    M = Acl.T @ P + P @ Acl + gamma * (H @ P + P @ H)
    return float(np.linalg.eigvalsh(0.5 * (M + M.T))[-1]) / float(np.linalg.norm(M, 2))


@pytest.mark.slow
def test_design_with_ranges_certifies_and_decreases_on_every_plant(robust_design):
    d, spec = robust_design, robust_design.design_spec()
    assert check_certificate(d).certified
    assert sum(k.startswith("a") for k in check_design(d)) == 8 * 16
    assert d.certificate["vertices"] == {"lemma1": 8, "plants": 16, "pairs": 128}
    # (a) on every (A_i, B_j), B_j from the corner plant's own inertias and mass
    hiE = [np.diag(E) for E in e_corners(spec)]
    eps12 = spec.constraints.eps_psi_dot
    for pp in corners(spec):
        B = np.zeros((12, 4))
        B[8:] = np.diag(identified(spec, pp)[0] * spec.params.input_scaling())
        for E in hiE:
            for sign in (1, -1):
                A = system_matrix(np.diag(E), sign * eps12 * S)
                assert _decrease_max(d.K, d.P, d.gamma, A, B) < 0
    # and inside: random plants, E in the box, psi_dot in [-eps12, eps12]
    rng = np.random.default_rng(2)
    Es = np.array(hiE)
    for _ in range(200):
        pp = plant(spec, **{k: rng.uniform(*v) for k, v in spec.uncertainty.ranges.items()})
        B = np.zeros((12, 4))
        B[8:] = np.diag(identified(spec, pp)[0] * spec.params.input_scaling())
        E = rng.uniform(Es.min(axis=0), Es.max(axis=0))
        A = system_matrix(np.diag(E), rng.uniform(-eps12, eps12) * S)
        assert _decrease_max(d.K, d.P, d.gamma, A, B) < 0


@pytest.mark.slow
def test_nominal_design_breaks_its_decrease_on_a_plant_outside_any_range(robust_design):
    """The same check can fail: the nominal design (no [uncertainty]) of the same spec
    loses (a) on a plant with 60 % of its inertias (a stiffer loop it was not made for)."""
    from toolbox.design.lmi.synthesis import synthesize

    spec = spec_with(gamma=0.1)
    res = synthesize(spec)
    pp = plant(spec, Ixx=0.4 * NOM["Ixx"], Iyy=0.4 * NOM["Iyy"], Izz=0.4 * NOM["Izz"],
               mass=0.7 * NOM["mass"])
    B = np.zeros((12, 4))
    B[8:] = np.diag(identified(spec, pp)[0] * spec.params.input_scaling())
    worst = max(_decrease_max(res.K, res.P, res.gamma, A, B) for A in vertices(spec))
    assert worst > 0
    # while the design for the range keeps it on its own corners (previous test) and
    # its nominal plant
    for A in vertices(spec):
        assert _decrease_max(robust_design.K, robust_design.P, robust_design.gamma, A,
                             spec.params.input_matrix()) < 0


@pytest.mark.slow
def test_design_with_ranges_flies_every_corner_plant_within_its_bounds(robust_design):
    """Eq. (17) (rhs_paper with the plant's own parameters, the controller's nominal
    ones) at the extreme plants and random ones, from sigma0 and from the boundary of
    the certified set, with the spec's disturbance: the constraint box holds, it settles
    before 1/gamma. With the V floor 0.05 of the design's sample-time table (below it
    the law is linear; the finite-time law's 1/V gains make LSODA crawl as V -> 0)."""
    from fmu_qpid.controller import ImplicitPID
    from toolbox.sim.metrics import settling_time
    from toolbox.sim.simulate import simulate_continuous

    d = robust_design
    spec = d.design_spec()
    ctrl = ImplicitPID(check_certificate(d), V_floor=0.05)
    c = spec.constraints
    rng = np.random.default_rng(3)
    level = spec.initial_level
    L = np.linalg.cholesky(d.P)
    starts = [np.array(spec.sigma0)]
    for _ in range(2):
        u = rng.standard_normal(12)
        u /= np.linalg.norm(u)
        starts.append(zeta_to_sigma(dilation(level, WEIGHTS) @ np.linalg.solve(L.T, u)))
    lightest = plant(spec, **{k: v[0] for k, v in spec.uncertainty.ranges.items()})
    heaviest = plant(spec, **{k: v[1] for k, v in spec.uncertainty.ranges.items()})
    mixed = plant(spec, mass=RANGES["mass"][0], Ixx=RANGES["Ixx"][1], Iyy=RANGES["Iyy"][0],
                  Izz=RANGES["Izz"][1])
    randoms = [plant(spec, **{k: rng.uniform(*v) for k, v in spec.uncertainty.ranges.items()})]
    T = 1.0 / d.gamma
    for k, (pp, s0) in enumerate(itertools.product([lightest, heaviest, mixed] + randoms,
                                                   starts)):
        if k % 3 and pp is not lightest:       # (every plant from sigma0, the lightest from all)
            continue
        res = simulate_continuous(ctrl, s0, 1.1 * T, d=spec.disturbance, plant_params=pp,
                                  output_dt=0.01)
        X = res.states()
        for name, eps in c.bounds.items():
            j = STATE_NAMES.index(name)
            assert np.abs(X[:, j]).max() <= eps, (name, pp, k)
        assert settling_time(res) is not None and settling_time(res) <= T, (pp, k)


# -- plants drawn over the range in the batch simulator and the campaign -----------------
@pytest.mark.slow
def test_batch_plant_factors_per_axis_and_rotor_map_against_an_independent_loop():
    """Per-axis inertia factors and the rotors' k_thrust, c_drag factors: the batch
    (both integrators) runs what the scalar controller and the plant's own rhs give,
    with the plant's rotors turning the commanded speeds (nominal mixer) into forces."""
    from fmu_qpid.controller import ImplicitPID
    from fmu_qpid.dynamics import mixing_matrix
    from toolbox.sim.batch import simulate_batch

    c = ImplicitPID("paper-sat")
    p = c.params
    S0 = np.vstack([np.array(PAPER["design"]["sigma0"]), -0.5 * np.array(PAPER["design"]["sigma0"])])
    D = np.vstack([np.array(PAPER["design"]["disturbance"]), -0.3 * np.array(PAPER["design"]["disturbance"])])
    F = np.array([[1.05, 0.8, 1.2, 0.9, 0.95, 1.1], [0.95, 1.2, 0.85, 1.15, 1.05, 0.9]])
    from toolbox.studies.campaign import PLANT_FACTORS, plant_scale_of

    batch = {integ: simulate_batch(c, S0, 0.2, 1e-3, d=D, record=True, integrator=integ,
                                   plant_scale=plant_scale_of(F))
             for integ in ("rk4", "exact_hold")}
    for i in range(2):
        pp = plant(spec_with(), **{k: getattr(p, k) * f for k, f in zip(PLANT_FACTORS, F[i])})
        M_nom, M_plant = mixing_matrix(p), mixing_matrix(pp)
        c.reset()
        s, X, h = S0[i].copy(), [S0[i].copy()], 1e-3 / 4
        for k in range(200):
            cmd = c.step(k * 1e-3, s)
            u = M_plant @ np.linalg.solve(M_nom, np.array([cmd.u1, *cmd.tau]))
            for _ in range(4):
                f = lambda x: rhs_paper(0.0, x, u, pp, disturbance=D[i])  # noqa: E731
                k1 = f(s); k2 = f(s + h / 2 * k1); k3 = f(s + h / 2 * k2); k4 = f(s + h * k3)
                s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            X.append(s.copy())
        # (the mixer's solve and product add a few ulps per step on |sigma| <= 1)
        assert np.abs(batch["rk4"].traj["sigma"][i] - np.array(X)).max() < 1e-10
    assert np.abs(batch["rk4"].traj["sigma"] - batch["exact_hold"].traj["sigma"]).max() < 1e-9


def test_batch_rigid_body_with_per_axis_inertia_is_the_plants_own_rigid_body():
    """The rigid body (Eq. 5-14) of a plant with its own Ixx, Iyy, Izz and mass: J(eta)
    and the Coriolis term mix the three inertias, so the batch hands the plant's inertias
    to the right-hand side (it refused per-axis factors before); its runs equal an
    independent loop on rhs_rigid_body with the plant's parameters, to the round-off of
    200 RK4 holds."""
    from fmu_qpid.controller import ImplicitPID
    from fmu_qpid.dynamics import rhs_rigid_body
    from toolbox.sim.batch import simulate_batch
    from toolbox.studies.campaign import PLANT_FACTORS, plant_scale_of

    c = ImplicitPID("paper-sat")
    p = c.params
    S0 = np.vstack([np.array(PAPER["design"]["sigma0"]), -0.5 * np.array(PAPER["design"]["sigma0"])])
    S0[:, 8:10] = [[0.8, -0.6], [-0.5, 0.9]]             # Euler rates: Coriolis at work
    D = np.vstack([np.array(PAPER["design"]["disturbance"]), -0.3 * np.array(PAPER["design"]["disturbance"])])
    F = np.array([[0.85, 0.8, 1.2, 1.15, 1.0, 1.0], [1.15, 1.2, 0.85, 0.8, 1.0, 1.0]])
    run = simulate_batch(c, S0, 0.2, 1e-3, d=D, record=True, model="rigid_body",
                         plant_scale=plant_scale_of(F))
    common = simulate_batch(c, S0, 0.2, 1e-3, d=D, record=True, model="rigid_body",
                            plant_scale=plant_scale_of(np.column_stack(
                                [F[:, 0], F[:, 1], F[:, 1], F[:, 1], F[:, 4], F[:, 5]])))
    for i in range(2):
        pp = plant(spec_with(), **{k: getattr(p, k) * f for k, f in zip(PLANT_FACTORS, F[i])})
        assert len({pp.Ixx / p.Ixx, pp.Iyy / p.Iyy, pp.Izz / p.Izz}) == 3
        c.reset()
        s, X, h = S0[i].copy(), [S0[i].copy()], 1e-3 / 4
        for k in range(200):
            cmd = c.step(k * 1e-3, s)
            u = np.array([cmd.u1, *cmd.tau])
            for _ in range(4):
                f = lambda x: rhs_rigid_body(0.0, x, u, pp, disturbance=D[i])  # noqa: E731
                k1 = f(s); k2 = f(s + h / 2 * k1); k3 = f(s + h / 2 * k2); k4 = f(s + h * k3)
                s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            X.append(s.copy())
        assert np.abs(run.traj["sigma"][i] - np.array(X)).max() < 1e-10
    # the axes matter: one common factor (Ixx's) flies another trajectory
    assert np.abs(run.traj["sigma"] - common.traj["sigma"]).max() > 1e-6


def test_campaign_draws_plants_over_the_range_per_run():
    from toolbox.studies.campaign import PLANT_FACTORS, draw_plants

    spec = spec_with({**RANGES, "k_thrust": [1.8e-8, 2.0e-8]})
    F = draw_plants(spec, np.arange(400), seed=4)
    for j, name in enumerate(PLANT_FACTORS):
        if name in spec.uncertainty.ranges:
            lo, hi = (v / getattr(spec.params, name) for v in spec.uncertainty.ranges[name])
            assert lo <= F[:, j].min() and F[:, j].max() <= hi
            # uniform: 400 draws reach both ends' tenth
            assert F[:, j].min() < lo + 0.1 * (hi - lo) and F[:, j].max() > hi - 0.1 * (hi - lo)
        else:
            assert np.all(F[:, j] == 1.0)
    # a run's plant does not depend on its chunk
    np.testing.assert_array_equal(draw_plants(spec, [7, 300], seed=4), F[[7, 300]])


@pytest.mark.slow
def test_both_routes_certify_the_pairs(robust_design):
    """The cvxpy route writes (a) on the same pairs (A_i, B_j): the range design's K
    certifies on a sub-range (Ixx only: 2 input vertices, 16 pairs) on both routes, with
    the same blocks, and the two routes' gamma_max agree to the search's tolerance."""
    from toolbox.design.lmi.certification import certify

    spec = spec_with({"Ixx": RANGES["Ixx"]}, gamma=0.1)
    certs = {route: certify(robust_design.K, "max", spec, route=route, tol=1e-2)
             for route in ("direct", "cvxpy")}
    names = {route: sorted(c.blocks) for route, c in certs.items()}
    assert names["direct"] == names["cvxpy"]
    assert sum(k.startswith("a") for k in names["direct"]) == 16
    g = {route: c.gamma for route, c in certs.items()}
    assert g["direct"] >= 0.1 and abs(g["direct"] - g["cvxpy"]) <= 2e-2 * g["direct"]


@pytest.mark.slow
def test_batch_vbar_of_the_plant_is_its_own_lyapunov_function():
    """vbar_of_plant: Vbar = V + q (zeta_I + d_eff)^T diag(beta) (zeta_I + d_eff) with
    beta, d_eff of each run's plant, read off its model (``identified``)."""
    from fmu_qpid.controller import ImplicitPID
    from toolbox.sim.batch import simulate_batch
    from toolbox.studies.campaign import PLANT_FACTORS, plant_scale_of

    c = ImplicitPID("paper-sat")
    nominal = spec_with()
    s0 = np.array(PAPER["design"]["sigma0"])
    S0, D = np.vstack([s0, -s0]), np.vstack([[0.1, -0.1, 0.3, 0.05], [-0.05, 0.1, -0.2, 0.1]])
    F = np.array([[1.05, 0.8, 1.2, 0.9, 0.95, 1.1], [0.95, 1.2, 0.85, 1.15, 1.05, 0.9]])
    B = simulate_batch(c, S0, 0.05, 1e-3, d=D, record=True, plant_scale=plant_scale_of(F),
                       vbar_of_plant=True)
    q, g = c.design.q, c.design.gamma
    for i in range(2):
        pp = plant(nominal, **{k: getattr(c.params, k) * f for k, f in zip(PLANT_FACTORS, F[i])})
        beta, d_eff = identified(nominal, pp, D[i])
        w = B.traj["zeta_I"][i] + d_eff
        Vbar = B.traj["V"][i] + q * np.sum(beta * w * w, axis=1)
        assert B.stats["Vbar0"][i] == pytest.approx(Vbar[0], rel=1e-12)
        active = np.cumprod(B.traj["V"][i] > c.V_range[0]).astype(bool)
        ex = np.max((Vbar - (Vbar[0] - g * B.t))[active])
        assert B.stats["decrease_excess"][i] == pytest.approx(ex, rel=1e-9, abs=1e-12)


@pytest.mark.slow
def test_verify_judges_every_pair_and_plants_of_the_range(robust_design):
    """qpid verify on the range design: the decrease claims of all 128 pairs (A_i, B_j),
    PD part and with the plant's integral energy, each beside its exact generalised
    eigenvalue, and Eq. (17) on four plants of the range; nothing fails."""
    pytest.importorskip("casadi")
    from toolbox.verify.check import verify

    rep = verify(robust_design, starts=2, models=("paper",))
    names = [c.name for c in rep.checks]
    assert sum(n.startswith("decrease:a") for n in names) == 128
    assert sum(n.startswith("decrease_integral:a") for n in names) == 128
    plants = [c for c in rep.checks if "@plant" in c.name]
    assert len(plants) == 4 and all(c.held and c.value < 0 for c in plants)
    assert rep.ok, ([(c.name, c.value, c.note) for c in rep.failed()],
                    [c.name for c in rep.contradicted()])
    # the thrust search runs over every plant's ball (weights q beta_lo), as block (e)
    # takes it, not the nominal ball inside it: it reaches the block's closed form, which
    # lies beyond anything of the nominal ball
    d, spec = robust_design, robust_design.design_spec()
    k3, X = d.K[2], np.linalg.inv(d.P)
    ranged = math.sqrt(k3 @ X @ k3) + 1 / math.sqrt(spec.ball_q(d.q)[2])
    nominal = math.sqrt(k3 @ X @ k3) + 1 / math.sqrt(d.q_vec[2])
    assert ranged > nominal * (1 + 1e-3)
    acting = rep.check("thrust:acting")
    assert acting.detail["exact_sup"] == pytest.approx(ranged, rel=1e-12)
    assert acting.detail["meets_exact"] and acting.value[1] > nominal, acting


@pytest.mark.slow
def test_the_sampled_test_flies_the_corners_of_the_range(robust_design):
    """A design with [uncertainty] is flown by its sampled test (sample_time) at the
    corners of the box in turn, from the level every plant's Theorem 2 gives (1 - delta
    with the range's worst integral share), not the nominal plant's 1 - q ||dbar||^2."""
    from fmu_qpid.homogeneous import solve_V
    from fmu_qpid.coordinates import sigma_to_zeta
    from toolbox.studies.campaign import PLANT_FACTORS
    from toolbox.studies.sampled_check import starts

    d, spec = robust_design, robust_design.design_spec()
    st = starts(d, 40, 0)
    ranged = [j for j, nm in enumerate(PLANT_FACTORS) if nm in spec.uncertainty.ranges]
    lo_hi = {j: [r / getattr(spec.params, PLANT_FACTORS[j])
                 for r in spec.uncertainty.ranges[PLANT_FACTORS[j]]] for j in ranged}
    corners = set()
    for row in st["plants"]:
        for j in range(len(PLANT_FACTORS)):
            if j in lo_hi:
                assert any(row[j] == pytest.approx(v, rel=1e-15) for v in lo_hi[j])
            else:
                assert row[j] == 1.0
        corners.add(tuple(np.round(row, 12)))
    assert len(corners) == 2 ** len(ranged) <= len(st["plants"])
    # the boundary starts lie on every plant's level {V = 1 - delta}
    level = 1.0 - spec.integral_share(d.q)
    assert level < 1.0 - d.q * float(np.dot(spec.disturbance, spec.disturbance))
    for s0 in st["sigma0"][-40:]:
        assert float(solve_V(sigma_to_zeta(s0), d.P, d.weights)) == pytest.approx(level, rel=1e-9)


def test_every_example_spec_loads_and_robust_toml_asks_for_what_issue_19_names():
    """Each spec under examples/specs/ passes the strict reader; robust.toml has the
    ranges (mass and inertias +-20 % of Table 1's), the rotors, the rigid body, the 1 ms
    semi-implicit sampled test and compare's noise."""
    from pathlib import Path

    from toolbox.design.spec import load_spec

    root = Path(__file__).resolve().parents[1] / "examples" / "specs"
    specs = {p.name: load_spec(p) for p in sorted(root.glob("*.toml"))}
    assert {"paper.toml", "rotors.toml", "robust.toml"} <= set(specs)
    r = specs["robust.toml"]
    for name in ("mass", "Ixx", "Iyy", "Izz"):
        lo, hi = r.uncertainty.ranges[name]
        nominal = getattr(r.params, name)
        assert lo == pytest.approx(0.8 * nominal, rel=1e-3)
        assert hi == pytest.approx(1.2 * nominal, rel=1e-3)
    assert r.rotors and r.rigid_body and r.sample_time == 1e-3 and r.law == "semi_implicit"
    assert r.integral_share() < 1
    from toolbox.design.classical import NOISE_LEVELS
    assert r.noise == tuple(NOISE_LEVELS)           # compare's noise level, as a box bound
