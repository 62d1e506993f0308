"""Mission items on the wire and in the core: MISSION_ITEM_INT / MISSION_ITEM as they came, their
check as PX4's MavlinkMissionManager::parse_mavlink_mission_item answers them, their position in
the swarm's ENU frame (``sim.mission.MissionItem``), and the fields a download sends back.

A ``WireItem`` keeps an uploaded item as it came (frame, command, params, x, y, z, INT or float
message), so that a download returns the same items. A download in the other encoding than the
upload's (MISSION_REQUEST vs MISSION_REQUEST_INT) converts x, y as PX4's
format_mavlink_mission_item does: degE7 <-> degrees in the global frames (GLOBAL_INT <->
GLOBAL, GLOBAL_RELATIVE_ALT_INT <-> GLOBAL_RELATIVE_ALT), m * 1e4 <-> m in the local ones.

Frames (MAV_FRAME), and how an item's x, y, z become the swarm's ENU position (m):
- GLOBAL, GLOBAL_INT: latitude, longitude, altitude AMSL, about the scenario's geodetic origin
  (agents/frames.py ``enu_from_geodetic``). In MISSION_ITEM_INT x, y are degE7; in MISSION_ITEM
  degrees, and the _INT frames are refused there (MAV_MISSION_UNSUPPORTED_FRAME), as PX4 does.
- GLOBAL_RELATIVE_ALT, GLOBAL_RELATIVE_ALT_INT: the same, the altitude over home.
- MISSION: no position (DO_CHANGE_SPEED, NAV_RETURN_TO_LAUNCH).
- LOCAL_NED, LOCAL_ENU: metres about the vehicle's local origin (GPS_GLOBAL_ORIGIN; in
  MISSION_ITEM_INT x, y are m * 1e4, as MAVLink defines them). PX4 refuses these frames; they
  are accepted here for a swarm planned in metres.

Refusals, by MAV_MISSION_RESULT: a frame not listed: MAV_MISSION_UNSUPPORTED_FRAME; a command the
core does not fly in that frame (sim/mission.py): MAV_MISSION_UNSUPPORTED; a geofence or rally
command in a mission, or a fence polygon of fewer than three vertices: MAV_MISSION_ERROR (PX4's
answers); a field the core cannot fly (NaN, inf, out of range): MAV_MISSION_INVALID_PARAM1 ..
_PARAM4, _PARAM5_X, _PARAM6_Y, _PARAM7 by the first bad field (PX4 accepts such an item and its
navigator's feasibility check refuses the mission later; here it is refused at once, by field).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import common as mavlink

from agents.frames import enu_from_geodetic, geodetic_from_enu, ned_from_enu_xyz
from sim.mission import (DO_CHANGE_SPEED, MISSION_TYPE_FENCE, MISSION_TYPE_MISSION, MISSION_TYPE_RALLY, NAV_LAND,
                         NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_TAKEOFF, NAV_WAYPOINT, MissionItem)

M = mavlink
DEG_E7 = 1e7  # MISSION_ITEM_INT's global x, y: degrees * 1e7
LOCAL_INT_SCALE = 1e4  # MISSION_ITEM_INT's local x, y: metres * 1e4
LAT_MAX_DEG, LON_MAX_DEG = 90.0, 180.0
FENCE_POLYGON_MIN_VERTICES = 3  # PX4: "Fence: too few vertices"

GLOBAL_FRAMES = frozenset({M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT})
GLOBAL_INT_FRAMES = frozenset({M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
RELATIVE_FRAMES = frozenset({M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
LOCAL_FRAMES = frozenset({M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_ENU})
FLOAT_FRAME_OF_INT = {M.MAV_FRAME_GLOBAL_INT: M.MAV_FRAME_GLOBAL,
                      M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: M.MAV_FRAME_GLOBAL_RELATIVE_ALT}
INT_FRAME_OF_FLOAT = {v: k for k, v in FLOAT_FRAME_OF_INT.items()}

POSITION_COMMANDS = frozenset({NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LAND, NAV_TAKEOFF})  # in a positional frame
FRAMELESS_COMMANDS = frozenset({DO_CHANGE_SPEED, NAV_RETURN_TO_LAUNCH})  # in MAV_FRAME_MISSION
FENCE_POLYGONS = frozenset({M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION})
FENCE_COMMANDS = FENCE_POLYGONS | {M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
                                   M.MAV_CMD_NAV_FENCE_RETURN_POINT}
RALLY_COMMANDS = frozenset({M.MAV_CMD_NAV_RALLY_POINT})
PLAN_COMMANDS = {MISSION_TYPE_FENCE: FENCE_COMMANDS, MISSION_TYPE_RALLY: RALLY_COMMANDS}

# The parameters among param1..param3 each command reads (PX4's parse_mavlink_mission_item and the
# core, sim/mission.py); the others are unused and may be NaN, as MAVLink has it (MAVSDK sends a
# takeoff's as NaN). param4 (yaw) may always be NaN: keep the heading.
READ_PARAMS = {NAV_WAYPOINT: (1, 2, 3), NAV_LOITER_TIME: (1,), NAV_TAKEOFF: (), NAV_LAND: (),
               NAV_RETURN_TO_LAUNCH: (), DO_CHANGE_SPEED: (1, 2)}
UNUSED_PARAM = 0.0  # what the core is handed for an unused NaN parameter (the wire item keeps the NaN)

# The result naming each field, in the order they are checked.
PARAM_RESULTS = (M.MAV_MISSION_INVALID_PARAM1, M.MAV_MISSION_INVALID_PARAM2, M.MAV_MISSION_INVALID_PARAM3,
                 M.MAV_MISSION_INVALID_PARAM4)
X_RESULT, Y_RESULT, Z_RESULT = M.MAV_MISSION_INVALID_PARAM5_X, M.MAV_MISSION_INVALID_PARAM6_Y, M.MAV_MISSION_INVALID_PARAM7


@dataclass(frozen=True)
class WireItem:
    """One MISSION_ITEM(_INT) as it came: x, y as sent (ints in an INT message), its own seq
    and target fields dropped (the store's index is the seq)."""

    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: float
    y: float
    z: float
    mission_type: int = MISSION_TYPE_MISSION
    is_int: bool = True

    @classmethod
    def from_message(cls, m) -> "WireItem":
        is_int = m.get_type() == "MISSION_ITEM_INT"
        return cls(int(m.frame), int(m.command), int(m.current), int(m.autocontinue), float(m.param1),
                   float(m.param2), float(m.param3), float(m.param4), int(m.x) if is_int else float(m.x),
                   int(m.y) if is_int else float(m.y), float(m.z), int(getattr(m, "mission_type", 0)), is_int)

    def for_download(self, int_mode: bool) -> "WireItem":
        """The item as a MISSION_ITEM_INT (int_mode) or a MISSION_ITEM: itself in its own
        encoding, else x, y and the frame converted as PX4 formats them."""
        if int_mode == self.is_int:
            return self
        scale = DEG_E7 if self.frame in GLOBAL_FRAMES | GLOBAL_INT_FRAMES else (
            LOCAL_INT_SCALE if self.frame in LOCAL_FRAMES else 1.0)
        if int_mode:
            return replace(self, frame=INT_FRAME_OF_FLOAT.get(self.frame, self.frame), is_int=True,
                           x=_int_or_zero(self.x * scale), y=_int_or_zero(self.y * scale))
        return replace(self, frame=FLOAT_FRAME_OF_INT.get(self.frame, self.frame), is_int=False,
                       x=self.x / scale, y=self.y / scale)


@dataclass(frozen=True)
class FrameRef:
    """What the frames are about: the scenario's geodetic origin (lat_deg, lon_deg, alt_m), home's
    ENU up (m: the relative altitudes' zero) and the local origin's ENU position (m)."""

    origin: object
    home_up_m: float
    local_origin_enu_m: tuple[float, float, float]


def _int_or_zero(v: float) -> int:
    return int(round(v)) if math.isfinite(v) else 0


def _xy_degrees(item: WireItem) -> tuple[float, float]:
    if item.is_int:
        return item.x / DEG_E7, item.y / DEG_E7
    return item.x, item.y


def position_enu_m(item: WireItem, ref: FrameRef) -> tuple[float, float, float]:
    """The item's x, y, z as a position in the swarm's ENU frame (m); NaN where they are NaN."""
    if item.frame in GLOBAL_FRAMES | GLOBAL_INT_FRAMES:
        lat, lon = _xy_degrees(item)
        o = ref.origin
        alt_amsl = item.z + (o.alt_m + ref.home_up_m if item.frame in RELATIVE_FRAMES else 0.0)
        e, n, u = enu_from_geodetic(lat, lon, alt_amsl, o.lat_deg, o.lon_deg, o.alt_m)
        return float(e), float(n), float(u)
    if item.frame in LOCAL_FRAMES:
        scale = LOCAL_INT_SCALE if item.is_int else 1.0
        x, y, z = item.x / scale, item.y / scale, item.z
        if item.frame == M.MAV_FRAME_LOCAL_NED:
            x, y, z = ned_from_enu_xyz(x, y, z)  # the NED <-> ENU swap is its own inverse
        ox, oy, oz = ref.local_origin_enu_m
        return x + ox, y + oy, z + oz
    return math.nan, math.nan, math.nan


def core_item(item: WireItem, ref: FrameRef) -> MissionItem:
    """The item resolved for the core (sim/mission.py), in the swarm's ENU frame; a NaN
    parameter the command does not read handed as UNUSED_PARAM."""
    read = READ_PARAMS.get(item.command, (1, 2, 3))
    p1, p2, p3 = (v if i in read or not math.isnan(v) else UNUSED_PARAM
                  for i, v in enumerate((item.param1, item.param2, item.param3), start=1))
    return MissionItem(item.command, position_enu_m(item, ref), p1, p2, p3, item.param4, bool(item.autocontinue))


def wire_item(item: MissionItem, ref: FrameRef) -> WireItem:
    """A core item as the wire carries it, for a mission the link did not upload (a scenario's):
    MAV_FRAME_GLOBAL_INT (latitude, longitude degE7, altitude AMSL) for a position, MAV_FRAME_MISSION
    for the positionless commands; a NaN x, y (where the vehicle is) in a MISSION_ITEM's
    MAV_FRAME_GLOBAL, the only encoding that carries it."""
    params = (item.param1, item.param2, item.param3, item.param4)
    auto = int(item.autocontinue)
    if item.command in FRAMELESS_COMMANDS:
        return WireItem(M.MAV_FRAME_MISSION, item.command, 0, auto, *params, 0, 0, 0.0)
    o = ref.origin
    lat, lon, alt = geodetic_from_enu(item.p_enu_m, o.lat_deg, o.lon_deg, o.alt_m)
    if math.isnan(lat):
        return WireItem(M.MAV_FRAME_GLOBAL, item.command, 0, auto, *params, lat, lon, alt, is_int=False)
    return WireItem(M.MAV_FRAME_GLOBAL_INT, item.command, 0, auto, *params, int(round(lat * DEG_E7)),
                    int(round(lon * DEG_E7)), alt)


def _bad_field(item: WireItem) -> int | None:
    """The result naming the first field that is not a number the core can fly."""
    read = READ_PARAMS.get(item.command, (1, 2, 3))
    for i, (value, result) in enumerate(zip((item.param1, item.param2, item.param3), PARAM_RESULTS), start=1):
        if math.isinf(value) or (math.isnan(value) and i in read):
            return result
    if math.isinf(item.param4):
        return PARAM_RESULTS[3]
    if item.command in FRAMELESS_COMMANDS:
        return None
    if item.frame in GLOBAL_FRAMES | GLOBAL_INT_FRAMES:
        lat, lon = _xy_degrees(item)
        if not (math.isnan(lat) or abs(lat) <= LAT_MAX_DEG):
            return X_RESULT
        if not (math.isnan(lon) or abs(lon) <= LON_MAX_DEG):
            return Y_RESULT
    if math.isinf(item.x) or math.isnan(item.x) != math.isnan(item.y):
        return X_RESULT
    if math.isinf(item.y):
        return Y_RESULT
    if not math.isfinite(item.z) and item.command != NAV_LAND:
        return Z_RESULT
    return None


def check_frame_and_command(item: WireItem, mission_type: int) -> tuple[int, str | None]:
    """PX4's frame and command check of one item of a plan of ``mission_type``: (MAV_MISSION_ACCEPTED,
    None), or the refusal and why."""
    frame, cmd = item.frame, item.command
    global_frames = GLOBAL_FRAMES | (GLOBAL_INT_FRAMES if item.is_int else frozenset())
    if frame not in global_frames | LOCAL_FRAMES | {M.MAV_FRAME_MISSION}:
        return M.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {frame} unsupported in {'MISSION_ITEM_INT' if item.is_int else 'MISSION_ITEM'}"
    if mission_type != MISSION_TYPE_MISSION:
        if cmd not in PLAN_COMMANDS[mission_type] or frame not in global_frames:
            return M.MAV_MISSION_UNSUPPORTED, f"command {cmd} in frame {frame} is not a {_plan_name(mission_type)} item"
        if cmd in FENCE_POLYGONS and int(item.param1 + 0.5) < FENCE_POLYGON_MIN_VERTICES:
            return M.MAV_MISSION_ERROR, "fence polygon with fewer than 3 vertices"
        return M.MAV_MISSION_ACCEPTED, None
    if cmd in FENCE_COMMANDS | RALLY_COMMANDS:
        return M.MAV_MISSION_ERROR, f"geofence or rally command {cmd} in a mission"
    flown = FRAMELESS_COMMANDS if frame == M.MAV_FRAME_MISSION else POSITION_COMMANDS
    if cmd not in flown:
        return M.MAV_MISSION_UNSUPPORTED, f"command {cmd} unsupported in frame {frame}"
    return M.MAV_MISSION_ACCEPTED, None


def check_item(item: WireItem, mission_type: int, ref: FrameRef) -> tuple[int, str | None]:
    """One uploaded item's answer: (MAV_MISSION_ACCEPTED, None) or (the MAV_MISSION_RESULT, why)."""
    result, why = check_frame_and_command(item, mission_type)
    if result != M.MAV_MISSION_ACCEPTED or mission_type != MISSION_TYPE_MISSION:
        return result, why
    why = core_item(item, ref).refusal()
    bad = _bad_field(item)
    if bad is not None:
        return bad, why or f"field {mavlink.enums['MAV_MISSION_RESULT'][bad].name} not a number the core flies"
    if why is not None:
        return M.MAV_MISSION_INVALID, why
    return M.MAV_MISSION_ACCEPTED, None


def _plan_name(mission_type: int) -> str:
    return {MISSION_TYPE_FENCE: "geofence", MISSION_TYPE_RALLY: "rally"}.get(mission_type, "mission")
