"""``cei-sumo traffic --sumocfg``: a user's own SUMO configuration with CEI merging (real SUMO)."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from cei_sumo.cli import main
from cei_sumo.runs.sumocfg import chosen, read_sumocfg, vtype_users

from motorways import build_motorway

ROUTES = """<routes>
  <vType id="car" length="4.4" width="1.8" sigma="0.5"/>
  <vType id="merger" length="4.4" width="1.8" accel="1.5" decel="6" speedFactor="1" maxSpeed="27.8"/>
  <vTypeDistribution id="mix"><vType id="van" length="6"/><vType id="small" length="4"/></vTypeDistribution>
  <flow id="main" type="car" from="up" to="s1" begin="0" end="{end}" probability="0.3" departLane="random"
        departSpeed="max"/>
  <flow id="onramp" type="merger" from="ramp1" to="s1" begin="0" end="{end}" probability="0.1" departSpeed="max"/>
  <trip id="x" type="mix" depart="1" from="up" to="s1"/>
</routes>
"""
CFG = """<configuration>
  <input><net-file value="m.net.xml"/><route-files value="r.rou.xml"/></input>
  <time><begin value="0"/><end value="{end}"/></time>
</configuration>
"""


def user_scenario(folder: Path, end_s: float = 60.0) -> Path:
    build_motorway(folder, lanes=2)
    (folder / "r.rou.xml").write_text(ROUTES.format(end=end_s - 10))
    (folder / "u.sumocfg").write_text(CFG.format(end=end_s))
    return folder / "u.sumocfg"


def test_config_files_and_vtype_users(tmp_path: Path) -> None:
    cfg = read_sumocfg(user_scenario(tmp_path))
    assert cfg.net_file == (tmp_path / "m.net.xml").resolve() and cfg.end_s == 60.0
    users = vtype_users(cfg.route_files)
    assert users["merger"] == 1 and users["car"] == 1
    assert users["van"] == 1 and users["small"] == 1  # through the vTypeDistribution


@pytest.mark.parametrize("args, message", [
    (["--sumocfg", "nope.sumocfg", "--cei-vtype", "merger"], "--sumocfg: no such file: nope.sumocfg"),
    (["--sumocfg", "{cfg}", "--cei-vtype", "bus"], "--cei-vtype: no vehicle, flow, trip or vTypeDistribution uses "
                                                   "vType 'bus'"),
    (["--sumocfg", "{cfg}", "--cei-vtype", "merger", "--cei-share", "1.5"], "--cei-share: expected a share in [0, 1]"),
    (["--sumocfg", "{cfg}", "--cei-vtype", "merger", "--cei-share", "-0.1"], "--cei-share: expected a share in [0, 1]"),
    (["--sumocfg", "{cfg}"], "--cei-vtype: required with --sumocfg"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, capsys, args, message) -> None:
    cfg = user_scenario(tmp_path)
    out = tmp_path / "out"
    code = main(["traffic", *[a.format(cfg=cfg) for a in args], "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and message in err and "\n" not in err, err
    assert not out.exists()  # nothing written


def test_a_missing_route_file_names_the_field(tmp_path: Path, capsys) -> None:
    cfg = user_scenario(tmp_path)
    (tmp_path / "r.rou.xml").unlink()
    assert main(["traffic", "--sumocfg", str(cfg), "--cei-vtype", "merger", "--out", str(tmp_path / "o")]) == 2
    assert "route-files: no such file" in capsys.readouterr().err


def test_the_share_is_a_seeded_nested_draw_per_vehicle() -> None:
    ids = [f"flow.{i}" for i in range(4000)]
    quarter = {v for v in ids if chosen(v, 0.25, 7)}
    half = {v for v in ids if chosen(v, 0.5, 7)}
    assert quarter <= half and abs(len(quarter) / 4000 - 0.25) < 0.03 and abs(len(half) / 4000 - 0.5) < 0.03
    assert quarter == {v for v in ids if chosen(v, 0.25, 7)}  # deterministic
    assert quarter != {v for v in ids if chosen(v, 0.25, 8)}  # seeded
    assert all(chosen(v, 1.0, 0) for v in ids[:10]) and not any(chosen(v, 0.0, 0) for v in ids[:10])


@pytest.mark.sumo
def test_users_scenario_runs_with_every_ramp_vehicle_cei(tmp_path: Path) -> None:
    cfg = user_scenario(tmp_path / "user", end_s=70.0)
    out = tmp_path / "out"
    assert main(["traffic", "--sumocfg", str(cfg), "--cei-vtype", "merger", "--seed", "3", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    merges = pd.read_parquet(out / "merges.parquet")
    assert s["cei"] and s["cei_vehicles"] >= 3 and s["teleports"] == 0 and s["sumo_collisions"] == 0
    assert s["merge_collisions"] == 0 and (merges["collision_with"] == "").all()
    merged = merges[merges["role"] == "merge"]
    assert len(merged) >= 3 and (merged["crossing_y_m"] < merged["take_over_y_m"] + 94.0).all()
    assert s["ramp_vehicles"] >= 1 and s["through_vehicles"] >= 5  # classified by the lane they enter in
    assert [a["merge_edge_id"] for a in s["areas"]] == ["s1-AddedOnRampEdge"]
    assert "ttc_min_after_crossing_s" in merges and "near_misses" in s
    assert s["real_time_factor"] > 0


@pytest.mark.sumo
def test_teleports_are_counted_over_the_whole_run(tmp_path: Path) -> None:
    """Two vehicles stopped side by side at the start of the merge area block the motorway; with
    SUMO's time-to-teleport at 2 s the vehicles waiting at the end of the edge before it teleport,
    one after the other. The summary counts every teleport of the run (as SUMO's own statistics
    output does), not those of its last step."""
    cfg = user_scenario(tmp_path / "user", end_s=40.0)
    routes = tmp_path / "user" / "r.rou.xml"
    blockers = "".join(f'  <vehicle id="block{i}" type="car" depart="0" departLane="{i}" departPos="5">'
                       f'<route edges="s1-AddedOnRampEdge s1"/><stop lane="s1-AddedOnRampEdge_{i}" endPos="6" '
                       f'duration="1000"/></vehicle>\n' for i in (1, 2))
    text = routes.read_text()  # departing at 0: before the flows (SUMO wants routes sorted by departure)
    routes.write_text(text.replace("  <flow", blockers + "  <flow", 1))
    cfg.write_text(cfg.read_text().replace("</configuration>", '  <processing><time-to-teleport value="2"/></processing>\n'
                                           '  <output><statistic-output value="stats.xml"/></output>\n</configuration>'))
    out = tmp_path / "out"
    assert main(["traffic", "--sumocfg", str(cfg), "--cei-vtype", "merger", "--no-cei", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    import xml.etree.ElementTree as ET

    sumo_total = int(ET.parse(tmp_path / "user" / "stats.xml").getroot().find("teleports").get("total"))
    assert sumo_total >= 2 and s["teleports"] == sumo_total, (s["teleports"], sumo_total)


@pytest.mark.sumo
def test_a_route_error_during_the_run_is_one_line_exit_2_and_the_summary_is_kept(tmp_path: Path, capfd) -> None:
    """A vehicle whose route does not fit the network (its edges are not connected) departs
    during the run: SUMO stops; the command says which file, which vehicle and SUMO's message
    in one line, exits with 2, and keeps the summary of the run so far, marked incomplete."""
    cfg = user_scenario(tmp_path / "user", end_s=60.0)
    routes = tmp_path / "user" / "r.rou.xml"
    routes.write_text(routes.read_text().replace(
        "</routes>", '  <vehicle id="wrongway" type="car" depart="25"><route edges="s1 up"/></vehicle>\n</routes>'))
    cfg.write_text(cfg.read_text().replace("</configuration>", '  <processing><route-steps value="5"/></processing>\n'
                                           "</configuration>"))
    out = tmp_path / "out"
    code = main(["traffic", "--sumocfg", str(cfg), "--cei-vtype", "merger", "--out", str(out)])
    err = [line for line in capfd.readouterr().err.splitlines() if not line.startswith("Warning:")]
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"cei-sumo: error: {routes.resolve()}: vehicle wrongway: ") and "no valid route" in err[0]
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is False and "wrongway" in s["error"] and s["steps"] > 0  # the run up to the error


@pytest.mark.sumo
def test_summary_names_what_became_of_the_cei_vehicles_and_honours_begin_end_warmup(tmp_path: Path, capsys) -> None:
    cfg = user_scenario(tmp_path / "user", end_s=70.0)
    out = tmp_path / "out"
    assert main(["traffic", "--sumocfg", str(cfg), "--cei-vtype", "merger", "--seed", "3", "--begin", "5",
                 "--end", "45", "--warmup", "15", "--out", str(out)]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is True and s["steps"] == 2000  # 40 s from --begin 5 to --end 45
    assert s["config"]["begin_s"] == 5.0 and s["config"]["end_s"] == 45.0 and s["config"]["warmup_s"] == 15.0
    assert s["cei_vehicles_selected"] >= s["cei_vehicles_driven"] >= s["cei_merged"] >= 1
    assert s["merges_stalled"] == 0 and s["merge_collisions"] == 0
    for words in (f"{s['cei_vehicles_selected']} selected", f"{s['cei_vehicles_driven']} driven",
                  f"{s['cei_merged']} merged by the model", f"{s['merges_stalled']} stalled", "0 collisions"):
        assert words in line, (words, line)
    # warm-up excluded: fewer vehicles in the flow metrics than entered the merge area
    assert 0 < s["vehicles"] < s["vehicles_in_merge_area"]
    # delays against the edge's own limit (33.33 m/s) and each vehicle's speedFactor: never the
    # negative delays of a fixed 27.8 m/s reference (-0.56 s over this 94 m area at 33.33 m/s)
    assert s["merge_area_speed_limit_mps"] == pytest.approx(33.33)
    assert s["mean_delay_s"] > -0.1 and s["through_mean_delay_s"] > -0.1


def test_warm_up_is_excluded_from_the_flow_metrics() -> None:
    from cei_sumo.runs.flow import FlowCounter

    c = FlowCounter("e", speed_limit_mps=30.0)
    # "a" enters during the warm-up, "b" and "c" after it; "b" drives at its free-flow speed,
    # "c" (speedFactor 0.9 -> 27 m/s) takes 1 s longer than 90 m at 27 m/s
    c.entered, c.left = {"a": 5.0, "b": 20.0, "c": 30.0}, {"a": 8.0, "b": 23.0, "c": 30.0 + 90 / 27 + 1.0}
    c.entry, c.v_ref = {"a": "ramp", "b": "through", "c": "ramp"}, {"a": 30.0, "b": 30.0, "c": 27.0}
    m = c.metrics(90.0, warmup_s=10.0, end_s=100.0)
    assert m["vehicles"] == 2 and m["ramp_vehicles"] == 1 and m["through_vehicles"] == 1
    assert m["mean_delay_s"] == pytest.approx(0.5) and m["ramp_mean_delay_s"] == pytest.approx(1.0)
    assert m["through_mean_delay_s"] == pytest.approx(0.0)
    assert m["throughput_veh_per_h"] == pytest.approx(2 / (90 / 3600))


@pytest.mark.sumo
def test_selected_vehicles_whose_routes_pass_no_merge_area_are_counted_and_warned_about_once(tmp_path: Path,
                                                                                              capsys) -> None:
    """Two CEI-typed vehicles start downstream of the merge area (edge ``s1``): selected, never
    driven; the plugin warns once (at the first) and the summary counts both."""
    cfg = user_scenario(tmp_path / "user", end_s=30.0)
    routes = tmp_path / "user" / "r.rou.xml"
    routes.write_text(routes.read_text().replace("</routes>", "".join(
        f'  <vehicle id="{v}" type="merger" depart="{t}"><route edges="s1"/></vehicle>\n'
        for v, t in (("past1", 2), ("past2", 4))) + "</routes>"))
    out = tmp_path / "out"
    with pytest.warns(UserWarning, match=r"'past1'.s route passes none of the network's 1 merge area") as record:
        assert main(["traffic", "--sumocfg", str(cfg), "--cei-vtype", "merger", "--out", str(out)]) == 0
    assert sum("passes none of the network" in str(w.message) for w in record) == 1  # once
    s = json.loads((out / "summary.json").read_text())
    assert s["cei_selected_without_area"] == 2 and s["cei_vehicles_selected"] >= s["cei_vehicles_driven"] + 2
    assert "2 whose routes pass no merge area" in capsys.readouterr().out
