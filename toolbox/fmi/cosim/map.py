"""The map file of the co-simulation: reading it (:class:`CosimMap`), completing it by
name (:func:`default_map`) and checking it against the two components (:func:`check_wiring`:
wiring, FMI types, setpoints, parameters and start values).

A map (TOML) connects variables by name, ``value = sign * scale * source + offset``;
whatever it leaves out is connected by name. The format: docs/formats/map.md.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fmu_qpid.artifacts import validate as val
from fmu_qpid.params import INPUT_NAMES, SECTION7_DISTURBANCE, SECTION7_SIGMA0, STATE_NAMES

from toolbox.fmi.plant_fmu import MAX_STEP_NAME
from toolbox.design.spec import read_toml

if TYPE_CHECKING:
    from toolbox.fmi.cosim.components import Component


@dataclass(frozen=True)
class Connection:
    """target = sign * scale * source + offset."""

    source: str
    target: str
    scale: float = 1.0
    offset: float = 0.0
    sign: float = 1.0

    @property
    def gain(self) -> float:
        """sign * scale, the factor on the source."""
        return self.sign * self.scale

    @property
    def identity(self) -> bool:
        """Whether the connection passes the source on unchanged (gain 1, offset 0)."""
        return self.gain == 1.0 and self.offset == 0.0


@dataclass(frozen=True)
class CosimMap:
    """What a map file says (module docstring): the connections controller input <- plant
    output (``to_controller``) and plant input <- controller output (``to_plant``), the
    plant's parameters, start values and constant inputs, the controller's parameters
    and the constant setpoint (x_ref, y_ref, z_ref in m, psi_ref in rad); ``source``
    names where it came from, for messages."""

    to_controller: tuple[Connection, ...] = ()
    to_plant: tuple[Connection, ...] = ()
    plant_parameters: Mapping[str, Any] = field(default_factory=dict)
    plant_start: Mapping[str, Any] = field(default_factory=dict)
    plant_inputs: Mapping[str, float] = field(default_factory=dict)
    controller_parameters: Mapping[str, Any] = field(default_factory=dict)
    setpoint: Mapping[str, float] = field(default_factory=dict)
    source: str = "default (same names)"

    @classmethod
    def from_toml(cls, path: str | Path) -> CosimMap:
        """A map file (TOML); InputError naming the file, the table, the key and the value."""
        return cls.from_dict(read_toml(path, "map file"), where=f"map file {str(path)!r}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "map") -> CosimMap:
        """A map from the tables of a map file (module docstring); InputError naming
        ``where``, the table, the key and the value for an unknown table or key or a
        value of the wrong type."""
        data = val.table(data, "map", where)
        val.known_keys(data, ("to_controller", "to_plant", "plant", "controller", "setpoint"),
                       where)
        plant = dict(val.table(data.get("plant", {}), "[plant]", where))
        val.known_keys(plant, ("parameters", "start", "inputs"), f"{where} [plant]")
        ctrl = dict(val.table(data.get("controller", {}), "[controller]", where))
        val.known_keys(ctrl, ("parameters",), f"{where} [controller]")
        return cls(
            to_controller=_connections(data.get("to_controller", {}), "to_controller", where),
            to_plant=_connections(data.get("to_plant", {}), "to_plant", where),
            plant_parameters=_scalars(plant.get("parameters", {}), "plant.parameters", where),
            plant_start=_scalars(plant.get("start", {}), "plant.start", where),
            plant_inputs=_scalars(plant.get("inputs", {}), "plant.inputs", where, real=True),
            controller_parameters=_scalars(ctrl.get("parameters", {}), "controller.parameters",
                                           where),
            setpoint=_scalars(data.get("setpoint", {}), "setpoint", where, real=True),
            source=where)


def _scalars(table: Any, name: str, where: str, real: bool = False) -> dict[str, Any]:
    """name = value pairs; ``real``: finite numbers only, else also Booleans and strings
    (each value is checked against the variable's FMI type before the first step)."""
    table = val.table(table, f"[{name}]", where)
    out = {}
    for k, v in table.items():
        if real or not isinstance(v, (bool, str)):
            v = val.real(v, f"{name}.{k}", where,
                         expected="a finite number" + ("" if real else ", a Boolean or a string"))
        out[k] = v
    return out


def _connections(table: Any, name: str, where: str) -> tuple[Connection, ...]:
    table = val.table(table, f"[{name}]", where)
    out = []
    for target, spec in table.items():
        if isinstance(spec, str):
            spec = {"from": spec}
        if not isinstance(spec, Mapping) or not isinstance(spec.get("from"), str):
            raise val.fail(where, f"{name}.{target}", spec, "a source name or { from = NAME, "
                           "scale = .., offset = .., sign = +1|-1 }")
        val.known_keys(spec, ("from", "scale", "offset", "sign"), f"{where} {name}.{target}")
        vals = {key: val.real(spec[key], f"{name}.{target}.{key}", where)
                for key in ("scale", "offset", "sign") if key in spec}
        if vals.get("sign", 1.0) not in (1.0, -1.0):
            raise val.fail(where, f"{name}.{target}.sign", spec["sign"], "+1 or -1")
        if vals.get("scale", 1.0) == 0.0:
            raise val.fail(where, f"{name}.{target}.scale", spec["scale"], "a scale != 0")
        out.append(Connection(spec["from"], str(target), **vals))
    return tuple(out)



#: the largest magnitude of a setpoint the map may give (m for x_ref, y_ref, z_ref; rad
#: for psi_ref: one turn either way): beyond it the reference is not a flight but a typo
SETPOINT_BOUNDS = {"x_ref": 1e4, "y_ref": 1e4, "z_ref": 1e4, "psi_ref": 2 * 3.141592653589793}


# -- checking the wiring ------------------------------------------------------------
def section7_map(dt: float, substeps: int = 4) -> CosimMap:
    """The map of Section 7's run on the project's plant FMU (names as the controller's):
    the plant starts at sigma_0, its inputs ``d_<input>`` hold the constant d (units of
    ubar), and its RK4 step is dt/substeps (s), as :func:`toolbox.sim.simulate.simulate_sampled`
    integrates; ``examples/maps/quadrotor.toml`` is this map at dt = 1 ms as a file."""
    dt = val.positive(dt, "dt", "section7_map")
    return CosimMap.from_dict({"plant": {
        "start": {f"{n}_start": v for n, v in zip(STATE_NAMES, SECTION7_SIGMA0) if v},
        "parameters": {MAX_STEP_NAME: dt / substeps},
        "inputs": {f"d_{n}": v for n, v in zip(INPUT_NAMES, SECTION7_DISTURBANCE)}}},
        where="section7_map")


def default_map(plant: Component, controller: Component,
                given: CosimMap | None = None) -> CosimMap:
    """Complete ``given`` (or an empty map) with same-named connections.

    A controller input that no connection targets is fed from the plant
    output of the same name, if there is one; a plant input that is neither
    targeted nor set constant is fed from the controller output of the same
    name, if there is one.
    """
    m = given if given is not None else CosimMap()
    p_out, c_out = set(plant.names("output")), set(controller.names("output"))
    have_c = {c.target for c in m.to_controller} | set(m.setpoint)
    have_p = {c.target for c in m.to_plant} | set(m.plant_inputs)
    to_c = m.to_controller + tuple(Connection(n, n) for n in controller.names("input")
                                   if n not in have_c and n in p_out)
    to_p = m.to_plant + tuple(Connection(n, n) for n in plant.names("input")
                              if n not in have_p and n in c_out)
    return replace(m, to_controller=to_c, to_plant=to_p)


def check_wiring(m: CosimMap, plant: Component, controller: Component) -> list[str]:
    """Every problem of the map against the two components (empty: ready to run)."""
    problems = []

    def need(comp: Component, name: str, causalities: tuple[str, ...], role: str, what: str):
        v = comp.variables.get(name)
        if v is None:
            problems.append(f"{role}: {what} {name!r} does not exist; the {role} has "
                            f"{'/'.join(causalities)}s: "
                            + "; ".join(comp.describe(c) for c in causalities))
        elif v.causality not in causalities:
            problems.append(f"{role}: {what} {name!r} has causality {v.causality!r}; expected "
                            f"{' or '.join(causalities)} (the {role} has "
                            f"{causalities[0]}s: {comp.describe(causalities[0])})")

    for c in m.to_controller:
        need(plant, c.source, ("output", "local"), "plant", "source")
        need(controller, c.target, ("input",), "controller", "target")
    for c in m.to_plant:
        need(controller, c.source, ("output",), "controller", "source")
        need(plant, c.target, ("input",), "plant", "target")
    for table, conns, src, dst in (("to_controller", m.to_controller, plant, controller),
                                   ("to_plant", m.to_plant, controller, plant)):
        for c in conns:
            a, b = src.variables.get(c.source), dst.variables.get(c.target)
            if a is None or b is None:
                continue                   # (reported above)
            numeric = ("Real", "Integer", "Enumeration")
            if not (a.type == b.type == "Boolean" and c.identity) and not (
                    a.type in numeric and b.type == "Real"):
                problems.append(
                    f"[{table}] {c.target} = {c.source!r}: the {a.type} {c.source!r} cannot "
                    f"drive the {b.type} input {c.target!r}"
                    + (" (a connection value = sign * scale * source + offset is Real; a "
                       "Boolean only drives a Boolean, unscaled)" if "Boolean" in (a.type, b.type)
                       or c.identity is False else ""))
    for targets, role in ((m.to_controller, "controller"), (m.to_plant, "plant")):
        seen = [c.target for c in targets]
        dup = sorted({t for t in seen if seen.count(t) > 1})
        if dup:
            problems.append(f"{role} input(s) {dup} are driven by more than one connection")
    for name in m.plant_parameters:
        need(plant, name, ("parameter",), "plant", "parameter")
    twice = sorted(set(m.plant_parameters) & set(m.plant_start))
    if twice:
        problems.append(f"plant variable(s) {twice} set in both [plant.parameters] and "
                        "[plant.start]; set each once")
    for name in m.plant_start:
        if name not in plant.variables:
            problems.append(f"plant: start value for {name!r}, which does not exist "
                            f"(plant variables: {', '.join(plant.variables)})")
    for name in m.plant_inputs:
        need(plant, name, ("input",), "plant", "constant input")
        if name in {c.target for c in m.to_plant}:
            problems.append(f"plant input {name!r} is both connected and set constant")
    for table, what, comp, role in (
            (m.plant_parameters, "plant.parameters", plant, "plant"),
            (m.plant_start, "plant.start", plant, "plant"),
            (m.plant_inputs, "plant.inputs", plant, "plant"),
            (m.controller_parameters, "controller.parameters", controller, "controller")):
        for name, value in table.items():
            v = comp.variables.get(name)
            if v is not None and not _fits(v.type, value):
                problems.append(f"{what}.{name} = {value!r} does not fit the {role}'s {v.type} "
                                f"variable {name!r}")
            elif v is not None and v.choices is not None and value not in v.choices:
                problems.append(f"{what}.{name} = {value!r}: expected one of "
                                f"{', '.join(map(repr, v.choices))}")
            elif v is not None and val.is_number(value) and not (
                    (v.min is None or value >= v.min) and (v.max is None or value <= v.max)):
                rng = (f"[{v.min:g}, {v.max:g}]" if v.min is not None and v.max is not None
                       else f">= {v.min:g}" if v.min is not None else f"<= {v.max:g}")
                problems.append(f"{what}.{name} = {value!r} lies outside the {role}'s declared "
                                f"range {rng} of {name!r}")
    for name in m.controller_parameters:
        need(controller, name, ("parameter",), "controller", "parameter")
    connected = {c.target: c.source for c in m.to_controller}
    for name, value in m.setpoint.items():
        if name not in SETPOINT_BOUNDS:
            problems.append(f"setpoint.{name}: expected one of {list(SETPOINT_BOUNDS)}")
            continue
        need(controller, name, ("input",), "controller", "setpoint")
        if name in connected:
            problems.append(f"setpoint.{name} = {value!r} and [to_controller] {name} = "
                            f"{connected[name]!r} both drive the controller input {name!r} (the "
                            "connection would overwrite the setpoint at every step); set it once")
        unit = "rad" if name == "psi_ref" else "m"
        bound = SETPOINT_BOUNDS[name]
        if not abs(value) <= bound:
            problems.append(f"setpoint.{name} = {value!r}: expected a reference within "
                            f"[-{bound:g}, {bound:g}] {unit}")
            continue
        for v, whose in ((controller.variables.get(name), f"controller input {name!r}"),
                         (plant.variables.get(name[:-4]), f"plant output {name[:-4]!r}")):
            if v is not None and not ((v.min is None or value >= v.min)
                                      and (v.max is None or value <= v.max)):
                problems.append(f"setpoint.{name} = {value!r} lies outside the declared range "
                                f"[{v.min if v.min is not None else '-inf'}, "
                                f"{v.max if v.max is not None else 'inf'}] of the {whose}")
    connected = {c.target for c in m.to_controller}
    missing = [n for n in STATE_NAMES if n not in connected]
    if missing:
        problems.append(
            f"controller inputs not connected: {', '.join(missing)} (all 12 measured states are "
            f"required); the plant has outputs: {plant.describe('output')} — add them to "
            "[to_controller] in a map file")
    if not m.to_plant:
        problems.append("nothing drives the plant: no controller output is connected to a plant "
                        f"input (controller outputs: {controller.describe('output')}; plant "
                        f"inputs: {plant.describe('input')}) — add [to_plant] to a map file")
    return problems


def _fits(kind: str, value: Any) -> bool:
    """Whether a map value can be set into an FMI variable of type ``kind`` as it is
    (no coercion: a Boolean needs true or false, a Real a number, a String a string)."""
    if kind == "String":
        return isinstance(value, str)
    if kind == "Boolean":
        return isinstance(value, bool)
    if kind in ("Integer", "Enumeration"):
        return val.is_number(value) and float(value).is_integer()
    return val.is_number(value)

