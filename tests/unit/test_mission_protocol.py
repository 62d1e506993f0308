"""The mission protocol's state machine (bridge/mavlink/mission_protocol.py) and the wire items
(bridge/mavlink/mission_items.py), without sockets: uploads, downloads, refusals by
MAV_MISSION_RESULT, timeouts and retries as PX4's MavlinkMissionManager answers them."""
import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink.mission_items import FrameRef, WireItem, check_item, core_item, position_enu_m
from bridge.mavlink.mission_protocol import MAX_COUNT, PROTOCOL_TIMEOUT_S, RETRY_TIMEOUT_S, MissionProtocol, State
from sim.mission import MISSION_TYPE_ALL, MISSION_TYPE_FENCE, MISSION_TYPE_MISSION, MISSION_TYPE_RALLY
from sim.scenario import GeodeticOrigin

M = mavlink
ORIGIN = GeodeticOrigin()
REF = FrameRef(ORIGIN, home_up_m=-5.0, local_origin_enu_m=(10.0, 20.0, -5.0))
GCS, OTHER = ("gcs link", 255, 190), ("gcs link", 254, 1)
LAT_E7, LON_E7 = int(ORIGIN.lat_deg * 1e7), int(ORIGIN.lon_deg * 1e7)


class Outbox:
    def __init__(self):
        self.sent = []

    def count(self, partner, count, mission_type):
        self.sent.append(("count", partner, count, mission_type))

    def request(self, partner, seq, mission_type, int_mode):
        self.sent.append(("request", partner, seq, mission_type, int_mode))

    def item(self, partner, seq, item, current, int_mode):
        self.sent.append(("item", partner, seq, item, current, int_mode))

    def ack(self, partner, result, mission_type):
        self.sent.append(("ack", partner, result, mission_type))

    def statustext(self, text, severity):
        self.sent.append(("text", text))

    def refused(self, result, why):
        self.sent.append(("refused", result, why))

    def last(self, kind):
        return next(s for s in reversed(self.sent) if s[0] == kind)


class Store:
    """The real item check; storing recorded, as the core would take it."""

    def __init__(self):
        self.stored = {}
        self.current = 0

    def check(self, item, mission_type):
        return check_item(item, mission_type, REF)

    def store(self, mission_type, items, current_seq):
        self.stored[mission_type] = [core_item(i, REF) for i in items]
        self.current = current_seq
        return M.MAV_MISSION_ACCEPTED, None

    def current_seq(self):
        return self.current

    def plan(self, mission_type, stored):
        return stored

    def set_current(self, seq):
        self.current = seq


def waypoint(d_lat_e7=0, alt=2.0, cmd=M.MAV_CMD_NAV_WAYPOINT, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, **kw):
    fields = dict(frame=frame, command=cmd, current=0, autocontinue=1, param1=0.0, param2=0.5, param3=0.0,
                  param4=math.nan, x=LAT_E7 + d_lat_e7, y=LON_E7, z=alt)
    fields.update(kw)
    return WireItem(**fields)


def rtl():
    return WireItem(M.MAV_FRAME_MISSION, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 1, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0)


@pytest.fixture
def proto():
    out, store = Outbox(), Store()
    return MissionProtocol(out, store), out, store


def upload(p, items, partner=GCS, mission_type=MISSION_TYPE_MISSION, t=0.0):
    p.on_count(partner, len(items), mission_type, t)
    for seq, item in enumerate(items):
        p.on_item(partner, seq, item, t)


def download(p, out, partner=GCS, mission_type=MISSION_TYPE_MISSION, int_mode=True):
    p.on_request_list(partner, mission_type, 0.0)
    n = out.last("count")[2]
    items = []
    for seq in range(n):
        p.on_request(partner, seq, mission_type, int_mode, 0.0)
        items.append(out.last("item")[3])
    p.on_ack(partner, M.MAV_MISSION_ACCEPTED, mission_type, 0.0)
    return items


def test_upload_requests_each_item_in_turn_then_download_gives_the_same_items(proto):
    p, out, store = proto
    items = [waypoint(0), waypoint(100, alt=3.0), rtl()]
    upload(p, items)
    assert [s[2] for s in out.sent if s[0] == "request"] == [0, 1, 2]
    assert out.last("ack")[1:] == (GCS, M.MAV_MISSION_ACCEPTED, MISSION_TYPE_MISSION)
    assert len(store.stored[MISSION_TYPE_MISSION]) == 3
    assert download(p, out) == items
    assert p.state is State.IDLE


def test_download_in_the_other_encoding_converts_as_px4(proto):
    p, out, _ = proto
    upload(p, [waypoint(123)])
    (as_float,) = download(p, out, int_mode=False)
    assert as_float.frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT and not as_float.is_int
    assert as_float.x == pytest.approx((LAT_E7 + 123) / 1e7)
    assert as_float.for_download(True) == waypoint(123)


def test_out_of_order_item_refused_and_stored_mission_kept(proto):
    p, out, store = proto
    upload(p, [waypoint(0)])
    before = list(store.stored[MISSION_TYPE_MISSION])
    p.on_count(GCS, 3, MISSION_TYPE_MISSION, 1.0)
    p.on_item(GCS, 0, waypoint(1), 1.0)
    p.on_item(GCS, 2, waypoint(2), 1.0)  # seq 1 skipped
    assert out.last("ack")[2] == M.MAV_MISSION_INVALID_SEQUENCE
    assert p.state is State.IDLE
    assert store.stored[MISSION_TYPE_MISSION] == before
    assert download(p, out) == [waypoint(0)]


def test_a_repeat_of_the_previous_item_is_ignored(proto):
    p, out, store = proto
    p.on_count(GCS, 2, MISSION_TYPE_MISSION, 0.0)
    p.on_item(GCS, 0, waypoint(0), 0.0)
    n_acks = sum(s[0] == "ack" for s in out.sent)
    p.on_item(GCS, 0, waypoint(0), 0.0)  # our request for 1 crossed its resend of 0
    assert sum(s[0] == "ack" for s in out.sent) == n_acks and p.state is State.GETLIST
    p.on_item(GCS, 1, waypoint(1), 0.0)
    assert out.last("ack")[2] == M.MAV_MISSION_ACCEPTED and len(store.stored[MISSION_TYPE_MISSION]) == 2


def test_nan_in_a_parameter_the_command_does_not_read_is_accepted(proto):
    """MAVSDK's takeoff item: param1..param4 NaN (MAVLink: unused); DO_CHANGE_SPEED's z NaN."""
    p, out, store = proto
    nan = math.nan
    takeoff = waypoint(cmd=M.MAV_CMD_NAV_TAKEOFF, param1=nan, param2=nan, param3=nan, param4=nan)
    speed = WireItem(M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 1.0, 2.0, -1.0, 0.0, 0, 0, nan)
    upload(p, [takeoff, speed, rtl()])
    assert out.last("ack")[2] == M.MAV_MISSION_ACCEPTED
    assert store.stored[MISSION_TYPE_MISSION][0].param1 == 0.0
    assert math.isnan(download(p, out)[0].param1)  # the wire item as it came


@pytest.mark.parametrize("bad, result", [
    (waypoint(param1=math.nan), M.MAV_MISSION_INVALID_PARAM1),
    (waypoint(param2=math.inf), M.MAV_MISSION_INVALID_PARAM2),
    (waypoint(param3=math.nan), M.MAV_MISSION_INVALID_PARAM3),  # a waypoint's pass radius is read
    (waypoint(cmd=M.MAV_CMD_NAV_LOITER_TIME, param1=math.nan), M.MAV_MISSION_INVALID_PARAM1),
    (waypoint(cmd=M.MAV_CMD_NAV_TAKEOFF, param2=math.inf), M.MAV_MISSION_INVALID_PARAM2),  # inf never
    (waypoint(param2=-1.0), M.MAV_MISSION_INVALID),  # a negative acceptance radius: the core's refusal
    (waypoint(z=math.nan), M.MAV_MISSION_INVALID_PARAM7),
    (waypoint(d_lat_e7=10**9), M.MAV_MISSION_INVALID_PARAM5_X),  # latitude beyond 90 degrees
    (waypoint(frame=M.MAV_FRAME_GLOBAL, is_int=False, x=47.0, y=math.inf), M.MAV_MISSION_INVALID_PARAM6_Y),
    (waypoint(cmd=31337), M.MAV_MISSION_UNSUPPORTED),
    (waypoint(cmd=M.MAV_CMD_NAV_LOITER_UNLIM), M.MAV_MISSION_UNSUPPORTED),  # PX4 flies it; the core does not
    (waypoint(frame=M.MAV_FRAME_BODY_NED), M.MAV_MISSION_UNSUPPORTED_FRAME),
    (waypoint(frame=M.MAV_FRAME_GLOBAL_INT, is_int=False, x=47.0, y=8.0), M.MAV_MISSION_UNSUPPORTED_FRAME),
    (waypoint(cmd=M.MAV_CMD_NAV_RALLY_POINT), M.MAV_MISSION_ERROR),  # a rally point in a mission
    (waypoint(cmd=M.MAV_CMD_NAV_RETURN_TO_LAUNCH), M.MAV_MISSION_UNSUPPORTED),  # RTL only in MAV_FRAME_MISSION
])
def test_a_bad_item_is_refused_by_reason_and_nothing_stored(proto, bad, result):
    p, out, store = proto
    upload(p, [waypoint(0), bad, waypoint(2)])
    acks = [s for s in out.sent if s[0] == "ack"]
    assert acks[0][2] == result, out.sent
    assert MISSION_TYPE_MISSION not in store.stored
    assert out.last("refused")[1] == result and out.last("refused")[2].startswith("item 1: ")
    assert p.state is State.IDLE


def test_partial_upload_retried_then_timed_out_and_cancelled(proto):
    p, out, store = proto
    upload(p, [rtl()])
    p.on_count(GCS, 3, MISSION_TYPE_MISSION, 10.0)
    p.on_item(GCS, 0, waypoint(0), 10.0)
    p.tick(10.0 + RETRY_TIMEOUT_S / 2)
    assert out.last("request")[2] == 1 and sum(s[0] == "request" and s[2] == 1 for s in out.sent) == 1
    p.tick(10.0 + RETRY_TIMEOUT_S * 1.5)  # the request (or its answer) was lost: asked again
    assert sum(s[0] == "request" and s[2] == 1 for s in out.sent) == 2
    p.tick(10.0 + PROTOCOL_TIMEOUT_S + 0.1)
    assert out.last("ack")[2] == M.MAV_MISSION_OPERATION_CANCELLED
    assert ("text", "Operation timeout") in out.sent and p.state is State.IDLE
    assert out.last("refused")[1] == M.MAV_MISSION_OPERATION_CANCELLED
    assert download(p, out) == [rtl()]


def test_partner_cancel_ends_the_upload_and_keeps_the_mission(proto):
    p, out, store = proto
    upload(p, [rtl()])
    p.on_count(GCS, 2, MISSION_TYPE_MISSION, 0.0)
    p.on_ack(GCS, M.MAV_MISSION_OPERATION_CANCELLED, MISSION_TYPE_MISSION, 0.0)
    assert p.state is State.IDLE and download(p, out) == [rtl()]


def test_another_partner_is_refused_while_a_transfer_runs(proto):
    p, out, store = proto
    p.on_count(GCS, 2, MISSION_TYPE_MISSION, 0.0)
    p.on_item(GCS, 0, waypoint(0), 0.0)
    p.on_count(OTHER, 1, MISSION_TYPE_MISSION, 0.0)
    assert out.last("ack")[1:3] == (OTHER, M.MAV_MISSION_ERROR)
    p.on_item(OTHER, 1, waypoint(9), 0.0)
    assert out.last("text")[1].endswith("partner id mismatch")
    p.on_item(GCS, 1, waypoint(1), 0.0)
    assert out.last("ack")[1:3] == (GCS, M.MAV_MISSION_ACCEPTED)


def test_too_many_items_no_space_and_count_zero_clears(proto):
    p, out, store = proto
    p.on_count(GCS, MAX_COUNT[MISSION_TYPE_MISSION] + 1, MISSION_TYPE_MISSION, 0.0)
    assert out.last("ack")[2] == M.MAV_MISSION_NO_SPACE and p.state is State.IDLE
    upload(p, [rtl()])
    p.on_count(GCS, 0, MISSION_TYPE_MISSION, 0.0)
    assert out.last("ack")[2] == M.MAV_MISSION_ACCEPTED and store.stored[MISSION_TYPE_MISSION] == []
    assert download(p, out) == []


def test_fence_and_rally_are_stored_and_returned(proto):
    p, out, store = proto
    assert download(p, out, mission_type=MISSION_TYPE_FENCE) == []  # as PX4 answers an empty one
    vertices = [waypoint(d, cmd=M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, frame=M.MAV_FRAME_GLOBAL_INT,
                         param1=3.0, mission_type=MISSION_TYPE_FENCE) for d in (0, 100, 200)]
    upload(p, vertices, mission_type=MISSION_TYPE_FENCE)
    assert out.last("ack")[2:] == (M.MAV_MISSION_ACCEPTED, MISSION_TYPE_FENCE)
    rally = [waypoint(cmd=M.MAV_CMD_NAV_RALLY_POINT, mission_type=MISSION_TYPE_RALLY)]
    upload(p, rally, mission_type=MISSION_TYPE_RALLY)
    assert download(p, out, mission_type=MISSION_TYPE_FENCE) == vertices
    assert download(p, out, mission_type=MISSION_TYPE_RALLY) == rally
    assert download(p, out) == []  # the mission is apart


def test_fence_polygon_of_two_vertices_refused(proto):
    p, out, _ = proto
    item = waypoint(cmd=M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, param1=2.0, mission_type=MISSION_TYPE_FENCE)
    upload(p, [item, item], mission_type=MISSION_TYPE_FENCE)
    assert out.last("ack")[2] == M.MAV_MISSION_ERROR
    assert download(p, out, mission_type=MISSION_TYPE_FENCE) == []


def test_clear_all_clears_every_plan(proto):
    p, out, store = proto
    upload(p, [rtl()])
    upload(p, [waypoint(cmd=M.MAV_CMD_NAV_RALLY_POINT, mission_type=MISSION_TYPE_RALLY)],
           mission_type=MISSION_TYPE_RALLY)
    p.on_clear_all(GCS, MISSION_TYPE_ALL, 0.0)
    assert out.last("ack")[2:] == (M.MAV_MISSION_ACCEPTED, MISSION_TYPE_ALL)
    assert download(p, out) == [] and download(p, out, mission_type=MISSION_TYPE_RALLY) == []


def test_download_request_out_of_sequence_is_an_error_a_repeat_is_answered(proto):
    p, out, _ = proto
    upload(p, [waypoint(0), waypoint(1), rtl()])
    p.on_request_list(GCS, MISSION_TYPE_MISSION, 0.0)
    p.on_request(GCS, 0, MISSION_TYPE_MISSION, True, 0.0)
    p.on_request(GCS, 0, MISSION_TYPE_MISSION, True, 0.0)  # again: sent again
    assert [s[2] for s in out.sent if s[0] == "item"] == [0, 0]
    p.on_request(GCS, 2, MISSION_TYPE_MISSION, True, 0.0)  # 1 skipped
    assert out.last("ack")[2] == M.MAV_MISSION_ERROR and p.state is State.IDLE


def test_current_flag_on_download_and_set_current(proto):
    p, out, store = proto
    upload(p, [waypoint(0), waypoint(1, current=1), rtl()])
    assert store.current == 1  # the item marked current in the upload
    p.on_set_current(2, 0.0)
    assert store.current == 2
    p.on_set_current(3, 0.0)
    assert store.current == 2 and out.last("text")[1] == "WPM: WP CURR CMD: Not in list"
    p.on_request_list(GCS, MISSION_TYPE_MISSION, 0.0)
    flags = []
    for seq in range(3):
        p.on_request(GCS, seq, MISSION_TYPE_MISSION, True, 0.0)
        flags.append(out.last("item")[4])
    assert flags == [False, False, True]


def test_positions_in_the_swarm_frame():
    rel = waypoint(0, alt=2.0)
    assert position_enu_m(rel, REF) == pytest.approx((0.0, 0.0, -5.0 + 2.0), abs=0.02)  # over home, at the origin
    north = waypoint(900, alt=2.0)  # 900e-7 degrees of latitude: 10.0 m north
    assert position_enu_m(north, REF)[1] - position_enu_m(rel, REF)[1] == pytest.approx(10.02, abs=0.01)
    amsl = waypoint(0, alt=ORIGIN.alt_m + 7.0, frame=M.MAV_FRAME_GLOBAL_INT)
    assert position_enu_m(amsl, REF)[2] == pytest.approx(7.0)
    ned = WireItem(M.MAV_FRAME_LOCAL_NED, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, math.nan, 10000, 20000, -3.0)
    assert position_enu_m(ned, REF) == pytest.approx((10.0 + 2.0, 20.0 + 1.0, -5.0 + 3.0))  # x north 1 m, y east 2 m
    enu = WireItem(M.MAV_FRAME_LOCAL_ENU, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, math.nan, 1.0, 2.0, 3.0, is_int=False)
    assert position_enu_m(enu, REF) == pytest.approx((11.0, 22.0, -2.0))
    assert all(math.isnan(v) for v in position_enu_m(rtl(), REF))


def test_an_upload_may_follow_an_empty_download_without_its_ack(proto):
    """A ground station that does not acknowledge an empty plan's MISSION_COUNT: the upload that
    follows is taken, not refused as busy."""
    p, out, store = proto
    p.on_request_list(GCS, MISSION_TYPE_FENCE, 0.0)
    assert out.last("count")[2] == 0 and p.state is State.SENDLIST
    upload(p, [rtl(), rtl()], t=0.1)
    assert out.last("ack")[2] == M.MAV_MISSION_ACCEPTED
    p.on_request_list(GCS, MISSION_TYPE_MISSION, 0.2)
    p.on_request(GCS, 0, MISSION_TYPE_MISSION, True, 0.2)  # a download under way (item 1 to go) is not ended
    p.on_count(OTHER, 1, MISSION_TYPE_MISSION, 0.3)
    assert out.last("ack")[1:3] == (OTHER, M.MAV_MISSION_ERROR)


def test_the_last_item_again_after_the_ack_is_acknowledged_only_after_a_whole_upload(proto):
    """PX4 answers a repeat of the last item ACCEPTED (its ACK was lost); a repeat after a
    refused upload must not look accepted."""
    p, out, _ = proto
    upload(p, [waypoint(0), waypoint(1)])
    p.on_item(GCS, 1, waypoint(1), 1.0)
    assert out.last("ack")[2] == M.MAV_MISSION_ACCEPTED
    upload(p, [waypoint(0), waypoint(1, cmd=31337)])
    assert out.last("ack")[2] == M.MAV_MISSION_UNSUPPORTED
    p.on_item(GCS, 0, waypoint(0), 2.0)  # the refused upload's first item again
    assert out.last("ack")[2] == M.MAV_MISSION_ERROR
