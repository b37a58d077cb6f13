"""The README's user loop (examples/user_loop.py) end to end, and a short traffic scenario."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import numpy as np

from cei_sumo.runs.traffic import TrafficConfig, load_traffic, run_traffic, write_routes

pytestmark = pytest.mark.sumo
ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("backend", [[], ["--traci"]], ids=["libsumo", "traci"])
def test_readme_user_loop_runs_headless(backend):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / "user_loop.py"), *backend], capture_output=True,
                          text=True, env=env, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("cei.")]
    assert len(lines) == 2 and all(ln.endswith("(merged)") for ln in lines), proc.stdout


def test_readme_shows_the_user_loop():
    readme = (ROOT / "README.md").read_text()
    example = (ROOT / "examples" / "user_loop.py").read_text()
    cei_lines = [ln.strip() for ln in example.splitlines() if "# CEI" in ln and not ln.startswith('"""')]
    assert len(cei_lines) == 3
    for ln in cei_lines:
        assert ln.split("  #")[0] in readme


def test_traffic_scenario_file_parses():
    c = load_traffic(ROOT / "scenarios" / "traffic.toml")
    assert c.cei_every == 10 and c.lane_change_model == "LC2013" and Path(c.network).is_file()


def test_short_traffic_run_reports_flow_and_merges(tmp_path):
    c = TrafficConfig(duration_s=30.0, warmup_s=5.0, through_veh_per_h=1800, ramp_veh_per_h=720, cei_every=2)
    s = run_traffic(c, tmp_path)
    assert s["cei"] and s["merges"] >= 1 and (tmp_path / "summary.json").is_file()
    for k in ("throughput_veh_per_h", "mean_speed_mps", "mean_delay_s", "ramp_mean_delay_s", "steps_per_s"):
        assert s[k] == s[k], k  # not NaN
    assert 5.0 < s["mean_speed_mps"] < 35.0


def test_poisson_arrivals_are_common_random_numbers_across_cei_shares(tmp_path):
    import re

    def routes(share, seed=4):
        c = TrafficConfig(duration_s=600.0, arrivals="poisson", cei_share=share, seed=seed)
        c.validate()
        text = write_routes(c, tmp_path / f"r{share}_{seed}.rou.xml")[0].read_text()
        return re.findall(r'id="(\w+\.\d+)(\.cei)?" type="\w+" route="\w+" depart="([\d.]+)"', text)

    quarter, full = routes(0.25), routes(1.0)
    assert [(v, t) for v, _, t in quarter] == [(v, t) for v, _, t in full]  # same arrivals
    ramp = [t for v, _, t in full if v.startswith("ramp")]
    gaps = np.diff(np.array(ramp, dtype=float))
    assert len(ramp) > 60 and 0.4 < gaps.std() / gaps.mean() < 1.6  # exponential: cv about 1 (even: 0)
    cei_q = {v for v, c, _ in quarter if c}
    assert cei_q <= {v for v, c, _ in full if c} and 0.1 < len(cei_q) / len(ramp) < 0.4
    assert routes(1.0, seed=5) != full  # seeded


def test_traffic_config_validates_arrivals_and_share():
    for kw, name in ((dict(arrivals="uniform"), "arrivals"), (dict(cei_share=1.2), "cei_share")):
        with pytest.raises(ValueError, match=name):
            TrafficConfig(**kw).validate()


def test_traffic_file_is_validated_like_a_study_cell(tmp_path):
    """``cei-sumo traffic FILE`` reads its keys through the study's validator: one message naming
    the file, the key and the value (a string flow used to fail later with a TypeError)."""
    for text, key in (('[flows]\nramp_veh_per_h = "x"', "flows.ramp_veh_per_h"), ("repetitions = 3", "repetitions"),
                      ("[flows]\ncei_every = 2.5", "flows.cei_every")):
        path = tmp_path / "t.toml"
        path.write_text(text)
        with pytest.raises(ValueError, match=rf"^{re.escape(str(path))}: {re.escape(key)}: "):
            load_traffic(path)


def test_traffic_behaviours_are_named_on_in_traffic_runs_and_off_for_the_paper(tmp_path):
    """The behaviours the paper does not have (yielding through drivers, impatient waiting
    mergers) are a named parameter set: on by default in the plugin and traffic runs, off by name;
    the paper's pair runs drive CEIDriver, whose threshold is rho (no raise) unless a caller sets one."""
    from cei_sumo.control.plugin import CEIPlugin
    from cei_sumo.model.driver import CEIDriver
    from cei_sumo.params import PAPER_BEHAVIOUR, TRAFFIC_BEHAVIOUR, DriverParams

    assert TRAFFIC_BEHAVIOUR.yielding and TRAFFIC_BEHAVIOUR.impatience
    assert not PAPER_BEHAVIOUR.yielding and not PAPER_BEHAVIOUR.impatience
    assert CEIPlugin(vtypes=["cei"]).behaviour == TRAFFIC_BEHAVIOUR
    assert CEIPlugin(vtypes=["cei"], behaviour="paper").behaviour == PAPER_BEHAVIOUR
    driver = CEIDriver(DriverParams(rho=0.6), np.random.default_rng(0), 20.0)
    assert driver.rho == 0.6 and not driver.replan_requested
    path = tmp_path / "t.toml"
    path.write_text('[cei]\nbehaviour = "paper"\n')
    assert dict(load_traffic(path).cei)["behaviour"] == "paper"
    path.write_text('[cei]\nbehaviour = "polite"\n')
    with pytest.raises(ValueError, match=r"cei.behaviour: expected one of paper, traffic, got 'polite'"):
        load_traffic(path)
