"""The fast MAVLink 2 frames of the lockstep hot path (bridge/mavlink/frames.py) against
pymavlink: the same bytes out, the same messages in, and everything it does not handle
(signed, corrupted, other messages, truncated) left to pymavlink's parser as before."""
from __future__ import annotations

import socket

from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink import frames as F
from bridge.mavlink.link import PEER_FIXED, Link, Tlog
from bridge.mavlink.offboard import OffboardLink
from bridge.mavlink.signing import signing_timestamp_now
from mavlink_samples import pymavlink_parse, same_message

M = mavlink


def test_a_datagram_of_two_packets_parses_to_both_on_both_ends():
    enc = M.MAVLink(None, srcSystem=2, srcComponent=1)
    pos = bytes(enc.local_position_ned_encode(12, 1.0, 2.0, -5.0, 0.5, 0.0, 0.0).pack(enc))
    enc.seq += 1
    att = bytes(enc.attitude_quaternion_encode(12, 1.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, [0.0] * 4).pack(enc))
    data = pos + att
    ours = F.parse_datagram(data)
    assert [m.get_type() for m in ours] == ["LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"]
    for a, b in zip(ours, pymavlink_parse(data)):
        same_message(a, b)
    link = _link()
    try:
        assert [m.get_type() for m in link.parse(data)] == ["LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"]
    finally:
        link.sock.close()
    agent = OffboardLink(0, 1, autopilot=("127.0.0.1", 9)).open()
    try:
        for m in agent._parse(data):
            agent._handle(m)
        assert agent.telemetry.time_boot_ms == 12 and agent.telemetry.p_enu_m == (2.0, 1.0, 5.0)
        assert agent.telemetry.v_enu_mps == (0.0, 0.5, 0.0)
    finally:
        agent.close()


def _receiver() -> socket.socket:
    """A UDP socket on a free loopback port, to receive what a link sends."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    return rx


def _link(signing_key: bytes | None = None, tlog: Tlog | None = None, remote=None) -> Link:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    return Link("offboard", sock, remote or ("127.0.0.1", 9), 2, 0, tlog, signing_key, peer_rule=PEER_FIXED)


def test_signed_corrupted_foreign_and_truncated_datagrams_go_to_pymavlink_as_before():
    enc = M.MAVLink(None, srcSystem=2, srcComponent=191)
    setpoint = bytes(enc.set_attitude_target_encode(0, 2, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5).pack(enc))
    signer = M.MAVLink(None, srcSystem=2, srcComponent=191)
    signer.signing.secret_key, signer.signing.sign_outgoing = bytes(32), True
    signer.signing.timestamp = signing_timestamp_now()
    signed = bytes(signer.set_attitude_target_encode(0, 2, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5).pack(signer))
    bad_crc = setpoint[:-1] + bytes([setpoint[-1] ^ 0xFF])
    flipped = setpoint[:14] + bytes([setpoint[14] ^ 0x01]) + setpoint[15:]
    statustext = bytes(enc.statustext_encode(4, b"hello").pack(enc))
    v1 = M.MAVLink(None, srcSystem=2, srcComponent=191)
    cases = {"signed": signed, "bad crc": bad_crc, "flipped bit": flipped, "statustext": statustext,
             "truncated": setpoint[:-3], "garbage": b"\x01\x02\x03", "good then bad": setpoint + bad_crc,
             "v1": bytes(v1.set_attitude_target_encode(0, 2, 1, 7, [1.0, 0, 0, 0], 0, 0, 0, 0.5).pack(v1, force_mavlink1=True)),
             "empty": b""}
    link = _link(signing_key=bytes(32))
    try:
        for name, data in cases.items():
            assert F.parse_datagram(data) is None, name
            got, expected = link.parse(data), pymavlink_parse(data)
            if name == "truncated":
                assert got == ["TRUNCATED"], got
                continue
            assert [str(m) for m in got] == [str(m) for m in expected], name
        types = {name: [m.get_type() for m in link.parse(data)] for name, data in cases.items() if name != "truncated"}
        assert types["signed"] == ["SET_ATTITUDE_TARGET"] and link.check_signature(link.parse(signed)[0]) is None
        assert types["bad crc"] == types["flipped bit"] == ["BAD_DATA"]
        assert types["good then bad"] == ["SET_ATTITUDE_TARGET", "BAD_DATA"]
        assert types["statustext"] == ["STATUSTEXT"] and link.parse(statustext)[0].text == "hello"
        assert link.check_signature(link.parse(setpoint)[0]) == "unsigned"  # fast-parsed, still refused
    finally:
        link.sock.close()


def test_the_lockstep_reply_is_one_datagram_of_pymavlinks_packets_each_in_the_tlog(tmp_path):
    rx = _receiver()
    tlog = Tlog(str(tmp_path / "t.tlog"))
    link = _link(tlog=tlog, remote=rx.getsockname())
    ref = M.MAVLink(None, srcSystem=2, srcComponent=1)
    try:
        for seq0 in (0, 254, 255):  # the sequence wraps inside a reply
            link.mav.seq = ref.seq = seq0
            pos = (40, 1.0, 2.0, 0.0, 0.0, -0.25, 0.0)
            att = (40, 0.5, 0.5, 0.5, 0.5, 0.0, 0.0, 0.0)
            link.send_payloads(((32, F.local_position_ned_payload(*pos)), (31, F.attitude_quaternion_payload(*att))))
            data, _ = rx.recvfrom(65535)
            expected = bytes(ref.local_position_ned_encode(*pos).pack(ref))
            ref.seq = (ref.seq + 1) % 256
            expected += bytes(ref.attitude_quaternion_encode(*att, [0.0] * 4).pack(ref))
            ref.seq = (ref.seq + 1) % 256
            assert data == expected
            assert link.mav.seq == ref.seq == (seq0 + 2) % 256
        tlog.close()
        raw, packets = (tmp_path / "t.tlog").read_bytes(), []
        while raw:
            n = 12 + raw[9]
            packets.append(raw[8:8 + n])
            raw = raw[8 + n:]
        assert len(packets) == 6 and [p[7] for p in packets] == [32, 31] * 3
    finally:
        link.sock.close()
        rx.close()


def test_a_signed_link_sends_the_reply_in_one_datagram_through_pymavlink():
    rx = _receiver()
    key = bytes(range(32))
    link = _link(signing_key=key, remote=rx.getsockname())
    try:
        assert not link.fast_encode
        link.send_many([link.mav.local_position_ned_encode(4, 1, 2, 3, 0, 0, 0),
                        link.mav.attitude_quaternion_encode(4, 1, 0, 0, 0, 0, 0, 0, [0.0] * 4)])
        data, _ = rx.recvfrom(65535)
        msgs = pymavlink_parse(data)
        assert [m.get_type() for m in msgs] == ["LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"]
        assert [m.get_seq() for m in msgs] == [0, 1]
        assert F.parse_datagram(data) is None  # signed: never the fast path
        checker = _link(signing_key=key)
        try:
            assert [checker.check_signature(m) for m in msgs] == [None, None]
        finally:
            checker.sock.close()
    finally:
        link.sock.close()
        rx.close()


def test_the_agents_fast_setpoint_and_tick_are_pymavlinks_bytes():
    rx = _receiver()
    agent = OffboardLink(0, 1, autopilot=rx.getsockname()).open()
    ref = M.MAVLink(None, srcSystem=2, srcComponent=191)
    try:
        agent.mav.seq = ref.seq = 255
        agent.send_attitude_target(8, (0.1, 0.2, -0.3), 0.61)
        agent.send_tick(12)
        data1, data2 = rx.recvfrom(65535)[0], rx.recvfrom(65535)[0]
        from agents.frames import quaternion_ned_frd_from_euler
        q = [float(c) for c in quaternion_ned_frd_from_euler((0.1, 0.2, -0.3))]
        assert data1 == bytes(ref.set_attitude_target_encode(8, 2, 1, 7, q, 0.0, 0.0, 0.0, 0.61).pack(ref))
        ref.seq = 0
        assert data2 == bytes(ref.command_long_encode(2, 1, M.MAV_CMD_USER_1, 0, 12.0, 0, 0, 0, 0, 0, 0).pack(ref))
        assert agent.mav.seq == 1
    finally:
        agent.close()
        rx.close()
