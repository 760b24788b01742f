"""Fault injection on everything the project writes (issue 20): a full disk (a small
RLIMIT_FSIZE in a child process), kill -9 mid-write, two writers of one output, an output
that is a FIFO, a failed rename inside a group, campaign chunks and campaign.json
rewritten or truncated. Each test asserts that nothing earlier is lost and that nothing
damaged is accepted."""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fmu_qpid.artifacts.resolve import load_design
from fmu_qpid import atomic
from fmu_qpid.artifacts.validate import InputError
from toolbox.studies import campaign as camp
from toolbox.sim.result import Result, meta_path

ROOT = Path(__file__).resolve().parents[1]
DESIGNS = ROOT / "fmu_qpid" / "designs"
MAPS = ROOT / "examples" / "maps"
QPID = str(Path(sys.executable).with_name("qpid"))
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg",
       "PYTHONDONTWRITEBYTECODE": "1", "COLUMNS": "400"}  # (rich: no wrapped messages)
#: the certify command of the built-in paper-pid design (its own gamma)
CERTIFY = ["certify", "--K", "paper-pid", "--gamma", "0.21"]


def _limit(nbytes: int):
    """preexec_fn: the child may write no file beyond ``nbytes`` (EFBIG; Python ignores
    SIGXFSZ, so the write fails with "File too large" instead of killing the process)."""
    return lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))


def _run(args, cwd, limit=None, timeout=600):
    return subprocess.run([QPID, *map(str, args)], cwd=cwd, env=ENV, capture_output=True,
                          text=True, timeout=timeout,
                          preexec_fn=None if limit is None else _limit(limit))


def _leftovers(folder: Path, name: str) -> list[str]:
    """Temporary and lock files of ``name`` left in ``folder``."""
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(f".{name}."))


def _flat(text: str) -> str:
    return " ".join(text.split())


def _result(n: int, seed: int = 0) -> Result:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    return Result(t, {k: rng.standard_normal(n) for k in ("x", "y", "z")}, {"run": seed})


# -- the writer itself -----------------------------------------------------------------------
def test_a_failing_producer_keeps_the_earlier_file_and_leaves_no_temporary(tmp_path):
    p = tmp_path / "a.json"
    atomic.write_text(p, "earlier\n")
    with pytest.raises(ZeroDivisionError):
        with atomic.replacing(p) as tmp:
            tmp.write_text("half")
            1 / 0
    assert p.read_text() == "earlier\n" and _leftovers(tmp_path, "a.json") == []
    atomic.write_text(p, "later\n")
    assert p.read_text() == "later\n" and _leftovers(tmp_path, "a.json") == []
    assert (p.stat().st_mode & 0o777) == 0o666 & ~_umask()


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def test_a_failed_rename_inside_a_group_puts_the_earlier_pair_back(tmp_path, monkeypatch):
    """The CSV is renamed first; an I/O error on the rename of its metadata must leave the
    earlier CSV, not the new one beside the earlier metadata."""
    r = tmp_path / "r.csv"
    _result(50, seed=1).to_csv(r)
    before = r.read_bytes(), meta_path(r).read_bytes()
    real_replace = os.replace

    def failing(src, dst, *a, **kw):
        if str(dst).endswith(".meta.json"):
            raise OSError(5, "Input/output error", str(src), None, str(dst))
        return real_replace(src, dst, *a, **kw)

    monkeypatch.setattr(os, "replace", failing)
    with pytest.raises(atomic.WriteError, match=r"r\.meta\.json.*Input/output error.*r\.csv"):
        _result(80, seed=2).to_csv(r)
    monkeypatch.undo()
    assert (r.read_bytes(), meta_path(r).read_bytes()) == before
    assert _leftovers(tmp_path, "r.csv") == [] and _leftovers(tmp_path, "r.meta.json") == []


def test_the_metadata_names_its_csv(tmp_path):
    import hashlib

    r = tmp_path / "r.csv"
    _result(20).to_csv(r)
    meta = json.loads(meta_path(r).read_text())
    assert meta["csv_sha256"] == hashlib.sha256(r.read_bytes()).hexdigest()


def test_outputs_that_are_not_regular_files_are_refused_before_anything_is_written(tmp_path):
    fifo = tmp_path / "f.csv"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match=r"f\.csv' exists and is not a regular file \(a FIFO\)"):
        _result(5).to_csv(fifo)
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "r.meta.json").mkdir()           # item 6: the metadata a folder
    with pytest.raises(InputError, match=r"r\.meta\.json' is a directory"):
        _result(5).to_csv(tmp_path / "meta" / "r.csv")
    assert not (tmp_path / "meta" / "r.csv").exists()     # no CSV without its metadata
    assert not meta_path(fifo).exists()


@pytest.mark.slow
def test_cli_out_onto_a_fifo_is_refused_at_once(tmp_path):
    fifo = tmp_path / "f.json"
    os.mkfifo(fifo)
    p = _run([*CERTIFY, "--out", fifo], tmp_path, timeout=300)   # (a hang fails here)
    assert p.returncode == 2 and "'" + str(fifo) + "' exists and is not a regular file" in \
        _flat(p.stderr), p.stderr
    assert "certified" not in p.stdout                            # refused before the work


# -- two writers -------------------------------------------------------------------------------
_SLOW_WRITER = """
import sys
from fmu_qpid import atomic
with atomic.replacing(sys.argv[1], "design file") as tmp:
    with open(tmp, "w") as fh:
        fh.write('{"half": ')
        fh.flush()
        print("ready", flush=True)
        sys.stdin.readline()
        fh.write('"whole"}\\n')
"""


@pytest.mark.slow
def test_a_second_writer_is_refused_by_name_and_the_first_completes(tmp_path):
    out = tmp_path / "d.json"
    out.write_bytes((DESIGNS / "paper-pid.json").read_bytes())
    first = subprocess.Popen([sys.executable, "-c", _SLOW_WRITER, str(out)], env=ENV,
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert first.stdout.readline().strip() == "ready"
        second = _run([*CERTIFY, "--out", out], tmp_path, timeout=300)
        assert second.returncode == 2, second.stderr
        assert f"'{out}' is being written by another process" in _flat(second.stderr)
        assert "certified" not in second.stdout                   # refused before the work
        with pytest.raises(atomic.OutputBusy, match="d.json"):    # and so is the API
            atomic.write_text(out, "{}")
        first.communicate("go\n", timeout=60)
    finally:
        if first.poll() is None:
            first.kill()
    assert first.returncode == 0
    assert json.loads(out.read_text()) == {"half": "whole"}
    assert _leftovers(tmp_path, "d.json") == []


# -- kill -9 mid-write --------------------------------------------------------------------------
_BIG_WRITER = """
import sys
import numpy as np
from toolbox.sim.result import Result
n = 3_000_000
Result(np.arange(n) * 1e-3, {k: np.full(n, np.pi) for k in "abcdef"}, {}).to_csv(sys.argv[1])
"""


@pytest.mark.slow
def test_kill_9_mid_write_keeps_the_earlier_result(tmp_path):
    r = tmp_path / "r.csv"
    _result(100).to_csv(r)
    before = r.read_bytes(), meta_path(r).read_bytes()
    child = subprocess.Popen([sys.executable, "-c", _BIG_WRITER, str(r)], env=ENV)
    try:
        t0 = time.time()
        while time.time() - t0 < 300:
            temps = [p for p in tmp_path.glob(".r.csv.tmp-*") if p.stat().st_size > 100_000]
            if temps or child.poll() is not None:
                break
            time.sleep(0.02)
        assert child.poll() is None and temps, "the writer ended before it could be killed"
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
    assert (r.read_bytes(), meta_path(r).read_bytes()) == before
    assert Result.from_csv(r).t.shape == (100,)
    # the next writer removes what the killed one left (its temporary file, its lock file)
    _result(10).to_csv(r)
    assert Result.from_csv(r).t.shape == (10,)
    assert _leftovers(tmp_path, "r.csv") == [] and _leftovers(tmp_path, "r.meta.json") == []


# -- full disk ------------------------------------------------------------------------------------
@pytest.mark.slow
def test_full_disk_keeps_the_earlier_design(tmp_path):
    """issue 20 item 2: `qpid certify --out d.json` under `ulimit -f 4` replaced a valid
    10.7 KB design by 4 KB of cut JSON."""
    out = tmp_path / "d.json"
    out.write_bytes((DESIGNS / "paper-pid.json").read_bytes())
    before = out.read_bytes()
    assert len(before) > 8192
    p = _run([*CERTIFY, "--out", out], tmp_path, limit=4096)
    assert p.returncode == 1, p.stderr
    assert f"'{out}' was not written: File too large (EFBIG); the earlier file is unchanged" \
        in _flat(p.stderr)
    assert out.read_bytes() == before
    assert _leftovers(tmp_path, "d.json") == []


@pytest.fixture(scope="module")
def cosim_out(plant_fmu, tmp_path_factory):
    """A complete cosim result (CSV + meta) of paper-sat (in-process) with the plant FMU."""
    folder = tmp_path_factory.mktemp("cosim")
    args = ["cosim", "--controller", "paper-sat", "--plant", plant_fmu, "--map",
            MAPS / "quadrotor.toml", "--t-end", "1.0", "--dt", "0.001"]
    p = _run([*args, "--out", folder / "r.csv"], folder)
    assert p.returncode == 0, p.stderr
    return folder, args


@pytest.mark.slow
def test_full_disk_keeps_the_earlier_result_and_its_metadata(cosim_out, plant_fmu):
    folder, args = cosim_out
    r = folder / "r.csv"
    before = r.read_bytes(), meta_path(r).read_bytes()
    with zipfile.ZipFile(plant_fmu) as z:         # (fmpy extracts the plant under the limit)
        biggest = max(i.file_size for i in z.infolist())
    limit = len(before[0]) // 2
    assert biggest < limit < len(before[0])
    p = _run([*args, "--out", r], folder, limit=limit)
    assert p.returncode == 1, p.stderr
    assert f"'{r}' was not written: File too large (EFBIG)" in _flat(p.stderr)
    assert (r.read_bytes(), meta_path(r).read_bytes()) == before
    assert _leftovers(folder, "r.csv") == [] and _leftovers(folder, "r.meta.json") == []


@pytest.mark.slow
def test_cosim_refuses_a_fifo_a_metadata_folder_and_a_busy_output(cosim_out, tmp_path):
    folder, args = cosim_out
    fifo = tmp_path / "f.csv"
    os.mkfifo(fifo)
    p = _run([*args, "--t-end", "0.02", "--out", fifo], tmp_path, timeout=300)
    assert p.returncode == 2 and "is not a regular file" in _flat(p.stderr), p.stderr
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "r.meta.json").mkdir()
    p = _run([*args, "--out", tmp_path / "meta" / "r.csv"], tmp_path, timeout=300)
    assert p.returncode == 2 and "r.meta.json' is a directory" in _flat(p.stderr), p.stderr
    assert not (tmp_path / "meta" / "r.csv").exists()
    # a second cosim onto a result being written: refused by name, the first one's kept
    r = folder / "r.csv"
    before = r.read_bytes(), meta_path(r).read_bytes()
    atomic.claim(r)
    try:
        p = _run([*args, "--out", r], folder, timeout=300)
    finally:
        atomic.release(r)
    assert p.returncode == 2 and f"'{r}' is being written by another process" in \
        _flat(p.stderr), p.stderr
    assert (r.read_bytes(), meta_path(r).read_bytes()) == before


# -- campaigns ------------------------------------------------------------------------------------
@pytest.fixture
def campaign_dir(tmp_path):
    """A complete campaign of 8 runs in 2 chunks, its chunks computed without dask."""
    cfg = camp.CampaignConfig.make(load_design("paper-sat"), 8, seed=3, chunk=4, t_end=0.2)
    out = tmp_path / "c"
    camp.prepare_dir(out, cfg)
    for i in range(cfg.n_chunks):
        camp.write_chunk(out, cfg.digest(), i, camp.run_chunk(cfg.to_dict(), i))
    return out, cfg


def test_a_rewritten_chunk_is_named_and_never_merged(campaign_dir):
    out, cfg = campaign_dir
    good = camp.load_results(out, cfg)
    path = out / "chunks" / "chunk-00001.npz"
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data["decrease_excess"] = data["decrease_excess"] + 1.0     # digest and index kept
    np.savez(path, **data)
    assert str(data["campaign"]) == cfg.digest() and int(data["chunk"]) == 1
    assert camp.chunk_status(out, cfg.digest(), 1) == (None, "damaged (checksum mismatch)")
    with pytest.raises(ValueError, match=r"chunk 1 of 2 .*chunk-00001\.npz.*checksum mismatch"):
        camp.load_results(out, cfg)
    with pytest.raises(InputError, match=r"chunk 1 .*chunk-00001\.npz.*--strict"):
        camp.run_campaign(cfg, out, strict=True)
    with pytest.raises(ValueError, match=r"chunk 1 \(run 5\) .*checksum mismatch"):
        camp.replay(out, 5)
    # the untouched chunk is still trusted, with the values it had
    ok, why = camp.chunk_status(out, cfg.digest(), 0)
    assert why is None and np.array_equal(ok["decrease_excess"], good["decrease_excess"][:4])


def test_a_truncated_or_unrecorded_chunk_is_named(campaign_dir):
    out, cfg = campaign_dir
    path = out / "chunks" / "chunk-00000.npz"
    path.write_bytes(path.read_bytes()[:200])
    assert camp.chunk_status(out, cfg.digest(), 0) == (None, "damaged (checksum mismatch)")
    doc = json.loads((out / "campaign.json").read_text())
    del doc["chunks"]["1"]                                     # (an older version's chunk)
    (out / "campaign.json").write_text(json.dumps(doc))
    data, why = camp.chunk_status(out, cfg.digest(), 1)
    assert data is None and why.startswith("no checksum in campaign.json")


def test_a_damaged_campaign_json_is_refused_naming_the_file_and_key(campaign_dir, qpid):
    out, cfg = campaign_dir
    manifest = out / "campaign.json"
    text = manifest.read_text()
    manifest.write_text(text[: len(text) // 2])                 # truncated
    code, msg = qpid("campaign", "--replay", out, "--run", "0")
    assert code == 2 and f"campaign file '{manifest}' is damaged (not valid JSON" in _flat(msg)
    with pytest.raises(InputError, match="campaign.json' is damaged"):
        camp.run_campaign(cfg, out)
    # a broken field under the digest of the campaign
    doc = json.loads(text)
    doc["config"]["n"] = "sixty-four"
    manifest.write_text(json.dumps(doc))
    code, msg = qpid("campaign", "--replay", out, "--run", "0")
    assert code == 2 and f"campaign file '{manifest}': config: n = 'sixty-four'" in _flat(msg)
    with pytest.raises(InputError, match=r"campaign.json': config n edited or damaged "
                                         r"\(n = 'sixty-four'"):
        camp.run_campaign(cfg, out)
    # a valid value under a digest that is not its own
    doc["config"]["n"] = 9
    manifest.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="does not match its config"):
        camp.load_config(out)
    with pytest.raises(InputError, match=r"config n edited or damaged \(n = 9"):
        camp.run_campaign(cfg, out)
    doc["config"]["n"] = 8
    doc["chunks"]["0"] = "not a checksum"
    manifest.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"chunks.0 = 'not a checksum'"):
        camp.load_results(out, cfg)


def test_campaign_out_into_a_folder_that_cannot_be_written_is_refused_up_front(tmp_path, qpid):
    fifo = tmp_path / "f"
    os.mkfifo(fifo)
    code, msg = qpid("campaign", "--design", "paper-sat", "--n", "3", "--out", fifo)
    assert code == 2 and "exists and is not a directory" in _flat(msg)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.access(ro, os.W_OK):
            pytest.skip("running as root: a folder's mode does not stop its writes")
        t0 = time.perf_counter()
        code, msg = qpid("campaign", "--design", "paper-sat", "--n", "3", "--out", ro / "c")
        assert code == 2 and "is not writable" in _flat(msg), msg
        assert time.perf_counter() - t0 < 60      # (a guard against a campaign that ran)
    finally:
        ro.chmod(0o700)


@pytest.mark.slow
def test_cli_rerun_recomputes_a_rewritten_chunk_and_reports_it(tmp_path):
    args = ["campaign", "--design", "paper-sat", "--n", "8", "--chunk-size", "4", "--t-end",
            "0.2", "--seed", "3", "--workers", "1", "--out", tmp_path / "c"]
    first = _run(args, tmp_path)
    assert first.returncode == 0, first.stderr
    rep0 = json.loads((tmp_path / "c" / "report.json").read_text())
    path = tmp_path / "c" / "chunks" / "chunk-00001.npz"
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    tampered = {**data, "decrease_excess": data["decrease_excess"] + 1.0}
    np.savez(path, **tampered)
    strict = _run([*args, "--strict"], tmp_path)
    assert strict.returncode == 2 and "checksum mismatch" in _flat(strict.stderr)
    again = _run(args, tmp_path)
    assert again.returncode == 0, again.stderr
    assert f"chunk 1 ({path}): damaged (checksum mismatch), recomputed" in _flat(again.stderr)
    assert "(1 of 2 chunks were on disk already; 1 damaged or unverified, recomputed)" in \
        _flat(again.stdout)
    rep = json.loads((tmp_path / "c" / "report.json").read_text())
    for name, c in rep["claims"].items():
        assert (c["violations_covered"], c["violations_uncovered"]) == (
            rep0["claims"][name]["violations_covered"],
            rep0["claims"][name]["violations_uncovered"]), name
    with np.load(path) as z:                                   # recomputed, not the tampered
        assert np.array_equal(z["decrease_excess"], data["decrease_excess"])
