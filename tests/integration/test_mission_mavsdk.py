"""MAVSDK's mission plugin, as in its own `mission` example against PX4 SITL, against
`formation autopilot --scenario paper --vehicle 0 --gcs off --realtime`: a three-waypoint mission
with return to launch (small distances and altitudes, the parameters set for the test through
MAVSDK's param plugin), its progress reported to the end, ending landed and disarmed at home."""
from __future__ import annotations

import math
import time

import pytest

from mavsdk_client import mavsdk_autopilot
from processes import until

from bridge.lab.autopilot_process import start_autopilot

LAT0, LON0 = 47.397742, 8.545594  # paper's geodetic origin
HOME_ENU_M = (0.0, 5.0, 0.0)  # paper's leader starts on its helix at t = 0
GROUND_Z_M = HOME_ENU_M[2]
EARTH_RADIUS_M = 6378137.0
ALT_M = 1.5  # the waypoints' relative altitude
LEG_M = 2.0  # the square's side
PARAMS = {"MPC_XY_CRUISE": 3.0, "NAV_ACC_RAD": 0.3, "RTL_RETURN_ALT": 1.5, "RTL_DESCEND_ALT": 1.0,
          "RTL_LAND_DELAY": 0.0, "COM_DISARM_LAND": 0.5, "MPC_LAND_SPEED": 1.0}
AT_HOME_M = 0.3  # horizontal distance from home at the end
ON_GROUND_M = 0.1  # relative altitude on the ground
MISSION_TIMEOUT_S = 40.0


def latlon(east_m: float, north_m: float) -> tuple[float, float]:
    """The geodetic point of an ENU offset (flat earth, agents/frames.py's model)."""
    lat = LAT0 + math.degrees(north_m / EARTH_RADIUS_M)
    return lat, LON0 + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(LAT0))))


def test_mavsdk_mission_example_flies_three_waypoints_and_returns_home_landed_disarmed(tmp_path):
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import Telemetry

    nan = float("nan")
    ap = start_autopilot(str(tmp_path), "--gcs", "off", "--realtime", "--ground-z", str(GROUND_Z_M), vehicle=0)
    try:
        with mavsdk_autopilot(int(ap.ports["offboard_port"])) as system:
            tel, action, param, mission = Telemetry(system), Action(system), Param(system), Mission(system)
            assert until(lambda: tel.health().is_armable, 5.0)
            for name, value in PARAMS.items():
                param.set_param_float(name, value)
            home = tel.position()

            def waypoint(east_m, north_m):
                lat, lon = latlon(HOME_ENU_M[0] + east_m, HOME_ENU_M[1] + north_m)
                return MissionItem(lat, lon, ALT_M, 2.0, True, nan, nan, MissionItem.CameraAction.NONE, nan, nan,
                                   0.3, nan, nan, MissionItem.VehicleAction.NONE)

            plan = MissionPlan([waypoint(0.0, LEG_M), waypoint(LEG_M, LEG_M), waypoint(LEG_M, 0.0)])
            mission.set_return_to_launch_after_mission(True)
            mission.upload_mission(plan)
            progress = []
            mission.subscribe_mission_progress(lambda p, *_: progress.append((p.current, p.total)))
            action.arm()
            mission.start_mission()
            assert until(mission.is_mission_finished, MISSION_TIMEOUT_S), progress
            assert progress[-1] == (3, 3)
            currents = [c for c, _ in progress]
            assert currents == sorted(currents) and {0, 1, 2} <= set(currents), progress  # each item, in order
            assert until(lambda: not tel.armed(), 20.0)  # RTL: back, down, landed, COM_DISARM_LAND
            end = tel.position()
            assert not tel.in_air()
            assert abs(end.relative_altitude_m) < ON_GROUND_M
            north = math.radians(end.latitude_deg - home.latitude_deg) * EARTH_RADIUS_M
            east = math.radians(end.longitude_deg - home.longitude_deg) * EARTH_RADIUS_M * math.cos(math.radians(LAT0))
            assert math.hypot(north, east) < AT_HOME_M
            downloaded = mission.download_mission()
            assert len(downloaded.mission_items) == 3
            assert downloaded.mission_items[1].latitude_deg == pytest.approx(plan.mission_items[1].latitude_deg, abs=1e-7)
            time.sleep(0.5)
    finally:
        ap.stop()
    log = open(tmp_path / "vehicle0.log").read()
    assert "AUTO.MISSION" in log and "AUTO.RTL" in log
