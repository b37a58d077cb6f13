"""One run: a run configuration and a seed → SUMO + two drivers → trace and outcome.

Initial conditions are the paper's (SPEC section 7): the merging vehicle's centre
``merge_distance_to_end_m`` (130 m) before the end of the merge lane; the through vehicle
behind it with a bumper-to-bumper gap of ``gap_m`` at ``through_speed_mps`` (27.8 m/s);
the merging vehicle ``dv_kmh`` slower; both at a lateral offset drawn from
``U(-lateral_jitter_m, +lateral_jitter_m)`` around their lane centre. The run stops when
the first vehicle's centre reaches the end of the through road, on a collision (our own
oriented-rectangle check), or after ``max_time_s``.

Randomness: one ``numpy.random.SeedSequence(seed)`` is spawned into independent streams
(lateral jitter, and one per driver), so a run is reproducible from its seed alone. SUMO
itself gets ``seed mod 2**31`` (its ``--seed`` is a 32-bit integer).

Controllers per role: ``cei`` (the CEI driver), ``keep-lane`` (hold speed and lane, optionally a
scripted lane change), or a SUMO baseline ``sumo:LC2013`` / ``sumo:SL2015``: that vehicle is an
ordinary SUMO vehicle, driven by SUMO and read back each step (:mod:`cei_sumo.control.baseline`).
A SUMO vehicle leaves the network when its front reaches the end of the road; the run then ends
(``end_reason = "end_of_road"``).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .. import __version__
from ..control.controller import ControlledVehicle, PairController
from .metrics import json_value, outcome, ttc_series_after_crossing
from ..model.geometry import vehicles_collide
from ..model.keep_lane import KeepLaneDriver
from ..params import DESIRED_SPEED_MPS, STEP_S, DriverParams, override, thaw
from ..control import baseline
from ..sumo.bridge import SumoBridge
from ..sumo.network import MergeFrame, default_network, read_merge_network

CONTROLLERS = ("cei", "keep-lane", *baseline.LANE_CHANGE_MODELS)
ROLES = ("merge", "through")


@dataclass(frozen=True)
class RunConfig:
    """Everything that defines one run. Frozen and hashable; units in the names."""

    gap_m: float = 30.0
    """Initial bumper-to-bumper gap, through vehicle behind the merging vehicle, m."""
    dv_kmh: float = 30.0
    """How much slower the merging vehicle starts than the through vehicle, km/h."""
    seed: int = 0
    rho_merge: float = 0.625
    """Risk threshold of the merging driver."""
    rho_through: float = 0.65
    """Risk threshold of the through driver."""
    network: str | None = None
    """Path of a ``.net.xml`` with a merge lane; ``None`` = the packaged merge network."""
    step_s: float = STEP_S
    merge_distance_to_end_m: float = 130.0
    """Merging vehicle's centre: this far before the end of the merge lane, m."""
    through_speed_mps: float = DESIRED_SPEED_MPS
    lateral_jitter_m: float = 0.1
    """Half-width of the uniform lateral start offset around the lane centre, m."""
    merge_controller: str = "cei"
    through_controller: str = "cei"
    scripted_lane_change_y_m: float | None = None
    """For a ``keep-lane`` merging vehicle: change into the through lane from this ``y`` on."""
    merge_params: tuple = ()
    """CEI parameter overrides of the merging driver, as ``((name, value), …)`` (nested
    dataclass fields as dicts), applied to :class:`~cei_sumo.params.DriverParams`."""
    through_params: tuple = ()
    max_time_s: float = 60.0
    gui: bool = False
    backend: str = "libsumo"
    merge_lateral_jitter_m: float | None = None
    """Lateral jitter of the merging vehicle only; ``None`` = ``lateral_jitter_m``."""
    through_lateral_jitter_m: float | None = None
    """Lateral jitter of the through vehicle only; ``None`` = ``lateral_jitter_m``."""
    merge_vtype: tuple = ()
    """SUMO vType attribute overrides of a ``sumo:*`` merging vehicle, ``((name, value), …)``."""
    through_vtype: tuple = ()
    sumo_lanechange_duration_s: float = baseline.LANECHANGE_DURATION_S
    """``--lanechange.duration`` of runs with a ``sumo:LC2013`` vehicle (0 = SUMO's instant change), s."""
    sumo_lateral_resolution_m: float = baseline.LATERAL_RESOLUTION_M
    """``--lateral-resolution`` of runs with a ``sumo:SL2015`` vehicle, m."""

    def controller(self, role: str) -> str:
        return self.merge_controller if role == "merge" else self.through_controller

    def jitter_m(self, role: str) -> float:
        """Half-width of the lateral start offset of one role, m."""
        own = self.merge_lateral_jitter_m if role == "merge" else self.through_lateral_jitter_m
        return self.lateral_jitter_m if own is None else own

    def lane_change_models(self) -> set[str]:
        """SUMO lane-change models of the baseline vehicles of this run."""
        return {m for m in (baseline.lane_change_model(self.controller(r)) for r in ROLES) if m}

    def validate(self) -> None:
        """Raise ``ValueError`` naming the field and the bad value."""
        checks = [
            ("seed", isinstance(self.seed, int) and self.seed >= 0, "an integer >= 0"),
            ("gap_m", self.gap_m >= 0 and math.isfinite(self.gap_m), "a gap >= 0 m"),
            ("dv_kmh", math.isfinite(self.dv_kmh) and self.dv_kmh < self.through_speed_mps * 3.6,
             "a speed difference below the through vehicle's speed"),
            ("rho_merge", 0 < self.rho_merge <= 1, "a risk threshold in (0, 1]"),
            ("rho_through", 0 < self.rho_through <= 1, "a risk threshold in (0, 1]"),
            ("step_s", 0 < self.step_s <= 0.1, "a step in (0, 0.1] s"),
            ("merge_distance_to_end_m", self.merge_distance_to_end_m > 0, "a distance > 0 m"),
            ("through_speed_mps", self.through_speed_mps > 0, "a speed > 0 m/s"),
            ("lateral_jitter_m", 0 <= self.lateral_jitter_m < 1.0, "a jitter in [0, 1) m"),
            ("max_time_s", self.max_time_s > 0, "a duration > 0 s"),
            ("merge_controller", self.merge_controller in CONTROLLERS, f"one of {CONTROLLERS}"),
            ("through_controller", self.through_controller in CONTROLLERS, f"one of {CONTROLLERS}"),
            ("merge_lateral_jitter_m", 0 <= self.jitter_m("merge") < 1.0, "a jitter in [0, 1) m"),
            ("through_lateral_jitter_m", 0 <= self.jitter_m("through") < 1.0, "a jitter in [0, 1) m"),
            ("sumo_lanechange_duration_s", self.sumo_lanechange_duration_s >= 0, "a duration >= 0 s"),
            ("sumo_lateral_resolution_m", self.sumo_lateral_resolution_m > 0, "a resolution > 0 m"),
        ]
        for name, ok, expected in checks:
            if not ok:
                raise ValueError(f"{name}: expected {expected}, got {getattr(self, name)!r}")
        for role in ROLES:
            self.driver_params(role)  # unknown/ill-typed overrides raise here
            baseline.validate_vtype(dict(getattr(self, f"{role}_vtype")), where=f"{role}_vtype")
        try:
            baseline.sumo_options(self.lane_change_models())
        except ValueError as exc:
            raise ValueError(f"through_controller: {str(exc).partition(': ')[2]}") from None

    def driver_params(self, role: str) -> DriverParams:
        """The :class:`DriverParams` of one role, overrides applied."""
        base = DriverParams(
            rho=self.rho_merge if role == "merge" else self.rho_through,
            is_merging=role == "merge",
            desired_speed_mps=self.through_speed_mps,
        )
        return override(base, thaw(self.merge_params if role == "merge" else self.through_params),
                        where=f"{role}_params")


@dataclass
class RunResult:
    """A finished run: its trace (long table), summary (parameters + outcome) and the TTC series
    after its lane crossing (:func:`cei_sumo.runs.metrics.ttc_series_after_crossing`; a batch stores it)."""

    trace: pd.DataFrame
    summary: dict = field(default_factory=dict)
    ttc: pd.DataFrame | None = None

    def write(self, out_dir: str | os.PathLike) -> None:
        """Write ``trace.parquet`` and ``summary.json`` atomically into ``out_dir``."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        write_parquet_atomic(self.trace, out / "trace.parquet")
        tmp = out / f".summary.json.{os.getpid()}.tmp"
        tmp.write_text(json.dumps(_nan_to_none(self.summary), indent=2, default=_json_default,
                                  allow_nan=False) + "\n")
        os.replace(tmp, out / "summary.json")


def write_parquet_atomic(df: pd.DataFrame, path: Path) -> None:
    """Write a DataFrame to Parquet via a temporary file and an atomic rename."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    df.to_parquet(tmp, index=False)
    os.replace(tmp, path)


def _nan_to_none(value, key: str | None = None):
    """JSON has no NaN: missing outcomes (e.g. no crossing) are written as null; the infinite
    values of :data:`cei_sumo.runs.metrics.INFINITE_FIELDS` as ``"inf"`` (:func:`cei_sumo.runs.metrics.json_value`)."""
    if isinstance(value, dict):
        return {k: _nan_to_none(v, k) for k, v in value.items()}
    return json_value(key, value)


def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.bool_):
        return bool(value)
    raise TypeError(f"not JSON serialisable: {value!r}")


def initial_states(config: RunConfig, frame: MergeFrame, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """The paper's initial conditions (SPEC section 7), merge frame, vehicle centres."""
    length = DriverParams().vehicle.length_m
    y_merge = frame.merge_lane_length_m - config.merge_distance_to_end_m
    y_through = y_merge - config.gap_m - length
    v_through = config.through_speed_mps
    v_merge = v_through - config.dv_kmh / 3.6
    half = np.array([config.jitter_m("merge"), config.jitter_m("through")])
    jitter = rng.uniform(-half, half, size=2)
    heading = math.pi / 2
    return {
        "merge": np.array([frame.lane_width_m + jitter[0], y_merge, heading, v_merge]),
        "through": np.array([0.0 + jitter[1], y_through, heading, v_through]),
    }


def make_driver(role: str, config: RunConfig, params: DriverParams, rng: np.random.Generator,
                other_initial_speed_mps: float):
    """The driver of one role, by the configured controller name."""
    controller = config.controller(role)
    if baseline.lane_change_model(controller):
        return baseline.SumoDriven(baseline.lane_change_model(controller))
    lane_x = params.track.lane_width_m if role == "merge" else 0.0
    if controller == "keep-lane":
        change_at = config.scripted_lane_change_y_m if role == "merge" else None
        return KeepLaneDriver(lane_x, params.vehicle, params.pure_pursuit, change_at_y_m=change_at)
    from ..model.driver import CEIDriver

    return CEIDriver(params, rng, other_initial_speed_mps=other_initial_speed_mps, step_s=config.step_s)


def _trace_row(t: float, role: str, cv: ControlledVehicle, sumo_state, params: DriverParams) -> dict:
    x, y, heading, speed = cv.state
    inputs = cv.inputs
    if getattr(cv.driver, "sumo_driven", False):
        inputs = np.full(3, np.nan)  # SUMO drives it: no inputs of ours
        accel = cv.accel_mps2  # SUMO's, of the step that ended now (shifted by _accel_of_the_step)
    else:
        accel = params.vehicle.max_accel_mps2 * inputs[0] - params.vehicle.max_decel_mps2 * inputs[1]
    row = {
        "t": t,
        "vehicle": role,
        "x": x,
        "y": y,
        "heading": heading,
        "speed": speed,
        "accel": accel,
        "steer": inputs[2] * params.vehicle.max_steer_rad,
        "lane": "merge" if x >= params.track.lane_width_m / 2 else "through",
        "u_accel": inputs[0],
        "u_brake": inputs[1],
        "u_steer": inputs[2],
        "sumo_x": sumo_state.x_m if sumo_state else math.nan,
        "sumo_y": sumo_state.y_m if sumo_state else math.nan,
        "sumo_heading": sumo_state.heading_rad if sumo_state else math.nan,
        "sumo_lane": sumo_state.lane_index if sumo_state else -1,
    }
    trace = getattr(cv.driver, "trace", None)
    if trace is not None:
        row.update(trace())
    return row


def run(config: RunConfig, frame: MergeFrame | None = None, view=None, replan_logs: dict | None = None) -> RunResult:
    """Run one merge in SUMO and return its trace and summary.

    ``replan_logs``: a dict that receives, per CEI role, the list of the driver's recorded
    replans (:attr:`.driver.CEIDriver.replan_log`; for the optimality benchmark). Recording
    does not change the run.

    ``view`` (:class:`~cei_sumo.sumo.view.ViewOptions`, with ``config.gui``): the sumo-gui view
    follows the pair and shows the drivers' plans, beliefs and risk (:mod:`cei_sumo.sumo.view`);
    it only reads the drivers, so the run is the same.
    """
    config.validate()
    wall0 = time.perf_counter()
    frame = frame or read_merge_network(config.network or default_network())
    seeds = np.random.SeedSequence(config.seed).spawn(3)
    rng_jitter, rng_merge, rng_through = (np.random.default_rng(s) for s in seeds)
    states = initial_states(config, frame, rng_jitter)
    params = {role: config.driver_params(role) for role in ROLES}
    track = frame.track()
    params = {role: override(p, {"track": {"lane_width_m": track.lane_width_m,
                                            "merge_lane_length_m": track.merge_lane_length_m,
                                            "road_length_m": track.road_length_m}})
              for role, p in params.items()}
    drivers = {
        "merge": make_driver("merge", config, params["merge"], rng_merge, states["through"][3]),
        "through": make_driver("through", config, params["through"], rng_through, states["merge"][3]),
    }
    if replan_logs is not None:
        for role, driver in drivers.items():
            if hasattr(driver, "replan_log"):
                driver.replan_log = replan_logs.setdefault(role, [])
    vehicles = {role: ControlledVehicle(role, drivers[role], states[role], params[role].vehicle) for role in ROLES}
    with tempfile.TemporaryDirectory(prefix="cei-sumo-run-") as tmp:
        return _simulate(config, frame, params, drivers, vehicles, Path(tmp), wall0,
                         view if config.gui else None)


def _baseline_setup(config: RunConfig, frame: MergeFrame, params: dict, vehicles: dict,
                    tmp: Path) -> tuple[list[str], list[str], list[str]]:
    """The SUMO-driven roles, and the SUMO options and route file they need."""
    roles, types, departures = [], [], []
    for role in ROLES:
        model = baseline.lane_change_model(config.controller(role))
        if model:
            roles.append(role)
            type_id = f"baseline_{role}"
            types.append(baseline.vtype_xml(type_id, model, params[role].vehicle, params[role].desired_speed_mps,
                                            dict(getattr(config, f"{role}_vtype"))))
            departures.append(baseline.vehicle_xml(role, type_id, "baseline_route", vehicles[role].state, frame,
                                                   model, params[role].vehicle.length_m))
    if not roles:
        return roles, [], []
    options = baseline.sumo_options(config.lane_change_models(), config.sumo_lanechange_duration_s,
                                    config.sumo_lateral_resolution_m)
    routes = baseline.write_routes(tmp / "baseline.rou.xml", "baseline_route", frame.route_edges, types + departures)
    return roles, options, [str(routes)]


def _simulate(config: RunConfig, frame: MergeFrame, params: dict, drivers: dict, vehicles: dict,
              tmp: Path, wall0: float, view=None) -> RunResult:
    sumo_types, extra_args, route_files = _baseline_setup(config, frame, params, vehicles, tmp)
    extra_args = extra_args + (view.sumo_args() if view is not None else [])
    bridge = SumoBridge(frame, backend=config.backend, gui=config.gui, step_s=config.step_s,
                        seed=config.seed % 2**31, extra_args=extra_args, route_files=route_files)
    rows: list[dict] = []
    end_reason = "max_time"
    collision = False
    sumo_collisions = 0
    max_sumo_error = 0.0
    n_steps = int(round(config.max_time_s / config.step_s))
    with bridge:
        if sumo_types:
            pair = baseline.BaselinePair(bridge, vehicles["merge"], vehicles["through"], sumo_types)
        else:
            pair = PairController(bridge, vehicles["merge"], vehicles["through"])
        pair.insert()
        bridge.step()
        watch = _open_view(bridge, frame, view, params["merge"].vehicle)
        for k in range(n_steps + 1):
            t = k * config.step_s
            seen = {}
            for role, cv in zip(ROLES, pair.vehicles):
                if pair.in_sumo(cv):
                    seen[role] = bridge.read(role)
            if sumo_types:
                pair.sync(seen)  # SUMO-driven vehicles: their state is what SUMO reports
            for role, cv in zip(ROLES, pair.vehicles):
                if role in seen:
                    err = math.hypot(seen[role].x_m - cv.state[0], seen[role].y_m - cv.state[1])
                    max_sumo_error = max(max_sumo_error, err)
            sumo_collisions += len(bridge.sumo_collisions())
            length, width = params["merge"].vehicle.length_m, params["merge"].vehicle.width_m
            collision = vehicles_collide(pair.merging.state, pair.through.state, length, width)
            done = collision or max(cv.state[1] for cv in pair.vehicles) >= frame.road_length_m
            done = done or bool(sumo_types and pair.arrived())
            if not done and k < n_steps:
                pair.decide()
            else:
                for cv in pair.vehicles:
                    cv.inputs = np.zeros(3)
            for role, cv in zip(ROLES, pair.vehicles):
                rows.append(_trace_row(t, role, cv, seen.get(role), params[role]))
            if done:
                end_reason = "collision" if collision else "end_of_road"
                break
            pair.advance()
            if watch is not None:
                shown = [(role, role, cv.state, cv.driver) for role, cv in zip(ROLES, pair.vehicles) if pair.in_sumo(cv)]
                watch.show(k, shown, record=len(shown) == len(ROLES))
            bridge.step()
        if watch is not None:
            watch.close()
    trace = _accel_of_the_step(pd.DataFrame(rows), sumo_types)
    summary = {
        "version": __version__,
        "config": _config_dict(config, frame),
        "end_reason": end_reason,
        "collision": bool(collision),
        "sumo_collisions": int(sumo_collisions),
        "duration_s": float(trace["t"].max()),
        "steps": int(trace["t"].nunique()),
        "max_sumo_position_error_m": float(max_sumo_error),
        "wall_time_s": time.perf_counter() - wall0,
    }
    summary.update(outcome(trace, params["merge"].track, params["merge"].vehicle))
    ttc = ttc_series_after_crossing(trace, params["merge"].track, params["merge"].vehicle)
    for role, driver in drivers.items():
        stats = getattr(driver, "summary", None)
        if stats is not None:
            summary.update({f"{role}_{k}": v for k, v in stats().items()})
    return RunResult(trace=trace, summary=summary, ttc=ttc)


def _open_view(bridge: SumoBridge, frame: MergeFrame, view, vehicle):
    """The sumo-gui view of a run (``None`` without one)."""
    if view is None:
        return None
    from ..sumo.view import MergeView

    return MergeView(bridge.api, frame, view, vehicle)


def _accel_of_the_step(trace: pd.DataFrame, sumo_roles) -> pd.DataFrame:
    """Give SUMO-driven rows the same ``accel`` as model-driven ones: that of the coming step.

    A model-driven row at ``t_k`` holds the acceleration commanded for ``[t_k, t_k+1]``, i.e.
    ``(v_k+1 - v_k) / dt``. SUMO's ``getAcceleration`` read at ``t_k`` is that of the step that
    ended at ``t_k`` (getters lag by one step, SPEC section 9), so a SUMO-driven row takes the value
    read at the next row; its last row gets 0, like a model-driven row after the run's end.
    (The drivers' *observations* use the lagging value for every vehicle alike: a CEI vehicle's
    ``accel_mps2`` is also that of the step that ended at ``t_k``.)
    """
    for role in sumo_roles:
        rows = trace.index[trace["vehicle"] == role]
        trace.loc[rows, "accel"] = np.append(trace.loc[rows, "accel"].to_numpy()[1:], 0.0)
    return trace


def _config_dict(config: RunConfig, frame: MergeFrame) -> dict:
    d = asdict(config)
    d["network"] = str(frame.net_file)
    d["merge_params"] = dict(config.merge_params)
    d["through_params"] = dict(config.through_params)
    d["merge_vtype"] = dict(config.merge_vtype)
    d["through_vtype"] = dict(config.through_vtype)
    return d


def describe(summary: dict) -> str:
    """One readable line of a run's outcome."""
    c = summary["config"]
    head = f"gap {c['gap_m']:g} m, dv {c['dv_kmh']:g} km/h, seed {c['seed']}"
    if (c["merge_controller"], c["through_controller"]) != ("cei", "cei"):
        head += f", {c['merge_controller']} merging / {c['through_controller']} through"
    head += ": "
    if summary["collision"]:
        what = f"COLLISION at t = {summary['duration_s']:.2f} s"
    elif summary.get("merged"):
        side = "ahead of" if summary["merged_first"] else "behind"
        what = (f"merged {side} the through vehicle at y = {summary['y_at_crossing_m']:.1f} m, "
                f"headway {summary['headway_at_crossing_m']:+.1f} m")
    else:
        what = "no merge"
    return (f"{head}{what}; {summary['duration_s']:.2f} s simulated in {summary['wall_time_s']:.2f} s wall "
            f"(end: {summary['end_reason']}, max SUMO/model position difference "
            f"{summary['max_sumo_position_error_m'] * 100:.2f} cm)")
