"""The MAVLink 2 node of one simulated autopilot: it looks like a PX4 SITL vehicle.

Reads (UDP, 127.0.0.1): HEARTBEAT, COMMAND_LONG / COMMAND_INT, SET_MODE, SET_ATTITUDE_TARGET,
PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET, MISSION_REQUEST_LIST / MISSION_COUNT /
MISSION_CLEAR_ALL / MISSION_REQUEST(_INT), FILE_TRANSFER_PROTOCOL, PING, TIMESYNC,
REQUEST_DATA_STREAM (ignored, as PX4 does).
Publishes (position, velocity and attitude as the core reports them: with sensor noise, its
estimate, not the truth; the truth goes to the truth log): HEARTBEAT (1 Hz and on every mode/arm change), ATTITUDE, ATTITUDE_QUATERNION,
LOCAL_POSITION_NED, GLOBAL_POSITION_INT, GPS_RAW_INT, SYS_STATUS, EXTENDED_SYS_STATE,
HOME_POSITION, SYSTEM_TIME, ATTITUDE_TARGET (in OFFBOARD) at per-link rates
(MAV_CMD_SET_MESSAGE_INTERVAL changes them on the link the command came from), COMMAND_ACK,
PARAM_VALUE, MISSION_COUNT / MISSION_ACK, AUTOPILOT_VERSION, FTP NAKs, PING, TIMESYNC,
STATUSTEXT (mode changes, failsafes, rejected input).

Links, as PX4's multi-vehicle SITL (bridge/swarm/ports.py): vehicle label k is system id k+1,
component 1. The offboard link sends to 127.0.0.1:14540+k, the GCS link to 127.0.0.1:14550.
Peers are pinned (bridge/mavlink/link.py, the peer rules): the offboard link answers only the
agent it was configured for (with signing on: the first correctly signed peer) and drops
datagrams from anyone else unread ("foreign address"); a GCS link answers whoever last talked to
it, or with signing on, whoever last sent a correctly signed packet. Nothing re-targets a link on
an unsigned or foreign packet.
This module holds the node: receive and dispatch, the offboard setpoints and the lockstep
handshake, periodic output, the loops. The pieces it is made of: bridge/mavlink/link.py (a
link: socket, signing, tlog), bridge/mavlink/telemetry.py (what it sends),
bridge/mavlink/services.py (what a ground station asks of it).

Time. Every timestamp on the wire (time_boot_ms, time_usec, TIMESYNC tc1) is sim time;
the tlog's record stamps are wall-clock (what mavlogdump expects). In real time the node reads
its input at its next outer boundary or telemetry instant, one wake-up a period: a command, a
PING or a TIMESYNC is answered within an outer period (4 ms at 250 Hz), and a setpoint acts at
the next outer tick, as it would had it been read on arrival. In lockstep every datagram is
handled as it comes (the setpoint is the step).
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
       ATTITUDE_QUATERNION (one datagram) stamped with the (new) time_boot_ms. The agent waits for the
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
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink.frames import attitude_quaternion_payload, local_position_ned_payload
from bridge.mavlink.link import (LOCKSTEP_TICK, PEER_FIRST_SIGNED, PEER_FIXED, PEER_LATEST, PEER_LATEST_SIGNED, STATE_IDS,
                                 Link, Tlog, open_udp)
from bridge.mavlink.services import GcsServices
from bridge.mavlink.telemetry import GCS_RATES_HZ, OFFBOARD_RATES_HZ, TelemetryBuilder, TelemetrySchedule
from bridge.swarm.ports import HOST, PortPlan
from bridge.runs.series import TruthWriter
from sim.autopilot import Autopilot, Mode
from sim.scenario import GeodeticOrigin

# Messages an unkeyed ground station may send to a signed vehicle (read-only, or the link's
# keep-alive); everything else must be signed.
UNSIGNED_ALLOWED = frozenset({
    mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_PING, mavlink.MAVLINK_MSG_ID_TIMESYNC,
    mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
    mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ, mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
})
# SET_ATTITUDE_TARGET type_mask bits
TM_IGNORE_ROLL_RATE, TM_IGNORE_PITCH_RATE, TM_IGNORE_YAW_RATE = 1, 2, 4
TM_IGNORE_THRUST, TM_IGNORE_ATTITUDE = 64, 128
# Known messages a GCS sends that PX4 also ignores (not counted as rejections).
IGNORED = frozenset({"REQUEST_DATA_STREAM", "RADIO_STATUS", "SYSTEM_TIME", "MANUAL_CONTROL",
                     "COMMAND_ACK", "MISSION_ACK", "STATUSTEXT", "PARAM_VALUE"})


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
        self._clock = wall_clock
        self._t0_wall: float | None = None
        self._next_hb = 0.0
        self._last_statustext: dict[str, float] = {}
        self._last_hb_state = None
        self.telemetry = TelemetryBuilder(core, origin)
        self.services = GcsServices(core, self.telemetry, self.reject, self.log)
        self._handlers = {**self.services.handlers, "HEARTBEAT": lambda link, m: None,
                          "SET_ATTITUDE_TARGET": self._on_set_attitude_target, "COMMAND_LONG": self._on_command_long}
        self.offboard_link = next((l for l in links if l.name == "offboard"), None)
        self.impairments = impairments or {}
        self.exit_at_step = exit_at_step
        self._applied_from_ms: int | None = None  # lockstep: the stamp of the last period applied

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
        core = self.core
        if self.lockstep:
            clock = self._lockstep_stamp(link, int(m.time_boot_ms), "setpoint")
            if clock != "now":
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
                self._advance_lockstep()
            self._flush_events()
            self.send_state(link)

    def _lockstep_stamp(self, link, stamp_ms: int, what: str) -> str | None:
        """Lockstep: "now" for a setpoint (or tick) stamped with the current time, which may
        advance the clock; for one stamped with the step already applied (the agent sent it
        again: its reply was lost), the same reply again and "applied"; else refused, None."""
        core = self.core
        if link is not self.offboard_link:
            self.reject(f"{what} from GCS link in lockstep")
            return None
        if stamp_ms == core.time_boot_ms:
            return "now"
        if stamp_ms == self._applied_from_ms:
            self.stats.resent_replies += 1
            self.send_state(link)
            return "applied"
        self.reject(f"stale lockstep {what}", f"{stamp_ms} ms at {core.time_boot_ms} ms")
        return None

    def _advance_lockstep(self) -> None:
        self._applied_from_ms = self.core.time_boot_ms
        self.core.step(self.core.steps_per_outer)
        self.stats.lockstep_advances += 1

    def _on_command_long(self, link, m) -> None:
        """COMMAND_LONG: the lockstep clock tick (MAV_CMD_USER_1: one outer period with no
        setpoint, param1 the time_boot_ms it is sent at, answered with the new state as a
        setpoint is, then acknowledged), or any other command (bridge/mavlink/services.py)."""
        if int(m.command) != LOCKSTEP_TICK:
            self.services.on_command(link, m)
            return
        if not self.services.for_us(m, allow_broadcast=False):
            return
        if not self.lockstep:
            self.reject("lockstep tick in real time")
            return
        stamp = m.param1
        if not math.isfinite(stamp):
            self.reject("non-finite command param", str(LOCKSTEP_TICK))
            return
        if self._lockstep_stamp(link, int(round(stamp)), "tick") == "now":
            self._advance_lockstep()  # armed or not: the clock of a vehicle without an agent goes on
            self._flush_events()
            self.send_state(link)
        link.send(link.mav.command_ack_encode(LOCKSTEP_TICK, mavlink.MAV_RESULT_ACCEPTED, 0, 0,
                                              m.get_srcSystem(), m.get_srcComponent()))

    @property
    def outer_step(self) -> int:
        return self.core.steps // self.core.steps_per_outer

    # --- periodic output -----------------------------------------------------------------------
    def send_heartbeat(self) -> None:
        for link in self.links:
            link.send(self.telemetry.heartbeat(link))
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
            # Lockstep: the agent has its state in each step's reply; the offboard link streams
            # only what it asked for (its 1 Hz heartbeat stays: an agent connects on it).
            due_ids, link_next = link.schedule.take_due(now, commanded_only=self.lockstep and link is self.offboard_link)
            for msg_id in due_ids:
                if msg_id != mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET or offboard:
                    link.send(self.telemetry.build(msg_id, link))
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
            for _ in range(1000):
                try:
                    data, addr = sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. ICMP port unreachable reported on this socket
                    continue
                for item in (imp.push((data, addr)) if imp is not None else ((data, addr),)):
                    self.handle_datagram(link, *item)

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
                self.send_state(link)
                link.schedule.served(STATE_IDS, self._clock())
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

    def run(self, should_stop: Callable[[], bool]) -> str:
        """Serve until should_stop(); returns "stopped", or "killed" once a lockstep run reaches
        ``exit_at_step`` (the caller ends the process abruptly)."""
        self.log(f"start: sysid {self.sys_id}, {'lockstep' if self.lockstep else 'real-time'}, "
                 f"mode {self.core.mode.px4_name}, links " +
                 ", ".join(f"{l.name} 127.0.0.1:{l.local_port}->{l.remote}" for l in self.links))
        self.send_heartbeat()
        while not should_stop():
            if self.lockstep:  # each setpoint is answered at once (DESIGN.md "Time")
                wait = self.send_due_telemetry(self._clock()) - self._clock()
                self.poll(min(max(wait, 0.0), 0.05))
            else:  # input is read at the next outer boundary or telemetry instant (module docstring, "Time")
                wait = self.run_once_realtime()
                self.poll(min(max(wait, 0.0), 0.05), wake_on_input=False)
            if self.exit_at_step is not None and self.outer_step >= self.exit_at_step:
                self.log(f"scheduled kill at step {self.outer_step}: the process ends abruptly")
                return "killed"
        self.log(f"stop: sim time {self.core.t_s:.3f} s, accepted setpoints {self.core.accepted_setpoints}, "
                 f"rejected {dict(self.rejected)}, late steps {self.stats.late_steps}/{self.stats.steps}, "
                 f"resent replies {self.stats.resent_replies}")
        return "stopped"


def open_links(plan: PortPlan, sys_id: int, tlog: Tlog | None, signing_key: bytes | None,
               offboard_rates: dict[str, float] | None = None,
               gcs_rates: dict[str, float] | None = None) -> list[Link]:
    """The offboard link (link id 0) and, if the plan has one, the GCS link (link id 1), with
    their peer rules (bridge/mavlink/link.py)."""
    signed = signing_key is not None
    links = [Link("offboard", open_udp(HOST, plan.offboard_local), (HOST, plan.offboard_remote), sys_id, 0,
                  tlog, signing_key, TelemetrySchedule(OFFBOARD_RATES_HZ if offboard_rates is None else offboard_rates),
                  peer_rule=PEER_FIRST_SIGNED if signed else PEER_FIXED)]
    if plan.gcs_remote is not None:
        links.append(Link("gcs", open_udp(HOST, plan.gcs_local), (plan.gcs_host, plan.gcs_remote), sys_id, 1,
                          tlog, signing_key, TelemetrySchedule(GCS_RATES_HZ if gcs_rates is None else gcs_rates),
                          peer_rule=PEER_LATEST_SIGNED if signed else PEER_LATEST))
    return links
