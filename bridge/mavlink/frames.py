"""MAVLink 2 frames of the few messages on the lockstep hot path, packed and unpacked without
pymavlink's per-character parser and per-message objects on the way out. Pure: no I/O.

Why: in lockstep every outer step of every vehicle is one SET_ATTITUDE_TARGET one way and one
LOCAL_POSITION_NED + ATTITUDE_QUATERNION the other; pymavlink's encoder (a message object, a
header object, a CRC object per packet) and its parser (``parse_char`` once per packet plus one
more call, the header unpacked twice) are a large share of both processes' CPU on that path
(docs/results/autopilot.md).

What it does, byte for byte as pymavlink 2.4 does it:
- ``frame(msg_id, payload, seq, sys_id, comp_id)``: an unsigned MAVLink 2 packet (header,
  payload with its trailing zeros cut, keeping one byte, CRC-16/MCRF4XX with the message's
  crc_extra, computed by pymavlink's fastcrc-backed CRC); the ``*_payload`` helpers pack the
  hot messages' fields in wire order with precompiled ``struct.Struct``s (pymavlink's own).
- ``parse_datagram(data)``: every packet of a datagram made only of well-formed unsigned
  MAVLink 2 packets of the messages in FAST_IDS, as the pymavlink message objects its parser
  would make (same class, fields, header, msgbuf, crc), or None for anything else: signed
  packets, other messages, a bad CRC, a length that does not fit, MAVLink 1, garbage. The caller
  then parses the whole datagram with pymavlink as before, so rejections, signature checks and
  their STATUSTEXTs are exactly what they were.
"""
from __future__ import annotations

import operator
import struct

from pymavlink.dialects.v20 import common as mavlink

MAGIC_V2 = mavlink.PROTOCOL_MARKER_V2  # 253
HEADER_LEN = mavlink.HEADER_LEN_V2  # 10
SEQ_MASK = 0xFF  # the packet sequence number is one byte
_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, id low 16, id high 8
_HEADER_AFTER_MAGIC = struct.Struct("<BBBBBBHB")

if mavlink.mcrf4xx is not None:  # fastcrc: what pymavlink's x25crc uses when it is installed
    _mcrf4xx = mavlink.mcrf4xx

    def crc16(buf: bytes) -> int:
        """CRC-16/MCRF4XX of buf (MAVLink's x25 checksum), as pymavlink's x25crc computes it."""
        return _mcrf4xx(buf, 0xFFFF)
else:  # pragma: no cover - pymavlink's pure-Python CRC
    def crc16(buf: bytes) -> int:
        return mavlink.x25crc(buf).crc


# The messages with a fast path: the lockstep exchange (setpoint, tick and its ack, reply) and
# the heartbeat (mode checks). None has char[] fields (those need the string trimming of
# pymavlink's decode): STATUSTEXT and the rest go through pymavlink.
FAST_CLASSES = (mavlink.MAVLink_set_attitude_target_message, mavlink.MAVLink_local_position_ned_message,
                mavlink.MAVLink_attitude_quaternion_message, mavlink.MAVLink_heartbeat_message,
                mavlink.MAVLink_command_long_message, mavlink.MAVLink_command_ack_message)
FAST_IDS = frozenset(cls.id for cls in FAST_CLASSES)

_CRC_EXTRA = {cls.id: bytes((cls.crc_extra,)) for cls in FAST_CLASSES}
LOCAL_POSITION_NED = mavlink.MAVLink_local_position_ned_message.unpacker  # <Iffffff
ATTITUDE_QUATERNION = mavlink.MAVLink_attitude_quaternion_message.unpacker  # <Ifffffff4f
SET_ATTITUDE_TARGET = mavlink.MAVLink_set_attitude_target_message.unpacker  # <I4fffffBBB
COMMAND_LONG = mavlink.MAVLink_command_long_message.unpacker  # <fffffffHBBB
HEARTBEAT = mavlink.MAVLink_heartbeat_message.unpacker  # <IBBBBB


def frame(msg_id: int, payload: bytes, seq: int, sys_id: int, comp_id: int) -> bytes:
    """The unsigned MAVLink 2 packet of a message in FAST_IDS whose full payload (wire order) is
    ``payload``: pymavlink's ``MAVLink_message._pack`` without signing."""
    p = payload.rstrip(b"\x00") or payload[:1]  # MAVLink 2 drops trailing zeros, keeps one byte
    head = _HEADER.pack(MAGIC_V2, len(p), 0, 0, seq, sys_id, comp_id, msg_id & 0xFFFF, msg_id >> 16)
    body = head + p
    return body + crc16(body[1:] + _CRC_EXTRA[msg_id]).to_bytes(2, "little")


def next_frame(mav, msg_id: int, payload: bytes) -> bytes:
    """The unsigned packet pymavlink's encoder ``mav`` would send next for this payload, with
    the encoder's sequence number and counters moved on as its ``send`` moves them."""
    buf = frame(msg_id, payload, mav.seq, mav.srcSystem, mav.srcComponent)
    count_sent(mav, buf)
    return buf


def count_sent(mav, buf: bytes) -> None:
    """Move pymavlink's encoder ``mav`` on past the packet ``buf`` (its sequence number and
    counters), as its ``send`` does."""
    mav.seq = (mav.seq + 1) & SEQ_MASK
    mav.total_packets_sent += 1
    mav.total_bytes_sent += len(buf)


def local_position_ned_payload(time_boot_ms: int, x: float, y: float, z: float, vx: float, vy: float,
                               vz: float) -> bytes:
    """x, y, z relative to the vehicle's own local origin (GPS_GLOBAL_ORIGIN, PX4's EKF origin):
    the caller (bridge/mavlink/telemetry.py) applies the offset; packed as float32, as on the wire."""
    return LOCAL_POSITION_NED.pack(time_boot_ms, x, y, z, vx, vy, vz)


def attitude_quaternion_payload(time_boot_ms: int, q1: float, q2: float, q3: float, q4: float, rollspeed: float,
                                pitchspeed: float, yawspeed: float, repr_offset_q=(0.0, 0.0, 0.0, 0.0)) -> bytes:
    r = repr_offset_q
    return ATTITUDE_QUATERNION.pack(time_boot_ms, q1, q2, q3, q4, rollspeed, pitchspeed, yawspeed, r[0], r[1], r[2], r[3])


def set_attitude_target_payload(time_boot_ms: int, target_system: int, target_component: int, type_mask: int, q,
                                body_roll_rate: float, body_pitch_rate: float, body_yaw_rate: float,
                                thrust: float) -> bytes:
    """Arguments in the order of pymavlink's ``set_attitude_target_encode``."""
    return SET_ATTITUDE_TARGET.pack(time_boot_ms, q[0], q[1], q[2], q[3], body_roll_rate, body_pitch_rate,
                                    body_yaw_rate, thrust, target_system, target_component, type_mask)


def command_long_payload(target_system: int, target_component: int, command: int, confirmation: int, param1: float,
                         param2: float, param3: float, param4: float, param5: float, param6: float,
                         param7: float) -> bytes:
    """Arguments in the order of pymavlink's ``command_long_encode``."""
    return COMMAND_LONG.pack(param1, param2, param3, param4, param5, param6, param7, command, target_system,
                             target_component, confirmation)


class _Decoder:
    """How pymavlink's ``decode`` turns one message's wire tuple into its object, precomputed."""

    def __init__(self, cls) -> None:
        self.cls = cls
        self.unpacker = cls.unpacker
        self.size = cls.unpacker.size
        self.crc_extra = _CRC_EXTRA[cls.id]
        # field name -> index into the wire tuple (scalars), or a slice of it (arrays: a list)
        starts, pos = [], 0
        for length in cls.lengths:
            starts.append(pos)
            pos += length
        scalars, self.arrays = [], []
        for name, order in zip(cls.fieldnames, cls.orders):
            start, length = starts[order], cls.lengths[order]
            if length == 1:
                scalars.append((name, start))
            else:
                self.arrays.append((name, slice(start, start + length)))
        assert len(scalars) >= 2, cls.msgname  # itemgetter of one index gives no tuple
        self.scalar_names = tuple(name for name, _ in scalars)
        self.pick = operator.itemgetter(*(i for _, i in scalars))
        # what every decoded object of the class carries besides its fields
        self.constant = {"_fieldnames": cls.fieldnames, "_type": cls.msgname, "_signed": False, "_link_id": None,
                         "_instances": None, "_instance_field": cls.instance_field,
                         "_instance_offset": cls.instance_offset}

    def message(self, msgbuf: bytearray, payload: bytes, seq: int, sys_id: int, comp_id: int, crc: int,
                msg_id: int):
        t = self.unpacker.unpack(payload)
        fields = dict(zip(self.scalar_names, self.pick(t)))
        for name, part in self.arrays:
            fields[name] = list(t[part])
        header = _HEADER_NEW(_HEADER_CLASS)
        header.__dict__ = {"mlen": len(msgbuf) - HEADER_LEN - 2, "seq": seq, "srcSystem": sys_id,
                           "srcComponent": comp_id, "msgId": msg_id, "incompat_flags": 0, "compat_flags": 0}
        cls = self.cls
        m = cls.__new__(cls)  # the object pymavlink's decode builds, without re-running its checks
        fields.update(self.constant)
        fields["_header"], fields["_payload"], fields["_msgbuf"], fields["_crc"] = header, msgbuf[6:-2], msgbuf, crc
        m.__dict__ = fields
        return m


_HEADER_CLASS = mavlink.MAVLink_header
_HEADER_NEW = mavlink.MAVLink_header.__new__
_DECODERS = {cls.id: _Decoder(cls) for cls in FAST_CLASSES}
_ZEROS = bytes(max(d.size for d in _DECODERS.values()))


def parse_datagram(data: bytes) -> list | None:
    """The messages of a datagram of unsigned MAVLink 2 packets of FAST_IDS (in order), exactly
    as pymavlink's parser gives them; None if any part of it is anything else (the caller then
    hands the datagram to pymavlink)."""
    if type(data) is not bytes:
        data = bytes(data)
    out = []
    i, n = 0, len(data)
    unpack_header = _HEADER_AFTER_MAGIC.unpack_from
    while i < n:
        if data[i] != MAGIC_V2 or n - i < HEADER_LEN + 2:
            return None
        mlen, incompat, compat, seq, sys_id, comp_id, id_low, id_high = unpack_header(data, i + 1)
        if incompat or compat:  # signed, or flags pymavlink judges
            return None
        msg_id = id_low | (id_high << 16)
        dec = _DECODERS.get(msg_id)
        end = i + HEADER_LEN + mlen + 2
        if dec is None or end > n or mlen > dec.size:
            return None
        crc = data[end - 2] | (data[end - 1] << 8)
        if crc16(data[i + 1:end - 2] + dec.crc_extra) != crc:
            return None
        payload = data[i + HEADER_LEN:end - 2]
        if mlen < dec.size:
            payload += _ZEROS[:dec.size - mlen]  # MAVLink 2 trailing-zero truncation, undone
        out.append(dec.message(bytearray(data[i:end]), payload, seq, sys_id, comp_id, crc, msg_id))
        i = end
    return out if out else None


def parse_whole_datagram(parser, data: bytes) -> tuple[list, bool] | None:
    """Every message of one datagram, by parse_datagram, else by pymavlink's ``parser`` reset
    first (so datagrams never mix), and whether bytes were left that never made a whole packet;
    None if the parser raised (garbage must never escape)."""
    fast = parse_datagram(data)
    if fast is not None:
        return fast, False
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = mavlink.HEADER_LEN_V1 + 2
    parser.have_prefix_error = False
    try:
        return list(parser.parse_buffer(data) or []), parser.buf_len() > 0
    except Exception:  # noqa: BLE001
        return None
