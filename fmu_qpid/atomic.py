"""Durable writes of every file the project makes: results, metadata, designs,
reports, figures, campaign chunks, FMUs and kernels.

Each file is written to a temporary file beside it, fsynced and renamed into place
(a group, :func:`replacing_group`, renamed together with roll-back); a failure keeps
the earlier file and raises one :class:`WriteError` (exit 1). :func:`check_target` and
:func:`claim` refuse an unusable target or one another process is writing
(:class:`OutputBusy`, exit 2) before the work starts. numpy-only like the rest of the
runtime.

The rules in full (groups, locks, what a killed writer leaves): docs/errors.md
("How a file is written").
"""

from __future__ import annotations

import atexit
import contextlib
import errno
import os
import shutil
import stat
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

from fmu_qpid.artifacts.validate import InputError, output_path
from fmu_qpid.errors import QpidError

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows: no advisory locks
    fcntl = None

__all__ = ["WriteError", "OutputBusy", "check_target", "claim", "release", "release_all", "replacing",
           "replacing_group", "write_bytes", "write_text"]


class WriteError(QpidError, OSError):
    """A file that could not be written (full disk, file size limit, I/O error); the
    message names the file and the reason, and says that the earlier file is unchanged.
    ``errno`` is the cause's, ``path`` the file's."""

    path: Path | None = None


class OutputBusy(InputError):
    """An output that another process is writing (its lock file is held)."""


def _label(what: str, path: Path) -> str:
    return f"{what} {str(path)!r}"


def check_target(path: str | os.PathLike, what: str = "output") -> Path:
    """Check that ``path`` can be replaced by a regular file: it is absent or a
    regular file (a symbolic link is followed), and its folder exists and is writable
    (:func:`fmu_qpid.artifacts.validate.output_path`, the one check of an output).

    Returns the path as given (a Path); InputError naming the file otherwise.
    """
    return output_path(path, what)


def _real(p: Path) -> Path:
    return Path(os.path.realpath(p))


# -- locks -------------------------------------------------------------------------------
_claimed: dict[Path, tuple[int, Path]] = {}


def _lock(target: Path, what: str, wait: bool = False) -> tuple[int, Path] | None:
    """An exclusive flock on ``.NAME.lock`` beside ``target`` (a real path); OutputBusy if
    another process holds it (with ``wait``: once it released it). The inode is checked
    after locking, so that a lock file removed by its releaser in between is not taken."""
    if fcntl is None:  # pragma: no cover
        return None
    lock = target.with_name(f".{target.name}.lock")
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
        except OSError as exc:
            raise InputError(f"{_label(what, target)}: its lock file {str(lock)!r} cannot be "
                             f"made: {exc.strerror or exc}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            os.close(fd)
            raise OutputBusy(f"{_label(what, target)} is being written by another process "
                             f"(it holds {str(lock)!r}); wait for it or use another file "
                             "name") from None
        try:
            same = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd, lock
        os.close(fd)      # (the releaser removed it between our open and our lock)


def _unlock(held: tuple[int, Path] | None) -> None:
    if held is None:
        return
    fd, lock = held
    with contextlib.suppress(OSError):
        os.unlink(lock)   # (still locked: a waiting opener sees another inode and retries)
    os.close(fd)


def claim(path: str | os.PathLike, what: str = "output", *, suffix: str | None = None) -> Path:
    """Check ``path`` (:func:`check_target`) and hold its write lock until
    :func:`release` or the end of the process, so that another process writing it is
    refused by name (OutputBusy) from now on; the writes of this process proceed.

    Returns the path as given.
    """
    p = output_path(path, what, suffix=suffix)
    real = _real(p)
    if real not in _claimed:
        held = _lock(real, what)
        if held is not None:
            _claimed[real] = held
    return p


def release(path: str | os.PathLike) -> None:
    """Release a lock :func:`claim` took (nothing if none)."""
    _unlock(_claimed.pop(_real(Path(path)), None))


@atexit.register
def release_all() -> None:
    """Release every lock :func:`claim` took (at exit, or when a command ends)."""
    for real in list(_claimed):
        _unlock(_claimed.pop(real))


# -- writes ------------------------------------------------------------------------------
def _temp_prefix(target: Path) -> str:
    return f".{target.name}.tmp-"


def _drop_stale(target: Path) -> None:
    """Temporary files of ``target`` left by a writer that was killed (the caller holds
    the target's lock, so no live writer owns one)."""
    for stale in target.parent.glob(f"{_glob_escape(_temp_prefix(target))}*"):
        with contextlib.suppress(OSError):
            stale.unlink()


def _glob_escape(text: str) -> str:
    return "".join(f"[{c}]" if c in "*?[" else c for c in text)


def _mode(target: Path) -> int:
    """The permissions of the file that replaces ``target``: its own if it exists, else
    what ``open`` would give (0o666 less the umask)."""
    try:
        return stat.S_IMODE(os.stat(target).st_mode)
    except OSError:
        mask = os.umask(0)
        os.umask(mask)
        return 0o666 & ~mask


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - a platform that cannot open folders
        return
    try:
        with contextlib.suppress(OSError):
            os.fsync(fd)
    finally:
        os.close(fd)


def _reason(exc: OSError) -> str:
    name = errno.errorcode.get(exc.errno or 0)
    text = exc.strerror or str(exc)
    return f"{text} ({name})" if name else text


@contextlib.contextmanager
def replacing_group(paths: Sequence[str | os.PathLike], what: Sequence[str] | str = "output",
                    *, wait: bool = False) -> Iterator[list[Path]]:
    """Write several files that are replaced together: yields one temporary path per
    target (in the targets' folders, with their suffixes) for the caller to write; on a
    normal exit all are fsynced and renamed into place (module docstring: a failed rename
    puts the earlier files back).

    Parameters
    ----------
    paths : sequence of path-like
        The targets; each must pass :func:`check_target`.
    what : str or sequence of str
        What each file is, for messages ("result CSV", "design file", ...).
    wait : bool
        Wait for another process writing a target to finish (a cache that two processes
        may fill at once) instead of refusing (the default, OutputBusy).

    Raises
    ------
    fmu_qpid.artifacts.validate.InputError
        A target that is not a regular file or whose folder cannot be written (before
        anything is written); OutputBusy when another process writes one of them.
    WriteError
        An OSError while writing, flushing or renaming; nothing is replaced.
    """
    targets = [Path(p) for p in paths]
    whats = [what] * len(targets) if isinstance(what, str) else list(what)
    for p, w in zip(targets, whats):
        check_target(p, w)
    reals = [_real(p) for p in targets]
    held: list[tuple[int, Path] | None] = []
    temps: list[Path] = []
    try:
        for real, w in zip(reals, whats):
            if real not in _claimed:
                held.append(_lock(real, w, wait))
            _drop_stale(real)
        current = 0
        try:
            for real in reals:
                fd, name = tempfile.mkstemp(dir=real.parent, prefix=_temp_prefix(real),
                                            suffix=real.suffix)
                try:
                    os.fchmod(fd, _mode(real))      # (mkstemp's is 0o600)
                finally:
                    os.close(fd)
                temps.append(Path(name))
            yield list(temps)
            for current, tmp in enumerate(temps):
                _fsync_file(tmp)
            _commit(reals, temps)
        except OSError as exc:
            k = _member(exc, temps, reals, current)
            p, w = targets[k], whats[k]
            others = ", ".join(repr(str(t)) for t in targets if t is not p)
            rest = f"; {others} not replaced either" if others else ""
            earlier = "the earlier file is unchanged" if p.exists() else "nothing was written"
            err = WriteError(f"{_label(w, p)} was not written: {_reason(exc)}; {earlier}{rest}")
            err.errno, err.path = exc.errno, p
            raise err from None
        finally:
            for tmp in temps:
                with contextlib.suppress(OSError):
                    tmp.unlink()
    finally:
        for h in held:
            _unlock(h)


def _member(exc: OSError, temps: list[Path], reals: list[Path], current: int) -> int:
    """Which member an OSError is about: by the file names it carries, else ``current``."""
    names = {str(exc.filename), str(exc.filename2)}
    for k, (tmp, real) in enumerate(zip(temps, reals)):
        if str(tmp) in names or str(real) in names:
            return k
    return min(current, len(reals) - 1)


def _commit(reals: list[Path], temps: list[Path]) -> None:
    """Rename ``temps`` over ``reals`` in order; on a failure at member k put members
    0..k-1 back from backups and raise the OSError."""
    if len(reals) == 1:
        os.replace(temps[0], reals[0])
        _fsync_dir(reals[0].parent)
        return
    backups: list[Path | None] = []
    try:
        for real in reals:
            if real.exists():
                fd, name = tempfile.mkstemp(dir=real.parent, prefix=_temp_prefix(real),
                                            suffix=".bak")
                os.close(fd)
                b = Path(name)
                try:
                    os.unlink(b)
                    os.link(real, b)
                except OSError:
                    shutil.copy2(real, b)
                backups.append(b)
            else:
                backups.append(None)
        done = 0
        try:
            for done, (real, tmp) in enumerate(zip(reals, temps)):
                os.replace(tmp, real)
        except OSError:
            for j in range(done):
                with contextlib.suppress(OSError):
                    if backups[j] is not None:
                        os.replace(backups[j], reals[j])
                    else:
                        os.unlink(reals[j])
            raise
        for folder in {r.parent for r in reals}:
            _fsync_dir(folder)
    finally:
        for b in backups:
            if b is not None:
                with contextlib.suppress(OSError):
                    b.unlink()


@contextlib.contextmanager
def replacing(path: str | os.PathLike, what: str = "output", *, wait: bool = False
              ) -> Iterator[Path]:
    """Write one file durably: yields a temporary path beside ``path`` (same suffix) for
    the caller to write; renamed over ``path`` once the block ends without an exception
    (:func:`replacing_group` of one file: the same checks, lock, ``wait`` and errors)."""
    with replacing_group([path], [what], wait=wait) as (tmp,):
        yield tmp


def write_bytes(path: str | os.PathLike, data: bytes, what: str = "output") -> Path:
    """Replace ``path`` by a file holding ``data`` (:func:`replacing`); returns the path."""
    with replacing(path, what) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str, what: str = "output") -> Path:
    """Replace ``path`` by a UTF-8 text file holding ``text`` (:func:`replacing`)."""
    return write_bytes(path, text.encode("utf-8"), what)
