"""Lockstep for an agent on a vehicle (a follower, or the leader on its own autopilot).

Step k at t_k = k / outer_rate needs the vehicle's telemetry stamped t_k and the neighbours'
messages of step k-1 (``EstimateBus.step_inbox``, the emulated network on whole steps); the
setpoint for t_k advances the autopilot to t_k+1, and is sent again if its reply does not come
(a lost datagram). Scheduled faults take effect at step boundaries: a killed agent ends abruptly
at its step; a stopped one stays silent (no estimates, no setpoints) while it keeps its vehicle
on the swarm's clock with ticks; a replacement (``join_step``) keeps the vehicle on the clock
until it joins. See docs/design/time.md and docs/design/faults-network.md.
"""
from __future__ import annotations

import logging
import os
import threading
import time

import numpy as np

from agents.follower import OuterOutput
from bridge.mavlink.offboard_endpoint import LinkError
from bridge.mavlink.offboard_telemetry import Telemetry
from bridge.nodes.agent_options import AgentError
from bridge.nodes.agent_schedule import bus_neighbours
from bridge.nodes.protocol import ExitCode
from sim.faults import NEVER
from sim.network import rejoin_steps

log = logging.getLogger("formation.agent")

DIE_FLUSH_S = 0.2  # wall time a scheduled kill leaves Zenoh's sender thread to put the last message out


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


def die(label: int, k: int) -> None:
    """A scheduled kill (lockstep): the process ends abruptly, as SIGKILL would, once its
    last message (step k - 1) is out: Zenoh sends from its own thread, and the schedule
    says the neighbours have that message (else they would, by a race, see this agent gone
    while they wait for it, and the run would not be reproducible)."""
    log.warning("agent %d: scheduled kill at step %d: ending abruptly", label, k)
    for h in logging.getLogger().handlers:
        h.flush()
    time.sleep(DIE_FLUSH_S)
    os._exit(ExitCode.KILLED)


class LockstepLoop:
    """Runs ``agent`` (bridge/nodes/agent.py, on a vehicle) in lockstep to the run's last step."""

    def __init__(self, agent) -> None:
        """agent: the bridge.nodes.agent.Agent whose step this drives."""
        self.a = agent
        self.link = agent.link
        self.opt = agent.opt
        self.dt = agent.dt

    def run(self, progress=None) -> None:
        a, faults = self.a, self.a.faults
        start = self.opt.join_step
        if start:
            tel, inbox, out = self._join(start, progress)
            if tel is None:
                return
        else:
            tel, inbox, out = self._engage()
        for k in range(start, a.n_steps + 1):
            t = k * self.dt
            if k == faults.exit_step:
                die(a.label, k)
            if k > start:
                newest = a.step_inbox(k)
                if faults.silent(k):
                    tel = self._silent_step(k, tel, progress)
                    continue
                inbox = a.trusted(t, newest)
                out = a.compute(k, t, tel, inbox)
                if faults.resumes(k):
                    a.engagement.check_mode_lockstep(k, t, "resuming after a stop")
            a.logs.row(k, t, tel.p_enu_m, tel.v_enu_mps, tel.att_rad, out, tel.time_boot_ms)
            a.publish(out.message)
            a.step = k
            if progress:
                progress(k, a.n_steps)
            if k == a.n_steps:
                break
            if a.engagement.reengage_due(k):
                a.engagement.select_offboard_lockstep(k, t)
            tel = self._exchange_setpoint(int(round(t * 1000)), out, int(round((k + 1) * self.dt * 1000)))

    def _engage(self):
        """Step 0 and engagement: the disarmed vehicle is frozen at t = 0 and answers each
        setpoint stamped 0 with its state; stream them, select OFFBOARD, arm."""
        a = self.a
        tel = self._probe_state()
        if a.label != 0:
            a.publish(a.core.initial_message(0.0, tel.p_enu_m, tel.v_enu_mps))
        else:
            a.publish(a.core.step(-1, 0.0, np.array(tel.p_enu_m), np.array(tel.v_enu_mps), tel.att_rad[1]).message)
        newest = a.step_inbox(0)
        inbox = a.trusted(0.0, newest) if a.label != 0 else {}
        out = a.compute(0, 0.0, tel, inbox)
        a.engagement.engage_lockstep(lambda: self._exchange_setpoint(0, out, 0))
        return tel, inbox, out

    def _join(self, start: int, progress):
        """A replacement: keep the vehicle on the swarm's clock until the join step, then join
        (observer from the neighbours, OFFBOARD again). Returns (None, None, None) for a
        replacement that never joins (it only keeps the clock, to the end of the run)."""
        a = self.a
        tel = self._catch_up(start, progress)
        if tel is None:
            return None, None, None
        t = start * self.dt
        inbox = a.trusted(t, a.step_inbox(start))
        a.join_estimate(t, inbox)
        out = a.compute(start, t, tel, inbox)
        a.engagement.check_mode_lockstep(start, t, "joining")
        return tel, inbox, out

    def _catch_up(self, start: int, progress) -> Telemetry | None:
        """A replacement keeps the vehicle on the swarm's clock (ticks from the step it is at)
        until the join step; returns the vehicle's state there, or None for a replacement that
        never joins (it only keeps the clock, to the end of the run)."""
        a = self.a
        try:
            tel = self.link.wait_telemetry(None, self.opt.link_timeout_s)
        except LinkError as exc:
            raise AgentError(str(exc)) from None
        k_ap = int(round(tel.time_boot_ms / 1000.0 / self.dt))
        end = min(start, a.n_steps + 1)
        restart, _ = rejoin_steps(a.s.network, a.label, bus_neighbours(a.s, a.label, True), self.dt, end)
        log.info("agent %d: replacement at step %d, keeping the vehicle's clock until step %s", a.label, k_ap,
                 start if start < NEVER else "the end")
        joins = start < NEVER and start <= a.n_steps
        for k in range(k_ap, end):
            # Until `restart` it needs no one's messages (the neighbours may be far ahead, or done);
            # from there on it takes them in as a receiver present all along would, so that what
            # the join step sees does not depend on when this process came up.
            if joins and k == min(restart, k_ap):
                a.feed.restart_step_inbox()
            if joins and k >= restart:
                a.step_inbox(k)
            elif not a.feed.pace(k, self.opt.link_timeout_s):
                log.warning("agent %d: step %d: the neighbours did not reach it within %g s; the vehicle's "
                            "clock goes on", a.label, k, self.opt.link_timeout_s)
            tel = self._silent_step(k, tel, progress)
        return tel if joins else None

    def _silent_step(self, k: int, tel: Telemetry, progress) -> Telemetry:
        """A step with nothing sent to neighbours or as a setpoint: the vehicle's clock goes on."""
        a = self.a
        a.logs.step_clock(k, k * self.dt)
        a.logs.row(k, k * self.dt, tel.p_enu_m, tel.v_enu_mps, tel.att_rad, None, tel.time_boot_ms)
        if progress:
            progress(min(k, a.n_steps), a.n_steps)
        return self._tick(k) if k < a.n_steps else tel

    # -- the exchanges with the autopilot: each waits for the state its message advances to ---
    def _exchange(self, send, expect_ms: int) -> Telemetry:
        try:
            return self.link.exchange(send, expect_ms, self.opt.resend_s, self.opt.link_timeout_s)
        except LinkError as exc:
            raise AgentError(str(exc)) from None

    def _exchange_setpoint(self, k_stamp_ms: int, out: OuterOutput, expect_ms: int) -> Telemetry:
        return self._exchange(lambda: self.a.setpoint(k_stamp_ms, out), expect_ms)

    def _tick(self, k: int) -> Telemetry:
        """The vehicle one outer period on with no setpoint (it keeps the swarm's clock)."""
        ms, nxt = int(round(k * self.dt * 1000)), int(round((k + 1) * self.dt * 1000))
        return self._exchange(lambda: self.link.send_tick(ms), nxt)

    def _probe_state(self) -> Telemetry:
        """The frozen vehicle's state at t = 0: a level hover setpoint stamped 0 is answered with it."""
        return self._exchange(lambda: self.link.send_attitude_target(0, (0.0, 0.0, 0.0), self.a.link_hover_norm()), 0)
