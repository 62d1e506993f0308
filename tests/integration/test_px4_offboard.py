"""PX4 users' first offboard scripts against `formation autopilot --scenario paper` in real
time: MAVSDK offboard attitude after one setpoint, position NED and velocity NED (flown by the
position controller, sim/position_control.py), and pymavlink's bad position targets refused,
counted by reason and never flown."""
from __future__ import annotations

import math
import os

import pytest
from pymavlink.dialects.v20 import common as M

from mavsdk_client import mavsdk_autopilot
from processes import until

from bridge.lab.autopilot_process import command, connect, wait_msg

TOLERANCE_M = 0.5


def test_mavsdk_offboard_attitude_starts_right_after_one_setpoint(autopilot):
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Attitude, Offboard
    from mavsdk.plugins.telemetry import Telemetry
    with mavsdk_autopilot(int(autopilot.ports['gcs_port'])) as system:
        tel, off = Telemetry(system), Offboard(system)
        assert until(lambda: tel.health().is_armable, 5)
        Action(system).arm()
        assert until(tel.armed, 3)
        off.set_attitude(Attitude(20.0, 0.0, tel.attitude_euler().yaw_deg, 0.4))
        off.start()  # at once, as MAVSDK's offboard example does on PX4
        assert until(lambda: abs(tel.attitude_euler().roll_deg - 20.0) < 1.0, 4)
        off.stop()
        Action(system).disarm()


def test_mavsdk_offboard_position_ned_then_velocity_ned(autopilot):
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Offboard, PositionNedYaw, VelocityNedYaw
    from mavsdk.plugins.telemetry import Telemetry
    with mavsdk_autopilot(int(autopilot.ports['gcs_port'])) as system:
        tel, off = Telemetry(system), Offboard(system)
        assert until(lambda: tel.health().is_armable, 5)
        start = tel.position_velocity_ned().position
        yaw = tel.attitude_euler().yaw_deg
        Action(system).arm()
        assert until(tel.armed, 3)

        def near(n, e, d):
            p = tel.position_velocity_ned().position
            return math.dist((p.north_m, p.east_m, p.down_m), (n, e, d)) < TOLERANCE_M

        up = (start.north_m, start.east_m, start.down_m - 5.0)  # 5 m above the start
        off.set_position_ned(PositionNedYaw(*up, yaw))
        off.start()
        assert until(lambda: near(*up), 12), "did not reach 5 m above the start"
        north = (up[0] + 5.0, up[1], up[2])  # then 5 m north of that
        off.set_position_ned(PositionNedYaw(*north, yaw))
        assert until(lambda: near(*north), 12), "did not reach 5 m north"
        off.set_velocity_ned(VelocityNedYaw(1.0, 0.0, -0.5, yaw))

        def velocity_ok():
            v = tel.position_velocity_ned().velocity
            return math.dist((v.north_m_s, v.east_m_s, v.down_m_s), (1.0, 0.0, -0.5)) < 0.1
        assert until(velocity_ok, 6), "did not fly 1 m/s north, 0.5 m/s up"
        off.stop()
        Action(system).disarm()
    log = open(os.path.join(autopilot.log_dir, "vehicle1.log")).read()
    assert "offboard engaged" in log


BAD_TARGETS = [  # (frame, type_mask, x, the reason counted)
    (M.MAV_FRAME_LOCAL_NED, 0b110111111000, math.nan, "position target: non-finite x"),
    (99, 0b110111111000, 0.0, "position target: unknown frame"),
    (M.MAV_FRAME_LOCAL_NED, 0b110111111101, 0.0, "position target: no setpoint for axis y"),
]


def test_pymavlink_bad_position_targets_are_refused_counted_and_never_flown(autopilot):
    sysid = autopilot.sysid
    conn = connect(int(autopilot.ports["offboard_port"]))
    assert wait_msg(conn, "HEARTBEAT", lambda m: m.get_srcSystem() == sysid, timeout=5) is not None
    before = wait_msg(conn, "LOCAL_POSITION_NED")
    texts = []
    for frame, mask, x, _ in BAD_TARGETS:
        conn.mav.set_position_target_local_ned_send(0, sysid, 1, frame, mask, x, 0.0, -20.0, 0, 0, 0, 0, 0, 0, 0, 0)
        wait_msg(conn, "STATUSTEXT", lambda m: texts.append(m.text) or False, timeout=0.3)
    ack = command(conn, sysid, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)
    assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED  # none of them counts as a setpoint
    for *_, reason in BAD_TARGETS:
        assert any(t.startswith(f"rejected: {reason}"[:50]) for t in texts), (reason, texts)
    after = wait_msg(conn, "LOCAL_POSITION_NED")
    assert after.z == pytest.approx(before.z, abs=1e-6)  # never flown
    autopilot.stop()
    log = open(os.path.join(autopilot.log_dir, "vehicle1.log")).read()
    for *_, reason in BAD_TARGETS:
        assert f"'{reason}': 1" in log  # the counters at stop, by reason
