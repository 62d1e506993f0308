"""PX4's local frames over real UDP with pymavlink (127.0.0.1, free ports): each autopilot's
LOCAL_POSITION_NED is relative to its own origin (GPS_GLOBAL_ORIGIN: where it booted, as PX4
SITL's EKF origin), agrees with GLOBAL_POSITION_INT, and SET_GPS_GLOBAL_ORIGIN moves it."""
from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from agents.frames import enu_from_geodetic, local_origin_enu, ned_from_enu_xyz, vector_enu_from_ned
from bridge.lab.autopilot_process import command, connect, start_autopilot, wait_msg
from bridge.scenario.reader import load_scenario

M = mavlink
WIRE_M = 0.02  # the wire's geodetic resolution: 1e-7 deg is 1.1 cm, altitude in mm
FLOAT32_M = 1e-5


@pytest.fixture
def autopilot(tmp_path):
    procs = []

    def start(vehicle):
        d = tmp_path / f"v{vehicle}"
        d.mkdir()
        ap = start_autopilot(str(d), vehicle=vehicle)
        procs.append(ap)
        return ap

    yield start
    for ap in procs:
        ap.stop()


def link(ap):
    conn = connect(int(ap.ports["offboard_port"]))
    assert wait_msg(conn, "HEARTBEAT", lambda m: m.get_srcSystem() == ap.sysid, timeout=5) is not None
    return conn


def requested(conn, ap, name):
    conn.mav.command_long_send(ap.sysid, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, getattr(M, f"MAVLINK_MSG_ID_{name}"),
                               0, 0, 0, 0, 0, 0)
    m = wait_msg(conn, name, timeout=3)
    assert m is not None, name
    return m


def swarm_of_origin(o, swarm):
    return np.array(local_origin_enu(o.latitude * 1e-7, o.longitude * 1e-7, o.altitude * 1e-3, swarm))


def swarm_of_global(gp, swarm):
    return enu_from_geodetic(gp.lat * 1e-7, gp.lon * 1e-7, gp.alt * 1e-3, swarm.lat_deg, swarm.lon_deg, swarm.alt_m)


def test_each_vehicle_reports_its_own_local_frame_and_it_agrees_with_the_global_position(autopilot):
    scenario = load_scenario("paper")
    swarm = scenario.origin
    seen = {}
    for vehicle in (1, 2):
        ap = autopilot(vehicle)
        conn = link(ap)
        origin, lp = requested(conn, ap, "GPS_GLOBAL_ORIGIN"), requested(conn, ap, "LOCAL_POSITION_NED")
        gp, home = requested(conn, ap, "GLOBAL_POSITION_INT"), requested(conn, ap, "HOME_POSITION")
        start = np.array(scenario.vehicle(vehicle).initial.p_enu_m, dtype=float)
        # PX4 SITL: the local origin is where the vehicle booted, so its local position is ~0
        assert max(abs(lp.x), abs(lp.y), abs(lp.z)) < WIRE_M
        np.testing.assert_allclose(swarm_of_origin(origin, swarm), start, atol=WIRE_M)
        # origin + local position = the global position (the swarm frame both ways)
        via_local = swarm_of_origin(origin, swarm) + vector_enu_from_ned([lp.x, lp.y, lp.z])
        np.testing.assert_allclose(via_local, swarm_of_global(gp, swarm), atol=WIRE_M)
        np.testing.assert_allclose(via_local, start, atol=FLOAT32_M)
        # HOME_POSITION: where it started, its x, y, z in the local frame
        assert (home.latitude, home.longitude, home.altitude) == (gp.lat, gp.lon, gp.alt)
        np.testing.assert_allclose([home.x, home.y, home.z], [lp.x, lp.y, lp.z], atol=FLOAT32_M)
        seen[vehicle] = (origin, via_local, start)
    (o1, p1, s1), (o2, p2, s2) = seen[1], seen[2]
    assert (o1.latitude, o1.longitude, o1.altitude) != (o2.latitude, o2.longitude, o2.altitude)
    np.testing.assert_allclose(p2 - p1, s2 - s1, atol=2 * FLOAT32_M)  # relative positions, as against PX4


def test_set_gps_global_origin_moves_the_local_frame_and_not_the_global_position(autopilot):
    scenario = load_scenario("paper")
    swarm = scenario.origin
    ap = autopilot(1)
    conn = link(ap)
    old, lp0 = requested(conn, ap, "GPS_GLOBAL_ORIGIN"), requested(conn, ap, "LOCAL_POSITION_NED")
    gp0, home0 = requested(conn, ap, "GLOBAL_POSITION_INT"), requested(conn, ap, "HOME_POSITION")
    want = (int(round(swarm.lat_deg * 1e7)), int(round(swarm.lon_deg * 1e7)), int(round(swarm.alt_m * 1e3)))
    conn.mav.set_gps_global_origin_send(ap.sysid, *want, 0)
    new = wait_msg(conn, "GPS_GLOBAL_ORIGIN", timeout=3)  # PX4 sends it when the origin changes
    assert new is not None and (new.latitude, new.longitude, new.altitude) == want
    lp1, gp1 = requested(conn, ap, "LOCAL_POSITION_NED"), requested(conn, ap, "GLOBAL_POSITION_INT")
    home1 = requested(conn, ap, "HOME_POSITION")
    offset_ned = ned_from_enu_xyz(*(swarm_of_origin(old, swarm) - swarm_of_origin(new, swarm)))
    np.testing.assert_allclose(np.subtract([lp1.x, lp1.y, lp1.z], [lp0.x, lp0.y, lp0.z]), offset_ned, atol=FLOAT32_M)
    np.testing.assert_allclose(np.subtract([home1.x, home1.y, home1.z], [home0.x, home0.y, home0.z]), offset_ned,
                               atol=FLOAT32_M)
    # now the local frame is the swarm's: paper vehicle 1 starts at ENU (0.8, 0, -5), NED (0, 0.8, 5)
    assert (lp1.x, lp1.y, lp1.z) == pytest.approx(ned_from_enu_xyz(*scenario.vehicle(1).initial.p_enu_m), abs=FLOAT32_M)
    assert (gp1.lat, gp1.lon, gp1.alt) == (gp0.lat, gp0.lon, gp0.alt)
    # a refused origin is counted by reason (a STATUSTEXT) and moves nothing
    conn.mav.set_gps_global_origin_send(ap.sysid, 91 * 10**7, want[1], want[2], 0)
    text = wait_msg(conn, "STATUSTEXT", lambda m: "origin out of range" in m.text, timeout=3)
    assert text is not None
    again = requested(conn, ap, "GPS_GLOBAL_ORIGIN")
    assert (again.latitude, again.longitude, again.altitude) == want
    assert command(conn, ap.sysid, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN).result \
        == M.MAV_RESULT_ACCEPTED
