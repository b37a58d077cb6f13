"""How fast can a merging vehicle be when it crosses the lane boundary behind the through vehicle?

Relaxation in the paper's sense (Fig. 6; issue 14: TTC finite at the crossing, then rising) needs
the merging vehicle to be *closing* on the through vehicle at a behind-crossing, i.e. faster than
it. This script bounds the merging vehicle's speed at such a crossing by kinematics alone, for
the paper's nine conditions (SPEC section 7): the through vehicle drives at its initial speed
27.8 m/s throughout (as it does when it "keeps its speed"); the merging vehicle starts 130 m
before the end of the merge lane, may brake at up to ``max_decel_mps2``, coast, then accelerate at
up to ``max_accel_mps2`` (Table I: 6 and 1.5 m/s^2), and must cross before the merge lane ends,
at least ``-headway_m`` behind (centre to centre; -4 m is the closest end of the issue's [-12, -4] m range).
Braking first, then accelerating to the end, gives the highest final speed for a given distance
and time, so the search is over (crossing time, braking time); coasting fills the rest.

    python analysis/behind_crossing_speed.py [--headway -4]
"""

from __future__ import annotations

import argparse

import numpy as np

from cei_sumo.params import DESIRED_SPEED_MPS, TrackParams, VehicleParams

START_BEFORE_END_M = 130.0
"""The merging vehicle's centre starts this far before the end of the merge lane (SPEC section 7)."""


def fastest_behind_crossing(gap_m: float, dv_kmh: float, headway_m: float, step_s: float = 0.01):
    """``(speed m/s, crossing time s, y m)`` of the fastest behind-crossing, or ``None`` if none exists."""
    veh, track = VehicleParams(), TrackParams()
    y0 = track.merge_lane_length_m - START_BEFORE_END_M
    v0 = DESIRED_SPEED_MPS - dv_kmh / 3.6
    a, d = veh.max_accel_mps2, veh.max_decel_mps2
    best = None
    for t_cross in np.arange(step_s, 15.0, step_s):
        y_through = y0 - gap_m - veh.length_m + DESIRED_SPEED_MPS * t_cross
        # at least -headway_m behind the through vehicle, and before the merge lane ends
        distance = min(y_through + headway_m, track.merge_lane_length_m) - y0
        if distance < 0:
            continue
        if v0 * t_cross + a / 2 * t_cross**2 <= distance:  # full acceleration from the start fits
            v = v0 + a * t_cross
        else:
            t_brake = np.arange(0.0, t_cross, step_s)
            v_low = np.maximum(v0 - d * t_brake, 0.0)
            braked = (v0 + v_low) / 2 * np.minimum(t_brake, v0 / d)  # distance while braking (to a stop at most)
            rest = t_cross - t_brake
            need = distance - braked - v_low * rest  # to be covered by accelerating for t_acc at the end
            ok = need >= 0
            t_acc = np.sqrt(np.where(ok, need, 0.0) / (a / 2))
            ok &= t_acc <= rest
            if not ok.any():
                continue
            v = np.where(ok, v_low + a * t_acc, -np.inf).max()
        if best is None or v > best[0]:
            best = (float(v), float(t_cross), float(y0 + min(distance, v0 * t_cross + a / 2 * t_cross**2)))
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--headway", type=float, default=-4.0, help="headway at the crossing, m (< 0: behind)")
    args = parser.parse_args()
    print(f"through vehicle at {DESIRED_SPEED_MPS} m/s throughout; merging vehicle at least {-args.headway:g} m behind "
          f"at the crossing, before the merge lane ends")
    print("| gap m | dv km/h | fastest merging vehicle at the crossing, m/s | at t s | at y m |")
    print("| --- | --- | --- | --- | --- |")
    for gap in (20.0, 30.0, 40.0):
        for dv in (20.0, 30.0, 40.0):
            best = fastest_behind_crossing(gap, dv, args.headway)
            if best is None:
                print(f"| {gap:g} | {dv:g} | no behind-crossing before the lane's end | | |")
            else:
                print(f"| {gap:g} | {dv:g} | {best[0]:.1f} | {best[1]:.2f} | {best[2]:.1f} |")


if __name__ == "__main__":
    main()
