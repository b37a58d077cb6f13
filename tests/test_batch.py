"""Batch runs (cei_sumo.runs.batch): results folder, resume, failures, determinism, Dask, kill -9.

Uses keep-lane and SUMO-baseline runs (0.1-0.3 s each) so that the machinery, not the planner,
is what takes the time. Determinism comparisons drop the wall-clock timing columns
(:func:`cei_sumo.runs.batch.timing_columns`).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from cei_sumo.runs import batch
from cei_sumo.runs.batch import BatchError, ResultStore, run_batch, timing_columns
from cei_sumo.runs.scenario import load_scenario

pytestmark = pytest.mark.sumo

KEEP_LANE = """
name = "tiny"
seed = 3
repetitions = {reps}
max_time_s = 12.0
[grid]
"through.gap_m" = [20, 40]
[merge]
controller = "keep-lane"
lane_change_at_y_m = 220
dv_kmh = 10
rho = {{ distribution = "normal", mean = 0.625, sd = 0.01 }}
[through]
controller = "{through}"
"""


def scenario_file(tmp_path: Path, reps: int = 3, through: str = "keep-lane", name: str = "s.toml",
                  extra: str = "") -> Path:
    path = tmp_path / name
    path.write_text(KEEP_LANE.format(reps=reps, through=through) + extra)
    return path


def comparable(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=timing_columns(df.columns)).sort_values("run_id").reset_index(drop=True)


def read_summary(out: Path) -> pd.DataFrame:
    return pd.read_parquet(out / "summary.parquet")


def read_ttc(out: Path) -> pd.DataFrame:
    return pd.read_parquet(out / "ttc_after_crossing.parquet")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted batch of the 6-run scenario on 1 worker."""
    tmp = tmp_path_factory.mktemp("reference")
    sc = load_scenario(scenario_file(tmp))
    report = run_batch(sc, tmp / "out", workers=1, progress=False)
    assert report.ran == 6 and report.failed == 0
    return tmp / "out", comparable(read_summary(tmp / "out"))


def test_results_folder_layout(reference, tmp_path):
    out, summary = reference
    sc = load_scenario(scenario_file(tmp_path))
    ids = [r.run_id for r in sc.runs]
    assert ids == ["c00_gap20_r000", "c00_gap20_r001", "c00_gap20_r002", "c01_gap40_r000", "c01_gap40_r001",
                   "c01_gap40_r002"]
    assert (out / "scenario.toml").read_bytes() == (tmp_path / "s.toml").read_bytes()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["scenario"]["sha256"] == sc.sha256 and manifest["n_runs"] == 6
    assert manifest["batches"][-1]["ran"] == 6 and manifest["batches"][-1]["cei_sumo_version"]
    for run_id in ids:
        trace = pd.read_parquet(out / "runs" / f"{run_id}.parquet")
        assert {"t", "vehicle", "x", "y", "heading", "speed", "accel", "steer", "lane"} <= set(trace.columns)
        row = json.loads((out / "runs" / f"{run_id}.json").read_text())
        assert row["run_id"] == run_id and row["status"] == "ok"
    assert list(summary["run_id"]) == ids
    for col in ("gap_m", "dv_kmh", "rho_merge", "rho_through", "seed", "merge_controller", "through_controller",
                "status", "error", "merged_first", "headway_at_crossing_m", "collision", "end_reason"):
        assert col in summary.columns, col
    assert set(summary["status"]) == {"ok"}
    assert summary["merged"].all()
    assert {"wall_time_s", "task_wall_s"} <= set(timing_columns(read_summary(out).columns))
    assert not list(out.glob("**/*.tmp"))


def test_the_ttc_series_file_holds_every_runs_series_after_its_crossing(reference):
    """ttc_after_crossing.parquet = the per-run series (written before the row) = the series of
    each trace (metrics.ttc_series_after_crossing); the new summary fields survive JSON."""
    from cei_sumo.runs.metrics import ttc_series_after_crossing

    out, summary = reference
    ttc = read_ttc(out)
    assert list(ttc.columns) == ["run_id", "sample", "t_since_crossing_s", "merge_behind", "gap_m",
                                 "closing_speed_mps", "ttc_s"]
    assert list(ttc["run_id"].unique()) == list(summary["run_id"])  # all six merged; sorted by run_id
    for run_id, part in ttc.groupby("run_id"):
        stored = pd.read_parquet(out / "runs" / f"{run_id}.ttc.parquet")
        pd.testing.assert_frame_equal(part.drop(columns="run_id").reset_index(drop=True), stored)
        again = ttc_series_after_crossing(pd.read_parquet(out / "runs" / f"{run_id}.parquet"))
        pd.testing.assert_frame_equal(stored, again)
        assert 21 <= len(stored) <= 51 and list(stored["sample"]) == list(range(len(stored)))  # to 5 s or the end
        row = summary.set_index("run_id").loc[run_id]
        assert row["ttc_2s_after_crossing_s"] == stored["ttc_s"].iloc[20]  # inf or finite, as stored
    for col in ("merge_speed_at_crossing_mps", "through_speed_at_crossing_mps", "ttc_2s_after_crossing_s"):
        assert summary[col].dtype == "float64" and summary[col].notna().all(), col
    assert summary["relaxed_after_crossing"].isna().all() == bool(summary["merged_first"].all())


def test_a_run_is_reproducible_alone(reference, tmp_path):
    """simulation.run(spec.config) in this process gives the batch's row (timings aside)."""
    from cei_sumo.runs.simulation import run

    out, summary = reference
    spec = load_scenario(scenario_file(tmp_path)).runs[4]
    result = run(spec.config)
    alone = result.summary
    row = summary.set_index("run_id").loc[spec.run_id]
    for key in ("end_reason", "collision", "duration_s", "steps", "merged_first", "headway_at_crossing_m",
                "y_at_crossing_m", "through_speed_change_mps"):
        assert row[key] == alone[key], key
    trace = pd.read_parquet(out / "runs" / f"{spec.run_id}.parquet")
    pd.testing.assert_frame_equal(trace, result.trace, check_dtype=False)


def test_a_few_rows_are_typed_like_the_whole_batch():
    """A summary of a few rows (``--limit 4``) where no run merges behind has the relaxation flags
    null in every row; they are still nullable booleans, as in the whole batch, so that the few
    rows equal the batch's first rows column for column. An all-null number stays float NaN."""
    from cei_sumo.runs.metrics import FLAGS_OR_NULL

    flags = {k: None for k in FLAGS_OR_NULL}
    few = batch._typed(pd.DataFrame([{**flags, "merged_first": True, "ttc_at_crossing_s": None},
                                     {**flags, "merged_first": True, "ttc_at_crossing_s": None}]))
    whole = batch._typed(pd.DataFrame([{**flags, "merged_first": True, "ttc_at_crossing_s": None},
                                       {**flags, "merged_first": True, "ttc_at_crossing_s": None},
                                       {"merged_first": False, "closing_after_crossing": False,
                                        "relaxed_after_crossing": False, "time_headway_grew_after_crossing": True,
                                        "ttc_at_crossing_s": 3.5}]))
    assert all(str(few[k].dtype) == "boolean" and few[k].isna().all() for k in FLAGS_OR_NULL if k != "merged_first")
    assert few["ttc_at_crossing_s"].dtype == "float64" and few["ttc_at_crossing_s"].isna().all()
    pd.testing.assert_frame_equal(few, whole.head(2))


def test_two_workers_give_the_same_summary(reference, tmp_path):
    sc = load_scenario(scenario_file(tmp_path))
    run_batch(sc, tmp_path / "out", workers=2, progress=False)
    pd.testing.assert_frame_equal(comparable(read_summary(tmp_path / "out")), reference[1])


def test_dask_local_cluster_gives_the_same_summary(reference, tmp_path):
    pytest.importorskip("dask.distributed")
    sc = load_scenario(scenario_file(tmp_path))
    report = run_batch(sc, tmp_path / "out", workers=2, engine="dask", progress=False)
    assert report.ran == 6 and report.failed == 0
    pd.testing.assert_frame_equal(comparable(read_summary(tmp_path / "out")), reference[1])
    pd.testing.assert_frame_equal(read_ttc(tmp_path / "out"), read_ttc(reference[0]))  # written by the client


def test_resume_runs_only_what_is_missing(reference, tmp_path):
    sc = load_scenario(scenario_file(tmp_path))
    out = tmp_path / "out"
    first = run_batch(sc, out, workers=2, limit=2, progress=False)
    assert (first.ran, len(read_summary(out))) == (2, 2)
    # a run killed between its trace and its row, and a temporary left by a killed writer:
    (out / "runs" / "c00_gap20_r002.parquet").write_bytes(b"partial")
    (out / "runs" / ".c01_gap40_r000.json.123.tmp").write_text("{")
    again = run_batch(sc, out, workers=2, progress=False)
    assert (again.already_done, again.ran) == (2, 4)
    assert not list(out.glob("runs/.*.tmp"))
    pd.testing.assert_frame_equal(comparable(read_summary(out)), reference[1])
    pd.testing.assert_frame_equal(read_ttc(out), read_ttc(reference[0]))
    assert run_batch(sc, out, workers=2, progress=False).ran == 0  # nothing left to do
    assert len(read_summary(out)) == 6


def test_failed_runs_are_recorded_retried_and_the_batch_goes_on(tmp_path):
    """A run that raises (SUMO rejects the vType) is a failed row; the other runs go on."""
    path = scenario_file(tmp_path, reps=1, through="sumo:LC2013",
                         extra='[through.vtype]\ncarFollowModel = "NoSuchModel"\n')
    text = path.read_text().replace('"through.gap_m" = [20, 40]',
                                    '"through.gap_m" = [20, 40]\n"through.vtype.carFollowModel" = ["Krauss", "NoSuchModel"]')
    path.write_text(text)
    sc = load_scenario(path)
    out = tmp_path / "out"
    report = run_batch(sc, out, workers=2, progress=False)
    assert (report.ran, report.failed) == (4, 2)
    summary = read_summary(out)
    failed = summary[summary["status"] == "failed"]
    assert list(failed["run_id"]) == ["c01_gap20_carFollowModelNoSuchModel_r000",
                                      "c03_gap40_carFollowModelNoSuchModel_r000"]
    assert failed["error"].str.contains("Unknown car following model 'NoSuchModel'").all()
    assert summary[summary["status"] == "ok"]["merged"].all()
    error = json.loads((out / "runs" / "c01_gap20_carFollowModelNoSuchModel_r000.error.json").read_text())
    assert "Traceback" in error["traceback"] and error["gap_m"] == 20
    retry = run_batch(sc, out, workers=2, progress=False)
    assert (retry.already_done, retry.ran, retry.failed) == (2, 2, 2)  # failures are retried
    assert len(read_summary(out)) == 4  # never twice


def test_transient_failure_succeeds_on_resume(tmp_path):
    net = tmp_path / "m.net.xml"
    from cei_sumo.sumo.network import default_network

    good = default_network().read_bytes()
    net.write_bytes(good)
    path = scenario_file(tmp_path, reps=1, extra="")
    path.write_text('network = "m.net.xml"\n' + path.read_text())
    sc = load_scenario(path)
    net.write_text("<net>broken")  # after validation: every run fails
    out = tmp_path / "out"
    report = run_batch(sc, out, workers=1, progress=False)
    assert report.failed == 2 and len(list(out.glob("runs/*.error.json"))) == 2
    net.write_bytes(good)
    report = run_batch(load_scenario(path), out, workers=1, progress=False)
    assert (report.ran, report.failed) == (2, 0)
    assert not list(out.glob("runs/*.error.json"))
    assert set(read_summary(out)["status"]) == {"ok"}


def test_a_different_scenario_is_refused(reference, tmp_path):
    out = reference[0]
    other = load_scenario(scenario_file(tmp_path, reps=4))
    with pytest.raises(BatchError, match=r"holds results of a different scenario"):
        run_batch(other, out, workers=1, progress=False)
    proc = subprocess.run([sys.executable, "-m", "cei_sumo.cli", "batch", str(tmp_path / "s.toml"), "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "different scenario" in proc.stderr


def test_a_foreign_folder_and_a_busy_folder_are_refused(tmp_path):
    sc = load_scenario(scenario_file(tmp_path))
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(BatchError, match="not a cei-sumo batch folder"):
        run_batch(sc, foreign, workers=1, progress=False)
    holder = ResultStore(tmp_path / "busy")
    holder.open(sc, {})
    try:
        with pytest.raises(BatchError, match="another batch is writing this folder"):
            run_batch(sc, tmp_path / "busy", workers=1, progress=False)
    finally:
        holder.close()


def _die_on_second_run(task):
    if task["run_id"].endswith("_r001"):
        os._exit(3)  # a worker that dies in native code
    return batch.execute(task)


def test_a_run_that_kills_its_worker_is_isolated_and_recorded(tmp_path):
    sc = load_scenario(scenario_file(tmp_path))
    tasks = [{"run_id": s.run_id, "config": s.config, "network_xml": None} for s in sc.runs]
    results = {}
    batch._run_processes(tasks, 2, lambda r: results.setdefault(r["run_id"], r), fn=_die_on_second_run)
    assert set(results) == {s.run_id for s in sc.runs}
    failed = sorted(k for k, r in results.items() if r["status"] == "failed")
    assert failed == ["c00_gap20_r001", "c01_gap40_r001"]
    assert all("WorkerDied" in results[k]["error"] for k in failed)


def _interruptible() -> None:
    # a batch started from a terminal gets SIGINT's default action; a test suite run in the
    # background (``.ci/run &``) inherits SIGINT ignored, and so would the batch under test
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _cli(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "cei_sumo.cli", "batch", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=_interruptible, **kw)


def _wait_for_results(out: Path, n: int, proc, timeout_s: float = 120) -> None:
    t0 = time.monotonic()
    while len(list(out.glob("runs/*.json"))) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout_s
        time.sleep(0.02)


def _group_gone(pgid: int, timeout_s: float = 10) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False


def test_sigkill_to_the_process_group_then_resume_equals_uninterrupted(tmp_path):
    """kill -9 of the whole batch at a moment when some runs are done; resume; compare."""
    path = scenario_file(tmp_path, reps=6, through="sumo:LC2013")  # 12 runs
    ref = tmp_path / "ref"
    run_batch(load_scenario(path), ref, workers=2, progress=False)
    out = tmp_path / "out"
    proc = _cli(path, "--out", out, "--workers", "2")
    _wait_for_results(out, 3, proc)
    time.sleep(0.07)  # somewhere in the middle of the next runs
    os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate()
    assert _group_gone(proc.pid)
    done = {p.name[: -len(".json")] for p in out.glob("runs/*.json")}
    assert 3 <= len(done) < 12
    for run_id in done:  # whatever counts as done is complete
        assert len(pd.read_parquet(out / "runs" / f"{run_id}.parquet")) > 0
    resume = _cli(path, "--out", out, "--workers", "2")
    stdout, stderr = resume.communicate(timeout=300)
    assert resume.returncode == 0, stderr
    assert f"ran {12 - len(done)} run(s)" in stdout
    pd.testing.assert_frame_equal(comparable(read_summary(out)), comparable(read_summary(ref)))
    assert not list(out.glob("**/*.tmp"))


def test_ctrl_c_stops_the_workers_and_keeps_the_summary(tmp_path):
    # 400 short runs (~80 s): long enough that the interrupt always lands mid-batch, also on a
    # loaded machine (with 20 runs the batch sometimes finished before the signal was sent)
    path = scenario_file(tmp_path, reps=200)
    out = tmp_path / "out"
    proc = _cli(path, "--out", out, "--workers", "2")
    _wait_for_results(out, 2, proc)
    os.killpg(proc.pid, signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert _group_gone(proc.pid)
    summary = read_summary(out)
    assert 2 <= len(summary) < 400 and set(summary["status"]) == {"ok"}
