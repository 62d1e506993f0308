"""The services of a simulated PX4 vehicle that a ground station (QGroundControl, MAVProxy,
MAVSDK) uses: commands (COMMAND_LONG / COMMAND_INT, SET_MODE), parameters, the mission protocol
and the mission commands (bridge/mavlink/mission_service.py), FTP (answered with NAKs, as a
vehicle without files), PING and TIMESYNC.

Each handler validates its message, acts on the autopilot core and answers on the link the
request came from. Bad input is refused through ``reject`` (counted and announced by the
node), never raised.
"""
from __future__ import annotations

import math
import struct
import time
from typing import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink.link import COMP_ID
from bridge.mavlink.mission_service import MissionService
from bridge.mavlink.telemetry import TelemetryBuilder
from sim.autopilot import Autopilot
from sim.modes import Mode
from sim.modes import px4_mode_fields
from sim.params import PARAM_TYPE_INT32

# FTP (mavlink.io/en/services/ftp.html)
FTP_OP_NAK, FTP_OP_ACK = 129, 128
FTP_ERR_FAIL, FTP_ERR_UNKNOWN_COMMAND, FTP_ERR_FILE_NOT_FOUND = 1, 7, 10
FTP_FILE_OPS = {3, 4, 5, 6, 7, 11, 12, 13, 14, 15, 16, 17}  # list/open/read/create/write/...
# seq, session, opcode, size, req_opcode, burst_complete, padding, offset: 12 bytes, then data
FTP_HEADER = struct.Struct("<HBBBBBBI")
FTP_PAYLOAD_LEN = 251  # FILE_TRANSFER_PROTOCOL's payload field
FTP_SEQ_MASK = 0xFFFF  # the sequence number is 16 bits
LAT_MAX_DEGE7, LON_MAX_DEGE7 = 90 * 10**7, 180 * 10**7  # SET_GPS_GLOBAL_ORIGIN's valid range (degE7)


def encode_param_value(value: float, param_type: int) -> float:
    """The float the PARAM_VALUE field carries. INT32 params are bytewise, as PX4 sends them:
    the int's 4 little-endian bytes reinterpreted as a float32 (MAV_PROTOCOL_CAPABILITY_
    PARAM_ENCODE_BYTEWISE)."""
    if param_type == PARAM_TYPE_INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(np.float32(value))


def decode_param_value(wire_value: float, param_type: int) -> float:
    """Inverse of encode_param_value (for a PARAM_SET's param_value)."""
    if param_type == PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire_value))[0])
    return float(wire_value)


def _param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0]


class GcsServices:
    """The handlers, by MAVLink message name (``handlers``), for one autopilot.

    reject(reason, detail): count, log and announce a refused input; log(text): the state log;
    statustext(text, severity): a STATUSTEXT on every link; wall_clock: the mission protocol's
    timeouts' clock.
    """

    def _takeoff_z_enu_m(self, alt_amsl_m: float) -> float | None:
        """MAV_CMD_NAV_TAKEOFF's param 7, an altitude AMSL (m), as ENU z; NaN: None, which
        climbs MIS_TAKEOFF_ALT (PX4's navigator reads it the same way)."""
        return None if not math.isfinite(alt_amsl_m) else alt_amsl_m - self.telemetry.origin.alt_m

    def __init__(self, core: Autopilot, telemetry: TelemetryBuilder, reject: Callable[..., None],
                 log: Callable[[str], None], statustext: Callable[[str, int], None] = lambda text, severity: None,
                 wall_clock: Callable[[], float] = time.monotonic) -> None:
        self.core = core
        self.mission = MissionService(core, telemetry, reject, statustext, wall_clock)
        self.telemetry = telemetry
        self.reject = reject
        self.log = log
        self.sys_id = core.config.sys_id
        self.handlers = {
            "COMMAND_LONG": self.on_command,
            "COMMAND_INT": self.on_command,
            "SET_MODE": self.on_set_mode,
            "PARAM_REQUEST_LIST": self.on_param_request_list,
            "PARAM_REQUEST_READ": self.on_param_request_read,
            "PARAM_SET": self.on_param_set,
            **self.mission.handlers,
            "FILE_TRANSFER_PROTOCOL": self.on_ftp,
            "PING": self.on_ping,
            "TIMESYNC": self.on_timesync,
            "SET_GPS_GLOBAL_ORIGIN": self.on_set_gps_global_origin,
        }

    def for_us(self, m, allow_broadcast: bool = True) -> bool:
        """Whether a message's target is this vehicle (refused as "wrong target" if not)."""
        ts = getattr(m, "target_system", 0)
        tc = getattr(m, "target_component", 0)
        ok_s = ts == self.sys_id or (allow_broadcast and ts == 0)
        ok_c = tc in (COMP_ID, 0) or not hasattr(m, "target_component")
        if not (ok_s and ok_c):
            self.reject("wrong target", f"{m.get_type()} to {ts}/{tc}")
            return False
        return True

    # --- commands ----------------------------------------------------------------------------
    def on_command(self, link, m) -> None:
        if not self.for_us(m):
            return
        is_int = m.get_type() == "COMMAND_INT"
        p = [m.param1, m.param2, m.param3, m.param4]
        p += [float(m.x), float(m.y), float(m.z)] if is_int else [m.param5, m.param6, m.param7]
        cmd = int(m.command)
        result = self.command(link, cmd, p, int(m.frame) if is_int else None)
        link.send(link.mav.command_ack_encode(cmd, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))

    def command(self, link, cmd: int, p: list[float], frame: int | None = None) -> int:
        """Carry out one command; returns its MAV_RESULT. frame: COMMAND_INT's (p[4], p[5] its
        x, y as sent), None for COMMAND_LONG."""
        M, core = mavlink, self.core
        if not all(math.isfinite(v) or math.isnan(v) for v in p):  # NaN = "unused" in MAVLink
            self.reject("non-finite command param", str(cmd))
            return M.MAV_RESULT_DENIED
        mission_result = self.mission.command(cmd, p, frame)
        if mission_result is not None:
            return mission_result
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                return M.MAV_RESULT_ACCEPTED if core.arm() is None else M.MAV_RESULT_TEMPORARILY_REJECTED
            if p[0] == 0.0:
                core.disarm("commanded")
                return M.MAV_RESULT_ACCEPTED
            return M.MAV_RESULT_DENIED
        if cmd == M.MAV_CMD_DO_SET_MODE:
            return self.set_mode(int(p[0]) if math.isfinite(p[0]) else 0,
                                 int(p[1]) if math.isfinite(p[1]) else -1,
                                 int(p[2]) if math.isfinite(p[2]) else 0)
        if cmd == M.MAV_CMD_NAV_LAND:
            return _mode_result(core.request_mode(Mode.LAND))
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            if not core.armed:
                return M.MAV_RESULT_TEMPORARILY_REJECTED
            return _mode_result(core.request_takeoff(self._takeoff_z_enu_m(p[6])))
        if cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
            return _mode_result(core.request_mode(Mode.HOLD))
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not (math.isfinite(p[0]) and math.isfinite(p[1])):
                return M.MAV_RESULT_DENIED
            return M.MAV_RESULT_ACCEPTED if link.schedule.set_interval(int(p[0]), p[1]) else M.MAV_RESULT_DENIED
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            return self.send_requested(link, int(p[0]) if math.isfinite(p[0]) else -1)
        if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            link.send(self.telemetry.autopilot_version(link))
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_GET_HOME_POSITION:
            link.send(self.telemetry.home_position(link))
            return M.MAV_RESULT_ACCEPTED
        self.reject("unsupported command", str(cmd))
        return M.MAV_RESULT_UNSUPPORTED

    def set_mode(self, base_mode: int, main: int, sub: int) -> int:
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            mode = mode_of_base_mode(base_mode)
            if mode is None:
                self.reject("unsupported base mode", str(base_mode))
                return mavlink.MAV_RESULT_DENIED
            return _mode_result(self.core.request_mode(mode))
        mode = Mode.from_px4(main, sub)
        if mode is None:
            self.reject("unsupported mode", f"{main}/{sub}")
            return mavlink.MAV_RESULT_DENIED
        return _mode_result(self.core.request_mode(mode))

    def on_set_mode(self, link, m) -> None:
        if m.target_system != self.sys_id:
            self.reject("wrong target", f"SET_MODE to {m.target_system}")
            return
        self.set_mode(int(m.base_mode), *px4_mode_fields(int(m.custom_mode)))

    def send_requested(self, link, msg_id: int) -> int:
        tel = self.telemetry
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            link.send(tel.autopilot_version(link))
        elif msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            link.send(tel.heartbeat(link))
        elif msg_id in tel.BY_ID:
            msg = tel.build(msg_id, link)
            if msg is None:  # a position target before any: nothing to report
                return mavlink.MAV_RESULT_DENIED
            link.send(msg)
        else:
            self.reject("unsupported message request", str(msg_id))
            return mavlink.MAV_RESULT_UNSUPPORTED
        return mavlink.MAV_RESULT_ACCEPTED

    # --- parameters --------------------------------------------------------------------------
    def _param_value(self, link, index: int) -> None:
        spec, value = self.core.params.entry(index)
        link.send(link.mav.param_value_encode(spec.name.encode("ascii"),
                                              encode_param_value(value, spec.param_type),
                                              spec.param_type, len(self.core.params), index))

    def on_param_request_list(self, link, m) -> None:
        if not self.for_us(m):
            return
        for i in range(len(self.core.params)):
            self._param_value(link, i)

    def on_param_request_read(self, link, m) -> None:
        if not self.for_us(m):
            return
        table = self.core.params
        if m.param_index >= 0:
            if m.param_index >= len(table):
                self.reject("param index out of range", str(m.param_index))
                return
            self._param_value(link, m.param_index)
            return
        name = _param_name(m.param_id)
        i = table.index_of(name)
        if i is None:
            self.reject("unknown parameter", name)
            return
        self._param_value(link, i)

    def on_param_set(self, link, m) -> None:
        if not self.for_us(m):
            return
        table = self.core.params
        name = _param_name(m.param_id)
        i = table.index_of(name)
        if i is None:
            self.reject("unknown parameter", name)
            return
        spec, _ = table.entry(i)
        value = decode_param_value(m.param_value, spec.param_type)
        if spec.param_type == PARAM_TYPE_INT32 and m.param_type != PARAM_TYPE_INT32:
            value = float(m.param_value)  # a client that casts instead of bytewise encoding
        why = table.set(name, value)
        if why is not None:
            self.reject("param set refused", why)
        else:
            self.log(f"param {name} = {table[name]:g}")
        self._param_value(link, i)  # PX4 answers with the (possibly unchanged) value

    # --- FTP, PING, TIMESYNC -------------------------------------------------------------------
    def on_ftp(self, link, m) -> None:
        if m.target_system not in (self.sys_id, 0):
            self.reject("wrong target", f"FTP to {m.target_system}")
            return
        req = bytes(m.payload)
        if len(req) < FTP_HEADER.size:
            self.reject("malformed FTP request")
            return
        seq, session, opcode = FTP_HEADER.unpack_from(req)[:3]
        err = FTP_ERR_FILE_NOT_FOUND if opcode in FTP_FILE_OPS else FTP_ERR_UNKNOWN_COMMAND
        nak = bytes([err])  # a NAK's data: the error code
        payload = FTP_HEADER.pack((seq + 1) & FTP_SEQ_MASK, session, FTP_OP_NAK, len(nak), opcode, 0, 0, 0)
        payload += nak + bytes(FTP_PAYLOAD_LEN - FTP_HEADER.size - len(nak))
        link.send(link.mav.file_transfer_protocol_encode(0, m.get_srcSystem(), m.get_srcComponent(),
                                                         list(payload)))

    def on_ping(self, link, m) -> None:
        if m.target_system == 0:  # a request: answer it
            link.send(link.mav.ping_encode(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent()))

    def on_timesync(self, link, m) -> None:
        if m.tc1 == 0:  # a request: tc1 = our (sim) time in ns
            link.send(link.mav.timesync_encode(int(self.core.t_s * 1e9), m.ts1))


    # --- the local frame's origin ---------------------------------------------------------------
    def on_set_gps_global_origin(self, link, m) -> None:
        """SET_GPS_GLOBAL_ORIGIN, as PX4 takes it (mavlink_receiver's handler ->
        VEHICLE_CMD_SET_GPS_GLOBAL_ORIGIN -> EKF2's setEkfGlobalOrigin): the local frame's origin
        moves there, LOCAL_POSITION_NED jumps by the offset, GLOBAL_POSITION_INT does not, and
        GPS_GLOBAL_ORIGIN goes out again. Refused: another target (PX4 takes only its own system id),
        a latitude or longitude out of range, and while armed (a moving frame under a flying vehicle)."""
        if m.target_system != self.sys_id:
            self.reject("wrong target", f"SET_GPS_GLOBAL_ORIGIN to {m.target_system}")
            return
        if abs(m.latitude) > LAT_MAX_DEGE7 or abs(m.longitude) > LON_MAX_DEGE7:
            self.reject("origin out of range", f"latitude {m.latitude}, longitude {m.longitude} (degE7)")
            return
        if self.core.armed:
            self.reject("origin change while armed")
            return
        self.telemetry.set_local_origin(m.latitude, m.longitude, m.altitude)
        self.log(f"local origin set to {m.latitude * 1e-7:.7f}, {m.longitude * 1e-7:.7f}, {m.altitude * 1e-3:.3f} m")


def mode_of_base_mode(base_mode: int) -> Mode | None:
    """The mode a DO_SET_MODE / SET_MODE without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED selects, by
    PX4's commander ("use base mode"): AUTO_ENABLED is AUTO.MISSION; MANUAL_INPUT_ENABLED alone
    is MANUAL (with GUIDED or STABILIZE it is POSCTL or STABILIZED, which this autopilot does
    not fly: None, as for any other base mode)."""
    if base_mode & mavlink.MAV_MODE_FLAG_AUTO_ENABLED:
        return Mode.MISSION
    manual = base_mode & mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if manual and not base_mode & (mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED):
        return Mode.MANUAL
    return None


def _mode_result(why: str | None) -> int:
    return mavlink.MAV_RESULT_ACCEPTED if why is None else mavlink.MAV_RESULT_TEMPORARILY_REJECTED
