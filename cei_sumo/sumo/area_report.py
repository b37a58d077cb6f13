"""What ``cei-sumo net inspect NET`` prints: the merge areas of a network and the candidates
skipped, with the reason (SPEC section 10, "What the user is told"), as text lines or as a
JSON-ready dict. Lengths in m."""

from __future__ import annotations

import math

from .areas import NetworkAreas
from .frame import MergeFrame


def area_facts(area: MergeFrame) -> dict:
    """One area as a flat, JSON-ready dict (ids, kind, side, lengths and lane widths in m)."""
    return {
        "kind": area.kind, "side": area.side, "merge_edge_id": area.merge_edge_id,
        "through_edge_id": area.through_edge_id, "node_id": area.node_id or None,
        "merge_lane_id": area.merge_lane_id, "through_lane_id": area.through_lane_id,
        "merge_lane_ids": list(area.merge_lane_ids), "through_lane_ids": list(area.through_lane_ids),
        "outer_lane_ids": list(area.outer_lane_ids),
        "merge_lane_length_m": round(area.merge_lane_length_m, 3), "road_length_m": round(area.road_length_m, 3),
        "lane_width_m": round(area.lane_width_m, 4),
        "merge_lane_width_m": None if math.isnan(area.merge_lane_width_m) else area.merge_lane_width_m,
        "through_lane_width_m": None if math.isnan(area.through_lane_width_m) else area.through_lane_width_m,
        "min_radius_m": None if math.isinf(area.min_radius_m) else round(area.min_radius_m, 1),
        "route_edges": list(area.route_edges), "ramp_edges": list(area.ramp_edges),
    }


def _line(i: int, a: dict) -> str:
    widths = f"lanes {a['merge_lane_width_m']:g} / {a['through_lane_width_m']:g} m wide" \
        if a["merge_lane_width_m"] is not None else ""
    where = f"at node {a['node_id']}" if a["kind"] == "node" else f"on edge {a['merge_edge_id']}"
    curve = "straight" if a["min_radius_m"] is None else f"radius >= {a['min_radius_m']:g} m"
    outer = f"; outer ending lanes {', '.join(a['outer_lane_ids'])} stay SUMO's" if a["outer_lane_ids"] else ""
    return (f"area {i}: {a['kind']}, {a['side']} side, {where}: merge lane {a['merge_lane_id']} "
            f"{a['merge_lane_length_m']:.1f} m into through lane {a['through_lane_id']}, area {a['road_length_m']:.1f} m, "
            f"lane width {a['lane_width_m']:.2f} m ({widths}), {curve}; through road "
            f"{' -> '.join(a['route_edges'])}{outer}")


def describe_areas(found: NetworkAreas, text: bool = False):
    """The areas and skipped candidates of ``found``: a dict (``text=False``) or text lines."""
    facts = {"net_file": found.net_file, "lefthand": found.lefthand,
             "areas": [area_facts(a) for a in found.areas],
             "skipped": [{"kind": s.kind, "candidate": s.where, "reason": s.reason} for s in found.skipped]}
    if not text:
        return facts
    hand = ", left-hand traffic" if found.lefthand else ""
    lines = [f"{found.net_file}: {len(found.areas)} merge area(s), {len(found.skipped)} candidate(s) skipped{hand}"]
    lines += [_line(i, a) for i, a in enumerate(facts["areas"], start=1)]
    lines += [f"skipped {s['kind']} {s['candidate']}: {s['reason']}" for s in facts["skipped"]]
    return lines
