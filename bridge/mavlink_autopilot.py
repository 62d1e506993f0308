"""The MAVLink 2 surface of one simulated autopilot: it looks like a PX4 SITL vehicle.

Reads (UDP, 127.0.0.1): HEARTBEAT, COMMAND_LONG / COMMAND_INT, SET_MODE, SET_ATTITUDE_TARGET,
PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET, MISSION_REQUEST_LIST / MISSION_COUNT /
MISSION_CLEAR_ALL / MISSION_REQUEST(_INT), FILE_TRANSFER_PROTOCOL, PING, TIMESYNC,
REQUEST_DATA_STREAM (ignored, as PX4 does).
Publishes: HEARTBEAT (1 Hz and on every mode/arm change), ATTITUDE, ATTITUDE_QUATERNION,
LOCAL_POSITION_NED, GLOBAL_POSITION_INT, GPS_RAW_INT, SYS_STATUS, EXTENDED_SYS_STATE,
HOME_POSITION, SYSTEM_TIME, ATTITUDE_TARGET (in OFFBOARD) at per-link rates
(MAV_CMD_SET_MESSAGE_INTERVAL changes them on the link the command came from), COMMAND_ACK,
PARAM_VALUE, MISSION_COUNT / MISSION_ACK, AUTOPILOT_VERSION, FTP NAKs, PING, TIMESYNC,
STATUSTEXT (mode changes, failsafes, rejected input).

Links, as PX4's multi-vehicle SITL: vehicle label k is system id k+1, component 1. The
offboard link sends to 127.0.0.1:14540+k, the GCS link to 127.0.0.1:14550; each link
answers whoever last talked to it (its peer is the source of the last valid packet).

Time. Every timestamp on the wire (time_boot_ms, time_usec, TIMESYNC tc1) is sim time;
the tlog's record stamps are wall-clock (what mavlogdump expects).
- Real-time mode: sim time follows the monotonic clock from start; the inner loop runs at
  the scenario's inner rate in batches of one outer period.
- Lockstep mode, the handshake the agent (issue 4) implements the other side of:
    1. The autopilot starts at sim time t = 0 and does not move on its own.
    2. The agent sends SET_ATTITUDE_TARGET with time_boot_ms == round(t * 1000), on the
       offboard link (the link to 14540+k). The autopilot validates it (as in real time).
    3. If accepted and the vehicle is armed, the autopilot advances exactly one outer period
       (inner_rate/outer_rate inner steps: the setpoint is applied at the outer tick, then
       the inner loop runs), so t becomes t + 1/outer_rate. Disarmed, the vehicle is frozen
       and t does not move: setpoints stamped t can be streamed before engagement.
    4. In both cases it immediately replies, to the sender, LOCAL_POSITION_NED then
       ATTITUDE_QUATERNION stamped with the (new) time_boot_ms. The agent waits for the
       ATTITUDE_QUATERNION stamped with the time it expects, then computes the next step.
    5. A setpoint whose time_boot_ms is not the current sim time (duplicate, stale, ahead)
       is counted and dropped, and does not advance anything (no reply either). So is an
       invalid one (NaN, bad quaternion, thrust outside 0..1: see sim/autopilot.py).
    6. Engagement without a hold transient: stream >= min_stream_setpoints setpoints at
       t = 0 (disarmed), select OFFBOARD (MAV_CMD_DO_SET_MODE), arm
       (MAV_CMD_COMPONENT_ARM_DISARM), then send the setpoint for t = 0: the first outer
       period integrates it, as the reference simulator's step 0 does. The sim time of the
       engagement is recorded (state log, ``Autopilot.engaged_at_s``).
    GCS links never hold the lockstep: commands, params and telemetry work at any time, but
    setpoints from a GCS link are refused in lockstep. Offboard loss counts sim time, so in
    lockstep it cannot fire while the agent drives the clock (the clock stops with it).

Signing (optional, MAVLink 2, key from a file): when on, every outgoing packet is signed
and incoming packets that are not correctly signed are rejected and counted, except the
read-only ones in UNSIGNED_ALLOWED (so an unkeyed GCS can still see the vehicle, read its
params and mission, and keep the link alive). Commands, SET_MODE, SET_ATTITUDE_TARGET,
PARAM_SET, mission writes, FTP and REQUEST_DATA_STREAM must be signed.

Bad input (garbage bytes, truncated packets, bad CRC, unknown messages, wrong target ids,
NaN/inf fields) never raises out of the receive path and never moves the vehicle: it is
counted in ``rejected`` (by reason), written to the state log, and announced by STATUSTEXT
(at most once per reason per second).
"""
from __future__ import annotations

import hashlib
import math
import select
import socket
import struct
import time
from collections import Counter
from dataclasses import dataclass
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink

from bridge.frames import (euler_ned_from_paper, geodetic_from_enu, quaternion_ned_frd_from_euler,
                           rates_frd_from_flu, vector_ned_from_enu)
from sim.autopilot import Autopilot, Mode, PARAM_TYPE_INT32, decode_param_value, encode_param_value

COMP_ID = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1
PX4_VERSION = (1, 15, 0)  # the PX4 release whose MAVLink behaviour this mimics
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01, MAVLink 2 signing timestamps (10 us units)

UNSIGNED_ALLOWED = frozenset({
    mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_PING, mavlink.MAVLINK_MSG_ID_TIMESYNC,
    mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
    mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ, mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
})

# Telemetry: message id -> default rate (Hz) on the offboard and the GCS link.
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
}
OFFBOARD_RATES_HZ = {"ATTITUDE": 20.0, "ATTITUDE_QUATERNION": 50.0, "LOCAL_POSITION_NED": 50.0,
                     "GLOBAL_POSITION_INT": 10.0, "GPS_RAW_INT": 5.0, "SYS_STATUS": 2.0,
                     "EXTENDED_SYS_STATE": 2.0, "HOME_POSITION": 0.5, "SYSTEM_TIME": 1.0,
                     "ATTITUDE_TARGET": 10.0}
GCS_RATES_HZ = {"ATTITUDE": 10.0, "ATTITUDE_QUATERNION": 5.0, "LOCAL_POSITION_NED": 5.0,
                "GLOBAL_POSITION_INT": 5.0, "GPS_RAW_INT": 2.0, "SYS_STATUS": 1.0,
                "EXTENDED_SYS_STATE": 1.0, "HOME_POSITION": 0.5, "SYSTEM_TIME": 1.0,
                "ATTITUDE_TARGET": 2.0}

# SYS_STATUS bits of a healthy multicopter: present = enabled = healthy.
_S = mavlink
HEALTHY_SENSORS = (_S.MAV_SYS_STATUS_SENSOR_3D_GYRO | _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | _S.MAV_SYS_STATUS_SENSOR_3D_MAG | _S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                   | _S.MAV_SYS_STATUS_SENSOR_GPS | _S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                   | _S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | _S.MAV_SYS_STATUS_SENSOR_YAW_POSITION
                   | _S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | _S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                   | _S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | _S.MAV_SYS_STATUS_AHRS
                   | _S.MAV_SYS_STATUS_PREARM_CHECK)

CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT  # (empty) mission over the INT messages
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)

# FTP (mavlink.io/en/services/ftp.html)
FTP_OP_NAK, FTP_OP_ACK = 129, 128
FTP_ERR_FAIL, FTP_ERR_UNKNOWN_COMMAND, FTP_ERR_FILE_NOT_FOUND = 1, 7, 10
FTP_FILE_OPS = {3, 4, 5, 6, 7, 11, 12, 13, 14, 15, 16, 17}  # list/open/read/create/write/...

# SET_ATTITUDE_TARGET type_mask bits
TM_IGNORE_ROLL_RATE, TM_IGNORE_PITCH_RATE, TM_IGNORE_YAW_RATE = 1, 2, 4
TM_IGNORE_THRUST, TM_IGNORE_ATTITUDE = 64, 128


@dataclass(frozen=True)
class Origin:
    lat_deg: float
    lon_deg: float
    alt_m: float


def load_signing_key(path: str) -> bytes:
    """A 32-byte key: a file of 32 raw bytes, or 64 hex digits, or else a passphrase hashed
    with SHA-256 (what MAVProxy's ``signing setup <passphrase>`` does)."""
    with open(path, "rb") as f:
        data = f.read()
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    if not text:
        raise ValueError(f"signing key file {path} is empty")
    return hashlib.sha256(text).digest()


def signing_timestamp_now() -> int:
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * 1e5)


class _Writer:
    """The file object a link's MAVLink encoder writes to: one UDP datagram per packet."""

    def __init__(self, link: "Link") -> None:
        self._link = link

    def write(self, buf: bytes) -> None:
        self._link.send_bytes(bytes(buf))


class Link:
    """One UDP socket (bound to 127.0.0.1), its peer, its encoder, parser and stream rates."""

    def __init__(self, name: str, sock: socket.socket, remote: tuple[str, int] | None, sys_id: int,
                 rates_hz: dict[str, float], link_id: int, tlog: "Tlog | None",
                 signing_key: bytes | None) -> None:
        self.name = name
        self.sock = sock
        self.remote = remote
        self.default_remote = remote
        self.tlog = tlog
        self.mav = mavlink.MAVLink(_Writer(self), srcSystem=sys_id, srcComponent=COMP_ID)
        self.parser = mavlink.MAVLink(None, srcSystem=sys_id, srcComponent=COMP_ID)
        self.parser.robust_parsing = True
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.link_id = link_id
            self.mav.signing.timestamp = signing_timestamp_now()
            self.mav.signing.sign_outgoing = True
            self.parser.signing.secret_key = signing_key
            self.parser.signing.link_id = link_id
            self.parser.signing.allow_unsigned_callback = lambda _mav, _msg_id: True  # we decide
        self.default_rates_hz = dict(rates_hz)
        self.intervals_s = {TELEMETRY_IDS[k]: 1.0 / r for k, r in rates_hz.items() if r > 0}
        self.next_due_s: dict[int, float] = {}
        self.sent = 0
        self.send_errors = 0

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

    def parse(self, data: bytes) -> list:
        """All messages of one datagram; the parser is reset so datagrams never mix."""
        p = self.parser
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = mavlink.HEADER_LEN_V1 + 2
        p.have_prefix_error = False
        try:
            msgs = list(p.parse_buffer(data) or [])
            truncated = p.buf_len() > 0  # bytes left that never made a whole packet
        except Exception:  # noqa: BLE001 - garbage must never escape
            return [None]
        return msgs + ["TRUNCATED"] if truncated else msgs

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        if msg_id not in TELEMETRY_IDS.values():
            return False
        if interval_us < 0:
            self.intervals_s.pop(msg_id, None)
        elif interval_us == 0:
            name = next(k for k, v in TELEMETRY_IDS.items() if v == msg_id)
            rate = self.default_rates_hz.get(name, 0.0)
            if rate > 0:
                self.intervals_s[msg_id] = 1.0 / rate
            else:
                self.intervals_s.pop(msg_id, None)
        else:
            self.intervals_s[msg_id] = max(interval_us * 1e-6, 1e-3)
        self.next_due_s.pop(msg_id, None)
        return True


class Tlog:
    """A telemetry log as pymavlink writes it: 8-byte big-endian wall time in us, then the packet."""

    def __init__(self, path: str) -> None:
        self._f = open(path, "wb")  # noqa: SIM115 - closed by close()

    def write(self, buf: bytes) -> None:
        if self._f is not None:
            self._f.write(struct.pack(">Q", int(time.time() * 1e6)) + buf)

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


def open_udp(local_port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", local_port))
    sock.setblocking(False)
    return sock


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@dataclass
class Stats:
    late_steps: int = 0
    steps: int = 0
    lockstep_advances: int = 0
    received: int = 0


class AutopilotNode:
    """The process shell around an ``Autopilot`` core: links in, links out, no blocking ctor."""

    def __init__(self, core: Autopilot, links: list[Link], origin: Origin, *, lockstep: bool,
                 state_log: Callable[[str], None] | None = None,
                 wall_clock: Callable[[], float] = time.monotonic) -> None:
        self.core = core
        self.links = links
        self.origin = origin
        self.lockstep = lockstep
        self.sys_id = core.config.sys_id
        self.rejected: Counter[str] = core.rejected  # one counter for core and shell
        self.stats = Stats()
        self._log = state_log or (lambda line: None)
        self._clock = wall_clock
        self._t0_wall: float | None = None
        self._next_hb = 0.0
        self._last_statustext: dict[str, float] = {}
        self._last_hb_state = None
        self._mission_upload_pending = False
        self._home_enu = tuple(float(v) for v in core.state.p_enu_m)
        self.offboard_link = next((l for l in links if l.name == "offboard"), None)

    # --- logging and rejections ------------------------------------------------------------
    def log(self, text: str) -> None:
        self._log(f"t={self.core.t_s:9.3f} {text}")

    def reject(self, reason: str, detail: str = "", *, counted: bool = False) -> None:
        """Count (unless the core already did), log and announce a rejected input."""
        if not counted:
            self.core.reject(reason)
        n = self.rejected[reason]
        now = self._clock()
        if now - self._last_statustext.get(reason, -math.inf) >= 1.0:
            self._last_statustext[reason] = now
            self.log(f"rejected: {reason}{(' ' + detail) if detail else ''} (total {n})")
            self.statustext(f"rejected: {reason} (n={n})", mavlink.MAV_SEVERITY_WARNING)

    def statustext(self, text: str, severity: int) -> None:
        raw = text.encode("ascii", "replace")[:50]
        for link in self.links:
            link.send(link.mav.statustext_encode(severity, raw))

    def _flush_events(self) -> None:
        for _t, text in self.core.drain_events():
            self.log(text)
            sev = (mavlink.MAV_SEVERITY_CRITICAL if "failsafe" in text else
                   mavlink.MAV_SEVERITY_WARNING if "refused" in text else mavlink.MAV_SEVERITY_INFO)
            self.statustext(text, sev)
        hb_state = (self.core.mode, self.core.armed)
        if hb_state != self._last_hb_state:
            self._last_hb_state = hb_state
            self.send_heartbeat()

    # --- receive -----------------------------------------------------------------------------
    def handle_datagram(self, link: Link, data: bytes, addr) -> None:
        """Everything that arrives on a link goes through here; it never raises."""
        self.stats.received += 1
        try:
            msgs = link.parse(data)
        except Exception:  # noqa: BLE001
            msgs = [None]
        for m in msgs:
            try:
                self._handle_message(link, m, addr)
            except Exception as exc:  # noqa: BLE001 - a bug must not kill the vehicle
                self.reject("handler error", f"{type(exc).__name__}: {exc}")
        self._flush_events()

    def _handle_message(self, link: Link, m, addr) -> None:
        if m is None:
            self.reject("garbage bytes")
            return
        if m == "TRUNCATED":
            self.reject("truncated packet")
            return
        mtype = m.get_type()
        if mtype == "BAD_DATA":
            reason = str(getattr(m, "reason", ""))
            self.reject("bad signature" if "signature" in reason.lower() else "bad packet", reason[:60])
            return
        if link.tlog is not None:
            link.tlog.write(bytes(m.get_msgbuf()))
        link.remote = (addr[0], addr[1])  # answer whoever talks to us
        if isinstance(m, mavlink.MAVLink_unknown):
            self.reject("unknown message", f"id {m.get_msgId()}")
            return
        if link.parser.signing.secret_key is not None and not m.get_signed() \
                and m.get_msgId() not in UNSIGNED_ALLOWED:
            self.reject("unsigned or badly signed", mtype)
            return
        handler = self._HANDLERS.get(mtype)
        if handler is None:
            if mtype not in self._IGNORED:
                self.reject("unhandled message", mtype)
            return
        handler(self, link, m)

    def _for_us(self, m, allow_broadcast: bool = True) -> bool:
        ts = getattr(m, "target_system", 0)
        tc = getattr(m, "target_component", 0)
        ok_s = ts == self.sys_id or (allow_broadcast and ts == 0)
        ok_c = tc in (COMP_ID, 0) or not hasattr(m, "target_component")
        if not (ok_s and ok_c):
            self.reject("wrong target", f"{m.get_type()} to {ts}/{tc}")
            return False
        return True

    # --- handlers ----------------------------------------------------------------------------
    def _on_heartbeat(self, link, m) -> None:
        pass

    def _on_set_attitude_target(self, link, m) -> None:
        if not self._for_us(m, allow_broadcast=False):
            return
        core = self.core
        if self.lockstep:
            if link is not self.offboard_link:
                self.reject("setpoint from GCS link in lockstep")
                return
            if m.time_boot_ms != core.time_boot_ms:
                self.reject("stale lockstep setpoint", f"{m.time_boot_ms} ms at {core.time_boot_ms} ms")
                return
        mask = int(m.type_mask)
        q = None if mask & TM_IGNORE_ATTITUDE else tuple(m.q)
        thrust = None if mask & TM_IGNORE_THRUST else float(m.thrust)
        rates = None
        if (mask & 7) != 7:
            rates = tuple(0.0 if mask & bit else float(w) for bit, w in
                          ((TM_IGNORE_ROLL_RATE, m.body_roll_rate), (TM_IGNORE_PITCH_RATE, m.body_pitch_rate),
                           (TM_IGNORE_YAW_RATE, m.body_yaw_rate)))
        why = core.offer_attitude_setpoint(q, thrust, rates)
        if why is not None:
            self.reject(why, counted=True)
            return
        if self.lockstep:
            if core.armed:
                core.step(core.steps_per_outer)
                self.stats.lockstep_advances += 1
            self._flush_events()
            link.send(self._msg_local_position_ned(link))
            link.send(self._msg_attitude_quaternion(link))

    def _on_command(self, link, m) -> None:
        if not self._for_us(m):
            return
        is_int = m.get_type() == "COMMAND_INT"
        p = [m.param1, m.param2, m.param3, m.param4]
        p += [float(m.x), float(m.y), float(m.z)] if is_int else [m.param5, m.param6, m.param7]
        cmd = int(m.command)
        result = self._command(link, cmd, p)
        link.send(link.mav.command_ack_encode(cmd, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))

    def _command(self, link, cmd: int, p: list[float]) -> int:
        M, core = mavlink, self.core
        if not all(math.isfinite(v) or math.isnan(v) for v in p):  # NaN = "unused" in MAVLink
            self.reject("non-finite command param", str(cmd))
            return M.MAV_RESULT_DENIED
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                why = core.arm()
                if why is not None:
                    return M.MAV_RESULT_TEMPORARILY_REJECTED
                return M.MAV_RESULT_ACCEPTED
            if p[0] == 0.0:
                core.disarm("commanded")
                return M.MAV_RESULT_ACCEPTED
            return M.MAV_RESULT_DENIED
        if cmd == M.MAV_CMD_DO_SET_MODE:
            return self._set_mode(int(p[0]) if math.isfinite(p[0]) else 0,
                                  int(p[1]) if math.isfinite(p[1]) else -1,
                                  int(p[2]) if math.isfinite(p[2]) else 0)
        if cmd == M.MAV_CMD_NAV_LAND:
            return self._mode_result(core.request_mode(Mode.LAND))
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            if not core.armed:
                return M.MAV_RESULT_TEMPORARILY_REJECTED
            return self._mode_result(core.request_mode(Mode.TAKEOFF))
        if cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
            return self._mode_result(core.request_mode(Mode.HOLD))
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not (math.isfinite(p[0]) and math.isfinite(p[1])):
                return M.MAV_RESULT_DENIED
            return M.MAV_RESULT_ACCEPTED if link.set_interval(int(p[0]), p[1]) else M.MAV_RESULT_DENIED
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            return self._send_requested(link, int(p[0]) if math.isfinite(p[0]) else -1)
        if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            link.send(self._msg_autopilot_version(link))
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_GET_HOME_POSITION:
            link.send(self._msg_home_position(link))
            return M.MAV_RESULT_ACCEPTED
        self.reject("unsupported command", str(cmd))
        return M.MAV_RESULT_UNSUPPORTED

    def _mode_result(self, why: str | None) -> int:
        return mavlink.MAV_RESULT_ACCEPTED if why is None else mavlink.MAV_RESULT_TEMPORARILY_REJECTED

    def _set_mode(self, base_mode: int, main: int, sub: int) -> int:
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.reject("set mode without custom mode flag")
            return mavlink.MAV_RESULT_DENIED
        mode = Mode.from_px4(main, sub)
        if mode is None:
            self.reject("unsupported mode", f"{main}/{sub}")
            return mavlink.MAV_RESULT_DENIED
        return self._mode_result(self.core.request_mode(mode))

    def _on_set_mode(self, link, m) -> None:
        if m.target_system != self.sys_id:
            self.reject("wrong target", f"SET_MODE to {m.target_system}")
            return
        cm = int(m.custom_mode)
        self._set_mode(int(m.base_mode), (cm >> 16) & 0xFF, (cm >> 24) & 0xFF)

    def _send_requested(self, link, msg_id: int) -> int:
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            link.send(self._msg_autopilot_version(link))
        elif msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            link.send(self._msg_heartbeat(link))
        elif msg_id in self._TELEMETRY_BUILDERS:
            link.send(self._TELEMETRY_BUILDERS[msg_id](self, link))
        else:
            self.reject("unsupported message request", str(msg_id))
            return mavlink.MAV_RESULT_UNSUPPORTED
        return mavlink.MAV_RESULT_ACCEPTED

    # params
    def _param_value(self, link, index: int) -> None:
        spec, value = self.core.params.entry(index)
        link.send(link.mav.param_value_encode(spec.name.encode("ascii"),
                                              encode_param_value(value, spec.param_type),
                                              spec.param_type, len(self.core.params), index))

    def _on_param_request_list(self, link, m) -> None:
        if not self._for_us(m):
            return
        for i in range(len(self.core.params)):
            self._param_value(link, i)

    @staticmethod
    def _param_name(raw) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "replace")
        return raw.split("\x00", 1)[0]

    def _on_param_request_read(self, link, m) -> None:
        if not self._for_us(m):
            return
        table = self.core.params
        if m.param_index >= 0:
            if m.param_index >= len(table):
                self.reject("param index out of range", str(m.param_index))
                return
            self._param_value(link, m.param_index)
            return
        name = self._param_name(m.param_id)
        i = table.index_of(name)
        if i is None:
            self.reject("unknown parameter", name)
            return
        self._param_value(link, i)

    def _on_param_set(self, link, m) -> None:
        if not self._for_us(m):
            return
        table = self.core.params
        name = self._param_name(m.param_id)
        i = table.index_of(name)
        if i is None:
            self.reject("unknown parameter", name)
            return
        spec, _ = table.entry(i)
        value = decode_param_value(m.param_value, spec.param_type)
        if spec.param_type == PARAM_TYPE_INT32 and m.param_type != PARAM_TYPE_INT32:
            value = float(m.param_value)  # a client that casts instead of bytewise encoding
        why = table.set(name, value)
        if why is not None:
            self.reject("param set refused", why)
        else:
            self.log(f"param {name} = {table[name]:g}")
        self._param_value(link, i)  # PX4 answers with the (possibly unchanged) value

    # mission: always empty
    def _on_mission_request_list(self, link, m) -> None:
        if not self._for_us(m):
            return
        link.send(link.mav.mission_count_encode(m.get_srcSystem(), m.get_srcComponent(), 0,
                                                getattr(m, "mission_type", 0)))

    def _on_mission_count(self, link, m) -> None:
        if not self._for_us(m):
            return
        if m.count == 0:
            result = mavlink.MAV_MISSION_ACCEPTED
        else:
            self.reject("mission upload unsupported")
            result = mavlink.MAV_MISSION_UNSUPPORTED
        link.send(link.mav.mission_ack_encode(m.get_srcSystem(), m.get_srcComponent(), result,
                                              getattr(m, "mission_type", 0)))

    def _on_mission_clear_all(self, link, m) -> None:
        if not self._for_us(m):
            return
        link.send(link.mav.mission_ack_encode(m.get_srcSystem(), m.get_srcComponent(),
                                              mavlink.MAV_MISSION_ACCEPTED, getattr(m, "mission_type", 0)))

    def _on_mission_request(self, link, m) -> None:
        if not self._for_us(m):
            return
        self.reject("mission item request on empty mission", str(m.seq))
        link.send(link.mav.mission_ack_encode(m.get_srcSystem(), m.get_srcComponent(),
                                              mavlink.MAV_MISSION_INVALID_SEQUENCE,
                                              getattr(m, "mission_type", 0)))

    def _on_ftp(self, link, m) -> None:
        if m.target_system not in (self.sys_id, 0):
            self.reject("wrong target", f"FTP to {m.target_system}")
            return
        req = bytes(m.payload)
        if len(req) < 12:
            self.reject("malformed FTP request")
            return
        seq, session, opcode = struct.unpack_from("<HBB", req, 0)
        err = FTP_ERR_FILE_NOT_FOUND if opcode in FTP_FILE_OPS else FTP_ERR_UNKNOWN_COMMAND
        payload = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, FTP_OP_NAK, 1, opcode, 0, 0, 0)
        payload += bytes([err]) + bytes(251 - 13)
        link.send(link.mav.file_transfer_protocol_encode(0, m.get_srcSystem(), m.get_srcComponent(),
                                                         list(payload)))

    def _on_ping(self, link, m) -> None:
        if m.target_system == 0:  # a request: answer it
            link.send(link.mav.ping_encode(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent()))

    def _on_timesync(self, link, m) -> None:
        if m.tc1 == 0:  # a request: tc1 = our (sim) time in ns
            link.send(link.mav.timesync_encode(int(self.core.t_s * 1e9), m.ts1))

    _HANDLERS = {
        "HEARTBEAT": _on_heartbeat,
        "SET_ATTITUDE_TARGET": _on_set_attitude_target,
        "COMMAND_LONG": _on_command,
        "COMMAND_INT": _on_command,
        "SET_MODE": _on_set_mode,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "MISSION_REQUEST_LIST": _on_mission_request_list,
        "MISSION_COUNT": _on_mission_count,
        "MISSION_CLEAR_ALL": _on_mission_clear_all,
        "MISSION_REQUEST": _on_mission_request,
        "MISSION_REQUEST_INT": _on_mission_request,
        "FILE_TRANSFER_PROTOCOL": _on_ftp,
        "PING": _on_ping,
        "TIMESYNC": _on_timesync,
    }
    # Known messages a GCS sends that PX4 also ignores (not counted as rejections).
    _IGNORED = frozenset({"REQUEST_DATA_STREAM", "RADIO_STATUS", "SYSTEM_TIME", "MANUAL_CONTROL",
                          "COMMAND_ACK", "MISSION_ACK", "STATUSTEXT", "PARAM_VALUE"})

    # --- telemetry builders ------------------------------------------------------------------
    def _base_mode(self) -> int:
        M, mode = mavlink, self.core.mode
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if mode is Mode.MANUAL:
            base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        else:
            base |= M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.core.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        return base

    def _msg_heartbeat(self, link):
        status = mavlink.MAV_STATE_ACTIVE if self.core.armed else mavlink.MAV_STATE_STANDBY
        if self.core.failsafe:
            status = mavlink.MAV_STATE_CRITICAL
        return link.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                         self._base_mode(), self.core.custom_mode, status, 3)

    def _rates_frd(self):
        return rates_frd_from_flu(self.core.body_rates_flu_radps())

    def _msg_attitude(self, link):
        s = self.core.state
        roll, pitch, yaw = euler_ned_from_paper(s.att_rad)
        p, q, r = self._rates_frd()
        return link.mav.attitude_encode(self.core.time_boot_ms, roll, pitch, yaw, p, q, r)

    def _msg_attitude_quaternion(self, link):
        s = self.core.state
        q = quaternion_ned_frd_from_euler(s.att_rad)
        p, qr, r = self._rates_frd()
        return link.mav.attitude_quaternion_encode(self.core.time_boot_ms, q[0], q[1], q[2], q[3],
                                                   p, qr, r, [0.0, 0.0, 0.0, 0.0])

    def _msg_local_position_ned(self, link):
        s = self.core.state
        x, y, z = vector_ned_from_enu(s.p_enu_m)
        vx, vy, vz = vector_ned_from_enu(s.v_enu_mps)
        return link.mav.local_position_ned_encode(self.core.time_boot_ms, x, y, z, vx, vy, vz)

    def _geodetic(self, p_enu):
        o = self.origin
        return geodetic_from_enu(p_enu, o.lat_deg, o.lon_deg, o.alt_m)

    def _msg_global_position_int(self, link):
        s = self.core.state
        lat, lon, alt = self._geodetic(s.p_enu_m)
        vn, ve, vd = vector_ned_from_enu(s.v_enu_mps)
        hdg = euler_ned_from_paper(s.att_rad)[2] % (2 * math.pi)
        return link.mav.global_position_int_encode(
            self.core.time_boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1e3)),
            int(round((s.p_enu_m[2] - self._home_enu[2]) * 1e3)), _i16(vn * 100), _i16(ve * 100),
            _i16(vd * 100), int(math.degrees(hdg) * 100) % 36000)

    def _msg_gps_raw_int(self, link):
        s = self.core.state
        lat, lon, alt = self._geodetic(s.p_enu_m)
        vn, ve, _ = vector_ned_from_enu(s.v_enu_mps)
        cog = int(math.degrees(math.atan2(ve, vn)) % 360 * 100) if math.hypot(vn, ve) > 0.05 else 65535
        return link.mav.gps_raw_int_encode(int(self.core.t_s * 1e6), mavlink.GPS_FIX_TYPE_3D_FIX,
                                           int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1e3)),
                                           100, 100, min(int(math.hypot(vn, ve) * 100), 65534), cog, 12)

    def _msg_sys_status(self, link):
        return link.mav.sys_status_encode(HEALTHY_SENSORS, HEALTHY_SENSORS, HEALTHY_SENSORS, 0,
                                          16000, -1, 100, 0, 0, 0, 0, 0, 0)

    def _msg_extended_sys_state(self, link):
        core = self.core
        if not core.armed:
            landed = mavlink.MAV_LANDED_STATE_ON_GROUND
        elif core.mode is Mode.LAND:
            landed = mavlink.MAV_LANDED_STATE_LANDING
        elif core.mode is Mode.TAKEOFF:
            landed = mavlink.MAV_LANDED_STATE_TAKEOFF
        else:
            landed = mavlink.MAV_LANDED_STATE_IN_AIR
        return link.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)

    def _msg_home_position(self, link):
        lat, lon, alt = self._geodetic(self._home_enu)
        x, y, z = vector_ned_from_enu(self._home_enu)
        return link.mav.home_position_encode(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1e3)),
                                             x, y, z, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                             int(self.core.t_s * 1e6))

    def _msg_system_time(self, link):
        return link.mav.system_time_encode(int(time.time() * 1e6), self.core.time_boot_ms)

    def _msg_attitude_target(self, link):
        core = self.core
        sp = core.offboard_setpoint
        q, thrust = sp if sp is not None else ((1.0, 0.0, 0.0, 0.0), 0.0)
        return link.mav.attitude_target_encode(core.time_boot_ms, 7, list(q), 0.0, 0.0, 0.0, thrust)

    def _msg_autopilot_version(self, link):
        major, minor, patch = PX4_VERSION
        sw = (major << 24) | (minor << 16) | (patch << 8) | 255  # FIRMWARE_VERSION_TYPE_OFFICIAL
        uid = 0x46524D0000000000 | self.sys_id  # "FRM" + sysid: stable, unique per vehicle
        return link.mav.autopilot_version_encode(CAPABILITIES, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                 0, 0, uid, [0] * 18)

    _TELEMETRY_BUILDERS = {
        mavlink.MAVLINK_MSG_ID_ATTITUDE: _msg_attitude,
        mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _msg_attitude_quaternion,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _msg_local_position_ned,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _msg_global_position_int,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: _msg_gps_raw_int,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS: _msg_sys_status,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _msg_extended_sys_state,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION: _msg_home_position,
        mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: _msg_system_time,
        mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET: _msg_attitude_target,
    }

    # --- periodic output -----------------------------------------------------------------------
    def send_heartbeat(self) -> None:
        for link in self.links:
            link.send(self._msg_heartbeat(link))
        self._next_hb = self._clock() + 1.0

    def send_due_telemetry(self, now: float) -> float:
        """Send what is due on every link; returns the wall time of the next due message."""
        if now >= self._next_hb:
            self.send_heartbeat()
        nxt = self._next_hb
        offboard = self.core.mode is Mode.OFFBOARD
        for link in self.links:
            if link.remote is None:
                continue
            for msg_id, interval in link.intervals_s.items():
                due = link.next_due_s.get(msg_id, now)
                if now >= due:
                    if msg_id != mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET or offboard:
                        link.send(self._TELEMETRY_BUILDERS[msg_id](self, link))
                    due = max(due + interval, now)
                    link.next_due_s[msg_id] = due
                nxt = min(nxt, due)
        return nxt

    # --- loops -------------------------------------------------------------------------------
    def poll(self, timeout_s: float) -> None:
        """Wait up to timeout_s for input, then handle every datagram waiting."""
        socks = [l.sock for l in self.links]
        try:
            ready, _, _ = select.select(socks, [], [], max(0.0, timeout_s))
        except InterruptedError:
            return
        for sock in ready:
            link = next(l for l in self.links if l.sock is sock)
            for _ in range(1000):
                try:
                    data, addr = sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. ICMP port unreachable reported on this socket
                    continue
                self.handle_datagram(link, data, addr)

    def run_once_realtime(self) -> float:
        """Advance the core to the wall clock, send due telemetry; returns seconds to wait.

        The inner loop runs in batches of whole outer periods: the period [t_k, t_k+1) is
        integrated once the wall clock passes t_k+1. Its inner steps count as late if the
        batch finished more than one outer period after t_k+1 (then the state at t_k+1 that
        telemetry and the agent see is more than one setpoint period stale).
        """
        now = self._clock()
        if self._t0_wall is None:
            self._t0_wall = now
        core = self.core
        n_out = core.steps_per_outer
        period = n_out * core.dt_s
        due_steps = int((now - self._t0_wall) / period) * n_out
        first = core.steps
        # One outer period at a time: after a stall, the setpoints that queued up meanwhile are
        # read between periods and applied to the periods they were meant for, instead of the
        # whole backlog being flown open loop on the last setpoint.
        while core.steps < due_steps:
            if core.steps > first:
                self.poll(0.0)
            core.step(n_out)
            self._flush_events()
            # In OFFBOARD, push the new state to the offboard program at once (as the lockstep
            # reply does): an agent that steps on its arrival (PX4 modules run on their main
            # input) gets its setpoint into the very next outer period.
            link = self.offboard_link
            if core.mode is Mode.OFFBOARD and core.armed and link is not None and link.remote is not None:
                link.send(self._msg_local_position_ned(link))
                link.send(self._msg_attitude_quaternion(link))
        if due_steps > first:
            done = self._clock()
            # period j (steps j*n_out .. j*n_out+n_out-1) is due at t0 + (j+1) period
            # period j is late iff done > t0 + (j + 2) period, i.e. j < y
            y = (done - self._t0_wall) / period - 2.0
            first_j, end_j = first // n_out, due_steps // n_out
            late = max(0, min(end_j, math.ceil(y)) - first_j)
            self.stats.late_steps += late * n_out
            self.stats.steps += due_steps - first
        nxt = self.send_due_telemetry(self._clock())
        next_outer = self._t0_wall + (core.steps // n_out + 1) * period
        return min(nxt, next_outer) - self._clock()

    def run(self, should_stop: Callable[[], bool]) -> None:
        self.log(f"start: sysid {self.sys_id}, {'lockstep' if self.lockstep else 'real-time'}, "
                 f"mode {self.core.mode.px4_name}, links " +
                 ", ".join(f"{l.name} 127.0.0.1:{l.local_port}->{l.remote}" for l in self.links))
        self.send_heartbeat()
        while not should_stop():
            if self.lockstep:
                wait = self.send_due_telemetry(self._clock()) - self._clock()
            else:
                wait = self.run_once_realtime()
            self.poll(min(max(wait, 0.0), 0.05))
        self.log(f"stop: sim time {self.core.t_s:.3f} s, rejected {dict(self.rejected)}, "
                 f"late steps {self.stats.late_steps}/{self.stats.steps}")


def _i16(v: float) -> int:
    return max(-32768, min(32767, int(round(v))))


@dataclass(frozen=True)
class PortPlan:
    """Local ports and default destinations of the two links (PX4 SITL numbering)."""

    offboard_local: int
    offboard_remote: int
    gcs_local: int
    gcs_remote: int | None
    gcs_host: str = "127.0.0.1"

    @classmethod
    def for_vehicle(cls, label: int, port_base: int | None, gcs: str | None = "default") -> "PortPlan":
        """port_base None: PX4's ports; > 0: all shifted by it; 0: free ports (picked now)."""
        if port_base == 0:  # locals: bound to port 0 by open_links; remotes: unused right now
            ob_l, g_l = 0, 0
            ob_r, g_r = free_udp_port(), free_udp_port()
        else:
            b = port_base or 0
            ob_l, ob_r, g_l, g_r = 14580 + label + b, 14540 + label + b, 18570 + label + b, 14550 + b
        host = "127.0.0.1"
        if gcs is None:
            g_r = None
        elif gcs != "default":
            host, _, port = gcs.rpartition(":")
            g_r = int(port)
            host = host or "127.0.0.1"
        return cls(ob_l, ob_r, g_l, g_r, host)


def open_links(plan: PortPlan, sys_id: int, tlog: Tlog | None, signing_key: bytes | None,
               offboard_rates: dict[str, float] | None = None,
               gcs_rates: dict[str, float] | None = None) -> list[Link]:
    links = [Link("offboard", open_udp(plan.offboard_local), ("127.0.0.1", plan.offboard_remote), sys_id,
                  OFFBOARD_RATES_HZ if offboard_rates is None else offboard_rates, 0, tlog, signing_key)]
    if plan.gcs_remote is not None:
        links.append(Link("gcs", open_udp(plan.gcs_local), (plan.gcs_host, plan.gcs_remote), sys_id,
                          GCS_RATES_HZ if gcs_rates is None else gcs_rates, 1, tlog, signing_key))
    return links
