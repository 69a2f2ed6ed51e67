"""Recording format ``hill-rig-trial/1``: one trial = NAME.csv + NAME.json.

The full specification is docs/recording-format.md; this module is its reference
implementation. In short:

- ``NAME.csv``: header row, one row per sample k at time_s = k / sample_rate_hz;
  columns time_s, stim, encoder_counts, force_N (empty cells where there is no
  transducer reading), optional force_raw, optional true states (q, l_ce_m, l_m_m,
  v_m_m_per_s, f_mtc_N). Floats are written with Python's shortest round-trip repr,
  so a write/read cycle is bit-exact; integers as integers.
- ``NAME.json``: the trial's metadata, written last. Both files are written atomically
  (temporary file in the same directory, fsync, os.replace, directory fsync), the CSV
  before the JSON, so a crash at any instant leaves every finished trial intact and a
  half-written trial without its JSON, which readers skip.

Readers hide the truth by default: ``read_trial``/``read_dataset`` drop the
``"simulation"`` block and the true-state columns unless asked for them
(``include_simulation=True``, ``include_states=True``), so a model lab that reads a
simulated dataset sees what a real rig would have recorded.

Layout: ``recording_schema`` (columns, units, metadata rules, CSV cells),
``recording_result`` (columns and metadata from a core TrialResult), and this module
(atomic writing, ``write_trial``, ``Trial``, ``read_trial``, ``read_dataset``).

Pure Python/numpy; no ROS import.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import os
import warnings
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..atomic import fsync_dir, write_bytes
from ..checks import value_text
from ..model.parameters import Mode
from .recording_result import columns_from_result, meta_from_result
# INTEGER_COLUMNS, NULLABLE_COLUMNS: public names of the format, kept importable from here
from .recording_schema import (HEAD_KEYS, NAME_RE, TAIL_KEYS, COLUMN_UNITS, FORMAT,
                               HIDDEN_KEYS, INTEGER_COLUMNS, NULLABLE_COLUMNS, REQUIRED_COLUMNS,
                               STATE_COLUMNS, check_counts_zeroed, check_finite, check_meta, check_rows,
                               check_stim_column, check_time, column_array, format_column,
                               load_json, parse_column)

__all__ = ["FORMAT", "COLUMN_UNITS", "REQUIRED_COLUMNS", "STATE_COLUMNS", "HIDDEN_KEYS",
           "INTEGER_COLUMNS", "NULLABLE_COLUMNS",
           "Trial", "write_trial", "read_trial", "read_dataset",
           "columns_from_result", "meta_from_result"]

# ---------------------------------------------------------------------------------
# writer

def write_trial(directory: str | os.PathLike, name: str, columns: Mapping[str, Any],
                meta: Mapping[str, Any], *, overwrite: bool = False) -> Path:
    """Write one trial as ``directory/name.csv`` + ``directory/name.json``.

    Parameters
    ----------
    directory : path
        Dataset directory (created if missing).
    name : str
        Trial name: letters, digits, '.', '_', '-', not starting with '.' (<= 200 chars).
    columns : mapping name -> 1-d array
        Must contain ``time_s``, ``stim``, ``encoder_counts`` (integer dtype) and
        ``force_N`` (float array, NaN = no reading, or None = no transducer: all cells
        empty); optional ``force_raw`` (integer dtype, requires force_N; its cells are
        left empty where force_N is NaN) and the state columns ``q``, ``l_ce_m``,
        ``l_m_m``, ``v_m_m_per_s``, ``f_mtc_N`` (finite floats). All of one length.
    meta : mapping
        JSON metadata (docs/recording-format.md). ``format`` may be omitted (it is
        set); ``n_samples``, ``columns`` and ``csv_sha256`` are computed (a given
        ``n_samples``/``columns`` must agree). Enum values, numpy scalars and Paths
        are converted.
    overwrite : bool
        Replace an existing complete trial of that name (its JSON is deleted first,
        so a crash mid-way never pairs the new CSV with the old JSON). A CSV without
        a JSON (a crashed write) is replaced regardless.

    Returns the path of the JSON file. Raises ValueError (nothing written) for bad
    names, columns or metadata, FileExistsError for an existing trial without
    ``overwrite``.
    """
    where = f"trial {name!r}"
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise ValueError(f"trial name must match {NAME_RE.pattern} (letters, digits, '.', "
                         f"'_', '-'; not starting with '.'), got {name!r}")
    if not isinstance(columns, Mapping):
        raise ValueError(f"{where}: columns must be a mapping name -> array")
    for col in columns:
        if col not in COLUMN_UNITS:
            raise ValueError(f"{where}: unknown column {col!r} "
                             f"(allowed: {', '.join(COLUMN_UNITS)})")
    for col in REQUIRED_COLUMNS:
        if col not in columns:
            raise ValueError(f"{where}: missing required column {col!r}")
    for col in columns:
        if columns[col] is None and col not in NULLABLE_COLUMNS:
            raise ValueError(f"{where}: column {col!r} must not be None")
    if columns.get("force_raw") is not None and columns["force_N"] is None:
        raise ValueError(f"{where}: column 'force_raw' given without 'force_N'")

    cols: dict[str, np.ndarray | None] = {}
    for col in COLUMN_UNITS:  # file order
        if col in columns and (columns[col] is not None or col == "force_N"):
            cols[col] = None if columns[col] is None else column_array(col, columns[col], where)
    n = check_rows(cols, where)

    m = dict(meta) if isinstance(meta, Mapping) else meta
    if isinstance(m, dict):
        m.setdefault("format", FORMAT)
        m.pop("csv_sha256", None)  # recomputed below
    m = check_meta(m, where)
    check_time(cols["time_s"], m["sample_rate_hz"], where)
    check_stim_column(cols["stim"], where)
    check_counts_zeroed(cols["encoder_counts"], where)
    if "n_samples" in m and m["n_samples"] != n:
        raise ValueError(f"{where}: key 'n_samples' is {value_text(m['n_samples'])} but the columns "
                         f"have {n} rows")
    unit_map = {col: COLUMN_UNITS[col] for col in cols}
    if "columns" in m and m["columns"] != unit_map:
        raise ValueError(f"{where}: key 'columns' {m['columns']!r} does not match the "
                         f"columns written {unit_map!r}")
    if m.get("duration_s") is not None and round(m["duration_s"] * m["sample_rate_hz"]) != n:
        raise ValueError(f"{where}: key 'duration_s' = {value_text(m['duration_s'])} s needs "
                         f"{round(m['duration_s'] * m['sample_rate_hz'])} samples at "
                         f"{value_text(m['sample_rate_hz'])} Hz, the columns have {n}")

    force = cols["force_N"]
    text_cols = [format_column(col, a, n) for col, a in cols.items()]
    if "force_raw" in cols and force is not None and np.isnan(force).any():
        raw_text = text_cols[list(cols).index("force_raw")]
        for k in np.flatnonzero(np.isnan(force)).tolist():
            raw_text[k] = ""
    lines = [",".join(cols)]
    lines.extend(map(",".join, zip(*text_cols)))
    csv_bytes = ("\n".join(lines) + "\n").encode("ascii")

    m["n_samples"] = n
    m["columns"] = unit_map
    m["csv_sha256"] = hashlib.sha256(csv_bytes).hexdigest()
    return write_pair(directory, name, csv_bytes, json_bytes(m, HEAD_KEYS, TAIL_KEYS),
                      overwrite=overwrite)


def json_bytes(meta: Mapping[str, Any], head: tuple, tail: tuple) -> bytes:
    """The JSON file of a pair: keys in ``head`` first, then the others as given, then
    those in ``tail``; indented, no NaN."""
    ordered = {k: meta[k] for k in head if k in meta}
    ordered.update({k: v for k, v in meta.items() if k not in head and k not in tail})
    ordered.update({k: meta[k] for k in tail if k in meta})
    return (json.dumps(ordered, indent=2, allow_nan=False) + "\n").encode("utf-8")


def write_pair(directory: str | os.PathLike, name: str, csv_data: bytes, json_data: bytes, *,
               overwrite: bool = False, what: str = "trial") -> Path:
    """Write ``directory/name.csv`` then ``directory/name.json``, each atomically; returns
    the JSON path. An existing pair is replaced only with ``overwrite`` (its JSON is
    deleted first, so a crash never pairs the new CSV with the old JSON)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    csv_path, json_path = d / f"{name}.csv", d / f"{name}.json"
    if json_path.exists():
        if not overwrite:
            raise FileExistsError(f"{json_path} exists (pass overwrite=True to replace "
                                  f"the {what})")
        # JSON first: from here on the old pair is incomplete, never mismatched
        json_path.unlink()
        fsync_dir(d)
    write_bytes(csv_path, csv_data)
    write_bytes(json_path, json_data)
    return json_path


# ---------------------------------------------------------------------------------
# reader

def _item(mapping: str, key: str, doc: str) -> property:
    """Read-only property for ``self.<mapping>[key]``."""
    return property(lambda self: getattr(self, mapping)[key], doc=doc)


@dataclasses.dataclass(frozen=True, eq=False)
class Trial:
    """One recorded trial, as read from disk.

    ``meta`` is the JSON object (without the hidden blocks unless asked for);
    ``columns`` maps column name -> read-only numpy array: floats as float64,
    ``encoder_counts`` as int64, ``force_N`` float64 with NaN for empty cells (None if
    the whole column is empty), ``force_raw`` int64 (None if absent or all empty;
    float64 with NaN if only some cells are empty). ``hidden`` names what the reader
    left out (e.g. ('simulation', 'q', ...)).
    """

    name: str
    path: Path
    meta: dict
    columns: dict
    hidden: tuple = ()

    # paths
    @property
    def csv_path(self) -> Path:
        return self.path.with_name(self.name + ".csv")

    @property
    def json_path(self) -> Path:
        return self.path.with_name(self.name + ".json")

    # metadata
    mode = property(lambda self: Mode(self.meta["mode"]),
                    doc="The trial's Mode (a str Enum: equal to 'isometric', 'concentric', 'quick_release').")
    load_kg = _item("meta", "load_kg", "Load mass, kg (None in isometric mode).")
    mtc_length_m = _item("meta", "mtc_length_m", "MTC length, m: fixed length (isometric) or start length.")
    release_time_s = _item("meta", "release_time_s",
                           "Release instant, s from trial start (None unless quick_release).")
    sample_rate_hz = _item("meta", "sample_rate_hz", "Sample rate, Hz.")

    @property
    def n_samples(self) -> int:
        return int(self.columns["time_s"].size)

    @property
    def duration_s(self) -> float:
        """Record length n_samples / sample_rate_hz, s."""
        return self.n_samples / self.sample_rate_hz

    @property
    def simulation(self) -> dict | None:
        """The "simulation" block, or None (real recording, or hidden by the reader)."""
        return self.meta.get("simulation")

    # columns
    time_s = _item("columns", "time_s", "Sample times, s (k / sample_rate_hz).")
    stim = _item("columns", "stim", "Stimulation level of each sample, 0..1.")
    encoder_counts = _item("columns", "encoder_counts", "Encoder counts, int64 (0 at trial start).")
    force_N = _item("columns", "force_N", "Force reading, N (NaN: no reading; None: no transducer).")

    @property
    def force_raw(self) -> np.ndarray | None:
        return self.columns.get("force_raw")

    @property
    def resolution_m(self) -> float:
        """Encoder step, m per count (reel_circumference_m / counts_per_rev)."""
        enc = self.meta["encoder"]
        return enc["reel_circumference_m"] / enc["counts_per_rev"]

    @property
    def position_m(self) -> np.ndarray:
        """Load displacement from the encoder, m (+ up): counts * resolution_m."""
        return self.encoder_counts.astype(np.float64) * self.resolution_m

    @property
    def states(self) -> dict:
        """The true-state columns present (empty unless read with include_states)."""
        return {k: self.columns[k] for k in STATE_COLUMNS if k in self.columns}

    def __repr__(self) -> str:
        load = "" if self.load_kg is None else f", load_kg={self.load_kg!r}"
        return (f"Trial({self.name!r}, mode={self.mode.value!r}{load}, "
                f"n_samples={self.n_samples}, path={str(self.path)!r})")


def _stem(path_or_stem: str | os.PathLike) -> Path:
    p = Path(path_or_stem)
    for suffix in (".csv", ".json"):
        if p.name.endswith(suffix):
            return p.with_name(p.name[: -len(suffix)])
    return p


def read_trial(path_or_stem: str | os.PathLike, *, include_simulation: bool = False,
               include_states: bool = False) -> Trial:
    """Read one trial from ``NAME.csv`` + ``NAME.json``.

    ``path_or_stem`` is either file of the pair or the common stem (``dir/NAME``).
    By default the ``"simulation"`` block (``HIDDEN_KEYS``) and the true-state
    columns are dropped so that analysis code sees only what the instruments
    recorded; pass ``include_simulation=True`` / ``include_states=True`` to keep them.

    FileNotFoundError if either file is missing (a CSV without its JSON is an
    incomplete trial); ValueError naming the file and the key/column/line for
    anything that violates docs/recording-format.md.
    """
    stem = _stem(path_or_stem)
    name = stem.name
    csv_path, json_path = stem.with_name(name + ".csv"), stem.with_name(name + ".json")
    if not json_path.is_file():
        raise FileNotFoundError(f"{json_path} not found (a trial without its JSON is "
                                f"incomplete)")
    if not csv_path.is_file():
        raise FileNotFoundError(f"{csv_path} not found")
    meta = check_meta(load_json(json_path), str(json_path))

    where = str(csv_path)
    raw = csv_path.read_bytes()
    digest = meta.get("csv_sha256")
    if digest is not None and hashlib.sha256(raw).hexdigest() != digest.lower():
        raise ValueError(f"{json_path}: key 'csv_sha256' does not match {csv_path.name} "
                         f"(the CSV was changed or belongs to another trial)")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{where}: not UTF-8 text: {exc}") from None
    lines = text.splitlines()
    # the spec has no quoting: a plain split is 2-3x faster than the csv module, which
    # is kept for files that quote anyway
    rows = list(csv.reader(lines)) if '"' in text else [ln.split(",") for ln in lines]
    if not rows:
        raise ValueError(f"{where}: empty file (no header row)")
    header = [h.strip() for h in rows[0]]
    for col in header:
        if col not in COLUMN_UNITS:
            raise ValueError(f"{where}: unknown column {col!r} in the header "
                             f"(allowed: {', '.join(COLUMN_UNITS)})")
    if len(set(header)) != len(header):
        dup = next(c for c in header if header.count(c) > 1)
        raise ValueError(f"{where}: column {dup!r} appears twice in the header")
    for col in REQUIRED_COLUMNS:
        if col not in header:
            raise ValueError(f"{where}: missing required column {col!r}")
    body = rows[1:]
    ncol = len(header)
    if any(n != ncol for n in set(map(len, body))):
        k = next(i for i, r in enumerate(body) if len(r) != ncol)
        raise ValueError(f"{where}: line {k + 2} has {len(body[k])} fields, expected {ncol}")
    if not body:
        raise ValueError(f"{where}: no data rows (a trial needs >= 1 sample)")
    if "n_samples" in meta and meta["n_samples"] != len(body):
        raise ValueError(f"{json_path}: key 'n_samples' is {meta['n_samples']!r} but "
                         f"{csv_path.name} has {len(body)} data rows")
    if "columns" in meta and list(meta["columns"]) != header:
        raise ValueError(f"{json_path}: key 'columns' {list(meta['columns'])!r} does not "
                         f"match the CSV header {header!r}")

    cells_by_col = dict(zip(header, zip(*body)))
    hidden: list[str] = []
    columns: dict[str, Any] = {}
    for col in COLUMN_UNITS:  # canonical order
        if col not in cells_by_col:
            continue
        if col in STATE_COLUMNS and not include_states:
            hidden.append(col)
            continue
        a = parse_column(col, cells_by_col[col], where)
        if a is not None:
            a.setflags(write=False)
        columns[col] = a
    if "force_raw" in cells_by_col:
        raw_empty = np.array([c == "" for c in cells_by_col["force_raw"]])
        force_empty = (np.ones(len(body), dtype=bool) if columns["force_N"] is None
                       else np.isnan(columns["force_N"]))
        if not np.array_equal(raw_empty, force_empty):
            k = int(np.argmax(raw_empty != force_empty))
            raise ValueError(f"{where}: 'force_raw' and 'force_N' must be empty in the same "
                             f"rows, they differ at line {k + 2} (sample {k})")
        if columns["force_raw"] is None:
            del columns["force_raw"]
    for col in STATE_COLUMNS:
        if col in columns:
            check_finite(col, columns[col], where, allow_nan=False)
    check_time(columns["time_s"], meta["sample_rate_hz"], where)
    check_stim_column(columns["stim"], where)
    check_counts_zeroed(columns["encoder_counts"], where)
    if meta.get("duration_s") is not None and \
            round(meta["duration_s"] * meta["sample_rate_hz"]) != len(body):
        raise ValueError(f"{json_path}: key 'duration_s' = {meta['duration_s']!r} s does not "
                         f"match the {len(body)} samples of {csv_path.name}")

    # meta describes the Trial object: the columns it holds, in order
    meta["n_samples"] = len(body)
    meta["columns"] = {col: COLUMN_UNITS[col] for col in columns}
    if not include_simulation:
        for key in HIDDEN_KEYS:
            if key in meta:
                del meta[key]
                hidden.insert(0, key)
    return Trial(name=name, path=stem, meta=meta, columns=columns, hidden=tuple(hidden))


def csv_json_pairs(directory: Path, *, what: str = "trial", stacklevel: int = 2) -> list[str]:
    """Sorted names NAME of a directory's complete NAME.csv + NAME.json pairs.

    Hidden files (and so the '.*.tmp' leftovers of an interrupted write) are ignored; a
    CSV without its JSON is an incomplete ``what``: skipped with a warning (``stacklevel``
    as seen by the caller); a lone JSON (manifest, results, ...) is no pair.
    """
    csvs, jsons = set(), set()
    for p in directory.iterdir():
        if p.name.startswith(".") or not p.is_file():
            continue
        if p.name.endswith(".csv"):
            csvs.add(p.name[:-4])
        elif p.name.endswith(".json"):
            jsons.add(p.name[:-5])
    for name in sorted(csvs - jsons):
        warnings.warn(f"{directory / (name + '.csv')}: CSV without its JSON (an incomplete "
                      f"{what}), skipped", stacklevel=stacklevel + 1)
    return sorted(csvs & jsons)


def read_dataset(directory: str | os.PathLike, *, include_simulation: bool = False,
                 include_states: bool = False, strict: bool = True) -> list[Trial]:
    """Read every complete trial (NAME.csv + NAME.json pair) of a dataset directory.

    - sorted by trial name (code-point order; zero-pad indices in names);
    - a CSV without its JSON is an incomplete trial: skipped with a warning;
    - files that are not part of a pair (manifest.json, README, notes, '.*.tmp'
      leftovers of an interrupted write, hidden files) are ignored;
    - a pair whose JSON has no "format" or a format that is not hill-rig-trial/* is
      not a trial: skipped with a warning;
    - a trial of another version (e.g. "hill-rig-trial/2") or one that violates the
      spec raises ValueError; with ``strict=False`` it is skipped with a warning.

    Not recursive. ``include_simulation`` / ``include_states`` as in ``read_trial``.
    """
    d = Path(directory)
    if not d.is_dir():
        raise FileNotFoundError(f"dataset directory {d} not found")
    trials = []
    for name in csv_json_pairs(d, stacklevel=3):
        json_path = d / (name + ".json")
        try:
            doc = load_json(json_path)
        except ValueError as exc:
            warnings.warn(f"{exc}; pair skipped", stacklevel=2)
            continue
        fmt = doc.get("format") if isinstance(doc, dict) else None
        if isinstance(fmt, str) and fmt.startswith("hill-rig-curve/"):
            continue  # a measured curve (io/curve.py, read_items): not a trial, no warning
        if not (isinstance(fmt, str) and fmt.startswith("hill-rig-trial/")):
            warnings.warn(f"{json_path}: not a hill-rig trial (format {fmt!r}), pair skipped",
                          stacklevel=2)
            continue
        try:
            trials.append(read_trial(d / name, include_simulation=include_simulation,
                                     include_states=include_states))
        except ValueError as exc:
            if strict:
                raise
            warnings.warn(f"{exc}; trial skipped", stacklevel=2)
    return trials
