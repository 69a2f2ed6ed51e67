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

Every bad input raises ``ImportFailure`` (a ValueError) naming the file, and where it
applies the line, row and column. Pure Python/numpy/scipy; no ROS import.

Layout: ``importer_columns`` (column maps, units, sidecars, reading a text table),
``importer_signals`` (stimulation from TTL or level channels, resampling to 1 kHz),
``importer_recording`` (one recording -> one trial), ``importer_digitized`` (the
digitized set of the paper), and this module (the dataset, written atomically; it
re-exports the public names of the others).
"""
from __future__ import annotations

import json
import os
import secrets
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from ..atomic import replace_dir
from .curve import CURVE_FORMAT, write_curve
from .recording import FORMAT as TRIAL_FORMAT, write_trial
# the importer's parts (re-exported: ``hill_rig_ros.io.importer`` is the public path)
from .importer_columns import (L_M0_M, MAP_NAMES, RATE_HZ, SIDECAR_KEYS, SOURCE_FORMATS, UNITS, ColumnMap,
                               ImportFailure, Table, parse_map, read_sidecar, read_table)
from .importer_digitized import digitized_files, digitized_to_curves
from .importer_recording import TrialImport, recording_to_trial
from .importer_signals import stimulation_from_level, stimulation_from_ttl

__all__ = ["SOURCE_FORMATS", "MAP_NAMES", "UNITS", "RATE_HZ", "ImportFailure", "ColumnMap",
           "parse_map", "import_dataset", "read_sidecar", "recording_to_trial",
           "digitized_to_curves", "L_M0_M", "SIDECAR_KEYS", "Table", "read_table", "TrialImport",
           "stimulation_from_level", "stimulation_from_ttl"]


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
            for f in digitized_files(sources):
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
        replace_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return ImportReport(out, items)
