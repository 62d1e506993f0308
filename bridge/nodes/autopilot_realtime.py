"""The autopilot node's real-time pace: sim time follows the monotonic clock from the start,
and the inner loop runs at the scenario's inner rate in batches of whole outer periods
(docs/design/time.md).

The period [t_k, t_k+1) is integrated once the wall clock passes t_k+1. Its inner steps count
as late if the batch finished more than one outer period after t_k+1 (then the state at t_k+1
that telemetry and the agent see is more than one setpoint period stale).
"""
from __future__ import annotations

import math

from bridge.mavlink.link import STATE_IDS
from sim.modes import Mode


def late_periods(first_j: int, end_j: int, done_s: float, period_s: float) -> int:
    """How many of the outer periods first_j .. end_j - 1, integrated in one batch that finished
    done_s after the start, are late: period j is due at (j + 1) periods and late if the batch
    finished more than a period after that, i.e. done_s > (j + 2) periods."""
    y = done_s / period_s - 2.0
    return max(0, min(end_j, math.ceil(y)) - first_j)


class RealTimePacer:
    """Advances one AutopilotNode's core to the wall clock and sends what is due."""

    def __init__(self, node) -> None:
        self.node = node
        self._t0_wall: float | None = None

    def run_once(self) -> float:
        """Advance the core to the wall clock, send due telemetry; returns seconds to wait."""
        node = self.node
        now = node.wall_clock()
        if self._t0_wall is None:
            self._t0_wall = now
        core = node.core
        n_out = core.steps_per_outer
        period = n_out * core.dt_s
        due_steps = int((now - self._t0_wall) / period) * n_out
        first = core.steps
        # One outer period at a time: after a stall, the setpoints that queued up meanwhile are
        # read between periods and applied to the periods they were meant for, instead of the
        # whole backlog being flown open loop on the last setpoint.
        while core.steps < due_steps:
            if core.steps > first:
                node.poll(0.0)
            core.step(n_out)
            node.flush_events()
            # In OFFBOARD, push the new state to the offboard program at once (as the lockstep
            # reply does): an agent that steps on its arrival (PX4 modules run on their main
            # input) gets its setpoint into the very next outer period.
            link = node.offboard_link
            if core.mode is Mode.OFFBOARD and core.armed and link is not None and link.remote is not None:
                node.send_state(link)
                link.schedule.served(STATE_IDS, node.wall_clock())
        if due_steps > first:
            done = node.wall_clock()
            late = late_periods(first // n_out, due_steps // n_out, done - self._t0_wall, period)
            node.stats.late_steps += late * n_out
            node.stats.steps += due_steps - first
        nxt = node.send_due_telemetry(node.wall_clock())
        next_outer = self._t0_wall + (core.steps // n_out + 1) * period
        return min(nxt, next_outer) - node.wall_clock()
