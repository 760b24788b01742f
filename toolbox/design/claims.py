"""Which claims a design makes: the one home of that rule.

A design (``qpid.design/1``) is a claim backed by the blocks of Eq. (29) its
certificate lists (``design.certificate["blocks"]``: ``a1`` .. ``a8``,
``b:XH+HX``, ``b:X``, ``c:<state>``, ``d:<state>,<state>``, ``e:thrust``,
``f:initial``) and by its spec (:meth:`fmu_qpid.artifacts.design.Design.design_spec`:
constraints, Delta, q, the bound on d, sigma_0 and whether sigma_0 must lie in
{V <= 1} ("inside") or satisfy Theorem 2's Eq. (32) ("theorem2")).
:func:`design_claims` turns those into :class:`Claim` objects; ``qpid verify``
(:mod:`toolbox.verify.check`) checks them, and a Monte Carlo campaign can sample
against the same list. A block the certificate does not list makes no claim:
``paper-sat`` (no (c), no (e)) claims no state bound and no thrust range.

What each kind covers (law, plant, set):

* ``decrease`` (block ``a<i>``): on the i-th vertex model of Lemma 1,
  zeta_dot = A_i zeta + B (ubar + d), under the unsaturated law of Eq. (30)
  (the saturated law of Eq. 53 coincides on V in [V_a, V_b]), the PD part
  (zeta_I + d = 0) decreases V at rate ``bound`` = gamma + kappa:
  dV/dt <= -bound on 0 < V <= 1 (the psi_dot coupling enters as V D, inside
  conv{+-G} for V <= 1); with the integral, Theorem 2's
  Vbar = V + q ||zeta_I + d||^2 obeys dVbar/dt <= -bound on {Vbar <= 1}.
  The nonlinear plant Eq. (17) inherits it only where Lemma 1's hypotheses
  hold (|phi| <= eps_5, |theta| <= eps_6, |psi_dot| <= eps_12,
  u1 in m g [1 - Delta, 1 + Delta]); the rigid-body model is not covered.
* ``state_bound`` (``c:<state>``): |sigma_j| <= ``bound`` = eps_j on the
  certified set {V <= 1} (hence on {Vbar <= 1}), any plant: it is a property
  of the set.
* ``pair_bound`` (``d:x,y``, ``d:vx,vy``): sigma_j^2 + sigma_{j+1}^2 <=
  ``bound``^2 on {V <= 1} (R(psi) is orthogonal, so zeta and sigma agree).
* ``thrust`` (``e:thrust``): on {Vbar <= 1} the acting vertical input
  ubar_3 + d_3 = K_3 y + (zeta_I + d)_3 stays within +-tau,
  tau = g((1 + Delta) cos eps_5 cos eps_6 - 1), so that
  m (ubar_3 + d_3 + g)/(cos phi cos theta) lies in ``bound`` =
  (m g (1 - Delta), m g (1 + Delta)) wherever |phi| <= eps_5, |theta| <= eps_6
  (Theorem 2's proof; the thrust the plant receives is m (ubar_3 + g)/(cos phi cos theta),
  which differs by m d_3/(cos phi cos theta)).
* ``rotor`` (``e:rotor<i>_level`` with ``e:rotor<i>_tilt``): on {Vbar <= 1}, wherever
  |phi| <= eps_5 and |theta| <= eps_6, the speed omega_i = sqrt((M^-1 u)_i) that
  the law commands (u1 = m (ubar_3 + g)/(cos phi cos theta), the torques ubar_1,
  ubar_2, ubar_4, ubar = K y + zeta_I) lies in ``bound`` = (rpm_min, rpm_max), for
  every d with |d_j| <= dbar_j, under the explicit laws (unsaturated, saturated, with a
  floor; continuous or held): no certified state asks for more than rotor i gives.
* ``torque`` (``e:tau_phi``, ``e:tau_theta``, ``e:tau_psi``): on {Vbar <= 1} the
  commanded torque |ubar_j| <= ``bound``, N m, for every d with |d_j| <= dbar_j, under
  the same laws.
* ``initial_set`` (``f:initial``): V(T(psi_0) sigma_0) <= ``bound``, 1 for
  "inside", 1 - q ||d||^2 for "theorem2" (Eq. 36), d the spec's bound.
* ``settling`` (blocks a1..a8 with f:initial): from sigma_0 with
  zeta_I(0) = 0, under the unsaturated law on the vertex models (Eq. 17 under
  Lemma 1's hypotheses), the state reaches 0 by T <= ``bound`` =
  Vbar(0)/gamma, Vbar(0) = V(sigma_0) + q ||d||^2, for any constant d with
  ||d|| <= ||d_spec||, provided Vbar(0) <= 1 (always for "theorem2"). For an
  "inside" design with Vbar(0) > 1 Theorem 2 does not apply with d; the claim
  is then T <= V(sigma_0)/gamma for d = 0 (``name`` "settling_d0").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fmu_qpid.coordinates import sigma_to_zeta
from fmu_qpid.artifacts.design import Design
from fmu_qpid.homogeneous import solve_V

__all__ = ["KINDS", "Claim", "design_claims"]

#: The kinds of claim, in the order :func:`design_claims` lists them.
KINDS = ("decrease", "state_bound", "pair_bound", "thrust", "rotor", "torque", "initial_set",
         "settling")


@dataclass(frozen=True)
class Claim:
    """One claim a design makes (module docstring: what each kind covers).

    Attributes
    ----------
    name : unique within a design, e.g. ``"decrease:a3"``, ``"bound:phi"``,
        ``"bound:x,y"``, ``"thrust"``, ``"rotor2"``, ``"torque:tau_psi"``,
        ``"initial_set"``, ``"settling"``.
    block : the certificate block (or blocks, comma-free names joined by
        ``"+"``) the claim rests on, e.g. ``"a3"``, ``"c:phi"``, ``"a1..a8+f:initial"``.
    kind : one of :data:`KINDS`.
    bound : decrease: the rate gamma + kappa (1/s); state_bound: eps_j (the
        state's unit); pair_bound: the radius; thrust: (u1_min, u1_max) in N;
        rotor: (rpm_min, rpm_max) in RPM; torque: the bound in N m; initial_set: the
        level V(zeta_0) may not exceed; settling: the time, s.
    description : one sentence: the quantity, the set, the law and the plant.
    """

    name: str
    block: str
    kind: str
    bound: float | tuple[float, float]
    description: str


def _blocks(design: Design) -> dict:
    cert = design.certificate or {}
    blocks = cert.get("blocks") or {}
    return dict(blocks) if isinstance(blocks, dict) else {}


def design_claims(design: Design) -> tuple[Claim, ...]:
    """The claims ``design`` makes, derived from its certificate blocks and spec.

    Returns
    -------
    tuple of Claim
        Ordered by :data:`KINDS`; within a kind, the decrease claims by vertex
        and the others in the order the certificate lists their blocks. Empty
        when the certificate lists no blocks.

    Raises
    ------
    ValueError
        If a block names a state or pair the spec has no bound for, (e) is
        listed for a spec without Delta or (f) for one without sigma0.
    """
    blocks = _blocks(design)
    spec = design.design_spec()
    cons = spec.constraints
    cert = design.certificate or {}
    kappa = float(cert.get("kappa", spec.kappa) or 0.0)
    rate = float(design.gamma) + kappa
    out: list[Claim] = []
    a_blocks = sorted((k for k in blocks if k.startswith("a") and k[1:].isdigit()),
                      key=lambda k: int(k[1:]))
    for k in a_blocks:
        out.append(Claim(
            f"decrease:{k}", k, "decrease", rate,
            f"vertex model A_{k[1:]} of Lemma 1 under the unsaturated law (Eq. 30): "
            f"dV/dt <= -{rate:.6g} for the PD part (zeta_I + d = 0) on 0 < V <= 1, and "
            f"dVbar/dt <= -{rate:.6g} with the integral on {{Vbar <= 1}}"))
    for k in blocks:
        if k.startswith("c:"):
            name = k[2:]
            if name not in cons.bounds:
                raise ValueError(f"{design.label}: certificate block {k!r}: the spec has no "
                                 f"bound on {name!r}")
            eps = float(cons.bounds[name])
            out.append(Claim(f"bound:{name}", k, "state_bound", eps,
                             f"|{name}| <= {eps:.6g} on the certified set {{V <= 1}} (any plant)"))
    for k in blocks:
        if k.startswith("d:"):
            pair = k[2:]
            radius = {"x,y": cons.xy, "vx,vy": cons.vxy}.get(pair)
            if radius is None:
                raise ValueError(f"{design.label}: certificate block {k!r}: the spec has no "
                                 f"radius for ({pair})")
            out.append(Claim(f"bound:{pair}", k, "pair_bound", float(radius),
                             f"the radius of ({pair}) <= {radius:.6g} on {{V <= 1}} (any plant)"))
    if "e:thrust" in blocks:
        if spec.Delta is None:
            raise ValueError(f"{design.label}: certificate block 'e:thrust' but the spec has "
                             "no Delta")
        mg = spec.params.mass * spec.params.g
        lo, hi = (1.0 - spec.Delta) * mg, (1.0 + spec.Delta) * mg
        out.append(Claim(
            "thrust", "e:thrust", "thrust", (lo, hi),
            f"m (ubar_3 + d_3 + g)/(cos phi cos theta) in [{lo:.6g}, {hi:.6g}] N on "
            f"{{Vbar <= 1}} with |phi| <= {cons.eps_phi:.6g}, |theta| <= {cons.eps_theta:.6g} "
            f"(the acting ubar_3 + d_3 within +-tau = {spec.thrust_tau:.6g} m/s^2)"))
    out.extend(_authority_claims(design, blocks))
    if "f:initial" in blocks and spec.sigma0 is None:
        raise ValueError(f"{design.label}: certificate block 'f:initial' but the spec has no "
                         "sigma0")
    if "f:initial" in blocks:
        level = spec.initial_level
        out.append(Claim(
            "initial_set", "f:initial", "initial_set", float(level),
            f"V(zeta_0) <= {level:.6g} ({spec.initial_condition!r}: "
            + ("Eq. 32, 1 - q||d||^2)" if spec.initial_condition == "theorem2" else "sigma_0 in {V <= 1})")))
        if a_blocks:
            V0 = float(solve_V(sigma_to_zeta(np.array(spec.sigma0)), design.P, design.weights))
            qd = spec.delta_d
            Vbar0 = V0 + qd
            span = f"{a_blocks[0]}..{a_blocks[-1]}+f:initial"
            if Vbar0 <= 1.0:
                out.append(Claim(
                    "settling", span, "settling", Vbar0 / float(design.gamma),
                    "from sigma_0 with zeta_I(0) = 0 and any constant "
                    f"||d|| <= {math.sqrt(qd / spec.q):.6g}, "
                    f"unsaturated law: T <= Vbar(0)/gamma = ({V0:.6g} + {qd:.6g})/{design.gamma:.6g} s"))
            else:
                out.append(Claim(
                    "settling_d0", span, "settling", V0 / float(design.gamma),
                    f"from sigma_0 with zeta_I(0) = 0 and d = 0 only (with the spec's d, "
                    f"Vbar(0) = {Vbar0:.4g} > 1, outside Theorem 2), unsaturated law: "
                    f"T <= V(sigma_0)/gamma = {V0:.6g}/{design.gamma:.6g} s"))
    order = {k: i for i, k in enumerate(KINDS)}
    return tuple(sorted(out, key=lambda c: order[c.kind]))


def _authority_claims(design: Design, blocks) -> list[Claim]:
    """The rotor and torque claims of the blocks e:rotor<i>_level/_tilt and e:tau_*."""
    spec = design.design_spec()
    p, cons = spec.params, spec.constraints
    where = (f"on {{Vbar <= 1}} with |phi| <= {cons.eps_phi:.6g}, |theta| <= "
             f"{cons.eps_theta:.6g}, every |d_j| <= dbar_j, the explicit laws")
    out = []
    for i in range(1, 5):
        pair = [f"e:rotor{i}_level", f"e:rotor{i}_tilt"]
        listed = [k for k in pair if k in blocks]
        if not listed:
            continue
        if len(listed) != 2 or not spec.rotors:
            raise ValueError(f"{design.label}: certificate blocks {listed}: a rotor claim needs "
                             f"both {pair} and a spec with rotors = true")
        out.append(Claim(f"rotor{i}", "+".join(pair), "rotor", (p.rpm_min, p.rpm_max),
                         f"the speed rotor {i} is commanded in [{p.rpm_min:.6g}, "
                         f"{p.rpm_max:.6g}] RPM {where}"))
    for k in blocks:
        if k.startswith("e:tau_"):
            name = k[2:]
            names = ("tau_phi", "tau_theta", "tau_psi")
            if spec.torque is None or name not in names:
                raise ValueError(f"{design.label}: certificate block {k!r}: the spec has no "
                                 "torque bound for it")
            bound = float(spec.torque[names.index(name)])
            out.append(Claim(f"torque:{name}", k, "torque", bound,
                             f"|commanded {name}| <= {bound:.6g} N m {where}"))
    return out
