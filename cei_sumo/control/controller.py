"""The one control path: take over, drive, place with ``moveToXY``, hand back.

:class:`ControlCore` is the only place where a vehicle leaves SUMO's models, is moved by our
vehicle model and is given back. Every way of driving vehicles with the CEI model goes through
it:

- :class:`PairController` (here): the paper's two-vehicle runs (``cei-sumo run``, batches,
  :mod:`cei_sumo.runs.simulation`), and a user's own script driving a pair;
- :class:`~cei_sumo.control.plugin.CEIPlugin`: any number of CEI vehicles in a user's loop, the traffic
  runs of :mod:`cei_sumo.runs.traffic` and ``cei-sumo traffic --sumocfg``.

What the core does to a vehicle (and nothing else):

- **take over** (:meth:`ControlCore.take_over`): ``setLaneChangeMode(id, 0)`` and
  ``setSpeedMode(id, 0)``; the modes it had before are kept for the hand-back;
- **drive** (:meth:`ControlCore.integrate`): one step of our bicycle model
  (:func:`cei_sumo.model.vehicle.step`) with the driver's inputs; the model state is the truth;
- **place** (:meth:`ControlCore.place`): ``setSpeed`` + ``moveToXY(keepRoute=3)`` in the merge
  frame the vehicle is driven in (:meth:`~cei_sumo.sumo.bridge.SumoBridge.place`), every step;
- **hand back** (:meth:`ControlCore.hand_back`): the kept modes (SUMO's defaults for a vehicle
  we inserted ourselves) and ``setSpeed(id, -1)``; ``moveToXY`` is not called any more.

A user's own TraCI or libsumo script (the simpla/Plexe pattern): build a
:class:`PairController` on a :class:`~cei_sumo.sumo.bridge.SumoBridge`
(``SumoBridge.attach(traci, frame)`` for a simulation you started yourself), then call
:meth:`PairController.act` once before every ``simulationStep()``. Each driver of a pair
perceives the other vehicle of the pair only (the CEI model is a two-driver model); SUMO's other
vehicles react to the pair through SUMO's own models.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..params import VehicleParams
from ..model.vehicle import step as vehicle_step
from ..sumo.bridge import SumoBridge


PAIR_COLOURS = {True: (255, 140, 0, 255), False: (30, 110, 255, 255)}
"""sumo-gui colours: merging vehicle orange, through vehicle blue (as in the paper's figures)."""


@dataclass
class ControlledVehicle:
    """One driven vehicle: its driver, its model state (merge frame) and its last inputs."""

    vehicle_id: str
    driver: object
    state: np.ndarray
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    inputs: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_mps2: float = 0.0


class ControlCore:
    """Take-over, integration, placing and hand-back of driven vehicles through one bridge.

    ``saved`` holds, per vehicle taken over, what the hand-back restores.
    """

    def __init__(self, bridge: SumoBridge):
        self.bridge = bridge
        self.step_s = bridge.step_s
        self.saved: dict[str, dict] = {}

    def is_driven(self, vehicle_id: str) -> bool:
        """Whether SUMO holds this vehicle and we drive it."""
        return vehicle_id in self.bridge.controlled

    def insert(self, cv: ControlledVehicle, type_id: str, color) -> None:
        """Add a vehicle to SUMO at its model state and take it over (it appears in the next step)."""
        self.bridge.add_controlled(cv.vehicle_id, cv.state, cv.vehicle, type_id=type_id, color=color)
        self.saved[cv.vehicle_id] = {}

    def take_over(self, cv: ControlledVehicle, keep_modes: bool = True) -> dict:
        """Take a vehicle already in SUMO away from its models; returns what the hand-back restores
        (its lane-change and speed modes; ``keep_modes=False``: SUMO's defaults)."""
        veh = self.bridge.api.vehicle
        saved = ({"lane_change_mode": veh.getLaneChangeMode(cv.vehicle_id),
                  "speed_mode": veh.getSpeedMode(cv.vehicle_id)} if keep_modes else {})
        self.bridge.take_over(cv.vehicle_id, cv.vehicle)
        self.saved[cv.vehicle_id] = saved
        return saved

    def integrate(self, cv: ControlledVehicle) -> None:
        """One step of our vehicle model with the driver's inputs; the acceleration of the step."""
        new = vehicle_step(cv.state, cv.inputs, cv.vehicle, self.step_s)
        cv.accel_mps2 = float((new[3] - cv.state[3]) / self.step_s)
        cv.state = new

    def place(self, cv: ControlledVehicle, frame=None) -> None:
        """Tell SUMO where the vehicle is (``moveToXY``, in ``frame``: default the bridge's)."""
        self.bridge.place(cv.vehicle_id, cv.state, frame)

    def advance(self, cv: ControlledVehicle, frame=None) -> None:
        """:meth:`integrate` then :meth:`place`."""
        self.integrate(cv)
        self.place(cv, frame)

    def hand_back(self, vehicle_id: str) -> None:
        """Give a vehicle back to SUMO's models: the modes kept at take-over (SUMO's defaults if
        none were kept), its colour if one was kept, and ``setSpeed(id, -1)``."""
        saved = self.saved.pop(vehicle_id, {})
        if "lane_change_mode" not in saved:
            self.bridge.release(vehicle_id)
            return
        self.bridge.controlled.pop(vehicle_id, None)
        veh = self.bridge.api.vehicle
        veh.setLaneChangeMode(vehicle_id, saved["lane_change_mode"])
        veh.setSpeedMode(vehicle_id, saved["speed_mode"])
        if "color" in saved:
            veh.setColor(vehicle_id, saved["color"])
        veh.setSpeed(vehicle_id, -1)

    def forget(self, vehicle_id: str) -> None:
        """Stop driving a vehicle that has left the simulation."""
        self.saved.pop(vehicle_id, None)
        self.bridge.controlled.pop(vehicle_id, None)

    def remove(self, vehicle_id: str) -> None:
        """Remove a driven vehicle from SUMO."""
        self.saved.pop(vehicle_id, None)
        self.bridge.remove(vehicle_id)


class PairController:
    """Drives two vehicles with their drivers through one :class:`ControlCore`, one step per :meth:`act`."""

    def __init__(self, bridge: SumoBridge, merging: ControlledVehicle, through: ControlledVehicle):
        self.bridge = bridge
        self.core = ControlCore(bridge)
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
        self.core.insert(cv, type_id=f"cei_{cv.vehicle_id}", color=PAIR_COLOURS[cv is self.merging])

    def take_over(self) -> None:
        """Take over two vehicles already in SUMO, starting from the states SUMO reports."""
        for cv in self.vehicles:
            cv.state = self.bridge.read(cv.vehicle_id).as_array()
            self.core.take_over(cv)

    def hand_back(self) -> None:
        """Give both vehicles back to SUMO's models (their modes from before the take-over)."""
        for cv in self.vehicles:
            if self.in_sumo(cv):
                self.core.hand_back(cv.vehicle_id)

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
        self.core.integrate(cv)
        if not self.in_sumo(cv):
            return
        if cv.state[1] + cv.vehicle.length_m / 2 >= self.bridge.frame.road_length_m:
            self.core.remove(cv.vehicle_id)
        else:
            self.core.place(cv)

    def in_sumo(self, cv: ControlledVehicle) -> bool:
        """Whether SUMO still holds this vehicle (it leaves at the end of the road)."""
        return self.core.is_driven(cv.vehicle_id)

    def act(self) -> None:
        """:meth:`decide` then :meth:`advance`; call once before each ``simulationStep``."""
        self.decide()
        self.advance()
