"""Show a recorded run again in SUMO from its trace: poses only, no solving.

``cei-sumo replay RUN [--gui] [--record DIR]``. ``RUN`` is

- the output folder of ``cei-sumo run`` (``trace.parquet`` + ``summary.json``, whose
  ``config.network`` names the network), or
- one run of a batch: ``DIR/runs/<run_id>.parquet`` (or ``DIR/runs/<run_id>``); the run's
  configuration (network, vehicle size) comes from expanding the batch's scenario again
  (``DIR/scenario.toml``, else the scenario file named in ``DIR/manifest.json``). A batch keeps
  every run's full trace, so any run of it can be replayed.

Each vehicle is inserted at its first pose and then placed every step at the trace's pose
(``x, y, heading, speed``: the merge-frame centre) with the bridge's ``moveToXY``, exactly as the
run placed it; rows where the vehicle had left SUMO (``sumo_x`` empty) remove it. After each step
SUMO's position is read back and compared with the position SUMO reported in the run
(``sumo_x, sumo_y``): :attr:`Replay.max_position_error_m`. With ``--gui`` the view follows the
pair and shows each driver's recorded perceived risk against its ``rho`` (the gauge of
:mod:`cei_sumo.sumo.view`; plans and beliefs are not in a trace).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..control.controller import PAIR_COLOURS
from ..params import DriverParams, override
from ..sumo.bridge import SumoBridge
from ..sumo.network import read_merge_network

RISK_COLUMNS = ("risk_collision", "risk_boundary", "risk_crossing")


class ReplayError(ValueError):
    """A run that cannot be replayed; the message is one line naming the file and field."""


@dataclass(frozen=True)
class RecordedRun:
    """What a replay needs: the trace, the network, per role the vehicle size and ``rho``."""

    trace: pd.DataFrame
    network: str
    step_s: float
    vehicles: dict
    """``{role: VehicleParams}``."""
    rho: dict
    """``{role: rho}``."""


@dataclass
class Replay:
    """The outcome of a replay."""

    steps: int
    max_position_error_m: float
    """Largest distance between SUMO's replayed position and the one SUMO reported in the run, m."""
    max_model_error_m: float
    """Largest distance between SUMO's replayed centre and the trace's model centre ``(x, y)``, m."""


def _read_trace(path: Path) -> pd.DataFrame:
    try:
        trace = pd.read_parquet(path)
    except (OSError, ValueError) as exc:
        raise ReplayError(f"{path}: not a readable trace ({str(exc).splitlines()[0]})") from None
    missing = [c for c in ("t", "vehicle", "x", "y", "heading", "speed", "sumo_x", "sumo_y") if c not in trace]
    if missing:
        raise ReplayError(f"{path}: column {missing[0]}: missing (not a cei-sumo run trace)")
    return trace


def _role_params(config: dict) -> tuple[dict, dict]:
    vehicles, rho = {}, {}
    for role in ("merge", "through"):
        values = config.get(f"{role}_params") or {}
        if isinstance(values, str):
            values = json.loads(values)
        vehicles[role] = override(DriverParams(), values, where=f"{role}_params").vehicle
        rho[role] = float(config.get(f"rho_{role}", math.nan))
    return vehicles, rho


def load_run(path: str | Path) -> RecordedRun:
    """A ``cei-sumo run`` folder or one batch run's trace (module docstring)."""
    p = Path(path)
    if p.is_dir() and (p / "trace.parquet").is_file():
        summary_file = p / "summary.json"
        try:
            config = json.loads(summary_file.read_text())["config"]
        except (OSError, ValueError, KeyError) as exc:
            raise ReplayError(f"{summary_file}: config: unreadable ({type(exc).__name__})") from None
        network = config.get("network")
        if not network or not Path(network).is_file():
            raise ReplayError(f"{summary_file}: config.network: no such file: {network}")
        vehicles, rho = _role_params(config)
        return RecordedRun(_read_trace(p / "trace.parquet"), network, float(config["step_s"]), vehicles, rho)
    trace_file = p if p.suffix == ".parquet" else p.with_name(p.name + ".parquet")
    if trace_file.is_file() and trace_file.parent.name == "runs":
        return _load_batch_run(trace_file)
    raise ReplayError(f"{path}: expected a cei-sumo run folder (trace.parquet) or a batch run "
                      "(DIR/runs/<run_id>.parquet)")


def _load_batch_run(trace_file: Path) -> RecordedRun:
    from .scenario import ScenarioError, load_scenario

    root, run_id = trace_file.parent.parent, trace_file.stem
    candidates = [root / "scenario.toml"]
    manifest = root / "manifest.json"
    if manifest.is_file():
        source = json.loads(manifest.read_text()).get("scenario", {}).get("source")
        if source:
            candidates.append(Path(source))
    errors = []
    for scenario_file in candidates:
        try:
            scenario = load_scenario(scenario_file)
        except ScenarioError as exc:
            errors.append(str(exc))
            continue
        for r in scenario.runs:
            if r.run_id == run_id:
                c = r.config
                vehicles = {role: c.driver_params(role).vehicle for role in ("merge", "through")}
                rho = {"merge": c.rho_merge, "through": c.rho_through}
                return RecordedRun(_read_trace(trace_file), c.network, c.step_s, vehicles, rho)
        errors.append(f"{scenario_file}: run_id: no run {run_id!r} in this scenario")
    raise ReplayError(errors[0] if errors else f"{root}: no scenario.toml")


def replay(run: RecordedRun, gui: bool = False, view=None) -> Replay:
    """Place the recorded poses in SUMO step by step (module docstring); ``view``: ViewOptions."""
    frame = read_merge_network(run.network)
    trace = run.trace.sort_values(["t", "vehicle"], kind="stable")
    roles = [r for r in ("merge", "through") if r in set(trace["vehicle"])]
    by_role = {r: trace[trace["vehicle"] == r].set_index("t") for r in roles}
    times = np.unique(trace["t"].to_numpy())
    extra = view.sumo_args() if (gui and view is not None) else []
    bridge = SumoBridge(frame, backend="traci" if gui else "libsumo", gui=gui, step_s=run.step_s,
                        extra_args=extra)
    err_sumo = err_model = 0.0
    with bridge:
        watch = None
        if gui and view is not None:
            from ..sumo.view import MergeView

            watch = MergeView(bridge.api, frame, view, run.vehicles["merge"])

        def pose(role, t):
            row = by_role[role].loc[t]
            return np.array([row["x"], row["y"], row["heading"], row["speed"]], dtype=float), row

        def in_sumo(row) -> bool:
            return bool(np.isfinite(row["sumo_x"]))

        for role in roles:
            state, row = pose(role, times[0])
            if in_sumo(row):
                bridge.add_controlled(role, state, run.vehicles[role], type_id=f"cei_{role}",
                                      color=PAIR_COLOURS[role == "merge"])
        bridge.step()
        for k, t in enumerate(times):
            shown = []
            for role in roles:
                if t not in by_role[role].index:
                    continue
                state, row = pose(role, t)
                if in_sumo(row) and role in bridge.controlled:
                    s = bridge.read(role)
                    err_sumo = max(err_sumo, math.hypot(s.x_m - row["sumo_x"], s.y_m - row["sumo_y"]))
                    err_model = max(err_model, math.hypot(s.x_m - state[0], s.y_m - state[1]))
            if k + 1 == len(times):
                break
            for role in roles:
                if times[k + 1] not in by_role[role].index or role not in bridge.controlled:
                    continue
                state, row = pose(role, times[k + 1])
                if in_sumo(row):
                    bridge.place(role, state)
                    shown.append((role, state, row))
                else:
                    bridge.remove(role)
            if watch is not None:
                _show(watch, k, shown, run.rho, record=len(shown) == len(roles))
            bridge.step()
        if watch is not None:
            watch.close()
    return Replay(steps=len(times), max_position_error_m=err_sumo, max_model_error_m=err_model)


def _show(watch, k: int, shown, rho: dict, record: bool) -> None:
    """Follow the replayed vehicles, draw each one's recorded perceived risk, record a frame
    while every vehicle is in SUMO."""
    if not watch.due(k, record):
        return
    watch.follow([state for _, state, _ in shown])
    for owner in sorted(set(watch.owners()) - {role for role, _, _ in shown}):
        watch.forget(owner)
    for role, state, row in shown:
        parts = [float(row[c]) for c in RISK_COLUMNS if c in row.index and pd.notna(row[c])]
        if parts and math.isfinite(rho.get(role, math.nan)):
            watch.draw_risk(role, role, state, max(parts), rho[role])
    if record:
        watch.after_place(k)
