"""Import measured data into a dataset: the paper's digitized curves, users' recordings.

``import_dataset(sources, out, source_format=...)`` (and ``hill-rig import``) writes one
dataset directory **atomically**: everything goes into a temporary directory next to
``out``, which is renamed onto ``out`` only when every source has been read, checked and
written; on any error nothing is left behind (docs/recording-format.md, part III).

- ``guenther2007-digitized``: the digitized experimental curves of Günther, Schmitt &
  Wank (2007), Figs. 5, 6, 7 (``*.dat`` files of ``31_concentric…``, ``33_isometric…``,
  ``34_quickrelease…``) -> ``hill-rig-curve/1`` curves, with the experimental conditions
  the paper's text gives and every assumption written into the curve's metadata.
- ``rosbag2``: trial bags written by ``hill_rig_ros.io.bag`` (a bag folder or a directory
  of them) -> the same ``hill-rig-trial/1`` pairs they were made from.
- ``columns``: a user's recording, CSV / TSV / semicolon- or space-separated text with
  a header row -> ``hill-rig-trial/1``: a column map (``time``; ``position`` or encoder
  ``counts``; ``force``; ``stim``) with units and scale factors (a negative scale flips a
  sign convention), a sample-rate check and cubic resampling to the rig's 1 kHz with the
  interpolation error it introduces reported, the stimulation from a level channel or a
  TTL pulse train (onset, offset, pulse rate, level), mode and load from the arguments or
  a sidecar file (YAML or JSON).

Every bad input raises ``ImportError_`` (a ValueError) naming the file, and where it
applies the line, row and column. Pure Python/numpy/scipy; no ROS import.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import re
import secrets
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from .curve import CURVE_FORMAT, write_curve
from .recording import FORMAT as TRIAL_FORMAT, write_trial

__all__ = ["SOURCE_FORMATS", "MAP_NAMES", "UNITS", "RATE_HZ", "ImportFailure", "ColumnMap",
           "parse_map", "import_dataset", "read_sidecar", "recording_to_trial",
           "digitized_to_curves", "L_M0_M"]

SOURCE_FORMATS = ("guenther2007-digitized", "columns", "rosbag2")
#: The rig's sample rate: imported recordings are resampled to it.
RATE_HZ = 1000.0
#: l_m,0 of the paper (Sect. 3.1: "we finally used l_m,0 = 0.0615 m ~ l_0").
L_M0_M = 0.0615

#: Signal names of a column map, and what each needs.
MAP_NAMES = ("time", "position", "counts", "force", "stim")
#: Known units per signal name: unit -> factor to SI ("count" and the stimulation units
#: are handled apart).
UNITS: dict[str, dict[str, float]] = {
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "min": 60.0},
    "position": {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6},
    "counts": {"count": 1.0},
    "force": {"N": 1.0, "mN": 1e-3, "kN": 1e3, "cN": 1e-2},
    "stim": {"1": 1.0, "ttl": 1.0},
}
_DEFAULT_UNITS = {"time": "s", "position": "m", "counts": "count", "force": "N", "stim": "1"}


class ImportFailure(ValueError):
    """A bad input of ``hill-rig import`` (the message names file, row and column)."""


# ---------------------------------------------------------------------------------
# column maps and sidecars

@dataclass(frozen=True)
class ColumnMap:
    """One ``NAME=COLUMN[:UNIT[:SCALE]]``: SI value = raw * SCALE * unit factor."""
    name: str
    column: str
    unit: str
    scale: float = 1.0

    @property
    def factor(self) -> float:
        return self.scale * UNITS[self.name][self.unit]


def parse_map(text: str, where: str = "--map") -> ColumnMap:
    """Parse ``NAME=COLUMN[:UNIT[:SCALE]]`` (e.g. ``position=pos_mm:mm:-1``)."""
    if "=" not in text:
        raise ImportFailure(f"{where} {text!r}: expected NAME=COLUMN[:UNIT[:SCALE]]")
    name, rest = text.split("=", 1)
    name = name.strip()
    if name not in MAP_NAMES:
        raise ImportFailure(f"{where} {text!r}: unknown name {name!r} (allowed: {', '.join(MAP_NAMES)})")
    parts = rest.split(":")
    if len(parts) > 3 or not parts[0].strip():
        raise ImportFailure(f"{where} {text!r}: expected NAME=COLUMN[:UNIT[:SCALE]]")
    col = parts[0].strip()
    unit = parts[1].strip() if len(parts) > 1 and parts[1].strip() else _DEFAULT_UNITS[name]
    if unit not in UNITS[name]:
        raise ImportFailure(f"{where} {text!r}: unknown unit {unit!r} for {name} "
                            f"(allowed: {', '.join(UNITS[name])})")
    scale = 1.0
    if len(parts) > 2:
        try:
            scale = float(parts[2])
        except ValueError:
            raise ImportFailure(f"{where} {text!r}: SCALE {parts[2]!r} is not a number") from None
        if not math.isfinite(scale) or scale == 0.0:
            raise ImportFailure(f"{where} {text!r}: SCALE must be finite and non-zero, got {parts[2]!r}")
    return ColumnMap(name, col, unit, scale)


#: Keys a sidecar file may hold (all optional; the command line overrides them).
SIDECAR_KEYS = {
    "mode": "isometric | concentric | quick_release",
    "load_kg": "load mass, kg (concentric, quick release)",
    "mtc_length_m": "MTC length set on the rig, m (fixed or start length)",
    "release_s": "release instant on the file's time axis, s (quick release)",
    "map": "column map: object NAME -> 'COLUMN[:UNIT[:SCALE]]'",
    "stim_level": "STIM while the stimulation is on, 0..1 (default 1: supramaximal)",
    "stim_threshold": "threshold of a TTL channel in its own units (default: half-way between its extremes)",
    "counts_per_m": "encoder counts per metre (required with a 'counts' column)",
    "position_resolution_m": "resolution of the position column, m (default: detected, else 1e-6)",
    "force_noise_sd_N": "SD of the force noise, N (default: estimated from the data)",
    "force_resolution_N": "force resolution, N (default: detected, else 1e-6)",
    "force_range_N": "force transducer range, N (default: 100, or twice the largest reading)",
    "transducer_compliance_m_per_N": "compliance of the force transducer, m/N (default 0)",
    "name": "trial name (default: the file's stem)",
    "condition": "free label, e.g. concentric_100g",
}


def read_sidecar(path: str | os.PathLike) -> dict:
    """A sidecar file (YAML ``.yaml``/``.yml`` or JSON ``.json``): one object with the
    keys of ``SIDECAR_KEYS``; unknown keys are an error (a typo would go unnoticed)."""
    p = Path(path)
    if not p.is_file():
        raise ImportFailure(f"{p}: sidecar file not found")
    text = p.read_text(encoding="utf-8")
    try:
        if p.suffix.lower() == ".json":
            doc = json.loads(text)
        else:
            import yaml
            doc = yaml.safe_load(text)
    except Exception as exc:  # noqa: BLE001 - any parse error of the user's file
        raise ImportFailure(f"{p}: not a valid {'JSON' if p.suffix.lower() == '.json' else 'YAML'} "
                            f"file: {exc}") from None
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise ImportFailure(f"{p}: a sidecar must be one object (key: value), got {type(doc).__name__}")
    for k in doc:
        if k not in SIDECAR_KEYS:
            raise ImportFailure(f"{p}: unknown key {k!r} (allowed: {', '.join(SIDECAR_KEYS)})")
    if "map" in doc and not isinstance(doc["map"], dict):
        raise ImportFailure(f"{p}: key 'map' must be an object NAME -> 'COLUMN[:UNIT[:SCALE]]'")
    for k in ("load_kg", "mtc_length_m", "release_s", "stim_level", "stim_threshold", "counts_per_m",
              "position_resolution_m", "force_noise_sd_N", "force_resolution_N", "force_range_N",
              "transducer_compliance_m_per_N"):
        if k in doc and doc[k] is not None:
            v = doc[k]
            if isinstance(v, str):  # YAML 1.1 reads 5e-07 (no dot) as a string
                try:
                    v = doc[k] = float(v)
                except ValueError:
                    pass
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ImportFailure(f"{p}: key {k!r} must be a number, got {v!r}")
    return doc


# ---------------------------------------------------------------------------------
# reading a user's text file

@dataclass
class Table:
    path: Path
    header: list[str]
    data: np.ndarray            # rows x columns, NaN for empty / nan cells
    first_line: int             # file line number of data row 0 (1-based)

    def column(self, name: str, where: str) -> np.ndarray:
        if name not in self.header:
            raise ImportFailure(f"{self.path}: {where}: column {name!r} not found "
                                f"(the header has: {', '.join(self.header)})")
        return self.data[:, self.header.index(name)]

    def line(self, row: int) -> int:
        return self.first_line + row


def _split(line: str, sep: str | None) -> list[str]:
    return [c.strip() for c in (line.split(sep) if sep else line.split())]


def read_table(path: str | os.PathLike) -> Table:
    """Read a delimited text file with one header row (comment lines '#' skipped).
    The separator is tab, ';' or ',' when the header contains it, else white space."""
    p = Path(path)
    if not p.is_file():
        raise ImportFailure(f"{p}: file not found")
    try:
        text = p.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ImportFailure(f"{p}: not UTF-8 text: {exc}") from None
    lines = text.splitlines()
    rows = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")]
    if not rows:
        raise ImportFailure(f"{p}: empty file (no header row)")
    hline, head = rows[0]
    sep = "\t" if "\t" in head else ";" if ";" in head else "," if "," in head else None
    header = _split(head, sep)
    if len(set(header)) != len(header):
        dup = next(h for h in header if header.count(h) > 1)
        raise ImportFailure(f"{p}: line {hline}: column {dup!r} appears twice in the header")
    body = rows[1:]
    if not body:
        raise ImportFailure(f"{p}: no data rows after the header (line {hline})")
    data = np.empty((len(body), len(header)))
    for r, (ln_no, ln) in enumerate(body):
        cells = _split(ln, sep)
        if len(cells) != len(header):
            raise ImportFailure(f"{p}: line {ln_no} (row {r}) has {len(cells)} fields, expected {len(header)}")
        for j, c in enumerate(cells):
            if c == "" or c.lower() in ("nan", "na", "null"):
                data[r, j] = np.nan
                continue
            try:
                v = float(c)
            except ValueError:
                raise ImportFailure(f"{p}: line {ln_no} (row {r}), column {header[j]!r}: not a number: "
                                    f"{c!r}") from None
            if not math.isfinite(v):
                raise ImportFailure(f"{p}: line {ln_no} (row {r}), column {header[j]!r}: not finite: {c!r}")
            data[r, j] = v
    # rows are consecutive non-comment lines; keep the true line numbers for messages
    first = body[0][0]
    tab = Table(p, header, data, first)
    tab._lines = [b[0] for b in body]  # type: ignore[attr-defined]
    return tab


def _line(tab: Table, row: int) -> int:
    return tab._lines[row]  # type: ignore[attr-defined]


def _nan_runs(a: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of every run of NaN."""
    bad = np.isnan(a)
    if not bad.any():
        return []
    d = np.diff(np.concatenate([[0], bad.astype(int), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [(int(s), int(e - s)) for s, e in zip(starts, ends)]


def _no_nan(tab: Table, a: np.ndarray, col: str, *, allow_single: bool = False) -> None:
    for s, n in _nan_runs(a):
        if allow_single and n == 1:
            continue
        what = f"a run of {n} missing values" if n > 1 else "a missing value"
        raise ImportFailure(f"{tab.path}: line {_line(tab, s)} (row {s}), column {col!r}: {what} (NaN or "
                            f"empty{'; only isolated single gaps are allowed in force' if allow_single else ''})")


# ---------------------------------------------------------------------------------
# stimulation

def _edges(x: np.ndarray, t: np.ndarray, thr: float) -> tuple[np.ndarray, np.ndarray]:
    """Rising and falling edges: the time of the first sample past the threshold (a DAQ
    that reads the level at t_k saw the edge in (t_k-1, t_k]; the uncertainty, one
    source period, is reported)."""
    hi = x >= thr
    k_up = np.flatnonzero(~hi[:-1] & hi[1:]) + 1
    k_dn = np.flatnonzero(hi[:-1] & ~hi[1:]) + 1
    return t[k_up], t[k_dn]


def stimulation_from_ttl(tab: Table, x: np.ndarray, t: np.ndarray, col: str,
                         threshold: float | None = None) -> dict:
    """Onset, offset, pulse rate and width of a TTL channel (a gate or a pulse train).

    Threshold half-way between the channel's extremes unless given. A single high
    period is a gate (offset = its falling edge); several pulses are a train (rate =
    1 / median interval of the rising edges), which stimulates from its first rising edge
    until one period after its last (the next pulse that did not come). One train per
    record; a gap longer than 1.5 periods is an error naming the row."""
    lo, hi = float(np.min(x)), float(np.max(x))
    if not hi > lo:
        raise ImportFailure(f"{tab.path}: column {col!r}: the TTL channel is constant ({lo!r}): no stimulation")
    thr = 0.5 * (lo + hi) if threshold is None else float(threshold)
    if not lo < thr < hi:
        raise ImportFailure(f"{tab.path}: column {col!r}: threshold {thr!r} outside the channel's range "
                            f"[{lo!r}, {hi!r}]")
    up, dn = _edges(x, t, thr)
    starts_high = bool(x[0] >= thr)
    if starts_high:  # the record starts with the stimulation (the rig's concentric and quick-release trials)
        up = np.concatenate([[t[0]], up])
    if up.size == 0:
        raise ImportFailure(f"{tab.path}: column {col!r}: no rising edge above {thr:g}")
    if up.size == 1:
        off = float(dn[0]) if dn.size else float(t[-1])
        return {"source": "ttl_gate", "on_s": float(up[0]), "off_s": off, "pulse_rate_hz": None,
                "starts_high": starts_high,
                "n_pulses": 1, "threshold": thr, "edge_uncertainty_s": float(np.max(np.diff(t)))}
    iv = np.diff(up)
    period = float(np.median(iv))
    if starts_high and up.size > 2:  # the first pulse may have begun before the record
        up[0] = max(float(t[0]), float(up[1]) - period)
    gap = np.flatnonzero(iv > 1.5 * period)
    if gap.size:
        k = int(np.searchsorted(t, up[gap[0] + 1]))
        raise ImportFailure(f"{tab.path}: line {_line(tab, k)} (row {k}), column {col!r}: the pulse train "
                            f"pauses for {iv[gap[0]]:.4g} s (period {period:.4g} s); one train per record")
    widths = [float(d - u) for u in up for d in dn[dn > u][:1]]
    return {"source": "ttl_pulse_train", "on_s": float(up[0]), "off_s": float(up[-1] + period),
            "pulse_rate_hz": 1.0 / period, "pulse_period_jitter_s": float(np.max(np.abs(iv - period))),
            "pulse_width_s": float(np.median(widths)) if widths else None, "n_pulses": int(up.size),
            "threshold": thr, "edge_uncertainty_s": float(np.max(np.diff(t))), "starts_high": starts_high}


def stimulation_from_level(tab: Table, x: np.ndarray, t: np.ndarray, col: str) -> dict:
    """Onset, offset and level of a level channel (STIM in [0, 1] after scaling)."""
    bad = (x < 0) | (x > 1)
    if bad.any():
        k = int(np.argmax(bad))
        raise ImportFailure(f"{tab.path}: line {_line(tab, k)} (row {k}), column {col!r}: stimulation level "
                            f"{x[k]!r} outside [0, 1] after scaling (map it with a SCALE, or as :ttl)")
    on = np.flatnonzero(x > 0)
    if on.size == 0:
        raise ImportFailure(f"{tab.path}: column {col!r}: the stimulation is zero throughout")
    return {"source": "level", "on_s": float(t[on[0]]),
            "off_s": float(t[on[-1] + 1]) if on[-1] + 1 < t.size else float(t[-1]),
            "pulse_rate_hz": None, "level_max": float(x.max())}


# ---------------------------------------------------------------------------------
# resampling

def _quantum(v: np.ndarray) -> float | None:
    """The step of a quantised signal (all values integer multiples of it), else None."""
    d = np.abs(np.diff(v))
    d = d[d > 0]
    if d.size < 3:
        return None
    q = float(np.min(d))
    ratio = v / q
    if np.max(np.abs(ratio - np.round(ratio))) < 0.01:
        return q
    return None


def _interp_error(t: np.ndarray, y: np.ndarray) -> dict:
    """Interpolation error of cubic resampling, estimated by the half-rate test: a
    spline through the even samples evaluated at the odd ones. Cubic interpolation error
    falls at least as h^2 (h^4 where the signal is smooth), so the error at spacing h is
    at most the half-rate error / 4: a conservative bound (it includes the data's own
    noise)."""
    from scipy.interpolate import CubicSpline
    if t.size < 8:
        return {"rms": float("nan"), "max": float("nan")}
    cs = CubicSpline(t[0::2], y[0::2])
    e = cs(t[1::2]) - y[1::2]
    inner = e[1:-1] if e.size > 4 else e   # the ends extrapolate
    return {"rms": float(np.sqrt(np.mean(inner ** 2)) / 4.0), "max": float(np.max(np.abs(inner)) / 4.0)}


def _on_grid(t: np.ndarray) -> bool:
    k = np.round(t * RATE_HZ)
    return bool(np.max(np.abs(t * RATE_HZ - k)) < 1e-3 and np.all(np.diff(k) == 1))


def _resample(t: np.ndarray, y: np.ndarray, grid: np.ndarray) -> np.ndarray:
    from scipy.interpolate import CubicSpline
    ok = ~np.isnan(y)
    out = CubicSpline(t[ok], y[ok])(grid)
    if not ok.all():
        # output samples within one source interval of a lost sample stay empty
        for k in np.flatnonzero(~ok):
            lo = t[k - 1] if k > 0 else t[k]
            hi = t[k + 1] if k + 1 < t.size else t[k]
            out[(grid > lo) & (grid < hi)] = np.nan
    return out


# ---------------------------------------------------------------------------------
# one recording -> one trial

@dataclass
class TrialImport:
    name: str
    columns: dict
    meta: dict
    report: dict = field(default_factory=dict)


def _setting(key: str, cli: Mapping, side: Mapping, default=None):
    v = cli.get(key)
    if v is not None:
        return v
    v = side.get(key)
    return default if v is None else v


def recording_to_trial(path: str | os.PathLike, maps: Sequence[ColumnMap] = (), *, mode: str | None = None,
                       load_kg: float | None = None, length_m: float | None = None,
                       release_s: float | None = None, stim_level: float | None = None,
                       sidecar: Mapping | None = None, sidecar_path: str | None = None) -> TrialImport:
    """Read one recording into ``hill-rig-trial/1`` columns and metadata (not written).

    Settings come from the arguments, else the sidecar; the column map from ``maps``
    (``--map``) overriding the sidecar's ``map`` entry by name."""
    side = dict(sidecar or {})
    p = Path(path)
    tab = read_table(p)
    where_side = f"sidecar {sidecar_path}" if sidecar_path else "sidecar"
    cmap: dict[str, ColumnMap] = {}
    for name, txt in (side.get("map") or {}).items():
        cmap[name] = parse_map(f"{name}={txt}", where=f"{where_side}: map")
    for m in maps:
        cmap[m.name] = m
    cli = {"mode": mode, "load_kg": load_kg, "mtc_length_m": length_m, "release_s": release_s,
           "stim_level": stim_level}
    mode = _setting("mode", cli, side)
    modes = ("isometric", "concentric", "quick_release")
    if mode is None:
        raise ImportFailure(f"{p}: trial mode unknown: give --mode or 'mode' in a sidecar ({', '.join(modes)})")
    if mode not in modes:
        raise ImportFailure(f"{p}: unknown mode {mode!r} (allowed: {', '.join(modes)})")
    for need in ("time", "stim"):
        if need not in cmap:
            raise ImportFailure(f"{p}: the column map has no {need!r} (give --map {need}=COLUMN[:UNIT[:SCALE]])")
    if mode != "isometric" and "position" not in cmap and "counts" not in cmap:
        raise ImportFailure(f"{p}: {mode} needs a 'position' or 'counts' column in the map")
    if "position" in cmap and "counts" in cmap:
        raise ImportFailure(f"{p}: map either 'position' or 'counts', not both")
    if mode == "isometric" and "force" not in cmap:
        raise ImportFailure(f"{p}: isometric needs a 'force' column in the map")
    load = _setting("load_kg", cli, side)
    if mode == "isometric":
        load = None
    elif load is None or not load > 0:
        raise ImportFailure(f"{p}: load unknown or not > 0 ({load!r}): give --load-kg or 'load_kg' in a sidecar")
    length = _setting("mtc_length_m", cli, side)
    if length is None or not length > 0:
        raise ImportFailure(f"{p}: MTC length unknown or not > 0 ({length!r}): give --length-m or "
                            f"'mtc_length_m' in a sidecar")
    rel = _setting("release_s", cli, side)
    if mode == "quick_release" and rel is None:
        raise ImportFailure(f"{p}: quick_release needs the release instant: give --release-s or 'release_s'")
    assumptions: list[str] = []

    # time
    tm = cmap["time"]
    t_raw = tab.column(tm.column, "time")
    _no_nan(tab, t_raw, tm.column)
    t = t_raw * tm.factor
    d = np.diff(t)
    if (d <= 0).any():
        k = int(np.argmax(d <= 0)) + 1
        what = "duplicated time (equal to the previous row)" if d[k - 1] == 0 else "time goes backwards"
        raise ImportFailure(f"{p}: line {_line(tab, k)} (row {k}), column {tm.column!r}: {what}: "
                            f"{t_raw[k]!r} after {t_raw[k - 1]!r}")
    if t.size < 8:
        raise ImportFailure(f"{p}: only {t.size} rows; a recording needs >= 8 samples")
    dt_med = float(np.median(d))
    gaps = np.flatnonzero(d > 10 * dt_med)
    if gaps.size:
        k = int(gaps[0]) + 1
        raise ImportFailure(f"{p}: line {_line(tab, k)} (row {k}), column {tm.column!r}: a gap of {d[k - 1]:.4g} s "
                            f"in a record sampled every {dt_med:.4g} s (missing rows)")
    t0 = float(t[0])
    t = t - t0
    rate = 1.0 / dt_med
    jitter = float(np.max(np.abs(d - dt_med)) / dt_med)
    on_grid = _on_grid(t)
    n_out = int(math.floor(t[-1] * RATE_HZ + 1e-6)) + 1
    grid = np.arange(n_out) / RATE_HZ
    report: dict[str, Any] = {"source_rate_hz": rate, "source_rate_jitter": jitter,
                              "source_rows": int(t.size), "time_offset_s": t0,
                              "resampled": not on_grid, "interpolation": None if on_grid else "cubic spline (not-a-knot)",
                              "interpolation_error": {}}
    if on_grid:
        grid = np.round(t * RATE_HZ) / RATE_HZ
        n_out = grid.size

    def to_grid(y: np.ndarray, label: str) -> np.ndarray:
        if on_grid:
            return y.copy()
        err = _interp_error(t[~np.isnan(y)], y[~np.isnan(y)])
        report["interpolation_error"][label] = err
        return _resample(t, y, grid)

    # stimulation
    sm = cmap["stim"]
    s_raw = tab.column(sm.column, "stim")
    _no_nan(tab, s_raw, sm.column)
    if sm.unit == "ttl":
        st = stimulation_from_ttl(tab, s_raw * sm.scale, t, sm.column, side.get("stim_threshold"))
        level = _setting("stim_level", cli, side, 1.0)
        if st["starts_high"]:
            assumptions.append("the TTL channel is high at the first sample: the stimulation began at or "
                               "before the record start, whose first row is taken as its onset")
        if _setting("stim_level", cli, side) is None:
            assumptions.append("stimulation level STIM = 1 while the TTL channel stimulates (supramaximal, as "
                               "in the paper); give stim_level to change it")
    else:
        st = stimulation_from_level(tab, s_raw * sm.factor, t, sm.column)
        level = st["level_max"] if _setting("stim_level", cli, side) is None else _setting("stim_level", cli, side)
    if not 0 < level <= 1:
        raise ImportFailure(f"{p}: stimulation level {level!r} must lie in (0, 1]")
    k_on = int(round(st["on_s"] * RATE_HZ))
    k_off = min(int(round(st["off_s"] * RATE_HZ)), n_out)
    stim = np.zeros(n_out)
    if sm.unit == "ttl":
        stim[k_on:k_off] = level
    else:  # a level channel is applied as recorded (zero-order hold onto the grid)
        idx = np.clip(np.searchsorted(t, grid + 1e-9, side="right") - 1, 0, t.size - 1)
        stim = np.clip(s_raw[idx] * sm.factor, 0.0, 1.0)
    report["stimulation"] = st

    # position / counts
    cpr, circ = 20000, None
    counts = np.zeros(n_out, dtype=np.int64)
    if "position" in cmap or "counts" in cmap:
        pm = cmap.get("position") or cmap["counts"]
        x_raw = tab.column(pm.column, pm.name)
        _no_nan(tab, x_raw, pm.column)
        if pm.name == "counts":
            cpm = side.get("counts_per_m")
            if cpm is None or not cpm > 0:
                raise ImportFailure(f"{p}: column {pm.column!r} holds encoder counts: give 'counts_per_m' in a sidecar")
            c = x_raw * pm.scale
            frac = np.abs(c - np.round(c))
            if frac.max() > 1e-6:
                k = int(np.argmax(frac > 1e-6))
                raise ImportFailure(f"{p}: line {_line(tab, k)} (row {k}), column {pm.column!r}: encoder counts must "
                                    f"be integers, got {x_raw[k]!r}")
            res = 1.0 / float(cpm)
            x = c * res
        else:
            x = x_raw * pm.factor
            res = side.get("position_resolution_m")
            if res is None:
                res = _quantum(x - x[0])
                if res is None:
                    res = 1e-6
                    assumptions.append("position column not quantised: encoder resolution set to 1 µm "
                                       "(rounding SD 0.29 µm); give position_resolution_m to change it")
                else:
                    assumptions.append(f"encoder resolution {res:.6g} m detected as the position column's step")
        x = x - x[0]
        xg = to_grid(x, "position_m")
        counts = np.round(xg / res).astype(np.int64)
        counts -= counts[0]
        circ = res * cpr
        report["position_resolution_m"] = res
    # force
    force = None
    ft = {"range_N": 100.0, "resolution_N": 1e-6, "noise_sd_N": 0.0,
          "compliance_m_per_N": float(side.get("transducer_compliance_m_per_N") or 0.0)}
    if "force" in cmap:
        fm = cmap["force"]
        f_raw = tab.column(fm.column, "force")
        if np.isnan(f_raw).all() and mode != "isometric":
            f_raw = None   # an empty column: no transducer in line (as on the paper's rig)
            assumptions.append(f"force column {fm.column!r} is empty throughout: no force readings")
    if "force" in cmap and f_raw is not None:
        _no_nan(tab, f_raw, fm.column, allow_single=True)
        f = f_raw * fm.factor
        force = to_grid(f, "force_N")
        fq = side.get("force_resolution_N") or _quantum(f[~np.isnan(f)])
        if fq is not None:
            ft["resolution_N"] = float(fq)
        noise = side.get("force_noise_sd_N")
        if noise is None:
            d2 = np.diff(f[~np.isnan(f)], 2)
            noise = float(np.median(np.abs(d2 - np.median(d2))) / 0.6745 / math.sqrt(6.0))
            assumptions.append(f"force noise SD {noise:.4g} N estimated from the second differences of the "
                               f"force column (robust MAD); give force_noise_sd_N to change it")
        ft["noise_sd_N"] = float(noise)
        rng_ = side.get("force_range_N")
        big = float(np.nanmax(np.abs(f)))
        ft["range_N"] = float(rng_) if rng_ is not None else max(100.0, 2.0 * big)
        if "transducer_compliance_m_per_N" not in side:
            assumptions.append("force transducer compliance unknown: 0 m/N (give transducer_compliance_m_per_N)")
    if circ is None:
        res = float(side.get("position_resolution_m") or 5e-6)
        circ = res * cpr
    release = None
    if mode == "quick_release":
        release = round((float(rel) - t0) * RATE_HZ) / RATE_HZ
        if not 0 <= release < grid[-1]:
            raise ImportFailure(f"{p}: release {rel!r} s lies outside the record "
                                f"[{t0!r}, {t0 + grid[-1]!r}] s on the file's time axis")
    name = side.get("name") or re.sub(r"[^A-Za-z0-9._-]", "_", p.stem).lstrip("._-") or "trial"
    meta = {
        "format": TRIAL_FORMAT, "mode": mode, "load_kg": None if load is None else float(load),
        "mtc_length_m": float(length), "release_time_s": release, "sample_rate_hz": RATE_HZ,
        "duration_s": n_out / RATE_HZ,
        "stim_on_s": k_on / RATE_HZ, "stim_duration_s": max(k_off - k_on, 0) / RATE_HZ,
        "stim_level": float(level),
        "encoder": {"counts_per_rev": cpr, "reel_circumference_m": float(circ)},
        "force_transducer": ft,
        "import": {"source": str(p), "source_sha256": hashlib.sha256(p.read_bytes()).hexdigest(),
                   "sidecar": sidecar_path,
                   "map": {k: f"{v.column}:{v.unit}:{v.scale:g}" for k, v in cmap.items()},
                   **report, "assumptions": assumptions},
    }
    if side.get("condition"):
        meta["condition"] = str(side["condition"])
    cols = {"time_s": np.arange(n_out) / RATE_HZ, "stim": stim, "encoder_counts": counts, "force_N": force}
    return TrialImport(name, cols, meta, report)


# ---------------------------------------------------------------------------------
# the digitized set of Günther et al. (2007)

_DIG_RE = re.compile(r"^(31_concentric|33_isometric|34_quickrelease)_piglet_guenther(\d+)\.dat$")
_PROVENANCE = {
    "source": "Günther, Schmitt & Wank (2007) Biol Cybern 97:63-79: measured curves of the piglet "
              "m. gastrocnemius + plantaris MTC, digitized from the published figures",
    "repository": "mjhmilla/SingleMuscleSimulationsLSDYNA (branch journal2024, commit 977ff2a), "
                  "folder ReferenceExperiments/",
    "digitized_by": "the repository's author",
    "licence": "MIT (see LICENSE next to the source files)",
}


def _dat(path: Path) -> tuple[list[str], np.ndarray]:
    text = path.read_text(encoding="utf-8").splitlines()
    rows = [ln for ln in text if ln.strip()]
    if not rows:
        raise ImportFailure(f"{path}: empty file (no header row)")
    header = rows[0].split()
    if len(rows) < 4:
        raise ImportFailure(f"{path}: {len(rows) - 1} data rows; a curve needs >= 3")
    data = np.empty((len(rows) - 1, len(header)))
    for r, ln in enumerate(rows[1:]):
        cells = ln.split()
        if len(cells) != len(header):
            raise ImportFailure(f"{path}: line {r + 2} (row {r}) has {len(cells)} fields, expected {len(header)}")
        for j, c in enumerate(cells):
            try:
                data[r, j] = float(c)
            except ValueError:
                raise ImportFailure(f"{path}: line {r + 2} (row {r}), column {header[j]!r}: not a number: {c!r}") from None
            if not math.isfinite(data[r, j]):
                raise ImportFailure(f"{path}: line {r + 2} (row {r}), column {header[j]!r}: not finite: {c!r}")
    return header, data


def _backward(t: np.ndarray) -> tuple[int, float]:
    d = np.diff(t)
    back = d[d <= 0]
    return int(back.size), float(-back.min()) if back.size else 0.0


def digitized_to_curves(path: str | os.PathLike) -> tuple[str, dict, dict]:
    """One digitized file -> (curve name, columns, metadata) of ``hill-rig-curve/1``."""
    p = Path(path)
    m = _DIG_RE.match(p.name)
    if not m:
        raise ImportFailure(f"{p}: not a file of the digitized set (expected 31_concentric_piglet_guenther<g>.dat, "
                            f"33_isometric_piglet_guenther<NNN>.dat or 34_quickrelease_piglet_guenther<g>.dat)")
    kind, num = m.group(1), m.group(2)
    header, data = _dat(p)
    expect = {"31_concentric": ["time", "vel"], "33_isometric": ["time", "force"],
              "34_quickrelease": ["vel", "force"]}[kind]
    if header != expect:
        raise ImportFailure(f"{p}: line 1: header {' '.join(header)!r}, expected {' '.join(expect)!r}")
    prov = dict(_PROVENANCE, file=f"ReferenceExperiments/{p.name}",
                file_sha256=hashlib.sha256(p.read_bytes()).hexdigest())
    common = ["digitized from the published figure: irregular points along the curve, digitizing error "
              "unknown (error_model 'estimate': estimate it from the curve itself)",
              "l_m,0 = 0.0615 m, the paper's typical MTC length (Sect. 3.1: l_m,0 ~ l_0)"]
    if kind == "31_concentric":
        load = int(num) / 1000.0
        n_back, back = _backward(data[:, 0])
        meta = {
            "observable": "velocity_time", "mode": "concentric", "load_kg": load,
            "mtc_length_m": 0.97 * L_M0_M, "mtc_length_rel": 0.97, "time_alignment": "lift_off",
            "stimulation": {"on_s": 0.0, "duration_s": 1.0, "level": 1.0, "pulse_rate_hz": None},
            "condition": f"concentric_{num}g", "provenance": dict(prov, figure="Fig. 6"),
            "assumptions": common + [
                "start at l_m = 0.97 l_m,0 = 0.0597 m on the support (Sect. 3.1.2: initial length fixed with the "
                "clamp at the resting length under 100 g)",
                "full stimulation (STIM = 1) from the trial start for 1 s (Sect. 2.1.2); its timing relative to "
                "lift-off is not known: the curve's t = 0 is the instant the load leaves its support (Fig. 6 "
                "caption), and a model is aligned at its own lift-off",
                "velocity is the MTC shortening velocity (positive while shortening), only the first 160 ms "
                "after lift-off were plotted"]}
        if n_back:
            meta["max_backward_step_s"] = back
            meta["assumptions"].append(f"{n_back} point(s) step back in time by up to {back * 1e3:.3g} ms on "
                                       f"steep segments (digitizer jitter); kept in the digitizer's order")
        cols = {"time_s": data[:, 0], "shortening_velocity_m_per_s": data[:, 1]}
        return f"c{int(num):04d}g_concentric", cols, meta
    if kind == "33_isometric":
        rel = int(num) / 100.0
        n_back, back = _backward(data[:, 0])
        meta = {
            "observable": "force_time", "mode": "isometric", "load_kg": None,
            "mtc_length_m": rel * L_M0_M, "mtc_length_rel": rel, "time_alignment": "trial_start",
            "stimulation": {"on_s": 0.1, "duration_s": 1.0, "level": 1.0, "pulse_rate_hz": None},
            "condition": f"isometric_{num}", "provenance": dict(prov, figure="Fig. 7"),
            "assumptions": common + [
                f"fixed MTC length l_m = {rel:.2f} l_m,0 (Fig. 7: l_m / l_0 = l_m / l_m,0)",
                "full stimulation (STIM = 1) from 0.1 s to about 1.1 s (Fig. 7 caption: 'it ends at about 1.1 s'); "
                "the end is uncertain by a few tens of ms",
                "time from the start of the plotted record; force is the MTC force (tension positive)"]}
        if n_back:
            meta["max_backward_step_s"] = back
            meta["assumptions"].append(f"{n_back} point(s) step back in time by up to {back * 1e3:.3g} ms on "
                                       f"steep segments (digitizer jitter); kept in the digitizer's order")
        return f"i{int(num):03d}_isometric", {"time_s": data[:, 0], "force_N": data[:, 1]}, meta
    load = int(num) / 1000.0
    meta = {
        "observable": "force_velocity", "mode": "quick_release", "load_kg": load,
        "mtc_length_m": L_M0_M, "mtc_length_rel": 1.0, "time_alignment": None,
        "stimulation": {"on_s": 0.0, "duration_s": 1.5, "level": 1.0, "pulse_rate_hz": None},
        "release_time_s": 1.0,
        "condition": f"quick_release_{num}g", "provenance": dict(prov, figure="Fig. 5"),
        "assumptions": common + [
            "release at l_m = l_m,0 of the fully activated, isometrically held MTC (Sect. 3.1.1, Fig. 5)",
            "full stimulation (STIM = 1) for 1.5 s, release 1.0 s after its onset (Sect. 2.1.1/2.1.2)",
            "rows follow the path from the release; the times since release that Fig. 5 marks at some points "
            "are not in the file: no time axis",
            "the path is plotted a little beyond the velocity maximum (Sect. 3.1.1)"]}
    return (f"q{int(num):04d}g_quick_release",
            {"shortening_velocity_m_per_s": data[:, 0], "force_N": data[:, 1]}, meta)


def _digitized_files(sources: Iterable[str | os.PathLike]) -> list[Path]:
    files = []
    for s in sources:
        p = Path(s)
        if p.is_dir():
            found = sorted(f for f in p.rglob("*.dat") if _DIG_RE.match(f.name))
            if not found:
                raise ImportFailure(f"{p}: no files of the digitized set (31_/33_/34_…_piglet_guenther*.dat) found")
            files.extend(found)
        elif p.is_file():
            files.append(p)
        else:
            raise ImportFailure(f"{p}: not found")
    return files


# ---------------------------------------------------------------------------------
# the dataset, atomically

@dataclass
class ImportReport:
    out: Path
    items: list[dict]

    def summary(self) -> str:
        lines = [f"wrote {len(self.items)} item(s) to {self.out}"]
        for it in self.items:
            extra = ""
            ie = it.get("interpolation_error") or {}
            if ie:
                extra = "; resampled " + ", ".join(f"{k} error <= {v['max']:.3g} (rms {v['rms']:.3g})"
                                                   for k, v in ie.items())
            lines.append(f"  {it['name']}: {it['format']} {it.get('what', '')}{extra}")
        return "\n".join(lines)


def import_dataset(sources: Sequence[str | os.PathLike], out: str | os.PathLike, *,
                   source_format: str, maps: Sequence[ColumnMap | str] = (), mode: str | None = None,
                   load_kg: float | None = None, length_m: float | None = None,
                   release_s: float | None = None, stim_level: float | None = None,
                   sidecar: str | os.PathLike | None = None, overwrite: bool = False) -> ImportReport:
    """Import ``sources`` into the dataset directory ``out`` (written atomically).

    ``source_format`` is ``"guenther2007-digitized"`` (files or directories of the
    digitized set) or ``"columns"`` (one trial per recording file). For ``columns``, each
    recording's settings come from the arguments, else its own sidecar
    ``STEM.sidecar.yaml|.yml|.json`` next to it, else the ``sidecar`` file given here.
    ``out`` must not exist (or be empty) unless ``overwrite``; ImportFailure (a
    ValueError) for any bad input, with nothing written."""
    if source_format not in SOURCE_FORMATS:
        raise ImportFailure(f"--from {source_format!r}: unknown source format (allowed: {', '.join(SOURCE_FORMATS)})")
    if not sources:
        raise ImportFailure("no SOURCE given")
    maps = [parse_map(m) if isinstance(m, str) else m for m in maps]
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ImportFailure(f"{out}: exists and is not a directory")
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"{out} exists and is not empty (choose a new directory or pass --overwrite)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.import-{secrets.token_hex(6)}.tmp"
    tmp.mkdir()
    items: list[dict] = []
    try:
        names: dict[str, str] = {}

        def claim(name: str, src: Path) -> None:
            if name in names:
                raise ImportFailure(f"{src}: trial/curve name {name!r} already used by {names[name]} "
                                    f"(give each a 'name' in its sidecar)")
            names[name] = str(src)

        if source_format == "guenther2007-digitized":
            for f in _digitized_files(sources):
                name, cols, meta = digitized_to_curves(f)
                claim(name, f)
                meta = dict(meta, format=CURVE_FORMAT, error_model={"kind": "estimate"})
                write_curve(tmp, name, cols, meta)
                items.append({"name": name, "format": CURVE_FORMAT, "source": str(f),
                              "what": f"{meta['observable']} {meta['mode']} ({len(next(iter(cols.values())))} points)"})
        elif source_format == "rosbag2":
            # trial bags of hill_rig_ros.io.bag (docs/recording-format.md §8): a bag
            # folder, or a directory of them (e.g. DATASET/bags/), back to CSV pairs
            from .bag import read_trial_bag
            for s in sources:
                p = Path(s)
                if (p / "metadata.yaml").is_file():
                    bags = [p]
                elif p.is_dir():
                    bags = sorted(b for b in p.iterdir() if (b / "metadata.yaml").is_file())
                else:
                    bags = []
                if not bags:
                    raise ImportFailure(f"{p}: no rosbag2 folder (a directory with metadata.yaml)")
                for b in bags:
                    try:
                        cols, meta = read_trial_bag(b, include_simulation=True)
                    except ValueError as exc:
                        raise ImportFailure(str(exc)) from None
                    claim(b.name, b)
                    write_trial(tmp, b.name, cols, meta)
                    items.append({"name": b.name, "format": TRIAL_FORMAT, "source": str(b),
                                  "what": f"{meta['mode']} ({meta['n_samples']} samples, rosbag2)"})
        else:
            common = read_sidecar(sidecar) if sidecar is not None else {}
            for s in sources:
                p = Path(s)
                if p.is_dir():
                    raise ImportFailure(f"{p}: a directory; --from columns takes recording files")
                own = None
                for suf in (".sidecar.yaml", ".sidecar.yml", ".sidecar.json"):
                    c = p.with_name(p.stem + suf)
                    if c.is_file():
                        own = c
                        break
                side = dict(common)
                if own is not None:
                    side.update(read_sidecar(own))
                ti = recording_to_trial(p, maps, mode=mode, load_kg=load_kg, length_m=length_m,
                                        release_s=release_s, stim_level=stim_level, sidecar=side,
                                        sidecar_path=str(own or sidecar) if (own or sidecar) else None)
                claim(ti.name, p)
                try:
                    write_trial(tmp, ti.name, ti.columns, ti.meta)
                except ValueError as exc:
                    raise ImportFailure(f"{p}: the imported trial is invalid: {exc}") from None
                items.append({"name": ti.name, "format": TRIAL_FORMAT, "source": str(p),
                              "what": f"{ti.meta['mode']} ({ti.columns['time_s'].size} samples at 1 kHz)",
                              "interpolation_error": ti.report.get("interpolation_error"),
                              "stimulation": ti.report.get("stimulation")})
        manifest = {"format": "hill-rig-import/1", "source_format": source_format,
                    "sources": [str(s) for s in sources], "items": items}
        (tmp / "import.json").write_text(json.dumps(manifest, indent=2, allow_nan=False) + "\n")
        # into place: out is at every instant absent, the old complete dataset, or the new one
        if out.exists():
            old = out.parent / f".{out.name}.old-{secrets.token_hex(6)}.tmp"
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
        try:
            fd = os.open(out.parent, os.O_RDONLY)
            os.fsync(fd)
            os.close(fd)
        except OSError:
            pass
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return ImportReport(out, items)
