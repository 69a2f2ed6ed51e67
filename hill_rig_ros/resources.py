"""The package's data files (config/, msg_defs/) and how YAML files are read.

``share_file('config/table2.yaml')`` finds a data file wherever the package runs from,
in this order:

1. the source tree (a checkout: the repository root next to ``hill_rig_ros/``);
2. the share directory the ament index names (``colcon build``, or ``pip install``
   with AMENT_PREFIX_PATH set, as ./scripts/test does);
3. ``<sys.prefix>/share/hill_rig_ros/`` (``pip install .`` into a venv without an ament
   index).

``load_yaml(path)`` reads a YAML file with one rule added to PyYAML's (YAML 1.1): a
number with an exponent but no dot, such as ``1e3``, is a float (YAML 1.2), not the
string PyYAML makes of it. Errors name the file.

Standard library and PyYAML only; no ROS import (ament_index_python is used when present).
"""
from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Any

import yaml

__all__ = ["PACKAGE", "share_file", "share_candidates", "load_yaml"]

PACKAGE = "hill_rig_ros"
_SOURCE_ROOT = Path(__file__).resolve().parents[1]


def share_candidates(relpath: str) -> list[Path]:
    """The places ``share_file`` looks for ``relpath`` (relative to the share directory),
    in order."""
    candidates = [_SOURCE_ROOT / relpath]
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory(PACKAGE)) / relpath)
    except (ImportError, LookupError, OSError):
        pass  # no ament index here, or the package is not registered in it
    installed = Path(sys.prefix) / "share" / PACKAGE / relpath
    if installed not in candidates:
        candidates.append(installed)
    return candidates


def share_file(relpath: str) -> Path:
    """The first existing file among ``share_candidates(relpath)``; FileNotFoundError
    naming every place looked in."""
    candidates = share_candidates(relpath)
    for c in candidates:
        if c.is_file():
            return c
    raise FileNotFoundError(f"{relpath} not found (looked in: {', '.join(map(str, candidates))})")


class _Loader(yaml.SafeLoader):
    """SafeLoader that reads 1e3, -2E-4 (exponent, no dot) as floats."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"))


def load_yaml(path: str | Path, *, what: str = "file", error: type[Exception] = ValueError) -> Any:
    """The parsed content of a YAML file. ``error`` (default ValueError) with
    '<path>: <what> not found' or '<path>: not valid YAML: ...'."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{p}: {what} not found") from None
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as exc:
        raise error(f"{p}: not valid YAML: {exc}") from None
