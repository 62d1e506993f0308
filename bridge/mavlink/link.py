"""One MAVLink 2 link of a simulated autopilot: a UDP socket, its peer, its encoder and parser,
MAVLink 2 signing, and the tlog every packet is written to.

A link's peer (``remote``) is where it sends. Who may change it is the link's peer rule
(docs/design/security.md: nothing re-targets a link on an unsigned or foreign packet):
- ``PEER_FIXED`` (the offboard link without signing): the configured agent only; datagrams from
  any other address are dropped unread (``may_come_from``);
- ``PEER_FIRST_SIGNED`` (the offboard link with signing): the configured agent until the first
  correctly signed packet, then the sender of that packet, for good;
- ``PEER_LATEST_SIGNED`` (a ground-station link with signing): the sender of the newest correctly
  signed packet (a keyed ground station may move); unsigned packets never re-target it;
- ``PEER_LATEST`` (a ground-station link without signing): whoever talked last, as PX4 does (a
  ground-station link never drives the lockstep, and without signing nothing is authenticated).
Signing (optional, a 32-byte key): when on, every outgoing packet is signed, and every incoming
one is checked by bridge/mavlink/signing.py (``check_signature``); the node decides which
messages need a good signature.

The hot path (the lockstep exchange) skips pymavlink where it can, byte for byte the same on
the wire (bridge/mavlink/frames.py): an unsigned link packs its hot messages itself
(``send_payloads``), and ``parse`` decodes a datagram of unsigned hot messages itself; anything
else (signed packets, other messages, anything malformed) goes through pymavlink as before.
Several packets may share one datagram (``send_payloads``, ``send_many``: MAVLink over UDP
allows it, the parser loops over a datagram); the tlog still gets each packet.
"""
from __future__ import annotations

import socket
import struct
import time

from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink.frames import count_sent, next_frame, parse_whole_datagram
from bridge.mavlink.signing import (UNSIGNED, SignatureCheck,
                                    signing_timestamp_now)

COMP_ID = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1
LOOPBACK = "127.0.0.1"  # where a vehicle's links listen, and its agent
PEER_FIXED, PEER_FIRST_SIGNED, PEER_LATEST_SIGNED, PEER_LATEST = "fixed", "first signed", "latest signed", "latest"
# MAV_CMD_USER_1 as the lockstep clock: advance one outer period with no setpoint (param1: the
# time_boot_ms the autopilot is at), answered as a setpoint is (bridge/nodes/autopilot.py).
LOCKSTEP_TICK = mavlink.MAV_CMD_USER_1

# The messages an autopilot streams (bridge/mavlink/telemetry.py sets their rates).
TELEMETRY_IDS = {
    "ATTITUDE": mavlink.MAVLINK_MSG_ID_ATTITUDE,
    "ATTITUDE_QUATERNION": mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    "LOCAL_POSITION_NED": mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "GLOBAL_POSITION_INT": mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "GPS_RAW_INT": mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
    "SYS_STATUS": mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    "EXTENDED_SYS_STATE": mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "HOME_POSITION": mavlink.MAVLINK_MSG_ID_HOME_POSITION,
    "SYSTEM_TIME": mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
    "ATTITUDE_TARGET": mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    "POSITION_TARGET_LOCAL_NED": mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    "POSITION_TARGET_GLOBAL_INT": mavlink.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT,
}
# The state as one datagram carries it (the lockstep reply, the real-time push in OFFBOARD):
# all an offboard program needs of the streams.
STATE_IDS = (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)


_TLOG_STAMP = struct.Struct(">Q")


class Tlog:
    """A telemetry log as pymavlink writes it: 8-byte big-endian wall time in us, then the packet."""

    def __init__(self, path: str) -> None:
        self._f = open(path, "wb")  # noqa: SIM115 - closed by close()

    def write(self, buf: bytes) -> None:
        if self._f is not None:
            self._f.write(_TLOG_STAMP.pack(int(time.time() * 1e6)) + buf)

    def write_many(self, bufs) -> None:
        """Several packets of one moment (one datagram): one clock read, one file write."""
        if self._f is not None:
            stamp = _TLOG_STAMP.pack(int(time.time() * 1e6))
            self._f.write(b"".join(stamp + buf for buf in bufs))

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


class _Writer:
    """The file object a link's MAVLink encoder writes to: one UDP datagram per packet."""

    def __init__(self, link: "Link") -> None:
        self._link = link

    def write(self, buf: bytes) -> None:
        self._link.send_bytes(bytes(buf))


def open_udp(host: str, local_port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((host, local_port))
    sock.setblocking(False)
    return sock


class Link:
    """One UDP socket, its peer, its MAVLink encoder (``mav``) and parser, and its counters.

    ``schedule`` is the link's telemetry schedule (bridge/mavlink/telemetry.py), set by whoever
    builds the link. ``peer_rule`` is one of the PEER_* rules (module docstring).
    """

    def __init__(self, name: str, sock: socket.socket, remote: tuple[str, int] | None, sys_id: int,
                 link_id: int, tlog: Tlog | None, signing_key: bytes | None, schedule=None,
                 peer_rule: str = PEER_LATEST) -> None:
        if peer_rule not in (PEER_FIXED, PEER_FIRST_SIGNED, PEER_LATEST_SIGNED, PEER_LATEST):
            raise ValueError(f"unknown peer rule {peer_rule!r}")
        if signing_key is None and peer_rule in (PEER_FIRST_SIGNED, PEER_LATEST_SIGNED):
            raise ValueError(f"peer rule {peer_rule!r} needs a signing key")
        self.name = name
        self.sock = sock
        self.remote = remote
        self.peer_rule = peer_rule
        self._signed_peer = False  # PEER_FIRST_SIGNED: the peer was set by a correctly signed packet
        self.tlog = tlog
        self.schedule = schedule
        self.mav = mavlink.MAVLink(_Writer(self), srcSystem=sys_id, srcComponent=COMP_ID)
        self.parser = mavlink.MAVLink(None, srcSystem=sys_id, srcComponent=COMP_ID)
        self.parser.robust_parsing = True  # the parser never checks signatures: check_signature does
        self._check = None
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.link_id = link_id
            self.mav.signing.timestamp = signing_timestamp_now()
            self.mav.signing.sign_outgoing = True
            self._check = SignatureCheck(signing_key)
        self.sent = 0
        self.send_errors = 0

    @property
    def signing(self) -> bool:
        return self._check is not None

    def check_signature(self, m) -> str | None:
        """None if ``m`` is correctly signed with this link's key and fresh, else why not
        (bridge/mavlink/signing.py: "unsigned", "bad signature", "replayed or old timestamp")."""
        if self._check is None:
            return UNSIGNED
        return self._check.check(m.get_msgbuf(), m.get_srcSystem(), m.get_srcComponent())

    def may_come_from(self, addr) -> bool:
        """Whether a datagram from ``addr`` is read at all (PEER_FIXED reads only its peer's)."""
        return self.peer_rule != PEER_FIXED or tuple(addr[:2]) == self.remote

    def take_peer(self, addr, signed: bool) -> bool:
        """Whether a message from ``addr`` (correctly signed or not) is for this link, moving
        the peer to ``addr`` where the link's rule allows it."""
        addr = (addr[0], addr[1])
        if signed and self.peer_rule == PEER_FIRST_SIGNED and not self._signed_peer:
            self.remote, self._signed_peer = addr, True
            return True
        if addr == self.remote:
            return True
        if self.peer_rule == PEER_LATEST or (signed and self.peer_rule == PEER_LATEST_SIGNED):
            self.remote = addr
            return True
        return False

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1]

    def send_bytes(self, buf: bytes) -> None:
        if self.remote is None:
            return
        try:
            self.sock.sendto(buf, self.remote)
            self.sent += 1
        except OSError:
            self.send_errors += 1  # e.g. nobody listening (ECONNREFUSED on localhost)
            return
        if self.tlog is not None:
            self.tlog.write(buf)

    def send(self, msg) -> None:
        self.mav.send(msg)

    def send_packets(self, bufs: list) -> None:
        """Whole packets, in one datagram; each goes to the tlog on its own."""
        if self.remote is None:
            return
        try:
            self.sock.sendto(bufs[0] if len(bufs) == 1 else b"".join(bufs), self.remote)
            self.sent += 1
        except OSError:
            self.send_errors += 1
            return
        if self.tlog is not None:
            self.tlog.write_many(bufs)

    def send_many(self, msgs: list) -> None:
        """pymavlink messages, in one datagram: what ``send`` would send for each (sequence
        numbers, signing), without a datagram each."""
        mav, bufs = self.mav, []
        for msg in msgs:
            buf = bytes(msg.pack(mav))
            bufs.append(buf)
            count_sent(mav, buf)
        self.send_packets(bufs)

    @property
    def fast_encode(self) -> bool:
        """Whether ``send_payloads`` may be used: the fast frames are unsigned."""
        return self._check is None

    def send_payloads(self, items) -> None:
        """Messages of bridge/mavlink/frames.py's FAST_IDS given as (msg_id, full payload), in one
        datagram, packed as pymavlink would (the encoder's sequence numbers go on). Unsigned
        links only (``fast_encode``): why it exists is the lockstep reply's CPU."""
        self.send_packets([next_frame(self.mav, msg_id, payload) for msg_id, payload in items])

    def parse(self, data: bytes) -> list:
        """All messages of one datagram; the parser is reset so datagrams never mix.
        A datagram that is not MAVLink gives [None]; bytes left over that never made a whole
        packet add "TRUNCATED"."""
        parsed = parse_whole_datagram(self.parser, data)
        if parsed is None:
            return [None]
        msgs, truncated = parsed
        return msgs + ["TRUNCATED"] if truncated else msgs
