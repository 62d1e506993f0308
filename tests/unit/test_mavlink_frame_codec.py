"""The fast MAVLink 2 frames of the lockstep hot path (bridge/mavlink/frames.py) against
pymavlink, without a socket: the same bytes out, the same messages in."""
from __future__ import annotations

import random
import struct

from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink import frames as F
from mavlink_samples import pymavlink_parse, same_message

M = mavlink


def _f32(rng: random.Random) -> float:
    """A float32 value: often 0 (trailing-zero truncation), else of any magnitude and sign."""
    r = rng.random()
    if r < 0.3:
        return 0.0
    if r < 0.35:
        return -0.0
    return struct.unpack("<f", struct.pack("<f", rng.uniform(-1, 1) * 10 ** rng.randint(-6, 6)))[0]


def _u(rng: random.Random, bits: int) -> int:
    return 0 if rng.random() < 0.3 else rng.randrange(1 << bits)


def _random_message(rng: random.Random):
    """(msg_id, pymavlink message, our full payload) of one random hot message."""
    kind = rng.randrange(4)
    if kind == 0:
        args = (_u(rng, 32), *(_f32(rng) for _ in range(6)))
        return M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLink_local_position_ned_message(*args), \
            F.local_position_ned_payload(*args)
    if kind == 1:
        args = (_u(rng, 32), *(_f32(rng) for _ in range(7)))
        offset = [_f32(rng) for _ in range(4)] if rng.random() < 0.3 else [0.0] * 4
        return M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, M.MAVLink_attitude_quaternion_message(*args, offset), \
            F.attitude_quaternion_payload(*args, offset)
    if kind == 2:
        args = (_u(rng, 32), _u(rng, 8), _u(rng, 8), _u(rng, 8), [_f32(rng) for _ in range(4)],
                *(_f32(rng) for _ in range(4)))
        return M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, M.MAVLink_set_attitude_target_message(*args), \
            F.set_attitude_target_payload(*args)
    args = (_u(rng, 8), _u(rng, 8), _u(rng, 16), _u(rng, 8), *(_f32(rng) for _ in range(7)))
    return M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLink_command_long_message(*args), F.command_long_payload(*args)


def test_fast_frames_are_pymavlinks_bytes_and_parse_to_pymavlinks_messages():
    rng = random.Random(7)
    for _ in range(2000):
        msg_id, msg, payload = _random_message(rng)
        seq, sys_id, comp_id = rng.randrange(256), rng.randrange(1, 256), rng.randrange(256)
        enc = M.MAVLink(None, srcSystem=sys_id, srcComponent=comp_id)
        enc.seq = seq
        expected = bytes(msg.pack(enc))
        ours = F.frame(msg_id, payload, seq, sys_id, comp_id)
        assert ours == expected, msg
        (parsed,) = F.parse_datagram(ours)
        (theirs,) = pymavlink_parse(expected)
        same_message(parsed, theirs)


def test_a_heartbeat_and_a_command_ack_parse_as_pymavlink_parses_them():
    enc = M.MAVLink(None, srcSystem=3, srcComponent=1)
    for msg in (enc.heartbeat_encode(2, 12, 0x9d, 6 << 16, 4, 3), enc.heartbeat_encode(0, 0, 0, 0, 0, 0),
                enc.command_ack_encode(31010, 0, 0, 0, 3, 191)):
        data = bytes(msg.pack(enc))
        enc.seq += 1
        (ours,) = F.parse_datagram(data)
        (theirs,) = pymavlink_parse(data)
        same_message(ours, theirs)
