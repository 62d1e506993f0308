"""The mission leader's message (agents/leader.py ReportedLeader): the reported state as the
followers' virtual leader, and the acceleration estimated from the velocity's difference; the
leader's autopilot core on its mission in the reference simulator (sim/mission_leader.py)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from agents.leader import ReportedLeader
from agents.messages import A_SLICE, P_EST_SLICE, P_SLICE, V_EST_RATE_SLICE, V_EST_SLICE, V_SLICE
from bridge.mavlink.mission_items import core_item
from bridge.mavlink.mission_service import MissionService
from bridge.mavlink.telemetry import TelemetryBuilder
from bridge.nodes.agent import build_core
from bridge.scenario.reader import load_scenario
from sim.controllers import PaperLeader
from sim.mission import MISSION_TYPE_MISSION, NAV_RETURN_TO_LAUNCH, NAV_TAKEOFF, MissionItem
from sim.mission_leader import MissionLeaderFlight, build_autopilot
from sim.modes import Mode
from sim.reference import ReferenceSimulator

DT_S = 0.004  # one outer step at 250 Hz


def test_the_message_is_the_reported_state_with_the_velocity_difference_as_acceleration():
    leader = ReportedLeader()
    first = leader.message(-1, 0.0, (1.0, 2.0, 3.0), (0.5, 0.0, -0.25))
    assert first.label == 0 and first.step == -1
    assert first.flat[A_SLICE] == (0.0, 0.0, 0.0)  # no earlier velocity: no estimate yet
    again = leader.message(0, 0.0, (1.0, 2.0, 3.0), (0.5, 0.0, -0.25))  # step 0 at the same t: kept
    assert again.flat[A_SLICE] == (0.0, 0.0, 0.0)
    msg = leader.message(1, DT_S, (1.002, 2.0, 2.999), (0.6, -0.1, -0.25))
    a = ((0.6 - 0.5) / DT_S, (-0.1 - 0.0) / DT_S, 0.0)
    assert msg.flat[A_SLICE] == pytest.approx(a, rel=1e-12)
    # In the shape of an estimate: p_est = p, v_est = v, v_est_rate = a (agents/messages.py)
    assert msg.flat[P_SLICE] == msg.flat[P_EST_SLICE] == (1.002, 2.0, 2.999)
    assert msg.flat[V_SLICE] == msg.flat[V_EST_SLICE] == (0.6, -0.1, -0.25)
    assert msg.flat[V_EST_RATE_SLICE] == msg.flat[A_SLICE]


def test_a_gap_between_messages_divides_by_the_time_between_them():
    leader = ReportedLeader()
    leader.message(0, 1.0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    msg = leader.message(2, 1.0 + 2 * DT_S, (0.0, 0.0, 0.0), (1.0, 0.0, 0.02))  # a step missed (real time)
    assert msg.flat[A_SLICE] == pytest.approx((0.0, 0.0, 0.02 / (2 * DT_S)))
    stale = leader.message(3, 1.0 + DT_S, (0.0, 0.0, 0.0), (9.0, 9.0, 9.0))  # not later than the last: kept
    assert stale.flat[A_SLICE] == msg.flat[A_SLICE]


# --- the leader on a mission in the reference simulator (sim/mission_leader.py) ----------------
def short_mission(duration_s=3.0):
    return dataclasses.replace(load_scenario("mission"), duration_s=duration_s)


def test_the_leaders_autopilot_holds_the_mission_and_flies_it_armed_from_t0():
    s = short_mission()
    assert build_autopilot(s, 0).mission_items == s.mission
    assert build_autopilot(s, 1).mission_items == ()  # a follower's vehicle has none
    flight = MissionLeaderFlight(s)
    assert flight.core.mode is Mode.MISSION and flight.core.armed
    first = flight.message(0, 0.0)
    assert first.flat[P_SLICE] == tuple(s.leader.initial.p_enu_m.tolist())
    for _ in range(50):
        flight.advance()
    m = flight.core.measured_state
    msg = flight.message(50, 50 * 0.01)
    assert msg.flat[P_SLICE] == tuple(m.p_enu_m.tolist()) and msg.flat[V_SLICE] == tuple(m.v_enu_mps.tolist())
    assert m.v_enu_mps[0] > 0.1  # on its way to the first waypoint, (10, 0, 5)


def test_the_reference_simulator_flies_the_mission_leader_and_the_followers_keep_formation():
    r = ReferenceSimulator(short_mission(4.0)).run()
    assert r.leader_p_m[-1][0] > 3.0  # the leader's true position: it flew
    err = np.linalg.norm(r.formation_error_m, axis=2)
    assert err[r.t_s >= 2.0].max() < 0.05


def test_the_mission_leaders_agent_steps_a_reported_leader():
    s = short_mission()
    assert isinstance(build_core(s, 0), ReportedLeader)
    assert isinstance(build_core(dataclasses.replace(s, mission=()), 0), PaperLeader)


def test_the_mission_the_leader_boots_with_is_the_stored_one_a_download_returns():
    s = dataclasses.replace(load_scenario("mission"), mission=load_scenario("mission").mission + (
        MissionItem(NAV_TAKEOFF, (math.nan, math.nan, 8.0)), MissionItem(NAV_RETURN_TO_LAUNCH)))
    core = build_autopilot(s, 0)
    service = MissionService(core, TelemetryBuilder(core, s.origin), lambda *a, **k: None, lambda *a: None,
                             lambda: 0.0)
    stored = service.plans.plan(MISSION_TYPE_MISSION, [])
    assert len(stored) == len(s.mission) and all(not w.current for w in stored)
    back = [core_item(w, service.plans.frame_ref()) for w in stored]
    for item, again in zip(s.mission, back):
        assert again.command == item.command and again.autocontinue == item.autocontinue
        assert (again.param1, again.param2, again.param3) == (item.param1, item.param2, item.param3)
        assert np.allclose(again.p_enu_m, item.p_enu_m, atol=0.02, equal_nan=True), (item, again)  # degE7: ~1 cm
    assert stored[0].frame == mavlink.MAV_FRAME_MISSION  # DO_CHANGE_SPEED
    assert stored[1].frame == mavlink.MAV_FRAME_GLOBAL_INT
    assert build_autopilot(s, 1).mission_items == ()
