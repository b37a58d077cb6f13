"""Traffic studies as batches: a traffic scenario with ``repetitions`` and a ``[grid]``.

``cei-sumo batch scenarios/traffic-study.toml --out DIR`` runs a traffic scenario
(:mod:`cei_sumo.runs.traffic`) like a run scenario (:mod:`cei_sumo.runs.scenario`, :mod:`cei_sumo.runs.batch`):
processes or Dask, resumable, deterministic. A scenario file is a traffic scenario when it says
``kind = "traffic"`` or has a ``duration_s`` or ``[flows]`` key (``kind = "runs"`` for the
paper's two-vehicle runs, the default). Its keys are those of ``cei-sumo traffic``'s TOML plus::

    kind = "traffic"
    name = "traffic-study"     # optional; default: the file's stem
    description = "..."        # optional
    seed = 0                   # master seed
    repetitions = 3            # runs per grid cell (seeds)
    [grid]                     # any key by its dotted path, each a list of values
    "flows.cei_share" = [0.0, 0.25, 0.5, 1.0]
    "flows.through_veh_per_h" = [1500, 1800]
    lane_change_model = ["LC2013", "SL2015"]
    "vtype.sigma" = [0.0, 0.5]
    "cei.max_others" = [2, 3]
    "cei.merge.<DriverParams field>" = [...]   # CEI parameters of the merging driver
    seed = [0, 1]              # the master seed of a cell

``[cei.merge]`` / ``[cei.through]`` tables override the CEI drivers' parameters
(:class:`~cei_sumo.params.DriverParams` fields, as in ``<role>.cei`` of a run scenario).

Expansion and run ids as in :mod:`cei_sumo.runs.scenario` (grid cells in the order written, first key
slowest, repetitions innermost; ``c<cell>_<label>_r<repetition>``). Seeds: run (condition ``c``,
repetition ``r``) gets :func:`cei_sumo.runs.scenario.derive_seed` ``(master seed, c, r)``, where the
*condition* is the cell without its :data:`SHARE_KEYS` (and without ``seed``, which sets the master
seed): runs that differ only in the CEI share have the same seed, hence the same SUMO ``--seed``
and the same (Poisson) arrivals (common random numbers). The seed is the traffic run's ``seed``:
SUMO's ``--seed`` (mod 2^31), the arrivals' and the share's draws, the CEI drivers' seed.

A run's result in the batch folder: ``runs/<run_id>.json`` (its ``summary.json`` scalars plus
``cei_merges``, ``cei_collisions`` and its parameters) and ``runs/<run_id>.parquet`` (its
``merges.parquet``, one row per CEI vehicle).

Errors: one line ``<file>: <key path>: <what was expected>, got <value>`` (exit code 2).
"""

from __future__ import annotations

import copy
import itertools
import json
import math
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from .parsing import (CELL_WIDTH, REP_WIDTH, Scenario, _Bad, _flatten_grid, _integer, _known, _labellers, _set_path,
                      _string, _table, content_hash, derive_seed)
from .traffic_file import RUN_KEYS, TrafficConfig, _thaw, traffic_config

GRID_FORBIDDEN = ("kind", "name", "description", "repetitions", "grid")
TOP_KEYS = GRID_FORBIDDEN + RUN_KEYS
SHARE_KEYS = ("flows.cei_share", "flows.cei_every")
"""Grid keys that choose which ramp vehicles are CEI: they do not enter a run's seed."""
PARAMETER_COLUMN = {"cei": "cei_options", "vtype": "vtype_options"}
"""Summary column of a config field whose name the run's outcome also uses (``cei``: whether CEI drove)."""


def is_traffic(data: dict) -> bool:
    """Whether parsed scenario content is a traffic scenario (module docstring)."""
    if "kind" in data:
        kind = data["kind"]
        if kind not in ("traffic", "runs"):
            raise _Bad("kind", f"expected 'traffic' or 'runs', got {kind!r}")
        return kind == "traffic"
    return "duration_s" in data or "flows" in data


@dataclass(frozen=True)
class TrafficRunSpec:
    """One run of a traffic study's expansion (the fields of :class:`cei_sumo.runs.scenario.RunSpec`)."""

    run_id: str
    index: int
    cell: int
    repetition: int
    condition: int
    cell_values: tuple
    config: TrafficConfig
    network_name: str = "onramp"
    """The network as the scenario names it (no machine path in the summary)."""

    def parameters(self) -> dict:
        """The run's parameters as flat scalar columns (for the batch summary)."""
        c = self.config
        row = {"run_id": self.run_id, "index": self.index, "cell": self.cell, "repetition": self.repetition,
               "condition": self.condition, "cei_share": math.nan if c.cei_share is None else float(c.cei_share),
               "seed": c.seed, "network": self.network_name}
        for f in fields(TrafficConfig):
            if f.name in row or f.name in ("network",):
                continue
            value = getattr(c, f.name)
            if isinstance(value, tuple):
                value = json.dumps(_thaw(value), sort_keys=True)
            row[PARAMETER_COLUMN.get(f.name, f.name)] = value
        if c.cei_share is not None:
            row["cei_every"] = None  # not used: the share chooses the CEI vehicles
        for path, value in self.cell_values:
            row[f"grid.{path}"] = value
        return row


def build(path: Path, data: dict, text: bytes) -> Scenario:
    """Validate and expand a traffic study (module docstring); raises ``_Bad``."""
    _known("", data, TOP_KEYS)
    for k in ("name", "description"):
        if k in data:
            _string(k, data[k])
    master = _integer("seed", data.get("seed", 0), 0)
    reps = _integer("repetitions", data.get("repetitions", 1), 1)
    grid = _flatten_grid(_table("grid", data.get("grid", {})))
    for key, _ in grid:
        if key.split(".")[0] in GRID_FORBIDDEN:
            raise _Bad(f"grid.{key}", "cannot be varied in a grid")
        if key.split(".")[0] not in TOP_KEYS:
            _known("grid", {key.split(".")[0]: None}, [k for k in TOP_KEYS if k not in GRID_FORBIDDEN])
    base = {k: v for k, v in data.items() if k not in GRID_FORBIDDEN}
    traffic_config(base, path.parent)  # errors of the base scenario name its own keys
    labels = _labellers([k for k, _ in grid])
    conditions = _conditions(grid)
    n_cells = math.prod(len(v) for _, v in grid)
    cw, rw = max(CELL_WIDTH, len(str(n_cells - 1))), max(REP_WIDTH, len(str(reps - 1)))
    runs = []
    for cell_index, combo in enumerate(itertools.product(*(list(enumerate(v)) for _, v in grid))):
        cell_data = copy.deepcopy(base)
        for (key, _), (i, value) in zip(grid, combo):
            try:
                _set_path(cell_data, key, value)
            except _Bad as exc:
                raise _Bad(f"grid.{key}[{i}]", exc.message) from None
        try:
            config, network_name = traffic_config(cell_data, path.parent)
        except _Bad as exc:
            for (key, _), (i, value) in zip(grid, combo):
                if exc.key == key or exc.key.startswith(key + ".") or key.startswith(exc.key + "."):
                    raise _Bad(f"grid.{key}[{i}]", exc.message) from None
            raise
        values = tuple((key, value) for (key, _), (_, value) in zip(grid, combo))
        label = "_".join(lab(i, value) for lab, (i, value) in zip(labels, combo))
        stem = f"c{cell_index:0{cw}d}" + (f"_{label}" if label else "")
        for rep in range(reps):
            run_config = replace(config, seed=derive_seed(config.seed, conditions[cell_index], rep))
            runs.append(TrafficRunSpec(f"{stem}_r{rep:0{rw}d}", len(runs), cell_index, rep, conditions[cell_index],
                                       values, run_config, network_name))
    return Scenario(path=path, name=str(data.get("name", path.stem)), data=data, sha256=content_hash(data),
                    text=text, seed=master, repetitions=reps, grid=tuple((k, tuple(v)) for k, v in grid),
                    runs=tuple(runs))


def _conditions(grid: list[tuple[str, list]]) -> list[int]:
    """Per cell, the number of its condition: its values of the grid keys other than
    :data:`SHARE_KEYS` and ``seed``, numbered like cells (first key slowest)."""
    free = [key in SHARE_KEYS or key == "seed" for key, _ in grid]
    ranges = [range(1) if f else range(len(v)) for f, (_, v) in zip(free, grid)]
    numbering = {combo: n for n, combo in enumerate(itertools.product(*ranges))}
    return [numbering[tuple(0 if f else i for f, i in zip(free, combo))]
            for combo in itertools.product(*(range(len(v)) for _, v in grid))]


def execute(config: TrafficConfig) -> tuple[dict, Any]:
    """Run one traffic run on this (worker) process: its outcome (scalar summary entries and
    ``cei_merges`` / ``cei_collisions``) and its merges table (the run's trace in the batch)."""
    from .traffic import run_traffic

    summary = run_traffic(config, progress=False)  # the batch shows its own progress
    merges = summary.pop("merge_rows")
    outcome = {k: v for k, v in summary.items() if k != "config" and (v is None or isinstance(v, (bool, int, float, str)))}
    outcome["cei_merges"] = int(summary.get("merges", 0))
    outcome["cei_collisions"] = int(summary.get("merge_collisions", 0))
    return outcome, merges
