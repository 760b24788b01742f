"""Progress of a long command, on a terminal only.

:func:`progress` is the one helper every ``qpid`` command uses: on a terminal
(the console's stream is a TTY) it shows a transient rich progress line, a bar
when the amount of work is known and a spinner otherwise; anywhere else (CI, a
pipe, a file, ``--json``) it prints nothing at all. Nested uses share one
display (rich allows one live display at a time), each as its own line.
"""

from __future__ import annotations

import sys
from contextlib import contextmanager
from typing import Iterator, Protocol

from rich.console import Console
from rich.progress import (BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn,
                           TimeElapsedColumn)

__all__ = ["Update", "progress", "shows_progress"]


class Update(Protocol):
    """What :func:`progress` yields: ``update(advance=1)`` after one unit of work,
    ``update(completed=k)`` to set the count, ``update(description="...")`` for what is
    running now, ``update(total=n)`` once the amount of work is known; any combination."""

    def __call__(self, advance: float | None = None, *, completed: float | None = None,
                 total: float | None = None, description: str | None = None) -> None: ...


def _noop(advance=None, *, completed=None, total=None, description=None) -> None:
    return None


_active: Progress | None = None


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):      # no isatty, or a closed stream
        return False


def shows_progress(console: Console) -> bool:
    """Whether :func:`progress` draws on ``console``: its stream is an interactive
    terminal (not a pipe, a file or a dumb terminal)."""
    return console.is_terminal and not console.is_dumb_terminal


@contextmanager
def progress(description: str, total: float | None = None, *, console: Console | None = None,
             quiet: bool = False) -> Iterator[Update]:
    """A progress line for the block, or nothing when the console is not a terminal.

    Parameters
    ----------
    description : str
        What the block does (shown before the bar).
    total : float, optional
        The units of work (a bar with "k/n"); None: a spinner until it is set.
    console : rich Console, optional
        Where to draw; default a console on stderr.
    quiet : bool
        Draw nothing (a command's ``--json``).

    Yields
    ------
    Update
        The callable a loop reports through; a no-op when nothing is drawn.
    """
    global _active
    con = console if console is not None else Console(stderr=True)
    if quiet or not shows_progress(con):
        yield _noop
        return
    own = _active is None
    if own:
        # stdout goes through the display only when it is a terminal too: rich would send
        # it to the console's stream, so `qpid demo > log` would lose its lines to stderr
        _active = Progress(SpinnerColumn(), TextColumn("{task.description}"), BarColumn(),
                           MofNCompleteColumn(), TimeElapsedColumn(), console=con,
                           transient=True, redirect_stdout=_isatty(sys.stdout))
        _active.start()
    bar = _active
    task = bar.add_task(description, total=total)
    bar.refresh()

    def update(advance=None, *, completed=None, total=None, description=None) -> None:
        kw = {k: v for k, v in (("advance", advance), ("completed", completed),
                                ("total", total), ("description", description)) if v is not None}
        # drawn now: the loops report a few times a second at most
        bar.update(task, refresh=True, **kw)

    try:
        yield update
    finally:
        bar.remove_task(task)
        if own:
            bar.stop()
            _active = None
