"""Command line: ``cei-sumo run | batch | traffic | report | net build | net inspect | replay | animate``.

Bad input (a value out of range, a missing or malformed file, a network without a merge
lane) prints one line naming what is wrong and exits with code 2; ``--debug`` shows the
traceback instead.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .helptext import plain, use_help_formatter

EXIT_BAD_INPUT = 2
LANECHANGE_DURATION_S = 0.0
"""Default of ``run --lanechange-duration`` (= :data:`cei_sumo.control.baseline.LANECHANGE_DURATION_S`), s."""
LATERAL_RESOLUTION_M = 0.8
"""Default of ``run --lateral-resolution`` (= :data:`cei_sumo.control.baseline.LATERAL_RESOLUTION_M`), m."""
RUN_OPTION_OF_FIELD = {
    "gap_m": "--gap",
    "dv_kmh": "--dv",
    "rho_merge": "--rho-merge",
    "rho_through": "--rho-through",
    "max_time_s": "--max-time",
    "merge_controller": "--controller-merge",
    "through_controller": "--controller-through",
    "sumo_lanechange_duration_s": "--lanechange-duration",
    "sumo_lateral_resolution_m": "--lateral-resolution",
}
"""The ``run`` option of each :class:`~cei_sumo.runs.simulation.RunConfig` field it sets."""


class InputError(Exception):
    """Bad user input: reported as one line, exit code 2."""


def _run(args: argparse.Namespace) -> int:
    from .runs.simulation import RunConfig, describe, run

    if args.network is not None:
        from .resources import network_path, packaged_networks

        resolved = network_path(args.network)
        if not resolved.is_file():
            raise InputError(f"--network: no such file or packaged network: {args.network} "
                             f"(packaged: {', '.join(packaged_networks())})")
        args.network = str(resolved)
    controllers, options = _controllers(args)
    config = RunConfig(
        gap_m=args.gap,
        dv_kmh=args.dv,
        seed=args.seed,
        rho_merge=args.rho_merge,
        rho_through=args.rho_through,
        network=args.network,
        merge_controller=controllers["merge"],
        through_controller=controllers["through"],
        scripted_lane_change_y_m=args.lane_change_at,
        max_time_s=args.max_time,
        gui=args.gui or args.record is not None,
        sumo_lanechange_duration_s=args.lanechange_duration,
        sumo_lateral_resolution_m=args.lateral_resolution,
    )
    try:
        config.validate()
    except ValueError as exc:
        name, _, rest = str(exc).partition(":")
        option = options.get(name) or RUN_OPTION_OF_FIELD.get(name, name)
        raise InputError(f"{option}:{rest}") from exc
    view = _view_options(args)  # checked also without a window
    result = _gui_attempts(lambda: run(config, view=view if config.gui else None), "the run")
    result.write(args.out)
    print(describe(result.summary))
    if args.record is not None:
        print(f"wrote frames into {args.record}")
    print(f"wrote {Path(args.out) / 'trace.parquet'} and {Path(args.out) / 'summary.json'}")
    return 0


def _view_options(args: argparse.Namespace):
    """The sumo-gui view of ``--gui`` / ``--record`` (:mod:`cei_sumo.sumo.view`)."""
    from .sumo.view import ViewOptions, parse_window

    try:
        window = parse_window(args.window)
    except ValueError as exc:
        raise InputError(f"--window: {exc}") from None
    if args.record_every < 1:
        raise InputError(f"--record-every: expected an integer >= 1, got {args.record_every}")
    if args.record is not None and Path(args.record).exists() and not Path(args.record).is_dir():
        raise InputError(f"--record: not a folder: {args.record}")
    return ViewOptions(window_px=window, record_dir=args.record, record_every=args.record_every)


GUI_ATTEMPTS = 3
"""How often ``run`` / ``replay`` try again after a recording sumo-gui hung (cei_sumo.sumo.view)."""


def _gui_attempts(fn, what: str):
    """``fn()``, again (up to :data:`GUI_ATTEMPTS` times) when its sumo-gui hung taking a frame."""
    from .sumo.view import take_hang

    for attempt in range(1, GUI_ATTEMPTS + 1):
        try:
            return fn()
        except Exception as exc:
            if not take_hang():
                raise
            if attempt == GUI_ATTEMPTS:
                raise RuntimeError(f"sumo-gui hung taking a frame {GUI_ATTEMPTS} times "
                                   "(eclipse-sumo/sumo#10874)") from exc
            print(f"cei-sumo: sumo-gui hung taking a frame (eclipse-sumo/sumo#10874); {what} again "
                  f"({attempt + 1}/{GUI_ATTEMPTS})", file=sys.stderr)


def _add_view_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--window", default="1280x720", metavar="WxH",
                   help="sumo-gui window (and frame) size in pixels (default 1280x720)")
    p.add_argument("--record", default=None, metavar="DIR",
                   help="write PNG frames of the sumo-gui view into DIR (implies --gui)")
    p.add_argument("--record-every", type=int, default=5, metavar="N",
                   help="a frame every N simulation steps (default 5 = 0.1 s)")


def _controllers(args: argparse.Namespace) -> tuple[dict[str, str], dict[str, str]]:
    """The controller of each role and the option that set it.

    ``--controller`` sets both roles; ``--controller-merge`` / ``--controller-through`` override
    it for one role. Returns ``({role: controller}, {RunConfig field: option})``; raises
    :class:`InputError` naming the option of an unknown controller.
    """
    from .runs.simulation import CONTROLLERS

    controllers, options = {}, {}
    for role in ("merge", "through"):
        own = getattr(args, f"controller_{role}")
        option, value = (f"--controller-{role}", own) if own is not None else ("--controller", args.controller)
        if value not in CONTROLLERS:
            raise InputError(f"{option}: expected one of {', '.join(CONTROLLERS)}, got {value!r}")
        controllers[role] = value
        options[f"{role}_controller"] = option
    return controllers, options


def _net_build(args: argparse.Namespace) -> int:
    from .sumo.network import build_network, default_network, read_merge_network

    source = Path(args.source) if args.source else default_network().parent
    out = build_network(source, args.output)
    frame = read_merge_network(out)
    print(f"built {out}: lane width {frame.lane_width_m:g} m, merge lane {frame.merge_lane_length_m:g} m, "
          f"through road {frame.road_length_m:g} m")
    return 0


def _net_inspect(args: argparse.Namespace) -> int:
    from .resources import network_path
    import json

    from .sumo.area_report import describe_areas
    from .sumo.network import inspect_network

    found = inspect_network(network_path(args.net))
    if args.json:
        print(json.dumps(describe_areas(found), indent=2))
    else:
        print("\n".join(describe_areas(found, text=True)))
    return 0


def _cache_build(args: argparse.Namespace) -> int:
    """``cei-sumo cache build``: build the compiled planners of a scenario's drivers ahead (both roles)."""
    import time

    from .model import compiled
    from .model.planners import shared_planner
    from .params import DriverParams, override, thaw
    from .runs.scenario import load_scenario

    config = load_scenario(args.scenario).runs[0].config
    for role in ("merge", "through"):
        params = override(DriverParams(is_merging=role == "merge"), thaw(getattr(config, f"{role}_params")),
                          where=f"{role}_params")
        for k in args.others:
            t0 = time.perf_counter()
            planner = shared_planner(params, config.step_s, n_others=k)
            print(f"{role} driver, {k} other{'s' * (k > 1)}: {type(planner).__name__} "
                  f"(planner.method {params.planner.method}) ready in {time.perf_counter() - t0:.1f} s")
    print(f"cache: {compiled.cache_dir()}")
    return 0


def _traffic(args: argparse.Namespace) -> int:
    from .resources import scenario_path
    from .runs.traffic import describe, load_traffic, run_sumocfg, run_traffic

    if (args.scenario is None) == (args.sumocfg is None):
        raise InputError("traffic: expected a traffic scenario file or --sumocfg FILE (one of them)")
    if args.sumocfg is not None:
        if args.cei_vtype is None:
            raise InputError("--cei-vtype: required with --sumocfg (the vType whose vehicles CEI merging drives)")
        summary = run_sumocfg(args.sumocfg, args.cei_vtype, args.out, cei_share=args.cei_share, seed=args.seed,
                              gui=args.gui, use_cei=not args.no_cei, begin_s=args.begin, end_s=args.end,
                              warmup_s=args.warmup if args.warmup is not None else 0.0, behaviour=args.cei_behaviour)
        print(describe(summary))
        print(f"wrote {Path(args.out) / 'summary.json'} and {Path(args.out) / 'merges.parquet'}")
        return 0
    if args.cei_vtype is not None or args.cei_share != 1.0:
        raise InputError("--cei-vtype/--cei-share: only with --sumocfg (a traffic scenario sets its own CEI vehicles)")
    if args.cei_behaviour != "traffic":
        raise InputError(f"--cei-behaviour: only with --sumocfg (a traffic scenario says [cei] behaviour), "
                         f"got {args.cei_behaviour!r}")
    for option, value in (("--begin", args.begin), ("--end", args.end), ("--warmup", args.warmup)):
        if value is not None:
            raise InputError(f"{option}: only with --sumocfg (a traffic scenario sets duration_s and warmup_s), "
                             f"got {value!r}")

    args.scenario = str(scenario_path(args.scenario))
    if not Path(args.scenario).is_file():
        raise InputError(f"{args.scenario}: no such traffic scenario file")
    config = load_traffic(args.scenario)
    summary = run_traffic(config, args.out, use_cei=not args.no_cei, gui=args.gui)
    print(describe(summary))
    print(f"wrote {Path(args.out) / 'summary.json'} and {Path(args.out) / 'merges.parquet'}")
    return 0


def _replay(args: argparse.Namespace) -> int:
    from .runs.replay import load_run, replay

    gui = args.gui or args.record is not None
    view = _view_options(args)
    run = load_run(args.run)
    result = _gui_attempts(lambda: replay(run, gui=gui, view=view if gui else None), "the replay")
    print(f"replayed {result.steps} steps of {args.run}: SUMO positions within "
          f"{result.max_position_error_m * 100:.3f} cm of the run's")
    if args.record is not None:
        print(f"wrote frames into {args.record}")
    return 0


def _animate(args: argparse.Namespace) -> int:
    from .analysis.animate import animate

    n = animate(args.frames, args.out, fps=args.fps, width=args.width or None)
    size = Path(args.out).stat().st_size
    print(f"wrote {args.out}: {n} frames, {size / 1e6:.2f} MB")
    return 0


def _batch(args: argparse.Namespace) -> int:
    from .runs.batch import main as batch_main

    return batch_main(args)


def _report(args: argparse.Namespace) -> int:
    for folder in args.results:
        if not Path(folder).is_dir():
            raise InputError(f"{folder}: no such results folder" if not Path(folder).exists()
                             else f"{folder}: not a folder (expected a cei-sumo batch results folder)")
    if len(args.results) > 1 and args.out is None:
        raise InputError("--out: required with more than one results folder")
    try:
        import matplotlib  # noqa: F401
        import statsmodels  # noqa: F401
    except ImportError as exc:
        raise InputError(f"cei-sumo report needs the [analysis] extra (pip install -e \".[analysis]\"): {exc}") from exc
    from .analysis.report.build import main as report_main

    return report_main(args.results, args.out, args.notes)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cei-sumo", description=plain(__doc__.splitlines()[0]))
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = parser.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run one merge (the paper's default condition) and write its trace")
    r.add_argument("--gap", type=float, default=30.0, help="initial bumper-to-bumper gap, m (default 30)")
    r.add_argument("--dv", type=float, default=30.0, help="merging vehicle slower by, km/h (default 30)")
    r.add_argument("--seed", type=int, default=0, help="run seed (default 0)")
    r.add_argument("--rho-merge", type=float, default=0.625, help="merging driver's risk threshold rho, in (0, 1] (default 0.625)")
    r.add_argument("--rho-through", type=float, default=0.65, help="through driver's risk threshold rho, in (0, 1] (default 0.65)")
    r.add_argument("--network", default=None, help="a packaged network (merge, onramp) or a .net.xml with a merge lane (default: merge)")
    r.add_argument("--out", default="results/run", help="output folder (default results/run)")
    r.add_argument("--controller", default="cei", metavar="NAME",
                   help="driver of both vehicles: cei (default), keep-lane (keep speed and lane), "
                        "sumo:LC2013 or sumo:SL2015 (SUMO's own car following and lane-change model)")
    r.add_argument("--controller-merge", default=None, metavar="NAME",
                   help="driver of the merging vehicle only (overrides --controller)")
    r.add_argument("--controller-through", default=None, metavar="NAME",
                   help="driver of the through vehicle only (overrides --controller)")
    r.add_argument("--lanechange-duration", type=float, default=LANECHANGE_DURATION_S, metavar="S",
                   help="sumo:LC2013 only: SUMO's --lanechange.duration, s (default 0 = SUMO's "
                        "lane change within one step)")
    r.add_argument("--lateral-resolution", type=float, default=LATERAL_RESOLUTION_M, metavar="M",
                   help="sumo:SL2015 only: SUMO's --lateral-resolution (sublane model), m "
                        f"(default {LATERAL_RESOLUTION_M:g}); applies to the whole simulation")
    r.add_argument("--lane-change-at", type=float, default=None, metavar="Y",
                   help="keep-lane only: the merging vehicle changes lanes from y = Y m on")
    r.add_argument("--max-time", type=float, default=60.0, metavar="S", help="stop after this many simulated seconds (default 60)")
    r.add_argument("--gui", action="store_true",
                   help="watch in sumo-gui (through TraCI): the view follows the pair and draws the "
                        "drivers' plans, beliefs and risk (the legend: docs, Watching a run)")
    _add_view_options(r)
    r.set_defaults(func=_run)

    net = sub.add_parser("net", help="merge networks")
    net_sub = net.add_subparsers(dest="net_command", required=True)
    nb = net_sub.add_parser("build", help="rebuild a merge network with netconvert")
    nb.add_argument("source", nargs="?", default=None, help="folder with *.nod.xml/*.edg.xml (default networks/merge)")
    nb.add_argument("-o", "--output", default=None, help="output .net.xml (default: beside the sources)")
    nb.set_defaults(func=_net_build)
    ni = net_sub.add_parser("inspect", help="list the merge areas of a network and the candidates skipped, with why")
    ni.add_argument("net", help="a .net.xml, or a packaged network's name (merge, onramp ...)")
    ni.add_argument("--json", action="store_true", help="print JSON instead of text")
    ni.set_defaults(func=_net_inspect)

    ca_ = sub.add_parser("cache", help="the compiled planners' cache on disk")
    ca_sub = ca_.add_subparsers(dest="cache_command", required=True)
    cb = ca_sub.add_parser("build", help="build the compiled planners of a scenario's drivers ahead (for batches and CI)")
    cb.add_argument("--scenario", default="paper-coarse",
                    help="scenario name or file whose drivers' planners are built (default paper-coarse)")
    cb.add_argument("--others", type=int, nargs="+", default=[1], metavar="K",
                    help="other-vehicle slots of the planners built (default 1: the pair runs; traffic runs use more)")
    cb.set_defaults(func=_cache_build)

    b = sub.add_parser("batch", help="run a scenario file's experiment")
    b.add_argument("scenario", help="scenario TOML file, or a packaged scenario's name (paper, smoke ...)")
    b.add_argument("--out", default=None, help="results folder (re-run to resume; default: results/<scenario name>)")
    b.add_argument("--workers", type=int, default=None, metavar="N", help="worker processes (default: all cores)")
    b.add_argument("--engine", choices=["processes", "dask"], default="processes",
                   help="where the runs execute: processes (worker processes on this machine; default) or "
                        "dask (a local Dask cluster of --workers single-threaded workers, or --scheduler's)")
    b.add_argument("--scheduler", default=None, help="address of a running Dask scheduler, e.g. tcp://host:8786 (implies --engine dask)")
    b.add_argument("--limit", type=int, default=None, metavar="N", help="run only the first N runs of the expansion")
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    b.set_defaults(func=_batch)

    tr = sub.add_parser("traffic", help="background traffic with CEI-driven merging vehicles (flow metrics)")
    tr.add_argument("scenario", nargs="?", default=None,
                    help="traffic scenario TOML file or packaged name (e.g. traffic); or give --sumocfg")
    tr.add_argument("--sumocfg", default=None, metavar="FILE",
                    help="your own SUMO configuration, run as it is (network, routes, additional files)")
    tr.add_argument("--cei-vtype", default=None, metavar="T", help="with --sumocfg: CEI merging drives vType T")
    tr.add_argument("--cei-share", type=float, default=1.0, metavar="F",
                    help="with --sumocfg: drive a seeded share F in [0, 1] of the vType's vehicles (default 1)")
    tr.add_argument("--seed", type=int, default=0, help="with --sumocfg: SUMO's and the drivers' seed (default 0)")
    tr.add_argument("--cei-behaviour", choices=["traffic", "paper"], default="traffic",
                    help="with --sumocfg: the CEI drivers' traffic behaviours: yielding through drivers and "
                         "impatient waiting mergers (traffic, the default) or the paper's drivers alone (paper)")
    tr.add_argument("--begin", type=float, default=None, metavar="S",
                    help="with --sumocfg: start at S seconds (default: the configuration's begin)")
    tr.add_argument("--end", type=float, default=None, metavar="S",
                    help="with --sumocfg: stop at S seconds (default: the configuration's end, else when "
                         "the last vehicle has left)")
    tr.add_argument("--warmup", type=float, default=None, metavar="S",
                    help="with --sumocfg: the flow metrics count vehicles entering a merge area S seconds "
                         "after the begin or later (default 0)")
    tr.add_argument("--out", default="results/traffic", help="output folder (default results/traffic)")
    tr.add_argument("--no-cei", action="store_true", help="leave the cei vehicles to SUMO's lane-change model")
    tr.add_argument("--gui", action="store_true", help="watch in sumo-gui (through TraCI)")
    tr.set_defaults(func=_traffic)

    rp = sub.add_parser("replay", help="show a recorded run again from its trace (poses only, no solving)")
    rp.add_argument("run", help="a cei-sumo run folder (trace.parquet) or a batch run, DIR/runs/<run_id>.parquet")
    rp.add_argument("--gui", action="store_true", help="watch in sumo-gui (the view follows the pair)")
    _add_view_options(rp)
    rp.set_defaults(func=_replay)

    an = sub.add_parser("animate", help="turn recorded frames (run/replay --record) into a GIF or MP4")
    an.add_argument("frames", help="folder of frame_*.png")
    an.add_argument("--out", required=True, help="merge.gif (Pillow) or merge.mp4 (needs imageio-ffmpeg)")
    an.add_argument("--fps", type=float, default=10.0, help="frames per second (default 10: real time "
                                                           "for frames every 5 steps of 0.02 s)")
    an.add_argument("--width", type=int, default=640, help="frame width in pixels, aspect kept (default "
                                                          "640; 0 = as recorded)")
    an.set_defaults(func=_animate)

    rep = sub.add_parser("report", help="figures, regressions and the paper's numbers from batch results")
    rep.add_argument("results", nargs="+", help="batch results folder(s) with summary.parquet; several are "
                                               "compared side by side, grouped by controller pair")
    rep.add_argument("--out", default=None, help="report folder (default: RESULTS/report; required for several)")
    rep.add_argument("--notes", default=None, metavar="FILE",
                     help="a Markdown file inserted after the paper's numbers (calibration, differences)")
    rep.set_defaults(func=_report)
    return use_help_formatter(parser)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (InputError, ValueError, FileNotFoundError) as exc:
        if args.debug:
            raise
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"cei-sumo: error: {message}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("cei-sumo: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
