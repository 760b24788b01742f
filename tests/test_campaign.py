"""Campaigns: the sampler of Theorem 2's set, chunks, resume, a real dask cluster."""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fmu_qpid.controller import ImplicitPID
from fmu_qpid.artifacts.resolve import load_design
from toolbox.studies import campaign as camp
from toolbox.sim.initial_sets import sample_initial_set

ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
QPID = str(Path(sys.executable).with_name("qpid"))
DASK = str(Path(sys.executable).with_name("dask"))
#: a small campaign whose chunks take about a second each (paper-sat, 1 ms, 2 s)
SMALL = ["--design", "paper-sat", "--n", "36", "--chunk-size", "4", "--t-end", "2.0", "--seed", "7"]

# -- the sampler ---------------------------------------------------------------


def test_samples_lie_in_theorem2_set_and_on_its_boundary():
    d = load_design("paper-sat")
    s = sample_initial_set(d, 400, seed=3)
    c = ImplicitPID(d)
    V = np.array([c.lyapunov(np.array(c.zeta(x))) for x in s.sigma0])   # independent solve
    Vbar = V + d.q * np.sum(s.d ** 2, axis=1)
    assert np.all(Vbar <= 1 + 1e-12)
    assert np.allclose(Vbar[s.boundary], 1.0, atol=1e-12)
    assert np.all(Vbar[~s.boundary] < 1)
    assert np.all(np.abs(s.d) <= np.abs(np.array(d.design_spec().disturbance)))
    assert 0.4 < s.boundary.mean() < 0.6
    assert np.allclose(s.V0, V, rtol=1e-12)


def test_a_run_depends_on_seed_and_index_only():
    d = load_design("paper-sat")
    a = sample_initial_set(d, 12, seed=5, mismatch=0.2)
    b = sample_initial_set(d, [11, 3], seed=5, mismatch=0.2)
    assert np.array_equal(b.sigma0, a.sigma0[[11, 3]]) and np.array_equal(b.d, a.d[[11, 3]])
    assert np.array_equal(b.mass_scale, a.mass_scale[[11, 3]])
    assert np.all(np.abs(a.mass_scale - 1) <= 0.2) and np.any(a.mass_scale != 1)
    assert not np.array_equal(sample_initial_set(d, 12, seed=6).sigma0, a.sigma0)


def test_uniform_in_the_set():
    """Uniform in {V(zeta) + q||d||^2 <= 1}: given d, V(zeta)/(1 - q||d||^2) has the CDF
    x^trH (vol{V <= x} = x^trH vol{V <= 1}); and the d marginal, checked against an
    importance-sampling estimate from uniform d in the box."""
    d = load_design("paper-sat")
    n = 3000
    s = sample_initial_set(d, n, seed=11, boundary_fraction=0.0)
    trH = float(d.weights.sum())
    qd = s.Vbar0 - s.V0
    u = np.sort((s.V0 / (1 - qd)) ** trH)
    ks = np.max(np.abs(u - np.arange(1, n + 1) / n))
    assert ks < 1.63 / math.sqrt(n)                     # Kolmogorov-Smirnov at 1 %
    dbar = np.abs(np.array(d.design_spec().disturbance))
    rng = np.random.default_rng(0)
    D = rng.uniform(-dbar, dbar, size=(400_000, 4))
    w = np.clip(1 - d.q * np.sum(D * D, axis=1), 0, None) ** trH
    for j in (2, 0):
        ref = np.sum(w * D[:, j] ** 2) / np.sum(w)
        est = np.mean(s.d[:, j] ** 2)
        assert abs(est - ref) < 5 * np.std(s.d[:, j] ** 2) / math.sqrt(n), (j, est, ref)


# -- configuration and files ---------------------------------------------------


def test_chunk_rule_and_campaign_identity(tmp_path):
    assert [camp.chunk_size(n) for n in (1, 100, 2000, 10**6)] == [16, 16, 250, 500]
    a = camp.CampaignConfig.make(load_design("paper-sat"), 40, seed=1, t_end=1.0)
    assert a.dt == 1e-3 and a.chunk == 16 and a.n_chunks == 3
    assert a.chunk_runs(2).tolist() == list(range(32, 40))
    assert a.digest() == camp.CampaignConfig.make(load_design("paper-sat"), 40, seed=1, t_end=1.0).digest()
    assert a.digest() != camp.CampaignConfig.make(load_design("paper-sat"), 40, seed=2, t_end=1.0).digest()
    assert not a.covered()                                   # the saturated law
    camp.prepare_dir(tmp_path / "c", a)
    with pytest.raises(ValueError, match="seed"):
        camp.prepare_dir(tmp_path / "c", camp.CampaignConfig.make(load_design("paper-sat"), 40,
                                                                  seed=2, t_end=1.0))
    # a torn file or a file of another campaign counts as missing
    camp.write_chunk(tmp_path / "c", a.digest(), 0, {"run": np.arange(3), "chunk": np.array(0)})
    assert camp.read_chunk(tmp_path / "c", a.digest(), 0) is not None
    assert camp.read_chunk(tmp_path / "c", "another", 0) is None
    (tmp_path / "c" / "chunks" / "chunk-00001.npz").write_bytes(b"PK\x03\x04 torn")
    assert camp.read_chunk(tmp_path / "c", a.digest(), 1) is None
    assert not list((tmp_path / "c" / "chunks").glob("*.tmp"))


def test_cli_bad_input_exits_2(tmp_path, qpid):
    code, out = qpid("campaign", "--design", "nope", "--n", "3", "--out", tmp_path)
    assert code == 2 and "nope" in out
    code, out = qpid("campaign", "--replay", tmp_path, "--run", "0")
    assert code == 2 and "campaign.json" in out
    code, out = qpid("campaign", "--design", "paper-sat", "--n", "3", "--t-end", "5",
                     "--dt", "0.003", "--out", tmp_path / "x")
    assert code == 2 and "t_end = 5 s is not a whole number of samples dt = 0.003 s" in " ".join(
        out.split())
    code, out = qpid("campaign", "--design", "paper-sat", "--n", "3", "--noise-box",
                     "--noise-bias", "--out", tmp_path / "y")
    assert code == 2 and "choose one signal" in out
    code, out = qpid("campaign", "--design", "paper-sat", "--n", "3", "--noise-bias",
                     "--out", tmp_path / "z")
    assert code == 2 and "no [design] noise bound" in out


def test_a_short_horizon_takes_the_default_dt():
    """--t-end below 1 s without --dt: the default dt (1 ms for paper-sat), not a refusal
    against the placeholder dt."""
    cfg = camp.CampaignConfig.make(load_design("paper-sat"), 4, t_end=0.5)
    assert cfg.t_end == 0.5 and cfg.dt == 1e-3


@pytest.mark.slow
def test_coverage_needs_the_blocks_that_keep_runs_inside_lemma1(paper_toml_design):
    """paper-sat flown with the unsaturated law is within its safe sample time, but its
    certificate has no state bound (c) and no thrust range (e): nothing keeps the runs
    inside Lemma 1's embedding, so that is named among the reasons its runs are findings
    (they used to count as covered and 5 of 16 then 'violated' the decrease claim).
    paper-pid and the paper.toml design have both blocks: their only reason is that no
    sampled test backs the period."""
    sat = camp.CampaignConfig.make(load_design("paper-sat"), 4, t_end=0.5, dt=1e-3, controller="pid")
    why = " ".join(sat.uncovered_because())
    assert not sat.covered() and "Lemma 1's embedding" in why
    assert all(name in why for name in ("bound:phi", "bound:theta", "bound:psi_dot", "thrust"))
    assert "saturated" not in why and "above the frozen-V bound" not in why
    for design in ("paper-pid", paper_toml_design[0]):
        cfg = camp.CampaignConfig.make(load_design(design), 4)
        why = cfg.uncovered_because()
        assert len(why) == 1 and why[0].startswith("no sampled test"), why


def test_a_semi_implicit_campaign_flies_that_law_as_findings():
    """--discretization semi_implicit: every run flies ImplicitPID's semi-implicit law
    with sample_time = dt (default dt within c V_hi), the runs are findings with that
    reason, and the chunk's runs equal simulate_sampled's of the same law (the batch's
    semi-implicit law, tests/test_batch.py), here through their settling times."""
    from toolbox.sim.simulate import simulate_sampled

    cfg = camp.CampaignConfig.make(load_design("paper-pid"), 3, discretization="semi_implicit", t_end=1.0,
                                   seed=2)
    c = cfg.controller_obj()
    assert c.discretization == "semi_implicit" and c.sample_time == cfg.dt == 1e-3
    assert not cfg.covered() and "semi_implicit law" in " ".join(cfg.uncovered_because())
    R = camp.run_chunk(cfg.to_dict(), 0)
    for k in range(3):
        ref = simulate_sampled(cfg.controller_obj(), R["sigma0"][k], cfg.t_end, cfg.dt,
                               d=R["d"][k])
        assert R["V_max"][k] == pytest.approx(ref["V"].max(), rel=1e-9)
        assert np.allclose(R["max_abs"][k], np.abs(ref.states()).max(axis=0), rtol=1e-9,
                           atol=1e-12)
    assert camp.CampaignConfig.make(load_design("paper-pid"), 3, t_end=1.0).digest() != cfg.digest()


def test_the_default_horizon_is_a_whole_number_of_samples():
    """1.25/gamma rounded up to the default dt, also when the safe period puts dt off the
    grid of round values."""
    for design in ("paper-sat", "paper-pid"):
        cfg = camp.CampaignConfig.make(load_design(design), 4)
        n = cfg.t_end / cfg.dt
        assert abs(n - round(n)) < 1e-6 and cfg.t_end >= 1.25 / load_design(design).gamma - 1e-3


# -- running on dask -------------------------------------------------------------


def _chunks(d: Path) -> dict[str, np.ndarray]:
    cfg = camp.load_config(d)
    R = camp.load_results(d, cfg)
    return {k: v for k, v in R.items() if not k.startswith("chunk_")}


def _same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), k


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    """SMALL on a LocalCluster of two workers, through the CLI."""
    out = tmp_path_factory.mktemp("local") / "c"
    p = subprocess.run([QPID, "campaign", *SMALL, "--workers", "2", "--out", str(out)],
                       env=ENV, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr + p.stdout      # paper-sat is not covered: findings only
    return out


@pytest.mark.slow
def test_local_campaign_report_and_replay(local_run, qpid):
    rep = json.loads((local_run / "report.json").read_text())
    assert rep["n"] == 36 and rep["n_chunks"] == 9 and not rep["covered"]
    assert "saturated law" in " ".join(rep["why_not_covered"])
    assert len(rep["workers"]) == 2
    for f in rep["figures"]:
        assert (local_run / f).stat().st_size > 1000
    # the report's numbers from the chunks, recomputed
    R = camp.load_results(local_run)
    assert {"decrease", "initial_set"} <= set(rep["claims"])
    for name, c in rep["claims"].items():
        assert c["violations_covered"] == 0, name
    st = rep["claims"]["initial_set"]
    assert st["violations_uncovered"] == 0 and st["max_margin"] < 1e-12
    # a worst case replays alone with the same numbers
    run = rep["claims"]["initial_set"]["worst"][0]["run"]
    code, text = qpid("campaign", "--replay", local_run, "--run", run)
    assert code == 0, text
    assert (local_run / "replay" / f"run-{run}.csv").is_file()
    assert (local_run / "replay" / f"run-{run}-V.png").is_file()
    out = camp.replay(local_run, run)
    assert out["max_difference"] < 1e-9
    j = int(np.flatnonzero(R["run"] == run)[0])
    assert out["sigma0"] == R["sigma0"][j].tolist()


def _wait_for_chunks(d: Path, k: int, proc, timeout=120):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if len(list((d / "chunks").glob("chunk-*.npz"))) >= k if (d / "chunks").is_dir() else False:
            return
        if proc.poll() is not None:
            raise AssertionError(f"the campaign ended before {k} chunks: {proc.stderr.read()}")
        time.sleep(0.05)
    raise AssertionError("timed out waiting for chunks")


@pytest.mark.slow
def test_interrupted_client_resumes_without_redoing_chunks(local_run, tmp_path):
    out = tmp_path / "c"
    # one worker: the 9 chunks of about a second come one at a time, so 7 are still to come
    # when the second is seen (with two, a client starved on a busy machine could record
    # them all at once, and the Ctrl-C would land after the last)
    p = subprocess.Popen([QPID, "campaign", *SMALL, "--workers", "1", "--out", str(out)], env=ENV,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_chunks(out, 2, p)
        p.send_signal(signal.SIGINT)                   # Ctrl-C
        _, stderr = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, stderr
    assert "resume" in stderr
    first = {f.name: (f.stat().st_ino, f.stat().st_mtime_ns)
             for f in (out / "chunks").glob("chunk-*.npz")}
    assert 2 <= len(first) < 9
    q = subprocess.run([QPID, "campaign", *SMALL, "--workers", "2", "--out", str(out)], env=ENV,
                       capture_output=True, text=True, timeout=300)
    assert q.returncode == 0, q.stderr
    assert f"({len(first)} of 9 chunks were on disk already)" in q.stdout
    for f in (out / "chunks").glob("chunk-*.npz"):
        if f.name in first:                            # not redone, not rewritten
            assert (f.stat().st_ino, f.stat().st_mtime_ns) == first[f.name]
    _same(_chunks(out), _chunks(local_run))             # nothing lost, nothing different


@pytest.mark.slow
def test_real_scheduler_two_workers_one_killed(local_run, tmp_path):
    """`dask scheduler` and two `dask worker` processes on loopback; one worker is
    killed mid-run; the campaign completes with the LocalCluster run's results."""
    sched_file = tmp_path / "scheduler.json"
    procs = []
    try:
        procs.append(subprocess.Popen(
            [DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
             "--scheduler-file", str(sched_file)], env=ENV, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL))
        t0 = time.time()
        while not sched_file.is_file() and time.time() - t0 < 60:
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for _ in range(2):
            procs.append(subprocess.Popen(
                [DASK, "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                 "--host", "127.0.0.1"], env=ENV, stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL))
        out = tmp_path / "c"
        client = subprocess.Popen([QPID, "campaign", *SMALL, "--scheduler", address, "--out",
                                   str(out)], env=ENV, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True)
        procs.append(client)
        _wait_for_chunks(out, 2, client)
        procs[1].kill()                                  # one worker dies mid-run
        procs[1].wait(timeout=30)
        stdout, stderr = client.communicate(timeout=300)
        assert client.returncode == 0, stderr
        rep = json.loads((out / "report.json").read_text())
        assert rep["n"] == 36
        _same(_chunks(out), _chunks(local_run))
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()


@pytest.mark.slow
def test_campaign_on_the_paper_toml_design(paper_toml_design):
    """A few runs of the design paper.toml makes (conftest) at the default dt, half its
    frozen-V bound, over the whole horizon: findings (the spec asks for no sampled test),
    and in them no claim is violated and every run settles before its Vbar(0)/gamma."""
    dj = paper_toml_design[0]
    cfg = camp.CampaignConfig.make(load_design(str(dj)), 12, seed=4, chunk=12)
    assert cfg.dt <= cfg.design_obj().safe_dt and cfg.t_end * cfg.design["gamma"] > 1
    R = camp.run_chunk(cfg.to_dict(), 0)
    R["chunk_wall_time_s"] = np.array([float(R["wall_time_s"])])
    rep = camp.evaluate(cfg, R)
    assert rep["covered_runs"] == 0 and rep["runs_with_violations"] == 0, rep["claims"]
    s = rep["claims"]["settling"]
    assert s["settled"] == 12 and s["ratio_to_bound"]["max"] < 1
    assert set(rep["claims"]) >= {"decrease", "bound:phi", "bound:theta", "bound:psi_dot",
                                  "thrust", "initial_set", "settling"}


@pytest.mark.slow
def test_demo_report_is_self_contained(local_run, tmp_path):
    """report.html embeds every figure (no external reference) and says what is missing."""
    import re

    from toolbox.studies.report import demo_report

    (tmp_path / "fig02.png").write_bytes((local_run / "figures" / "settling.png").read_bytes())
    (tmp_path / "metrics.json").write_text(json.dumps(
        {"claims": {"pid_d_settles": {"paper": "settles before 1/gamma", "measured": 3.2,
                                      "holds": True}}}))
    p = demo_report(tmp_path, certificate=None, cosim=None, campaign_dir=local_run)
    text = p.read_text()
    n_fig = len(json.loads((local_run / "report.json").read_text())["figures"])
    assert text.count("<img") == n_fig + 1 == len(re.findall("src='data:image/png;base64,", text))
    assert "http" not in text and "pid_d_settles" in text
    assert "Certification" in text and "not run" in text          # absent parts are named


def test_noise_per_state_is_the_scalars_stream_state_by_state(qpid, tmp_path):
    """--noise with 12 levels (or 'compare', qpid compare's): the same stream as one
    level scaled state by state, so (s, ..., s) flies exactly the runs of s; a level on
    one state alone moves the runs; 12 zeros are no noise. The config round-trips through
    JSON, its reason names the levels, and a wrong count is refused."""
    from toolbox.design.classical import NOISE_LEVELS
    base = dict(t_end=0.2, dt=1e-3, seed=3)
    design = load_design("paper-sat")

    def run(noise):
        cfg = camp.CampaignConfig.make(design, 2, noise=noise, **base)
        return cfg, camp.run_chunk(cfg.to_dict(), 0)

    _, scalar = run(0.002)
    cfg, same = run((0.002,) * 12)
    assert cfg.noisy and cfg.to_dict()["noise"] == [0.002] * 12
    assert camp.CampaignConfig.from_dict(cfg.to_dict()) == cfg
    for key in ("V_max", "max_abs"):
        np.testing.assert_array_equal(same[key], scalar[key])
    _, quiet = run(0.0)
    cfg0, zeros = run((0.0,) * 12)
    assert not cfg0.noisy
    np.testing.assert_array_equal(zeros["max_abs"], quiet["max_abs"])
    one = [0.0] * 12
    one[8] = 0.02                                   # the roll rate alone
    cfg1, moved = run(tuple(one))
    assert not np.array_equal(moved["max_abs"], quiet["max_abs"])
    assert "per state" in " ".join(cfg1.uncovered_because())
    with pytest.raises(ValueError, match="12 of them"):
        camp.CampaignConfig.make(design, 2, noise=(0.1, 0.2), **base)
    code, out = qpid("campaign", "--design", "paper-sat", "--n", "2", "--t-end", "0.2",
                     "--noise", "0.1,0.2", "--out", tmp_path / "bad")
    assert code == 2 and "12 comma-separated" in " ".join(out.split())
    code, out = qpid("campaign", "--design", "paper-sat", "--n", "2", "--t-end", "0.2",
                     "--noise", "compare", "--workers", "1", "--out", tmp_path / "ok")
    assert code == 0, out
    stored = camp.load_config(tmp_path / "ok")
    assert stored.noise == tuple(NOISE_LEVELS)
