"""Section 7's simulations as data.

Every scenario starts from Section 7's sigma_0 with the constant d and runs
6 s in continuous time. Choices the paper does not print are fields here and
are recorded in ``metrics.json``:

- ``V_floor``: the unsaturated law needs a lower bound on the V inside D_r to
  run past the settling instant (NOTES.md); the design's own
  (:attr:`fmu_qpid.artifacts.design.Design.V_floor`, the lower end of the V range of its
  safe sample time: 0.05 for ``paper-pid``) is used and reported.
- the delayed scenarios use the second K: the first cannot tolerate the 10 ms
  delay of Eq. (51) (its roll and yaw modes, ~180 1/s and ~2.8e3 1/s at V = 1).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

from fmu_qpid.controller import ImplicitPID
from fmu_qpid.artifacts.design import Design
from fmu_qpid.params import SECTION7_DISTURBANCE, SECTION7_SIGMA0

from toolbox.sim.result import Result
from toolbox.sim.simulate import Actuator, Perturbation, simulate_continuous

#: V_a, V_b of Section 7's saturated law (Eq. 52).
SECTION7_SATURATION = (0.2, 1.0)


@dataclass(frozen=True)
class Scenario:
    """One Section 7 simulation: which design, which law, which disturbances."""

    name: str
    design: str
    figures: tuple[int, ...]
    claim: str
    integral: bool = True
    saturated: bool = False
    #: the V floor of the unsaturated law: "design" (the design's own), a number or None
    V_floor: float | str | None = "design"
    perturbation: str | None = None
    delay: bool = False
    t_end: float = 6.0
    sigma0: tuple[float, ...] = SECTION7_SIGMA0
    d: tuple[float, ...] = SECTION7_DISTURBANCE
    overrides: dict[str, Any] = field(default_factory=dict)
    #: scipy integrator; LSODA switches between Adams and BDF as the loop
    #: stiffens near settling (Radau was seen to stall there at some q).
    method: str = "LSODA"
    #: fly the design even if its certificate does not hold (a sensitivity run
    #: that reuses a P with another q); the result's meta says "certified": False
    allow_uncertified: bool = False

    def controller(self, design: Design) -> ImplicitPID:
        """The scenario's controller: an ImplicitPID of ``design`` (the scenario's built-in
        design :attr:`design` names, resolved by the caller, or another) with ``overrides``
        applied, the integral switch, and either the saturated law (``saturated``: the
        design's (V_a, V_b), else Section 7's (0.2, 1)) or the V floor (``V_floor``;
        "design": :attr:`Design.V_floor`)."""
        d = design
        if self.overrides:
            d = replace(d, **self.overrides)
        # a design without a saturation of its own takes Section 7's (0.2, 1)
        sat = (d.saturation or SECTION7_SATURATION) if self.saturated else None
        floor = d.V_floor if self.V_floor == "design" else self.V_floor
        return ImplicitPID(d, integral=self.integral, saturation=sat,
                           V_floor=None if self.saturated else floor,
                           allow_uncertified=self.allow_uncertified)

    def run(self, design: Design, progress=None) -> Result:
        """Simulate the scenario in continuous time (``simulate_continuous``, ``method``).

        Parameters
        ----------
        design : Design
            The design flown: the built-in one :attr:`design` names
            (``load_design(scenario.design)``) or one that replaces it.
        progress : callable, optional
            Called with the time reached (s) after each delay segment (delayed
            scenarios only).

        Returns
        -------
        Result
            Its meta also holds the scenario's name, q, gamma, the mass (kg) and g (m/s^2).
        """
        ctrl = self.controller(design)
        res = simulate_continuous(
            ctrl, self.sigma0, self.t_end, d=self.d,
            perturbation=Perturbation(self.perturbation) if self.perturbation else None,
            actuator=Actuator() if self.delay else None, progress=progress, method=self.method)
        res.meta.update({"scenario": self.name, "q": ctrl.design.q, "gamma": ctrl.design.gamma,
                         "mass": ctrl.params.mass, "g": ctrl.params.g})
        return res


SCENARIOS: dict[str, Scenario] = {s.name: s for s in (
    Scenario("pid_d", "paper-pid", (2, 3, 4, 5),
             "settles before 1/gamma = 4.76 s within |phi|, |theta| <= pi/6, |psi_dot| <= 0.9"),
    Scenario("pd_d", "paper-pid", (6, 7), "without integral action the position keeps an offset",
             integral=False),
    Scenario("pid_d_f1", "paper-pid", (8, 9), "x, y stay within +-0.0215 after about 3 s",
             perturbation="f1"),
    Scenario("pid_d_f2", "paper-pid", (10, 11), "converges before 3.5 s", perturbation="f2"),
    Scenario("pid_delay", "paper-sat", (12,), "V chatters in (0.170, 0.370)", delay=True),
    Scenario("pid_delay_sat", "paper-sat", (13, 14, 15, 16, 17),
             "settles by t = 2 s without chattering", delay=True, saturated=True),
)}
