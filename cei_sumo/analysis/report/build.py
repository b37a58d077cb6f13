"""Write the whole report of one or more batch results folders into one folder.

``OUT/report.md`` (the paper's numbers next to ours, per-model tables, the figures embedded),
``OUT/report.json`` (every number, per model group), ``OUT/fig3_traces*.png``,
``OUT/fig4_velocity*.png`` (per model group), ``OUT/fig5_headway.png``, ``OUT/fig6_ttc.png``,
``OUT/fig7_merging_first.png`` (groups side by side). A traffic study's folder gets its own
report (:mod:`.traffic`: flow against the CEI share).

Fig. 6 and the relaxation section (share of relaxed behind-merges and the means of the crossing
fields per condition, :func:`.numbers.relaxation_table`) need a batch written since those
fields exist: Fig. 6 reads ``ttc_after_crossing.parquet`` (or the traces), the section the
summary's ``relaxed_after_crossing``, ``ttc_2s_after_crossing_s`` and speeds at the crossing; an
older summary gets one sentence saying that they are missing.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from ...runs.metrics import TTC_WINDOW_S, ttc_series_after_crossing
from ...params import TrackParams
from . import figures
from .common import json_safe, shown_folder
from .data import TTC_SERIES_FILE, Results, ReportInputError, load_results, pooled_grid_keys
from .markdown import PAPER_HEADWAY_M, comparison_tables, paper_table, relaxation_section
from .numbers import group_numbers, merging_first_table, relaxation_table

PLOT_EVERY = 5
"""Plot every 5th sample of a trace (10 Hz at the paper's 50 Hz)."""


@dataclass
class Report:
    """What :func:`build_report` wrote: the folder, ``report.md``, the figures, the numbers."""

    out: Path
    markdown: Path
    figures: list[Path]
    numbers: dict


def _slug(group: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", group).strip("-").lower()


def _traces(results: Results) -> tuple[dict[str, list], pd.DataFrame, int, int]:
    """Plot traces per group (keyed also by condition), the TTC series of behind-merges
    (:meth:`Results.behind_ttc`), the number of ok runs without a trace and of behind-merges
    without a TTC series."""
    per_group: dict[str, list] = {}
    computed = {}
    missing = 0
    for index, row in results.ok.iterrows():
        trace = results.trace(row)
        if trace is None:
            missing += 1
            continue
        small = trace[trace.groupby("vehicle").cumcount() % PLOT_EVERY == 0]
        per_group.setdefault(row["group"], []).append(((row["gap_m"], row["dv_kmh"]), small))
        if bool(row["merged"]) and not pd.isna(row["merged_first"]) and not bool(row["merged_first"]):
            computed[index] = ttc_series_after_crossing(trace)
    ttc, without_ttc = results.behind_ttc(computed)
    return per_group, ttc, missing, without_ttc


def build_report(folders: list[str | Path], out: str | Path | None = None,
                 notes: str | Path | None = None) -> Report:
    """Read ``folders`` (batch results), write the report into ``out`` (default
    ``FOLDER/report`` of the first folder) and return what was written.

    ``notes``: a Markdown file inserted after the table of the paper's numbers (e.g. what was
    calibrated and why we differ); its first-level heading, if any, is kept as a section.
    """
    notes_text = None
    if notes is not None:
        try:
            notes_text = Path(notes).read_text()
        except OSError as exc:
            raise ReportInputError(f"--notes {notes}: cannot read ({exc.strerror or exc})") from None
    from . import traffic

    kinds = [traffic.is_traffic_results(f) for f in folders]
    if any(kinds):  # a traffic study (cei_sumo.runs.traffic_study): flow against the CEI share
        if not all(kinds):
            raise ReportInputError(f"{folders[kinds.index(False)]}: not a traffic study like {folders[kinds.index(True)]}"
                                   " (report traffic studies and run batches separately)")
        out = Path(out) if out is not None else Path(folders[0]) / "report"
        if out.exists() and not out.is_dir():
            raise ReportInputError(f"--out {out}: exists and is not a folder")
        md, figs, nums = traffic.build(folders, out)
        if notes_text:
            md.write_text(md.read_text() + "\n" + notes_text)
        return Report(out=out, markdown=md, figures=figs, numbers=nums)
    results = load_results(folders)
    out = Path(out) if out is not None else results.folders[0] / "report"
    if out.exists() and not out.is_dir():
        raise ReportInputError(f"--out {out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    groups = results.groups
    gaps, dvs = results.conditions()
    merge_end = TrackParams().merge_lane_length_m
    relaxation = results.has_relaxation_fields
    numbers = {g: group_numbers(results.runs[results.runs["group"] == g], relaxation) for g in groups}
    first = merging_first_table(results.runs)
    relax = relaxation_table(results.runs) if relaxation else None
    per_group, ttc, missing, without_ttc = _traces(results)

    written: dict[str, Path] = {}
    for g in groups:
        suffix = "" if len(groups) == 1 else f"_{_slug(g)}"
        traces = per_group.get(g, [])
        written[f"fig3 {g}"] = figures.fig3_traces([t for _, t in traces], f"Fig. 3 — {g}", merge_end,
                                                   out / f"fig3_traces{suffix}.png")
        by_cell: dict = {}
        for cell, t in traces:
            by_cell.setdefault(cell, []).append(t)
        written[f"fig4 {g}"] = figures.fig4_velocity_per_condition(by_cell, gaps, dvs, f"Fig. 4 — {g}", merge_end,
                                                                   out / f"fig4_velocity{suffix}.png")
    written["fig5"] = figures.fig5_headway(results.ok, groups, tuple(PAPER_HEADWAY_M.values()),
                                           out / "fig5_headway.png")
    relaxed = {(r["group"], r["gap_m"], r["dv_kmh"]): (r["relaxed_behind"]["k"], r["behind_merges"])
               for r in relax} if relax is not None else None
    written["fig6"] = figures.fig6_ttc(ttc, groups, gaps, dvs, out / "fig6_ttc.png", relaxed)
    written["fig7"] = figures.fig7_merging_first(first, groups, out / "fig7_merging_first.png")

    md = _markdown(results, numbers, first, written, missing, out, notes_text, relax, without_ttc)
    (out / "report.md").write_text(md)
    (out / "report.json").write_text(json.dumps(json_safe({
        "folders": [shown_folder(f) for f in results.folders], "groups": numbers,
        "merging_first_per_condition": first.to_dict(orient="records"),
        "relaxation_per_condition": relax}), indent=1) + "\n")
    return Report(out=out, markdown=out / "report.md", figures=list(written.values()), numbers=numbers)


def _markdown(results: Results, numbers: dict, first: pd.DataFrame, written: dict[str, Path], missing: int,
              out: Path, notes: str | None = None, relax: list[dict] | None = None, without_ttc: int = 0) -> str:
    groups = results.groups
    runs = results.runs
    lines = ["# CEI merging: report", "",
             "Results: " + ", ".join(f"`{shown_folder(f)}`" for f in results.folders) + f" — {len(runs)} runs, "
             f"{int((runs['status'] != 'ok').sum())} failed (excluded), model groups (merge controller / "
             f"through controller): " + ", ".join(f"`{g}`" for g in groups) + "."]
    pooled = pooled_grid_keys(results)
    if pooled:
        lines.append(f"Pooled within each condition over the grid keys {', '.join(pooled)}.")
    if missing:
        lines.append(f"{missing} ok run(s) have no readable trace: left out of Figs. 3 and 4.")
    if without_ttc:
        lines.append(f"{without_ttc} behind-merge(s) have neither a stored TTC series ({TTC_SERIES_FILE}) nor a "
                     f"readable trace: left out of Fig. 6.")
    lines += ["", "## The paper's numbers and ours", "",
              "Paper: Siebinga et al., IV 2025, section IV (SPEC §8). Logistic regressions of `merged_first` on "
              "the runs that merged (statsmodels Logit with intercept). **Predictor coding:** initial gap "
              "`gap_m` in m, speed difference `dv_kmh` in km/h (merging vehicle slower by), risk thresholds "
              "`rho_merge`, `rho_through` raw; the paper does not say how it coded them, so compare signs, "
              "significance and ratios (×10 gives the slope per 10 m / 10 km/h, one condition step). A "
              "difference counts as *agrees* when the sign and the significance at p < 0.05 match, a mean when "
              "the paper's lies in our 95 % interval, a count when the paper's proportion lies in our 95 % "
              "Wilson interval. Counts are out of the ok runs.", ""]
    lines += paper_table(numbers)
    lines += ["", "Ratios of the kinematic slopes b_gap / b_dv: paper 0.42 / −0.58 = −0.72; humans 0.27 / −1.27 "
              "= −0.21; ours " + ", ".join(f"{g}: {_ratio(numbers[g])}" for g in groups) + ".", ""]
    if notes:
        lines += [_demoted(notes), ""]
    lines += ["## Per model" if len(groups) > 1 else "## Outcomes", ""]
    lines += comparison_tables(numbers, first)
    lines += ["", f"TTC: bumper-to-bumper gap over closing speed; infinite (left out of means) while the gap "
              f"opens; 'behind-merges closing' counts those whose gap closes at some instant of the "
              f"{TTC_WINDOW_S:g} s after the crossing. The through vehicle keeps its speed when it never leaves "
              f"its initial speed ± the tolerance.", ""]
    lines += relaxation_section(results, relax)
    lines += ["", "## Figures", ""]
    captions = {
        "fig3": "Fig. 3: lateral position and speed of both vehicles (orange merging, blue through) along the road, "
                "every ok run; grey: the end of the merge lane.",
        "fig4": "Fig. 4: speed along the road per condition (rows: initial gap, columns: dv).",
        "fig5": "Fig. 5: headway at the lane crossing by who went first; solid lines our means, dotted the paper's.",
        "fig6": "Fig. 6: TTC over the 2 s after behind-merges (every 0.1 s from the first sample after the "
                "crossing), mean and 95 % interval over the runs closing at that instant; per panel: behind-merges "
                "closing at some instant / all, and relaxed / all.",
        "fig7": "Fig. 7: proportion of runs with the merging vehicle first, 95 % Wilson intervals.",
    }
    for key, path in written.items():
        lines += [f"![{key}]({path.relative_to(out)})", "", captions[key.split()[0]] +
                  (f" Model: `{key.split(' ', 1)[1]}`." if " " in key else ""), ""]
    return "\n".join(lines) + "\n"


def _demoted(markdown: str) -> str:
    """``markdown`` with every heading one level down (``#`` -> ``##``), to sit inside the report."""
    return "\n".join("#" + line if line.startswith("#") else line for line in markdown.strip().splitlines())


def _ratio(d: dict) -> str:
    fit = d["logit"]["kinematic"]
    if fit["problem"]:
        return "n/a"
    c = fit["coefficients"]
    return f"{c['gap_m']['b']:+.3f} / {c['dv_kmh']['b']:+.3f} = {c['gap_m']['b'] / c['dv_kmh']['b']:+.2f}"


def main(folders: list[str], out: str | None, notes: str | None = None) -> int:
    """The ``cei-sumo report`` command: build, then print where it went."""
    report = build_report(folders, out, notes)
    print(f"wrote {report.markdown} and {len(report.figures)} figures in {report.out}")
    return 0
