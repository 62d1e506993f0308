"""The agent's UDP end of the offboard link: its own socket, pinned to one autopilot, that
drops and counts whatever is not that autopilot's (docs/design/security.md).

It accepts only its own autopilot, system id k + 1, component 1, from the address it was given
(``autopilot``, e.g. the launcher's 127.0.0.1:14580+k) or, without one, from the address of the
first such heartbeat (correctly signed, with signing on), and it sends only there. Its socket
is its own (no SO_REUSEADDR: no other process can bind the port beside it). With a signing key
every packet it sends is signed and every packet it accepts must be correctly signed and fresh
(bridge/mavlink/signing.py). Anything else (another address, other ids, unsigned, badly
signed, replayed, garbage) is dropped and counted in ``rejected`` by reason, and logged at most
once a second per reason; it never raises.
"""
from __future__ import annotations

import logging
import math
import select
import socket
import time
from collections import Counter, deque

from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink.frames import next_frame, parse_whole_datagram
from bridge.mavlink.signing import SignatureCheck, signing_timestamp_now

log = logging.getLogger("formation.link")
ONBOARD_COMPUTER_COMPID = 191
AUTOPILOT_COMPID = 1
SIGNING_LINK_ID = 0  # the agent's end of the offboard link
MAX_DATAGRAM_BYTES = 65535
DATAGRAMS_PER_RECEIVE = 256  # read at most this many datagrams a wake-up
WARN_INTERVAL_S = 1.0  # a reason's drops are logged at most this often


class LinkError(RuntimeError):
    """The autopilot did not answer, or refused a command; the message says which."""


class _Writer:
    """What the encoder writes to: one datagram per packet, to the pinned autopilot only."""

    def __init__(self, link: "OffboardEndpoint") -> None:
        self._link = link

    def write(self, buf: bytes) -> None:
        self._link._send_bytes(bytes(buf))


class OffboardEndpoint:
    """The socket, the pinning and the checks of one agent's end. The constructor opens
    nothing; call ``open()``. ``_next_message`` gives what passed, one message at a time.

    port: the UDP port to listen on (14540 + k); vehicle_label: k, the autopilot is system
    k + 1, component 1; host: the address to listen on; autopilot: (host, port) of the
    autopilot's end, or None to pin the first heartbeat's sender; signing_key: 32 bytes, or
    None for an unsigned link; impairment: the emulated network on what this end receives
    (bridge/mavlink/link_emulation.py), or None.
    """

    def __init__(self, port: int, vehicle_label: int, host: str = "127.0.0.1",
                 autopilot: tuple[str, int] | None = None, signing_key: bytes | None = None,
                 impairment=None) -> None:
        self.port = port
        self.label = vehicle_label
        self.sysid = vehicle_label + 1
        self.host = host
        self.peer = None if autopilot is None else (autopilot[0], int(autopilot[1]))
        self._configured_peer = self.peer is not None
        self._key = signing_key
        self._check = SignatureCheck(signing_key) if signing_key is not None else None
        self.sock = None
        self.mav = None
        self._parser = None
        self._pending: deque = deque()
        self.rejected: Counter[str] = Counter()
        self._last_warned: dict[str, float] = {}
        self.impairment = impairment

    def open(self):
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((self.host, self.port))
        except OSError as exc:
            sock.close()
            raise LinkError(f"vehicle {self.label}: cannot listen on udp {self.host}:{self.port}: {exc}") from None
        sock.setblocking(False)
        self.sock = sock
        self.mav = mavlink.MAVLink(_Writer(self), srcSystem=self.sysid, srcComponent=ONBOARD_COMPUTER_COMPID)
        self._parser = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=ONBOARD_COMPUTER_COMPID)
        self._parser.robust_parsing = True
        if self._key is not None:
            self.mav.signing.secret_key = self._key
            self.mav.signing.link_id = SIGNING_LINK_ID
            self.mav.signing.timestamp = signing_timestamp_now()
            self.mav.signing.sign_outgoing = True
        return self

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None
        if self.rejected:
            log.info("vehicle %d: offboard link dropped %s", self.label, dict(self.rejected))

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def signing(self) -> bool:
        return self._check is not None

    # -- sending -----------------------------------------------------------------------------
    def _send_bytes(self, buf: bytes) -> None:
        if self.peer is None or self.sock is None:
            self._reject("no autopilot yet", "a packet was sent before the autopilot's first heartbeat")
            return
        try:
            self.sock.sendto(buf, self.peer)
        except OSError as exc:  # e.g. the autopilot's port closed (ICMP unreachable)
            self._reject("send error", str(exc))

    def _send_fast(self, msg_id: int, payload: bytes) -> None:
        """An unsigned packet of bridge/mavlink/frames.py's FAST_IDS, as the encoder would send
        it (its sequence numbers go on), without building pymavlink's message objects: the
        setpoint of every lockstep step."""
        self._send_bytes(next_frame(self.mav, msg_id, payload))

    def _reject(self, reason: str, detail: str) -> None:
        """Count a dropped packet by reason; log it at most once a WARN_INTERVAL_S per reason."""
        self.rejected[reason] += 1
        now = time.monotonic()
        if now - self._last_warned.get(reason, -math.inf) >= WARN_INTERVAL_S:
            self._last_warned[reason] = now
            log.warning("vehicle %d: offboard link dropped a packet (%s): %s (total %d)",
                        self.label, reason, detail, self.rejected[reason])

    # -- receiving ---------------------------------------------------------------------------
    def _parse(self, data: bytes) -> list:
        """The messages of a datagram; None for garbage, and for bytes left over."""
        parsed = parse_whole_datagram(self._parser, data)
        if parsed is None:
            return [None]
        msgs, truncated = parsed
        return msgs + [None] if truncated else msgs

    def _accept(self, msg, addr) -> bool:
        """Whether a message parsed from a datagram of ``addr`` is our autopilot's (and pin it)."""
        if msg is None or msg.get_type() == "BAD_DATA":
            self._reject("garbage", f"from {addr[0]}:{addr[1]}")
            return False
        if self.peer is not None and addr != self.peer:
            self._reject("foreign address", f"{msg.get_type()} from {addr[0]}:{addr[1]} (autopilot {self.peer})")
            return False
        if msg.get_srcSystem() != self.sysid or msg.get_srcComponent() != AUTOPILOT_COMPID:
            self._reject("foreign ids", f"{msg.get_type()} from {msg.get_srcSystem()}/{msg.get_srcComponent()} "
                                        f"(autopilot {self.sysid}/{AUTOPILOT_COMPID})")
            return False
        if self._check is not None:
            problem = self._check.check(msg.get_msgbuf(), msg.get_srcSystem(), msg.get_srcComponent())
            if problem is not None:
                self._reject(problem, f"{msg.get_type()} from {addr[0]}:{addr[1]}")
                return False
        if self.peer is None:
            if msg.get_type() != "HEARTBEAT":
                self._reject("before heartbeat", f"{msg.get_type()} from {addr[0]}:{addr[1]}")
                return False
            self.peer = addr
            log.info("vehicle %d: offboard link pinned to the autopilot at %s:%d", self.label, *addr)
        return True

    def _receive(self, timeout_s: float) -> None:
        """Read the datagrams waiting (after waiting up to timeout_s for one) up to the first
        that gives a message; queue what passes."""
        try:
            ready, _, _ = select.select([self.sock], [], [], max(timeout_s, 0.0))
        except InterruptedError:
            return
        if not ready:
            return
        for _ in range(DATAGRAMS_PER_RECEIVE):
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # an ICMP error reported on this socket
                continue
            addr = (addr[0], addr[1])
            for msg in self._parse(data):
                if self._accept(msg, addr):
                    self._pending.extend(self.impairment.push(msg) if self.impairment is not None else (msg,))
            if self._pending:  # what the caller waits for: the next poll reads on (after a select),
                return  # which spares the lockstep step a recvfrom that would only raise EAGAIN

    def _next_message(self, timeout_s: float):
        """The next message that passed (waiting up to timeout_s; <= 0: without blocking), or
        None. With an emulated network, what it delivers by now comes first."""
        imp = self.impairment
        if imp is not None:
            self._pending.extend(imp.due())
            due_in = imp.next_due_in_s()
            if due_in is not None:
                timeout_s = min(timeout_s, due_in)
        if not self._pending:
            deadline = time.monotonic() + max(timeout_s, 0.0)
            self._receive(timeout_s)
            while not self._pending and (left := deadline - time.monotonic()) > 0:
                self._receive(left)  # a wake-up by a dropped datagram does not end the wait
        if not self._pending:
            return None
        return self._pending.popleft()
