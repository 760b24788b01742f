"""Tests of fmu_qpid.artifacts.design: the qpid.design/1 JSON artifact."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fmu_qpid.coordinates import WEIGHTS
from fmu_qpid.artifacts.design import BUILTIN, SCHEMA, Design, builtin_path
from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid.artifacts.certificate import check_design
from fmu_qpid.params import (SECTION7_BOUNDS, SECTION7_DISTURBANCE, SECTION7_SIGMA0, DesignSpec,
                             QuadrotorParams)


def small_P(seed=0):
    """Identity-ish symmetric P with P > 0 and P H + H P > 0."""
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(12, 12))
    P = np.eye(12) + 0.02 * (M + M.T)
    H = np.diag(WEIGHTS)
    assert np.linalg.eigvalsh(P).min() > 0
    assert np.linalg.eigvalsh(P @ H + H @ P).min() > 0
    return P


def make_design(**kw):
    rng = np.random.default_rng(1)
    args = dict(name="unit", K=rng.normal(size=(4, 12)) * 10.0 ** rng.uniform(-3, 5, size=(4, 12)),
                P=small_P(), q=0.25, gamma=0.21)
    args.update(kw)
    return Design(**args)


def valid_dict():
    return json.loads(make_design().to_json())


def assert_same(a: Design, b: Design):
    assert a.name == b.name
    np.testing.assert_array_equal(a.K, b.K)
    np.testing.assert_array_equal(a.P, b.P)
    np.testing.assert_array_equal(a.weights, b.weights)
    np.testing.assert_array_equal(a.input_scaling, b.input_scaling)
    assert (a.q, a.gamma, a.saturation, a.integral) == (b.q, b.gamma, b.saturation, b.integral)
    assert dict(a.spec) == dict(b.spec)
    assert dict(a.certificate) == dict(b.certificate)
    assert dict(a.sample_time) == dict(b.sample_time)


# -- round trip ---------------------------------------------------------------------
def test_round_trip_defaults():
    d = make_design()
    text = d.to_json()
    data = json.loads(text)
    assert data["schema"] == SCHEMA == "qpid.design/1"
    assert data["saturation"] is None and data["integral"] is True
    d2 = Design.from_dict(data)
    assert_same(d, d2)
    np.testing.assert_array_equal(d2.weights, WEIGHTS)
    np.testing.assert_allclose(d2.input_scaling, QuadrotorParams().input_scaling())
    assert d2.safe_dt is None
    # B follows input_scaling
    np.testing.assert_allclose(d2.B, QuadrotorParams().input_matrix())


def test_round_trip_everything(tmp_path):
    spec = DesignSpec(gamma=0.1)
    d = make_design(name="custom", saturation=(0.2, 1.0), integral=False, q=0.5, gamma=0.1,
                    input_scaling=[100.0, 120.0, 1.0, 80.0], spec=spec.to_dict(),
                    certificate={"solver": "clarabel", "min_margin": 1.5e-9, "blocks": {"a1": True}},
                    sample_time={"safe_dt": 1e-3, "method": "zoh"})
    path = tmp_path / "custom.json"
    text = d.to_json(path)
    assert path.read_text() == text + "\n"
    for d2 in (Design.from_dict(json.loads(text)), load_design(path), load_design(str(path))):
        assert_same(d, d2)
        assert d2.saturation == (0.2, 1.0)
        assert d2.integral is False
        assert d2.safe_dt == 1e-3
        assert d2.design_spec() == spec
    assert load_design(d) is d
    # the name defaults to the file stem when absent
    data = json.loads(text)
    del data["name"]
    path2 = tmp_path / "stem-name.json"
    path2.write_text(json.dumps(data))
    assert load_design(path2).name == "stem-name"


def test_to_json_is_exact_for_floats():
    d = make_design(K=np.full((4, 12), 0.1) + np.arange(48).reshape(4, 12) * 1e-17 + 1 / 3)
    np.testing.assert_array_equal(Design.from_dict(json.loads(d.to_json())).K, d.K)


# -- load errors -------------------------------------------------------------------------
def _bad(mutate):
    data = valid_dict()
    mutate(data)
    return data


@pytest.mark.parametrize("mutate, match", [
    (lambda d: d.update(schema="qpid.design/2"), r"schema = 'qpid.design/2': expected 'qpid.design/1'"),
    (lambda d: d.pop("schema"), "schema = None: expected"),
    (lambda d: d.pop("K"), r"missing field\(s\) \['K'\]"),
    (lambda d: d.pop("P"), r"missing field\(s\) \['P'\]"),
    (lambda d: d.update(K=np.zeros((4, 11)).tolist()), r"K = .*: expected a 4 x 12 matrix .*found 4 x 11"),
    (lambda d: d.update(K=np.zeros((12, 4)).tolist()), r"K = .*found 12 x 4"),
    (lambda d: d.update(K=[[1.0] * 12] * 3 + [[1.0] * 11]), "K = .*: expected a 4 x 12 matrix"),
    (lambda d: d.update(K=[["a"] * 12] * 4), "K = .*: expected a 4 x 12 matrix of finite numbers"),
    (lambda d: d.update(K=[[True] * 12] * 4), "K = .*: expected a 4 x 12 matrix of finite numbers"),
    (lambda d: d["K"][0].__setitem__(0, float("nan")), "K = .*: expected a 4 x 12 matrix of finite"),
    (lambda d: d.update(P=(-np.eye(12)).tolist()), r"'P': P is not positive definite"),
    (lambda d: d.update(P=(np.eye(12) + np.triu(np.ones((12, 12)), 1) * 0.1).tolist()),
     "'P' is not symmetric"),
    (lambda d: d.update(bogus=1), r"unknown key\(s\) \['bogus'\]"),
    (lambda d: d.update(saturation=[1, 0.5]), r"saturation = \[1, 0.5\]: expected \[V_a, V_b\]"),
    (lambda d: d.update(saturation=[0.2, 0.5, 1.0]), "saturation = .*: expected 2 finite numbers"),
    (lambda d: d.update(saturation=[0.0, 1.0]), "saturation = .*: expected 2 finite numbers, each > 0"),
    (lambda d: d.update(saturation=0.5), "saturation = 0.5: expected 2"),
    (lambda d: d.update(saturation=["0.2", 1.0]), "saturation = .*: expected 2"),
    (lambda d: d.update(q=-1.0), "q = -1.0: expected a finite number > 0"),
    (lambda d: d.update(q=None), "q = None: expected a finite number > 0"),
    (lambda d: d.update(q="2.0"), "q = '2.0': expected a finite number > 0"),
    (lambda d: d.update(q=True), "q = True: expected a finite number > 0"),
    (lambda d: d.update(gamma=0.0), "gamma = 0.0: expected"),
    (lambda d: d.update(weights=[1.0] * 11), "weights = .*: expected 12 finite numbers"),
    (lambda d: d.update(weights=["4"] * 12), "weights = .*: expected 12 finite numbers"),
    (lambda d: d.update(input_scaling=[1.0, 1.0, -1.0, 1.0]), "input_scaling = .*: expected 4"),
    (lambda d: d.update(integral="false"), "integral = 'false': expected true or false"),
    (lambda d: d.update(integral=0), "integral = 0: expected true or false"),
    (lambda d: d.update(spec=[1]), r"spec = \[1\]: expected a table"),
    (lambda d: d.update(spec={"params": {"mass": "heavy"}}),
     r"mass = 'heavy': expected a number in \[0.001, 10000\]"),
    (lambda d: d.update(sample_time=[1e-3]), r"sample_time = \[0.001\]: expected a table"),
    (lambda d: d.update(name=3), "name = 3: expected a string"),
])
def test_load_errors(mutate, match):
    data = _bad(mutate)
    with pytest.raises(ValueError, match=match):
        Design.from_dict(data, where="broken.json")
    with pytest.raises(ValueError, match=r"^broken\.json: "):
        Design.from_dict(data, where="broken.json")


def test_P_H_plus_H_P_not_pd_rejected():
    # P > 0 but the (x, phi_dot) block of P H + H P is [[8, 4.5], [4.5, 2]], det < 0
    P = np.eye(12)
    P[0, 8] = P[8, 0] = 0.9
    data = valid_dict()
    data["P"] = P.tolist()
    with pytest.raises(ValueError, match=r"P H \+ H P is not positive definite"):
        Design.from_dict(data)


def test_not_an_object_rejected():
    with pytest.raises(ValueError, match="JSON object"):
        Design.from_dict([1, 2, 3])


def test_load_design_missing_path_names_it_and_lists_builtins(tmp_path):
    missing = tmp_path / "no-such-design.json"
    with pytest.raises(ValueError) as exc:
        load_design(missing)
    msg = str(exc.value)
    assert str(missing) in msg
    for name in BUILTIN:
        assert name in msg
    assert set(BUILTIN) == {"paper-pid", "paper-sat"}


def test_load_design_invalid_json(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_design(path)


def test_load_design_reports_where(tmp_path):
    path = tmp_path / "wrong.json"
    data = valid_dict()
    data["K"] = [[0.0] * 12] * 3
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"wrong\.json'?: K = .*found 3 x 12"):
        load_design(path)


#: Section 7: the first K certifies gamma = 0.21, the second (saturated, V_a = 0.2,
#: V_b = 1, state constraints dropped) gamma = 0.1
SECTION7_GAMMA = {"paper-pid": 0.21, "paper-sat": 0.1}
SECTION7_SATURATION = {"paper-pid": None, "paper-sat": (0.2, 1.0)}


@pytest.mark.parametrize("name", BUILTIN)
def test_builtin_designs(name):
    """The shipped designs exist (a missing one is a failure, not a skip), load, and carry
    the spec of Section 7 that their certificate holds for."""
    assert builtin_path(name).is_file(), f"{builtin_path(name)} is missing"
    d = load_design(name)
    assert d.name == name
    assert d.K.shape == (4, 12) and d.P.shape == (12, 12)
    assert np.all(np.isfinite(d.K)) and np.all(np.isfinite(d.P))
    np.testing.assert_array_equal(d.P, d.P.T)
    assert np.linalg.eigvalsh(d.P).min() > 0
    assert d.gamma == SECTION7_GAMMA[name] and d.saturation == SECTION7_SATURATION[name]
    assert d.q > 0
    # the spec it carries is Section 7's: Table 1, |phi|, |theta| <= pi/6, |psi_dot| <= 0.9,
    # d = (0.1, 0.1, 0.65, 0.1), sigma0 of Section 7; it round-trips, and it is the one the
    # certificate is checked against (every block it asks for holds)
    spec = d.design_spec()
    assert spec.params == QuadrotorParams()
    assert spec.constraints.bounds == SECTION7_BOUNDS
    assert spec.disturbance == SECTION7_DISTURBANCE and spec.sigma0 == SECTION7_SIGMA0
    assert DesignSpec.from_dict(spec.to_dict()) == spec
    rooms = check_design(d)
    assert rooms and all(b.held for b in rooms.values()), [b.name for b in rooms.values()
                                                            if not b.held]
    assert set(rooms) == set(d.certificate["blocks"])
