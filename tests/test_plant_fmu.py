"""The plant FMU (toolbox.fmi.plant_fmu): Modelica -> pymoca -> CasADi -> C -> FMI 2.0 CS.

Each FMU is built once per session into a temporary directory and driven
through fmpy's FMU2Slave; the references are fmu_qpid.dynamics integrated
with scipy (DOP853, rtol 1e-12) over the same piecewise-constant inputs.
"""

from __future__ import annotations

import math
import platform

import numpy as np
import pytest

pytest.importorskip("fmpy")
pytest.importorskip("pymoca")
pytest.importorskip("casadi")

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp

from fmu_qpid import dynamics
from fmu_qpid.params import STATE_NAMES, QuadrotorParams
from toolbox.fmi import plant_fmu
from toolbox.fmi.plant_fmu import build_plant_fmu, pymoca_division_shim, translate_modelica

pytestmark = [
    pytest.mark.fmu,
    pytest.mark.gcc,
    pytest.mark.skipif(not (platform.system() == "Linux" and platform.machine() == "x86_64"),
                       reason="builds linux64 binaries only"),
]

P = QuadrotorParams()
U_NAMES = ("u1", "tau_phi", "tau_theta", "tau_psi")
D_NAMES = ("d_tau_phi", "d_tau_theta", "d_a_z", "d_tau_psi")
DT = 0.01            # communication step = input hold, s
T_END = 5.0
SIGMA0 = np.array([0.23, -0.22, 0.05, -0.03, 0.05, -0.04, 0.4, 0.15, 0.02, -0.03, 0.02, 0.05])
D = np.array([1e-4, -1e-4, 0.05, 2e-4])   # disturbance, units of ubar (N m, N m, m/s^2, N m)

#: the RotorInputPlant's outputs -> canonical state names
ROTOR_OUTPUTS = {"pos_x": "x", "pos_y": "y", "vel_x": "vx", "vel_y": "vy", "roll_deg": "phi",
                 "pitch_deg": "theta", "altitude": "z", "yaw_deg": "psi",
                 "roll_rate_deg": "phi_dot", "pitch_rate_deg": "theta_dot",
                 "climb_rate": "vz", "yaw_rate_deg": "psi_dot"}
ROTOR_STARTS = {"pos_x_start": "x", "pos_y_start": "y", "vel_x_start": "vx", "vel_y_start": "vy",
                "roll_deg_start": "phi", "pitch_deg_start": "theta", "altitude_start": "z",
                "yaw_deg_start": "psi", "roll_rate_deg_start": "phi_dot",
                "pitch_rate_deg_start": "theta_dot", "climb_rate_start": "vz",
                "yaw_rate_deg_start": "psi_dot"}


def input_sequence() -> np.ndarray:
    """Piecewise-constant (u1, tau_phi, tau_theta, tau_psi), one row per 0.01 s: thrust
    around hover, small roll/pitch/yaw torques (sines plus noise), shape (500, 4)."""
    rng = np.random.default_rng(7)
    n = round(T_END / DT)
    t = np.arange(n) * DT
    U = np.empty((n, 4))
    U[:, 0] = P.mass * P.g * (1 + 0.05 * np.sin(2 * np.pi * 0.5 * t)) + 0.05 * rng.standard_normal(n)
    U[:, 1] = 2e-3 * np.sin(2 * np.pi * 0.7 * t) + 3e-4 * rng.standard_normal(n)
    U[:, 2] = -1.5e-3 * np.cos(2 * np.pi * 0.4 * t) + 3e-4 * rng.standard_normal(n)
    U[:, 3] = 3e-3 * np.sin(2 * np.pi * 0.3 * t) + 3e-4 * rng.standard_normal(n)
    return U


U_SEQ = input_sequence()


def reference(rhs, sigma0, U, d) -> np.ndarray:
    """States at 0, DT, 2 DT, ...: solve_ivp on each input interval, shape (len(U)+1, 12)."""
    X = [np.asarray(sigma0, float)]
    for u in U:
        sol = solve_ivp(lambda t, s, u=u: rhs(t, s, u, P, d), (0.0, DT), X[-1], method="DOP853",
                        rtol=1e-12, atol=1e-12)
        X.append(sol.y[:, -1])
    return np.array(X)


def rk4_reference(rhs, sigma0, U, d, max_step, dt=DT) -> np.ndarray:
    """The FMU's own scheme in Python: ceil(dt/max_step) equal RK4 steps per interval."""
    n = max(1, math.ceil(dt / max_step * (1 - 1e-12)))
    h = dt / n
    X = [np.asarray(sigma0, float)]
    for u in U:
        x = X[-1]
        for _ in range(n):
            k1 = rhs(0, x, u, P, d)
            k2 = rhs(0, x + 0.5 * h * k1, u, P, d)
            k3 = rhs(0, x + 0.5 * h * k2, u, P, d)
            k4 = rhs(0, x + h * k3, u, P, d)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        X.append(x)
    return np.array(X)


class Slave:
    """An FMU2Slave addressed by variable names."""

    def __init__(self, path, unzip_dir, instance_name="plant"):
        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=str(unzip_dir),
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=instance_name)
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)

    def set(self, names, values):
        self.fmu.setReal([self.vr[n] for n in names], [float(v) for v in values])

    def get(self, names) -> np.ndarray:
        return np.array(self.fmu.getReal([self.vr[n] for n in names]))

    def init(self, starts: dict | None = None):
        if starts:
            self.set(list(starts), list(starts.values()))
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def run(self, in_names, U, out_names, t0=0.0) -> np.ndarray:
        Y = [self.get(out_names)]
        for k, u in enumerate(U):
            self.set(in_names, u)
            self.fmu.doStep(t0 + k * DT, DT)
            Y.append(self.get(out_names))
        return np.array(Y)

    def free(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


@pytest.fixture(scope="module")
def fmus(plant_fmus, tmp_path_factory):
    """{model: (fmu path, unzip dir)} for paper, rigid_body and rotor_input (conftest: each
    built once for the run), extracted once for this module."""
    d = tmp_path_factory.mktemp("plant_fmus")
    return {model: (plant_fmus(model), extract(str(plant_fmus(model)),
                                               unzipdir=str(d / f"{model}_unzipped")))
            for model in ("paper", "rigid_body", "rotor_input")}


def sigma_starts(sigma0) -> dict:
    return {f"{n}_start": v for n, v in zip(STATE_NAMES, sigma0)}


# ---------------------------------------------------------------------------
# the model description
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("model", ["paper", "rigid_body", "rotor_input"])
def test_fmu_passes_fmpy_validation(fmus, model):
    path, _ = fmus[model]
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path), validate=True)
    assert md.fmiVersion == "2.0" and md.coSimulation is not None and md.modelExchange is None
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    assert len(outputs) == 12
    # complete ModelStructure: every output listed, no direct feedthrough
    assert [u.variable.name for u in md.outputs] == [v.name for v in outputs]
    assert [u.variable.name for u in md.initialUnknowns] == [v.name for v in outputs]
    assert all(u.dependencies == [] for u in md.outputs)
    assert all(v.unit for v in md.modelVariables)


def test_canonical_names_units_and_parameters(fmus):
    md = read_model_description(str(fmus["paper"][0]))
    by_name = {v.name: v for v in md.modelVariables}
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    assert outputs == list(STATE_NAMES)
    assert [by_name[n].unit for n in STATE_NAMES] == [
        "m", "m", "m/s", "m/s", "rad", "rad", "m", "rad", "rad/s", "rad/s", "m/s", "rad/s"]
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    assert inputs == list(U_NAMES + D_NAMES)
    assert [by_name[n].unit for n in U_NAMES] == ["N", "N.m", "N.m", "N.m"]
    # Table 1 defaults of QuadrotorParams, settable parameters
    for name in ("g", "mass", "L_roll", "L_pitch", "Ixx", "Iyy", "Izz", "k_thrust", "c_drag"):
        v = by_name[name]
        assert v.causality == "parameter" and v.variability == "fixed"
        assert float(v.start) == getattr(P, name)
    assert float(by_name[plant_fmu.MAX_STEP_NAME].start) == 1e-3
    # each output's initial value depends on its start parameter only
    for u in md.initialUnknowns:
        assert [d.name for d in u.dependencies] == [u.variable.name + "_start"]


def test_unit_definitions_convert_to_si(fmus):
    md = read_model_description(str(fmus["rotor_input"][0]))
    units = {u.name: u.baseUnit for u in md.unitDefinitions}
    assert units["deg"].rad == 1 and units["deg"].factor == pytest.approx(math.pi / 180, rel=1e-15)
    assert units["deg/s"].s == -1
    assert units["rev/min"].rad == 1 and units["rev/min"].s == -1
    assert units["rev/min"].factor == pytest.approx(2 * math.pi / 60, rel=1e-15)
    assert (units["N.m"].kg, units["N.m"].m, units["N.m"].s) == (1, 2, -2)


# ---------------------------------------------------------------------------
# the FMU against the Python dynamics
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("model,rhs", [("paper", dynamics.rhs_paper),
                                       ("rigid_body", dynamics.rhs_rigid_body)])
def test_fmu_matches_python_dynamics(fmus, model, rhs):
    path, unzip = fmus[model]
    s = Slave(path, unzip)
    s.init(sigma_starts(SIGMA0))
    s.set(D_NAMES, D)
    Y = s.run(U_NAMES, U_SEQ, STATE_NAMES)
    s.free()
    X = reference(rhs, SIGMA0, U_SEQ, D)
    assert np.abs(X[:, 4:6]).max() > 0.2          # non-trivial: it does tilt
    assert np.abs(Y - X).max() < 1e-6
    # and the same scheme in Python agrees to rounding
    assert np.abs(Y - rk4_reference(rhs, SIGMA0, U_SEQ, D, 1e-3)).max() < 1e-9


def test_rotor_input_variant_matches_after_unit_conversion(fmus):
    """Foreign names and units (rev/min in, degrees out), converted through the
    FMU's own UnitDefinitions, reproduce rhs_paper driven by M omega^2."""
    path, unzip = fmus["rotor_input"]
    md = read_model_description(str(path))
    by_name = {v.name: v for v in md.modelVariables}
    base = {u.name: u.baseUnit for u in md.unitDefinitions}

    def to_si(name, value):
        b = base[by_name[name].unit]
        return b.factor * value + b.offset

    def from_si(name, value):
        b = base[by_name[name].unit]
        return (value - b.offset) / b.factor

    rpm = np.array([dynamics.rotor_speeds(u, P)[0] for u in U_SEQ])
    assert not any(dynamics.rotor_speeds(u, P)[1] for u in U_SEQ)
    U_rotor = dynamics.inputs_from_rotor_speeds(rpm, P)        # what the rotors really give
    s = Slave(path, unzip)
    s.init({k: from_si(k, SIGMA0[STATE_NAMES.index(v)]) for k, v in ROTOR_STARTS.items()})
    s.set(["ext_roll_torque", "ext_pitch_torque", "ext_up_accel", "ext_yaw_torque"], D)
    outs = list(ROTOR_OUTPUTS)
    Y = s.run([f"rotor{i}_speed" for i in range(1, 5)], rpm, outs)
    s.free()
    Y_si = np.column_stack([to_si(n, Y[:, k]) for k, n in enumerate(outs)])
    order = [outs.index(next(k for k, v in ROTOR_OUTPUTS.items() if v == n)) for n in STATE_NAMES]
    X = reference(dynamics.rhs_paper, SIGMA0, U_rotor, D)
    assert np.abs(Y_si[:, order] - X).max() < 1e-6
    assert by_name["roll_deg"].unit == "deg" and by_name["rotor1_speed"].unit == "rev/min"


@pytest.mark.parametrize("max_step,n", [(0.3, 1), (0.1, 3), (0.07, 5)])
def test_internal_step_subdivides_the_communication_step(fmus, max_step, n):
    """One 0.3 s communication step takes ceil(0.3 / rk4_max_step) equal RK4 steps."""
    path, unzip = fmus["rigid_body"]
    sigma0 = np.array([0, 0, 1, 0, 0.3, -0.2, 0, 0, 2.0, -1.0, 0, 3.0])
    u = np.array([P.mass * P.g, 0.01, -0.01, 0.02])
    s = Slave(path, unzip)
    s.init({**sigma_starts(sigma0), plant_fmu.MAX_STEP_NAME: max_step})
    s.set(U_NAMES, u)
    s.fmu.doStep(0.0, 0.3)
    Y = s.get(STATE_NAMES)
    s.free()
    ref = [rk4_reference(dynamics.rhs_rigid_body, sigma0, [u], np.zeros(4), 0.3 / m, dt=0.3)[-1]
           for m in (n, n + 1)]
    assert np.abs(Y - ref[0]).max() < 1e-12
    assert np.abs(Y - ref[1]).max() > 1e-7       # one step more is visibly different


def test_outputs_during_initialization_are_the_start_values(fmus):
    path, unzip = fmus["paper"]
    s = Slave(path, unzip)
    s.set(["phi_start", "z_start"], [0.3, 2.0])
    s.fmu.enterInitializationMode()
    assert s.get(["phi", "z", "x"]).tolist() == [0.3, 2.0, 0.0]
    s.fmu.exitInitializationMode()
    assert s.get(["phi", "z"]).tolist() == [0.3, 2.0]
    with pytest.raises(FMICallException):          # fixed parameters are fixed now
        s.set(["mass"], [2.0])
    with pytest.raises(FMICallException):          # outputs cannot be set
        s.set(["phi"], [0.0])
    s.free()


# ---------------------------------------------------------------------------
# robustness
# ---------------------------------------------------------------------------

def test_nan_input_is_an_error_and_the_host_survives(fmus, capsys):
    path, unzip = fmus["paper"]
    s = Slave(path, unzip)
    s.init(sigma_starts(SIGMA0))
    s.run(U_NAMES, U_SEQ[:10], STATE_NAMES)
    before = s.get(STATE_NAMES)
    with pytest.raises(FMICallException) as exc:
        s.set(["tau_theta"], [float("nan")])
    assert exc.value.status == 3    # fmi2Error
    with pytest.raises(FMICallException) as exc:
        s.fmu.doStep(0.1, DT)
    assert exc.value.status == 3
    log = capsys.readouterr().out
    assert "tau_theta = nan is not finite" in log and "[ERROR]" in log
    np.testing.assert_array_equal(s.get(STATE_NAMES), before)   # the state is untouched
    s.set(["tau_theta"], [0.0])                                 # a finite value: it runs again
    s.fmu.doStep(0.1, DT)
    assert np.all(np.isfinite(s.get(STATE_NAMES)))
    s.free()
    # a NaN parameter fails at the end of initialization
    s = Slave(path, unzip)
    with pytest.raises(FMICallException):
        s.set(["mass"], [float("nan")])
    with pytest.raises(FMICallException):
        s.init()
    s.fmu.freeInstance()
    assert "parameter mass = nan; expected a finite value in [0.001, 10000]" in (
        capsys.readouterr().out)


def test_parameters_outside_their_modelica_bounds_are_refused(fmus, capsys):
    """mass(min=1e-3, max=1e4): -1, 0 and 1e308 kg are refused by setReal (the value in force
    stays), and the model description declares the range."""
    path, unzip = fmus["paper"]
    md = read_model_description(str(path))
    mass = next(v for v in md.modelVariables if v.name == "mass")
    assert (float(mass.min), float(mass.max)) == (1e-3, 1e4)
    s = Slave(path, unzip)
    for bad in (-1.0, 0.0, 1e308):
        with pytest.raises(FMICallException) as exc:
            s.set(["mass"], [bad])
        assert exc.value.status == 3
    assert s.get(["mass"])[0] == P.mass
    s.init(sigma_starts(SIGMA0))                  # the valid value in force initialises
    s.free()
    assert "mass = -1; expected a value in [0.001, 10000] (the value in force stays 1.07)" in (
        capsys.readouterr().out)


@pytest.mark.parametrize("max_step, h", [(1e-300, DT), (1e-9, 0.1), (1e-3, 1e10)])
def test_a_step_of_too_many_rk4_substeps_is_refused(fmus, capsys, max_step, h):
    """ceil(h / rk4_max_step) beyond 1e7 substeps: refused at once with the numbers, not run
    for hours (or, below ~1e-290, miscounted as one step by an overflowing cast)."""
    path, unzip = fmus["paper"]
    s = Slave(path, unzip)
    if max_step < plant_fmu.MIN_MAX_STEP:
        with pytest.raises(FMICallException):
            s.set(["rk4_max_step"], [max_step])
        s.init(sigma_starts(SIGMA0))
        assert s.get(["rk4_max_step"])[0] == 1e-3       # the default stays in force
        s.free()
        return
    s.set(["rk4_max_step"], [max_step])
    s.init(sigma_starts(SIGMA0))
    before = s.get(STATE_NAMES)
    with pytest.raises(FMICallException) as exc:
        s.fmu.doStep(0.0, h)
    assert exc.value.status == 3
    np.testing.assert_array_equal(s.get(STATE_NAMES), before)
    s.free()
    assert "RK4 steps of at most" in capsys.readouterr().out


def test_do_step_at_the_wrong_time_and_garbage_states_are_refused(fmus, capsys):
    path, unzip = fmus["paper"]
    s = Slave(path, unzip)
    s.init(sigma_starts(SIGMA0))
    s.fmu.doStep(0.0, DT)
    with pytest.raises(FMICallException):
        s.fmu.doStep(7.0, DT)                 # the plant is at t = DT
    assert "but the FMU is at t = 0.01" in capsys.readouterr().out
    blob = bytearray(s.fmu.serializeFMUstate(s.fmu.getFMUstate()))
    blob[-40:] = b"\xff" * 40                  # a valid header, a NaN body
    with pytest.raises(FMICallException):
        s.fmu.deSerializeFMUstate(bytes(blob))
    assert "the bytes hold no valid state" in capsys.readouterr().out
    s.fmu.doStep(DT, DT)                      # still usable
    s.free()


def test_two_instances_and_two_fmus_in_one_process(fmus):
    (pp, pu), (rp, ru) = fmus["paper"], fmus["rigid_body"]
    a, b, c = Slave(pp, pu, "a"), Slave(pp, pu, "b"), Slave(rp, ru, "c")
    a.init(sigma_starts(SIGMA0))
    b.init(sigma_starts(-SIGMA0))
    c.init(sigma_starts(SIGMA0))
    for k, u in enumerate(U_SEQ[:50]):     # interleaved
        for s in (a, b, c):
            s.set(U_NAMES, u)
            s.fmu.doStep(k * DT, DT)
    ya, yc = a.get(STATE_NAMES), c.get(STATE_NAMES)
    a.free()                               # b shares a's library: it must keep working
    b.set(U_NAMES, U_SEQ[50])
    b.fmu.doStep(50 * DT, DT)
    yb = b.get(STATE_NAMES)
    b.free()
    c.free()
    z = np.zeros(4)
    np.testing.assert_allclose(ya, rk4_reference(dynamics.rhs_paper, SIGMA0, U_SEQ[:50], z, 1e-3)[-1],
                               rtol=0, atol=1e-10)
    np.testing.assert_allclose(yb, rk4_reference(dynamics.rhs_paper, -SIGMA0, U_SEQ[:51], z, 1e-3)[-1],
                               rtol=0, atol=1e-10)
    np.testing.assert_allclose(yc, rk4_reference(dynamics.rhs_rigid_body, SIGMA0, U_SEQ[:50], z, 1e-3)[-1],
                               rtol=0, atol=1e-10)


def test_get_set_and_serialize_fmu_state(fmus):
    path, unzip = fmus["rigid_body"]
    s = Slave(path, unzip)
    s.init(sigma_starts(SIGMA0))
    s.run(U_NAMES, U_SEQ[:20], STATE_NAMES)
    state = s.fmu.getFMUstate()
    blob = s.fmu.serializeFMUstate(state)
    first = s.run(U_NAMES, U_SEQ[20:40], STATE_NAMES, t0=0.2)
    s.fmu.setFMUstate(state)
    again = s.run(U_NAMES, U_SEQ[20:40], STATE_NAMES, t0=0.2)
    np.testing.assert_array_equal(first, again)
    restored = s.fmu.deSerializeFMUstate(blob)
    s.fmu.setFMUstate(restored)
    np.testing.assert_array_equal(s.run(U_NAMES, U_SEQ[20:40], STATE_NAMES, t0=0.2), first)
    s.fmu.freeFMUstate(state)
    s.fmu.freeFMUstate(restored)
    s.free()


# ---------------------------------------------------------------------------
# builder options and errors
# ---------------------------------------------------------------------------

@pytest.mark.slow
def test_rename_identifier_and_parameters(tmp_path):
    path = build_plant_fmu(tmp_path, "paper", model_identifier="ForeignPlant",
                           rename={"phi": "roll", "u1": "thrust", "mass": "m"},
                           parameters={"mass": 1.2, "z_start": 1.0}, max_step=5e-4)
    assert path == tmp_path / "ForeignPlant.fmu"
    assert validate_fmu(str(path)) == []
    md = read_model_description(str(path))
    assert md.coSimulation.modelIdentifier == "ForeignPlant"
    by_name = {v.name: v for v in md.modelVariables}
    assert {"roll", "thrust", "m"} <= set(by_name) and not {"phi", "u1", "mass"} & set(by_name)
    assert float(by_name["m"].start) == 1.2 and float(by_name["rk4_max_step"].start) == 5e-4
    s = Slave(path, extract(str(path), unzipdir=str(tmp_path / "unzipped")))
    s.init()
    s.set(["thrust"], [1.2 * P.g])                     # hover with the new mass
    s.fmu.doStep(0.0, 0.5)
    assert s.get(["z", "roll"]) == pytest.approx([1.0, 0.0], abs=1e-12)
    s.free()


@pytest.mark.slow
def test_builder_rejects_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="unknown"):
        build_plant_fmu(tmp_path / "a.fmu", "quadcopter")
    with pytest.raises(ValueError, match="C identifier"):
        build_plant_fmu(tmp_path / "a.fmu", "paper", model_identifier="my-plant")
    with pytest.raises(ValueError, match="max_step"):
        build_plant_fmu(tmp_path / "a.fmu", "paper", max_step=0.0)
    with pytest.raises(ValueError, match="not variables"):
        build_plant_fmu(tmp_path / "a.fmu", "paper", rename={"roll": "phi"})
    with pytest.raises(ValueError, match="duplicate"):
        build_plant_fmu(tmp_path / "a.fmu", "paper", rename={"phi": "theta"})
    with pytest.raises(RuntimeError, match="not found on PATH"):
        build_plant_fmu(tmp_path / "a.fmu", "paper", cc="no-such-compiler-qpid")
    with pytest.raises(RuntimeError, match="compiling the FMU failed"):
        build_plant_fmu(tmp_path / "a.fmu", "paper", cc="false")
    assert not list(tmp_path.glob("*.fmu*"))           # nothing half-written


# ---------------------------------------------------------------------------
# the pymoca translation and its '/' shim
# ---------------------------------------------------------------------------

DIVISION_MODEL = """
package Div
  model Ratio
    parameter Real m = 4;
    input Real u(start = 0);
    output Real y;
    output Real x(start = 1, fixed = true);
  equation
    y = u/m;
    m*der(x) = -x/2 + u;
  end Ratio;
  model Loop
    input Real u(start = 0);
    output Real a;
    Real b;
    Real s(start = 0, fixed = true);
  equation
    a = b + u;
    b = a*a;
    der(s) = a;
  end Loop;
end Div;
"""


def test_division_shim(tmp_path, monkeypatch):
    import casadi as ca
    from pymoca.backends.casadi import generator

    pymoca_division_shim()
    assert generator.OP_MAP["/"] == "__truediv__" or hasattr(ca.MX, generator.OP_MAP["/"])
    assert pymoca_division_shim() is False                       # idempotent
    (tmp_path / "Div.mo").write_text(DIVISION_MODEL)
    if not hasattr(ca.MX, "__div__"):
        # pymoca's own mapping fails on this CasADi: the reason for the shim
        monkeypatch.setitem(generator.OP_MAP, "/", "__div__")
        from pymoca import parser
        with pytest.raises(AttributeError, match="__div__"):
            generator.generate(parser.parse(DIVISION_MODEL), "Div.Ratio", {})
        assert pymoca_division_shim() is True
    m = translate_modelica("Div.Ratio", tmp_path)
    assert [v.name for v in m.outputs] == ["y", "x"]
    assert float(m.out([1.0], [3.0], [4.0])[0]) == 0.75              # y = u/m
    assert float(m.rhs([1.0], [3.0], [4.0])) == pytest.approx((-0.5 + 3.0) / 4.0)   # m der(x) = -x/2 + u
    assert float(m.init([4.0])) == 1.0


def test_translation_refuses_algebraic_loops(tmp_path):
    (tmp_path / "Div.mo").write_text(DIVISION_MODEL)
    with pytest.raises(ValueError, match="algebraic loop"):
        translate_modelica("Div.Loop", tmp_path)


@pytest.mark.parametrize("model,rhs", [("paper", dynamics.rhs_paper),
                                       ("rigid_body", dynamics.rhs_rigid_body)])
def test_casadi_translation_equals_python_rhs(model, rhs):
    """The translated Modelica right-hand side is the Python one (to rounding)
    at random states, inputs and disturbances."""
    m = translate_modelica(plant_fmu.PLANT_MODELS[model])
    assert m.states == list(STATE_NAMES)
    p = [v.start for v in m.parameters]
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = rng.uniform(-1, 1, 12)
        u = np.concatenate([[P.mass * P.g * rng.uniform(0.5, 1.5)], rng.normal(0, 0.01, 3)])
        d = rng.normal(0, 0.1, 4)
        got = np.array(m.rhs(x, np.concatenate([u, d]), p)).ravel()
        want = rhs(0, x, u, P, d)
        assert np.abs(got - want).max() <= 1e-12 * max(1.0, np.abs(want).max())
