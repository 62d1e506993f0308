"""AUTO.MISSION flown by the pure core (sim/mission_flight.py, sim/navigation.py): waypoints in
order, fly-through and hold time, takeoff and land items, loiter time, change speed, resume and
set current, refused missions; the mission state the link reports."""
from __future__ import annotations

import math

import numpy as np
import pytest

from agents.attitude import AttitudeGains
from agents.differentiator import DifferentiatorParams
from sim.autopilot import Autopilot, AutopilotConfig
from sim.land_detector import LandedState
from sim.mission import (DO_CHANGE_SPEED, NAV_LAND, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_TAKEOFF, NAV_WAYPOINT,
                         MissionItem)
from sim.mission_flight import (MISSION_STATE_ACTIVE, MISSION_STATE_COMPLETE, MISSION_STATE_NO_MISSION,
                                MISSION_STATE_NOT_STARTED, MISSION_STATE_PAUSED)
from sim.modes import Mode
from sim.vehicle import VehicleParams, VehicleState

NAN = math.nan
OUTER_STEPS = 10  # inner steps of one outer period (1 kHz / 100 Hz)
RADIUS_M = 0.5  # the waypoints' acceptance radius


def core(p_enu_m=(0.0, 0.0, 5.0), ground_z_m: float | None = 0.0) -> Autopilot:
    ap = Autopilot(AutopilotConfig(
        params=VehicleParams(), initial=VehicleState(p_enu_m=np.array(p_enu_m, dtype=float)), gains=AttitudeGains(),
        diff=DifferentiatorParams(), inner_rate_hz=1000.0, outer_rate_hz=100.0, thrust_full_scale_n=20.0,
        ground_z_enu_m=ground_z_m))
    assert ap.params.set("MPC_XY_CRUISE", 3.0) is None
    return ap


def wp(x, y, z, hold_s=0.0, radius_m=RADIUS_M) -> MissionItem:
    return MissionItem(NAV_WAYPOINT, (x, y, z), param1=hold_s, param2=radius_m)


def fly(ap: Autopilot, until, max_s: float, on_tick=None) -> list[int]:
    """Step outer periods until ``until()`` (or max_s of sim time); the seqs reached meanwhile."""
    reached = []
    for _ in range(int(round(max_s * 100))):
        if until():
            break
        ap.step(OUTER_STEPS)
        reached += ap.drain_mission_reached()
        if on_tick is not None:
            on_tick(ap)
    assert until(), f"not done in {max_s} s: mode {ap.mode}, seq {ap.mission_current_seq}, at {ap.state.p_enu_m}"
    return reached


def hspeed(ap: Autopilot) -> float:
    return math.hypot(*ap.state.v_enu_mps[:2])


def armed_in_mission(ap: Autopilot, items) -> None:
    """Armed in AUTO.LOITER (one outer tick: the land detector sees it in the air, or on the
    ground), then the mission started."""
    assert ap.set_mission(items) is None and ap.arm() is None
    ap.step(OUTER_STEPS)
    assert ap.mission_state == MISSION_STATE_NOT_STARTED and ap.mission_current_seq == 0
    assert ap.request_mode(Mode.MISSION) is None
    assert ap.mission_state == MISSION_STATE_NOT_STARTED  # PX4: until the first item is reached


def test_three_waypoints_flown_in_order_to_the_end_then_held_at_the_last():
    ap = core()
    assert ap.mission_state == MISSION_STATE_NO_MISSION
    items = [wp(4.0, 0.0, 5.0), wp(4.0, 4.0, 6.0), wp(0.0, 4.0, 5.0)]
    armed_in_mission(ap, items)
    seqs, closest, states = [], [math.inf] * 3, []

    def watch(a):
        seqs.append(a.mission_current_seq)
        states.append(a.mission_state)
        for i, item in enumerate(items):
            closest[i] = min(closest[i], float(np.linalg.norm(a.state.p_enu_m - np.array(item.p_enu_m))))

    reached = fly(ap, lambda: ap.mission_state == MISSION_STATE_COMPLETE, 30.0, watch)
    assert reached == [0, 1, 2] and ap.drain_mission_reached() == []
    assert seqs == sorted(seqs) and set(seqs) == {0, 1, 2}  # the current item only moves forward
    assert states == sorted(states) and set(states) == {MISSION_STATE_NOT_STARTED, MISSION_STATE_ACTIVE,
                                                        MISSION_STATE_COMPLETE}
    assert states[seqs.index(1)] == MISSION_STATE_ACTIVE  # active from the first item reached on
    assert all(d < RADIUS_M + 0.3 for d in closest)
    assert ap.mode is Mode.MISSION and ap.mission_current_seq == 2
    ap.step(300 * OUTER_STEPS)  # the end: it holds at the last waypoint
    assert ap.state.p_enu_m == pytest.approx([0.0, 4.0, 5.0], abs=0.1) and hspeed(ap) < 0.1
    assert ap.mission_state == MISSION_STATE_COMPLETE and ap.drain_mission_reached() == []


def reach_time_and_speed(hold_s: float) -> tuple[float, float, float]:
    """(time inside the first waypoint's radius before it was reached (s), the horizontal speed
    then (m/s), the farthest from it while inside (m))."""
    ap = core()
    armed_in_mission(ap, [wp(6.0, 0.0, 5.0, hold_s=hold_s), wp(6.0, 6.0, 5.0)])
    inside_since = []
    fly(ap, lambda: ap.mission_current_seq == 1, 30.0,
        lambda a: inside_since.append(a.t_s) if not inside_since and
        np.linalg.norm(a.state.p_enu_m[:2] - [6.0, 0.0]) <= RADIUS_M else None)
    return ap.t_s - inside_since[0], hspeed(ap), float(np.linalg.norm(ap.state.p_enu_m[:2] - [6.0, 0.0]))


def test_fly_through_goes_on_at_the_radius_and_a_hold_time_holds_there():
    t_in, v_through, _ = reach_time_and_speed(0.0)
    assert t_in <= 0.011 and v_through > 0.3  # on to the next item the moment it is inside, still moving
    t_in, v_hold, d = reach_time_and_speed(2.0)
    assert 2.0 - 0.011 <= t_in <= 2.5 and v_hold < 0.2 and d < RADIUS_M  # held the hold time at the waypoint


def test_a_waypoint_started_on_the_ground_climbs_first_where_it_is():
    ap = core((0.0, 0.0, 0.0), ground_z_m=0.0)
    armed_in_mission(ap, [wp(4.0, 0.0, 1.0)])
    assert ap.landed
    log = []
    fly(ap, lambda: ap.mission_state == MISSION_STATE_COMPLETE, 20.0, lambda a: log.append(a.state.p_enu_m.copy()))
    top = ap.params["MIS_TAKEOFF_ALT"]  # higher than the waypoint: PX4 climbs to it first
    climbed = next(i for i, p in enumerate(log) if p[2] > top - ap.params["NAV_MC_ALT_RAD"])
    assert all(abs(p[0]) < 0.01 for p in log[:climbed])  # straight up, then to the waypoint
    assert ap.state.p_enu_m == pytest.approx([4.0, 0.0, 1.0], abs=RADIUS_M)


def test_without_a_ground_plane_a_vehicle_armed_in_the_air_in_auto_mission_flies_straight_on():
    ap = core((0.0, 0.0, 5.0), ground_z_m=None)  # the paper's vehicles: in the air, no ground
    assert ap.set_mission([wp(4.0, 0.0, 5.0)]) is None and ap.request_mode(Mode.MISSION) is None
    assert ap.arm() is None  # armed in AUTO.MISSION: the mission starts at once
    heights = []
    fly(ap, lambda: ap.mission_state == MISSION_STATE_COMPLETE, 20.0, lambda a: heights.append(a.state.p_enu_m[2]))
    assert max(heights) < 5.1  # no vertical takeoff first


def test_takeoff_and_land_items_end_landed_and_disarmed_on_a_ground_plane():
    ap = core((0.0, 0.0, 0.0), ground_z_m=0.0)
    assert ap.params.set("NAV_ACC_RAD", 0.5) is None
    items = [MissionItem(NAV_TAKEOFF, (NAN, NAN, 2.0)), wp(3.0, 0.0, 2.0), MissionItem(NAV_LAND, (3.0, 3.0, 0.0))]
    armed_in_mission(ap, items)
    assert ap.landed_state in (LandedState.ON_GROUND, LandedState.TAKEOFF)
    landed_states = []
    fly(ap, lambda: ap.mission_current_seq == 1, 10.0, lambda a: landed_states.append(a.landed_state))
    assert ap.state.p_enu_m[2] > 2.0 - ap.params["NAV_MC_ALT_RAD"] and abs(ap.state.p_enu_m[0]) < 0.2  # climbed here
    assert LandedState.TAKEOFF in landed_states
    descents_far = []  # the altitude while still farther than NAV_ACC_RAD from the land point
    fly(ap, lambda: ap.mission_current_seq == 2, 10.0)

    def watch(a):
        landed_states.append(a.landed_state)
        if np.linalg.norm(a.state.p_enu_m[:2] - [3.0, 3.0]) > 0.6:
            descents_far.append(a.state.p_enu_m[2])

    reached = fly(ap, lambda: not ap.armed, 30.0, watch)
    assert reached == [2] and min(descents_far) > 1.0  # to the land point first, then down
    assert LandedState.LANDING in landed_states
    assert ap.landed and ap.landed_state is LandedState.ON_GROUND and ap.mission_state == MISSION_STATE_COMPLETE
    assert ap.state.p_enu_m == pytest.approx([3.0, 3.0, 0.0], abs=0.3)
    texts = [text for _, text in ap.drain_events()]
    assert "mission finished, landed" in texts and any("COM_DISARM_LAND" in text for text in texts)


def test_a_land_item_without_x_y_lands_where_it_is_without_a_ground_plane_at_home_altitude():
    ap = core((0.0, 0.0, 2.0), ground_z_m=None)
    armed_in_mission(ap, [wp(2.0, 1.0, 3.0), MissionItem(NAV_LAND)])
    assert fly(ap, lambda: not ap.armed, 30.0) == [0, 1]
    assert ap.state.p_enu_m == pytest.approx([2.0, 1.0, 2.0], abs=RADIUS_M)  # home's altitude: PX4 SITL's ground
    assert ap.state.p_enu_m[2] == pytest.approx(2.0, abs=1e-9)


def test_loiter_time_holds_at_the_item_for_param1():
    ap = core()
    armed_in_mission(ap, [MissionItem(NAV_LOITER_TIME, (2.0, 0.0, 5.0), param1=1.5), wp(2.0, 3.0, 5.0)])
    assert ap.params.set("NAV_ACC_RAD", 0.3) is None
    inside = []
    fly(ap, lambda: ap.mission_current_seq == 1, 20.0,
        lambda a: inside.append(a.t_s) if np.linalg.norm(a.state.p_enu_m[:2] - [2.0, 0.0]) <= 0.3 else None)
    assert ap.t_s - inside[0] >= 1.5 - 0.011


def max_leg_speed(items) -> float:
    ap = core()
    armed_in_mission(ap, items)
    top = [0.0]
    fly(ap, lambda: ap.mission_state == MISSION_STATE_COMPLETE, 40.0, lambda a: top.append(max(top.pop(), hspeed(a))))
    return top[0]


def test_change_speed_sets_the_cruise_speed_of_the_following_legs():
    cruise = max_leg_speed([wp(15.0, 0.0, 5.0)])
    slow = max_leg_speed([MissionItem(DO_CHANGE_SPEED, param1=1.0, param2=1.0), wp(15.0, 0.0, 5.0)])
    unchanged = max_leg_speed([MissionItem(DO_CHANGE_SPEED, param1=1.0, param2=-1.0), wp(15.0, 0.0, 5.0)])
    assert cruise == pytest.approx(3.0, abs=0.3)  # MPC_XY_CRUISE
    assert slow == pytest.approx(1.0, abs=0.15)
    assert unchanged == pytest.approx(cruise, rel=1e-9)


def test_leaving_the_mission_pauses_it_and_coming_back_resumes_the_current_item():
    ap = core()
    armed_in_mission(ap, [wp(3.0, 0.0, 5.0), wp(3.0, 3.0, 5.0), wp(0.0, 3.0, 5.0)])
    assert fly(ap, lambda: ap.mission_current_seq == 1, 20.0) == [0]
    assert ap.request_mode(Mode.HOLD) is None
    assert ap.mission_state == MISSION_STATE_PAUSED and ap.mission_current_seq == 1
    ap.step(300 * OUTER_STEPS)
    held = ap.state.p_enu_m.copy()
    assert ap.drain_mission_reached() == [] and np.linalg.norm(held[:2] - [3.0, 3.0]) > 1.0  # not flown on
    assert ap.request_mode(Mode.MISSION) is None and ap.mission_current_seq == 1
    assert fly(ap, lambda: ap.mission_state == MISSION_STATE_COMPLETE, 20.0) == [1, 2]


def test_set_current_jumps_and_a_new_mission_restarts_at_item_0():
    ap = core()
    armed_in_mission(ap, [wp(3.0, 0.0, 5.0), wp(3.0, 3.0, 5.0), wp(0.0, 3.0, 5.0)])
    assert ap.set_mission_current(2) is None and ap.mission_current_seq == 2
    assert fly(ap, lambda: ap.mission_state == MISSION_STATE_COMPLETE, 20.0) == [2]  # 0 and 1 skipped
    assert ap.state.p_enu_m[:2] == pytest.approx([0.0, 3.0], abs=RADIUS_M + 0.1)
    assert "outside" in ap.set_mission_current(3) and "outside" in ap.set_mission_current(-1)
    assert ap.set_mission_current(0) is None and ap.mission_state == MISSION_STATE_ACTIVE  # complete -> flown again
    assert ap.set_mission([wp(1.0, 1.0, 5.0), wp(2.0, 2.0, 5.0)]) is None and ap.mission_current_seq == 0
    assert fly(ap, lambda: ap.mission_state == MISSION_STATE_COMPLETE, 20.0) == [0, 1]


@pytest.mark.parametrize("bad, why", [
    (MissionItem(NAV_WAYPOINT, (NAN, 1.0, 5.0)), "x and y"),
    (MissionItem(NAV_WAYPOINT, (1.0, 1.0, NAN)), "altitude"),
    (MissionItem(NAV_WAYPOINT, (1.0, 1.0, 5.0), param1=math.inf), "param1"),
    (MissionItem(31000, (1.0, 1.0, 5.0)), "unsupported command")])
def test_a_refused_mission_keeps_the_stored_one(bad, why):
    ap = core()
    good = (wp(3.0, 0.0, 5.0), wp(3.0, 3.0, 5.0))
    assert ap.set_mission(good) is None
    refusal = ap.set_mission([wp(1.0, 0.0, 5.0), bad])
    assert refusal is not None and "item 1" in refusal and why in refusal
    assert ap.mission_items == good and ap.rejected[refusal] == 1


def test_auto_mission_without_a_mission_is_refused_by_reason():
    ap = core()
    ap.arm()
    why = ap.request_mode(Mode.MISSION)
    assert why is not None and "no mission" in why and ap.mode is Mode.HOLD
    assert ap.set_mission([]) is None and ap.request_mode(Mode.MISSION) is not None  # an empty one is none
    assert ap.set_mission_current(0) is not None


def test_a_last_return_to_launch_item_completes_the_mission_and_enters_auto_rtl():
    ap = core()
    assert ap.params.set("RTL_RETURN_ALT", 1.0) is None
    armed_in_mission(ap, [wp(2.0, 0.0, 5.0), MissionItem(NAV_RETURN_TO_LAUNCH)])
    assert fly(ap, lambda: ap.mode is Mode.RTL, 20.0) == [0, 1]
    assert ap.mission_state == MISSION_STATE_COMPLETE


def test_the_same_mission_flown_twice_gives_the_same_states():
    finals = []
    for _ in range(2):
        ap = core()
        armed_in_mission(ap, [wp(2.0, 1.0, 5.5), MissionItem(DO_CHANGE_SPEED, param2=2.0), wp(0.0, 2.0, 5.0)])
        ap.step(800 * OUTER_STEPS)
        finals.append(ap.inner.state_vector.copy())
    assert np.array_equal(finals[0], finals[1])
