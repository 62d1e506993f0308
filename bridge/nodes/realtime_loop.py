"""Real time for an agent on a vehicle (a follower, or the leader on its own autopilot).

t is the wall clock since the swarm epoch (shared by all agents, handed out by the launcher); the
agent steps when its autopilot pushes the state of a new outer period (PX4 modules run on their
main input), and stamps the step with that state's sample time; the step index is the swarm's
(round(t / dt)). An agent whose vehicle left OFFBOARD while it was away selects OFFBOARD again
(bridge/nodes/engagement.py). An autopilot silent for link_timeout_s of wall time ends the agent
with an error naming it: nothing loops forever. See docs/design/time.md.

The state's time is its stamp mapped to the swarm clock by the fastest delivery seen
(bridge/nodes/agent.py ``StampClock``), which the agent learns before its first step by handling
each state as it arrives (``listen``): a starting agent while it streams for OFFBOARD, a joining
one for JOIN_LISTEN_S. A later, faster delivery still moves that clock back; a state whose
index is then taken is not stepped on (``runs_ahead``), so that the index never runs more than a
step ahead of its state time (every receiver would refuse such a step's message).
"""
from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable

import numpy as np

from bridge.bus.inbox import LISTEN_POLL_S
from bridge.mavlink.offboard_endpoint import LinkError
from bridge.nodes.agent_options import AgentError, AgentOptions
from bridge.nodes.engagement import OFFBOARD_STREAM_S, SETPOINT_PERIOD_S, check_clock_skew

log = logging.getLogger("formation.agent")

JOIN_AFTER_S = 1.0  # an agent started after this swarm time joins the flying swarm (no engagement sequence)
LATE_PUSH_PERIODS = 2.0  # a vehicle's push later than this many outer periods: the step waits no longer
STALL_S = 0.2  # wall time between two loop turns that means this process was stalled (hung, or starved)
ASK_STATE_AFTER_S = 1.0  # a silent autopilot is asked for its state after this long, and this often (wall s)
# A joining agent handles its autopilot's states as they arrive for this long [wall s] before its
# first step, so that its stamp clock has seen a prompt delivery (its states stream at
# OFFBOARD_RATES_HZ until it re-selects OFFBOARD: some 25 of each state message).
JOIN_LISTEN_S = 0.5


def swarm_clock(options: AgentOptions) -> Callable[[], float]:
    """The swarm clock, as this host's (possibly offset) wall clock reads it: seconds since
    the swarm's epoch (options.epoch_unix_s; none given: now)."""
    epoch = options.epoch_unix_s if options.epoch_unix_s is not None else time.time()
    offset = options.clock_offset_s

    def now() -> float:
        return time.time() + offset - epoch
    return now


def joins_late(t_s: float, label: int) -> bool:
    """Whether an agent starting at swarm time t_s joins the flying swarm (started again, say)
    rather than engaging with the others at t = 0."""
    if t_s > JOIN_AFTER_S:
        log.info("agent %d: joining the swarm at t = %.3f s (real time)", label, t_s)
        return True
    return False


def step_index(t_s: float, dt_s: float, last_step: int) -> tuple[int, bool]:
    """The swarm's step index for a step at t_s (a restarted agent goes on with it), at least
    one more than the last step's; and whether to publish it: a message whose step is more than
    a step from t / dt would be refused, so such a step (a state less than half a period newer)
    is not published."""
    k = max(int(round(t_s / dt_s)), last_step + 1, 0)
    return k, abs(t_s - k * dt_s) <= dt_s


def runs_ahead(t_s: float, dt_s: float, last_step: int) -> bool:
    """Whether the next index, last_step + 1, is more than a step ahead of a state at t_s: the
    stamp clock moved back (a faster delivery seen) after that index was taken. Such a state is
    not stepped on; the index waits for the time to catch up. Stepped on, it would take the next
    index, and so would every state after it: none of their messages would be published, until
    a push the autopilot skipped let the index catch up (at a steady push rate, never)."""
    return (last_step + 1) * dt_s - t_s > dt_s


class RealtimeLoop:
    """Runs ``agent`` (bridge/nodes/agent.py, on a vehicle) in real time to the run's end."""

    def __init__(self, agent) -> None:
        """agent: the bridge.nodes.agent.Agent whose step this drives."""
        self.a = agent
        self.link = agent.link
        self.opt = agent.opt
        self.dt = agent.dt
        self._state_asked_s = -math.inf  # when a silent autopilot was last asked for its state (wall, monotonic)

    def run(self, progress=None) -> None:
        a, link = self.a, self.link
        now = swarm_clock(self.opt)
        a.now_s = now()
        try:
            tel = link.wait_telemetry(None, self.opt.link_timeout_s)
        except LinkError as exc:
            raise AgentError(str(exc)) from None
        link.stop_unread_streams()
        joining = joins_late(now(), a.label)
        if joining:
            self.listen(now, JOIN_LISTEN_S)
        else:
            self._engage(now, tel)
        # The vehicle's agent steps on each new state its autopilot pushes (once per outer
        # period in OFFBOARD), or on the clock when the push is late by LATE_PUSH_PERIODS. A step
        # is stamped with the time its own state was sampled, on the swarm clock: the autopilot's
        # clock (time_boot_ms) plus an offset learnt as the smallest receipt-minus-stamp seen.
        # Stamping with the wall time of the step instead would give each agent's state a random
        # lag of up to an outer period, and neighbours' relative positions a noise of |v| x lag
        # that sig^a1 of (19) turns into thrust chatter.
        last_stamp = tel.time_boot_ms
        last_new_wall = time.monotonic()
        first = True
        out = None  # the last step's output (its setpoint is sent again while no new state comes)
        last_loop_wall = time.monotonic()
        while True:
            give_up = now() + LATE_PUSH_PERIODS * self.dt
            while link.telemetry.time_boot_ms == last_stamp and (left := give_up - now()) > 0:
                link.poll(left)  # returns with the first message that comes (the push, or another)
            link.drain()  # a backlog (after a stall): use the newest state
            if time.monotonic() - last_loop_wall > STALL_S:  # this process was stalled:
                link.request_state_nowait()  # the mode may have changed meanwhile: ask for a heartbeat
            tel = link.telemetry
            if tel.time_boot_ms != last_stamp:
                last_stamp, last_new_wall = tel.time_boot_ms, time.monotonic()
            else:
                self._autopilot_silent(time.monotonic() - last_new_wall)
                if out is not None:
                    # No new state within LATE_PUSH_PERIODS (a late push): nothing new to compute.
                    # Keep the setpoint stream going and wait again. A step on the old state would
                    # take the next step index, so the steps after it would run one index ahead of
                    # their state time, and every receiver would drop their messages
                    # (|t - k dt| > dt) until a skipped push let the index catch up.
                    a.setpoint(tel.time_boot_ms, out)
                    last_loop_wall = time.monotonic()
                    continue
            t = a.clock.state_time(tel.time_boot_ms, now())
            if t > self.opt.duration_s + 0.5 * self.dt:
                break
            if out is not None and runs_ahead(t, self.dt, a.step):
                a.setpoint(tel.time_boot_ms, out)  # this state's index is taken: the last setpoint again
                last_loop_wall = time.monotonic()
                continue
            k, publish = step_index(t, self.dt, a.step)
            a.now_s = t
            newest = {j: a.feed.latest(j) for j in a.neighbours}
            inbox = a.trusted(t, newest) if a.label != 0 else {}
            if first and joining:
                a.join_estimate(t, inbox)
            out = a.compute(k, t, tel, inbox)
            a.setpoint(tel.time_boot_ms, out)
            a.logs.row(k, t, tel.p_enu_m, tel.v_enu_mps, tel.att_rad, out, tel.time_boot_ms)
            if publish:
                a.publish(out.message)
            a.engagement.watch_mode(t, joining and first)
            first = False
            last_loop_wall = time.monotonic()
            a.step = k
            if progress:
                progress(min(k, a.n_steps), a.n_steps)

    def _engage(self, now, tel) -> None:
        """Until t = 0, and for at least stream_setpoints setpoints and OFFBOARD_STREAM_S (PX4
        enters OFFBOARD only once setpoints stream): publish the initial message, stream a level
        hover setpoint; then OFFBOARD and arm."""
        a, link = self.a, self.link
        if a.label == 0:
            initial = a.core.step(-1, 0.0, np.array(tel.p_enu_m), np.array(tel.v_enu_mps)).message
        else:
            initial = a.core.initial_message(0.0, tel.p_enu_m, tel.v_enu_mps)
        hover = (0.0, tel.att_rad[1], 0.0)
        sent, first_wall = 0, time.monotonic()
        while now() < 0.0 or sent < self.opt.stream_setpoints or time.monotonic() - first_wall < OFFBOARD_STREAM_S:
            a.publish(initial)
            link.send_attitude_target(0, hover, a.link_hover_norm())
            sent += 1
            self.listen(now, SETPOINT_PERIOD_S)
        check_clock_skew(a.label, a.feed.clock_offset_s, self.opt.max_clock_skew_s)
        a.engagement.engage_realtime(tel.att_rad[1], now)

    def listen(self, now, duration_s: float) -> None:
        """Spend duration_s [wall s] handling what arrives, instead of sleeping: each of the
        autopilot's messages at once (its state's stamp and the time it came teach the stamp
        clock the fastest delivery), and the neighbours' samples within LISTEN_POLL_S
        (EstimateBus.listen: their router stamps are compared on arrival). now: the swarm clock."""
        a, link = self.a, self.link
        deadline = time.monotonic() + duration_s
        while (left := deadline - time.monotonic()) > 0:
            if link.poll(min(LISTEN_POLL_S, left)) is not None:
                a.clock.state_time(link.telemetry.time_boot_ms, now())
            a.feed.listen(0.0)

    def _autopilot_silent(self, silent_s: float) -> None:
        """No new state from the autopilot for silent_s of wall time. Ask for one every
        ASK_STATE_AFTER_S (a retry); past link_timeout_s, end the agent naming the autopilot."""
        if silent_s > self.opt.link_timeout_s:
            raise AgentError(f"agent {self.a.label}: vehicle {self.a.label}'s autopilot stopped answering: no "
                             f"telemetry for {silent_s:.1f} s (link timeout {self.opt.link_timeout_s:g} s)")
        wall = time.monotonic()
        if silent_s > ASK_STATE_AFTER_S and wall - self._state_asked_s >= ASK_STATE_AFTER_S:
            self._state_asked_s = wall
            log.warning("agent %d: no telemetry from the autopilot for %.1f s; asking again", self.a.label, silent_s)
            self.link.request_state_nowait()
