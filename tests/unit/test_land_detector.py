"""The land detector (sim/land_detector.py), the ground contact (sim/plant.py) and the landing
they end in the autopilot core: touchdown, landed state, COM_DISARM_LAND, takeoff from the ground."""
from __future__ import annotations

import numpy as np
import pytest

from agents.attitude import AttitudeGains
from agents.differentiator import DifferentiatorParams
from sim.autopilot import Autopilot, AutopilotConfig
from sim.land_detector import (
    CLOSE_TO_GROUND_M,
    LNDMC_TRIG_TIME_S,
    LNDMC_Z_VEL_MAX_MPS,
    LandDetector,
    LandedState,
    LandInputs,
)
from sim.modes import Mode
from sim.plant import rest_on_ground
from sim.vehicle import VehicleParams, VehicleState

DT_S = 0.01
HOVER, THR_MIN = 0.5, 0.12


def on_ground(**kw) -> LandInputs:
    """Armed, landing, resting on the ground at low thrust (each field overridable)."""
    base = dict(armed=True, height_m=0.0, vz_up_mps=0.0, vxy_mps=0.0, thrust_norm=THR_MIN,
                hover_thrust_norm=HOVER, min_thrust_norm=THR_MIN, descending=True)
    return LandInputs(**{**base, **kw})


def run(det: LandDetector, inputs: LandInputs, t0_s: float, duration_s: float) -> float:
    t = t0_s
    while t < t0_s + duration_s - 1e-9:
        det.update(t, inputs)
        t += DT_S
    return t


def airborne(det: LandDetector) -> float:
    det.update(0.0, on_ground(height_m=5.0, vz_up_mps=1.0, descending=False))
    assert not det.landed and det.state is LandedState.IN_AIR
    return DT_S


def test_disarmed_is_landed_and_on_ground():
    det = LandDetector()
    det.update(0.0, on_ground(armed=False, height_m=30.0, vz_up_mps=-3.0))
    assert det.landed and det.state is LandedState.ON_GROUND and det.landed_since_s is None


def test_the_three_stages_take_lndmc_trig_time_then_landed():
    det = LandDetector()
    t = airborne(det)
    t_touch = t
    t = run(det, on_ground(), t, LNDMC_TRIG_TIME_S / 3 + DT_S)
    assert det.ground_contact and not det.maybe_landed and not det.landed
    assert det.state is LandedState.LANDING
    t = run(det, on_ground(), t, LNDMC_TRIG_TIME_S / 3)
    assert det.maybe_landed and not det.landed
    run(det, on_ground(), t, LNDMC_TRIG_TIME_S / 3 + DT_S)
    assert det.landed and det.state is LandedState.ON_GROUND
    assert det.landed_since_s == pytest.approx(t_touch + LNDMC_TRIG_TIME_S, abs=2 * DT_S)


@pytest.mark.parametrize("change", [
    dict(vz_up_mps=-0.5),  # still sinking
    dict(thrust_norm=HOVER),  # holding itself up: not low thrust
    dict(height_m=CLOSE_TO_GROUND_M + 0.5),  # not near the ground
    dict(vxy_mps=2.0),  # sliding
    dict(descending=False),  # no descent commanded (hovering low in HOLD)
])
def test_never_landed_while_a_condition_fails(change):
    det = LandDetector()
    t = airborne(det)
    run(det, on_ground(**change), t, 3 * LNDMC_TRIG_TIME_S)
    assert not det.landed


def test_a_failing_condition_restarts_the_stages():
    det = LandDetector()
    t = airborne(det)
    t = run(det, on_ground(), t, 0.9 * LNDMC_TRIG_TIME_S)
    det.update(t, on_ground(vz_up_mps=-1.0))  # a bounce
    t = run(det, on_ground(), t + DT_S, 0.9 * LNDMC_TRIG_TIME_S)
    assert not det.landed


def test_landed_clears_on_climb_or_height_and_reports_takeoff():
    det = LandDetector()
    det.update(0.0, on_ground(descending=False))  # armed on the ground: landed from now
    assert det.landed and det.landed_since_s == 0.0
    det.update(0.1, on_ground(descending=False, taking_off=True, vz_up_mps=LNDMC_Z_VEL_MAX_MPS + 0.1,
                              thrust_norm=0.8))
    assert not det.landed and det.state is LandedState.TAKEOFF
    det2 = LandDetector()
    det2.update(0.0, on_ground(descending=False))
    det2.update(0.1, on_ground(descending=False, height_m=CLOSE_TO_GROUND_M + 0.1))
    assert not det2.landed and det2.state is LandedState.IN_AIR


def test_nan_inputs_are_not_landed():
    det = LandDetector()
    t = airborne(det)
    run(det, on_ground(vz_up_mps=float("nan")), t, 3 * LNDMC_TRIG_TIME_S)
    assert not det.landed


def test_rest_on_ground_stops_the_fall_only_at_or_below_the_plane():
    x = [1.0, 2.0, 0.5, 0.3, 0.4, -2.0] + [0.0] * 6
    assert not rest_on_ground(x, 0.0) and x[2] == 0.5 and x[5] == -2.0
    x[2] = -0.01
    assert rest_on_ground(x, 0.0)
    assert x[2] == 0.0 and x[5] == 0.0 and x[3] == x[4] == 0.0 and x[0:2] == [1.0, 2.0]
    x[5] = 1.0  # lifting off: the upward speed is kept
    assert rest_on_ground(x, 0.0) and x[5] == 1.0


def core(z_m: float, ground_z_m: float | None) -> Autopilot:
    return Autopilot(AutopilotConfig(
        params=VehicleParams(), initial=VehicleState(p_enu_m=np.array([0.0, 0.0, z_m])), gains=AttitudeGains(),
        diff=DifferentiatorParams(), inner_rate_hz=1000.0, outer_rate_hz=100.0, thrust_full_scale_n=20.0,
        ground_z_enu_m=ground_z_m))


def step_until(ap: Autopilot, done, max_s: float) -> None:
    for _ in range(int(max_s * 100)):
        if done():
            return
        ap.step(10)


def test_takeoff_from_the_ground_then_land_on_it_disarms_com_disarm_land_after_touchdown():
    ap = core(0.0, 0.0)
    assert ap.params.set("MIS_TAKEOFF_ALT", 1.0) is None
    assert ap.request_mode(Mode.TAKEOFF) is None and ap.arm() is None
    assert ap.landed_state is LandedState.ON_GROUND or ap.landed_state is LandedState.TAKEOFF
    step_until(ap, lambda: ap.mode is Mode.HOLD, 10.0)
    assert ap.mode is Mode.HOLD and ap.state.p_enu_m[2] == pytest.approx(1.0, abs=0.15)
    assert not ap.landed and ap.landed_state is LandedState.IN_AIR
    assert ap.request_mode(Mode.LAND) is None
    step_until(ap, lambda: ap.landed, 10.0)
    assert ap.landed and ap.armed and ap.landed_state is LandedState.ON_GROUND
    t_landed = ap.t_s
    assert ap.state.p_enu_m[2] == pytest.approx(0.0, abs=1e-9)  # on the plane, not through it
    assert ap.target.thrust_n <= 0.12 * 20.0 + 1e-9  # spooled down to MPC_THR_MIN
    step_until(ap, lambda: not ap.armed, 10.0)
    assert not ap.armed
    assert ap.t_s - t_landed == pytest.approx(ap.params["COM_DISARM_LAND"], abs=0.02)
    assert ap.state.p_enu_m[2] == pytest.approx(0.0, abs=1e-9)


def test_armed_on_the_ground_in_hold_is_not_disarmed_by_the_land_detector():
    ap = core(0.0, 0.0)
    ap.arm()
    ap.step(5000)  # 5 s > COM_DISARM_LAND: it never took off, so the landing rule does not apply
    assert ap.armed


def test_without_a_ground_plane_land_ends_at_home_landed_and_disarmed():
    ap = core(-20.0, None)  # the paper's vehicles start below z = 0, with no ground
    assert ap.params.set("MIS_TAKEOFF_ALT", 1.5) is None
    ap.request_mode(Mode.TAKEOFF)
    ap.arm()
    step_until(ap, lambda: ap.mode is Mode.HOLD, 10.0)
    ap.request_mode(Mode.LAND)
    step_until(ap, lambda: not ap.armed, 15.0)
    assert not ap.armed and ap.landed
    assert ap.state.p_enu_m[2] == pytest.approx(-20.0, abs=1e-9)  # at its home, not below


def test_nav_takeoff_altitude_climbs_to_it_and_never_down():
    ap = core(0.0, 0.0)
    ap.arm()
    assert ap.request_takeoff(0.6) is None  # ENU z 0.6 m, not MIS_TAKEOFF_ALT (2.5 m)
    step_until(ap, lambda: ap.mode is Mode.HOLD, 10.0)
    assert ap.state.p_enu_m[2] == pytest.approx(0.6, abs=0.15)
    assert ap.request_takeoff(float("nan")) is not None and ap.mode is Mode.HOLD  # refused, nothing flown
    ap.request_mode(Mode.HOLD)
    assert ap.request_takeoff(-3.0) is None  # below where it is: it holds (PX4: already higher)
    assert ap.hold.p_ref_enu_m[2] == pytest.approx(ap.measured_state.p_enu_m[2])
