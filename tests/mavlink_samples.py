"""MAVLink test helpers shared by tests/unit and tests/integration: pymavlink's parse of a
datagram, a field-by-field comparison of two parsed messages, signed setpoints and commands, a
wire quaternion, and PX4 custom modes as a heartbeat carries them."""
from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink.signing import signing_timestamp_now

M = mavlink


def pymavlink_parse(data: bytes) -> list:
    p = M.MAVLink(None)
    p.robust_parsing = True
    return list(p.parse_buffer(data) or [])


def same_message(ours, theirs) -> None:
    assert type(ours) is type(theirs)
    assert ours == theirs  # type, crc, seq, ids, every field
    assert ours.__dict__.keys() == theirs.__dict__.keys()
    for key, value in theirs.__dict__.items():
        if key == "_header":
            assert ours._header.__dict__ == value.__dict__
        else:
            assert ours.__dict__[key] == value and type(ours.__dict__[key]) is type(value), key
    assert ours.get_type() == theirs.get_type() and ours.get_msgId() == theirs.get_msgId()
    assert (ours.get_srcSystem(), ours.get_srcComponent(), ours.get_seq()) == \
        (theirs.get_srcSystem(), theirs.get_srcComponent(), theirs.get_seq())


KEY = bytes(range(32))  # a signing key
HOVER = 0.4  # a hover thrust, normalised


def signed_encoder(key: bytes, sys_id: int = 2, comp: int = 191, link_id: int = 0, timestamp: int | None = None):
    enc = mavlink.MAVLink(None, srcSystem=sys_id, srcComponent=comp)
    enc.signing.secret_key, enc.signing.sign_outgoing, enc.signing.link_id = key, True, link_id
    enc.signing.timestamp = signing_timestamp_now() if timestamp is None else timestamp
    return enc


def setpoint_bytes(enc, t_ms: int = 0, sysid: int = 2, thrust: float = HOVER) -> bytes:
    return bytes(enc.set_attitude_target_encode(t_ms, sysid, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, thrust).pack(enc))


def arm_bytes(enc, sysid: int = 2) -> bytes:
    return bytes(enc.command_long_encode(sysid, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(enc))


def q_from_rpy(roll, pitch, yaw):
    """Wire quaternion (w, x, y, z) NED->FRD from roll/pitch/yaw (ZYX), standard aerospace."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


PX4_HOLD = (4 << 16) | (3 << 24)
PX4_LAND = (4 << 16) | (6 << 24)
PX4_OFFBOARD = 6 << 16
