"""`hill-rig import`: measured data into a dataset (docs/recording-format.md, part III).

  hill-rig import SOURCE... --out DATASET_DIR --from guenther2007-digitized|columns|rosbag2
                  [--map NAME=COLUMN[:UNIT[:SCALE]] ...] [--mode MODE] [--load-kg X]
                  [--length-m L] [--release-s T] [--stim-level S] [--sidecar FILE] [--overwrite]
"""
from __future__ import annotations

import argparse
import sys

from .io.importer import MAP_NAMES, SIDECAR_KEYS, SOURCE_FORMATS, UNITS

_EPILOG = ("column map NAME=COLUMN[:UNIT[:SCALE]] (SI value = raw x SCALE x unit; a negative SCALE flips a "
           "sign convention):\n" + "\n".join(f"  {n:9s} units: {', '.join(UNITS[n])}" for n in MAP_NAMES)
           + "\n  stim unit '1' is a level channel (0..1 after SCALE), 'ttl' a gate or pulse train\n"
           "sidecar keys (YAML or JSON; STEM.sidecar.yaml|json next to a recording is read too):\n"
           + "\n".join(f"  {k:30s} {v}" for k, v in SIDECAR_KEYS.items()))


def _cmd_import(args: argparse.Namespace) -> int:
    from .io.importer import import_dataset
    try:
        rep = import_dataset(args.sources, args.out, source_format=args.source_format, maps=args.map or (),
                             mode=args.mode, load_kg=args.load_kg, length_m=args.length_m,
                             release_s=args.release_s, stim_level=args.stim_level, sidecar=args.sidecar,
                             overwrite=args.overwrite)
    except FileExistsError as exc:
        print(f"hill-rig import: error: {exc}", file=sys.stderr)
        return 2
    print(rep.summary())
    return 0


def add_subcommand(sub) -> None:
    """Register `import` on the `hill-rig` subparsers."""
    p = sub.add_parser("import", help="import measured data (digitized curves, recordings) into a dataset",
                       description=__doc__, epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sources", nargs="+", metavar="SOURCE", help="files or (digitized set) directories")
    p.add_argument("--out", required=True, metavar="DATASET_DIR", help="new dataset directory (written atomically)")
    p.add_argument("--from", dest="source_format", required=True, choices=SOURCE_FORMATS)
    p.add_argument("--map", action="append", metavar="NAME=COLUMN[:UNIT[:SCALE]]",
                   help="column map entry (repeat); overrides the sidecar's map")
    p.add_argument("--mode", choices=["isometric", "concentric", "quick_release"], default=None)
    p.add_argument("--load-kg", type=float, default=None, help="load mass, kg")
    p.add_argument("--length-m", type=float, default=None, help="MTC length, m (fixed or start length)")
    p.add_argument("--release-s", type=float, default=None, help="release instant on the file's time axis, s")
    p.add_argument("--stim-level", type=float, default=None, help="STIM while stimulated (default 1 for TTL)")
    p.add_argument("--sidecar", default=None, metavar="FILE", help="settings for every SOURCE (YAML or JSON)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing DATASET_DIR (atomically)")
    p.set_defaults(func=_cmd_import)
