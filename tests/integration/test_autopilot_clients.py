"""Off-the-shelf ground stations against the autopilot process: MAVSDK (native) and MAVProxy."""
from __future__ import annotations

import os
import time

import pytest

from mavproxy_driver import MavProxy
from processes import until

from bridge.lab.autopilot_process import start_autopilot


def test_mavsdk_ground_station_reads_telemetry_arms_and_flies_offboard_attitude(autopilot):
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Attitude, Offboard
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import Telemetry

    port = int(autopilot.ports["gcs_port"])  # MAVSDK as a GCS, on the GCS link
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    with Mavsdk(cfg) as mavsdk:
        assert int(mavsdk.add_any_connection(f"udpin://0.0.0.0:{port}")) == 0  # SUCCESS
        system = mavsdk.first_autopilot(10.0)
        assert system is not None and system.get_system_id() == autopilot.sysid
        tel = Telemetry(system)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and not tel.health().is_armable:
            time.sleep(0.1)
        health = tel.health()
        assert health.is_armable and health.is_global_position_ok and health.is_local_position_ok
        pos = tel.position()
        assert pos.latitude_deg == pytest.approx(47.397742, abs=1e-5)
        assert pos.absolute_altitude_m == pytest.approx(488.0 - 5.0, abs=0.01)  # paper: z = -5 m
        pv = tel.position_velocity_ned()
        # as on PX4 SITL the local frame's origin is where the vehicle booted (docs/design/frames-ids-ports.md)
        assert pv.position.down_m == pytest.approx(0.0, abs=0.01)
        yaw = tel.attitude_euler().yaw_deg
        assert yaw == pytest.approx(60.0, abs=0.01)  # paper follower 1: psi = pi/6 -> yaw_NED 60 deg
        hover = Param(system).get_param_float("MPC_THR_HOVER")
        Action(system).arm()
        assert until(tel.armed)
        off = Offboard(system)
        off.set_attitude(Attitude(10.0, 0.0, yaw, hover))
        # no pause: MAVSDK's set_attitude sent one setpoint, which is enough (PX4's rule)
        off.start()
        roll = None
        deadline = time.monotonic() + 4
        while time.monotonic() < deadline:
            roll = tel.attitude_euler().roll_deg
            if abs(roll - 10.0) < 0.3:
                break
            time.sleep(0.05)
        assert roll == pytest.approx(10.0, abs=0.3)
        assert off.is_active()
        off.stop()
        Action(system).disarm()
        assert until(lambda: not tel.armed())
    log = open(os.path.join(autopilot.log_dir, "vehicle1.log")).read()
    assert "offboard engaged" in log


def test_mavproxy_connects_loads_parameters_and_arms(autopilot, tmp_path):
    mp = MavProxy(int(autopilot.ports["gcs_port"]), tmp_path)
    try:
        line = mp.wait_for("parameters", 20)  # "Received 29 parameters" once the link is up
        assert line is not None and "Received" in line, "".join(mp.seen[-20:])
        mp.send("param show COM_OBL_RC_ACT")
        assert mp.wait_for("COM_OBL_RC_ACT", 5).split()[-1] == "4"  # int32, decoded bytewise
        mp.send("arm throttle")
        assert mp.wait_for("ARMED", 10) is not None, "".join(mp.seen[-20:])
        mp.send("disarm")
        assert mp.wait_for("DISARMED", 10) is not None
    finally:
        mp.close()
    assert mp.proc.returncode is not None


def test_mavproxy_without_the_key_sees_a_signed_vehicle_and_with_it_commands_it(tmp_path):
    """A signed vehicle (formation's per-vehicle key, made from a passphrase): MAVProxy without
    the key reads its telemetry and parameters but cannot arm it; given the key with
    `signing key <passphrase>` (typed on its console, as a user does), it arms it."""
    from bridge.mavlink.signing import ensure_vehicle_keys

    key = ensure_vehicle_keys(tmp_path / "keys", [1])[1]
    passphrase = (tmp_path / "keys" / "vehicle1.passphrase").read_text().strip()
    ap = start_autopilot(str(tmp_path), "--signing-key", str(key))
    mp = MavProxy(int(ap.ports["gcs_port"]), tmp_path)
    try:
        line = mp.wait_for("parameters", 20)  # telemetry and parameters need no key
        assert line is not None and "Received" in line, "".join(mp.seen[-20:])
        mp.send("arm throttle")
        assert mp.wait_for("ARMED", 4) is None, "armed without the key"
        mp.send("signing key " + passphrase)
        assert mp.wait_for("Setup signing key", 5) is not None, "".join(mp.seen[-20:])
        mp.send("arm throttle")
        assert mp.wait_for("ARMED", 10) is not None, "".join(mp.seen[-20:])
        mp.send("disarm")
        assert mp.wait_for("DISARMED", 10) is not None
    finally:
        mp.close()
        ap.stop()
    log = open(os.path.join(str(tmp_path), "vehicle1.log")).read()
    assert "rejected: unsigned" in log and log.count("armed in") == 1
