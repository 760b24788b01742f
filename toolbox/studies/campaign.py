"""Monte Carlo campaigns on dask: the claims of a design tested on many runs.

``qpid campaign`` draws n initial conditions in Theorem 2's set
(:func:`toolbox.sim.initial_sets.sample_initial_set`), simulates them with
:func:`toolbox.sim.batch.simulate_batch` in fixed chunks (:func:`chunk_size`) on a dask
cluster, and checks every claim of :func:`toolbox.design.claims.design_claims` on every
run. Results do not depend on the workers; finished chunks are written with checksums,
so a rerun resumes; a run is "covered" when a claim of the design speaks of it: every run
is a sampled loop, so only a design's passed sampled test (``[design] sample_time``) makes
claims a campaign counts; Theorem 2's are the continuous loop's (docs/campaigns.md).

Reproducibility, resume, coverage and the report: docs/campaigns.md; the folder:
docs/formats/campaign.md.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import socket
import time
from dataclasses import asdict, dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from fmu_qpid.artifacts.validate import finite_json
from fmu_qpid.artifacts.certificate import CheckedDesign
from fmu_qpid.artifacts.design import Design
from fmu_qpid.errors import QpidError
from fmu_qpid.params import STATE_NAMES, TORQUE_NAMES

from toolbox.sim.hold import flyable
from toolbox.sim.result import sample_count

__all__ = ["CampaignConfig", "chunk_size", "default_dt", "run_chunk", "run_campaign",
           "load_results", "evaluate", "CONTROLLERS", "CampaignInterrupted", "replay"]

#: --controller choices: the law each run uses (the design's gains throughout).
CONTROLLERS = {
    "design": "the law the design names (its saturation, its integral switch)",
    "pid": "the unsaturated implicit PID of Eq. (30) with the design's V floor",
    "pid-sat": "the saturated law of Eq. (53), (V_a, V_b) of the design or (0.2, 1)",
    "pd": "the implicit PD (no integral), saturation as the design",
}
#: grid of default sample times (s): the largest at most DEFAULT_DT_FRACTION of the safe
#: one is used
_DT_GRID = (1e-3, 5e-4, 4e-4, 2.5e-4, 2e-4, 1e-4, 5e-5, 4e-5, 2.5e-5, 2e-5, 1e-5)
#: The claims that keep a run inside Lemma 1's embedding (|phi|, |theta|, |psi_dot| and the
#: thrust within the spec's bounds): a campaign is covered only for a design that makes them.
LEMMA1_CLAIMS = frozenset({"bound:phi", "bound:theta", "bound:psi_dot", "thrust"})
#: tolerances of the checks (round-off of the simulation, not slack)
TOL_BOUND = 1e-9
TOL_DECREASE = 1e-9
#: The default sample time stays below this fraction of the safe one: the safe period is
#: the stability limit of the frozen held loop, not a period at which the sampled loop
#: keeps the continuous decrease rate gamma of Theorem 2 (paper.toml's design at 0.88 of
#: its safe period misses it by 2.5e-4 in V over its first samples, from a state with a
#: large initial rate; at half of it, never in 2000 runs).
DEFAULT_DT_FRACTION = 0.5


class CampaignInterrupted(QpidError, RuntimeError):
    """The campaign stopped before all chunks were written (Ctrl-C); rerun to resume."""


def chunk_size(n: int) -> int:
    """Runs per chunk for a campaign of n runs: ceil(n / 8) within [16, 500].

    The batch simulator costs ~250 us of fixed overhead per sample plus
    ~0.6 us per run (BENCHMARKS.md), so chunks of a few hundred runs use it
    well; eight or more chunks keep two to eight workers busy and bound what
    an interruption can lose; beyond 500 runs a chunk gains little and takes
    minutes.
    """
    if n < 1:
        raise ValueError(f"n = {n!r}; expected at least 1 run")
    return int(min(500, max(16, math.ceil(n / 8))))


def default_dt(safe: float) -> float:
    """The largest of 1 ms, 0.5 ms, 0.4 ms, 0.25 ms, ... at most :data:`DEFAULT_DT_FRACTION`
    of the safe sample time ``safe`` (s) of the controller the campaign flies."""
    limit = DEFAULT_DT_FRACTION * safe
    for h in _DT_GRID:
        if h <= limit:
            return h
    return limit


def _numbers(value: Any) -> bool:
    items = value if isinstance(value, (list, tuple)) else (value,)
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in items)


def noise_text(noise: float | tuple[float, ...]) -> str:
    """A noise level as the messages give it: one number, or the 12 per state."""
    if isinstance(noise, tuple):
        return "(" + ", ".join(f"{v:g}" for v in noise) + ") per state"
    return f"{noise:g}"


@dataclass(frozen=True)
class CampaignConfig:
    """Everything that decides a campaign's results (and nothing else).

    ``design`` is the design as a ``qpid.design/1`` dict (it travels to the
    workers); ``t_end`` and ``dt`` in s; ``noise`` the standard deviation of
    the measurement noise (sigma units), one number or 12 (one per state); ``noise_box``
    adds instead the bounded noise of the design's ``[design] noise``, uniform in its box
    (seeded per run; docs/theory/noise.md), or with ``noise_signal = "bias"`` a constant
    bias at a corner of that box (the corner seeded per run, :class:`toolbox.sim.batch.BiasNoise`);
    ``mismatch`` the half-width of the plant's mass and inertia factors; ``plant_ranges``
    draws each run's plant uniformly over the design spec's ``[uncertainty]`` (:func:`draw_plants`).
    """

    design: Mapping[str, Any]
    n: int
    seed: int = 0
    controller: str = "design"
    plant: str = "paper"
    mismatch: float = 0.0
    noise: float | tuple[float, ...] = 0.0
    noise_box: bool = False
    noise_signal: str = "uniform"
    dt: float = 1e-3
    t_end: float = 5.0
    chunk: int = 16
    boundary_fraction: float = 0.5
    V_floor: float | None = None
    discretization: str = "explicit"
    plant_ranges: bool = False

    def __post_init__(self) -> None:
        from fmu_qpid.controller import DISCRETIZATIONS

        if self.discretization not in DISCRETIZATIONS:
            raise ValueError(f"discretization = {self.discretization!r}; expected one of "
                             f"{list(DISCRETIZATIONS)}")
        if not (isinstance(self.n, int) and self.n >= 1):
            raise ValueError(f"n = {self.n!r}; expected an integer >= 1")
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller = {self.controller!r}; expected one of {list(CONTROLLERS)}")
        if self.plant not in ("paper", "rigid_body"):
            raise ValueError(f"plant = {self.plant!r}; expected 'paper' or 'rigid_body'")
        if not 0 <= self.mismatch < 1:
            raise ValueError(f"mismatch = {self.mismatch!r}; expected a fraction in [0, 1)")
        if isinstance(self.noise, (list, tuple)):       # (JSON gives a list)
            object.__setattr__(self, "noise", tuple(self.noise))
        lv = np.asarray(self.noise, dtype=float) if _numbers(self.noise) else None
        if lv is None or lv.shape not in ((), (12,)) or not np.all(np.isfinite(lv)) \
                or np.any(lv < 0):
            raise ValueError(f"noise = {self.noise!r}; expected a standard deviation >= 0 or "
                             "12 of them, one per state (sigma units)")
        if not isinstance(self.noise_box, bool):
            raise ValueError(f"noise_box = {self.noise_box!r}; expected true or false")
        if self.noise_box and self.noisy:
            raise ValueError(f"noise = {self.noise!r} and noise_box = true: choose one noise")
        if self.noise_box and not (self.design.get("spec", {}).get("design", {}) or {}).get("noise"):
            raise ValueError("noise_box = true but the design's spec has no [design] noise bound")
        from toolbox.sim.batch import BOX_SIGNALS

        if self.noise_signal not in BOX_SIGNALS:
            raise ValueError(f"noise_signal = {self.noise_signal!r}; expected one of "
                             f"{list(BOX_SIGNALS)}")
        if self.noise_signal != "uniform" and not self.noise_box:
            raise ValueError(f"noise_signal = {self.noise_signal!r} without noise_box: the "
                             "signal is of the [design] noise box")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt = {self.dt!r}; expected a sample time > 0")
        if not (math.isfinite(self.t_end) and self.t_end >= self.dt):
            raise ValueError(f"t_end = {self.t_end!r}; expected a horizon >= dt")
        if not (isinstance(self.chunk, int) and self.chunk >= 1):
            raise ValueError(f"chunk = {self.chunk!r}; expected an integer >= 1")
        if not isinstance(self.plant_ranges, bool):
            raise ValueError(f"plant_ranges = {self.plant_ranges!r}; expected true or false")
        if self.plant_ranges:
            if self.mismatch:
                raise ValueError("plant_ranges and mismatch both set: the plant is drawn "
                                 "over the spec's [uncertainty] or scaled by mismatch, not both")
            if "uncertainty" not in (self.design.get("spec") or {}):
                raise ValueError("plant_ranges = true: the design's spec has no [uncertainty] "
                                 "ranges to draw the plant from")

    @classmethod
    def make(cls, design: Design, n: int, **kw) -> "CampaignConfig":
        """A config with the defaults that follow from the design: dt, horizon, chunk, V floor
        (``design`` resolved by the caller, :func:`fmu_qpid.artifacts.resolve.load_design`).

        Without ``dt`` and ``discretization``, a design with a passed sampled test flies its
        tested law and period (the runs its claims speak of); any other design the explicit
        law at :func:`default_dt` of its frozen-V bound (findings)."""
        checked = flyable(design, recompute=False)    # (its tables confirmed)
        d = checked.design
        t_end_given = kw.get("t_end") is not None
        if not t_end_given:
            kw["t_end"] = round(1.25 / d.gamma, 3)
        if kw.get("chunk") is None:
            kw["chunk"] = chunk_size(n)
        if "V_floor" not in kw or kw["V_floor"] is None:
            vr = (d.sample_time or {}).get("V_range")
            kw["V_floor"] = float(vr[0]) if vr else None
        rec = (d.sample_time or {}).get("tested")
        if (kw.get("dt") is None and kw.get("discretization") is None and rec
                and rec.get("passed") and kw.get("controller", "design") == "design"):
            # the default of a design with a passed sampled test: what it tested (covered)
            kw["dt"], kw["discretization"] = float(rec["h"]), rec["law"]
        dt_given = kw.get("dt")
        # (a placeholder until the controller is known: the smallest default, so that any
        # horizon a default dt can sample passes the config's own checks)
        kw["dt"] = _DT_GRID[-1] if dt_given is None else dt_given
        cfg = cls(design=d.to_dict(), n=int(n), **{k: v for k, v in kw.items() if v is not None
                                                    or k == "V_floor"})._knowing(checked)
        if dt_given is None:         # the default dt: within the safe period of what it flies
            cfg = replace(cfg, dt=default_dt(cfg.controller_obj().safe_dt))._knowing(checked)
        if not t_end_given:          # the default horizon: a whole number of samples
            rec = cfg.tested_record()      # (at least the tested horizon, which it judges)
            T = cfg.t_end if rec is None else max(cfg.t_end, float(rec["horizon"]))
            cfg = replace(cfg, t_end=math.ceil(T / cfg.dt - 1e-9) * cfg.dt)._knowing(checked)
        sample_count(cfg.t_end, cfg.dt, "campaign")
        return cfg

    def _knowing(self, checked: CheckedDesign) -> "CampaignConfig":
        """This config with :attr:`checked` already known (``checked`` is of its design)."""
        if checked.design.to_dict() != dict(self.design):
            raise ValueError("CampaignConfig: the checked design is not this config's design")
        self.__dict__["checked"] = checked      # (what cached_property stores)
        return self

    @cached_property
    def checked(self) -> CheckedDesign:
        """The campaign's design with its certificate and sample-time tables checked, once
        per config (:func:`toolbox.sim.hold.flyable`): the controllers are built from it."""
        return flyable(Design.from_dict(self.design, where=str(self.design.get("name", "design"))),
                       recompute=False)

    @property
    def n_chunks(self) -> int:
        """The number of chunks, ceil(n / chunk)."""
        return -(-self.n // self.chunk)

    def chunk_runs(self, index: int) -> np.ndarray:
        """The global run indices of chunk ``index``."""
        return np.arange(index * self.chunk, min(self.n, (index + 1) * self.chunk))

    @property
    def noisy(self) -> bool:
        """Whether white measurement noise is added (``noise`` > 0 on some state)."""
        return bool(np.any(np.asarray(self.noise, dtype=float) > 0))

    def to_dict(self) -> dict[str, Any]:
        """The configuration as a JSON-ready dict of its fields (``design`` as a plain
        dict): what ``campaign.json`` holds and :meth:`digest` hashes."""
        out = {k: (dict(v) if k == "design" else list(v) if isinstance(v, tuple) else v)
               for k, v in asdict(self).items()}
        for key in ("noise_box", "plant_ranges"):   # (only when set: the digests of
            if out[key] is False:                   # earlier campaigns stay what they were)
                del out[key]
        if out["noise_signal"] == "uniform":
            del out["noise_signal"]
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "CampaignConfig":
        """The configuration :meth:`to_dict` wrote, its fields as keyword arguments
        (ValueError for an invalid value, TypeError for an unknown key)."""
        return cls(**dict(data))

    def digest(self) -> str:
        """A hash of the configuration: chunks of another campaign are never mixed in."""
        text = json.dumps(self.to_dict(), sort_keys=True, default=float)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def design_obj(self) -> Design:
        """The campaign's design, a :class:`~fmu_qpid.artifacts.design.Design` from ``design``
        (made and checked once: :attr:`checked`)."""
        return self.checked.design

    def controller_obj(self):
        """The controller every run flies, a new :class:`~fmu_qpid.controller.ImplicitPID`
        of the design as ``controller`` says (:data:`CONTROLLERS`): "design" its own law
        (its saturation and integral switch; unsaturated, the V floor ``V_floor``);
        "pid" unsaturated with the integral and the V floor; "pid-sat" the saturated law
        with the integral, the design's (V_a, V_b) or else (0.2, 1); "pd" no integral,
        the design's saturation or else the V floor."""
        from functools import partial

        from fmu_qpid.controller import ImplicitPID

        c, d = self.checked, self.checked.design     # (checked once: not again here)
        law = partial(ImplicitPID, discretization=self.discretization,
                      sample_time=self.dt if self.discretization == "semi_implicit" else None)
        if self.controller == "design":
            return law(c, V_floor=None if d.saturation else self.V_floor)
        if self.controller == "pid":
            return law(c, saturation=None, V_floor=self.V_floor, integral=True)
        if self.controller == "pid-sat":
            return law(c, saturation=d.saturation or (0.2, 1.0), integral=True)
        return law(c, integral=False, V_floor=None if d.saturation else self.V_floor)

    def covered(self) -> bool:
        """Whether the runs of this campaign are what a claim of the design speaks of: the
        law and period of its passed sampled test, on Eq. (17), exact measurements;
        :meth:`uncovered_because` lists what is not."""
        return not self.uncovered_because()

    def claim_level(self) -> float | None:
        """The level L of the set {Vbar <= L} the runs are drawn from: 1 on Eq. (17) and
        where a sampled test flew the rigid body (:meth:`tested_record`); the design's
        ``rigid_body_level`` on the rigid body for a design whose spec asks for it (its
        claim ``rigid_body``); None on the rigid body otherwise."""
        if self.plant == "paper" or self.tested_record() is not None:
            return 1.0
        spec = self.design_obj().design_spec()
        return spec.rigid_body_level if spec.rigid_body else None

    def tested_record(self) -> dict | None:
        """The design's sampled-test record (``sample_time["tested"]``) if this campaign flies
        what it tested: its law at its period on Eq. (17) (or on the rigid body, where the
        record has a passed ``rigid_body`` flight) with the integral, exact measurements or,
        with ``noise_box``, the noise of a passed noisy flight of that signal on that plant (plants of the
        spec's ``[uncertainty]`` included); else None. Such runs are covered for the claims
        a sampled run can judge (:data:`SAMPLED_KINDS`; under noise ``noise_level`` in place
        of ``sampled``)."""
        rec = (self.design_obj().sample_time or {}).get("tested")
        plant_tested = self.plant == "paper" or (
            self.plant == "rigid_body" and bool((rec or {}).get("rigid_body", {}).get("passed")))
        noise = (rec or {}).get("noise") or {}
        flown = noise if self.noise_signal == "uniform" else noise.get(self.noise_signal) or {}
        noise_tested = not self.noise_box or self.plant in (flown.get("flights") or {})
        if (not rec or not rec.get("passed") or self.discretization != rec["law"]
                or abs(self.dt - float(rec["h"])) > 1e-9 * float(rec["h"])
                or not plant_tested or self.mismatch or self.noisy or not noise_tested
                or self.controller != "design"):
            return None
        return rec

    def uncovered_because(self) -> list[str]:
        """Why the runs are not what a claim of the design speaks of (empty when they are):
        a law other than the unsaturated one with its integral, a plant other than Eq. (17)
        or one with mismatch or noise, a law and period other than those of a passed
        sampled test (``sample_time["tested"]``: a campaign flies the sampled loop, and
        only that test makes claims about it; Theorem 2's are the continuous loop's), or a
        certificate that keeps no state bound and thrust range (blocks (c) for phi,
        theta, psi_dot and (e)), so that nothing keeps the runs inside Lemma 1's
        embedding, whose vertices the decrease blocks are for."""
        from toolbox.design.claims import design_claims

        c = self.controller_obj()
        why = []
        tested = self.tested_record()
        if self.discretization != "explicit" and tested is None:
            why.append(f"{self.discretization} law (Theorem 2 and the frozen-V bound are for "
                       "the law as Eq. 30 states it)")
        if c.saturation is not None:
            why.append(f"saturated law {c.saturation} (Theorem 2 is for the unsaturated law)")
        if not c.integral:
            why.append("no integral (implicit PD)")
        level = self.claim_level()
        if self.plant != "paper" and level is None:
            why.append(f"plant {self.plant!r} (the certificate covers Eq. 17 under Lemma 1)")
        if level is not None and level < 1.0 and self.V_floor is not None and \
                self.V_floor >= level:
            why.append(f"V floor {self.V_floor:g} >= the rigid body's level {level:g} (its "
                       "claim is for the unsaturated law on {Vbar <= level})")
        if self.mismatch:
            why.append(f"plant mismatch +-{self.mismatch:g}")
        if self.noisy:
            why.append(f"measurement noise {noise_text(self.noise)}")
        if self.noise_box and tested is None:
            from toolbox.sim.batch import BOX_SIGNALS

            why.append(f"bounded measurement noise ({BOX_SIGNALS[self.noise_signal]}) "
                       "without a noisy flight of that signal in a passed sampled test at "
                       "this law, period and plant (the certificate is for exact "
                       "measurements; the noise claims are docs/theory/noise.md's)")
        safe = c.safe_dt
        if tested is None:
            if self.dt > safe * (1 + 1e-9):
                why.append(f"dt = {self.dt:g} s above the frozen-V bound {safe:.3g} s of the "
                           "law flown")
            why.append(f"no sampled test of the design backs dt = {self.dt:g} s with the "
                       f"{self.discretization} law (the frozen-V bound {safe:.3g} s leaves the "
                       "integral out and flies nothing; [design] sample_time asks for a "
                       "tested period, docs/sample-time.md)")
        missing = LEMMA1_CLAIMS - {cl.name for cl in design_claims(c.design)}
        if missing:
            why.append(f"the certificate keeps no {', '.join(sorted(missing))} (blocks c, e): "
                       "nothing keeps the runs inside Lemma 1's embedding")
        return why


# ---------------------------------------------------------------------------
# one chunk (runs on a worker)
# ---------------------------------------------------------------------------

#: The order of the columns of ``plant_factors``: true/nominal of each parameter.
PLANT_FACTORS = ("mass", "Ixx", "Iyy", "Izz", "k_thrust", "c_drag")
#: The claims a campaign judges when it flies a design's tested period and law
#: (:meth:`CampaignConfig.tested_record`): those a sampled run measures, and the level.
SAMPLED_KINDS = ("state_bound", "pair_bound", "thrust", "rotor", "torque", "initial_set",
                 "sampled")


def draw_plants(spec, runs, seed: int) -> np.ndarray:
    """Each run's plant, uniform over the spec's ``[uncertainty]`` box: the factors
    true/nominal of :data:`PLANT_FACTORS`, shape (N, 6) (1 for an exact parameter).
    Run k draws from (seed, k, 2) only, so a chunk's plants do not depend on the chunking."""
    runs = np.asarray(runs, dtype=np.int64)
    out = np.ones((runs.size, len(PLANT_FACTORS)))
    ranges = spec.uncertainty.ranges
    for i, k in enumerate(runs):
        g = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(k), 2)))
        for j, name in enumerate(PLANT_FACTORS):
            if name in ranges:
                nominal = getattr(spec.params, name)
                out[i, j] = g.uniform(*ranges[name]) / nominal
    return out


def plant_scale_of(factors: np.ndarray) -> dict[str, np.ndarray]:
    """:func:`toolbox.sim.batch.simulate_batch`'s ``plant_scale`` for factors (N, 6)."""
    f = np.asarray(factors, dtype=float)
    return {"mass": f[:, 0], "inertia": f[:, 1:4], "k_thrust": f[:, 4], "c_drag": f[:, 5]}


def within_every_plant(design: Design, s):
    """The samples ``s`` moved into the set Theorem 2 gives every plant of the range:
    sigma_0 dilated so that V(sigma_0) <= 1 - delta, delta the spec's worst integral share
    (docs/theory/uncertainty.md), from V(sigma_0) <= 1 - q ||d||^2; boundary runs stay on
    the boundary. ``Vbar0_sample`` becomes V + delta."""
    from dataclasses import replace as _replace

    from fmu_qpid.coordinates import dilation, sigma_to_zeta, zeta_to_sigma
    from fmu_qpid.params import q_norm2

    spec = design.design_spec()
    delta = spec.delta_d
    lam = (1.0 - delta) / (1.0 - q_norm2(design.q, s.d))
    r = np.asarray(design.weights, dtype=float)
    zeta = sigma_to_zeta(s.sigma0)
    zeta = np.stack([dilation(float(k), r) @ z for k, z in zip(lam, zeta)])
    V0 = s.V0 * lam
    return _replace(s, sigma0=zeta_to_sigma(zeta), V0=V0, Vbar0=V0 + delta)


def run_chunk(config: Mapping[str, Any], index: int) -> dict[str, np.ndarray]:
    """Sample and simulate chunk ``index`` of the campaign ``config`` (a dict).

    Returns flat numpy arrays, one entry per run (what the chunk file holds):
    the sample (run, sigma0, d, boundary, V0, Vbar0, mass_scale,
    inertia_scale) and the statistics of :class:`toolbox.sim.batch.BatchResult`.
    """
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    import warnings

    from toolbox.sim.batch import GaussianNoise, box_noise, simulate_batch
    from toolbox.sim.initial_sets import sample_initial_set

    cfg = CampaignConfig.from_dict(config)
    ctrl = cfg.controller_obj()
    runs = cfg.chunk_runs(index)
    t0 = time.perf_counter()
    s = sample_initial_set(ctrl.design, runs, cfg.seed, boundary_fraction=cfg.boundary_fraction,
                           mismatch=cfg.mismatch, level=cfg.claim_level() or 1.0)
    scale = ({"mass": s.mass_scale, "inertia": s.inertia_scale} if cfg.mismatch > 0 else None)
    factors = None
    if cfg.plant_ranges:
        s = within_every_plant(ctrl.design, s)
        factors = draw_plants(ctrl.design.design_spec(), runs, cfg.seed)
        scale = plant_scale_of(factors)
    noise = GaussianNoise(cfg.noise, cfg.seed, runs) if cfg.noisy else None
    if cfg.noise_box:
        noise = box_noise(cfg.noise_signal, ctrl.design.design_spec().noise, cfg.seed, runs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # a dt above the safe one is a finding, not an error
        res = simulate_batch(ctrl, s.sigma0, cfg.t_end, cfg.dt, d=s.d, model=cfg.plant,
                             noise=noise, plant_scale=scale, allow_unsafe=True,
                             vbar_of_plant=cfg.plant_ranges)
    out = {"run": s.run, "sigma0": s.sigma0, "d": s.d, "boundary": s.boundary, "V0_sample": s.V0,
           "Vbar0_sample": s.Vbar0, "mass_scale": s.mass_scale, "inertia_scale": s.inertia_scale}
    if factors is not None:
        out["plant_factors"] = factors
    out.update({k: np.asarray(v) for k, v in res.stats.items()})
    out["chunk"] = np.array(index)
    out["seed"] = np.array(cfg.seed)
    out["wall_time_s"] = np.array(time.perf_counter() - t0)
    out["worker"] = np.array(f"{socket.gethostname()}:{os.getpid()}")
    return out


# ---------------------------------------------------------------------------
# the directory
# ---------------------------------------------------------------------------

def _chunk_path(out: Path, index: int) -> Path:
    return out / "chunks" / f"chunk-{index:05d}.npz"


#: The campaign's manifest in its directory: schema, digest, config and the sha256 of
#: every chunk written ("chunks": {"index": hex}).
MANIFEST = "campaign.json"
_SCHEMA = "qpid.campaign/1"


def _manifest(out: Path) -> tuple[dict[str, Any], CampaignConfig]:
    """``DIR/campaign.json`` read and checked: its object and its configuration.

    Raises ValueError (InputError) naming the file and the key for a file that is not
    JSON (truncated), lacks a key, holds a config field that is not valid, a digest that
    does not match its config (the file was edited or damaged) or a chunk checksum that
    is not a sha256."""
    from fmu_qpid.artifacts.validate import InputError, read_text

    path = Path(out) / MANIFEST
    if not path.exists():
        raise InputError(f"{out} is not a campaign directory (no {MANIFEST})")
    text = read_text(path, "campaign file")
    label = f"campaign file {str(path)!r}"
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{label} is damaged (not valid JSON: {exc.msg} at line {exc.lineno}, "
                         f"column {exc.colno}; truncated?); use another --out or delete the "
                         "directory to start again") from None
    if not isinstance(doc, dict):
        raise InputError(f"{label}: expected a JSON object, found {type(doc).__name__}")
    for key in ("schema", "digest", "config"):
        if key not in doc:
            raise InputError(f"{label}: the key {key!r} is missing (damaged)")
    if doc["schema"] != _SCHEMA:
        raise InputError(f"{label}: schema = {doc['schema']!r}: expected {_SCHEMA!r}")
    if not isinstance(doc["config"], dict):
        raise InputError(f"{label}: config = {doc['config']!r}: expected an object")
    try:
        cfg = CampaignConfig.from_dict(doc["config"])
    except TypeError as exc:
        raise InputError(f"{label}: config: {exc}") from None
    except ValueError as exc:
        raise InputError(f"{label}: config: {exc}") from None
    if cfg.digest() != doc["digest"]:
        raise InputError(f"{label}: digest = {doc['digest']!r} does not match its config "
                         f"(whose digest is {cfg.digest()!r}): the file was edited or damaged")
    chunks = doc.setdefault("chunks", {})
    if not isinstance(chunks, dict):
        raise InputError(f"{label}: chunks = {chunks!r}: expected an object of chunk index "
                         "-> sha256")
    for k, v in chunks.items():
        if not (k.isdigit() and isinstance(v, str) and len(v) == 64
                and all(c in "0123456789abcdef" for c in v)):
            raise InputError(f"{label}: chunks.{k} = {v!r}: expected a chunk index and the "
                             "sha256 of its file (64 hex digits)")
    return doc, cfg


def _write_manifest(out: Path, doc: Mapping[str, Any]) -> None:
    from fmu_qpid.atomic import write_text

    write_text(Path(out) / MANIFEST, finite_json(doc, indent=1, default=float) + "\n",
               "campaign file")


def write_chunk(out: Path, cfg_digest: str, index: int, data: Mapping[str, np.ndarray]) -> Path:
    """Write a chunk durably (:func:`fmu_qpid.atomic.replacing`) with the sha256 of its
    bytes recorded in ``campaign.json`` (rewritten the same way) before the chunk is
    renamed into place, so that every chunk file on disk has its checksum (a process
    killed in between leaves a checksum without its file: the chunk counts as missing);
    a chunk whose file does not match is never read (:func:`chunk_status`)."""
    from fmu_qpid.atomic import replacing

    path = _chunk_path(out, index)
    path.parent.mkdir(parents=True, exist_ok=True)
    with replacing(path, f"campaign chunk {index}") as tmp:
        np.savez(tmp, campaign=np.array(cfg_digest), **data)
        doc, _ = _manifest(out)
        doc["chunks"][str(index)] = hashlib.sha256(tmp.read_bytes()).hexdigest()
        _write_manifest(out, doc)
    return path


def chunk_status(out: Path, cfg_digest: str, index: int,
                 checksums: Mapping[str, str] | None = None
                 ) -> tuple[dict[str, np.ndarray] | None, str | None]:
    """Chunk ``index`` of the campaign in ``out`` if it can be trusted: ``(arrays, None)``;
    ``(None, None)`` when it is not on disk; ``(None, why)`` when it is on disk and must
    not be merged - its bytes do not match the sha256 recorded in ``campaign.json``
    (``checksums``, read from there if None), it has no recorded checksum (an older
    version wrote it, or the manifest was edited), it does not load, or it is of another
    campaign."""
    out = Path(out)
    path = _chunk_path(out, index)
    if not path.exists():
        return None, None
    if not path.is_file():
        return None, "not a regular file"
    if checksums is None:
        checksums = _manifest(out)[0]["chunks"]
    expected = checksums.get(str(index))
    try:
        raw = path.read_bytes()
    except OSError as exc:
        return None, f"unreadable ({exc.strerror or exc})"
    if expected is None:
        return None, f"no checksum in {MANIFEST} (written by an older version, or edited)"
    if hashlib.sha256(raw).hexdigest() != expected:
        return None, "damaged (checksum mismatch)"
    import io

    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception:  # noqa: BLE001 - the checksum matched a file that is not a chunk
        return None, "damaged (does not load)"
    if str(data.get("campaign")) != cfg_digest or int(data.get("chunk", -1)) != index:
        return None, "of another campaign"
    return data, None


def read_chunk(out: Path, cfg_digest: str, index: int,
               checksums: Mapping[str, str] | None = None) -> dict[str, np.ndarray] | None:
    """The chunk's arrays, or None if absent or not to be trusted (:func:`chunk_status`)."""
    return chunk_status(out, cfg_digest, index, checksums)[0]


def prepare_dir(out: Path, cfg: CampaignConfig) -> None:
    """Create DIR (or check that it holds this campaign: ``campaign.json`` read and checked,
    :func:`_manifest`) and drop stale temporary files."""
    out.mkdir(parents=True, exist_ok=True)
    manifest = out / MANIFEST
    if manifest.exists():
        try:
            old, _ = _manifest(out)
        except ValueError:
            prev = _raw_config(manifest)
            if prev is not None and prev.get("digest") == cfg.digest():
                diff = sorted(k for k in set(prev["config"]) | set(cfg.to_dict())
                              if prev["config"].get(k) != cfg.to_dict().get(k))
                if diff:
                    from fmu_qpid.artifacts.validate import InputError

                    found = ", ".join(f"{k} = {prev['config'].get(k)!r}" for k in diff)
                    raise InputError(
                        f"campaign file {str(manifest)!r}: config {', '.join(diff)} edited or "
                        f"damaged ({found} under the digest of this command's campaign); use "
                        "another --out or delete the directory") from None
            raise
        if old["digest"] != cfg.digest():
            prev = old["config"]
            diff = sorted(k for k in set(prev) | set(cfg.to_dict())
                          if prev.get(k) != cfg.to_dict().get(k))
            raise ValueError(f"{out} holds another campaign (it differs in {', '.join(diff)}); "
                             "use another --out or the same options")
    else:
        _write_manifest(out, {"schema": _SCHEMA, "digest": cfg.digest(),
                              "config": cfg.to_dict(), "chunks": {}})
    chunks = out / "chunks"
    for pattern in (".*.tmp", ".*.tmp-*"):
        for stale in chunks.glob(pattern) if chunks.is_dir() else ():
            stale.unlink(missing_ok=True)


def _raw_config(manifest: Path) -> dict[str, Any] | None:
    """campaign.json's object with a "config" object, unchecked (None if it has none)."""
    try:
        doc = json.loads(manifest.read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) and isinstance(doc.get("config"), dict) else None


def load_config(out: Path) -> CampaignConfig:
    """The configuration of the campaign directory ``out`` (its ``campaign.json``, checked
    by :func:`_manifest`); ValueError naming the file and the key otherwise."""
    return _manifest(Path(out))[1]


# ---------------------------------------------------------------------------
# the campaign
# ---------------------------------------------------------------------------

@dataclass
class Progress:
    """What the progress callback receives after each chunk."""

    runs_done: int
    runs_total: int
    violations: int
    chunks_done: int
    chunks_total: int
    resumed: int
    elapsed_s: float
    events: list = field(default_factory=list)


def _violations(cfg: CampaignConfig, claims, data: Mapping[str, np.ndarray]) -> int:
    ev = evaluate_claims(cfg, claims, data)
    bad = np.zeros(len(data["run"]), dtype=bool)
    for c in ev.values():
        bad |= c["violated"]
    return int(bad.sum())


def run_campaign(cfg: CampaignConfig, out: str | Path, *, scheduler: str | None = None,
                 workers: int | None = None,
                 progress: Callable[[Progress], None] | None = None,
                 strict: bool = False,
                 notice: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run (or resume) the campaign into ``out``; returns :func:`evaluate`'s report.

    ``scheduler``: the address of a running ``dask scheduler``; otherwise a
    ``LocalCluster`` of ``workers`` single-threaded worker processes (default:
    the machine's cores). Raises :class:`CampaignInterrupted` on Ctrl-C, after
    cancelling what is in flight (the written chunks stay).

    A chunk on disk that cannot be trusted (:func:`chunk_status`: its bytes do not match
    the checksum in ``campaign.json``, ...) is never merged: it is recomputed, and
    ``notice`` receives "chunk K (FILE): why, recomputed" (also in the report's
    ``chunks_recomputed``); with ``strict`` it is refused instead (ValueError naming
    it, before any run). Another process running a campaign into ``out`` is refused by
    name (:class:`fmu_qpid.atomic.OutputBusy`).
    """
    from fmu_qpid import atomic
    from fmu_qpid.artifacts.validate import output_path

    out = output_path(out, "campaign directory", directory=True)
    out.mkdir(parents=True, exist_ok=True)
    lock = atomic.claim(out / MANIFEST, "campaign directory's file")
    try:
        return _run_campaign(cfg, out, scheduler, workers, progress, strict, notice)
    finally:
        atomic.release(lock)


def _run_campaign(cfg, out, scheduler, workers, progress, strict, notice):
    """run_campaign's work, with the directory's lock held."""
    from fmu_qpid.artifacts.validate import InputError

    from toolbox.design.claims import design_claims

    prepare_dir(out, cfg)
    digest = cfg.digest()
    claims = design_claims(cfg.design_obj())
    t0 = time.perf_counter()
    done: dict[int, dict] = {}
    checksums = _manifest(out)[0]["chunks"]
    recomputed = []
    for i in range(cfg.n_chunks):
        data, why = chunk_status(out, digest, i, checksums)
        if data is not None:
            done[i] = data
        elif why is not None:
            where = str(_chunk_path(out, i))
            if strict:
                raise InputError(f"campaign chunk {i} {where!r}: {why}; refused (--strict): "
                                 "delete it to recompute it")
            recomputed.append(f"chunk {i} ({where}): {why}, recomputed")
            if notice is not None:
                notice(recomputed[-1])
    resumed = len(done)
    viol = sum(_violations(cfg, claims, d) for d in done.values())

    def report(events=()):
        if progress is not None:
            progress(Progress(sum(len(d["run"]) for d in done.values()), cfg.n, viol, len(done),
                              cfg.n_chunks, resumed, time.perf_counter() - t0, list(events)))

    report()
    pending = [i for i in range(cfg.n_chunks) if i not in done]
    timing: dict[str, float] = {}
    if pending:
        from distributed import Client, LocalCluster, as_completed

        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        cluster = None
        client = None
        futures = []
        try:
            t_start = time.perf_counter()
            if scheduler:
                client = Client(scheduler, timeout="30s")
            else:
                cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1,
                                       threads_per_worker=1, processes=True,
                                       dashboard_address=None,
                                       silence_logs=50)  # workers' shutdown chatter; failures raise
                client = Client(cluster)
            timing["cluster_start_s"] = time.perf_counter() - t_start
            t_start = time.perf_counter()
            conf = cfg.to_dict()
            futures = client.map(run_chunk, [conf] * len(pending), pending, pure=False,
                                 key=[f"qpid-campaign-{digest}-{i}" for i in pending])
            for fut in as_completed(futures):
                data = fut.result()
                i = int(data["chunk"])
                write_chunk(out, digest, i, data)
                done[i] = data
                viol += _violations(cfg, claims, data)
                report([f"chunk {i} by {data['worker']}"])
            timing["tasks_s"] = time.perf_counter() - t_start
        except KeyboardInterrupt:
            for f in futures:
                f.cancel()
            raise CampaignInterrupted(
                f"interrupted: {len(done)} of {cfg.n_chunks} chunks are in {out}; "
                "run the same command again to resume") from None
        finally:
            if client is not None:
                client.close()
            if cluster is not None:
                cluster.close()
    rep = evaluate(cfg, load_results(out, cfg), claims)
    rep["wall_time_s"] = time.perf_counter() - t0
    rep["chunks_resumed"] = resumed
    rep["chunks_recomputed"] = recomputed
    rep["timing"] = timing
    return rep


def load_results(out: str | Path, cfg: CampaignConfig | None = None) -> dict[str, np.ndarray]:
    """All chunks of the campaign in ``out``, concatenated in run order."""
    out = Path(out)
    cfg = cfg or load_config(out)
    digest = cfg.digest()
    checksums = _manifest(out)[0]["chunks"]
    parts = []
    for i in range(cfg.n_chunks):
        d, why = chunk_status(out, digest, i, checksums)
        if d is None:
            state = "is missing" if why is None else f"{str(_chunk_path(out, i))!r}: {why}"
            raise ValueError(f"{out}: chunk {i} of {cfg.n_chunks} {state}; run the campaign "
                             "again (it recomputes it)")
        parts.append(d)
    keys = [k for k in parts[0] if parts[0][k].ndim >= 1]
    res = {k: np.concatenate([p[k] for p in parts]) for k in keys}
    res["chunk_wall_time_s"] = np.array([float(p["wall_time_s"]) for p in parts])
    res["chunk_worker"] = np.array([str(p["worker"]) for p in parts])
    return res


# ---------------------------------------------------------------------------
# claims against runs
# ---------------------------------------------------------------------------

_STATE_INDEX = {n: i for i, n in enumerate(STATE_NAMES)}


def evaluate_claims(cfg: CampaignConfig, claims, R: Mapping[str, np.ndarray]
                    ) -> dict[str, dict[str, Any]]:
    """Per claim: the measured value of each run, its bound, and which runs violate it.

    Returns ``{name: {"kind", "block", "value" (N,), "bound" (N,) or pair,
    "margin" (N,) value/bound - 1 (> 0: violated), "violated" (N,) bool,
    "claims" [names]}}``; the decrease claims of the eight vertices are one
    entry, since a trajectory does not tell which vertex it is on.
    """
    gamma = float(cfg.design["gamma"])
    N = len(R["run"])
    out: dict[str, dict[str, Any]] = {}
    dec = [c for c in claims if c.kind == "decrease"]
    if dec:
        rate = float(dec[0].bound)
        # decrease_excess is measured against the design's gamma; with kappa the
        # claimed rate is gamma + kappa, the excess grows by kappa t at most
        val = R["decrease_excess"]
        out["decrease"] = {"kind": "decrease", "block": "+".join(c.block for c in dec),
                           "claims": [c.name for c in dec], "bound": np.full(N, rate),
                           "value": val, "margin": val, "violated": val > TOL_DECREASE,
                           "what": "max over samples (while V > the law's lower V) of "
                                   "Vbar(t) - (Vbar(0) - gamma t)", "rate": rate,
                           "kappa_ignored": rate - gamma}
    for c in claims:
        if c.kind == "rigid_body" and cfg.plant == "rigid_body":
            # the rigid body's decrease on {Vbar <= L}, measured as the vertices' is
            val = R["decrease_excess"]
            out[c.name] = {"kind": c.kind, "block": c.block, "claims": [c.name],
                           "bound": np.full(N, float(c.bound)), "value": val, "margin": val,
                           "violated": val > TOL_DECREASE,
                           "what": "max over samples (while V > the law's lower V) of "
                                   "Vbar(t) - (Vbar(0) - gamma t), runs from {Vbar <= L}",
                           "rate": float(c.bound), "kappa_ignored": float(c.bound) - gamma}
        if c.kind == "state_bound":
            name = c.block.split(":", 1)[1] if ":" in c.block else c.name.split(":", 1)[-1]
            val = R["max_abs"][:, _STATE_INDEX[name]]
            b = float(c.bound)
            out[c.name] = {"kind": c.kind, "block": c.block, "claims": [c.name],
                           "bound": np.full(N, b), "value": val, "margin": val / b - 1,
                           "violated": val > b + TOL_BOUND, "what": f"max |{name}|"}
        elif c.kind == "pair_bound":
            pair = c.block.split(":", 1)[1] if ":" in c.block else c.name.split(":", 1)[-1]
            key = {"x,y": "max_xy", "vx,vy": "max_vxy"}[pair]
            val = R[key]
            b = float(c.bound)
            out[c.name] = {"kind": c.kind, "block": c.block, "claims": [c.name],
                           "bound": np.full(N, b), "value": val, "margin": val / b - 1,
                           "violated": val > b + TOL_BOUND, "what": f"max radius of ({pair})"}
        elif c.kind == "thrust":
            lo, hi = (float(v) for v in c.bound)
            vmin, vmax = R["u1_eff_min"], R["u1_eff_max"]
            margin = np.maximum((lo - vmin) / lo, (vmax - hi) / hi)
            out[c.name] = {"kind": c.kind, "block": c.block, "claims": [c.name],
                           "bound": (lo, hi), "value": np.column_stack([vmin, vmax]),
                           "margin": margin,
                           "violated": (vmin < lo - TOL_BOUND * hi) | (vmax > hi + TOL_BOUND * hi),
                           "what": "range of m (ubar_3 + d_3 + g)/(cos phi cos theta), N"}
        elif c.kind == "rotor":
            i = int(c.name[len("rotor"):]) - 1
            lo, hi = (float(v) ** 2 for v in c.bound)
            vmin, vmax = R["rotor_w2_min"][:, i], R["rotor_w2_max"][:, i]
            margin = np.maximum((lo - vmin) / hi, (vmax - hi) / hi)
            out[c.name] = {"kind": c.kind, "block": c.block, "claims": [c.name],
                           "bound": (lo, hi), "value": np.column_stack([vmin, vmax]),
                           "margin": margin, "violated": margin > TOL_BOUND,
                           "what": f"range of the commanded omega_{i + 1}^2 before clipping, "
                                   "RPM^2"}
        elif c.kind == "torque":
            j = TORQUE_NAMES.index(c.name.split(":", 1)[1])
            b = float(c.bound)
            val = R["torque_max"][:, j]
            out[c.name] = {"kind": c.kind, "block": c.block, "claims": [c.name],
                           "bound": np.full(N, b), "value": val, "margin": val / b - 1,
                           "violated": val > b * (1 + TOL_BOUND),
                           "what": f"max |commanded {c.name.split(':', 1)[1]}|, N m"}
        elif c.kind == "initial_set":
            # each run's own Theorem 2 condition V(zeta_0) <= 1 - q ||d||^2
            val = R["Vbar0"]
            out[c.name] = {"kind": c.kind, "block": c.block, "claims": [c.name],
                           "bound": np.ones(N), "value": val, "margin": val - 1,
                           "violated": val > 1 + TOL_BOUND,
                           "what": "Vbar(0) = V(zeta_0) + q ||d||^2 of the run (<= 1 by sampling)",
                           "spec_level": float(c.bound),
                           "above_spec_level": int(np.sum(R["V0"] > float(c.bound)))}
        elif c.kind == "settling":
            bound = R["Vbar0"] / gamma
            st = R["settling_time"]
            unsettled = np.isnan(st)
            # not settled by t_end: a violation only if t_end reaches the bound
            decided = ~unsettled | (cfg.t_end >= bound)
            margin = np.where(unsettled, np.where(decided, np.inf, np.nan), st / bound - 1)
            out[c.name] = {"kind": c.kind, "block": c.block, "claims": [c.name],
                           "bound": bound, "value": st, "margin": margin,
                           "undecided": int(np.sum(~decided)),
                           "violated": (unsettled & decided) | (st > bound + 1e-12),
                           "what": "settling time (toolbox.sim.metrics.settling_time on the samples) "
                                   "against the run's Vbar(0)/gamma, s",
                           "design_bound": float(c.bound)}
        elif c.kind == "sampled" and cfg.tested_record() is not None:
            rec = cfg.tested_record()
            b = float(c.bound)
            val = np.where(R["diverged"], np.inf, R["V_final"])
            undecided = np.full(N, cfg.t_end < float(rec["horizon"]) * (1 - 1e-9))
            out[c.name] = {"kind": c.kind, "block": c.block, "claims": [c.name],
                           "bound": np.full(N, b), "value": val, "margin": val / b - 1,
                           "undecided": int(np.sum(undecided)),
                           "violated": ~undecided & ~(val <= b * (1 + TOL_BOUND)),
                           "what": f"V of the true state at t_end (>= the tested horizon "
                                   f"{float(rec['horizon']):.4g} s; inf: diverged)"}
        elif c.kind == "noise_level" and cfg.noise_box:
            from toolbox.sim.batch import BOX_SIGNALS

            # (without the bounded noise the claim is not exercised: not counted)
            b = float(c.bound)
            val = R["V_max_settled"]
            undecided = np.isnan(val)
            out[c.name] = {"kind": c.kind, "block": c.block, "claims": [c.name],
                           "bound": np.full(N, b), "value": val, "margin": val / b - 1,
                           "undecided": int(np.sum(undecided)),
                           "violated": ~undecided & (val > b * (1 + TOL_BOUND)),
                           "what": "max V of the true state from the run's Vbar(0)/gamma on, "
                                   f"under {BOX_SIGNALS[cfg.noise_signal]} (NaN: t_end "
                                   "before it)"}
    return out


def evaluate(cfg: CampaignConfig, R: Mapping[str, np.ndarray], claims=None,
             worst: int = 5) -> dict[str, Any]:
    """The campaign report: per claim violations, worst cases, fractions; JSON-ready."""
    from toolbox.design.claims import design_claims

    claims = design_claims(cfg.design_obj()) if claims is None else claims
    if cfg.tested_record() is not None:       # (Theorem 2's decrease is not the sampled loop's)
        kinds = (set(SAMPLED_KINDS) - {"sampled"} | {"noise_level"} if cfg.noise_box
                 else set(SAMPLED_KINDS))     # (under noise V_claim stands for the end level)
        claims = [c for c in claims if c.kind in kinds]
    else:
        claims = [c for c in claims if c.kind != "sampled"]
    ev = evaluate_claims(cfg, claims, R)
    covered_cfg = cfg.covered()
    level = cfg.claim_level() or 1.0
    covered = np.full(len(R["run"]), covered_cfg) & (R["Vbar0"] <= level * (1 + TOL_BOUND))
    per: dict[str, Any] = {}
    any_bad = np.zeros(len(R["run"]), dtype=bool)
    for name, e in ev.items():
        bad = e["violated"]
        any_bad |= bad
        order = np.argsort(-np.nan_to_num(e["margin"], nan=-np.inf, posinf=1e300))[:worst]
        wc = []
        for i in order:
            v = e["value"][i]
            wc.append({"run": int(R["run"][i]), "value": v.tolist() if np.ndim(v) else _f(v),
                       "bound": (list(e["bound"]) if isinstance(e["bound"], tuple)
                                 else _f(e["bound"][i])),
                       "margin": _f(e["margin"][i]), "violated": bool(bad[i]),
                       "sigma0": R["sigma0"][i].tolist(), "d": R["d"][i].tolist(),
                       "Vbar0": _f(R["Vbar0"][i]), "covered": bool(covered[i]),
                       "replay": f"qpid campaign --replay DIR --run {int(R['run'][i])}"})
        per[name] = {"kind": e["kind"], "block": e["block"], "claims": e["claims"], "what": e["what"],
                     "violations_covered": int(np.sum(bad & covered)),
                     "violations_uncovered": int(np.sum(bad & ~covered)),
                     "max_margin": _f(np.nanmax(np.where(np.isinf(e["margin"]), np.nan, e["margin"]))
                                      if np.any(np.isfinite(e["margin"])) else math.nan),
                     "worst": wc}
        for k in ("spec_level", "above_spec_level", "design_bound", "rate", "undecided"):
            if k in e:
                per[name][k] = e[k]
        if e["kind"] == "settling":
            st, b = e["value"], e["bound"]
            ok = ~np.isnan(st)
            per[name]["settled"] = int(ok.sum())
            per[name]["ratio_to_bound"] = {
                "max": _f(np.max(st[ok] / b[ok])) if ok.any() else None,
                "median": _f(np.median(st[ok] / b[ok])) if ok.any() else None}
            per[name]["settling_time_s"] = {"max": _f(np.max(st[ok])) if ok.any() else None,
                                            "median": _f(np.median(st[ok])) if ok.any() else None}
            per[name]["bound_s"] = {"max": _f(np.max(b)), "median": _f(np.median(b))}
    left = ~np.isnan(R["t_left"])
    rep = {
        "schema": "qpid.campaign-report/1",
        "design": cfg.design.get("name"), "n": int(len(R["run"])), "seed": cfg.seed,
        "controller": cfg.controller, "plant": cfg.plant, "mismatch": cfg.mismatch,
        "plant_ranges": cfg.plant_ranges,
        "noise": cfg.to_dict()["noise"], "noise_box": cfg.noise_box,
        "noise_signal": cfg.noise_signal if cfg.noise_box else None, "dt": cfg.dt,
        "safe_dt": cfg.controller_obj().safe_dt, "t_end": cfg.t_end,
        "chunk": cfg.chunk, "n_chunks": cfg.n_chunks, "covered": bool(covered_cfg),
        "covered_runs": int(covered.sum()),
        "why_not_covered": None if covered_cfg else cfg.uncovered_because(),
        "claims": per,
        "runs_with_violations": int(any_bad.sum()),
        "violations_covered": int(np.sum(any_bad & covered)),
        "left_certified_set": {"runs": int(left.sum()), "fraction": _f(left.mean())},
        "rotor_saturated": {"runs": int(np.sum(R["rotor_saturated_samples"] > 0)),
                            "fraction": _f(np.mean(R["rotor_saturated_samples"] > 0)),
                            # the fraction of all samples at which the mixer clipped a rotor
                            "sample_fraction": _f(np.sum(R["rotor_saturated_samples"]) / (
                                len(R["run"]) * (sample_count(cfg.t_end, cfg.dt, "campaign") + 1)))},
        "diverged": int(np.sum(R["diverged"])),
        "boundary_runs": int(np.sum(R["boundary"])),
        "compute_s": _f(np.sum(R["chunk_wall_time_s"])) if "chunk_wall_time_s" in R else None,
        "workers": sorted(set(R["chunk_worker"].tolist())) if "chunk_worker" in R else None,
    }
    return rep


def _f(v) -> float | None:
    v = float(v)
    return None if math.isnan(v) else v


# ---------------------------------------------------------------------------
# replay one run
# ---------------------------------------------------------------------------

def replay(out: str | Path, run: int, dest: str | Path | None = None) -> dict[str, Any]:
    """Re-run run ``run`` of the campaign in ``out`` alone, with its trajectory recorded.

    Writes ``DEST/run-K.csv`` (the :class:`toolbox.sim.result.Result` signals)
    and ``run-K-position.png``, ``run-K-attitude.png``, ``run-K-V.png`` (V and u1)
    (default DEST: ``out/replay``); returns the run's numbers as stored and as
    replayed.
    """
    import warnings

    from toolbox.sim.batch import GaussianNoise, box_noise, simulate_batch
    from toolbox.studies.plots import plot_comparison

    out = Path(out)
    cfg = load_config(out)
    if not 0 <= run < cfg.n:
        raise ValueError(f"--run {run}: the campaign has runs 0..{cfg.n - 1}")
    index = run // cfg.chunk
    data, why = chunk_status(out, cfg.digest(), index)
    if data is None:
        raise ValueError(f"{out}: chunk {index} (run {run}) is not on disk; run the campaign first"
                         if why is None else f"campaign chunk {index} (run {run}) "
                         f"{str(_chunk_path(out, index))!r}: {why}; run the campaign again "
                         "(it recomputes it)")
    from fmu_qpid.artifacts.validate import output_path

    dest = output_path(Path(dest) if dest is not None else out / "replay", "replay folder",
                       directory=True)
    j = int(np.flatnonzero(data["run"] == run)[0])
    ctrl = cfg.controller_obj()
    scale = ({"mass": data["mass_scale"][j:j + 1], "inertia": data["inertia_scale"][j:j + 1]}
             if cfg.mismatch > 0 else None)
    if cfg.plant_ranges:
        scale = plant_scale_of(data["plant_factors"][j:j + 1])
    noise = GaussianNoise(cfg.noise, cfg.seed, [run]) if cfg.noisy else None
    if cfg.noise_box:
        noise = box_noise(cfg.noise_signal, cfg.design_obj().design_spec().noise, cfg.seed,
                          [run])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = simulate_batch(ctrl, data["sigma0"][j:j + 1], cfg.t_end, cfg.dt,
                             d=data["d"][j:j + 1], model=cfg.plant, noise=noise,
                             plant_scale=scale, allow_unsafe=True, record=True,
                             vbar_of_plant=cfg.plant_ranges)
    dest.mkdir(parents=True, exist_ok=True)
    r = res.result(0)
    r.meta.update({"campaign": str(out), "run": run, "seed": cfg.seed})
    r.to_csv(dest / f"run-{run}.csv")
    figs = []
    for kind, signals in (("position", ("x", "y", "z", "psi")),
                          ("attitude", ("phi", "theta", "psi_dot")),
                          ("V", ("V", "u1"))):
        p = dest / f"run-{run}-{kind}.png"
        plot_comparison({f"run {run}": r}, signals, p, dpi=90,
                        title=f"campaign {out.name}, run {run}: {kind}")
        figs.append(str(p))
    stored = {k: data[k][j] for k in ("settling_time", "V_max", "decrease_excess", "u1_eff_max",
                                      "u1_eff_min", "Vbar0")}
    again = {k: res.stats[k][0] for k in stored}
    diff = max(abs(float(stored[k]) - float(again[k])) for k in stored
               if np.isfinite(stored[k]) and np.isfinite(again[k]))
    return {"run": run, "chunk": index, "csv": str(dest / f"run-{run}.csv"), "figures": figs,
            "sigma0": data["sigma0"][j].tolist(), "d": data["d"][j].tolist(),
            "stored": {k: _f(v) for k, v in stored.items()},
            "replayed": {k: _f(v) for k, v in again.items()}, "max_difference": diff}
