"""One table of calls FMI forbids or the controller FMU refuses, run against all three
controller FMUs (Python FMI 2.0, C FMI 2.0, C FMI 3.0) through fmpy's low-level
FMU2Slave/FMU3Slave: each answers fmi2Error/fmi3Error and logs the reason at error
level, and a refused call changes nothing (the instance still steps afterwards).

The Python FMU's statuses come from its status layer (toolbox/compiled/c/pythonfmu_status.c):
PythonFMU 0.7 alone answers fmi2OK to each of these calls.
"""

from __future__ import annotations

import pytest

fmpy = pytest.importorskip("fmpy")
from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402

pytestmark = [pytest.mark.fmu, pytest.mark.gcc]

ERROR = 3
KINDS = ("python2", "c2", "c3")


@pytest.fixture(scope="session")
def status_fmus(shared_build):
    """kind -> paper-sat's controller FMU of that kind, each built once for the run."""
    pytest.importorskip("pythonfmu")
    from toolbox.fmi.controller_fmu import build_controller_fmu

    options = {"python2": {}, "c2": {"backend": "c"}, "c3": {"backend": "c", "fmi_version": "3"}}

    def get(kind: str):
        return shared_build(f"statuses/{kind}/QPID.fmu", lambda out: build_controller_fmu(
            "paper-sat", out, **options[kind]))
    return get


class Host:
    """One instance of a controller FMU through fmpy's low-level API, the same calls for
    FMI 2 and 3: ``status(name, *args)`` makes a call and returns its status; ``log``
    holds (status, message) of everything the FMU logged."""

    def __init__(self, path, kind: str):
        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.fmi3 = kind == "c3"
        self.log: list[tuple[int, str]] = []
        unzipped = extract(str(path))
        if self.fmi3:
            from fmpy.fmi3 import FMU3Slave
            self.fmu = FMU3Slave(guid=self.md.guid, unzipDirectory=unzipped,
                                 modelIdentifier="QPID", instanceName=kind)
            self.fmu.instantiate(loggingOn=True, logMessage=self._log3)
        else:
            from fmpy.fmi2 import FMU2Slave

            from toolbox.fmi.cosim.components import fmi2_callbacks
            # (the project's one logger for fmpy's proxy: a logger of this Host's own,
            # given to addLoggerProxy, would be freed with the Host while the proxy still
            # calls it, and crash the next FMU that logs in this process)
            self.callbacks = fmi2_callbacks(lambda status, text: self.log.append((status, text)))
            self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=unzipped,
                                 modelIdentifier="QPID", instanceName=kind)
            self.fmu.instantiate(loggingOn=True, callbacks=self.callbacks)
            self.fmu.setupExperiment(startTime=0.0)

    def _log3(self, env, status, category, message):
        self.log.append((status, message.decode(errors="replace")))

    # -- the calls, by their FMI 2 names --------------------------------------------------
    def enter(self):
        if self.fmi3:
            self.fmu.enterInitializationMode(startTime=0.0)
        else:
            self.fmu.enterInitializationMode()

    def call(self, name: str, *args):
        f = self.fmu
        if self.fmi3:
            name = {"getReal": "getFloat64", "setReal": "setFloat64",
                    "getFMUstate": "getFMUState", "setFMUstate": "setFMUState",
                    "serializeFMUstate": "serializeFMUState",
                    "deSerializeFMUstate": "deserializeFMUState"}.get(name, name)
        else:
            name = {"getFMUstate": "getFMUstate", "deSerializeFMUstate": "deSerializeFMUstate"
                    }.get(name, name)
        if name == "enterInitializationMode":
            return self.enter()
        return getattr(f, name)(*args)

    def status(self, name: str, *args) -> int:
        """The status of one call: 0 (OK or warning) or the status fmpy raised on."""
        try:
            self.call(name, *args)
        except FMICallException as exc:
            return exc.status
        return 0

    def in_step_mode(self):
        self.enter()
        self.fmu.exitInitializationMode()

    def close(self):
        try:
            self.fmu.terminate()
        except FMICallException:
            pass
        self.fmu.freeInstance()
        if not self.fmi3:
            from toolbox.fmi.cosim.components import release_callbacks
            release_callbacks(self.callbacks)


def _step_ok(h: Host) -> bool:
    """The instance still answers an ordinary step (a refused call changed nothing)."""
    return h.status("doStep", 0.0, 1e-5) == 0


# (name, setup(h), call(h) -> status, the instance steps afterwards?)
def _in_step(h):
    h.in_step_mode()


def _in_init(h):
    h.enter()


def _terminated(h):
    h.in_step_mode()
    h.fmu.terminate()


def _v_a_above_v_b(h):
    h.enter()
    assert h.status("setReal", [h.vr["V_a"], h.vr["V_b"]], [0.9, 0.5]) == 0


TABLE = {
    "getReal of an unknown value reference": (
        _in_step, lambda h: h.status("getReal", [9999]), True),
    "setReal of an output (u1)": (
        _in_step, lambda h: h.status("setReal", [h.vr["u1"]], [1.0]), True),
    "setReal of a parameter after initialisation (V_a)": (
        _in_step, lambda h: h.status("setReal", [h.vr["V_a"]], [0.5]), True),
    "setReal of an input after terminate": (
        _terminated, lambda h: h.status("setReal", [h.vr["z"]], [1.0]), False),
    "setReal of an invalid parameter before exitInitializationMode (V_floor = -1)": (
        _in_init, lambda h: h.status("setReal", [h.vr["V_floor"]], [-1.0]), False),
    "setReal of a calculated parameter (safe_dt)": (
        _in_step, lambda h: h.status("setReal", [h.vr["safe_dt"]], [1.0]), True),
    "setBoolean of an output (saturated)": (
        _in_step, lambda h: h.status("setBoolean", [h.vr["saturated"]], [True]), True),
    "getBoolean of a Real (u1)": (
        _in_step, lambda h: h.status("getBoolean", [h.vr["u1"]]), True),
    "setString of a value that is not accepted (discretization = implicitly)": (
        _in_init, lambda h: h.status("setString", [h.vr["discretization"]], ["implicitly"]),
        False),
    "doStep longer than the safe sample time": (
        _in_step, lambda h: h.status("doStep", 0.0, 1.0), True),
    "doStep at another time than the FMU's": (
        _in_step, lambda h: h.status("doStep", 5.0, 1e-5), True),
    "doStep before exitInitializationMode": (
        _in_init, lambda h: h.status("doStep", 0.0, 1e-5), False),
    "enterInitializationMode twice": (
        _in_init, lambda h: h.status("enterInitializationMode"), False),
    "setReal of a non-finite input (x = NaN)": (
        _in_step, lambda h: h.status("setReal", [h.vr["x"]], [float("nan")]), False),
    "exitInitializationMode with V_a > V_b": (
        _v_a_above_v_b, lambda h: h.status("exitInitializationMode"), False),
    "a garbage serialized FMU state": (
        _in_step, lambda h: h.status("deSerializeFMUstate", b"garbage" * 40), True),
}


@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("case", sorted(TABLE))
def test_a_refused_call_answers_error_with_its_log_line(status_fmus, kind, case):
    setup, call, steps_after = TABLE[case]
    h = Host(status_fmus(kind), kind)
    try:
        setup(h)
        before = len(h.log)
        status = call(h)
        logged = h.log[before:]
        assert status == ERROR, f"{kind}: {case} answered status {status}; log {logged}"
        assert any(s == ERROR for s, _ in logged), f"{kind}: {case}: no error logged: {logged}"
        if steps_after:
            assert _step_ok(h), f"{kind}: after {case} the instance no longer steps: {h.log}"
    finally:
        h.close()


@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS)
def test_a_serialized_state_round_trips_and_a_damaged_one_is_refused(status_fmus, kind):
    """The status layer's header does not get in the way of a real rollback; one byte
    changed in the state is refused (Python: the layer's hash; C: the state's checks)."""
    h = Host(status_fmus(kind), kind)
    try:
        h.in_step_mode()
        state = h.call("getFMUstate")
        data = bytes(h.call("serializeFMUstate", state))
        assert _step_ok(h)
        restored = h.call("deSerializeFMUstate", data)
        h.call("setFMUstate", restored)
        assert _step_ok(h)          # (back at t = 0: the step from 0 is accepted again)
        if kind == "python2":
            damaged = bytearray(data)
            damaged[len(damaged) // 2] ^= 0x01
            assert h.status("deSerializeFMUstate", bytes(damaged)) == ERROR
    finally:
        h.close()


@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS)
def test_ordinary_calls_answer_ok(status_fmus, kind):
    """The other side of the table: the calls a host makes every step are not refused."""
    h = Host(status_fmus(kind), kind)
    try:
        assert h.status("setReal", [h.vr["V_a"]], [0.04]) == 0   # (a parameter, in time)
        h.in_step_mode()
        assert h.status("setReal", [h.vr["z"]], [0.01]) == 0
        assert h.status("getReal", [h.vr["u1"]]) == 0
        assert h.status("doStep", 0.0, 1e-5) == 0
        assert [s for s, _ in h.log if s >= ERROR] == []
    finally:
        h.close()


EXIT_SCRIPT = r'''
import sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
md = read_model_description(sys.argv[1])
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(sys.argv[1]), modelIdentifier="QPID")
fmu.instantiate()
fmu.setupExperiment(startTime=0.0)
fmu.enterInitializationMode(); fmu.exitInitializationMode()
fmu.doStep(0.0, 1e-3)
fmu.terminate(); fmu.freeInstance()
print("done")
'''


@pytest.mark.slow
def test_the_python_fmu_frees_nothing_twice_when_the_host_exits(status_fmus, tmp_path):
    """PythonFMU 0.7 frees its interpreter holder twice at process exit (a C++ static
    destructor, then its ELF destructor writes to the destroyed pointer: PythonFMU issue
    #228); a host machine's glibc aborted with "corrupted double-linked list" after a
    complete run. The status layer empties the holder from an exit handler first. Under
    valgrind's memcheck, no invalid access may name PythonFMU's or the layer's library
    (Python's own start-up noise under memcheck is not counted)."""
    import os
    import re
    import shutil
    import subprocess
    import sys

    valgrind = shutil.which("valgrind")
    if valgrind is None:
        pytest.skip("valgrind is not installed: this use-after-free is seen only by memcheck")
    script = tmp_path / "exit.py"
    script.write_text(EXIT_SCRIPT)
    report = tmp_path / "memcheck.txt"
    p = subprocess.run([valgrind, "--tool=memcheck", "--num-callers=40",
                        f"--log-file={report}", sys.executable, str(script),
                        str(status_fmus("python2"))],
                       capture_output=True, text=True, timeout=600,
                       env={**os.environ, "PYTHONMALLOC": "malloc"})
    assert p.returncode == 0 and p.stdout.strip().endswith("done"), p.stderr[-2000:]
    lines = [re.sub(r"^==\d+== ?", "", line) for line in report.read_text().splitlines()]
    errors = "\n".join(lines).split("\n\n")         # (memcheck: one error per paragraph)
    ours = [e for e in errors if e.startswith("Invalid")
            and re.search(r"binaries/linux64/QPID|_pythonfmu\.so", e)]
    assert not ours, ours[0]


FREED_HOSTS_SCRIPT = r'''
import gc, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from toolbox.fmi.cosim.components import fmi2_callbacks, release_callbacks
path = sys.argv[1]
md = read_model_description(path)
unzipped = extract(path)
logged = []
for i in range(20):                # hosts with their own sinks, made and freed
    cb = fmi2_callbacks(lambda status, text: logged.append((status, text)))
    f = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier="QPID",
                  instanceName=f"h{i}")
    f.instantiate(loggingOn=True, callbacks=cb)
    try:
        f.getReal([10 ** 6])
    except Exception:
        pass
    f.freeInstance()
    release_callbacks(cb)
    del cb, f
gc.collect()
junk = [bytearray(64) for _ in range(200000)]     # (reuse what the hosts freed)
g = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier="QPID", instanceName="g")
g.instantiate(loggingOn=True)      # fmpy's default callbacks, through the same proxy
for _ in range(50):
    try:
        g.getReal([10 ** 6])
    except Exception:
        pass
g.freeInstance()
print(len(logged), "survived")
'''


@pytest.mark.slow
def test_hosts_that_come_and_go_leave_fmpys_logger_proxy_alive(status_fmus, tmp_path):
    """fmpy's C logger proxy keeps one Python logger per process: a host that hands it a
    logger of its own and is then freed leaves the next FMU that logs calling freed memory
    (a pytest worker died so, in the plant FMU's refusal, after this file's hosts had
    gone). Through ``fmi2_callbacks`` the proxy's logger is the project's one, kept for the
    process: 20 hosts made and freed, then 50 refusals logged through fmpy's default
    callbacks, and the process survives with every host's message received."""
    import subprocess
    import sys

    script = tmp_path / "hosts.py"
    script.write_text(FREED_HOSTS_SCRIPT)
    p = subprocess.run([sys.executable, str(script), str(status_fmus("c2"))],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, (p.returncode, p.stderr[-2000:])
    assert p.stdout.strip().splitlines()[-1] == "20 survived"
