"""What a simulated autopilot sends: each telemetry message built from the core's state, in
the wire frames (NED/FRD, agents/frames.py), stamped with sim time, and the per-link schedule
of the streamed ones (PX4's default rates; MAV_CMD_SET_MESSAGE_INTERVAL changes them). In
lockstep the offboard link streams only what MAV_CMD_SET_MESSAGE_INTERVAL asked of it
(``TelemetrySchedule.commanded``): its agent gets the state as the reply to each step, and a
wall-clock paced copy of it only costs the agent a wake-up and a parse.

Position, velocity and attitude are the core's ``measured_state`` (its estimator's output:
the truth plus the sensor errors of the current sample, sim/sensors.py), as a real autopilot
reports its estimate; body rates are the truth's. A message built twice at the same sim time
says the same thing: the errors depend on the sample index, not on how often one asks.

Local frame (PX4's EKF2 origin): LOCAL_POSITION_NED and HOME_POSITION's x, y, z are relative to
this vehicle's own local origin, not to the swarm's frame. By default it is where the vehicle
booted (PX4 SITL: the EKF origin is set from the first GPS fix, at the start position), held as
the geodetic point GPS_GLOBAL_ORIGIN carries (degE7, mm), so that the local position and
GPS_GLOBAL_ORIGIN agree with GLOBAL_POSITION_INT to the wire's resolution; SET_GPS_GLOBAL_ORIGIN
moves it (``set_local_origin``). docs/design/frames-ids-ports.md.
"""
from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import common as mavlink

from agents.frames import (euler_ned_from_paper, frd_from_flu_xyz, geodetic_from_enu, local_from_swarm_xyz,
                           local_origin_enu, ned_from_enu_xyz, quaternion_ned_frd_from_euler_wxyz,
                           rates_frd_from_flu, vector_ned_from_enu)
from bridge.mavlink.attitude_target import IGNORE_BODY_RATES
from bridge.mavlink.link import TELEMETRY_IDS
from bridge.mavlink.position_target import echo_fields
from sim.autopilot import Autopilot
from sim.modes import Mode
from sim.scenario import GeodeticOrigin

PX4_VERSION = (1, 15, 0)  # the PX4 release whose MAVLink behaviour this mimics
MAVLINK_VERSION = 3  # HEARTBEAT's mavlink_version
DEG_E7, M_TO_MM, MPS_TO_CMPS = 1e7, 1e3, 100.0  # the wire's units: degrees * 1e7, mm, cm/s
GPS_EPH_EPV_CM = 100  # the fix's reported horizontal and vertical dilution (1.00)
GPS_SATELLITES = 12
COG_UNKNOWN = 65535  # GPS_RAW_INT's course over ground when the vehicle does not move
VEL_MAX_CMPS = 65534  # GPS_RAW_INT's largest ground speed (65535: unknown)
COURSE_MIN_SPEED_MPS = 0.05  # slower: no course over ground
BATTERY_MV, BATTERY_REMAINING_PCT, CURRENT_UNKNOWN = 16000, 100, -1  # SYS_STATUS: 16 V, full, current not measured
CDEG_PER_TURN = 36000  # heading in centidegrees
NO_MISSION_TOTAL = 65535  # MISSION_CURRENT's total without a mission (UINT16_MAX, as PX4)
UID_PREFIX = 0x46524D0000000000  # "FRM": with the sysid, a stable uid per vehicle

# The streamed messages' default rates (Hz) on the offboard and the GCS link (the ids:
# bridge/mavlink/link.py's TELEMETRY_IDS).
OFFBOARD_RATES_HZ = {"ATTITUDE": 20.0, "ATTITUDE_QUATERNION": 50.0, "LOCAL_POSITION_NED": 50.0,
                     "GLOBAL_POSITION_INT": 10.0, "GPS_RAW_INT": 5.0, "SYS_STATUS": 2.0,
                     "EXTENDED_SYS_STATE": 2.0, "HOME_POSITION": 0.5, "SYSTEM_TIME": 1.0,
                     "ATTITUDE_TARGET": 10.0, "POSITION_TARGET_LOCAL_NED": 10.0, "POSITION_TARGET_GLOBAL_INT": 10.0}
GCS_RATES_HZ = {"ATTITUDE": 10.0, "ATTITUDE_QUATERNION": 5.0, "LOCAL_POSITION_NED": 5.0,
                "GLOBAL_POSITION_INT": 5.0, "GPS_RAW_INT": 2.0, "SYS_STATUS": 1.0,
                "EXTENDED_SYS_STATE": 1.0, "HOME_POSITION": 0.5, "SYSTEM_TIME": 1.0,
                "ATTITUDE_TARGET": 2.0, "POSITION_TARGET_LOCAL_NED": 2.0, "POSITION_TARGET_GLOBAL_INT": 2.0}

# SYS_STATUS bits of a healthy multicopter: present = enabled = healthy.
_S = mavlink
HEALTHY_SENSORS = (_S.MAV_SYS_STATUS_SENSOR_3D_GYRO | _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | _S.MAV_SYS_STATUS_SENSOR_3D_MAG | _S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                   | _S.MAV_SYS_STATUS_SENSOR_GPS | _S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                   | _S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | _S.MAV_SYS_STATUS_SENSOR_YAW_POSITION
                   | _S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | _S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                   | _S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | _S.MAV_SYS_STATUS_AHRS
                   | _S.MAV_SYS_STATUS_PREARM_CHECK)

CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT  # the mission protocol over the INT messages
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)


class TelemetrySchedule:
    """Which messages one link streams, how often, and when each is next due (wall time)."""

    def __init__(self, rates_hz: dict[str, float]) -> None:
        self.default_rates_hz = dict(rates_hz)
        self.intervals_s = {TELEMETRY_IDS[k]: 1.0 / r for k, r in rates_hz.items() if r > 0}
        self.next_due_s: dict[int, float] = {}
        self.commanded: set[int] = set()  # ids given a rate by MAV_CMD_SET_MESSAGE_INTERVAL

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL: < 0 stops the message, 0 restores its default rate.
        False for a message that is not streamed."""
        if msg_id not in TELEMETRY_IDS.values():
            return False
        self.commanded.discard(msg_id)
        if interval_us > 0:
            self.commanded.add(msg_id)
        if interval_us < 0:
            self.intervals_s.pop(msg_id, None)
        elif interval_us == 0:
            name = next(k for k, v in TELEMETRY_IDS.items() if v == msg_id)
            rate = self.default_rates_hz.get(name, 0.0)
            if rate > 0:
                self.intervals_s[msg_id] = 1.0 / rate
            else:
                self.intervals_s.pop(msg_id, None)
        else:
            self.intervals_s[msg_id] = max(interval_us * 1e-6, 1e-3)
        self.next_due_s.pop(msg_id, None)
        return True

    def served(self, msg_ids, now: float) -> None:
        """The messages ``msg_ids`` went out at ``now`` outside the schedule (the real-time push
        of each outer period's state to the offboard program): each streamed one is next due an
        interval later, so that the stream does not send the same state again."""
        for msg_id in msg_ids:
            interval = self.intervals_s.get(msg_id)
            if interval is not None:
                self.next_due_s[msg_id] = now + interval

    def take_due(self, now: float, commanded_only: bool = False) -> tuple[list[int], float]:
        """The ids of the messages due at ``now`` (each rescheduled) and the earliest time
        one is due next (inf if none is streamed); with commanded_only, of the messages a
        MAV_CMD_SET_MESSAGE_INTERVAL asked for only (the lockstep offboard link)."""
        due_ids, nxt = [], math.inf
        for msg_id, interval in self.intervals_s.items():
            if commanded_only and msg_id not in self.commanded:
                continue
            due = self.next_due_s.get(msg_id, now)
            if now >= due:
                due_ids.append(msg_id)
                due = max(due + interval, now)
                self.next_due_s[msg_id] = due
            nxt = min(nxt, due)
        return due_ids, nxt


class TelemetryBuilder:
    """Builds every message the autopilot sends about itself, from the core's state; each
    method takes the link whose encoder (and signing) it uses."""

    def __init__(self, core: Autopilot, origin: GeodeticOrigin) -> None:
        self.core = core
        self.origin = origin
        boot_enu = tuple(float(v) for v in core.state.p_enu_m)
        self.origin_changed = False  # a GPS_GLOBAL_ORIGIN is due on every link (the node sends it)
        self.set_local_origin(*self._geodetic(boot_enu))  # PX4 SITL: the EKF origin is where it booted
        self.origin_changed = False  # the boot origin is sent on request only

    # -- the local frame (PX4's EKF2 origin) ------------------------------------------------
    def set_local_origin(self, lat_e7: int, lon_e7: int, alt_mm: int) -> None:
        """Move the local frame's origin to a geodetic point in the wire's units (GPS_GLOBAL_ORIGIN's
        degE7 and mm), as PX4's EKF2 does on VEHICLE_CMD_SET_GPS_GLOBAL_ORIGIN: the local position
        jumps by the offset, the global position does not; GPS_GLOBAL_ORIGIN is due again."""
        self.local_origin_wire = (int(lat_e7), int(lon_e7), int(alt_mm))
        self.local_origin_enu_m = local_origin_enu(lat_e7 / DEG_E7, lon_e7 / DEG_E7, alt_mm / M_TO_MM, self.origin)
        self._origin_time_us = int(self.core.t_s * 1e6)
        self.origin_changed = True

    def gps_global_origin(self, link):
        """GPS_GLOBAL_ORIGIN: the local frame's origin (PX4's MavlinkStreamGpsGlobalOrigin: on
        request and when the origin changes), stamped when it was set (sim time)."""
        lat, lon, alt = self.local_origin_wire
        return link.mav.gps_global_origin_encode(lat, lon, alt, self._origin_time_us)

    @property
    def home_up_m(self) -> float:
        """Home's ENU up (m): what MAV_FRAME_GLOBAL_RELATIVE_ALT_INT altitudes are relative to."""
        return self.core.home_enu_m[2]

    def base_mode(self) -> int:
        M, mode = mavlink, self.core.mode
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if mode is Mode.MANUAL:
            base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        else:
            base |= M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.core.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        return base

    def heartbeat(self, link):
        status = mavlink.MAV_STATE_ACTIVE if self.core.armed else mavlink.MAV_STATE_STANDBY
        if self.core.failsafe:
            status = mavlink.MAV_STATE_CRITICAL
        return link.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                         self.base_mode(), self.core.custom_mode, status, MAVLINK_VERSION)

    def _rates_frd(self):
        return rates_frd_from_flu(self.core.body_rates_flu_radps())

    def attitude(self, link):
        s = self.core.measured_state
        roll, pitch, yaw = euler_ned_from_paper(s.att_rad)
        p, q, r = self._rates_frd()
        return link.mav.attitude_encode(self.core.time_boot_ms, roll, pitch, yaw, p, q, r)

    # The lockstep reply's two messages, as field tuples (pymavlink's *_encode order, without
    # ATTITUDE_QUATERNION's repr_offset_q): built once per step, packed by the link (fast frames,
    # or pymavlink on a signed link). The 3-vector frame changes are agents/frames.py's float
    # forms: the numpy matrices cost more than the rest of the message.
    def local_position_ned_fields(self, s=None) -> tuple:
        """(time_boot_ms, x, y, z, vx, vy, vz) of the measured state ``s`` (default: the current),
        the position relative to the local origin (an origin at the swarm's: the same numbers)."""
        core = self.core
        if s is None:
            s = core.measured_state
        p_local = local_from_swarm_xyz(*s.p_enu_m.tolist(), self.local_origin_enu_m)
        return (core.time_boot_ms, *ned_from_enu_xyz(*p_local), *ned_from_enu_xyz(*s.v_enu_mps.tolist()))

    def attitude_quaternion_fields(self, s=None) -> tuple:
        """(time_boot_ms, q1, q2, q3, q4, rollspeed, pitchspeed, yawspeed) of the measured
        attitude ``s`` (default: the current) and the true body rates."""
        core = self.core
        if s is None:
            s = core.measured_state
        q = quaternion_ned_frd_from_euler_wxyz(s.att_rad)
        return (core.time_boot_ms, *q, *frd_from_flu_xyz(*map(float, core.body_rates_flu_radps())))

    def attitude_quaternion(self, link):
        return link.mav.attitude_quaternion_encode(*self.attitude_quaternion_fields(), [0.0, 0.0, 0.0, 0.0])

    def local_position_ned(self, link):
        return link.mav.local_position_ned_encode(*self.local_position_ned_fields())

    def _geodetic(self, p_enu) -> tuple[int, int, int]:
        """(lat degE7, lon degE7, alt mm) of an ENU position, as the wire carries them."""
        o = self.origin
        lat, lon, alt = geodetic_from_enu(p_enu, o.lat_deg, o.lon_deg, o.alt_m)
        return int(round(lat * DEG_E7)), int(round(lon * DEG_E7)), int(round(alt * M_TO_MM))

    def global_position_int(self, link):
        s = self.core.measured_state
        lat, lon, alt = self._geodetic(s.p_enu_m)
        vn, ve, vd = vector_ned_from_enu(s.v_enu_mps)
        hdg = euler_ned_from_paper(s.att_rad)[2] % (2 * math.pi)
        return link.mav.global_position_int_encode(
            self.core.time_boot_ms, lat, lon, alt,
            int(round((s.p_enu_m[2] - self.home_up_m) * M_TO_MM)), _i16(vn * MPS_TO_CMPS), _i16(ve * MPS_TO_CMPS),
            _i16(vd * MPS_TO_CMPS), int(math.degrees(hdg) * 100) % CDEG_PER_TURN)

    def gps_raw_int(self, link):
        s = self.core.measured_state
        lat, lon, alt = self._geodetic(s.p_enu_m)
        vn, ve, _ = vector_ned_from_enu(s.v_enu_mps)
        speed = math.hypot(vn, ve)
        cog = int(math.degrees(math.atan2(ve, vn)) % 360 * 100) if speed > COURSE_MIN_SPEED_MPS else COG_UNKNOWN
        return link.mav.gps_raw_int_encode(int(self.core.t_s * 1e6), mavlink.GPS_FIX_TYPE_3D_FIX,
                                           lat, lon, alt, GPS_EPH_EPV_CM, GPS_EPH_EPV_CM,
                                           min(int(speed * MPS_TO_CMPS), VEL_MAX_CMPS), cog, GPS_SATELLITES)

    def sys_status(self, link):
        return link.mav.sys_status_encode(HEALTHY_SENSORS, HEALTHY_SENSORS, HEALTHY_SENSORS, 0,
                                          BATTERY_MV, CURRENT_UNKNOWN, BATTERY_REMAINING_PCT, 0, 0, 0, 0, 0, 0)

    def extended_sys_state(self, link):
        """The landed state of the land detector (sim/land_detector.py; MAV_LANDED_STATE's
        values), from the vehicle's motion, as PX4 reports it: not from the armed flag."""
        return link.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, int(self.core.landed_state))

    def home_position(self, link):
        home = self.core.home_enu_m  # PX4's commander: where it armed (before: where it booted)
        lat, lon, alt = self._geodetic(home)
        x, y, z = ned_from_enu_xyz(*local_from_swarm_xyz(*home, self.local_origin_enu_m))
        return link.mav.home_position_encode(lat, lon, alt, x, y, z, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                             int(self.core.t_s * 1e6))

    def system_time(self, link):
        return link.mav.system_time_encode(int(time.time() * 1e6), self.core.time_boot_ms)

    def attitude_target(self, link):
        core = self.core
        sp = core.offboard_setpoint
        q, thrust = sp if sp is not None else ((1.0, 0.0, 0.0, 0.0), 0.0)
        return link.mav.attitude_target_encode(core.time_boot_ms, IGNORE_BODY_RATES, list(q), 0.0, 0.0, 0.0, thrust)

    # --- the position target echo (PX4: streamed while a position setpoint is flown) -----------
    def position_target_local_ned(self, link):
        """The position target flown, NED, ignore bits where not commanded; None without one."""
        sp = self.core.position_target
        if sp is None or self.core.offboard_kind != "position":
            return None
        mask, f = echo_fields(sp, self.local_origin_enu_m)
        return link.mav.position_target_local_ned_encode(self.core.time_boot_ms, mavlink.MAV_FRAME_LOCAL_NED, mask, *f)

    def position_target_global_int(self, link):
        """The same target in MAV_FRAME_GLOBAL_INT (lat, lon degE7, alt AMSL m); None without one."""
        sp = self.core.position_target
        if sp is None or self.core.offboard_kind != "position":
            return None
        mask, f = echo_fields(sp)
        lat = lon = 0
        alt = 0.0
        if math.isfinite(sp.p_enu_m[0]) and math.isfinite(sp.p_enu_m[2]):
            o = self.origin
            la, lo, alt = geodetic_from_enu(sp.p_enu_m, o.lat_deg, o.lon_deg, o.alt_m)
            lat, lon = int(round(la * DEG_E7)), int(round(lo * DEG_E7))
        return link.mav.position_target_global_int_encode(self.core.time_boot_ms, mavlink.MAV_FRAME_GLOBAL_INT, mask,
                                                          lat, lon, alt, *f[3:])

    # --- the mission (PX4's MavlinkMissionManager; the schedule: bridge/mavlink/mission_service.py) ---
    def mission_current(self, link):
        """MISSION_CURRENT as PX4 sends it: the current item, the mission's length (UINT16_MAX
        without a mission) and its MISSION_STATE."""
        core = self.core
        return link.mav.mission_current_encode(core.mission_current_seq, len(core.mission_items) or NO_MISSION_TOTAL,
                                               core.mission_state, 0)

    def mission_item_reached(self, link, seq: int):
        return link.mav.mission_item_reached_encode(seq)

    def autopilot_version(self, link):
        major, minor, patch = PX4_VERSION
        sw = (major << 24) | (minor << 16) | (patch << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
        uid = UID_PREFIX | self.core.config.sys_id
        return link.mav.autopilot_version_encode(CAPABILITIES, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                 0, 0, uid, [0] * 18)

    BY_ID = {
        mavlink.MAVLINK_MSG_ID_ATTITUDE: attitude,
        mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: attitude_quaternion,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
        mavlink.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION: home_position,
        mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: system_time,
        mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET: attitude_target,
        mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: position_target_local_ned,
        mavlink.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT: position_target_global_int,
        mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: gps_global_origin,  # not streamed: on request and on change
    }

    # Streamed only in OFFBOARD (the position targets: while a position setpoint is flown).
    OFFBOARD_ONLY = frozenset({mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET, mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
                               mavlink.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT})

    def build(self, msg_id: int, link):
        """The message of a streamed id (TELEMETRY_IDS) or GPS_GLOBAL_ORIGIN, for this link."""
        return self.BY_ID[msg_id](self, link)


def _i16(v: float) -> int:
    return max(-32768, min(32767, int(round(v))))
