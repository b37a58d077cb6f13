"""Attach CEI control to a pair of vehicles in a running SUMO simulation.

This is the way in for users with their own TraCI or libsumo script (the simpla/Plexe
pattern): build a :class:`PairController` on a :class:`~cei_sumo.sumo.bridge.SumoBridge`
(``SumoBridge.attach(traci, frame)`` for a simulation you started yourself), then call
:meth:`PairController.act` once before every ``simulationStep()``. The controller owns the
two vehicles' states (our bicycle model is the truth; SUMO is told where they are with
``moveToXY``); everything else in the network stays under SUMO's models.

Each driver perceives the other vehicle of the pair only (the CEI model is a two-driver
model); SUMO's other vehicles react to the pair through SUMO's own models.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .params import VehicleParams
from .model.vehicle import step as vehicle_step
from .sumo.bridge import SumoBridge


PAIR_COLOURS = {True: (255, 140, 0, 255), False: (30, 110, 255, 255)}
"""sumo-gui colours: merging vehicle orange, through vehicle blue (as in the paper's figures)."""


@dataclass
class ControlledVehicle:
    """One vehicle of the pair: its driver, its model state and its last inputs."""

    vehicle_id: str
    driver: object
    state: np.ndarray
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    inputs: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_mps2: float = 0.0


class PairController:
    """Drives two vehicles with their drivers through one bridge, one step per :meth:`act`."""

    def __init__(self, bridge: SumoBridge, merging: ControlledVehicle, through: ControlledVehicle):
        self.bridge = bridge
        self.merging = merging
        self.through = through
        self.step_s = bridge.step_s

    @property
    def vehicles(self) -> tuple[ControlledVehicle, ControlledVehicle]:
        return (self.merging, self.through)

    def insert(self) -> None:
        """Add both vehicles to SUMO at their current model states and take them over."""
        for cv in self.vehicles:
            self._insert_vehicle(cv)

    def _insert_vehicle(self, cv: ControlledVehicle) -> None:
        self.bridge.add_controlled(cv.vehicle_id, cv.state, cv.vehicle, type_id=f"cei_{cv.vehicle_id}",
                                   color=PAIR_COLOURS[cv is self.merging])

    def take_over(self) -> None:
        """Take over two vehicles already in SUMO, starting from the states SUMO reports."""
        for cv in self.vehicles:
            s = self.bridge.read(cv.vehicle_id)
            cv.state = s.as_array()
            self.bridge.take_over(cv.vehicle_id, cv.vehicle)

    def decide(self) -> None:
        """Each driver chooses its inputs for the coming step from the current states."""
        m, t = self.merging, self.through
        m_inputs = np.asarray(m.driver.step(m.state, t.state, t.accel_mps2), dtype=float)
        t_inputs = np.asarray(t.driver.step(t.state, m.state, m.accel_mps2), dtype=float)
        m.inputs, t.inputs = m_inputs, t_inputs

    def advance(self) -> None:
        """Integrate both vehicles over one step with our model and place them in SUMO."""
        for cv in self.vehicles:
            self._advance_vehicle(cv)

    def _advance_vehicle(self, cv: ControlledVehicle) -> None:
        """One step of our model for one vehicle, then place it in SUMO.

        A vehicle whose front passes the end of the through road leaves SUMO (it is
        removed; ``moveToXY`` cannot place it off the network); its model state goes on.
        """
        new = vehicle_step(cv.state, cv.inputs, cv.vehicle, self.step_s)
        cv.accel_mps2 = float((new[3] - cv.state[3]) / self.step_s)
        cv.state = new
        if cv.vehicle_id not in self.bridge.controlled:
            return
        if new[1] + cv.vehicle.length_m / 2 >= self.bridge.frame.road_length_m:
            self.bridge.remove(cv.vehicle_id)
        else:
            self.bridge.place(cv.vehicle_id, new)

    def in_sumo(self, cv: ControlledVehicle) -> bool:
        """Whether SUMO still holds this vehicle (it leaves at the end of the road)."""
        return cv.vehicle_id in self.bridge.controlled

    def act(self) -> None:
        """:meth:`decide` then :meth:`advance`; call once before each ``simulationStep``."""
        self.decide()
        self.advance()
