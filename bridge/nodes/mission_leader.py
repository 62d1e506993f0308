"""The leader's agent when its vehicle flies a mission (sim/mission_leader.py): it sends no
setpoint. Its autopilot holds the scenario's mission from boot (bridge/cli/autopilot.py); at
t = 0 the agent selects AUTO.MISSION (MAV_CMD_DO_SET_MODE) and arms, then each outer step reads
its vehicle's telemetry and publishes the leader's message (agents/leader.py ``ReportedLeader``:
the reported position and velocity, the acceleration from the velocity's difference).

Lockstep: the vehicle keeps to the swarm's clock by ticks (LOCKSTEP_TICK, as a stopped agent's
does: bridge/nodes/lockstep_loop.py), one outer period each, answered with the state the next
step reads; the leader paces on its children's messages as any agent on a vehicle does. A
scheduled kill ends it at its step, a stop leaves it silent while the ticks go on, a replacement
ticks the vehicle up to its join step (its mission went on meanwhile) and publishes again.
Real time: the agent subscribes to its vehicle's state at the outer rate
(MAV_CMD_SET_MESSAGE_INTERVAL) and publishes each new state, stamped with its sample time on the
swarm clock. It never selects OFFBOARD again, nor AUTO.MISSION: a ground station may upload and
start another mission, or fly the leader in any mode, while the swarm runs, and the followers keep
formation on whatever it flies. See docs/guide/missions.md.
"""
from __future__ import annotations

import logging
import time

from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink.link import STATE_IDS
from bridge.mavlink.offboard_endpoint import LinkError
from bridge.mavlink.offboard_telemetry import Telemetry
from bridge.nodes.agent_options import AgentError
from bridge.nodes.engagement import SETPOINT_PERIOD_S, check_clock_skew
from bridge.nodes.lockstep_loop import LockstepLoop, die
from bridge.nodes.realtime_loop import (JOIN_LISTEN_S, LATE_PUSH_PERIODS, RealtimeLoop, joins_late, runs_ahead,
                                        step_index, swarm_clock)
from sim.modes import Mode

log = logging.getLogger("formation.agent")

US_PER_S = 1e6  # MAV_CMD_SET_MESSAGE_INTERVAL's interval is in microseconds
CLOCK_LISTEN_S = 2 * SETPOINT_PERIOD_S  # real time, at t = 0: how long it listens to its bus before checking its clock


def start_mission(link, label: int) -> None:
    """AUTO.MISSION, then arm (the vehicle holds its mission already)."""
    try:
        link.command(mavlink.MAV_CMD_DO_SET_MODE, (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Mode.MISSION.main_mode,
                                                   Mode.MISSION.sub_mode))
        link.arm()
    except LinkError as exc:
        raise AgentError(f"agent {label}: starting the mission: {exc}") from None
    log.info("agent %d: the vehicle flies its mission (AUTO.MISSION, armed)", label)


def reported_step(a, k: int, t: float, tel: Telemetry, publish: bool = True) -> None:
    """Step k at t of agent ``a`` (its core a ReportedLeader): the message of the state read,
    logged and (if publish) published."""
    msg = a.core.message(k, t, tel.p_enu_m, tel.v_enu_mps)
    a.logs.step_clock(k, t)
    a.logs.row(k, t, tel.p_enu_m, tel.v_enu_mps, tel.att_rad, None, tel.time_boot_ms)
    if publish:
        a.publish(msg)


def wait_state(link, timeout_s: float) -> Telemetry:
    """The vehicle's state now (asked for: nothing streams to the agent in lockstep)."""
    try:
        return link.wait_telemetry(None, timeout_s)
    except LinkError as exc:
        raise AgentError(str(exc)) from None


class MissionLeaderLockstep(LockstepLoop):
    """Runs ``agent`` (label 0 on a vehicle with a mission, its core a ReportedLeader) in lockstep:
    the vehicle on by ticks (``LockstepLoop._tick``), a replacement catching up as a follower's
    does (``LockstepLoop._catch_up``: the vehicle flew on, its mission too, while no agent ticked it)."""

    def run(self, progress=None) -> None:
        a, faults = self.a, self.a.faults
        start = self.opt.join_step
        if start:
            tel = self._catch_up(start, progress)
            if tel is None:
                return
            a.step_inbox(start)
        else:
            tel = wait_state(self.link, self.opt.link_timeout_s)
            a.publish(a.core.message(-1, 0.0, tel.p_enu_m, tel.v_enu_mps))
            a.step_inbox(0)  # its children are up and have published their initial messages
            start_mission(self.link, a.label)
        for k in range(start, a.n_steps + 1):
            t = k * self.dt
            if k == faults.exit_step:
                die(a.label, k)
            if k > start:
                a.step_inbox(k)
            if faults.silent(k):
                tel = self._silent_step(k, tel, progress)
                continue
            reported_step(a, k, t, tel)
            a.step = k
            if progress:
                progress(k, a.n_steps)
            if k < a.n_steps:
                tel = self._tick(k)


class MissionLeaderRealtime(RealtimeLoop):
    """Runs ``agent`` (label 0 on a vehicle with a mission, its core a ReportedLeader) in real time:
    a silent autopilot is asked again, then ends the agent, as a follower's (``RealtimeLoop``)."""

    def run(self, progress=None) -> None:
        a, link = self.a, self.link
        now = swarm_clock(self.opt)
        a.now_s = now()
        tel = wait_state(link, self.opt.link_timeout_s)
        link.stop_unread_streams()
        self._subscribe_state()
        if joins_late(now(), a.label):
            self.listen(now, JOIN_LISTEN_S)  # the stamps' clock offset learnt before the first step
        else:
            initial = a.core.message(-1, 0.0, tel.p_enu_m, tel.v_enu_mps)
            while now() < 0.0:  # until t = 0: the initial message; the stamps' clock offset learnt meanwhile
                a.publish(initial)
                link.poll(SETPOINT_PERIOD_S if now() < -SETPOINT_PERIOD_S else max(-now(), 0.0))
                a.clock.state_time(link.telemetry.time_boot_ms, now())
            a.feed.listen(CLOCK_LISTEN_S)  # its followers' stamps, handled as they arrive (its waits were the link's)
            check_clock_skew(a.label, a.feed.clock_offset_s, self.opt.max_clock_skew_s)
            start_mission(link, a.label)
        last_stamp, last_new_wall = None, time.monotonic()
        while True:
            give_up = now() + LATE_PUSH_PERIODS * self.dt
            while link.telemetry.time_boot_ms == last_stamp and (left := give_up - now()) > 0:
                link.poll(left)
            link.drain()  # a backlog: the newest state
            tel = link.telemetry
            if tel.time_boot_ms == last_stamp:
                self._autopilot_silent(time.monotonic() - last_new_wall)
                continue
            last_stamp, last_new_wall = tel.time_boot_ms, time.monotonic()
            t = a.clock.state_time(tel.time_boot_ms, now())
            if t > self.opt.duration_s + 0.5 * self.dt:
                break
            if runs_ahead(t, self.dt, a.step):
                continue  # this state's index is taken (the stamp clock moved back): the index waits
            k, publish = step_index(t, self.dt, a.step)
            a.now_s = t
            reported_step(a, k, t, tel, publish)
            a.step = k
            if progress:
                progress(min(k, a.n_steps), a.n_steps)

    def _subscribe_state(self) -> None:
        """The vehicle's state (STATE_IDS) streamed to this link at the outer rate."""
        interval_us = US_PER_S * self.dt
        for msg_id in STATE_IDS:
            try:
                self.link.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us))
            except LinkError as exc:
                raise AgentError(f"agent {self.a.label}: subscribing to the vehicle's state: {exc}") from None
