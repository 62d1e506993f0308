"""QGroundControl ``.plan`` files: the mission of one, as sim/mission.py's items in the swarm's
ENU frame (a scenario's ``[mission] plan``, bridge/scenario/mission_table.py).

A .plan is JSON (QGroundControl's PlanMasterController): ``fileType`` "Plan", and ``mission``
with ``items``. Each ``SimpleItem`` is one MAVLink mission item: ``command`` (MAV_CMD),
``frame`` (MAV_FRAME), ``params`` (param1..param4, latitude deg, longitude deg, altitude m; a
null is NaN, as QGroundControl writes it), ``autoContinue``. Its latitude and longitude become
ENU through the scenario's geodetic origin (agents/frames.py, flat earth); its altitude is
above the origin's (MAV_FRAME_GLOBAL, _INT: AMSL) or above home (MAV_FRAME_GLOBAL_RELATIVE_ALT,
_INT), home being where the leader starts, as PX4's home is where it arms. Survey, corridor and
structure scans (``ComplexItem``), terrain frames and the commands the core does not fly are
refused naming the item. Of each command only the parameters the core flies are kept
(sim/mission.py: the others PX4's multicopter ignores), so that the items write back to TOML.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from agents.frames import enu_from_geodetic
from sim.mission import (DO_CHANGE_SPEED, NAV_LAND, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_TAKEOFF, NAV_WAYPOINT,
                         SUPPORTED_COMMANDS, MissionItem)
from sim.scenario import GeodeticOrigin, ScenarioError

NAN = math.nan
PLAN_FILE_TYPE = "Plan"
SIMPLE_ITEM = "SimpleItem"
PARAM_COUNT = 7  # param1..param4, latitude, longitude, altitude
LAT, LON, ALT = 4, 5, 6  # their places in ``params``
# MAV_FRAME: altitude above mean sea level, or above home
FRAME_GLOBAL, FRAME_MISSION, FRAME_GLOBAL_RELATIVE_ALT = 0, 2, 3
FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT = 5, 6
AMSL_FRAMES = frozenset({FRAME_GLOBAL, FRAME_GLOBAL_INT})
RELATIVE_FRAMES = frozenset({FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT})
# The parameters (1-based) the core flies of each command; the others are set to 0 (NaN: param4)
FLOWN_PARAMS = {NAV_WAYPOINT: (1, 2, 3, 4), NAV_TAKEOFF: (4,), NAV_LAND: (4,), NAV_LOITER_TIME: (1,),
                DO_CHANGE_SPEED: (2,), NAV_RETURN_TO_LAUNCH: ()}
GROUND_SPEED = 1.0  # DO_CHANGE_SPEED's speed type, as the TOML form writes it (a multicopter flies either)


def read_plan(path: Path, origin: GeodeticOrigin, home_enu_m, where: str = "plan") -> tuple[MissionItem, ...]:
    """The mission items of the .plan file ``path``; ScenarioError naming ``where``, the file
    and the item at fault."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ScenarioError(f"{where}: cannot read {path}: {exc.strerror}") from None
    try:
        doc = json.loads(text)
    except ValueError as exc:
        raise ScenarioError(f"{where}: {path} is not JSON: {exc}") from None
    return plan_items(doc, origin, home_enu_m, f"{where} ({path})")


def plan_items(doc, origin: GeodeticOrigin, home_enu_m, where: str = "plan") -> tuple[MissionItem, ...]:
    """The mission items of a parsed .plan document (``read_plan``)."""
    if not isinstance(doc, dict) or doc.get("fileType") != PLAN_FILE_TYPE:
        raise ScenarioError(f"{where}: not a QGroundControl plan (fileType must be {PLAN_FILE_TYPE!r})")
    mission = doc.get("mission")
    items = mission.get("items") if isinstance(mission, dict) else None
    if not isinstance(items, list) or not items:
        raise ScenarioError(f"{where}: mission.items must be a non-empty list")
    return tuple(_item(raw, origin, home_enu_m, f"{where}: mission.items[{i}]") for i, raw in enumerate(items))


def _number(value, name: str) -> float:
    """A param: a number, or null (NaN)."""
    if value is None:
        return NAN
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{name} must be a number or null, got {value!r}")
    return float(value)


def _item(raw, origin: GeodeticOrigin, home_enu_m, where: str) -> MissionItem:
    if not isinstance(raw, dict):
        raise ScenarioError(f"{where} must be an object, got {type(raw).__name__}")
    if raw.get("type") != SIMPLE_ITEM:
        raise ScenarioError(f"{where}: type {raw.get('type')!r} is not supported: only {SIMPLE_ITEM}s (a survey, "
                            "corridor or structure scan is a ComplexItem)")
    command, frame, auto = raw.get("command"), raw.get("frame"), raw.get("autoContinue", True)
    for key, value in (("command", command), ("frame", frame)):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{where}.{key} must be an integer, got {value!r}")
    if not isinstance(auto, bool):
        raise ScenarioError(f"{where}.autoContinue must be true or false, got {auto!r}")
    params = raw.get("params")
    if not isinstance(params, list) or len(params) != PARAM_COUNT:
        raise ScenarioError(f"{where}.params must be a list of {PARAM_COUNT} numbers (or nulls), got {params!r}")
    values = [_number(v, f"{where}.params[{k}]") for k, v in enumerate(params)]
    if command not in SUPPORTED_COMMANDS:
        why = MissionItem(command).refusal()
        raise ScenarioError(f"{where}: {why} (supported: NAV_WAYPOINT, NAV_TAKEOFF, NAV_LAND, NAV_LOITER_TIME, "
                            "NAV_RETURN_TO_LAUNCH, DO_CHANGE_SPEED)")
    position = (NAN, NAN, NAN)
    if command not in (NAV_RETURN_TO_LAUNCH, DO_CHANGE_SPEED):
        position = _enu(values[LAT], values[LON], values[ALT], frame, command, origin, home_enu_m, where)
    flown = FLOWN_PARAMS[command]
    p = [values[k - 1] if k in flown else (NAN if k == 4 else 0.0) for k in range(1, 5)]
    if command == DO_CHANGE_SPEED:
        p[0] = GROUND_SPEED
    item = MissionItem(command, position, *p, autocontinue=auto)
    why = item.refusal()
    if why is not None:
        raise ScenarioError(f"{where}: {why}")
    return item


def _enu(lat: float, lon: float, alt: float, frame: int, command: int, origin: GeodeticOrigin, home_enu_m,
         where: str) -> tuple[float, float, float]:
    """ENU of an item's latitude, longitude and altitude in its frame (NaN latitude and
    longitude: where the vehicle is; a landing's altitude is the ground's, not read)."""
    if frame not in AMSL_FRAMES | RELATIVE_FRAMES:
        raise ScenarioError(f"{where}.frame {frame} is not supported: MAV_FRAME_GLOBAL (0, 5) or "
                            "MAV_FRAME_GLOBAL_RELATIVE_ALT (3, 6)")
    if math.isnan(lat) != math.isnan(lon):
        raise ScenarioError(f"{where}: latitude and longitude must both be given or both be null")
    if not math.isnan(lat) and not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise ScenarioError(f"{where}: latitude {lat} / longitude {lon} out of range")
    x = y = NAN
    if not math.isnan(lat):
        x, y, _ = enu_from_geodetic(lat, lon, origin.alt_m, origin.lat_deg, origin.lon_deg, origin.alt_m).tolist()
    if command == NAV_LAND:
        return x, y, NAN
    z = float(home_enu_m[2]) + alt if frame in RELATIVE_FRAMES else alt - origin.alt_m
    return x, y, z
