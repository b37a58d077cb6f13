"""The report of a traffic study (:mod:`cei_sumo.runs.traffic_study`): flow against the CEI share.

``cei-sumo report DIR`` on a traffic batch (its ``summary.parquet`` has ``throughput_veh_per_h``
and ``cei_share``) writes ``OUT/report.md``, ``OUT/report.json`` and ``OUT/traffic_vs_share.png``:
throughput, mean delay (all vehicles and ramp vehicles) and space-mean speed in the merge area
against the share of CEI-driven ramp vehicles, as means with 95 % t intervals over the seeds
(:func:`.stats.mean_interval`), one line per *group* (the grid values other than the share
and the seed). Because runs that differ only in the share share their seed (common random
numbers), the report also gives the paired difference to share 0 (same group, same seed) with
its 95 % interval: the share's effect without the arrival noise. Safety and speed columns
(CEI merges and collisions, SUMO collisions, teleports) are summed per share; the real-time
factor and steps/s are pooled (total simulated / total wall time).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from . import figures
from .common import json_safe
from .data import ReportInputError
from .stats import mean_interval

METRICS = (("throughput_veh_per_h", "throughput (veh/h)", ".0f"), ("mean_delay_s", "mean delay (s)", ".2f"),
           ("ramp_mean_delay_s", "ramp vehicles' mean delay (s)", ".2f"), ("mean_speed_mps", "mean speed (m/s)", ".2f"))
COUNTS = ("cei_vehicles", "cei_merges", "cei_merged", "merges_stalled", "cei_collisions", "sumo_collisions", "teleports")
SHARE_FREE = ("grid.flows.cei_share", "grid.seed")


def is_traffic_results(folder: str | Path) -> bool:
    """Whether a results folder holds a traffic study (by its summary's columns)."""
    path = Path(folder) / "summary.parquet"
    if not path.is_file():
        return False
    import pyarrow.parquet as pq

    try:
        names = set(pq.read_schema(path).names)
    except Exception:  # noqa: BLE001 - a damaged file: the run report's reader says so in one line
        return False
    return {"throughput_veh_per_h", "cei_share"} <= names


def load(folders: list[str | Path]) -> pd.DataFrame:
    """The ok runs of the folders, with a ``group`` column (grid values other than share and seed)."""
    parts = []
    for folder in folders:
        df = pd.read_parquet(Path(folder) / "summary.parquet")
        parts.append(df.assign(folder=Path(folder).name))
    runs = pd.concat(parts, ignore_index=True)
    runs = runs[(runs["status"] == "ok") & runs["cei_share"].notna()].copy()
    if runs.empty:
        raise ReportInputError(f"{folders[0]}: no finished traffic run with a cei_share")
    keys = [c for c in runs.columns if c.startswith("grid.") and c not in SHARE_FREE]
    if len(folders) > 1:
        keys = ["folder", *keys]
    runs["group"] = "all runs"
    if keys:
        runs["group"] = [", ".join(f"{k.removeprefix('grid.')}={v}" for k, v in zip(keys, row))
                         for row in runs[keys].itertuples(index=False)]
    return runs


def numbers(runs: pd.DataFrame) -> dict:
    """Per group and share: every metric's mean and 95 % interval over seeds, the paired
    difference to share 0, and the counts; per group."""
    out: dict = {}
    for group, g in runs.groupby("group", sort=False):
        base = g[g["cei_share"] == 0.0].set_index("seed")
        per_share = {}
        for share, s in g.groupby("cei_share"):
            entry = {"runs": int(len(s)), "seeds": int(s["seed"].nunique())}
            for col, _, _ in METRICS:
                m, lo, hi, n = mean_interval(s[col])
                entry[col] = {"mean": m, "low": lo, "high": hi, "n": n}
                if len(base) and share != 0.0:
                    paired = s.set_index("seed")[col] - base[col].reindex(s["seed"]).to_numpy()
                    m, lo, hi, n = mean_interval(paired)
                    entry[f"{col}_minus_share0"] = {"mean": m, "low": lo, "high": hi, "n": n}
            for col in COUNTS:
                entry[col] = int(s[col].fillna(0).sum()) if col in s else 0
            # pooled over the runs (simulated / wall time), not a mean of ratios that fast runs dominate
            wall = s["wall_s"].sum() if "wall_s" in s else math.nan
            entry["real_time_factor_pooled"] = float(s["duration_s"].sum() / wall) if wall > 0 else math.nan
            entry["steps_per_s_pooled"] = float(s["steps"].sum() / wall) if wall > 0 else math.nan
            entry["real_time_factor_min"] = float(s["real_time_factor"].min())
            per_share[float(share)] = entry
        out[str(group)] = per_share
    return out


def figure(nums: dict, path: Path) -> Path:
    """Throughput, delay (all, ramp) and mean speed against the CEI share, 95 % intervals."""
    plt = figures._plt()
    fig, axes = plt.subplots(1, len(METRICS), figsize=(4.0 * len(METRICS), 3.4))
    for ax, (col, label, _) in zip(axes, METRICS):
        for k, (group, per_share) in enumerate(nums.items()):
            x = np.array(sorted(per_share))
            m = np.array([per_share[s][col]["mean"] for s in x])
            lo = np.array([per_share[s][col]["low"] for s in x])
            hi = np.array([per_share[s][col]["high"] for s in x])
            err = np.vstack([m - lo, hi - m])
            err = np.where(np.isfinite(err), err, 0.0)
            ax.errorbar(x + 0.01 * k, m, yerr=err, marker="o", capsize=3, label=group)
        ax.set(xlabel="share of CEI-driven ramp vehicles", ylabel=label, xlim=(-0.05, 1.05))
        ax.grid(alpha=0.3)
    if len(nums) > 1:
        axes[0].legend(fontsize=7)
    fig.suptitle("merge area flow against the CEI share (means over seeds, 95 % t intervals)", fontsize=9)
    figures._save(fig, path)
    return path


def _ci(d: dict, fmt: str) -> str:
    if not math.isfinite(d["mean"]):
        return "–"
    if not math.isfinite(d["low"]):
        return f"{d['mean']:{fmt}} (n = {d['n']})"
    return f"{d['mean']:{fmt}} [{d['low']:{fmt}}, {d['high']:{fmt}}]"


def markdown(nums: dict, runs: pd.DataFrame, fig: Path) -> str:
    lines = ["# Traffic study: merge-area flow against the share of CEI-driven ramp vehicles", "",
             f"{len(runs)} runs ({runs['seed'].nunique()} seeds); means over seeds with 95 % t intervals. "
             "Runs that differ only in the share share their seed (same SUMO seed, same arrivals), so "
             "the difference to share 0 is paired per seed (Δ columns).", "",
             f"![flow against the CEI share]({fig.name})", ""]
    for group, per_share in nums.items():
        lines += [f"## {group}", "",
                  "| CEI share | seeds | " + " | ".join(label for _, label, _ in METRICS) + " |",
                  "| --- | --- | " + " | ".join("---" for _ in METRICS) + " |"]
        for share, e in per_share.items():
            lines.append(f"| {share:g} | {e['seeds']} | " + " | ".join(_ci(e[c], f) for c, _, f in METRICS) + " |")
        lines += ["", "| CEI share | " + " | ".join(f"Δ {label} vs share 0" for _, label, _ in METRICS) + " |",
                  "| --- | " + " | ".join("---" for _ in METRICS) + " |"]
        for share, e in per_share.items():
            if share != 0.0 and f"{METRICS[0][0]}_minus_share0" in e:
                lines.append(f"| {share:g} | " + " | ".join(_ci(e[f"{c}_minus_share0"], f) for c, _, f in METRICS) + " |")
        lines += ["", "| CEI share | CEI vehicles | CEI merges | merged by the model | stalled (handed to SUMO) | "
                      "CEI collisions | SUMO collisions | teleports | real-time factor (pooled; slowest run) | "
                      "steps/s (pooled) |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for share, e in per_share.items():
            lines.append(f"| {share:g} | {e['cei_vehicles']} | {e['cei_merges']} | {e['cei_merged']} | "
                         f"{e['merges_stalled']} | {e['cei_collisions']} | "
                         f"{e['sumo_collisions']} | {e['teleports']} | {e['real_time_factor_pooled']:.2f}× "
                         f"({e['real_time_factor_min']:.2f}×) | {e['steps_per_s_pooled']:.0f} |")
        lines.append("")
    lines.append("CEI merges: driven vehicles, both roles (through-lane drivers too); merged by the model: "
                 "merging vehicles the model drove into the through lane; stalled: merging vehicles handed to "
                 "SUMO after standing in the merge lane (the stall safety net). Share 0 is SUMO alone: its ramp "
                 "delay is SUMO's own.")
    lines.append("")
    lines.append("Real-time factors (simulated time / wall time, planner build excluded) and steps/s are pooled "
                 "over the runs of a share; wall-clock measurements of the machine that ran the batch.")
    return "\n".join(lines) + "\n"


def build(folders: list[str | Path], out: Path) -> tuple[Path, list[Path], dict]:
    """Write ``report.md``, ``report.json`` and the figure into ``out``."""
    runs = load(folders)
    nums = numbers(runs)
    out.mkdir(parents=True, exist_ok=True)
    fig = figure(nums, out / "traffic_vs_share.png")
    md = out / "report.md"
    md.write_text(markdown(nums, runs, fig))
    (out / "report.json").write_text(json.dumps(json_safe(nums), indent=1) + "\n")
    return md, [fig], nums
