"""OFFBOARD for one vehicle: selecting it at the start and again after the vehicle left it.

PX4 enters OFFBOARD only while setpoints stream (one no older than COM_OF_LOSS_T, sim/modes.py),
and refuses it ("temporarily rejected") otherwise; offboard programs written for PX4 stream a
second or more before asking (older PX4 releases wanted that), and so does an agent: it works
against either, and asks again while it is refused. A vehicle that left OFFBOARD while its agent was away (a failsafe fired while the
agent was stopped or hung) is put back when the scenario's ``reengage_offboard`` says so, as
offboard programs written for PX4 do. Modes are read as sim.autopilot.Mode. See
docs/design/processes.md.
"""
from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink.offboard import CommandRefused
from bridge.mavlink.offboard_endpoint import LinkError
from bridge.nodes.agent_options import AgentError, AgentOptions
from sim.modes import Mode

log = logging.getLogger("formation.agent")

# Lockstep: how many rounds of stream_setpoints setpoints an agent streams, each followed by an
# OFFBOARD request, before a refusal ends it.
LOCKSTEP_OFFBOARD_ATTEMPTS = 5
# Real time: an agent streams at least this long before asking for OFFBOARD (as offboard programs
# for PX4 do: one fresh setpoint is PX4's rule now, more than a second was its older one), and
# asks again while it is refused.
OFFBOARD_STREAM_S = 1.2
OFFBOARD_RETRY_S = 0.5
OFFBOARD_ATTEMPTS = 6
SETPOINT_PERIOD_S = 0.02  # real time: the setpoint stream's period while OFFBOARD is not yet selected
REENGAGE_RETRY_S = 0.5  # real time: a vehicle out of OFFBOARD is asked again this often (wall s)


def check_clock_skew(label: int, offset_s: float | None, bound_s: float) -> None:
    """Real time across hosts: refuse to engage (AgentError) when this host's clock, as the
    router's stamps on the neighbours' messages show it (``offset_s``, bridge/bus/zenoh_bus.py),
    is more than ``bound_s`` off the router's. The swarm clock is the launcher's epoch read by each
    host's wall clock: an offset between hosts shifts every neighbour estimate in time, which
    the prediction turns into position errors (benchmarks/bench_multihost.py measures it).
    Nothing to check without a router (offset None: one machine, one clock) or with the bound at 0."""
    if offset_s is None or bound_s <= 0:
        return
    if abs(offset_s) > bound_s:
        raise AgentError(f"agent {label}: this host's clock is {offset_s * 1e3:+.1f} ms off the Zenoh router's "
                         f"(bound {bound_s * 1e3:g} ms): synchronise the hosts' clocks (NTP, PTP), or run in lockstep, "
                         "which needs no clock")
    log.info("agent %d: clock %+.2f ms off the router's (bound %g ms)", label, offset_s * 1e3, bound_s * 1e3)


class Engagement:
    """Selects OFFBOARD on vehicle ``label``'s autopilot over ``link`` (an OffboardLink) and arms
    it; counts the re-engagements (``reengagements``, in the agent's input counters)."""

    def __init__(self, link, label: int, options: AgentOptions, reengage: bool, hover_norm: float) -> None:
        """reengage: the scenario's reengage_offboard; hover_norm: the level hover thrust as a
        fraction of the MAVLink full scale."""
        self.link = link
        self.label = label
        self.opt = options
        self.reengage = reengage
        self.hover_norm = hover_norm
        self.engaged = False
        self.reengagements = 0
        self._reengage_at: int | None = None  # lockstep: the step at which to select OFFBOARD again
        self._reengage_sent_s = -math.inf  # real time: when OFFBOARD was last asked for (wall, monotonic)

    # -- lockstep ----------------------------------------------------------------------------
    def engage_lockstep(self, send_setpoint: Callable[[], None]) -> None:
        """Stream stream_setpoints setpoints (``send_setpoint`` sends one and waits for its
        reply), select OFFBOARD, arm; while OFFBOARD is refused, stream again and ask again."""
        for attempt in range(1, LOCKSTEP_OFFBOARD_ATTEMPTS + 1):
            for _ in range(self.opt.stream_setpoints):
                send_setpoint()
            try:
                self.link.set_offboard()
                break
            except LinkError as exc:
                if attempt == LOCKSTEP_OFFBOARD_ATTEMPTS or "refused" not in str(exc):
                    raise
                log.warning("agent %d: %s; streaming again", self.label, exc)
        self.link.arm()
        self.engaged = True
        log.info("agent %d: engaged in OFFBOARD at t = 0 (lockstep)", self.label)

    def check_mode_lockstep(self, k: int, t_s: float, why: str) -> None:
        """Ask the vehicle's mode now; if it left OFFBOARD and the scenario says so, plan to
        select it again after stream_setpoints steps of setpoints (``reengage_due``)."""
        try:
            custom_mode = self.link.current_mode(self.opt.link_timeout_s)
        except LinkError as exc:
            raise AgentError(str(exc)) from None
        if Mode.from_custom_mode(custom_mode) is Mode.OFFBOARD:
            return
        if self.reengage:
            self._reengage_at = k + self.opt.stream_setpoints
            log.warning("agent %d: t=%.3f s: %s, the vehicle is out of OFFBOARD (custom mode %d): selecting it "
                        "again at step %d", self.label, t_s, why, custom_mode, self._reengage_at)
        else:
            log.warning("agent %d: t=%.3f s: %s, the vehicle is out of OFFBOARD; reengage_offboard is off",
                        self.label, t_s, why)

    def reengage_due(self, k: int) -> bool:
        """Lockstep: whether OFFBOARD is to be selected again at step k."""
        return self._reengage_at == k

    def select_offboard_lockstep(self, k: int, t_s: float) -> None:
        """Lockstep: select OFFBOARD again and arm (the planned re-engagement)."""
        try:
            self.link.set_offboard()
            self.link.arm()
        except LinkError as exc:
            raise AgentError(f"agent {self.label}: re-engaging OFFBOARD at step {k}: {exc}") from None
        self._reengage_at = None
        self.reengagements += 1
        log.info("agent %d: t=%.3f s: OFFBOARD selected again", self.label, t_s)

    # -- real time ---------------------------------------------------------------------------
    def engage_realtime(self, yaw_rad: float, now: Callable[[], float]) -> None:
        """Once setpoints stream: select OFFBOARD (streaming a level hover at yaw_rad while it is
        refused) and arm. now: the swarm clock (for the log)."""
        hover = (0.0, yaw_rad, 0.0)
        self.link.keepalive = lambda: self.link.send_attitude_target(0, hover, self.hover_norm)
        self.request_offboard_streaming()
        self.link.arm()
        self.link.keepalive = None
        self.engaged = True
        log.info("agent %d: engaged in OFFBOARD at t = %.3f s (real time)", self.label, now())

    def request_offboard_streaming(self) -> None:
        """Real time: select OFFBOARD; while the autopilot answers "temporarily rejected" (no
        setpoint of the stream has reached it yet: an overloaded machine runs it late), keep
        the setpoints streaming (``link.keepalive``) and ask again, up to OFFBOARD_ATTEMPTS times."""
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
                    time.sleep(SETPOINT_PERIOD_S)

    def watch_mode(self, t_s: float, joined_now: bool) -> None:
        """Real time: a vehicle that left OFFBOARD while this agent was away is put back, once
        the setpoints stream again, asking every REENGAGE_RETRY_S
        until it is. joined_now: a replacement's first step (it takes the vehicle over)."""
        if joined_now:
            self.engaged = True
        offboard = self.link.in_offboard()
        if offboard is None or offboard or not self.engaged or not self.reengage:
            return
        wall = time.monotonic()
        if wall - self._reengage_sent_s >= REENGAGE_RETRY_S:
            if self._reengage_sent_s == -math.inf:
                log.warning("agent %d: t=%.3f s: the vehicle left OFFBOARD; selecting it again", self.label, t_s)
            self._reengage_sent_s = wall
            self.link.request_offboard_nowait()
            self.reengagements += 1
