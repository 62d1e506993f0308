"""The autopilot core's parts on their own: the mode rules (sim/modes.py), the setpoint checks
and stream (sim/setpoints.py), the hold and landing law (sim/hold_land.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from agents.attitude import AttitudeGains
from sim.hold_land import TAKEOFF_DONE_M, HoldLandControl
from sim.modes import FlightModes, Mode, px4_mode_fields
from sim.params import OBL_ACT_DISARM, OBL_ACT_HOLD, OBL_ACT_LAND, OBL_ACT_RETURN, ParamTable, default_param_specs
from sim.setpoints import AttitudeTarget, SetpointStream, check_attitude_setpoint
from sim.vehicle import VehicleParams, VehicleState

LEVEL_Q = (1.0, 0.0, 0.0, 0.0)
PARAMS = VehicleParams()


def check(q=LEVEL_Q, thrust=0.5, rates=None, previous=None):
    return check_attitude_setpoint(q, thrust, rates, previous, LEVEL_Q if previous else None, 0.4,
                                   (0.0, 0.0, 0.0), 0.3)


# --- sim/modes.py: Mode ------------------------------------------------------------------------

def test_px4_mode_fields_split_custom_mode():
    assert px4_mode_fields((4 << 16) | (6 << 24)) == (4, 6)
    assert px4_mode_fields(Mode.OFFBOARD.custom_mode) == (Mode.OFFBOARD.main_mode, Mode.OFFBOARD.sub_mode) == (6, 0)
    assert Mode.from_custom_mode((6 << 16) | (3 << 24)) is Mode.OFFBOARD  # sub ignored outside AUTO


# --- sim/setpoints.py ----------------------------------------------------------------------------

def test_check_gives_paper_attitude_and_keeps_the_previous_for_ignored_fields():
    att, q, tn, ff = check()
    assert q == LEVEL_Q and tn == 0.5 and ff is None
    np.testing.assert_allclose(att, (0.0, math.pi / 2, 0.0), atol=1e-12)  # NED yaw 0 = paper psi pi/2
    prev = AttitudeTarget((0.1, 0.2, 0.3), 10.0, None)
    assert check(None, 0.6, previous=prev)[:3] == ((0.1, 0.2, 0.3), LEVEL_Q, 0.6)  # thrust-only
    assert check(thrust=None, previous=prev)[2] == 0.4  # attitude-only: the previous thrust
    assert check(thrust=None)[2] == 0.3  # ... or hover without one


def test_check_refuses_malformed_and_singular_input():
    assert check(q=("a", 0, 0, 0)) == "malformed quaternion"
    assert check(q=(1.0, 0.0, 0.0)) == "non-finite quaternion"
    assert check(rates=(0.1, 0.2)) == "non-finite body rates"
    assert check(rates=("x", 0, 0)) == "malformed body rates"
    pitch_90 = (math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0)  # NED pitch +90 deg
    assert check(q=pitch_90, rates=(0.1, 0.0, 0.0)) == "body-rate feed-forward at pitch +-90 deg"


def test_stream_counts_without_gaps_and_restarts_after_one():
    st = SetpointStream(thrust_full_scale_n=20.0, hover_thrust_norm=0.3)
    for k in range(3):
        assert st.offer(LEVEL_Q, 0.5, None, 0.1 * k, 1.0, (0.0, 0.0, 0.0)) is None
    assert (st.count, st.since_s, st.last_s, st.accepted) == (3, 0.0, 0.2, 3)
    assert st.target.thrust_n == 10.0
    assert not st.lost(1.2, 1.0) and st.lost(1.2001, 1.0)
    assert st.offer(LEVEL_Q, 2.0, None, 5.0, 1.0, (0.0, 0.0, 0.0)) == "thrust outside 0..1"
    assert st.count == 3 and st.accepted == 3  # a refused setpoint changes nothing
    assert st.offer(LEVEL_Q, 0.5, None, 5.0, 1.0, (0.0, 0.0, 0.0)) is None
    assert (st.count, st.since_s, st.accepted) == (1, 5.0, 4)


# --- sim/modes.py: FlightModes -------------------------------------------------------------------

class Clock:
    t_s = 0.0


def modes_with(stream_from_s=None, n=10, **kw):
    """FlightModes over a stream of n setpoints 0.1 s apart from stream_from_s (None: none)."""
    clock, st = Clock(), SetpointStream(20.0, 0.3)
    params = ParamTable(default_param_specs(PARAMS, AttitudeGains(), 20.0, 1000.0, 100.0, 1))
    entered, disarmed = [], []
    if stream_from_s is not None:
        for k in range(n):
            st.offer(LEVEL_Q, 0.5, None, stream_from_s + 0.1 * k, 1.0, (0.0, 0.0, 0.0))
        clock.t_s = st.last_s
    fm = FlightModes(Mode.HOLD, st, params, min_stream_setpoints=kw.get("min_n", 10), min_stream_s=kw.get("min_s", 0.5),
                     clock=lambda: clock.t_s, on_enter=entered.append, on_disarm=lambda: disarmed.append(clock.t_s))
    return fm, clock, params, entered, disarmed


def test_offboard_needs_enough_setpoints_for_long_enough():
    assert modes_with()[0].request_mode(Mode.OFFBOARD) == "offboard refused: no setpoint stream"
    fm = modes_with(0.0, n=5)[0]
    assert fm.request_mode(Mode.OFFBOARD) == "offboard refused: stream of 5 setpoint(s) over 0.40 s, need 10 over 0.5 s"
    assert modes_with(0.0, n=5, min_n=5, min_s=0.41)[0].request_mode(Mode.OFFBOARD) is not None
    fm, clock, _, entered, _ = modes_with(0.0, n=5, min_n=5, min_s=0.4)
    assert fm.request_mode(Mode.OFFBOARD) is None and fm.mode is Mode.OFFBOARD and entered == [Mode.OFFBOARD]
    assert fm.engaged_at_s is None  # selected while disarmed: not engaged yet
    clock.t_s += 0.05
    assert fm.arm() is None and fm.engagements == [clock.t_s] and entered == [Mode.OFFBOARD] * 2


def test_arming_in_offboard_needs_a_fresh_stream():
    fm, clock, *_ = modes_with(0.0)
    assert fm.request_mode(Mode.OFFBOARD) is None
    clock.t_s += 1.01  # past COM_OF_LOSS_T, before any outer tick
    assert fm.arm() == "arming refused: OFFBOARD selected but no fresh setpoint stream" and not fm.armed


def test_disarmed_offboard_falls_back_to_hold_on_loss():
    fm, clock, *_ = modes_with(0.0)
    fm.request_mode(Mode.OFFBOARD)
    fm.outer_tick(clock.t_s + 1.0)
    assert fm.mode is Mode.OFFBOARD
    fm.outer_tick(clock.t_s + 1.01)
    assert fm.mode is Mode.HOLD and not fm.failsafe


@pytest.mark.parametrize("action, mode, armed", [
    (OBL_ACT_LAND, Mode.LAND, True), (OBL_ACT_RETURN, Mode.LAND, True),
    (OBL_ACT_HOLD, Mode.HOLD, True), (OBL_ACT_DISARM, Mode.HOLD, False)])
def test_offboard_loss_holds_then_takes_the_configured_action(action, mode, armed):
    fm, clock, params, _, disarmed = modes_with(0.0)
    assert params.set("COM_OBL_RC_ACT", action) is None
    fm.request_mode(Mode.OFFBOARD)
    fm.arm()
    t_lost = clock.t_s + 1.01
    fm.outer_tick(t_lost)
    assert fm.mode is Mode.HOLD and fm.failsafe and fm.failsafe_since_s == t_lost and fm.armed
    fm.outer_tick(t_lost + params["COM_FAIL_ACT_T"] - 0.01)
    assert fm.mode is Mode.HOLD and fm.armed
    fm.outer_tick(t_lost + params["COM_FAIL_ACT_T"])
    assert fm.mode is mode and fm.armed is armed and bool(disarmed) is not armed


def test_selecting_a_mode_cancels_the_pending_failsafe_action():
    fm, clock, params, *_ = modes_with(0.0)
    fm.request_mode(Mode.OFFBOARD)
    fm.arm()
    fm.outer_tick(clock.t_s + 1.01)
    assert fm.request_mode(Mode.HOLD) is None and not fm.failsafe
    fm.outer_tick(clock.t_s + 100.0)
    assert fm.mode is Mode.HOLD and fm.armed
    assert [text for _, text in fm.events][-1] == "failsafe cleared"


def test_touching_ground_disarms_only_when_landing():
    fm, *_ = modes_with()
    fm.arm()
    fm.touched_ground()
    assert fm.armed and not fm.landed
    fm.request_mode(Mode.LAND)
    fm.touched_ground()
    assert not fm.armed and fm.landed


# --- sim/hold_land.py ------------------------------------------------------------------------------

def test_takeoff_reference_is_above_where_the_mode_was_entered():
    hl = HoldLandControl((0.0, 0.0, 0.0), 0.0)
    s = VehicleState(p_enu_m=np.array([1.0, 2.0, 3.0]), att_rad=np.array([0.0, 0.7, 0.0]))
    hl.enter(Mode.TAKEOFF, s, 2.5)
    assert hl.p_ref_enu_m.tolist() == [1.0, 2.0, 5.5] and hl.yaw_ref_rad == 0.7
    assert hl.takeoff_reached(5.5 - TAKEOFF_DONE_M / 2) and not hl.takeoff_reached(5.5 - 1.5 * TAKEOFF_DONE_M)
    hl.enter(Mode.HOLD, s, 2.5)
    assert hl.p_ref_enu_m.tolist() == [1.0, 2.0, 3.0]


def test_hold_law_hovers_at_its_reference_and_tilts_towards_an_offset():
    model = PARAMS.nominal()
    hl = HoldLandControl((0.0, 0.0, 10.0), math.pi / 2)
    att, thrust = hl.attitude_command(Mode.HOLD, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0, model, 0.7, 35.0, 1e3)
    assert thrust == pytest.approx(model.mass_kg * model.gravity_mps2) and att[1] == math.pi / 2
    assert att[0] == pytest.approx(0.0, abs=1e-12) and att[2] == pytest.approx(0.0, abs=1e-12)
    far, thrust = hl.attitude_command(Mode.HOLD, -100.0, 0.0, 10.0, 0.0, 0.0, 0.0, model, 0.7, 35.0, 1e3)
    assert max(abs(far[0]), abs(far[2])) == pytest.approx(math.radians(35.0), rel=1e-6)  # tilt limited
    _, thrust_land = hl.attitude_command(Mode.LAND, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0, model, 0.7, 35.0, 1e3)
    assert thrust_land < model.mass_kg * model.gravity_mps2  # starts down at the landing speed
    assert hl.attitude_command(Mode.HOLD, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, model, 0.7, 35.0, 1.0)[1] == 1.0  # T_max
