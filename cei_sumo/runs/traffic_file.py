"""One traffic run's configuration: :class:`TrafficConfig`, the keys of its TOML file and their
checks (:func:`traffic_config`, shared with a traffic study's cells, :mod:`.traffic_study`), and
:func:`load_traffic` for ``cei-sumo traffic FILE``. The format is in :mod:`.traffic`'s docstring.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..params import BEHAVIOURS, STEP_S
from ..resources import network_path
from .parsing import _Bad, _check_driver_table, _integer, _known, _number, _string, _table

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib


@dataclass(frozen=True)
class TrafficConfig:
    """A traffic scenario; see the module docstring."""

    network: str = str(network_path("onramp"))
    duration_s: float = 330.0
    warmup_s: float = 30.0
    seed: int = 0
    step_s: float = STEP_S
    lane_change_model: str = "LC2013"
    through_veh_per_h: float = 1800.0
    ramp_veh_per_h: float = 600.0
    cei_every: int = 10
    cei_share: float | None = None
    """A seeded share of the ramp vehicles is CEI (:func:`cei_sumo.control.selection.chosen` on the id), instead
    of every ``cei_every``-th; nested across shares for one seed."""
    arrivals: str = "even"
    """``even`` (evenly spaced) or ``poisson`` (exponential headways drawn from the seed; the same
    arrivals whatever the CEI share: common random numbers)."""
    vtype: tuple = (("sigma", 0.5),)
    cei: tuple = ()
    through_route: tuple = ("up", "acc", "down")
    ramp_route: tuple = ("ramp", "acc", "down")

    def validate(self) -> None:
        checks = [
            ("duration_s", self.duration_s > 0, "a duration > 0 s"),
            ("warmup_s", 0 <= self.warmup_s < self.duration_s, "a warm-up in [0, duration_s) s"),
            ("lane_change_model", self.lane_change_model in ("LC2013", "SL2015"), "LC2013 or SL2015"),
            ("through_veh_per_h", self.through_veh_per_h >= 0, "a flow >= 0 veh/h"),
            ("ramp_veh_per_h", self.ramp_veh_per_h >= 0, "a flow >= 0 veh/h"),
            ("cei_every", isinstance(self.cei_every, int) and self.cei_every >= 0, "an integer >= 0"),
            ("cei_share", self.cei_share is None or (isinstance(self.cei_share, (int, float))
                                                     and 0.0 <= self.cei_share <= 1.0), "a share in [0, 1]"),
            ("arrivals", self.arrivals in ("even", "poisson"), "'even' or 'poisson'"),
        ]
        for name, ok, expected in checks:
            if not ok:
                raise ValueError(f"{name}: expected {expected}, got {getattr(self, name)!r}")
        unknown = set(dict(self.cei)) - {"max_others", "take_over_y_m", "perception_range_m", "seed",
                                         "merge_params", "through_params", "behaviour"}
        if unknown:
            raise ValueError(f"cei: unknown option(s) {sorted(unknown)} (expected max_others, take_over_y_m, "
                             "perception_range_m, behaviour)")
        behaviour = dict(self.cei).get("behaviour", "traffic")
        if behaviour not in BEHAVIOURS:
            raise ValueError(f"cei.behaviour: expected one of {', '.join(BEHAVIOURS)}, got {behaviour!r}")


RUN_KEYS = ("seed", "network", "duration_s", "warmup_s", "lane_change_model", "flows", "vtype", "cei", "routes")
"""The keys of one traffic run (``cei-sumo traffic FILE``, :func:`cei_sumo.runs.traffic.load_traffic`)."""


def _a_number(key: str, v: Any) -> Any:
    """``v`` as written (an integer flow stays one in the summary), once checked to be a number."""
    _number(key, v)
    return v


FLOW_PARSERS = {"through_veh_per_h": _a_number, "ramp_veh_per_h": _a_number,
                "cei_every": lambda k, v: _integer(k, v, 0), "cei_share": _a_number, "arrivals": _string}
"""Type check of each ``[flows]`` key (ranges: :meth:`TrafficConfig.validate`)."""
FLOW_KEYS = tuple(FLOW_PARSERS)
CEI_KEYS = ("max_others", "take_over_y_m", "perception_range_m", "behaviour", "merge", "through")
ROUTE_KEYS = ("through", "ramp")
_FIELD_KEY = {"through_veh_per_h": "flows.through_veh_per_h", "ramp_veh_per_h": "flows.ramp_veh_per_h",
              "cei_every": "flows.cei_every", "cei_share": "flows.cei_share", "arrivals": "flows.arrivals"}


def _thaw(value: Any) -> Any:
    if isinstance(value, tuple) and value and all(isinstance(x, tuple) and len(x) == 2 and isinstance(x[0], str)
                                                  for x in value):
        return {k: _thaw(v) for k, v in value}
    return list(value) if isinstance(value, tuple) else value


def _freeze(table: dict) -> tuple:
    return tuple(sorted((k, _freeze(v) if isinstance(v, dict) else v) for k, v in table.items()))


def _driver_overrides(key: str, table: Any) -> tuple:
    table = _table(key, table)
    if "is_merging" in table:
        raise _Bad(f"{key}.is_merging", "cannot be overridden here (given by the role)")
    _check_driver_table(key, table)
    return _freeze(table)


def traffic_config(data: dict, base_dir: Path) -> tuple[TrafficConfig, str]:
    """One traffic run's table (:data:`RUN_KEYS`: a study's cell, or a ``cei-sumo traffic`` file)
    -> a validated :class:`TrafficConfig` and the network's name; raises ``_Bad``."""
    from ..resources import network_path
    from ..control.baseline import validate_vtype

    _known("", data, RUN_KEYS)
    kw: dict = {"seed": _integer("seed", data.get("seed", 0), 0)}
    for k in ("duration_s", "warmup_s"):
        if k in data:
            kw[k] = _number(k, data[k])  # ranges: TrafficConfig.validate
    if "lane_change_model" in data:
        kw["lane_change_model"] = _string("lane_change_model", data["lane_change_model"])
    name = _string("network", data.get("network", "onramp"))
    path = network_path(name, base_dir)
    if not path.is_file():
        raise _Bad("network", f"no such file: {path}")
    kw["network"] = str(path)
    flows = _table("flows", data.get("flows", {}))
    _known("flows", flows, FLOW_KEYS)
    if "cei_every" in flows and "cei_share" in flows:
        raise _Bad("flows.cei_share", f"give flows.cei_every or flows.cei_share, not both, got {flows['cei_share']!r}")
    for k, parse in FLOW_PARSERS.items():
        if k in flows:
            kw[k] = parse(f"flows.{k}", flows[k])
    routes = _table("routes", data.get("routes", {}))
    _known("routes", routes, ROUTE_KEYS)
    for role in ROUTE_KEYS:
        if role in routes:
            edges = routes[role]
            if not isinstance(edges, list) or not edges or not all(isinstance(e, str) for e in edges):
                raise _Bad(f"routes.{role}", f"expected a list of edge ids, got {edges!r}")
            kw[f"{role}_route"] = tuple(edges)
    vtype = _table("vtype", data.get("vtype", {"sigma": 0.5}))
    try:
        validate_vtype(vtype, "vtype")
    except ValueError as exc:
        k, _, msg = str(exc).partition(": ")
        raise _Bad(k, msg) from None
    kw["vtype"] = _freeze(vtype)
    cei = dict(_table("cei", data.get("cei", {})))
    _known("cei", cei, CEI_KEYS)
    for role in ("merge", "through"):
        if role in cei:
            cei[f"{role}_params"] = _driver_overrides(f"cei.{role}", cei.pop(role))
    kw["cei"] = tuple(sorted(cei.items()))
    config = TrafficConfig(**kw)
    try:
        config.validate()
    except ValueError as exc:
        k, _, msg = str(exc).partition(": ")
        raise _Bad(_FIELD_KEY.get(k, k), msg) from None
    return config, name


def load_traffic(path: str | Path) -> TrafficConfig:
    """Parse a traffic scenario file (module docstring); relative networks are relative to it.

    The keys are validated as a traffic study's cell is (:func:`traffic_config`);
    a bad one raises ``ValueError("<file>: <key>: <what was expected>, got <value>")``.
    """
    path = Path(path)
    try:
        return traffic_config(tomllib.loads(path.read_text()), path.parent)[0]
    except _Bad as exc:
        raise ValueError(f"{path}: {exc}") from None
