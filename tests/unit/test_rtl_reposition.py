"""AUTO.RTL (sim/rtl.py), the reposition (MAV_CMD_DO_REPOSITION) and home (sim/navigation.py),
flown by the pure core."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim.modes import Mode
from sim.params import OBL_ACT_RETURN
from sim.rtl import RtlPhase

from test_mission_flight import OUTER_STEPS, core, fly, hspeed

NAN = math.nan
RETURN_ALT_M, DESCEND_ALT_M = 3.0, 1.5


def airborne_at(p_enu_m, ground_z_m: float | None = 0.0):
    """A core armed on the ground at the origin (home), then repositioned to ``p_enu_m``."""
    ap = core((0.0, 0.0, 0.0), ground_z_m=ground_z_m)
    for name, value in (("RTL_RETURN_ALT", RETURN_ALT_M), ("RTL_DESCEND_ALT", DESCEND_ALT_M),
                        ("RTL_LAND_DELAY", 1.0), ("NAV_ACC_RAD", 0.3), ("MIS_TAKEOFF_ALT", 1.0)):
        assert ap.params.set(name, value) is None
    assert ap.request_mode(Mode.TAKEOFF) is None and ap.arm() is None
    assert ap.home_enu_m == (0.0, 0.0, 0.0)
    fly(ap, lambda: ap.mode is Mode.HOLD, 10.0)
    assert ap.request_reposition(p_enu_m) is None and ap.mode is Mode.HOLD
    fly(ap, lambda: np.linalg.norm(ap.state.p_enu_m - p_enu_m) < 0.05 and hspeed(ap) < 0.05, 30.0)
    return ap


def test_rtl_climbs_returns_descends_waits_lands_and_disarms_at_home():
    ap = airborne_at((6.0, 0.0, 1.0))
    assert ap.request_mode(Mode.RTL) is None
    log = []  # (phase, x, z, t)
    fly(ap, lambda: not ap.armed, 40.0,
        lambda a: log.append((a.rtl.phase, a.state.p_enu_m[0], a.state.p_enu_m[2], a.t_s)))
    phases = [ph for ph, *_ in log]
    order = [RtlPhase.CLIMB, RtlPhase.RETURN, RtlPhase.DESCEND, RtlPhase.LOITER, RtlPhase.LAND, RtlPhase.LANDED]
    assert sorted(set(phases), key=order.index) == order and phases == sorted(phases, key=order.index)
    climbing_away = [z for ph, x, z, _ in log if x < 5.0 and ph is not RtlPhase.LAND and ph is not RtlPhase.LANDED
                     and x > 1.0]
    assert min(climbing_away) > RETURN_ALT_M - ap.params["NAV_MC_ALT_RAD"] - 0.1  # returned at the return altitude
    loiter = [(z, t) for ph, _, z, t in log if ph is RtlPhase.LOITER]
    assert loiter[-1][1] - loiter[0][1] >= 1.0 - 0.011  # RTL_LAND_DELAY
    assert all(abs(z - DESCEND_ALT_M) < ap.params["NAV_MC_ALT_RAD"] + 0.1 for z, _ in loiter)
    assert ap.landed and ap.state.p_enu_m == pytest.approx([0.0, 0.0, 0.0], abs=0.3)
    texts = [text for _, text in ap.drain_events()]
    assert any("COM_DISARM_LAND" in text for text in texts)
    assert [t for t in texts if t.startswith("AUTO.RTL: ")][1:] == [
        f"AUTO.RTL: {ph.value}" for ph in order[1:]]  # each phase announced, in order


def test_rtl_higher_than_the_return_altitude_returns_at_its_own_and_a_negative_delay_never_lands():
    ap = airborne_at((4.0, 0.0, 4.0), ground_z_m=None)
    assert ap.params.set("RTL_LAND_DELAY", -1.0) is None
    assert ap.request_mode(Mode.RTL) is None
    assert ap.rtl.return_z_enu_m == pytest.approx(4.0, abs=0.06)  # already higher: no climb
    ap.step(2500 * OUTER_STEPS)
    assert ap.armed and ap.rtl.phase is RtlPhase.LOITER
    assert ap.state.p_enu_m == pytest.approx([0.0, 0.0, DESCEND_ALT_M], abs=0.1)


def test_offboard_loss_with_return_action_enters_auto_rtl():
    ap = airborne_at((2.0, 0.0, 1.0))
    assert ap.params.set("COM_OBL_RC_ACT", OBL_ACT_RETURN) is None and ap.params.set("COM_FAIL_ACT_T", 0.5) is None
    assert ap.offer_attitude_setpoint((1.0, 0.0, 0.0, 0.0), 0.5) is None
    assert ap.request_mode(Mode.OFFBOARD) is None
    fly(ap, lambda: ap.mode is Mode.RTL, 5.0)
    assert any("AUTO.RTL" in text for _, text in ap.drain_events())


def test_rtl_entered_landed_stays_landed():
    ap = core((0.0, 0.0, 0.0), ground_z_m=0.0)
    ap.arm()
    assert ap.request_mode(Mode.RTL) is None and ap.rtl.phase is RtlPhase.LANDED
    ap.step(100 * OUTER_STEPS)
    assert ap.state.p_enu_m[2] == pytest.approx(0.0, abs=1e-9)


def test_reposition_flies_to_the_point_at_its_speed_keeps_nan_coordinates_and_holds():
    ap = airborne_at((0.0, 0.0, 1.0), ground_z_m=None)
    top = [0.0]
    assert ap.request_reposition((5.0, 0.0, NAN), ground_speed_mps=1.0, yaw_rad=0.5) is None
    ap.step(1200 * OUTER_STEPS)  # 12 s: 5 m at 1 m/s, then held
    assert ap.mode is Mode.HOLD and ap.state.p_enu_m == pytest.approx([5.0, 0.0, 1.0], abs=0.05)
    assert ap.state.att_rad[1] == pytest.approx(0.5, abs=0.01)
    assert ap.request_reposition((NAN, NAN, 2.0)) is None  # only the altitude
    fly(ap, lambda: abs(ap.state.p_enu_m[2] - 2.0) < 0.02, 10.0,
        lambda a: top.append(max(top.pop(), hspeed(a))))
    assert ap.state.p_enu_m[:2] == pytest.approx([5.0, 0.0], abs=0.05) and top[0] < 0.1


def test_reposition_speed_is_the_requested_ground_speed():
    ap = airborne_at((0.0, 0.0, 1.0), ground_z_m=None)
    top = [0.0]
    assert ap.request_reposition((8.0, 0.0, 1.0), ground_speed_mps=1.5) is None
    fly(ap, lambda: ap.state.p_enu_m[0] > 7.9, 20.0, lambda a: top.append(max(top.pop(), hspeed(a))))
    assert top[0] == pytest.approx(1.5, abs=0.15)


@pytest.mark.parametrize("p, speed, why", [
    ((math.inf, 0.0, 1.0), -1.0, "not finite"), ((NAN, 0.0, 1.0), -1.0, "x and y"),
    ((1.0, 0.0, 1.0), math.inf, "not finite")])
def test_a_bad_reposition_is_refused_by_reason_and_flies_nothing(p, speed, why):
    ap = airborne_at((0.0, 0.0, 1.0), ground_z_m=None)
    before = ap.state.p_enu_m.copy()
    refusal = ap.request_reposition(p, ground_speed_mps=speed)
    assert refusal is not None and why in refusal and ap.rejected[refusal] == 1
    ap.step(100 * OUTER_STEPS)
    assert ap.state.p_enu_m == pytest.approx(before, abs=0.05)


def test_reposition_disarmed_is_refused_and_home_is_where_it_armed():
    ap = core((1.0, 2.0, 0.0), ground_z_m=0.0)
    assert ap.home_enu_m == (1.0, 2.0, 0.0)  # boot position before arming
    assert "disarmed" in ap.request_reposition((3.0, 0.0, 1.0))
    ap = airborne_at((3.0, 0.0, 1.0))
    assert ap.home_enu_m == (0.0, 0.0, 0.0)
    assert ap.request_mode(Mode.LAND) is None
    fly(ap, lambda: not ap.armed, 20.0)
    assert ap.arm() is None and ap.home_enu_m == pytest.approx((3.0, 0.0, 0.0), abs=0.05)  # armed again here
