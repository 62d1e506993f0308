"""A scenario's ``[mission]``: the mission its leader flies (with ``--leader vehicle``), read
into sim/mission.py's items in the swarm's ENU frame, and written back.

Either ``items``, an array of inline tables (or ``[[mission.items]]``), each with a ``command``
and that command's keys; or ``plan``, a QGroundControl ``.plan`` file (bridge/scenario/plan_file.py),
its path relative to the scenario file. The commands, and the MAV_CMD each becomes:

- ``takeoff`` (NAV_TAKEOFF): ``position_m`` [x, y, z] or ``z_m`` (climb where it is), ``yaw_deg``;
- ``waypoint`` (NAV_WAYPOINT): ``position_m`` or ``z_m``, ``hold_s``, ``acceptance_radius_m``
  (0: PX4's NAV_ACC_RAD), ``pass_radius_m`` (0 with no hold: fly through), ``yaw_deg``;
- ``loiter_time`` (NAV_LOITER_TIME): ``position_m`` or ``z_m``, ``time_s``;
- ``change_speed`` (DO_CHANGE_SPEED, ground speed): ``speed_mps`` (-1: no change);
- ``land`` (NAV_LAND): ``position_m`` [x, y] (default: where it is), ``yaw_deg``;
- ``return`` (NAV_RETURN_TO_LAUNCH).

Every item may say ``autocontinue = false`` (hold once reached). ``yaw_deg`` left out keeps the
heading (NaN, as PX4 reads it). A key the command does not read is refused by name, and so is
an item the autopilot core could not fly (``MissionItem.refusal``).
"""
from __future__ import annotations

import math
from pathlib import Path

from bridge.scenario.plan_file import read_plan
from bridge.scenario.table import Table
from sim.mission import (DO_CHANGE_SPEED, NAV_LAND, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_TAKEOFF, NAV_WAYPOINT,
                         MissionItem)
from sim.scenario import GeodeticOrigin, ScenarioError

NAN = math.nan
COMMANDS = {"takeoff": NAV_TAKEOFF, "waypoint": NAV_WAYPOINT, "loiter_time": NAV_LOITER_TIME,
            "change_speed": DO_CHANGE_SPEED, "land": NAV_LAND, "return": NAV_RETURN_TO_LAUNCH}
COMMAND_OF = {v: k for k, v in COMMANDS.items()}
GROUND_SPEED = 1.0  # DO_CHANGE_SPEED param1: the speed type (a multicopter flies either as its speed)
NO_SPEED_CHANGE = -1.0  # DO_CHANGE_SPEED param2: keep the speed
LAND_XY = 2  # land's position_m: x, y only (it descends to the ground)


def parse_mission(t: Table, base_dir: Path | None, origin: GeodeticOrigin,
                  home_enu_m: tuple[float, float, float]) -> tuple[MissionItem, ...]:
    """The ``[mission]`` table's items; home_enu_m: the leader's start (a .plan's relative
    altitudes are above it, as PX4's are above home)."""
    if t.has("items") == t.has("plan"):
        raise ScenarioError("mission: give either items (the waypoints) or plan (a QGroundControl .plan file)")
    if t.has("plan"):
        name = t.string("plan")
        path = Path(name) if base_dir is None or Path(name).is_absolute() else base_dir / name
        items = read_plan(path, origin, home_enu_m, "mission.plan")
    else:
        raw = t.raw("items")
        if not isinstance(raw, list) or not raw:
            raise ScenarioError(f"mission.items must be a non-empty array of tables, got {raw!r}")
        items = tuple(_item(Table(r, f"mission.items[{i}]")) for i, r in enumerate(raw))
    t.done()
    return items


def _position(t: Table) -> tuple[float, float, float]:
    """position_m [x, y, z], or z_m alone (x, y: where the vehicle is when the item starts)."""
    if t.has("position_m") and t.has("z_m"):
        raise ScenarioError(f"{t.path}: give position_m or z_m, not both")
    if t.has("z_m"):
        return NAN, NAN, t.number("z_m")
    if not t.has("position_m"):
        raise ScenarioError(f"{t.path}: a {t.data.get('command')} needs position_m (or z_m)")
    x, y, z = t.vector("position_m").tolist()
    return x, y, z


def _yaw(t: Table) -> float:
    return t.number("yaw_deg") if t.has("yaw_deg") else NAN


def _item(t: Table) -> MissionItem:
    command = COMMANDS[t.string("command", choices=set(COMMANDS))]
    autocontinue = t.boolean("autocontinue", True)
    if command == NAV_WAYPOINT:
        item = MissionItem(command, _position(t), t.number("hold_s", 0.0, nonnegative=True),
                           t.number("acceptance_radius_m", 0.0, nonnegative=True),
                           t.number("pass_radius_m", 0.0, nonnegative=True), _yaw(t), autocontinue)
    elif command == NAV_TAKEOFF:
        item = MissionItem(command, _position(t), param4=_yaw(t), autocontinue=autocontinue)
    elif command == NAV_LOITER_TIME:
        item = MissionItem(command, _position(t), t.number("time_s", nonnegative=True), autocontinue=autocontinue)
    elif command == NAV_LAND:
        x, y = t.vector("position_m", LAND_XY).tolist() if t.has("position_m") else (NAN, NAN)
        item = MissionItem(command, (x, y, NAN), param4=_yaw(t), autocontinue=autocontinue)
    elif command == DO_CHANGE_SPEED:
        speed = t.number("speed_mps")
        if not (speed > 0.0 or speed == NO_SPEED_CHANGE):
            raise ScenarioError(f"{t.name_of('speed_mps')} must be positive, or -1 (no change), got {speed}")
        item = MissionItem(command, param1=GROUND_SPEED, param2=speed, autocontinue=autocontinue)
    else:
        item = MissionItem(command, autocontinue=autocontinue)
    t.done()
    why = item.refusal()
    if why is not None:
        raise ScenarioError(f"{t.path}: {why}")
    return item


def mission_item_table(item: MissionItem) -> dict:
    """One item as the ``items`` table ``_item`` reads back to the same MissionItem."""
    out: dict = {"command": COMMAND_OF[item.command]}
    x, y, z = item.p_enu_m
    if item.command == NAV_LAND:
        if not math.isnan(x):
            out["position_m"] = [x, y]
    elif item.command not in (NAV_RETURN_TO_LAUNCH, DO_CHANGE_SPEED):
        if math.isnan(x):
            out["z_m"] = z
        else:
            out["position_m"] = [x, y, z]
    if item.command == NAV_WAYPOINT:
        for key, value in (("hold_s", item.param1), ("acceptance_radius_m", item.param2),
                           ("pass_radius_m", item.param3)):
            if value != 0.0:
                out[key] = value
    elif item.command == NAV_LOITER_TIME:
        out["time_s"] = item.param1
    elif item.command == DO_CHANGE_SPEED:
        out["speed_mps"] = item.param2
    if item.command in (NAV_WAYPOINT, NAV_TAKEOFF, NAV_LAND) and not math.isnan(item.param4):
        out["yaw_deg"] = item.param4
    if not item.autocontinue:
        out["autocontinue"] = False
    return out
