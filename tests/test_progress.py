"""toolbox.progress: a progress line on a terminal, nothing anywhere else."""

from __future__ import annotations

import io

import pytest
from click.testing import CliRunner
from rich.console import Console

from toolbox.progress import progress, shows_progress


def _terminal() -> tuple[Console, io.StringIO]:
    buf = io.StringIO()
    return Console(file=buf, force_terminal=True, width=100), buf


def test_nothing_is_printed_without_a_terminal():
    buf = io.StringIO()
    con = Console(file=buf)                      # a StringIO is not a TTY
    assert not shows_progress(con)
    with progress("simulating", 3, console=con) as update:
        for _ in range(3):
            update(1, description="simulating: one more")
    assert buf.getvalue() == ""


def test_a_terminal_shows_the_description_and_the_count():
    con, buf = _terminal()
    assert shows_progress(con)
    with progress("simulating Section 7", 4, console=con) as update:
        update(1)
        update(description="simulating Section 7: pid_d done")
        con.file.flush()
    text = buf.getvalue()
    assert "simulating Section 7" in text and "pid_d done" in text and "/4" in text


def test_quiet_draws_nothing_on_a_terminal():
    con, buf = _terminal()
    with progress("json output", 2, console=con, quiet=True) as update:
        update(1)
    assert buf.getvalue() == ""


def test_nested_progress_shares_one_display():
    """rich allows one live display: the inner block becomes a second line of the outer."""
    con, buf = _terminal()
    with progress("qpid demo", 2, console=con) as outer:
        with progress("inner stage", console=con) as inner:
            inner(description="inner stage: working")
        outer(1)
    text = buf.getvalue()
    assert "qpid demo" in text and "inner stage: working" in text


def test_campaign_adapter_sets_the_count():
    from toolbox.studies.campaign import Progress as CampaignProgress
    from toolbox.cli.studies import _campaign_progress

    seen = []
    _campaign_progress(lambda *a, **kw: seen.append(kw))(
        CampaignProgress(32, 64, 1, 2, 4, 0, 3.0))
    assert seen[0]["completed"] == 32 and "2/4 chunks" in seen[0]["description"]
    assert "violations 1" in seen[0]["description"]


@pytest.mark.slow
def test_a_command_prints_progress_on_a_terminal_only(monkeypatch):
    """qpid certify through the CLI: its stderr (CliRunner's, not a TTY) has no progress;
    with the command's console forced to a terminal, the solver's steps are shown."""
    from toolbox import cli
    from toolbox.cli import design as cli_design

    args = ["certify", "--K", "paper-pid", "--gamma", "0.21"]
    r = CliRunner().invoke(cli.main, args)
    assert r.exit_code == 0, r.output
    assert "certify (" not in r.output and "\x1b[" not in r.output
    con, buf = _terminal()
    monkeypatch.setattr(cli_design, "err", con)  # (certify's console)
    r = CliRunner().invoke(cli.main, args)
    assert r.exit_code == 0, r.output
    assert "certify" in buf.getvalue() and "\x1b[" in buf.getvalue()


def test_reproduce_summary_is_whole_in_help():
    """qpid --help lists each command's summary; click cut reproduce's at "Figs."."""
    from toolbox import cli

    r = CliRunner().invoke(cli.main, ["--help"], terminal_width=100)
    line = next(ln for ln in r.output.splitlines() if ln.strip().startswith("reproduce"))
    assert "Figs. 2-17" in line
