"""Tests of fmu_qpid.params (Table 1, constraints, design spec) and fmu_qpid.coordinates."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from fmu_qpid import coordinates as co
from fmu_qpid.params import (SECTION7_BOUNDS, SECTION7_DISTURBANCE, SECTION7_SIGMA0, Constraints,
                             PLAUSIBLE_BOUNDS, DesignSpec, QuadrotorParams)


# -- QuadrotorParams ----------------------------------------------------------------
def test_defaults_are_table_1():
    p = QuadrotorParams()
    expected = dict(g=9.8, mass=1.07, L_roll=0.2136, L_pitch=0.1758, Ixx=6.85e-3, Iyy=6.62e-3,
                    Izz=1.29e-2, k_thrust=1.93e-8, c_drag=0.26e-9)
    for name, value in expected.items():
        assert getattr(p, name) == value, name
    np.testing.assert_array_equal(p.inertia, [6.85e-3, 6.62e-3, 1.29e-2])
    assert p.rpm_max > p.rpm_min >= 0


@pytest.mark.parametrize("field, value", [
    ("mass", -1.0), ("mass", 0.0), ("Ixx", math.nan), ("Izz", math.inf), ("g", -9.8),
    ("k_thrust", 0.0), ("c_drag", math.nan), ("L_roll", -0.2), ("rpm_min", -1.0),
    ("mass", 1e5), ("g", 981.0), ("Ixx", 6.85e3 * 1e3), ("L_pitch", 175.8), ("rpm_max", 2e7),
])
def test_bad_params_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=rf"\b{field}\b"):
        QuadrotorParams(**{field: value})


def test_plausibility_bounds_are_inclusive_and_cover_table_1():
    table1 = QuadrotorParams()
    for name, (lo, hi) in PLAUSIBLE_BOUNDS.items():
        assert lo <= getattr(table1, name) <= hi, name
        if name != "rpm_min":   # rpm_max must stay above it
            assert getattr(QuadrotorParams(**{name: hi}), name) == hi
        if name != "rpm_max":
            assert getattr(QuadrotorParams(**{name: lo}), name) == lo
        with pytest.raises(ValueError, match=rf"{name} = .*{re.escape(f'[{lo:g}, {hi:g}]')}"):
            QuadrotorParams(**{name: hi * 1.01 + 1e-9})
    assert set(PLAUSIBLE_BOUNDS) == set(table1.to_dict())


def test_modelica_plant_declares_the_same_bounds():
    pytest.importorskip("pymoca")
    from toolbox.fmi.plant_fmu import translate_modelica

    plant = translate_modelica("QuadrotorQPID.PaperPlant")
    declared = {v.name: (v.min, v.max) for v in plant.parameters if v.name in PLAUSIBLE_BOUNDS}
    assert set(declared) == set(PLAUSIBLE_BOUNDS) - {"rpm_min", "rpm_max"}
    for name, bounds in declared.items():
        assert bounds == PLAUSIBLE_BOUNDS[name], name


@pytest.mark.parametrize("lo, hi", [(1000.0, 1000.0), (1000.0, 500.0)])
def test_rpm_max_must_exceed_rpm_min(lo, hi):
    with pytest.raises(ValueError, match="rpm_max"):
        QuadrotorParams(rpm_min=lo, rpm_max=hi)


def test_params_dict_round_trip_and_unknown_key():
    p = QuadrotorParams(mass=1.5, Izz=0.02)
    assert QuadrotorParams.from_dict(p.to_dict()) == p
    with pytest.raises(ValueError, match="masss"):
        QuadrotorParams.from_dict({"masss": 1.0})


def test_input_matrix():
    p = QuadrotorParams()
    B = p.input_matrix()
    expected = np.zeros((12, 4))
    expected[8:, :] = np.diag([1 / 6.85e-3, 1 / 6.62e-3, 1.0, 1 / 1.29e-2])
    assert B.shape == (12, 4)
    np.testing.assert_allclose(B, expected, rtol=1e-15, atol=0)
    assert np.all(B[:8] == 0)
    np.testing.assert_allclose(QuadrotorParams(Ixx=0.5).input_matrix()[8, 0], 2.0)


# -- Constraints ------------------------------------------------------------------------
def test_constraint_defaults_are_section_7():
    c = Constraints()
    assert c.eps_phi == pytest.approx(math.pi / 6)
    assert c.eps_theta == pytest.approx(math.pi / 6)
    assert c.eps_psi_dot == 0.9
    lo, hi = c.delta_range()
    assert lo == pytest.approx(1 / math.cos(math.pi / 6) ** 2 - 1) and hi == 1.0


@pytest.mark.parametrize("name", ["phi", "theta"])
def test_angle_bound_at_or_beyond_pi_over_2_rejected(name):
    for v in (math.pi / 2, 2.0):
        b = dict(SECTION7_BOUNDS, **{name: v})
        with pytest.raises(ValueError, match=name):
            Constraints(bounds=b)


def test_cos_product_below_half_rejected():
    # each angle < pi/2, but cos(1.0)^2 = 0.29 < 1/2 (Eq. 20)
    with pytest.raises(ValueError, match="1/2"):
        Constraints(bounds=dict(SECTION7_BOUNDS, phi=1.0, theta=1.0))
    with pytest.raises(ValueError, match="1/2"):
        Constraints(bounds=dict(SECTION7_BOUNDS, phi=1.2, theta=0.1))
    # just inside: cos(phi) cos(theta) = 0.5 exactly on the boundary is allowed
    c = Constraints(bounds=dict(SECTION7_BOUNDS, phi=math.acos(0.5 / math.cos(0.3)) - 1e-9, theta=0.3))
    assert c.cos_product >= 0.5


@pytest.mark.parametrize("name", ["foo", "x", "vx", "xy_radius"])
def test_unknown_state_name_rejected(name):
    with pytest.raises(ValueError, match=rf"unknown constraint '{name}'"):
        Constraints(bounds=dict(SECTION7_BOUNDS, **{name: 1.0}))
    with pytest.raises(ValueError, match=rf"unknown constraint '{name}'"):
        Constraints.from_dict({name: 1.0})


def test_missing_lemma1_bounds_filled_with_notice():
    notes = []
    c = Constraints.from_dict({"z": 2.0}, notice=notes.append)
    assert c.bounds["z"] == 2.0
    for name, value in SECTION7_BOUNDS.items():
        assert c.bounds[name] == value
    assert len(notes) == 3
    for name in SECTION7_BOUNDS:
        assert any(name in n for n in notes), (name, notes)
    notes.clear()
    c = Constraints.from_dict({"phi": 0.4, "theta": 0.3}, notice=notes.append)
    assert c.eps_phi == 0.4 and c.eps_theta == 0.3 and c.eps_psi_dot == 0.9
    assert len(notes) == 1 and "psi_dot" in notes[0]
    # constructing directly without them is an error, not a silent fill
    with pytest.raises(ValueError, match="psi_dot"):
        Constraints(bounds={"phi": 0.4, "theta": 0.3})


def test_constraints_dict_round_trip():
    c = Constraints(bounds=dict(SECTION7_BOUNDS, z=1.5, psi=0.3), xy=2.0, vxy=1.0, embedding_only=True)
    c2 = Constraints.from_dict(c.to_dict(), notice=lambda m: pytest.fail(m))
    assert c2 == c
    with pytest.raises(ValueError, match="xy"):
        Constraints(xy=-1.0)


# -- DesignSpec ---------------------------------------------------------------------------
def test_design_spec_defaults_and_derived():
    s = DesignSpec()
    assert s.disturbance == SECTION7_DISTURBANCE == (0.1, 0.1, 0.65, 0.1)
    assert s.params == QuadrotorParams() and s.constraints == Constraints()
    lo, hi = s.constraints.delta_range()
    assert lo <= s.Delta <= hi
    assert 0 < s.delta_d < 1
    assert s.delta_d == pytest.approx(s.q * (0.1 ** 2 * 3 + 0.65 ** 2))
    assert s.thrust_tau == pytest.approx(9.8 * ((1 + s.Delta) * 0.75 - 1))
    assert DesignSpec(Delta=None).thrust_tau is None
    s7 = DesignSpec(sigma0=SECTION7_SIGMA0)
    assert s7.sigma0 == (0.23, -0.22, 0, 0, 0, 0, 0.4, 0.15, 0, 0, 0, 0)
    assert all(isinstance(v, float) for v in s7.sigma0)


@pytest.mark.parametrize("Delta", [0.2, 1.0 / 0.75 - 1 - 1e-6, 1.0 + 1e-9, 1.5, -0.1, math.nan])
def test_Delta_outside_theorem_2_range_rejected(Delta):
    with pytest.raises(ValueError, match=r"Delta.*\[0\.333333, 1\]"):
        DesignSpec(Delta=Delta)


def test_Delta_range_follows_constraints():
    c = Constraints(bounds=dict(SECTION7_BOUNDS, phi=0.1, theta=0.1))
    lo = 1 / math.cos(0.1) ** 2 - 1
    DesignSpec(constraints=c, Delta=lo + 1e-6)        # fine here, rejected under Section 7
    with pytest.raises(ValueError, match="Delta"):
        DesignSpec(Delta=lo + 1e-6)
    for ok in (1.0 / 0.75 - 1, 0.7, 1.0):
        assert DesignSpec(Delta=ok).Delta == ok


def test_q_times_disturbance_norm_must_be_below_1():
    d2 = sum(v * v for v in SECTION7_DISTURBANCE)
    DesignSpec(q=0.99 / d2)
    for q in (1.0 / d2, 1.5 / d2):
        with pytest.raises(ValueError, match=r"q \* \|\|design.disturbance\|\|\^2"):
            DesignSpec(q=q)
    with pytest.raises(ValueError, match="q"):
        DesignSpec(q=-0.1)


@pytest.mark.parametrize("sigma0", [(0.0,) * 11, (0.0,) * 13, (math.nan,) + (0.0,) * 11])
def test_sigma0_wrong_length_or_non_finite_rejected(sigma0):
    with pytest.raises(ValueError, match="sigma0"):
        DesignSpec(sigma0=sigma0)


def test_disturbance_wrong_length_rejected():
    with pytest.raises(ValueError, match="disturbance"):
        DesignSpec(disturbance=(0.1, 0.1, 0.1))


@pytest.mark.parametrize("gamma", ["fast", "MAX", -0.1, 0.0, math.inf])
def test_bad_gamma_rejected(gamma):
    with pytest.raises(ValueError, match="gamma"):
        DesignSpec(gamma=gamma)


def test_design_spec_from_dict_rejects_unknown_sections_and_keys():
    with pytest.raises(ValueError, match="solver"):
        DesignSpec.from_dict({"solver": {}})
    with pytest.raises(ValueError, match="kapa"):
        DesignSpec.from_dict({"design": {"kapa": 0.1}})
    with pytest.raises(ValueError, match="kappa"):
        DesignSpec.from_dict({"design": {"kappa": -0.1}})
    with pytest.raises(ValueError, match="gamma"):
        DesignSpec.from_dict({"design": {"gamma": "fast"}})


def test_design_spec_dict_round_trip():
    specs = [
        DesignSpec(),
        DesignSpec(params=QuadrotorParams(mass=1.2),
                   constraints=Constraints(bounds=dict(SECTION7_BOUNDS, z=1.0), xy=0.5, embedding_only=True),
                   Delta=0.9, q=0.5, disturbance=(0.0, 0.1, 0.2, 0.3),
                   sigma0=tuple(np.linspace(-0.5, 0.5, 12)), gamma=0.21),
        DesignSpec(Delta=None, sigma0=None),         # no thrust block (e), no initial state (f)
        DesignSpec(sigma0=SECTION7_SIGMA0, gamma=0.1),
    ]
    for s in specs:
        d = s.to_dict()
        assert set(d) == {"params", "constraints", "design"}
        s2 = DesignSpec.from_dict(d)
        assert s2 == s
        assert s2.to_dict() == d
    notes = []
    assert DesignSpec.from_dict({}, notice=notes.append) == DesignSpec()
    assert len(notes) == 3


# -- coordinates ----------------------------------------------------------------------------
def T_reference(psi):
    """T(psi) = blkdiag(R^-1, R^-1, I2, I2, I2, I2), R = [[sin, cos], [-cos, sin]] (NOTES.md)."""
    R = np.array([[math.sin(psi), math.cos(psi)], [-math.cos(psi), math.sin(psi)]])
    T = np.eye(12)
    T[0:2, 0:2] = T[2:4, 2:4] = np.linalg.inv(R)
    return T


def test_sigma_zeta_round_trip_and_transform():
    rng = np.random.default_rng(0)
    for sigma in rng.normal(size=(20, 12)) * 3:
        zeta = co.sigma_to_zeta(sigma)
        T = co.transform(sigma[7])
        np.testing.assert_allclose(zeta, T @ sigma, rtol=1e-14, atol=1e-14)
        # entries cos, sin, 0, 1: LAPACK's inverse of a 2x2 rotation (cond 1) and two-term
        # sums are within a few eps (1e-15 = 4.5 eps; 1 ulp is seen)
        np.testing.assert_allclose(T, T_reference(sigma[7]), rtol=0, atol=1e-15)
        np.testing.assert_allclose(T.T @ T, np.eye(12), rtol=0, atol=1e-15)
        np.testing.assert_allclose(co.zeta_to_sigma(zeta), sigma, rtol=1e-14, atol=1e-14)
        assert zeta[7] == sigma[7]
        np.testing.assert_array_equal(zeta[4:], sigma[4:])
    # the input is not modified
    s = rng.normal(size=12)
    s0 = s.copy()
    co.sigma_to_zeta(s)
    co.zeta_to_sigma(s)
    np.testing.assert_array_equal(s, s0)


def test_transform_special_angles():
    sigma = np.zeros(12)
    sigma[:4] = [1.0, 2.0, 3.0, 4.0]
    sigma[7] = math.pi / 2          # R = I
    np.testing.assert_allclose(co.sigma_to_zeta(sigma)[:4], [1, 2, 3, 4], atol=1e-15)
    sigma[7] = 0.0                  # R = [[0, 1], [-1, 0]], R^-1 = [[0, -1], [1, 0]]
    np.testing.assert_allclose(co.sigma_to_zeta(sigma)[:4], [-2, 1, -4, 3], atol=1e-15)
    np.testing.assert_allclose(co.rotation(0.3) @ co.rotation(0.3).T, np.eye(2), atol=1e-15)


def test_batch_coordinates():
    rng = np.random.default_rng(1)
    S = rng.normal(size=(7, 12))
    Z = co.sigma_to_zeta(S)
    assert Z.shape == (7, 12)
    for s, z in zip(S, Z):
        np.testing.assert_allclose(z, co.transform(s[7]) @ s, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(co.zeta_to_sigma(Z), S, rtol=1e-14, atol=1e-14)


def A_of(E):
    """A(E) of Eq. (24) in 2x2 blocks: (1,2) = I, (2,3) = E, (3,5) = I, (4,6) = I."""
    A = np.zeros((12, 12))

    def put(bi, bj, M):
        A[2 * (bi - 1):2 * bi, 2 * (bj - 1):2 * bj] = M

    put(1, 2, np.eye(2))
    put(2, 3, E)
    put(3, 5, np.eye(2))
    put(4, 6, np.eye(2))
    return A


def test_weights_and_H():
    np.testing.assert_array_equal(co.WEIGHTS, [4, 4, 3, 3, 2, 2, 2, 2, 1, 1, 1, 1])
    np.testing.assert_array_equal(co.H, np.diag(co.WEIGHTS))


@pytest.mark.parametrize("lam", [1e-3, 0.37, 1.0, 2.5, 40.0])
def test_dilation_homogeneity_of_A_and_B(lam):
    rng = np.random.default_rng(2)
    E = np.diag(rng.uniform(5, 15, size=2))
    A = A_of(E)
    D = co.dilation(lam)
    np.testing.assert_allclose(D, np.diag(lam ** co.WEIGHTS), rtol=1e-15)
    np.testing.assert_allclose(D @ A @ np.linalg.inv(D), lam * A, rtol=1e-12, atol=0)
    B = QuadrotorParams().input_matrix()
    np.testing.assert_allclose(D @ B, lam * B, rtol=1e-14, atol=0)
    # group property and the generic-weights form
    np.testing.assert_allclose(co.dilation(lam) @ co.dilation(3.0), co.dilation(3.0 * lam), rtol=1e-13)
    np.testing.assert_allclose(co.dilation(lam, np.array([2.5, 1.0])), np.diag([lam ** 2.5, lam]), rtol=1e-15)


def test_dilation_rejects_a_wrong_A():
    """The check above can fail: a block from a weight-3 row to a weight-1 column has degree -2."""
    A = A_of(np.eye(2))
    A[2:4, 8:10] = np.eye(2)
    D = co.dilation(2.0)
    assert not np.allclose(D @ A @ np.linalg.inv(D), 2.0 * A)
