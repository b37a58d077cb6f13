"""The sumo-gui view, frames, animations and replays, with real sumo-gui under Xvfb (no mocks).

sumo-gui runs on a virtual X display: ``$DISPLAY`` if one is set, else an ``Xvfb`` this module
starts (Debian's ``xvfb``; ``.ci/run`` installs it when missing). Networks are built with
netconvert from plain XML inside the tests. Frames are judged by their pixels: the vehicles are
drawn in their role colours (orange merging, blue through), the plan lines in a darker shade of
them (:mod:`cei_sumo.sumo.view`), so each can be counted on its own.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cei_sumo.cli import main
from cei_sumo.control.controller import PAIR_COLOURS
from cei_sumo.runs.simulation import RunConfig, run
from cei_sumo.sumo.network import build_network, default_network, netconvert_binary
from cei_sumo.sumo.view import PLAN_COLOURS, PREFIX, ViewOptions, belief_bars, parse_window, risk_level

pytestmark = pytest.mark.sumo

VEHICLE_RGB = {"merge": PAIR_COLOURS[True][:3], "through": PAIR_COLOURS[False][:3]}
MIN_VEHICLE_PX = 300
"""Least number of pixels of each vehicle's body colour in a frame ("clearly visible")."""


@pytest.fixture(scope="module")
def display():
    """An X display for sumo-gui: ``$DISPLAY``, else a fresh Xvfb (stopped after the module)."""
    if os.environ.get("DISPLAY"):
        yield os.environ["DISPLAY"]
        return
    xvfb = shutil.which("Xvfb")
    assert xvfb, "sumo-gui tests need an X display: install Debian's xvfb (.ci/run does)"
    r, w = os.pipe()
    proc = subprocess.Popen([xvfb, "-displayfd", str(w), "-screen", "0", "1600x900x24", "-nolisten", "tcp"],
                            pass_fds=(w,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(w)
    with os.fdopen(r) as f:
        number = f.readline().strip()
    os.environ["DISPLAY"] = f":{number}"
    try:
        yield os.environ["DISPLAY"]
    finally:
        del os.environ["DISPLAY"]
        proc.terminate()
        proc.wait(timeout=10)


def expected_frames(summary: dict, every: int) -> list[str]:
    """Frame names of a run: one per ``every`` steps that SUMO was stepped after (not the final row
    of a run that ended on its own; a run stopped by ``max_time_s`` steps once more)."""
    last = summary["steps"] if summary["end_reason"] == "max_time" else summary["steps"] - 1
    return [f"frame_{k:06d}.png" for k in range(0, last, every)]


def colour_pixels(png: Path, rgb, tol: int = 12) -> int:
    """Pixels of ``png`` within ``tol`` of ``rgb`` in every channel."""
    from PIL import Image

    a = np.asarray(Image.open(png).convert("RGB")).astype(int)
    return int(np.all(np.abs(a - np.asarray(rgb)) <= tol, axis=-1).sum())


def rotated_network(folder: Path, angle_deg: float = 25.0, merge_m: float = 250.0, exit_m: float = 150.0,
                    lane_width_m: float = 3.2) -> Path:
    """A merge road of other dimensions, rotated and shifted, built with netconvert."""
    folder.mkdir(parents=True, exist_ok=True)
    a = math.radians(angle_deg)

    def node(nid, s, extra=""):
        x0, y0 = s, lane_width_m / 2
        x, y = 500 + x0 * math.cos(a) - y0 * math.sin(a), -200 + x0 * math.sin(a) + y0 * math.cos(a)
        return f'  <node id="{nid}" x="{x:.6f}" y="{y:.6f}" type="priority"{extra}/>\n'

    (folder / "m.nod.xml").write_text("<nodes>\n" + node("a", 0) + node("b", merge_m, ' radius="0"')
                                      + node("c", merge_m + exit_m) + "</nodes>\n")
    (folder / "m.edg.xml").write_text(
        "<edges>\n"
        f'  <edge id="e1" from="a" to="b" numLanes="2" width="{lane_width_m}" speed="33.33" spreadType="right"/>\n'
        f'  <edge id="e2" from="b" to="c" numLanes="1" width="{lane_width_m}" speed="33.33" spreadType="right"/>\n'
        "</edges>\n")
    return build_network(folder, folder / "m.net.xml")


@pytest.fixture(scope="module")
def recorded(display, tmp_path_factory):
    """The paper's default merge (first 7 s) in sumo-gui with frames every 50 steps."""
    tmp = tmp_path_factory.mktemp("recorded")
    net = build_network(default_network().parent, tmp / "merge.net.xml")
    config = RunConfig(network=str(net), max_time_s=7.0, gui=True)
    frames = tmp / "frames"
    result = run(config, view=ViewOptions(record_dir=str(frames), record_every=50))
    result.write(tmp / "run")
    return tmp, result, frames


def test_frames_show_both_vehicles_large_with_their_plans(recorded):
    tmp, result, frames = recorded
    files = sorted(frames.glob("frame_*.png"))
    assert [f.name for f in files] == expected_frames(result.summary, 50) and len(files) == 8
    for f in files:
        for role in ("merge", "through"):
            assert colour_pixels(f, VEHICLE_RGB[role]) >= MIN_VEHICLE_PX, (f.name, role)
            assert colour_pixels(f, PLAN_COLOURS[role], tol=20) >= 100, (f.name, role, "plan line")


def test_a_gui_run_with_a_view_is_the_same_run(recorded):
    """The view only reads the drivers: the trace equals a libsumo run without a view."""
    tmp, result, _ = recorded
    plain = run(RunConfig(network=result.summary["config"]["network"], max_time_s=7.0))
    cols = ["t", "x", "y", "heading", "speed", "u_accel", "u_brake", "u_steer", "risk_collision"]
    pd.testing.assert_frame_equal(result.trace[cols].reset_index(drop=True), plain.trace[cols].reset_index(drop=True),
                                  check_exact=True)


def test_replay_places_the_vehicles_at_the_traces_poses(recorded, tmp_path):
    tmp, result, _ = recorded
    frames = tmp_path / "replay"
    assert main(["replay", str(tmp / "run"), "--record", str(frames), "--record-every", "100",
                 "--window", "800x600"]) == 0
    from cei_sumo.runs.replay import load_run, replay

    again = replay(load_run(tmp / "run"))  # libsumo, no window
    assert again.steps == result.trace["t"].nunique()
    assert again.max_position_error_m < 0.01 and again.max_model_error_m < 0.01
    files = sorted(frames.glob("frame_*.png"))
    assert len(files) == len(range(0, again.steps - 1, 100))
    for role in ("merge", "through"):
        assert colour_pixels(files[1], VEHICLE_RGB[role]) >= MIN_VEHICLE_PX, role


def test_animate_writes_a_looping_gif(recorded, tmp_path):
    from PIL import Image

    _, _, frames = recorded
    out = tmp_path / "merge.gif"
    assert main(["animate", str(frames), "--out", str(out), "--width", "480"]) == 0
    with Image.open(out) as gif:
        assert gif.n_frames == 8 and gif.width == 480 and gif.info.get("loop") == 0
    assert out.stat().st_size < 3e6


def test_plugin_show_draws_for_driven_vehicles_and_removes_on_hand_back_and_detach(display, tmp_path):
    import traci

    from cei_sumo.control.plugin import CEIPlugin
    from cei_sumo.sumo.bridge import sumo_binary

    src = Path(__file__).resolve().parents[1] / "networks" / "onramp"
    net = tmp_path / "onramp.net.xml"
    subprocess.run([netconvert_binary(), "-c", str(src / "onramp.netccfg"),
                    "-o", str(net)], check=True, cwd=src, capture_output=True)
    routes = tmp_path / "user.rou.xml"
    routes.write_text(
        '<routes>\n  <vType id="car" length="4.4" width="1.8" accel="2.6" decel="4.5" sigma="0"/>\n'
        '  <vType id="cei" length="4.4" width="1.8" accel="1.5" decel="4.5" sigma="0"/>\n'
        '  <route id="main" edges="up acc down"/>\n  <route id="onramp" edges="ramp acc down"/>\n'
        '  <vehicle id="t0" type="car" route="main" depart="0" departSpeed="27"/>\n'
        '  <vehicle id="m" type="cei" route="onramp" depart="3" departSpeed="20" departPos="150"/>\n'
        '  <vehicle id="m2" type="cei" route="onramp" depart="4" departSpeed="20" departPos="150"/>\n'
        "</routes>\n")
    traci.start([sumo_binary(gui=True), "-n", str(net), "-r", str(routes), "--step-length", "0.02",
                 "--start", "--quit-on-end", "--no-step-log", "true", "--no-warnings", "true"], label="view-plugin")
    conn = traci.getConnection("view-plugin")
    try:
        cei = CEIPlugin(vtypes=["cei"], show=True).attach(conn, listen=True)
        seen, handed_back_while_other_driven = set(), False
        while conn.simulation.getTime() < 40 and not handed_back_while_other_driven:
            conn.simulationStep()
            ours = [p for p in conn.polygon.getIDList() if p.startswith(PREFIX)]
            owners = {p.split(":")[1] for p in ours}
            drawn = {vid for vid, d in cei.driven.items() if d.handover_since_s is None}
            assert owners == drawn  # drawings exist exactly for the vehicles being driven
            seen |= {(p.split(":")[1], p.split(":")[2].rstrip("0123456789")) for p in ours}
            handed_back = {vid for vid, r in cei.records.items() if r.hand_back_reason}
            handed_back_while_other_driven = bool(handed_back) and bool(drawn)
        assert {(v, kind) for v in ("m", "m2") for kind in ("plan", "belief", "risk")} <= seen
        assert handed_back_while_other_driven
        cei.detach()
        assert not [p for p in conn.polygon.getIDList() if p.startswith(PREFIX)]
        assert not [p for p in conn.poi.getIDList() if p.startswith(PREFIX)]
    finally:
        conn.close()


def test_held_out_network_view_follows_the_rotated_road(display, tmp_path):
    """Another lane width, merge length and orientation: both vehicles stay large in every frame."""
    net = rotated_network(tmp_path / "net")
    frames = tmp_path / "frames"
    result = run(RunConfig(network=str(net), gap_m=15.0, dv_kmh=10.0, max_time_s=4.0, gui=True),
                 view=ViewOptions(window_px=(1024, 600), record_dir=str(frames), record_every=50))
    files = sorted(frames.glob("frame_*.png"))
    assert [f.name for f in files] == expected_frames(result.summary, 50) and len(files) >= 3
    for f in files:
        for role in ("merge", "through"):
            assert colour_pixels(f, VEHICLE_RGB[role]) >= MIN_VEHICLE_PX, (f.name, role)


@pytest.mark.slow
def test_batch_run_replays_from_its_trace(tmp_path):
    """~17 s: a batch's worker process builds its planner first."""
    scenario = tmp_path / "tiny.toml"
    scenario.write_text('name = "tiny"\nseed = 3\nrepetitions = 1\nmax_time_s = 2.0\n'
                        '[merge]\ncontroller = "cei"\n[through]\ncontroller = "cei"\n')
    out = tmp_path / "batch"
    assert main(["batch", str(scenario), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    (run_trace,) = sorted((out / "runs").glob("*.parquet"))
    from cei_sumo.runs.replay import load_run, replay

    recorded = load_run(run_trace)
    again = replay(recorded)
    assert again.steps == recorded.trace["t"].nunique() and again.max_position_error_m < 0.01


def test_bad_view_and_animate_input_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["run", "--window", "1280by720", "--max-time", "1", "--out", str(tmp_path / "run")]) == 2
    assert not (tmp_path / "run").exists()
    assert capsys.readouterr().err.strip().startswith("cei-sumo: error: --window: expected WIDTHxHEIGHT")
    assert main(["animate", str(tmp_path), "--out", str(tmp_path / "a.gif")]) == 2
    assert "no frames" in capsys.readouterr().err
    (tmp_path / "frame_000000.png").write_bytes(b"")
    assert main(["animate", str(tmp_path), "--out", str(tmp_path / "a.avi")]) == 2
    assert "--out: expected a .gif or .mp4" in capsys.readouterr().err
    assert main(["replay", str(tmp_path)]) == 2
    assert "expected a cei-sumo run folder" in capsys.readouterr().err


def test_view_helpers():
    assert parse_window("800x600") == (800, 600)
    with pytest.raises(ValueError):
        parse_window("80x60")
    rho = 0.6
    assert [risk_level(r, rho) for r in (0.0, 0.44, 0.46, 0.6, 0.61)] == [0, 0, 1, 1, 2]

    class B:  # a belief of 250 points at 50 Hz: lane 1 weighted, lane 0 only from 2 s on
        t_s = np.arange(1, 251) * 0.02
        mu_m = 10.0 + 20.0 * t_s
        sigma_m = 0.25 * t_s**2
        gamma = np.stack([np.where(t_s >= 2.0, 0.5, 0.0), np.ones(250)], axis=1)

    bars = belief_bars(B, (1.0, 2.0, 3.0, 9.0), 0.02, 0.05)
    assert [(t, lane) for t, lane, *_ in bars] == [(1.0, 1), (2.0, 0), (2.0, 1), (3.0, 0), (3.0, 1)]
    t, lane, mu, sigma, g = bars[1]
    assert mu == pytest.approx(50.0) and sigma == pytest.approx(1.0) and g == 0.5


def _sumo_gui_children() -> list[int]:
    """Pids of sumo-gui processes started by this process."""
    me, out = os.getpid(), []
    for d in Path("/proc").iterdir():
        try:
            stat = (d / "stat").read_text()
        except (OSError, ValueError):
            continue
        name, ppid = stat[stat.index("(") + 1:stat.rindex(")")], int(stat[stat.rindex(")") + 2:].split()[1])
        if ppid == me and name.startswith("sumo-gui"):
            out.append(int(d.name))
    return out


def test_a_hung_recording_sumo_gui_is_killed_and_reported(recorded, tmp_path):
    """sumo-gui frozen (SIGSTOP, as in the upstream screenshot hang): the watchdog ends the run."""
    import signal
    import threading

    from cei_sumo.sumo.view import take_hang

    assert not take_hang()  # the recorded run did not hang

    def freeze():
        time.sleep(3.0)
        for pid in _sumo_gui_children():
            os.kill(pid, signal.SIGSTOP)

    threading.Thread(target=freeze, daemon=True).start()
    t0 = time.monotonic()
    with pytest.raises(Exception):
        run(RunConfig(network=recorded[1].summary["config"]["network"], max_time_s=7.0, gui=True),
            view=ViewOptions(record_dir=str(tmp_path / "frames"), hang_timeout_s=3.0))
    assert take_hang() and not take_hang()
    assert time.monotonic() - t0 < 60
    assert not _sumo_gui_children() or all(
        Path(f"/proc/{pid}/stat").read_text().split(")")[1].split()[0] == "Z" for pid in _sumo_gui_children())


def test_drawings_of_a_cei_driver_in_libsumo_plan_emergency_belief_risk_and_removal():
    """The drawing itself, without a window (polygons work in libsumo too): one real CEI driver."""
    import libsumo

    from cei_sumo.model.driver import CEIDriver
    from cei_sumo.params import DriverParams
    from cei_sumo.sumo.bridge import sumo_binary
    from cei_sumo.sumo.network import read_merge_network
    from cei_sumo.sumo.view import EMERGENCY_COLOUR, MergeView, RISK_COLOURS

    frame = read_merge_network(default_network())
    libsumo.start([sumo_binary(), "-n", frame.net_file, "--no-step-log", "true"])
    try:
        driver = CEIDriver(DriverParams(is_merging=True, rho=0.625), np.random.default_rng(1), 27.8)
        own, other = np.array([3.5, 120.0, math.pi / 2, 19.5]), np.array([0.0, 95.6, math.pi / 2, 27.8])
        driver.step(own, other, 0.0)
        view = MergeView(libsumo, frame, ViewOptions(follow=False))
        view.draw_driver("m", "merge", own, driver)
        ids = set(libsumo.polygon.getIDList())
        assert f"{PREFIX}m:plan" in ids and f"{PREFIX}m:risk:fill" in ids
        assert tuple(libsumo.polygon.getColor(f"{PREFIX}m:plan"))[:3] == PLAN_COLOURS["merge"]
        assert tuple(libsumo.polygon.getColor(f"{PREFIX}m:risk:fill"))[:3] == RISK_COLOURS[0]  # calm
        bars = belief_bars(driver.last_belief, (1.0, 2.0, 3.0), driver.step_s, 0.05)
        assert {f"{PREFIX}m:belief0:{t:g}:{lane}" for t, lane, *_ in bars} == {
            p for p in ids if p.startswith(f"{PREFIX}m:belief") and not p.endswith(":mu")}
        shape = np.array(libsumo.polygon.getShape(f"{PREFIX}m:plan"))
        planned = frame.to_net(driver.plan_states[1:, :2] + [0.2, 0.0])
        assert np.min(np.hypot(*(planned[:, None, :] - shape[None, :, :]).transpose(2, 0, 1)), axis=0).max() < 1e-3
        driver._emergency(own, driver.last_belief)  # the model's own emergency plan
        view.draw_driver("m", "merge", own, driver)
        assert tuple(libsumo.polygon.getColor(f"{PREFIX}m:plan"))[:3] == EMERGENCY_COLOUR
        assert libsumo.polygon.getLineWidth(f"{PREFIX}m:plan") > 0.5
        view.close()
        assert not [p for p in libsumo.polygon.getIDList() if p.startswith(PREFIX)]
    finally:
        libsumo.close()
