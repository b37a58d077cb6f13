"""The command line (cei_sumo.cli) as a user runs it: a subprocess of ``python -m cei_sumo.cli``.

Bad input must give exactly one line on stderr that names the option (or file) and the value,
and exit code 2; no traceback.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from cei_sumo.sumo.network import build_network, read_merge_network

REPO = Path(__file__).resolve().parents[1]
EXIT_BAD_INPUT = 2


def cei_sumo(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cei_sumo.cli", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=120)


@pytest.mark.sumo
def test_run_keep_lane_writes_trace_and_summary(tmp_path):
    proc = cei_sumo("run", "--controller", "keep-lane", "--lane-change-at", "265", "--out", "tmp", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "tmp"
    assert sorted(p.name for p in out.iterdir()) == ["summary.json", "trace.parquet"]
    summary = json.loads((out / "summary.json").read_text(), parse_constant=lambda c: pytest.fail(c))
    assert summary["config"]["merge_controller"] == summary["config"]["through_controller"] == "keep-lane"
    assert summary["config"]["scripted_lane_change_y_m"] == 265.0
    assert summary["end_reason"] == "end_of_road" and summary["merged"] is True
    trace = pd.read_parquet(out / "trace.parquet")
    assert set(trace["vehicle"]) == {"merge", "through"}
    assert len(trace) == 2 * summary["steps"]
    # stdout: the outcome line and where the files went
    assert "merged behind the through vehicle" in proc.stdout
    assert str(Path("tmp") / "trace.parquet") in proc.stdout


def one_lane_network(folder: Path) -> Path:
    """A straight 1-lane road of 450 m: a valid SUMO network without a merge lane."""
    folder.mkdir()
    (folder / "road.nod.xml").write_text(
        '<nodes>\n  <node id="a" x="0" y="0" type="priority"/>\n'
        '  <node id="b" x="450" y="0" type="priority"/>\n</nodes>\n')
    (folder / "road.edg.xml").write_text(
        '<edges>\n  <edge id="road" from="a" to="b" numLanes="1" speed="33.33"/>\n</edges>\n')
    return build_network(folder)


def bad_run(args: list[str], cwd: Path) -> str:
    proc = cei_sumo("run", "--controller", "keep-lane", "--out", "out", *args, cwd=cwd)
    assert proc.returncode == EXIT_BAD_INPUT, (proc.stdout, proc.stderr)
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (cwd / "out").exists()  # nothing written
    return lines[0]


def test_negative_gap_is_rejected_naming_option_and_value(tmp_path):
    line = bad_run(["--gap", "-5"], tmp_path)
    assert "--gap" in line and "-5" in line


def test_risk_threshold_above_one_is_rejected(tmp_path):
    line = bad_run(["--rho-merge", "1.5"], tmp_path)
    assert "--rho-merge" in line and "1.5" in line


def test_missing_network_file_is_rejected(tmp_path):
    line = bad_run(["--network", "/no/such/file.net.xml"], tmp_path)
    assert "--network" in line and "/no/such/file.net.xml" in line


def test_network_without_merge_lane_is_rejected(tmp_path):
    net = one_lane_network(tmp_path / "road")
    assert net.is_file()
    line = bad_run(["--network", str(net)], tmp_path)
    assert str(net) in line and "merge lane" in line


def test_net_build_rebuilds_a_copy_of_the_merge_network(tmp_path):
    src = tmp_path / "merge"
    shutil.copytree(REPO / "networks" / "merge", src)
    (src / "merge.net.xml").unlink()
    proc = cei_sumo("net", "build", str(src), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    built = src / "merge.net.xml"
    assert built.is_file()
    assert str(built) in proc.stdout
    rebuilt, committed = read_merge_network(built), read_merge_network(REPO / "networks" / "merge" / "merge.net.xml")
    for name in ("origin_net", "along_net", "lateral_net", "lane_width_m", "merge_lane_length_m", "road_length_m"):
        assert getattr(rebuilt, name) == pytest.approx(getattr(committed, name), abs=1e-6), name
    for name in ("route_edges", "merge_lane_id", "through_lane_id"):
        assert getattr(rebuilt, name) == getattr(committed, name), name
    assert (rebuilt.lane_width_m, rebuilt.merge_lane_length_m, rebuilt.road_length_m) == pytest.approx((3.5, 300, 450))


def test_net_build_of_a_folder_without_sources_fails_in_one_line(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = cei_sumo("net", "build", str(empty), cwd=tmp_path)
    assert proc.returncode == EXIT_BAD_INPUT
    assert len(proc.stderr.splitlines()) == 1 and str(empty) in proc.stderr


# -- per-role controllers (issue 6) -------------------------------------------------------------

@pytest.mark.sumo
def test_run_with_per_role_sumo_controllers(tmp_path):
    proc = cei_sumo("run", "--controller-merge", "sumo:SL2015", "--controller-through", "sumo:SL2015",
                    "--gap", "20", "--dv", "30", "--out", "sl", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "sl" / "summary.json").read_text())
    c = summary["config"]
    assert (c["merge_controller"], c["through_controller"], c["gap_m"]) == ("sumo:SL2015", "sumo:SL2015", 20.0)
    assert c["sumo_lateral_resolution_m"] == 0.8
    assert summary["merged_first"] is False  # SL2015 yields at a 20 m gap
    assert "sumo:SL2015 merging / sumo:SL2015 through" in proc.stdout


@pytest.mark.sumo
def test_per_role_flag_overrides_controller_and_lanechange_duration_is_passed(tmp_path):
    proc = cei_sumo("run", "--controller", "sumo:LC2013", "--controller-merge", "keep-lane", "--lane-change-at",
                    "220", "--lanechange-duration", "2.5", "--out", "o", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    c = json.loads((tmp_path / "o" / "summary.json").read_text())["config"]
    assert (c["merge_controller"], c["through_controller"]) == ("keep-lane", "sumo:LC2013")
    assert c["sumo_lanechange_duration_s"] == 2.5


@pytest.mark.parametrize("args, option, value", [
    (["--controller-merge", "sumo:IDM"], "--controller-merge", "sumo:IDM"),
    (["--controller-through", "CEI"], "--controller-through", "CEI"),
    (["--controller", "human"], "--controller", "human"),
    (["--controller", "sumo:LC2013", "--controller-through", "sumo:SL2015"], "--controller-through", "sumo:SL2015"),
    (["--lanechange-duration", "-1"], "--lanechange-duration", "-1"),
    (["--lateral-resolution", "0"], "--lateral-resolution", "0"),
])
def test_bad_controller_options_name_the_option(tmp_path, args, option, value):
    line = bad_run(args, tmp_path)
    assert line.startswith(f"cei-sumo: error: {option}:") and value in line


def test_cli_defaults_match_the_baseline_module():
    from cei_sumo import cli
    from cei_sumo.control import baseline

    assert cli.LANECHANGE_DURATION_S == baseline.LANECHANGE_DURATION_S
    assert cli.LATERAL_RESOLUTION_M == baseline.LATERAL_RESOLUTION_M
