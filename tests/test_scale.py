"""Scale (issue 19, item 6): Eq. (29) sees the inputs only through B Y, so the gamma_max
search runs in the inputs of a unit airframe (B = [0; I4]) and geometrically similar
airframes from 30 g to 2 kg with the same constraints, Delta, q, d and sigma_0 get one
gamma_max; the small one gets gains and a P as well conditioned as Table 1's, and its
design loads with the tables it wrote."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from conftest import spec_toml
from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid.params import DesignSpec

ROOT = Path(__file__).resolve().parents[1]
PAPER_TOML = ROOT / "examples" / "specs" / "paper.toml"
#: The gamma_max search stops within a relative 1e-3 below gamma_max (--tol).
SEARCH_TOL = 1e-3


def similar(mass: float) -> DesignSpec:
    """paper.toml with Table 1's airframe scaled to ``mass`` (lengths as mass^(1/3), so
    inertias as mass^(5/3))."""
    from toolbox.design.spec import load_spec

    doc = load_spec(PAPER_TOML).to_dict()
    f = mass / doc["params"]["mass"]
    s2 = f ** (2 / 3)
    doc["params"].update(mass=mass, Ixx=doc["params"]["Ixx"] * f * s2,
                         Iyy=doc["params"]["Iyy"] * f * s2, Izz=doc["params"]["Izz"] * f * s2,
                         L_roll=doc["params"]["L_roll"] * f ** (1 / 3),
                         L_pitch=doc["params"]["L_pitch"] * f ** (1 / 3))
    return DesignSpec.from_dict(doc)


@pytest.mark.slow
def test_similar_airframes_from_30_g_to_2_kg_share_gamma_max():
    from toolbox.design.lmi import synthesize

    res = {m: synthesize(similar(m)) for m in (0.03, 0.5, 1.07, 2.0)}
    g = [r.gamma_max for r in res.values()]
    assert max(g) / min(g) - 1 < SEARCH_TOL, g
    cond = {m: r.closed_loop()["P_condition"] for m, r in res.items()}
    # the back-off's effort bound is in each airframe's own units, so K and P differ with
    # the scale, but the 30 g design is no longer near-singular (it had cond(P) 1.4e9)
    assert cond[0.03] < 1e3 * cond[1.07], cond
    for r in res.values():
        ev = np.linalg.eigvalsh(r.P)
        assert r.closed_loop()["P_condition"] == pytest.approx(ev[-1] / ev[0], rel=1e-12)


@pytest.mark.slow
def test_a_30_g_design_loads_with_the_tables_it_wrote(tmp_path):
    """qpid design at Crazyflie scale (with its rotors' data) writes a design whose
    sample-time tables its own loader confirms, and prints cond(P)."""
    from click.testing import CliRunner

    from fmu_qpid.controller import ImplicitPID
    from toolbox.cli import main

    spec = similar(0.03)
    doc = spec.to_dict()
    doc["params"].update(k_thrust=2.522e-10, c_drag=8.554e-12, rpm_max=23873.0, g=9.81)
    path = tmp_path / "cf.toml"
    path.write_text(spec_toml(doc))
    out = tmp_path / "cf.json"
    r = CliRunner().invoke(main, ["design", "--spec", str(path), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "condition of P" in r.output
    c = ImplicitPID(str(out))              # the loader's checks: certificate and tables
    assert c.design.safe_dt > 0


ROTORS_TOML = ROOT / "examples" / "specs" / "rotors.toml"


def similar_with_rotors(mass: float, **design) -> str:
    """examples/specs/rotors.toml (Table 1 with its rotors as blocks e) scaled to ``mass``:
    lengths as mass^(1/3), inertias as mass^(5/3), k_thrust as mass (the same hover speed),
    c_drag and the torque disturbances as mass^(4/3), and the torque channels' q as
    mass^(-8/3), so that q_j d_j^2 and the integral ball's share of each rotor's authority
    stay the same; ``design`` adds keys to its [design] section. Returns the spec's TOML
    text."""
    import tomllib

    doc = tomllib.loads(ROTORS_TOML.read_text())
    f = mass / 1.07
    s = f ** (1 / 3)
    p = DesignSpec().params                     # Table 1 (rotors.toml gives mass and J only)
    doc["params"] = {"mass": mass, "Ixx": 6.85e-3 * f * s * s, "Iyy": 6.62e-3 * f * s * s,
                     "Izz": 1.29e-2 * f * s * s, "L_roll": p.L_roll * s, "L_pitch": p.L_pitch * s,
                     "k_thrust": p.k_thrust * f, "c_drag": p.c_drag * f * s,
                     "rpm_max": p.rpm_max}
    d, q = doc["design"]["disturbance"], doc["design"]["q"]
    doc["design"]["disturbance"] = [d[0] * f * s, d[1] * f * s, d[2], d[3] * f * s]
    t = (f * s) ** -2
    doc["design"]["q"] = [q * t, q * t, q, q * t]
    doc["design"].update(design)
    return spec_toml(doc)


@pytest.mark.slow
@pytest.mark.parametrize("mass, h", [(0.5, 1e-3), (2.0, 2e-3)])
def test_rotor_designs_of_other_sizes_fly_their_campaign_within_the_rotors(mass, h, tmp_path,
                                                                           qpid):
    """Issue 19's goal for airframes of other sizes, at 0.5 and 2 kg: the design of
    rotors.toml scaled to that mass, asked for a semi-implicit sampled test at 1 and 2 ms,
    returns (at 2 ms the 0.5 kg loop has an attracting rest point at V 0.058, which it
    approaches after the test's horizon, docs/sample-time.md);
    a campaign from its certified set then flies that tested period by default, covered,
    with the integral on: no divergence, no run leaving the set, no rotor clipped and no
    covered violation (docs/sample-time.md; at 30 g the integral's rate makes the test
    fail, so that design is not written)."""
    import json

    (tmp_path / "s.toml").write_text(similar_with_rotors(
        mass, sample_time=h, law="semi_implicit", sample_runs=4))
    code, out = qpid("design", "--spec", tmp_path / "s.toml", "--out", tmp_path / "s.json")
    assert code == 0, out
    assert "integral sweep time" in out and "(tau_psi)" in out, out   # yaw is the fastest
    code, out = qpid("campaign", "--design", tmp_path / "s.json", "--n", "16", "--workers", "1",
                     "--out", tmp_path / "camp")
    assert code == 0, out
    rep = json.loads((tmp_path / "camp" / "report.json").read_text())
    assert rep["covered"] and rep["n"] == 16, rep["why_not_covered"]
    assert rep["dt"] == h and "sampled" in rep["claims"], rep["claims"].keys()
    assert rep["diverged"] == 0 and rep["left_certified_set"]["runs"] == 0, out
    assert rep["rotor_saturated"]["runs"] == 0 and rep["violations_covered"] == 0, out
    rotor = [c for name, c in rep["claims"].items() if name.startswith("rotor")]
    assert len(rotor) == 4 and all(c["max_margin"] < 0 for c in rotor), rotor


@pytest.mark.slow
def test_the_30g_rotor_design_fails_its_sampled_test_and_is_not_written(tmp_path, qpid):
    """rotors.toml scaled to 30 g (torque channels' q as mass^(-8/3)): the integral is too
    fast for a 1 ms hold, so the sampled test fails, its message names the yaw integral's
    sweep time, and no design is written, instead of a design whose stated period does
    not fly (docs/sample-time.md)."""
    (tmp_path / "s.toml").write_text(similar_with_rotors(
        0.03, sample_time=1e-3, law="semi_implicit", sample_runs=4))
    code, out = qpid("design", "--spec", tmp_path / "s.toml", "--out", tmp_path / "s.json")
    words = " ".join(out.split())
    assert code == 1 and "the sampled loop fails at sample_time = 0.001 s" in words, out
    # the message names the cause: the yaw integral sweeps the PD range within a sample
    assert "whole command range within 5 periods in tau_psi" in words, out
    assert not (tmp_path / "s.json").exists()


def small_with_slow_yaw(mass: float, yaw: float, **design) -> str:
    """:func:`similar_with_rotors` at ``mass``, with the torque channels' q as J^-2 and the
    torque disturbances as J (q_j d_j^2 unchanged, the integral's rate in accelerations as
    at 1.07 kg), then the yaw q multiplied by ``yaw`` and its disturbance divided by
    sqrt(yaw) (q_psi d_psi^2 unchanged again): the yaw integral ``yaw`` times slower."""
    import tomllib

    doc = tomllib.loads(similar_with_rotors(mass, **design))
    j = (mass / 1.07) ** (5 / 3)                       # the inertias' factor
    base = tomllib.loads(ROTORS_TOML.read_text())["design"]
    q, d = base["q"], base["disturbance"]
    doc["design"]["q"] = [q / j ** 2, q / j ** 2, q, q / j ** 2 * yaw]
    doc["design"]["disturbance"] = [d[0] * j, d[1] * j, d[2], d[3] * j / math.sqrt(yaw)]
    return spec_toml(doc)


@pytest.mark.slow
def test_a_30g_design_whose_yaw_integral_is_slowed_flies_its_tested_period(tmp_path, qpid):
    """The 30 g airframe's design passes a 0.3 ms semi-implicit sampled test once its yaw
    integral is slowed (q_psi x 20, d_psi / sqrt(20)): the yaw sweep time is then about 8
    ms, where the test above fails at 1 ms with 0.009 ms. (Its flights pass at 1 ms too, but
    there the loop has an attracting rest point at V 0.147, far outside the set, which the
    test refuses conservatively; at 0.3 ms it lies at V 0.044, below the level.) A campaign
    at the tested period is covered and breaks nothing over its first 6 s: no divergence, no
    run leaving the set, no rotor clipped."""
    import json

    from toolbox.studies.sampled_check import integral_sweep_times

    (tmp_path / "s.toml").write_text(small_with_slow_yaw(
        0.03, 20.0, sample_time=3e-4, law="semi_implicit", sample_runs=4))
    code, out = qpid("design", "--spec", tmp_path / "s.toml", "--out", tmp_path / "s.json")
    assert code == 0, out
    d = load_design(tmp_path / "s.json")
    T = integral_sweep_times(d)
    assert T.min() == T[3] > 2e-3, T                  # yaw is the fastest, beyond 2 periods
    # (6 s of the transient, where the bounds are met or broken: the design's own test flew
    # its 30 runs to 2/gamma, and the campaign's end level is then not decided)
    code, out = qpid("campaign", "--design", tmp_path / "s.json", "--n", "16", "--workers", "1",
                     "--t-end", "6", "--out", tmp_path / "camp")
    assert code == 0, out
    rep = json.loads((tmp_path / "camp" / "report.json").read_text())
    assert rep["covered"] and rep["dt"] == 3e-4 and rep["violations_covered"] == 0, out
    assert rep["diverged"] == 0 and rep["left_certified_set"]["runs"] == 0, out
    assert rep["rotor_saturated"]["runs"] == 0, out
