"""MAVProxy against the autopilot process: `wp load FILE` uploads a QGC WPL 110 mission, MAV_CMD_
MISSION_START flies it (take off, a waypoint, return to launch), and it ends landed and disarmed;
`wp list` downloads the same mission. MAVProxy is driven through its stdin (tests/mavproxy_driver.py).

MAVProxy names no AUTO mode for a PX4 vehicle (pymavlink's px4_map), and its `mode MISSION` fails
with MAVProxy 1.8.75 and pymavlink 2.4.50 before sending anything (docs/guide/missions.md); the
mission is started as pymavlink's own set_mode_auto starts one, with MAV_CMD_MISSION_START, or by
`mode 4`: the AUTO base mode, which PX4 takes as AUTO.MISSION."""
from __future__ import annotations

import math

import pytest

from mavproxy_driver import MavProxy

from bridge.lab.autopilot_process import start_autopilot

LAT0, LON0 = 47.397742, 8.545594  # paper's geodetic origin
EARTH_RADIUS_M = 6378137.0
HOME_EAST_M = 0.8  # paper's vehicle 1 starts at (0.8, 0, -5)
GROUND_Z_M = -5.0
ALT_M = 1.5
NORTH_M = 2.0
PARAMS = {"NAV_ACC_RAD": 0.3, "RTL_RETURN_ALT": 1.5, "RTL_DESCEND_ALT": 1.0, "RTL_LAND_DELAY": 0.0,
          "COM_DISARM_LAND": 0.5, "MPC_LAND_SPEED": 1.0}
FLIGHT_S = 40.0  # the whole flight's bound on a loaded machine


def wpl_file(path) -> int:
    """QGC WPL 110: seq current frame command p1 p2 p3 p4 lat lon alt autocontinue."""
    lon_home = LON0 + math.degrees(HOME_EAST_M / (EARTH_RADIUS_M * math.cos(math.radians(LAT0))))
    lat_north = LAT0 + math.degrees(NORTH_M / EARTH_RADIUS_M)
    rows = [(0, 1, 3, 22, 0, 0, 0, "nan", LAT0, lon_home, ALT_M, 1),   # NAV_TAKEOFF, over home
            (1, 0, 3, 16, 0, 0.3, 0, "nan", lat_north, lon_home, ALT_M, 1),  # NAV_WAYPOINT 2 m north
            (2, 0, 2, 20, 0, 0, 0, 0, 0, 0, 0, 1)]  # NAV_RETURN_TO_LAUNCH
    path.write_text("QGC WPL 110\n" + "".join("\t".join(str(v) for v in r) + "\n" for r in rows))
    return len(rows)


@pytest.mark.parametrize("start", ["long MISSION_START", "mode 4"])
def test_mavproxy_wp_load_then_mission_start_flies_it_and_lands_disarmed(tmp_path, start):
    """``mode 4``: MAVProxy's DO_SET_MODE with base mode MAV_MODE_FLAG_AUTO_ENABLED and no custom
    mode, which PX4's commander takes as AUTO.MISSION (the AUTO mode a PX4 vehicle has)."""
    n = wpl_file(tmp_path / "mission.txt")
    ap = start_autopilot(str(tmp_path), "--ground-z", str(GROUND_Z_M))
    mp = MavProxy(int(ap.ports["gcs_port"]), tmp_path)
    try:
        assert mp.wait_for("parameters", 20) is not None, "".join(mp.seen[-20:])
        for name, value in PARAMS.items():
            mp.send(f"param set {name} {value}")
        mp.send("wp load mission.txt")
        assert mp.wait_for(f"Loaded {n} waypoints", 10) is not None, "".join(mp.seen[-20:])
        assert mp.wait_for("Got MISSION_ACK: TYPE_MISSION: ACCEPTED", 10) is not None, "".join(mp.seen[-20:])
        mp.send("arm throttle")
        assert mp.wait_for("ARMED", 10) is not None, "".join(mp.seen[-20:])
        mp.send(start)
        assert mp.wait_for("waypoint 1", FLIGHT_S) is not None, "".join(mp.seen[-30:])  # takeoff reached
        assert mp.wait_for("waypoint 2", FLIGHT_S) is not None, "".join(mp.seen[-30:])  # the waypoint reached
        assert mp.wait_for("DISARMED", FLIGHT_S) is not None, "".join(mp.seen[-30:])  # RTL landed, disarmed
        mp.send("wp list")
        assert mp.wait_for(f"Requesting {n} waypoints", 10) is not None, "".join(mp.seen[-20:])
    finally:
        mp.close()
        ap.stop()
    log = open(tmp_path / "vehicle1.log").read()
    assert "AUTO.MISSION" in log and "AUTO.RTL" in log and "landed (land detector)" in log
