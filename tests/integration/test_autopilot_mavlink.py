"""The autopilot process over real UDP with a pymavlink client (127.0.0.1, free ports)."""
from __future__ import annotations

import math
from collections import Counter
import os
import struct
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from bridge.lab.autopilot_process import command, connect, start_autopilot, wait_msg
from mavlink_samples import PX4_HOLD, PX4_LAND, PX4_OFFBOARD, q_from_rpy

M = mavlink


@pytest.fixture
def autopilot(tmp_path):
    procs = []

    def start(*extra, **kw):
        ap = start_autopilot(str(tmp_path), *extra, **kw)
        procs.append(ap)
        return ap

    yield start
    for ap in procs:
        ap.stop()


def link(ap):
    conn = connect(int(ap.ports["offboard_port"]))
    hb = wait_msg(conn, "HEARTBEAT", lambda m: m.get_srcSystem() == ap.sysid, timeout=5)
    assert hb is not None, "no heartbeat"
    return conn, hb


def collect(conn, types, duration_s):
    out, deadline = [], time.monotonic() + duration_s
    while time.monotonic() < deadline:
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is not None and m.get_type() in types:
            out.append(m)
    return out


def param_read(conn, sysid, name, timeout=2.0):
    conn.mav.param_request_read_send(sysid, 1, name.encode(), -1)
    return wait_msg(conn, "PARAM_VALUE", lambda m: m.param_id == name, timeout)


def param_set(conn, sysid, name, value, ptype):
    wire = struct.unpack("<f", struct.pack("<i", int(value)))[0] if ptype == M.MAV_PARAM_TYPE_INT32 else value
    conn.mav.param_set_send(sysid, 1, name.encode(), wire, ptype)
    return wait_msg(conn, "PARAM_VALUE", lambda m: m.param_id == name, 2.0)


def int_of(m):
    return struct.unpack("<i", struct.pack("<f", m.param_value))[0]


def test_heartbeat_and_telemetry_look_like_px4(autopilot):
    ap = autopilot("--rate", "offboard:SYSTEM_TIME=20", "--rate", "GPS_RAW_INT=0")
    conn, hb = link(ap)
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.custom_mode == PX4_HOLD and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == M.MAV_STATE_STANDBY
    seen = {}
    names = ["ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "GPS_RAW_INT",
             "SYS_STATUS", "EXTENDED_SYS_STATE", "HOME_POSITION", "SYSTEM_TIME"]
    counts = dict.fromkeys(names, 0)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 2.5:
        m = conn.recv_match(blocking=True, timeout=0.1)
        if m is not None and m.get_type() in names:
            seen[m.get_type()] = m
            counts[m.get_type()] += 1
    assert set(seen) == set(names) - {"GPS_RAW_INT"}  # --rate GPS_RAW_INT=0: off at start
    assert counts["SYSTEM_TIME"] >= 40  # --rate offboard:SYSTEM_TIME=20 (default 1 Hz)
    conn.mav.command_long_send(ap.sysid, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_GPS_RAW_INT,
                               0, 0, 0, 0, 0, 0)  # the message comes first, then the ACK
    assert wait_msg(conn, "GPS_RAW_INT", timeout=2).fix_type == M.GPS_FIX_TYPE_3D_FIX
    assert wait_msg(conn, "COMMAND_ACK", timeout=2).result == M.MAV_RESULT_ACCEPTED
    # paper vehicle 1 starts at ENU (0.8, 0, -5): as on PX4 SITL its local origin (GPS_GLOBAL_ORIGIN)
    # is where it booted, so its local position is 0 to the wire's 1e-7 deg grid (tests/integration/test_px4_frames.py)
    lp = seen["LOCAL_POSITION_NED"]
    assert (lp.x, lp.y, lp.z) == pytest.approx((0.0, 0.0, 0.0), abs=0.01)
    ss = seen["SYS_STATUS"]
    assert ss.onboard_control_sensors_health == ss.onboard_control_sensors_present != 0
    # SET_MESSAGE_INTERVAL: ATTITUDE at 100 Hz on this link, then REQUEST_MESSAGE of AUTOPILOT_VERSION
    ack = command(conn, ap.sysid, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 10000)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    t0, n = time.monotonic(), 0
    while time.monotonic() - t0 < 1.0:
        m = conn.recv_match(type="ATTITUDE", blocking=True, timeout=0.1)
        n += m is not None
    assert n > 70
    conn.mav.command_long_send(ap.sysid, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                               0, 0, 0, 0, 0, 0)
    av = wait_msg(conn, "AUTOPILOT_VERSION")
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert not av.capabilities & M.MAV_PROTOCOL_CAPABILITY_FTP  # we NAK FTP: not claimed
    assert command(conn, ap.sysid, 31999).result == M.MAV_RESULT_UNSUPPORTED
    # empty mission, FTP NAK, PING, TIMESYNC
    conn.mav.mission_request_list_send(ap.sysid, 1)
    assert wait_msg(conn, "MISSION_COUNT").count == 0
    conn.mav.file_transfer_protocol_send(0, ap.sysid, 1, list(struct.pack("<HBBBBBBI", 7, 0, 3, 0, 0, 0, 0, 0))
                                         + [0] * 239)
    ftp = wait_msg(conn, "FILE_TRANSFER_PROTOCOL")
    seq, _, opcode, size, req = struct.unpack_from("<HBBBB", bytes(ftp.payload))
    assert (seq, opcode, size, req) == (8, 129, 1, 3)
    conn.mav.ping_send(12345, 9, 0, 0)
    assert wait_msg(conn, "PING", lambda m: m.seq == 9).time_usec == 12345
    conn.mav.timesync_send(0, 777)
    assert wait_msg(conn, "TIMESYNC", lambda m: m.ts1 == 777).tc1 > 0


def test_offboard_refused_then_roll_10_deg_then_failsafe_and_logs(autopilot, tmp_path):
    ap = autopilot()
    conn, _ = link(ap)
    sysid = ap.sysid
    assert param_set(conn, sysid, "COM_OF_LOSS_T", 0.5, M.MAV_PARAM_TYPE_REAL32).param_value == pytest.approx(0.5)
    hover = param_read(conn, sysid, "MPC_THR_HOVER").param_value
    assert hover == pytest.approx(1.0 / 2.5, rel=1e-6)
    # OFFBOARD without a prior stream: refused
    ack = command(conn, sysid, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)
    assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert wait_msg(conn, "HEARTBEAT").custom_mode == PX4_HOLD
    yaw = wait_msg(conn, "ATTITUDE").yaw
    state = {"q": q_from_rpy(0.0, 0.0, yaw), "on": True}

    def send_sp():
        if state["on"]:
            conn.mav.set_attitude_target_send(0, sysid, 1, 7, state["q"], 0, 0, 0, hover)

    send_sp()  # one fresh setpoint is enough (PX4's offboardCheck: younger than COM_OF_LOSS_T)
    ack = command(conn, sysid, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0, on_idle=send_sp)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    ack = command(conn, sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, on_idle=send_sp)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    hb = wait_msg(conn, "HEARTBEAT", on_idle=send_sp)
    assert hb.custom_mode == PX4_OFFBOARD and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == M.MAV_STATE_ACTIVE
    # a 10 degree roll at hover thrust
    state["q"] = q_from_rpy(math.radians(10.0), 0.0, yaw)
    att = wait_msg(conn, "ATTITUDE", lambda m: abs(math.degrees(m.roll) - 10.0) < 0.5, timeout=3.0, on_idle=send_sp)
    assert att is not None, "roll did not follow the setpoint"
    wait_msg(conn, "NONE", timeout=0.5, on_idle=send_sp)  # settled: stays there
    att = wait_msg(conn, "ATTITUDE", on_idle=send_sp)
    assert math.degrees(att.roll) == pytest.approx(10.0, abs=0.3)
    assert math.degrees(att.pitch) == pytest.approx(0.0, abs=0.3)
    assert wait_msg(conn, "ATTITUDE_TARGET", on_idle=send_sp) is not None
    # stop the stream: failsafe (hold) within COM_OF_LOSS_T + one heartbeat period
    state["on"] = False
    t_stop = time.monotonic()
    texts = []

    def hb_left_offboard(m):
        if m.get_type() == "STATUSTEXT":
            texts.append(m.text)
            return False
        return m.custom_mode != PX4_OFFBOARD

    hb = wait_msg(conn, ("HEARTBEAT", "STATUSTEXT"), hb_left_offboard, timeout=3.0)
    assert hb is not None and hb.custom_mode == PX4_HOLD
    assert time.monotonic() - t_stop <= 0.5 + 1.0 + 0.1
    assert any("failsafe" in t for t in texts), texts
    # then, after COM_FAIL_ACT_T (5 s), the COM_OBL_RC_ACT action: land
    hb = wait_msg(conn, "HEARTBEAT", lambda m: m.custom_mode == PX4_LAND, timeout=7.0)
    assert hb is not None
    assert ap.stop() == 0
    # tlog readable by mavlogdump, human state log
    out = subprocess.run([os.path.join(os.path.dirname(sys.executable), "mavlogdump.py"), "--types",
                          "HEARTBEAT,SET_ATTITUDE_TARGET", os.path.join(ap.log_dir, "vehicle1.tlog")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "HEARTBEAT" in out.stdout and "SET_ATTITUDE_TARGET" in out.stdout
    log = open(os.path.join(ap.log_dir, "vehicle1.log")).read()
    for phrase in ("offboard refused", "-> OFFBOARD", "offboard engaged", "failsafe", "-> AUTO.LAND"):
        assert phrase in log, phrase


def test_param_get_set_round_trip_float_and_int32(autopilot):
    ap = autopilot()
    conn, _ = link(ap)
    sysid = ap.sysid
    conn.mav.param_request_list_send(sysid, 1)
    got = {}
    deadline = time.monotonic() + 3
    count = None
    while time.monotonic() < deadline and (count is None or len(got) < count):
        m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.1)
        if m is not None:
            got[m.param_index] = m
            count = m.param_count
    assert count and len(got) == count
    names = {m.param_id for m in got.values()}
    assert {"MPC_THR_HOVER", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "VEH_MASS", "VEH_J_THETA"} <= names
    # int32, bytewise as PX4
    m = param_read(conn, sysid, "COM_OBL_RC_ACT")
    assert m.param_type == M.MAV_PARAM_TYPE_INT32 and int_of(m) == 4
    assert int_of(param_set(conn, sysid, "COM_OBL_RC_ACT", 5, M.MAV_PARAM_TYPE_INT32)) == 5
    assert int_of(param_read(conn, sysid, "COM_OBL_RC_ACT")) == 5
    # by index
    idx = param_read(conn, sysid, "COM_OF_LOSS_T").param_index
    conn.mav.param_request_read_send(sysid, 1, b"", idx)
    assert wait_msg(conn, "PARAM_VALUE", lambda m: m.param_index == idx).param_id == "COM_OF_LOSS_T"
    assert param_set(conn, sysid, "COM_OF_LOSS_T", 2.25, M.MAV_PARAM_TYPE_REAL32).param_value == 2.25
    assert param_read(conn, sysid, "COM_OF_LOSS_T").param_value == 2.25
    # refused writes answer with the unchanged value
    assert param_set(conn, sysid, "MPC_THR_HOVER", 0.9, M.MAV_PARAM_TYPE_REAL32).param_value == pytest.approx(0.4)
    assert param_set(conn, sysid, "COM_OF_LOSS_T", float("nan"), M.MAV_PARAM_TYPE_REAL32).param_value == 2.25


def _fuzz_packets(rng: np.random.Generator, sysid: int, n: int) -> list[bytes]:
    """Random bytes, truncations and bit flips of valid packets, and valid-but-bad messages."""
    enc = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    nan, inf = float("nan"), float("inf")
    valid = [
        enc.command_long_encode(sysid, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
        enc.command_long_encode(sysid, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0),
        enc.set_attitude_target_encode(0, sysid, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5),
        enc.param_set_encode(sysid, 1, b"COM_OF_LOSS_T", 9.0, M.MAV_PARAM_TYPE_REAL32),
        enc.heartbeat_encode(6, 8, 0, 0, 0, 3),
    ]
    bad_but_valid = [
        enc.set_attitude_target_encode(0, sysid, 1, 7, [nan, 0, 0, 0], 0, 0, 0, 0.5),
        enc.set_attitude_target_encode(0, sysid, 1, 7, [1, 0, 0, 0], 0, 0, 0, inf),
        enc.set_attitude_target_encode(0, sysid, 1, 7, [0, 0, 0, 0], 0, 0, 0, 0.5),
        enc.set_attitude_target_encode(0, sysid, 1, 7, [0.5, 0, 0, 0], 0, 0, 0, 0.5),
        enc.set_attitude_target_encode(0, sysid, 1, 7, [1, 0, 0, 0], 0, 0, 0, 1.5),
        enc.set_attitude_target_encode(0, sysid, 1, 0, [1, 0, 0, 0], nan, 0, 0, 0.5),
        enc.set_attitude_target_encode(0, sysid + 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5),
        enc.command_long_encode(sysid + 1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
        enc.command_long_encode(sysid, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, nan, 0, 0, 0, 0, 0, 0),
        enc.command_long_encode(sysid, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, nan, inf, 0, 0, 0, 0),
        enc.command_long_encode(sysid, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 3, 0, 0, 0, 0, 0),  # POSCTL: denied
        enc.command_long_encode(sysid, 1, M.MAV_CMD_DO_SET_MODE, 0, 0, 1, 0, 0, 0, 0, 0),  # no custom flag
        enc.param_set_encode(sysid, 1, b"COM_OF_LOSS_T", nan, M.MAV_PARAM_TYPE_REAL32),
        enc.param_set_encode(sysid, 1, b"VEH_MASS", 3.0, M.MAV_PARAM_TYPE_REAL32),
        enc.param_set_encode(sysid, 1, b"\xff\xfe\x00", 3.0, M.MAV_PARAM_TYPE_REAL32),
        enc.set_mode_encode(sysid + 3, 1, 6 << 16),
        enc.param_request_read_encode(sysid, 1, b"", 30000),
        enc.set_position_target_local_ned_encode(0, sysid, 1, 1, 0, 1, 2, 3, 0, 0, 0, 0, 0, 0, 0, 0),
        enc.mission_count_encode(sysid, 1, 5, 0),
        enc.file_transfer_protocol_encode(0, sysid, 1, [0] * 251),
    ]
    raw_valid = [bytes(m.pack(enc)) for m in valid]
    raw_bad = [bytes(m.pack(enc)) for m in bad_but_valid]
    unknown = bytes([0xFD, 4, 0, 0, 0, 255, 190, 0x0F, 0x27, 0x00, 1, 2, 3, 4, 0, 0])  # msgid 9999
    out = raw_bad * 3 + [unknown] * 20
    while len(out) < n:
        kind = rng.integers(0, 4)
        base = bytearray(raw_valid[rng.integers(0, len(raw_valid))])
        if kind == 0:
            out.append(bytes(rng.integers(0, 256, rng.integers(1, 300), dtype=np.uint8)))
        elif kind == 1:
            out.append(bytes(base[: rng.integers(1, len(base))]))
        elif kind == 2:
            for _ in range(rng.integers(1, 4)):
                i = rng.integers(1, len(base))  # keep the magic byte so the parser reads on
                base[i] ^= 1 << int(rng.integers(0, 8))
            out.append(bytes(base))
        else:  # valid header, random payload and CRC
            out.append(bytes(base[:10]) + bytes(rng.integers(0, 256, len(base) - 10, dtype=np.uint8)))
    rng.shuffle(out)
    return out


def test_fuzz_thousands_of_bad_packets_change_nothing(autopilot):
    ap = autopilot()
    conn, hb0 = link(ap)
    sysid = ap.sysid
    lp0 = wait_msg(conn, "LOCAL_POSITION_NED")
    p_before = {n: param_read(conn, sysid, n).param_value for n in ("COM_OF_LOSS_T", "COM_OBL_RC_ACT")}
    packets = _fuzz_packets(np.random.default_rng(20240611), sysid, 4000)
    sock = conn.port  # the client's own socket: the autopilot's peer stays this client
    dest = (("127.0.0.1", int(ap.ports["offboard_local_port"])))
    texts = []

    def drain() -> None:
        """Read what the autopilot sent meanwhile. Its telemetry keeps coming during the burst: left
        unread, it fills this socket's receive buffer (a loaded machine sends the burst slowly), and
        a rejection announced then (once a second per reason) would be dropped by the kernel."""
        while (m := conn.recv_match(blocking=False)) is not None:
            if m.get_type() == "STATUSTEXT":
                texts.append(m.text)

    for i, pkt in enumerate(packets):
        sock.sendto(pkt, dest)
        if i % 200 == 0:
            time.sleep(0.005)
            drain()
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is not None and m.get_type() == "STATUSTEXT":
            texts.append(m.text)
    # still alive and answering
    assert ap.proc.poll() is None
    conn.mav.ping_send(4242, 77, 0, 0)
    assert wait_msg(conn, "PING", lambda m: m.seq == 77, timeout=3) is not None
    hb = wait_msg(conn, "HEARTBEAT", timeout=3)
    assert hb.custom_mode == hb0.custom_mode == PX4_HOLD
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    lp = wait_msg(conn, "LOCAL_POSITION_NED")
    assert (lp.x, lp.y, lp.z, lp.vx, lp.vy, lp.vz) == (lp0.x, lp0.y, lp0.z, lp0.vx, lp0.vy, lp0.vz)
    assert {n: param_read(conn, sysid, n).param_value for n in p_before} == p_before
    joined = " | ".join(texts)
    for reason in ("non-finite quaternion", "zero quaternion", "non-unit quaternion", "thrust outside 0..1",
                   "wrong target", "bad packet", "unknown message", "truncated packet"):
        assert reason in joined, reason
    ap.stop()
    log = open(os.path.join(ap.log_dir, "vehicle1.log")).read()
    assert "rejected: non-finite quaternion" in log


def test_lockstep_reproduces_the_inner_loop_answers_a_resent_setpoint_and_ignores_stale_ones(autopilot):
    from agents.frames import euler_from_quaternion_ned_frd
    from bridge.scenario.reader import load_scenario
    from sim.inner_loop import InnerLoop

    ap = autopilot("--lockstep")
    conn, _ = link(ap)
    sysid = ap.sysid
    hover = param_read(conn, sysid, "MPC_THR_HOVER").param_value
    t_max = param_read(conn, sysid, "VEH_T_MAX").param_value

    def setpoint(t_ms, q, thrust, expect_ms):
        conn.mav.set_attitude_target_send(t_ms, sysid, 1, 7, q, 0, 0, 0, thrust)
        return wait_msg(conn, "ATTITUDE_QUATERNION", lambda m: m.time_boot_ms == expect_ms, timeout=2)

    def requested(name, msg_id):  # in lockstep the offboard link streams nothing: ask
        conn.mav.command_long_send(sysid, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0)
        return wait_msg(conn, name, timeout=3)

    assert not collect(conn, ("ATTITUDE", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "SYSTEM_TIME"), 0.5)
    o = load_scenario("paper").origin  # as the agent does: the local frame set to the swarm's
    conn.mav.set_gps_global_origin_send(sysid, round(o.lat_deg * 1e7), round(o.lon_deg * 1e7), round(o.alt_m * 1e3), 0)
    assert wait_msg(conn, "GPS_GLOBAL_ORIGIN", timeout=3) is not None
    yaw0 = requested("ATTITUDE", M.MAVLINK_MSG_ID_ATTITUDE).yaw
    q0 = q_from_rpy(0.0, 0.0, yaw0)
    for _ in range(10):  # disarmed: frozen at t = 0, each setpoint answered at t = 0
        assert setpoint(0, q0, hover, 0) is not None
    assert command(conn, sysid, M.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == M.MAV_RESULT_ACCEPTED
    assert command(conn, sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    scen = load_scenario("paper")
    spec = scen.vehicle(1)
    ref = InnerLoop(spec.params, scen.attitude, scen.differentiator, spec.initial, 1.0 / scen.inner_rate_hz)
    n_inner = int(round(scen.inner_rate_hz / scen.outer_rate_hz))
    t_ms, last = 0, None
    for k in range(60):
        roll = math.radians(10.0) * min(1.0, k / 20)
        q = np.array(q_from_rpy(roll, 0.02, yaw0), dtype=np.float32)
        thrust = np.float32(hover * 1.02)
        step_ms = int(round(1000 / scen.outer_rate_hz))
        last = setpoint(t_ms, q.tolist(), float(thrust), t_ms + step_ms)
        assert last is not None
        ref.set_attitude_target(euler_from_quaternion_ned_frd(q.astype(float), ref.controller.target),
                                float(thrust) * t_max)
        ref.advance(n_inner)
        if k == 30:  # a duplicate of the step just taken (its reply was lost): answered again, no advance
            conn.mav.set_attitude_target_send(t_ms, sysid, 1, 7, q.tolist(), 0, 0, 0, float(thrust))
            again = wait_msg(conn, "ATTITUDE_QUATERNION", lambda m: m.time_boot_ms == t_ms + step_ms, timeout=2)
            assert again is not None and [again.q1, again.q2, again.q3, again.q4] == [last.q1, last.q2, last.q3, last.q4]
        t_ms += step_ms
    lp = requested("LOCAL_POSITION_NED", M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert lp.time_boot_ms == t_ms
    from agents.frames import vector_ned_from_enu, quaternion_ned_frd_from_euler
    s = ref.state
    np.testing.assert_allclose([lp.x, lp.y, lp.z], vector_ned_from_enu(s.p_enu_m), atol=2e-5)
    np.testing.assert_allclose([lp.vx, lp.vy, lp.vz], vector_ned_from_enu(s.v_enu_mps), atol=2e-5)
    q_ref = quaternion_ned_frd_from_euler(s.att_rad)
    assert abs(float(np.dot([last.q1, last.q2, last.q3, last.q4], q_ref))) == pytest.approx(1.0, abs=1e-6)
    # the duplicate did not advance: sim time is exactly 60 outer steps
    hb = requested("SYSTEM_TIME", M.MAVLINK_MSG_ID_SYSTEM_TIME)
    assert hb.time_boot_ms == t_ms
    # a stale setpoint does not move it either; it is reported (STATUSTEXT: once a second)
    time.sleep(1.0)
    conn.mav.set_attitude_target_send(t_ms - 2 * step_ms, sysid, 1, 7, q0, 0, 0, 0, hover)
    assert wait_msg(conn, "STATUSTEXT", lambda m: "stale" in m.text, timeout=3) is not None
    assert requested("SYSTEM_TIME", M.MAVLINK_MSG_ID_SYSTEM_TIME).time_boot_ms == t_ms


def test_signing_rejects_unsigned_commands_and_accepts_signed(autopilot, tmp_path):
    key_file = tmp_path / "key.txt"
    key = bytes(range(32))
    key_file.write_text(key.hex())
    ap = autopilot("--signing-key", str(key_file))
    conn, hb = link(ap)  # heartbeats are signed; pymavlink without a key still reads them
    sysid = ap.sysid
    # unsigned: read-only allowed, commands refused
    assert param_read(conn, sysid, "COM_OF_LOSS_T") is not None
    conn.mav.command_long_send(sysid, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    got = collect(conn, ("COMMAND_ACK", "STATUSTEXT"), 1.5)
    assert not [m for m in got if m.get_type() == "COMMAND_ACK"]
    assert any("unsigned" in m.text for m in got if m.get_type() == "STATUSTEXT")
    assert not wait_msg(conn, "HEARTBEAT").base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    dest = ("127.0.0.1", int(ap.ports["offboard_local_port"]))

    def signed_arm(k: bytes) -> None:  # signed by an encoder of its own; conn (unkeyed) reads replies
        enc = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        enc.signing.secret_key, enc.signing.sign_outgoing = k, True
        enc.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        msg = enc.command_long_encode(sysid, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        conn.port.sendto(bytes(msg.pack(enc)), dest)

    signed_arm(bytes(32 * [7]))  # wrong key: refused too
    assert wait_msg(conn, "COMMAND_ACK", timeout=1.5) is None
    signed_arm(key)
    ack = wait_msg(conn, "COMMAND_ACK", timeout=2)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    assert wait_msg(conn, "HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) is not None


def test_command_int_sets_mode_and_sigint_stops_gracefully_with_tlog(autopilot):
    import signal

    ap = autopilot()
    conn, _ = link(ap)
    conn.mav.command_int_send(ap.sysid, 1, 0, M.MAV_CMD_DO_SET_MODE, 0, 0,
                              M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 1, 0, 0, 0, 0, 0)  # MANUAL
    ack = wait_msg(conn, "COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_SET_MODE)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert ack.target_system == 255 and ack.target_component == 190  # addressed to the requester
    assert wait_msg(conn, "HEARTBEAT").custom_mode == 1 << 16
    assert command(conn, ap.sysid, M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_TEMPORARILY_REJECTED  # disarmed
    assert command(conn, ap.sysid, M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
    assert wait_msg(conn, "HEARTBEAT").custom_mode == PX4_LAND
    ap.proc.send_signal(signal.SIGINT)
    assert ap.proc.wait(timeout=10) == 0
    out = subprocess.run([os.path.join(os.path.dirname(sys.executable), "mavlogdump.py"), "--types", "COMMAND_ACK",
                          os.path.join(ap.log_dir, "vehicle1.tlog")], capture_output=True, text=True, timeout=60)
    assert "COMMAND_ACK" in out.stdout
    assert "mode AUTO.LOITER -> MANUAL" in open(os.path.join(ap.log_dir, "vehicle1.log")).read()


def test_lockstep_gcs_link_setpoints_never_drive_the_clock(autopilot):
    ap = autopilot("--lockstep")
    gcs = connect(int(ap.ports["gcs_port"]))
    assert wait_msg(gcs, "HEARTBEAT", timeout=5) is not None
    for _ in range(20):
        gcs.mav.set_attitude_target_send(0, ap.sysid, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.4)
    assert wait_msg(gcs, "STATUSTEXT", lambda m: "GCS link in lockstep" in m.text, timeout=3) is not None
    # and commands from the GCS still work at any time
    assert command(gcs, ap.sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert wait_msg(gcs, "SYSTEM_TIME", timeout=3).time_boot_ms == 0


def test_formation_cli_has_the_autopilot_subcommand():
    out = subprocess.run([sys.executable, "-m", "bridge.cli", "autopilot", "--help"], capture_output=True,
                         text=True, timeout=60, cwd=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    assert out.returncode == 0, out.stderr
    for flag in ("--scenario", "--vehicle", "--port-base", "--gcs", "--realtime", "--lockstep", "--signing-key",
                 "--log-dir"):
        assert flag in out.stdout


def test_real_time_offboard_link_carries_only_what_the_agent_reads_each_state_once(autopilot):
    """The agent's end (bridge/mavlink/offboard.py) against the real autopilot process in real
    time: after stop_unread_streams only the heartbeat, the state (LOCAL_POSITION_NED +
    ATTITUDE_QUATERNION) and the commands' acks arrive; and in OFFBOARD the push of each outer
    period serves the state's streams, so no state is sent twice (a push and a stream copy)."""
    from bridge.mavlink.offboard import CommandRefused, OffboardLink

    ap = autopilot()
    link = OffboardLink(int(ap.ports["offboard_port"]), ap.sysid - 1).open()
    try:
        link.wait_heartbeat(5.0)
        link.stop_unread_streams()

        def received(duration_s: float) -> Counter:
            types, deadline = Counter(), time.monotonic() + duration_s
            while time.monotonic() < deadline:
                msg = link.poll(0.05)
                if msg is not None:
                    types[msg.get_type()] += 1
            return types

        seen = received(1.0)
        from bridge.mavlink.link import STATE_IDS, TELEMETRY_IDS
        assert seen["COMMAND_ACK"] == len(TELEMETRY_IDS) - len(STATE_IDS) and seen["LOCAL_POSITION_NED"] > 0, seen
        late = received(1.0)
        # and MISSION_CURRENT at 1 Hz: PX4's mission manager sends it on every link, no stream of its own
        assert set(late) <= {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "MISSION_CURRENT"}, late
        assert late["MISSION_CURRENT"] <= 2, late
        assert 40 <= late["LOCAL_POSITION_NED"] <= 60, late  # its 50 Hz stream, disarmed in HOLD
        tel = link.telemetry
        hover = 1.0 / 2.5
        link.keepalive = lambda: link.send_attitude_target(0, (0.0, tel.att_rad[1], 0.0), hover)
        with pytest.raises(CommandRefused) as refused:  # too short a stream: refused, for now (the agent asks again)
            link.set_offboard()
        assert refused.value.result == M.MAV_RESULT_TEMPORARILY_REJECTED and refused.value.command == 176
        deadline = time.monotonic() + 1.2  # PX4 wants a second of setpoints before OFFBOARD
        while time.monotonic() < deadline:
            link.keepalive()
            time.sleep(0.02)
            link.drain()
        link.set_offboard()
        link.arm()
        stamps = []
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline:
            link.keepalive()
            msg = link.poll(0.004)
            if msg is not None and msg.get_type() == "LOCAL_POSITION_NED":
                stamps.append(msg.time_boot_ms)
        link.keepalive = None
    finally:
        link.close()
    assert len(stamps) > 0.5 * 250 * 0.8, len(stamps)  # a push each 4 ms outer period
    assert len(stamps) == len(set(stamps)), sorted(stamps)  # and no stream copy of a pushed state


def test_an_agent_refused_offboard_without_a_fresh_setpoint_streams_on_and_asks_again(autopilot, caplog):
    """Real time: an agent that asks for OFFBOARD before any setpoint reached its autopilot is
    refused "temporarily" (PX4's rule: no setpoint younger than COM_OF_LOSS_T); it keeps the
    stream going and asks again until the autopilot takes it (bridge/nodes/engagement.py),
    against the real autopilot process."""
    from bridge.mavlink.offboard import OffboardLink
    from bridge.nodes.agent_options import AgentOptions
    from bridge.nodes.engagement import Engagement

    ap = autopilot()
    link = OffboardLink(int(ap.ports["offboard_port"]), ap.sysid - 1).open()
    try:
        link.wait_heartbeat(5.0)
        link.wait_telemetry(None, 5.0)
        yaw = link.telemetry.att_rad[1]
        link.keepalive = lambda: link.send_attitude_target(0, (0.0, yaw, 0.0), 1.0 / 2.5)
        with caplog.at_level("WARNING", logger="formation.agent"):
            Engagement(link, ap.sysid - 1, AgentOptions(lockstep=False, duration_s=1.0), reengage=True,
                       hover_norm=1.0 / 2.5).request_offboard_streaming()
        hb = link.heartbeat
        deadline = time.monotonic() + 2.0
        while hb.custom_mode != PX4_OFFBOARD and time.monotonic() < deadline:
            link.keepalive()
            link.poll(0.02)
            hb = link.heartbeat
    finally:
        link.close()
    assert hb.custom_mode == PX4_OFFBOARD
    assert any("OFFBOARD not yet accepted" in r.getMessage() for r in caplog.records), caplog.text
