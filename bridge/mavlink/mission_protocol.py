"""The MAVLink mission protocol's state machine, as PX4's MavlinkMissionManager runs it
(src/modules/mavlink/mavlink_mission.cpp): upload, download, clear and set current, for the
mission, geofence and rally plans (MAV_MISSION_TYPE), with one transfer at a time, bound to the
partner (link, system id, component id) that began it.

Pure: no sockets and no clock of its own (``now_s`` is passed in, wall time). What it sends goes
through an ``Outbox`` (bridge/mavlink/mission_service.py encodes it); what an item means and
whether a plan may be stored is the ``PlanStore``'s (the same module, on the autopilot core).

As PX4:
- Upload: MISSION_COUNT -> MISSION_REQUEST_INT (or MISSION_REQUEST, after MISSION_ITEM) for each
  seq in turn -> MISSION_ACK. Each item is checked as it comes; a refused item ends the transfer
  with its MAV_MISSION_RESULT. Only a whole, accepted upload replaces the stored plan: a refused,
  cancelled (MISSION_ACK MAV_MISSION_OPERATION_CANCELLED from the partner) or timed-out transfer
  leaves it as it was. A count over the plan's capacity: MAV_MISSION_NO_SPACE; a count of 0
  clears the plan. The request is sent again every RETRY_TIMEOUT_S until the item comes.
- Download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST(_INT) seq -> the item (the
  same or the next seq; anything else: MAV_MISSION_ERROR); the partner's MISSION_ACK ends it.
- MISSION_CLEAR_ALL (a type, or MAV_MISSION_TYPE_ALL) -> MISSION_ACK; MISSION_SET_CURRENT.
- Busy (another transfer, another partner): MAV_MISSION_ERROR or a STATUSTEXT, as PX4 answers.
- No message from the partner for PROTOCOL_TIMEOUT_S: the transfer ends ("Operation timeout").
Departures (docs/reference/px4-surface.md): an item out of order (neither the expected seq nor a
repeat of the previous one) ends the upload at once with MAV_MISSION_INVALID_SEQUENCE, where PX4
ignores it and times out; a timed-out upload is answered MISSION_ACK
MAV_MISSION_OPERATION_CANCELLED besides PX4's STATUSTEXT, so the partner learns it was refused;
a finished download without its ACK (an empty plan's) ends on a MISSION_COUNT as well as on a
MISSION_REQUEST_LIST, so that an upload may follow at once.
"""
from __future__ import annotations

import enum
from typing import Protocol, Sequence

from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink.mission_items import WireItem
from sim.mission import MISSION_TYPE_ALL, MISSION_TYPE_FENCE, MISSION_TYPE_MISSION, MISSION_TYPE_RALLY

M = mavlink
PROTOCOL_TIMEOUT_S = 5.0  # MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT (5 000 000 us)
RETRY_TIMEOUT_S = 0.25  # MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT (250 000 us)
# Capacity by plan (PX4's MAX_COUNT: dataman's DM_KEY_WAYPOINTS_OFFBOARD_0_MAX, i.e.
# CONFIG_NUM_MISSION_ITMES_SUPPORTED's default; DM_KEY_FENCE_POINTS_MAX; DM_KEY_SAFE_POINTS_MAX).
MAX_COUNT = {MISSION_TYPE_MISSION: 500, MISSION_TYPE_FENCE: 64, MISSION_TYPE_RALLY: 32}
PLAN_TYPES = tuple(MAX_COUNT)
CRITICAL, INFO = M.MAV_SEVERITY_CRITICAL, M.MAV_SEVERITY_INFO


class State(enum.Enum):
    """MAVLINK_WPM_STATES."""

    IDLE = 0
    SENDLIST = 1  # a download
    GETLIST = 2  # an upload


class Outbox(Protocol):
    """Where the protocol's messages go; ``partner`` is (link, system id, component id)."""

    def count(self, partner, count: int, mission_type: int) -> None: ...
    def request(self, partner, seq: int, mission_type: int, int_mode: bool) -> None: ...
    def item(self, partner, seq: int, item: WireItem, current: bool, int_mode: bool) -> None: ...
    def ack(self, partner, result: int, mission_type: int) -> None: ...
    def statustext(self, text: str, severity: int) -> None: ...
    def refused(self, result: int, why: str) -> None: ...  # an upload refused: counted by reason


class PlanStore(Protocol):
    """What the plans mean: each item's check, storing a whole plan, the current mission item."""

    def check(self, item: WireItem, mission_type: int) -> tuple[int, str | None]: ...
    def plan(self, mission_type: int, stored: list[WireItem]) -> list[WireItem]: ...  # what a download sends
    def store(self, mission_type: int, items: Sequence[WireItem], current_seq: int) -> tuple[int, str | None]: ...
    def current_seq(self) -> int: ...
    def set_current(self, seq: int) -> str | None: ...


class MissionProtocol:
    """One vehicle's mission manager. ``plans[type]``: the stored items, as they came."""

    def __init__(self, outbox: Outbox, store: PlanStore) -> None:
        self.out = outbox
        self.store = store
        self.plans: dict[int, list[WireItem]] = {t: [] for t in PLAN_TYPES}
        self.state = State.IDLE
        self.mission_type = MISSION_TYPE_MISSION
        self.int_mode = True
        self.partner = None
        self.transfer_seq = 0
        self.transfer_count = 0
        self._received: list[WireItem] = []
        self._accepted_last = False  # the last upload was whole and stored
        self._transfer_current = -1
        self._last_recv_s = 0.0
        self._last_sent_s = 0.0
        self._now_s = 0.0

    # --- helpers -----------------------------------------------------------------------------------
    def _idle(self) -> None:
        self.state = State.IDLE

    def _request(self) -> None:
        self._last_sent_s = self._now_s
        self.out.request(self.partner, self.transfer_seq, self.mission_type, self.int_mode)

    def _ack(self, result: int, partner=None) -> None:
        self.out.ack(self.partner if partner is None else partner, result, self.mission_type)

    def _plan(self, mission_type: int) -> list[WireItem]:
        """The plan as it is now: the stored one, unless the store's changed elsewhere."""
        self.plans[mission_type] = list(self.store.plan(mission_type, self.plans[mission_type]))
        return self.plans[mission_type]

    def _store(self, mission_type: int, items: list[WireItem], current_seq: int = 0) -> tuple[int, str | None]:
        result, why = self.store.store(mission_type, items, current_seq)
        if result == M.MAV_MISSION_ACCEPTED:
            self.plans[mission_type] = list(items)
        return result, why

    # --- the messages ------------------------------------------------------------------------------
    def _end_finished_download(self) -> None:
        """A download whose every item went out is over, its ACK lost or never sent (an empty
        plan's): PX4 ends it so on a new MISSION_REQUEST_LIST, and here on a MISSION_COUNT too."""
        if self.state is State.SENDLIST and self.transfer_seq == self.transfer_count:
            self._idle()

    def on_request_list(self, partner, mission_type: int, now_s: float) -> None:
        self._now_s = now_s
        self._end_finished_download()
        busy = not (self.state is State.IDLE or (self.state is State.SENDLIST and partner == self.partner
                                                  and mission_type == self.mission_type))
        if busy or mission_type not in PLAN_TYPES:
            self.out.statustext("Mission download request ignored, already active" if busy else
                                f"Mission download of unknown type {mission_type}", INFO)
            return
        self.state, self.mission_type, self.partner = State.SENDLIST, mission_type, partner
        self._last_recv_s = now_s
        self.transfer_seq, self.transfer_count = 0, len(self._plan(mission_type))
        self.out.count(partner, self.transfer_count, mission_type)

    def on_request(self, partner, seq: int, mission_type: int, int_mode: bool, now_s: float) -> None:
        self._now_s = now_s
        self.int_mode = int_mode
        if partner != self.partner:
            self.out.statustext("WPM: REJ. CMD: partner id mismatch", CRITICAL)
            return
        if self.state is State.IDLE:
            return  # PX4 ignores it silently (buggy OSDs)
        if self.state is State.GETLIST:
            self.out.statustext("WPM: REJ. CMD: Busy", CRITICAL)
            return
        if mission_type != self.mission_type:
            return
        self._last_recv_s = now_s
        if seq == self.transfer_seq and self.transfer_seq < self.transfer_count:
            self.transfer_seq += 1
        elif seq != self.transfer_seq - 1:
            self._idle()
            self._ack(M.MAV_MISSION_ERROR)
            self.out.statustext("WPM: REJ. CMD: Req. WP was unexpected", CRITICAL)
            return
        self._last_sent_s = now_s
        self.out.item(partner, seq, self.plans[self.mission_type][seq].for_download(int_mode),
                      self.mission_type == MISSION_TYPE_MISSION and seq == self.store.current_seq(), int_mode)

    def on_ack(self, partner, result: int, mission_type: int, now_s: float) -> None:
        self._now_s = now_s
        if partner != self.partner:
            return
        if self.state is State.SENDLIST and mission_type == self.mission_type:
            self._idle()
        elif self.state is State.GETLIST:
            if result == M.MAV_MISSION_UNSUPPORTED:  # the partner cannot do this encoding: the other one
                self.int_mode = not self.int_mode
                self._request()
            elif result == M.MAV_MISSION_OPERATION_CANCELLED:
                self._idle()

    def on_count(self, partner, count: int, mission_type: int, now_s: float) -> None:
        self._now_s = now_s
        self._end_finished_download()
        if self.state is State.GETLIST and partner == self.partner:
            self._last_recv_s = now_s
            if self.transfer_seq == 0:
                self._request()  # our first MISSION_REQUEST was lost
            else:
                self.out.statustext("WPM: REJ. CMD: Busy", CRITICAL)
                self._ack(M.MAV_MISSION_ERROR)
            return
        if self.state is not State.IDLE:
            self.out.statustext("WPM: IGN MISSION_COUNT: Busy", CRITICAL)
            self.out.ack(partner, M.MAV_MISSION_ERROR, mission_type)
            return
        self._last_recv_s = now_s
        self.partner, self.mission_type = partner, mission_type
        if mission_type not in PLAN_TYPES:
            self.out.statustext(f"Mission upload of unknown type {mission_type}", CRITICAL)
            self._ack(M.MAV_MISSION_INVALID)
            return
        if count > MAX_COUNT[mission_type]:
            self.out.statustext(f"Mission upload of {count} items: at most {MAX_COUNT[mission_type]}", CRITICAL)
            self._ack(M.MAV_MISSION_NO_SPACE)
            return
        if count == 0:
            self._ack(self._store(mission_type, [])[0])
            return
        self.state, self.transfer_seq, self.transfer_count = State.GETLIST, 0, count
        self._received, self._transfer_current, self._accepted_last = [], -1, False
        self._request()

    def on_item(self, partner, seq: int, item: WireItem, now_s: float) -> None:
        self._now_s = now_s
        self.int_mode = item.is_int
        if partner != self.partner:
            self.out.statustext("REJ. MIS ITEM: partner id mismatch", CRITICAL)
            return
        if item.mission_type != self.mission_type:
            self._ack(M.MAV_MISSION_ERROR)
            return
        if self.state is State.IDLE:
            if self._accepted_last and self.transfer_seq == seq + 1:  # the last item again: our ACK was lost
                self._ack(M.MAV_MISSION_ACCEPTED)
            else:
                self.out.statustext("IGN MISSION_ITEM: No transfer", CRITICAL)
                self._ack(M.MAV_MISSION_ERROR)
            return
        if self.state is State.SENDLIST:
            self.out.statustext("IGN MISSION_ITEM: Busy", CRITICAL)
            self._ack(M.MAV_MISSION_ERROR)
            return
        self._last_recv_s = now_s
        if seq != self.transfer_seq:
            if seq != self.transfer_seq - 1:  # not a repeat of the previous item: out of order
                self._end_upload(M.MAV_MISSION_INVALID_SEQUENCE, f"item {seq} out of order, expected {self.transfer_seq}")
            return
        result, why = self.store.check(item, self.mission_type)
        if result != M.MAV_MISSION_ACCEPTED:
            self._end_upload(result, f"item {seq}: {why}")
            return
        self._received.append(item)
        if item.current:
            self._transfer_current = seq
        self.transfer_seq = seq + 1
        if self.transfer_seq < self.transfer_count:
            self._request()
            return
        self._idle()
        result, why = self._store(self.mission_type, self._received, max(self._transfer_current, 0))
        self._accepted_last = result == M.MAV_MISSION_ACCEPTED
        if why is not None:
            self.out.refused(result, why)
        self._ack(result)

    def _end_upload(self, result: int, why: str) -> None:
        self._idle()
        self.out.refused(result, why)
        self._ack(result)

    def on_clear_all(self, partner, mission_type: int, now_s: float) -> None:
        self._now_s = now_s
        if self.state is not State.IDLE:
            self.out.statustext("WPM: IGN CLEAR CMD: Busy", CRITICAL)
            return
        self.mission_type = mission_type
        types = PLAN_TYPES if mission_type == MISSION_TYPE_ALL else (mission_type,)
        if any(t not in PLAN_TYPES for t in types):
            self.out.ack(partner, M.MAV_MISSION_ERROR, mission_type)
            return
        results = [self._store(t, [])[0] for t in types]
        ok = all(r == M.MAV_MISSION_ACCEPTED for r in results)
        self.out.ack(partner, M.MAV_MISSION_ACCEPTED if ok else M.MAV_MISSION_ERROR, mission_type)

    def on_set_current(self, seq: int, now_s: float) -> None:
        """MISSION_SET_CURRENT: the core's current item (MISSION_CURRENT tells the result)."""
        self._now_s = now_s
        if self.state is not State.IDLE:
            self.out.statustext("WPM: IGN WP CURR CMD: Busy", CRITICAL)
            return
        if not 0 <= seq < len(self._plan(MISSION_TYPE_MISSION)):
            self.out.statustext("WPM: WP CURR CMD: Not in list", CRITICAL)
            return
        why = self.store.set_current(seq)
        if why is not None:
            self.out.statustext(f"WPM: WP CURR CMD: {why}", CRITICAL)

    # --- time --------------------------------------------------------------------------------------
    def tick(self, now_s: float) -> None:
        """The retries and the timeout (PX4's MavlinkMissionManager::send, its last part)."""
        self._now_s = now_s
        if self.state is not State.IDLE and now_s - self._last_recv_s > PROTOCOL_TIMEOUT_S:
            self.out.statustext("Operation timeout", CRITICAL)
            if self.state is State.GETLIST:
                self.out.refused(M.MAV_MISSION_OPERATION_CANCELLED, f"no item {self.transfer_seq} for {PROTOCOL_TIMEOUT_S:g} s")
                self._ack(M.MAV_MISSION_OPERATION_CANCELLED)
            self._idle()
        elif self.state is State.GETLIST and now_s - self._last_sent_s > RETRY_TIMEOUT_S:
            self._request()  # the request or its item was lost: ask again
