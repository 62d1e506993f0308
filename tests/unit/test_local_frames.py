"""PX4's local frames: each autopilot's LOCAL_POSITION_NED relative to its own origin (its EKF
origin, GPS_GLOBAL_ORIGIN), SET_GPS_GLOBAL_ORIGIN, and the agent's mapping into the swarm frame
(agents/frames.py, bridge/mavlink/telemetry.py, services.py, offboard_telemetry.py): no sockets."""
from __future__ import annotations

import struct
from collections import Counter

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from agents.attitude import AttitudeGains
from agents.differentiator import DifferentiatorParams
from agents.frames import (enu_from_geodetic, geodetic_from_enu, local_from_swarm_xyz, local_origin_enu,
                           ned_from_enu_xyz, swarm_from_local_xyz)
from bridge.mavlink.offboard_telemetry import telemetry_of
from bridge.mavlink.services import GcsServices
from bridge.mavlink.telemetry import DEG_E7, M_TO_MM, TelemetryBuilder
from sim.autopilot import Autopilot, AutopilotConfig
from sim.scenario import GeodeticOrigin
from sim.vehicle import VehicleParams, VehicleState

SWARM = GeodeticOrigin()  # PX4 SITL's Zurich home, the built-in scenarios' origin
START_ENU_M = (12.5, -30.25, -5.0)
PARAMS = VehicleParams()


def f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", v))[0]


def make_core() -> Autopilot:
    cfg = AutopilotConfig(params=PARAMS, initial=VehicleState(p_enu_m=np.array(START_ENU_M)), gains=AttitudeGains(),
                          diff=DifferentiatorParams(), inner_rate_hz=1000.0, outer_rate_hz=100.0,
                          thrust_full_scale_n=2.5 * PARAMS.weight_n, sys_id=2)
    return Autopilot(cfg)


def wire(origin: GeodeticOrigin) -> tuple[int, int, int]:
    return int(round(origin.lat_deg * DEG_E7)), int(round(origin.lon_deg * DEG_E7)), int(round(origin.alt_m * M_TO_MM))


class FakeLink:
    mav = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)


def test_local_and_swarm_positions_round_trip():
    rng = np.random.default_rng(7)
    for _ in range(200):
        p, o = rng.uniform(-500, 500, 3), rng.uniform(-500, 500, 3)
        local = local_from_swarm_xyz(*p, o)
        np.testing.assert_allclose(swarm_from_local_xyz(*local, o), p, atol=1e-12)
        np.testing.assert_allclose(np.subtract(p, o), local, atol=0)


def test_an_origin_at_the_swarms_passes_float32_values_unchanged():
    zero = local_origin_enu(SWARM.lat_deg, SWARM.lon_deg, SWARM.alt_m, SWARM)
    assert zero == (0.0, 0.0, 0.0)
    lat, lon, alt = (v / s for v, s in zip(wire(SWARM), (DEG_E7, DEG_E7, M_TO_MM)))
    assert local_origin_enu(lat, lon, alt, SWARM) == (0.0, 0.0, 0.0)  # the degE7/mm wire round trip is exact here
    for x in (0.1, 1234.5678, -3.3e-5):
        x32 = f32(x)
        assert swarm_from_local_xyz(x32, x32, x32, zero) == (x32, x32, x32)


def test_the_origin_of_a_geodetic_point_is_its_enu_position():
    for p in ([0.0, 0.0, 0.0], [100.0, -250.0, 3.5], [-4000.0, 1200.0, -20.0]):
        lat, lon, alt = geodetic_from_enu(p, SWARM.lat_deg, SWARM.lon_deg, SWARM.alt_m)
        np.testing.assert_allclose(local_origin_enu(lat, lon, alt, SWARM), p, atol=1e-9)
        np.testing.assert_allclose(enu_from_geodetic(lat, lon, alt, SWARM.lat_deg, SWARM.lon_deg, SWARM.alt_m), p,
                                   atol=1e-9)


def test_the_default_local_origin_is_where_the_vehicle_booted():
    tel = TelemetryBuilder(make_core(), SWARM)
    _, x, y, z, *_ = tel.local_position_ned_fields()
    # the origin is the start position on the wire's grid (1e-7 deg: about 1 cm), so the local position is ~0
    assert max(abs(x), abs(y), abs(z)) < 0.01
    np.testing.assert_allclose(swarm_from_local_xyz(*ned_from_enu_xyz(x, y, z), tel.local_origin_enu_m), START_ENU_M,
                               atol=1e-9)
    home = tel.home_position(FakeLink())
    assert (home.x, home.y, home.z) == pytest.approx((x, y, z), abs=1e-6)
    origin = tel.gps_global_origin(FakeLink())
    assert (origin.latitude, origin.longitude, origin.altitude) == tel.local_origin_wire
    assert not tel.origin_changed  # the boot origin goes out on request only


def test_setting_the_origin_moves_the_local_position_by_the_offset_and_not_the_global_one():
    core = make_core()
    tel = TelemetryBuilder(core, SWARM)
    link = FakeLink()
    before, gp_before = tel.local_position_ned_fields(), tel.global_position_int(link)
    old_origin = tel.local_origin_enu_m
    rejected = Counter()
    services = GcsServices(core, tel, lambda reason, detail="", **kw: rejected.update([reason]), lambda text: None)
    services.handlers["SET_GPS_GLOBAL_ORIGIN"](link, mavlink.MAVLink_set_gps_global_origin_message(2, *wire(SWARM), 0))
    assert not rejected and tel.origin_changed
    after, gp_after = tel.local_position_ned_fields(), tel.global_position_int(link)
    assert tel.local_origin_enu_m == (0.0, 0.0, 0.0)
    assert after[1:4] == ned_from_enu_xyz(*START_ENU_M)  # the swarm's frame, exactly
    np.testing.assert_allclose(np.subtract(after[1:4], before[1:4]), ned_from_enu_xyz(*old_origin), atol=1e-9)
    assert after[4:] == before[4:]  # velocities do not move
    assert (gp_after.lat, gp_after.lon, gp_after.alt) == (gp_before.lat, gp_before.lon, gp_before.alt)
    # the agent's side maps the float32 wire values into the swarm frame through the origin it reads
    pos = mavlink.MAVLink_local_position_ned_message(*(before[0], *map(f32, before[1:])))
    att = mavlink.MAVLink_attitude_quaternion_message(before[0], 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0] * 4)
    np.testing.assert_allclose(telemetry_of(pos, att, old_origin).p_enu_m, START_ENU_M, atol=1e-5)


@pytest.mark.parametrize("target, lat, lon, armed, reason", [
    (3, 473977420, 85455940, False, "wrong target"),
    (0, 473977420, 85455940, False, "wrong target"),  # PX4 takes only its own system id
    (2, 91 * 10**7, 85455940, False, "origin out of range"),
    (2, 473977420, -181 * 10**7, False, "origin out of range"),
    (2, 473977420, 85455940, True, "origin change while armed"),
])
def test_a_refused_origin_is_counted_by_reason_and_changes_nothing(target, lat, lon, armed, reason):
    core = make_core()
    tel = TelemetryBuilder(core, SWARM)
    if armed:
        assert core.arm() is None
    before = (tel.local_origin_wire, tel.local_origin_enu_m, tel.local_position_ned_fields())
    rejected = Counter()
    services = GcsServices(core, tel, lambda why, detail="", **kw: rejected.update([why]), lambda text: None)
    services.handlers["SET_GPS_GLOBAL_ORIGIN"](FakeLink(), mavlink.MAVLink_set_gps_global_origin_message(
        target, lat, lon, 488000, 0))
    assert rejected == Counter([reason])
    assert (tel.local_origin_wire, tel.local_origin_enu_m, tel.local_position_ned_fields()) == before
    assert not tel.origin_changed


def test_the_agents_link_maps_telemetry_through_the_origin_it_reads():
    from bridge.mavlink.offboard import OffboardLink
    tel = TelemetryBuilder(make_core(), SWARM)  # its own origin: where it booted
    fields = tel.local_position_ned_fields()
    link = OffboardLink(0, 1)  # opens nothing
    link.swarm_origin = SWARM
    link._handle(tel.gps_global_origin(FakeLink()))
    assert link.origin_enu_m == tel.local_origin_enu_m
    link._handle(mavlink.MAVLink_local_position_ned_message(*fields))
    link._handle(mavlink.MAVLink_attitude_quaternion_message(fields[0], 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0] * 4))
    np.testing.assert_allclose(link.telemetry.p_enu_m, START_ENU_M, atol=1e-5)  # float32 of a ~0 local value
    # the swarm's origin set on the autopilot: the numbers pass unchanged
    tel.set_local_origin(*wire(SWARM))
    link._handle(tel.gps_global_origin(FakeLink()))
    fields = tel.local_position_ned_fields()
    link._handle(mavlink.MAVLink_local_position_ned_message(fields[0] + 1, *map(f32, fields[1:])))
    link._handle(mavlink.MAVLink_attitude_quaternion_message(fields[0] + 1, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0] * 4))
    assert link.telemetry.p_enu_m == tuple(f32(v) for v in START_ENU_M)
