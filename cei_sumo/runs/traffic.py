"""Background traffic: SUMO-driven through and ramp flows with CEI-driven merging vehicles.

``cei-sumo traffic scenarios/traffic.toml --out results/traffic [--no-cei] [--gui]``, or a user's
own SUMO scenario as it is: ``cei-sumo traffic --sumocfg FILE --cei-vtype T [--cei-share F]
[--seed N] --out DIR`` (:func:`run_sumocfg`, :mod:`.sumocfg`).

A traffic scenario (TOML; every key optional, defaults below) says::

    network = "../networks/onramp/onramp.net.xml"  # relative to the scenario file
    duration_s = 330.0        # simulated time
    warmup_s = 30.0           # flow metrics count vehicles entering the merge area after this
    seed = 0
    lane_change_model = "LC2013"   # SUMO's model of every SUMO-driven vehicle ("SL2015")
    [flows]
    through_veh_per_h = 1800  # on the through road, evenly spaced
    ramp_veh_per_h = 600      # on the ramp, evenly spaced
    cei_every = 10            # every n-th ramp vehicle has vType "cei" (0: none)
    cei_share = 0.5           # or: a seeded share of the ramp vehicles (instead of cei_every)
    arrivals = "even"         # or "poisson": seeded exponential headways (same for every share)
    [vtype]                   # SUMO vType attributes of all vehicles (cei ones keep 4.4 x 1.8 m)
    sigma = 0.5
    [cei]                     # CEIPlugin options: max_others, take_over_y_m, perception_range_m

The ramp vehicles of vType ``cei`` are driven by :class:`~cei_sumo.control.plugin.CEIPlugin`
(attached as a step listener, exactly as a user would); with ``--no-cei`` the same vehicles
are left to SUMO's ``lane_change_model``, so the two runs compare CEI merging with SUMO's at
the traffic level. Everything is deterministic for a seed (evenly spaced departures, SUMO's
``--seed``, the plugin's seeded drivers).

Near misses: per merge ``leader_gap_m`` / ``follower_gap_m`` (bumper to bumper at the crossing)
and ``ttc_min_after_crossing_s`` (3 s after it); in the summary their minima and ``near_misses``
(:func:`cei_sumo.control.records.is_near_miss`: a gap below 5 m or a TTC below 1.5 s).

The summary (``summary.json``) holds per merge the plugin's :class:`~cei_sumo.control.plugin.MergeRecord`
(``merges.parquet``, one row per CEI vehicle) and the flow over the merge area, the merge edge
from ``y = 0`` to the end of the merge lane (``l_ml`` m), for vehicles entering it after the
warm-up and leaving it before the end:

- ``throughput_veh_per_h``: vehicles leaving the merge area per hour (after the warm-up);
- ``mean_speed_mps``: space-mean speed, ``n l_ml / sum(travel times)``;
- ``mean_delay_s``: mean travel time minus ``l_ml / v_ref``, ``v_ref`` = the desired speed
  (27.8 m/s): the time lost against crossing the merge area at 100 km/h;
- the same per class, by where a vehicle enters the merge edge (``ramp_``: in the merge lane,
  ``through_``: in any other lane; not by its id), and with ``--sumocfg`` per merge area
  (``areas``); SUMO's collisions and teleports, and the
  run's speed: ``steps_per_s``, ``real_time_factor`` (planner build time excluded, reported
  as ``planner_build_s``).
"""

from __future__ import annotations

import contextlib
import json
import math
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..params import DESIRED_SPEED_MPS, STEP_S
from ..params import thaw as _thaw
from ..control import baseline
from ..sumo.bridge import SumoBridge
from ..control.records import is_near_miss
from ..sumo.network import read_merge_network
from .traffic_file import TrafficConfig, load_traffic  # noqa: F401

def _departures(rate_veh_per_h: float, duration_s: float, offset_s: float, arrivals: str = "even",
                seed: int = 0, stream: int = 0) -> np.ndarray:
    """Departure times, s: evenly spaced from ``offset_s``, or Poisson (exponential headways of
    mean ``3600 / rate`` from the generator ``(seed, stream)``, rounded to 0.01 s)."""
    if rate_veh_per_h <= 0:
        return np.zeros(0)
    if arrivals == "even":
        return np.arange(offset_s, duration_s, 3600.0 / rate_veh_per_h)
    rng = np.random.default_rng([int(seed) % 2**32, stream])
    mean = 3600.0 / rate_veh_per_h
    t = offset_s + np.cumsum(rng.exponential(mean, size=int(duration_s / mean * 2 + 50)))
    return np.round(t[t < duration_s], 2)


def write_routes(config: TrafficConfig, path: Path) -> tuple[Path, int]:
    """The route file: two vTypes (``car``, ``cei``) and evenly spaced vehicles, sorted by depart."""
    vt = baseline.validate_vtype(dict(config.vtype), where="vtype")
    common = {"laneChangeModel": config.lane_change_model, **vt}
    attrs = lambda d: " ".join(f'{k}="{v}"' for k, v in d.items())  # noqa: E731
    car = {"id": "car", "length": 4.4, "width": 1.8, **common}
    # the CEI model's geometry and limits, and SUMO's desired speed = the model's (so that SUMO's
    # car following neither brakes nor accelerates away from it at the hand-back)
    cei = {"id": "cei", **common, "length": 4.4, "width": 1.8, "accel": 1.5, "decel": 6.0, "color": "255,140,0",
           "speedFactor": 1.0, "maxSpeed": DESIRED_SPEED_MPS}
    from ..control.selection import chosen

    through = _departures(config.through_veh_per_h, config.duration_s, 0.0, config.arrivals, config.seed, 0)
    events = [(t, f'<vehicle id="through.{i}" type="car" route="through" depart="{t:.2f}" departLane="best" '
                  'departSpeed="max"/>') for i, t in enumerate(through)]
    n_cei = 0
    for i, t in enumerate(_departures(config.ramp_veh_per_h, config.duration_s, 1.0, config.arrivals, config.seed, 1)):
        if config.cei_share is not None:
            is_cei = chosen(f"ramp.{i}", config.cei_share, config.seed)
        else:
            is_cei = config.cei_every > 0 and i % config.cei_every == config.cei_every - 1
        n_cei += is_cei
        kind = "cei" if is_cei else "car"
        events.append((t, f'<vehicle id="ramp.{i}{".cei" if is_cei else ""}" type="{kind}" route="ramp" '
                          f'depart="{t:.2f}" departSpeed="max"/>'))
    events.sort(key=lambda e: e[0])
    text = ["<routes>", f"    <vType {attrs(car)}/>", f"    <vType {attrs(cei)}/>",
            f'    <route id="through" edges="{" ".join(config.through_route)}"/>',
            f'    <route id="ramp" edges="{" ".join(config.ramp_route)}"/>',
            *("    " + e for _, e in events), "</routes>"]
    path.write_text("\n".join(text) + "\n")
    return path, n_cei


@dataclass
class FlowCounter:
    """Entry and exit times of vehicles on the merge edge (the merge area), and where each
    entered: ``ramp`` (in the merge lane, SUMO lane index 0) or ``through`` (any other lane)."""

    edge_id: str
    entered: dict = field(default_factory=dict)
    left: dict = field(default_factory=dict)
    entry: dict = field(default_factory=dict)
    _present: set = field(default_factory=set)

    def update(self, api, t: float) -> None:
        now = set(api.edge.getLastStepVehicleIDs(self.edge_id))
        for vid in now - self._present:
            self.entered.setdefault(vid, t)
            self.entry.setdefault(vid, "ramp" if api.vehicle.getLaneIndex(vid) == 0 else "through")
        for vid in self._present - now:
            self.left.setdefault(vid, t)
        self._present = now

    def metrics(self, length_m: float, warmup_s: float, end_s: float, v_ref: float) -> dict:
        out = {}
        done = {v: (self.entered[v], self.left[v]) for v in self.left if v in self.entered and self.entered[v] >= warmup_s}
        span_h = (end_s - warmup_s) / 3600.0
        for cls, pred in (("", lambda v: True), ("through_", lambda v: self.entry.get(v) == "through"),
                          ("ramp_", lambda v: self.entry.get(v) == "ramp")):
            tt = np.array([b - a for v, (a, b) in done.items() if pred(v)])
            out[f"{cls}vehicles"] = int(tt.size)
            out[f"{cls}throughput_veh_per_h"] = float(sum(1 for v in self.left if pred(v) and self.left[v] >= warmup_s) / span_h)
            out[f"{cls}mean_speed_mps"] = float(tt.size * length_m / tt.sum()) if tt.size else math.nan
            out[f"{cls}mean_delay_s"] = float((tt - length_m / v_ref).mean()) if tt.size else math.nan
        return out


def run_traffic(config: TrafficConfig, out_dir: str | Path | None = None, use_cei: bool = True,
                gui: bool = False) -> dict:
    """Run one traffic scenario; returns (and with ``out_dir`` writes) its summary."""
    config.validate()
    frame = read_merge_network(config.network)
    out = Path(out_dir) if out_dir is not None else None
    # the route file must outlive SUMO, which reads it while it runs; without out_dir it lives
    # in a temporary directory removed afterwards
    with contextlib.ExitStack() as stack:
        work = out or Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="cei-traffic-")))
        work.mkdir(parents=True, exist_ok=True)
        routes, n_cei = write_routes(config, work / "traffic.rou.xml")
        bridge = SumoBridge(frame, gui=gui, step_s=config.step_s, seed=config.seed % 2**31, route_files=[str(routes)],
                            extra_args=["--collision.mingap-factor", "0",  # a collision = an overlap
                                        "--end", repr(config.duration_s),
                                        *baseline.sumo_options({config.lane_change_model})])
        bridge.start()
        api = bridge.api
        plugin, build_s = None, 0.0
        try:
            if use_cei and n_cei:
                from ..control.plugin import CEIPlugin

                opts = dict(config.cei)
                for role in ("merge_params", "through_params"):  # CEI drivers' parameters (frozen tables)
                    if role in opts:
                        opts[role] = _thaw(opts[role])
                opts.setdefault("show", gui)  # sumo-gui: draw the CEI drivers' plans, beliefs and risk
                t0 = time.perf_counter()
                plugin = CEIPlugin(vtypes=["cei"], seed=opts.pop("seed", config.seed), **opts).attach(api, listen=True)
                build_s = time.perf_counter() - t0
            counter = FlowCounter(frame.merge_edge_id)
            n_steps = int(round(config.duration_s / config.step_s))
            stepped = _step(api, [counter], lambda steps: steps < n_steps)
            if plugin is not None:
                plugin.detach()
        finally:
            bridge.close()
    summary = {
        "config": {k: (dict(v) if k in ("vtype", "cei") else v) for k, v in config.__dict__.items()},
        "cei": bool(use_cei and n_cei),
        "cei_vehicles": n_cei,
        **stepped.summary(counter, frame.merge_lane_length_m, config.duration_s, build_s),
    }
    summary.update(counter.metrics(frame.merge_lane_length_m, config.warmup_s, config.duration_s, DESIRED_SPEED_MPS))
    merges = _merge_summary(summary, plugin)
    if out is not None:
        (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
        merges.to_parquet(out / "merges.parquet", index=False)
    return summary | {"merge_rows": merges}


@dataclass(frozen=True)
class _Stepped:
    """What :func:`_step` saw of SUMO over a run."""

    steps: int
    wall_s: float
    departed: int
    collision_pairs: dict
    """``(collider, victim) -> time (s)`` of SUMO's first report of each pair."""
    teleports: int
    cpu_s: float = math.nan
    """CPU time of the stepping loop (SUMO, the plugin as its step listener, the counters), s."""

    def summary(self, counter: "FlowCounter", area_length_m: float, simulated_s: float, build_s: float) -> dict:
        """The summary entries of a traffic run about SUMO and speed (``counter``: the first area's)."""
        wall = self.wall_s
        return {
            "vehicles_inserted": int(self.departed),
            "vehicles_in_merge_area": len(counter.entered),
            "steps": self.steps,
            "wall_s": wall,
            "steps_per_s": self.steps / wall if wall > 0 else math.nan,
            "real_time_factor": simulated_s / wall if wall > 0 else math.nan,
            "planner_build_s": build_s,
            "sumo_collisions": len(self.collision_pairs),
            "sumo_collision_pairs": [f"{a}/{b}@{t}" for (a, b), t in self.collision_pairs.items()],
            "teleports": int(self.teleports),
            "merge_area_length_m": area_length_m,
            "cpu_s": self.cpu_s,
        }


def _step(api, counters: list, more) -> _Stepped:
    """Step SUMO while ``more(steps so far)``: flow counters updated, collisions and departures
    counted, every step (one loop for :func:`run_traffic` and :func:`run_sumocfg`)."""
    pairs: dict = {}
    departed = steps = teleports = 0
    t0, cpu0 = time.perf_counter(), time.process_time()
    while more(steps):
        api.simulationStep()
        steps += 1
        t = api.simulation.getTime()
        for c in counters:
            c.update(api, t)
        for c in api.simulation.getCollisions():
            pairs.setdefault((c.collider, c.victim), round(t, 2))
        departed += api.simulation.getDepartedNumber()
        teleports += api.simulation.getStartingTeleportNumber()  # those starting in this step
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    return _Stepped(steps, wall, departed, pairs, teleports, cpu)


def _cpu_summary(summary: dict, plugin) -> None:
    """Where the CPU time of the stepping loop went (``cpu_<phase>_s``, :attr:`CEIPlugin.cpu`;
    ``cpu_sumo_s``: the rest, SUMO's own step and the flow counters) and how many drivers
    replanned in the same step (``steps_with_replans``: steps with >= 1, ``steps_with_2_replans``:
    with >= 2, ``max_replans_per_step``)."""
    if plugin is None:
        return
    for phase, cpu in sorted(plugin.cpu.items()):
        summary[f"cpu_{phase}_s"] = float(cpu)
    own = sum(v for k, v in plugin.cpu.items() if k != "driver_solver_wall")
    summary["cpu_plugin_s"] = float(own)
    summary["cpu_sumo_s"] = float(summary["cpu_s"] - own)
    per_step = plugin.replans_per_step
    summary["steps_with_replans"] = int(sum(n for k, n in per_step.items() if k >= 1))
    summary["steps_with_2_replans"] = int(sum(n for k, n in per_step.items() if k >= 2))
    summary["max_replans_per_step"] = int(max(per_step, default=0))


def _merge_summary(summary: dict, plugin) -> pd.DataFrame:
    """The plugin's merges as a table; their counts and extremes added to ``summary``."""
    _cpu_summary(summary, plugin)
    merges = pd.DataFrame(plugin.summary_rows() if plugin is not None else [])
    if plugin is not None and len(merges):
        summary["merges"] = int(len(merges))
        summary["merges_handed_back"] = int((merges["hand_back_reason"] == "merged").sum())
        summary["merges_stalled"] = int((merges["hand_back_reason"] == "stalled").sum())
        summary["merge_collisions"] = int((merges["collision_with"] != "").sum())
        crossed = merges[merges["role"] == "merge"]
        summary["min_leader_gap_at_crossing_m"] = float(crossed["leader_gap_m"].min()) if len(crossed) else math.nan
        summary["min_follower_gap_at_crossing_m"] = float(crossed["follower_gap_m"].min()) if len(crossed) else math.nan
        summary["min_ttc_after_crossing_s"] = float(crossed["ttc_min_after_crossing_s"].min()) if len(crossed) else math.nan
        summary["near_misses"] = int(sum(is_near_miss(a, b, c) for a, b, c in zip(
            crossed["leader_gap_m"], crossed["follower_gap_m"], crossed["ttc_min_after_crossing_s"])))
        summary["max_jump_position_m"] = float(merges["jump_position_m"].abs().max())
        summary["max_jump_speed_mps"] = float(merges["jump_speed_mps"].abs().max())
        summary["lane_changes_at_hand_back"] = int(merges["lane_change_at_hand_back"].sum())
        summary["guard_steps"] = int(merges["guard_steps"].sum())
        summary["solver_time_median_s"] = float(np.nanmedian(merges["solver_time_median_s"]))
        summary["solver_time_max_s"] = float(np.nanmax(merges["solver_time_max_s"]))
    return merges


def run_sumocfg(sumocfg: str | Path, cei_vtype: str, out_dir: str | Path | None = None, cei_share: float = 1.0,
                seed: int = 0, gui: bool = False, use_cei: bool = True) -> dict:
    """Run a user's ``.sumocfg`` as it is, CEI merging driving vType ``cei_vtype`` (or a seeded
    ``cei_share`` of its vehicles) in every merge area (:mod:`.sumocfg`); returns (and with
    ``out_dir`` writes) the same ``summary.json`` / ``merges.parquet`` as :func:`run_traffic`, the
    flow metrics of the first area under today's names and every area's under ``areas``."""
    from ..control.plugin import CEIPlugin
    from ..sumo.network import read_merge_areas
    from .sumocfg import check_request, read_sumocfg

    cfg = read_sumocfg(sumocfg)
    check_request(cfg, cei_vtype, cei_share)
    areas = read_merge_areas(cfg.net_file)
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    bridge = SumoBridge(areas[0], gui=gui, step_s=STEP_S, seed=seed % 2**31, config_file=str(cfg.path),
                        extra_args=["--collision.mingap-factor", "0"])
    bridge.start()
    api = bridge.api
    plugin, build_s = None, 0.0
    counters = [FlowCounter(a.merge_edge_id) for a in areas]
    try:
        if use_cei:
            t0 = time.perf_counter()
            plugin = CEIPlugin(vtypes=[cei_vtype], share=cei_share, seed=seed).attach(api, listen=True)
            build_s = time.perf_counter() - t0
        stepped = _step(api, counters, lambda steps: api.simulation.getMinExpectedNumber() > 0
                        and (cfg.end_s is None or api.simulation.getTime() < cfg.end_s))
        sim_s = stepped.steps * STEP_S
        if plugin is not None:
            plugin.detach()
    finally:
        bridge.close()
    summary = {
        "config": {"sumocfg": str(cfg.path), "cei_vtype": cei_vtype, "cei_share": cei_share, "seed": seed},
        "cei": bool(plugin is not None),
        "cei_vehicles": len(plugin.selected) if plugin is not None else 0,
        **stepped.summary(counters[0], areas[0].merge_lane_length_m, sim_s, build_s),
    }
    end_s = cfg.begin_s + sim_s
    warmup_s = cfg.begin_s
    summary.update(counters[0].metrics(areas[0].merge_lane_length_m, warmup_s, end_s, DESIRED_SPEED_MPS))
    summary["areas"] = [{"merge_edge_id": a.merge_edge_id, "merge_area_length_m": a.merge_lane_length_m,
                         **c.metrics(a.merge_lane_length_m, warmup_s, end_s, DESIRED_SPEED_MPS)}
                        for a, c in zip(areas, counters)]
    merges = _merge_summary(summary, plugin)
    if plugin is not None:
        merged = {r.vehicle_id for r in plugin.merge_records if r.role == "merge"
                  and (r.crossing_y_m == r.crossing_y_m or r.hand_back_reason == "stalled")}
        summary["cei_merged"] = len(merged)
    if out is not None:
        (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
        merges.to_parquet(out / "merges.parquet", index=False)
    return summary | {"merge_rows": merges}


def describe(summary: dict) -> str:
    s = summary
    head = (f"{'CEI' if s['cei'] else s['config'].get('lane_change_model', 'SUMO')} merging, {s['vehicles_inserted']} vehicles "
            f"({s['cei_vehicles']} of vType cei): ")
    flow = (f"throughput {s['throughput_veh_per_h']:.0f} veh/h, mean speed {s['mean_speed_mps']:.1f} m/s, "
            f"delay {s['mean_delay_s']:.2f} s (ramp {s['ramp_mean_delay_s']:.2f} s) in the merge area; ")
    speed = (f"{s['steps']} steps in {s['wall_s']:.1f} s wall = {s['steps_per_s']:.0f} steps/s "
             f"({s['real_time_factor']:.1f}x real time); collisions {s['sumo_collisions']}, teleports {s['teleports']}")
    extra = ""
    if "merges" in s:
        extra = (f"; {s['merges']} CEI merges, {s['merges_handed_back']} handed back after the merge, max jump "
                 f"{s['max_jump_position_m'] * 100:.1f} cm / {s['max_jump_speed_mps']:.3f} m/s")
    return head + flow + speed + extra
