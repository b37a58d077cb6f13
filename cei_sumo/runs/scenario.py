"""Scenario files (TOML): parse, validate, expand into runs.

A scenario file describes a whole experiment: the network, the two vehicle roles (``merge``,
``through``) with their controllers and initial states, risk thresholds as values or
distributions, parameter overrides, a grid over any parameter and a number of repetitions per
grid cell, and one master seed. The README ("Batch runs and scenario files") has a complete,
commented example; ``scenarios/paper.toml`` is the paper's 9 x 100 experiment.

Expansion (one fixed order): grid cells in the order the grid keys are written, the first key
varying slowest (nested loops); repetitions innermost. Run ``i`` of the expansion is cell
``i // repetitions``, repetition ``i % repetitions``. Its ``run_id`` is
``c<cell>_<label>_r<repetition>`` with zero-padded numbers (at least 2 and 3 digits), e.g.
``c04_gap30_dv30_r007``; ``<label>`` names the cell's grid values (``gap30`` for
``through.gap_m = 30``, ``rho0p6`` for ``0.6``, ``m`` for a minus sign), and is left out when
there is no grid (``c00_r007``). Sorting run ids as strings gives the expansion order.

Controller pairs: the top-level key ``pair = "<merge>/<through>"`` (e.g. ``"cei/sumo:LC2013"``)
sets ``merge.controller`` and ``through.controller`` together (give one or the other); as a grid
key (``"pair" = ["cei/cei", "sumo:SL2015/cei", …]``) it compares controller pairs without the
cross product of the two role keys (which would hold pairs SUMO cannot run, LC2013 with SL2015).

Seeds: run (condition ``c``, repetition ``r``) gets
``SeedSequence(master_seed, spawn_key=(c, r)).generate_state(1, uint64)[0] >> 1`` (63 bits),
never anything that depends on the order in which workers pick runs. The *condition* is the
cell without its controller keys (:data:`CONTROLLER_KEYS`: ``pair``, ``merge.controller``,
``through.controller``), numbered in the same order as the cells; with no controller key in the
grid it is the cell number. So runs that differ only in their controllers share their seed, and
therefore their initial state, lateral jitter, risk thresholds and noise streams (common random
numbers for a comparison of controllers). A risk threshold drawn
from a distribution for role ``k`` (0 = merge, 1 = through) comes from
``default_rng(SeedSequence(run_seed, spawn_key=(3, k)))`` (``simulation.run`` uses the spawned
children ``(0,)``-``(2,)`` of the run seed for the lateral jitter and the drivers); draws outside
``(0, 1]`` are redrawn, i.e. the distribution is truncated to ``(0, 1]``. So one run can be
reproduced alone from its seed.

Errors: every problem (a TOML syntax error, an unknown key, a wrong type, a value out of range,
a missing network) raises :class:`ScenarioError` with one line
``<file>: <key path>: <what was expected>, got <value>``.
"""

from __future__ import annotations

import copy
import itertools
import json
import math
import sys
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from .parsing import (CELL_WIDTH, REP_WIDTH, Scenario, ScenarioError, _Bad, _check_driver_table,  # noqa: F401
                      _flatten_grid, _integer, _is_number, _known, _labellers, _number, _set_path,
                      _string, _table, content_hash, derive_seed)
from ..params import DESIRED_SPEED_MPS, STEP_S, VehicleParams
from ..params import freeze as _freeze
from ..params import thaw as _thaw
from .simulation import CONTROLLERS, ROLES, RunConfig
from ..control.baseline import LANECHANGE_DURATION_S, LATERAL_RESOLUTION_M

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

RHO_STREAM = 3
"""First spawn-key entry of the risk-threshold draws (the run uses (0,)-(2,))."""
TOP_KEYS = ("name", "description", "seed", "repetitions", "network", "step_s", "max_time_s",
            "grid", "sumo", "pair", "merge", "through")
CONTROLLER_KEYS = ("pair", "merge.controller", "through.controller")
"""Grid keys that choose controllers: they do not enter a run's seed (module docstring)."""
ROLE_KEYS = {
    "merge": ("controller", "distance_to_end_m", "dv_kmh", "speed_mps", "lateral_jitter_m", "rho",
              "lane_change_at_y_m", "cei", "vtype"),
    "through": ("controller", "gap_m", "distance_to_end_m", "speed_mps", "lateral_jitter_m", "rho",
                "cei", "vtype"),
}
SUMO_KEYS = ("lanechange_duration_s", "lateral_resolution_m")
RESERVED_CEI = {"rho": "set it with <role>.rho", "is_merging": "given by the role"}


@dataclass(frozen=True)
class RunSpec:
    """One run of a scenario's expansion."""

    run_id: str
    index: int
    """Position in the expansion (0-based)."""
    cell: int
    repetition: int
    condition: int
    """The cell without its controller keys; with ``repetition``, it gives the run's seed."""
    cell_values: tuple
    """``((grid key path, value), …)`` of this run's cell."""
    config: RunConfig

    def parameters(self) -> dict:
        """The run's parameters as flat scalar columns (for the batch summary)."""
        c = self.config
        row = {"run_id": self.run_id, "index": self.index, "cell": self.cell, "repetition": self.repetition,
               "condition": self.condition}
        for f in fields(RunConfig):
            value = getattr(c, f.name)
            if f.name in ("gui", "backend", "network", "lateral_jitter_m"):
                continue
            if isinstance(value, tuple):
                value = json.dumps(_thaw(value), sort_keys=True)
            row[f.name] = value
        row["merge_lateral_jitter_m"] = c.jitter_m("merge")
        row["through_lateral_jitter_m"] = c.jitter_m("through")
        for path, value in self.cell_values:
            row[f"grid.{path}"] = value if not isinstance(value, dict) else json.dumps(value, sort_keys=True)
        return row


def load_scenario(path: str | Path) -> Scenario:
    """Read, validate and expand a scenario file. Raises :class:`ScenarioError`."""
    from ..resources import scenario_path

    shown = str(path)
    path = scenario_path(path)  # a packaged scenario's name ("paper", "smoke") or a path
    try:
        text = path.read_bytes()
    except FileNotFoundError:
        raise ScenarioError(f"{shown}: no such file") from None
    except OSError as exc:
        raise ScenarioError(f"{shown}: cannot read ({exc.strerror})") from None
    try:
        data = tomllib.loads(text.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{shown}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{shown}: TOML syntax error: {exc}") from None
    try:
        from . import traffic_study

        if traffic_study.is_traffic(data):
            return traffic_study.build(path, data, text)
        return _build(path, data, text)
    except _Bad as exc:
        raise ScenarioError(f"{shown}: {exc.key}: {exc.message}") from None


# -- checks of single values ------------------------------------------------------------------

def _rho(key: str, v: Any) -> dict:
    """A risk threshold: a number in (0, 1] or a ``normal``/``uniform`` distribution table."""
    if not isinstance(v, dict):
        if not _is_number(v):
            raise _Bad(key, f"expected a number in (0, 1] or a distribution table, got {v!r}")
        return {"distribution": "constant", "value": _number(key, v, 0, 1, lo_open=True)}
    dist = v.get("distribution")
    if dist == "normal":
        _known(key, v, ("distribution", "mean", "sd"))
        for k in ("mean", "sd"):
            if k not in v:
                raise _Bad(f"{key}.{k}", "missing (a normal distribution needs mean and sd)")
        return {"distribution": "normal", "mean": _number(f"{key}.mean", v["mean"], 0, 1, lo_open=True),
                "sd": _number(f"{key}.sd", v["sd"], 0)}
    if dist == "uniform":
        _known(key, v, ("distribution", "low", "high"))
        for k in ("low", "high"):
            if k not in v:
                raise _Bad(f"{key}.{k}", "missing (a uniform distribution needs low and high)")
        low = _number(f"{key}.low", v["low"], 0, 1, lo_open=True)
        high = _number(f"{key}.high", v["high"], low, 1)
        return {"distribution": "uniform", "low": low, "high": high}
    raise _Bad(f"{key}.distribution", f"expected 'normal' or 'uniform', got {dist!r}")


def draw_rho(spec: dict, rng: np.random.Generator, key: str = "rho") -> float:
    """One draw of a risk threshold, truncated to (0, 1] by redrawing."""
    kind = spec["distribution"]
    if kind == "constant":
        return spec["value"]
    for _ in range(10_000):
        x = rng.normal(spec["mean"], spec["sd"]) if kind == "normal" else rng.uniform(spec["low"], spec["high"])
        if 0.0 < x <= 1.0:
            return float(x)
    raise _Bad(key, "the distribution almost never gives a value in (0, 1]")


# -- one grid cell: a full, flat table -> RunConfig --------------------------------------------

@dataclass(frozen=True)
class _Cell:
    config: RunConfig
    rho: dict  # role -> rho spec


def _role(data: dict, role: str) -> dict:
    table = _table(role, data.get(role, {}))
    _known(role, table, ROLE_KEYS[role])
    return table


def _overrides_cei(role: str, table: Any) -> tuple:
    key = f"{role}.cei"
    table = _table(key, table)
    for name, why in RESERVED_CEI.items():
        if name in table:
            raise _Bad(f"{key}.{name}", f"cannot be overridden here ({why.replace('<role>', role)})")
    _check_driver_table(key, table)
    return _freeze(table)


def _overrides_vtype(role: str, table: Any) -> tuple:
    from ..control.baseline import validate_vtype

    key = f"{role}.vtype"
    table = _table(key, table)
    try:
        validate_vtype(table, key)
    except ValueError as exc:
        k, _, msg = str(exc).partition(": ")
        raise _Bad(k, msg) from None
    return _freeze(table)


def _cell(data: dict, base_dir: Path, frames: dict) -> _Cell:
    _known("", data, TOP_KEYS)
    for k in ("name", "description"):
        if k in data:
            _string(k, data[k])
    merge, through = _role(data, "merge"), _role(data, "through")
    sumo = _table("sumo", data.get("sumo", {}))
    _known("sumo", sumo, SUMO_KEYS)
    controllers = _controllers(data, merge, through)

    network = _network(data.get("network", "default"), base_dir, frames)
    frame = frames[network]
    length = VehicleParams().length_m
    v_through = _number("through.speed_mps", through.get("speed_mps", DESIRED_SPEED_MPS), 0, lo_open=True)
    d_merge = _number("merge.distance_to_end_m", merge.get("distance_to_end_m", 130.0), 0,
                      frame.merge_lane_length_m - length / 2, lo_open=True)
    if "dv_kmh" in merge and "speed_mps" in merge:
        raise _Bad("merge.speed_mps", "give either merge.dv_kmh or merge.speed_mps, not both")
    if "speed_mps" in merge:
        v_merge = _number("merge.speed_mps", merge["speed_mps"], 0)
        dv_kmh = (v_through - v_merge) * 3.6
    else:
        dv_kmh = _number("merge.dv_kmh", merge.get("dv_kmh", 30.0), hi=v_through * 3.6, hi_open=True)
    if "gap_m" in through and "distance_to_end_m" in through:
        raise _Bad("through.distance_to_end_m", "give either through.gap_m or through.distance_to_end_m, not both")
    if "distance_to_end_m" in through:
        d_through = _number("through.distance_to_end_m", through["distance_to_end_m"], d_merge + length)
        gap_key, gap_m = "through.distance_to_end_m", d_through - d_merge - length
    else:
        gap_key, gap_m = "through.gap_m", _number("through.gap_m", through.get("gap_m", 30.0), 0)
    y_rear = frame.merge_lane_length_m - d_merge - gap_m - length - length / 2
    if y_rear < 0:
        raise _Bad(gap_key, f"the through vehicle would start with its rear at y = {y_rear:.1f} m, "
                            "before the start of the road (y = 0); use a smaller gap or merge.distance_to_end_m")
    lane_change_at = merge.get("lane_change_at_y_m")
    if lane_change_at is not None:
        lane_change_at = _number("merge.lane_change_at_y_m", lane_change_at)
    config = RunConfig(
        gap_m=gap_m,
        dv_kmh=dv_kmh,
        network=network,
        step_s=_number("step_s", data.get("step_s", STEP_S), 0, 0.1, lo_open=True),
        merge_distance_to_end_m=d_merge,
        through_speed_mps=v_through,
        merge_controller=controllers["merge"],
        through_controller=controllers["through"],
        scripted_lane_change_y_m=lane_change_at,
        merge_params=_overrides_cei("merge", merge.get("cei", {})),
        through_params=_overrides_cei("through", through.get("cei", {})),
        max_time_s=_number("max_time_s", data.get("max_time_s", 60.0), 0, lo_open=True),
        merge_lateral_jitter_m=_number("merge.lateral_jitter_m", merge.get("lateral_jitter_m", 0.1), 0, 1,
                                       hi_open=True),
        through_lateral_jitter_m=_number("through.lateral_jitter_m", through.get("lateral_jitter_m", 0.1), 0, 1,
                                         hi_open=True),
        merge_vtype=_overrides_vtype("merge", merge.get("vtype", {})),
        through_vtype=_overrides_vtype("through", through.get("vtype", {})),
        sumo_lanechange_duration_s=_number("sumo.lanechange_duration_s",
                                           sumo.get("lanechange_duration_s", LANECHANGE_DURATION_S), 0),
        sumo_lateral_resolution_m=_number("sumo.lateral_resolution_m",
                                          sumo.get("lateral_resolution_m", LATERAL_RESOLUTION_M), 0, lo_open=True),
    )
    rho = {role: _rho(f"{role}.rho", table.get("rho", 0.625 if role == "merge" else 0.65))
           for role, table in (("merge", merge), ("through", through))}
    try:
        config.validate()
    except ValueError as exc:  # a check the parser above does not repeat
        k, _, msg = str(exc).partition(": ")
        raise _Bad(_CONFIG_KEY.get(k, k), msg) from None
    return _Cell(config, rho)


_CONFIG_KEY = {"gap_m": "through.gap_m", "dv_kmh": "merge.dv_kmh", "through_speed_mps": "through.speed_mps",
               "merge_distance_to_end_m": "merge.distance_to_end_m", "merge_params": "merge.cei",
               "through_params": "through.cei", "through_controller": "through.controller"}


def _controllers(data: dict, merge: dict, through: dict) -> dict[str, str]:
    """The controller of each role, from ``pair`` or from ``<role>.controller`` (default cei)."""
    if "pair" in data:
        for role, table in (("merge", merge), ("through", through)):
            if "controller" in table:
                raise _Bad("pair", f"give either pair or {role}.controller, not both")
        value = _string("pair", data["pair"])
        parts = value.split("/")
        if len(parts) != 2:
            raise _Bad("pair", f"expected '<merge controller>/<through controller>', got {value!r}")
        keys, values = ("pair", "pair"), parts
    else:
        keys = ("merge.controller", "through.controller")
        values = [_string(k, t.get("controller", "cei")) for k, t in zip(keys, (merge, through))]
    for key, c in zip(keys, values):
        if c not in CONTROLLERS:
            raise _Bad(key, f"expected one of {', '.join(CONTROLLERS)}, got {c!r}")
    if set(values) == {"sumo:LC2013", "sumo:SL2015"}:
        raise _Bad(keys[1], "sumo:LC2013 and sumo:SL2015 cannot share one run "
                            "(SL2015 needs the sublane model, which refuses LC2013)")
    return dict(zip(ROLES, values))


def _network(value: Any, base_dir: Path, frames: dict) -> str:
    from ..resources import network_path
    from ..sumo.network import NetworkError, read_merge_network

    name = _string("network", value)
    path = network_path(name, base_dir)  # "default", a packaged name ("onramp") or a path
    if not path.is_file():
        raise _Bad("network", f"no such file: {path}")
    key = str(path)
    if key not in frames:
        try:
            frames[key] = read_merge_network(path)
        except NetworkError as exc:
            raise _Bad("network", str(exc)) from None
    return key


# -- grid and expansion --------------------------------------------------------------------------

GRID_FORBIDDEN = ("name", "description", "seed", "repetitions", "grid")


def _build(path: Path, data: dict, text: bytes) -> Scenario:
    _known("", data, TOP_KEYS)
    seed = _integer("seed", data.get("seed", 0), 0)
    reps = _integer("repetitions", data.get("repetitions", 1), 1)
    grid = _flatten_grid(_table("grid", data.get("grid", {})))
    for key, _ in grid:
        if key.split(".")[0] in GRID_FORBIDDEN:
            raise _Bad(f"grid.{key}", "cannot be varied in a grid")
    base = {k: v for k, v in data.items() if k != "grid"}
    frames: dict = {}
    _cell(base, path.parent, frames)  # errors of the base scenario name its own keys
    labels = _labellers([k for k, _ in grid])
    conditions = _condition_numbers(grid)
    n_cells = math.prod(len(v) for _, v in grid)
    cw = max(CELL_WIDTH, len(str(n_cells - 1)))
    rw = max(REP_WIDTH, len(str(reps - 1)))
    runs = []
    for cell_index, combo in enumerate(itertools.product(*(list(enumerate(v)) for _, v in grid))):
        cell_data = copy.deepcopy(base)
        for (key, _), (i, value) in zip(grid, combo):
            _set_path(cell_data, key, value)
        try:
            cell = _cell(cell_data, path.parent, frames)
        except _Bad as exc:
            for (key, _), (i, value) in zip(grid, combo):
                if exc.key == key or exc.key.startswith(key + "."):
                    raise _Bad(f"grid.{key}[{i}]", exc.message) from None
            raise
        values = tuple((key, value) for (key, _), (_, value) in zip(grid, combo))
        label = "_".join(lab(i, value) for lab, (i, value) in zip(labels, combo))
        stem = f"c{cell_index:0{cw}d}" + (f"_{label}" if label else "")
        condition = conditions[cell_index]
        for rep in range(reps):
            run_seed = derive_seed(seed, condition, rep)
            rhos = {}
            for k, role in enumerate(ROLES):
                rng = np.random.default_rng(np.random.SeedSequence(run_seed, spawn_key=(RHO_STREAM, k)))
                rhos[role] = draw_rho(cell.rho[role], rng, f"{role}.rho")
            config = replace(cell.config, seed=run_seed, rho_merge=rhos["merge"], rho_through=rhos["through"])
            runs.append(RunSpec(f"{stem}_r{rep:0{rw}d}", len(runs), cell_index, rep, condition, values, config))
    return Scenario(
        path=path,
        name=str(data.get("name", path.stem)),
        data=data,
        sha256=content_hash(data),
        text=text,
        seed=seed,
        repetitions=reps,
        grid=tuple((k, tuple(v)) for k, v in grid),
        runs=tuple(runs),
    )


def _condition_numbers(grid: list[tuple[str, list]]) -> list[int]:
    """Per cell (expansion order), the number of its condition: its values of the grid keys
    that are not :data:`CONTROLLER_KEYS`, numbered like cells (first key slowest)."""
    ranges = [range(len(values)) if key not in CONTROLLER_KEYS else range(1) for key, values in grid]
    numbering = {combo: n for n, combo in enumerate(itertools.product(*ranges))}
    out = []
    for combo in itertools.product(*(range(len(values)) for _, values in grid)):
        key = tuple(0 if k in CONTROLLER_KEYS else i for (k, _), i in zip(grid, combo))
        out.append(numbering[key])
    return out


