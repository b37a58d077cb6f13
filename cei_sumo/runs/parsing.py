"""What scenario files of both kinds share: the error types, the checks of single values, grids,
seeds, run labels and the :class:`Scenario` container (:mod:`.scenario` for the paper's runs,
:mod:`.traffic_study` for traffic studies, :mod:`.traffic_file` for one traffic run).

A check raises ``_Bad(key path, message)``; the loaders turn it into one line
``<file>: <key path>: <what was expected>, got <value>``.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..params import DriverParams, override

CELL_WIDTH, REP_WIDTH = 2, 3
"""Minimum zero-padded widths of the cell and repetition numbers in run ids."""
_UNIT_SUFFIX = re.compile(r"_(m|kmh|mps|mps2|s)$")


class ScenarioError(ValueError):
    """A bad scenario file; the message is one line naming the file, the key path and the value."""


class _Bad(Exception):
    def __init__(self, key: str, message: str):
        super().__init__(f"{key}: {message}")
        self.key, self.message = key, message


@dataclass(frozen=True)
class Scenario:
    """A parsed, validated scenario file and its expansion into runs."""

    path: Path
    name: str
    data: dict
    """The parsed TOML content."""
    sha256: str
    """Hash of the parsed content (canonical JSON): same experiment <=> same hash."""
    text: bytes
    """The file as read (copied into a batch's results folder)."""
    seed: int
    repetitions: int
    grid: tuple
    """``((key path, (values…)), …)`` in the order written."""
    runs: tuple

    @property
    def networks(self) -> tuple[str, ...]:
        return tuple(sorted({r.config.network for r in self.runs}))


def content_hash(data: dict) -> str:
    """sha256 of the canonical JSON of parsed TOML content."""
    return hashlib.sha256(json.dumps(data, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _number(key: str, v: Any, lo: float | None = None, hi: float | None = None, *,
            lo_open: bool = False, hi_open: bool = False) -> float:
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '<='} {hi:g}")
    expected = "a number" + (" " + " and ".join(parts) if parts else "")
    if lo is not None and hi is not None:
        expected = f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    if not _is_number(v):
        raise _Bad(key, f"expected {expected}, got {v!r}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise _Bad(key, f"expected {expected}, got {v!r}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise _Bad(key, f"expected {expected}, got {v!r}")
    return float(v)


def _integer(key: str, v: Any, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise _Bad(key, f"expected an integer >= {lo}, got {v!r}")
    return v


def _string(key: str, v: Any) -> str:
    if not isinstance(v, str):
        raise _Bad(key, f"expected a string, got {v!r}")
    return v


def _table(key: str, v: Any) -> dict:
    if not isinstance(v, dict):
        raise _Bad(key, f"expected a table, got {v!r}")
    return v


def _known(key: str, table: dict, allowed) -> None:
    for k in table:
        if k not in allowed:
            where = f"{key}.{k}" if key else k
            close = difflib.get_close_matches(k, allowed, n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise _Bad(where, f"unknown key ({hint}expected one of {', '.join(allowed)})")


def _flatten_grid(grid: dict, prefix: str = "") -> list[tuple[str, list]]:
    out = []
    for k, v in grid.items():
        path = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out += _flatten_grid(v, path)
        elif isinstance(v, list):
            if not v:
                raise _Bad(f"grid.{path}", "expected a non-empty list of values, got []")
            out.append((path, v))
        else:
            raise _Bad(f"grid.{path}", f"expected a list of values, got {v!r}")
    return out


def _set_path(data: dict, path: str, value: Any) -> None:
    parts = path.split(".")
    table = data
    for i, part in enumerate(parts[:-1]):
        nxt = table.setdefault(part, {})
        if not isinstance(nxt, dict):
            raise _Bad("grid." + ".".join(parts[: i + 1]), f"is not a table (it is {nxt!r})")
        table = nxt
    table[parts[-1]] = value


def derive_seed(master_seed: int, cell: int, repetition: int) -> int:
    """The seed of one run: from (master seed, cell, repetition) only (63 bits)."""
    state = np.random.SeedSequence(master_seed, spawn_key=(cell, repetition)).generate_state(1, np.uint64)
    return int(state[0] >> np.uint64(1))


def _labellers(keys: list[str]):
    def short(part: str) -> str:
        return _UNIT_SUFFIX.sub("", part).replace("_", "-")

    shorts = [short(k.split(".")[-1]) for k in keys]
    names = [s if shorts.count(s) == 1 else "-".join(short(p) for p in k.split("."))
             for s, k in zip(shorts, keys)]

    def make(name):
        return lambda i, value: f"{name}{_label_value(i, value)}"

    def pair(i, value):  # "sumo:SL2015/cei" -> "pairSL2015-cei"
        return "pair" + _label_value(i, str(value).replace("sumo:", ""))

    return [pair if k == "pair" else make(n) for k, n in zip(keys, names)]


def _label_value(i: int, value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (int, float)):
        return format(value, "g").replace("-", "m").replace("+", "").replace(".", "p")
    if isinstance(value, str):
        return re.sub(r"[^A-Za-z0-9]+", "-", value).strip("-") or f"v{i}"
    return f"v{i}"


def _check_driver_table(key: str, table: dict) -> None:
    """A driver's parameter overrides (a ``[<role>.cei]`` table) as :func:`cei_sumo.params.override`
    takes them on :class:`~cei_sumo.params.DriverParams`: an unknown name or a value out of
    range is a :class:`_Bad` naming the field."""
    try:
        override(DriverParams(), table, where=key)
    except ValueError as exc:
        k, _, msg = str(exc).partition(": ")
        raise _Bad(k, msg) from None
