"""The baseline artifact ``qpid.baseline/1``: a classical controller's gains, its safe
sample time and how it was tuned (the format: :mod:`fmu_qpid.baselines`, which runs it).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any


from fmu_qpid.artifacts import validate as val
from fmu_qpid.artifacts.design import Design, artifact_json
from fmu_qpid.artifacts.validate import InputError
from fmu_qpid.params import QuadrotorParams

SCHEMA = "qpid.baseline/1"
KINDS = ("lti", "cascade", "implicit")
#: The shipped baselines (``fmu_qpid/designs/<name>.json``): their names join the
#: built-in design names of :data:`fmu_qpid.artifacts.design.BUILTIN`
#: (:func:`fmu_qpid.artifacts.resolve.builtin_names`).
BASELINE_NAMES = ("lqr", "hinf", "cascade-pid", "hlqr")


def baseline_path(name: str) -> Path:
    """The path of a shipped baseline's JSON file, ``fmu_qpid/designs/<name>.json``
    (package data); whether it exists is not checked."""
    return Path(str(resources.files("fmu_qpid") / "designs" / f"{name}.json"))


# -- the artifact -------------------------------------------------------------------------
@dataclass(frozen=True)
class Baseline:
    """A classical baseline's gains and how they were found (``qpid.baseline/1``)."""

    name: str
    kind: str
    controller: Mapping[str, Any]
    params: QuadrotorParams = field(default_factory=QuadrotorParams)
    description: str = ""
    sample_time: Mapping[str, Any] = field(default_factory=dict)
    tuning: Mapping[str, Any] = field(default_factory=dict)
    provenance: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        w = "baseline"
        val.text(self.name, "name", w)
        val.text(self.kind, "kind", w, choices=KINDS)
        for key in ("controller", "sample_time", "tuning", "provenance"):
            val.table(getattr(self, key), key, w)
        if not isinstance(self.params, QuadrotorParams):
            raise val.fail(w, "params", self.params, "a QuadrotorParams")
        if self.kind != "implicit":
            safe = self.sample_time.get("safe_dt")
            if safe is not None:
                val.positive(safe, "sample_time.safe_dt", w)
        _check_controller(self)

    @property
    def safe_dt(self) -> float | None:
        """The artifact's safe sample time ``sample_time["safe_dt"]``, s (the hover-loop
        analysis of :mod:`toolbox.design.classical`), or None if none was computed."""
        v = self.sample_time.get("safe_dt")
        return None if v is None else float(v)

    def to_dict(self) -> dict[str, Any]:
        """The baseline as its ``qpid.baseline/1`` JSON object (module docstring): schema,
        name, kind, description, params (Table 1 fields) and the controller,
        sample_time, tuning and provenance tables, numpy arrays and scalars turned into
        lists and numbers; :meth:`from_dict` reads it back."""
        return {"schema": SCHEMA, "name": self.name, "kind": self.kind,
                "description": self.description, "params": self.params.to_dict(),
                "controller": val.jsonable(self.controller),
                "sample_time": val.jsonable(self.sample_time),
                "tuning": val.jsonable(self.tuning), "provenance": val.jsonable(self.provenance)}

    def to_json(self, path: str | Path | None = None) -> str:
        """The baseline as JSON text (:meth:`to_dict`, :func:`fmu_qpid.artifacts.design.artifact_json`)."""
        return artifact_json(self.to_dict(), path)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "baseline") -> Baseline:
        """A baseline from its JSON object (what :meth:`to_dict` writes).

        ``name``, ``kind`` and ``controller`` are required; ``params`` defaults to
        Table 1. ``where`` (e.g. the file) prefixes every message.

        Raises
        ------
        InputError
            For another schema, an unknown or missing field, or a controller table that
            does not fit its kind (the keys and shapes of the module docstring).
        """
        if not isinstance(data, Mapping):
            raise InputError(f"{where}: expected a JSON object, found {type(data).__name__}")
        if data.get("schema") != SCHEMA:
            raise InputError(f"{where}: schema = {data.get('schema')!r}: expected {SCHEMA!r}")
        known = ("schema", "name", "kind", "description", "params", "controller",
                 "sample_time", "tuning", "provenance")
        val.known_keys(data, known, where)
        missing = [k for k in ("name", "kind", "controller") if k not in data]
        if missing:
            raise InputError(f"{where}: missing field(s) {missing}")
        kw = {k: data[k] for k in known[1:] if k in data}
        if "params" in kw:
            kw["params"] = QuadrotorParams.from_dict(kw["params"], where=f"{where} 'params'")
        try:
            return cls(**kw)
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from None


def _check_controller(b: Baseline) -> None:
    c, w = b.controller, f"baseline {b.name!r} controller"
    if b.kind == "lti":
        val.known_keys(c, ("A", "B", "C", "D", "internal_names", "discretization"), w)
        A = val.matrix(c.get("A"), "A", w)
        n = A.shape[0]
        if A.shape != (n, n):
            raise val.fail(w, "A", "...", f"a square matrix (found {A.shape})")
        val.matrix(c.get("B"), "B", w, (n, 12))
        val.matrix(c.get("C"), "C", w, (4, n))
        val.matrix(c.get("D"), "D", w, (4, 12))
        names = c.get("internal_names")
        if not (isinstance(names, list) and len(names) == n and all(isinstance(s, str) for s in names)):
            raise val.fail(w, "internal_names", names, f"{n} names")
        val.text(c.get("discretization"), "discretization", w, choices=("tustin",))
    elif b.kind == "cascade":
        val.known_keys(c, CASCADE_KEYS, w)
        missing = [k for k in CASCADE_KEYS if k not in c]
        if missing:
            raise InputError(f"{w}: missing key(s) {missing}")
        for k in CASCADE_KEYS:
            v = c[k]
            if isinstance(v, list):
                val.vector(v, k, w, 3, lo=0.0)
            else:
                val.real(v, k, w, lo=0.0)
    else:
        val.known_keys(c, ("design",), w)
        Design.from_dict(c.get("design"), where=f"{w} design")


def implicit_design(b: Baseline) -> Design:
    """The qpid.design/1 an ``implicit`` baseline carries (the homogenised LQR)."""
    d = dict(b.controller["design"])
    d.setdefault("name", b.name)
    return Design.from_dict(d, where=f"baseline {b.name!r} design")


#: The cascade's parameters (units in :class:`CascadePID`'s docstring); 3-vectors are
#: (x, y, z) or (roll, pitch, yaw).
CASCADE_KEYS = ("pos_p", "vel_p", "vel_i", "vel_d", "vel_max_xy", "vel_max_up", "vel_max_down",
                "vel_d_cutoff_hz", "tilt_max", "thrust_min", "thrust_max", "att_p", "yaw_weight",
                "rate_max", "rate_p", "rate_i", "rate_d", "rate_int_lim", "rate_d_cutoff_hz",
                "torque_scale")

__all__ = ["SCHEMA", "KINDS", "BASELINE_NAMES", "CASCADE_KEYS", "Baseline", "baseline_path",
           "implicit_design"]
