"""Pure helpers of the ROS layer: trial plans on the 1 ms tick grid, protocol files,
assembling the rig's sample batches into trials, the recording metadata, progress text.

No rclpy import: everything here is tested with plain pytest, and the nodes
(hill_rig_ros/nodes/) stay thin adapters around it. Units are SI (s, m, kg, N).

Protocol file format ``hill-rig-protocol/1`` (config/protocol_paper.yaml is the paper's,
Günther, Schmitt & Wank 2007, Sect. 2.1.2): a ``timing`` block per mode, a ``rest_s``, and
a list of ``series``; each series has a ``mode``, either ``lengths_rel`` / ``lengths_m``
(isometric lengths) or ``loads_kg`` with one ``length_rel`` / ``length_m`` (start length),
``repeats`` (each condition that many times in a row) and an optional ``check`` (one more
trial at the end of the series, e.g. the isometric fatigue check at l_m0). Any timing key
may be overridden in a series. Lengths ``*_rel`` are relative to l_m0 of the rig's
parameter file.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import yaml

from .model import DT_S, TrialPlan

__all__ = [
    "SAMPLE_PERIOD_S", "MODES", "make_plan", "plan_dict", "TrialSpec", "Protocol", "load_protocol",
    "parse_protocol", "default_protocol_path", "TrialAssembler", "rows_from_batch",
    "recording_columns", "recording_meta", "trial_name", "format_duration",
    "format_progress", "TimeLeft", "noise_seed_for",
]

#: Device tick = one sample (s): the core's DT_S.
SAMPLE_PERIOD_S = DT_S
MODES = ("isometric", "concentric", "quick_release")
_PROTOCOL_FORMAT = "hill-rig-protocol/1"
_TIMING_KEYS = ("stim_on_s", "stim_duration_s", "stim_level", "release_s", "duration_s")


def noise_seed_for(seed: int, trial: int) -> int:
    """Transducer noise seed of trial ``trial`` (1, 2, ...) of a rig started with
    ``seed``: seed * 1_000_000 + trial, so every trial has its own reproducible stream."""
    return int(seed) * 1_000_000 + int(trial)


def make_plan(stim_on_s: float, stim_duration_s: float, duration_s: float,
              release_s: float | None = None, stim_level: float = 1.0) -> TrialPlan:
    """The core's TrialPlan, with the extra demand of the device that every time lies
    on the 1 ms tick grid (the rig executes the plan on ticks; a time between ticks
    would silently move)."""
    for name, t in (("stim_on_s", stim_on_s), ("stim_duration_s", stim_duration_s),
                    ("duration_s", duration_s), ("release_s", release_s)):
        if t is None or isinstance(t, bool) or not isinstance(t, (int, float)) \
                or not math.isfinite(t):
            continue  # TrialPlan names the problem
        k = round(t / SAMPLE_PERIOD_S)
        if abs(k * SAMPLE_PERIOD_S - t) > 1e-9:
            raise ValueError(f"{name} = {t!r} s is not a whole number of 1 ms samples")
    return TrialPlan(stim_on_s=stim_on_s, stim_duration_s=stim_duration_s, release_s=release_s,
                     duration_s=duration_s, stim_level=stim_level)


def plan_dict(plan: TrialPlan) -> dict:
    """JSON-ready summary of a TrialPlan (s; n_samples)."""
    return {"stim_on_s": plan.stim_on_s, "stim_duration_s": plan.stim_duration_s,
            "stim_level": plan.stim_level, "release_s": plan.release_s,
            "duration_s": plan.duration_s, "n_samples": plan.n_samples}


# ------------------------------------------------------------------------------------
# protocol files

@dataclass(frozen=True)
class TrialSpec:
    """One trial of a protocol.

    ``length_m`` is the isometric length or the start length (m); ``load_kg`` None in
    isometric mode. ``condition`` names the (mode, length/load) condition, shared by
    repeats and checks; ``repeat`` counts repeats of a condition within its series.
    """
    index: int
    n_trials: int
    series: str
    mode: str
    load_kg: float | None
    length_m: float
    stim_on_s: float
    stim_duration_s: float
    duration_s: float
    release_s: float | None
    stim_level: float
    rest_s: float
    condition: str
    repeat: int
    check: bool = False

    @property
    def plan(self) -> TrialPlan:
        return make_plan(self.stim_on_s, self.stim_duration_s, self.duration_s,
                         self.release_s, self.stim_level)

    def describe(self) -> str:
        what = (f"L = {self.length_m * 1e3:.2f} mm" if self.mode == "isometric"
                else f"{self.load_kg * 1e3:.0f} g")
        extra = " (check)" if self.check else (f" #{self.repeat}" if self.repeat > 1 else "")
        return f"{self.mode} {what}{extra}"


@dataclass(frozen=True)
class Protocol:
    name: str
    trials: tuple[TrialSpec, ...]
    source: str | None = None

    @property
    def n_trials(self) -> int:
        return len(self.trials)

    @property
    def conditions(self) -> tuple[str, ...]:
        seen: dict[str, None] = {}
        for t in self.trials:
            seen.setdefault(t.condition, None)
        return tuple(seen)

    @property
    def sim_time_s(self) -> float:
        return sum(t.duration_s for t in self.trials)

    @property
    def rest_time_s(self) -> float:
        return sum(t.rest_s for t in self.trials)


def default_protocol_path() -> Path:
    """config/protocol_paper.yaml in the source tree or the installed share directory."""
    import sys
    here = Path(__file__).resolve()
    candidates = [here.parents[1] / "config" / "protocol_paper.yaml",
                  Path(sys.prefix) / "share" / "hill_rig_ros" / "config" / "protocol_paper.yaml"]
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.insert(1, Path(get_package_share_directory("hill_rig_ros")) / "config"
                          / "protocol_paper.yaml")
    except Exception:  # not in an ament index
        pass
    for c in candidates:
        if c.is_file():
            return c
    raise FileNotFoundError("config/protocol_paper.yaml not found (looked in: "
                            + ", ".join(map(str, candidates)) + ")")


def _num(where: str, key: str, v: Any, *, lo: float, lo_open: bool = False,
         hi: float | None = None) -> float:
    if isinstance(v, str):
        try:
            v = float(v)
        except ValueError:
            pass
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    if ok:
        ok = (v > lo if lo_open else v >= lo) and (hi is None or v <= hi)
    if not ok:
        rng = f"{lo:g} {'<' if lo_open else '<='} {key}" + (f" <= {hi:g}" if hi is not None else "")
        raise ValueError(f"{where}.{key} = {v!r}; allowed: a number with {rng}")
    return float(v)


def _timing(where: str, raw: Mapping, base: Mapping) -> dict:
    out = dict(base)
    for key, v in raw.items():
        if key not in _TIMING_KEYS:
            raise ValueError(f"{where}: unknown key {key!r}; allowed: {', '.join(_TIMING_KEYS)}")
        if key == "release_s" and v is None:
            out[key] = None
        elif key == "stim_level":
            out[key] = _num(where, key, v, lo=0.0, hi=1.0)
        else:
            out[key] = _num(where, key, v, lo=0.0, lo_open=key == "duration_s")
    return out


def parse_protocol(data: Mapping, *, l_m0_m: float, source: str = "<protocol>") -> Protocol:
    """Expand a ``hill-rig-protocol/1`` mapping into its trials (ValueError naming the
    key, the value and what is allowed). ``l_m0_m`` (m) scales the ``*_rel`` lengths."""
    where = source
    if not isinstance(data, Mapping):
        raise ValueError(f"{where}: top level must be a mapping")
    if data.get("format") != _PROTOCOL_FORMAT:
        raise ValueError(f"{where}: format = {data.get('format')!r}; allowed: {_PROTOCOL_FORMAT!r}")
    unknown = sorted(set(data) - {"format", "name", "description", "rest_s", "timing", "series"})
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {', '.join(unknown)}")
    l_m0_m = _num(where, "l_m0_m", l_m0_m, lo=0.0, lo_open=True)
    rest = _num(where, "rest_s", data.get("rest_s", 0.0), lo=0.0)
    timing_raw = data.get("timing") or {}
    timing: dict[str, dict] = {}
    for mode in MODES:
        base = {"stim_on_s": 0.0, "stim_duration_s": 0.0, "stim_level": 1.0, "release_s": None,
                "duration_s": 1.0}
        timing[mode] = _timing(f"{where}: timing.{mode}", timing_raw.get(mode) or {}, base)
    for key in timing_raw:
        if key not in MODES:
            raise ValueError(f"{where}: timing.{key}: unknown mode; allowed: {', '.join(MODES)}")
    series = data.get("series")
    if not isinstance(series, list) or not series:
        raise ValueError(f"{where}: series must be a non-empty list")

    raw_trials: list[dict] = []

    def length_of(w: str, s: Mapping, single: bool) -> list[float]:
        keys = ("length_rel", "length_m") if single else ("lengths_rel", "lengths_m")
        have = [k for k in keys if k in s]
        if len(have) != 1:
            raise ValueError(f"{w}: give exactly one of {' / '.join(keys)}")
        key = have[0]
        vals = [s[key]] if single else s[key]
        if not single and (not isinstance(vals, list) or not vals):
            raise ValueError(f"{w}.{key} must be a non-empty list")
        scale = l_m0_m if key.endswith("_rel") else 1.0
        return [_num(w, key, v, lo=0.0, lo_open=True) * scale for v in vals]

    def add(w: str, s: Mapping, mode: str, load: float | None, length: float, repeat: int,
            check: bool, sname: str) -> None:
        t = _timing(w, {k: s[k] for k in _TIMING_KEYS if k in s}, timing[mode])
        if mode == "quick_release" and t["release_s"] is None:
            raise ValueError(f"{w}: quick_release needs release_s (timing.quick_release or the series)")
        if mode != "quick_release" and t["release_s"] is not None:
            raise ValueError(f"{w}: release_s is only allowed in quick_release mode, got "
                             f"{t['release_s']!r} in {mode}")
        cond = (f"isometric_L{length:.5f}m" if mode == "isometric"
                else f"{mode}_{load:.4f}kg_L{length:.5f}m")
        try:  # grid and range check by the core's TrialPlan
            make_plan(t["stim_on_s"], t["stim_duration_s"], t["duration_s"], t["release_s"],
                      t["stim_level"])
        except ValueError as exc:
            raise ValueError(f"{w}: {exc}") from None
        raw_trials.append(dict(series=sname, mode=mode, load_kg=load, length_m=length,
                               rest_s=_num(w, "rest_s", s.get("rest_s", rest), lo=0.0),
                               condition=cond, repeat=repeat, check=check, **t))

    allowed_series = {"name", "mode", "lengths_rel", "lengths_m", "length_rel", "length_m",
                      "loads_kg", "repeats", "check", "rest_s", *_TIMING_KEYS}
    for i, s in enumerate(series):
        w = f"{where}: series[{i}]"
        if not isinstance(s, Mapping):
            raise ValueError(f"{w} must be a mapping")
        unknown = sorted(set(s) - allowed_series)
        if unknown:
            raise ValueError(f"{w}: unknown key(s) {', '.join(unknown)}")
        mode = s.get("mode")
        if mode not in MODES:
            raise ValueError(f"{w}.mode = {mode!r}; allowed: {', '.join(MODES)}")
        sname = str(s.get("name", mode))
        reps = s.get("repeats", 1)
        if isinstance(reps, bool) or not isinstance(reps, int) or reps < 1:
            raise ValueError(f"{w}.repeats = {reps!r}; allowed: an integer >= 1")
        if mode == "isometric":
            if "loads_kg" in s:
                raise ValueError(f"{w}: loads_kg is meaningless in isometric mode")
            for length in length_of(w, s, single=False):
                for r in range(reps):
                    add(w, s, mode, None, length, r + 1, False, sname)
        else:
            loads = s.get("loads_kg")
            if not isinstance(loads, list) or not loads:
                raise ValueError(f"{w}.loads_kg must be a non-empty list of masses > 0 kg")
            length = length_of(w, s, single=True)[0]
            for load in loads:
                m = _num(w, "loads_kg", load, lo=0.0, lo_open=True)
                for r in range(reps):
                    add(w, s, mode, m, length, r + 1, False, sname)
        chk = s.get("check")
        if chk is not None:
            wc = f"{w}.check"
            if not isinstance(chk, Mapping) or chk.get("mode") != "isometric":
                raise ValueError(f"{wc} must be a mapping with mode: isometric")
            unknown = sorted(set(chk) - {"mode", "length_rel", "length_m", "rest_s", *_TIMING_KEYS})
            if unknown:
                raise ValueError(f"{wc}: unknown key(s) {', '.join(unknown)}")
            add(wc, chk, "isometric", None, length_of(wc, chk, single=True)[0], 1, True, sname)

    n = len(raw_trials)
    trials = tuple(TrialSpec(index=i + 1, n_trials=n, **t) for i, t in enumerate(raw_trials))
    return Protocol(name=str(data.get("name", Path(source).stem)), trials=trials, source=source)


def load_protocol(path: str | Path | None = None, *, l_m0_m: float) -> Protocol:
    """Read and expand a protocol file (default config/protocol_paper.yaml)."""
    p = Path(path) if path is not None else default_protocol_path()
    try:
        data = yaml.safe_load(p.read_text())
    except FileNotFoundError:
        raise ValueError(f"{p}: protocol file not found") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"{p}: not valid YAML: {exc}") from None
    return parse_protocol(data, l_m0_m=l_m0_m, source=str(p))


# ------------------------------------------------------------------------------------
# sample batches -> trials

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
    if mode == "isometric":
        cols["force_N"] = np.asarray(table["force_N"], dtype=np.float64)
        cols["force_raw"] = np.asarray(table["force_raw"]).astype(np.int64)
    else:
        cols["force_N"] = None
    if states:
        for c in _STATE_TO_RECORDING:
            if c in table:
                cols[c] = np.asarray(table[c], dtype=np.float64)
    return cols


def recording_meta(state: Mapping[str, Any], *, spec: TrialSpec | None = None,
                   created_utc: str | None = None) -> dict:
    """Recording JSON metadata from the rig's final trial state (rig/state JSON).

    Everything comes from what the rig announced, not from what was asked for, so the
    file describes the trial that ran.
    """
    cfg = state["config"]
    instr = cfg["instruments"]
    plan = state["plan"]
    mode = state["mode"]
    meta: dict[str, Any] = {
        "mode": mode,
        "load_kg": None if mode == "isometric" else state["load_kg"],
        "mtc_length_m": state["length_m"],
        "release_time_s": state.get("release_time_s") if mode == "quick_release" else None,
        "sample_rate_hz": instr["sample_rate_hz"],
        "duration_s": plan["duration_s"],
        "stim_on_s": plan["stim_on_s"],
        "stim_duration_s": plan["stim_duration_s"],
        "stim_level": plan["stim_level"],
        "encoder": {"counts_per_rev": int(instr["encoder_counts_per_rev"]),
                    "reel_circumference_m": instr["reel_circumference_m"]},
        "force_transducer": {"range_N": instr["transducer_range_N"],
                             "resolution_N": instr["transducer_resolution_N"],
                             "noise_sd_N": instr["transducer_noise_sd_N"],
                             "compliance_m_per_N": instr["transducer_compliance_m_per_N"]},
        "recorded_by": "hill_rig_ros experiment_client (rig/samples over ROS 2)",
        "rig_trial": state["trial"],
        "simulation": {"variant": state["variant"], "parameter_file": cfg.get("params_file"),
                       "seed": cfg.get("noise_seed"), "extensions": state.get("extensions"),
                       "rig_seed": cfg.get("seed")},
    }
    if state.get("lift_off_k") is not None:
        meta["lift_off_k"] = state["lift_off_k"]
    if spec is not None:
        meta["trial_index"] = spec.index
        meta["condition"] = spec.condition
        meta["series"] = spec.series
    if created_utc is not None:
        meta["created_utc"] = created_utc
    return meta


def trial_name(spec: TrialSpec) -> str:
    """File name stem of a protocol trial, sorting in run order:
    '007_isometric_L1.030', '021_concentric_0400g_r2', '029_isometric_L1.000_check'."""
    if spec.mode == "isometric":
        what = f"L{spec.length_m * 1e3:07.3f}mm"
    else:
        what = f"{spec.load_kg * 1e3:04.0f}g"
    tail = "_check" if spec.check else f"_r{spec.repeat}"
    return f"{spec.index:03d}_{spec.mode}_{what}{tail}"


# ------------------------------------------------------------------------------------
# progress

def format_duration(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = max(0.0, s)
    if s < 60:
        return f"{s:.0f} s"
    m, sec = divmod(int(round(s)), 60)
    if m < 60:
        return f"{m} min {sec:02d} s"
    h, m = divmod(m, 60)
    return f"{h} h {m:02d} min"


@dataclass
class TimeLeft:
    """Estimate of the time a protocol still needs (wall s), from the sim speed seen so
    far (sim s of trials per wall s) and the rests still to wait (0 when skipped)."""
    wait_rests: bool
    sim_done_s: float = 0.0
    wall_done_s: float = 0.0

    def record(self, sim_s: float, wall_s: float) -> None:
        self.sim_done_s += sim_s
        self.wall_done_s += wall_s

    def estimate(self, remaining: Iterable[TrialSpec]) -> float:
        remaining = list(remaining)
        sim = sum(t.duration_s for t in remaining)
        speed = self.sim_done_s / self.wall_done_s if self.wall_done_s > 0 else 1.0
        rest = sum(t.rest_s for t in remaining) if self.wait_rests else 0.0
        return sim / max(speed, 1e-9) + rest


def format_progress(spec: TrialSpec, time_left_s: float, status: str = "running") -> str:
    """'trial 12/48 [concentric] concentric 300 g #2: running, about 1 min 10 s left'."""
    return (f"trial {spec.index}/{spec.n_trials} [{spec.series}] {spec.describe()}: {status}, "
            f"about {format_duration(time_left_s)} left")
