"""The virtual leader: agent 0 as the trajectory alone (no vehicle, no autopilot), publishing its
closed-form state each outer step for the followers it feeds.

Lockstep: it needs no one's message, so it publishes LEADER_AHEAD_STEPS steps ahead of its
children and paces on them only to stay within that window. Real time: it steps on the swarm
clock. See docs/design/time.md.
"""
from __future__ import annotations

import time

from agents.messages import M_P, M_V, EstimateMessage
from bridge.nodes.engagement import SETPOINT_PERIOD_S, check_clock_skew
from bridge.nodes.lockstep_loop import die
from bridge.nodes.realtime_loop import joins_late, step_index, swarm_clock
from sim.faults import NEVER

# Lockstep: the virtual leader (a closed-form trajectory that needs no one's message) publishes
# this many steps ahead of the followers it feeds, which takes its hop off every step's critical
# path; they still hold it within this window (and a neighbour's samples wait in a ring of
# bridge/bus/zenoh_bus.py RECEIVE_CAPACITY, far more).
LEADER_AHEAD_STEPS = 8

_NO_ATTITUDE = (0.0, 0.0, 0.0)  # the series' attitude columns of a leader without a vehicle


class VirtualLeader:
    """Runs ``agent`` (bridge/nodes/agent.py, label 0 with no link) as the virtual leader."""

    def __init__(self, agent) -> None:
        """agent: the bridge.nodes.agent.Agent whose step this drives."""
        self.a = agent
        self.dt = agent.dt

    def _step(self, k: int, t: float, publish: bool = True) -> None:
        """Step k at sim time t: the trajectory's message, logged and (if publish) published."""
        a = self.a
        msg: EstimateMessage = a.core.message(k, t)
        a.logs.step_clock(k, t)
        a.logs.row(k, t, msg.flat[M_P:M_P + 3], msg.flat[M_V:M_V + 3], _NO_ATTITUDE, None)
        if publish:
            a.publish(msg)

    def run_lockstep(self, progress=None) -> None:
        a, faults = self.a, self.a.faults
        start = a.opt.join_step
        if not start:
            a.publish(a.core.message(-1, 0.0))
        ahead = LEADER_AHEAD_STEPS
        for k in range(start, a.n_steps + 1):
            t = k * self.dt
            if k == faults.exit_step:
                die(a.label, k)
            if a.gate is not None:
                a.gate.wait_for(k)  # a held swarm (bridge/api.py) holds the leader at its step too
            if k - ahead >= start:
                a.step_inbox(k - ahead)  # the followers it feeds have published step k - ahead - 1
            if faults.silent(k) or start >= NEVER:
                continue
            self._step(k, t)
            a.step = k
            if progress:
                progress(k, a.n_steps)
        for k in range(max(a.n_steps + 1 - ahead, start), a.n_steps + 1):
            a.step_inbox(k)  # stay (token up) until the followers have used every step

    def run_realtime(self, progress=None) -> None:
        a = self.a
        now = swarm_clock(a.opt)
        a.now_s = now()
        if not joins_late(now(), a.label):
            initial = a.core.message(-1, 0.0)
            while now() < 0.0:  # until t = 0: the initial message
                a.publish(initial)
                a.feed.listen(SETPOINT_PERIOD_S if now() < -SETPOINT_PERIOD_S else max(-now(), 0.0))
            check_clock_skew(a.label, a.feed.clock_offset_s, a.opt.max_clock_skew_s)
        next_t = max(now(), 0.0)
        while True:
            while (wait := next_t - now()) > 0:
                time.sleep(wait)  # one wake-up a step
            t = now()
            if t > a.opt.duration_s + 0.5 * self.dt:
                break
            k, publish = step_index(t, self.dt, a.step)
            a.now_s = t
            self._step(k, t, publish)
            a.step = k
            if progress:
                progress(min(k, a.n_steps), a.n_steps)
            next_t = (k + 1) * self.dt
