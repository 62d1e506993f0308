"""An agent process: one vehicle's outer loop between its autopilot (MAVLink) and its
neighbours (Zenoh).

Reads: its own vehicle's telemetry (position, velocity, attitude: the autopilot's report,
with sensor noise not the truth) over MAVLink; its
neighbours' EstimateMessages from the bus (followers: only the graph's neighbours).
Publishes: SET_ATTITUDE_TARGET to its autopilot; its own EstimateMessage each outer step;
a time series (``agent<k>.csv``), its step timing (``agent<k>_timing.csv``), every change of
the neighbours it trusts (``agent<k>_trust.csv``), its input counters (``agent<k>_inputs.json``)
and a log. The numerical core is a controller (agents/controller.py: the paper's follower or
leader, or a user's class named by --controller or the scenario's [controller]), built by
sim/controllers.py as the reference simulator builds it; a controller that fails raises
ControllerError (the vehicle, the step, the traceback), which ends the agent (cmd_agent.py).

Kinds: ``follower`` (label >= 1), ``leader`` (label 0 on its own autopilot), ``virtual``
(label 0, the trajectory alone, no vehicle).

Neighbours (DESIGN.md "Faults"): the agent steers only by the neighbours it trusts now
(agents/trust.py): one whose newest message is older than the scenario's bound, or whose
liveliness token is gone, is out of the sums until fresh messages come back; with none left
the vehicle holds. Every field received is validated (the bus and the offboard link count and
drop bad ones; nothing raises).

Lockstep (DESIGN.md "Time"): step k at t_k = k / outer_rate needs the vehicle's telemetry
stamped t_k and the neighbours' messages of step k-1 (``EstimateBus.step_inbox``, the
emulated network on whole steps); the setpoint for t_k advances the autopilot to t_k+1, and
is sent again if its reply does not come (a lost datagram). The leader (virtual or on a
vehicle) publishes step k once the followers it feeds have published step k-1. Scheduled
faults take effect at step boundaries: a killed agent ends abruptly at its step; a stopped one
stays silent (no estimates, no setpoints) while it keeps its vehicle on the swarm's clock with
ticks; a replacement (``join_step``) keeps the vehicle on the clock until it joins.

Real time: t is the wall clock since the swarm epoch (shared by all agents, handed out by the
launcher); a vehicle's agent steps when its autopilot pushes the state of a new outer period
(PX4 modules run on their main input), and stamps the step with that state's sample time; the
step index is the swarm's (round(t / dt)); the virtual leader steps on the clock. An agent whose
vehicle left OFFBOARD while it was away (a failsafe) selects OFFBOARD again, as offboard programs
written for PX4 do. An autopilot silent for link_timeout_s of wall time ends the agent with an
error naming it: nothing loops forever.
"""
from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from agents.controller import ControllerError
from agents.follower import OuterOutput
from agents.messages import EstimateMessage
from agents.trust import NeighbourTrust, formation_error_m
from bridge.mavlink.offboard import CommandRefused, LinkError, Telemetry
from bridge.runs.series import SeriesWriter
from bridge.bus.zenoh_bus import BusTimeout
from sim.controllers import build_controller
from sim.faults import NEVER, absent_steps, rejoins
from sim.network import rejoin_steps
from sim.reference import step_error
from sim.scenario import Scenario

log = logging.getLogger("formation.agent")

PX4_MAIN_MODE_OFFBOARD = 6


class AgentError(RuntimeError):
    """The agent cannot go on; the message says why."""


@dataclass
class AgentOptions:
    lockstep: bool
    duration_s: float
    out_dir: Path | None = None
    epoch_unix_s: float | None = None  # real time: the swarm's t = 0
    link_timeout_s: float = 10.0  # wall-clock watchdog for a hung autopilot (a live neighbour: twice it)
    stream_setpoints: int = 20  # before OFFBOARD, as PX4 requires a stream
    resend_s: float = 0.01  # lockstep: a setpoint unanswered this long is sent again (doubling to 0.2 s)
    join_step: int = 0  # > 0: a replacement (logs appended). Lockstep: it joins at this step (NEVER: only keeps the clock)
    clock_offset_s: float = 0.0  # real time: added to this host's wall clock (emulates an unsynchronised host)
    start_timeout_s: float = 60.0  # wall-clock wait for the neighbours' first messages (other hosts start later)
    max_clock_skew_s: float = 0.01  # real time: refuse to engage if this host's clock is further off the router's; 0: off


class StampClock:
    """Maps an autopilot's time_boot_ms to the swarm clock: offset = the smallest
    (receipt time - stamp) seen, i.e. the stamp's time plus the fastest delivery observed."""

    def __init__(self) -> None:
        self.offset_s = math.inf

    def state_time(self, time_boot_ms: int, received_s: float) -> float:
        self.offset_s = min(self.offset_s, received_s - time_boot_ms / 1000.0)
        return time_boot_ms / 1000.0 + self.offset_s


def build_core(scenario: Scenario, label: int):
    """The controller agent ``label`` steps (sim/controllers.py: the paper's, or the scenario's
    choice), the same the reference simulator steps."""
    return build_controller(scenario, label)


CONTROLLER_EXIT_CODE = 4  # an agent whose controller failed exits with it; the launcher stops the run


class StepGate:
    """Lockstep: the steps the launcher lets this agent take (the Python API's ``advance_to``).
    ``wait_for(k)`` returns at once while k < the gate's step, else calls ``on_pause(k)`` and
    blocks until ``allow`` moves the gate past k (math.inf: open)."""

    def __init__(self, until_step: float, on_pause) -> None:
        self._until = until_step
        self._cond = threading.Condition()
        self._on_pause = on_pause

    def allow(self, until_step: float) -> None:
        with self._cond:
            self._until = until_step
            self._cond.notify_all()

    def wait_for(self, k: int) -> None:
        if k < self._until:
            return
        with self._cond:
            if k >= self._until:
                self._on_pause(k)
            while k >= self._until:
                self._cond.wait()


def leader_children(scenario: Scenario) -> list[int]:
    return sorted(i for (j, i) in scenario.graph.edges if j == 0)


# Lockstep: the virtual leader (a closed-form trajectory that needs no one's message) publishes
# this many steps ahead of the followers it feeds, which takes its hop off every step's critical
# path; they still hold it within this window (and a neighbour's samples wait in a ring of
# bridge/bus/zenoh_bus.py RECEIVE_CAPACITY, far more).
LEADER_AHEAD_STEPS = 8
# Real time: PX4 selects OFFBOARD only after more than a second of setpoints (by its own clock):
# an agent streams at least this long before asking, and asks again while it is refused.
OFFBOARD_STREAM_S = 1.2
OFFBOARD_RETRY_S = 0.5
OFFBOARD_ATTEMPTS = 6
DIE_FLUSH_S = 0.2  # wall time a scheduled kill leaves Zenoh's sender thread to put the last message out


def bus_neighbours(scenario: Scenario, label: int, lockstep: bool) -> list[int]:
    """Whose messages an agent's bus takes: a follower's graph neighbours; the leader's children
    (in lockstep it paces on them; in real time it reads the router's clock off their messages)."""
    if label == 0:
        return leader_children(scenario)
    return sorted(scenario.graph.neighbours(label))


def absent_windows(scenario: Scenario, labels) -> dict[int, list[tuple[int, int]]]:
    """Per label, the lockstep steps in which that agent is scheduled to send nothing."""
    dt = 1.0 / scenario.outer_rate_hz
    return {j: absent_steps(scenario.faults, j, dt) for j in labels}


def rejoin_holds(scenario: Scenario, label: int) -> list[tuple[int, int, int]]:
    """Lockstep: (step, reader, process) for the bus of agent ``label``: before publishing that
    step it waits for the replacement of an agent that reads it, which joins soon after
    (``sim.network.rejoin_steps``), so that the replacement hears every step its join uses."""
    dt = 1.0 / scenario.outer_rate_hz
    holds = []
    for reader in scenario.labels:
        if reader == label or label not in bus_neighbours(scenario, reader, True):
            continue
        for join, process in rejoins(scenario.faults, reader, dt):
            _, first = rejoin_steps(scenario.network, reader, bus_neighbours(scenario, reader, True), dt, join)
            holds.append((first, reader, process))
    return holds


class Agent:
    """The process shell around one core. ``feed`` is the estimate bus (bridge/bus/zenoh_bus.py),
    ``link`` the OffboardLink (None for the virtual leader)."""

    def __init__(self, scenario: Scenario, label: int, feed, link, options: AgentOptions) -> None:
        self.s = scenario
        self.label = label
        self.feed = feed
        self.link = link
        self.opt = options
        self.core = build_core(scenario, label)
        self.gate: StepGate | None = None  # lockstep: a hold before steps (None: none)
        self._own_offset_m = scenario.offsets()[label]  # this vehicle's formation offset d_i0 (ENU, m)
        self.dt = 1.0 / scenario.outer_rate_hz
        self.n_steps = int(round(options.duration_s / self.dt))
        self.neighbours = list(getattr(self.core, "neighbour_labels", ()))
        self.trust = NeighbourTrust(self.neighbours, scenario.neighbour_timeout_s, scenario.offsets(),
                                    scenario.readmit_margin_m) if self.neighbours else None
        self.full_scale_n = scenario.mavlink_thrust_full_scale_n(label)
        out = options.out_dir
        replacement = options.join_step > 0
        self.series = SeriesWriter(out / f"agent{label}.csv" if out else None, scenario.offsets()[label],
                                   append=replacement)
        self._paths = {kind: out / f"agent{label}_{kind}" for kind in ("timing.csv", "trust.csv", "inputs.json")} \
            if out else {}
        self.step = -1
        self.now_s = 0.0  # the agent's sim time now (the bus refuses messages far in its future)
        self._last_published: EstimateMessage | None = None
        self.clock = StampClock()  # real time: autopilot stamps -> swarm time
        # (step, sim t, wall monotonic, oldest neighbour message age in sim s at use), per step
        self.timing: list[tuple[int, float, float, float]] = []
        own = [f for f in scenario.faults if f.target == "agent" and f.label == label]
        start = options.join_step
        kills = [f.step(self.dt) for f in own if f.verb == "kill" and f.step(self.dt) >= max(start, 1)]
        self.exit_step = min(kills) if (kills and options.lockstep) else None
        self.silent_windows = [(a, b) for a, b in absent_steps(own, label, self.dt) if a >= start and b < NEVER] \
            if options.lockstep else []
        self.engaged = False
        self._reengage_at: int | None = None  # lockstep: the step at which to select OFFBOARD again
        self._reengage_sent_s = -math.inf  # real time: when OFFBOARD was last asked for
        self._state_asked_s = -math.inf  # real time: when a silent autopilot was last asked for its state
        self.reengagements = 0

    # -- helpers ---------------------------------------------------------------------------
    def _publish(self, msg: EstimateMessage) -> None:
        self._last_published = msg
        self.feed.publish(msg)

    def _republish(self) -> None:
        """While waiting: a message published before a peer's subscription exists is lost; the
        receivers drop the repeats as stale."""
        if self._last_published is not None:
            self.feed.publish(self._last_published)

    def _step_inbox(self, k: int) -> dict:
        """Lockstep: the neighbours' newest delivered messages at step k (waiting for them)."""
        if self.gate is not None:
            self.gate.wait_for(k)
        self.now_s = k * self.dt
        # The first steps may wait start_timeout_s: the swarm's other hosts may start later.
        # Later, twice the link timeout: a neighbour may itself be waiting link_timeout_s for its
        # dead autopilot (then its token goes and it is dropped), and the swarm's steps wait on
        # one another, so a live neighbour's silence is only a hang past that.
        timeout_s = max(self.opt.link_timeout_s, self.opt.start_timeout_s) if k <= 0 else 2.0 * self.opt.link_timeout_s
        try:
            return self.feed.step_inbox(k, timeout_s, self._republish)
        except BusTimeout as exc:
            raise AgentError(str(exc)) from None

    def _trusted(self, t: float, newest: dict) -> dict:
        """The messages of the neighbours trusted at t; logs every change."""
        if self.trust is None:
            return {}
        n0 = len(self.trust.changes)
        own = self._last_published
        own_error = formation_error_m(own, self._own_offset_m, t) if own is not None else 0.0
        inbox = self.trust.inbox(t, newest, self.feed.gone, own_error)
        for c in self.trust.changes[n0:]:
            log.warning("agent %d: t=%.3f s: neighbour %d %s (%s)", self.label, c.t_s, c.neighbour,
                        "re-admitted" if c.trusted else "dropped from the sums", c.reason)
        if not inbox and n0 != len(self.trust.changes):
            log.warning("agent %d: t=%.3f s: no neighbour trusted: holding position", self.label, t)
        return inbox

    def _setpoint(self, t_ms: int, out: OuterOutput) -> None:
        norm = out.thrust_n / self.full_scale_n
        if norm > 1.0 + 1e-9:
            raise AgentError(f"agent {self.label}: thrust {out.thrust_n:.1f} N exceeds the MAVLink full scale "
                             f"{self.full_scale_n:.1f} N; fly the realistic profile over MAVLink")
        self.link.send_attitude_target(t_ms, out.att_d_rad, min(max(norm, 0.0), 1.0))

    def _compute(self, k: int, t: float, tel: Telemetry, inbox: dict) -> OuterOutput:
        age = max((t - m.t_s for m in inbox.values()), default=0.0)
        self.timing.append((k, t, time.monotonic(), age))
        try:
            return self.core.outer_step(k, t, np.array(tel.p_enu_m), np.array(tel.v_enu_mps), tel.att_rad, inbox)
        except ControllerError:
            raise
        except Exception as exc:  # a controller that makes its own messages (HostedController raises the above)
            raise step_error(self.core, k, t, exc) from exc

    def _exchange_setpoint(self, k_stamp_ms: int, out: OuterOutput, expect_ms: int) -> Telemetry:
        try:
            return self.link.exchange(lambda: self._setpoint(k_stamp_ms, out), expect_ms, self.opt.resend_s,
                                      self.opt.link_timeout_s)
        except LinkError as exc:
            raise AgentError(str(exc)) from None

    def _tick(self, k: int) -> Telemetry:
        """Lockstep: the vehicle one outer period on with no setpoint (it keeps the swarm's clock)."""
        ms, nxt = int(round(k * self.dt * 1000)), int(round((k + 1) * self.dt * 1000))
        try:
            return self.link.exchange(lambda: self.link.send_tick(ms), nxt, self.opt.resend_s, self.opt.link_timeout_s)
        except LinkError as exc:
            raise AgentError(str(exc)) from None

    def _join_estimate(self, t: float, inbox: dict) -> None:
        """A replacement joining mid-run starts its observer from its trusted neighbours' estimates
        (brought to t), not from the scenario's initial values of long ago."""
        if self.label == 0 or not inbox or not hasattr(self.core, "set_estimate"):  # (a controller may keep none)
            return
        pe, ve = zip(*((m.predicted(t)[0], m.predicted(t)[1]) for m in inbox.values()))
        self.core.set_estimate(np.mean(pe, axis=0), np.mean(ve, axis=0), t)
        log.info("agent %d: joined at t=%.3f s, observer started from %d neighbour(s)", self.label, t, len(inbox))

    # -- lockstep ----------------------------------------------------------------------------
    def run_lockstep(self, progress=None) -> None:
        if self.link is None:
            return self._run_virtual_lockstep(progress)
        start = self.opt.join_step
        if start:
            tel, inbox, out = self._join_lockstep(start, progress)
            if tel is None:
                return
        else:
            tel, inbox, out = self._engage_lockstep()
        for k in range(start, self.n_steps + 1):
            t = k * self.dt
            if k == self.exit_step:
                self._die(k)
            if k > start:
                newest = self._step_inbox(k)
                if any(a <= k < b for a, b in self.silent_windows):
                    tel = self._silent_step(k, tel, progress)
                    continue
                inbox = self._trusted(t, newest)
                out = self._compute(k, t, tel, inbox)
                if any(b == k for _, b in self.silent_windows):
                    self._check_mode_lockstep(k, "resuming after a stop")
            self.series.row(k, t, tel.p_enu_m, tel.v_enu_mps, tel.att_rad, out, tel.time_boot_ms)
            self._publish(out.message)
            self.step = k
            if progress:
                progress(k, self.n_steps)
            if k == self.n_steps:
                break
            if self._reengage_at == k:
                self._select_offboard(k)
            tel = self._exchange_setpoint(int(round(t * 1000)), out, int(round((k + 1) * self.dt * 1000)))

    def _engage_lockstep(self):
        """Step 0 and engagement: the disarmed vehicle is frozen at t = 0 and answers each
        setpoint stamped 0 with its state; stream them, select OFFBOARD, arm."""
        tel = self._probe_state()
        if self.label != 0:
            self._publish(self.core.initial_message(0.0, tel.p_enu_m, tel.v_enu_mps))
        else:
            self._publish(self.core.step(-1, 0.0, np.array(tel.p_enu_m), np.array(tel.v_enu_mps),
                                         tel.att_rad[1]).message)
        newest = self._step_inbox(0)
        inbox = self._trusted(0.0, newest) if self.label != 0 else {}
        out = self._compute(0, 0.0, tel, inbox)
        for attempt in range(5):
            for _ in range(self.opt.stream_setpoints):
                self._exchange_setpoint(0, out, 0)
            try:
                self.link.set_offboard()
                break
            except LinkError as exc:
                if attempt == 4 or "refused" not in str(exc):
                    raise
                log.warning("agent %d: %s; streaming again", self.label, exc)
        self.link.arm()
        self.engaged = True
        log.info("agent %d: engaged in OFFBOARD at t = 0 (lockstep)", self.label)
        return tel, inbox, out

    def _join_lockstep(self, start: int, progress):
        """A replacement: keep the vehicle on the swarm's clock until the join step, then join
        (observer from the neighbours, OFFBOARD again). Returns (None, None, None) for a
        replacement that never joins (it only keeps the clock, to the end of the run)."""
        try:
            tel = self.link.wait_telemetry(None, self.opt.link_timeout_s)
        except LinkError as exc:
            raise AgentError(str(exc)) from None
        k_ap = int(round(tel.time_boot_ms / 1000.0 / self.dt))
        end = min(start, self.n_steps + 1)
        restart, _ = rejoin_steps(self.s.network, self.label, bus_neighbours(self.s, self.label, True), self.dt, end)
        log.info("agent %d: replacement at step %d, keeping the vehicle's clock until step %s", self.label, k_ap,
                 start if start < NEVER else "the end")
        joins = start < NEVER and start <= self.n_steps
        for k in range(k_ap, end):
            # Until `restart` it needs no one's messages (the neighbours may be far ahead, or done);
            # from there on it takes them in as a receiver present all along would, so that what
            # the join step sees does not depend on when this process came up.
            if joins and k == min(restart, k_ap):
                self.feed.restart_step_inbox()
            if joins and k >= restart:
                self._step_inbox(k)
            elif not self.feed.pace(k, self.opt.link_timeout_s):
                log.warning("agent %d: step %d: the neighbours did not reach it within %g s; the vehicle's "
                            "clock goes on", self.label, k, self.opt.link_timeout_s)
            tel = self._silent_step(k, tel, progress)
        if not joins:
            return None, None, None
        t = start * self.dt
        inbox = self._trusted(t, self._step_inbox(start))
        self._join_estimate(t, inbox)
        out = self._compute(start, t, tel, inbox)
        self._check_mode_lockstep(start, "joining")
        return tel, inbox, out

    def _silent_step(self, k: int, tel: Telemetry, progress) -> Telemetry:
        """A step with nothing sent to neighbours or as a setpoint: the vehicle's clock goes on."""
        self.timing.append((k, k * self.dt, time.monotonic(), 0.0))
        self.series.row(k, k * self.dt, tel.p_enu_m, tel.v_enu_mps, tel.att_rad, None, tel.time_boot_ms)
        if progress:
            progress(min(k, self.n_steps), self.n_steps)
        return self._tick(k) if k < self.n_steps else tel

    def _check_mode_lockstep(self, k: int, why: str) -> None:
        """Ask the vehicle's mode now; if it left OFFBOARD (a failsafe while this agent was away)
        and the scenario says so, stream setpoints for a while, then select OFFBOARD again."""
        try:
            mode = self.link.current_mode(self.opt.link_timeout_s)
        except LinkError as exc:
            raise AgentError(str(exc)) from None
        if ((mode >> 16) & 0xFF) == PX4_MAIN_MODE_OFFBOARD:
            return
        if self.s.reengage_offboard:
            self._reengage_at = k + self.opt.stream_setpoints
            log.warning("agent %d: t=%.3f s: %s, the vehicle is out of OFFBOARD (custom mode %d): selecting it "
                        "again at step %d", self.label, k * self.dt, why, mode, self._reengage_at)
        else:
            log.warning("agent %d: t=%.3f s: %s, the vehicle is out of OFFBOARD; reengage_offboard is off",
                        self.label, k * self.dt, why)

    def _select_offboard(self, k: int) -> None:
        try:
            self.link.set_offboard()
            self.link.arm()
        except LinkError as exc:
            raise AgentError(f"agent {self.label}: re-engaging OFFBOARD at step {k}: {exc}") from None
        self._reengage_at = None
        self.reengagements += 1
        log.info("agent %d: t=%.3f s: OFFBOARD selected again", self.label, k * self.dt)

    def _die(self, k: int) -> None:
        """A scheduled kill (lockstep): the process ends abruptly, as SIGKILL would, once its
        last message (step k - 1) is out: Zenoh sends from its own thread, and the schedule
        says the neighbours have that message (else they would, by a race, see this agent gone
        while they wait for it, and the run would not be reproducible)."""
        log.warning("agent %d: scheduled kill at step %d: ending abruptly", self.label, k)
        for h in logging.getLogger().handlers:
            h.flush()
        time.sleep(DIE_FLUSH_S)
        os._exit(137)

    def _probe_state(self) -> Telemetry:
        """The frozen vehicle's state at t = 0: a level hover setpoint stamped 0 is answered with it."""
        try:
            return self.link.exchange(lambda: self.link.send_attitude_target(0, (0.0, 0.0, 0.0), self.link_hover_norm()),
                                      0, self.opt.resend_s, self.opt.link_timeout_s)
        except LinkError as exc:
            raise AgentError(str(exc)) from None

    def _run_virtual_lockstep(self, progress=None) -> None:
        start = self.opt.join_step
        if not start:
            self._publish(self.core.message(-1, 0.0))
        ahead = LEADER_AHEAD_STEPS
        for k in range(start, self.n_steps + 1):
            t = k * self.dt
            if k == self.exit_step:
                self._die(k)
            if self.gate is not None:
                self.gate.wait_for(k)  # a held swarm (bridge/api.py) holds the leader at its step too
            if k - ahead >= start:
                self._step_inbox(k - ahead)  # the followers it feeds have published step k - ahead - 1
            if any(a <= k < b for a, b in self.silent_windows) or start >= NEVER:
                continue
            msg = self.core.message(k, t)
            self.timing.append((k, t, time.monotonic(), 0.0))
            self.series.row(k, t, msg.flat[12:15], msg.flat[15:18], (0.0, 0.0, 0.0), None)  # p_m, v_mps (FIELDS_3)
            self._publish(msg)
            self.step = k
            if progress:
                progress(k, self.n_steps)
        for k in range(max(self.n_steps + 1 - ahead, start), self.n_steps + 1):
            self._step_inbox(k)  # stay (token up) until the followers have used every step

    # -- real time ---------------------------------------------------------------------------
    def run_realtime(self, progress=None) -> None:
        epoch = self.opt.epoch_unix_s if self.opt.epoch_unix_s is not None else time.time()
        offset = self.opt.clock_offset_s

        def now() -> float:  # the swarm clock, as this host's (possibly offset) wall clock reads it
            return time.time() + offset - epoch

        self.now_s = now()
        tel = None
        if self.link is not None:
            try:
                tel = self.link.wait_telemetry(None, self.opt.link_timeout_s)
            except LinkError as exc:
                raise AgentError(str(exc)) from None
        if self.link is not None:
            self.link.stop_unread_streams()
        joining = now() > 1.0  # started (again) while the swarm flies: no engagement sequence
        if not joining:
            self._engage_realtime(now, tel)
        else:
            log.info("agent %d: joining the swarm at t = %.3f s (real time)", self.label, now())
        # The vehicle's agent steps on each new state its autopilot pushes (once per outer
        # period in OFFBOARD); the virtual leader, and a vehicle whose push is late by two
        # periods, step on the clock. A step is stamped with the time its own state was sampled,
        # on the swarm clock: the autopilot's clock (time_boot_ms) plus an offset learnt as the
        # smallest receipt-minus-stamp seen. Stamping with the wall time of the step instead gives
        # each agent's state a random lag of up to an outer period, and neighbours' relative
        # positions a noise of |v| x lag that sig^a1 of (19) turns into thrust chatter.
        last_stamp = tel.time_boot_ms if tel is not None else None
        last_new_wall = time.monotonic()
        next_t = max(now(), 0.0)
        first = True
        out = None  # the last step's output (its setpoint is sent again while no new state comes)
        last_loop_wall = time.monotonic()
        while True:
            if self.link is None:
                while (wait := next_t - now()) > 0:
                    time.sleep(wait)  # one wake-up a step
                t = now()
            else:
                give_up = now() + 2.0 * self.dt
                while self.link.telemetry.time_boot_ms == last_stamp and (left := give_up - now()) > 0:
                    self.link.poll(left)  # returns with the first message that comes (the push, or another)
                self.link.drain()  # a backlog (after a stall): use the newest state
                if time.monotonic() - last_loop_wall > 0.2:  # this process was stalled (hung, or starved):
                    self.link.request_state_nowait()  # the mode may have changed meanwhile: ask for a heartbeat
                tel = self.link.telemetry
                if tel.time_boot_ms != last_stamp:
                    last_stamp, last_new_wall = tel.time_boot_ms, time.monotonic()
                else:
                    self._autopilot_silent(time.monotonic() - last_new_wall)
                    if out is not None:
                        # No new state within two periods (a late push): nothing new to compute.
                        # Keep the setpoint stream going and wait again. A step on the old state
                        # took the next step index, so the steps after it ran one index ahead of
                        # their state time, and every receiver dropped their messages
                        # (|t - k dt| > dt) until a skipped push let the index catch up: a 0.1 s
                        # hole, and this agent out of its neighbours' sums until "in formation".
                        self._setpoint(tel.time_boot_ms, out)
                        last_loop_wall = time.monotonic()
                        continue
                t = self.clock.state_time(tel.time_boot_ms, now())
            if t > self.opt.duration_s + 0.5 * self.dt:
                break
            # The swarm's step index (a restarted agent goes on with it), at least one more than
            # the last step's; a message whose step is more than a step from t / dt would be
            # refused, so such a step (a state less than half a period newer) is not published.
            k = max(int(round(t / self.dt)), self.step + 1, 0)
            publish = abs(t - k * self.dt) <= self.dt
            self.now_s = t
            if self.link is None:
                msg = self.core.message(k, t)
                self.timing.append((k, t, time.monotonic(), 0.0))
                self.series.row(k, t, msg.flat[12:15], msg.flat[15:18], (0.0, 0.0, 0.0), None)  # p_m, v_mps (FIELDS_3)
                if publish:
                    self._publish(msg)
            else:
                newest = {j: self.feed.latest(j) for j in self.neighbours}
                inbox = self._trusted(t, newest) if self.label != 0 else {}
                if first and joining:
                    self._join_estimate(t, inbox)
                out = self._compute(k, t, tel, inbox)
                self._setpoint(tel.time_boot_ms, out)
                self.series.row(k, t, tel.p_enu_m, tel.v_enu_mps, tel.att_rad, out, tel.time_boot_ms)
                if publish:
                    self._publish(out.message)
                self._watch_mode(t, joining and first)
            first = False
            last_loop_wall = time.monotonic()
            self.step = k
            if progress:
                progress(min(k, self.n_steps), self.n_steps)
            next_t = (k + 1) * self.dt

    def _engage_realtime(self, now, tel) -> None:
        """Until t = 0, and for at least stream_setpoints setpoints (PX4 enters OFFBOARD only once
        setpoints stream): publish the initial message, stream a level hover setpoint; then
        OFFBOARD and arm."""
        if self.label == 0 and self.link is None:
            initial = self.core.message(-1, 0.0)
        elif self.label == 0:
            initial = self.core.step(-1, 0.0, np.array(tel.p_enu_m), np.array(tel.v_enu_mps)).message
        else:
            initial = self.core.initial_message(0.0, tel.p_enu_m, tel.v_enu_mps)
        sent, first_wall = 0, time.monotonic()
        while now() < 0.0 or (self.link is not None and (sent < self.opt.stream_setpoints
                                                         or time.monotonic() - first_wall < OFFBOARD_STREAM_S)):
            self._publish(initial)
            if self.link is not None:
                while self.link.poll(0.0) is not None:
                    self.clock.state_time(self.link.telemetry.time_boot_ms, now())
                self.link.send_attitude_target(0, (0.0, tel.att_rad[1], 0.0), self.link_hover_norm())
                sent += 1
            time.sleep(0.02 if now() < -0.02 or self.link is not None else max(-now(), 0.0))
        self._check_clock_skew()
        if self.link is not None:
            hover = (0.0, tel.att_rad[1], 0.0)
            self.link.keepalive = lambda: self.link.send_attitude_target(0, hover, self.link_hover_norm())
            self._request_offboard_streaming()
            self.link.arm()
            self.link.keepalive = None
            self.engaged = True
            log.info("agent %d: engaged in OFFBOARD at t = %.3f s (real time)", self.label, now())

    def _request_offboard_streaming(self) -> None:
        """Real time: select OFFBOARD; while the autopilot answers "temporarily rejected" (its
        clock has not yet seen a second of setpoints: an overloaded machine runs it late), keep
        the setpoints streaming and ask again, up to OFFBOARD_ATTEMPTS times."""
        for attempt in range(1, OFFBOARD_ATTEMPTS + 1):
            try:
                self.link.set_offboard()
                return
            except CommandRefused as exc:
                if exc.result != mavlink.MAV_RESULT_TEMPORARILY_REJECTED or attempt == OFFBOARD_ATTEMPTS:
                    raise
                log.warning("agent %d: OFFBOARD not yet accepted (%s); streaming on, attempt %d of %d",
                            self.label, exc, attempt + 1, OFFBOARD_ATTEMPTS)
                until = time.monotonic() + OFFBOARD_RETRY_S
                while time.monotonic() < until:
                    self.link.keepalive()
                    self.link.drain()
                    time.sleep(0.02)

    def _watch_mode(self, t: float, joined_now: bool) -> None:
        """Real time: a vehicle that left OFFBOARD while this agent was away (a failsafe fired
        while it was hung) is put back, once the setpoints stream again (PX4 wants a second of
        them), asking every half second until it is."""
        if joined_now:
            self.engaged = True  # a replacement takes the vehicle over
        offboard = self.link.in_offboard()
        if offboard is None or offboard or not self.engaged or not self.s.reengage_offboard:
            return
        wall = time.monotonic()
        if wall - self._reengage_sent_s >= 0.5:
            if self._reengage_sent_s == -math.inf:
                log.warning("agent %d: t=%.3f s: the vehicle left OFFBOARD; selecting it again", self.label, t)
            self._reengage_sent_s = wall
            self.link.request_offboard_nowait()
            self.reengagements += 1

    def _autopilot_silent(self, silent_s: float) -> None:
        """Real time: no new state from the autopilot for silent_s of wall time. Ask for one
        every second (a retry); past link_timeout_s, end the agent naming the autopilot."""
        if silent_s > self.opt.link_timeout_s:
            raise AgentError(f"agent {self.label}: vehicle {self.label}'s autopilot stopped answering: no telemetry "
                             f"for {silent_s:.1f} s (link timeout {self.opt.link_timeout_s:g} s)")
        wall = time.monotonic()
        if silent_s > 1.0 and wall - self._state_asked_s >= 1.0:
            self._state_asked_s = wall
            log.warning("agent %d: no telemetry from the autopilot for %.1f s; asking again", self.label, silent_s)
            self.link.request_state_nowait()

    def _check_clock_skew(self) -> None:
        """Real time across hosts: refuse to engage (AgentError) when this host's clock, as the
        router's stamps on the neighbours' messages show it (bridge/bus/zenoh_bus.py), is more than
        max_clock_skew_s off the router's. The swarm clock is the launcher's epoch read by each
        host's wall clock: an offset between hosts shifts every neighbour estimate in time, which
        the prediction turns into position errors (benchmarks/bench_multihost.py measures it).
        Nothing to check without a router (one machine, one clock) or with the bound at 0."""
        offset = getattr(self.feed, "clock_offset_s", None)
        bound = self.opt.max_clock_skew_s
        if offset is None or bound <= 0:
            return
        if abs(offset) > bound:
            raise AgentError(f"agent {self.label}: this host's clock is {offset * 1e3:+.1f} ms off the Zenoh router's "
                             f"(bound {bound * 1e3:g} ms): synchronise the hosts' clocks (NTP, PTP), or run in lockstep, "
                             "which needs no clock")
        log.info("agent %d: clock %+.2f ms off the router's (bound %g ms)", self.label, offset * 1e3, bound * 1e3)

    def link_hover_norm(self) -> float:
        return min(self.s.vehicle(self.label).nominal_params.weight_n / self.full_scale_n, 1.0)

    def close(self) -> None:
        """Write what the run directory keeps of this agent (appending, for a replacement)."""
        self.series.close()
        if not self._paths:
            return
        append = self.opt.join_step > 0
        for kind, header, rows in (
                ("timing.csv", "step,t_s,wall_s,neighbour_age_s", self.timing),
                ("trust.csv", "t_s,neighbour,trusted,reason",
                 [(c.t_s, c.neighbour, int(c.trusted), c.reason) for c in (self.trust.changes if self.trust else [])])):
            path = self._paths[kind]
            new = not (append and path.exists())
            with open(path, "w" if new else "a") as f:
                if new:
                    f.write(header + "\n")
                for row in rows:
                    f.write(",".join(repr(x) if not isinstance(x, str) else '"' + x.replace('"', "'") + '"'
                                     for x in row) + "\n")
        counters = {"received": dict(self.feed.received), "dropped": dict(self.feed.dropped),
                    "emulated_lost": dict(self.feed.emulated_lost),
                    "telemetry_rejected": dict(self.link.rejected) if self.link is not None else {},
                    "setpoints_resent": self.link.resent if self.link is not None else 0,
                    "reengagements": self.reengagements,
                    # swarm t = autopilot stamp + this (0 in lockstep): to read its logs on the swarm's clock
                    "autopilot_clock_offset_s": (0.0 if self.opt.lockstep or not math.isfinite(self.clock.offset_s)
                                                 else self.clock.offset_s)}
        path = self._paths["inputs.json"]
        runs = json.loads(path.read_text()) if append and path.exists() else []
        path.write_text(json.dumps(runs + [{str(k): v for k, v in counters.items()}], indent=1))

