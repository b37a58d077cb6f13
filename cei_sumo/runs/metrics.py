"""What is measured per run (SPEC section 8), computed from a run's trace.

The trace is the long table written to ``trace.parquet``: one row per step and vehicle with
merge-frame columns ``t, vehicle, x, y, heading, speed, …``; ``vehicle`` is ``"merge"`` or
``"through"``. All outcomes are in the merge frame, SI units. Nothing here depends on who drove
the vehicles (CEI, keep-lane or a SUMO model): the same trace columns give the same outcome.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..model.geometry import vehicles_collide
from ..control.records import gap_ttc_s as time_to_collision_s
from ..params import TrackParams, VehicleParams

TTC_WINDOW_S = 2.0
"""Window after the lane crossing over which TTC is reported (paper Fig. 6), s; also the
"2 s later" of ``ttc_2s_after_crossing_s`` and of the relaxation check."""

TTC_SERIES_EVERY_S = 0.1
"""Sampling interval of the stored TTC series after a crossing (:func:`ttc_series_after_crossing`), s."""

TTC_SERIES_WINDOW_S = 5.0
"""Length of the stored TTC series after a crossing, s (Fig. 6 shows its first :data:`TTC_WINDOW_S`)."""

INFINITE_FIELDS = ("ttc_2s_after_crossing_s",)
"""Outcome fields whose ``+inf`` (not closing) differs from null (no crossing). JSON has no
infinity: the JSON files write it as the string ``"inf"`` (:func:`json_value`,
:func:`from_json`). Older fields (``ttc_at_crossing_s``, ...) keep writing null."""

THROUGH_SPEED_TOLERANCE_MPS = 0.5
"""The through vehicle *kept its speed* (paper IV-A: "> 700" of 900 runs) when its speed never
leaves ``v0 ± 0.5`` m/s (1.8 km/h), ``v0`` its initial speed. A CEI through driver that does not
react to the merging vehicle drifts by about 0.1-0.2 m/s (observation noise in its own replans);
one that yields or speeds up changes by metres per second."""


def _pair(trace: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    m = trace[trace["vehicle"] == "merge"].sort_values("t").reset_index(drop=True)
    t = trace[trace["vehicle"] == "through"].sort_values("t").reset_index(drop=True)
    n = min(len(m), len(t))
    return m.iloc[:n], t.iloc[:n]


def crossings(x: np.ndarray, boundary_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``k`` where the centre crosses ``boundary_m`` between samples ``k`` and ``k+1``.

    Returns (into the through lane: ``x_k >= b > x_{k+1}``, back into the merge lane).
    """
    inside_merge = x >= boundary_m
    into_through = np.flatnonzero(inside_merge[:-1] & ~inside_merge[1:])
    back_to_merge = np.flatnonzero(~inside_merge[:-1] & inside_merge[1:])
    return into_through, back_to_merge


@dataclass(frozen=True)
class Crossing:
    """The merging vehicle's last crossing of the lane marking ``x = lw/2`` into the through lane.

    It happens between samples ``k`` and ``k + 1`` of the paired trace, at the fraction ``w`` of
    that step; ``t_s``, ``y_merge_m`` and ``y_through_m`` are interpolated linearly to it.
    """

    k: int
    w: float
    t_s: float
    y_merge_m: float
    y_through_m: float
    v_merge_mps: float = math.nan
    v_through_mps: float = math.nan

    @property
    def headway_m(self) -> float:
        """``y_merge - y_through``, centre to centre (gap + length), signed: > 0 merged first, m."""
        return self.y_merge_m - self.y_through_m


def last_crossing(merge: pd.DataFrame, through: pd.DataFrame, track: TrackParams) -> Crossing | None:
    """The last crossing into the through lane (SPEC section 8), or ``None`` if there is none."""
    xm = merge["x"].to_numpy()
    into, _ = crossings(xm, track.lane_width_m / 2.0)
    if len(into) == 0:
        return None
    k = int(into[-1])
    w = float((xm[k] - track.lane_width_m / 2.0) / (xm[k] - xm[k + 1]))

    def at(frame: pd.DataFrame, col: str) -> float:
        a, b = frame[col].iloc[k], frame[col].iloc[k + 1]
        return float(a + w * (b - a))

    return Crossing(k=k, w=w, t_s=at(merge, "t"), y_merge_m=at(merge, "y"), y_through_m=at(through, "y"),
                    v_merge_mps=at(merge, "speed"), v_through_mps=at(through, "speed"))


def _follower_ttc(merge: pd.DataFrame, through: pd.DataFrame, rows: slice, length_m: float) -> pd.DataFrame:
    """TTC of whichever vehicle is behind on the one ahead, over ``rows`` of the paired trace, and
    its time headway (the bumper gap over the follower's speed; ``inf`` for a standing follower)."""
    ym, yt = merge["y"].to_numpy()[rows], through["y"].to_numpy()[rows]
    vm, vt = merge["speed"].to_numpy()[rows], through["speed"].to_numpy()[rows]
    merge_behind = ym < yt
    gap = np.abs(yt - ym) - length_m
    closing = np.where(merge_behind, vm - vt, vt - vm)
    v_follower = np.where(merge_behind, vm, vt)
    with np.errstate(divide="ignore", invalid="ignore"):
        headway = np.where(v_follower > 0, gap / v_follower, np.inf)
    return pd.DataFrame({"t": merge["t"].to_numpy()[rows], "gap_m": gap, "closing_speed_mps": closing,
                         "ttc_s": time_to_collision_s(gap, closing), "time_headway_s": headway})


def ttc_after_crossing(trace: pd.DataFrame, track: TrackParams | None = None, vehicle: VehicleParams | None = None,
                       window_s: float = TTC_WINDOW_S) -> pd.DataFrame:
    """TTC of the merging vehicle on the through vehicle ahead after a behind-merge (paper Fig. 6).

    One row per sample from the first one after the (last) crossing up to ``window_s`` later:
    ``step_after`` (1, 2, …: samples after the crossing, the same instants for every run of one
    step length), ``t_since_crossing_s`` (from the interpolated crossing time), ``gap_m``
    (bumper to bumper), ``closing_speed_mps`` (``v_merge - v_through``) and ``ttc_s`` (``inf``
    when not closing). Empty when the merging vehicle did not merge behind.
    """
    track = track or TrackParams()
    vehicle = vehicle or VehicleParams()
    m, t = _pair(trace)
    columns = ["step_after", "t_since_crossing_s", "gap_m", "closing_speed_mps", "ttc_s"]
    crossing = last_crossing(m, t, track) if len(m) >= 2 else None
    if crossing is None or crossing.headway_m >= 0:
        return pd.DataFrame(columns=columns, dtype=float)
    after = _follower_ttc(m, t, slice(crossing.k + 1, None), vehicle.length_m)
    after = after[after["t"] <= after["t"].iloc[0] + window_s + 1e-9].copy()
    after["step_after"] = np.arange(1, len(after) + 1)
    after["t_since_crossing_s"] = after["t"] - crossing.t_s
    return after[columns].reset_index(drop=True)


def _sample_rows(merge: pd.DataFrame, crossing: Crossing, every_s: float, window_s: float) -> np.ndarray:
    """Rows of the paired trace from the first sample after the crossing (``k + 1``), every
    ``every_s`` (rounded to whole steps of the trace), up to ``window_s`` after it; those the
    run reached."""
    t = merge["t"].to_numpy()
    step_s = float(t[crossing.k + 1] - t[crossing.k])
    stride = max(1, int(round(every_s / step_s)))
    n = int(round(window_s / (stride * step_s)))
    rows = crossing.k + 1 + stride * np.arange(n + 1)
    return rows[rows < len(t)]


def ttc_series_after_crossing(trace: pd.DataFrame, track: TrackParams | None = None,
                              vehicle: VehicleParams | None = None, every_s: float = TTC_SERIES_EVERY_S,
                              window_s: float = TTC_SERIES_WINDOW_S) -> pd.DataFrame:
    """The TTC series after the (last) lane crossing that a batch stores per run (Fig. 6).

    Samples: the first one after the crossing (where ``ttc_at_crossing_s`` is taken), then every
    ``every_s`` (whole steps of the trace) up to ``window_s`` later, as far as the run went.
    Columns: ``sample`` (0, 1, …; sample ``j`` is ``j * every_s`` after sample 0, the same instants
    for every run of one step length), ``t_since_crossing_s`` (from the interpolated crossing),
    ``merge_behind`` (the merging vehicle is behind then), ``gap_m`` (bumper to bumper),
    ``closing_speed_mps`` and ``ttc_s``: TTC of whichever vehicle is behind on the other
    (:func:`time_to_collision_s`; ``inf`` when not closing). Either order of merging, so the
    reader selects behind-merges by the run's ``merged_first``. Empty without a crossing.
    """
    track = track or TrackParams()
    vehicle = vehicle or VehicleParams()
    m, t = _pair(trace)
    columns = ["sample", "t_since_crossing_s", "merge_behind", "gap_m", "closing_speed_mps", "ttc_s"]
    crossing = last_crossing(m, t, track) if len(m) >= 2 else None
    if crossing is None:
        return pd.DataFrame({c: pd.Series(dtype=bool if c == "merge_behind" else "int64" if c == "sample"
                                          else float) for c in columns})
    rows = _sample_rows(m, crossing, every_s, window_s)
    series = _follower_ttc(m, t, rows, vehicle.length_m)
    series["sample"] = np.arange(len(series), dtype="int64")
    series["t_since_crossing_s"] = series["t"] - crossing.t_s
    series["merge_behind"] = m["y"].to_numpy()[rows] < t["y"].to_numpy()[rows]
    return series[columns].reset_index(drop=True)


def ttc_later(merge: pd.DataFrame, through: pd.DataFrame, crossing: Crossing, later_s: float,
              length_m: float) -> float:
    """TTC (whichever vehicle is behind, :func:`_follower_ttc`) ``later_s`` after the first sample
    after the crossing, s: ``inf`` when not closing, NaN when the run ended before."""
    rows = _sample_rows(merge, crossing, later_s, later_s)
    if len(rows) < 2:
        return math.nan
    return float(_follower_ttc(merge, through, rows[-1:], length_m)["ttc_s"].iloc[0])


def relaxed(ttc_at_crossing_s: float, ttc_later_s: float) -> bool:
    """Relaxation after a behind-merge (paper IV-B, Fig. 6): TTC finite at the crossing, and
    higher, or no longer closing (``inf``), :data:`TTC_WINDOW_S` later. A run that ended
    before (NaN) did not show it."""
    return bool(math.isfinite(ttc_at_crossing_s) and (ttc_later_s > ttc_at_crossing_s or ttc_later_s == math.inf))


def time_headways_after_crossing(merge: pd.DataFrame, through: pd.DataFrame, crossing: Crossing,
                                 later_s: float, length_m: float) -> tuple[float, float]:
    """Time headways of whichever vehicle is behind (:func:`_follower_ttc`) at the first sample
    after the crossing and ``later_s`` after it (NaN when the run ended before), s."""
    rows = _sample_rows(merge, crossing, later_s, later_s)
    headway = _follower_ttc(merge, through, rows[[0, -1]], length_m)["time_headway_s"].to_numpy()
    return float(headway[0]), float(headway[1]) if len(rows) >= 2 else math.nan


def json_value(key: str, value):
    """An outcome value as a JSON file writes it: ``"inf"``/``"-inf"`` for an infinite value of
    one of :data:`INFINITE_FIELDS`, null for any other NaN or infinity, else the value."""
    if isinstance(value, float) and not math.isfinite(value):
        if key in INFINITE_FIELDS and not math.isnan(value):
            return "inf" if value > 0 else "-inf"
        return None
    return value


def from_json(row: dict) -> dict:
    """A JSON summary row with the infinite values of :data:`INFINITE_FIELDS` back as floats."""
    return {k: float(v) if k in INFINITE_FIELDS and v in ("inf", "-inf") else v for k, v in row.items()}


def first_collision_t_s(trace: pd.DataFrame, vehicle: VehicleParams | None = None) -> float:
    """Time of the first sample at which the two oriented ``length x width`` rectangles overlap
    (SPEC section 7), s; NaN if they never do."""
    vehicle = vehicle or VehicleParams()
    m, t = _pair(trace)
    if len(m) == 0:
        return math.nan
    reach = math.hypot(vehicle.length_m, vehicle.width_m)  # centres farther apart cannot overlap
    near = np.flatnonzero(np.hypot(m["x"].to_numpy() - t["x"].to_numpy(), m["y"].to_numpy() - t["y"].to_numpy())
                          <= reach)
    cols = ["x", "y", "heading"]
    for i in near:
        if vehicles_collide(m[cols].iloc[i].to_numpy(), t[cols].iloc[i].to_numpy(), vehicle.length_m, vehicle.width_m):
            return float(m["t"].iloc[i])
    return math.nan


def through_speed_change(through_speed_mps: np.ndarray) -> dict:
    """Whether and how much the through vehicle changed speed (paper IV-A, Fig. 3), m/s.

    ``through_speed_change_mps``: ``max |v - v0|``; ``through_speed_gain_mps``: ``max(v) - v0``
    and ``through_speed_loss_mps``: ``v0 - min(v)`` (each >= 0); ``through_kept_speed``:
    ``max |v - v0| <= THROUGH_SPEED_TOLERANCE_MPS``.
    """
    v = np.asarray(through_speed_mps, dtype=float)
    change = float(np.max(np.abs(v - v[0])))
    return {
        "through_speed_change_mps": change,
        "through_speed_gain_mps": float(max(v.max() - v[0], 0.0)),
        "through_speed_loss_mps": float(max(v[0] - v.min(), 0.0)),
        "through_kept_speed": bool(change <= THROUGH_SPEED_TOLERANCE_MPS),
    }


FLAGS_OR_NULL = ("merged_first", "closing_after_crossing", "relaxed_after_crossing",
                 "time_headway_grew_after_crossing")
"""The :func:`outcome` fields that are true, false or null (None: the question does not arise,
e.g. no behind-merge). A summary table types them as nullable booleans even when every row is
null, so that a few rows (``--limit 4``) have the types of the whole batch."""


def outcome(trace: pd.DataFrame, track: TrackParams | None = None, vehicle: VehicleParams | None = None) -> dict:
    """The SPEC section 8 outcome of one run.

    - ``merged``: the merging vehicle's centre crossed ``x = lw/2`` into the through lane;
      ``merged_first``: it was ahead (``y_merge > y_through``) at its **last** such crossing
      (``None`` if it never crosses); ``headway_at_crossing_m``: ``y_merge - y_through`` (centre
      to centre, signed) then, interpolated between the two samples around the crossing (Fig. 5);
      ``y_at_crossing_m``, ``t_at_crossing_s``: where along the road and when;
      ``merged_before_end``: ``y_at_crossing_m < l_ml``.
    - ``lane_change_aborts``: crossings back into the merge lane (paper: 2 of 900 runs).
    - ``ttc_at_crossing_s``, ``ttc_min_after_crossing_s``: a behind-merge's TTC (merging on
      through vehicle, :func:`ttc_after_crossing`) at the first sample after the crossing and its
      minimum over :data:`TTC_WINDOW_S` (Fig. 6); ``closing_after_crossing``: whether the gap
      closed at some sample of that window (if not, the TTCs are infinite, which the JSON row
      stores as null); ``ttc_min_s``: the minimum TTC of whichever vehicle is behind on the
      other, from the crossing to the end of the run, either order (NaN if never closing).
    - ``merge_speed_at_crossing_mps``, ``through_speed_at_crossing_mps``: both speeds at the
      crossing, interpolated like the headway (NaN without a crossing).
    - ``ttc_2s_after_crossing_s``: TTC of whichever vehicle is behind on the other
      :data:`TTC_WINDOW_S` after the sample of ``ttc_at_crossing_s`` (:func:`ttc_later`), either
      order of merging: ``inf`` when not closing (JSON: ``"inf"``), NaN when there is no crossing
      (or, rarely, when the run ended within those 2 s, e.g. by a collision).
    - ``relaxed_after_crossing`` (behind-merges only, else None): :func:`relaxed` of
      ``ttc_at_crossing_s`` and ``ttc_2s_after_crossing_s``; False when the run ended before.
    - ``time_headway_at_crossing_s``, ``time_headway_2s_after_crossing_s`` (either order of
      merging, NaN without a crossing): :func:`time_headways_after_crossing`;
      ``time_headway_grew_after_crossing`` (behind-merges only, else None): the time headway
      2 s later is larger. Relaxation as the traffic-flow literature measures it (the follower's
      time headway is short just after the lane change, then grows); unlike the TTC check it
      also holds when the merging vehicle is slower than the through vehicle and never closes.
    - ``collision_t_s``: the first sample with overlapping rectangles (NaN: none; the run's
      ``collision`` is the simulation's own check of the same thing).
    - :func:`through_speed_change`; ``through_min_speed_mps``, ``through_max_lateral_dev_m``,
      ``merge_min_speed_mps``.
    """
    track = track or TrackParams()
    vehicle = vehicle or VehicleParams()
    m, t = _pair(trace)
    out: dict = {
        "merged": False,
        "merged_first": None,
        "headway_at_crossing_m": math.nan,
        "y_at_crossing_m": math.nan,
        "t_at_crossing_s": math.nan,
        "merged_before_end": False,
        "lane_change_aborts": 0,
        "ttc_at_crossing_s": math.nan,
        "ttc_min_after_crossing_s": math.nan,
        "closing_after_crossing": None,
        "ttc_min_s": math.nan,
        "collision_t_s": first_collision_t_s(trace, vehicle),
        "merge_speed_at_crossing_mps": math.nan,
        "through_speed_at_crossing_mps": math.nan,
        "ttc_2s_after_crossing_s": math.nan,
        "relaxed_after_crossing": None,
        "time_headway_at_crossing_s": math.nan,
        "time_headway_2s_after_crossing_s": math.nan,
        "time_headway_grew_after_crossing": None,
    }
    if len(m) < 2:
        return out
    _, back = crossings(m["x"].to_numpy(), track.lane_width_m / 2.0)
    out["lane_change_aborts"] = int(len(back))
    out.update(through_speed_change(t["speed"].to_numpy()))
    out["through_min_speed_mps"] = float(t["speed"].min())
    out["through_max_lateral_dev_m"] = float(np.max(np.abs(t["x"].to_numpy())))
    out["merge_min_speed_mps"] = float(m["speed"].min())
    crossing = last_crossing(m, t, track)
    if crossing is None:
        return out
    out.update(
        merged=True,
        merged_first=bool(crossing.headway_m > 0),
        headway_at_crossing_m=crossing.headway_m,
        y_at_crossing_m=crossing.y_merge_m,
        t_at_crossing_s=crossing.t_s,
        merged_before_end=bool(crossing.y_merge_m < track.merge_lane_length_m),
        merge_speed_at_crossing_mps=crossing.v_merge_mps,
        through_speed_at_crossing_mps=crossing.v_through_mps,
        ttc_2s_after_crossing_s=ttc_later(m, t, crossing, TTC_WINDOW_S, vehicle.length_m),
    )
    if crossing.k + 1 < len(m):
        th0, th2 = time_headways_after_crossing(m, t, crossing, TTC_WINDOW_S, vehicle.length_m)
        out.update(time_headway_at_crossing_s=th0, time_headway_2s_after_crossing_s=th2)
    after = _follower_ttc(m, t, slice(crossing.k + 1, None), vehicle.length_m)
    if len(after):
        ttc_min = float(after["ttc_s"].min())
        out["ttc_min_s"] = ttc_min if math.isfinite(ttc_min) else math.nan
    if crossing.headway_m < 0:
        window = ttc_after_crossing(trace, track, vehicle)
        out["ttc_at_crossing_s"] = float(window["ttc_s"].iloc[0])
        out["ttc_min_after_crossing_s"] = float(window["ttc_s"].min())
        out["closing_after_crossing"] = bool((window["closing_speed_mps"] > 0).any())
        out["relaxed_after_crossing"] = relaxed(out["ttc_at_crossing_s"], out["ttc_2s_after_crossing_s"])
        out["time_headway_grew_after_crossing"] = bool(out["time_headway_2s_after_crossing_s"]
                                                       > out["time_headway_at_crossing_s"])
    return out
