"""Read batch results folders for the report: summary rows, model groups, traces.

A results folder is what ``cei-sumo batch`` writes (:class:`cei_sumo.runs.batch.ResultStore`):
``summary.parquet`` (one row per run, done or failed), ``ttc_after_crossing.parquet`` (the TTC
series after each crossing, Fig. 6; newer batches) and ``runs/<run_id>.parquet`` (traces; not
committed).
Several folders can be read together. Runs are grouped by their **model**, the pair
``(merge_controller, through_controller)`` (e.g. ``cei / cei``, ``sumo:LC2013 / sumo:LC2013``);
the same pair in two folders is kept apart by the folder name. With one group the report is the
paper's; with several it compares them side by side.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ...runs.metrics import (FLAGS_OR_NULL, THROUGH_SPEED_TOLERANCE_MPS, TTC_SERIES_EVERY_S, TTC_WINDOW_S,
                       ttc_series_after_crossing)

REQUIRED_COLUMNS = ("run_id", "status", "gap_m", "dv_kmh", "merged", "merged_first", "headway_at_crossing_m")
"""Columns the report cannot do without (every summary written by ``cei-sumo batch`` has them)."""

TRACE_COLUMNS = ["t", "vehicle", "x", "y", "speed"]

RELAXATION_FIELDS = ("ttc_2s_after_crossing_s", "relaxed_after_crossing", "merge_speed_at_crossing_mps",
                     "through_speed_at_crossing_mps")
"""Summary fields of the relaxation check (issue 14); summaries written before them lack them."""

TTC_SERIES_FILE = "ttc_after_crossing.parquet"
TTC_SERIES_COLUMNS = ["sample", "t_since_crossing_s", "ttc_s", "run_id", "group", "gap_m", "dv_kmh"]


class ReportInputError(ValueError):
    """A results folder the report cannot read: one line naming the path (exit code 2)."""


@dataclass
class Results:
    """The runs of one or more results folders.

    ``runs``: the summary rows of all folders with the added columns ``group`` (model label),
    ``folder`` (results folder) and ``condition`` (``"gap 30 m, dv 30 km/h"``); outcome columns
    that an older summary lacks are derived where possible (``through_kept_speed`` from
    ``through_speed_change_mps``) or NaN. ``lacking``: per folder, the
    :data:`RELAXATION_FIELDS` its summary lacks (folders that have them all are left out).
    """

    runs: pd.DataFrame
    folders: list[Path]
    lacking: dict[str, list[str]] = None

    @property
    def has_relaxation_fields(self) -> bool:
        """Every folder's summary has the :data:`RELAXATION_FIELDS`."""
        return not self.lacking

    @property
    def groups(self) -> list[str]:
        """Model labels in order of first appearance."""
        return list(dict.fromkeys(self.runs["group"]))

    @property
    def ok(self) -> pd.DataFrame:
        """The runs that finished (``status == "ok"``)."""
        return self.runs[self.runs["status"] == "ok"]

    def conditions(self) -> tuple[list[float], list[float]]:
        """The initial gaps (m) and speed differences (km/h) present, sorted."""
        return sorted(self.runs["gap_m"].dropna().unique()), sorted(self.runs["dv_kmh"].dropna().unique())

    def trace(self, row: pd.Series) -> pd.DataFrame | None:
        """The run's trace (``t, vehicle, x, y, speed``), or None if it is missing or unreadable."""
        path = Path(row["folder"]) / "runs" / f"{row['run_id']}.parquet"
        try:
            return pd.read_parquet(path, columns=TRACE_COLUMNS)
        except (OSError, ValueError, KeyError):
            return None

    def stored_ttc(self, folder: str) -> pd.DataFrame | None:
        """The folder's ``ttc_after_crossing.parquet`` (``run_id``, ``sample``, ...), or None."""
        try:
            return pd.read_parquet(Path(folder) / TTC_SERIES_FILE)
        except (OSError, ValueError, KeyError):
            return None

    def behind_ttc(self, computed: dict | None = None) -> tuple[pd.DataFrame, int]:
        """The TTC series of the behind-merges over :data:`TTC_WINDOW_S` (Fig. 6) and the number
        of behind-merges that have none.

        From the folder's ``ttc_after_crossing.parquet`` when it holds the run, else computed from the
        run's trace with the same :func:`cei_sumo.runs.metrics.ttc_series_after_crossing` (``computed``:
        run index -> series already computed from it). Columns :data:`TTC_SERIES_COLUMNS`.
        """
        ok = self.ok
        behind = ok[ok["merged"].fillna(False) & (ok["merged_first"] == False)]  # noqa: E712
        parts, without = [], 0
        for folder, rows in behind.groupby("folder", sort=False):
            stored = self.stored_ttc(folder)
            by_run = dict(tuple(stored.groupby("run_id"))) if stored is not None else {}
            for index, row in rows.iterrows():
                series = by_run.get(row["run_id"])
                if series is None:
                    series = (computed or {}).get(index)
                if series is None:  # e.g. a run done by an older version: from its trace
                    trace = self.trace(row)
                    series = ttc_series_after_crossing(trace) if trace is not None else None
                if series is None or not len(series):
                    without += 1
                    continue
                series = series[series["sample"] <= round(TTC_WINDOW_S / TTC_SERIES_EVERY_S)]
                parts.append(series.assign(run_id=row["run_id"], group=row["group"], gap_m=row["gap_m"],
                                           dv_kmh=row["dv_kmh"])[TTC_SERIES_COLUMNS])
        ttc = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=TTC_SERIES_COLUMNS)
        return ttc, without


def _read_summary(folder: Path) -> pd.DataFrame:
    if not folder.exists():
        raise ReportInputError(f"{folder}: no such folder")
    if not folder.is_dir():
        raise ReportInputError(f"{folder}: not a folder (expected a cei-sumo batch results folder)")
    path = folder / "summary.parquet"
    if not path.is_file():
        raise ReportInputError(f"{folder}: no summary.parquet (not a cei-sumo batch results folder?)")
    try:
        summary = pd.read_parquet(path)
    except Exception as exc:  # pyarrow raises its own types for a damaged file
        raise ReportInputError(f"{path}: unreadable ({type(exc).__name__}: {str(exc).splitlines()[0]})") from None
    missing = [c for c in REQUIRED_COLUMNS if c not in summary.columns]
    if len(summary) and missing:
        raise ReportInputError(f"{path}: missing column {missing[0]!r} (written by another version?)")
    return summary


def _boolean(values: pd.Series) -> pd.Series:
    """A nullable boolean column from bools/None/NaN (JSON rows give object or boolean dtypes)."""
    return pd.array([None if pd.isna(v) else bool(v) for v in values], dtype="boolean")


def _complete(runs: pd.DataFrame) -> pd.DataFrame:
    """Types and the derived columns of :class:`Results`."""
    runs = runs.copy()
    for col in ("merge_controller", "through_controller"):
        if col not in runs:
            runs[col] = "unknown"
        runs[col] = runs[col].fillna("unknown").astype(str)
    for col in ("merged", "collision", "through_kept_speed", *FLAGS_OR_NULL):
        if col in runs:
            runs[col] = _boolean(runs[col])
    if "through_kept_speed" not in runs and "through_speed_change_mps" in runs:
        change = runs["through_speed_change_mps"]
        runs["through_kept_speed"] = pd.array([None if pd.isna(c) else bool(c <= THROUGH_SPEED_TOLERANCE_MPS)
                                               for c in pd.to_numeric(change, errors="coerce")], dtype="boolean")
    for col in ("y_at_crossing_m", "t_at_crossing_s", "ttc_at_crossing_s", "ttc_min_after_crossing_s", "ttc_min_s",
                "through_speed_change_mps", "through_speed_gain_mps", "through_speed_loss_mps",
                "lane_change_aborts", "rho_merge", "rho_through", "headway_at_crossing_m",
                "ttc_2s_after_crossing_s", "merge_speed_at_crossing_mps", "through_speed_at_crossing_mps",
                "time_headway_at_crossing_s", "time_headway_2s_after_crossing_s"):
        runs[col] = pd.to_numeric(runs[col], errors="coerce").astype(float) if col in runs else np.nan
    for col in ("collision", "through_kept_speed", "closing_after_crossing", "relaxed_after_crossing",
                "time_headway_grew_after_crossing"):
        if col not in runs:
            runs[col] = pd.array([None] * len(runs), dtype="boolean")
    runs["status"] = runs["status"].fillna("failed").astype(str)
    ok = runs["status"] == "ok"
    runs["merged"] = runs["merged"].fillna(False) & ok
    runs.loc[~runs["merged"], "merged_first"] = pd.NA
    return runs


def load_results(folders: list[str | Path]) -> Results:
    """Read and group the summaries of ``folders`` (:class:`Results`); raises
    :class:`ReportInputError` for a folder that is not a readable batch results folder."""
    if not folders:
        raise ReportInputError("no results folder given")
    paths = [Path(f) for f in folders]
    frames = []
    lacking = {}
    for path in paths:
        summary = _read_summary(path)
        missing = [c for c in RELAXATION_FIELDS if c not in summary.columns]
        if missing:
            lacking[str(path)] = missing
        if len(summary):
            summary["folder"] = str(path)
            frames.append(_complete(summary))
    runs = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    if runs.empty:
        raise ReportInputError(f"{paths[0] / 'summary.parquet'}: holds no runs")
    pair = runs["merge_controller"] + " / " + runs["through_controller"]
    folders_per_pair = runs.groupby(pair)["folder"].nunique()
    runs["group"] = [f"{p} [{Path(f).name}]" if folders_per_pair[p] > 1 else p for p, f in zip(pair, runs["folder"])]
    runs["condition"] = [f"gap {g:g} m, dv {d:g} km/h" for g, d in zip(runs["gap_m"], runs["dv_kmh"])]
    return Results(runs=runs.reset_index(drop=True), folders=paths, lacking=lacking)


def pooled_grid_keys(results: Results) -> list[str]:
    """Grid keys other than gap and dv (and the controllers): the report pools over them."""
    own = {"grid.through.gap_m", "grid.merge.dv_kmh", "grid.merge.controller", "grid.through.controller"}
    return [c[len("grid."):] for c in results.runs.columns
            if c.startswith("grid.") and c not in own and results.runs[c].nunique(dropna=True) > 1]
