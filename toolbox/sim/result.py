"""The record of a run: :class:`Result` (time and named signals, CSV with its metadata),
the names of its command and integral signals, and the longest run recorded.

Every simulator (continuous, sampled, batched), the co-simulation master and the
analysis read and write runs through this one type.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fmu_qpid.artifacts.validate import finite_json
from fmu_qpid.params import INPUT_NAMES, STATE_NAMES
from fmu_qpid.protocol import IMPLICIT_INTERNAL_NAMES

__all__ = ["MAX_SAMPLES", "UBAR_NAMES", "ZETA_I_NAMES", "Result", "meta_path", "sample_count"]

#: The signals of the virtual input ubar (Eq. 21), in INPUT_NAMES order.
UBAR_NAMES = tuple(f"ubar_{n}" for n in INPUT_NAMES)
#: The signals of the implicit PID's integral state zeta_I.
ZETA_I_NAMES = IMPLICIT_INTERNAL_NAMES
#: The longest sampled run accepted (samples; every sample is recorded in memory).
MAX_SAMPLES = 50_000_000


def sample_count(t_end: float, dt: float, where: str, t_start: float = 0.0) -> int:
    """The number n of samples (or communication steps) of a run from t_start to t_end
    at the fixed period dt: t_end - t_start = n dt within 1e-9 relative.

    The one rule of every fixed-step simulator (``simulate_sampled``,
    ``simulate_batch``, ``cosimulate``, campaigns): a horizon that is not a whole
    number of periods is refused rather than rounded, so that a run ends where it
    was asked to.

    Parameters
    ----------
    t_end, dt, t_start : float
        Finite times, s, with t_end > t_start and dt > 0 (checked by the caller).
    where : str
        What the message names (the function or the command).

    Returns
    -------
    int
        n >= 1.

    Raises
    ------
    fmu_qpid.artifacts.validate.InputError
        When (t_end - t_start)/dt is not a whole number, or above MAX_SAMPLES.
    """
    from fmu_qpid.artifacts.validate import InputError

    span = t_end - t_start
    what = "t_end" if t_start == 0 else "t_end - t_start"
    if not span / dt <= MAX_SAMPLES:
        ratio = "t_end / dt" if t_start == 0 else "(t_end - t_start) / dt"
        raise InputError(f"{where}: {ratio} = {span / dt:.3g} samples; expected at most "
                         f"{MAX_SAMPLES:.0e} (every sample is recorded)")
    n = int(round(span / dt))
    if n < 1 or abs(n * dt - span) > 1e-9 * max(1.0, abs(t_end)):
        raise InputError(f"{where}: {what} = {span:g} s is not a whole number of samples "
                         f"dt = {dt:g} s (e.g. t_end = {t_start + max(n, 1) * dt:.12g} s)")
    return n


def meta_path(csv_path: str | Path) -> Path:
    """The metadata file beside a result CSV: ``r.csv`` -> ``r.meta.json``."""
    return Path(csv_path).with_suffix(".meta.json")


@dataclass
class Result:
    """Time + named signals; converts to fmpy-style structured arrays and CSV.

    ``signals[name]`` has shape (N,) like ``t``; ``meta`` records how the run
    was made (design, scenario, solver, floors, wall time).
    """

    t: np.ndarray
    signals: dict[str, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        if name == "time":
            return self.t
        try:
            return self.signals[name]
        except KeyError:
            raise KeyError(f"no signal {name!r}; have {sorted(self.signals)}") from None

    @property
    def names(self) -> list[str]:
        """The signal names, in order (``time`` is not among them)."""
        return list(self.signals)

    def states(self) -> np.ndarray:
        """sigma(t), shape (N, 12)."""
        return np.column_stack([self.signals[n] for n in STATE_NAMES])

    def to_structured(self) -> np.ndarray:
        """A structured array with a 'time' field first, as fmpy's simulate_fmu returns."""
        dtype = [("time", float)] + [(n, self.signals[n].dtype) for n in self.signals]
        out = np.empty(len(self.t), dtype=dtype)
        out["time"] = self.t
        for n, v in self.signals.items():
            out[n] = v
        return out

    def to_csv(self, path) -> Path:
        """Write the signals as CSV (a ``time`` column first) and :attr:`meta` beside
        it as ``<stem>.meta.json`` (:func:`meta_path`: how the run was made,
        ``certified`` among it, and ``csv_sha256``, the sha256 of the CSV's bytes).

        Both files are replaced together or not at all (:func:`fmu_qpid.atomic.
        replacing_group`): a failed write (full disk, file size limit) leaves the
        earlier CSV and its metadata as they were and raises
        :class:`fmu_qpid.atomic.WriteError` naming the file.

        Returns the path of the metadata file.
        """
        import hashlib

        from fmu_qpid.atomic import replacing_group

        path = Path(path)
        names = ["time"] + list(self.signals)
        data = np.column_stack([self.t] + [np.asarray(self.signals[n], dtype=float) for n in self.signals])
        meta = meta_path(path)
        with replacing_group([path, meta], ["result CSV", "its metadata"]) as (tmp_csv, tmp_meta):
            np.savetxt(tmp_csv, data, delimiter=",", header=",".join(names), comments="",
                       fmt="%.12g")
            h = hashlib.sha256()
            with open(tmp_csv, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    h.update(block)
            doc = {**self.meta, "csv_sha256": h.hexdigest()}
            with open(tmp_meta, "w") as fh:
                fh.write(finite_json(doc, indent=1, default=str) + "\n")
        return meta

    @classmethod
    def from_csv(cls, path) -> "Result":
        """A Result from a CSV as :meth:`to_csv` writes it (a header of names, ``time``
        first); the ``.meta.json`` beside it is not read, ``meta`` stays empty."""
        with open(path) as fh:
            names = fh.readline().strip().split(",")
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        return cls(data[:, 0], {n: data[:, i] for i, n in enumerate(names) if i > 0})
