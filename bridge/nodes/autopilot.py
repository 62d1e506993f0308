"""The MAVLink 2 node of one simulated autopilot: it looks like a PX4 SITL vehicle.

Reads (UDP, 127.0.0.1): HEARTBEAT, COMMAND_LONG / COMMAND_INT, SET_MODE, SET_ATTITUDE_TARGET,
SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT (bridge/mavlink/position_target.py),
PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET, the mission protocol's messages (MISSION_*:
bridge/mavlink/mission_service.py), FILE_TRANSFER_PROTOCOL, PING, TIMESYNC,
REQUEST_DATA_STREAM (ignored, as PX4 does).
Publishes (position, velocity and attitude as the core reports them: with sensor noise, its
estimate, not the truth; the truth goes to the truth log): HEARTBEAT (1 Hz and on every
mode/arm change), ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, GLOBAL_POSITION_INT,
GPS_RAW_INT, SYS_STATUS, EXTENDED_SYS_STATE, HOME_POSITION, SYSTEM_TIME, ATTITUDE_TARGET and
POSITION_TARGET_LOCAL_NED / _GLOBAL_INT (in OFFBOARD; the latter while a position target is
flown) at per-link rates (MAV_CMD_SET_MESSAGE_INTERVAL sets them on the command's link),
COMMAND_ACK, PARAM_VALUE, the mission protocol's answers, MISSION_CURRENT, MISSION_ITEM_REACHED,
AUTOPILOT_VERSION, FTP NAKs, PING, TIMESYNC, STATUSTEXT (mode changes, failsafes, rejected input).

Links, as PX4's multi-vehicle SITL (bridge/swarm/ports.py): label k is system id k+1, component
1; the offboard link sends to 127.0.0.1:14540+k, the GCS link to 127.0.0.1:14550. Peers are
pinned (bridge/mavlink/link.py): the offboard link answers only its configured agent (signing on:
the first correctly signed peer), dropping anyone else's datagrams unread ("foreign address"); a
GCS link answers whoever last talked to it (signing on: last correctly signed).
This module holds the node (receive and dispatch, the offboard setpoints, periodic output, the
loop); its pieces: bridge/mavlink/link.py, telemetry.py, services.py, and
bridge/nodes/autopilot_lockstep.py (the handshake) and autopilot_realtime.py (the pace).

Time (docs/design/time.md). Every timestamp on the wire (time_boot_ms, time_usec, TIMESYNC tc1)
is sim time; the tlog's record stamps are wall-clock (what mavlogdump expects). In real time the
node reads its input at its next outer boundary or telemetry instant, one wake-up a period: a
command, a PING or a TIMESYNC is answered within an outer period, and a setpoint acts at the
next outer tick, as it would had it been read on arrival. In lockstep every datagram is handled
as it comes (the setpoint is the step).

Signing (optional, MAVLink 2, key from a file): when on, every outgoing packet is signed
and incoming packets that are not correctly signed are rejected and counted by reason
("unsigned", "bad signature", "replayed or old timestamp": bridge/mavlink/signing.py), except
the read-only ones in UNSIGNED_ALLOWED (so an unkeyed GCS can still see the vehicle, read its
params and mission, and keep the link alive). Commands, SET_MODE, SET_ATTITUDE_TARGET,
PARAM_SET, mission writes, FTP and REQUEST_DATA_STREAM must be signed.

Bad input (garbage bytes, truncated packets, bad CRC, unknown messages, wrong target ids,
NaN/inf fields) never raises out of the receive path and never moves the vehicle: it is
counted in ``rejected`` (by reason), written to the state log, and announced by STATUSTEXT
(at most once per reason per second).
"""
from __future__ import annotations

import math
import select
import time
from collections import Counter
from dataclasses import dataclass
from typing import Callable, Protocol

from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink.attitude_target import setpoint_fields
from bridge.mavlink.frames import attitude_quaternion_payload, local_position_ned_payload
from bridge.mavlink.position_target import parse_position_target, vehicle_now
from bridge.mavlink.link import (LOCKSTEP_TICK, LOOPBACK, PEER_FIRST_SIGNED, PEER_FIXED, PEER_LATEST, PEER_LATEST_SIGNED,
                                 Link, Tlog, open_udp)
from bridge.mavlink.services import GcsServices
from bridge.mavlink.telemetry import GCS_RATES_HZ, OFFBOARD_RATES_HZ, TelemetryBuilder, TelemetrySchedule
from bridge.nodes.autopilot_lockstep import NOW, LockstepHandshake
from bridge.nodes.autopilot_realtime import RealTimePacer
from bridge.runs.series import TruthWriter
from sim.autopilot import Autopilot
from sim.modes import Mode
from sim.scenario import GeodeticOrigin

# Messages an unkeyed ground station may send to a signed vehicle (read-only, or the link's
# keep-alive); everything else must be signed.
UNSIGNED_ALLOWED = frozenset({
    mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_PING, mavlink.MAVLINK_MSG_ID_TIMESYNC,
    mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
    mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ, mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
    mavlink.MAVLINK_MSG_ID_MISSION_REQUEST, mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT})
# Known messages a GCS sends that PX4 also ignores (not counted as rejections).
IGNORED = frozenset({"REQUEST_DATA_STREAM", "RADIO_STATUS", "SYSTEM_TIME", "MANUAL_CONTROL",
                     "COMMAND_ACK", "STATUSTEXT", "PARAM_VALUE"})
HEARTBEAT_PERIOD_S = 1.0
STATUSTEXT_INTERVAL_S = 1.0  # a rejection reason is announced at most this often
STATUSTEXT_LEN = 50  # STATUSTEXT's text field
MAX_DATAGRAM_BYTES = 65535
DATAGRAMS_PER_POLL = 1000  # read at most this many datagrams a socket and wake-up
POLL_MAX_S = 0.05  # the longest wait for input, so that should_stop is seen
OFFBOARD_LINK_ID, GCS_LINK_ID = 0, 1  # MAVLink 2 signing link ids


@dataclass
class Stats:
    late_steps: int = 0
    steps: int = 0
    lockstep_advances: int = 0
    received: int = 0
    resent_replies: int = 0  # lockstep: a setpoint (or tick) for the step already applied, answered again


class AutopilotNode:
    """The process shell around an ``Autopilot`` core: links in, links out, no blocking ctor."""

    def __init__(self, core: Autopilot, links: list[Link], origin: GeodeticOrigin, *, lockstep: bool,
                 state_log: Callable[[str], None] | None = None,
                 wall_clock: Callable[[], float] = time.monotonic, impairments: dict | None = None,
                 exit_at_step: int | None = None, truth_log: TruthWriter | None = None) -> None:
        """impairments: link name -> the emulated network on what that link receives
        (bridge/mavlink/link_emulation.py); exit_at_step: lockstep, the outer step at which the process
        is to end abruptly (a scheduled kill: ``run`` returns "killed" once it is there);
        truth_log: where each state sent to the agent is logged with the plant's truth."""
        self.core = core
        self.truth_log = truth_log  # vehicle<k>_truth.csv: truth and report of every state sent (bridge/runs/series.py)
        self.links = links
        self.origin = origin
        self.lockstep = lockstep
        self.sys_id = core.config.sys_id
        self.rejected: Counter[str] = core.rejected  # one counter for core and shell
        self.stats = Stats()
        self._log = state_log or (lambda line: None)
        self.wall_clock = wall_clock
        self._next_hb = 0.0
        self._last_statustext: dict[str, float] = {}
        self._last_hb_state = None
        self.telemetry = TelemetryBuilder(core, origin)
        self.services = GcsServices(core, self.telemetry, self.reject, self.log, self.statustext, wall_clock)
        self._handlers = {**self.services.handlers, "HEARTBEAT": lambda link, m: None,
                          "SET_ATTITUDE_TARGET": self._on_set_attitude_target, "COMMAND_LONG": self._on_command_long,
                          "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target,
                          "SET_POSITION_TARGET_GLOBAL_INT": self._on_set_position_target}
        self.offboard_link = next((l for l in links if l.name == "offboard"), None)
        self.impairments = impairments or {}
        self.exit_at_step = exit_at_step
        self.handshake = LockstepHandshake(self) if lockstep else None
        self.pacer = RealTimePacer(self)

    # --- logging and rejections ------------------------------------------------------------
    def log(self, text: str) -> None:
        self._log(f"t={self.core.t_s:9.3f} {text}")

    def reject(self, reason: str, detail: str = "", *, counted: bool = False) -> None:
        """Count (unless the core already did), log and announce a rejected input."""
        if not counted:
            self.core.reject(reason)
        n = self.rejected[reason]
        now = self.wall_clock()
        if now - self._last_statustext.get(reason, -math.inf) >= STATUSTEXT_INTERVAL_S:
            self._last_statustext[reason] = now
            self.log(f"rejected: {reason}{(' ' + detail) if detail else ''} (total {n})")
            self.statustext(f"rejected: {reason} (n={n})", mavlink.MAV_SEVERITY_WARNING)

    def statustext(self, text: str, severity: int) -> None:
        raw = text.encode("ascii", "replace")[:STATUSTEXT_LEN]
        for link in self.links:
            link.send(link.mav.statustext_encode(severity, raw))

    def flush_events(self) -> None:
        for _t, text in self.core.drain_events():
            self.log(text)
            sev = (mavlink.MAV_SEVERITY_CRITICAL if "failsafe" in text else
                   mavlink.MAV_SEVERITY_WARNING if "refused" in text else mavlink.MAV_SEVERITY_INFO)
            self.statustext(text, sev)
        if self.telemetry.origin_changed:  # SET_GPS_GLOBAL_ORIGIN took: PX4 sends GPS_GLOBAL_ORIGIN on change
            self.telemetry.origin_changed = False
            for link in self.links:
                link.send(self.telemetry.gps_global_origin(link))
        hb_state = (self.core.mode, self.core.armed)
        if hb_state != self._last_hb_state:
            self._last_hb_state = hb_state
            self.send_heartbeat()

    # --- receive -----------------------------------------------------------------------------
    def handle_datagram(self, link: Link, data: bytes, addr) -> None:
        """Everything that arrives on a link goes through here; it never raises."""
        self.stats.received += 1
        if not link.may_come_from(addr):
            self.reject("foreign address", f"{addr[0]}:{addr[1]} on the {link.name} link (peer {link.remote})")
            return
        try:
            msgs = link.parse(data)
        except Exception:  # noqa: BLE001
            msgs = [None]
        for m in msgs:
            try:
                self._handle_message(link, m, addr)
            except Exception as exc:  # noqa: BLE001 - a bug must not kill the vehicle
                self.reject("handler error", f"{type(exc).__name__}: {exc}")
        self.flush_events()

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
        problem = link.check_signature(m)  # None: correctly signed with this link's key, and fresh
        before = link.remote
        if not link.take_peer(addr, signed=problem is None):
            self.reject("foreign address", f"{mtype} from {addr[0]}:{addr[1]} on the {link.name} link "
                                           f"(peer {link.remote}; {problem or 'signed'})")
            return
        if link.remote != before:
            self.log(f"{link.name} link: peer {before} -> {link.remote} ({'signed' if problem is None else mtype})")
        if isinstance(m, mavlink.MAVLink_unknown):
            self.reject("unknown message", f"id {m.get_msgId()}")
            return
        if link.signing and problem is not None and m.get_msgId() not in UNSIGNED_ALLOWED:
            self.reject(problem, f"{mtype} from {addr[0]}:{addr[1]}")
            return
        handler = self._handlers.get(mtype)
        if handler is None:
            if mtype not in IGNORED:
                self.reject("unhandled message", mtype)
            return
        handler(link, m)

    def _on_set_attitude_target(self, link, m) -> None:
        if not self.services.for_us(m, allow_broadcast=False):
            return
        if self.handshake is not None and self.handshake.stamp(link, int(m.time_boot_ms), "setpoint") != NOW:
            return
        why = self.core.offer_attitude_setpoint(*setpoint_fields(m))
        if why is not None:
            self.reject(why, counted=True)
            return
        if self.handshake is not None:
            self.handshake.setpoint_accepted(link)

    def _on_set_position_target(self, link, m) -> None:
        """SET_POSITION_TARGET_*: resolved against the reported state (bridge/mavlink/position_target.py),
        offered to the core; a refusal is counted by reason, never flown. Lockstep: stamped as a setpoint."""
        if not self.services.for_us(m, allow_broadcast=False):
            return
        if self.handshake is not None and self.handshake.stamp(link, int(m.time_boot_ms), "setpoint") != NOW:
            return
        o, s = self.origin, self.core.measured_state
        sp = parse_position_target(m, vehicle_now(s.p_enu_m, s.att_rad, (o.lat_deg, o.lon_deg, o.alt_m),
                                                  self.telemetry.home_up_m, self.telemetry.local_origin_enu_m))
        if isinstance(sp, str):
            self.reject(sp, m.get_type())
            return
        why = self.core.offer_position_setpoint(sp)
        if why is not None:
            self.reject(why, counted=True)
            return
        if self.handshake is not None:
            self.handshake.setpoint_accepted(link)

    def _on_command_long(self, link, m) -> None:
        """COMMAND_LONG: the lockstep clock tick (LOCKSTEP_TICK, bridge/nodes/autopilot_lockstep.py),
        or any other command (bridge/mavlink/services.py)."""
        if int(m.command) != LOCKSTEP_TICK:
            self.services.on_command(link, m)
            return
        if not self.services.for_us(m, allow_broadcast=False):
            return
        if self.handshake is None:
            self.reject("lockstep tick in real time")
            return
        self.handshake.on_tick(link, m)

    @property
    def outer_step(self) -> int:
        return self.core.steps // self.core.steps_per_outer

    # --- periodic output -----------------------------------------------------------------------
    def send_heartbeat(self) -> None:
        for link in self.links:
            link.send(self.telemetry.heartbeat(link))
        self._next_hb = self.wall_clock() + HEARTBEAT_PERIOD_S

    def send_due_telemetry(self, now: float) -> float:
        """Send what is due on every link; returns the wall time of the next due message."""
        if now >= self._next_hb:
            self.send_heartbeat()
        nxt = min(self._next_hb, self.services.mission.send_due(now, self.links))
        offboard = self.core.mode is Mode.OFFBOARD
        for link in self.links:
            if link.remote is None:
                continue
            # Lockstep: the agent has its state in each step's reply; the offboard link streams
            # only what it asked for (its 1 Hz heartbeat stays: an agent connects on it).
            due_ids, link_next = link.schedule.take_due(now, commanded_only=self.lockstep and link is self.offboard_link)
            for msg_id in due_ids:
                if msg_id not in TelemetryBuilder.OFFBOARD_ONLY or offboard:
                    msg = self.telemetry.build(msg_id, link)
                    if msg is not None:
                        link.send(msg)
            nxt = min(nxt, link_next)
        return nxt

    def send_state(self, link: Link) -> None:
        """LOCAL_POSITION_NED then ATTITUDE_QUATERNION of the current state, in one datagram
        (one send, one wake-up of the agent: MAVLink over UDP carries several packets a
        datagram): the lockstep reply, and in real time the push of each new outer period to
        the offboard program. On an unsigned link packed by bridge/mavlink/frames.py (the same
        bytes as pymavlink's, for less CPU), on a signed one by pymavlink."""
        core = self.core
        s = core.measured_state  # read once for both messages and the truth log
        tel = self.telemetry
        pos, att = tel.local_position_ned_fields(s), tel.attitude_quaternion_fields(s)
        if link.fast_encode:
            link.send_payloads(((mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, local_position_ned_payload(*pos)),
                                (mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, attitude_quaternion_payload(*att))))
        else:
            link.send_many([link.mav.local_position_ned_encode(*pos),
                            link.mav.attitude_quaternion_encode(*att, [0.0, 0.0, 0.0, 0.0])])
        if self.truth_log is not None:
            self.truth_log.row(pos[0], core.t_s, core.inner.state_vector, s,
                               core.inner.produced_thrust_n, core.inner.wind_enu_mps)

    # --- loops -------------------------------------------------------------------------------
    def poll(self, timeout_s: float, wake_on_input: bool = True) -> None:
        """Wait up to timeout_s for input, then handle every datagram waiting (through the link's
        emulated network, if it has one). ``wake_on_input=False``: wait the whole timeout_s
        (or until the emulated network delivers), then handle what came meanwhile."""
        for link in self.links:
            imp = self.impairments.get(link.name)
            if imp is not None:
                for data, addr in imp.due():
                    self.handle_datagram(link, data, addr)
                due_in = imp.next_due_in_s()
                if due_in is not None:
                    timeout_s = min(timeout_s, due_in)
        socks = [l.sock for l in self.links]
        if wake_on_input:
            try:
                ready, _, _ = select.select(socks, [], [], max(0.0, timeout_s))
            except InterruptedError:
                return
        else:
            time.sleep(max(0.0, timeout_s))
            ready = socks  # non-blocking reads: an empty socket raises BlockingIOError at once
        for sock in ready:
            link = next(l for l in self.links if l.sock is sock)
            imp = self.impairments.get(link.name)
            for _ in range(DATAGRAMS_PER_POLL):
                try:
                    data, addr = sock.recvfrom(MAX_DATAGRAM_BYTES)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. ICMP port unreachable reported on this socket
                    continue
                for item in (imp.push((data, addr)) if imp is not None else ((data, addr),)):
                    self.handle_datagram(link, *item)

    def run(self, should_stop: Callable[[], bool]) -> str:
        """Serve until should_stop(); returns "stopped", or "killed" once a lockstep run reaches
        ``exit_at_step`` (the caller ends the process abruptly)."""
        self.log(f"start: sysid {self.sys_id}, {'lockstep' if self.lockstep else 'real-time'}, "
                 f"mode {self.core.mode.px4_name}, links " +
                 ", ".join(f"{l.name} {LOOPBACK}:{l.local_port}->{l.remote}" for l in self.links))
        self.send_heartbeat()
        while not should_stop():
            if self.lockstep:  # each setpoint is answered at once (docs/design/time.md)
                wait = self.send_due_telemetry(self.wall_clock()) - self.wall_clock()
                self.poll(min(max(wait, 0.0), POLL_MAX_S))
            else:  # input is read at the next outer boundary or telemetry instant (module docstring, "Time")
                wait = self.pacer.run_once()
                self.poll(min(max(wait, 0.0), POLL_MAX_S), wake_on_input=False)
            if self.exit_at_step is not None and self.outer_step >= self.exit_at_step:
                self.log(f"scheduled kill at step {self.outer_step}: the process ends abruptly")
                return "killed"
        self.log(f"stop: sim time {self.core.t_s:.3f} s, accepted setpoints {self.core.accepted_setpoints}, "
                 f"rejected {dict(self.rejected)}, late steps {self.stats.late_steps}/{self.stats.steps}, "
                 f"resent replies {self.stats.resent_replies}")
        return "stopped"


class LinkPorts(Protocol):
    """The ports of one autopilot's two links (bridge/swarm/ports.py's PortPlan)."""

    offboard_local: int
    offboard_remote: int
    gcs_local: int
    gcs_remote: int | None
    gcs_host: str


def open_links(plan: LinkPorts, sys_id: int, tlog: Tlog | None, signing_key: bytes | None,
               offboard_rates: dict[str, float] | None = None,
               gcs_rates: dict[str, float] | None = None) -> list[Link]:
    """The offboard link (OFFBOARD_LINK_ID) and, if the plan has one, the GCS link (GCS_LINK_ID),
    with their peer rules (bridge/mavlink/link.py)."""
    signed = signing_key is not None
    links = [Link("offboard", open_udp(LOOPBACK, plan.offboard_local), (LOOPBACK, plan.offboard_remote), sys_id,
                  OFFBOARD_LINK_ID, tlog, signing_key,
                  TelemetrySchedule(OFFBOARD_RATES_HZ if offboard_rates is None else offboard_rates),
                  peer_rule=PEER_FIRST_SIGNED if signed else PEER_FIXED)]
    if plan.gcs_remote is not None:
        links.append(Link("gcs", open_udp(LOOPBACK, plan.gcs_local), (plan.gcs_host, plan.gcs_remote), sys_id,
                          GCS_LINK_ID, tlog, signing_key,
                          TelemetrySchedule(GCS_RATES_HZ if gcs_rates is None else gcs_rates),
                          peer_rule=PEER_LATEST_SIGNED if signed else PEER_LATEST))
    return links
