"""The controller FMU (PythonFMU around ControllerAdapter): validation, host safety, rollback.

Cross-checks of issue 4: the FMU's outputs are the in-process controller's,
under our master and under fmpy's own ``simulate_fmu``.
"""

import math

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")
from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from fmu_qpid.fmu.slave import STATE_INPUTS, ControllerAdapter  # noqa: E402

from test_slave import DT, OUTPUTS, STATES, drive, trajectory  # noqa: E402

pytestmark = pytest.mark.fmu


@pytest.fixture
def qpid_fmu(controller_fmu):
    """paper-sat's QPID.fmu (conftest: built once for the run)."""
    return controller_fmu


class Instance:
    """A controller FMU instance through fmpy's FMU2Slave, with its log."""

    def __init__(self, path, name, parameters=None):
        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=extract(str(path)),
                             modelIdentifier="QPID", instanceName=name)
        self.fmu.instantiate(loggingOn=True)
        self.fmu.setupExperiment(startTime=0.0)
        for k, v in (parameters or {}).items():
            (self.fmu.setBoolean if self.types[k] == "Boolean" else self.fmu.setReal)(
                [self.vr[k]], [v])
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def set(self, name, value):
        self.fmu.setReal([self.vr[name]], [value])

    def get(self, name):
        if self.types[name] == "Boolean":
            return float(self.fmu.getBoolean([self.vr[name]])[0])
        return self.fmu.getReal([self.vr[name]])[0]

    def do_step(self, t, h):
        self.fmu.doStep(t, h)
        return True

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def test_model_description_validates_and_is_complete(qpid_fmu):
    assert validate_fmu(str(qpid_fmu)) == []
    md = read_model_description(str(qpid_fmu))
    by_name = {v.name: v for v in md.modelVariables}
    for name, unit in STATE_INPUTS:
        assert by_name[name].causality == "input" and by_name[name].unit == unit
    for name in ("x_ref", "y_ref", "z_ref", "psi_ref"):
        assert by_name[name].causality == "input"
    assert by_name["u1"].unit == "N" and by_name["tau_psi"].unit == "N.m"
    assert by_name["rotor_rpm_1"].unit == "rev/min"
    assert {by_name[n].causality for n in OUTPUTS} == {"output"}
    assert by_name["saturated"].type == by_name["outside_certificate"].type == "Boolean"
    params = {v.name for v in md.modelVariables if v.causality == "parameter"}
    assert params == {"integral", "saturation", "V_a", "V_b", "V_floor", "discretization",
                      "sample_time"}   # no K, P, q
    assert by_name["discretization"].type == "String" and by_name["discretization"].start == "explicit"
    # every output but the constant `certified`, plus safe_dt
    assert len(md.initialUnknowns) == len(md.outputs)
    assert by_name["certified"].variability == "constant" and by_name["certified"].start == "true"
    assert md.coSimulation.canGetAndSetFMUstate
    assert float(md.defaultExperiment.stepSize) == 1e-3


def test_two_instances_in_one_process_match_the_adapter(qpid_fmu):
    sig = trajectory(30)
    ref = ControllerAdapter("paper-sat"); ref.exit_initialization()
    want = drive(ref, sig)
    ref_pd = ControllerAdapter("paper-sat"); ref_pd.set("integral", False)
    ref_pd.exit_initialization()
    want_pd = drive(ref_pd, [s * 0.5 for s in sig])
    a = Instance(qpid_fmu, "a")
    b = Instance(qpid_fmu, "b", {"integral": False})
    try:
        got_a, got_b = [], []
        for k, s in enumerate(sig):               # interleaved: no shared state
            for n, v in zip(STATES, s):
                a.set(n, v); b.set(n, 0.5 * v)
            got_a.append([a.get(n) for n in OUTPUTS])
            got_b.append([b.get(n) for n in OUTPUTS])
            a.do_step(k * DT, DT); b.do_step(k * DT, DT)
        np.testing.assert_array_equal(got_a, want)
        np.testing.assert_array_equal(got_b, want_pd)
    finally:
        a.close(); b.close()


def test_nan_input_is_an_error_status_and_the_host_survives(qpid_fmu):
    sig = trajectory(20)
    ref = ControllerAdapter("paper-sat"); ref.exit_initialization()
    want = drive(ref, sig)
    msgs = []
    a = Instance(qpid_fmu, "nan")
    try:
        got = []
        for k, s in enumerate(sig):
            for n, v in zip(STATES, s):
                a.set(n, v)
            if k == 10:
                with pytest.raises(FMICallException) as err:
                    a.set("phi", math.nan)     # stored, and answered fmi2Error (as C)
                assert err.value.status == 3
                with pytest.raises(FMICallException) as err:
                    a.do_step(k * DT, DT)
                # fmi2Error through the status layer (PythonFMU alone: fmi2Discard)
                assert err.value.status == 3
                msgs.append(str(err.value))
                a.set("phi", s[4])
            got.append([a.get(n) for n in OUTPUTS])
            a.do_step(k * DT, DT)
        np.testing.assert_array_equal(got, want)   # the state was not corrupted
    finally:
        a.close()


def test_fmu_state_rolls_back_the_integral_and_the_warm_start(qpid_fmu):
    sig = trajectory(30)
    a = Instance(qpid_fmu, "rollback")
    try:
        def run(ks):
            out = []
            for k in ks:
                for n, v in zip(STATES, sig[k]):
                    a.set(n, v)
                out.append([a.get(n) for n in OUTPUTS])
                a.do_step(k * DT, DT)
            return np.array(out)
        run(range(10))
        state = a.fmu.getFMUstate()
        first = run(range(10, 30))
        a.fmu.setFMUstate(state)
        again = run(range(10, 30))
        np.testing.assert_array_equal(first, again)
        blob = a.fmu.serializeFMUstate(state)
        a.fmu.setFMUstate(a.fmu.deSerializeFMUstate(blob))
        np.testing.assert_array_equal(run(range(10, 30)), first)
        a.fmu.freeFMUstate(state)
    finally:
        a.close()


def test_step_longer_than_safe_sample_time_is_refused(qpid_fmu):
    a = Instance(qpid_fmu, "long")
    try:
        safe = a.get("safe_dt")
        assert safe == pytest.approx(0.031955159550928335)
        with pytest.raises(FMICallException) as err:
            a.do_step(0.0, 1.5 * safe)
        assert err.value.status == 3                # fmi2Error: refused, not fatal
        a.do_step(0.0, safe)                        # still usable
    finally:
        a.close()


def test_paper_pid_fmu_refuses_1ms(pid_fmu):
    a = Instance(pid_fmu, "pid")
    try:
        assert a.get("safe_dt") == pytest.approx(3.587e-5, rel=1e-3)
        with pytest.raises(FMICallException):
            a.do_step(0.0, 1e-3)
    finally:
        a.close()


def test_second_master_fmpy_simulate_fmu_open_loop(qpid_fmu):
    """fmpy's simulate_fmu with an input table: the outputs are the adapter's under the
    same calling sequence (inputs set at t_k, doStep, outputs read at t_k + h)."""
    from fmpy import simulate_fmu

    n = 200
    t = np.arange(n + 1) * DT
    sig = np.array([np.array(s) for s in trajectory(n + 1)])
    table = np.zeros(n + 1, dtype=[("time", float)] + [(s, float) for s in STATES])
    table["time"] = t
    for i, s in enumerate(STATES):
        table[s] = sig[:, i]
    res = simulate_fmu(str(qpid_fmu), start_time=0.0, stop_time=n * DT, step_size=DT,
                       output_interval=DT, input=table, output=["u1", "tau_phi", "tau_theta",
                                                                "tau_psi", "V"])
    ref = ControllerAdapter("paper-sat"); ref.exit_initialization()
    want = []
    for k in range(n):
        for name, v in zip(STATES, sig[k]):
            ref.set(name, v)
        assert ref.do_step(k * DT, DT)
        want.append([ref.get(x) for x in ("u1", "tau_phi", "tau_theta", "tau_psi", "V")])
    got = np.column_stack([res[x] for x in ("u1", "tau_phi", "tau_theta", "tau_psi", "V")])
    assert len(res) == n + 1
    np.testing.assert_allclose(got[1:], want, rtol=1e-12, atol=1e-12)


def test_fmu_runs_its_own_runtime_in_a_clean_host(qpid_fmu, tmp_path):
    """A host that has not imported fmu_qpid runs the copy in the FMU's resources
    (numpy is all it needs), with the same outputs as the in-process adapter."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent(f'''
        import sys
        from fmpy import simulate_fmu
        r = simulate_fmu({str(qpid_fmu)!r}, stop_time=0.01, step_size=0.001,
                         start_values={{"z": 0.3, "psi": 0.1}})
        import fmu_qpid
        print(fmu_qpid.__file__)
        print(repr(float(r["u1"][-1])))
        print("toolbox" in sys.modules)
    ''')
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       cwd=tmp_path, timeout=120)
    assert p.returncode == 0, p.stderr
    path, u1, toolbox_loaded = p.stdout.split()[-3:]
    assert "/resources/fmu_qpid/" in path and toolbox_loaded == "False"
    ref = ControllerAdapter("paper-sat"); ref.exit_initialization()
    ref.set("z", 0.3); ref.set("psi", 0.1)
    for k in range(10):
        assert ref.do_step(k * DT, DT)
    assert float(u1) == pytest.approx(ref.get("u1"), rel=1e-12)
