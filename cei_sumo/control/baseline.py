"""SUMO-driven baseline vehicles: SUMO's own LC2013 / SL2015 lane-change models in our runs.

A role whose controller is ``sumo:LC2013`` or ``sumo:SL2015`` is not driven by a model of
ours: its vehicle is inserted as an ordinary SUMO vehicle at the run's initial state and SUMO
drives it (Krauss car following + the chosen lane-change model). Each step the run reads it
back with :meth:`~cei_sumo.sumo.bridge.SumoBridge.read` (merge frame, vehicle centre), so its
trace has the same columns as a CEI vehicle's (``steer`` and the normalised inputs are NaN,
``accel`` is SUMO's) and :func:`cei_sumo.runs.metrics.outcome` works unchanged. A model-driven
vehicle of a mixed pair observes the SUMO vehicle through that read, as it would a CEI one.

The vType of a baseline vehicle (written to a route file that SUMO loads, see
:func:`write_vtypes`) has the paper's geometry and limits (4.4 x 1.8 m, accel 1.5 m/s^2,
decel and emergencyDecel 6 m/s^2), ``sigma = 0`` and ``speedFactor = 1`` (deterministic),
``maxSpeed`` = the drivers' desired speed (27.8 m/s), SUMO's defaults otherwise (e.g.
``tau = 1 s``, ``minGap = 2.5 m``), then the scenario's overrides (any vType attribute of
SUMO's schema, e.g. ``lcCooperative``, ``lcStrategic``, ``lcAssertive``, ``tau``).

SUMO options (SPEC section 9): LC2013 changes lanes within one step (SUMO's default, kept as
ours: :data:`LANECHANGE_DURATION_S` = 0) unless ``--lanechange.duration`` is set (e.g. 3 s, a
scenario/CLI option), which makes the lateral motion continuous. SL2015 needs the sublane model,
``--lateral-resolution`` (default 0.8 m); with it SUMO refuses vTypes that name LC2013, so one
run cannot hold both. A CEI vehicle placed with ``moveToXY`` works unchanged with the sublane
model (its SUMO pose stays exact).

Same initial state: the vehicle departs at t = 0 exactly at the CEI counterpart's initial state
(:func:`vehicle_xml`): lane, front bumper, speed and, for both models, the lateral offset from the
lane centre as ``departPosLat`` (SUMO 1.28 keeps it for LC2013 too). Heading is SUMO's (along the
lane, pi/2). So its first trace row equals the CEI one of the same configuration and seed.

Measured with SUMO 1.28.0 (see ``tests/test_baseline.py``): with two LC2013 vehicles the
through vehicle brakes at once (at up to 6 m/s^2, default ``lcCooperative = 1``) to let the merging
vehicle in, and the merging vehicle merges ahead; with two SL2015 vehicles the through vehicle
keeps its speed and the merging vehicle slows down and merges behind it near the end of the
merge lane.
"""

from __future__ import annotations

import difflib
import functools
import math
import os
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .controller import ControlledVehicle, PairController
from ..params import DESIRED_SPEED_MPS, VehicleParams
from ..sumo.bridge import SumoBridge

LANE_CHANGE_MODELS = {"sumo:LC2013": "LC2013", "sumo:SL2015": "SL2015"}
"""Controller name -> SUMO ``laneChangeModel``."""

LANECHANGE_DURATION_S = 0.0
"""Default ``--lanechange.duration`` for LC2013 runs, s (0 = SUMO's default: within one step)."""

LATERAL_RESOLUTION_M = 0.8
"""Default ``--lateral-resolution`` for SL2015 runs, m."""

RESERVED_VTYPE_ATTRIBUTES = {
    "id": "set by the run",
    "refId": "set by the run",
    "laneChangeModel": "chosen by the controller (sumo:LC2013 / sumo:SL2015)",
    "length": "the vehicle geometry is the model's (4.4 x 1.8 m)",
    "width": "the vehicle geometry is the model's (4.4 x 1.8 m)",
    "probability": "not meaningful for a single vehicle",
}

_FALLBACK_VTYPE_ATTRIBUTES = {
    name: "floatType"
    for name in (
        "accel decel emergencyDecel apparentDecel sigma tau minGap maxSpeed desiredMaxSpeed "
        "speedFactor speedDev actionStepLength maxSpeedLat minGapLat startupDelay lcStrategic "
        "lcCooperative lcSpeedGain lcKeepRight lcSublane lcPushy lcPushyGap lcAssertive "
        "lcImpatience lcTimeToImpatience lcAccelLat lcLookaheadLeft lcSpeedGainRight "
        "lcOvertakeRight lcSigma lcCooperativeSpeed lcStrategicLookahead"
    ).split()
}


def lane_change_model(controller: str) -> str | None:
    """SUMO's lane-change model of a ``sumo:*`` controller name, ``None`` for our drivers."""
    return LANE_CHANGE_MODELS.get(controller)


@functools.lru_cache(maxsize=1)
def vtype_attributes() -> dict[str, str]:
    """vType attribute names -> XSD type, read from SUMO's own schema (``types/route.xsd``).

    Falls back to a short built-in list if the schema is not found.
    """
    try:
        import sumo  # the eclipse-sumo wheel
        import xml.etree.ElementTree as ET

        xsd = Path(sumo.SUMO_HOME) / "data" / "xsd" / "types" / "route.xsd"
        tag = "{http://www.w3.org/2001/XMLSchema}"
        for ct in ET.parse(xsd).iter(f"{tag}complexType"):
            if ct.get("name") == "vTypeBaseType":
                found = {a.get("name"): a.get("type") or "" for a in ct.iter(f"{tag}attribute")}
                if found:
                    return found
    except Exception:  # noqa: BLE001 - any problem reading the schema: use the fallback
        pass
    return dict(_FALLBACK_VTYPE_ATTRIBUTES)


def validate_vtype(values: dict, where: str) -> dict:
    """Check vType overrides against SUMO's schema; return them unchanged.

    Raises ``ValueError`` ``"<where>.<name>: expected …, got …"`` for an unknown or reserved
    attribute or a value of the wrong kind (numbers must be finite; SUMO checks the rest).
    """
    known = vtype_attributes()
    for name, value in values.items():
        path = f"{where}.{name}"
        if name in RESERVED_VTYPE_ATTRIBUTES:
            raise ValueError(f"{path}: cannot be overridden ({RESERVED_VTYPE_ATTRIBUTES[name]})")
        if name not in known:
            close = difflib.get_close_matches(name, list(known), n=3)
            hint = f" (did you mean {' or '.join(close)}?)" if close else ""
            raise ValueError(f"{path}: unknown SUMO vType attribute{hint}")
        xsd_type = known[name]
        if isinstance(value, bool):
            if xsd_type != "boolType":
                raise ValueError(f"{path}: expected a number or string, got {value!r}")
            continue
        if isinstance(value, (int, float)):
            if not math.isfinite(value):
                raise ValueError(f"{path}: expected a finite number, got {value!r}")
            if xsd_type.startswith("positive") and value <= 0:
                raise ValueError(f"{path}: expected a number > 0, got {value!r}")
            if xsd_type.startswith("nonNegative") and value < 0:
                raise ValueError(f"{path}: expected a number >= 0, got {value!r}")
            continue
        if isinstance(value, str):
            if xsd_type in ("floatType", "positiveFloatType", "nonNegativeFloatType", "xsd:float"):
                raise ValueError(f"{path}: expected a number, got {value!r}")
            continue
        raise ValueError(f"{path}: expected a number or string, got {value!r}")
    return values


def sumo_options(models: set[str], lanechange_duration_s: float = LANECHANGE_DURATION_S,
                 lateral_resolution_m: float = LATERAL_RESOLUTION_M) -> list[str]:
    """Extra SUMO options for a run whose baseline vehicles use ``models``."""
    if {"LC2013", "SL2015"} <= models:
        raise ValueError("controllers: sumo:LC2013 and sumo:SL2015 cannot share one run "
                         "(SL2015 needs the sublane model, which refuses LC2013)")
    if "SL2015" in models:
        return ["--lateral-resolution", repr(float(lateral_resolution_m))]
    if "LC2013" in models and lanechange_duration_s > 0:
        return ["--lanechange.duration", repr(float(lanechange_duration_s))]
    return []


def vtype_xml(type_id: str, model: str, vehicle: VehicleParams, max_speed_mps: float = DESIRED_SPEED_MPS,
              overrides: dict | None = None) -> str:
    """One ``<vType>`` element of a baseline vehicle (module docstring for the defaults)."""
    attrs = {
        "id": type_id,
        "laneChangeModel": model,
        "length": vehicle.length_m,
        "width": vehicle.width_m,
        "accel": vehicle.max_accel_mps2,
        "decel": vehicle.max_decel_mps2,
        "emergencyDecel": vehicle.max_decel_mps2,
        "sigma": 0.0,
        "speedFactor": 1.0,
        "maxSpeed": max_speed_mps,
    }
    attrs.update(overrides or {})
    text = " ".join(f"{k}={quoteattr(_xml_value(v))}" for k, v in attrs.items())
    return f"    <vType {text}/>"


def _xml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def vehicle_xml(vehicle_id: str, type_id: str, route_id: str, state, frame, model: str,
                length_m: float) -> str:
    """One ``<vehicle>`` departing at t = 0 at merge-frame ``state = (x, y, heading, speed)``.

    ``departPos`` is the front bumper (``y + length / 2``, SUMO's position); the lateral offset
    from the lane centre becomes ``departPosLat`` (SUMO's points left, the merge frame's ``x``
    right), for LC2013 as for SL2015. ``model`` is kept for the signature's sake (both the same).
    """
    x, y, _, v = (float(s) for s in state)
    lane = frame.lane_index_at(x)
    attrs = {
        "id": vehicle_id,
        "type": type_id,
        "route": route_id,
        "depart": 0.0,
        "departLane": lane,
        "departPos": y + length_m / 2,
        "departSpeed": max(v, 0.0),
    }
    lane_centre_x = frame.lane_width_m if lane == 0 else 0.0
    attrs["departPosLat"] = -(x - lane_centre_x)
    text = " ".join(f"{k}={quoteattr(_xml_value(v))}" for k, v in attrs.items())
    return f"    <vehicle {text}/>"


def write_routes(path: str | os.PathLike, route_id: str, route_edges, elements: list[str]) -> Path:
    """Write vTypes and vehicles as a SUMO route file (loaded with ``--route-files``)."""
    path = Path(path)
    route = f"    <route id={quoteattr(route_id)} edges={quoteattr(' '.join(route_edges))}/>"
    path.write_text("<routes>\n" + "\n".join([route, *elements]) + "\n</routes>\n")
    return path


class SumoDriven:
    """Placeholder driver of a vehicle that SUMO drives: no inputs of ours (NaN)."""

    sumo_driven = True

    def __init__(self, model: str):
        self.model = model

    def step(self, own, other=None, other_accel_mps2: float = 0.0) -> np.ndarray:
        return np.full(3, np.nan)


class BaselinePair(PairController):
    """A :class:`PairController` in which some vehicles are driven by SUMO.

    ``sumo_ids`` are the ids of the SUMO-driven vehicles; they come from the route file of
    :func:`write_routes` and depart in the first step, together with the model-driven vehicles
    that :meth:`insert` adds. Model-driven vehicles are inserted, integrated and placed as in
    :class:`PairController`; the state of SUMO-driven ones is refreshed by :meth:`sync` from
    what SUMO reports after each step.
    """

    def __init__(self, bridge: SumoBridge, merging: ControlledVehicle, through: ControlledVehicle,
                 sumo_ids):
        super().__init__(bridge, merging, through)
        self.sumo_ids = frozenset(sumo_ids)
        self._departed: set[str] = set()

    def is_sumo_driven(self, cv: ControlledVehicle) -> bool:
        return cv.vehicle_id in self.sumo_ids

    def insert(self) -> None:
        """Add the model-driven vehicles (the SUMO-driven ones are in the route file)."""
        for cv in self.vehicles:
            if not self.is_sumo_driven(cv):
                self._insert_vehicle(cv)

    def sync(self, seen: dict) -> None:
        """Copy the states SUMO reported (``seen``: vehicle id -> VehicleState) into the pair.

        Raises ``RuntimeError`` if SUMO did not insert a baseline vehicle in the first step.
        """
        for cv in self.vehicles:
            if not self.is_sumo_driven(cv):
                continue
            state = seen.get(cv.vehicle_id)
            if state is None:
                if cv.vehicle_id not in self._departed:
                    raise RuntimeError(
                        f"SUMO did not insert the {cv.vehicle_id} vehicle at y = {cv.state[1]:.2f} m, "
                        f"{cv.state[3]:.2f} m/s (unsafe initial state for its car-following model?)")
                continue
            self._departed.add(cv.vehicle_id)
            cv.state = state.as_array()
            cv.accel_mps2 = state.accel_mps2

    def advance(self) -> None:
        """Integrate and place the model-driven vehicles; SUMO moves the others."""
        for cv in self.vehicles:
            if not self.is_sumo_driven(cv):
                self._advance_vehicle(cv)

    def in_sumo(self, cv: ControlledVehicle) -> bool:
        if self.is_sumo_driven(cv):
            return cv.vehicle_id in self.bridge.api.vehicle.getIDList()
        return super().in_sumo(cv)

    def arrived(self) -> list[str]:
        """Ids of SUMO-driven vehicles that have left the network (reached the end of the road)."""
        present = set(self.bridge.api.vehicle.getIDList())
        return [vid for vid in self.sumo_ids if vid in self._departed and vid not in present]
