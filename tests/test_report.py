"""``cei-sumo report`` (cei_sumo.analysis.report): figures, regressions and the paper's numbers.

One tiny real batch (4 keep-lane runs: merged ahead, merged behind, a collision before any
crossing) and one SUMO-baseline batch (2 LC2013 runs) are run once per module; other inputs are
constructed summaries (no traces) with a known answer. Numbers in ``report.md`` and
``report.json`` are checked against pandas / statsmodels computed here.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cei_sumo.runs.batch import run_batch
from cei_sumo.analysis.report import ReportInputError, build_report
from cei_sumo.runs.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]
FIGURES = ["fig3_traces.png", "fig4_velocity.png", "fig5_headway.png", "fig6_ttc.png", "fig7_merging_first.png"]

KEEP_LANE = """
name = "report-test"
seed = 5
repetitions = 1
max_time_s = 20.0
[grid]
"through.gap_m" = [20, 40]
"merge.dv_kmh" = [0, 40]
[merge]
controller = "keep-lane"
lane_change_at_y_m = 220
rho = { distribution = "normal", mean = 0.625, sd = 0.01 }
[through]
controller = "keep-lane"
"""

LC2013 = """
name = "report-lc2013"
seed = 5
repetitions = 1
[grid]
"through.gap_m" = [20, 40]
[merge]
controller = "sumo:LC2013"
[through]
controller = "sumo:LC2013"
"""


def cei_sumo(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cei_sumo.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=120)


def _batch(tmp: Path, text: str) -> Path:
    (tmp / "s.toml").write_text(text)
    result = run_batch(load_scenario(tmp / "s.toml"), tmp / "out", workers=1, progress=False)
    assert result.failed == 0
    return tmp / "out"


@pytest.fixture(scope="module")
def keep_lane(tmp_path_factory) -> Path:
    return _batch(tmp_path_factory.mktemp("keep_lane"), KEEP_LANE)


@pytest.fixture(scope="module")
def lc2013(tmp_path_factory) -> Path:
    return _batch(tmp_path_factory.mktemp("lc2013"), LC2013)


def constructed(folder: Path, rows: pd.DataFrame) -> Path:
    """A results folder holding only ``summary.parquet`` (no traces)."""
    folder.mkdir(parents=True)
    rows.to_parquet(folder / "summary.parquet", index=False)
    return folder


def synthetic_summary(n_per_cell: int, seed: int, outcome) -> pd.DataFrame:
    """CEI-like rows on the paper's 3 x 3 grid with ``merged_first = outcome(gap, dv, rho_m, rho_t, rng)``."""
    rng = np.random.default_rng(seed)
    rows = []
    for gap in (20.0, 30.0, 40.0):
        for dv in (20.0, 30.0, 40.0):
            for r in range(n_per_cell):
                rho_m, rho_t = rng.normal(0.625, 0.01), rng.normal(0.65, 0.01)
                first = bool(outcome(gap, dv, rho_m, rho_t, rng))
                rows.append({"run_id": f"g{gap:g}_d{dv:g}_r{r:03d}", "status": "ok", "gap_m": gap, "dv_kmh": dv,
                             "rho_merge": rho_m, "rho_through": rho_t, "merge_controller": "cei",
                             "through_controller": "cei", "merged": True, "merged_first": first,
                             "headway_at_crossing_m": (20.0 if first else -8.0) + rng.normal(0, 2),
                             "y_at_crossing_m": 250.0, "collision": False, "lane_change_aborts": 0,
                             "through_speed_change_mps": 0.1})
    return pd.DataFrame(rows)


@pytest.mark.sumo
def test_report_of_a_real_batch_has_the_figures_and_the_numbers(keep_lane, tmp_path):
    proc = cei_sumo("report", str(keep_lane), "--out", str(tmp_path / "rep"), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    rep = tmp_path / "rep"
    for name in FIGURES:
        assert (rep / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    md = (rep / "report.md").read_text()
    for name in FIGURES:
        assert f"]({name})" in md
    s = pd.read_parquet(keep_lane / "summary.parquet")
    merged = s[s["merged"].fillna(False).astype(bool)]
    behind = merged[~merged["merged_first"].astype(bool)]
    ahead = merged[merged["merged_first"].astype(bool)]
    assert len(behind) == 1 and len(ahead) == 2 and int(s["collision"].sum()) == 1  # what the scenario gives
    numbers = json.loads((rep / "report.json").read_text())["groups"]["keep-lane / keep-lane"]
    assert numbers["ok"] == 4 and numbers["merged"] == 3 and numbers["not_merged"] == 1
    assert numbers["collisions"] == 1
    assert numbers["merged_first"]["k"] == 2 and numbers["merged_first"]["n"] == 3
    assert numbers["headway_ahead_m"]["mean"] == pytest.approx(ahead["headway_at_crossing_m"].mean())
    assert numbers["headway_behind_m"]["mean"] == pytest.approx(behind["headway_at_crossing_m"].iloc[0])
    assert f"{ahead['headway_at_crossing_m'].mean():.1f} [" in md
    assert "| collisions | not reported | 1/4 |" in md
    assert f"2/3 = {2 / 3:.2f}" in md
    # the keep-lane runs have one rho pair per run but every condition once: gap/dv fit is tiny
    assert "| initial gap effect on merging first |" in md
    assert "no CEI driver" in md
    # a results folder outside the working directory is named, not given as a machine path
    assert f"Results: `{keep_lane.name}`" in md and str(keep_lane) not in md
    assert json.loads((rep / "report.json").read_text())["folders"] == [keep_lane.name]


@pytest.mark.sumo
def test_two_models_side_by_side(keep_lane, lc2013, tmp_path):
    report = build_report([keep_lane, lc2013], tmp_path / "rep")
    assert list(report.numbers) == ["keep-lane / keep-lane", "sumo:LC2013 / sumo:LC2013"]
    for slug in ("keep-lane-keep-lane", "sumo-lc2013-sumo-lc2013"):
        assert (tmp_path / "rep" / f"fig3_traces_{slug}.png").is_file()
        assert (tmp_path / "rep" / f"fig4_velocity_{slug}.png").is_file()
    md = report.markdown.read_text()
    assert "| quantity | paper | ours: keep-lane / keep-lane | ours: sumo:LC2013 / sumo:LC2013 |" in md
    assert "crossing position y (m), mean ± sd" in md and "min TTC after the crossing" in md
    lc = pd.read_parquet(lc2013 / "summary.parquet")
    kept = int(lc["through_kept_speed"].sum())
    assert report.numbers["sumo:LC2013 / sumo:LC2013"]["through_kept_speed"]["k"] == kept
    with pytest.raises(ReportInputError, match="no such folder"):
        build_report([keep_lane, tmp_path / "missing"], tmp_path / "rep2")


def test_regressions_match_statsmodels(tmp_path):
    import statsmodels.formula.api as smf

    def outcome(gap, dv, rho_m, rho_t, rng):
        return rng.random() < 1 / (1 + np.exp(-(0.15 * (gap - 30) - 0.1 * (dv - 30))))

    rows = synthetic_summary(30, 1, outcome)
    report = build_report([constructed(tmp_path / "res", rows)], tmp_path / "rep")
    data = rows.assign(y=rows["merged_first"].astype(int))
    kin = smf.logit("y ~ gap_m + dv_kmh", data).fit(disp=False)
    rho = smf.logit("y ~ rho_merge + rho_through", data).fit(disp=False)
    fits = report.numbers["cei / cei"]["logit"]
    for fit, ref in ((fits["kinematic"], kin), (fits["rho"], rho)):
        assert fit["problem"] is None and fit["n"] == len(rows)
        for name, c in fit["coefficients"].items():
            assert c["b"] == pytest.approx(ref.params[name], rel=1e-6)
            assert c["p"] == pytest.approx(ref.pvalues[name], rel=1e-4)
    md = report.markdown.read_text()
    assert f"b = {kin.params['gap_m']:+.3f}" in md and f"b = {kin.params['dv_kmh']:+.3f}" in md
    assert kin.params["gap_m"] > 0 and kin.pvalues["gap_m"] < 0.01
    assert "agrees in sign and significance" in md
    # no traces and no TTC series in a constructed folder: said, not a crash
    assert "left out of Figs. 3 and 4" in md and "left out of Fig. 6" in md


def test_perfect_separation_and_single_condition_are_reported(tmp_path):
    rows = synthetic_summary(5, 2, lambda gap, dv, rm, rt, rng: gap >= 40)
    report = build_report([constructed(tmp_path / "sep", rows)], tmp_path / "rep")
    assert "perfect separation" in report.numbers["cei / cei"]["logit"]["kinematic"]["problem"]
    assert "perfect separation" in report.markdown.read_text()

    one = synthetic_summary(8, 3, lambda gap, dv, rm, rt, rng: rng.random() < 0.5)
    one = one[(one["gap_m"] == 30) & (one["dv_kmh"] == 30)].astype({"merged": object, "merged_first": object})
    one.loc[one.index[0], ["status", "merged", "merged_first"]] = ["failed", None, None]
    one.loc[one.index[1], ["merged", "merged_first", "headway_at_crossing_m"]] = [False, None, np.nan]
    report = build_report([constructed(tmp_path / "one", one)], tmp_path / "rep1")
    n = report.numbers["cei / cei"]
    assert n["failed"] == 1 and n["not_merged"] == 1 and n["merged"] == 6
    assert n["logit"]["kinematic"]["problem"] == "not estimable: gap_m has a single value (30)"
    assert "not estimable: gap_m has a single value (30) — cannot compare" in report.markdown.read_text()


@pytest.mark.parametrize("make", ["missing", "no_summary", "bad_parquet"])
def test_bad_input_is_one_line_naming_the_path(tmp_path, make):
    target = tmp_path / "res"
    if make != "missing":
        target.mkdir()
    if make == "bad_parquet":
        (target / "summary.parquet").write_text("not parquet")
    proc = cei_sumo("report", str(target), cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(target) in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_notes_are_inserted_after_the_paper_table_with_headings_one_level_down(keep_lane, tmp_path):
    notes = tmp_path / "notes.md"
    notes.write_text("# What we calibrated\n\nWe set a_c = 0.5.\n\n## Tried\n\n- a_c = 1.0\n")
    proc = cei_sumo("report", str(keep_lane), "--out", str(tmp_path / "rep"), "--notes", str(notes), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "\n## What we calibrated\n" in md and "\n### Tried\n" in md and "We set a_c = 0.5." in md
    assert md.index("## The paper's numbers and ours") < md.index("## What we calibrated") < md.index("## Outcomes")


def test_unreadable_notes_are_one_line_naming_the_file(keep_lane, tmp_path):
    proc = cei_sumo("report", str(keep_lane), "--out", str(tmp_path / "rep"), "--notes",
                    str(tmp_path / "nope.md"), cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "--notes" in lines[0] and "nope.md" in lines[0], proc.stderr
    assert not (tmp_path / "rep" / "report.md").exists()


# -- relaxation (issue 14): the new summary fields, Fig. 6 from the stored TTC series ----------------


@pytest.mark.sumo
def test_relaxation_share_and_crossing_means_per_condition(keep_lane, tmp_path):
    report = build_report([keep_lane], tmp_path / "rep")
    s = pd.read_parquet(keep_lane / "summary.parquet")
    for col in ("ttc_2s_after_crossing_s", "relaxed_after_crossing", "merge_speed_at_crossing_mps",
                "through_speed_at_crossing_mps"):
        assert col in s.columns, col
    merged = s[s["merged"].fillna(False).astype(bool)]
    behind = merged[~merged["merged_first"].astype(bool)]
    ahead = merged[merged["merged_first"].astype(bool)]
    # the keep-lane behind-merge is 40 km/h slower: never closing, +inf 2 s later, not relaxed
    assert np.isposinf(behind["ttc_2s_after_crossing_s"]).all() and not behind["relaxed_after_crossing"].any()
    # ... but the gap opens: its time headway grows, the traffic-flow measure of relaxation
    assert (behind["time_headway_2s_after_crossing_s"] > behind["time_headway_at_crossing_s"]).all()
    assert behind["time_headway_grew_after_crossing"].all() and ahead["time_headway_grew_after_crossing"].isna().all()
    assert ahead["relaxed_after_crossing"].isna().all() and s["merge_speed_at_crossing_mps"].notna().sum() == 3
    relax = json.loads((tmp_path / "rep" / "report.json").read_text())["relaxation_per_condition"]
    assert [(r["gap_m"], r["dv_kmh"]) for r in relax] == [(20, 0), (20, 40), (40, 0), (40, 40)]
    by_cell = {(r["gap_m"], r["dv_kmh"]): r for r in relax}
    for (gap, dv), cell in s.groupby(["gap_m", "dv_kmh"]):
        r = by_cell[(gap, dv)]
        cb = cell[cell["merged"].fillna(False).astype(bool) & (cell["merged_first"] == False)]  # noqa: E712
        assert r["behind_merges"] == len(cb) and r["relaxed_behind"]["k"] == int(cb["relaxed_after_crossing"].sum())
        assert r["judged"] is False  # fewer than 10 behind-merges
        ca = cell[cell["merged_first"] == True]  # noqa: E712
        if len(ca):
            assert r["merge_speed_at_crossing_ahead_mps"]["mean"] == pytest.approx(ca["merge_speed_at_crossing_mps"].mean())
            assert r["ttc_2s_after_crossing_ahead_s"]["not_closing"] == int(np.isposinf(ca["ttc_2s_after_crossing_s"]).sum())
    g = report.numbers["keep-lane / keep-lane"]["relaxation"]
    assert g["behind_merges"] == 1 and g["relaxed_behind"]["k"] == 0 and g["conditions_judged"] == 0
    assert (g["time_headway_grew_behind"]["k"], g["time_headway_grew_behind"]["n"]) == (1, 1)
    assert g["merge_speed_at_crossing_behind_mps"]["mean"] == pytest.approx(behind["merge_speed_at_crossing_mps"].iloc[0])
    md = report.markdown.read_text()
    assert "## Relaxation after behind-merges" in md and "Relaxation holds in 0 of the 0 judged conditions." in md
    assert "| gap 20 m, dv 40 km/h | 1 | 0/1 = 0.00" in md or "| gap 40 m, dv 40 km/h | 1 | 0/1 = 0.00" in md
    assert "| relaxation after behind-merges |" in md and "lacks the fields" not in md


@pytest.mark.sumo
def test_fig6_comes_from_the_stored_ttc_series_without_traces(keep_lane, tmp_path):
    from cei_sumo.analysis.report.data import load_results

    stored = pd.read_parquet(keep_lane / "ttc_after_crossing.parquet")
    assert set(stored["run_id"]) == set(pd.read_parquet(keep_lane / "summary.parquet").query("merged == True")["run_id"])
    bare = tmp_path / "bare"
    bare.mkdir()
    for name in ("summary.parquet", "ttc_after_crossing.parquet"):
        (bare / name).write_bytes((keep_lane / name).read_bytes())
    from_traces, _ = load_results([keep_lane]).behind_ttc()  # keep_lane has traces and the file: uses the file
    without_file = tmp_path / "traces_only"
    (without_file / "runs").mkdir(parents=True)
    (without_file / "summary.parquet").write_bytes((keep_lane / "summary.parquet").read_bytes())
    for trace in (keep_lane / "runs").glob("*.parquet"):
        if not trace.name.endswith(".ttc.parquet"):
            (without_file / "runs" / trace.name).write_bytes(trace.read_bytes())
    computed, none_computed = load_results([without_file]).behind_ttc()
    read, none_read = load_results([bare]).behind_ttc()
    assert none_computed == none_read == 0 and len(read) == 21  # one behind-merge, samples 0..20 (2 s)
    cols = ["sample", "t_since_crossing_s", "ttc_s", "run_id", "gap_m", "dv_kmh"]
    pd.testing.assert_frame_equal(read[cols], computed[cols], check_dtype=False)
    pd.testing.assert_frame_equal(read[cols], from_traces[cols], check_dtype=False)
    report = build_report([bare], tmp_path / "rep")
    md = report.markdown.read_text()
    assert "left out of Figs. 3 and 4" in md and "left out of Fig. 6" not in md
    assert (tmp_path / "rep" / "fig6_ttc.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_summary_without_the_relaxation_fields_says_so_in_one_sentence(tmp_path):
    rows = synthetic_summary(4, 4, lambda gap, dv, rm, rt, rng: gap >= 30)
    report = build_report([constructed(tmp_path / "old", rows)], tmp_path / "rep")
    md = report.markdown.read_text()
    section = md[md.index("## Relaxation after behind-merges"):md.index("## Figures")].strip().splitlines()
    assert len([line for line in section[1:] if line.strip()]) == 1
    assert "lacks the fields `merge_speed_at_crossing_mps`, `relaxed_after_crossing`" in section[2]
    assert "not in this summary — cannot compare" in md
    assert report.numbers["cei / cei"]["relaxation"] is None
    assert json.loads((tmp_path / "rep" / "report.json").read_text())["relaxation_per_condition"] is None
