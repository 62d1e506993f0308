"""The agent's side of MAVLink: an offboard client of one autopilot, as an offboard program
talks to a PX4 SITL instance.

Listens on 127.0.0.1:PORT (PX4's offboard API port is 14540 + k), waits for the vehicle's
heartbeat, sends commands with acknowledgement and retries, SET_ATTITUDE_TARGET setpoints and
SET_POSITION_TARGET_LOCAL_NED ones (``send_position_target``: a controller's Velocity or Position),
and decodes telemetry to the paper's frames (bridge/mavlink/offboard_telemetry.py). Speaks as
the vehicle's onboard computer: system id k + 1, component 191. Implements the agent side of
the lockstep handshake written down in bridge/nodes/autopilot_lockstep.py.

The link is pinned, signed or not, and drops what is not its autopilot's: its socket end,
bridge/mavlink/offboard_endpoint.py (docs/design/security.md).

The vehicle's local frame is its own, as on PX4 (its EKF origin): ``adopt_swarm_origin`` sets it
to the swarm's (SET_GPS_GLOBAL_ORIGIN) and reads it back (GPS_GLOBAL_ORIGIN), and every
LOCAL_POSITION_NED is mapped into the swarm's frame through the origin last read
(docs/design/frames-ids-ports.md).
"""
from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import common as mavlink

from agents.frames import (local_from_swarm_xyz, local_origin_enu, ned_from_enu_xyz, quaternion_ned_frd_from_euler_wxyz,
                           wrap_pi)
from bridge.mavlink.attitude_target import IGNORE_BODY_RATES
from bridge.mavlink.frames import command_long_payload, set_attitude_target_payload
from bridge.mavlink.link import LOCKSTEP_TICK, STATE_IDS, TELEMETRY_IDS
from bridge.mavlink.offboard_endpoint import AUTOPILOT_COMPID, LinkError, OffboardEndpoint, log
from bridge.mavlink.position_target import IGNORE_ACCELERATION, IGNORE_POSITION, IGNORE_VELOCITY, IGNORE_YAW_RATE
from bridge.mavlink.offboard_telemetry import (SWARM_ORIGIN_ENU_M, PositionsByStamp, Telemetry, telemetry_of,
                                               telemetry_problem)
from sim.modes import Mode

COMMAND_LONG_PARAMS = 7
WAIT_SLICE_S = 0.2  # the longest single wait of a loop that waits for a message
KEEPALIVE_PERIOD_S = 0.02  # keepalive() while a command waits for its ack
RESEND_MAX_S = 0.2  # lockstep: the resend interval doubles up to this
MODE_POLL_S = 0.05  # current_mode(): the wait for the heartbeat asked for, a poll
COMMAND_TIMEOUT_S = 1.0  # command(): the wait for an ack, a try
COMMAND_RETRIES = 3
ACK_WAIT_LOGGED = 12  # a retried command's warning names at most this many messages received meanwhile
STOP_STREAM = -1  # MAV_CMD_SET_MESSAGE_INTERVAL's interval that stops a stream
ORIGIN_ATTEMPTS = 8  # adopt_swarm_origin: SET_GPS_GLOBAL_ORIGIN sent at most this often (it has no ack)
ORIGIN_WAIT_S = 0.5  # adopt_swarm_origin: the wait for GPS_GLOBAL_ORIGIN after each (a lossy --link-net loses some)
DEG_E7, M_TO_MM = 1e7, 1e3  # GPS_GLOBAL_ORIGIN's units: degrees * 1e7, mm


class CommandRefused(LinkError):
    """The autopilot answered a command with a result other than MAV_RESULT_ACCEPTED."""

    def __init__(self, message: str, command: int, result: int) -> None:
        super().__init__(message)
        self.command, self.result = command, result


class OffboardLink(OffboardEndpoint):
    """One agent's link to its autopilot. The constructor opens nothing; call ``open()``.

    Parameters: those of OffboardEndpoint (port, vehicle_label, host, autopilot, signing_key,
    impairment), and exact_pairing: make telemetry only of a LOCAL_POSITION_NED and an
    ATTITUDE_QUATERNION of the same stamp (lockstep: a lost position must not pair the step's
    attitude with the last step's position); else the attitude pairs with the latest position.
    """

    def __init__(self, port: int, vehicle_label: int, host: str = "127.0.0.1",
                 autopilot: tuple[str, int] | None = None, signing_key: bytes | None = None,
                 impairment=None, exact_pairing: bool = False) -> None:
        super().__init__(port, vehicle_label, host, autopilot, signing_key, impairment)
        self.exact_pairing = exact_pairing
        self.positions = PositionsByStamp(exact_pairing)
        self.resent = 0  # lockstep setpoints (or ticks) sent again after a lost datagram
        self.telemetry: Telemetry | None = None
        self.heartbeat = None
        self.statustext: list[str] = []
        self.keepalive = None  # called while waiting for a command's ack (see command())
        self.swarm_origin = None  # the swarm frame's geodetic origin (adopt_swarm_origin), None: not mapped
        self.local_origin = None  # the last GPS_GLOBAL_ORIGIN: the autopilot's local frame's origin
        self.origin_enu_m = SWARM_ORIGIN_ENU_M  # where that origin sits in the swarm's ENU frame

    # -- receiving ---------------------------------------------------------------------------
    def _handle(self, msg) -> None:
        t = msg.get_type()
        if t == "HEARTBEAT":
            self.heartbeat = msg
        elif t == "LOCAL_POSITION_NED":
            self.positions.add(msg)
        elif t == "ATTITUDE_QUATERNION":
            pos = self.positions.for_stamp(msg.time_boot_ms)
            if pos is None:
                return  # none yet, or lockstep: this step's position was lost; the agent asks again
            why = telemetry_problem(pos, msg)
            if why is not None:
                self._reject(why, f"telemetry stamped {msg.time_boot_ms} ms")
                return
            self.telemetry = telemetry_of(pos, msg, self.origin_enu_m)
        elif t == "STATUSTEXT":
            self.statustext.append(msg.text)
        elif t == "GPS_GLOBAL_ORIGIN":
            self._on_origin(msg)

    def _on_origin(self, msg) -> None:
        """GPS_GLOBAL_ORIGIN: the autopilot's local frame moved (or was read); telemetry from now
        on is mapped through it. Before adopt_swarm_origin the swarm's origin is unknown: kept only."""
        self.local_origin = msg
        if self.swarm_origin is not None:
            self.origin_enu_m = local_origin_enu(msg.latitude / DEG_E7, msg.longitude / DEG_E7,
                                                 msg.altitude / M_TO_MM, self.swarm_origin)

    def poll(self, timeout_s: float) -> object | None:
        """Receive and handle at most one message; returns it (None on timeout).

        Only packets of this link's autopilot get here (see _accept); timeout_s <= 0 reads
        without blocking."""
        msg = self._next_message(timeout_s)
        if msg is not None:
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
            self.poll(min(left, WAIT_SLICE_S))

    def wait_telemetry(self, time_boot_ms: int | None, timeout_s: float) -> Telemetry:
        """The first telemetry stamped time_boot_ms (None: the next one at all). In lockstep
        (``exact_pairing``) the offboard link streams nothing, so the next one at all is asked
        for (MAV_CMD_REQUEST_MESSAGE of both messages, again every WAIT_SLICE_S until it comes)."""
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
                ask_at = time.monotonic() + WAIT_SLICE_S
            self.poll(min(left, WAIT_SLICE_S))

    # -- the local frame ---------------------------------------------------------------------
    def adopt_swarm_origin(self, swarm_origin, timeout_s: float, attempts: int = ORIGIN_ATTEMPTS) -> bool:
        """Map this vehicle into the swarm's frame as an offboard program must against PX4, whose
        local frame is each vehicle's own: set the autopilot's origin to the swarm's geodetic
        origin ``swarm_origin`` (lat_deg, lon_deg, alt_m: the scenario's) with SET_GPS_GLOBAL_ORIGIN,
        and read it back (MAV_CMD_REQUEST_MESSAGE GPS_GLOBAL_ORIGIN). True if the autopilot took it
        (its LOCAL_POSITION_NED then is the swarm's frame, the float32 numbers unchanged); False if
        it kept its own (armed: a replacement taking over a flying vehicle; or the set was lost every
        time): telemetry is then converted through the origin it reports. Raises LinkError if no
        GPS_GLOBAL_ORIGIN comes."""
        self.swarm_origin = swarm_origin
        want = (int(round(swarm_origin.lat_deg * DEG_E7)), int(round(swarm_origin.lon_deg * DEG_E7)),
                int(round(swarm_origin.alt_m * M_TO_MM)))
        for _ in range(attempts):
            self.local_origin = None
            self.mav.set_gps_global_origin_send(self.sysid, *want, 0)
            self._request_messages_nowait((mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,))
            deadline = time.monotonic() + min(timeout_s, ORIGIN_WAIT_S)
            while self.local_origin is None and time.monotonic() < deadline:
                self.poll(min(deadline - time.monotonic(), WAIT_SLICE_S))
            o = self.local_origin
            if o is not None and (o.latitude, o.longitude, o.altitude) == want:
                return True
        if self.local_origin is None:
            raise LinkError(f"vehicle {self.label}: no GPS_GLOBAL_ORIGIN within {attempts} tries")
        o = self.local_origin
        log.warning("vehicle %d kept its own local origin (%d, %d degE7, %d mm): its telemetry is converted "
                    "through it", self.label, o.latitude, o.longitude, o.altitude)
        return False

    # -- sending -----------------------------------------------------------------------------
    def send_attitude_target(self, time_boot_ms: int, att_rad, thrust_norm: float) -> None:
        """Attitude (paper triple) and normalized thrust 0..1; body rates ignored."""
        if not (math.isfinite(thrust_norm) and 0.0 <= thrust_norm <= 1.0):
            raise ValueError(f"normalized thrust must be in [0, 1], got {thrust_norm}")
        q = quaternion_ned_frd_from_euler_wxyz(att_rad)
        if self._key is None:  # the lockstep step's packet: packed without pymavlink's objects
            self._send_fast(mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
                            set_attitude_target_payload(int(time_boot_ms), self.sysid, AUTOPILOT_COMPID,
                                                        IGNORE_BODY_RATES, q, 0.0, 0.0, 0.0, float(thrust_norm)))
            return
        self.mav.set_attitude_target_send(int(time_boot_ms), self.sysid, AUTOPILOT_COMPID, IGNORE_BODY_RATES,
                                          q, 0.0, 0.0, 0.0, float(thrust_norm))

    def send_position_target(self, time_boot_ms: int, p_enu_m, v_enu_mps, yaw_rad: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED: a position (swarm ENU, m) and/or a
        velocity (ENU, m/s), NaN components where not commanded (an axis is commanded at a level
        with all three or none), at the paper's yaw psi (rad). The type_mask as PX4 reads it
        (mavlink_receiver.cpp): a set bit ignores the field; acceleration and yaw rate ignored.
        The position goes through the vehicle's local frame (its origin's offset from the
        swarm's: zero once ``adopt_swarm_origin`` took); the yaw is NED (pi/2 - psi)."""
        p, v = [float(c) for c in p_enu_m], [float(c) for c in v_enu_mps]
        if not math.isfinite(yaw_rad):
            raise ValueError(f"position target: yaw must be finite, got {yaw_rad}")
        mask = IGNORE_ACCELERATION | IGNORE_YAW_RATE
        for name, values, ignore in (("position", p, IGNORE_POSITION), ("velocity", v, IGNORE_VELOCITY)):
            finite = [math.isfinite(c) for c in values]
            if not any(finite):
                mask |= ignore
            elif not all(finite):
                raise ValueError(f"position target: {name} {values} must be 3 finite numbers or none")
        if mask & IGNORE_POSITION and mask & IGNORE_VELOCITY:
            raise ValueError("position target: neither a position nor a velocity")
        x, y, z = (0.0, 0.0, 0.0) if mask & IGNORE_POSITION else ned_from_enu_xyz(
            *local_from_swarm_xyz(*p, self.origin_enu_m))
        vx, vy, vz = (0.0, 0.0, 0.0) if mask & IGNORE_VELOCITY else ned_from_enu_xyz(*v)
        self.mav.set_position_target_local_ned_send(int(time_boot_ms), self.sysid, AUTOPILOT_COMPID,
                                                    mavlink.MAV_FRAME_LOCAL_NED, mask, x, y, z, vx, vy, vz,
                                                    0.0, 0.0, 0.0, wrap_pi(math.pi / 2.0 - yaw_rad), 0.0)

    def command(self, command: int, params: tuple = (), timeout_s: float = COMMAND_TIMEOUT_S,
                retries: int = COMMAND_RETRIES) -> None:
        """COMMAND_LONG with retries; raises LinkError unless acknowledged as accepted.

        While it waits, ``keepalive`` (if set) is called every KEEPALIVE_PERIOD_S: in real time an offboard
        program must keep its setpoints streaming across mode changes, as with PX4."""
        p = list(params) + [0.0] * (COMMAND_LONG_PARAMS - len(params))
        seen: list[str] = []
        for attempt in range(retries):
            if attempt:
                log.warning("vehicle %d: command %d not acknowledged within %.1f s (received %s), retrying",
                            self.label, command, timeout_s, ", ".join(seen[:ACK_WAIT_LOGGED]) or "nothing")
            self.mav.command_long_send(self.sysid, AUTOPILOT_COMPID, command, attempt, *p)
            deadline = time.monotonic() + timeout_s
            next_keepalive = 0.0
            while time.monotonic() < deadline:
                if self.keepalive is not None and time.monotonic() >= next_keepalive:
                    self.keepalive()
                    next_keepalive = time.monotonic() + KEEPALIVE_PERIOD_S
                msg = self.poll(min(deadline - time.monotonic(), KEEPALIVE_PERIOD_S))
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
        self.mav.command_long_send(self.sysid, AUTOPILOT_COMPID, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                   mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Mode.OFFBOARD.main_mode,
                                   Mode.OFFBOARD.sub_mode, 0, 0, 0, 0)

    def _request_messages_nowait(self, msg_ids) -> None:
        """MAV_CMD_REQUEST_MESSAGE of each id, without waiting for the answers."""
        for msg_id in msg_ids:
            self.mav.command_long_send(self.sysid, AUTOPILOT_COMPID, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                       msg_id, 0, 0, 0, 0, 0, 0)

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
        a message; a ground station's link is not touched.
        Not waited for: a lost command only leaves a stream on."""
        for msg_id in TELEMETRY_IDS.values():
            if msg_id not in STATE_IDS:
                self.mav.command_long_send(self.sysid, AUTOPILOT_COMPID, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                           msg_id, STOP_STREAM, 0, 0, 0, 0, 0)

    def set_offboard(self) -> None:
        self.command(mavlink.MAV_CMD_DO_SET_MODE, (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Mode.OFFBOARD.main_mode,
                                                     Mode.OFFBOARD.sub_mode))

    def arm(self) -> None:
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,))

    # -- lockstep ----------------------------------------------------------------------------
    def exchange(self, send, expect_ms: int, resend_s: float, timeout_s: float) -> Telemetry:
        """Lockstep: ``send()`` (a setpoint or a tick), then wait for the telemetry stamped
        expect_ms, sending again whenever resend_s passes without it (doubling up to RESEND_MAX_S): a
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
                wait = min(wait * 2.0, RESEND_MAX_S)
                send()
                resend_at = time.monotonic() + wait
                continue
            self.poll(min(resend_at, deadline) - now)

    def send_tick(self, time_boot_ms: int) -> None:
        """Lockstep: advance the autopilot one outer period with no setpoint (a silent agent's
        vehicle keeps to the swarm's clock, docs/design/faults-network.md)."""
        if self._key is None:
            self._send_fast(mavlink.MAVLINK_MSG_ID_COMMAND_LONG,
                            command_long_payload(self.sysid, AUTOPILOT_COMPID, LOCKSTEP_TICK, 0, float(time_boot_ms),
                                                 0, 0, 0, 0, 0, 0))
            return
        self.mav.command_long_send(self.sysid, AUTOPILOT_COMPID, LOCKSTEP_TICK, 0, float(time_boot_ms), 0, 0, 0, 0, 0, 0)

    def current_mode(self, timeout_s: float) -> int:
        """The vehicle's custom_mode, asked for now (MAV_CMD_REQUEST_MESSAGE HEARTBEAT): in lockstep
        the answer is the state at this very step, whatever the periodic heartbeats said."""
        self.heartbeat = None
        self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_HEARTBEAT,), timeout_s=min(timeout_s, COMMAND_TIMEOUT_S),
                     retries=max(int(timeout_s), COMMAND_RETRIES))
        deadline = time.monotonic() + timeout_s
        while self.heartbeat is None:
            if time.monotonic() > deadline:
                raise LinkError(f"vehicle {self.label}: no heartbeat within {timeout_s:g} s of asking for one")
            self.poll(MODE_POLL_S)
        return int(self.heartbeat.custom_mode)

    def in_offboard(self) -> bool | None:
        """Whether the last heartbeat says OFFBOARD (None before any heartbeat)."""
        hb = self.heartbeat
        return None if hb is None else Mode.from_custom_mode(int(hb.custom_mode)) is Mode.OFFBOARD

