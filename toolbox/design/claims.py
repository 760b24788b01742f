"""Which claims a design makes: the one home of that rule.

:func:`design_claims` turns the blocks of Eq. (29) a design's certificate lists
(``a1`` .. ``a8``, ``b:...``, ``rigid_body:kappa``, ``c:<state>``, ``d:<state>,<state>``,
``e:thrust``, ``e:rotor<i>_level``/``_tilt``, ``e:tau_<axis>``, ``f:initial``) and its spec
into :class:`Claim` objects (``decrease``, ``rigid_body``, ``state_bound``, ``pair_bound``,
``thrust``, ``rotor``, ``torque``, ``initial_set``, ``settling``, and from a noise record
``noise``, ``noise_level``: docs/theory/noise.md), each with the law, plant and
set it covers; ``qpid verify`` and ``qpid campaign`` check the same list. A block the
certificate does not list makes no claim.

What each claim says (Theorem 2, Lemma 1, Eq. 32, 36): docs/theory/law.md
("The claims of a design").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from fmu_qpid.coordinates import sigma_to_zeta
from fmu_qpid.artifacts.design import Design
from fmu_qpid.dynamics import MODEL_WORDS
from fmu_qpid.homogeneous import solve_V
from fmu_qpid.params import TORQUE_NAMES

__all__ = ["KINDS", "Claim", "design_claims"]

#: The kinds of claim, in the order :func:`design_claims` lists them.
KINDS = ("decrease", "rigid_body", "state_bound", "pair_bound", "thrust", "rotor", "torque",
         "initial_set", "settling", "noise", "noise_level", "sampled")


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
    bound : decrease: the rate gamma + kappa (1/s); rigid_body: the rate gamma +
        kappa - kappa_rb (1/s), on {Vbar <= design.rigid_body_level}; state_bound: eps_j (the
        state's unit); pair_bound: the radius; thrust: (u1_min, u1_max) in N;
        rotor: (rpm_min, rpm_max) in RPM; torque: the bound in N m; initial_set: the
        level V(zeta_0) may not exceed; settling: the time, s; noise: L_u or L_rho (units
        of ubar, of ubar/s); noise_level: V_claim; sampled: the V level the sampled loop
        at the tested period ends below (``sample_time["tested"]``).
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
    n_A = 8
    for k in a_blocks:
        i = int(k[1:])
        model = (f"vertex model A_{i} of Lemma 1" if spec.uncertainty is None else
                 f"vertex model (A_{(i - 1) % n_A + 1}, B_{(i - 1) // n_A + 1}) of Lemma 1 and "
                 "the plants' input vertices")
        out.append(Claim(
            f"decrease:{k}", k, "decrease", rate,
            f"{model} under the unsaturated law (Eq. 30): "
            f"dV/dt <= -{rate:.6g} for the PD part (zeta_I + d = 0) on 0 < V <= 1, and "
            f"dVbar/dt <= -{rate:.6g} with the integral on {{Vbar <= 1}}"))
    if "rigid_body:kappa" in blocks:
        out.append(_rigid_body_claim(design, spec, a_blocks, kappa))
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
    out.extend(_authority_claims(design, spec, blocks))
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
                    + (f"||d|| <= {math.sqrt(qd / spec.q):.6g}, " if isinstance(spec.q, float)
                       else f"d with d^T P_I d <= {qd:.6g} (P_I = diag{tuple(spec.q)}), ")
                    + f"unsaturated law: T <= Vbar(0)/gamma = ({V0:.6g} + {qd:.6g})/{design.gamma:.6g} s"))
            else:
                out.append(Claim(
                    "settling_d0", span, "settling", V0 / float(design.gamma),
                    f"from sigma_0 with zeta_I(0) = 0 and d = 0 only (with the spec's d, "
                    f"Vbar(0) = {Vbar0:.4g} > 1, outside Theorem 2), unsaturated law: "
                    f"T <= V(sigma_0)/gamma = {V0:.6g}/{design.gamma:.6g} s"))
    out.extend(_noise_claims(design))
    out.extend(_sampled_claims(design))
    if spec.uncertainty is not None:
        out = [replace(c, description=c.description + _plants(spec)) for c in out]
    order = {k: i for i, k in enumerate(KINDS)}
    return tuple(sorted(out, key=lambda c: order[c.kind]))


def _sampled_claims(design: Design) -> list[Claim]:
    """The claim of a passed sampled test (``sample_time["tested"]``, docs/sample-time.md):
    the sampled loop at the tested period and law, integral on, ends below its V level
    by the test's horizon (a tested claim: so many runs, not a proof)."""
    rec = (design.sample_time or {}).get("tested")
    if not rec or not rec.get("passed"):
        return []
    return [Claim("sampled", "sample_time:tested", "sampled", float(rec["V_end_level"]),
                  f"tested, not proven: under the {rec['law'].replace('_', '-')} law at "
                  f"h = {rec['h']:g} s with the integral, V <= {rec['V_end_level']:g} by "
                  f"t = {rec['horizon']:.4g} s from {{Vbar <= 1}} on Eq. (17) (the test flew "
                  f"{rec['runs']} runs; the state, thrust and rotor claims hold for these runs too)")]


def _rigid_body_claim(design: Design, spec, a_blocks, kappa: float) -> Claim:
    """The claim of block rigid_body:kappa: the decrease on the rigid body (Eq. 5-14) at
    gamma + kappa - kappa_rb on {Vbar <= L} (docs/theory/lmis.md, "The rigid body as a
    perturbation")."""
    from fmu_qpid.artifacts.certificate import rigid_body_kappa

    if not spec.rigid_body or not a_blocks:
        raise ValueError(f"{design.label}: certificate block 'rigid_body:kappa' needs a spec "
                         "with rigid_body = true and the decrease blocks a1..a8")
    rate = float(design.gamma) + kappa - rigid_body_kappa(design)
    L = spec.rigid_body_level
    return Claim("rigid_body", f"{a_blocks[0]}..{a_blocks[-1]}+rigid_body:kappa", "rigid_body",
                 rate, f"rigid-body model (Eq. 5-14) under the unsaturated law (Eq. 30): "
                 f"dV/dt <= -{rate:.6g} for the PD part on 0 < V <= {L:.6g}, and dVbar/dt <= "
                 f"-{rate:.6g} with the integral on {{Vbar <= {L:.6g}}}")


def _plants(spec) -> str:
    """The plants a claim of a design with ``[uncertainty]`` covers, in words."""
    r = spec.uncertainty.ranges
    return ("; for every plant with " + ", ".join(f"{k} in [{lo:.6g}, {hi:.6g}]"
                                                  for k, (lo, hi) in r.items())
            + " (the controller's own [params] nominal; a-blocks are the pairs (A_i, B_j), "
            "d is seen as d_eff: docs/theory/uncertainty.md)")


def _authority_claims(design: Design, spec, blocks) -> list[Claim]:
    """The rotor and torque claims of the blocks e:rotor<i>_level/_tilt and e:tau_*
    (``spec``: the design's, as :func:`design_claims` read it)."""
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
            if spec.torque is None or name not in TORQUE_NAMES:
                raise ValueError(f"{design.label}: certificate block {k!r}: the spec has no "
                                 "torque bound for it")
            bound = float(spec.torque[TORQUE_NAMES.index(name)])
            out.append(Claim(f"torque:{name}", k, "torque", bound,
                             f"|commanded {name}| <= {bound:.6g} N m {where}"))
    return out


def _noise_claims(design: Design) -> list[Claim]:
    """The claims of a noise record (``certificate["noise"]``, docs/theory/noise.md): the
    Lipschitz bounds of the floored law (derived) and the level V_claim (tested)."""
    rec = (design.certificate or {}).get("noise")
    if not rec:
        return []
    keys = ("V_floor", "L_u", "L_rho", "V_1", "V_claim")   # (V_claim: claimed if tested)
    bad = [k for k in keys if not isinstance(rec, dict) or isinstance(rec.get(k), bool)
           or not isinstance(rec.get(k), (int, float))]
    if bad:
        raise ValueError(f"{design.label}: its certificate's noise record has no number for "
                         f"{bad}; re-design it (qpid design --out)")
    Vf = float(rec["V_floor"])
    where = (f"for a true state with V(zeta) in [{Vf:.4g}, 1] and a measurement error within "
             "[design] noise, the explicit law with V floored at V_floor")
    out = [Claim("noise:command", "n:noise", "noise", float(rec["L_u"]),
                 f"|ubar(zeta_m) - ubar(zeta)|_2 <= L_u = {rec['L_u']:.6g} {where}")]
    V1 = float(rec["V_1"])
    if design.integral and V1 <= 1.0:
        # (below V_floor the integral rate is not Lipschitz: only states whose noisy
        # measurements stay in {V >= V_floor}, V >= V_1, docs/theory/noise.md)
        out.append(Claim("noise:integral_rate", "n:noise", "noise", float(rec["L_rho"]),
                         f"|zeta_I'(zeta_m) - zeta_I'(zeta)|_2 <= L_rho = {rec['L_rho']:.6g} "
                         + where.replace(f"[{Vf:.4g}, 1]", f"[V_1, 1] = [{V1:.4g}, 1]")))
    tested = (design.sampled_test or {}).get("noise") or {}
    if tested.get("passed"):
        # (V_claim is a level of the sampled loop: claimed only where the sampled test
        # flew it with the noise, docs/theory/noise.md "The tested level")
        t = design.sampled_test
        models = " and ".join(MODEL_WORDS[m] for m in tested["flights"])
        bias = (" or constant at a corner of it" if (tested.get("bias") or {}).get("passed")
                else "")
        out.append(Claim(
            "noise:level", "n:noise+sample_time:tested", "noise_level", float(rec["V_claim"]),
            f"tested, not derived: V(zeta) <= V_claim = {rec['V_claim']:.6g} from the run's "
            f"settling bound Vbar(0)/gamma on, under the {t['law'].replace('_', '-')} law at "
            f"h = {t['h']:g} s with the integral and the measurement error uniform in "
            f"[design] noise{bias}, from {{Vbar <= 1}} on {models} (the test flew {t['runs']} runs "
            f"to t = {t['horizon']:.4g} s; the decrease under noise is {rec['decrease']})"))
    return out
