"""The paper's "continue the plan" as a driver: keep speed, keep the lane with pure pursuit.

Used before (and beside) the CEI driver: as a baseline, and with an optional scripted lane
change so that a run exercises a lane crossing. Same interface as :class:`CEIDriver`:
``step(own, other, other_accel_mps2) -> inputs``, ``trace()`` for the last step.
"""

from __future__ import annotations

import numpy as np

from ..params import PurePursuitParams, VehicleParams
from .vehicle import pure_pursuit_steer


class KeepLaneDriver:
    """Hold speed (``u_a = u_d = 0``) and pursue a lane centre.

    ``lane_x_m`` is the lateral centre to keep. If ``change_at_y_m`` is given, the driver
    switches to ``change_to_x_m`` once its centre passes that longitudinal position (a
    scripted lane change, e.g. from the merge lane to the through lane).
    """

    def __init__(
        self,
        lane_x_m: float,
        vehicle: VehicleParams | None = None,
        pursuit: PurePursuitParams | None = None,
        change_at_y_m: float | None = None,
        change_to_x_m: float = 0.0,
    ):
        self.vehicle = vehicle or VehicleParams()
        self.pursuit = pursuit or PurePursuitParams()
        self.target_x_m = lane_x_m
        self.change_at_y_m = change_at_y_m
        self.change_to_x_m = change_to_x_m

    def step(self, own: np.ndarray, other: np.ndarray | None = None, other_accel_mps2: float = 0.0) -> np.ndarray:
        """Inputs ``(u_a, u_d, u_s)`` for the step starting at state ``own``."""
        if self.change_at_y_m is not None and own[1] >= self.change_at_y_m:
            self.target_x_m = self.change_to_x_m
        u_s = float(pure_pursuit_steer(tuple(own), self.target_x_m, self.vehicle, self.pursuit))
        return np.array([0.0, 0.0, u_s])

    def trace(self) -> dict:
        """Per-step diagnostics for the run's trace (none beyond the target lane)."""
        return {"target_x": self.target_x_m}
