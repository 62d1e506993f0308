"""The leader on a mission: its autopilot flies the scenario's mission (AUTO.MISSION), its agent
publishes what the autopilot reports (agents/leader.py ``ReportedLeader``).

``build_autopilot`` is vehicle ``label``'s autopilot core as the autopilot process builds it
(bridge/cli/autopilot.py): the plant's truth, its wind and sensor noise from the scenario's
seed, and for a leader with a mission that mission stored, as a PX4 vehicle keeps the mission
it was given. ``MissionLeaderFlight`` is that core in the reference simulator (sim/reference.py):
selected into AUTO.MISSION and armed at t = 0 from its start, as the leader's agent commands it
over MAVLink (bridge/nodes/mission_leader.py), then stepped one outer period at a time with no
setpoint, as the agent's lockstep ticks step it: the same code on the same inputs, so a lockstep
run reproduces it.
"""
from __future__ import annotations

import numpy as np

from agents.leader import ReportedLeader
from agents.messages import EstimateMessage
from sim.autopilot import Autopilot, AutopilotConfig
from sim.modes import Mode
from sim.scenario import Scenario, ScenarioError

LEADER = 0  # the leader's label


def flies_mission(s: Scenario, label: int) -> bool:
    """Whether vehicle ``label`` is a leader with a mission to fly."""
    return label == LEADER and s.leader_kind == "vehicle" and bool(s.mission)


def autopilot_config(s: Scenario, label: int) -> AutopilotConfig:
    """Vehicle ``label``'s autopilot configuration from the scenario (sys_id label + 1)."""
    spec = s.vehicle(label)
    return AutopilotConfig(params=spec.params, initial=spec.initial, gains=s.attitude, diff=s.differentiator,
                           inner_rate_hz=s.inner_rate_hz, outer_rate_hz=s.outer_rate_hz,
                           thrust_full_scale_n=s.mavlink_thrust_full_scale_n(label), sys_id=label + 1,
                           ground_z_enu_m=s.ground_z_m, model=spec.nominal, plant=spec.plant,
                           wind=s.disturbance.wind, sensor=spec.sensor, seed=s.disturbance.seed, label=label)


def build_autopilot(s: Scenario, label: int) -> Autopilot:
    """Vehicle ``label``'s autopilot core; a leader with a mission has it stored (ScenarioError
    if the core refuses it)."""
    core = Autopilot(autopilot_config(s, label))
    if flies_mission(s, label):
        why = core.set_mission(s.mission)
        if why is not None:
            raise ScenarioError(f"mission: {why}")
    return core


def start_mission(core: Autopilot) -> str | None:
    """AUTO.MISSION selected, then armed (what the agent sends: MAV_CMD_DO_SET_MODE, then
    MAV_CMD_COMPONENT_ARM_DISARM); None if both were taken, else why not."""
    return core.request_mode(Mode.MISSION) or core.arm()


class MissionLeaderFlight:
    """The mission leader in the reference simulator: its autopilot core and its agent's message."""

    def __init__(self, s: Scenario) -> None:
        self.core = build_autopilot(s, LEADER)
        why = start_mission(self.core)
        if why is not None:
            raise ScenarioError(f"mission: the leader's autopilot refused to start it: {why}")
        self.agent = ReportedLeader()

    @property
    def state_vector(self) -> np.ndarray:
        """The leader's true 12-state (ENU position and velocity first)."""
        return self.core.inner.state_vector

    def message(self, k: int, t_s: float) -> EstimateMessage:
        """The agent's step-k message: the state the autopilot reports now."""
        m = self.core.measured_state
        return self.agent.message(k, t_s, m.p_enu_m, m.v_enu_mps)

    def advance(self) -> None:
        """One outer period with no setpoint (the agent's lockstep tick)."""
        self.core.step(self.core.steps_per_outer)
