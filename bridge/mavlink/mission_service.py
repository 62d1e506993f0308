"""The mission service of one simulated PX4 vehicle: the mission protocol's messages
(bridge/mavlink/mission_protocol.py) on its links, the plans stored on the autopilot core, the
mission commands, and MISSION_CURRENT / MISSION_ITEM_REACHED as PX4's MavlinkMissionManager sends
them.

- A stored mission is the core's (``Autopilot.set_mission``: items resolved to the swarm's ENU
  frame by bridge/mavlink/mission_items.py); geofence and rally plans are stored and returned as
  they came, and not enforced (the core has neither).
- MISSION_CURRENT: at once when the current item changes, else at 1 Hz (PX4's slow rate limiter),
  on every link; MISSION_ITEM_REACHED: at once for each item reached, then again with each
  MISSION_CURRENT, REACHED_REPEATS times, for the last one.
- Commands (COMMAND_LONG / COMMAND_INT): MAV_CMD_MISSION_START (AUTO.MISSION and arm, as PX4's
  commander; param1 the first item), MAV_CMD_DO_SET_MISSION_CURRENT, MAV_CMD_NAV_RETURN_TO_LAUNCH
  (AUTO.RTL), MAV_CMD_DO_REPOSITION (go to: param1 ground speed m/s (-1: default), param4 heading deg
  (NaN: keep), latitude / longitude (COMMAND_INT: degE7, COMMAND_LONG: degrees; NaN or INT32_MAX:
  keep) and altitude (AMSL; in COMMAND_INT's GLOBAL_RELATIVE_ALT(_INT) frames over home; NaN: keep)).
Mission messages must name this vehicle as PX4 checks them (CHECK_SYSID_COMPID_MISSION: its system
id; component 1, MAV_COMP_ID_MISSIONPLANNER or 0).
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

from pymavlink.dialects.v20 import common as mavlink

from agents.frames import enu_from_geodetic
from bridge.mavlink.link import COMP_ID
from bridge.mavlink.mission_items import (DEG_E7, RELATIVE_FRAMES, FrameRef, WireItem, check_item, core_item,
                                          wire_item)
from bridge.mavlink.mission_protocol import MissionProtocol
from bridge.mavlink.telemetry import TelemetryBuilder
from sim.autopilot import Autopilot
from sim.goto import yaw_of_heading_deg
from sim.mission import MISSION_TYPE_MISSION
from sim.modes import Mode

M = mavlink
MISSION_CURRENT_PERIOD_S = 1.0  # PX4's _slow_rate_limiter
REACHED_REPEATS = 10  # PX4 sends the last MISSION_ITEM_REACHED another 10 times
INT32_MAX = 2**31 - 1  # COMMAND_INT's x, y when unused
MISSION_TARGET_COMPONENTS = (COMP_ID, M.MAV_COMP_ID_MISSIONPLANNER, M.MAV_COMP_ID_ALL)
GLOBAL_COMMAND_FRAMES = frozenset({M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT}) | RELATIVE_FRAMES


class LinkOutbox:
    """The protocol's messages, encoded on the partner's link (partner: link, sysid, compid);
    a refused upload counted by its MAV_MISSION_RESULT (``reject``)."""

    def __init__(self, statustext: Callable[[str, int], None], reject: Callable[..., None]) -> None:
        self.statustext = statustext
        self.reject = reject

    def refused(self, result: int, why: str) -> None:
        self.reject(f"mission refused: {M.enums['MAV_MISSION_RESULT'][result].name.removeprefix('MAV_MISSION_')}", why)

    def count(self, partner, count: int, mission_type: int) -> None:
        link, sysid, compid = partner
        link.send(link.mav.mission_count_encode(sysid, compid, count, mission_type))

    def request(self, partner, seq: int, mission_type: int, int_mode: bool) -> None:
        link, sysid, compid = partner
        encode = link.mav.mission_request_int_encode if int_mode else link.mav.mission_request_encode
        link.send(encode(sysid, compid, seq, mission_type))

    def item(self, partner, seq: int, item: WireItem, current: bool, int_mode: bool) -> None:
        link, sysid, compid = partner
        encode = link.mav.mission_item_int_encode if int_mode else link.mav.mission_item_encode
        link.send(encode(sysid, compid, seq, item.frame, item.command, int(current), item.autocontinue,
                         item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z,
                         item.mission_type))

    def ack(self, partner, result: int, mission_type: int) -> None:
        link, sysid, compid = partner
        link.send(link.mav.mission_ack_encode(sysid, compid, result, mission_type))


class CorePlans:
    """The plans on the autopilot core: a mission is the core's, resolved against the telemetry's
    frames; geofence and rally plans only need their items' check. A mission the core was given
    elsewhere (a scenario's) is downloaded as ``wire_item`` writes it."""

    def __init__(self, core: Autopilot, telemetry: TelemetryBuilder) -> None:
        self.core = core
        self.telemetry = telemetry
        self._uploaded = None  # the core's mission when the link last stored one (None: none yet; a boot mission is the core's)

    def frame_ref(self) -> FrameRef:
        tel = self.telemetry
        return FrameRef(tel.origin, tel.home_up_m, tel.local_origin_enu_m)

    def check(self, item: WireItem, mission_type: int) -> tuple[int, str | None]:
        return check_item(item, mission_type, self.frame_ref())

    def store(self, mission_type: int, items: Sequence[WireItem], current_seq: int) -> tuple[int, str | None]:
        if mission_type != MISSION_TYPE_MISSION:
            return M.MAV_MISSION_ACCEPTED, None
        ref = self.frame_ref()
        why = self.core.set_mission([core_item(item, ref) for item in items])
        if why is None:
            self._uploaded = self.core.mission_items
            if current_seq > 0:
                why = self.core.set_mission_current(current_seq)
        return (M.MAV_MISSION_ACCEPTED, None) if why is None else (M.MAV_MISSION_ERROR, why)

    def plan(self, mission_type: int, stored: list[WireItem]) -> list[WireItem]:
        flown = self.core.mission_items
        if mission_type != MISSION_TYPE_MISSION or flown is self._uploaded:
            return stored
        self._uploaded = flown
        ref = self.frame_ref()
        return [wire_item(item, ref) for item in flown]

    def current_seq(self) -> int:
        return self.core.mission_current_seq

    def set_current(self, seq: int) -> str | None:
        return self.core.set_mission_current(seq)


class MissionService:
    """The mission messages' handlers (``handlers``, by MAVLink message name), the mission
    commands (``command``) and the periodic mission messages (``send_due``) of one vehicle."""

    def __init__(self, core: Autopilot, telemetry: TelemetryBuilder, reject: Callable[..., None],
                 statustext: Callable[[str, int], None], wall_clock: Callable[[], float]) -> None:
        self.core = core
        self.telemetry = telemetry
        self.reject = reject
        self.wall_clock = wall_clock
        self.plans = CorePlans(core, telemetry)
        self.protocol = MissionProtocol(LinkOutbox(statustext, reject), self.plans)
        self._sent_current: int | None = None
        self._next_current_s = 0.0
        self._last_reached = -1
        self._reached_repeats = REACHED_REPEATS
        self.handlers = {
            "MISSION_REQUEST_LIST": self._on_request_list, "MISSION_REQUEST": self._on_request,
            "MISSION_REQUEST_INT": self._on_request, "MISSION_COUNT": self._on_count,
            "MISSION_ITEM": self._on_item, "MISSION_ITEM_INT": self._on_item, "MISSION_ACK": self._on_ack,
            "MISSION_CLEAR_ALL": self._on_clear_all, "MISSION_SET_CURRENT": self._on_set_current,
        }

    def _partner(self, link, m):
        """(link, sysid, compid) of a mission message for this vehicle; None (refused) if not."""
        if m.target_system != self.core.config.sys_id or m.target_component not in MISSION_TARGET_COMPONENTS:
            self.reject("wrong target", f"{m.get_type()} to {m.target_system}/{m.target_component}")
            return None
        return link, m.get_srcSystem(), m.get_srcComponent()

    def _on_request_list(self, link, m) -> None:
        if (p := self._partner(link, m)) is not None:
            self.protocol.on_request_list(p, int(m.mission_type), self.wall_clock())

    def _on_request(self, link, m) -> None:
        if (p := self._partner(link, m)) is not None:
            self.protocol.on_request(p, int(m.seq), int(m.mission_type), m.get_type() == "MISSION_REQUEST_INT",
                                     self.wall_clock())

    def _on_count(self, link, m) -> None:
        if (p := self._partner(link, m)) is not None:
            self.protocol.on_count(p, int(m.count), int(m.mission_type), self.wall_clock())

    def _on_item(self, link, m) -> None:
        if (p := self._partner(link, m)) is not None:
            self.protocol.on_item(p, int(m.seq), WireItem.from_message(m), self.wall_clock())

    def _on_ack(self, link, m) -> None:
        if (p := self._partner(link, m)) is not None:
            self.protocol.on_ack(p, int(m.type), int(m.mission_type), self.wall_clock())

    def _on_clear_all(self, link, m) -> None:
        if (p := self._partner(link, m)) is not None:
            self.protocol.on_clear_all(p, int(m.mission_type), self.wall_clock())

    def _on_set_current(self, link, m) -> None:
        if self._partner(link, m) is not None:
            self.protocol.on_set_current(int(m.seq), self.wall_clock())

    # --- the mission commands ------------------------------------------------------------------
    def command(self, cmd: int, p: list[float], frame: int | None) -> int | None:
        """The MAV_RESULT of a mission command; None if ``cmd`` is not one. ``frame``: COMMAND_INT's
        (p[4], p[5] are then its x, y as sent), None for COMMAND_LONG."""
        core = self.core
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return _result(core.request_mode(Mode.RTL))
        if cmd == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            if math.isnan(p[0]) or p[0] == -1:  # -1: no change
                return M.MAV_RESULT_ACCEPTED
            why = core.set_mission_current(int(p[0])) if p[0] == int(p[0]) else "not an item number"
            return self._refused_or_accepted(why, "set mission current")
        if cmd == M.MAV_CMD_MISSION_START:
            return self._mission_start(p[0])
        if cmd == M.MAV_CMD_DO_REPOSITION:
            return self._reposition(p, frame)
        return None

    def _refused_or_accepted(self, why: str | None, what: str) -> int:
        if why is None:
            return M.MAV_RESULT_ACCEPTED
        self.reject(f"{what} refused", why)
        return M.MAV_RESULT_DENIED

    def _mission_start(self, first: float) -> int:
        """PX4's commander: a stored mission and a valid first item (-1: as it is), then
        AUTO.MISSION and arm."""
        count = len(self.core.mission_items)
        if count == 0 or math.isnan(first) or not -1 <= first < count:
            return self._refused_or_accepted("no mission" if count == 0 else f"first item {first}", "mission start")
        if first >= 0 and self.core.set_mission_current(int(first)) is not None:
            return M.MAV_RESULT_DENIED
        why = self.core.request_mode(Mode.MISSION)
        if why is None and not self.core.armed:
            why = self.core.arm()
        return _result(why)

    def _reposition(self, p: list[float], frame: int | None) -> int:
        if frame is not None and frame not in GLOBAL_COMMAND_FRAMES:
            return self._refused_or_accepted(f"frame {frame}", "reposition")
        if frame is None:
            lat, lon = p[4], p[5]
        else:
            lat, lon = (math.nan if v == INT32_MAX else v / DEG_E7 for v in (p[4], p[5]))
        o = self.telemetry.origin
        alt = p[6] + (o.alt_m + self.telemetry.home_up_m if frame in RELATIVE_FRAMES else 0.0)
        target = tuple(float(v) for v in enu_from_geodetic(lat, lon, alt, o.lat_deg, o.lon_deg, o.alt_m))
        speed = -1.0 if math.isnan(p[0]) else p[0]
        why = self.core.request_reposition(target, speed, yaw_of_heading_deg(p[3]))
        return M.MAV_RESULT_ACCEPTED if why is None else self._temporarily_rejected(why)

    def _temporarily_rejected(self, why: str) -> int:
        self.reject(why, counted=True)  # announced; the core counted it if it was bad input
        return M.MAV_RESULT_TEMPORARILY_REJECTED

    # --- periodic ------------------------------------------------------------------------------
    def send_due(self, now_s: float, links) -> float:
        """Send what is due on every link with a peer (module docstring); the protocol's retries
        and timeouts. Returns when something is next due (wall time)."""
        self.protocol.tick(now_s)
        tel, core = self.telemetry, self.core
        reached = core.drain_mission_reached()
        if reached:
            self._last_reached, self._reached_repeats = reached[-1], 0
        current = core.mission_current_seq
        slow = now_s >= self._next_current_s
        send_current = current != self._sent_current or slow
        self._sent_current = current
        if slow:
            self._next_current_s = now_s + MISSION_CURRENT_PERIOD_S
            if not reached and self._last_reached >= 0 and self._reached_repeats < REACHED_REPEATS:
                self._reached_repeats += 1
                reached = [self._last_reached]
        for link in links:
            if link.remote is None:
                continue
            if send_current:
                link.send(tel.mission_current(link))
            for seq in reached:
                link.send(tel.mission_item_reached(link, seq))
        return self._next_current_s


def _result(why: str | None) -> int:
    return M.MAV_RESULT_ACCEPTED if why is None else M.MAV_RESULT_TEMPORARILY_REJECTED
