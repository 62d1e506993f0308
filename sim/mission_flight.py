"""AUTO.MISSION: the executor that flies a mission's items (sim/mission.py) one after the other,
modelled on PX4's navigator (src/modules/navigator/mission.cpp, mission_base.cpp,
mission_block.cpp), and the mission state the link reports (MISSION_CURRENT,
MISSION_ITEM_REACHED).

Pure: the autopilot core (sim/navigation.py) calls ``step`` at each outer tick in AUTO.MISSION
with sim time and the reported position, and flies the setpoint it returns on the position
controller (the go-to law of sim/goto.py).

The items, as PX4's MissionBlock::is_mission_item_reached decides them for a multicopter:
- NAV_WAYPOINT: flown to at the cruise speed; reached within its acceptance radius (param2; 0:
  NAV_ACC_RAD) horizontally and NAV_MC_ALT_RAD vertically; then held param1 s (its hold time)
  at the waypoint. Without a hold time the next item starts as soon as the radius is reached:
  the vehicle flies through. Yaw param4 (heading, deg; NaN: kept, where PX4's MPC_YAW_MODE 0
  would turn towards the waypoint).
- NAV_LOITER_TIME: a waypoint (NAV_ACC_RAD) held param1 s.
- NAV_TAKEOFF: a climb to the item's altitude at the x, y where it starts (from the ground: at
  least MIS_TAKEOFF_ALT above it, PX4's calculate_takeoff_altitude); reached above the altitude
  less NAV_MC_ALT_RAD (or half the climb if that is smaller: PX4's rule).
- NAV_LAND: as PX4's mission for a multicopter, first to the item's x, y (NaN: where it is) at
  the current altitude (reached within NAV_ACC_RAD), then down at MPC_LAND_SPEED; reached when
  the land detector says landed (the commander then disarms after COM_DISARM_LAND).
- NAV_RETURN_TO_LAUNCH: reached at once; the core enters AUTO.RTL (sim/rtl.py).
- DO_CHANGE_SPEED: reached at once; param2 (m/s, > 0) becomes the cruise speed of the legs that
  follow (-1: no change), at most MPC_XY_VEL_MAX.
A NAV_WAYPOINT or NAV_LOITER_TIME started on the ground (``on_ground``, PX4's landed: the core
says within the land detector's CLOSE_TO_GROUND_M of its ground plane, as its land detector
reads a vehicle armed on the ground in AUTO.LOITER as in the air; without a plane there is no
ground outside a landing, so a vehicle that starts in the air never climbs first) is preceded by a vertical climb where
the vehicle is, to its altitude or MIS_TAKEOFF_ALT above the ground if higher (PX4's
do_need_vertical_takeoff). An item with autocontinue false is held once reached (PX4 loiters
there).

The end: after the last item the mission is complete (MISSION_STATE_COMPLETE); the vehicle
holds at the last item's position in AUTO.MISSION, or stays landed after a NAV_LAND.

Resume and restart, as PX4's: leaving AUTO.MISSION keeps the current item, so coming back
resumes it from wherever the vehicle is; a new mission resets the current item to 0; a set
current (MISSION_SET_CURRENT, DO_SET_MISSION_CURRENT, MISSION_START) jumps to the item. A
complete mission entered again while landed restarts from item 0 (PX4's on_activation);
entered in the air, it stays complete and holds.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Mapping, Sequence

from sim.goto import NAN, cruise_speed_mps, horizontal_distance_m, yaw_of_heading_deg
from sim.mission import (DO_CHANGE_SPEED, NAV_LAND, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_TAKEOFF, NAV_WAYPOINT,
                         MissionItem, mission_refusal)

# MAVLink's MISSION_STATE
MISSION_STATE_NO_MISSION, MISSION_STATE_NOT_STARTED, MISSION_STATE_ACTIVE = 1, 2, 3
MISSION_STATE_PAUSED, MISSION_STATE_COMPLETE = 4, 5

REACHED_KEPT = 1000  # undrained reached seqs beyond these are dropped, oldest first
TIME_TOLERANCE_S = 1e-9  # sim times this close are equal (a time is a sum of outer steps)
TAKEOFF_ACCEPTANCE_FRACTION = 0.5  # PX4: a low takeoff is reached at half its climb


@dataclass(frozen=True)
class NavStep:
    """What an auto mode asks of the core at one outer tick: fly to ``target_enu_m`` (m, ENU)
    at ``speed_mps`` horizontally (sim/goto.py's Approach), turning to ``yaw_rad`` (psi; NaN:
    held); or, landing, over its x, y down at MPC_LAND_SPEED (the ground and the land detector
    see AUTO.LAND); whether it takes off; whether to enter AUTO.RTL."""

    target_enu_m: tuple[float, float, float]
    speed_mps: float
    yaw_rad: float = NAN
    landing: bool = False
    taking_off: bool = False
    enter_rtl: bool = False


class MissionFlight:
    """The mission, its current item, the state of the item being flown, and what was reached."""

    def __init__(self) -> None:
        self.items: tuple[MissionItem, ...] = ()
        self.current_seq = 0
        self.finished = False
        self.any_reached = False  # an item reached since the mission was stored (PX4: seq_reached >= 0)
        self.speed_mps = -1.0  # DO_CHANGE_SPEED's (<= 0: MPC_XY_CRUISE)
        self._reached: deque[int] = deque(maxlen=REACHED_KEPT)
        self._item_live = False  # the current item has been set up at this position
        self._target = (NAN, NAN, NAN)  # where the current item flies (m, ENU)
        self._yaw_rad = NAN
        self._reached_at_s: float | None = None  # when the current item's position was reached
        self._descending = False  # NAV_LAND: over its x, y, going down
        self._start_enu_m = (NAN, NAN, NAN)  # where the current item started (m)
        self._climb_first_z_enu_m: float | None = None  # a vertical takeoff before the item (m)
        self._hold_enu_m = (NAN, NAN, NAN)  # where a finished (or empty) mission holds
        self._end_landed = False  # the mission ended with a NAV_LAND

    # --- the link's commands ---------------------------------------------------------------
    def set_items(self, items: Sequence[MissionItem]) -> str | None:
        """Replace the mission (None: stored, current item 0; else why refused, old one kept)."""
        items = tuple(items)
        why = mission_refusal(items)
        if why is not None:
            return f"mission refused: {why}"
        self.items = items
        self.current_seq = 0
        self.finished = self.any_reached = False
        self.speed_mps = -1.0
        self._item_live = self._end_landed = False
        return None

    def set_current(self, seq: int) -> str | None:
        """Jump to item ``seq`` (None: done; else why refused)."""
        if not self.items:
            return "set current refused: no mission"
        if not 0 <= seq < len(self.items):
            return f"set current refused: seq {seq} outside 0..{len(self.items) - 1}"
        self.current_seq = int(seq)
        self.finished = self._item_live = self._end_landed = False
        return None

    def state(self, active: bool) -> int:
        """MAVLink's MISSION_STATE, as PX4's MavlinkMissionManager::get_mission_state: not
        started until an item of the stored mission is reached, then complete once finished,
        else active in AUTO.MISSION (``active``), paused outside it (PX4: paused in AUTO.LOITER,
        unknown in the other modes). No mission: NO_MISSION (PX4: unknown)."""
        if not self.items:
            return MISSION_STATE_NO_MISSION
        if not self.any_reached:
            return MISSION_STATE_NOT_STARTED
        if self.finished:
            return MISSION_STATE_COMPLETE
        return MISSION_STATE_ACTIVE if active else MISSION_STATE_PAUSED

    def drain_reached(self) -> list[int]:
        out = list(self._reached)
        self._reached.clear()
        return out

    # --- flying ------------------------------------------------------------------------------
    def enter(self, p_enu_m, landed: bool) -> None:
        """AUTO.MISSION is entered (or the vehicle armed in it) at ``p_enu_m``: resume the
        current item from here (a complete mission, landed: restart at 0)."""
        if self.finished and landed and self.items:
            self.current_seq, self.finished, self._end_landed = 0, False, False
        self._item_live = False
        if not self.finished:
            self._hold_enu_m = tuple(float(c) for c in p_enu_m)

    def step(self, t_s: float, p_enu_m, landed: bool, params: Mapping[str, float],
             on_ground: bool | None = None) -> NavStep:
        """One outer tick of AUTO.MISSION at sim time ``t_s`` and the reported position;
        landed: the land detector's verdict; on_ground: whether an item starting now takes off
        first (None: landed)."""
        for _ in range(len(self.items) + 1):  # positionless items are done within the tick
            if self.finished or not self.items:
                return self._end_step(p_enu_m, params)
            item = self.items[self.current_seq]
            if not self._item_live:
                self._start(item, p_enu_m, landed if on_ground is None else on_ground, params)
            if item.command == DO_CHANGE_SPEED:
                if item.param2 > 0.0:
                    self.speed_mps = item.param2
                self._advance()
                continue
            if item.command == NAV_RETURN_TO_LAUNCH:
                self._advance()
                return NavStep(tuple(float(c) for c in p_enu_m), cruise_speed_mps(params), enter_rtl=True)
            nav = self._fly(item, t_s, p_enu_m, landed, params)
            if nav is not None:
                return nav
        return self._end_step(p_enu_m, params)

    def _start(self, item: MissionItem, p_enu_m, on_ground: bool, params: Mapping[str, float]) -> None:
        x, y, z = item.p_enu_m
        px, py, pz = (float(c) for c in p_enu_m)
        if math.isnan(x):
            x, y = px, py
        if item.command == NAV_TAKEOFF:
            x, y = px, py
        if item.command == NAV_LAND:
            z = pz
        self._climb_first_z_enu_m = None
        if on_ground and item.command in (NAV_TAKEOFF, NAV_WAYPOINT, NAV_LOITER_TIME):
            takeoff_z = max(float(z), pz + params["MIS_TAKEOFF_ALT"])
            if item.command == NAV_TAKEOFF:
                z = takeoff_z
            else:
                self._climb_first_z_enu_m = takeoff_z
        self._target = (float(x), float(y), float(z))
        self._start_enu_m = (px, py, pz)
        self._yaw_rad = yaw_of_heading_deg(item.param4)
        self._reached_at_s = None
        self._descending = False
        self._item_live = True

    def _fly(self, item: MissionItem, t_s: float, p_enu_m, landed: bool,
             params: Mapping[str, float]) -> NavStep | None:
        """The current nav item's setpoint; None once it is done (the next item starts now)."""
        tx, ty, tz = self._target
        pz = float(p_enu_m[2])
        if self._climb_first_z_enu_m is not None:
            if pz <= self._climb_first_z_enu_m - params["NAV_MC_ALT_RAD"]:
                sx, sy, _ = self._start_enu_m
                return self._goto((sx, sy, self._climb_first_z_enu_m), params, taking_off=True)
            self._climb_first_z_enu_m = None
        if item.command == NAV_LAND:
            if not self._descending and horizontal_distance_m(self._target, p_enu_m) <= params["NAV_ACC_RAD"]:
                self._descending = True
            if not self._descending:
                return self._goto(self._target, params)
            if landed:
                self._end_landed = True
                self._advance()
                return None
            return self._goto(self._target, params, landing=True)
        if item.command == NAV_TAKEOFF:
            climb = tz - self._start_enu_m[2]
            radius = params["NAV_MC_ALT_RAD"]
            if 0.0 < climb < radius:
                radius = TAKEOFF_ACCEPTANCE_FRACTION * climb
            if self._reached_at_s is None and pz > tz - radius:
                self._reached_at_s = t_s
        elif self._reached_at_s is None and self._within_acceptance(item, p_enu_m, params):
            self._reached_at_s = t_s
            if not item.autocontinue:
                self._report_reached()  # held there, never advanced
        hold_s = item.param1 if item.command in (NAV_WAYPOINT, NAV_LOITER_TIME) else 0.0
        if (self._reached_at_s is not None and item.autocontinue
                and t_s - self._reached_at_s >= hold_s - TIME_TOLERANCE_S):
            self._advance()
            return None
        return self._goto(self._target, params, taking_off=item.command == NAV_TAKEOFF and self._reached_at_s is None)

    def _within_acceptance(self, item: MissionItem, p_enu_m, params: Mapping[str, float]) -> bool:
        radius = item.param2 if item.command == NAV_WAYPOINT and item.param2 > 0.0 else params["NAV_ACC_RAD"]
        return (horizontal_distance_m(self._target, p_enu_m) <= radius
                and abs(self._target[2] - float(p_enu_m[2])) <= params["NAV_MC_ALT_RAD"])

    def _goto(self, target, params: Mapping[str, float], landing: bool = False, taking_off: bool = False) -> NavStep:
        return NavStep(target, cruise_speed_mps(params, self.speed_mps), self._yaw_rad, landing, taking_off)

    def _advance(self) -> None:
        """The current item is reached: report it, then the next item (or the mission's end)."""
        self._report_reached()
        item = self.items[self.current_seq]
        if item.is_nav and item.command != NAV_RETURN_TO_LAUNCH:
            self._hold_enu_m = self._target
        self._item_live = False
        if self.current_seq + 1 < len(self.items):
            self.current_seq += 1
        else:
            self.finished = True

    def _report_reached(self) -> None:
        self._reached.append(self.current_seq)
        self.any_reached = True

    def _end_step(self, p_enu_m, params: Mapping[str, float]) -> NavStep:
        """The mission is complete (or empty): hold at the last item's position, or stay landed
        after a landing."""
        hx, hy, hz = self._hold_enu_m
        if not math.isfinite(hx):
            self._hold_enu_m = hx, hy, hz = tuple(float(c) for c in p_enu_m)
        return self._goto((hx, hy, hz), params, landing=self._end_landed)
