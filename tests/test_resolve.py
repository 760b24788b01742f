"""One way from a name or a path to an artifact (fmu_qpid.artifacts.resolve.resolve): each
schema, each bad input named, one read per command, and objects only below the edge."""

import json
import os

import numpy as np
import pytest

import fmu_qpid.artifacts.validate as validate
from fmu_qpid.artifacts.baseline import BASELINE_NAMES, Baseline
from fmu_qpid.artifacts.design import BUILTIN, Design
from fmu_qpid.artifacts.resolve import builtin_names, load_baseline, load_design, resolve
from fmu_qpid.artifacts.validate import InputError


@pytest.mark.parametrize("name", BUILTIN + BASELINE_NAMES)
def test_a_built_in_name_gives_its_artifact(name):
    a = resolve(name)
    assert a.name == name
    assert isinstance(a, Design if name in BUILTIN else Baseline)
    assert resolve(a) is a                                  # an artifact passes as it is
    assert getattr(a, "source", None) is None               # (built in: no file to name)


def test_a_file_of_each_schema_gives_its_artifact(tmp_path):
    """The file's schema decides: the same artifact back as the one written."""
    d, b = load_design("paper-sat"), load_baseline("lqr")
    pd, pb = tmp_path / "d.json", tmp_path / "b.json"
    d.to_json(pd)
    b.to_json(pb)
    d2, b2 = resolve(pd), resolve(str(pb))
    assert isinstance(d2, Design) and d2.to_dict() == d.to_dict() and d2.source == str(pd)
    assert isinstance(b2, Baseline) and b2.to_dict() == b.to_dict()
    assert load_design(pd).to_dict() == d.to_dict()
    assert load_baseline(pb).to_dict() == b.to_dict()


def test_expect_takes_one_kind_only(tmp_path):
    pb = tmp_path / "b.json"
    load_baseline("hinf").to_json(pb)
    with pytest.raises(InputError, match=r"design file '.*b\.json': schema = 'qpid.baseline/1': "
                                         r"expected 'qpid.design/1'"):
        load_design(pb)
    with pytest.raises(InputError, match="design 'lqr' is neither a built-in"):
        load_design("lqr")                  # (a baseline's name is not a design's)
    with pytest.raises(InputError, match="baseline 'paper-pid' is neither a shipped baseline"):
        load_baseline("paper-pid")
    with pytest.raises(InputError, match="design = baseline 'lqr': expected a design"):
        load_design(load_baseline("lqr"))


def test_an_unknown_name_names_it_and_every_built_in(tmp_path):
    with pytest.raises(InputError) as exc:
        resolve("no-such-controller")
    msg = str(exc.value)
    assert "'no-such-controller' is neither a built-in" in msg
    assert all(n in msg for n in builtin_names())


@pytest.mark.parametrize("text, what", [
    ("{not json", r"controller file '.*x\.json' is not valid JSON"),
    (json.dumps({"schema": "qpid.other/9"}),
     r"controller file '.*x\.json': schema = 'qpid.other/9': expected 'qpid.design/1' or "
     r"'qpid.baseline/1'"),
    (json.dumps([1, 2]), "schema = None: expected"),
    (json.dumps({"schema": "qpid.design/1", "K": 1}), r"design file '.*x\.json': missing field"),
    (b"\xff\xfe", "is not UTF-8 text"),
])
def test_bad_files_are_named_with_what_was_expected(tmp_path, text, what):
    p = tmp_path / "x.json"
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(InputError, match=what):
        resolve(p)


def test_a_directory_or_a_fifo_is_called_what_it_is(tmp_path):
    folder = tmp_path / "dir.json"
    folder.mkdir()
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match="is a directory; expected a file"):
        resolve(folder)
    with pytest.raises(InputError, match="is not a regular file"):
        resolve(fifo)                        # (refused before it is opened: no blocking)


def test_a_value_that_is_no_name_is_refused():
    with pytest.raises(InputError, match=r"controller = 3: expected a built-in name"):
        resolve(3)
    with pytest.raises(InputError, match="expect = 'plant'"):
        resolve("lqr", "plant")


def test_a_json_file_is_read_once_per_command(tmp_path, monkeypatch):
    """qpid cosim's in-process controller and build-fmu's artifact: the file is read once
    on the way from the name to the adapter (it was read three to four times)."""
    from fmu_qpid.fmu.slave import open_adapter
    from toolbox.fmi.cosim import open_controller

    reads = []
    real = validate.read_text
    monkeypatch.setattr(validate, "read_text", lambda p, w: reads.append(str(p)) or real(p, w))
    for name, what in (("lqr", "baseline"), ("paper-sat", "design")):
        p = tmp_path / f"{name}.json"
        resolve(name).to_json(p)
        reads.clear()
        open_controller(str(p)).close()
        assert reads == [str(p)], (what, reads)
        reads.clear()
        open_adapter(str(p))
        assert reads == [str(p)], (what, reads)


def test_below_the_edge_a_name_is_refused():
    """The runtime classes take the artifact: a name is resolved by the entry points
    (load_controller, open_adapter, ImplicitPID, the CLI), not again inside."""
    from fmu_qpid.baselines import CascadePID, LinearController, load_controller
    from fmu_qpid.fmu.slave import BASELINE, ControllerAdapter
    from toolbox.studies.compare import make_entries

    for cls, name in ((LinearController, "lqr"), (CascadePID, "cascade-pid"),
                      (lambda n: ControllerAdapter(n, interface=BASELINE), "hinf")):
        with pytest.raises(InputError, match="expected a Baseline"):
            cls(name)
    lqr = load_baseline("lqr")
    assert load_controller(lqr).baseline is lqr             # (the object, not a re-read)
    d = load_design("paper-pid")
    entries = make_entries(["implicit", lqr, "hlqr"], d)
    assert entries[0].design is d and entries[1].source is lqr
    assert entries[2].design is not None and np.array_equal(
        entries[2].design.K, resolve("hlqr").controller["design"]["K"])
