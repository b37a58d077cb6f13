"""Traffic studies as batches (issue 13, deliverable 4): a traffic scenario with a grid and
repetitions, expanded into seeded runs, run by ``cei-sumo batch`` (real SUMO, real CEI solves)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cei_sumo.runs.batch import timing_columns
from cei_sumo.runs.scenario import ScenarioError, load_scenario

ROOT = Path(__file__).resolve().parents[1]
COLUMNS = ["run_id", "cei_share", "seed", "throughput_veh_per_h", "mean_speed_mps", "mean_delay_s",
           "ramp_mean_delay_s", "cei_merges", "cei_collisions", "sumo_collisions", "teleports", "real_time_factor"]
TINY = """kind = "traffic"
seed = 7
repetitions = 1
network = "onramp"
duration_s = 40.0
warmup_s = 2.0
[flows]
through_veh_per_h = 1800
ramp_veh_per_h = 900
arrivals = "poisson"
cei_share = 0.0
[grid]
"flows.cei_share" = [0.0, 1.0]
"""


def _cli(*args, cwd=ROOT):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "cei_sumo.cli", *args], capture_output=True, text=True, env=env,
                          cwd=cwd, timeout=600)


def test_study_expands_share_first_with_common_seeds_across_shares():
    s = load_scenario(ROOT / "scenarios" / "traffic-study.toml")
    shares = [r.config.cei_share for r in s.runs]
    assert sorted(set(shares)) == [0.0, 0.25, 0.5, 1.0] and shares[:3] == [0.0] * 3
    assert all(r.config.arrivals == "poisson" for r in s.runs)
    seeds = {}
    for r in s.runs:
        seeds.setdefault(r.repetition, set()).add(r.config.seed)
    assert len(seeds) >= 3 and all(len(v) == 1 for v in seeds.values())  # one seed per repetition, any share
    assert len({next(iter(v)) for v in seeds.values()}) == len(seeds)  # different seeds across repetitions
    assert s.runs[0].run_id < s.runs[-1].run_id and len({r.run_id for r in s.runs}) == len(s.runs)


def test_a_grid_over_flow_changes_the_seed_but_the_share_does_not(tmp_path):
    f = tmp_path / "g.toml"
    f.write_text(TINY.replace('"flows.cei_share" = [0.0, 1.0]',
                              '"flows.ramp_veh_per_h" = [600, 900]\n"flows.cei_share" = [0.0, 1.0]\n'
                              '"vtype.sigma" = [0.0]\n"cei.merge.rho" = [0.6]'))
    s = load_scenario(f)
    by = {(r.config.ramp_veh_per_h, r.config.cei_share): r.config.seed for r in s.runs}
    assert by[(600, 0.0)] == by[(600, 1.0)] and by[(900, 0.0)] == by[(900, 1.0)] and by[(600, 0.0)] != by[(900, 0.0)]
    assert dict(s.runs[0].config.vtype)["sigma"] == 0.0
    assert dict(dict(s.runs[0].config.cei)["merge_params"]) == {"rho": 0.6}
    bad = tmp_path / "b.toml"
    bad.write_text(f.read_text().replace('"cei.merge.rho"', '"cei.merge.nope"'))
    with pytest.raises(ScenarioError, match=r"grid\.cei\.merge\.nope\[0\]"):
        load_scenario(bad)


@pytest.mark.parametrize("grid, where", [
    ('"flows.bogus" = [1]', "grid.flows.bogus[0]"),
    ('"flows.cei_share" = [0.0, 1.5]', "grid.flows.cei_share[1]"),
    ('"vtype.notAnAttribute" = [1]', "grid.vtype.notAnAttribute[0]"),
    ('"repetitions" = [1, 2]', "grid.repetitions"),
])
def test_bad_grid_key_is_one_line_and_exit_2(tmp_path, grid, where):
    f = tmp_path / "bad.toml"
    f.write_text(TINY.replace('"flows.cei_share" = [0.0, 1.0]', grid))
    proc = _cli("batch", str(f), "--out", str(tmp_path / "out"))
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(f) in lines[0] and where in lines[0], proc.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.sumo
def test_tiny_traffic_batch_has_the_columns_and_is_the_same_on_1_and_2_workers(tmp_path):
    f = tmp_path / "tiny.toml"
    f.write_text(TINY)
    frames = []
    for workers in ("2", "1"):
        out = tmp_path / f"w{workers}"
        proc = _cli("batch", str(f), "--out", str(out), "--workers", workers, "--quiet")
        assert proc.returncode == 0, proc.stderr
        frames.append(pd.read_parquet(out / "summary.parquet"))
    df = frames[0]
    assert len(df) == 2 and set(COLUMNS) <= set(df.columns)
    assert list(df["cei_share"]) == [0.0, 1.0] and df["seed"].nunique() == 1  # common random numbers
    assert (df["status"] == "ok").all() and df.loc[1, "cei_vehicles"] > 0 and df.loc[0, "cei_vehicles"] == 0
    assert df.loc[0, "cei_merges"] == 0 and df.loc[1, "cei_merges"] >= 1
    assert (df["teleports"] == 0).all() and (df["cei_collisions"] == 0).all()
    assert (df["real_time_factor"] > 0).all() and (df["throughput_veh_per_h"] > 0).all()
    merges = pd.read_parquet(tmp_path / "w2" / "runs" / f"{df.loc[1, 'run_id']}.parquet")
    assert len(merges) == df.loc[1, "cei_merges"]
    keep = [c for c in df.columns if c not in timing_columns(df.columns)]
    pd.testing.assert_frame_equal(frames[0][keep], frames[1][keep])
    # resumable: the same command again runs nothing and keeps the rows
    proc = _cli("batch", str(f), "--out", str(tmp_path / "w2"), "--quiet")
    assert proc.returncode == 0 and "ran 0 run(s)" in proc.stdout
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "w2" / "summary.parquet")[keep], df[keep])
    # the report: flow against the share, intervals over seeds
    proc = _cli("report", str(tmp_path / "w2"))
    assert proc.returncode == 0, proc.stderr
    md = (tmp_path / "w2" / "report" / "report.md").read_text()
    assert (tmp_path / "w2" / "report" / "traffic_vs_share.png").stat().st_size > 10_000
    assert "| CEI share |" in md and "| 1 |" in md and "throughput (veh/h)" in md


def test_report_numbers_pair_each_share_with_share_0_of_the_same_seed():
    from cei_sumo.analysis.report.traffic import numbers

    rng = np.random.default_rng(1)
    rows = []
    for seed in range(5):
        level = rng.normal(2000, 300)  # arrival noise, common to both shares of a seed
        for share, effect in ((0.0, 0.0), (1.0, -50.0)):
            rows.append({"seed": seed, "cei_share": share, "group": "all runs", "real_time_factor": 1.0,
                         "throughput_veh_per_h": level + effect + rng.normal(0, 5), "mean_delay_s": 1.0,
                         "ramp_mean_delay_s": 2.0, "mean_speed_mps": 25.0, "cei_vehicles": 3, "cei_merges": 3,
                         "cei_collisions": 0, "sumo_collisions": 0, "teleports": 0,
                         "duration_s": 100.0, "wall_s": 50.0, "steps": 5000})
    df = pd.DataFrame(rows)
    e = numbers(df)["all runs"][1.0]
    raw, paired = e["throughput_veh_per_h"], e["throughput_veh_per_h_minus_share0"]
    diffs = df[df.cei_share == 1.0].throughput_veh_per_h.to_numpy() - df[df.cei_share == 0.0].throughput_veh_per_h.to_numpy()
    assert paired["mean"] == pytest.approx(diffs.mean())
    assert paired["low"] < -50 < paired["high"] and paired["high"] - paired["low"] < 0.1 * (raw["high"] - raw["low"])
    assert e["cei_merges"] == 15 and raw["n"] == 5 and e["real_time_factor_pooled"] == pytest.approx(2.0)


@pytest.mark.sumo
def test_the_study_with_limit_2_gives_two_rows_without_out(tmp_path):
    proc = _cli("batch", str(ROOT / "scenarios" / "traffic-study.toml"), "--limit", "2", "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    df = pd.read_parquet(tmp_path / "results" / "traffic-study" / "summary.parquet")
    assert len(df) == 2 and set(COLUMNS) <= set(df.columns) and (df["status"] == "ok").all()
    assert list(df["cei_share"]) == [0.0, 0.0] and df["seed"].nunique() == 2
