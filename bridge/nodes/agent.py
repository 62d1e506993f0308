"""An agent process: one vehicle's outer loop between its autopilot (MAVLink) and its
neighbours (Zenoh).

Reads: its own vehicle's telemetry (position, velocity, attitude: the autopilot's report,
with sensor noise not the truth) over MAVLink; its neighbours' EstimateMessages from the bus
(followers: only the graph's neighbours). Publishes: SET_ATTITUDE_TARGET to its autopilot (or,
for a controller's Velocity or Position, SET_POSITION_TARGET_LOCAL_NED, flown by the autopilot's
position controller); its
own EstimateMessage each outer step; and its logs (bridge/nodes/logs.py). The numerical core is a
controller (agents/controller.py: the paper's follower or leader, or a user's class named by
--controller or the scenario's [controller]), built by sim/controllers.py as the reference
simulator builds it; a controller that fails raises ControllerError (the vehicle, the step, the
traceback), which ends the agent (bridge/cli/agent.py).

Kinds: ``follower`` (label >= 1), ``leader`` (label 0 on its own autopilot), ``virtual``
(label 0, the trajectory alone, no vehicle: bridge/nodes/virtual_leader.py), and the leader whose
vehicle flies a mission (it sends no setpoint: bridge/nodes/mission_leader.py).

Neighbours (docs/design/faults-network.md): the agent steers only by the neighbours it trusts
now (agents/trust.py): one whose newest message is older than the scenario's bound, or whose
liveliness token is gone, is out of the sums until fresh messages come back; with none left
the vehicle holds. Every field received is validated (the bus and the offboard link count and
drop bad ones; nothing raises).

This module holds the agent's step (what both clocks do each outer step); the loops that drive
it are bridge/nodes/lockstep_loop.py and bridge/nodes/realtime_loop.py (docs/design/time.md),
the OFFBOARD engagement bridge/nodes/engagement.py, and what the scenario schedules for it
bridge/nodes/agent_schedule.py.
"""
from __future__ import annotations

import logging
import math

import numpy as np

from agents.controller import ControllerError
from agents.follower import OuterOutput
from agents.hosted_controller import TargetOutput
from agents.leader import ReportedLeader
from agents.messages import EstimateMessage
from agents.trust import NeighbourTrust, formation_error_m
from bridge.bus.inbox import BusTimeout
from bridge.mavlink.offboard_endpoint import LinkError
from bridge.mavlink.offboard_telemetry import Telemetry
from bridge.nodes.agent_options import AgentError, AgentOptions
from bridge.nodes.agent_schedule import (own_faults)
from bridge.nodes.engagement import Engagement
from bridge.nodes.lockstep_loop import LockstepLoop, StepGate
from bridge.nodes.logs import AgentLogs
from bridge.nodes.mission_leader import MissionLeaderLockstep, MissionLeaderRealtime
from bridge.nodes.realtime_loop import RealtimeLoop
from bridge.nodes.virtual_leader import VirtualLeader
from sim.controllers import build_controller
from sim.mission_leader import flies_mission
from sim.reference import step_error
from sim.scenario import Scenario

log = logging.getLogger("formation.agent")

# Lockstep, after step 0: how many link timeouts a neighbour may be silent before it is a hang.
NEIGHBOUR_WAIT_LINK_TIMEOUTS = 2.0
THRUST_NORM_ROUNDING = 1e-9  # a normalised thrust over 1 by at most this is rounding, not a setpoint too strong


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
    choice), the same the reference simulator steps; a leader whose vehicle flies a mission steps
    none: it publishes what its vehicle reports (agents/leader.py ReportedLeader)."""
    if flies_mission(scenario, label):
        return ReportedLeader()
    return build_controller(scenario, label)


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
        self.logs = AgentLogs(options.out_dir, label, self._own_offset_m, append=options.join_step > 0)
        self.step = -1
        self.now_s = 0.0  # the agent's sim time now (the bus refuses messages far in its future)
        self._last_published: EstimateMessage | None = None
        self.clock = StampClock()  # real time: autopilot stamps -> swarm time
        self.faults = own_faults(scenario, label, options.join_step, options.lockstep)
        self.engagement = Engagement(link, label, options, scenario.reengage_offboard, self.link_hover_norm())

    # -- the step: what both clocks do --------------------------------------------------------
    def publish(self, msg: EstimateMessage) -> None:
        self._last_published = msg
        self.feed.publish(msg)

    def _republish(self) -> None:
        """While waiting: a message published before a peer's subscription exists is lost; the
        receivers drop the repeats as stale."""
        if self._last_published is not None:
            self.feed.publish(self._last_published)

    def step_inbox(self, k: int) -> dict:
        """Lockstep: the neighbours' newest delivered messages at step k (waiting for them)."""
        if self.gate is not None:
            self.gate.wait_for(k)
        self.now_s = k * self.dt
        # The first steps may wait start_timeout_s: the swarm's other hosts may start later.
        # Later, NEIGHBOUR_WAIT_LINK_TIMEOUTS link timeouts: a neighbour may itself be waiting
        # link_timeout_s for its dead autopilot (then its token goes and it is dropped), and the
        # swarm's steps wait on one another, so a live neighbour's silence is only a hang past that.
        timeout_s = max(self.opt.link_timeout_s, self.opt.start_timeout_s) if k <= 0 \
            else NEIGHBOUR_WAIT_LINK_TIMEOUTS * self.opt.link_timeout_s
        try:
            return self.feed.step_inbox(k, timeout_s, self._republish)
        except BusTimeout as exc:
            raise AgentError(str(exc)) from None

    def trusted(self, t: float, newest: dict) -> dict:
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

    def setpoint(self, t_ms: int, out: OuterOutput) -> None:
        """Send the step's setpoint to the autopilot, stamped t_ms: its attitude and thrust, or its
        position target (a Velocity or Position: bridge/mavlink/offboard.py send_position_target)."""
        if isinstance(out, TargetOutput):
            t = out.target
            self.link.send_position_target(t_ms, t.p_enu_m, t.v_enu_mps, t.yaw_rad)
            return
        norm = out.thrust_n / self.full_scale_n
        if norm > 1.0 + THRUST_NORM_ROUNDING:
            raise AgentError(f"agent {self.label}: thrust {out.thrust_n:.1f} N exceeds the MAVLink full scale "
                             f"{self.full_scale_n:.1f} N; fly the realistic profile over MAVLink")
        self.link.send_attitude_target(t_ms, out.att_d_rad, min(max(norm, 0.0), 1.0))

    def compute(self, k: int, t: float, tel: Telemetry, inbox: dict) -> OuterOutput:
        """The core's outer step k at t on the vehicle's state and the trusted inbox."""
        age = max((t - m.t_s for m in inbox.values()), default=0.0)
        self.logs.step_clock(k, t, age)
        try:
            return self.core.outer_step(k, t, np.array(tel.p_enu_m), np.array(tel.v_enu_mps), tel.att_rad, inbox)
        except ControllerError:
            raise
        except Exception as exc:  # a controller that makes its own messages (HostedController raises the above)
            raise step_error(self.core, k, t, exc) from exc

    def join_estimate(self, t: float, inbox: dict) -> None:
        """A replacement joining mid-run starts its observer from its trusted neighbours' estimates
        (brought to t), not from the scenario's initial values of long ago."""
        if self.label == 0 or not inbox or not hasattr(self.core, "set_estimate"):  # (a controller may keep none)
            return
        pe, ve = zip(*((m.predicted(t)[0], m.predicted(t)[1]) for m in inbox.values()))
        self.core.set_estimate(np.mean(pe, axis=0), np.mean(ve, axis=0), t)
        log.info("agent %d: joined at t=%.3f s, observer started from %d neighbour(s)", self.label, t, len(inbox))

    def link_hover_norm(self) -> float:
        """The level hover thrust as a fraction of the MAVLink full scale (at most 1)."""
        return min(self.s.vehicle(self.label).nominal_params.weight_n / self.full_scale_n, 1.0)

    def map_frame(self) -> None:
        """Before the first step: map the vehicle's local frame (PX4's: its own EKF origin) into the
        swarm's, by setting the autopilot's origin to the scenario's geodetic origin and reading it
        back (bridge/mavlink/offboard.py's adopt_swarm_origin). Taken, the positions pass unchanged
        (lockstep reproduces the reference exactly as before); refused (a replacement on an armed
        vehicle whose origin is elsewhere), they are converted through the origin read."""
        try:
            self.link.adopt_swarm_origin(self.s.origin, self.opt.link_timeout_s)
        except LinkError as exc:
            raise AgentError(f"agent {self.label}: reading the vehicle's local origin: {exc}") from None

    # -- the loops -----------------------------------------------------------------------------
    def run_lockstep(self, progress=None) -> None:
        """Step to the run's end in lockstep; progress(k, n) after each step."""
        if self.link is None:
            return VirtualLeader(self).run_lockstep(progress)
        self.map_frame()
        if isinstance(self.core, ReportedLeader):
            return MissionLeaderLockstep(self).run(progress)
        return LockstepLoop(self).run(progress)

    def run_realtime(self, progress=None) -> None:
        """Step to the run's end in real time; progress(k, n) after each step."""
        if self.link is None:
            return VirtualLeader(self).run_realtime(progress)
        self.map_frame()
        if isinstance(self.core, ReportedLeader):
            return MissionLeaderRealtime(self).run(progress)
        return RealtimeLoop(self).run(progress)

    def close(self) -> None:
        """Write what the run directory keeps of this agent (appending, for a replacement)."""
        self.logs.close(self.trust.changes if self.trust else [], self._input_counters)

    def _input_counters(self) -> dict:
        """What came in and how it fared: the bus's and the link's counters, the re-engagements."""
        return {"received": dict(self.feed.received), "dropped": dict(self.feed.dropped),
                "emulated_lost": dict(self.feed.emulated_lost),
                "telemetry_rejected": dict(self.link.rejected) if self.link is not None else {},
                "setpoints_resent": self.link.resent if self.link is not None else 0,
                "reengagements": self.engagement.reengagements,
                # swarm t = autopilot stamp + this (0 in lockstep): to read its logs on the swarm's clock
                "autopilot_clock_offset_s": (0.0 if self.opt.lockstep or not math.isfinite(self.clock.offset_s)
                                             else self.clock.offset_s)}
