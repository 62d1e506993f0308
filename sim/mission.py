"""A mission as the autopilot core flies it: items resolved to the swarm's ENU frame.

Pure: no MAVLink. A ground station uploads MISSION_ITEM_INT (or MISSION_ITEM) in MAVLink
frames; the link (bridge/mavlink/) keeps the items as they came, for download, and hands the
core each item resolved by ``MissionItem`` here: the position in the swarm's ENU frame (m),
the command's parameters as they came. A scenario's mission (its waypoints in TOML, or a
QGroundControl ``.plan``) becomes the same items.

The commands flown are PX4's (src/modules/navigator/mission.cpp, mission_block.cpp): the
navigation commands NAV_WAYPOINT, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND,
NAV_TAKEOFF, and DO_CHANGE_SPEED. Their parameters (MAVLink's MAV_CMD enum):
- NAV_WAYPOINT: param1 hold time (s), param2 acceptance radius (m; 0: NAV_ACC_RAD), param3
  pass radius (m; 0 and no hold: fly through), param4 yaw (deg; NaN: keep).
- NAV_LOITER_TIME: param1 loiter time (s).
- NAV_TAKEOFF: param4 yaw (deg); the altitude from the position's z.
- NAV_LAND: param4 yaw (deg); lands at the position's x, y (NaN: where it is).
- NAV_RETURN_TO_LAUNCH: no parameter; the position is unused.
- DO_CHANGE_SPEED: param1 speed type (0 airspeed, 1 ground speed), param2 speed (m/s; -1: no
  change), param3 throttle (unused).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

NAN = math.nan

# MAV_CMD numbers (common.xml)
NAV_WAYPOINT = 16
NAV_LOITER_TIME = 19
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
DO_CHANGE_SPEED = 178

NAV_COMMANDS = frozenset({NAV_WAYPOINT, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF})
SUPPORTED_COMMANDS = NAV_COMMANDS | {DO_CHANGE_SPEED}
POSITIONLESS_COMMANDS = frozenset({NAV_RETURN_TO_LAUNCH, DO_CHANGE_SPEED})  # x, y, z unused

COMMAND_NAMES = {NAV_WAYPOINT: "NAV_WAYPOINT", NAV_LOITER_TIME: "NAV_LOITER_TIME",
                 NAV_RETURN_TO_LAUNCH: "NAV_RETURN_TO_LAUNCH", NAV_LAND: "NAV_LAND",
                 NAV_TAKEOFF: "NAV_TAKEOFF", DO_CHANGE_SPEED: "DO_CHANGE_SPEED"}

# MAV_MISSION_TYPE
MISSION_TYPE_MISSION, MISSION_TYPE_FENCE, MISSION_TYPE_RALLY, MISSION_TYPE_ALL = 0, 1, 2, 255


@dataclass(frozen=True)
class MissionItem:
    """One mission item in the swarm's ENU frame.

    command: MAV_CMD; p_enu_m: the item's position (m, ENU; a NaN x, y: where the vehicle is
    when the item starts, as PX4 takes a NaN latitude / longitude; unused by the positionless
    commands); param1..param4 as MAV_CMD defines them (module docstring); autocontinue: go on
    to the next item once this one is reached (False: hold there)."""

    command: int
    p_enu_m: tuple[float, float, float] = (NAN, NAN, NAN)
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = NAN
    autocontinue: bool = True

    @property
    def name(self) -> str:
        return COMMAND_NAMES.get(self.command, f"MAV_CMD {self.command}")

    @property
    def is_nav(self) -> bool:
        return self.command in NAV_COMMANDS

    def refusal(self) -> str | None:
        """Why the core cannot fly this item (None: it can): an unsupported command, or a
        position or parameter that is not a number where the command reads one."""
        if self.command not in SUPPORTED_COMMANDS:
            return f"unsupported command {self.name}"
        if self.command not in POSITIONLESS_COMMANDS:
            x, y, z = self.p_enu_m
            if math.isnan(x) != math.isnan(y):
                return f"{self.name}: x and y must both be given or both be NaN"
            if not all(math.isfinite(c) or math.isnan(c) for c in (x, y)):
                return f"{self.name}: position {self.p_enu_m} is not finite"
            if not math.isfinite(z) and self.command != NAV_LAND:
                return f"{self.name}: altitude {z} is not finite"
        for i, value in enumerate((self.param1, self.param2, self.param3), start=1):
            if not math.isfinite(value):
                return f"{self.name}: param{i} {value} is not finite"
        if math.isinf(self.param4):
            return f"{self.name}: param4 {self.param4} is not finite"
        if self.command == NAV_WAYPOINT and (self.param1 < 0.0 or self.param2 < 0.0):
            return f"{self.name}: hold time and acceptance radius must not be negative"
        if self.command == NAV_LOITER_TIME and self.param1 < 0.0:
            return f"{self.name}: loiter time must not be negative"
        return None


def mission_refusal(items) -> str | None:
    """The first item's refusal, prefixed with its index; None if every item can be flown."""
    for seq, item in enumerate(items):
        why = item.refusal()
        if why is not None:
            return f"item {seq}: {why}"
    return None
