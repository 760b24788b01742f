"""The record of a run: :class:`Result` (time and named signals, CSV with its metadata),
the names of its command and integral signals, and the longest run recorded.

Every simulator (continuous, sampled, batched), the co-simulation master and the
analysis read and write runs through this one type.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fmu_qpid.params import INPUT_NAMES, STATE_NAMES
from fmu_qpid.protocol import IMPLICIT_INTERNAL_NAMES

__all__ = ["MAX_SAMPLES", "UBAR_NAMES", "ZETA_I_NAMES", "Result"]

#: The signals of the virtual input ubar (Eq. 21), in INPUT_NAMES order.
UBAR_NAMES = tuple(f"ubar_{n}" for n in INPUT_NAMES)
#: The signals of the implicit PID's integral state zeta_I.
ZETA_I_NAMES = IMPLICIT_INTERNAL_NAMES
#: The longest sampled run accepted (samples; every sample is recorded in memory).
MAX_SAMPLES = 50_000_000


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
        it as ``<stem>.meta.json`` (how the run was made, ``certified`` among it).

        Returns the path of the metadata file.
        """
        path = Path(path)
        names = ["time"] + list(self.signals)
        data = np.column_stack([self.t] + [np.asarray(self.signals[n], dtype=float) for n in self.signals])
        np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.12g")
        meta_path = path.with_suffix(".meta.json")
        meta_path.write_text(json.dumps(self.meta, indent=1, default=str) + "\n")
        return meta_path

    @classmethod
    def from_csv(cls, path) -> "Result":
        with open(path) as fh:
            names = fh.readline().strip().split(",")
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        return cls(data[:, 0], {n: data[:, i] for i, n in enumerate(names) if i > 0})
