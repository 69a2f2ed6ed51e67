"""Assembling the rig's sample batches (rig/samples) into trials in the recording
format's columns. No ROS import: the nodes decode messages with these helpers.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from ..model import Mode

__all__ = ["rows_from_batch", "TrialAssembler", "recording_columns"]


def rows_from_batch(label: str, n_rows: int, n_cols: int, data: Sequence[float]) -> tuple[
        tuple[str, ...], np.ndarray]:
    """Decode one rig/samples message: (column names, float64 array n_rows x n_cols)."""
    names = tuple(label.split(","))
    if len(names) != n_cols:
        raise ValueError(f"batch layout names {len(names)} columns but says {n_cols}")
    a = np.asarray(data, dtype=np.float64)
    if a.size != n_rows * n_cols:
        raise ValueError(f"batch holds {a.size} values, layout says {n_rows} x {n_cols}")
    return names, a.reshape(n_rows, n_cols)


class TrialAssembler:
    """Collects the rows of one trial from rig/samples batches, in k order.

    Rows of other trials are ignored; a repeated k is dropped and counted
    (``duplicates``); ``missing`` lists the k never received. ``complete`` once all
    n_samples rows are in.
    """

    def __init__(self, trial: int, n_samples: int):
        self.trial = int(trial)
        self.n_samples = int(n_samples)
        self.columns: tuple[str, ...] | None = None
        self._rows: np.ndarray | None = None
        self._have = np.zeros(self.n_samples, dtype=bool)
        self.duplicates = 0
        self.foreign = 0

    def add(self, names: tuple[str, ...], rows: np.ndarray) -> int:
        """Add decoded rows; returns how many were new rows of this trial."""
        if self.columns is None:
            self.columns = names
            self._rows = np.full((self.n_samples, len(names)), np.nan)
        elif names != self.columns:
            raise ValueError(f"batch columns changed within trial {self.trial}: "
                             f"{names} != {self.columns}")
        ti, ki = names.index("trial"), names.index("k")
        mine = rows[:, ti] == self.trial
        self.foreign += int((~mine).sum())
        rows = rows[mine]
        k = rows[:, ki].astype(np.int64)
        inside = (k >= 0) & (k < self.n_samples)
        rows, k = rows[inside], k[inside]
        dup = self._have[k]
        self.duplicates += int(dup.sum())
        rows, k = rows[~dup], k[~dup]
        self._rows[k] = rows
        self._have[k] = True
        return int(k.size)

    @property
    def received(self) -> int:
        return int(self._have.sum())

    @property
    def complete(self) -> bool:
        return bool(self._have.all())

    @property
    def missing(self) -> np.ndarray:
        return np.flatnonzero(~self._have)

    def column(self, name: str) -> np.ndarray:
        if self.columns is None:
            raise ValueError(f"trial {self.trial}: no samples received")
        return self._rows[:, self.columns.index(name)]

    def table(self) -> dict[str, np.ndarray]:
        if self.columns is None:
            raise ValueError(f"trial {self.trial}: no samples received")
        return {c: self._rows[:, i].copy() for i, c in enumerate(self.columns)}


_STATE_TO_RECORDING = ("q", "l_ce_m", "l_m_m", "v_m_m_per_s", "f_mtc_N")


def recording_columns(table: Mapping[str, np.ndarray], mode: str, *,
                      states: bool = False) -> dict:
    """Recording-format columns (docs/recording-format.md) from a trial's batch table.

    Integers come back as int64 (exact: they travelled as float64); the transducer
    columns are None where the mode has none in line (isometric only).
    """
    cols: dict[str, Any] = {
        "time_s": np.asarray(table["time_s"], dtype=np.float64),
        "stim": np.asarray(table["stim"], dtype=np.float64),
        "encoder_counts": np.asarray(table["encoder_counts"]).astype(np.int64),
    }
    if Mode(mode) is Mode.ISOMETRIC:
        cols["force_N"] = np.asarray(table["force_N"], dtype=np.float64)
        cols["force_raw"] = np.asarray(table["force_raw"]).astype(np.int64)
    else:
        cols["force_N"] = None
    if states:
        for c in _STATE_TO_RECORDING:
            if c in table:
                cols[c] = np.asarray(table[c], dtype=np.float64)
    return cols
