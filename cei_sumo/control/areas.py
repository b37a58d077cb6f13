"""The merge areas and what the drivers perceive in them: SUMO's vehicles read once per step and
converted into each area's frame, the driven vehicles' model states added (:mod:`cei_sumo.control.plugin`).

A mixin of :class:`~cei_sumo.control.plugin.CEIPlugin`: it uses the plugin's ``api``, ``areas``,
``driven``, ``_perceived`` and ``_seen_merging``.
"""

from __future__ import annotations

import numpy as np

from ..sumo.bridge import net_heading_rad, pose_to_net, poses_to_merge


class AreaPicture:
    """Reading SUMO's vehicles near the merge areas, in each area's frame."""

    def _read(self) -> tuple[dict[str, tuple], dict[str, tuple[str, int]]]:
        """SUMO's pose of every vehicle near a merge area, read once (subscriptions,
        :class:`~cei_sumo.sumo.bridge.EdgeReader`): ``vid -> (front bumper (x_net, y_net),
        heading_net, speed, accel, length)`` for vehicles not driven, and ``vid -> (road id,
        lane index)`` for all."""
        raw, roads = {}, {}
        for vid, (road, lane, pos, angle, speed, accel, length) in self.reader.read().items():
            roads[vid] = (road, lane)
            if vid in self.driven:
                continue
            raw[vid] = (pos, float(net_heading_rad(angle)), speed, accel, length)
        return raw, roads

    def _in_areas(self, raw: dict, roads: dict) -> list[dict[str, np.ndarray]]:
        """Per merge area: ``vid -> (x, y, heading, speed, accel, length)`` in its frame, for the
        vehicles on its perceived edges."""
        out: list[dict[str, np.ndarray]] = []
        for i, area in enumerate(self.areas):
            edges = self._perceived[i]
            vids = [vid for vid in raw if roads[vid][0] in edges]
            states: dict[str, np.ndarray] = {}
            if vids:
                poses = poses_to_merge(area, [raw[v][0] for v in vids], [raw[v][1] for v in vids],
                                       [raw[v][4] for v in vids])
                half = area.lane_width_m / 2
                for k, vid in enumerate(vids):
                    _, _, v, a, length = raw[vid]
                    x, y, th = poses[k]
                    if x > half and y < area.merge_lane_length_m:
                        self._seen_merging.add((i, vid))
                    states[vid] = np.array([x, y, th, v, a, length])
            out.append(states)
        return out

    def _add_driven(self, states: list[dict], roads: dict) -> None:
        """Every driven vehicle's model state into every area's picture (through the network
        frame for the other areas), as ``(x, y, heading, speed, accel, length)``."""
        for d in self.driven.values():
            own = self.areas[d.area]
            length = d.params.vehicle.length_m
            x, y, th, v = (float(q) for q in d.state)
            states[d.area][d.vehicle_id] = np.array([x, y, th, v, d.accel_mps2, length])
            if len(self.areas) == 1:
                continue
            front, th_net = pose_to_net(own, x, y, th, length)
            road = roads.get(d.vehicle_id, ("",))[0]
            for i, area in enumerate(self.areas):
                if i != d.area and road in self._perceived[i]:
                    xo, yo, tho = poses_to_merge(area, [front], [th_net], [length])[0]
                    states[i][d.vehicle_id] = np.array([xo, yo, tho, v, d.accel_mps2, length])

    def _show(self) -> None:
        """``show=True``: draw each driven vehicle's plan, beliefs and risk (not in the hand-over phase)."""
        for vid, d in self.driven.items():
            if d.handover_since_s is None:
                self.view.draw_driver(vid, d.role, d.state, d.driver, frame=self.areas[d.area])
            else:
                self.view.forget(vid)
