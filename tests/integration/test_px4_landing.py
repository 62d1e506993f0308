"""MAVSDK's takeoff-and-land, as a PX4 user runs it against PX4 SITL, against the autopilot
process: arm, take off to MIS_TAKEOFF_ALT (small for the test), land, and end on the ground
(relative altitude near 0, ``in_air`` False) and disarmed COM_DISARM_LAND after touchdown."""
from __future__ import annotations

import time

import pytest

from mavsdk_client import mavsdk_autopilot
from processes import until

from bridge.lab.autopilot_process import start_autopilot

TAKEOFF_ALT_M = 1.0
ON_GROUND_M = 0.1  # relative altitude on the ground


@pytest.mark.parametrize("extra", [("--ground-z", "-5.0"), ()], ids=["ground-plane", "no-ground-home"])
def test_mavsdk_takeoff_and_land_ends_on_the_ground_disarmed(tmp_path, extra):
    """Paper's vehicle 1 starts at z = -5 m: on a ground plane there (--ground-z), or with none
    (paper has no ground: LAND ends at its home, docs/design/processes.md)."""
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import Telemetry

    ap = start_autopilot(str(tmp_path), *extra)
    try:
        with mavsdk_autopilot(int(ap.ports["gcs_port"])) as system:
            tel, action, param = Telemetry(system), Action(system), Param(system)
            assert until(lambda: tel.health().is_armable, 5.0)
            param.set_param_float("MIS_TAKEOFF_ALT", TAKEOFF_ALT_M)
            assert until(lambda: not tel.in_air(), 3.0)  # disarmed on the ground
            action.arm()
            assert until(tel.armed)
            action.takeoff()
            assert until(lambda: tel.in_air() and tel.position().relative_altitude_m > TAKEOFF_ALT_M - 0.15, 8.0)
            time.sleep(0.5)
            assert tel.position().relative_altitude_m == pytest.approx(TAKEOFF_ALT_M, abs=0.15)
            assert tel.armed()
            action.land()
            # 1 m at MPC_LAND_SPEED, the land detector's LNDMC_TRIG_TIME, then COM_DISARM_LAND (2 s)
            assert until(lambda: not tel.armed(), 12.0)
            assert not tel.in_air()
            assert abs(tel.position().relative_altitude_m) < ON_GROUND_M
            time.sleep(1.0)  # and it stays there: no sinking
            assert abs(tel.position().relative_altitude_m) < ON_GROUND_M
    finally:
        ap.stop()
    log = open(tmp_path / "vehicle1.log").read()
    assert "COM_DISARM_LAND" in log and "landed (land detector)" in log


def test_pymavlink_nav_takeoff_altitude_amsl_is_flown(tmp_path):
    """MAV_CMD_NAV_TAKEOFF's param 7 (altitude AMSL) is where it climbs, instead of MIS_TAKEOFF_ALT."""
    from pymavlink import mavutil

    from bridge.lab.autopilot_process import command, connect, wait_msg

    m = mavutil.mavlink
    ap = start_autopilot(str(tmp_path), "--ground-z", "-5.0")
    try:
        conn = connect(int(ap.ports["gcs_port"]))
        assert wait_msg(conn, "HEARTBEAT") is not None
        assert command(conn, ap.sysid, m.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == m.MAV_RESULT_ACCEPTED
        home_amsl_m = 488.0 - 5.0  # paper's origin, vehicle 1 at z = -5 m
        ack = command(conn, ap.sysid, m.MAV_CMD_NAV_TAKEOFF, *([float("nan")] * 6), home_amsl_m + 0.8)
        assert ack.result == m.MAV_RESULT_ACCEPTED
        gp = wait_msg(conn, "GLOBAL_POSITION_INT", lambda g: g.relative_alt > 700, timeout=8.0)
        assert gp is not None
        time.sleep(1.5)
        gp = wait_msg(conn, "GLOBAL_POSITION_INT")
        assert gp.relative_alt == pytest.approx(800, abs=150)  # mm above home, not MIS_TAKEOFF_ALT's 2.5 m
    finally:
        ap.stop()
