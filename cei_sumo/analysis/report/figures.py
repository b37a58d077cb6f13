"""The paper's figures (Figs. 3-7) from batch results, one PNG each (matplotlib, Agg backend).

Colours follow the paper: orange the merging vehicle, blue the through vehicle. Figures that
show one model (Figs. 3, 4) are drawn once per model group; the others put the groups side by
side (one panel or one line per group). Positions and speeds are in the merge frame (``y``
along the road, 0 at the start of the merge lane; ``x`` lateral, 0 the through-lane centre).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ...runs.metrics import TTC_WINDOW_S
from .stats import mean_interval, wilson_interval

MERGE_COLOUR = "tab:orange"
THROUGH_COLOUR = "tab:blue"
DPI = 110


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _lines(ax, traces: list[pd.DataFrame], vehicle: str, xcol: str, ycol: str, colour: str, alpha: float) -> None:
    from matplotlib.collections import LineCollection

    segments = [tr.loc[tr["vehicle"] == vehicle, [xcol, ycol]].to_numpy() for tr in traces]
    segments = [s for s in segments if len(s) > 1]
    if segments:
        ax.add_collection(LineCollection(segments, colors=colour, linewidths=0.7, alpha=alpha))
        ax.autoscale()


def _alpha(n: int) -> float:
    return float(np.clip(8.0 / max(n, 1), 0.08, 0.8))


def fig3_traces(traces: list[pd.DataFrame], title: str, merge_end_m: float, path: Path) -> Path:
    """Fig. 3: lateral position and speed against the position along the road, every run."""
    plt = _plt()
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    a = _alpha(len(traces))
    for ax, col in ((top, "x"), (bottom, "speed")):
        _lines(ax, traces, "merge", "y", col, MERGE_COLOUR, a)
        _lines(ax, traces, "through", "y", col, THROUGH_COLOUR, a)
        ax.axvline(merge_end_m, color="grey", lw=0.8)
    top.set(ylabel="lateral position x (m)", title=f"{title}: {len(traces)} runs")
    bottom.set(xlabel="position along the road y (m)", ylabel="speed (m/s)")
    _save(fig, path)
    return path


def fig4_velocity_per_condition(traces: dict[tuple[float, float], list[pd.DataFrame]], gaps: list[float],
                                dvs: list[float], title: str, merge_end_m: float, path: Path) -> Path:
    """Fig. 4: speed against position per condition (rows: initial gap, columns: dv)."""
    plt = _plt()
    fig, axes = plt.subplots(len(gaps), len(dvs), figsize=(3.0 * len(dvs) + 1, 2.4 * len(gaps) + 0.6),
                             sharex=True, sharey=True, squeeze=False)
    for i, gap in enumerate(gaps):
        for j, dv in enumerate(dvs):
            ax = axes[i][j]
            runs = traces.get((gap, dv), [])
            _lines(ax, runs, "merge", "y", "speed", MERGE_COLOUR, _alpha(len(runs)))
            _lines(ax, runs, "through", "y", "speed", THROUGH_COLOUR, _alpha(len(runs)))
            ax.axvline(merge_end_m, color="grey", lw=0.8)
            ax.set_title(f"gap {gap:g} m, dv {dv:g} km/h (n={len(runs)})", fontsize=8)
            if j == 0:
                ax.set_ylabel("speed (m/s)")
            if i == len(gaps) - 1:
                ax.set_xlabel("y (m)")
    fig.suptitle(title)
    _save(fig, path)
    return path


def fig5_headway(runs: pd.DataFrame, groups: list[str], paper_means: tuple[float, float], path: Path) -> Path:
    """Fig. 5: headway ``y_merge - y_through`` at the lane crossing, split by who went first;
    solid vertical lines our means, dotted the paper's (-7.8 m behind, 21.3 m ahead)."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(groups), figsize=(4.5 * len(groups), 3.2), squeeze=False, sharey=True)
    merged = runs[runs["merged"].fillna(False)]
    values = merged["headway_at_crossing_m"].dropna()
    bins = np.linspace(min(values.min(), -20) - 1, max(values.max(), 30) + 1, 40) if len(values) else 10
    for ax, group in zip(axes[0], groups):
        g = merged[merged["group"] == group]
        for first, colour, label in ((False, THROUGH_COLOUR, "merged behind"), (True, MERGE_COLOUR, "merged ahead")):
            h = g.loc[g["merged_first"] == first, "headway_at_crossing_m"].dropna()
            if len(h):
                ax.hist(h, bins=bins, color=colour, alpha=0.6, label=f"{label} (n={len(h)})")
                ax.axvline(h.mean(), color=colour, lw=1.5)
        for m in paper_means:
            ax.axvline(m, color="k", ls=":", lw=1)
        ax.set(title=group, xlabel="headway at crossing (m)")
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("runs")
    _save(fig, path)
    return path


def fig6_ttc(ttc: pd.DataFrame, groups: list[str], gaps: list[float], dvs: list[float], path: Path,
             relaxed: dict | None = None) -> Path:
    """Fig. 6: TTC over the 2 s after a behind-merge, per condition: mean and 95 % interval
    over the runs whose gap is closing at that instant (TTC finite); ``k/n`` in each panel is
    the number of behind-merges that close at some instant of the window / all behind-merges.

    ``ttc``: :meth:`~cei_sumo.analysis.report.data.Results.behind_ttc` (one row per run and ``sample``);
    ``relaxed``: ``(group, gap, dv) -> (relaxed, behind-merges)``, added to each panel's note."""
    plt = _plt()
    fig, axes = plt.subplots(len(gaps), len(dvs), figsize=(3.0 * len(dvs) + 1, 2.4 * len(gaps) + 0.6),
                             sharex=True, squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, gap in enumerate(gaps):
        for j, dv in enumerate(dvs):
            ax = axes[i][j]
            notes = []
            cell = ttc[(ttc["gap_m"] == gap) & (ttc["dv_kmh"] == dv)] if len(ttc) else ttc
            for c, group in enumerate(groups):
                g = cell[cell["group"] == group] if len(cell) else cell
                if not len(g):
                    continue
                closing = g[np.isfinite(g["ttc_s"])]
                note = f"{group}: {closing['run_id'].nunique()}/{g['run_id'].nunique()} closing"
                if relaxed is not None and (group, gap, dv) in relaxed:
                    note += ", {}/{} relaxed".format(*relaxed[(group, gap, dv)])
                notes.append(note)
                if not len(closing):
                    continue
                per_step = closing.groupby("sample").agg(t=("t_since_crossing_s", "mean"))
                stats = [mean_interval(v) for _, v in closing.groupby("sample")["ttc_s"]]
                mean = np.array([s[0] for s in stats])
                lo, hi = np.array([s[1] for s in stats]), np.array([s[2] for s in stats])
                colour = colours[c % len(colours)]
                ax.plot(per_step["t"], mean, color=colour, lw=1.2, label=group)
                ax.fill_between(per_step["t"], lo, hi, color=colour, alpha=0.25, lw=0)
            ax.set_title(f"gap {gap:g} m, dv {dv:g} km/h", fontsize=8)
            ax.set_xlim(0, TTC_WINDOW_S)
            ax.text(0.02, 0.97, "\n".join(notes) or "no behind-merge", transform=ax.transAxes, va="top", fontsize=6)
            if j == 0:
                ax.set_ylabel("TTC (s)")
            if i == len(gaps) - 1:
                ax.set_xlabel("time after crossing (s)")
    handles, labels = axes[0][0].get_legend_handles_labels()
    for row in axes:
        for ax in row:
            for h, lab in zip(*ax.get_legend_handles_labels()):
                if lab not in labels:
                    handles.append(h)
                    labels.append(lab)
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8)
    fig.suptitle("TTC after behind-merges (mean, 95 % interval)")
    _save(fig, path, bottom=0.12 if handles else None)
    return path


FIG7_MAX_COLUMNS = 4
"""Fig. 7 wraps its per-model panels into rows of at most this many."""


def fig7_merging_first(table: pd.DataFrame, groups: list[str], path: Path) -> Path:
    """Fig. 7: proportion of runs in which the merging vehicle went first per condition, with
    95 % Wilson intervals; one panel per group, one line per dv. ``table``: columns ``group,
    gap_m, dv_kmh, first, n``."""
    plt = _plt()
    cols = min(len(groups), FIG7_MAX_COLUMNS)
    rows_n = -(-len(groups) // cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(4.2 * cols, 3.4 * rows_n), squeeze=False, sharey=True)
    for ax in axes.flat[len(groups):]:
        ax.set_visible(False)
    for ax, group in zip(axes.flat, groups):
        g = table[table["group"] == group]
        n_dv = g["dv_kmh"].nunique()
        for i, (dv, rows) in enumerate(g.groupby("dv_kmh")):
            rows = rows.sort_values("gap_m")
            shift = (i - (n_dv - 1) / 2) * 0.6  # m: keep the error bars of the dv lines apart
            p = rows["first"] / rows["n"]
            ci = np.array([wilson_interval(int(k), int(n)) for k, n in zip(rows["first"], rows["n"])]).reshape(-1, 2)
            ax.errorbar(rows["gap_m"] + shift, p, yerr=np.abs(ci.T - p.to_numpy()), marker="o", capsize=3,
                        label=f"dv {dv:g} km/h")
        ax.set(title=group, xlabel="initial gap (m)", ylim=(-0.05, 1.05))
        ax.legend(fontsize=7)
    for row in axes:
        row[0].set_ylabel("P(merging vehicle first)")
    _save(fig, path)
    return path


def _save(fig, path: Path, bottom: float | None = None) -> None:
    fig.tight_layout()
    if bottom is not None:
        fig.subplots_adjust(bottom=bottom)
    fig.savefig(path, dpi=DPI)
    import matplotlib.pyplot as plt

    plt.close(fig)
