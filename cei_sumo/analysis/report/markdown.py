"""``report.md``: the paper's numbers (SPEC section 8) next to ours, tables per model, figures."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pandas as pd

from .common import shown_folder
from .numbers import RELAXATION_MIN_BEHIND, RELAXATION_MIN_SHARE

SIGNIFICANT_P = 0.05


@dataclass(frozen=True)
class PaperCoefficient:
    """A slope the paper reports (IV-C): ``b`` and ``p`` (``p_below``: reported as ``p < p``)."""

    label: str
    fit: str
    predictor: str
    b: float
    p: float
    p_below: bool
    human_b: float | None = None


PAPER_COEFFICIENTS = (
    PaperCoefficient("initial gap effect on merging first", "kinematic", "gap_m", 0.42, 0.01, True, 0.27),
    PaperCoefficient("speed difference effect on merging first", "kinematic", "dv_kmh", -0.58, 0.01, True, -1.27),
    PaperCoefficient("ρ_merge effect on merging first", "rho", "rho_merge", 22.9, 0.01, False),
    PaperCoefficient("ρ_through effect on merging first", "rho", "rho_through", 8.6, 0.2, False),
)
PAPER_HEADWAY_M = {"headway_behind_m": -7.8, "headway_ahead_m": 21.3}
PAPER_MERGES_WITHOUT_ABORT = (898, 900)
PAPER_THROUGH_KEPT_SPEED_MORE_THAN = (700, 900)


def _f(x: float, fmt: str = ".2f") -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def _p(p: float) -> str:
    return "n/a" if math.isnan(p) else (f"{p:.2g}" if p >= 0.001 else "< 0.001")


def _ci(d: dict, fmt: str = ".1f") -> str:
    return f"{_f(d['mean'], fmt)} [{_f(d['low'], fmt)}, {_f(d['high'], fmt)}] (n={d['n']})"


def _prop(d: dict) -> str:
    return f"{d['k']}/{d['n']} = {_f(d['p'])} [{_f(d['low'])}, {_f(d['high'])}]"


def coefficient_cell(ref: PaperCoefficient, numbers: dict) -> str:
    """Our slope next to the paper's, with a plain statement of agreement."""
    fit = numbers["logit"][ref.fit]
    if fit["problem"]:
        return f"{fit['problem']} — cannot compare"
    c = fit["coefficients"][ref.predictor]
    per10 = f"; per 10 {'m' if ref.predictor == 'gap_m' else 'km/h'}: {10 * c['b']:+.2f}" \
        if ref.predictor in ("gap_m", "dv_kmh") else ""
    ours = f"b = {c['b']:+.3f} (SE {c['se']:.3f}, p = {_p(c['p'])}{per10})"
    same_sign = math.copysign(1, c["b"]) == math.copysign(1, ref.b)
    paper_significant = ref.p < SIGNIFICANT_P
    ours_significant = c["p"] < SIGNIFICANT_P
    if not same_sign:
        verdict = "**differs**: opposite sign"
    elif ours_significant != paper_significant:
        verdict = (f"**differs**: not significant at {SIGNIFICANT_P}, the paper's is" if paper_significant
                   else f"**differs**: significant at {SIGNIFICANT_P}, the paper's is not")
    else:
        verdict = "agrees in sign and significance"
    return f"{ours} — {verdict}"


def _mean_cell(key: str, numbers: dict) -> str:
    d, paper = numbers[key], PAPER_HEADWAY_M[key]
    if d["n"] == 0:
        return "no such merges — cannot compare"
    if d["n"] > 1 and d["low"] <= paper <= d["high"]:
        verdict = "agrees (the paper's mean is inside our 95 % interval)"
    else:
        verdict = f"**differs** by {d['mean'] - paper:+.1f} m"
    return f"{_ci(d)} m — {verdict}"


def _abort_cell(numbers: dict) -> str:
    d = numbers["merges_without_abort"]
    if d["n"] == 0:
        return "no ok runs"
    k, n = PAPER_MERGES_WITHOUT_ABORT
    inside = d["low"] <= k / n <= d["high"]
    return f"{_prop(d)} — " + ("agrees" if inside else f"**differs** (paper {k / n:.3f})")


def _kept_cell(numbers: dict) -> str:
    d = numbers["through_kept_speed"]
    if d["n"] == 0:
        return "no ok runs"
    k, n = PAPER_THROUGH_KEPT_SPEED_MORE_THAN
    ok = d["high"] > k / n
    return f"{_prop(d)} — " + ("agrees (> 0.78 possible)" if ok else f"**differs**: fewer than {k}/{n} = {k / n:.2f}")


def paper_table(numbers: dict[str, dict]) -> list[str]:
    """The table of the paper's numbers (SPEC section 8) next to ours, one column per group."""
    groups = list(numbers)
    lines = ["| quantity | paper | " + " | ".join(f"ours: {g}" for g in groups) + " |",
             "| --- | --- | " + " | ".join("---" for _ in groups) + " |"]

    def row(label: str, paper: str, cells: list[str]) -> None:
        lines.append(f"| {label} | {paper} | " + " | ".join(cells) + " |")

    for ref in PAPER_COEFFICIENTS:
        paper = f"b = {ref.b:+g}, p {'<' if ref.p_below else '='} {ref.p:g}"
        if ref.human_b is not None:
            paper += f" (Baumann et al. humans: b = {ref.human_b:+g})"
        row(ref.label, paper, [coefficient_cell(ref, numbers[g]) for g in groups])
    row("mean headway at crossing, merged behind", "−7.8 m", [_mean_cell("headway_behind_m", numbers[g]) for g in groups])
    row("mean headway at crossing, merged ahead", "21.3 m", [_mean_cell("headway_ahead_m", numbers[g]) for g in groups])
    row("merges without an aborted lane change", "898/900", [_abort_cell(numbers[g]) for g in groups])
    row("through vehicle keeps its speed", "> 700/900", [_kept_cell(numbers[g]) for g in groups])
    row("relaxation after behind-merges", "TTC low at the crossing, then rising, in all 9 conditions",
        [_relaxation_cell(numbers[g]) for g in groups])
    row("collisions", "not reported", [f"{numbers[g]['collisions']}/{numbers[g]['ok']}" for g in groups])
    return lines


def _relaxation_cell(numbers: dict) -> str:
    r = numbers.get("relaxation")
    if r is None:
        return "not in this summary — cannot compare"
    judged, relaxing = r["conditions_judged"], r["conditions_relaxing"]
    verdict = ("agrees" if judged and relaxing == judged else "**differs**") if judged else "cannot compare"
    return (f"{relaxing} of {judged} conditions with ≥ {RELAXATION_MIN_BEHIND} behind-merges relax in ≥ half of them; "
            f"behind-merges relaxed {_prop(r['relaxed_behind'])} — {verdict}")


def _finite(d: dict, fmt: str = ".2f") -> str:
    text = f"{_f(d['mean'], fmt)} (n={d['n']}"
    return text + (f", {d['not_closing']} not closing)" if d.get("not_closing") else ")")


def _headway_grew(r: dict) -> str:
    grew = r["time_headway_grew_behind"]
    if not grew["n"]:
        return "—"
    return (f"{grew['k']}/{grew['n']} ({_f(r['time_headway_at_crossing_behind_s']['mean'], '.2f')} → "
            f"{_f(r['time_headway_2s_after_crossing_behind_s']['mean'], '.2f')})")


def relaxation_section(results, relax: list[dict] | None) -> list[str]:
    """The relaxation share per condition (behind-merges only) and the means of the crossing
    fields (``ttc_2s_after_crossing_s``, both speeds at the crossing) per condition; one
    sentence instead when a summary lacks those fields (written by an older version)."""
    lines = ["## Relaxation after behind-merges", ""]
    if relax is None:
        lacking = sorted({f for fields in results.lacking.values() for f in fields})
        folders = ", ".join(f"`{shown_folder(f)}`" for f in results.lacking)
        return lines + [f"The summary of {folders} lacks the fields {', '.join(f'`{f}`' for f in lacking)} (written "
                        f"before they existed), so this report gives no relaxation share and no means of them; "
                        f"re-run the batch to get them."]
    lines += ["Relaxation (paper IV-B, Fig. 6; `relaxed_after_crossing`): the TTC of the merging vehicle on the "
              "through vehicle is finite at the crossing (first sample after it) and higher, or no longer closing, "
              "2 s later (`ttc_2s_after_crossing_s`). It is judged in the conditions with at least "
              f"{RELAXATION_MIN_BEHIND} behind-merges and holds there when at least "
              f"{RELAXATION_MIN_SHARE:.0%} of them relax. TTC means are over the finite values (n), 'not closing' "
              "counts the infinite ones (`ttc_at_crossing_s`, an older field, stores them as null: the behind-merges "
              "less n); speeds at the crossing (m/s, interpolated) are merging / through. 'Time headway grew' "
              "is relaxation as the traffic-flow literature measures it: the follower's time headway (bumper gap "
              "over its speed, `time_headway_at_crossing_s`) is larger 2 s later (`time_headway_2s_after_crossing_s`); "
              "it does not need the merging vehicle to close in.", ""]
    for group in dict.fromkeys(r["group"] for r in relax):
        rows = [r for r in relax if r["group"] == group]
        judged = [r for r in rows if r["judged"]]
        if len({r["group"] for r in relax}) > 1:
            lines += [f"`{group}`:", ""]
        lines += [f"Relaxation holds in {sum(r['relaxes'] for r in judged)} of the {len(judged)} judged conditions.",
                  "",
                  "| condition | behind-merges | relaxed | TTC at crossing (s) | TTC 2 s later (s) | speeds, behind "
                  "| time headway grew, behind (at → 2 s later, s) | ahead-merges | TTC 2 s later, ahead (s) | speeds, ahead |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for r in rows:
            relaxed = _prop(r["relaxed_behind"]) if r["behind_merges"] else "—"
            if r["judged"]:
                relaxed += " — holds" if r["relaxes"] else " — **does not hold**"
            lines.append(
                f"| gap {r['gap_m']:g} m, dv {r['dv_kmh']:g} km/h | {r['behind_merges']} | {relaxed} | "
                f"{_finite(r['ttc_at_crossing_behind_s'])} | {_finite(r['ttc_2s_after_crossing_behind_s'])} | "
                f"{_f(r['merge_speed_at_crossing_behind_mps']['mean'], '.1f')} / "
                f"{_f(r['through_speed_at_crossing_behind_mps']['mean'], '.1f')} | {_headway_grew(r)} | {r['ahead_merges']} | "
                f"{_finite(r['ttc_2s_after_crossing_ahead_s'])} | "
                f"{_f(r['merge_speed_at_crossing_ahead_mps']['mean'], '.1f')} / "
                f"{_f(r['through_speed_at_crossing_ahead_mps']['mean'], '.1f')} |")
        lines.append("")
    return lines[:-1]


def comparison_tables(numbers: dict[str, dict], first: pd.DataFrame) -> list[str]:
    """Per-group outcomes side by side (issue 6) and merging first / crossing y per condition."""
    groups = list(numbers)
    head = ["| | " + " | ".join(groups) + " |", "| --- | " + " | ".join("---" for _ in groups) + " |"]
    rows = [
        ("runs (ok / failed)", lambda d: f"{d['ok']} / {d['failed']}"),
        ("merged / never merged", lambda d: f"{d['merged']} / {d['not_merged']}"),
        ("merging vehicle first", lambda d: _prop(d["merged_first"])),
        ("collisions", lambda d: str(d["collisions"])),
        ("runs with an aborted lane change", lambda d: str(d["runs_with_abort"])),
        ("headway at crossing, behind (m)", lambda d: _ci(d["headway_behind_m"])),
        ("headway at crossing, ahead (m)", lambda d: _ci(d["headway_ahead_m"])),
        ("crossing position y (m), mean ± sd", lambda d: f"{_f(d['y_at_crossing_m']['mean'], '.1f')} ± "
                                                        f"{_f(d['y_at_crossing_m']['sd'], '.1f')}"),
        ("crossing time t (s), mean", lambda d: _f(d["t_at_crossing_s"]["mean"])),
        ("behind-merges closing in the 2 s after", lambda d: _prop(d["behind_closing"])),
        ("min TTC in the 2 s after a behind-merge (s), median", lambda d: _f(d["ttc_min_after_crossing_behind_s"]["median"])
         + f" (n={d['ttc_min_after_crossing_behind_s']['n']} finite)"),
        ("min TTC after the crossing, either order (s), median", lambda d: _f(d["ttc_min_s"]["median"])
         + f" (n={d['ttc_min_s']['n']} closing)"),
        ("through vehicle keeps its speed (±%.1f m/s)" % next(iter(numbers.values()))["through_speed_tolerance_mps"],
         lambda d: _prop(d["through_kept_speed"])),
        ("through vehicle speed gain / loss (m/s), mean", lambda d: f"{_f(d['through_speed_gain_mps']['mean'])} / "
                                                                 f"{_f(d['through_speed_loss_mps']['mean'])}"),
        ("CEI replans / emergency plans / solver failures (merge; through)", _driver_cell),
    ]
    out = head + [f"| {label} | " + " | ".join(fn(numbers[g]) for g in groups) + " |" for label, fn in rows]
    out += ["", "Merging vehicle first per condition (k/n = proportion [95 % Wilson interval]) and mean crossing "
                "position y (m):", ""]
    out += ["| condition | " + " | ".join(groups) + " |", "| --- | " + " | ".join("---" for _ in groups) + " |"]
    for (gap, dv), cell in first.groupby(["gap_m", "dv_kmh"], sort=True):
        cells = []
        for g in groups:
            r = cell[cell["group"] == g]
            cells.append("—" if r.empty else f"{int(r['first'].iloc[0])}/{int(r['n'].iloc[0])} = "
                         f"{_f(r['p'].iloc[0])} [{_f(r['low'].iloc[0])}, {_f(r['high'].iloc[0])}]; "
                         f"y {_f(r['y_at_crossing_mean_m'].iloc[0], '.1f')}")
        out.append(f"| gap {gap:g} m, dv {dv:g} km/h | " + " | ".join(cells) + " |")
    return out


def _driver_cell(d: dict) -> str:
    parts = []
    for role in ("merge", "through"):
        s = d.get(f"{role}_driver")
        if s:
            parts.append(" / ".join(f"{s.get(k, math.nan):g}" for k in ("replans", "emergency_plans", "solver_failures")))
    return "; ".join(parts) if parts else "no CEI driver"
