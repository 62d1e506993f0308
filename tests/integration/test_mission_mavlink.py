"""The mission protocol of a real autopilot process, with pymavlink as the ground station: upload
then download gives the same items; a partial, out-of-order or bad upload is refused with PX4's
MISSION_ACK result and the stored mission kept; geofence and rally plans; set current; the
mission commands."""
from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from bridge.lab.autopilot_process import command, connect, start_autopilot, wait_msg
from bridge.mavlink.mission_protocol import PROTOCOL_TIMEOUT_S, RETRY_TIMEOUT_S

M = mavlink
LAT0_E7, LON0_E7 = 473977420, 85455940  # paper's geodetic origin (degE7)
REL_INT, MISSION_FRAME = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_MISSION
FIELDS = ("seq", "frame", "command", "autocontinue", "param1", "param2", "param3", "param4", "x", "y", "z",
          "mission_type")
ANSWER_S = 3.0  # an answer comes within a few outer periods
# The vehicle requests in the encoding of the last mission message it had (PX4's _int_mode); an
# item sent as MISSION_ITEM_INT makes the next request an INT one.
REQUESTS = ("MISSION_REQUEST_INT", "MISSION_REQUEST")


def item(seq, cmd=M.MAV_CMD_NAV_WAYPOINT, frame=REL_INT, x=LAT0_E7, y=LON0_E7, z=2.0, p=(0.0, 0.5, 0.0, math.nan),
         mission_type=M.MAV_MISSION_TYPE_MISSION):
    return dict(seq=seq, frame=frame, command=cmd, current=0, autocontinue=1, param1=p[0], param2=p[1],
                param3=p[2], param4=p[3], x=x, y=y, z=z, mission_type=mission_type)


MISSION = [item(0, M.MAV_CMD_NAV_TAKEOFF, p=(0.0, 0.0, 0.0, math.nan)), item(1, x=LAT0_E7 + 20),
           item(2, M.MAV_CMD_DO_CHANGE_SPEED, MISSION_FRAME, 0, 0, 0.0, (1.0, 2.0, -1.0, 0.0)),
           item(3, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, MISSION_FRAME, 0, 0, 0.0, (0.0, 0.0, 0.0, 0.0))]


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory):
    ap = start_autopilot(str(tmp_path_factory.mktemp("mission")))
    conn = connect(int(ap.ports["gcs_port"]))
    assert wait_msg(conn, "HEARTBEAT", lambda m: m.get_srcSystem() == ap.sysid) is not None
    yield ap, conn
    ap.stop()


def send_item(conn, sysid, it):
    conn.mav.mission_item_int_send(sysid, 1, it["seq"], it["frame"], it["command"], it["current"], it["autocontinue"],
                                   it["param1"], it["param2"], it["param3"], it["param4"], it["x"], it["y"], it["z"],
                                   it["mission_type"])


def upload(conn, sysid, items, mission_type=M.MAV_MISSION_TYPE_MISSION, texts=None):
    """A whole upload as a ground station runs it: each item when it is requested; the MISSION_ACK.
    texts: a list to which the STATUSTEXTs that came meanwhile are added."""
    conn.mav.mission_count_send(sysid, 1, len(items), mission_type)
    while True:
        m = wait_msg(conn, (*REQUESTS, "MISSION_ACK", "STATUSTEXT"), timeout=ANSWER_S)
        assert m is not None, "no answer to the upload"
        if m.get_type() == "MISSION_ACK":
            return m
        if m.get_type() == "STATUSTEXT":
            if texts is not None:
                texts.append(m.text)
            continue
        send_item(conn, sysid, items[m.seq])


def download(conn, sysid, mission_type=M.MAV_MISSION_TYPE_MISSION, request="MISSION_REQUEST_INT"):
    conn.mav.mission_request_list_send(sysid, 1, mission_type)
    n = wait_msg(conn, "MISSION_COUNT", lambda m: m.mission_type == mission_type, ANSWER_S).count
    answer = "MISSION_ITEM_INT" if request == "MISSION_REQUEST_INT" else "MISSION_ITEM"
    items = []
    for seq in range(n):
        send = conn.mav.mission_request_int_send if request == "MISSION_REQUEST_INT" else conn.mav.mission_request_send
        send(sysid, 1, seq, mission_type)
        items.append(wait_msg(conn, answer, lambda m: m.seq == seq, ANSWER_S))
    conn.mav.mission_ack_send(sysid, 1, M.MAV_MISSION_ACCEPTED, mission_type)
    return items


def same(wire, sent) -> bool:
    """Whether a downloaded item carries the fields an uploaded one had (NaN as NaN)."""
    for k in FIELDS:
        got, want = getattr(wire, k), sent[k]
        if not (math.isnan(got) if isinstance(want, float) and math.isnan(want) else got == pytest.approx(want)):
            return False
    return True


def test_upload_then_download_gives_the_same_items(vehicle):
    ap, conn = vehicle
    assert upload(conn, ap.sysid, MISSION).type == M.MAV_MISSION_ACCEPTED
    got = download(conn, ap.sysid)
    assert len(got) == len(MISSION) and all(same(w, s) for w, s in zip(got, MISSION)), got
    assert got[0].current == 1 and not any(w.current for w in got[1:])
    cur = wait_msg(conn, "MISSION_CURRENT", lambda m: m.total == len(MISSION), ANSWER_S)
    assert cur is not None and cur.seq == 0
    as_float = download(conn, ap.sysid, request="MISSION_REQUEST")  # the float messages: degrees, as PX4
    assert as_float[1].frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT
    assert as_float[1].x == pytest.approx((LAT0_E7 + 20) * 1e-7, abs=1e-6)


def begin_partial_upload(conn, sysid) -> None:
    """MISSION stored; then an upload of 3 items begun: item 0 sent, item 1 asked for."""
    assert upload(conn, sysid, MISSION).type == M.MAV_MISSION_ACCEPTED
    conn.mav.mission_count_send(sysid, 1, 3, M.MAV_MISSION_TYPE_MISSION)
    assert wait_msg(conn, REQUESTS, lambda m: m.seq == 0, ANSWER_S) is not None
    send_item(conn, sysid, item(0))
    assert wait_msg(conn, REQUESTS, lambda m: m.seq == 1, ANSWER_S) is not None


def test_out_of_order_upload_refused_and_mission_kept(vehicle):
    ap, conn = vehicle
    begin_partial_upload(conn, ap.sysid)
    send_item(conn, ap.sysid, item(2))
    ack = wait_msg(conn, "MISSION_ACK", timeout=ANSWER_S)
    assert ack.type == M.MAV_MISSION_INVALID_SEQUENCE
    assert all(same(w, s) for w, s in zip(download(conn, ap.sysid), MISSION))


def test_partial_upload_times_out_cancelled_and_mission_kept(vehicle):
    ap, conn = vehicle
    begin_partial_upload(conn, ap.sysid)
    asked, ack = 1, None
    while ack is None:  # then nothing more: the vehicle asks again every RETRY_TIMEOUT_S, then gives up
        m = wait_msg(conn, (*REQUESTS, "MISSION_ACK"), timeout=PROTOCOL_TIMEOUT_S + ANSWER_S)
        assert m is not None
        if m.get_type() == "MISSION_ACK":
            ack = m
        else:
            asked += m.seq == 1
    assert ack.type == M.MAV_MISSION_OPERATION_CANCELLED
    assert asked >= PROTOCOL_TIMEOUT_S / RETRY_TIMEOUT_S / 2  # retried all along (a loaded machine: fewer)
    assert len(download(conn, ap.sysid)) == len(MISSION)


@pytest.mark.parametrize("bad, result, words", [
    (item(1, p=(math.nan, 0.5, 0.0, math.nan)), M.MAV_MISSION_INVALID_PARAM1, "param1"),
    (item(1, z=math.nan), M.MAV_MISSION_INVALID_PARAM7, "altitude"),
    (item(1, cmd=31337), M.MAV_MISSION_UNSUPPORTED, "command 31337"),
    (item(1, frame=M.MAV_FRAME_BODY_FRD), M.MAV_MISSION_UNSUPPORTED_FRAME, "frame"),
])
def test_a_bad_item_is_refused_by_reason_and_mission_kept(vehicle, bad, result, words):
    ap, conn = vehicle
    assert upload(conn, ap.sysid, MISSION).type == M.MAV_MISSION_ACCEPTED
    texts = []
    ack = upload(conn, ap.sysid, [item(0), bad, item(2)], texts=texts)
    assert ack.type == result
    name = M.enums["MAV_MISSION_RESULT"][result].name.removeprefix("MAV_MISSION_")
    assert any(f"mission refused: {name}" in t for t in texts), texts
    assert len(download(conn, ap.sysid)) == len(MISSION)
    log = open(f"{ap.log_dir}/vehicle1.log").read()  # start_autopilot's vehicle 1
    assert words in log.split(f"mission refused: {name}")[-1].splitlines()[0]


def test_fence_and_rally_plans(vehicle):
    ap, conn = vehicle
    conn.mav.mission_clear_all_send(ap.sysid, 1, M.MAV_MISSION_TYPE_ALL)
    assert wait_msg(conn, "MISSION_ACK", timeout=ANSWER_S).type == M.MAV_MISSION_ACCEPTED
    assert download(conn, ap.sysid, M.MAV_MISSION_TYPE_FENCE) == []  # as PX4 answers an empty one
    fence = [item(i, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, M.MAV_FRAME_GLOBAL_INT, LAT0_E7 + d, LON0_E7 + d2,
                  0.0, (3.0, 0.0, 0.0, 0.0), M.MAV_MISSION_TYPE_FENCE) for i, (d, d2) in enumerate([(0, 0), (900, 0), (0, 900)])]
    assert upload(conn, ap.sysid, fence, M.MAV_MISSION_TYPE_FENCE).type == M.MAV_MISSION_ACCEPTED
    rally = [item(0, M.MAV_CMD_NAV_RALLY_POINT, REL_INT, mission_type=M.MAV_MISSION_TYPE_RALLY)]
    assert upload(conn, ap.sysid, rally, M.MAV_MISSION_TYPE_RALLY).type == M.MAV_MISSION_ACCEPTED
    assert all(same(w, s) for w, s in zip(download(conn, ap.sysid, M.MAV_MISSION_TYPE_FENCE), fence))
    assert same(download(conn, ap.sysid, M.MAV_MISSION_TYPE_RALLY)[0], rally[0])
    assert download(conn, ap.sysid) == []  # the mission is a plan of its own


def test_set_current_by_message_and_by_command(vehicle):
    ap, conn = vehicle
    assert upload(conn, ap.sysid, MISSION).type == M.MAV_MISSION_ACCEPTED
    conn.mav.mission_set_current_send(ap.sysid, 1, 2)
    assert wait_msg(conn, "MISSION_CURRENT", lambda m: m.seq == 2, ANSWER_S) is not None
    assert command(conn, ap.sysid, M.MAV_CMD_DO_SET_MISSION_CURRENT, 1.0).result == M.MAV_RESULT_ACCEPTED
    assert wait_msg(conn, "MISSION_CURRENT", lambda m: m.seq == 1, ANSWER_S) is not None
    assert command(conn, ap.sysid, M.MAV_CMD_DO_SET_MISSION_CURRENT, 9.0).result == M.MAV_RESULT_DENIED
    conn.mav.mission_clear_all_send(ap.sysid, 1, M.MAV_MISSION_TYPE_MISSION)
    assert wait_msg(conn, "MISSION_ACK", timeout=ANSWER_S).type == M.MAV_MISSION_ACCEPTED
    assert wait_msg(conn, "MISSION_CURRENT", lambda m: m.total == 65535, ANSWER_S) is not None  # PX4: no mission
    assert command(conn, ap.sysid, M.MAV_CMD_MISSION_START, 0.0).result == M.MAV_RESULT_DENIED


def test_reposition_as_command_int_then_return_to_launch(tmp_path):
    """Go to (MAV_CMD_DO_REPOSITION in COMMAND_INT, GLOBAL_RELATIVE_ALT_INT) 2 m north at 1.5 m over
    home, then MAV_CMD_NAV_RETURN_TO_LAUNCH: back home, landed and disarmed."""
    ap = start_autopilot(str(tmp_path), "--ground-z", "-5.0")  # paper's vehicle 1 rests at z = -5 m
    try:
        conn = connect(int(ap.ports["gcs_port"]))
        assert wait_msg(conn, "HEARTBEAT", lambda m: m.get_srcSystem() == ap.sysid) is not None
        for name, value in (("RTL_RETURN_ALT", 1.5), ("RTL_DESCEND_ALT", 1.0), ("COM_DISARM_LAND", 0.5)):
            conn.mav.param_set_send(ap.sysid, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
            assert wait_msg(conn, "PARAM_VALUE", lambda m, n=name: m.param_id == n, ANSWER_S) is not None
        home = wait_msg(conn, "GLOBAL_POSITION_INT", timeout=ANSWER_S)
        north_e7 = 180  # 2.0 m of latitude
        assert command(conn, ap.sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == M.MAV_RESULT_ACCEPTED
        conn.mav.command_int_send(ap.sysid, 1, REL_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1.0,
                                  M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0.0, math.nan, home.lat + north_e7,
                                  home.lon, 1.5)
        ack = wait_msg(conn, "COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_REPOSITION, ANSWER_S)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        there = wait_msg(conn, "GLOBAL_POSITION_INT", lambda m: abs(m.lat - home.lat - north_e7) < 2 and abs(m.vx) < 20
                         and abs(m.relative_alt - 1500) < 150, timeout=15.0)  # within 0.2 m, held (under 0.2 m/s)
        assert there is not None, "did not get there"
        assert command(conn, ap.sysid, M.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == M.MAV_RESULT_ACCEPTED
        hb = wait_msg(conn, "HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=20.0)
        assert hb is not None, "not disarmed after the return"
        end = wait_msg(conn, "GLOBAL_POSITION_INT", timeout=ANSWER_S)
        assert abs(end.lat - home.lat) < 4 and abs(end.lon - home.lon) < 6  # within ~0.4 m of home
        assert abs(end.relative_alt) < 100  # on the ground
    finally:
        ap.stop()
    log = open(tmp_path / "vehicle1.log").read()
    assert "AUTO.RTL" in log and "disarmed" in log
