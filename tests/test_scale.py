"""Scale (issue 19, item 6): Eq. (29) sees the inputs only through B Y, so the gamma_max
search runs in the inputs of a unit airframe (B = [0; I4]) and geometrically similar
airframes from 30 g to 2 kg with the same constraints, Delta, q, d and sigma_0 get one
gamma_max; the small one gets gains and a P as well conditioned as Table 1's, and its
design loads with the tables it wrote."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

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
    text = []
    for section, body in doc.items():
        text.append(f"[{section}]")
        for k, v in body.items():
            if v is None:
                continue
            text.append(f"{k} = " + (str(v).lower() if isinstance(v, bool) else
                                     f'"{v}"' if isinstance(v, str) else repr(v)))
    path = tmp_path / "cf.toml"
    path.write_text("\n".join(text) + "\n")
    out = tmp_path / "cf.json"
    r = CliRunner().invoke(main, ["design", "--spec", str(path), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "condition of P" in r.output
    c = ImplicitPID(str(out))              # the loader's checks: certificate and tables
    assert c.design.safe_dt > 0
