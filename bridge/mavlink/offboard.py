"""The agent's side of MAVLink: an offboard client of one autopilot, as an offboard program
talks to a PX4 SITL instance.

Listens on 127.0.0.1:PORT (PX4's offboard API port is 14540 + k), waits for the vehicle's
heartbeat, sends commands with acknowledgement and retries, SET_ATTITUDE_TARGET setpoints,
and decodes telemetry to the paper's frames (agents/frames.py). Speaks as the vehicle's
onboard computer: system id k + 1, component 191. Implements the agent side of the lockstep
handshake written down in bridge/nodes/autopilot.py.

The link is pinned (DESIGN.md "Security"): it accepts only its own autopilot, system id k + 1,
component 1, from the address it was given (``autopilot``, e.g. the launcher's 127.0.0.1:14580+k)
or, without one, from the address of the first such heartbeat (correctly signed, with signing
on), and it sends only there. Its socket is its own (no SO_REUSEADDR: no other process can bind
the port beside it). With a signing key every packet it sends is signed and every packet it
accepts must be correctly signed and fresh (bridge/mavlink/signing.py). Anything else (another
address, other ids, unsigned, badly signed, replayed, garbage) is dropped and counted in
``rejected`` by reason, and logged at most once a second per reason; it never raises.
"""
from __future__ import annotations

import logging
import math
import select
import socket
import time
from collections import Counter, deque
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from agents.frames import euler_from_quaternion_ned_frd_xyz, ned_from_enu_xyz, quaternion_ned_frd_from_euler_wxyz
from bridge.mavlink.frames import command_long_payload, next_frame, parse_datagram, set_attitude_target_payload
from bridge.mavlink.link import LOCKSTEP_TICK, STATE_IDS, TELEMETRY_IDS
from bridge.mavlink.signing import SignatureCheck, signing_timestamp_now

log = logging.getLogger("formation.link")
ONBOARD_COMPUTER_COMPID = 191
AUTOPILOT_COMPID = 1
PX4_MAIN_MODE_OFFBOARD = 6
TYPEMASK_IGNORE_BODY_RATES = 0b0000_0111
SIGNING_LINK_ID = 0  # the agent's end of the offboard link


# The largest telemetry values accepted (m, m/s): beyond them a packet is garbage, not a vehicle.
POSITION_MAX_M = 1e7
VELOCITY_MAX_MPS = 1e4


class LinkError(RuntimeError):
    """The autopilot did not answer, or refused a command; the message says which."""


class CommandRefused(LinkError):
    """The autopilot answered a command with a result other than MAV_RESULT_ACCEPTED."""

    def __init__(self, message: str, command: int, result: int) -> None:
        super().__init__(message)
        self.command, self.result = command, result


def telemetry_problem(pos, att) -> str | None:
    """Why a LOCAL_POSITION_NED + ATTITUDE_QUATERNION pair cannot be a vehicle's state (None if
    it can): non-finite or absurd values, a quaternion far from unit length."""
    values = (pos.x, pos.y, pos.z, pos.vx, pos.vy, pos.vz, att.q1, att.q2, att.q3, att.q4)
    if not all(math.isfinite(v) for v in values):
        return "non-finite telemetry"
    if max(abs(pos.x), abs(pos.y), abs(pos.z)) > POSITION_MAX_M:
        return "position out of range"
    if max(abs(pos.vx), abs(pos.vy), abs(pos.vz)) > VELOCITY_MAX_MPS:
        return "velocity out of range"
    norm = math.sqrt(att.q1 ** 2 + att.q2 ** 2 + att.q3 ** 2 + att.q4 ** 2)
    if abs(norm - 1.0) > 1e-2:
        return "zero quaternion" if norm < 1e-6 else "non-unit quaternion"
    return None


@dataclass(frozen=True)
class Telemetry:
    """One snapshot in the paper's frames, stamped with the autopilot's sim time."""

    time_boot_ms: int
    p_enu_m: tuple[float, float, float]
    v_enu_mps: tuple[float, float, float]
    att_rad: tuple[float, float, float]  # (theta, psi, phi), theta in [-pi/2, pi/2]


class _Writer:
    """What the encoder writes to: one datagram per packet, to the pinned autopilot only."""

    def __init__(self, link: "OffboardLink") -> None:
        self._link = link

    def write(self, buf: bytes) -> None:
        self._link._send_bytes(bytes(buf))


class OffboardLink:
    """One agent's link to its autopilot. The constructor opens nothing; call ``open()``.

    Parameters
    ----------
    port : the UDP port to listen on (14540 + k).
    vehicle_label : k; the autopilot is system k + 1, component 1.
    host : the address to listen on.
    autopilot : (host, port) of the autopilot's end of the link, or None to pin the first
        heartbeat's sender.
    signing_key : 32 bytes, or None for an unsigned link.
    impairment : the emulated network on what this end receives (bridge/mavlink/link_emulation.py), or None.
    exact_pairing : make telemetry only of a LOCAL_POSITION_NED and an ATTITUDE_QUATERNION of the
        same stamp (lockstep: a lost position must not pair the step's attitude with the last
        step's position); else the attitude pairs with the latest position.
    """

    def __init__(self, port: int, vehicle_label: int, host: str = "127.0.0.1",
                 autopilot: tuple[str, int] | None = None, signing_key: bytes | None = None,
                 impairment=None, exact_pairing: bool = False) -> None:
        self.port = port
        self.exact_pairing = exact_pairing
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
        self.resent = 0  # lockstep setpoints (or ticks) sent again after a lost datagram
        self._pos = None  # last LOCAL_POSITION_NED
        self._pos_by_stamp: dict[int, object] = {}
        self.telemetry: Telemetry | None = None
        self.heartbeat = None
        self.statustext: list[str] = []
        self.keepalive = None  # called while waiting for a command's ack (see command())

    def open(self) -> "OffboardLink":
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

    def __enter__(self) -> "OffboardLink":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def signing(self) -> bool:
        return self._check is not None

    # -- the wire ----------------------------------------------------------------------------
    def _send_bytes(self, buf: bytes) -> None:
        if self.peer is None or self.sock is None:
            self._reject("no autopilot yet", "a packet was sent before the autopilot's first heartbeat")
            return
        try:
            self.sock.sendto(buf, self.peer)
        except OSError as exc:  # e.g. the autopilot's port closed (ICMP unreachable)
            self._reject("send error", str(exc))

    def _reject(self, reason: str, detail: str) -> None:
        """Count a dropped packet by reason; log it at most once a second per reason."""
        self.rejected[reason] += 1
        now = time.monotonic()
        if now - self._last_warned.get(reason, -math.inf) >= 1.0:
            self._last_warned[reason] = now
            log.warning("vehicle %d: offboard link dropped a packet (%s): %s (total %d)",
                        self.label, reason, detail, self.rejected[reason])

    def _send_fast(self, msg_id: int, payload: bytes) -> None:
        """An unsigned packet of bridge/mavlink/frames.py's FAST_IDS, as the encoder would send
        it (its sequence numbers go on), without building pymavlink's message objects: the
        setpoint of every lockstep step."""
        self._send_bytes(next_frame(self.mav, msg_id, payload))

    def _parse(self, data: bytes) -> list:
        fast = parse_datagram(data)  # a datagram of unsigned, well-formed hot messages; else pymavlink's parser
        if fast is not None:
            return fast
        p = self._parser
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = mavlink.HEADER_LEN_V1 + 2
        p.have_prefix_error = False
        try:
            msgs = list(p.parse_buffer(data) or [])
            truncated = p.buf_len() > 0  # bytes that never made a whole packet
        except Exception:  # noqa: BLE001 - garbage must never escape
            return [None]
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
        for _ in range(256):
            try:
                data, addr = self.sock.recvfrom(65535)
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

    # -- receiving ---------------------------------------------------------------------------
    def _handle(self, msg) -> None:
        t = msg.get_type()
        if t == "HEARTBEAT":
            self.heartbeat = msg
        elif t == "LOCAL_POSITION_NED":
            self._pos = msg
            self._pos_by_stamp[msg.time_boot_ms] = msg
            if len(self._pos_by_stamp) > 8:
                self._pos_by_stamp.pop(next(iter(self._pos_by_stamp)))
        elif t == "ATTITUDE_QUATERNION" and self._pos is not None:
            # Pair with the position of the same stamp (the lockstep reply sends both); in real
            # time, with the latest one if the streams are not aligned.
            pos = self._pos_by_stamp.get(msg.time_boot_ms, None if self.exact_pairing else self._pos)
            if pos is None:
                return  # lockstep: this step's position was lost; the agent asks again
            why = telemetry_problem(pos, msg)
            if why is not None:
                self._reject(why, f"telemetry stamped {msg.time_boot_ms} ms")
                return
            p = ned_from_enu_xyz(pos.x, pos.y, pos.z)  # ENU from NED: the same swap, on floats
            v = ned_from_enu_xyz(pos.vx, pos.vy, pos.vz)
            att = euler_from_quaternion_ned_frd_xyz((msg.q1, msg.q2, msg.q3, msg.q4))
            self.telemetry = Telemetry(msg.time_boot_ms, p, v, att)
        elif t == "STATUSTEXT":
            self.statustext.append(msg.text)

    def poll(self, timeout_s: float) -> object | None:
        """Receive and handle at most one message; returns it (None on timeout).

        Only packets of this link's autopilot get here (see _accept); timeout_s <= 0 reads
        without blocking."""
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
        msg = self._pending.popleft()
        self._handle(msg)
        return msg

    def drain(self) -> int:
        """Handle every message waiting, without blocking; returns how many there were."""
        n = 0
        while self.poll(0.0) is not None:
            n += 1
        return n

    def wait_heartbeat(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while self.heartbeat is None:
            left = deadline - time.monotonic()
            if left <= 0:
                dropped = f"; dropped meanwhile: {dict(self.rejected)}" if self.rejected else ""
                raise LinkError(f"no heartbeat from vehicle {self.label} (system {self.sysid}) on udp port {self.port} "
                                f"within {timeout_s:g} s{dropped}")
            self.poll(min(left, 0.2))

    def wait_telemetry(self, time_boot_ms: int | None, timeout_s: float) -> Telemetry:
        """The first telemetry stamped time_boot_ms (None: the next one at all). In lockstep
        (``exact_pairing``) the offboard link streams nothing, so the next one at all is asked
        for (MAV_CMD_REQUEST_MESSAGE of both messages, again every 0.2 s until it comes)."""
        deadline = time.monotonic() + timeout_s
        start = self.telemetry
        ask = time_boot_ms is None and self.exact_pairing and self.peer is not None
        ask_at = time.monotonic()
        while True:
            tel = self.telemetry
            if tel is not None and ((time_boot_ms is None and tel is not start) or
                                    (time_boot_ms is not None and tel.time_boot_ms == time_boot_ms)):
                return tel
            left = deadline - time.monotonic()
            if left <= 0:
                raise LinkError(f"vehicle {self.label}: no telemetry stamped {time_boot_ms} ms within {timeout_s:g} s")
            if ask and time.monotonic() >= ask_at:
                self.request_telemetry_nowait()
                ask_at = time.monotonic() + 0.2
            self.poll(min(left, 0.2))

    # -- sending -----------------------------------------------------------------------------
    def send_attitude_target(self, time_boot_ms: int, att_rad, thrust_norm: float) -> None:
        """Attitude (paper triple) and normalized thrust 0..1; body rates ignored."""
        if not (math.isfinite(thrust_norm) and 0.0 <= thrust_norm <= 1.0):
            raise ValueError(f"normalized thrust must be in [0, 1], got {thrust_norm}")
        q = quaternion_ned_frd_from_euler_wxyz(att_rad)
        if self._key is None:  # the lockstep step's packet: packed without pymavlink's objects
            self._send_fast(mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
                            set_attitude_target_payload(int(time_boot_ms), self.sysid, 1, TYPEMASK_IGNORE_BODY_RATES,
                                                        q, 0.0, 0.0, 0.0, float(thrust_norm)))
            return
        self.mav.set_attitude_target_send(int(time_boot_ms), self.sysid, 1, TYPEMASK_IGNORE_BODY_RATES,
                                          q, 0.0, 0.0, 0.0, float(thrust_norm))

    def command(self, command: int, params: tuple = (), timeout_s: float = 1.0, retries: int = 3) -> None:
        """COMMAND_LONG with retries; raises LinkError unless acknowledged as accepted.

        While it waits, ``keepalive`` (if set) is called every 20 ms: in real time an offboard
        program must keep its setpoints streaming across mode changes, as with PX4."""
        p = list(params) + [0.0] * (7 - len(params))
        seen: list[str] = []
        for attempt in range(retries):
            if attempt:
                log.warning("vehicle %d: command %d not acknowledged within %.1f s (received %s), retrying",
                            self.label, command, timeout_s, ", ".join(seen[:12]) or "nothing")
            self.mav.command_long_send(self.sysid, 1, command, attempt, *p)
            deadline = time.monotonic() + timeout_s
            next_keepalive = 0.0
            while time.monotonic() < deadline:
                if self.keepalive is not None and time.monotonic() >= next_keepalive:
                    self.keepalive()
                    next_keepalive = time.monotonic() + 0.02
                msg = self.poll(min(deadline - time.monotonic(), 0.02))
                if msg is not None:
                    seen.append(f"{msg.get_type()}{'(' + str(msg.command) + ')' if msg.get_type() == 'COMMAND_ACK' else ''}")
                if msg is not None and msg.get_type() == "COMMAND_ACK" and msg.command == command:
                    if msg.result == mavlink.MAV_RESULT_ACCEPTED:
                        return
                    raise CommandRefused(f"vehicle {self.label} refused command {command}: result {msg.result}"
                                         + (f" ({self.statustext[-1]})" if self.statustext else ""),
                                         command, msg.result)
        raise LinkError(f"vehicle {self.label}: command {command} not acknowledged after {retries} tries")

    def request_offboard_nowait(self) -> None:
        """Ask for OFFBOARD without waiting for the answer (real time: the loop goes on stepping;
        the heartbeat tells whether it took)."""
        self.mav.command_long_send(self.sysid, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                   mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_MODE_OFFBOARD, 0, 0, 0, 0, 0)

    def _request_messages_nowait(self, msg_ids) -> None:
        """MAV_CMD_REQUEST_MESSAGE of each id, without waiting for the answers."""
        for msg_id in msg_ids:
            self.mav.command_long_send(self.sysid, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0)

    def request_state_nowait(self) -> None:
        """Ask for the vehicle's state (LOCAL_POSITION_NED) and a heartbeat, without waiting."""
        self._request_messages_nowait((mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_HEARTBEAT))

    def request_telemetry_nowait(self) -> None:
        """Ask for the vehicle's state now (LOCAL_POSITION_NED, ATTITUDE_QUATERNION), without
        waiting: the stamp-paired telemetry of lockstep, where nothing streams."""
        self._request_messages_nowait(STATE_IDS)

    def stop_unread_streams(self) -> None:
        """Real time: ask the autopilot (MAV_CMD_SET_MESSAGE_INTERVAL, interval -1) to stop
        streaming on this link what this program never reads: everything but the state
        (STATE_IDS) and the heartbeat, as an offboard program sets the rates of what it
        subscribes to. Each stopped stream spares both ends an encode, a datagram and a parse
        (about 45 a second at PX4's onboard rates); a ground station's link is not touched.
        Not waited for: a lost command only leaves a stream on."""
        for msg_id in TELEMETRY_IDS.values():
            if msg_id not in STATE_IDS:
                self.mav.command_long_send(self.sysid, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, -1,
                                           0, 0, 0, 0, 0)

    def set_offboard(self) -> None:
        self.command(mavlink.MAV_CMD_DO_SET_MODE, (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_MODE_OFFBOARD, 0))

    def arm(self) -> None:
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,))

    # -- lockstep ----------------------------------------------------------------------------
    def exchange(self, send, expect_ms: int, resend_s: float, timeout_s: float) -> Telemetry:
        """Lockstep: ``send()`` (a setpoint or a tick), then wait for the telemetry stamped
        expect_ms, sending again whenever resend_s passes without it (doubling up to 0.2 s): a
        lost setpoint is applied when it comes again, a lost reply is answered again (the
        autopilot answers a resent setpoint for the step it already applied with the same
        reply). Raises LinkError after timeout_s of wall time."""
        deadline = time.monotonic() + timeout_s
        wait = resend_s
        send()
        resend_at = time.monotonic() + wait  # fixed per send: other telemetry arriving must not push it on
        while True:
            tel = self.telemetry
            if tel is not None and tel.time_boot_ms == expect_ms:
                return tel
            now = time.monotonic()
            if now >= deadline:
                raise LinkError(f"vehicle {self.label}'s autopilot stopped answering: no telemetry stamped {expect_ms} ms "
                                f"within {timeout_s:g} s ({self.resent} setpoints resent so far)")
            if now >= resend_at:
                self.resent += 1
                wait = min(wait * 2.0, 0.2)
                send()
                resend_at = time.monotonic() + wait
                continue
            self.poll(min(resend_at, deadline) - now)

    def send_tick(self, time_boot_ms: int) -> None:
        """Lockstep: advance the autopilot one outer period with no setpoint (a silent agent's
        vehicle keeps to the swarm's clock, DESIGN.md "Faults")."""
        if self._key is None:
            self._send_fast(mavlink.MAVLINK_MSG_ID_COMMAND_LONG,
                            command_long_payload(self.sysid, 1, LOCKSTEP_TICK, 0, float(time_boot_ms), 0, 0, 0, 0, 0, 0))
            return
        self.mav.command_long_send(self.sysid, 1, LOCKSTEP_TICK, 0, float(time_boot_ms), 0, 0, 0, 0, 0, 0)

    def current_mode(self, timeout_s: float) -> int:
        """The vehicle's custom_mode, asked for now (MAV_CMD_REQUEST_MESSAGE HEARTBEAT): in lockstep
        the answer is the state at this very step, whatever the periodic heartbeats said."""
        self.heartbeat = None
        self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_HEARTBEAT,), timeout_s=min(timeout_s, 1.0),
                     retries=max(int(timeout_s), 3))
        deadline = time.monotonic() + timeout_s
        while self.heartbeat is None:
            if time.monotonic() > deadline:
                raise LinkError(f"vehicle {self.label}: no heartbeat within {timeout_s:g} s of asking for one")
            self.poll(0.05)
        return int(self.heartbeat.custom_mode)

    def in_offboard(self) -> bool | None:
        """Whether the last heartbeat says OFFBOARD (None before any heartbeat)."""
        hb = self.heartbeat
        return None if hb is None else ((int(hb.custom_mode) >> 16) & 0xFF) == PX4_MAIN_MODE_OFFBOARD

