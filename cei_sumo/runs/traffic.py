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
    [cei]                     # CEIPlugin options: max_others, take_over_y_m, perception_range_m,
    behaviour = "traffic"     # or "paper": no yielding, no impatience (params.TrafficBehaviourParams)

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
- ``mean_delay_s``: mean travel time minus ``l_ml / v_ref``, ``v_ref`` = the vehicle's
  free-flow speed there: the edge's own speed limit times its ``speedFactor``, at most its
  ``maxSpeed`` (:mod:`.flow`);
- the same per class, by where a vehicle enters the merge edge (``ramp_``: in the merge lane,
  ``through_``: in any other lane; not by its id), and with ``--sumocfg`` per merge area
  (``areas``); SUMO's collisions and teleports, and the
  run's speed: ``steps_per_s``, ``real_time_factor`` (planner build time excluded, reported
  as ``planner_build_s``);
- what became of the CEI vehicles (over the whole run, warm-up included):
  ``cei_vehicles_selected`` (chosen for CEI driving: of vType ``cei``, at the share),
  ``cei_vehicles_driven`` (taken over in a merge area at least once), ``cei_merged`` (merges
  made by the model: the lane crossing happened while CEI drove; stalls not counted),
  ``merges_stalled`` (handed to SUMO after standing ``stall_s`` in the merge lane: SUMO's
  merges, counted, not hidden), ``merge_collisions``;
- ``complete``: ``false`` when SUMO stopped the run early (a route that does not fit its
  network, a vehicle SUMO cannot insert; ``error`` holds the one line, :mod:`.stepping`):
  the summary then covers the run up to the error.

While it runs, a progress bar on stderr (when it is a terminal) shows the simulated time, the
CEI vehicles driven / merged / stalled and the real-time factor (:mod:`.stepping`).
"""

from __future__ import annotations

import contextlib
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from ..params import DESIRED_SPEED_MPS, STEP_S
from ..params import thaw as _thaw
from ..control import baseline
from ..sumo.bridge import SumoBridge
from ..control.records import is_near_miss
from ..sumo.network import read_merge_network
from .flow import FlowCounter
from .stepping import Stepped, SumoRunError, run_error, step, sumo_errors  # noqa: F401
from .sumocfg import TrafficInputError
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




def _cei_summary(summary: dict, plugin) -> None:
    """What became of the CEI vehicles (:meth:`~cei_sumo.control.plugin.CEIPlugin.counts`):
    ``cei_vehicles_selected``, ``cei_vehicles_driven``, ``cei_merged`` (merges made by the
    model, stalls not counted), ``merges_stalled``, ``merge_collisions``,
    ``cei_selected_without_area`` (selected, but their routes pass no merge area); zeros without CEI."""
    c = plugin.counts() if plugin is not None else {}
    summary["cei_vehicles_selected"] = int(c.get("selected", 0))
    summary["cei_vehicles_driven"] = int(c.get("driven", 0))
    summary["cei_merged"] = int(c.get("merged", 0))
    summary["merges_stalled"] = int(c.get("stalled", 0))
    summary["merge_collisions"] = int(c.get("collisions", 0))
    summary["cei_selected_without_area"] = int(c.get("without_area", 0))


def _drive(bridge: SumoBridge, counters: list, more, make_plugin, total_s: float | None, progress: bool | None):
    """Start SUMO, attach the plugin (``make_plugin(api)``, or ``None``), step; the plugin is
    detached at the end. Returns ``(stepped, plugin, build_s)``; a SUMO error at the start or
    during the run is in ``stepped.error`` (:mod:`.stepping`)."""
    plugin, build_s = None, 0.0
    try:
        bridge.start()
    except sumo_errors() as exc:
        return Stepped(0, 0.0, 0, {}, 0, 0.0, exc), None, 0.0
    try:
        api = bridge.api
        t0 = time.perf_counter()
        plugin = make_plugin(api)
        build_s = time.perf_counter() - t0 if plugin is not None else 0.0
        stepped = step(api, counters, more, step_s=bridge.step_s, total_s=total_s, plugin=plugin, progress=progress)
        if plugin is not None and stepped.error is None:
            plugin.detach()
        elif plugin is not None:
            try:  # SUMO has stopped: the hand-backs may fail, the step listener must go all the same
                plugin.detach()
            except Exception:  # noqa: BLE001 (detach removes its listener in a finally)
                pass
    finally:
        try:
            bridge.close()
        except sumo_errors():  # SUMO already stopped by its error
            bridge.api = None
    return stepped, plugin, build_s


def _finish(summary: dict, stepped: Stepped, plugin, out: Path | None, files, fallback, error_log=None) -> dict:
    """Complete the summary (merges, CEI counts, ``complete``), write it with ``out``; on a
    SUMO error raise :class:`~.stepping.SumoRunError` after writing (``"complete": false``)."""
    merges = _merge_summary(summary, plugin)
    _cei_summary(summary, plugin)
    error = run_error(stepped.error, files, fallback, error_log) if stepped.error is not None else None
    summary["complete"] = error is None
    if error is not None:
        summary["error"] = str(error)
    if out is not None:
        (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
        merges.to_parquet(out / "merges.parquet", index=False)
    if error is not None:
        error.summary = summary
        raise error
    return summary | {"merge_rows": merges}


def run_traffic(config: TrafficConfig, out_dir: str | Path | None = None, use_cei: bool = True,
                gui: bool = False, progress: bool | None = None) -> dict:
    """Run one traffic scenario; returns (and with ``out_dir`` writes) its summary.

    ``progress``: the progress bar (default: when stderr is a terminal, :mod:`.stepping`). A SUMO
    error raises :class:`~.stepping.SumoRunError` once the partial summary is written."""
    config.validate()
    frame = read_merge_network(config.network)
    out = Path(out_dir) if out_dir is not None else None
    # the route file must outlive SUMO, which reads it while it runs; without out_dir it lives
    # in a temporary directory removed afterwards
    with contextlib.ExitStack() as stack:
        work = out or Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="cei-traffic-")))
        work.mkdir(parents=True, exist_ok=True)
        routes, n_cei = write_routes(config, work / "traffic.rou.xml")
        error_log = work / "sumo-errors.log" if gui else None  # traci: SUMO's message is in its log only
        bridge = SumoBridge(frame, gui=gui, step_s=config.step_s, seed=config.seed % 2**31, route_files=[str(routes)],
                            extra_args=["--collision.mingap-factor", "0",  # a collision = an overlap
                                        "--end", repr(config.duration_s),
                                        *baseline.sumo_options({config.lane_change_model}),
                                        *(["--error-log", str(error_log)] if error_log else [])])

        def make_plugin(api):
            if not (use_cei and n_cei):
                return None
            from ..control.plugin import CEIPlugin

            opts = dict(config.cei)
            for role in ("merge_params", "through_params"):  # CEI drivers' parameters (frozen tables)
                if role in opts:
                    opts[role] = _thaw(opts[role])
            opts.setdefault("show", gui)  # sumo-gui: draw the CEI drivers' plans, beliefs and risk
            return CEIPlugin(vtypes=["cei"], seed=opts.pop("seed", config.seed), **opts).attach(api, listen=True)

        counter = FlowCounter(frame.merge_edge_id)
        n_steps = int(round(config.duration_s / config.step_s))
        stepped, plugin, build_s = _drive(bridge, [counter], lambda steps: steps < n_steps, make_plugin,
                                          config.duration_s, progress)
        sim_s = stepped.steps * config.step_s
        summary = {
            "config": {k: (dict(v) if k in ("vtype", "cei") else v) for k, v in config.__dict__.items()},
            "cei": bool(use_cei and n_cei),
            "cei_vehicles": n_cei,
            **stepped.summary(counter, frame.merge_lane_length_m, sim_s, build_s),
        }
        summary.update(counter.metrics(frame.merge_lane_length_m, config.warmup_s, max(sim_s, config.warmup_s)))
        return _finish(summary, stepped, plugin, out, [routes], routes, error_log)


def run_sumocfg(sumocfg: str | Path, cei_vtype: str, out_dir: str | Path | None = None, cei_share: float = 1.0,
                seed: int = 0, gui: bool = False, use_cei: bool = True, begin_s: float | None = None,
                end_s: float | None = None, warmup_s: float = 0.0, progress: bool | None = None,
                behaviour: str = "traffic") -> dict:
    """Run a user's ``.sumocfg`` as it is, CEI merging driving vType ``cei_vtype`` (or a seeded
    ``cei_share`` of its vehicles) in every merge area (:mod:`.sumocfg`); returns (and with
    ``out_dir`` writes) the same ``summary.json`` / ``merges.parquet`` as :func:`run_traffic`, the
    flow metrics of the first area under today's names and every area's under ``areas``.

    ``begin_s`` / ``end_s`` override the configuration's begin and end (SUMO's ``--begin`` /
    ``--end``); the flow metrics count the vehicles entering a merge area ``warmup_s`` after
    the begin or later. ``behaviour``: the CEI drivers' traffic behaviours (``traffic``, ``paper``:
    :data:`~cei_sumo.params.BEHAVIOURS`). A SUMO error raises :class:`~.stepping.SumoRunError` once the partial
    summary is written."""
    from ..control.plugin import CEIPlugin
    from ..sumo.network import read_merge_areas
    from .sumocfg import check_request, read_sumocfg

    cfg = read_sumocfg(sumocfg)
    check_request(cfg, cei_vtype, cei_share)
    begin = cfg.begin_s if begin_s is None else float(begin_s)
    end = cfg.end_s if end_s is None else float(end_s)
    for option, value, ok, expected in (("--begin", begin_s, begin_s is None or begin_s >= 0, "a time >= 0 s"),
                                        ("--end", end_s, end is None or end > begin, f"a time after the begin ({begin:g} s)"),
                                        ("--warmup", warmup_s, warmup_s >= 0 and (end is None or begin + warmup_s < end),
                                         "a warm-up >= 0 s that ends before the end")):
        if not ok:
            raise TrafficInputError(f"{option}: expected {expected}, got {value!r}")
    areas = read_merge_areas(cfg.net_file)
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    window = (["--begin", repr(begin)] if begin_s is not None else []) + (["--end", repr(end)] if end_s is not None else [])
    error_log = None
    with contextlib.ExitStack() as stack:
        if gui:  # traci: SUMO's message is in its log only
            error_log = (out or Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="cei-traffic-")))) / "sumo-errors.log"
        bridge = SumoBridge(areas[0], gui=gui, step_s=STEP_S, seed=seed % 2**31, config_file=str(cfg.path),
                            extra_args=["--collision.mingap-factor", "0", *window,
                                        *(["--error-log", str(error_log)] if error_log else [])])
        counters = [FlowCounter(a.merge_edge_id) for a in areas]

        def make_plugin(api):
            return (CEIPlugin(vtypes=[cei_vtype], share=cei_share, seed=seed, behaviour=behaviour).attach(api, listen=True)
                    if use_cei else None)

        def more(steps: int) -> bool:
            api = bridge.api
            return api.simulation.getMinExpectedNumber() > 0 and (end is None or api.simulation.getTime() < end - 1e-9)

        stepped, plugin, build_s = _drive(bridge, counters, more, make_plugin, None if end is None else end - begin,
                                          progress)
        sim_s = stepped.steps * STEP_S
        summary = {
            "config": {"sumocfg": str(cfg.path), "cei_vtype": cei_vtype, "cei_share": cei_share, "seed": seed,
                       "begin_s": begin, "end_s": end, "warmup_s": warmup_s, "behaviour": behaviour},
            "cei": bool(plugin is not None),
            "cei_vehicles": len(plugin.selected) if plugin is not None else 0,
            **stepped.summary(counters[0], areas[0].merge_lane_length_m, sim_s, build_s),
        }
        stop_s, from_s = begin + sim_s, begin + warmup_s
        summary.update(counters[0].metrics(areas[0].merge_lane_length_m, from_s, max(stop_s, from_s)))
        summary["areas"] = [{"merge_edge_id": a.merge_edge_id, "merge_area_length_m": a.merge_lane_length_m,
                             **c.metrics(a.merge_lane_length_m, from_s, max(stop_s, from_s))}
                            for a, c in zip(areas, counters)]
        return _finish(summary, stepped, plugin, out, cfg.route_files + cfg.additional_files, cfg.path, error_log)


def describe(summary: dict) -> str:
    """The one-line summary of a traffic run: vehicles, what became of the CEI vehicles
    (selected, driven, merged by the model, stalled, collisions), the flow and the run's speed."""
    s = summary
    head = f"{'CEI' if s['cei'] else s['config'].get('lane_change_model', 'SUMO')} merging, {s['vehicles_inserted']} vehicles"
    if s["cei"]:
        cei = (f"CEI vehicles: {s['cei_vehicles_selected']} selected, {s['cei_vehicles_driven']} driven, "
               f"{s['cei_merged']} merged by the model, {s['merges_stalled']} stalled (handed to SUMO), "
               f"{s['merge_collisions']} collisions"
               + (f", {s['cei_selected_without_area']} whose routes pass no merge area"
                  if s.get("cei_selected_without_area") else "") + "; ")
    else:
        cei = f"{s['cei_vehicles']} CEI-typed vehicles left to SUMO; " if s.get("cei_vehicles") else ""
    flow = (f"throughput {s['throughput_veh_per_h']:.0f} veh/h, mean speed {s['mean_speed_mps']:.1f} m/s, "
            f"delay {s['mean_delay_s']:.2f} s (ramp {s['ramp_mean_delay_s']:.2f} s) in the merge area; ")
    speed = (f"{s['steps']} steps in {s['wall_s']:.1f} s wall ({s['real_time_factor']:.2f}x real time); "
             f"SUMO collisions {s['sumo_collisions']}, teleports {s['teleports']}")
    return f"{head}: {cei}{flow}{speed}"
