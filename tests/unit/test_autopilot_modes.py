"""The mode rules (sim/modes.py): PX4's custom_mode, arming, OFFBOARD engagement, failsafes."""
from __future__ import annotations

import pytest

from agents.attitude import AttitudeGains
from sim.modes import FlightModes, Mode, px4_mode_fields
from sim.params import OBL_ACT_DISARM, OBL_ACT_HOLD, OBL_ACT_LAND, OBL_ACT_RETURN, ParamTable, default_param_specs
from sim.setpoints import SetpointStream
from sim.vehicle import VehicleParams

LEVEL_Q = (1.0, 0.0, 0.0, 0.0)
PARAMS = VehicleParams()


def test_px4_mode_fields_split_custom_mode():
    assert px4_mode_fields((4 << 16) | (6 << 24)) == (4, 6)
    assert px4_mode_fields(Mode.OFFBOARD.custom_mode) == (Mode.OFFBOARD.main_mode, Mode.OFFBOARD.sub_mode) == (6, 0)
    assert Mode.from_custom_mode((6 << 16) | (3 << 24)) is Mode.OFFBOARD  # sub ignored outside AUTO


class Clock:
    t_s = 0.0


def modes_with(stream_from_s=None, n=10):
    """FlightModes over a stream of n setpoints 0.1 s apart from stream_from_s (None: none)."""
    clock, st = Clock(), SetpointStream(20.0, 0.3)
    params = ParamTable(default_param_specs(PARAMS, AttitudeGains(), 20.0, 1000.0, 100.0, 1))
    entered, disarmed = [], []
    if stream_from_s is not None:
        for k in range(n):
            st.offer(LEVEL_Q, 0.5, None, stream_from_s + 0.1 * k, 1.0, (0.0, 0.0, 0.0))
        clock.t_s = st.last_s
    fm = FlightModes(Mode.HOLD, st, params, clock=lambda: clock.t_s, on_enter=entered.append, on_disarm=lambda: disarmed.append(clock.t_s))
    return fm, clock, params, entered, disarmed


def test_offboard_needs_one_setpoint_younger_than_com_of_loss_t():
    """PX4's offboardCheck.cpp: offboard is available while the last setpoint is fresh."""
    assert modes_with()[0].request_mode(Mode.OFFBOARD) == "offboard refused: no setpoint stream"
    fm, clock, *_ = modes_with(0.0, n=1)
    clock.t_s = 1.01  # older than COM_OF_LOSS_T = 1 s
    assert fm.request_mode(Mode.OFFBOARD) == "offboard refused: last setpoint 1.01 s old, over COM_OF_LOSS_T 1 s"
    fm, clock, _, entered, _ = modes_with(0.0, n=1)
    clock.t_s = 0.95  # younger than COM_OF_LOSS_T: fresh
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
    (OBL_ACT_LAND, Mode.LAND, True), (OBL_ACT_RETURN, Mode.RTL, True),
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


def test_landed_disarms_com_disarm_land_after_touchdown_only_after_being_in_the_air():
    fm, clock, params, *_ = modes_with()
    fm.arm()
    fm.land_detected(True, 0.0, 10.0)  # armed on the ground, never in the air: stays armed
    assert fm.armed and fm.landed
    fm.land_detected(False, None, 11.0)  # took off
    assert not fm.landed
    delay = params["COM_DISARM_LAND"]
    fm.land_detected(True, 20.0, 20.0 + delay - 0.01)
    assert fm.armed and fm.landed
    fm.land_detected(True, 20.0, 20.0 + delay)
    assert not fm.armed and fm.landed
    assert any("COM_DISARM_LAND" in text for _, text in fm.events)


def test_a_negative_com_disarm_land_never_disarms():
    fm, clock, params, *_ = modes_with()
    assert params.set("COM_DISARM_LAND", -1.0) is None
    fm.arm()
    fm.land_detected(False, None, 1.0)
    fm.land_detected(True, 2.0, 1000.0)
    assert fm.armed and fm.landed
