"""Helpers every part of the report uses: how a results folder is named in a report, and
numbers made fit for strict JSON. Imports nothing of the report itself, so that
:mod:`.build`, :mod:`.markdown` and :mod:`.traffic` can all import it without a circle."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def json_safe(value):
    """``value`` with dict keys as strings, tuples as lists, numpy scalars as Python numbers and
    non-finite floats as ``None`` (``report.json`` is strict JSON)."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return None if not math.isfinite(value) else float(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    return value


def shown_folder(folder: str | Path) -> str:
    """A results folder as a report names it: relative to the working directory when it lies
    below it (a report made from the repository names ``analysis/results/...``), else by its
    name only, so that a committed report carries no machine path."""
    path = Path(folder).resolve()
    try:
        return path.relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return path.name
