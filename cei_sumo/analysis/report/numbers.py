"""Every number of the report, per model group (plain dicts, written to ``report.json``).

Denominators: *ok runs* are runs with ``status == "ok"``; failed runs are only counted.
Who went first, the headway and the crossing are over the ok runs that merged (the merging
vehicle's centre crossed into the through lane), collisions included; the paper's counts out of
900 (merges without abort, through vehicle keeping its speed) are out of the ok runs.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ...runs.metrics import THROUGH_SPEED_TOLERANCE_MPS
from .stats import fit_logit, mean_interval, wilson_interval

RELAXATION_MIN_BEHIND = 10
"""Relaxation is judged in conditions with at least this many behind-merges (issue 14)."""
RELAXATION_MIN_SHARE = 0.5
"""... and holds in a condition when at least this share of its behind-merges relaxed."""

KINEMATIC_PREDICTORS = ["gap_m", "dv_kmh"]
RHO_PREDICTORS = ["rho_merge", "rho_through"]
DRIVER_STATS = ("replans", "emergency_plans", "solver_failures")


def _count(mask: pd.Series) -> int:
    return int(mask.fillna(False).astype(bool).sum())


def _proportion(k: int, n: int) -> dict:
    lo, hi = wilson_interval(k, n)
    return {"k": k, "n": n, "p": k / n if n else math.nan, "low": lo, "high": hi}


def _mean(values: pd.Series) -> dict:
    mean, lo, hi, n = mean_interval(values)
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return {"mean": mean, "low": lo, "high": hi, "n": n, "sd": float(v.std(ddof=1)) if n > 1 else math.nan,
            "median": float(np.median(v)) if n else math.nan}


def merging_first_table(runs: pd.DataFrame) -> pd.DataFrame:
    """Per group and condition: ``first`` (merged first), ``n`` (merged), ``p`` and its 95 % interval."""
    merged = runs[(runs["status"] == "ok") & runs["merged"].fillna(False)]
    rows = []
    for (group, gap, dv), g in merged.groupby(["group", "gap_m", "dv_kmh"], sort=True):
        k, n = _count(g["merged_first"]), len(g)
        prop = _proportion(k, n)
        y = _mean(g["y_at_crossing_m"])
        rows.append({"group": group, "gap_m": gap, "dv_kmh": dv, "first": k, "n": n, "p": prop["p"],
                     "low": prop["low"], "high": prop["high"], "y_at_crossing_mean_m": y["mean"]})
    return pd.DataFrame(rows, columns=["group", "gap_m", "dv_kmh", "first", "n", "p", "low", "high",
                                       "y_at_crossing_mean_m"])


def _finite_mean(values: pd.Series) -> dict:
    """:func:`_mean` over the finite values, with ``not_closing``: how many are ``+inf``."""
    v = pd.to_numeric(values, errors="coerce").astype(float)
    return {**_mean(v), "not_closing": int(np.isposinf(v).sum())}


def _merges(ok: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """The runs that merged, and of those the behind- and the ahead-merges."""
    merged = ok[ok["merged"].fillna(False)]
    behind = merged[merged["merged_first"] == False]  # noqa: E712 (nullable boolean)
    ahead = merged[merged["merged_first"] == True]  # noqa: E712
    return merged, behind, ahead


def relaxation_numbers(runs: pd.DataFrame) -> dict:
    """The relaxation check and the means of the crossing fields over one set of runs (ok ones
    that merged are used): behind-merges, relaxed among them (:func:`cei_sumo.runs.metrics.relaxed`),
    TTC at and 2 s after the crossing, both speeds at the crossing, behind and ahead; the
    follower's time headway at and 2 s after the crossing and whether it grew (behind-merges of
    summaries that have the field)."""
    _, behind, ahead = _merges(runs[runs["status"] == "ok"])
    return {
        "behind_merges": len(behind),
        "ahead_merges": len(ahead),
        "relaxed_behind": _proportion(_count(behind["relaxed_after_crossing"]), len(behind)),
        "time_headway_grew_behind": _proportion(_count(behind["time_headway_grew_after_crossing"]),
                                                int(behind["time_headway_grew_after_crossing"].notna().sum())),
        "time_headway_at_crossing_behind_s": _mean(behind["time_headway_at_crossing_s"]),
        "time_headway_2s_after_crossing_behind_s": _mean(behind["time_headway_2s_after_crossing_s"]),
        "ttc_at_crossing_behind_s": _finite_mean(behind["ttc_at_crossing_s"]),
        "ttc_2s_after_crossing_behind_s": _finite_mean(behind["ttc_2s_after_crossing_s"]),
        "ttc_2s_after_crossing_ahead_s": _finite_mean(ahead["ttc_2s_after_crossing_s"]),
        "merge_speed_at_crossing_behind_mps": _mean(behind["merge_speed_at_crossing_mps"]),
        "through_speed_at_crossing_behind_mps": _mean(behind["through_speed_at_crossing_mps"]),
        "merge_speed_at_crossing_ahead_mps": _mean(ahead["merge_speed_at_crossing_mps"]),
        "through_speed_at_crossing_ahead_mps": _mean(ahead["through_speed_at_crossing_mps"]),
    }


def relaxation_table(runs: pd.DataFrame) -> list[dict]:
    """:func:`relaxation_numbers` per group and condition (``group``, ``gap_m``, ``dv_kmh`` added),
    with ``judged`` (at least :data:`RELAXATION_MIN_BEHIND` behind-merges) and ``relaxes``
    (judged, and at least :data:`RELAXATION_MIN_SHARE` of them relaxed)."""
    rows = []
    for (group, gap, dv), g in runs.groupby(["group", "gap_m", "dv_kmh"], sort=True):
        d = relaxation_numbers(g)
        judged = d["behind_merges"] >= RELAXATION_MIN_BEHIND
        relaxes = judged and d["relaxed_behind"]["k"] >= RELAXATION_MIN_SHARE * d["behind_merges"]
        rows.append({"group": group, "gap_m": gap, "dv_kmh": dv, **d, "judged": judged, "relaxes": relaxes})
    return rows


def group_numbers(runs: pd.DataFrame, relaxation: bool = True) -> dict:
    """The numbers of one group's runs (all statuses); ``relaxation``: the summary has the
    relaxation fields (else ``relaxation`` is None)."""
    ok = runs[runs["status"] == "ok"]
    merged, behind, ahead = _merges(ok)
    aborts = ok["lane_change_aborts"].fillna(0)
    out = {
        "runs": len(runs),
        "failed": int((runs["status"] != "ok").sum()),
        "ok": len(ok),
        "merged": len(merged),
        "not_merged": len(ok) - len(merged),
        "merged_first": _proportion(_count(merged["merged_first"]), len(merged)),
        "collisions": _count(ok["collision"]),
        "runs_with_abort": int((aborts > 0).sum()),
        "merges_without_abort": _proportion(int(((aborts == 0) & ok["merged"].fillna(False)).sum()), len(ok)),
        "through_kept_speed": _proportion(_count(ok["through_kept_speed"]), len(ok)),
        "through_speed_tolerance_mps": THROUGH_SPEED_TOLERANCE_MPS,
        "through_speed_gain_mps": _mean(ok["through_speed_gain_mps"]),
        "through_speed_loss_mps": _mean(ok["through_speed_loss_mps"]),
        "through_speed_change_mps": _mean(ok["through_speed_change_mps"]),
        "headway_behind_m": _mean(behind["headway_at_crossing_m"]),
        "headway_ahead_m": _mean(ahead["headway_at_crossing_m"]),
        "y_at_crossing_m": _mean(merged["y_at_crossing_m"]),
        "t_at_crossing_s": _mean(merged["t_at_crossing_s"]),
        "ttc_at_crossing_behind_s": _mean(behind["ttc_at_crossing_s"]),
        "ttc_min_after_crossing_behind_s": _mean(behind["ttc_min_after_crossing_s"]),
        "behind_closing": _proportion(_count(behind["closing_after_crossing"]), len(behind)),
        "ttc_min_s": _mean(merged["ttc_min_s"]),
    }
    out["relaxation"] = None
    if relaxation:
        table = relaxation_table(runs)
        out["relaxation"] = {**relaxation_numbers(runs),
                             "conditions_judged": sum(r["judged"] for r in table),
                             "conditions_relaxing": sum(r["relaxes"] for r in table)}
    for role in ("merge", "through"):
        cols = [f"{role}_{s}" for s in DRIVER_STATS if f"{role}_{s}" in ok and ok[f"{role}_{s}"].notna().any()]
        if cols:
            out[f"{role}_driver"] = {c[len(role) + 1:]: float(pd.to_numeric(ok[c], errors="coerce").sum())
                                     for c in cols}
    fits = {}
    for name, predictors in (("kinematic", KINEMATIC_PREDICTORS), ("rho", RHO_PREDICTORS)):
        fit = fit_logit(merged.assign(merged_first=merged["merged_first"].astype(float)), "merged_first", predictors)
        fits[name] = {"formula": fit.formula, "n": fit.n, "problem": fit.problem,
                      "coefficients": {k: vars(c) for k, c in fit.coefficients.items()}}
    out["logit"] = fits
    return out
